"""Station physics: force sensors against weights, IMU, encoders, standing."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from wbil.diagrams.scenario import LoadScenarioFromString
from wbil.diagrams.simulate import MakeSimDiagram
from wbil.models.jaxon import FOOT_BODIES, HAND_BODIES

G = 9.81


def _Settle(scenario_text, seconds=1.0):
    scenario = LoadScenarioFromString(scenario_text)
    diagram, info = MakeSimDiagram(scenario)
    simulator = Simulator(diagram)
    simulator.AdvanceTo(seconds)
    root = simulator.get_context()
    station = diagram.GetSubsystemByName("station")
    return root, info, station, station.GetMyContextFromRoot(root)


@pytest.fixture(scope="module")
def standing():
    return _Settle("name: t\ncamera: {enabled: false}\n", seconds=1.0)


def test_ankle_sensors_carry_the_weight_above_them(standing):
    root, info, station, context = standing
    plant, robot = info.plant, info.robot
    plant_context = plant.GetMyContextFromRoot(root)
    soles = sum(plant.GetBodyByName(name, robot).default_mass() for name in FOOT_BODIES.values())
    above = plant.CalcTotalMass(plant_context, [robot]) - soles
    total_fz = 0.0
    for side, body in (("right", "RLEG_FOOT"), ("left", "LLEG_FOOT")):
        wrench = station.GetOutputPort(f"{side}_ankle_wrench_measured").Eval(context)
        R_WS = plant.EvalBodyPoseInWorld(plant_context, plant.GetBodyByName(body, robot)).rotation()
        total_fz += (R_WS @ wrench[:3])[2]
        assert wrench[2] > 0.3 * above * G  # each foot carries a share
    assert total_fz == pytest.approx(above * G, rel=0.01)


def test_imu_and_encoders(standing):
    root, info, station, context = standing
    acceleration = station.GetOutputPort("imu_acceleration_measured").Eval(context)
    # The accelerometer reads the waist's acceleration minus gravity, in the waist frame;
    # standing, that is about +g up.
    plant = info.plant
    plant_context = plant.GetMyContextFromRoot(root)
    R_WB = plant.EvalBodyPoseInWorld(plant_context, info.joints.pelvis).rotation()
    accelerations = plant.get_body_spatial_accelerations_output_port().Eval(plant_context)
    a_W = accelerations[int(info.joints.pelvis.index())].translational()
    np.testing.assert_allclose(acceleration, R_WB.inverse() @ (a_W - [0, 0, -G]), atol=1e-6)
    assert acceleration[2] == pytest.approx(G, rel=0.01)
    w_W = plant.EvalBodySpatialVelocityInWorld(plant_context, info.joints.pelvis).rotational()
    gyro = station.GetOutputPort("imu_angular_velocity_measured").Eval(context)
    np.testing.assert_allclose(gyro, R_WB.inverse() @ w_W, atol=1e-9)
    assert np.linalg.norm(gyro) < 0.02  # standing nearly still
    q = station.GetOutputPort("q_measured").Eval(context)
    q0 = info.joints.JointPositions(info.q_initial)
    np.testing.assert_allclose(q, q0, atol=2e-3)


def _AverageWorldForce(text, sensor, body_name, settle=1.0, window=1.0):
    """The sensor's force in world coordinates, averaged over ``window`` seconds after
    ``settle`` seconds (the standing robot sways by a millimetre at a few hertz)."""
    scenario = LoadScenarioFromString(text)
    diagram, info = MakeSimDiagram(scenario)
    simulator = Simulator(diagram)
    root = simulator.get_context()
    station = diagram.GetSubsystemByName("station")
    context = station.GetMyContextFromRoot(root)
    plant = info.plant
    plant_context = plant.GetMyContextFromRoot(root)
    simulator.AdvanceTo(settle)
    samples = []
    for k in range(1, 101):
        simulator.AdvanceTo(settle + window * k / 100)
        wrench = station.GetOutputPort(f"{sensor}_wrench_measured").Eval(context)
        R_WS = plant.EvalBodyPoseInWorld(plant_context, plant.GetBodyByName(body_name, info.robot)).rotation()
        samples.append(R_WS @ wrench[:3])
    return np.mean(samples, axis=0), info, root


def test_wrist_sensor_weighs_a_known_hanging_mass():
    readings = {}
    for load in (0.0, 5.0):
        text = "name: t\ncamera: {enabled: false}\n"
        if load:
            text += f"robot: {{hand_payload_kg: {{right: {load}}}}}\n"
        force, info, root = _AverageWorldForce(text, "right_wrist", HAND_BODIES["right"])
        readings[load] = force[2]
        plant, robot = info.plant, info.robot
        hand_mass = sum(
            plant.get_body(b).default_mass()
            for b in plant.GetBodyIndices(robot)
            if plant.get_body(b)
            .name()
            .startswith(("RARM_HAND", "RARM_INDEX", "RARM_MIDDLE", "RARM_THUMB", "RARM_LOCK"))
            or plant.get_body(b).name() == "right_hand_payload"
        )
        # The sensor is pulled down by everything below it (hand, fingers, payload).
        assert readings[load] == pytest.approx(-hand_mass * G, rel=0.01)
    assert readings[0.0] - readings[5.0] == pytest.approx(5.0 * G, rel=0.01)


def test_stands_still():
    root, info, station, context = _Settle("name: t\ncamera: {enabled: false}\n", seconds=2.0)
    plant = info.plant
    p = plant.EvalBodyPoseInWorld(plant.GetMyContextFromRoot(root), info.joints.pelvis).translation()
    p0 = info.q_initial[info.joints.floating_q][4:]
    assert np.linalg.norm(p - p0) < 0.005


def test_head_camera_sees_the_task_objects():
    from pydrake.math import RigidTransform
    from wbil.diagrams.scenario import LoadScenario

    diagram, info = MakeSimDiagram(LoadScenario("box_lift"))
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.15)
    root = simulator.get_context()
    station = diagram.GetSubsystemByName("station")
    port = station.GetOutputPort("head_camera_rgb_image")

    def image():
        return np.array(port.Eval(station.GetMyContextFromRoot(root)).data[..., :3], dtype=float)

    before = image()
    assert before.shape == (96, 128, 3)
    assert before.std() > 10.0  # not a uniform picture
    plant = info.plant
    box = plant.GetBodyByName("box")
    # Put the box on the floor, out of the way; the next camera sample must differ where the box was.
    plant.SetFreeBodyPose(plant.GetMyMutableContextFromRoot(root), box, RigidTransform([0.4, 1.5, 0.151]))
    simulator.AdvanceTo(0.35)
    after = image()
    changed = np.abs(after - before).max(axis=2) > 30
    assert changed.mean() > 0.02, "moving the box changed too few pixels"
    # The box is brown: its pixels are redder than the grey floor that replaces them.
    assert (before[..., 0] - before[..., 2])[changed].mean() > (after[..., 0] - after[..., 2])[changed].mean() + 20


def test_box_handles_collide_with_the_robot_hand():
    from pydrake.math import RigidTransform
    from wbil.diagrams.scenario import LoadScenario
    from wbil.diagrams.station import MakeStation
    from wbil.diagrams.task_objects import BOX_HANDLE_OFFSET, BOX_MASS

    station, info = MakeStation(LoadScenario("box_lift"))
    context = station.CreateDefaultContext()
    plant = info.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    box = plant.GetBodyByName("box")
    assert plant.CalcTotalMass(plant_context, [box.model_instance()]) == pytest.approx(16.0)
    assert BOX_MASS == 16.0
    # Put the box's -y handle bar through the right hand's palm.
    palm = plant.GetBodyByName(HAND_BODIES["right"], info.robot)
    p_palm = plant.EvalBodyPoseInWorld(plant_context, palm) @ np.array([0.0, 0.0, -0.06])
    x, y, z = BOX_HANDLE_OFFSET
    plant.SetFreeBodyPose(plant_context, box, RigidTransform(p_palm - np.array([x, -y, z])))
    query = station.GetOutputPort("query_object").Eval(station.GetMyContextFromRoot(context))
    inspector = query.inspector()
    hand_frames = {
        plant.GetBodyFrameIdOrThrow(b)
        for b in plant.GetBodyIndices(info.robot)
        if plant.get_body(b).name().startswith(("RARM_HAND", "RARM_INDEX", "RARM_MIDDLE", "RARM_THUMB"))
    }
    box_frame = plant.GetBodyFrameIdOrThrow(box.index())
    touching = set()
    for pair in query.ComputePointPairPenetration():
        frames = {inspector.GetFrameId(pair.id_A), inspector.GetFrameId(pair.id_B)}
        if box_frame in frames and frames & hand_frames:
            box_geometry = pair.id_A if inspector.GetFrameId(pair.id_A) == box_frame else pair.id_B
            touching.add(inspector.GetName(box_geometry))
    assert any("handle" in name for name in touching), touching
