import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from wbil.models.jaxon import MakeControllerPlant, ResetPosture, RobotJoints
from wbil.systems.foot_step_commander import FootStepCommander
from wbil.systems.standing_controller import StandingController
from wbil.systems.whole_body_controller import WholeBodyController


@pytest.fixture(scope="module")
def standing():
    plant, model = MakeControllerPlant()
    joints = RobotJoints(plant, model)
    q0 = joints.FromDict(ResetPosture())
    x0 = np.concatenate([joints.ResetPositions(), np.zeros(plant.num_velocities())])
    return joints, q0, x0


def _Fixed(dut, q_command, x, mode, hand_z=-2.2 * 9.81, foot_z=570.0):
    context = dut.CreateDefaultContext()
    dut.GetInputPort("q_command").FixValue(context, q_command)
    dut.GetInputPort("contact_mode").FixValue(context, mode)
    dut.GetInputPort("state").FixValue(context, x)
    for side in ("left", "right"):
        dut.GetInputPort(f"{side}_ankle_wrench_measured").FixValue(context, np.r_[0, 0, foot_z, 0, 0, 0])
        dut.GetInputPort(f"{side}_wrist_wrench_measured").FixValue(context, np.r_[0, 0, hand_z, 0, 0, 0])
    return context


def test_standing_tick_holds_the_posture_and_balances_gravity(standing):
    joints, q0, x0 = standing
    fsc = FootStepCommander(q_initial=q0)
    mode = fsc.get_output_port().Eval(fsc.CreateDefaultContext())
    dut = WholeBodyController(q0, x0)
    context = _Fixed(dut, q0, x0, mode)
    Simulator(dut, context).AdvanceTo(0.0101)  # a few ticks
    status = dut.GetOutputPort("status").Eval(context)
    assert not status.command_rejected and status.qp_success and not status.fell
    q_target = dut.GetOutputPort("desired_state").Eval(context)[:45]
    # Nothing to correct but the small ZMP integral (the fixed ankle readings put the ZMP
    # at the ankles, 3.7 cm behind the COM): the targets stay at the command.
    assert np.max(np.abs(q_target - q0)) < 0.01
    # The feedforward balances gravity with the feet: it matches the static solution.
    u = dut.GetOutputPort("actuation").Eval(context)
    u_static, _ = StandingController(q0).StaticFeedforward(x0)
    legs = [joints.index(n) for n in joints.names if "LEG" in n]
    assert np.max(np.abs(u[legs] - u_static[legs])) < 0.05 * np.max(np.abs(u_static[legs])) + 1.0
    np.testing.assert_allclose(dut.GetOutputPort("support_state").Eval(context), [1, 1])


def test_non_finite_command_is_rejected_and_the_last_good_one_held(standing):
    joints, q0, x0 = standing
    fsc = FootStepCommander(q_initial=q0)
    mode = fsc.get_output_port().Eval(fsc.CreateDefaultContext())
    dut = WholeBodyController(q0, x0)
    bad = q0.copy()
    bad[20] = np.nan
    context = _Fixed(dut, bad, x0, mode)
    Simulator(dut, context).AdvanceTo(0.0061)
    status = dut.GetOutputPort("status").Eval(context)
    assert status.command_rejected and status.rejected_count >= 3
    q_target = dut.GetOutputPort("desired_state").Eval(context)[:45]
    assert np.all(np.isfinite(q_target))
    assert np.max(np.abs(q_target - q0)) < 0.01


def test_commands_are_clamped_to_joint_limits(standing):
    joints, q0, x0 = standing
    fsc = FootStepCommander(q_initial=q0)
    mode = fsc.get_output_port().Eval(fsc.CreateDefaultContext())
    dut = WholeBodyController(q0, x0)
    far = q0.copy()
    elbow = joints.index("RARM_JOINT4")
    far[elbow] = -10.0  # far past the -125.5 deg limit
    context = _Fixed(dut, far, x0, mode)
    Simulator(dut, context).AdvanceTo(0.5)  # rate-limited at 4 rad/s
    q_target = dut.GetOutputPort("desired_state").Eval(context)[:45]
    assert q_target[elbow] >= joints.lower[elbow]
    assert q_target[elbow] == pytest.approx(joints.lower[elbow] + dut.params.joint_limit_margin)
    assert dut.GetOutputPort("status").Eval(context).clamped_joints == 1
