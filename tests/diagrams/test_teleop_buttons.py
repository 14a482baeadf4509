"""The paper's button table and bad operator input, at the diagram level: a scripted
operator presses the buttons and moves the triggers during one teleoperation run."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from wbil.diagrams.scenario import LoadScenario
from wbil.diagrams.teleop import MakeTeleopDiagram
from wbil.models.jaxon import END_EFFECTOR_FRAMES
from wbil.systems.messages import OperatorState
from wbil.systems.scripted_operator import ButtonPress, OperatorWaypoint, ScriptedOperator

S = 0.96  # TargetPoseGenerator hand scale
FORWARD = {"right_hand": [0.05 / S, 0.0, 0.0]}
FURTHER = {"right_hand": [0.15 / S, 0.0, 0.0]}
TIMES = {
    "following": 1.5,
    "paused": 2.9,
    "resumed": 3.4,
    "restarted": 3.8,
    "reset": 6.4,
    "recording": 7.2,
    "closed": 8.8,
}


def _ButtonScript():
    waypoints = [
        OperatorWaypoint(0.0),
        OperatorWaypoint(0.5),
        OperatorWaypoint(1.4, FORWARD),
        OperatorWaypoint(1.8, FORWARD),
        OperatorWaypoint(2.8, FURTHER),  # while paused
        OperatorWaypoint(7.5, FURTHER),
        OperatorWaypoint(8.5, FURTHER, triggers=(1.0, 0.0)),  # right trigger pulled
        OperatorWaypoint(9.0, FURTHER, triggers=(1.0, 0.0)),
    ]
    presses = [
        ButtonPress(1.6, ("Lb-1",)),  # pause
        ButtonPress(3.0, ("Lb-1",)),  # resume
        ButtonPress(3.5, ("Rb-1",)),  # restart: re-latch
        ButtonPress(4.0, ("Lb-2", "Lb-3")),  # reset pose (2 s)
        ButtonPress(6.8, ("Rb-2", "Rb-3")),  # record start
        ButtonPress(7.6, ("Rb-2", "Rb-3")),  # record stop
    ]
    return ScriptedOperator(waypoints, presses)


@pytest.fixture(scope="module")
def button_run():
    scenario = LoadScenario("trash_can")
    scenario.camera.enabled = False
    diagram, info = MakeTeleopDiagram(scenario, operator=_ButtonScript(), seed=0)
    simulator = Simulator(diagram)
    root = simulator.get_mutable_context()
    plant = info.station.plant
    tpg = diagram.GetSubsystemByName("target_pose_generator")
    hfpg = diagram.GetSubsystemByName("high_freq_pose_generator")
    interface = diagram.GetSubsystemByName("tablis_interface")
    hand = plant.GetFrameByName(END_EFFECTOR_FRAMES["right_hand"], info.station.robot)
    joints = info.station.joints
    samples = {}
    start_hand = hand.CalcPoseInWorld(plant.GetMyContextFromRoot(root)).translation()
    for name, t in sorted(TIMES.items(), key=lambda item: item[1]):
        simulator.AdvanceTo(t)
        q = joints.JointPositions(plant.GetPositions(plant.GetMyContextFromRoot(root)))
        samples[name] = {
            "target": tpg.GetOutputPort("targets").Eval(tpg.GetMyContextFromRoot(root)).X_W["right_hand"].translation(),
            "status": tpg.GetOutputPort("status").Eval(tpg.GetMyContextFromRoot(root)),
            "command": interface.GetOutputPort("tablis_command").Eval(interface.GetMyContextFromRoot(root)),
            "q_command": np.array(hfpg.GetOutputPort("q_command").Eval(hfpg.GetMyContextFromRoot(root))),
            "q": q,
        }
        if name == "following":
            samples["paused_start"] = samples[name]
    return samples, start_hand, joints


def test_lb1_pauses_control_the_command_holds_while_the_operator_moves(button_run):
    samples, start, _ = button_run
    following, paused = samples["following"], samples["paused"]
    np.testing.assert_allclose(following["target"] - start, [0.05, 0, 0], atol=0.01)
    assert paused["command"].paused and paused["status"].mode == "paused"
    # The operator moved 10 cm more while paused: the target did not.
    np.testing.assert_allclose(paused["target"], following["target"], atol=1e-3)
    assert not samples["resumed"]["command"].paused


def test_rb1_restarts_control_relatching_the_start_poses(button_run):
    samples, _, _ = button_run
    assert samples["resumed"]["status"].latches == 1
    assert samples["restarted"]["status"].latches == 2
    assert samples["restarted"]["command"].restart_count == 1


def test_lb2_lb3_reset_the_robot_pose(button_run):
    samples, start, _ = button_run
    assert samples["reset"]["status"].resets == 1
    assert samples["reset"]["command"].reset_count == 1
    # The hand target is back at the reset posture's (the start), though the operator did not move back.
    np.testing.assert_allclose(samples["reset"]["target"], start, atol=0.02)


def test_rb2_rb3_send_the_record_trigger(button_run):
    samples, _, _ = button_run
    assert not samples["reset"]["command"].recording
    assert samples["recording"]["command"].recording and samples["recording"]["command"].record_count == 1
    assert not samples["closed"]["command"].recording and samples["closed"]["command"].record_count == 2


def test_rt1_closes_the_right_hand_fingers(button_run):
    samples, _, joints = button_run
    for suffix in ("INDEX_JOINT0", "MIDDLE_JOINT0", "THUMB_JOINT1"):
        i = joints.index(f"R_{suffix}")
        assert abs(samples["closed"]["q_command"][i]) > 1.0, suffix
        assert abs(samples["closed"]["q"][i]) > 0.8, suffix  # the simulated fingers followed
        assert abs(samples["recording"]["q"][i]) < 0.1, suffix
        assert abs(samples["closed"]["q"][joints.index(f"L_{suffix}")]) < 0.1  # Lt-1 not pulled


class _BadOperator(ScriptedOperator):
    """The scripted operator with bad samples: NaN poses, a one-tick 1 m spike, then a
    drift far out of the workspace."""

    def _CalcOperatorState(self, context, output):
        t = context.get_time()
        state = self.StateAt(t)
        X_C = dict(state.X_C)
        X = X_C["right_hand"]
        if 1.0 <= t < 1.05:
            X_C["right_hand"] = RigidTransform(X.rotation(), [np.nan, 0.0, 0.0])
        elif 1.5 <= t < 1.51:
            X_C["right_hand"] = RigidTransform(X.rotation(), X.translation() + [1.0, 0.0, 0.0])
        elif t >= 2.0:
            X_C["left_hand"] = RigidTransform(X.rotation(), X_C["left_hand"].translation() + [min(t - 2.0, 3.0), 0, 0])
        output.set_value(OperatorState(X_C=X_C, triggers=state.triggers, buttons=state.buttons, time=t, valid=True))


def test_bad_operator_input_is_reported_without_a_fall():
    scenario = LoadScenario("trash_can")
    scenario.camera.enabled = False
    operator = _BadOperator([OperatorWaypoint(0.0), OperatorWaypoint(6.0)])
    diagram, info = MakeTeleopDiagram(scenario, operator=operator, seed=0)
    simulator = Simulator(diagram)
    simulator.AdvanceTo(5.5)
    root = simulator.get_context()
    tpg = diagram.GetSubsystemByName("target_pose_generator")
    status = tpg.GetOutputPort("status").Eval(tpg.GetMyContextFromRoot(root))
    assert status.rejected_count >= 4  # the NaN samples
    assert status.jump_count >= 1  # the spike
    assert status.clamped_count > 0  # the drift, held within reach
    plant = info.station.plant
    pelvis_z = plant.EvalBodyPoseInWorld(plant.GetMyContextFromRoot(root), info.station.joints.pelvis).translation()[2]
    assert pelvis_z > 0.8
    wbc = diagram.GetSubsystemByName("whole_body_controller")
    assert not wbc.GetOutputPort("status").Eval(wbc.GetMyContextFromRoot(root)).fell
