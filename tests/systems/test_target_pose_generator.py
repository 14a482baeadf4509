import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from wbil.models.jaxon import END_EFFECTOR_FRAMES, MakeControllerPlant, RobotJoints
from wbil.systems.messages import END_EFFECTORS, OperatorState, TablisCommand
from wbil.systems.target_pose_generator import TargetPoseGenerator, TargetPoseGeneratorParams

PERIOD = 0.01


def _OperatorStart():
    """An operator seated in the cockpit: hands in front, feet below."""
    return {
        "right_hand": RigidTransform(RollPitchYaw(0.1, -0.2, 0.3), [0.4, -0.3, 1.1]),
        "left_hand": RigidTransform(RollPitchYaw(-0.1, -0.2, -0.3), [0.4, 0.3, 1.1]),
        "right_foot": RigidTransform([0.3, -0.15, 0.1]),
        "left_foot": RigidTransform([0.3, 0.15, 0.1]),
    }


def _RobotState(X_WPelvis=None, changes=None):
    """The robot model's [q; v] in its reset pose (optionally moved and with some joints changed)."""
    plant, model = MakeControllerPlant()
    joints = RobotJoints(plant, model)
    q = joints.ResetPositions(X_WPelvis=X_WPelvis)
    if changes:
        q_joints = joints.JointPositions(q)
        for name, value in changes.items():
            q_joints[joints.index(name)] = value
        q = joints.SetJointPositions(q, q_joints)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    frames = {n: plant.GetFrameByName(END_EFFECTOR_FRAMES[n]) for n in END_EFFECTORS}
    poses = {n: f.CalcPoseInWorld(context) for n, f in frames.items()}
    R_WHead = plant.GetBodyByName("HEAD_LINK1").body_frame().CalcPoseInWorld(context).rotation()
    x = np.concatenate([plant.GetPositions(context, model), plant.GetVelocities(context, model)])
    return x, poses, R_WHead


class _Harness:
    """The system in a Simulator with fixed inputs; ``Tick`` advances one period."""

    def __init__(self, params=None, x_robot=None):
        self.dut = TargetPoseGenerator(params)
        self.context = self.dut.CreateDefaultContext()
        self.X_C = _OperatorStart()
        self.command = TablisCommand()
        self.valid = True
        if x_robot is not None:
            self.SetRobot(x_robot)
        self.simulator = Simulator(self.dut, self.context)
        self.ticks = 0

    def SetRobot(self, x):
        self.dut.GetInputPort("state").FixValue(self.context, x)

    def _Fix(self):
        operator = OperatorState(X_C=dict(self.X_C), valid=self.valid, time=self.context.get_time())
        self.dut.GetInputPort("operator_state").FixValue(self.context, operator)
        self.dut.GetInputPort("tablis_command").FixValue(self.context, self.command)

    def Tick(self, n=1):
        """Runs the next ``n`` periodic updates (the first call also runs the initialization event)."""
        self._Fix()
        if self.ticks == 0:
            self.simulator.Initialize()
        self.ticks += n
        # Stop between event times, so that each Tick sees exactly n updates.
        self.simulator.AdvanceTo((self.ticks - 0.5) * PERIOD)
        return self.Targets()

    def Targets(self):
        return self.dut.GetOutputPort("targets").Eval(self.context)

    def Status(self):
        return self.dut.GetOutputPort("status").Eval(self.context)

    def Move(self, name, dp=(0, 0, 0), R=None):
        X = self.X_C[name]
        rotation = X.rotation() if R is None else R @ X.rotation()
        self.X_C[name] = RigidTransform(rotation, X.translation() + np.asarray(dp, dtype=float))


def _AssertPose(X, X_expected, tol=1e-9):
    np.testing.assert_allclose(X.translation(), X_expected.translation(), atol=tol)
    np.testing.assert_allclose(X.rotation().matrix(), X_expected.rotation().matrix(), atol=tol)


def test_ports():
    dut = TargetPoseGenerator()
    assert [dut.get_input_port(i).get_name() for i in range(dut.num_input_ports())] == [
        "operator_state",
        "tablis_command",
        "state",
    ]
    assert [dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())] == ["targets", "status"]


def test_waits_for_a_valid_operator_state():
    h = _Harness()
    h.valid = False
    targets = h.Tick(3)
    assert not targets.valid and targets.epoch == 0
    assert h.Status().invalid_count >= 3 and not h.Status().latched
    h.valid = True
    targets = h.Tick()
    assert targets.valid and targets.epoch == 1


def test_latches_the_robot_and_operator_start_poses():
    X_WPelvis = RigidTransform(RotationMatrix.MakeZRotation(0.0), [0.5, -0.2, 1.0185])
    x, poses, R_WHead = _RobotState(X_WPelvis, changes={"RARM_JOINT1": -0.4})
    h = _Harness(x_robot=x)
    targets = h.Tick()
    assert targets.valid and targets.epoch == 1
    for name in END_EFFECTORS:
        _AssertPose(targets.X_W[name], poses[name])
    np.testing.assert_allclose(targets.R_WHead.matrix(), R_WHead.matrix(), atol=1e-9)
    # Root: level, facing where the feet face (+x here).
    np.testing.assert_allclose(targets.R_WRoot.matrix(), np.eye(3), atol=1e-9)
    # The operator not moving keeps the targets.
    targets = h.Tick(5)
    for name in END_EFFECTORS:
        _AssertPose(targets.X_W[name], poses[name])
    assert targets.epoch == 1


def test_scales_displacements_per_limb_and_applies_relative_rotations():
    params = TargetPoseGeneratorParams(hand_scale=0.9, foot_scale=0.5)
    x, poses, _ = _RobotState()
    h = _Harness(params, x_robot=x)
    h.Tick()
    dR = RotationMatrix(RollPitchYaw(0.2, -0.1, 0.3))
    h.Move("right_hand", dp=(0.10, -0.05, 0.02), R=dR)
    h.Move("left_foot", dp=(0.0, 0.0, 0.08))
    targets = h.Tick()
    np.testing.assert_allclose(
        targets.X_W["right_hand"].translation(), poses["right_hand"].translation() + 0.9 * np.array([0.10, -0.05, 0.02])
    )
    # Operator rotation R_rel is applied in the world to the robot's start orientation.
    np.testing.assert_allclose(
        targets.X_W["right_hand"].rotation().matrix(), (dR @ poses["right_hand"].rotation()).matrix(), atol=1e-9
    )
    np.testing.assert_allclose(
        targets.X_W["left_foot"].translation(), poses["left_foot"].translation() + [0.0, 0.0, 0.04], atol=1e-12
    )
    _AssertPose(targets.X_W["left_hand"], poses["left_hand"])


def test_fixed_link_holds_and_resumes_without_a_jump():
    x, poses, _ = _RobotState()
    # These moves happen in one tick: no jump filter.
    h = _Harness(TargetPoseGeneratorParams(max_jump=1.0), x_robot=x)
    h.Tick()
    h.Move("left_hand", dp=(0.05, 0, 0))
    moved = h.Tick().X_W["left_hand"]
    h.command = TablisCommand(fixed=("left_hand",))
    h.Move("left_hand", dp=(0.2, 0.1, -0.1), R=RotationMatrix.MakeXRotation(0.5))
    h.Move("right_hand", dp=(0.1, 0, 0))
    targets = h.Tick()
    assert targets.fixed == ("left_hand",)
    _AssertPose(targets.X_W["left_hand"], moved)
    np.testing.assert_allclose(
        targets.X_W["right_hand"].translation(), poses["right_hand"].translation() + [0.096, 0, 0], atol=1e-12
    )
    # Released: the link continues from where it was held.
    h.command = TablisCommand()
    targets = h.Tick()
    _AssertPose(targets.X_W["left_hand"], moved)
    h.Move("left_hand", dp=(0.0, 0.0, 0.1))
    targets = h.Tick()
    np.testing.assert_allclose(targets.X_W["left_hand"].translation(), moved.translation() + [0, 0, 0.096], atol=1e-12)
    assert targets.epoch == 1


def test_rotation_turns_the_operator_frame():
    x, poses, _ = _RobotState()
    R = RotationMatrix.MakeZRotation(math.pi / 2)
    h = _Harness(x_robot=x)
    h.command = TablisCommand(rotation=R)
    h.Tick()
    h.Move("right_hand", dp=(0.1, 0, 0), R=RotationMatrix.MakeXRotation(0.3))
    targets = h.Tick()
    # Forward for the operator is +y (left) for the robot, and a roll about the
    # operator's x is a rotation about the robot's y.
    np.testing.assert_allclose(
        targets.X_W["right_hand"].translation(), poses["right_hand"].translation() + [0, 0.096, 0], atol=1e-12
    )
    expected = RotationMatrix.MakeYRotation(0.3) @ poses["right_hand"].rotation()
    np.testing.assert_allclose(targets.X_W["right_hand"].rotation().matrix(), expected.matrix(), atol=1e-9)


def test_rotation_change_rebases_instead_of_jumping():
    x, poses, _ = _RobotState()
    h = _Harness(x_robot=x)
    h.Tick()
    h.Move("right_hand", dp=(0.1, 0, 0))
    before = h.Tick().X_W["right_hand"]
    h.command = TablisCommand(rotation=RotationMatrix.MakeZRotation(math.pi / 2))
    _AssertPose(h.Tick().X_W["right_hand"], before)
    h.Move("right_hand", dp=(0.1, 0, 0))
    after = h.Tick().X_W["right_hand"]
    np.testing.assert_allclose(after.translation(), before.translation() + [0, 0.096, 0], atol=1e-12)


def test_heading_alignment_uses_the_robot_yaw():
    yaw = 0.7
    x, poses, _ = _RobotState(RigidTransform(RotationMatrix.MakeZRotation(yaw), [0, 0, 1.0185]))
    h = _Harness(x_robot=x)
    targets = h.Tick()
    np.testing.assert_allclose(targets.R_WRoot.matrix(), RotationMatrix.MakeZRotation(yaw).matrix(), atol=1e-9)
    h.Move("left_hand", dp=(0.1, 0, 0))
    targets = h.Tick()
    expected = poses["left_hand"].translation() + 0.096 * np.array([math.cos(yaw), math.sin(yaw), 0.0])
    np.testing.assert_allclose(targets.X_W["left_hand"].translation(), expected, atol=1e-12)


def test_root_and_head_turn_with_the_feet():
    x, poses, R_WHead = _RobotState()
    h = _Harness(x_robot=x)
    h.Tick()
    turn = RotationMatrix.MakeZRotation(0.4)
    h.Move("right_foot", R=turn)
    h.Move("left_foot", R=turn)
    targets = h.Tick()
    np.testing.assert_allclose(targets.R_WRoot.matrix(), turn.matrix(), atol=1e-9)
    np.testing.assert_allclose(targets.R_WHead.matrix(), (turn @ R_WHead).matrix(), atol=1e-9)


def test_restart_relatches_from_the_measured_robot():
    x, poses, _ = _RobotState()
    h = _Harness(x_robot=x)
    h.Tick()
    h.Move("right_hand", dp=(0.1, 0.0, 0.0))
    assert not np.allclose(h.Tick().X_W["right_hand"].translation(), poses["right_hand"].translation())
    # The robot has moved elsewhere meanwhile; a restart takes its pose and the operator's as they are now.
    x2, poses2, _ = _RobotState(RigidTransform([0.3, 0.1, 1.0]), changes={"LARM_JOINT4": -1.0})
    h.SetRobot(x2)
    h.command = TablisCommand(restart_count=1)
    targets = h.Tick()
    assert targets.epoch == 2 and h.Status().latches == 2
    for name in END_EFFECTORS:
        _AssertPose(targets.X_W[name], poses2[name])
    h.Move("right_hand", dp=(0.0, 0.0, 0.05))
    targets = h.Tick(2)  # the same counter does not re-latch again
    assert targets.epoch == 2
    np.testing.assert_allclose(
        targets.X_W["right_hand"].translation(), poses2["right_hand"].translation() + [0, 0, 0.048], atol=1e-12
    )


def test_pause_holds_and_resume_continues_from_the_held_targets():
    x, poses, _ = _RobotState()
    # These moves happen in one tick: no jump filter.
    h = _Harness(TargetPoseGeneratorParams(max_jump=1.0), x_robot=x)
    h.Tick()
    h.command = TablisCommand(paused=True)
    h.Move("right_hand", dp=(0.3, 0.0, 0.0))
    targets = h.Tick(3)
    _AssertPose(targets.X_W["right_hand"], poses["right_hand"])
    assert h.Status().mode == "paused"
    h.command = TablisCommand(paused=False)
    _AssertPose(h.Tick().X_W["right_hand"], poses["right_hand"])
    h.Move("right_hand", dp=(0.0, 0.1, 0.0))
    np.testing.assert_allclose(
        h.Tick().X_W["right_hand"].translation(), poses["right_hand"].translation() + [0, 0.096, 0], atol=1e-12
    )


@pytest.mark.parametrize("bad", ["nan_position", "missing"])
def test_non_finite_operator_input_holds_the_last_targets(bad):
    x, poses, _ = _RobotState()
    h = _Harness(x_robot=x)
    h.Tick()
    h.Move("right_hand", dp=(0.05, 0.0, 0.0))
    good = h.Tick()
    if bad == "nan_position":
        h.X_C["left_hand"] = RigidTransform(h.X_C["left_hand"].rotation(), [np.nan, 0.0, 1.0])
    else:
        del h.X_C["left_foot"]
    h.Move("right_hand", dp=(0.05, 0.0, 0.0))
    held = h.Tick(2)
    assert h.Status().rejected_count == 2
    assert held.valid and held.epoch == good.epoch
    for name in END_EFFECTORS:
        _AssertPose(held.X_W[name], good.X_W[name])
    # Good input again: follows from the same anchors (no re-latch).
    h.X_C = _OperatorStart()
    recovered = h.Tick()
    _AssertPose(recovered.X_W["right_hand"], poses["right_hand"])
    assert recovered.epoch == good.epoch


def test_non_finite_measured_state_delays_the_latch():
    x, poses, _ = _RobotState()
    bad = x.copy()
    bad[10] = np.nan
    h = _Harness(x_robot=bad)
    targets = h.Tick(2)
    assert not targets.valid and h.Status().bad_state_count >= 2
    h.SetRobot(x)
    targets = h.Tick()
    assert targets.valid
    _AssertPose(targets.X_W["right_hand"], poses["right_hand"])


def test_zero_order_hold_between_ticks():
    x, poses, _ = _RobotState()
    h = _Harness(x_robot=x)
    h.Tick()
    h.Move("right_hand", dp=(0.1, 0, 0))
    h._Fix()
    # The output is state: changing the input does not change it before the next tick.
    _AssertPose(h.Targets().X_W["right_hand"], poses["right_hand"])
    targets = h.Tick()
    assert targets.X_W["right_hand"].translation()[0] > poses["right_hand"].translation()[0] + 0.09


def test_reset_moves_the_hand_targets_to_the_reset_pose_then_follows_from_there():
    x_bent, _, _ = _RobotState(changes={"RARM_JOINT3": -1.2, "LARM_JOINT3": -1.2})
    _, reset_poses, _ = _RobotState()
    params = TargetPoseGeneratorParams(reset_duration=0.5)
    h = _Harness(params, x_robot=x_bent)
    start = h.Tick()
    moved = start.X_W["right_hand"].translation() - reset_poses["right_hand"].translation()
    assert np.linalg.norm(moved) > 0.05
    h.command = TablisCommand(reset_count=1)
    half = h.Tick(25)
    assert h.Status().mode == "resetting pose"
    p_half = half.X_W["right_hand"].translation()
    assert 0.1 < np.linalg.norm(p_half - start.X_W["right_hand"].translation()) / np.linalg.norm(moved) < 0.9
    done = h.Tick(30)
    for name in END_EFFECTORS:
        np.testing.assert_allclose(done.X_W[name].translation(), reset_poses[name].translation(), atol=1e-9)
    assert h.Status().resets == 1
    # Afterwards the operator's displacement moves the targets from the reset pose.
    h.X_C["right_hand"] = RigidTransform(
        h.X_C["right_hand"].rotation(), h.X_C["right_hand"].translation() + [0.1, 0, 0]
    )
    after = h.Tick()
    np.testing.assert_allclose(
        after.X_W["right_hand"].translation() - reset_poses["right_hand"].translation(),
        [0.1 * params.hand_scale, 0, 0],
        atol=1e-9,
    )


def test_a_jump_is_held_then_rebased_without_moving_the_robot():
    x, poses, _ = _RobotState()
    params = TargetPoseGeneratorParams(jump_persist=0.05)
    h = _Harness(params, x_robot=x)
    h.Tick()
    h.Move("right_hand", dp=(1.0, 0.0, 0.0))  # a 1 m jump in one tick
    targets = h.Tick()
    _AssertPose(targets.X_W["right_hand"], poses["right_hand"])
    assert h.Status().jump_count == 1 and "jumped" in h.Status().mode
    # The operator stays there: after jump_persist control re-bases at the held targets.
    targets = h.Tick(6)
    _AssertPose(targets.X_W["right_hand"], poses["right_hand"])
    h.Move("right_hand", dp=(0.05, 0.0, 0.0))
    np.testing.assert_allclose(
        h.Tick().X_W["right_hand"].translation(), poses["right_hand"].translation() + [0.048, 0, 0], atol=1e-12
    )


def test_targets_far_outside_the_workspace_are_clamped_to_the_reach():
    x, poses, _ = _RobotState()
    params = TargetPoseGeneratorParams(max_jump=10.0, hand_reach=0.8)  # not the default
    h = _Harness(params, x_robot=x)
    h.Tick()
    h.Move("left_hand", dp=(5.0, 0.0, 0.0))
    targets = h.Tick()
    d = targets.X_W["left_hand"].translation() - poses["left_hand"].translation()
    np.testing.assert_allclose(d, [0.8, 0.0, 0.0], atol=1e-9)
    assert h.Status().clamped_count == 1
