r"""The Whole Body Controller: balance, contact forces and gravity compensation.

The paper's WBC takes the whole-body joint command (q_hfpg), the IMU, the force
sensors and the encoders, and

1. updates the hands' exerted-force targets from the wrist sensors,
2. overwrites the COM position from the exerted force and the current feet,
3. holds the links in contact with the environment in place,
4. computes the feet's target forces and outputs joint torques
   (PD on the joint angles + J^T f + gravity compensation),

and, on a foot switch from the Foot Step Commander, moves the COM over the
stance foot before the swing foot leaves the ground (and back after it lands).

Here each tick (500 Hz):

- **Command safety.** A non-finite or mis-sized command is rejected (the last
  good one is held and ``status.command_rejected`` says so); joint targets are
  clamped to the position limits (with a margin) and rate-limited to the
  velocity limits.
- **Hand forces** (item 1): ``f_env = R_WS f_S + m_hand g`` (the sensor reads the
  hand's own weight plus what the environment does to the hand), low-passed.
- **COM overwrite** (item 2): with :math:`M = \sum_h (p_h - p_0) \times f_h` the
  hands' moment about the nominal ZMP :math:`p_0`, static balance needs
  :math:`c_x = p_{0x} - M_y / (m g)`, :math:`c_y = p_{0y} + M_x / (m g)`:
  holding a load in front moves the COM back.
- **Stabilizer** (DCM feedback in the spirit of auto_stabilizer, our own code):
  :math:`\xi = c + \dot c / \omega`, :math:`\omega = \sqrt{g / z_c}`. The COM
  target is :math:`c^* = c_0 + c_{load} + c_{int} - k_\xi (\xi - \xi_{ref})`,
  where :math:`c_{int}` integrates the measured ZMP error (model errors, unknown
  loads). Moving the COM target against the DCM error moves the ZMP toward the
  DCM through the stiff joint servos.
- **Support links held** (item 3): a one-step Gauss-Newton inverse kinematics of
  the floating base and both legs puts the support feet at their held world
  poses, the COM at :math:`c^*`, the pelvis upright at the commanded height over
  the feet, and a swinging foot at its commanded pose relative to the stance
  foot. The upper body follows the command.
- **Contact forces and torques** (item 4): a QP (MathematicalProgram, OSQP)
  distributes the wrench that balances gravity and the hand forces over the
  support feet, with friction-pyramid and centre-of-pressure limits; the joint
  feedforward is :math:`u = -B^T(\tau_g + J_{feet}^T F + J_{hands}^T F_{hands})`.
  The actuators' implicit PD tracks the joint targets.
- **Press limit** (``hand_press_limit``): a hand that presses down on something with more
  than the limit yields upward (an admittance: the upward offset of its command integrates
  the excess force), and the feedforward carries no more than the limit of an upward push.
- **Support changes:** double -> shift COM over the stance foot (minimum-jerk,
  ``com_shift_time``) -> release the swing foot when its ankle sensor reads less
  than ``release_force`` -> single support -> (command level again) landing ->
  touch-down when the ankle sensor reads more than ``touchdown_force`` -> shift
  the COM back to the middle -> double.

Sensors and ground truth: joint angles and rates are the encoders'; hand and
foot wrenches and the ZMP are the force/torque sensors'; the floating base's pose
and velocity come from the simulator's state, where a real robot would run an
IMU + leg-odometry estimator (the IMU ports are not used yet).
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import MathematicalProgram, OsqpSolver, SolverOptions
from pydrake.systems.framework import LeafSystem
from wbil.models.jaxon import (
    END_EFFECTOR_FRAMES,
    FOOT_BODIES,
    HAND_BODIES,
    PELVIS_BODY,
    HandMass,
    MakeControllerPlant,
    RobotJoints,
)
from wbil.systems.messages import DOUBLE_SUPPORT, LEFT_SUPPORT, ContactMode, WbcStatus
from wbil.systems.support_polygon import (
    SOLE_X,
    SOLE_Y,
    ConvexPolygon,
    SoleCenter,
    SupportPolygon,
    ZmpFromFootWrenches,
)

G = 9.81
SIDES = ("left", "right")
# Thigh and shank length (m, jaxon_facts.md).
LEG_LINK_LENGTH = 0.38
# The ankle sensor sits 0.0175 m above the foot frame (jaxon_facts: -0.0825 vs -0.10).
ANKLE_SENSOR_ABOVE_FOOT = 0.0175


@dataclass
class WholeBodyControllerParams:
    """Args of WholeBodyController."""

    period: float = 0.002
    # The knee bend (rad) that a held foot's leg keeps at least (the pelvis is lowered as
    # needed), and the largest speed (m/s) of that lowering.
    pelvis_height_rate: float = 0.15
    # The largest speed (m/s) of the commanded pelvis height: above a 40 cm squat's
    # 0.25 m/s, so the pose generators' squat is followed without lag, but the learned
    # policy's 10 Hz steps are smoothed (unlimited, its box lift fell in 4 of 20 runs;
    # limited with the knee cap at 0.15 m/s the squat lagged 10 cm).
    pelvis_command_rate: float = 0.3
    knee_min: float = 0.3
    # The whole-body model update (Jacobians, the legs' Gauss-Newton IK step, the contact
    # QP) runs every ``model_update_divider`` ticks (100 Hz by default); the ticks between
    # run the sensing, the stabilizer and the command safety at the full rate, moving the
    # legs with the IK's linear COM sensitivity and holding the last feedforward torque.
    model_update_divider: int = 5
    # Time constant (s) of the first-order filter on the joint command (0: none).
    command_time_constant: float = 0.03
    # DCM feedback gain k_xi (dimensionless) and its COM correction limit (m).
    dcm_gain: float = 0.7
    velocity_time_constant: float = 0.01
    dcm_correction_limit: float = 0.08
    # ZMP-error integral gain (1/s) and limit (m).
    zmp_integral_gain: float = 0.1
    zmp_integral_limit: float = 0.06
    # Keep the COM target this far inside the support polygon (m).
    com_margin: float = 0.02
    # On two feet the COM rests where the commanded posture puts it relative to its feet,
    # shifted by com_bias_x (m, forward). (Room for pushes from behind comes from the
    # posture: the station's reset posture leans back 1.5 deg, its COM 1.2 cm ahead of
    # the sole centres, the toes 11.5 cm.)
    com_bias_x: float = 0.0
    # On one foot the COM rests this far (m, forward) ahead of the stance sole's centre.
    com_offset_x: float = 0.02
    # Natural frequency (rad/s) of the critically damped filter on the static COM target.
    com_filter_frequency: float = 2.0
    # Low-pass time constant of the hand force estimate (s) and the limit of the COM overwrite (m).
    hand_force_time_constant: float = 1.0
    hand_force_deadband: float = 15.0
    # Time constant (s) of the hand force estimate used by the feedforward torques. The
    # wrist sensors also read the inertial reaction of what the hands hold: fed forward
    # through a 0.02 s filter, it drove a 7.5 Hz sideways shake of the lifted 16 kg box
    # (ZMP hopping between the feet's outer edges); at 0.1 s it is gone.
    hand_force_fast_time_constant: float = 0.1
    load_offset_limit: float = 0.12
    # The hands' part of the COM overwrite may move the COM target toward the hands by at
    # most this much (m): hands pushed by what they touch (a box resting on its stand)
    # hold the robot up only as long as that thing stays put. Leaning on it 7 cm, a
    # learned policy's robot fell over the toes when the box slid off (docs/balance.md).
    # Loads that pull the hands (carrying) move the COM away from them, unlimited.
    hand_lean_limit: float = 0.02
    # The most a hand may press down on what it touches (N: the upward force the
    # environment puts on the hand, from its wrist sensor, filtered with
    # ``hand_press_time_constant``; inf: no limit, the controller of before). Above it the
    # hand yields upward (an admittance on the command): its upward offset grows at
    # ``hand_press_yield_rate`` (m/s per newton over the limit) and shrinks back at the
    # same rate per newton under it, never below zero (so it is zero, and the command
    # untouched, until a press passes the limit) nor above ``hand_press_yield_max`` (m).
    # The feedforward also carries at most this much of an upward push (_Feedforward).
    # Without the limit a hand commanded into a fixed surface presses with the surface's
    # contact stiffness: 8 cm into a table top reached 1132 N at the wrist and threw the
    # robot off its feet (the hand_press scenario); a cloth policy's fingers pressed its
    # table with 1014 N, both feet unloaded, and the robot fell (docs/balance.md, "A hand
    # pressing on a fixed surface"). 150 N is about an eighth of the robot's weight
    # (116 kg): statically, a hand pressing 0.3 m to the side of the feet then still
    # leaves the far foot loaded. The hands' inertial readings reach about 80 N in the
    # scripted tasks (the limit never acts there).
    hand_press_limit: float = 150.0
    hand_press_yield_rate: float = 1e-3
    hand_press_time_constant: float = 0.02
    hand_press_yield_max: float = 0.2
    # Support changes.
    com_shift_time: float = 1.0
    release_force: float = 40.0
    touchdown_force: float = 25.0
    swing_blend_time: float = 0.4
    # Contact QP: friction, minimum normal force (N), yaw-torque coefficient (m).
    friction: float = 0.6
    min_normal_force: float = 10.0
    yaw_torque_coefficient: float = 0.02
    # Joint limit margin (rad).
    joint_limit_margin: float = 0.01
    # IK weights.
    foot_weight: float = 100.0
    com_weight: float = 30.0
    pelvis_weight: float = 10.0
    ik_damping: float = 1e-4
    # Fall: pelvis below this height (m) or tilted more than this (rad).
    fall_height: float = 0.55
    fall_tilt: float = 0.7


@dataclass
class _WbcState:
    q_command: np.ndarray
    q_target: np.ndarray
    ik_q: np.ndarray
    X_WFoot_held: list
    phase: str = "double"
    stance: str = ""
    phase_start: float = 0.0
    com_from: np.ndarray = field(default_factory=lambda: np.zeros(2))
    com_to: np.ndarray = field(default_factory=lambda: np.zeros(2))
    swing_from: RigidTransform | None = None
    zmp_integral: np.ndarray = field(default_factory=lambda: np.zeros(2))
    hand_forces: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    # The same, lightly filtered and started at the first reading: the feedforward
    # carries the hands' actual load at once, while the COM plan follows the slow one.
    hand_forces_fast: np.ndarray = field(default_factory=lambda: np.zeros((2, 3)))
    # The rate-limited static COM target and the last COM target given to the IK (xy).
    com_static: np.ndarray = field(default_factory=lambda: np.zeros(2))
    com_command: np.ndarray = field(default_factory=lambda: np.zeros(2))
    com_velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))
    com_static_velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))
    status: WbcStatus = field(default_factory=WbcStatus)
    # The filtered joint command.
    q_smooth: np.ndarray | None = None
    # Multirate bookkeeping: tick counter, the leg angles and COM target of the last model
    # update, the legs' sensitivity to the COM target there (12 x 2), the held feedforward.
    tick: int = 0
    ik_q_leg: np.ndarray | None = None
    ik_c_target: np.ndarray = field(default_factory=lambda: np.zeros(2))
    ik_com_gain: np.ndarray | None = None
    u: np.ndarray | None = None
    qp_ok: bool = True
    # The measured ZMP and hand poses of the last model update.
    zmp: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    hands_W: list | None = None
    # The commanded posture's COM relative to its feet (xy, see _DoubleCenter).
    com_commanded_offset: np.ndarray = field(default_factory=lambda: np.zeros(2))
    # The leg IK's pelvis height target in two rate-limited parts: the commanded height
    # (m) and the knee cap's lowering of it (m, <= 0).
    pelvis_commanded: float | None = None
    pelvis_cap_lowering: float | None = None
    # The environment's upward force on each hand (N; left, right), filtered with
    # hand_press_time_constant; the hands' upward yield from the press limit (m, world);
    # the arm joints' offset (wbil joint order) that makes it, None while both are zero.
    hand_press: np.ndarray = field(default_factory=lambda: np.zeros(2))
    hand_yield: np.ndarray = field(default_factory=lambda: np.zeros(2))
    hand_yield_dq: np.ndarray | None = None

    def __deepcopy__(self, memo):
        # Drake copies abstract state with deepcopy on every update. The controller
        # never mutates these arrays in place (each update assigns new ones), so a
        # shallow copy is a faithful copy and keeps the 500 Hz tick cheap.
        twin = copy.copy(self)
        twin.status = copy.copy(self.status)
        return twin


_NO_LOAD = np.zeros(3)


def HandLeanLimited(c_hands: np.ndarray, toward_hands: np.ndarray, limit: float) -> np.ndarray:
    """The hands' COM offset (xy) with its component along ``toward_hands`` (the
    horizontal direction from the support to the hands) at most ``limit``; the rest as is."""
    norm = float(np.hypot(toward_hands[0], toward_hands[1]))
    if norm < 1e-6:
        return c_hands
    u = toward_hands / norm
    along = float(c_hands @ u)
    return c_hands - (along - limit) * u if along > limit else c_hands


def _Clip(x, lower, upper):
    """np.clip without its dispatch overhead (this runs many times per 2 ms tick)."""
    return np.minimum(np.maximum(x, lower), upper)


def _Finite(x) -> bool:
    """All entries finite (NaN and inf propagate into the sum; so would an overflow
    of absurdly large entries, which are rejected as well)."""
    return math.isfinite(float(np.sum(x)))


def _Moved(X: RigidTransform, X_held: RigidTransform, distance: float = 2e-4, angle: float = 1e-3) -> bool:
    """Whether a foot's measured pose left its held place (xy, yaw) by more than the tolerances."""
    d = X.translation()[:2] - X_held.translation()[:2]
    if d @ d > distance * distance:
        return True
    a, b = X.rotation().matrix(), X_held.rotation().matrix()
    return abs(math.atan2(a[1, 0], a[0, 0]) - math.atan2(b[1, 0], b[0, 0])) > angle


def _Toward(previous: float | None, value: float, max_step: float) -> float:
    """``value``, moved at most ``max_step`` from ``previous`` (``value`` itself at the start)."""
    if previous is None:
        return float(value)
    return previous + min(max(value - previous, -max_step), max_step)


def _MinimumJerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


def _RotationError(R_target: RotationMatrix, R: RotationMatrix) -> np.ndarray:
    """Axis-angle vector of R_target R^T (world frame)."""
    aa = (R_target @ R.inverse()).ToAngleAxis()
    return aa.axis() * aa.angle()


def _YawOnly(R: RotationMatrix) -> RotationMatrix:
    x = R.matrix()[:, 0]
    return RotationMatrix.MakeZRotation(math.atan2(x[1], x[0]))


def _LevelPose(X: RigidTransform, z: float) -> RigidTransform:
    """The pose flattened onto the ground plane z (yaw kept)."""
    p = X.translation().copy()
    p[2] = z
    return RigidTransform(_YawOnly(X.rotation()), p)


class WholeBodyController(LeafSystem):
    """Balances the robot while it executes a whole-body joint command (see module doc).

    .. pydrake_system::

        name: WholeBodyController
        input_ports:
        - q_command
        - contact_mode
        - state
        - left_ankle_wrench_measured
        - right_ankle_wrench_measured
        - left_wrist_wrench_measured
        - right_wrist_wrench_measured
        output_ports:
        - desired_state
        - actuation
        - p_WCom_estimated
        - p_WZmp_measured
        - support_state
        - fell
        - status

    Args:
        q_initial: initial joint command (wbil joint order, 45).
        x_initial: initial robot state [q; v] (robot model layout) to latch the feet.
        params: WholeBodyControllerParams.
    """

    def __init__(self, q_initial: np.ndarray, x_initial: np.ndarray, params: WholeBodyControllerParams | None = None):
        super().__init__()
        self._params = params or WholeBodyControllerParams()
        plant, model = MakeControllerPlant()
        self._plant = plant
        self._joints = RobotJoints(plant, model)
        self._measured = plant.CreateDefaultContext()
        self._ik = plant.CreateDefaultContext()
        self._command = plant.CreateDefaultContext()
        self._W = plant.world_frame()
        self._pelvis = plant.GetBodyByName(PELVIS_BODY, model)
        self._feet = [plant.GetFrameByName(END_EFFECTOR_FRAMES[f"{s}_foot"], model) for s in SIDES]
        # Hip pitch and ankle pitch axes (on the thigh and the ankle link): the leg's reach.
        leg = {"left": "LLEG", "right": "RLEG"}
        self._hip_frames = [plant.GetJointByName(f"{leg[s]}_JOINT2", model).frame_on_child() for s in SIDES]
        self._ankle_frames = [plant.GetJointByName(f"{leg[s]}_JOINT4", model).frame_on_child() for s in SIDES]
        self._hands = [plant.GetFrameByName(END_EFFECTOR_FRAMES[f"{s}_hand"], model) for s in SIDES]
        self._hand_bodies = [plant.GetBodyByName(HAND_BODIES[s], model) for s in SIDES]
        self._B = plant.MakeActuationMatrix()
        self._mass = plant.CalcTotalMass(self._measured)
        self._hand_mass = [HandMass(plant, model, side) for side in SIDES]
        # The sole below each ankle sensor (its weight is in the swing foot's reading).
        self._sole_mass = plant.GetBodyByName(FOOT_BODIES["left"], model).default_mass()
        nq, nv = plant.num_positions(), plant.num_velocities()
        j = self._joints
        n = j.num_joints
        self._leg_joints = np.array([j.index(name) for name in j.names if "LEG" in name])
        self._upper_joints = np.setdiff1d(np.arange(len(j.names)), self._leg_joints)
        # Each arm's joints (wbil order, left then right), for the hands' press yield.
        self._arm_joints = [
            np.array([j.index(name) for name in j.names if name.startswith(arm)]) for arm in ("LARM_", "RARM_")
        ]
        self._ik_columns = np.concatenate(
            [np.arange(j.floating_v.start, j.floating_v.stop), j.v_index[self._leg_joints]]
        )
        # Body joints keep a margin from their limits for the balance corrections; the
        # fingers may use their whole range (they rest at a limit).
        margin = np.where(np.arange(n) < j.num_body_joints, self._params.joint_limit_margin, 0.0)
        self._lower = j.lower + margin
        self._upper = j.upper - margin
        self._max_step = j.velocity_limit * self._params.period
        self._command_alpha = min(1.0, self._params.period / max(self._params.command_time_constant, 1e-9))

        q_initial = np.clip(np.asarray(q_initial, dtype=float), self._lower, self._upper)
        x_initial = np.asarray(x_initial, dtype=float)
        plant.SetPositionsAndVelocities(self._measured, x_initial)
        feet = [_LevelPose(f.CalcPoseInWorld(self._measured), 0.0) for f in self._feet]
        for k, foot in enumerate(feet):
            p = foot.translation().copy()
            p[2] = self._feet[k].CalcPoseInWorld(self._measured).translation()[2]
            feet[k] = RigidTransform(foot.rotation(), p)
        initial = _WbcState(
            q_command=q_initial.copy(),
            q_target=q_initial.copy(),
            ik_q=x_initial[:nq].copy(),
            X_WFoot_held=feet,
            q_smooth=q_initial.copy(),
        )
        initial.status.p_WCom = plant.CalcCenterOfMassPositionInWorld(self._measured)
        initial.com_static = initial.status.p_WCom[:2].copy()
        q_c = x_initial[:nq].copy()
        q_c[j.q_index] = q_initial
        q_c[j.floating_q] = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        plant.SetPositions(self._command, q_c)
        initial.com_commanded_offset = self._CommandedComOffset(
            self._command, [f.CalcPoseInWorld(self._command) for f in self._feet]
        )
        initial.com_command = initial.status.p_WCom[:2].copy()
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        self._x_desired_index = self.DeclareDiscreteState(np.concatenate([q_initial, np.zeros(n)]))
        self._u_index = self.DeclareDiscreteState(n)
        # [p_WCom (3), p_WZmp (3), support left/right (2), fell (1)]
        self._estimates_index = self.DeclareDiscreteState(9)

        self._q_command_port = self.DeclareVectorInputPort(name="q_command", size=n)
        self._contact_mode_port = self.DeclareAbstractInputPort(
            name="contact_mode", model_value=AbstractValue.Make(ContactMode())
        )
        self._state_port = self.DeclareVectorInputPort(name="state", size=nq + nv)
        self._ankle_ports = [self.DeclareVectorInputPort(name=f"{s}_ankle_wrench_measured", size=6) for s in SIDES]
        self._wrist_ports = [self.DeclareVectorInputPort(name=f"{s}_wrist_wrench_measured", size=6) for s in SIDES]
        self.DeclareStateOutputPort("desired_state", self._x_desired_index)
        self.DeclareStateOutputPort("actuation", self._u_index)
        self.DeclareVectorOutputPort("p_WCom_estimated", 3, self._CalcCom, {self.xd_ticket()})
        self.DeclareVectorOutputPort("p_WZmp_measured", 3, self._CalcZmp, {self.xd_ticket()})
        self.DeclareVectorOutputPort("support_state", 2, self._CalcSupport, {self.xd_ticket()})
        self.DeclareVectorOutputPort("fell", 1, self._CalcFell, {self.xd_ticket()})
        self.DeclareVectorOutputPort(
            "pelvis_reference",
            7,
            self._CalcPelvisReference,
            {self.abstract_state_ticket(self._state_index)},
        )
        self.DeclareAbstractOutputPort(
            "status",
            alloc=lambda: AbstractValue.Make(WbcStatus()),
            calc=self._CalcStatus,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)},
        )
        self._BuildContactQp()
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_sec=self._params.period, offset_sec=0.0, update=self._Update)

    # ------------------------------------------------------------------ outputs
    def _CalcCom(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._estimates_index).value()[0:3])

    def _CalcZmp(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._estimates_index).value()[3:6])

    def _CalcSupport(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._estimates_index).value()[6:8])

    def _CalcFell(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._estimates_index).value()[8:9])

    def _CalcPelvisReference(self, context, output):
        """The pelvis pose (quaternion wxyz, position) of the leg IK's model: where the
        controller is putting the base, on the held feet (no sensor noise, no sway)."""
        s: _WbcState = context.get_abstract_state(self._state_index).get_value()
        output.SetFromVector(s.ik_q[self._joints.floating_q])

    def _CalcStatus(self, context, output):
        output.set_value(context.get_abstract_state(self._state_index).get_value().status)

    @property
    def joints(self) -> RobotJoints:
        return self._joints

    @property
    def params(self) -> WholeBodyControllerParams:
        return self._params

    # ------------------------------------------------------------- contact QP
    def _BuildContactQp(self):
        r"""min sum_i |F_i - F_nom,i|^2_W + w_eq |A F - b|^2 with per-foot friction/CoP limits.

        Per foot, in its own frame (f, tau = R^T [f_W, tau_W] at the foot frame):
        f_z >= f_min, |f_x|, |f_y| <= mu f_z, x_min f_z <= -tau_y <= x_max f_z,
        y_min f_z <= tau_x <= y_max f_z, |tau_z| <= c f_z. The rows are written in
        the local frame and rotated into the world by ``_UpdateQp`` each tick.
        """
        p = self._params
        prog = MathematicalProgram()
        self._F = prog.NewContinuousVariables(12, "F")
        self._qp_cost = prog.AddQuadraticCost(np.eye(12), np.zeros(12), self._F)
        # Local rows acting on [tau; f] (foot frame).
        rows = []
        mu, c = p.friction, p.yaw_torque_coefficient
        # Variables order [tx, ty, tz, fx, fy, fz]
        rows.append([0, 0, 0, 1, 0, -mu])
        rows.append([0, 0, 0, -1, 0, -mu])
        rows.append([0, 0, 0, 0, 1, -mu])
        rows.append([0, 0, 0, 0, -1, -mu])
        rows.append([0, -1, 0, 0, 0, -SOLE_X[1]])  # -tau_y <= x_max f_z
        rows.append([0, 1, 0, 0, 0, SOLE_X[0]])  # x_min f_z <= -tau_y
        rows.append([1, 0, 0, 0, 0, -SOLE_Y[1]])  # tau_x <= y_max f_z
        rows.append([-1, 0, 0, 0, 0, SOLE_Y[0]])  # y_min f_z <= tau_x
        rows.append([0, 0, 1, 0, 0, -c])
        rows.append([0, 0, -1, 0, 0, -c])
        rows.append([0, 0, 0, 0, 0, -1])  # -f_z <= -f_min
        self._local_rows = np.array(rows, dtype=float)
        self._qp_limits = []
        for _foot in range(2):
            A = np.zeros((len(rows), 12))
            binding = prog.AddLinearConstraint(A, -np.inf * np.ones(len(rows)), np.zeros(len(rows)), self._F)
            self._qp_limits.append(binding)
        self._qp = prog
        self._qp_solver = OsqpSolver()
        self._qp_options = SolverOptions()
        self._qp_options.SetOption(OsqpSolver.id(), "eps_abs", 1e-6)
        self._qp_options.SetOption(OsqpSolver.id(), "eps_rel", 1e-6)
        self._qp_options.SetOption(OsqpSolver.id(), "verbose", 0)
        self._qp_options.SetOption(OsqpSolver.id(), "polishing", 0)

    def _SolveContactQp(self, A, b, feet_poses, supports, F_nominal):
        p = self._params
        w_eq = 1e3
        # Scale: forces are hundreds of newtons, torques tens of Nm; weight moments more.
        weight = np.tile(np.r_[np.full(3, 10.0), np.ones(3)], 2)
        Q = np.diag(weight) + w_eq * A.T @ A
        q_lin = -np.diag(weight) @ F_nominal - w_eq * A.T @ b
        self._qp_cost.evaluator().UpdateCoefficients(2 * Q, 2 * q_lin)
        # The limits depend only on which feet support and how they are turned: update
        # them when that changes.
        key = (tuple(supports), tuple(tuple(np.round(X.rotation().matrix().ravel(), 6)) for X in feet_poses))
        if key != getattr(self, "_qp_limits_key", None):
            self._qp_limits_key = key
            for k in range(2):
                A_k = np.zeros((self._local_rows.shape[0], 12))
                upper = np.zeros(self._local_rows.shape[0])
                lower = -np.inf * np.ones(self._local_rows.shape[0])
                if supports[k]:
                    R = feet_poses[k].rotation().matrix()
                    block = np.zeros((6, 6))
                    block[:3, :3] = R.T
                    block[3:, 3:] = R.T
                    A_k[:, 6 * k : 6 * k + 6] = self._local_rows @ block
                    upper[-1] = -p.min_normal_force
                else:
                    # The swing foot carries nothing.
                    A_k[:6, 6 * k : 6 * k + 6] = np.eye(6)
                    lower[:6] = 0.0
                self._qp_limits[k].evaluator().UpdateCoefficients(A_k, lower, upper)
        result = self._qp_solver.Solve(self._qp, None, self._qp_options)
        if result.is_success():
            return result.GetSolution(self._F), True
        return None, False

    # ----------------------------------------------------------------- update
    def _Update(self, context, state):
        start = time.perf_counter()
        # ``state`` is Drake's copy of the context's state (made with __deepcopy__ above):
        # the controller state is updated in place there, never in the context.
        s: _WbcState = state.get_mutable_abstract_state(self._state_index).get_mutable_value()
        p = self._params
        plant, j = self._plant, self._joints
        now = context.get_time()

        # --- Command safety.
        q_command = np.asarray(self._q_command_port.Eval(context), dtype=float)
        if q_command.shape == (j.num_joints,) and _Finite(q_command):
            s.q_command = q_command
            s.status.command_rejected = False
        else:
            s.status.command_rejected = True
            s.status.rejected_count += 1
        q_cmd = _Clip(s.q_command, self._lower, self._upper)
        s.status.clamped_joints = int(np.count_nonzero(q_cmd != s.q_command))
        # The pose generators' commands arrive as steps (30 Hz): a first-order filter
        # turns them into a smooth reference (a step would jerk the whole body).
        s.q_smooth = s.q_smooth + self._command_alpha * (q_cmd - s.q_smooth)
        q_cmd = s.q_smooth

        # --- Measured kinematics (encoders + simulator base pose).
        x = self._state_port.Eval(context)
        meas = self._measured
        plant.SetPositionsAndVelocities(meas, x)
        feet_meas = [f.CalcPoseInWorld(meas) for f in self._feet]
        p_com = plant.CalcCenterOfMassPositionInWorld(meas)
        v_com = plant.CalcCenterOfMassTranslationalVelocityInWorld(meas)
        X_WPelvis = self._pelvis.EvalPoseInWorld(meas)

        # Model-update tick (every model_update_divider-th): also the slow estimators.
        full = s.tick % max(1, p.model_update_divider) == 0 or s.ik_q_leg is None
        dt_full = p.period * max(1, p.model_update_divider)

        # --- Foot sensors: which feet carry weight (every tick); the ZMP (model updates).
        ankle = [np.asarray(port.Eval(context)) for port in self._ankle_ports]
        fz = [float((X.rotation().matrix() @ w[:3])[2]) for X, w in zip(feet_meas, ankle, strict=True)]
        loaded = [f > p.touchdown_force for f in fz]
        # On one leg the swing foot's reading is not support: a foot pressing a pedal
        # pushes the robot, an external load handled like the hands' (below).
        on_one_leg = s.phase in SIDES
        if full:
            support = [k for k in range(2) if not on_one_leg or SIDES[k] == s.stance]
            s.zmp, _ = ZmpFromFootWrenches(
                [feet_meas[k] for k in support], [ankle[k] for k in support], [ANKLE_SENSOR_ABOVE_FOOT] * len(support)
            )
        zmp = s.zmp
        swing_load = None
        if on_one_leg:
            k_swing = 1 - SIDES.index(s.stance)
            f_swing = feet_meas[k_swing].rotation().matrix() @ ankle[k_swing][:3]
            f_swing = f_swing + np.array([0.0, 0.0, self._sole_mass * G])
            if _Finite(f_swing) and f_swing @ f_swing > p.hand_force_deadband**2:
                swing_load = (feet_meas[k_swing].translation(), f_swing)

        # --- Hand forces from the wrist sensors (item 1), low-passed (model updates).
        if full:
            alpha = min(1.0, dt_full / p.hand_force_time_constant)
            hands_W = [h.CalcPoseInWorld(meas) for h in self._hands]
            s.hands_W = hands_W
            for k, port in enumerate(self._wrist_ports):
                wrench = np.asarray(port.Eval(context))
                R = self._hand_bodies[k].EvalPoseInWorld(meas).rotation().matrix()
                f_env = R @ wrench[:3] + np.array([0.0, 0.0, self._hand_mass[k] * G])
                if _Finite(f_env):
                    s.hand_forces = s.hand_forces.copy()
                    s.hand_forces[k] = (1 - alpha) * s.hand_forces[k] + alpha * f_env
                    a = min(1.0, dt_full / p.hand_force_fast_time_constant) if s.tick > 0 else 1.0
                    s.hand_forces_fast = s.hand_forces_fast.copy()
                    s.hand_forces_fast[k] = (1 - a) * s.hand_forces_fast[k] + a * f_env
                    b = min(1.0, dt_full / p.hand_press_time_constant) if s.tick > 0 else 1.0
                    s.hand_press = s.hand_press.copy()
                    s.hand_press[k] = (1 - b) * s.hand_press[k] + b * f_env[2]
        hands_W = s.hands_W
        # --- A hand pressing down on what it touches yields above the press limit.
        if full:
            self._YieldHands(s, meas, dt_full)
        if s.hand_yield_dq is not None:
            q_cmd = q_cmd + s.hand_yield_dq

        # --- Support phase machine.
        mode: ContactMode = self._contact_mode_port.Eval(context)
        self._AdvancePhase(s, mode, now, feet_meas, fz, loaded)
        supports = self._IkSupports(s)
        # Support feet are held where they are: their measured place on the ground (x, y,
        # yaw), flat at the height latched when they landed. The IK then never commands
        # the feet against each other, whose steady push would make them creep (SAP's
        # regularized friction) and leave the model's base off the real one.
        # A foot is re-latched only when it has moved (0.2 mm, 1 mrad), so that the
        # support polygon and the quantities built on it are rebuilt only then.
        held = list(s.X_WFoot_held)
        for k in range(2):
            if supports[k] and loaded[k] and _Moved(feet_meas[k], held[k]):
                held[k] = _LevelPose(feet_meas[k], s.X_WFoot_held[k].translation()[2])
        s.X_WFoot_held = held
        support_feet = [s.X_WFoot_held[k] for k in range(2) if supports[k]]
        polygon = self._Polygon(supports, s.X_WFoot_held)

        # --- Nominal COM, load overwrite (item 2) and stabilizer.
        c_nominal = self._NominalCom(s, now)
        p0 = np.array([c_nominal[0], c_nominal[1], np.mean([X.translation()[2] for X in support_feet])])
        # Hand forces below the deadband are sensor noise and sway, not a load.
        loads = [f if f @ f > p.hand_force_deadband**2 else _NO_LOAD for f in s.hand_forces]
        mg = self._mass * G
        moment = np.zeros(3)
        for k in range(2):
            if loads[k] is not _NO_LOAD:
                moment += np.cross(hands_W[k].translation() - p0, loads[k])
        c_hands = np.array([-moment[1] / mg, moment[0] / mg])
        if c_hands.any():
            toward_hands = 0.5 * (hands_W[0].translation()[:2] + hands_W[1].translation()[:2]) - p0[:2]
            c_hands = HandLeanLimited(c_hands, toward_hands, p.hand_lean_limit)
        c_swing = np.zeros(2)
        if swing_load is not None:
            m_swing = np.cross(swing_load[0] - p0, swing_load[1])
            c_swing = np.array([-m_swing[1] / mg, m_swing[0] / mg])
        c_load = _Clip(c_hands + c_swing, -p.load_offset_limit, p.load_offset_limit)
        omega = math.sqrt(G / max(p_com[2] - p0[2], 0.3))
        dcm = p_com[:2] + v_com[:2] / omega
        goal = c_nominal + c_load + s.zmp_integral
        c_static_goal = np.array(polygon.Clamp(goal[0], goal[1], p.com_margin))
        # The static target follows its goal through a critically damped second-order
        # filter: a COM acceleration c_ddot shifts the ZMP by -c_ddot / omega^2, so the
        # target must not jerk (a load near the toes would tip the robot over them).
        wf = p.com_filter_frequency
        c_ddot = wf * wf * (c_static_goal - s.com_static) - 2.0 * wf * s.com_static_velocity
        s.com_static_velocity = s.com_static_velocity + c_ddot * p.period
        step = s.com_static_velocity * p.period
        c_static = s.com_static + step
        if full and _Finite(zmp) and s.phase in ("double", "left", "right"):
            reference = c_nominal + c_load
            error = zmp[:2] - np.array(polygon.Clamp(reference[0], reference[1], p.com_margin))
            s.zmp_integral = _Clip(
                s.zmp_integral - p.zmp_integral_gain * dt_full * error, -p.zmp_integral_limit, p.zmp_integral_limit
            )
        # DCM feedback: the COM velocity part of the DCM (xi - c = c_dot / omega), low-passed,
        # moves the COM target against it. (The position part is held by the stiff
        # joint servos; the ZMP integral above returns the ZMP to its reference.)
        beta = min(1.0, p.period / p.velocity_time_constant)
        s.com_velocity = (1 - beta) * s.com_velocity + beta * (v_com[:2] - step / p.period)
        correction = _Clip(-p.dcm_gain * s.com_velocity / omega, -p.dcm_correction_limit, p.dcm_correction_limit)
        c_target = np.array(polygon.Clamp(c_static[0] + correction[0], c_static[1] + correction[1], 0.0))
        s.com_static = c_static
        s.com_command = c_target

        # --- Inverse kinematics: support feet held, COM, pelvis (item 3). Between model
        # updates the legs follow the COM target through the IK's linear sensitivity.
        s.tick += 1
        if full:
            q_leg = self._SolveLegs(s, q_cmd, mode, supports, c_target, now)
        else:
            q_leg = s.ik_q_leg + s.ik_com_gain @ (c_target - s.ik_c_target)
        q_target = q_cmd.copy()
        q_target[self._leg_joints] = q_leg
        q_target = _Clip(q_target, self._lower, self._upper)
        q_target = s.q_target + _Clip(q_target - s.q_target, -self._max_step, self._max_step)
        s.q_target = q_target

        # --- Contact forces and joint torques (item 4), at the model-update rate.
        if full:
            W = self._W
            J_feet = [
                plant.CalcJacobianSpatialVelocity(meas, JacobianWrtVariable.kV, f, np.zeros(3), W, W)
                for f in self._feet
            ]
            s.u, s.qp_ok = self._Feedforward(meas, s.X_WFoot_held, J_feet, hands_W, s.hand_forces_fast, supports)
        u = s.u
        s.status.qp_success = s.qp_ok

        # --- Fall flag.
        tilt = math.acos(min(1.0, max(-1.0, X_WPelvis.rotation().matrix()[2, 2])))
        fell = s.status.fell or X_WPelvis.translation()[2] < p.fall_height or tilt > p.fall_tilt

        s.status.fell = bool(fell)
        s.status.phase = s.phase
        s.status.p_WCom = p_com
        s.status.p_WCom_target = np.array([c_target[0], c_target[1], p_com[2]])
        s.status.p_WZmp = zmp
        s.status.p_WDcm = np.array([dcm[0], dcm[1], p0[2]])
        s.status.com_offset_load = c_load
        s.status.feet_loaded = (bool(loaded[0]), bool(loaded[1]))
        s.status.hand_press_n = (float(s.hand_press[0]), float(s.hand_press[1]))
        s.status.hand_yield_m = (float(s.hand_yield[0]), float(s.hand_yield[1]))
        s.status.step_ms = (time.perf_counter() - start) * 1e3

        n = j.num_joints
        state.get_mutable_discrete_state(self._x_desired_index).set_value(np.concatenate([q_target, np.zeros(n)]))
        state.get_mutable_discrete_state(self._u_index).set_value(u)
        state.get_mutable_discrete_state(self._estimates_index).set_value(
            np.concatenate(
                [p_com, zmp if zmp[0] == zmp[0] else _NO_LOAD, [float(supports[0]), float(supports[1]), float(fell)]]
            )
        )

    def _YieldHands(self, s: _WbcState, meas, dt: float):
        """The press limit's admittance (``hand_press_limit``): each hand's upward yield
        integrates how far the environment's upward force on it is over the limit, clamped
        to [0, hand_press_yield_max]. The arm's joint offset follows each change of the
        yield by the damped least-squares step with the hand's translational Jacobian at
        the measured posture (that arm's joints only), and is cleared when the yield is
        back to zero."""
        p = self._params
        if not math.isfinite(p.hand_press_limit):
            return
        rate = p.hand_press_yield_rate * dt
        previous = s.hand_yield
        yield_m = np.array(
            [
                min(max(previous[k] + rate * (s.hand_press[k] - p.hand_press_limit), 0.0), p.hand_press_yield_max)
                for k in range(2)
            ]
        )
        s.hand_yield = yield_m
        if not yield_m.any():
            s.hand_yield_dq = None
            return
        dq = np.zeros(self._joints.num_joints) if s.hand_yield_dq is None else s.hand_yield_dq.copy()
        for k in range(2):
            step = yield_m[k] - previous[k]
            if step != 0.0:
                columns = self._joints.v_index[self._arm_joints[k]]
                J = self._plant.CalcJacobianTranslationalVelocity(
                    meas, JacobianWrtVariable.kV, self._hands[k], np.zeros(3), self._W, self._W
                )[:, columns]
                dq[self._arm_joints[k]] += J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(3), [0.0, 0.0, step])
            if yield_m[k] == 0.0:
                dq[self._arm_joints[k]] = 0.0
        s.hand_yield_dq = dq

    # ------------------------------------------------------------ phase logic
    def _AdvancePhase(self, s: _WbcState, mode: ContactMode, now: float, feet_meas, fz, loaded):
        p = self._params
        commanded_single = mode.mode != DOUBLE_SUPPORT
        stance = "left" if mode.mode == LEFT_SUPPORT else "right"

        if s.phase == "double" and commanded_single:
            s.com_from = self._NominalCom(s, now)
            s.stance = stance
            s.phase, s.phase_start = f"shift_to_{stance}", now
            s.com_to = self._RestPoint(s.X_WFoot_held[SIDES.index(stance)])
        elif s.phase.startswith("shift_to_") and s.phase != "shift_to_double":
            k_swing = 1 - SIDES.index(s.stance)
            if not commanded_single:
                s.com_from = self._NominalCom(s, now)
                s.phase, s.phase_start = "shift_to_double", now
                s.com_to = self._DoubleCenter(s)
            elif now - s.phase_start >= p.com_shift_time and (
                fz[k_swing] < p.release_force or now - s.phase_start > 2 * p.com_shift_time
            ):
                s.phase, s.phase_start = s.stance, now
                s.swing_from = s.X_WFoot_held[k_swing]
        elif s.phase in ("left", "right") and not commanded_single:
            s.phase, s.phase_start = f"landing_{s.stance}", now
            s.swing_from = feet_meas[1 - SIDES.index(s.stance)]
        elif s.phase.startswith("landing_"):
            k_swing = 1 - SIDES.index(s.stance)
            k_stance = SIDES.index(s.stance)
            if commanded_single:
                s.phase, s.phase_start = s.stance, now
                s.swing_from = feet_meas[k_swing]
            elif loaded[k_swing] and now - s.phase_start > 0.05:
                # Touch-down: hold the swing foot where it landed, on the stance foot's plane.
                held = list(s.X_WFoot_held)
                held[k_swing] = _LevelPose(feet_meas[k_swing], s.X_WFoot_held[k_stance].translation()[2])
                s.X_WFoot_held = held
                s.com_from = self._NominalCom(s, now)
                s.phase, s.phase_start = "shift_to_double", now
                s.com_to = self._DoubleCenter(s)
        elif s.phase == "shift_to_double":
            if commanded_single and (s.stance == stance):
                s.com_from = self._NominalCom(s, now)
                s.phase, s.phase_start = f"shift_to_{stance}", now
                s.com_to = self._RestPoint(s.X_WFoot_held[SIDES.index(stance)])
            elif now - s.phase_start >= p.com_shift_time:
                s.phase, s.phase_start = "double", now

    def _RestPoint(self, X_WFoot: RigidTransform) -> np.ndarray:
        """Where the COM rests over one foot: the sole centre plus the forward offset."""
        return SoleCenter(X_WFoot) + X_WFoot.rotation().matrix()[:2, 0] * self._params.com_offset_x

    def _Polygon(self, supports, held) -> ConvexPolygon:
        """The support polygon of the held feet, rebuilt only when they change."""
        key = (tuple(supports), held[0], held[1])
        cached = getattr(self, "_polygon_key", None)
        if cached is None or cached[0] != key[0] or cached[1] is not key[1] or cached[2] is not key[2]:
            self._polygon_key = key
            self._polygon = ConvexPolygon(SupportPolygon([X for X, on in zip(held, supports, strict=True) if on]))
        return self._polygon

    def _DoubleCenter(self, s: _WbcState) -> np.ndarray:
        """Where the COM rests on two feet: where the commanded posture puts it relative to
        its feet (the upper layer planned its statics for that), placed on the held feet,
        shifted by ``com_bias_x``."""
        cached = getattr(self, "_feet_mid_key", None)
        if cached is None or cached[0] is not s.X_WFoot_held[0] or cached[1] is not s.X_WFoot_held[1]:
            self._feet_mid_key = (s.X_WFoot_held[0], s.X_WFoot_held[1])
            self._feet_mid = _FeetMidFrame(s.X_WFoot_held[0], s.X_WFoot_held[1])
        offset = np.array([s.com_commanded_offset[0] + self._params.com_bias_x, s.com_commanded_offset[1], 0.0])
        return (self._feet_mid @ offset)[:2]

    def _CommandedComOffset(self, command, X_PFeet) -> np.ndarray:
        """The commanded posture's COM (xy) in the frame midway between its feet ``X_PFeet``
        (context ``command`` holds the commanded joints with the pelvis at the origin). The
        frame keeps the feet's own tilt: the commanded pelvis need not be upright over them."""
        c_P = self._plant.CalcCenterOfMassPositionInWorld(command)
        return (_FeetMidFrame(X_PFeet[0], X_PFeet[1], level=False).inverse() @ c_P)[:2]

    def _NominalCom(self, s: _WbcState, now: float) -> np.ndarray:
        if s.phase == "double":
            return self._DoubleCenter(s)
        if s.phase.startswith("shift_to_"):
            a = _MinimumJerk((now - s.phase_start) / self._params.com_shift_time)
            return (1 - a) * s.com_from + a * s.com_to
        return self._RestPoint(s.X_WFoot_held[SIDES.index(s.stance)])

    def _IkSupports(self, s: _WbcState) -> tuple[bool, bool]:
        """Feet held in place by the IK (both, except while a foot swings)."""
        if s.phase in ("left", "right") or s.phase.startswith("landing_"):
            return (s.stance == "left", s.stance == "right")
        return (True, True)

    # --------------------------------------------------------------------- IK
    def _SolveLegs(self, s: _WbcState, q_cmd, mode: ContactMode, supports, c_target, now):
        p = self._params
        plant, j = self._plant, self._joints
        ik = self._ik
        q = s.ik_q.copy()
        q[j.q_index[self._upper_joints]] = q_cmd[self._upper_joints]
        plant.SetPositions(ik, q)
        # Commanded foot poses in the pelvis frame, by forward kinematics of this tick's
        # command (the Foot Step Commander's, at 30 Hz, would make the targets a staircase).
        command = self._command
        q_c = s.ik_q.copy()
        q_c[j.q_index] = q_cmd
        q_c[j.floating_q] = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        plant.SetPositions(command, q_c)
        X_PFeet = [f.CalcPoseInWorld(command) for f in self._feet]
        s.com_commanded_offset = self._CommandedComOffset(command, X_PFeet)
        k_anchor = 0 if supports[0] else 1
        X_WAnchor = s.X_WFoot_held[k_anchor]
        targets = []
        for k in range(2):
            if supports[k]:
                targets.append(s.X_WFoot_held[k])
            else:
                targets.append(self._SwingTarget(s, X_WAnchor @ X_PFeet[k_anchor].inverse() @ X_PFeet[k], now))
        # Pelvis: its commanded orientation relative to the feet (the upper layer may tilt
        # it), on the held feet's average yaw; its height over the support feet as commanded.
        R_MidP = _Interpolate(X_PFeet[0], X_PFeet[1], 0.5).rotation().inverse()
        yaw_R = _YawOnly(RotationMatrix(_AverageYaw(s.X_WFoot_held))) @ R_MidP
        # The commanded pelvis height over the ground is set by the lower commanded foot
        # (a lifted foot in the command must not lower the pelvis while both are held).
        # (The pelvis origin's height in each commanded foot's frame.)
        height = max(X_PFeet[0].inverse().translation()[2], X_PFeet[1].inverse().translation()[2])
        support_z = np.mean([s.X_WFoot_held[k].translation()[2] for k in range(2) if supports[k]])
        dt = p.period * max(1, p.model_update_divider)
        pelvis_z = s.pelvis_commanded = _Toward(s.pelvis_commanded, support_z + height, p.pelvis_command_rate * dt)
        # But no higher than every held foot's leg reaches with its knee bent at least
        # knee_min: the command lifts a foot before the Foot Step Commander switches, and
        # a held foot's leg would otherwise straighten into the knee singularity. The
        # cap's lowering is rate limited (pelvis_height_rate) so that the cap coming and
        # going is smooth; the commanded height above has its own, faster, limit.
        cap = min([pelvis_z] + [self._PelvisReach(ik, k, s.X_WFoot_held[k]) for k in range(2) if supports[k]])
        s.pelvis_cap_lowering = _Toward(s.pelvis_cap_lowering, cap - pelvis_z, p.pelvis_height_rate * dt)
        pelvis_z = pelvis_z + s.pelvis_cap_lowering

        J, e, w = self._IkTerms(ik, targets, supports, c_target, yaw_R, pelvis_z)
        H = J.T @ (w[:, None] * J) + p.ik_damping * np.eye(J.shape[1])
        # One solve for the step and for the step's sensitivity to the COM target (the
        # COM rows are rows 12-13 of J): d(dv)/d(c_target) = H^-1 J_com^T w_com.
        rhs = np.column_stack([J.T @ (w * e), J[12:14].T * p.com_weight])
        solution = np.linalg.solve(H, rhs)
        dv = solution[:, 0]
        s.ik_com_gain = solution[6:, 1:3]
        s.ik_c_target = np.asarray(c_target, dtype=float).copy()
        q = self._StepPositions(q, dv)
        s.ik_q = q
        s.ik_q_leg = q[j.q_index[self._leg_joints]].copy()
        return s.ik_q_leg

    def _PelvisReach(self, ik, k: int, X_WFoot: RigidTransform) -> float:
        """The highest pelvis (origin z) from which leg ``k`` reaches its foot at ``X_WFoot``
        with the knee bent at least ``knee_min``, the hip kept where the IK context ``ik``
        has it relative to the pelvis (upright pelvis assumed)."""
        hip = self._hip_frames[k].CalcPoseInWorld(ik).translation()
        X_WF_now = self._feet[k].CalcPoseInWorld(ik)
        p_FA = X_WF_now.inverse() @ self._ankle_frames[k].CalcPoseInWorld(ik).translation()
        ankle = X_WFoot @ p_FA
        reach = 2.0 * LEG_LINK_LENGTH * math.cos(0.5 * self._params.knee_min)
        horizontal = float(np.linalg.norm(hip[:2] - ankle[:2]))
        vertical = math.sqrt(max(reach**2 - horizontal**2, 0.0))
        z_pelvis = self._pelvis.EvalPoseInWorld(ik).translation()[2]
        return z_pelvis + (ankle[2] + vertical - hip[2])

    def _IkTerms(self, ik, targets, supports, c_target, R_WPelvis_target, pelvis_z):
        r"""The legs' IK tasks at the positions in context ``ik``: stacked Jacobian J
        (columns: floating-base angular and linear velocity in the world, then the 12 leg
        joints), error e (target minus current; rotations as axis-angle vectors) and
        weights w, so that the Gauss-Newton step is
        :math:`\min_{dv} \|J\,dv - e\|^2_W` and ``_StepPositions`` applies it.
        Rows: feet (6 each, [rotation; translation]), COM xy (2), pelvis rotation (3)
        and height (1). The rotation rows take the small-error form
        :math:`d \log(R_t R^T) / d\omega \approx -I` (exact at zero error, where the
        held feet and the upright pelvis keep them); the others are exact."""
        p, plant, W = self._params, self._plant, self._W
        rows, errors, weights = [], [], []
        for k in range(2):
            X = self._feet[k].CalcPoseInWorld(ik)
            J = plant.CalcJacobianSpatialVelocity(ik, JacobianWrtVariable.kV, self._feet[k], np.zeros(3), W, W)
            rows.append(J[:, self._ik_columns])
            errors.append(
                np.r_[_RotationError(targets[k].rotation(), X.rotation()), targets[k].translation() - X.translation()]
            )
            weights.append(np.full(6, p.foot_weight if supports[k] else p.foot_weight * 0.3))
        c_ik = plant.CalcCenterOfMassPositionInWorld(ik)
        J_com = plant.CalcJacobianCenterOfMassTranslationalVelocity(ik, JacobianWrtVariable.kV, W, W)
        rows.append(J_com[:2, self._ik_columns])
        errors.append(np.asarray(c_target) - c_ik[:2])
        weights.append(np.full(2, p.com_weight))
        X_WP = self._pelvis.EvalPoseInWorld(ik)
        J_pelvis = np.zeros((4, len(self._ik_columns)))
        J_pelvis[0:3, 0:3] = np.eye(3)  # floating-base angular velocity (world)
        J_pelvis[3, 5] = 1.0  # floating-base z velocity (world)
        rows.append(J_pelvis)
        errors.append(np.r_[_RotationError(R_WPelvis_target, X_WP.rotation()), pelvis_z - X_WP.translation()[2]])
        weights.append(np.full(4, p.pelvis_weight))
        return np.vstack(rows), np.concatenate(errors), np.concatenate(weights)

    def _StepPositions(self, q: np.ndarray, dv: np.ndarray) -> np.ndarray:
        """Applies an IK step dv (see ``_IkTerms``) to the plant positions q: the base
        rotates by exp([dv_0:3]x) in the world and translates by dv_3:6, the legs add
        dv_6: (clamped to their limits)."""
        j = self._joints
        q = np.array(q, dtype=float)
        base = j.floating_q
        R = RotationMatrix(_Quaternion(q[base.start : base.start + 4]))
        R_new = RotationMatrix(_AngleAxisMatrix(dv[0:3])) @ R
        q[base.start : base.start + 4] = R_new.ToQuaternion().wxyz()
        q[base.start + 4 : base.stop] += dv[3:6]
        legs_q = j.q_index[self._leg_joints]
        q[legs_q] = np.clip(q[legs_q] + dv[6:], self._lower[self._leg_joints], self._upper[self._leg_joints])
        return q

    def _SwingTarget(self, s: _WbcState, X_WCommanded: RigidTransform, now: float) -> RigidTransform:
        """The swing foot's target: blended from where it left the ground to its commanded
        pose (relative to the stance foot); when landing, lowered at a steady speed onto the
        stance foot's plane (slightly below it, so that touch-down is felt)."""
        p = self._params
        t = now - s.phase_start
        X_from = s.swing_from if s.swing_from is not None else X_WCommanded
        if s.phase.startswith("landing_"):
            z_ground = s.X_WFoot_held[SIDES.index(s.stance)].translation()[2]
            z = max(z_ground - 0.005, X_from.translation()[2] - 0.15 * t)
            p_target = X_WCommanded.translation().copy()
            p_target[2] = z
            return RigidTransform(_YawOnly(X_WCommanded.rotation()), p_target)
        return _Interpolate(X_from, X_WCommanded, _MinimumJerk(t / p.swing_blend_time))

    # ------------------------------------------------------------- torques
    def _Feedforward(self, meas, held_feet, J_feet, hands_W, hand_forces, supports):
        plant, j = self._plant, self._joints
        W = self._W
        tau_g = plant.CalcGravityGeneralizedForces(meas)
        J_feet = np.vstack(J_feet)
        tau_hands = np.zeros_like(tau_g)
        # The feedforward carries what the hands hold (a box's weight pulls them down) and
        # at most hand_press_limit of what pushes them up: a hand pushed up by a surface it
        # presses on carries no load. Fed forward whole, that push would make the arm press
        # back as hard as it is pushed, and in steady state reach its commanded place inside
        # the surface, the force growing with the surface's stiffness (a hand commanded 8 cm
        # into a table threw the robot off its feet within half a second). Below the limit
        # (the hands' inertial readings reach about 80 N) nothing changes. The contact QP
        # still balances the whole push.
        tau_press = None
        for k in range(2):
            if np.any(hand_forces[k] != 0):
                J = plant.CalcJacobianTranslationalVelocity(
                    meas, JacobianWrtVariable.kV, self._hands[k], np.zeros(3), W, W
                )
                tau_hands += J.T @ hand_forces[k]
                excess = hand_forces[k][2] - self._params.hand_press_limit
                if excess > 0.0:
                    # The part of the push the feedforward leaves out.
                    uncarried = J.T @ np.array([0.0, 0.0, -excess])
                    tau_press = uncarried if tau_press is None else tau_press + uncarried
        base = j.floating_v
        A = J_feet[:, base].T
        b = -(tau_g[base] + tau_hands[base])
        weight_share = max(b[5], 0.0) / max(1, sum(supports))
        F_nominal = np.zeros(12)
        for k in range(2):
            if supports[k]:
                F_nominal[6 * k + 5] = weight_share
        F, ok = self._SolveContactQp(A, b, held_feet, supports, F_nominal)
        if F is None:
            F = F_nominal
        tau_fed = tau_hands if tau_press is None else tau_hands + tau_press
        u = -self._B.T @ (tau_g + J_feet.T @ F + tau_fed)
        return np.clip(u, -j.effort_limit, j.effort_limit), ok


def _Interpolate(X0: RigidTransform, X1: RigidTransform, a: float) -> RigidTransform:
    if a >= 1.0:
        return X1
    q0 = X0.rotation().ToQuaternion()
    q1 = X1.rotation().ToQuaternion()
    return RigidTransform(RotationMatrix(q0.slerp(a, q1)), (1 - a) * X0.translation() + a * X1.translation())


def _FeetMidFrame(X_A: RigidTransform, X_B: RigidTransform, level: bool = True) -> RigidTransform:
    """A frame at the midpoint of two feet's sole centres: level with their average yaw,
    or (``level`` False) with their average orientation."""
    centre = np.array([np.mean(SOLE_X), np.mean(SOLE_Y), 0.0])
    p = 0.5 * ((X_A @ centre) + (X_B @ centre))
    R = _AverageYaw([X_A, X_B]) if level else _Interpolate(X_A, X_B, 0.5).rotation()
    return RigidTransform(R, p)


def _AverageYaw(feet) -> RotationMatrix:
    yaws = [math.atan2(X.rotation().matrix()[1, 0], X.rotation().matrix()[0, 0]) for X in feet]
    return RollPitchYaw(0.0, 0.0, math.atan2(np.mean(np.sin(yaws)), np.mean(np.cos(yaws)))).ToRotationMatrix()


def _Quaternion(wxyz):
    from pydrake.common.eigen_geometry import Quaternion

    v = np.asarray(wxyz, dtype=float)
    return Quaternion(v / np.linalg.norm(v))


def _AngleAxisMatrix(w: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K
