"""The robot model against the published figures in shared/reference/jaxon_facts.md.

The expected values below are transcribed from the facts table independently of
the generator, so a slip in either shows up here.
"""

import math

import numpy as np
import pytest
from pydrake.geometry import SceneGraph
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import PrismaticJoint, RevoluteJoint
from wbil.models.jaxon import (
    BODY_JOINT_NAMES,
    HAND_JOINT_NAMES,
    JOINT_NAMES,
    AddJaxon,
    ResetPosture,
    RobotJoints,
)
from wbil.models.jaxon.make_jaxon_sdf import SDF_PATH, MakeJaxon, WriteSdf

DEG = math.pi / 180

# joint: (parent link, offset xyz, axis, lower deg, upper deg, child mass kg, effort Nm)  [right side]
FACTS = {
    "RLEG_JOINT0": ("WAIST", (0, -0.1, 0.0095), (0, 0, 1), -58.8, 62.9, 2.915, 246),
    "RLEG_JOINT1": ("RLEG_LINK0", (0, 0, -0.122), (1, 0, 0), -41.5, 30, 1.199, 393.6),
    "RLEG_JOINT2": ("RLEG_LINK1", (0, 0, -0.01), (0, 1, 0), -121.4, 45, 5.783, 492),
    "RLEG_JOINT3": ("RLEG_LINK2", (0, 0, -0.38), (0, 1, 0), 0, 159, 3.156, 492),
    "RLEG_JOINT4": ("RLEG_LINK3", (0, 0, -0.38), (0, 1, 0), -79.4, 84.4, 0.836, 295.2),
    "RLEG_JOINT5": ("RLEG_LINK4", (0, 0, -0.04), (1, 0, 0), -60, 60, 1.574, 247.5),
    "CHEST_JOINT0": ("WAIST", (0.006, 0, 0.128), (1, 0, 0), -11.4, 11.4, 0.866, 787.2),
    "CHEST_JOINT1": ("CHEST_LINK0", (0, 0, 0.025), (0, 1, 0), -2, 35, 8.007, 787.2),
    "CHEST_JOINT2": ("CHEST_LINK1", (0, 0, 0.3085), (0, 0, 1), -60.5, 60.5, 21.0, 393.6),
    "HEAD_JOINT0": ("CHEST_LINK2", (-0.015, 0, 0.0835), (0, 0, 1), -33, 31, 1.086, 472.3),
    "HEAD_JOINT1": ("HEAD_LINK0", (0, 0, 0.102), (0, 1, 0), -33, 40, 4.274, 472.3),
    "RARM_JOINT0": ("CHEST_LINK2", (0, -0.0875, 0), (0, 0, 1), -8.3, 81.4, 1.048, 472.3),
    "RARM_JOINT1": ("RARM_LINK0", (0, -0.07275, 0), (0, 1, 0), -180, 180, 0.298, 472.3),
    "RARM_JOINT2": ("RARM_LINK1", (0, -0.057, 0), (1, 0, 0), -180, -15.8, 2.168, 472.3),
    "RARM_JOINT3": ("RARM_LINK2", (0, 0, -0.1965), (0, 0, 1), -180, 180, 1.315, 472.3),
    "RARM_JOINT4": ("RARM_LINK3", (0, 0, -0.126), (0, 1, 0), -125.5, 60, 2.641, 472.3),
    "RARM_JOINT5": ("RARM_LINK4", (0, 0, -0.1275), (0, 0, 1), -180, 180, 1.305, 472.3),
    "RARM_JOINT6": ("RARM_LINK5", (0, 0, -0.146), (1, 0, 0), -90, 88.5, 0.505, 472.3),
    "RARM_JOINT7": ("RARM_LINK6", (0, 0, -0.04), (0, 1, 0), -81, 60, 4.757, 475.3),
}
ROLL_OR_YAW = {"JOINT0", "JOINT1", "JOINT5"}  # per limb prefix, checked below with the axis
GAINS = {"LEG": (33000, 240), "CHEST": (83000, 240), "HEAD": (10000, 200), "ARM": (20000, 320)}
HAND_RANGES = {
    "THUMB_JOINT0": (-2.1, 0.0),
    "THUMB_JOINT1": (-1.58, 1.75),
    "INDEX_JOINT0": (0.0, 2.1),
    "INDEX_JOINT1": (-1.58, 1.75),
    "MIDDLE_JOINT0": (0.0, 2.1),
    "LOCK_JOINT0": (0.0, 0.25),
}


@pytest.fixture(scope="module")
def robot():
    plant = MultibodyPlant(0.001)
    scene_graph = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    model = AddJaxon(plant)
    plant.Finalize()
    return plant, scene_graph, model


def _Mirrored(name):
    """The right-side fact for a left-side joint, and whether its limits flip sign."""
    if name.startswith("LLEG"):
        right = "R" + name[1:]
    elif name.startswith("LARM"):
        right = "R" + name[1:]
    else:
        return name, False
    axis = FACTS[right][2]
    return right, axis[1] == 0  # roll (x) and yaw (z) joints mirror; pitch (y) does not


def test_sdf_is_generated_from_the_script():
    assert SDF_PATH.read_text() == WriteSdf(MakeJaxon()), "run python -m wbil.models.jaxon.make_jaxon_sdf"


def test_joint_names_and_order(robot):
    plant, _, model = robot
    assert len(BODY_JOINT_NAMES) == 33
    assert BODY_JOINT_NAMES[:6] == [f"RLEG_JOINT{i}" for i in range(6)]
    assert BODY_JOINT_NAMES[12:17] == ["CHEST_JOINT0", "CHEST_JOINT1", "CHEST_JOINT2", "HEAD_JOINT0", "HEAD_JOINT1"]
    actuated = [plant.get_joint_actuator(i).joint().name() for i in plant.GetJointActuatorIndices(model)]
    assert actuated == JOINT_NAMES
    assert len(HAND_JOINT_NAMES) == 12
    joints = RobotJoints(plant, model)
    assert joints.num_joints == 45


@pytest.mark.parametrize("name", BODY_JOINT_NAMES)
def test_body_joint_matches_facts(robot, name):
    plant, _, model = robot
    right, flips = _Mirrored(name)
    parent, offset, axis, lo, hi, mass, effort = FACTS[right]
    joint = plant.GetJointByName(name, model)
    assert isinstance(joint, RevoluteJoint)
    side = name[0]
    expected_parent = parent if side != "L" else parent.replace("RLEG", "LLEG").replace("RARM", "LARM")
    assert joint.parent_body().name() == expected_parent
    expected_offset = np.array(offset, dtype=float)
    if side == "L":
        expected_offset[1] *= -1
    X_PF = joint.frame_on_parent().GetFixedPoseInBodyFrame()
    X_CM = joint.frame_on_child().GetFixedPoseInBodyFrame()
    # Link frames sit at their joints with no fixed rotation.
    assert X_CM.IsNearlyIdentity(1e-12)
    assert np.allclose(X_PF.rotation().matrix(), np.eye(3))
    np.testing.assert_allclose(X_PF.translation(), expected_offset, atol=1e-9)
    np.testing.assert_allclose(joint.revolute_axis(), axis, atol=1e-12)
    if name.endswith("ARM_JOINT2") and side == "L":
        # The facts quote the left shoulder roll as 0 / +180; the model mirrors the
        # right's -180 / -15.8, which keeps the upper arm off the chest.
        lo, hi = 15.8, 180.0
    elif flips:
        lo, hi = -hi, -lo
    assert joint.position_lower_limit() == pytest.approx(lo * DEG)
    assert joint.position_upper_limit() == pytest.approx(hi * DEG)
    velocity = 17.0 if "LEG" in name else 4.0
    assert joint.velocity_upper_limit() == pytest.approx(velocity)
    child_mass = joint.child_body().default_mass()
    if name.endswith("LEG_JOINT5"):
        # The ankle-roll link is split at the force sensor: link + sole.
        child_mass += plant.GetBodyByName(name[:4] + "_FOOT", model).default_mass()
    assert child_mass == pytest.approx(mass)
    actuator = plant.GetJointActuatorByName(name, model)
    assert actuator.effort_limit() == pytest.approx(effort)


def test_pd_gains(robot):
    plant, _, model = robot
    for name in BODY_JOINT_NAMES:
        gains = plant.GetJointActuatorByName(name, model).get_controller_gains()
        group = "LEG" if "LEG" in name else "ARM" if "ARM" in name else name.split("_")[0]
        p, d = GAINS[group]
        if name.endswith("LEG_JOINT1"):
            p = 83000
        if name.endswith("LEG_JOINT4"):
            p = 47000
        assert (gains.p, gains.d) == (p, d), name


def test_hands(robot):
    plant, _, model = robot
    for prefix, arm in (("R", "RARM"), ("L", "LARM")):
        total = 0.0
        for suffix, (lo, hi) in HAND_RANGES.items():
            joint = plant.GetJointByName(f"{prefix}_{suffix}", model)
            assert isinstance(joint, RevoluteJoint | PrismaticJoint)
            if prefix == "L" and suffix == "THUMB_JOINT0":
                lo, hi = -hi, -lo
            assert joint.position_lower_limit() == pytest.approx(lo)
            assert joint.position_upper_limit() == pytest.approx(hi)
            total += joint.child_body().default_mass()
        total += plant.GetBodyByName(f"{arm}_HAND", model).default_mass()
        assert total == pytest.approx(2.2, abs=0.05)
        # The box-lift posture: index and middle at 90 deg is inside the limits.
        for suffix in ("INDEX_JOINT0", "MIDDLE_JOINT0"):
            joint = plant.GetJointByName(f"{prefix}_{suffix}", model)
            assert joint.position_lower_limit() < math.pi / 2 < joint.position_upper_limit()


def test_mass_and_height(robot):
    plant, scene_graph, model = robot
    context = plant.CreateDefaultContext()
    joints = RobotJoints(plant, model)
    plant.SetPositions(context, joints.ResetPositions())
    mass = plant.CalcTotalMass(context, [model])
    assert 113.0 <= mass <= 127.0
    # Head top: the highest visual point of the head box above the floor.
    head = plant.GetBodyByName("HEAD_LINK1", model)
    X_WH = plant.EvalBodyPoseInWorld(context, head)
    inspector = scene_graph.model_inspector()
    from pydrake.geometry import Role

    tops = []
    for geometry_id in inspector.GetGeometries(plant.GetBodyFrameIdOrThrow(head.index()), Role.kIllustration):
        shape = inspector.GetShape(geometry_id)
        X_HG = inspector.GetPoseInFrame(geometry_id)
        tops.append((X_WH @ X_HG).translation()[2] + shape.depth() / 2)
    q0 = ResetPosture()
    assert q0["HEAD_JOINT1"] > 0  # looking down; measure the height with the head upright
    plant.SetPositions(context, joints.SetJointPositions(joints.ResetPositions(), np.zeros(45)))
    X_WH0 = plant.EvalBodyPoseInWorld(context, head)
    height = X_WH0.translation()[2] + 0.095 + 0.105  # box center 0.095 above the joint, half height 0.105
    assert max(tops) > 1.8
    assert height == pytest.approx(1.87, abs=0.02)


def test_sensor_and_end_effector_frames(robot):
    plant, _, model = robot
    expect = {
        "RightAnkleFT": ("RLEG_LINK5", (0, 0, -0.0825)),
        "LeftAnkleFT": ("LLEG_LINK5", (0, 0, -0.0825)),
        "RightWristFT": ("RARM_LINK7", (0, 0, -0.076)),
        "LeftWristFT": ("LARM_LINK7", (0, 0, -0.076)),
        "RightHand": ("RARM_LINK7", (0, 0, -0.22)),
        "LeftHand": ("LARM_LINK7", (0, 0, -0.22)),
        "RightFoot": ("RLEG_LINK5", (0, 0, -0.10)),
        "LeftFoot": ("LLEG_LINK5", (0, 0, -0.10)),
        "imu": ("WAIST", (0, 0, 0)),
        "HeadCameraLeft": ("HEAD_LINK1", (0.1005, 0.035, 0.05425)),
        "HeadCameraRight": ("HEAD_LINK1", (0.1005, -0.035, 0.05425)),
    }
    context = plant.CreateDefaultContext()
    for frame_name, (link, xyz) in expect.items():
        frame = plant.GetFrameByName(frame_name, model)
        X_LF = frame.CalcPose(context, plant.GetFrameByName(link, model))
        np.testing.assert_allclose(X_LF.translation(), xyz, atol=1e-9, err_msg=frame_name)
    # The camera looks along the head's x axis (camera z forward, y down).
    X_HC = plant.GetFrameByName("HeadCameraLeft", model).CalcPose(context, plant.GetFrameByName("HEAD_LINK1", model))
    np.testing.assert_allclose(X_HC.rotation().matrix()[:, 2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(X_HC.rotation().matrix()[:, 1], [0, 0, -1], atol=1e-12)
    # The force sensors' child bodies start at the sensor frames (weld joint at the sensor).
    for weld, body in (("RLEG_FT_SENSOR_WELD", "RLEG_FOOT"), ("RARM_FT_SENSOR_WELD", "RARM_HAND")):
        joint = plant.GetJointByName(weld, model)
        assert joint.child_body().name() == body
        assert joint.frame_on_child().GetFixedPoseInBodyFrame().IsNearlyIdentity(1e-12)


def test_reset_pose_is_collision_free_and_soles_on_the_floor(robot):
    plant, scene_graph, model = robot
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig

    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.001), builder)
    model = AddJaxon(plant)
    plant.Finalize()
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    joints = RobotJoints(plant, model)
    plant.SetPositions(plant.GetMyMutableContextFromRoot(context), joints.ResetPositions())
    query = scene_graph.get_query_output_port().Eval(scene_graph.GetMyContextFromRoot(context))
    assert query.ComputePointPairPenetration() == []
    inspector = query.inspector()
    plant_context = plant.GetMyContextFromRoot(context)
    lowest = []
    for side in ("RLEG_FOOT", "LLEG_FOOT"):
        body = plant.GetBodyByName(side, model)
        X_WB = plant.EvalBodyPoseInWorld(plant_context, body)
        for geometry_id in plant.GetCollisionGeometriesForBody(body):
            if inspector.GetName(geometry_id).endswith(tuple(f"sole{i}" for i in range(4))):
                center = X_WB @ inspector.GetPoseInFrame(geometry_id).translation()
                lowest.append(center[2] - inspector.GetShape(geometry_id).radius())
    assert len(lowest) == 8
    np.testing.assert_allclose(lowest, 0.0, atol=1e-9)
    # Adjacent links are filtered; distinct limbs are not.
    thigh_r = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("RLEG_LINK2", model))[0]
    thigh_l = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("LLEG_LINK2", model))[0]
    shank_r = plant.GetCollisionGeometriesForBody(plant.GetBodyByName("RLEG_LINK3", model))[0]
    assert not inspector.CollisionFiltered(thigh_r, thigh_l)
    assert inspector.CollisionFiltered(thigh_r, shank_r)


def test_leaning_the_reset_posture_back_keeps_soles_flat_and_moves_the_com_back():
    from wbil.models.jaxon import MakeControllerPlant, RobotJoints

    plant, model = MakeControllerPlant()
    joints = RobotJoints(plant, model)
    context = plant.CreateDefaultContext()
    feet = [plant.GetFrameByName(name, model) for name in ("LeftFoot", "RightFoot")]
    com_x = []
    for lean in (0.0, math.radians(1.5)):
        plant.SetPositions(context, joints.ResetPositions(lean_back=lean))
        for foot in feet:
            X = foot.CalcPoseInWorld(context)
            np.testing.assert_allclose(X.rotation().matrix(), np.eye(3), atol=1e-9)  # flat, pelvis upright
            assert X.translation()[2] == pytest.approx(0.0055, abs=5e-4)  # the foot frame, 5.5 mm above the sole
        com = plant.CalcCenterOfMassPositionInWorld(context)
        com_x.append(com[0] - feet[0].CalcPoseInWorld(context).translation()[0])
    assert com_x[1] - com_x[0] == pytest.approx(-0.0175, abs=0.003)  # ~6.7 mm per 0.01 rad
