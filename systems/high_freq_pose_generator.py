r"""The High Frequency Pose Generator (HFPG): the upper body re-solved to the latest hand targets.

Paper, "High Freq Pose Gen": from the hand targets of the upper level and the
whole-body joint angles of the OPG, the HFPG solves the inverse kinematics of
the upper body and corrects its joint angles, at about 30 Hz, so that the hands
follow the operator closely in manipulation even though the torque-optimizing
OPG runs at 5-10 Hz. Its joints are the trunk and both arms; the legs and the
root link's pose are the OPG's as they are, and only the upper-body angles are
corrected slightly. The TABLIS interface's finger angles are merged in here.

Each tick solves, with Drake's ``InverseKinematics`` over the upper-body joints
:math:`q_u` (CHEST 0-2, HEAD 0-1, RARM 0-7, LARM 0-7) and SNOPT,

.. math::

    \min_{q_u \in [q_{lo}, q_{hi}]} \;
    \sum_{h \in \{R, L\}} w_p \lVert p_{Ph}(q_u) - p_{Ph}^* \rVert^2
      + w_R (1 - \cos\theta_h(q_u))
    \; + \; w_{head} (1 - \cos\theta_{head}(q_u))
    \; + \; w_q \lVert q_u - q_{u,opg} \rVert^2

where :math:`\theta` is the angle between a frame's orientation and its target.
The targets are expressed in the pelvis frame P, :math:`X_{Ph}^* = X_{WP,opg}^{-1}
X_{Wh}^*`, because with the pelvis pose fixed by the OPG the trunk and arm
kinematics relative to the pelvis do not depend on the legs. The solve runs on a
private plant with the pelvis (WAIST) welded to the world and the legs and
fingers welded, so it has only the 21 upper-body positions. Costs rather than
hard constraints make an unreachable target give the closest posture instead of
a failure; the small posture term keeps the solution near the OPG's (the paper's
"slightly corrected") and picks one among redundant arm postures. The solve is
warm started from the last solution kept in state.

Speed (about 1 ms a solve, ``python -m wbil.diagrams.bench_hfpg``): the program
is built once; the targets are the poses of frames fixed in P, which are
parameters of the IK's context, and each tick changes only them and the posture
cost's coefficients. The weights are scaled so that the hand terms' curvature is
about one, which suits SNOPT's initial quasi-Newton Hessian. An iteration-limited
solve still yields a posture within the limits that is better than the warm
start; it is used, and ``status`` says so.

**Keep-out.** The arms must not enter the trunk: the HFPG tracks its targets closely,
and a target inside the body (an operator pulling a cloth toward the chest) drove the
hand and wrist into the chest with up to 2 kN, which pushed the robot back on sliding
feet until it fell (cloth_wide seeds 3 and 32, docs/teleop.md). So the IK also keeps
the forearm, wrist and hand ``keep_out_margin`` away from the trunk: Drake's
MinimumDistanceLowerBoundConstraint over the private plant's SceneGraph, on which only
the pairs ``keep_out_arm_bodies`` x ``keep_out_trunk_bodies`` count. Their shapes are
the robot model's own collision shapes (what the simulation collides), plus a capsule
around each palm and its fingers (the OPG's hand capsule; the private plant's fingers
are welded open). A target inside the keep-out then gives the closest posture outside
it. The thighs are not among them: the private plant's legs are welded at zero, not at
the OPG's leg posture. The distance query is the costly part of a solve (it doubled the
HFPG's solve time), so each tick first solves without it; only when that posture brings
a pair closer than the margin is the program with the constraint solved, from the same
warm start. (Where the posture without it keeps every pair at least the margin apart,
the constraint is satisfied there, so it is also the constrained optimum.)

The HFPG has no pause of its own: while control is paused the
TargetPoseGenerator holds its targets, so the command holds too.

The output joint command is the OPG's posture (legs, floating base) with the
upper body replaced by the solution and the fingers by ``q_fingers_commanded``
(the OPG's fingers when that port is not connected).
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.common.value import AbstractValue
from pydrake.geometry import Capsule as CapsuleShape
from pydrake.geometry import CollisionFilterDeclaration, GeometrySet, SceneGraph
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import FixedOffsetFrame, JointActuatorIndex
from pydrake.solvers import SnoptSolver, SolutionResult, SolverOptions
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from wbil.models.jaxon import (
    END_EFFECTOR_FRAMES,
    HAND_BODIES,
    HAND_JOINT_NAMES,
    JOINT_NAMES,
    PELVIS_BODY,
    AddJaxon,
    MakeControllerPlant,
    ResetPosture,
    RobotJoints,
)
from wbil.systems.messages import EndEffectorTargets, PoseSolution
from wbil.systems.opt_pose_generator import DefaultLinkCapsules
from wbil.systems.pose_tasks import Capsule

# The HFPG's joints: trunk (chest and head) and both arms.
UPPER_BODY_PREFIXES = ("CHEST", "HEAD", "RARM", "LARM")
UPPER_BODY_JOINT_NAMES = tuple(name for name in JOINT_NAMES if name.startswith(UPPER_BODY_PREFIXES))
_HANDS = ("right_hand", "left_hand")
# EndEffectorTargets.R_WHead is the orientation of this body's frame (the camera mount),
# as the TargetPoseGenerator writes it and the OPG reads it.
HEAD_BODY = "HEAD_LINK1"
# Frames of the private plant that carry the targets (right hand, left hand, head).
TARGET_FRAMES = ("RightHandTarget", "LeftHandTarget", "HeadTarget")


@dataclass
class HighFreqPoseGeneratorParams:
    """Args of HighFreqPoseGenerator."""

    # Update period (s): the paper's HFPG runs at about 30 Hz.
    period: float = 1.0 / 30.0
    # Cost weights: hand position (per m^2), hand orientation (c of c (1 - cos theta),
    # about c theta^2 / 2; 1 cm weighs as much as 0.08 rad), head orientation (small:
    # the hands come first), and the pull toward the OPG's upper-body posture (per
    # rad^2). Only their ratios shape the optimum, but their scale sets SNOPT's speed
    # and accuracy: with the hand terms' curvature near one, SNOPT's initial
    # quasi-Newton Hessian (about the identity) fits, and the optimality tolerance
    # below stops within about a millimetre of the optimum.
    hand_position_weight: float = 5.0
    hand_orientation_weight: float = 0.15
    head_orientation_weight: float = 0.001
    posture_weight: float = 1e-4
    # The trunk (CHEST, HEAD) is pulled harder toward the OPG's posture: its joints move
    # the upper body's whole mass, which the OPG balanced. Left weak, the warm-started
    # solve drifts along the redundant trunk directions (leaning the chest forward to
    # reach, seen in closed loop) and carries the COM off the OPG's.
    trunk_posture_weight: float = 0.02
    # The OPG's posture (legs, floating base, the posture to stay near) changes in steps
    # at the OPG rate; the HFPG blends each new one in linearly over this time (s; the
    # OPG period; 0: none), so the legs move smoothly instead of jumping every 0.1 s
    # (a jump of the pelvis target asks for accelerations beyond g: the feet unload).
    opg_blend_time: float = 0.1
    # The pelvis the arms are solved from: "balance" (default), the balance
    # controller's (the ``pelvis_reference`` input, the WholeBodyController's leg-IK
    # pelvis, when connected; else the OPG's), or "opg", the OPG's plan. The balance
    # controller moves the base away from the OPG's plan (it shifts the COM over a foot
    # in a second while the OPG's plan jumps; its COM and height filters lag a fast
    # squat), and the hands, solved in the OPG's pelvis frame, moved with it: 5-7 cm RMS
    # in reach_and_step; from the balance pelvis 1.7-1.8 cm. (The measured pelvis, tried
    # before, answered the base's sway and shook the robot off its feet at 30 Hz; the
    # balance controller's has no sway and no sensor noise.)
    arms_pelvis: str = "balance"
    # Keep-out (module doc): the least distance (m) between the arm bodies' collision
    # shapes and the trunk bodies', acting from ``keep_out_influence`` (m) beyond it.
    # Empty body lists turn it off.
    keep_out_margin: float = 0.02
    keep_out_influence: float = 0.05
    keep_out_arm_bodies: tuple[str, ...] = (
        "RARM_LINK5",
        "RARM_LINK7",
        "RARM_HAND",
        "LARM_LINK5",
        "LARM_LINK7",
        "LARM_HAND",
    )
    keep_out_trunk_bodies: tuple[str, ...] = ("CHEST_LINK2", "CHEST_LINK1", "WAIST")
    # SNOPT settings (measured with diagrams/bench_hfpg.py).
    major_optimality_tolerance: float = 1e-3
    major_iterations_limit: int = 60


def MakeUpperBodyPlant(arm_bodies=(), trunk_bodies=()):
    """The HFPG's private plant: the robot with its pelvis welded to the world, and its
    legs and fingers welded (at zero), leaving the 21 upper-body joints. The world
    frame of this plant is the pelvis frame P. ``TARGET_FRAMES`` are frames fixed in P
    whose poses (context parameters) carry the IK targets.

    Returns (diagram, plant, model): the plant sits in a diagram with a SceneGraph
    whose collision pairs are only ``arm_bodies`` x ``trunk_bodies`` (the keep-out,
    module doc), each hand body in ``arm_bodies`` with the OPG's hand capsule added."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(MultibodyPlant(0.0))
    scene_graph = builder.AddSystem(SceneGraph())
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    model = AddJaxon(plant)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(PELVIS_BODY, model), RigidTransform())
    # Actuators go first: a joint cannot be removed while an actuator drives it.
    for index in range(plant.num_actuators()):
        plant.RemoveJointActuator(plant.get_joint_actuator(JointActuatorIndex(index)))
    for name in JOINT_NAMES:
        if name in UPPER_BODY_JOINT_NAMES:
            continue
        joint = plant.GetJointByName(name, model)
        parent, child = joint.frame_on_parent(), joint.frame_on_child()
        plant.RemoveJoint(joint)
        plant.WeldFrames(parent, child, RigidTransform())
    for name in TARGET_FRAMES:
        plant.AddFrame(FixedOffsetFrame(name, plant.world_frame(), RigidTransform()))
    bodies = {}
    for name in (*arm_bodies, *trunk_bodies):
        if not plant.HasBodyNamed(name, model):
            raise ValueError(f"keep-out body {name!r} is not a body of the robot model")
        bodies[name] = plant.GetBodyByName(name, model)
    hand_capsules = {capsule.body: capsule for capsule in DefaultLinkCapsules().values()}
    for name in arm_bodies:
        if name in HAND_BODIES.values():
            _RegisterCapsule(plant, bodies[name], hand_capsules[name])
    plant.Finalize()
    builder.Connect(plant.get_geometry_pose_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))
    builder.Connect(scene_graph.get_query_output_port(), plant.get_geometry_query_input_port())
    everything = GeometrySet(
        [g for index in plant.GetBodyIndices(model) for g in plant.GetCollisionGeometriesForBody(plant.get_body(index))]
    )
    manager = scene_graph.collision_filter_manager()
    manager.Apply(CollisionFilterDeclaration().ExcludeWithin(everything))
    arms = [g for name in arm_bodies for g in plant.GetCollisionGeometriesForBody(bodies[name])]
    trunk = [g for name in trunk_bodies for g in plant.GetCollisionGeometriesForBody(bodies[name])]
    if arms and trunk:
        manager.Apply(CollisionFilterDeclaration().AllowBetween(GeometrySet(arms), GeometrySet(trunk)))
    return builder.Build(), plant, model


def _RegisterCapsule(plant: MultibodyPlant, body, capsule: Capsule):
    """A collision Capsule on ``body`` between ``capsule``'s end points (Drake's capsule
    lies along its z axis about its centre)."""
    p0, p1 = np.asarray(capsule.p0, dtype=float), np.asarray(capsule.p1, dtype=float)
    length = float(np.linalg.norm(p1 - p0))
    R = RotationMatrix.MakeFromOneVector((p1 - p0) / length, 2) if length > 1e-9 else RotationMatrix()
    X_BG = RigidTransform(R, 0.5 * (p0 + p1))
    shape = CapsuleShape(capsule.radius, length)
    return plant.RegisterCollisionGeometry(body, X_BG, shape, f"keep_out_{body.name()}", CoulombFriction())


@dataclass
class UpperBodySolve:
    """The result of one upper-body IK solve (``HighFreqPoseGenerator.SolveUpperBody``)."""

    # Upper-body joint angles in UPPER_BODY_JOINT_NAMES order.
    q_upper: np.ndarray
    # SNOPT converged (success), or at least returned a posture to use (usable: also
    # an iteration-limited solve, whose iterate is within the limits and improved).
    success: bool
    usable: bool
    # SNOPT's exit code (1: optimal) and Drake's result name.
    info: int
    result: str
    solve_ms: float
    # Hand position (m) and orientation (rad) errors at the solution (right, left).
    position_error: np.ndarray
    orientation_error: np.ndarray
    # The keep-out constraint was in the solve (the program without it gave a posture
    # inside the margin); False also when the keep-out is off.
    keep_out_solved: bool = False


@dataclass
class _HfpgState:
    # The last upper-body solution (warm start); None before the first solve.
    q_upper: np.ndarray | None
    status: PoseSolution
    # The last good joint command (wbil order), held on failures.
    q_command: np.ndarray
    # A usable OPG solution has arrived (before that, an unusable one is no failure).
    had_opg: bool = False
    # The OPG posture blend (see HighFreqPoseGeneratorParams.opg_blend_time): from
    # (q, X_WPelvis) at blend_start toward the OPG solution stamped blend_stamp.
    blend_from: tuple | None = None
    blend_start: float = 0.0
    blend_stamp: float | None = None
    blend_to: tuple | None = None

    def __deepcopy__(self, memo):
        # Drake copies abstract state on every update; updates replace members and
        # never mutate them in place.
        twin = copy.copy(self)
        twin.status = copy.copy(self.status)
        return twin


def _Lerp(X0: RigidTransform, X1: RigidTransform, a: float) -> RigidTransform:
    quaternion = X0.rotation().ToQuaternion().slerp(a, X1.rotation().ToQuaternion())
    return RigidTransform(RotationMatrix(quaternion), (1 - a) * X0.translation() + a * X1.translation())


def _Finite(*arrays) -> bool:
    return all(bool(np.all(np.isfinite(a))) for a in arrays)


def _PoseIsFinite(X) -> bool:
    return isinstance(X, RigidTransform) and _Finite(X.GetAsMatrix34())


class HighFreqPoseGenerator(LeafSystem):
    """Re-solves trunk and arms to the latest hand targets on the OPG's posture (see module doc).

    .. pydrake_system::

        name: HighFreqPoseGenerator
        input_ports:
        - targets
        - opg_solution
        - q_fingers_commanded (optional)
        - pelvis_reference (optional)
        output_ports:
        - q_command
        - status

    ``targets`` is the TargetPoseGenerator's EndEffectorTargets (its hands and
    ``R_WHead``, the orientation target of ``HEAD_BODY``'s frame), ``opg_solution`` the OPG's
    PoseSolution (legs, floating base, the upper-body posture to stay near),
    ``q_fingers_commanded`` the 12 finger angles in wbil's finger order,
    ``pelvis_reference`` the pelvis pose (quaternion wxyz, position) the balance
    controller is putting the base at (the WholeBodyController's port of that name):
    with ``arms_pelvis`` "balance" the hand targets are expressed in that pelvis frame
    rather than the OPG's, so the hands keep their world targets wherever the balance
    controller moves the base (unconnected or non-finite: the OPG's pelvis).
    ``q_command`` is the whole-body joint command (45, wbil joint order) for the
    WholeBodyController and the FootStepCommander, a zero-order hold of the last
    tick; ``status`` the PoseSolution of the last tick (solver status, solve_ms,
    held flag, failure count; ``X_WPelvis``, wrenches and contact links are the
    OPG's).

    Before valid targets and an OPG solution arrive the command is the OPG's
    posture (or ``q_initial`` before any OPG solution). A failed solve or
    non-finite input holds the last good command and says so in ``status``.

    Args:
        params: HighFreqPoseGeneratorParams.
        q_initial: the command before the first OPG solution (wbil order, 45);
            default the reset posture.
    """

    def __init__(self, params: HighFreqPoseGeneratorParams | None = None, q_initial: np.ndarray | None = None):
        super().__init__()
        self._params = params or HighFreqPoseGeneratorParams()
        n = len(JOINT_NAMES)
        if q_initial is None:
            reset = ResetPosture()
            q_initial = np.array([reset[name] for name in JOINT_NAMES])
        q_initial = np.asarray(q_initial, dtype=float).copy()
        if q_initial.shape != (n,):
            raise ValueError(f"q_initial must have {n} joint angles, got shape {q_initial.shape}")

        # The private upper-body plant and the maps between its q and wbil's order.
        self._diagram, self._plant, self._model = MakeUpperBodyPlant(
            self._params.keep_out_arm_bodies, self._params.keep_out_trunk_bodies
        )
        self._diagram_context = self._diagram.CreateDefaultContext()
        self._fk_context = self._plant.CreateDefaultContext()
        self._upper = np.array([JOINT_NAMES.index(name) for name in UPPER_BODY_JOINT_NAMES])
        self._upper_q = np.array(
            [self._plant.GetJointByName(name, self._model).position_start() for name in UPPER_BODY_JOINT_NAMES]
        )
        self._fingers = np.array([JOINT_NAMES.index(name) for name in HAND_JOINT_NAMES])
        # The private plant has its fingers welded: their limits come from the full robot.
        self._robot_joints = RobotJoints(*MakeControllerPlant())
        self._finger_lower = self._robot_joints.lower[self._fingers]
        self._finger_upper = self._robot_joints.upper[self._fingers]
        self._hand_frames = [self._plant.GetFrameByName(END_EFFECTOR_FRAMES[h], self._model) for h in _HANDS]
        self._head_frame = self._plant.GetBodyByName(HEAD_BODY, self._model).body_frame()
        self._target_frames = [self._plant.GetFrameByName(name) for name in TARGET_FRAMES]
        self._upper_lower = self._plant.GetPositionLowerLimits()[self._upper_q]
        self._upper_upper = self._plant.GetPositionUpperLimits()[self._upper_q]
        self._posture_weights = np.zeros(self._plant.num_positions())
        for name, index in zip(UPPER_BODY_JOINT_NAMES, self._upper_q, strict=True):
            trunk = name.startswith(("CHEST", "HEAD"))
            self._posture_weights[index] = self._params.trunk_posture_weight if trunk else self._params.posture_weight
        self._BuildIk()
        self._solver = SnoptSolver()
        self._solver_options = SolverOptions()
        sid = SnoptSolver.id()
        self._solver_options.SetOption(sid, "Major optimality tolerance", self._params.major_optimality_tolerance)
        self._solver_options.SetOption(sid, "Major iterations limit", int(self._params.major_iterations_limit))

        self._targets_port = self.DeclareAbstractInputPort(
            name="targets", model_value=AbstractValue.Make(EndEffectorTargets())
        )
        self._opg_solution_port = self.DeclareAbstractInputPort(
            name="opg_solution", model_value=AbstractValue.Make(PoseSolution())
        )
        self._q_fingers_port = self.DeclareVectorInputPort(name="q_fingers_commanded", size=len(HAND_JOINT_NAMES))
        if self._params.arms_pelvis not in ("balance", "opg"):
            raise ValueError(f"arms_pelvis must be 'balance' or 'opg', got {self._params.arms_pelvis!r}")
        self._pelvis_reference_port = self.DeclareVectorInputPort(name="pelvis_reference", size=7)

        initial = _HfpgState(
            q_upper=None,
            status=PoseSolution(q=q_initial.copy(), status="waiting for an OPG solution", solver="SNOPT"),
            q_command=q_initial.copy(),
        )
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        self._q_command_index = self.DeclareDiscreteState(q_initial)

        self.DeclareStateOutputPort("q_command", self._q_command_index)
        self.DeclareAbstractOutputPort(
            "status",
            alloc=lambda: AbstractValue.Make(PoseSolution()),
            calc=self._CalcStatus,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)},
        )

        self.DeclareInitializationUnrestrictedUpdateEvent(self._Update)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_sec=self._params.period, offset_sec=0.0, update=self._Update)

    @property
    def params(self) -> HighFreqPoseGeneratorParams:
        return self._params

    @property
    def upper_body_indices(self) -> np.ndarray:
        """Where UPPER_BODY_JOINT_NAMES sit in wbil's joint order."""
        return self._upper.copy()

    def _CalcStatus(self, context, output):
        output.set_value(context.get_abstract_state(self._state_index).get_value().status)

    # -------------------------------------------------------------------- solve
    def HandPoses(self, q_upper: np.ndarray) -> list[RigidTransform]:
        """The hands' poses in the pelvis frame for upper-body angles (UPPER_BODY_JOINT_NAMES order)."""
        q = np.zeros(self._plant.num_positions())
        q[self._upper_q] = q_upper
        self._plant.SetPositions(self._fk_context, q)
        return [frame.CalcPoseInWorld(self._fk_context) for frame in self._hand_frames]

    def SolveUpperBody(
        self,
        X_PHands: list[RigidTransform],
        R_PHead: RotationMatrix,
        q_upper_nominal: np.ndarray,
        q_upper_guess: np.ndarray,
    ) -> UpperBodySolve:
        """One IK solve (module doc): hand targets ``X_PHands`` (right, left) and the head
        target in the pelvis frame, the posture to stay near and the initial guess
        (UPPER_BODY_JOINT_NAMES order). Does not raise for any finite input."""
        start = time.perf_counter()
        ik_context = self._ik.get_mutable_context()
        for frame, X_PT in zip(self._target_frames, [*X_PHands, RigidTransform(R_PHead, np.zeros(3))], strict=True):
            frame.SetPoseInParentFrame(ik_context, X_PT)
        nominal = np.zeros(self._plant.num_positions())
        nominal[self._upper_q] = q_upper_nominal
        w = self._posture_weights
        # sum w_i (q_i - q_nominal_i)^2 = q^T W q - 2 (W q_nominal)^T q + q_nominal^T W q_nominal (Q = 2 W).
        self._posture_cost.evaluator().UpdateCoefficients(
            new_Q=2 * np.diag(w), new_b=-2 * w * nominal, new_c=float(nominal @ (w * nominal))
        )
        guess = np.zeros(self._plant.num_positions())
        guess[self._upper_q] = np.clip(q_upper_guess, self._upper_lower, self._upper_upper)
        keep_out_solved = False
        try:
            # The program without the keep-out first: where its posture keeps every arm x
            # trunk pair at least the margin apart, it is also the optimum with the
            # constraint (which is then satisfied), at about half the cost (module doc).
            q_solution, info, result_name, converged, usable = self._Solve(self._free_prog, guess)
            if self._keep_out is not None and not (usable and self._keep_out.evaluator().CheckSatisfied(q_solution)):
                keep_out_solved = True
                q_solution, info, result_name, converged, usable = self._Solve(self._ik.prog(), guess)
        except RuntimeError as error:  # Never raise into the simulator.
            q_solution, info, result_name, converged, usable = guess, -1, f"solver error: {error}", False, False
        solve_ms = (time.perf_counter() - start) * 1e3
        q_upper = q_solution[self._upper_q]
        position_error, orientation_error = np.full(2, np.nan), np.full(2, np.nan)
        if _Finite(q_upper):
            for k, (X, X_PT) in enumerate(zip(self.HandPoses(q_upper), X_PHands, strict=True)):
                position_error[k] = np.linalg.norm(X.translation() - X_PT.translation())
                orientation_error[k] = (X_PT.rotation().inverse() @ X.rotation()).ToAngleAxis().angle()
        return UpperBodySolve(
            q_upper, converged, usable, info, result_name, solve_ms, position_error, orientation_error, keep_out_solved
        )

    def _Solve(self, prog, guess: np.ndarray) -> tuple[np.ndarray, int, str, bool, bool]:
        """(q, SNOPT info, result name, converged, usable) of one SNOPT solve of ``prog``."""
        result = self._solver.Solve(prog, guess, self._solver_options)
        q_solution = np.asarray(result.GetSolution(self._ik.q()))
        converged = bool(result.is_success())
        # Every SNOPT iterate keeps the joint limits and lowers the cost, so the last one
        # of an iteration-limited solve is a usable posture.
        usable = (converged or result.get_solution_result() == SolutionResult.kIterationLimit) and _Finite(q_solution)
        return q_solution, int(result.get_solver_details().info), result.get_solution_result().name, converged, usable

    def _BuildIk(self):
        """The IK program, built once: its costs measure the hands and the head against
        target frames whose poses are parameters of the IK's context, so a new target is
        a parameter change rather than a new program."""
        p = self._params
        ik_context = self._plant.GetMyMutableContextFromRoot(self._diagram_context)
        self._ik = InverseKinematics(self._plant, ik_context, with_joint_limits=True)
        for hand, target in zip(self._hand_frames, self._target_frames[:2], strict=True):
            self._ik.AddPositionCost(target, np.zeros(3), hand, np.zeros(3), p.hand_position_weight * np.eye(3))
            self._ik.AddOrientationCost(target, RotationMatrix(), hand, RotationMatrix(), p.hand_orientation_weight)
        self._ik.AddOrientationCost(
            self._target_frames[2], RotationMatrix(), self._head_frame, RotationMatrix(), p.head_orientation_weight
        )
        n = self._plant.num_positions()
        self._posture_cost = self._ik.get_mutable_prog().AddQuadraticErrorCost(
            np.diag(self._posture_weights), np.zeros(n), self._ik.q()
        )
        # The same program without the keep-out, solved first every tick (with the
        # keep-out off, the only one). A clone shares the costs' evaluators, so the target
        # frames and the posture cost's coefficients are set once for both.
        self._free_prog = self._ik.prog().Clone()
        self._keep_out = None
        if p.keep_out_arm_bodies and p.keep_out_trunk_bodies:
            self._keep_out = self._ik.AddMinimumDistanceLowerBoundConstraint(p.keep_out_margin, p.keep_out_influence)

    # ------------------------------------------------------------------- update
    def _Update(self, context, state):
        previous: _HfpgState = context.get_abstract_state(self._state_index).get_value()
        s = self._Step(previous, context)
        state.get_mutable_abstract_state(self._state_index).set_value(s)
        state.get_mutable_discrete_state(self._q_command_index).set_value(s.q_command)

    def _SolvePelvis(self, context, X_WPelvis_opg: RigidTransform) -> RigidTransform:
        """The pelvis the arms are solved from (``arms_pelvis``): the balance controller's
        reference when connected, finite and chosen, else the OPG's."""
        if self._params.arms_pelvis != "balance" or not self._pelvis_reference_port.HasValue(context):
            return X_WPelvis_opg
        q = np.asarray(self._pelvis_reference_port.Eval(context), dtype=float)
        norm = float(np.linalg.norm(q[:4]))
        if not _Finite(q) or norm < 1e-6:
            return X_WPelvis_opg
        return RigidTransform(Quaternion(q[:4] / norm), q[4:])

    def _Blend(self, s: _HfpgState, opg: PoseSolution, now: float):
        """The OPG posture blended toward its latest solution (updates the blend in s)."""
        T = self._params.opg_blend_time
        if T <= 0.0:
            return opg.q, opg.X_WPelvis
        new = (
            s.blend_from is None
            or s.blend_stamp != opg.time
            or not np.array_equal(s.blend_to[0], opg.q)
            or not np.array_equal(s.blend_to[1].GetAsMatrix34(), opg.X_WPelvis.GetAsMatrix34())
        )
        if new:
            if s.blend_from is None:
                start = (np.array(opg.q, dtype=float), opg.X_WPelvis)
            else:
                start = self._BlendAt(s, now)
            s.blend_from, s.blend_start, s.blend_stamp = start, now, opg.time
            s.blend_to = (np.array(opg.q, dtype=float), opg.X_WPelvis)
        return self._BlendAt(s, now)

    def _BlendAt(self, s: _HfpgState, now: float):
        a = min(1.0, max(0.0, (now - s.blend_start) / self._params.opg_blend_time))
        (q0, X0), (q1, X1) = s.blend_from, s.blend_to
        if a >= 1.0:
            return q1, X1
        if a <= 0.0:
            return q0, X0
        return (1 - a) * q0 + a * q1, _Lerp(X0, X1, a)

    def _OpgIsUsable(self, opg) -> bool:
        return (
            isinstance(opg, PoseSolution)
            and (opg.success or opg.held)
            and np.shape(opg.q) == (len(JOINT_NAMES),)
            and _Finite(opg.q)
            and _PoseIsFinite(opg.X_WPelvis)
        )

    def _Step(self, previous: _HfpgState, context) -> _HfpgState:
        now = context.get_time()
        targets = self._targets_port.Eval(context)
        opg = self._opg_solution_port.Eval(context)
        status = copy.copy(previous.status)
        status.time = now
        s = copy.copy(previous)
        s.status = status

        def Hold(reason: str) -> _HfpgState:
            status.held, status.success, status.status = True, False, reason
            status.solve_ms = 0.0  # no solve this tick (an IK failure sets its own time)
            status.failures += 1
            status.q = s.q_command
            return s

        if not self._OpgIsUsable(opg):
            if not previous.had_opg:
                status.held, status.success = False, False
                status.status = "waiting for an OPG solution"
                return s
            return Hold("holding: OPG solution unusable (no solution, wrong size or not finite)")
        s.had_opg = True
        opg_q, X_WPelvis = self._Blend(s, opg, now)
        q_command = np.array(opg_q, dtype=float)
        fingers_ok = True
        if self._q_fingers_port.HasValue(context):
            q_fingers = np.asarray(self._q_fingers_port.Eval(context), dtype=float)
            if _Finite(q_fingers):
                q_command[self._fingers] = np.clip(q_fingers, self._finger_lower, self._finger_upper)
            else:
                fingers_ok = False
                q_command[self._fingers] = previous.q_command[self._fingers]
        status.X_WPelvis = X_WPelvis
        status.wrenches = opg.wrenches
        status.contact_links = opg.contact_links
        if not isinstance(targets, EndEffectorTargets) or not targets.valid:
            # Nothing to correct: the OPG's posture as it is.
            s.q_command = q_command
            status.q, status.held, status.success = q_command, False, True
            status.status = "no valid targets yet: OPG posture passed through"
            status.solve_ms, status.iterations = 0.0, 0
            return s
        hands = [targets.X_W.get(h) for h in _HANDS]
        if not all(_PoseIsFinite(X) for X in hands) or not _Finite(targets.R_WHead.matrix()):
            return Hold("holding: hand or head targets missing or not finite")

        X_PW = self._SolvePelvis(context, X_WPelvis).inverse()
        X_PHands = [X_PW @ X for X in hands]
        R_PHead = X_PW.rotation() @ targets.R_WHead
        q_upper_opg = q_command[self._upper]
        guess = previous.q_upper if previous.q_upper is not None else q_upper_opg
        solve = self.SolveUpperBody(X_PHands, R_PHead, q_upper_opg, guess)
        status.solver = "SNOPT"
        status.solve_ms = solve.solve_ms
        status.iterations = 0  # SNOPT's iteration count is not reported through Drake.
        if not solve.usable:
            held = Hold(f"holding: IK failed ({solve.result}, SNOPT info {solve.info})")
            status.solve_ms = solve.solve_ms
            return held
        q_command[self._upper] = solve.q_upper
        s.q_upper = solve.q_upper
        s.q_command = q_command
        status.q, status.held, status.success = q_command, False, solve.success
        status.status = (
            ("solved" if solve.success else "iteration limit, last iterate used")
            + f" (SNOPT info {solve.info}); hand errors {1e3 * solve.position_error.max():.1f} mm, "
            + f"{np.degrees(solve.orientation_error.max()):.1f} deg"
            + ("; keep-out constraint solved" if solve.keep_out_solved else "")
            + ("" if fingers_ok else "; finger command not finite, last fingers kept")
        )
        return s
