import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from wbil.models.jaxon import (
    END_EFFECTOR_FRAMES,
    HAND_JOINT_NAMES,
    JOINT_NAMES,
    AddJaxon,
    MakeControllerPlant,
    ResetPosture,
    RobotJoints,
)
from wbil.systems.high_freq_pose_generator import (
    UPPER_BODY_JOINT_NAMES,
    HighFreqPoseGenerator,
    HighFreqPoseGeneratorParams,
)
from wbil.systems.messages import EndEffectorTargets, PoseSolution

HANDS = ("right_hand", "left_hand")
LEG_AND_BASE = [i for i, name in enumerate(JOINT_NAMES) if "LEG" in name]
UPPER = [JOINT_NAMES.index(name) for name in UPPER_BODY_JOINT_NAMES]
FINGERS = [JOINT_NAMES.index(name) for name in HAND_JOINT_NAMES]
X_WPELVIS = RigidTransform(RollPitchYaw(0.0, 0.1, 0.6), [1.0, -2.0, 0.95])


class _Robot:
    """Forward kinematics on the full robot plant, independent of the HFPG's private plant."""

    def __init__(self):
        self.plant, self.model = MakeControllerPlant()
        self.joints = RobotJoints(self.plant, self.model)
        self.context = self.plant.CreateDefaultContext()

    def Poses(self, q_joints, X_WPelvis):
        q = self.joints.SetJointPositions(self.joints.ResetPositions(X_WPelvis=X_WPelvis), q_joints)
        self.plant.SetPositions(self.context, q)
        poses = {h: self.plant.GetFrameByName(END_EFFECTOR_FRAMES[h]).CalcPoseInWorld(self.context) for h in HANDS}
        for foot in ("right_foot", "left_foot"):
            poses[foot] = self.plant.GetFrameByName(END_EFFECTOR_FRAMES[foot]).CalcPoseInWorld(self.context)
        R_WHead = self.plant.GetBodyByName("HEAD_LINK1").body_frame().CalcPoseInWorld(self.context).rotation()
        return poses, R_WHead


ROBOT = _Robot()


def _Reset():
    reset = ResetPosture()
    return np.array([reset[name] for name in JOINT_NAMES])


def _Opg(q=None, X_WPelvis=X_WPELVIS, **kwargs):
    q = _Reset() if q is None else q
    return PoseSolution(q=np.asarray(q, dtype=float), X_WPelvis=X_WPelvis, success=True, status="opg", **kwargs)


def _TargetsFrom(q_joints, X_WPelvis=X_WPELVIS, epoch=1):
    poses, R_WHead = ROBOT.Poses(q_joints, X_WPelvis)
    return EndEffectorTargets(X_W=poses, R_WHead=R_WHead, valid=True, epoch=epoch)


def _OtherPosture():
    """A reachable posture: trunk turned and bent, arms moved (within limits)."""
    q = _Reset()
    changes = {
        "CHEST_JOINT1": 0.2,
        "CHEST_JOINT2": -0.15,
        "RARM_JOINT1": -0.5,
        "RARM_JOINT4": -1.2,
        "RARM_JOINT6": 0.3,
        "LARM_JOINT1": -0.2,
        "LARM_JOINT3": 0.4,
        "LARM_JOINT4": -0.8,
    }
    for name, value in changes.items():
        q[JOINT_NAMES.index(name)] = value
    return q


class _Harness:
    def __init__(self, params=None, q_initial=None, fingers=None):
        self.dut = HighFreqPoseGenerator(params, q_initial=q_initial)
        self.context = self.dut.CreateDefaultContext()
        self.simulator = Simulator(self.dut, self.context)
        self.period = self.dut.params.period
        self.ticks = 0
        self.targets = EndEffectorTargets()
        self.opg = PoseSolution()
        self.fingers = fingers

    def Tick(self, n=1):
        self.dut.GetInputPort("targets").FixValue(self.context, self.targets)
        self.dut.GetInputPort("opg_solution").FixValue(self.context, self.opg)
        if self.fingers is not None:
            self.dut.GetInputPort("q_fingers_commanded").FixValue(self.context, self.fingers)
        if self.ticks == 0:
            self.simulator.Initialize()
        self.ticks += n
        self.simulator.AdvanceTo((self.ticks - 0.5) * self.period)
        return self.Command()

    def Command(self):
        return np.array(self.dut.GetOutputPort("q_command").Eval(self.context))

    def Status(self):
        return self.dut.GetOutputPort("status").Eval(self.context)


def _HandErrors(q_command, X_WPelvis, targets):
    poses, _ = ROBOT.Poses(q_command, X_WPelvis)
    position = [np.linalg.norm(poses[h].translation() - targets.X_W[h].translation()) for h in HANDS]
    rotation = [(targets.X_W[h].rotation().inverse() @ poses[h].rotation()).ToAngleAxis().angle() for h in HANDS]
    return np.array(position), np.array(rotation)


def test_ports():
    dut = HighFreqPoseGenerator()
    names = [dut.get_input_port(i).get_name() for i in range(dut.num_input_ports())]
    assert names == ["targets", "opg_solution", "q_fingers_commanded", "pelvis_reference"]
    assert dut.GetInputPort("pelvis_reference").size() == 7
    assert dut.GetInputPort("q_fingers_commanded").size() == 12
    assert [dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())] == ["q_command", "status"]
    # A vector port of the whole-body command, as the WholeBodyController and FootStepCommander take it.
    assert dut.GetOutputPort("q_command").size() == len(JOINT_NAMES) == 45


def test_initial_posture_before_an_opg_solution():
    q_initial = _Reset()
    q_initial[JOINT_NAMES.index("RARM_JOINT4")] = -1.0
    h = _Harness(q_initial=q_initial)
    np.testing.assert_array_equal(h.Command(), q_initial)  # before any tick
    h.targets = _TargetsFrom(_OtherPosture())
    np.testing.assert_array_equal(h.Tick(2), q_initial)
    status = h.Status()
    assert "waiting" in status.status and not status.held and status.failures == 0


def test_opg_posture_passes_through_before_valid_targets():
    h = _Harness()
    h.opg = _Opg(_OtherPosture())
    np.testing.assert_array_equal(h.Tick(), _OtherPosture())
    assert h.Status().success and "no valid targets" in h.Status().status


def test_reaches_a_reachable_target_with_legs_and_base_from_the_opg():
    q_opg = _Reset()
    q_opg[LEG_AND_BASE] += np.linspace(-0.05, 0.05, len(LEG_AND_BASE))  # legs as the OPG bent them
    h = _Harness()
    h.opg = _Opg(q_opg)
    h.targets = _TargetsFrom(_OtherPosture())
    q = h.Tick()
    status = h.Status()
    assert status.success and not status.held, status.status
    position, rotation = _HandErrors(q, X_WPELVIS, h.targets)
    assert position.max() < 0.005, position
    assert np.degrees(rotation.max()) < 2.0, rotation
    # Legs and floating base are exactly the OPG's; the upper body moved.
    np.testing.assert_array_equal(q[LEG_AND_BASE], q_opg[LEG_AND_BASE])
    np.testing.assert_array_equal(status.X_WPelvis.GetAsMatrix4(), X_WPELVIS.GetAsMatrix4())
    assert np.abs(q[UPPER] - q_opg[UPPER]).max() > 0.1
    assert status.solver == "SNOPT" and status.solve_ms > 0.0
    # Within the joint limits.
    lower, upper = ROBOT.joints.lower, ROBOT.joints.upper
    assert np.all(q >= lower - 1e-9) and np.all(q <= upper + 1e-9)


def test_follows_a_moving_target_over_ticks():
    h = _Harness()
    h.opg = _Opg()
    start, _ = ROBOT.Poses(_Reset(), X_WPELVIS)
    for k in range(1, 8):
        X_W = dict(start)
        X_W["right_hand"] = RigidTransform(
            start["right_hand"].rotation(), start["right_hand"].translation() + X_WPELVIS.rotation() @ [0.02 * k, 0, 0]
        )
        h.targets = EndEffectorTargets(X_W=X_W, R_WHead=ROBOT.Poses(_Reset(), X_WPELVIS)[1], valid=True, epoch=1)
        position, _ = _HandErrors(h.Tick(), X_WPELVIS, h.targets)
        assert position.max() < 0.005, (k, position)


def test_fingers_merged_from_the_command_port():
    fingers = np.linspace(0.1, 0.6, 12)
    h = _Harness(fingers=fingers)
    q_opg = _Reset()
    q_opg[FINGERS] = 0.05
    h.opg = _Opg(q_opg)
    h.targets = _TargetsFrom(_Reset())
    q = h.Tick()
    lower, upper = ROBOT.joints.lower[FINGERS], ROBOT.joints.upper[FINGERS]
    np.testing.assert_allclose(q[FINGERS], np.clip(fingers, lower, upper))
    assert not np.allclose(q[FINGERS], q_opg[FINGERS])
    # Non-finite finger commands keep the last fingers.
    h.fingers = np.full(12, np.nan)
    np.testing.assert_allclose(h.Tick()[FINGERS], np.clip(fingers, lower, upper))
    assert "finger" in h.Status().status


def test_fingers_are_the_opgs_when_the_port_is_unconnected():
    h = _Harness()
    q_opg = _Reset()
    q_opg[FINGERS] = np.clip(0.3, ROBOT.joints.lower[FINGERS], ROBOT.joints.upper[FINGERS])
    h.opg = _Opg(q_opg)
    h.targets = _TargetsFrom(_OtherPosture())
    np.testing.assert_array_equal(h.Tick()[FINGERS], q_opg[FINGERS])


def test_unreachable_target_gives_the_closest_posture():
    h = _Harness()
    h.opg = _Opg()
    targets = _TargetsFrom(_Reset())
    X = targets.X_W["right_hand"]
    far = X_WPELVIS.rotation() @ np.array([1.5, -0.3, 0.2])
    targets.X_W["right_hand"] = RigidTransform(X.rotation(), X.translation() + far)
    h.targets = targets
    q = h.Tick()
    status = h.Status()
    assert not status.held, status.status
    before, _ = _HandErrors(_Reset(), X_WPELVIS, targets)
    after, _ = _HandErrors(q, X_WPELVIS, targets)
    assert after[0] < before[0] - 0.2
    # The closest posture reaches out straight at the target: the hand lies on the
    # line from the shoulder to the target.
    ROBOT.Poses(q, X_WPELVIS)
    shoulder = ROBOT.plant.GetFrameByName("RARM_LINK1").CalcPoseInWorld(ROBOT.context).translation()
    hand = ROBOT.plant.GetFrameByName(END_EFFECTOR_FRAMES["right_hand"]).CalcPoseInWorld(ROBOT.context).translation()
    to_target, to_hand = targets.X_W["right_hand"].translation() - shoulder, hand - shoulder
    cos = to_target @ to_hand / np.linalg.norm(to_target) / np.linalg.norm(to_hand)
    assert np.degrees(np.arccos(min(cos, 1.0))) < 10.0
    # The other hand still tracks its (reachable) target.
    assert after[1] < 0.005


class _Collisions:
    """Signed distances between the full robot's own collision shapes (a plant with a
    SceneGraph, independent of the HFPG's private plant)."""

    def __init__(self):
        builder = DiagramBuilder()
        self.plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        model = AddJaxon(self.plant)
        self.plant.Finalize()
        self.joints = RobotJoints(self.plant, model)
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = self.plant.GetMyMutableContextFromRoot(self.context)

    def Distance(self, q_joints, arm_bodies, trunk_bodies):
        q = self.joints.SetJointPositions(self.joints.ResetPositions(X_WPelvis=X_WPELVIS), q_joints)
        self.plant.SetPositions(self.plant_context, q)
        query = self.plant.get_geometry_query_input_port().Eval(self.plant_context)
        ids = [
            [g for name in names for g in self.plant.GetCollisionGeometriesForBody(self.plant.GetBodyByName(name))]
            for names in (arm_bodies, trunk_bodies)
        ]
        return min(query.ComputeSignedDistancePairClosestPoints(a, b).distance for a in ids[0] for b in ids[1])


COLLISIONS = _Collisions()
RIGHT_ARM = ("RARM_LINK5", "RARM_LINK7", "RARM_HAND")
TRUNK = ("CHEST_LINK2", "CHEST_LINK1", "WAIST")


@pytest.mark.parametrize("keep_out", [True, False])
def test_a_target_inside_the_chest_keeps_the_arm_out(keep_out):
    """A hand target 10 cm in front of the chest's centre (a cloth pulled to the chest,
    cloth_wide seed 3) gives a posture whose forearm, wrist and palm stay the keep-out
    margin off the trunk's collision shapes; without the keep-out the hand goes into
    the chest."""
    params = HighFreqPoseGeneratorParams()
    if not keep_out:
        params = HighFreqPoseGeneratorParams(keep_out_arm_bodies=())
    h = _Harness(params)
    h.opg = _Opg()
    targets = _TargetsFrom(_Reset())
    ROBOT.Poses(_Reset(), X_WPELVIS)
    p_WChest = ROBOT.plant.GetBodyByName("CHEST_LINK2").EvalPoseInWorld(ROBOT.context).translation()
    inside = p_WChest + X_WPELVIS.rotation() @ np.array([0.10, -0.10, -0.09])
    targets.X_W["right_hand"] = RigidTransform(targets.X_W["right_hand"].rotation(), inside)
    h.targets = targets
    assert COLLISIONS.Distance(_Reset(), RIGHT_ARM, TRUNK) > 0.05
    q = h.Tick(3)
    assert not h.Status().held, h.Status().status
    distance = COLLISIONS.Distance(q, RIGHT_ARM, TRUNK)
    if keep_out:
        assert params.keep_out_margin - 0.002 < distance < params.keep_out_margin + 0.02
    else:
        assert distance < 0.0


def test_the_keep_out_is_solved_only_when_the_free_posture_enters_the_margin():
    """Each solve first drops the keep-out: with the arms far from the trunk its posture
    is the program's (the same as with the keep-out off) and no constrained solve runs;
    a target inside the chest runs it, and the posture keeps the margin."""
    with_keep_out = HighFreqPoseGenerator()
    without = HighFreqPoseGenerator(HighFreqPoseGeneratorParams(keep_out_arm_bodies=()))
    q_reset = _Reset()[UPPER]
    q_other = _OtherPosture()[UPPER]
    X_PHands = with_keep_out.HandPoses(q_other)
    R_PHead = RollPitchYaw(0.0, 0.3, 0.1).ToRotationMatrix()
    far = with_keep_out.SolveUpperBody(X_PHands, R_PHead, q_reset, q_reset)
    free = without.SolveUpperBody(X_PHands, R_PHead, q_reset, q_reset)
    assert far.usable and not far.keep_out_solved and not free.keep_out_solved
    np.testing.assert_allclose(far.q_upper, free.q_upper, atol=1e-9)
    assert COLLISIONS.Distance(_WithUpper(far.q_upper), RIGHT_ARM, TRUNK) > 0.05

    ROBOT.Poses(_Reset(), RigidTransform())
    p_PChest = ROBOT.plant.GetBodyByName("CHEST_LINK2").EvalPoseInWorld(ROBOT.context).translation()
    X_PHands[0] = RigidTransform(X_PHands[0].rotation(), p_PChest + [0.10, -0.10, -0.09])
    near = with_keep_out.SolveUpperBody(X_PHands, R_PHead, q_reset, q_reset)
    inside = without.SolveUpperBody(X_PHands, R_PHead, q_reset, q_reset)
    assert near.usable and near.keep_out_solved
    margin = HighFreqPoseGeneratorParams().keep_out_margin
    assert COLLISIONS.Distance(_WithUpper(near.q_upper), RIGHT_ARM, TRUNK) > margin - 0.002
    assert COLLISIONS.Distance(_WithUpper(inside.q_upper), RIGHT_ARM, TRUNK) < 0.0


def _WithUpper(q_upper):
    q = _Reset()
    q[UPPER] = q_upper
    return q


@pytest.mark.parametrize("bad", ["nan_target", "missing_target", "nan_opg"])
def test_non_finite_input_holds_the_last_good_command(bad):
    h = _Harness()
    h.opg = _Opg()
    h.targets = _TargetsFrom(_OtherPosture())
    good = h.Tick()
    assert h.Status().success
    if bad == "nan_target":
        X = h.targets.X_W["left_hand"]
        h.targets.X_W["left_hand"] = RigidTransform(X.rotation(), [np.nan, 0.0, 0.0])
    elif bad == "missing_target":
        del h.targets.X_W["right_hand"]
    else:
        q = _Reset()
        q[3] = np.nan
        h.opg = _Opg(q)
    np.testing.assert_array_equal(h.Tick(2), good)
    status = h.Status()
    assert status.held and not status.success and status.failures == 2
    assert "holding" in status.status and "not finite" in status.status
    np.testing.assert_array_equal(status.q, good)
    # Good input again: solves again.
    h.opg = _Opg()
    h.targets = _TargetsFrom(_OtherPosture())
    h.Tick()
    assert h.Status().success and not h.Status().held


def test_solver_error_holds_and_does_not_raise():
    h = _Harness()
    h.opg = _Opg()
    h.targets = _TargetsFrom(_OtherPosture())
    good = h.Tick()

    class _Broken:
        def Solve(self, *args):
            raise RuntimeError("solver exploded")

    h.dut._solver = _Broken()
    h.targets = _TargetsFrom(_Reset())
    np.testing.assert_array_equal(h.Tick(), good)
    status = h.Status()
    assert status.held and "IK failed" in status.status and "solver exploded" in status.status


def test_iteration_limit_uses_the_improved_iterate():
    h = _Harness(HighFreqPoseGeneratorParams(major_iterations_limit=2))
    h.opg = _Opg()
    h.targets = _TargetsFrom(_OtherPosture())
    q = h.Tick()
    status = h.Status()
    assert not status.held and not status.success and "iteration limit" in status.status
    before, _ = _HandErrors(_Reset(), X_WPELVIS, h.targets)
    after, _ = _HandErrors(q, X_WPELVIS, h.targets)
    assert np.all(after < before)


def test_warm_start_reaches_the_targets_in_fewer_iterations():
    """With a budget of three major iterations, the solve warm started from the last
    solution reaches targets that moved by a millimetre; a cold start from the nominal
    posture does not get there. (Iterations, not wall time: a timed test would be flaky.)"""
    dut = HighFreqPoseGenerator()
    q_nominal = _Reset()[UPPER]
    targets = _TargetsFrom(_OtherPosture(), X_WPelvis=RigidTransform())
    X_PHands = [targets.X_W[h] for h in HANDS]
    first = dut.SolveUpperBody(X_PHands, targets.R_WHead, q_nominal, q_nominal)
    assert first.success
    moved = [RigidTransform(X.rotation(), X.translation() + [0.001, 0.0, 0.0]) for X in X_PHands]
    budget = HighFreqPoseGenerator(HighFreqPoseGeneratorParams(major_iterations_limit=3))
    warm = budget.SolveUpperBody(moved, targets.R_WHead, q_nominal, first.q_upper)
    cold = budget.SolveUpperBody(moved, targets.R_WHead, q_nominal, q_nominal)
    assert warm.position_error.max() < 0.005
    assert cold.position_error.max() > 5 * warm.position_error.max()


def test_periodic_update_is_a_zero_order_hold():
    h = _Harness()
    h.opg = _Opg()
    h.targets = _TargetsFrom(_Reset())
    h.Tick()
    first = h.Command()
    # New targets between ticks do not change the output until the next update.
    h.targets = _TargetsFrom(_OtherPosture())
    h.dut.GetInputPort("targets").FixValue(h.context, h.targets)
    np.testing.assert_array_equal(h.Command(), first)
    h.simulator.AdvanceTo(h.context.get_time() + 0.4 * h.period)  # still before the next update
    np.testing.assert_array_equal(h.Command(), first)
    q = h.Tick()
    assert np.abs(q - first).max() > 0.1
    assert h.Status().time == pytest.approx((h.ticks - 1) * h.period)
    # The status describes the same command as the port.
    np.testing.assert_array_equal(h.Status().q, q)


def test_status_passes_the_opg_wrenches_and_contacts():
    h = _Harness()
    wrenches = {"left_foot": np.arange(6.0)}
    h.opg = _Opg(wrenches=wrenches, contact_links=("left_foot",))
    h.targets = _TargetsFrom(_Reset())
    h.Tick()
    status = h.Status()
    assert status.contact_links == ("left_foot",)
    np.testing.assert_array_equal(status.wrenches["left_foot"], np.arange(6.0))


def test_each_tick_warm_starts_from_the_last_solution_in_state():
    h = _Harness()
    guesses, solutions = [], []
    solve = h.dut.SolveUpperBody

    def Spy(X_PHands, R_PHead, q_nominal, q_guess):
        guesses.append(np.array(q_guess))
        result = solve(X_PHands, R_PHead, q_nominal, q_guess)
        solutions.append(result.q_upper)
        return result

    h.dut.SolveUpperBody = Spy
    h.opg = _Opg()
    h.targets = _TargetsFrom(_OtherPosture())
    h.Tick(3)
    # The first solve starts from the OPG's posture, the next ones from the solution before.
    np.testing.assert_array_equal(guesses[0], _Reset()[UPPER])
    for k in range(1, len(guesses)):
        np.testing.assert_array_equal(guesses[k], solutions[k - 1])
    assert len(guesses) >= 3


def test_a_new_opg_posture_is_blended_in_over_the_opg_period():
    """Legs and pelvis move from the previous OPG posture to the new one linearly over
    ``opg_blend_time`` (0.1 s = 3 ticks at 30 Hz), not in one jump."""
    h = _Harness()
    h.opg = _Opg(time=0.0)
    h.Tick()
    q_low = _Reset()
    knee = JOINT_NAMES.index("RLEG_JOINT3")
    q_low[knee] += 0.3
    X_low = RigidTransform(X_WPELVIS.rotation(), X_WPELVIS.translation() - [0.0, 0.0, 0.06])
    h.opg = _Opg(q_low, X_low, time=h.ticks * h.period)
    z0 = X_WPELVIS.translation()[2]
    fractions = []
    for _ in range(4):
        q = h.Tick()
        fractions.append((z0 - h.Status().X_WPelvis.translation()[2]) / 0.06)
        assert (q[knee] - _Reset()[knee]) / 0.3 == pytest.approx(fractions[-1], abs=1e-9)
    # The blend starts at the tick that first sees the new solution: 0, 1/3, 2/3, then there.
    np.testing.assert_allclose(fractions, [0.0, 1 / 3, 2 / 3, 1.0], atol=1e-6)


def test_a_new_opg_posture_with_the_same_time_stamp_is_still_blended_in():
    h = _Harness()
    h.opg = _Opg()
    h.Tick()
    knee = JOINT_NAMES.index("RLEG_JOINT3")
    q_new = _Reset()
    q_new[knee] += 0.3
    h.opg = _Opg(q_new)  # same (default) time stamp, new posture
    q = h.Tick(4)
    assert q[knee] == pytest.approx(q_new[knee])


def _PelvisVector(X: RigidTransform) -> np.ndarray:
    quaternion = X.rotation().ToQuaternion()
    return np.r_[quaternion.w(), quaternion.x(), quaternion.y(), quaternion.z(), X.translation()]


X_BALANCE = RigidTransform(RollPitchYaw(0.0, 0.1, 0.65), X_WPELVIS.translation() + [-0.04, 0.03, -0.02])


def test_arms_are_solved_from_the_balance_controllers_pelvis():
    """By default the hands reach their world targets from where the balance controller
    puts the pelvis (here 5 cm and 3 deg of yaw off the OPG's plan), not from the OPG's
    pelvis; the legs and the rest of the command stay the OPG's."""
    h = _Harness()
    h.opg = _Opg()
    h.targets = _TargetsFrom(_Reset())
    h.dut.GetInputPort("pelvis_reference").FixValue(h.context, _PelvisVector(X_BALANCE))
    q_command = h.Tick(2)
    position, rotation = _HandErrors(q_command, X_BALANCE, h.targets)
    assert position.max() < 0.005, position  # reached from the balance controller's pelvis
    assert rotation.max() < 0.05, rotation
    position_opg, _ = _HandErrors(q_command, X_WPELVIS, h.targets)
    assert position_opg.min() > 0.03  # and so off from the OPG's pelvis
    np.testing.assert_array_equal(q_command[LEG_AND_BASE], _Reset()[LEG_AND_BASE])


@pytest.mark.parametrize("reference", [None, np.full(7, np.nan), np.zeros(7)])
def test_without_a_usable_pelvis_reference_the_arms_use_the_opg_pelvis(reference):
    h = _Harness()
    h.opg = _Opg()
    h.targets = _TargetsFrom(_Reset())
    if reference is not None:
        h.dut.GetInputPort("pelvis_reference").FixValue(h.context, reference)
    q_command = h.Tick(2)
    position, _ = _HandErrors(q_command, X_WPELVIS, h.targets)
    assert position.max() < 0.005, position
    assert h.Status().failures == 0


def test_arms_pelvis_opg_ignores_the_reference():
    h = _Harness(HighFreqPoseGeneratorParams(arms_pelvis="opg"))
    h.opg = _Opg()
    h.targets = _TargetsFrom(_Reset())
    h.dut.GetInputPort("pelvis_reference").FixValue(h.context, _PelvisVector(X_BALANCE))
    position, _ = _HandErrors(h.Tick(2), X_WPELVIS, h.targets)
    assert position.max() < 0.005, position


def test_an_unknown_keep_out_body_is_refused():
    with pytest.raises(ValueError, match="keep-out body 'SPLEEN'"):
        HighFreqPoseGenerator(HighFreqPoseGeneratorParams(keep_out_trunk_bodies=("CHEST_LINK2", "SPLEEN")))


def test_an_unknown_arms_pelvis_is_refused():
    with pytest.raises(ValueError, match="arms_pelvis"):
        HighFreqPoseGenerator(HighFreqPoseGeneratorParams(arms_pelvis="measured"))
