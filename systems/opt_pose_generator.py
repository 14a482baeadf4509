r"""The Optimization Pose Generator (OPG): a torque-minimizing, statically balanced posture.

The paper's OPG (section "whole-body pose generation with torque minimization")
solves, at about 10 Hz, for :math:`x = (\theta, w)`: the floating-base pose and
the 33 body joints :math:`\theta`, and the 6-D wrench :math:`w_m = [n_m; f_m]` at
each end effector that carries one (the feet in contact per the Foot Step
Commander's contact mode; a hand when a wrench reference is given for it):

.. math:: \min_x \tfrac12 \|e(x)\|^2, \qquad
    e = (e^{kin}(\theta),\ e^{trq}(\theta, w),\ e^{com}(\theta))

- :math:`e^{kin}` (eq:kin1, eq:kin2): hand (and swinging foot) position and
  axis-angle orientation errors; pelvis (root) and head orientation, small weights;
- :math:`e^{trq}` (eq:torque): :math:`\tau^{ref} - \tau(\theta, w)`, :math:`\tau^{ref} = 0`,
  :math:`\tau = -(\tau_g + \sum_m J_m^T w_m)_{joints}`: torque minimization;
- :math:`e^{com}` (eq:com-tgt): COM over the centre of the support feet, small weight;
- a slight pull toward the initial posture against flat directions;

subject to the force and moment balance (eq:force1, eq:moment2; the paper weights it
10^4 above the torques, here it is an equality, or the weighted task with
``balance_constraint=False``), the contact feet held at their targets, joint limits
with a margin, joint torque limits, link distances (hand capsules vs torso, pelvis,
thighs), the root height (eq:root-link), the foot wrench cone (eq:contact-matrix) and
the hands' target wrenches (eq:tgt-wrench). Terms and Jacobians:
``wbil.systems.pose_tasks``; the formulation, weights and measured figures:
docs/opg.md.

Scaling: the wrench variables are :math:`w / (M g)` (forces) and :math:`w / (M g L)`
(moments, L = ``balance_length_scale``); each residual's weight is one over the error
that should cost as much as the others' (100 / m on hand positions: 1 cm costs 0.5,
as does 100 N m of torque at ``torque_scale`` = 100 N m).

Two backends behind one system (``OptPoseGeneratorParams.backend``):

- ``"sqp"`` (real time, the paper's method): each iteration linearizes every task and
  constraint at the current solution (plant Jacobians, the analytic gradient of the
  static torques, the contact Jacobian-transpose terms) and solves one QP (a
  MathematicalProgram, Clarabel or OSQP) with a trust region and a proximal term; the
  step is followed by a Gauss-Newton projection back onto the contact feet and an exact
  re-optimization of the wrenches, accepted on an exact-penalty merit function (with a
  second-order correction before the region shrinks). A tick runs
  ``sqp_iterations`` QPs, warm started from the last solution.
- ``"nlp"``: the whole nonlinear program by SNOPT (or IPOPT): Drake's PositionCost /
  OrientationCost for the kinematic tasks, PositionConstraint for the contact feet,
  UnitQuaternionConstraint, Python costs and constraints with explicit gradients
  (the same task objects) for the statics.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.common.eigen_geometry import Quaternion
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import (
    AddUnitQuaternionConstraintOnPlant,
    OrientationCost,
    PositionConstraint,
    PositionCost,
)
from pydrake.solvers import (
    ClarabelSolver,
    IpoptSolver,
    MathematicalProgram,
    OsqpSolver,
    SnoptSolver,
    SolutionResult,
    SolverOptions,
)
from pydrake.systems.framework import LeafSystem
from wbil.models.jaxon import BODY_JOINT_NAMES, HAND_JOINT_NAMES, MakeControllerPlant, ResetPosture
from wbil.systems.messages import ContactMode, EndEffectorTargets, PoseSolution
from wbil.systems.pose_tasks import (
    Capsule,
    ComTask,
    Configuration,
    ContactPoseConstraint,
    ContactWrenchCone,
    FrameTask,
    JointTorqueLimit,
    JointTorqueTask,
    LinkDistanceConstraint,
    PoseModel,
    PostureTask,
    RootHeightConstraint,
    TargetWrenchConstraint,
    WrenchBalanceConstraint,
    WrenchBalanceTask,
)
from wbil.systems.support_polygon import SOLE_X, SOLE_Y, SoleCenter

HANDS = ("right_hand", "left_hand")
FEET = ("right_foot", "left_foot")
# Where each hand's [torque; force] sits in the hand_wrench_reference input (12).
HAND_WRENCH_SLICES = {"right_hand": slice(0, 6), "left_hand": slice(6, 12)}


def DefaultLinkCapsules() -> dict[str, Capsule]:
    """Capsules (body frame, m) approximating the SDF's collision shapes; the hand gets
    one around palm and fingers (the SDF's hand box, 0.05 x 0.09 x 0.10 m, holds the
    palm only)."""
    return {
        "right_hand": Capsule(body="RARM_HAND", p0=[0.0, 0.0, -0.03], p1=[0.0, 0.0, -0.12], radius=0.055),
        "left_hand": Capsule(body="LARM_HAND", p0=[0.0, 0.0, -0.03], p1=[0.0, 0.0, -0.12], radius=0.055),
        # CHEST_LINK2 box 0.28 x 0.34 x 0.30 about (-0.02, 0, -0.09).
        "chest": Capsule(body="CHEST_LINK2", p0=[-0.02, -0.05, -0.09], p1=[-0.02, 0.05, -0.09], radius=0.15),
        # CHEST_LINK1 box 0.20 x 0.26 x 0.26 about (0, 0, 0.14).
        "belly": Capsule(body="CHEST_LINK1", p0=[0.0, -0.04, 0.13], p1=[0.0, 0.04, 0.13], radius=0.11),
        # WAIST box 0.20 x 0.30 x 0.18 about (0, 0, 0.03).
        "pelvis": Capsule(body="WAIST", p0=[0.0, -0.06, 0.03], p1=[0.0, 0.06, 0.03], radius=0.10),
        "right_thigh": Capsule(body="RLEG_LINK2", p0=[0.0, 0.0, -0.065], p1=[0.0, 0.0, -0.315], radius=0.065),
        "left_thigh": Capsule(body="LLEG_LINK2", p0=[0.0, 0.0, -0.065], p1=[0.0, 0.0, -0.315], radius=0.065),
    }


def DefaultDistancePairs() -> list[list[str]]:
    return [[hand, link] for hand in HANDS for link in ("chest", "belly", "pelvis", "right_thigh", "left_thigh")]


@dataclass
class OptPoseGeneratorParams:
    """Args of OptPoseGenerator (every weight is 1 / tolerance of its residual)."""

    # Update period (s); the paper runs the OPG at 5-10 Hz.
    period: float = 0.1
    # "sqp" (linearize + one QP per iteration, real time) or "nlp" (the full nonlinear program).
    backend: str = "sqp"
    # NLP solver: "snopt" or "ipopt".
    nlp_solver: str = "snopt"
    # Plain inverse kinematics for comparison: the objective keeps only the kinematic tasks
    # (torque, COM and balance weights zero), the constraints stay, so the posture is still
    # statically feasible; its wrenches are the torque-minimizing split for it.
    kinematics_only: bool = False

    # --- kinematic task weights (eq:kin2): 1/m for positions, 1/rad for orientations.
    hand_position_weight: float = 100.0
    hand_orientation_weight: float = 10.0
    # A swinging foot's target (a foot in contact is held at its target by constraints).
    foot_position_weight: float = 300.0
    foot_orientation_weight: float = 100.0
    # Root (pelvis) and head orientation, small (symmetry, camera direction).
    root_orientation_weight: float = 1.0
    head_orientation_weight: float = 1.0
    # COM xy over the centre of the support feet (eq:com-tgt), small (1/m).
    com_weight: float = 10.0
    # On one foot the COM target is where the WholeBodyController rests it: its
    # com_offset_x (m) ahead of the stance sole's centre, held with this weight (1/m). The
    # balance controller puts the COM there whatever the posture, so a plan that leaves it
    # elsewhere (torque minimization put it 4-7 cm off) moves the whole body by as much.
    single_support_com_offset_x: float = 0.02
    single_support_com_weight: float = 300.0
    # --- statics
    # Force / moment balance (eq:force1, eq:moment2). The paper weights it 1000 on
    # newtons against 0.1 on torques: in effect a constraint, which is how it is imposed
    # by default (an exact equality; far better conditioned than a stiff penalty). With
    # balance_constraint False it is the weighted task (residuals in units of M g, M g L).
    balance_constraint: bool = True
    balance_weight: float = 300.0
    # L (m): moment scale of the balance residual and of the moment variables.
    balance_length_scale: float = 0.1
    # Joint torque minimization (eq:torque): weight on tau / torque_scale.
    torque_weight: float = 1.0
    torque_scale: float = 100.0
    # A slight pull of the body joints toward the initial posture (1/rad), against flat directions.
    posture_weight: float = 0.05

    # --- constraints
    # Joint limits are narrowed by this margin (rad) so the balance controller can correct.
    joint_limit_margin: float = 0.05
    # Narrower task limits (rad) per joint: the knees never straighten fully (a singular
    # leg is no use to the balance controller, and torque minimization favours it).
    joint_limit_overrides: dict[str, list[float]] = field(
        default_factory=lambda: {"RLEG_JOINT3": [0.25, 2.0], "LLEG_JOINT3": [0.25, 2.0]}
    )
    # Joint torque limit as a fraction of the model's effort limits (eq:minmax-torque).
    torque_limit_fraction: float = 0.8
    # Minimum distance (m) between the configured link pairs (eq:collision).
    link_distance_margin: float = 0.03
    link_capsules: dict[str, Capsule] = field(default_factory=DefaultLinkCapsules)
    link_distance_pairs: list[list[str]] = field(default_factory=DefaultDistancePairs)
    # p_offset of eq:root-link (m): pelvis z + offset <= min(hand z).
    root_height_offset: float = -0.35
    # Foot wrench cone: friction, yaw torque coefficient (m), minimum normal force (N),
    # the sole rectangle (foot frame, support_polygon.SOLE_X/Y) shrunk by sole_margin (m);
    # the foot frame lies sole_depth (m) above the sole plane.
    friction: float = 0.5
    yaw_torque_coefficient: float = 0.02
    min_normal_force: float = 10.0
    sole_margin: float = 0.03
    sole_depth: float = 0.0055

    # --- SQP backend
    # QPs per tick (each: linearize, solve, accept or shrink the trust region).
    sqp_iterations: int = 1
    # Trust region (infinity norm) at the start of a tick: joints and pelvis rotation (rad),
    # pelvis translation (m); it doubles after a good step (up to twice this), shrinks by 4
    # after a refused one.
    trust_region_angle: float = 0.08
    trust_region_translation: float = 0.03
    # Proximal damping of the step (on rad / m and on the scaled wrenches) at the start of
    # a tick; x10 after a refused step, /3 after an accepted one (Levenberg-Marquardt).
    sqp_damping: float = 1.0
    # Merit-function charge per unit of constraint violation (PoseProblem.constraint_units),
    # also the QP's cost on the slack of a constraint its linearization cannot meet.
    constraint_penalty: float = 1e3
    # Stop iterating when the step's infinity norm is below this.
    sqp_step_tolerance: float = 1e-5
    # "osqp" or "clarabel".
    qp_solver: str = "clarabel"

    # --- NLP backend
    # SNOPT major / IPOPT iterations; a cold solve from far away can need a few thousand.
    nlp_major_iterations: int = 3000
    # The NLP's objective is multiplied by this: SNOPT's quasi-Newton Hessian starts from the
    # identity, and the scaled objective's curvature sits nearer to it (fewer iterations).
    nlp_objective_scale: float = 0.01
    nlp_optimality_tolerance: float = 1e-4
    # Wall-time limit of one NLP solve (s; 0: none). A solve stopped by it or by the
    # iteration limit at a feasible point is used (status says "not converged").
    nlp_time_limit: float = 0.0
    nlp_feasibility_tolerance: float = 1e-7


@dataclass
class SolveInfo:
    """What a backend did."""

    success: bool
    iterations: int
    status: str
    solver: str


# --------------------------------------------------------------------- problem
class PoseProblem:
    """The OPG's terms for one set of targets, contact mode and hand wrench references.

    Wrench variables exist for the contact feet and for the hands that exert a force;
    the hands' are fixed at their references (eq:tgt-wrench), so only the feet's are
    free. Constraint violations are measured in ``constraint_units`` (also the units of
    the SQP slacks).

    Args:
        model: the PoseModel (private plant).
        params: OptPoseGeneratorParams.
        q_nominal: nominal body joint angles (33) for the posture task.
    """

    def __init__(self, model: PoseModel, params: OptPoseGeneratorParams, q_nominal: np.ndarray):
        self.model = model
        self.params = p = params
        j = model.joints
        nb = j.num_body_joints
        self.frame_tasks = {name: FrameTask(name, p.hand_position_weight, p.hand_orientation_weight) for name in HANDS}
        for name in FEET:
            self.frame_tasks[name] = FrameTask(name, p.foot_position_weight, p.foot_orientation_weight)
        self.frame_tasks["root"] = FrameTask("root", 0.0, p.root_orientation_weight)
        self.frame_tasks["head"] = FrameTask("head", 0.0, p.head_orientation_weight)
        self.com_task = ComTask(p.com_weight)
        self.balance_task = WrenchBalanceTask(p.balance_weight, model.weight, p.balance_length_scale)
        self.balance = WrenchBalanceConstraint()
        self.torque_task = JointTorqueTask(p.torque_weight, p.torque_scale, nb)
        self.posture_task = PostureTask(p.posture_weight, q_nominal)
        self.torque_limit = JointTorqueLimit(j.effort_limit[:nb], p.torque_limit_fraction)
        pairs = [tuple(pair) for pair in p.link_distance_pairs]
        self.link_distance = LinkDistanceConstraint(pairs, p.link_distance_margin)
        self.root_height = RootHeightConstraint(p.root_height_offset, HANDS)
        sole_x = (SOLE_X[0] + p.sole_margin, SOLE_X[1] - p.sole_margin)
        sole_y = (SOLE_Y[0] + p.sole_margin, SOLE_Y[1] - p.sole_margin)
        self.cone = ContactWrenchCone(
            p.friction, p.yaw_torque_coefficient, sole_x, sole_y, p.sole_depth, p.min_normal_force
        )
        self.target_wrench = TargetWrenchConstraint()
        self.contact_position = ContactPoseConstraint("position")
        self.contact_orientation = ContactPoseConstraint("orientation")
        # The merit function charges constraint_penalty per unit of violation: units about
        # where a violation starts to matter, so that the penalty exceeds the multipliers
        # without making the merit function needlessly stiff.
        moment_unit = 1e-2 * model.weight * p.balance_length_scale
        self.constraint_units = {
            id(self.contact_position): 0.01,
            id(self.contact_orientation): 0.01,
            # A hundredth of the weight (and of the weight times L) off balance.
            id(self.balance): np.r_[np.full(3, moment_unit), np.full(3, 1e-2 * model.weight)],
            id(self.torque_limit): p.torque_scale,
            id(self.link_distance): 0.01,
            id(self.root_height): 0.01,
        }
        # Violations below these (in units) are free in the merit function, so that the
        # second-order error of a linearized step (micrometres) does not block it.
        # (The contact poses and the balance are restored exactly after each step, by a
        # Gauss-Newton projection and the wrench QP: next to no dead band for them.)
        self.constraint_tolerances = {
            id(self.contact_position): 1e-5,
            id(self.contact_orientation): 1e-5,
            id(self.balance): 1e-5,
            id(self.torque_limit): 0.005,
            id(self.link_distance): 0.01,
            id(self.root_height): 0.01,
        }
        # The SQP linearizes only rows this close to a bound (all rows where absent).
        self.screen_bands = {id(self.torque_limit): 0.5 * self.torque_limit.upper, id(self.link_distance): 0.1}
        # Joint bounds (body joints in wbil order).
        lower = j.lower[:nb] + p.joint_limit_margin
        upper = j.upper[:nb] - p.joint_limit_margin
        for name, (low, high) in p.joint_limit_overrides.items():
            k = BODY_JOINT_NAMES.index(name)
            lower[k], upper[k] = max(lower[k], low), min(upper[k], high)
        self.joint_lower, self.joint_upper = lower, upper
        self.wrench_names: tuple[str, ...] = ()
        self.contact_feet: tuple[str, ...] = ()
        self.hand_references: dict[str, np.ndarray] = {}
        self.active_frames: list[FrameTask] = []

    def Setup(self, targets: EndEffectorTargets, contact_feet, hand_references: dict[str, np.ndarray], current):
        """Targets, contact feet (names), the hands' wrench references (name -> [n; f]),
        and the current configuration (for links without a target)."""
        self.active_frames = []
        # A foot in contact is held at its target by constraints (it cannot slide to let a
        # hand reach further); hands and a swinging foot are weighted tasks.
        in_contact = tuple(contact_feet)
        for name in HANDS + FEET:
            if name in targets.X_W:
                self.frame_tasks[name].set_target(targets.X_W[name])
                if name not in in_contact:
                    self.active_frames.append(self.frame_tasks[name])
        held = [(f, targets.X_W[f]) for f in in_contact if f in targets.X_W]
        self.contact_position.set_contacts(held)
        self.contact_orientation.set_contacts(held)
        self.frame_tasks["root"].set_target(RigidTransform(targets.R_WRoot, np.zeros(3)))
        self.frame_tasks["head"].set_target(RigidTransform(targets.R_WHead, np.zeros(3)))
        self.active_frames += [self.frame_tasks["root"], self.frame_tasks["head"]]
        self.contact_feet = tuple(contact_feet)
        self.hand_references = dict(hand_references)
        self.wrench_names = self.contact_feet + tuple(self.hand_references)
        # A foot's contact frame is its target (the ground), else where the foot is now.
        contact_poses = {f: targets.X_W.get(f) or current.Pose(f) for f in self.contact_feet}
        self.cone.set_contacts([(f, X.rotation()) for f, X in contact_poses.items()])
        self.target_wrench.set_references(self.hand_references)
        p = self.params
        if len(contact_poses) == 1:
            (X,) = contact_poses.values()
            rest = SoleCenter(X) + X.rotation().matrix()[:2, 0] * p.single_support_com_offset_x
            self.com_task.set_target(rest)
            self.com_task.weights = np.full(2, p.single_support_com_weight)
        elif contact_poses:
            self.com_task.set_target(np.mean([SoleCenter(X) for X in contact_poses.values()], axis=0))
            self.com_task.weights = np.full(2, p.com_weight)

    # --- the terms in use
    @property
    def tasks(self) -> list:
        if self.params.kinematics_only:
            return list(self.active_frames) + [self.posture_task]
        statics = [self.com_task, self.torque_task, self.posture_task]
        if not self.params.balance_constraint:
            statics.append(self.balance_task)
        return list(self.active_frames) + statics

    @property
    def statics_tasks(self) -> list:
        """The tasks that are not Drake kinematic costs in the NLP."""
        return [t for t in self.tasks if not isinstance(t, FrameTask)]

    @property
    def nonlinear_constraints(self) -> list:
        balance = [self.balance] if self.params.balance_constraint else []
        return (
            [self.contact_position, self.contact_orientation]
            + balance
            + [
                self.torque_limit,
                self.link_distance,
                self.root_height,
            ]
        )

    @property
    def linear_constraints(self) -> list:
        """Constraints linear in w alone (exact in the QP)."""
        return [self.cone]

    @property
    def free_wrench_columns(self) -> np.ndarray:
        """Entries of the stacked wrench vector that are variables (the contact feet's)."""
        return np.array(
            [6 * k + i for k, n in enumerate(self.wrench_names) if n not in self.hand_references for i in range(6)],
            dtype=int,
        )

    def WrenchScale(self, names=None) -> np.ndarray:
        """Physical wrench = scale * scaled variable (per [n; f] entry)."""
        names = self.wrench_names if names is None else names
        one = np.r_[np.full(3, self.model.weight * self.params.balance_length_scale), np.full(3, self.model.weight)]
        return np.tile(one, len(names))

    def InitialWrenches(self, previous: dict[str, np.ndarray]) -> np.ndarray:
        """Warm start: the last wrenches where known, the references for the hands, an
        even share of the weight (less what the hands carry) for a new contact foot."""
        feet = [n for n in self.wrench_names if n in FEET]
        hands_fz = sum(self.hand_references.get(h, np.zeros(6))[5] for h in HANDS)
        share = max(self.model.weight - hands_fz, 0.0) / max(1, len(feet))
        w = []
        for name in self.wrench_names:
            if name in self.hand_references:
                w.append(self.hand_references[name])
            elif name in previous and np.all(np.isfinite(previous[name])):
                w.append(np.asarray(previous[name], dtype=float))
            else:
                w.append(np.r_[0.0, 0.0, 0.0, 0.0, 0.0, max(share, self.params.min_normal_force)])
        return np.array(w, dtype=float).reshape(len(self.wrench_names), 6)

    @staticmethod
    def Error(task, configuration: Configuration) -> np.ndarray:
        return configuration.Memo(("error", id(task)), lambda: task.compute_error(configuration))

    @staticmethod
    def Value(constraint, configuration: Configuration) -> np.ndarray:
        return configuration.Memo(("value", id(constraint)), lambda: constraint.compute_value(configuration))

    def Objective(self, configuration: Configuration) -> float:
        total = 0.0
        for task in self.tasks:
            r = task.weights * self.Error(task, configuration)
            total += 0.5 * float(r @ r)
        return total

    def Violation(self, constraint, configuration: Configuration) -> float:
        """Largest violation of a constraint, in its unit."""
        g = self.Value(constraint, configuration)
        if g.size == 0:
            return 0.0
        v = np.maximum(constraint.lower - g, g - constraint.upper) / self.constraint_units[id(constraint)]
        return float(max(0.0, np.max(v)))

    def Violations(self, configuration: Configuration) -> list[float]:
        return [self.Violation(c, configuration) for c in self.nonlinear_constraints]

    def Penalty(self, configuration: Configuration) -> float:
        """Sum of the violations beyond their tolerances (units)."""
        return sum(
            max(0.0, self.Violation(c, configuration) - self.constraint_tolerances[id(c)])
            for c in self.nonlinear_constraints
        )

    def NearActiveRows(self, constraint, value: np.ndarray) -> np.ndarray:
        band = self.screen_bands.get(id(constraint))
        if band is None:
            return np.ones(len(value), dtype=bool)
        return (value < constraint.lower + band) | (value > constraint.upper - band)


# ------------------------------------------------------------------ SQP backend
class SqpBackend:
    r"""Sequential QP with a trust region and a wrench projection.

    Iteration at :math:`x = (\theta, w)`: with every task linearized (:math:`r = We`,
    :math:`A = WJ`, wrench columns scaled),

    .. math:: \min_{\delta, s}\ \tfrac12 \|r + A\delta\|^2 + \tfrac{\lambda}2 \|\delta\|^2
        + \rho \sum_c s_c \quad \text{s.t.}\quad l_c - u_c s_c \le g_c + G_c \delta \le h_c + u_c s_c,\
        s_c \ge 0,\ \text{cone}(w + \delta_w),\ \|\delta_\theta\|_\infty \le \Delta,\ \text{joint limits},

    one slack per nonlinear constraint group (balance, torque limits, link distances,
    root height; u_c its unit): an exact penalty, so the QP is always feasible and the
    slack is zero whenever the linearization can be met. At the candidate
    :math:`\theta + \delta_\theta` the wrenches are re-optimized exactly (with theta
    fixed every term is linear in w: one small QP), which removes the second-order
    balance error of the step; the candidate is accepted when the merit
    :math:`\tfrac12\|We\|^2 + \rho \sum_c \mathrm{violation}_c` decreases, else the
    trust region shrinks by 4.
    """

    def __init__(self, params: OptPoseGeneratorParams):
        self.params = params
        self._options = SolverOptions()
        if params.qp_solver == "osqp":
            self._solver = OsqpSolver()
            for key, value in (("eps_abs", 1e-6), ("eps_rel", 1e-6), ("max_iter", 20000), ("polishing", 1)):
                self._options.SetOption(OsqpSolver.id(), key, value)
            self._options.SetOption(OsqpSolver.id(), "verbose", 0)
        elif params.qp_solver == "clarabel":
            self._solver = ClarabelSolver()
        else:
            raise ValueError(f"unknown qp_solver {params.qp_solver!r}")
        self.solver_name = f"sqp/{params.qp_solver}"
        self._damping = params.sqp_damping

    def Solve(self, problem: PoseProblem, x: Configuration, iterations: int) -> tuple[Configuration, SolveInfo]:
        p = self.params
        radius = 1.0
        self._damping = p.sqp_damping
        merit = self.Merit(problem, x)
        accepted = 0
        failed_qps = 0
        step_size = np.inf
        done = 0
        while done < iterations:
            done += 1
            step = self._Step(problem, x, radius, theta_free=True)
            if step is None:
                # A QP the solver could not finish: retry in a smaller region, fail if none works.
                failed_qps += 1
                radius *= 0.25
                if radius < 1e-4 or done == iterations:
                    if accepted == 0:
                        return x, SolveInfo(False, done, f"{self.solver_name}: QP failed", self.solver_name)
                    break
                continue
            delta, predicted, at_boundary = step
            step_size = float(np.max(np.abs(delta), initial=0.0))
            if step_size < p.sqp_step_tolerance or predicted < 1e-9 * (1.0 + merit):
                break
            candidate = self.OptimalWrenches(
                problem, self.RestoreContacts(problem, self._Apply(problem, x, delta, True))
            )
            new_merit = self.Merit(problem, candidate)
            if new_merit >= merit:
                # Second-order correction: the same QP with the constraints shifted by their
                # linearization error at the candidate (the Maratos effect of an exact penalty).
                shift = {}
                for constraint in problem.nonlinear_constraints:
                    G_theta, G_w = constraint.compute_jacobian(x)
                    free = problem.free_wrench_columns
                    scale = problem.WrenchScale(x.wrench_names)[free]
                    linear = problem.Value(constraint, x) + np.hstack([G_theta, G_w[:, free] * scale]) @ delta
                    shift[id(constraint)] = problem.Value(constraint, self._Apply(problem, x, delta, True)) - linear
                corrected = self._Step(problem, x, radius, theta_free=True, shift=shift)
                if corrected is not None:
                    done += 1
                    soc = self._Apply(problem, x, corrected[0], theta_free=True)
                    soc = self.OptimalWrenches(problem, self.RestoreContacts(problem, soc))
                    soc_merit = self.Merit(problem, soc)
                    if soc_merit < new_merit:
                        candidate, new_merit = soc, soc_merit
            if new_merit < merit:
                if (merit - new_merit) > 0.75 * predicted and at_boundary:
                    radius = min(2.0 * radius, 2.0)
                x, merit = candidate, new_merit
                accepted += 1
                self._damping = max(self._damping / 3.0, 1e-6)
            else:
                self._damping *= 10.0
                radius *= 0.25
                if radius < 1e-4:
                    break
        status = f"{self.solver_name}: {done} QP(s), {accepted} accepted, step {step_size:.1e}, merit {merit:.4g}"
        if failed_qps:
            status += f", {failed_qps} QP(s) failed"
        violations = problem.Violations(x)
        if violations and max(violations) > 1.0:
            status += f", constraint violation {max(violations):.2g} units"
        return x, SolveInfo(True, done, status, self.solver_name)

    def RestoreContacts(self, problem: PoseProblem, x: Configuration, iterations: int = 3) -> Configuration:
        """Gauss-Newton steps (least-norm in theta) back onto the contact feet's poses: a
        linearized step leaves them off by its second-order error (millimetres)."""
        constraints = [problem.contact_position, problem.contact_orientation]
        if not problem.contact_position.tasks:
            return x
        for _ in range(iterations):
            error = np.concatenate([problem.Value(c, x) for c in constraints])
            if np.max(np.abs(error)) < 1e-10:
                break
            J = np.vstack([c.compute_jacobian(x)[0] for c in constraints])
            x = x.Integrate(-np.linalg.lstsq(J, error, rcond=None)[0])
        return x

    def OptimalWrenches(self, problem: PoseProblem, x: Configuration) -> Configuration:
        """The exact optimum over the free wrenches with theta fixed (x itself if it fails)."""
        if len(problem.free_wrench_columns) == 0:
            return x
        step = self._Step(problem, x, 0.0, theta_free=False)
        return x if step is None else self._Apply(problem, x, step[0], theta_free=False)

    def Merit(self, problem: PoseProblem, x: Configuration) -> float:
        return problem.Objective(x) + self.params.constraint_penalty * problem.Penalty(x)

    def _Apply(self, problem, x: Configuration, delta: np.ndarray, theta_free: bool) -> Configuration:
        nt = problem.model.num_theta if theta_free else 0
        free = problem.free_wrench_columns
        dw = np.zeros(x.num_wrench)
        dw[free] = delta[nt : nt + len(free)] * problem.WrenchScale(x.wrench_names)[free]
        dtheta = delta[:nt] if theta_free else np.zeros(problem.model.num_theta)
        return x.Integrate(dtheta, dw)

    def _Step(self, problem: PoseProblem, x: Configuration, radius: float, theta_free: bool, shift=None):
        """The QP step (theta and free wrenches, or the free wrenches alone), its
        predicted merit decrease, and whether it reached the trust region."""
        p = self.params
        m = problem.model
        nt = m.num_theta if theta_free else 0
        free = problem.free_wrench_columns
        scale = problem.WrenchScale(x.wrench_names)[free]
        nw = len(free)

        def Columns(term, jacobian):
            if theta_free:
                J_theta, J_w = jacobian(x)
                return np.hstack([J_theta, J_w[:, free] * scale])
            return term.compute_wrench_jacobian(x)[:, free] * scale

        residuals, rows = [], []
        for task in problem.tasks:
            if not theta_free and not task.depends_on_wrench:
                continue
            residuals.append(task.weights * problem.Error(task, x))
            rows.append(task.weights[:, None] * Columns(task, task.compute_jacobian))
        r = np.concatenate(residuals) if residuals else np.zeros(0)
        A = np.vstack(rows) if rows else np.zeros((0, nt + nw))
        constraints = [c for c in problem.nonlinear_constraints if theta_free or c.depends_on_wrench]
        ns = len(constraints)
        n = nt + nw + ns
        H = np.zeros((n, n))
        g = np.zeros(n)
        # The proximal damping regularizes the linearized step; the wrench projection is an
        # exact QP (its terms are linear in w) and needs only a trace of it.
        damping = self._damping if theta_free else 1e-9
        H[: nt + nw, : nt + nw] = A.T @ A + damping * np.eye(nt + nw)
        g[: nt + nw] = A.T @ r
        g[nt + nw :] = p.constraint_penalty
        lower = np.full(n, -np.inf)
        upper = np.full(n, np.inf)
        if theta_free:
            angle = p.trust_region_angle * radius
            translation = p.trust_region_translation * radius
            lower[0:3], upper[0:3] = -angle, angle
            lower[3:6], upper[3:6] = -translation, translation
            j = m.joints
            theta_joints = x.q[j.q_index[: j.num_body_joints]]
            lower[6:nt] = np.clip(problem.joint_lower - theta_joints, -angle, angle)
            upper[6:nt] = np.clip(problem.joint_upper - theta_joints, -angle, angle)
        lower[nt + nw :] = 0.0
        linear_rows, linear_lower, linear_upper = [], [], []
        before = 0.5 * float(r @ r)
        for c, constraint in enumerate(constraints):
            value = problem.Value(constraint, x)
            if shift is not None:
                value = value + shift[id(constraint)]
            before += p.constraint_penalty * max(
                0.0, problem.Violation(constraint, x) - problem.constraint_tolerances[id(constraint)]
            )
            near = problem.NearActiveRows(constraint, value)
            if not np.any(near):
                continue
            G = Columns(constraint, constraint.compute_jacobian)[near]
            unit = np.broadcast_to(problem.constraint_units[id(constraint)], value.shape)[near]
            slack = np.zeros((G.shape[0], ns))
            slack[:, c] = unit
            # lower - tol <= g + G d + u s  and  g + G d - u s <= upper + tol: the QP asks no
            # more than the merit function rewards (tol: constraint_tolerances, in units);
            # not for the contacts and the balance, which each step restores exactly.
            restored = constraint in (problem.contact_position, problem.contact_orientation, problem.balance)
            tolerance = 0.0 if restored else problem.constraint_tolerances[id(constraint)] * unit
            low = (constraint.lower - value)[near] - tolerance
            high = (constraint.upper - value)[near] + tolerance
            has_low, has_high = np.isfinite(low), np.isfinite(high)
            if np.any(has_low):
                linear_rows.append(np.hstack([G, slack])[has_low])
                linear_lower.append(low[has_low])
                linear_upper.append(np.full(int(has_low.sum()), np.inf))
            if np.any(has_high):
                linear_rows.append(np.hstack([G, -slack])[has_high])
                linear_lower.append(np.full(int(has_high.sum()), -np.inf))
                linear_upper.append(high[has_high])
        for constraint in problem.linear_constraints:
            if constraint.lower.size == 0:
                continue
            value = constraint.compute_value(x)
            G_w = constraint.compute_wrench_jacobian(x)[:, free] * scale
            linear_rows.append(np.hstack([np.zeros((len(value), nt)), G_w, np.zeros((len(value), ns))]))
            linear_lower.append(constraint.lower - value)
            linear_upper.append(constraint.upper - value)
        prog = MathematicalProgram()
        d = prog.NewContinuousVariables(n, "d")
        prog.AddQuadraticCost(H, g, d, is_convex=True)
        prog.AddBoundingBoxConstraint(lower, upper, d)
        if linear_rows:
            prog.AddLinearConstraint(
                np.vstack(linear_rows), np.concatenate(linear_lower), np.concatenate(linear_upper), d
            )
        result = self._solver.Solve(prog, None, self._options)
        if not result.is_success():
            return None
        delta = result.GetSolution(d)
        after = 0.5 * float(np.sum((r + A @ delta[: nt + nw]) ** 2)) + float(g[nt + nw :] @ delta[nt + nw :])
        at_boundary = theta_free and bool(np.any(np.isclose(np.abs(delta[:nt]), np.abs(upper[:nt]), rtol=1e-3)))
        return delta[: nt + nw], before - after, at_boundary


# ------------------------------------------------------------------ NLP backend
class NlpBackend:
    r"""The full nonlinear program on the plant's q (fingers fixed by equal bounds; they
    are not degrees of freedom) and the scaled wrenches :math:`\hat w`, by SNOPT or IPOPT."""

    def __init__(self, params: OptPoseGeneratorParams, model: PoseModel):
        self.params = params
        self.model = model
        self._drake_context = model.plant.CreateDefaultContext()
        if params.nlp_solver == "snopt":
            self._solver = SnoptSolver()
            self._options = SolverOptions()
            sid = SnoptSolver.id()
            self._options.SetOption(sid, "Major optimality tolerance", params.nlp_optimality_tolerance)
            self._options.SetOption(sid, "Major feasibility tolerance", params.nlp_feasibility_tolerance)
            self._options.SetOption(sid, "Major iterations limit", params.nlp_major_iterations)
            self._options.SetOption(sid, "Iterations limit", 100000)
            self._options.SetOption(sid, "Superbasics limit", 1000)
            # SNOPT keeps a limited-memory BFGS (10 updates) above 75 variables; this problem
            # has ~80 and a wide curvature spread (feet 300/m vs torques 1/100 N m): full memory.
            self._options.SetOption(sid, "Hessian full memory", 1)
            # Stabler LU factors of the basis (defaults 3.99): warm starts on active bounds
            # otherwise end now and then in INFO 44, an ill-conditioned null-space basis.
            self._options.SetOption(sid, "LU factor tolerance", 2.0)
            self._options.SetOption(sid, "LU update tolerance", 2.0)
            if params.nlp_time_limit > 0:
                self._options.SetOption(sid, "Time limit", params.nlp_time_limit)
        elif params.nlp_solver == "ipopt":
            self._solver = IpoptSolver()
            self._options = SolverOptions()
            sid = IpoptSolver.id()
            self._options.SetOption(sid, "tol", params.nlp_optimality_tolerance)
            self._options.SetOption(sid, "constr_viol_tol", params.nlp_feasibility_tolerance)
            self._options.SetOption(sid, "max_iter", params.nlp_major_iterations)
            self._options.SetOption(sid, "print_level", 0)
            self._options.SetOption(sid, "mu_strategy", "adaptive")
            # Drake gives IPOPT no Hessian: its L-BFGS starts from a stiff constant guess
            # (the least-squares curvature is ~1e4 along the kinematic tasks), else the
            # first steps are metres long and it never settles.
            self._options.SetOption(sid, "limited_memory_max_history", 50)
            self._options.SetOption(sid, "limited_memory_initialization", "constant")
            self._options.SetOption(sid, "limited_memory_init_val", 1e4)
            # L-BFGS reaches the optimum fast but certifies it slowly: stop at an acceptable
            # point (objective settled, dual infeasibility 1e-3 of its scale).
            self._options.SetOption(sid, "acceptable_tol", 1e-3)
            self._options.SetOption(sid, "acceptable_iter", 10)
            self._options.SetOption(sid, "acceptable_obj_change_tol", 1e-7)
            if params.nlp_time_limit > 0:
                self._options.SetOption(sid, "max_wall_time", params.nlp_time_limit)
        else:
            raise ValueError(f"unknown nlp_solver {params.nlp_solver!r}")
        self.solver_name = params.nlp_solver
        self._cache_key = None
        self._cache_value = None
        self._gradient_evaluations = 0

    def Build(self, problem: PoseProblem, x: Configuration):
        """The MathematicalProgram (and its q and scaled-wrench variables), initial guess x."""
        m = self.model
        plant, j = m.plant, m.joints
        nq = plant.num_positions()
        names = problem.wrench_names
        scale = problem.WrenchScale(names)
        nw = len(scale)
        prog = MathematicalProgram()
        q = prog.NewContinuousVariables(nq, "q")
        w_hat = prog.NewContinuousVariables(nw, "w")
        # Bounds: body joints within their task limits, fingers fixed, pelvis near the feet.
        lower = np.full(nq, -np.inf)
        upper = np.full(nq, np.inf)
        body_q = j.q_index[: j.num_body_joints]
        lower[body_q], upper[body_q] = problem.joint_lower, problem.joint_upper
        fingers = j.q_index[j.num_body_joints :]
        lower[fingers] = upper[fingers] = x.q[fingers]
        base = j.floating_q.start
        lower[base + 4 : base + 7] = x.q[base + 4 : base + 7] - 2.0
        upper[base + 4 : base + 7] = x.q[base + 4 : base + 7] + 2.0
        prog.AddBoundingBoxConstraint(lower, upper, q)
        AddUnitQuaternionConstraintOnPlant(plant, q, prog)
        context = self._drake_context
        scaling = self.params.nlp_objective_scale
        # Kinematic tasks as Drake costs: 0.5 w_p^2 |p - p_tgt|^2 and w_o^2 (1 - cos angle)
        # (= 0.5 w_o^2 angle^2 near the target).
        for task in problem.tasks:
            if not isinstance(task, FrameTask):
                continue
            frame = m.frames[task.frame_name]
            if task.position_weight > 0:
                C = 0.5 * scaling * task.position_weight**2 * np.eye(3)
                prog.AddCost(PositionCost(plant, m.world, task.target.translation(), frame, np.zeros(3), C, context), q)
            if task.orientation_weight > 0:
                prog.AddCost(
                    OrientationCost(
                        plant,
                        m.world,
                        task.target.rotation(),
                        frame,
                        RotationMatrix(),
                        scaling * task.orientation_weight**2,
                        context,
                    ),
                    q,
                )
        variables = np.concatenate([q, w_hat])
        statics = problem.statics_tasks

        def Evaluate(values: np.ndarray) -> Configuration:
            key = values.tobytes()
            if key != self._cache_key:
                w = (values[nq:] * scale).reshape(len(names), 6)
                self._cache_key, self._cache_value = key, Configuration(m, values[:nq], names, w)
            return self._cache_value

        def Mapping(values: np.ndarray) -> np.ndarray:
            """d theta / d q at these values (once per evaluated point)."""
            x_ = Evaluate(values)
            return x_.Memo("theta_from_q", lambda: m.ThetaVelocityFromQDot(values[:nq]))

        def StaticsCost(z):
            values, dz = _Split(z)
            x_ = Evaluate(values)
            total = 0.0
            g_theta, g_w = np.zeros(m.num_theta), np.zeros(nw)
            for task in statics:
                r = task.weights * task.compute_error(x_)
                total += 0.5 * float(r @ r)
                if dz is not None:
                    J_theta, J_w = task.compute_jacobian(x_)
                    g_theta += (task.weights * r) @ J_theta
                    g_w += (task.weights * r) @ J_w
            if dz is None:
                return scaling * total
            self._gradient_evaluations += 1
            gradient = np.r_[g_theta @ Mapping(values), g_w * scale]
            return InitializeAutoDiff(np.array([scaling * total]), (scaling * gradient @ dz)[None, :])[0, 0]

        prog.AddCost(StaticsCost, variables)
        # Contact feet: Drake's PositionConstraint (equal bounds) for the positions; the
        # orientation rows (axis-angle, smooth at zero, unlike OrientationConstraint's
        # angle bound) stay with the Python constraint.
        for task in problem.contact_position.tasks:
            p_target = task.target.translation()
            prog.AddConstraint(
                PositionConstraint(plant, m.world, p_target, p_target, m.frames[task.frame_name], np.zeros(3), context),
                q,
            )
        constraints = [c for c in problem.nonlinear_constraints if c is not problem.contact_position]
        # Link pairs far apart at the warm start (a solve moves the links a few centimetres)
        # are left out, which saves most closest-point computations.
        far = problem.link_distance.lower + 0.3
        near = [
            p
            for p, d in zip(problem.link_distance.pairs, problem.link_distance.compute_value(x), strict=True)
            if d < far[0]
        ]
        constraints = [
            LinkDistanceConstraint(near, problem.params.link_distance_margin) if c is problem.link_distance else c
            for c in constraints
        ]
        constraints = [c for c in constraints if c.lower.size]
        if constraints:
            c_lower = np.concatenate([c.lower for c in constraints])
            c_upper = np.concatenate([c.upper for c in constraints])

            def StaticsConstraints(z):
                values, dz = _Split(z)
                x_ = Evaluate(values)
                g = np.concatenate([c.compute_value(x_) for c in constraints])
                if dz is None:
                    return g
                jacobians = [c.compute_jacobian(x_) for c in constraints]
                J_theta = np.vstack([J[0] for J in jacobians])
                J_w = np.vstack([J[1] for J in jacobians])
                J = np.hstack([J_theta @ Mapping(values), J_w * scale[None, :]])
                return InitializeAutoDiff(g, J @ dz)

            prog.AddConstraint(StaticsConstraints, c_lower, c_upper, variables, description="statics")
        for constraint in problem.linear_constraints + [problem.target_wrench]:
            if constraint.lower.size == 0:
                continue
            A = constraint.matrix(names) * scale[None, :]
            prog.AddLinearConstraint(A, constraint.lower, constraint.upper, w_hat)
        prog.SetInitialGuess(q, x.q)
        x_w = x.w.ravel() if x.wrench_names == names else np.zeros(nw)
        prog.SetInitialGuess(w_hat, x_w / scale if nw else np.zeros(0))
        self._cache_key = None
        return prog, q, w_hat, scale

    def Solve(self, problem: PoseProblem, x: Configuration):
        solution, info, numerical = self._SolveOnce(problem, x)
        if not info.success and numerical:
            # SNOPT's basis factorization sometimes fails at a warm start sitting exactly on
            # its bounds (INFO 41-44, after a few evaluations): retry once from just inside.
            j = self.model.joints
            q = x.q.copy()
            body = j.q_index[: j.num_body_joints]
            q[body] = np.clip(q[body], problem.joint_lower + 1e-4, problem.joint_upper - 1e-4)
            retry, retry_info, _ = self._SolveOnce(problem, Configuration(self.model, q, x.wrench_names, x.w))
            retry_info.status = f"{retry_info.status} (retried after: {info.status})"
            retry_info.iterations += info.iterations
            solution, info = retry, retry_info
        return solution, info

    def _SolveOnce(self, problem: PoseProblem, x: Configuration):
        m = self.model
        names = problem.wrench_names
        prog, q, w_hat, scale = self.Build(problem, x)
        nw = len(scale)
        self._gradient_evaluations = 0
        result = self._solver.Solve(prog, None, self._options)
        q_opt = result.GetSolution(q)
        w_opt = (result.GetSolution(w_hat) * scale).reshape(len(names), 6) if nw else np.zeros((0, 6))
        solution = Configuration(m, q_opt, names, w_opt)
        details = result.get_solver_details()
        finite = bool(np.all(np.isfinite(q_opt)) and np.all(np.isfinite(w_opt)))
        ok = result.is_success() and finite
        cost = result.get_optimal_cost() / self.params.nlp_objective_scale
        status = f"{self.solver_name}: {result.get_solution_result().name}, cost {cost:.4g}"
        if not ok and finite and result.get_solution_result() == SolutionResult.kIterationLimit:
            # Out of iterations (or time) at a feasible point: better than the last tick's.
            ok = not result.GetInfeasibleConstraintNames(prog, 1e-5)
            status += ", not converged, feasible" if ok else ", not converged, infeasible"
        numerical = False
        if hasattr(details, "info"):
            status += f" (SNOPT info {details.info})"
            numerical = int(details.info) in (41, 42, 43, 44)
        # Neither solver's details give an iteration count: report gradient evaluations.
        status += f", {self._gradient_evaluations} gradient evaluations"
        return solution, SolveInfo(bool(ok), self._gradient_evaluations, status, self.solver_name), numerical


def _Split(z):
    """(values, d values / d variables or None) of a Python cost's argument."""
    if z.dtype == object:
        return ExtractValue(z).ravel(), ExtractGradient(z)
    return np.asarray(z, dtype=float), None


# ------------------------------------------------------------------ the system
class OptPoseGenerator(LeafSystem):
    """Optimization Pose Generator: a statically balanced, torque-minimizing whole-body
    posture and its contact wrenches from the end-effector targets (see module doc).

    Inputs: ``targets`` (EndEffectorTargets); ``contact_mode`` (ContactMode, double
    support when unconnected); ``hand_wrench_reference`` (12: right hand [torque; force],
    left hand [torque; force], world frame, applied to the robot; a hand with an all-zero
    wrench or an unconnected port exerts no force); ``q_fingers`` (12 finger angles in
    wbil order; unconnected: the initial posture's). Output ``pose_solution``
    (PoseSolution), the abstract state, updated every ``period``: a zero-order hold.
    Before the targets are valid it is the initial posture; when a tick fails (solver
    failure, non-finite inputs, an exception) it holds the last good solution with
    ``held=True`` and the reason in ``status``, and counts the failure.

    .. pydrake_system::

        name: OptPoseGenerator
        input_ports:
        - targets
        - contact_mode
        - hand_wrench_reference
        - q_fingers
        output_ports:
        - pose_solution

    Args:
        params: OptPoseGeneratorParams.
        q_initial: the initial posture's joint angles (wbil order, 45); default the reset posture.
        X_WPelvis_initial: the initial pelvis pose; default upright at RESET_PELVIS_HEIGHT
            (the reset posture's feet then stand flat on z = 0).
    """

    def __init__(
        self,
        params: OptPoseGeneratorParams | None = None,
        q_initial: np.ndarray | None = None,
        X_WPelvis_initial: RigidTransform | None = None,
    ):
        super().__init__()
        self._params = params or OptPoseGeneratorParams()
        plant, model = MakeControllerPlant()
        self._model = PoseModel(plant, model, self._params.link_capsules)
        j = self._model.joints
        q_plant = j.ResetPositions(X_WPelvis_initial)
        if q_initial is not None:
            q_plant = j.SetJointPositions(q_plant, np.asarray(q_initial, dtype=float))
        self._q_initial_plant = q_plant
        nominal = j.JointPositions(q_plant)[: j.num_body_joints] if q_initial is not None else None
        if nominal is None:
            nominal = j.FromDict(ResetPosture())[: j.num_body_joints]
        self._problem = PoseProblem(self._model, self._params, nominal)
        statics_params = copy.copy(self._params)
        statics_params.kinematics_only = False
        self._statics_problem = PoseProblem(self._model, statics_params, nominal)
        self._sqp = SqpBackend(self._params)
        self._nlp = NlpBackend(self._params, self._model) if self._params.backend == "nlp" else None
        if self._params.backend not in ("sqp", "nlp"):
            raise ValueError(f"unknown backend {self._params.backend!r}")
        self._initial = self._ToSolution(
            Configuration(self._model, q_plant),
            SolveInfo(False, 0, "initial posture: waiting for valid targets", ""),
            contact_feet=FEET,
            solve_ms=0.0,
            failures=0,
        )

        self._targets_port = self.DeclareAbstractInputPort(
            name="targets", model_value=AbstractValue.Make(EndEffectorTargets())
        )
        self._contact_mode_port = self.DeclareAbstractInputPort(
            name="contact_mode", model_value=AbstractValue.Make(ContactMode())
        )
        self._hand_wrench_port = self.DeclareVectorInputPort(name="hand_wrench_reference", size=12)
        self._q_fingers_port = self.DeclareVectorInputPort(name="q_fingers", size=len(HAND_JOINT_NAMES))
        self._solution_index = self.DeclareAbstractState(AbstractValue.Make(copy.deepcopy(self._initial)))
        self.DeclareStateOutputPort("pose_solution", self._solution_index)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_sec=self._params.period, offset_sec=0.0, update=self._Update)

    # ----------------------------------------------------------------- access
    @property
    def params(self) -> OptPoseGeneratorParams:
        return self._params

    @property
    def model(self) -> PoseModel:
        return self._model

    @property
    def problem(self) -> PoseProblem:
        return self._problem

    def InitialSolution(self) -> PoseSolution:
        return copy.deepcopy(self._initial)

    def TargetsFromSolution(self, solution: PoseSolution | None = None) -> EndEffectorTargets:
        """Valid targets at a posture's own end-effector poses (default: the initial posture)."""
        x = self.ToConfiguration(solution or self._initial)
        return EndEffectorTargets(
            X_W={name: x.Pose(name) for name in HANDS + FEET},
            R_WHead=x.Pose("head").rotation(),
            R_WRoot=x.Pose("root").rotation(),
            valid=True,
        )

    def ToConfiguration(self, solution: PoseSolution, wrench_names=None) -> Configuration:
        """The optimizer's point for a PoseSolution (its wrenches, or the named ones)."""
        j = self._model.joints
        q = j.SetJointPositions(j.ResetPositions(solution.X_WPelvis), solution.q)
        names = tuple(solution.wrenches) if wrench_names is None else tuple(wrench_names)
        w = np.array([solution.wrenches.get(n, np.zeros(6)) for n in names]).reshape(len(names), 6)
        return Configuration(self._model, q, names, w)

    def JointTorques(self, solution: PoseSolution) -> np.ndarray:
        """The static body-joint torques (33) that hold the solution's posture with its
        wrenches: tau = -(tau_g + sum J^T w)."""
        return -self.ToConfiguration(solution).GeneralizedForce()[6:]

    # ------------------------------------------------------------------ solve
    def Solve(
        self,
        targets: EndEffectorTargets,
        contact_mode: ContactMode | None = None,
        hand_wrenches: np.ndarray | None = None,
        warm_start: PoseSolution | None = None,
        q_fingers: np.ndarray | None = None,
        iterations: int | None = None,
    ) -> PoseSolution:
        """One OPG solve without a Diagram (tests, benchmarks, notebooks); never raises.

        Args:
            targets: the end-effector targets; invalid targets keep ``warm_start``.
            contact_mode: the Foot Step Commander's mode (default double support).
            hand_wrenches: the 12-vector of ``hand_wrench_reference`` (default none).
            warm_start: the last solution (default the initial posture).
            q_fingers: finger angles (12) or None to keep the warm start's.
            iterations: QPs for the sqp backend (default ``params.sqp_iterations``).
        """
        start = time.perf_counter()
        previous = warm_start if warm_start is not None else self._initial
        if not targets.valid:
            solution = copy.copy(previous)
            solution.status = "waiting for valid targets" if previous is self._initial else previous.status
            return solution
        try:
            reason = _NonFinite(targets, hand_wrenches, q_fingers)
            if reason:
                return self._Hold(previous, f"rejected: non-finite {reason}")
            contact_mode = contact_mode or ContactMode()
            feet = tuple(f"{side}_foot" for side in ("right", "left") if side in contact_mode.contact_links())
            references = {}
            if hand_wrenches is not None:
                hand_wrenches = np.asarray(hand_wrenches, dtype=float)
                for hand, where in HAND_WRENCH_SLICES.items():
                    if np.any(hand_wrenches[where] != 0.0):
                        references[hand] = hand_wrenches[where]
            x = self.ToConfiguration(previous, wrench_names=())
            if q_fingers is not None:
                j = self._model.joints
                q = x.q.copy()
                q[j.q_index[j.num_body_joints :]] = q_fingers
                x = Configuration(self._model, q)
            problem = self._problem
            problem.Setup(targets, feet, references, x)
            x = Configuration(self._model, x.q, problem.wrench_names, problem.InitialWrenches(previous.wrenches))
            if self._params.backend == "nlp":
                x, info = self._nlp.Solve(problem, x)
            else:
                x, info = self._sqp.Solve(problem, x, iterations or self._params.sqp_iterations)
            if not info.success:
                return self._Hold(previous, f"held: {info.status}", info)
            if self._params.kinematics_only:
                x = self._WrenchesForPosture(x, targets, feet, references)
            return self._ToSolution(x, info, feet, (time.perf_counter() - start) * 1e3, previous.failures)
        except Exception as error:  # noqa: BLE001 -- never raise into the simulator
            return self._Hold(previous, f"held: exception {type(error).__name__}: {error}")

    def _WrenchesForPosture(self, x: Configuration, targets, feet, references) -> Configuration:
        """Plain IK reports the torque-minimizing wrenches for its posture (theta fixed:
        one exact QP with the OPG's statics terms and constraints)."""
        statics = self._statics_problem
        statics.Setup(targets, feet, references, x)
        x = Configuration(self._model, x.q, statics.wrench_names, statics.InitialWrenches({}))
        return self._sqp.OptimalWrenches(statics, x)

    def _Hold(self, previous: PoseSolution, status: str, info: SolveInfo | None = None) -> PoseSolution:
        held = copy.copy(previous)
        held.held = True
        held.success = False
        held.status = status
        held.failures = previous.failures + 1
        if info is not None:
            held.solver, held.iterations = info.solver, info.iterations
        return held

    def _ToSolution(self, x: Configuration, info: SolveInfo, contact_feet, solve_ms: float, failures: int):
        j = self._model.joints
        base = j.floating_q.start
        quaternion = x.q[base : base + 4]
        X_WPelvis = RigidTransform(
            RotationMatrix(Quaternion(quaternion / np.linalg.norm(quaternion))), x.q[base + 4 : base + 7]
        )
        errors = []
        for name in HANDS:
            task = self._problem.frame_tasks[name]
            if task in self._problem.active_frames:
                errors.append(np.linalg.norm(task.target.translation() - x.Pose(name).translation()))
        status = info.status
        if errors and info.success:
            status += f", hand error {max(errors) * 100:.1f} cm"
        return PoseSolution(
            q=j.JointPositions(x.q),
            X_WPelvis=X_WPelvis,
            wrenches={name: x.w[k].copy() for k, name in enumerate(x.wrench_names)},
            contact_links=tuple(contact_feet),
            success=info.success,
            held=False,
            status=status,
            solver=info.solver,
            iterations=info.iterations,
            solve_ms=solve_ms,
            failures=failures,
        )

    # ---------------------------------------------------------------- update
    def _Update(self, context, state):
        previous = context.get_abstract_state(self._solution_index).get_value()
        try:
            targets = self._targets_port.Eval(context) if self._targets_port.HasValue(context) else EndEffectorTargets()
            mode = self._contact_mode_port.Eval(context) if self._contact_mode_port.HasValue(context) else ContactMode()
            wrenches = self._hand_wrench_port.Eval(context) if self._hand_wrench_port.HasValue(context) else None
            fingers = self._q_fingers_port.Eval(context) if self._q_fingers_port.HasValue(context) else None
            solution = self.Solve(targets, mode, wrenches, previous, fingers)
        except Exception as error:  # noqa: BLE001 -- never raise into the simulator
            solution = self._Hold(previous, f"held: exception {type(error).__name__}: {error}")
        solution.time = context.get_time()
        state.get_mutable_abstract_state(self._solution_index).set_value(solution)


def _NonFinite(targets: EndEffectorTargets, hand_wrenches, q_fingers) -> str:
    for name, X in targets.X_W.items():
        if not np.all(np.isfinite(X.GetAsMatrix34())):
            return f"target {name}"
    for name, R in (("R_WHead", targets.R_WHead), ("R_WRoot", targets.R_WRoot)):
        if not np.all(np.isfinite(R.matrix())):
            return f"target {name}"
    if hand_wrenches is not None and not np.all(np.isfinite(hand_wrenches)):
        return "hand wrench reference"
    if q_fingers is not None and not np.all(np.isfinite(q_fingers)):
        return "finger angles"
    return ""
