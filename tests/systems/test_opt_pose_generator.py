"""OptPoseGenerator: physics of its solutions, torque minimization, root height, link
distance, failure handling, both NLP solvers, and the system in a context."""

import copy

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from wbil.models.jaxon import RESET_PELVIS_HEIGHT, MakeControllerPlant, ResetPosture, RobotJoints
from wbil.systems.messages import LEFT_SUPPORT, ContactMode, EndEffectorTargets, PoseSolution
from wbil.systems.opt_pose_generator import OptPoseGenerator, OptPoseGeneratorParams
from wbil.systems.support_polygon import SOLE_X, SOLE_Y

# 16 kg box: 80 N down on each hand (applied to the robot), [torque; force] per hand.
BOX_WRENCHES = np.r_[0, 0, 0, 0, 0, -80.0, 0, 0, 0, 0, 0, -80.0]
BOX_HANDLES = np.array([0.2, 0.0, -0.1])  # hands in front at the handles, from the reset pose
SQUAT = np.array([0.3, 0.0, -0.4])  # the box-lift approach: 30 cm forward, 40 cm down
KNEES = [3, 9]  # RLEG_JOINT3, LLEG_JOINT3 in wbil order


def Moved(opg, **offsets):
    """The initial posture's targets with links moved by world offsets (m)."""
    targets = opg.TargetsFromSolution()
    for name, offset in offsets.items():
        X = targets.X_W[name]
        targets.X_W[name] = RigidTransform(X.rotation(), X.translation() + np.asarray(offset, dtype=float))
    return targets


def Approach(opg, hands_offset, ticks=20, hand_wrenches=None, mode=None, finish=100, start=None):
    """Stream the hand targets from the reset pose to the offset (3 QPs a tick), then solve on."""
    solution = start or opg.InitialSolution()
    for k in range(1, ticks + 1):
        offset = np.asarray(hands_offset) * k / ticks
        solution = opg.Solve(
            Moved(opg, right_hand=offset, left_hand=offset), mode, hand_wrenches, solution, iterations=3
        )
    targets = Moved(opg, right_hand=hands_offset, left_hand=hands_offset)
    return opg.Solve(targets, mode, hand_wrenches, solution, iterations=finish), targets


def HandError(opg, solution, targets) -> float:
    x = opg.ToConfiguration(solution)
    return max(
        np.linalg.norm(x.Pose(h).translation() - targets.X_W[h].translation()) for h in ("right_hand", "left_hand")
    )


def FootForceAndCop(opg, x, foot, wrench):
    """The force in the foot frame and the centre of pressure on the sole (foot frame xy)."""
    R = x.Pose(foot).rotation().matrix()
    n, f = R.T @ wrench[:3], R.T @ wrench[3:]
    h = opg.params.sole_depth  # the sole plane lies h below the foot frame
    return f, np.array([-(n[1] + h * f[0]) / f[2], (n[0] - h * f[1]) / f[2]])


@pytest.fixture(scope="module")
def opg():
    return OptPoseGenerator()


@pytest.fixture(scope="module")
def box_lift(opg):
    solution, targets = Approach(opg, BOX_HANDLES, hand_wrenches=BOX_WRENCHES)
    assert solution.success, solution.status
    return solution, targets


def test_physics_of_a_box_lift_solution(opg, box_lift):
    """The torques implied by (theta, w) are the plant's static inverse dynamics with the
    wrenches applied; the wrenches carry M g; each foot's CoP lies in its sole; friction holds."""
    from pydrake.multibody.math import SpatialForce
    from pydrake.multibody.tree import MultibodyForces

    solution, _ = box_lift
    x = opg.ToConfiguration(solution)
    plant = opg.model.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, x.q)
    forces = MultibodyForces(plant)
    plant.CalcForceElementsContribution(context, forces)
    for name, w in solution.wrenches.items():
        frame = opg.model.frames[name]
        R_WB = frame.body().EvalPoseInWorld(context).rotation()
        p_BQ_W = R_WB @ frame.GetFixedPoseInBodyFrame().translation()
        frame.body().AddInForce(context, p_BQ_W, SpatialForce(w[:3], w[3:]), plant.world_frame(), forces)
    tau_id = plant.CalcInverseDynamics(context, np.zeros(plant.num_velocities()), forces)
    joints = opg.model.joints
    tau_plant = tau_id[joints.v_index[: joints.num_body_joints]]
    tau_opg = opg.JointTorques(solution)
    assert np.linalg.norm(tau_opg - tau_plant) <= 1e-6 * np.linalg.norm(tau_plant)
    # The floating base needs nothing: the wrenches balance gravity (and the box).
    mass = plant.CalcTotalMass(context)
    assert 110.0 < mass < 120.0
    weight = mass * 9.81
    assert np.max(np.abs(tau_id[joints.floating_v])) < 1e-4 * weight
    total = sum(w[3:] for w in solution.wrenches.values())
    np.testing.assert_allclose(total, [0.0, 0.0, weight], atol=1e-4 * weight)
    feet_force = sum(w[3:] for name, w in solution.wrenches.items() if name.endswith("foot"))
    np.testing.assert_allclose(feet_force[2], weight + 160.0, atol=1e-3 * weight)
    for foot in ("right_foot", "left_foot"):
        f, cop = FootForceAndCop(opg, x, foot, solution.wrenches[foot])
        print(f"{foot}: f = {np.round(f, 1)} N, centre of pressure {np.round(cop * 100, 1)} cm")
        assert f[2] > 0.0
        assert SOLE_X[0] <= cop[0] <= SOLE_X[1] and SOLE_Y[0] <= cop[1] <= SOLE_Y[1]
        assert max(abs(f[0]), abs(f[1])) <= opg.params.friction * f[2] + 1e-6
    # The hands exert their references exactly (eq:tgt-wrench).
    np.testing.assert_allclose(solution.wrenches["right_hand"], BOX_WRENCHES[:6])
    np.testing.assert_allclose(solution.wrenches["left_hand"], BOX_WRENCHES[6:])


def test_torque_minimization_beats_plain_ik(opg, box_lift):
    solution, targets = box_lift
    ik = OptPoseGenerator(OptPoseGeneratorParams(kinematics_only=True))
    ik_solution = ik.Solve(targets, None, BOX_WRENCHES, iterations=60)
    assert ik_solution.success, ik_solution.status
    tau_opg = opg.JointTorques(solution)
    tau_ik = ik.JointTorques(ik_solution)
    ratio = float(tau_opg @ tau_opg / (tau_ik @ tau_ik))
    errors = HandError(opg, solution, targets) * 100, HandError(ik, ik_solution, targets) * 100
    print(
        f"sum tau^2: OPG {tau_opg @ tau_opg:.0f}, plain IK {tau_ik @ tau_ik:.0f} (N m)^2, ratio {ratio:.3f}; "
        f"hand errors OPG {errors[0]:.2f} cm, IK {errors[1]:.2f} cm"
    )
    assert ratio < 0.8
    assert HandError(opg, solution, targets) < 0.01
    assert HandError(ik, ik_solution, targets) < 0.01
    # Plain IK still reports a statically consistent wrench split for its posture.
    total = sum(w[3:] for w in ik_solution.wrenches.values())
    assert abs(total[2] - opg.model.weight) < 1.0


def test_lowering_the_hands_40_cm_bends_the_knees(opg):
    solution, targets = Approach(opg, [0.0, 0.0, -0.4])
    assert solution.success, solution.status
    drop = RESET_PELVIS_HEIGHT - solution.X_WPelvis.translation()[2]
    knees = solution.q[KNEES] - opg.InitialSolution().q[KNEES]
    print(f"hands 40 cm down: pelvis drop {drop * 100:.1f} cm, knees +{np.degrees(knees).round(0)} deg")
    assert drop > 0.10
    assert np.all(knees > 0.3)
    assert HandError(opg, solution, targets) < 0.01
    x = opg.ToConfiguration(solution)
    hands_z = min(x.Pose(h).translation()[2] for h in ("right_hand", "left_hand"))
    assert solution.X_WPelvis.translation()[2] + opg.params.root_height_offset <= hands_z + 1e-3


def test_root_height_constraint_binds(opg):
    """With a tighter offset the pelvis sits exactly at min(hand z) - p_offset (eq:root-link)."""
    tight = OptPoseGenerator(OptPoseGeneratorParams(root_height_offset=-0.15))
    solution, _ = Approach(tight, [0.0, 0.0, -0.4])
    x = tight.ToConfiguration(solution)
    hands_z = min(x.Pose(h).translation()[2] for h in ("right_hand", "left_hand"))
    pelvis_z = solution.X_WPelvis.translation()[2]
    print(f"offset -0.15: pelvis z {pelvis_z:.3f}, lower hand z {hands_z:.3f}")
    assert abs(pelvis_z - (hands_z + 0.15)) < 1e-3
    assert pelvis_z < 0.62


def test_a_hand_target_through_the_torso_stops_at_the_margin():
    # The operator holds the trunk (root and head orientation weighted up), so the chest
    # cannot simply turn out of the way of a hand target at its centre.
    upright = dict(root_orientation_weight=100.0, head_orientation_weight=100.0)
    opg = OptPoseGenerator(OptPoseGeneratorParams(**upright))
    targets = opg.TargetsFromSolution()
    X = targets.X_W["right_hand"]
    targets.X_W["right_hand"] = RigidTransform(X.rotation(), [0.0, -0.05, 1.30])  # the chest's centre
    solution = opg.Solve(targets, iterations=150)
    assert solution.success, solution.status
    distances = opg.problem.link_distance.compute_value(opg.ToConfiguration(solution))
    margin = opg.params.link_distance_margin
    # Without the constraint the same target drives the hand into the chest.
    free = OptPoseGenerator(OptPoseGeneratorParams(link_distance_pairs=[], **upright))
    through = free.Solve(targets, iterations=150)
    inside = opg.problem.link_distance.compute_value(opg.ToConfiguration(through))
    print(
        f"hand target in the chest: closest link distance {distances.min() * 1000:.1f} mm with the constraint "
        f"(margin {margin * 1000:.0f} mm), {inside.min() * 1000:.1f} mm without"
    )
    assert margin - 5e-4 <= distances.min() <= margin + 2e-3
    assert inside.min() < 0.0


def test_unreachable_target_gives_the_closest_balanced_posture(opg):
    solution, _ = Approach(opg, [0.0, 0.0, 0.0], ticks=1, finish=1)
    far = Moved(opg, right_hand=[3.0, 0.0, 0.0])
    for _ in range(10):
        solution = opg.Solve(far, warm_start=solution, iterations=10)
    assert solution.success and not solution.held, solution.status
    x = opg.ToConfiguration(solution)
    reach = x.Pose("right_hand").translation()[0]
    print(f"3 m target: hand reaches x = {reach:.2f} m; {solution.status}")
    assert reach > 0.8
    for foot in ("right_foot", "left_foot"):  # the feet do not slide to reach further
        assert np.linalg.norm(x.Pose(foot).translation() - far.X_W[foot].translation()) < 1e-4
    assert abs(sum(w[5] for w in solution.wrenches.values()) - opg.model.weight) < 0.1


def test_non_finite_targets_hold_the_last_solution(opg, box_lift):
    good, targets = box_lift
    bad = copy.deepcopy(targets)
    X = bad.X_W["left_hand"]
    bad.X_W["left_hand"] = RigidTransform(X.rotation(), [np.nan, 0.0, 1.0])
    held = opg.Solve(bad, None, BOX_WRENCHES, good)
    assert held.held and not held.success
    assert "non-finite" in held.status and held.failures == good.failures + 1
    np.testing.assert_array_equal(held.q, good.q)
    again = opg.Solve(targets, None, np.full(12, np.nan), held)
    assert again.held and again.failures == good.failures + 2 and "hand wrench" in again.status
    recovered = opg.Solve(targets, None, BOX_WRENCHES, again)
    assert recovered.success and not recovered.held and recovered.failures == good.failures + 2


def test_single_support_carries_the_robot_on_the_left_foot(opg):
    mode = ContactMode(mode=LEFT_SUPPORT)
    solution = opg.InitialSolution()
    for k in range(1, 11):
        targets = Moved(opg, right_foot=[0.0, 0.0, 0.01 * k])
        solution = opg.Solve(targets, mode, None, solution, iterations=3)
    solution = opg.Solve(targets, mode, None, solution, iterations=100)
    assert solution.success, solution.status
    assert set(solution.wrenches) == {"left_foot"} and solution.contact_links == ("left_foot",)
    x = opg.ToConfiguration(solution)
    assert abs(x.Pose("right_foot").translation()[2] - targets.X_W["right_foot"].translation()[2]) < 1e-3
    f, cop = FootForceAndCop(opg, x, "left_foot", solution.wrenches["left_foot"])
    assert abs(f[2] - opg.model.weight) < 0.1
    assert SOLE_X[0] <= cop[0] <= SOLE_X[1] and SOLE_Y[0] <= cop[1] <= SOLE_Y[1]
    com = x.Com()
    assert abs(com[1] - x.Pose("left_foot").translation()[1]) < SOLE_Y[1]


def test_on_one_foot_the_com_goes_where_the_balance_controller_rests_it(opg):
    """On one foot the COM target is the WholeBodyController's rest point (its
    com_offset_x ahead of the stance sole's centre), held closely, also with the
    hands reaching forward (torque minimization alone put it 4-7 cm off)."""
    from wbil.systems.whole_body_controller import WholeBodyControllerParams

    assert opg.params.single_support_com_offset_x == WholeBodyControllerParams().com_offset_x
    mode = ContactMode(mode=LEFT_SUPPORT)
    solution = opg.InitialSolution()
    for k in range(1, 11):
        targets = Moved(opg, right_foot=[0.0, 0.0, 0.01 * k], right_hand=[0.02 * k, 0, 0], left_hand=[0.02 * k, 0, 0])
        solution = opg.Solve(targets, mode, None, solution, iterations=3)
    solution = opg.Solve(targets, mode, None, solution, iterations=100)
    assert solution.success, solution.status
    x = opg.ToConfiguration(solution)
    X_foot = x.Pose("left_foot")
    rest = (X_foot @ np.array([np.mean(SOLE_X) + opg.params.single_support_com_offset_x, np.mean(SOLE_Y), 0.0]))[:2]
    assert np.linalg.norm(x.Com()[:2] - rest) < 0.005
    assert HandError(opg, solution, targets) < 0.01


@pytest.mark.parametrize("solver", ["snopt", "ipopt"])
@pytest.mark.parametrize("posture", ["standing", "box_lift", "squat"])
def test_nlp_solvers_converge(opg, solver, posture):
    """Warm started one tick away (as at 10 Hz), SNOPT and IPOPT reach the SQP's optimum."""
    offset = {"standing": np.zeros(3), "box_lift": BOX_HANDLES, "squat": SQUAT}[posture]
    wrenches = BOX_WRENCHES if posture == "box_lift" else None
    reference, targets = Approach(opg, offset, hand_wrenches=wrenches, finish=150)
    previous = opg.Solve(
        Moved(opg, right_hand=offset - [0.01, 0, -0.01], left_hand=offset - [0.01, 0, -0.01]),
        None,
        wrenches,
        reference,
        iterations=30,
    )
    nlp = OptPoseGenerator(OptPoseGeneratorParams(backend="nlp", nlp_solver=solver))
    solution = nlp.Solve(targets, None, wrenches, previous)
    print(f"{solver} {posture}: {solution.solve_ms:.0f} ms, {solution.status}")
    assert solution.success, solution.status
    objective = nlp.problem.Objective(nlp.ToConfiguration(solution))
    expected = opg.problem.Objective(opg.ToConfiguration(reference))
    assert objective <= expected * (1 + 1e-3) + 1e-6
    assert HandError(nlp, solution, targets) < 0.01
    assert abs(sum(w[5] for w in solution.wrenches.values()) - nlp.model.weight) < 1e-3 * nlp.model.weight


def test_sqp_reaches_the_snopt_optimum_within_a_few_ticks(opg, box_lift):
    """From the SNOPT optimum of the previous target (1 cm away), five 10 Hz ticks of one QP."""
    solution, targets = box_lift
    nlp = OptPoseGenerator(OptPoseGeneratorParams(backend="nlp"))
    before = Moved(opg, right_hand=BOX_HANDLES - [0, 0, 0.01], left_hand=BOX_HANDLES - [0, 0, 0.01])
    start = nlp.Solve(before, None, BOX_WRENCHES, solution)
    optimum = nlp.Solve(targets, None, BOX_WRENCHES, start)
    assert start.success and optimum.success
    tick = start
    for _ in range(5):
        tick = opg.Solve(targets, None, BOX_WRENCHES, tick)
    best = nlp.problem.Objective(nlp.ToConfiguration(optimum))
    reached = opg.problem.Objective(opg.ToConfiguration(tick))
    print(f"SNOPT objective {best:.5f}, SQP after 5 ticks {reached:.5f}")
    assert reached <= best * (1 + 5e-3)


def test_initial_posture_before_valid_targets(opg):
    initial = opg.InitialSolution()
    plant, model = MakeControllerPlant()
    joints = RobotJoints(plant, model)
    np.testing.assert_allclose(initial.q, joints.FromDict(ResetPosture()))
    np.testing.assert_allclose(initial.X_WPelvis.translation(), [0, 0, RESET_PELVIS_HEIGHT])
    x = opg.ToConfiguration(initial)
    for foot in ("right_foot", "left_foot"):
        X = x.Pose(foot)
        # The soles (sole_depth below the foot frame) lie flat on z = 0.
        assert abs(X.translation()[2] - opg.params.sole_depth) < 1e-9
        np.testing.assert_allclose(X.rotation().matrix(), np.eye(3), atol=1e-9)
    waiting = opg.Solve(EndEffectorTargets())  # not valid yet
    assert not waiting.success and "waiting" in waiting.status
    np.testing.assert_array_equal(waiting.q, initial.q)


def test_system_periodic_update_in_a_context():
    dut = OptPoseGenerator(OptPoseGeneratorParams(period=0.1))
    assert [dut.get_input_port(i).get_name() for i in range(dut.num_input_ports())] == [
        "targets",
        "contact_mode",
        "hand_wrench_reference",
        "q_fingers",
    ]
    context = dut.CreateDefaultContext()
    output = dut.GetOutputPort("pose_solution")
    before = output.Eval(context)
    assert isinstance(before, PoseSolution) and "waiting" in before.status
    targets = Moved(dut, right_hand=[0.05, 0.0, -0.05], left_hand=[0.05, 0.0, -0.05])
    dut.GetInputPort("targets").FixValue(context, targets)
    dut.GetInputPort("contact_mode").FixValue(context, ContactMode())
    dut.GetInputPort("hand_wrench_reference").FixValue(context, BOX_WRENCHES)
    fingers = np.full(12, 0.3)
    dut.GetInputPort("q_fingers").FixValue(context, fingers)
    simulator = Simulator(dut, context)
    simulator.AdvanceTo(0.05)  # the tick at t = 0
    first = output.Eval(context)
    assert first.success and not first.held, first.status
    assert set(first.wrenches) == {"right_foot", "left_foot", "right_hand", "left_hand"}
    np.testing.assert_allclose(first.q[33:], fingers)
    simulator.AdvanceTo(0.95)  # ticks at 0.0, 0.1, ..., 0.9
    after = output.Eval(context)
    assert after.success and abs(after.time - 0.9) < 1e-9 and after.solve_ms > 0.0
    assert HandError(dut, after, targets) < HandError(dut, first, targets) + 1e-6
    assert HandError(dut, after, targets) < 0.01
    # A non-finite target: the output holds the last good posture and says so.
    bad = copy.deepcopy(targets)
    bad.X_W["right_hand"] = RigidTransform(bad.X_W["right_hand"].rotation(), [np.inf, 0, 0])
    dut.GetInputPort("targets").FixValue(context, bad)
    simulator.AdvanceTo(1.05)
    held = output.Eval(context)
    assert held.held and held.failures == after.failures + 1 and "non-finite" in held.status
    np.testing.assert_array_equal(held.q, after.q)


def test_balance_as_the_papers_weighted_task(opg):
    """With balance_constraint False, eq:force1 / eq:moment2 are a weighted task (as in the
    paper); the heavy weight still balances the robot to a fraction of a newton."""
    weighted = OptPoseGenerator(OptPoseGeneratorParams(balance_constraint=False))
    solution = weighted.Solve(Moved(weighted, right_hand=[0.1, 0.0, -0.1], left_hand=[0.1, 0.0, -0.1]), iterations=80)
    assert solution.success, solution.status
    residual = weighted.ToConfiguration(solution).GeneralizedForce()[:6]
    print(f"weighted balance: residual force {np.round(residual[3:], 3)} N, moment {np.round(residual[:3], 3)} N m")
    assert np.all(np.abs(residual[3:]) < 2e-3 * weighted.model.weight)
