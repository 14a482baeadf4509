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


def _Fixed(dut, q_command, x, mode, hand_load=0.0, foot_z=570.0):
    """Fixed inputs: the ankles read ``foot_z`` each; the wrists read the hand's own weight
    (2.2 kg) plus ``hand_load`` newtons pulling down, in their (turned) sensor frames."""
    context = dut.CreateDefaultContext()
    dut.GetInputPort("q_command").FixValue(context, q_command)
    dut.GetInputPort("contact_mode").FixValue(context, mode)
    dut.GetInputPort("state").FixValue(context, x)
    plant = dut._plant
    plant_context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(plant_context, x)
    for k, side in enumerate(("left", "right")):
        dut.GetInputPort(f"{side}_ankle_wrench_measured").FixValue(context, np.r_[0, 0, foot_z, 0, 0, 0])
        R_WS = dut._hand_bodies[k].EvalPoseInWorld(plant_context).rotation().matrix()
        f_W = np.array([0.0, 0.0, -(2.2 * 9.81 + hand_load)])
        dut.GetInputPort(f"{side}_wrist_wrench_measured").FixValue(context, np.r_[R_WS.T @ f_W, 0, 0, 0])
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


def _IkSetup(standing):
    from pydrake.math import RigidTransform, RotationMatrix

    joints, q0, x0 = standing
    dut = WholeBodyController(q0, x0)
    plant = dut._plant
    ik = plant.CreateDefaultContext()
    rng = np.random.default_rng(3)
    q = x0[: plant.num_positions()].copy()
    legs = joints.q_index[dut._leg_joints]
    q[legs] += rng.uniform(-0.1, 0.1, legs.size)
    # A tilted, shifted base so that no Jacobian column is trivially axis-aligned.
    base = joints.floating_q
    R = RotationMatrix.MakeXRotation(0.1) @ RotationMatrix.MakeYRotation(-0.05) @ RotationMatrix.MakeZRotation(0.2)
    q[base.start : base.start + 4] = R.ToQuaternion().wxyz()
    q[base.start + 4 : base.stop] += [0.02, -0.01, 0.03]
    targets = [RigidTransform(RotationMatrix.MakeZRotation(0.1), [0.0, 0.1, 0.0]), RigidTransform([0.05, -0.1, 0.02])]
    args = ([True, True], np.array([0.02, 0.0]), RotationMatrix.MakeZRotation(0.05), 1.0)
    return dut, plant, ik, q, targets, args


def test_ik_jacobian_matches_finite_differences_of_the_errors(standing):
    """Exact where the rotation errors vanish (the IK's rotation rows use the small-error
    form d log(R_t R^T) / d omega = -I); the position, COM and height rows at any error."""
    from pydrake.math import RigidTransform

    dut, plant, ik, q, targets, args = _IkSetup(standing)
    plant.SetPositions(ik, q)
    # Rotation targets at the current orientations, positions away from the current ones.
    targets = [
        RigidTransform(f.CalcPoseInWorld(ik).rotation(), target.translation())
        for f, target in zip(dut._feet, targets, strict=True)
    ]
    args = (args[0], args[1], dut._pelvis.EvalPoseInWorld(ik).rotation(), args[3])
    J, e, _ = dut._IkTerms(ik, targets, *args)
    rng = np.random.default_rng(0)
    eps = 1e-6
    for _ in range(5):
        dv = rng.normal(size=J.shape[1])
        plant.SetPositions(ik, dut._StepPositions(q, eps * dv))
        _, e_plus, _ = dut._IkTerms(ik, targets, *args)
        # e = target - current, so a step dv changes it by -J dv (to first order).
        np.testing.assert_allclose((e_plus - e) / eps, -J @ dv, atol=2e-4 * np.linalg.norm(dv))
    # Column by column, too (each base axis and each leg joint).
    for col in range(J.shape[1]):
        dv = np.zeros(J.shape[1])
        dv[col] = eps
        plant.SetPositions(ik, dut._StepPositions(q, dv))
        _, e_plus, _ = dut._IkTerms(ik, targets, *args)
        np.testing.assert_allclose((e_plus - e) / eps, -J[:, col], atol=2e-4)


def test_between_model_updates_the_legs_follow_the_ik_com_sensitivity(standing):
    """The 500 Hz ticks move the legs by ik_com_gain @ (c - c_last): that gain must be the
    derivative of the Gauss-Newton leg step with respect to the COM target."""
    dut, plant, ik, q, targets, (supports, c_target, R_pelvis, z) = _IkSetup(standing)
    plant.SetPositions(ik, q)
    p = dut.params

    def LegStep(c):
        J, e, w = dut._IkTerms(ik, targets, supports, c, R_pelvis, z)
        H = J.T @ (w[:, None] * J) + p.ik_damping * np.eye(J.shape[1])
        rhs = np.column_stack([J.T @ (w * e), J[12:14].T * p.com_weight])
        solution = np.linalg.solve(H, rhs)
        return solution[6:, 0], solution[6:, 1:3]

    step, gain = LegStep(c_target)
    delta = np.array([0.004, -0.003])
    step_moved, _ = LegStep(c_target + delta)
    np.testing.assert_allclose(step_moved - step, gain @ delta, atol=1e-9)
    assert np.linalg.norm(gain @ delta) > 1e-3  # the COM target does move the legs


def _PelvisReference(dut, context):
    from pydrake.common.eigen_geometry import Quaternion
    from pydrake.math import RigidTransform

    q = np.asarray(dut.GetOutputPort("pelvis_reference").Eval(context))
    assert abs(np.linalg.norm(q[:4]) - 1.0) < 1e-9
    return RigidTransform(Quaternion(q[:4]), q[4:])


def test_pelvis_reference_is_the_leg_ik_pelvis_standing_still(standing):
    """Standing on the reset posture, the pelvis the controller is putting the base at
    (its leg IK's) is the measured pelvis, to the IK's residual (millimetres)."""
    joints, q0, x0 = standing
    fsc = FootStepCommander(q_initial=q0)
    mode = fsc.get_output_port().Eval(fsc.CreateDefaultContext())
    dut = WholeBodyController(q0, x0)
    context = _Fixed(dut, q0, x0, mode)
    Simulator(dut, context).AdvanceTo(0.05)
    X = _PelvisReference(dut, context)
    plant_context = dut._plant.CreateDefaultContext()
    dut._plant.SetPositionsAndVelocities(plant_context, x0)
    X_measured = dut._pelvis.EvalPoseInWorld(plant_context)
    assert np.linalg.norm(X.translation() - X_measured.translation()) < 0.005
    assert (X.rotation().inverse() @ X_measured.rotation()).ToAngleAxis().angle() < 0.01


def test_the_pelvis_follows_a_commanded_squat_at_the_command_rate(standing):
    """The commanded pelvis height is followed at up to pelvis_command_rate (0.3 m/s,
    faster than a teleoperated squat): an 8 cm lower posture commanded at once is within
    5 mm 0.5 s later (the knee cap's 0.15 m/s limit, once applied to the whole height,
    left it 3.5 cm above after 0.3 s), and 0.1 s after the step it has not gone down
    faster than the rate."""
    from wbil.models.jaxon import RESET_PELVIS_HEIGHT

    joints, q0, x0 = standing
    fsc = FootStepCommander(q_initial=q0)
    mode = fsc.get_output_port().Eval(fsc.CreateDefaultContext())
    q_low = joints.FromDict(ResetPosture(RESET_PELVIS_HEIGHT - 0.08), default=q0)
    dut = WholeBodyController(q0, x0)
    context = _Fixed(dut, q_low, x0, mode)
    z0 = _PelvisReference(dut, context).translation()[2]
    simulator = Simulator(dut, context)
    simulator.AdvanceTo(0.1)
    assert z0 - _PelvisReference(dut, context).translation()[2] <= dut.params.pelvis_command_rate * 0.1 + 0.002
    simulator.AdvanceTo(0.5)
    drop = z0 - _PelvisReference(dut, context).translation()[2]
    assert drop == pytest.approx(0.08, abs=0.005)


def test_hand_lean_limited_clips_only_the_part_toward_the_hands():
    from wbil.systems.whole_body_controller import HandLeanLimited

    toward = np.array([0.4, 0.0])
    np.testing.assert_allclose(HandLeanLimited(np.array([0.05, 0.01]), toward, 0.02), [0.02, 0.01])
    np.testing.assert_allclose(HandLeanLimited(np.array([-0.05, 0.01]), toward, 0.02), [-0.05, 0.01])
    np.testing.assert_allclose(HandLeanLimited(np.array([0.015, -0.03]), toward, 0.02), [0.015, -0.03])
    diagonal = HandLeanLimited(np.array([0.06, 0.06]), np.array([1.0, 1.0]), 0.02)
    np.testing.assert_allclose(diagonal @ np.array([1.0, 1.0]) / np.sqrt(2.0), 0.02)
    np.testing.assert_allclose(HandLeanLimited(np.array([0.05, 0.0]), np.zeros(2), 0.02), [0.05, 0.0])


@pytest.mark.parametrize("hand_load", [-100.0, 100.0])
def test_hands_pushed_up_lean_the_robot_at_most_the_limit_and_a_carried_load_is_not_limited(standing, hand_load):
    """100 N per hand pushing the hands up (leaning on what they touch) or pulling them
    down (carrying), the hands ahead of the feet: after 1 s (the hand-force filter at 63 %)
    the COM overwrite leans toward the hands by at most hand_lean_limit, and moves away
    from them for the carried load exactly as without the limit."""
    from wbil.systems.whole_body_controller import WholeBodyControllerParams

    joints, q0, x0 = standing
    q = q0.copy()
    for arm in ("RARM", "LARM"):
        q[joints.index(f"{arm}_JOINT1")] = -1.0  # shoulders pitched forward: the hands ahead
    x = x0.copy()
    n = len(x0) // 2 + 1  # positions: the floating base's 7, the joints'
    x[:n] = joints.SetJointPositions(x0[:n], q)
    fsc = FootStepCommander(q_initial=q)
    mode = fsc.get_output_port().Eval(fsc.CreateDefaultContext())
    offsets = []
    for limit in (0.02, 1.0):
        dut = WholeBodyController(q, x, WholeBodyControllerParams(hand_lean_limit=limit))
        context = _Fixed(dut, q, x, mode, hand_load=hand_load)
        Simulator(dut, context).AdvanceTo(1.0)
        offsets.append(dut.GetOutputPort("status").Eval(context).com_offset_load.copy())
    limited, free = offsets
    if hand_load < 0:
        assert free[0] > 0.025  # unlimited, the robot would lean into the hands
        assert limited[0] == pytest.approx(0.02, abs=2e-3)
    else:
        assert free[0] < -0.02
        np.testing.assert_allclose(limited, free, atol=1e-9)


def _PushRightHand(dut, context, x, push_up):
    """The right wrist reads the hand's own weight and ``push_up`` newtons of the
    environment pushing the hand up (negative: a load pulling it down)."""
    plant = dut._plant
    plant_context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(plant_context, x)
    R_WS = dut._hand_bodies[1].EvalPoseInWorld(plant_context).rotation().matrix()
    f_W = np.array([0.0, 0.0, -2.2 * 9.81 + push_up])
    dut.GetInputPort("right_wrist_wrench_measured").FixValue(context, np.r_[R_WS.T @ f_W, 0, 0, 0])


def _RightHandHeight(dut, x, q):
    """The right hand frame's world position with the base and legs of ``x`` and the arms of ``q``."""
    plant, joints = dut._plant, dut.joints
    plant_context = plant.CreateDefaultContext()
    positions = x[: plant.num_positions()].copy()
    arms = [i for i, name in enumerate(joints.names) if "ARM" in name]
    positions[joints.q_index[arms]] = q[arms]
    plant.SetPositions(plant_context, positions)
    return dut._hands[1].CalcPoseInWorld(plant_context).translation()


def test_a_hand_pushed_up_past_the_press_limit_yields_upward_and_returns_when_the_push_ends(standing):
    """400 N pushing the right hand up, 250 N over the 150 N press limit: its yield grows at
    hand_press_yield_rate x 250 N = 0.25 m/s (the press filter starts at the first reading), and the
    commanded right arm lifts the hand by the yield, straight up; the left arm keeps its
    command exactly. With the push gone, the yield shrinks at 0.15 m/s to zero and the arm's
    target is the command again."""
    joints, q0, x0 = standing
    fsc = FootStepCommander(q_initial=q0)
    mode = fsc.get_output_port().Eval(fsc.CreateDefaultContext())
    dut = WholeBodyController(q0, x0)
    assert dut.params.hand_press_limit == 150.0
    context = _Fixed(dut, q0, x0, mode)
    _PushRightHand(dut, context, x0, 400.0)
    simulator = Simulator(dut, context)
    simulator.AdvanceTo(0.3)
    status = dut.GetOutputPort("status").Eval(context)
    assert status.hand_yield_m[0] == 0.0
    assert status.hand_yield_m[1] == pytest.approx(0.25 * 0.3, rel=0.05), status.hand_yield_m
    assert status.hand_press_n[1] == pytest.approx(400.0, abs=1.0)
    q_target = dut.GetOutputPort("desired_state").Eval(context)[: joints.num_joints]
    lift = _RightHandHeight(dut, x0, q_target) - _RightHandHeight(dut, x0, q0)
    assert lift[2] == pytest.approx(status.hand_yield_m[1], rel=0.1), lift
    assert np.hypot(lift[0], lift[1]) < 0.1 * lift[2], lift
    left = [i for i, name in enumerate(joints.names) if name.startswith("LARM_")]
    np.testing.assert_array_equal(q_target[left], q0[left])
    # The push ends: the yield returns to zero, the arm to its command.
    _PushRightHand(dut, context, x0, 0.0)
    simulator.AdvanceTo(1.5)
    status = dut.GetOutputPort("status").Eval(context)
    assert status.hand_yield_m == (0.0, 0.0)
    q_target = dut.GetOutputPort("desired_state").Eval(context)[: joints.num_joints]
    right = [i for i, name in enumerate(joints.names) if name.startswith("RARM_")]
    np.testing.assert_allclose(q_target[right], q0[right], atol=1e-12)


def test_the_feedforward_carries_a_held_load_whole_and_of_a_push_at_most_the_press_limit(standing):
    """The arm's feedforward torque for a push of 400 N is that of the 150 N limit (fed
    forward whole, the push would make the arm press back as hard as it is pushed); for a
    400 N load pulling the hand down it is the same with the limit as without one."""
    from wbil.systems.whole_body_controller import WholeBodyControllerParams

    joints, q0, x0 = standing
    fsc = FootStepCommander(q_initial=q0)
    mode = fsc.get_output_port().Eval(fsc.CreateDefaultContext())
    right = [i for i, name in enumerate(joints.names) if name.startswith("RARM_")]

    def ArmTorque(push_up, limit):
        dut = WholeBodyController(q0, x0, WholeBodyControllerParams(hand_press_limit=limit))
        context = _Fixed(dut, q0, x0, mode)
        _PushRightHand(dut, context, x0, push_up)
        Simulator(dut, context).AdvanceTo(1.5)
        return dut.GetOutputPort("actuation").Eval(context)[right]

    at_limit = ArmTorque(150.0, 150.0)
    np.testing.assert_allclose(ArmTorque(400.0, 150.0), at_limit, atol=1e-3)
    whole = ArmTorque(400.0, np.inf)
    assert np.max(np.abs(whole - at_limit)) > 10.0  # 250 N more through the arm's Jacobian
    np.testing.assert_array_equal(ArmTorque(-400.0, 150.0), ArmTorque(-400.0, np.inf))
