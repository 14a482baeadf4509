"""Physical tests of the task objects (wbil.diagrams.task_objects).

Each test builds its own small plant (discrete SAP, 1 ms unless noted) and
scene graph with a ground half-space (friction 1.0), then checks a physical
outcome.
"""

import numpy as np
import pytest
from pydrake.geometry import AddContactMaterial, Box, HalfSpace, ProximityProperties
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CoulombFriction,
    ExternallyAppliedSpatialForce,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import FixedOffsetFrame, PrismaticJoint, SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from wbil.diagrams.task_objects import (
    BOX_HANDLE_OFFSET,
    BOX_MASS,
    COVERED_THRESHOLD,
    TRASH_CAN_GEAR_RATIO,
    TRASH_CAN_PRESS_POINT,
    AddBox,
    AddClothTask,
    AddTrashCan,
    BoxOnStandPose,
    ClothGraspBodies,
    ClothHangDepths,
    ClothSurface,
    LidAngle,
    ObjectIsCovered,
    ObjectUncoveredFraction,
    PedalAngle,
    SetClothGraspActive,
)


def _ContactProps(stiffness=1.0e5):
    props = ProximityProperties()
    AddContactMaterial(
        dissipation=10.0, point_stiffness=stiffness, friction=CoulombFriction(1.0, 1.0), properties=props
    )
    return props


def _MakeScene(time_step=0.001):
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=time_step, discrete_contact_approximation="sap"),
        builder,
    )
    plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform(), HalfSpace(), "ground", _ContactProps())
    return builder, plant, scene_graph


def _Start(builder, plant):
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    plant_context = plant.GetMyContextFromRoot(simulator.get_mutable_context())
    return diagram, simulator, plant_context


def _Push(plant, plant_context, body, p_BoBq_B, f_W):
    """Applies the constant world force f_W at point Bq of body (until _Release)."""
    force = ExternallyAppliedSpatialForce()
    force.body_index = body.index()
    force.p_BoBq_B = np.asarray(p_BoBq_B, dtype=float)
    force.F_Bq_W = SpatialForce(np.zeros(3), np.asarray(f_W, dtype=float))
    plant.get_applied_spatial_force_input_port().FixValue(plant_context, [force])


def _Release(plant, plant_context):
    plant.get_applied_spatial_force_input_port().FixValue(plant_context, [])


def _TiltDeg(X):
    return float(np.degrees(np.arccos(np.clip(X.rotation().matrix()[2, 2], -1.0, 1.0))))


# ------------------------------------------------------------------ box


@pytest.mark.parametrize("with_stand", [True, False])
def test_box_mass_and_rest(with_stand):
    builder, plant, _ = _MakeScene()
    box = AddBox(plant, with_stand=with_stand)
    plant.Finalize()
    _, simulator, context = _Start(builder, plant)
    assert BOX_MASS == 16.0
    assert plant.CalcTotalMass(context, [box.box]) == pytest.approx(16.0, abs=1e-12)
    assert (box.stand is not None) == with_stand
    X0 = plant.EvalBodyPoseInWorld(context, box.box_body)
    simulator.AdvanceTo(1.0)
    X1 = plant.EvalBodyPoseInWorld(context, box.box_body)
    assert np.linalg.norm(X1.translation() - X0.translation()) < 1e-3
    assert _TiltDeg(X1) < 0.1
    v = plant.EvalBodySpatialVelocityInWorld(context, box.box_body).translational()
    assert np.linalg.norm(v) < 1e-3


def test_box_on_stand_handles_at_hand_height():
    builder, plant, _ = _MakeScene()
    box = AddBox(plant, BoxOnStandPose(0.45, 0.0))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    for frame_name in ("handle_left", "handle_right"):
        X_WH = plant.GetFrameByName(frame_name, box.box).CalcPoseInWorld(context)
        assert 0.6 < X_WH.translation()[2] < 0.7
    with pytest.raises(ValueError):
        _, plant2, _ = _MakeScene()
        AddBox(plant2, RigidTransform([0.45, 0, 0.151]), with_stand=True)


def _AddHook(plant, X_WBox):
    """A 1 kg fork with two 2.5 cm thick hook fingers, one under each handle bar
    (finger top 5 mm below the bar's underside, 2 cm off the box wall), on a
    world-z rail with 6 cm of travel and heavy damping."""
    hook = plant.AddRigidBody(
        "hook", plant.AddModelInstance("hook"), SpatialInertia.SolidBoxWithMass(1.0, 0.06, 0.5, 0.025)
    )
    _, y_bar, z_bar = BOX_HANDLE_OFFSET
    z_finger = z_bar - 0.0125 - 0.005 - 0.0125
    for side in (1, -1):
        plant.RegisterCollisionGeometry(
            hook,
            RigidTransform([0, side * (y_bar - 0.015), z_finger]),
            Box(0.06, 0.045, 0.025),
            f"finger_{'left' if side > 0 else 'right'}",
            _ContactProps(),
        )
    rail = plant.AddFrame(FixedOffsetFrame("hook_rail", plant.world_frame(), X_WBox))
    plant.AddJoint(
        PrismaticJoint("hook_z", rail, hook.body_frame(), [0, 0, 1], 0.0, 0.06, damping=300.0)
    )  # Slow, steady lift (~0.3 m/s).
    return hook


def test_box_handles_are_hookable():
    """Hook fingers placed in the handle openings and pushed up touch the bars and
    lift the box off its stand, level."""
    builder, plant, scene_graph = _MakeScene()
    X_WBox = BoxOnStandPose()
    box = AddBox(plant, X_WBox)
    hook = _AddHook(plant, X_WBox)
    plant.Finalize()
    _, simulator, context = _Start(builder, plant)
    sg_context = scene_graph.GetMyContextFromRoot(simulator.get_context())
    inspector = scene_graph.model_inspector()

    def HookBoxContacts():
        query = scene_graph.get_query_output_port().Eval(sg_context)
        names = set()
        for pair in query.ComputePointPairPenetration():
            ids = (pair.id_A, pair.id_B)
            bodies = [plant.GetBodyFromFrameId(inspector.GetFrameId(g)) for g in ids]
            if {b.index() for b in bodies} == {hook.index(), box.box_body.index()}:
                names |= {inspector.GetName(g) for g in ids}
        return names

    assert HookBoxContacts() == set()  # The fingers start clear of the handles.
    z0 = plant.EvalBodyPoseInWorld(context, box.box_body).translation()[2]
    _Push(plant, context, hook, [0, 0, 0], [0, 0, 250.0])  # > 16 kg + 1 kg weight.
    simulator.AdvanceTo(0.8)
    touching = HookBoxContacts()
    assert any("handle_left_bar" in n for n in touching), touching
    assert any("handle_right_bar" in n for n in touching), touching
    assert any("finger_left" in n for n in touching) and any("finger_right" in n for n in touching)
    X_WB = plant.EvalBodyPoseInWorld(context, box.box_body)
    assert X_WB.translation()[2] - z0 > 0.04  # Lifted (the hook travels 6 cm).
    assert _TiltDeg(X_WB) < 3.0
    # And the box falls back onto the stand when the hook lets go.
    _Release(plant, context)
    simulator.AdvanceTo(1.6)
    assert plant.EvalBodyPoseInWorld(context, box.box_body).translation()[2] == pytest.approx(z0, abs=3e-3)


# ------------------------------------------------------------------ trash can


def test_trash_can_pedal_opens_and_closes_lid():
    builder, plant, _ = _MakeScene()
    can = AddTrashCan(plant, RigidTransform([0.6, 0.0, 0.0]))
    plant.Finalize()
    _, simulator, context = _Start(builder, plant)
    simulator.AdvanceTo(0.3)
    assert abs(LidAngle(plant, context, can)) < np.radians(1)

    # A light touch (30 N) does not open it: the lid's weight and the spring hold.
    _Push(plant, context, can.pedal_body, TRASH_CAN_PRESS_POINT, [0, 0, -30.0])
    simulator.AdvanceTo(0.8)
    assert LidAngle(plant, context, can) < np.radians(5)

    # A firm step (120 N) opens it past 45 deg within 1 s.
    _Push(plant, context, can.pedal_body, TRASH_CAN_PRESS_POINT, [0, 0, -120.0])
    simulator.AdvanceTo(1.8)
    lid, pedal = LidAngle(plant, context, can), PedalAngle(plant, context, can)
    assert lid > np.radians(45)
    assert lid == pytest.approx(TRASH_CAN_GEAR_RATIO * pedal, abs=0.02)  # The coupler.
    assert np.radians(70) < lid < np.radians(85)  # Full travel.
    # Pressing does not tip or shift the free-standing can.
    X_WC = plant.EvalBodyPoseInWorld(context, can.can_body)
    assert _TiltDeg(X_WC) < 1.0
    assert np.linalg.norm(X_WC.translation()[:2] - [0.6, 0.0]) < 5e-3

    # Released, the lid closes within 2 s.
    _Release(plant, context)
    simulator.AdvanceTo(3.8)
    assert LidAngle(plant, context, can) < np.radians(5)
    assert PedalAngle(plant, context, can) < np.radians(2)


def test_trash_can_welded():
    builder, plant, _ = _MakeScene()
    can = AddTrashCan(plant, RigidTransform([0.6, 0.2, 0.0]), weld_to_world=True)
    plant.Finalize()
    _, simulator, context = _Start(builder, plant)
    _Push(plant, context, can.pedal_body, TRASH_CAN_PRESS_POINT, [0, 0, -150.0])
    simulator.AdvanceTo(1.0)
    assert LidAngle(plant, context, can) > np.radians(70)
    assert plant.EvalBodyPoseInWorld(context, can.can_body).IsExactlyEqualTo(RigidTransform([0.6, 0.2, 0.0]))


# ------------------------------------------------------------------ cloth


def _ClothIsSane(plant, context, task):
    V, _ = ClothSurface(plant, context, task)
    X_WT = plant.EvalBodyPoseInWorld(context, task.table_body)
    assert np.all(np.isfinite(V))
    assert np.all(np.abs(V[:, :2] - X_WT.translation()[:2]) < 1.0)
    assert np.all((V[:, 2] > -0.01) & (V[:, 2] < 1.2))


def test_cloth_plates_drape_and_uncover():
    builder, plant, _ = _MakeScene()
    task = AddClothTask(plant, RigidTransform([0.55, 0.0, 0.0]))
    assert len(task.cloth_bodies) == 36
    assert ClothGraspBodies(task)[0] is task.grasp_tab
    plant.Finalize()
    _, simulator, context = _Start(builder, plant)
    simulator.AdvanceTo(1.0)
    _ClothIsSane(plant, context, task)
    # Covered: the object's top is under the cloth, and the cloth hangs down on
    # all four sides (to the table: the cube is 0.15 m tall).
    assert ObjectUncoveredFraction(plant, context, task) <= 0.05
    assert ObjectIsCovered(plant, context, task)
    depths = ClothHangDepths(plant, context, task)
    assert all(d > 0.10 for d in depths.values()), depths
    # The cube did not move.
    p_obj = plant.EvalBodyPoseInWorld(context, task.object_body).translation()
    assert np.linalg.norm(p_obj[:2] - [0.55, 0.0]) < 0.01

    # (a) The same cloth, moved 0.6 m sideways (state edited): uncovered.
    aside = plant.CreateDefaultContext()
    aside.SetTimeStateAndParametersFrom(context)
    for joint in task.joints:
        X = joint.GetPose(aside)
        joint.SetPose(aside, RigidTransform(X.rotation(), X.translation() + [0, 0.6, 0]))
    assert ObjectUncoveredFraction(plant, aside, task) == 1.0
    assert not ObjectIsCovered(plant, aside, task)

    # (b) Pulling the grasp tab toward the robot drags the cloth off the cube.
    _Push(plant, context, task.grasp_tab, [0, 0, 0], [-3.0, 0.0, 1.0])
    simulator.AdvanceTo(1.6)
    _Release(plant, context)
    simulator.AdvanceTo(2.0)
    assert ObjectUncoveredFraction(plant, context, task) > 1.0 - COVERED_THRESHOLD
    assert np.all(np.isfinite(ClothSurface(plant, context, task)[0]))


@pytest.mark.parametrize("active", [False, True])
def test_cloth_grasp_weld_toggles(active):
    """A "hand" on a vertical rail starts at the tab and is pushed up: with the
    weld active the tab (and the cloth) goes up with it, inactive it stays."""
    builder, plant, _ = _MakeScene()
    hand = plant.AddRigidBody(
        "hand", plant.AddModelInstance("hand"), SpatialInertia.SolidBoxWithMass(1.0, 0.05, 0.05, 0.05)
    )
    task = AddClothTask(plant, RigidTransform([0.55, 0.0, 0.0]), hand_body=hand)
    X_WTab = task.grasp_tab_joint.GetDefaultPose()
    rail = plant.AddFrame(FixedOffsetFrame("hand_rail", plant.world_frame(), X_WTab))
    plant.AddJoint(PrismaticJoint("hand_z", rail, hand.body_frame(), [0, 0, 1], 0.0, 0.3))
    plant.Finalize()
    assert task.grasp_weld_id is not None
    _, simulator, context = _Start(builder, plant)
    SetClothGraspActive(plant, context, task, active)
    _Push(plant, context, hand, [0, 0, 0], [0, 0, 30.0])
    simulator.AdvanceTo(0.3)
    z0 = X_WTab.translation()[2]
    p_tab = plant.EvalBodyPoseInWorld(context, task.grasp_tab).translation()
    p_hand = plant.EvalBodyPoseInWorld(context, hand).translation()
    assert p_hand[2] > z0 + 0.1
    if active:
        assert np.linalg.norm(p_tab - p_hand) < 0.01
    else:
        assert p_tab[2] < z0 + 0.02


def test_cloth_fem_builds_and_steps():
    builder, plant, _ = _MakeScene()
    task = AddClothTask(plant, RigidTransform([0.55, 0.0, 0.0]), cloth="fem")
    plant.Finalize()
    assert task.deformable_id is not None and task.cloth_bodies == []
    _, simulator, context = _Start(builder, plant)
    V0, _ = ClothSurface(plant, context, task)
    assert ObjectIsCovered(plant, context, task)  # Flat right above the cube.
    simulator.AdvanceTo(0.05)
    V1, _ = ClothSurface(plant, context, task)
    assert np.all(np.isfinite(V1))
    # The overhanging parts start to fall; the part on the cube stays.
    assert V1[:, 2].min() < V0[:, 2].min() - 1e-3
    assert ObjectIsCovered(plant, context, task)


@pytest.mark.slow
def test_cloth_fem_drapes():
    builder, plant, _ = _MakeScene(time_step=0.01)  # FEM is implicit: 10 ms is stable.
    task = AddClothTask(plant, RigidTransform([0.55, 0.0, 0.0]), cloth="fem")
    plant.Finalize()
    _, simulator, context = _Start(builder, plant)
    simulator.AdvanceTo(1.0)
    _ClothIsSane(plant, context, task)
    assert ObjectUncoveredFraction(plant, context, task) <= 0.05
    depths = ClothHangDepths(plant, context, task)
    assert all(d > 0.10 for d in depths.values()), depths
    # Pulling the tab drags the FEM cloth off the cube as well.
    _Push(plant, context, task.grasp_tab, [0, 0, 0], [-3.0, 0.0, 1.0])
    simulator.AdvanceTo(1.6)
    _Release(plant, context)
    simulator.AdvanceTo(2.0)
    assert ObjectUncoveredFraction(plant, context, task) > 1.0 - COVERED_THRESHOLD


# ------------------------------------------------------------------ all together


def test_all_task_objects_in_one_plant_with_other_models():
    builder, plant, _ = _MakeScene()
    # Stand-in for the robot, added first, with names the task objects also use.
    robot = plant.AddModelInstance("robot")
    body = plant.AddRigidBody("box", robot, SpatialInertia.SolidBoxWithMass(1, 1, 1, 1))
    plant.WeldFrames(plant.world_frame(), body.body_frame(), RigidTransform([-2, 0, 0.5]))
    boxes = [AddBox(plant, BoxOnStandPose(0.45, y)) for y in (-1.0, 1.0)]
    can = AddTrashCan(plant, RigidTransform([0.6, -2.0, 0.0]))
    task = AddClothTask(plant, RigidTransform([0.55, 2.0, 0.0]))
    plant.Finalize()
    names = {plant.GetModelInstanceName(b.box) for b in boxes}
    assert len(names) == 2
    _, simulator, context = _Start(builder, plant)
    simulator.AdvanceTo(0.05)
    for b in boxes:
        assert plant.CalcTotalMass(context, [b.box]) == pytest.approx(16.0)
    assert abs(LidAngle(plant, context, can)) < 0.01
    assert ObjectIsCovered(plant, context, task)
