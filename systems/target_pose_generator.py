r"""The Target Pose Generator: the operator's relative motion, scaled, as robot targets.

Paper, "Target Pose Generator": at the start of maneuvering the operator's four
end-effector poses (TABLIS, cockpit frame C) and the robot's (JAXON, world frame
W) are latched as initial values; afterwards each target is the robot's start
pose plus the operator's displacement from their start pose, multiplied by a
constant that reflects the difference in proportions. Commands from the TABLIS
interface fix chosen links or rotate the target motion for easier maneuvering.

For each end effector e, with the operator's pose :math:`X_{Ce}` and its latched
value :math:`X_{Ce,0}`, the robot's latched pose :math:`X_{We,0}`, the limb's
scale :math:`s_e` and the operator-frame rotation :math:`R`:

.. math::

    p_{We} = p_{We,0} + s_e R (p_{Ce} - p_{Ce,0}), \qquad
    R_{We} = R \, (R_{Ce} R_{Ce,0}^T) \, R^T \, R_{We,0}.

:math:`R` is the commanded rotation (``TablisCommand.rotation``) preceded by the
robot's heading (the yaw of its feet) at the latch, so "forward" for the
operator is forward for the robot whichever way it faces.

Changes that must not make the targets jump re-base a link instead of
re-latching it from the robot: when a link is released from ``fixed``, when the
commanded rotation changes, and when control resumes after a pause, the link's
current target and the operator's current pose become its new start values. A
restart request (``restart_count`` incremented) re-latches every link from the
robot's measured pose, as the paper's Rb-1 does, and bumps ``epoch``. A
reset request (``reset_count`` incremented, the paper's Lb-2 + Lb-3) moves the
hand targets to the reset posture's over ``reset_duration`` (feet stay), then
re-bases every link there.

Head and root orientation targets (weighted lightly by the pose generators):

- root (pelvis): level, with the mean yaw of the two foot targets, so the trunk
  faces where the feet point and turns with them;
- head (``HEAD_BODY``'s frame, the camera mount): its orientation at the latch,
  turned about z by the root's yaw change since then. TABLIS does not measure
  the operator's head, so the robot keeps looking where it looked at the start,
  relative to its heading.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem
from wbil.models.jaxon import END_EFFECTOR_FRAMES, MakeControllerPlant, RobotJoints
from wbil.systems.messages import END_EFFECTORS, EndEffectorTargets, OperatorState, TablisCommand

# EndEffectorTargets.R_WHead is the orientation of this body's frame (the camera mount,
# aligned with the pelvis in the zero pose), as the OPG reads it (pose_tasks.HEAD_BODY).
HEAD_BODY = "HEAD_LINK1"

_FEET = ("right_foot", "left_foot")


@dataclass
class TargetPoseGeneratorParams:
    """Args of TargetPoseGenerator."""

    # Update period (s): the paper's master side runs at 100 Hz.
    period: float = 0.01
    # Scale of the operator's hand / foot displacements on the robot: JAXON's limb
    # proportions over the operator's (jaxon_facts.md "TABLIS": 1.06 m / 1.1 m).
    hand_scale: float = 0.96
    foot_scale: float = 0.96
    # Precede the commanded rotation by the robot's heading (feet yaw) at the latch.
    align_with_robot_heading: bool = True
    # A reset-pose request (Lb-2 + Lb-3) moves the targets to the reset posture's over
    # this time (s), minimum-jerk, then control follows the operator from there.
    reset_duration: float = 2.0
    # Bad operator input. A sample whose end effector moved more than max_jump (m, operator
    # frame) from the last accepted one is held (a device glitch: 0.15 m in 10 ms is
    # 15 m/s); if the operator stays at the new place for jump_persist (s), control
    # re-bases there, so the robot does not jump either. Targets are kept within
    # hand_reach / foot_reach (m) of the link's pose at the latch (counted as clamped).
    max_jump: float = 0.15
    jump_persist: float = 0.5
    hand_reach: float = 0.55
    foot_reach: float = 0.5


@dataclass
class TargetPoseGeneratorStatus:
    """What the TargetPoseGenerator did on its last tick (``status`` output)."""

    # Start poses latched (targets valid).
    latched: bool = False
    # Waiting, following, paused, holding (bad input), ...
    mode: str = "waiting for operator"
    # Ticks whose operator input was not finite (targets held), and ticks with
    # ``OperatorState.valid`` False.
    rejected_count: int = 0
    invalid_count: int = 0
    # Ticks whose measured robot state was not finite when a latch was due.
    bad_state_count: int = 0
    # Latches (start + restarts) and re-bases (unfix, rotation change, resume).
    latches: int = 0
    rebases: int = 0
    # Reset-pose requests carried out.
    resets: int = 0
    # Operator samples held because they jumped (max_jump), and ticks with a target
    # clamped to the reach limits.
    jump_count: int = 0
    clamped_count: int = 0
    time: float = 0.0


@dataclass
class _Anchor:
    """Start values of one link: the operator's pose and the robot's (target) pose."""

    X_COperator: RigidTransform
    X_WRobot: RigidTransform


@dataclass
class _TpgState:
    targets: EndEffectorTargets
    status: TargetPoseGeneratorStatus
    anchors: dict[str, _Anchor] = field(default_factory=dict)
    # R of the module doc and its parts.
    R_heading: RotationMatrix = field(default_factory=RotationMatrix)
    rotation: RotationMatrix = field(default_factory=RotationMatrix)
    R_WHead_start: RotationMatrix = field(default_factory=RotationMatrix)
    root_yaw_start: float = 0.0
    restart_count_seen: int = 0
    reset_count_seen: int = 0
    # A reset in progress: start time, the targets it starts from and goes to.
    reset_start: float | None = None
    reset_from: dict[str, RigidTransform] = field(default_factory=dict)
    reset_to: dict[str, RigidTransform] = field(default_factory=dict)
    fixed: tuple[str, ...] = ()
    paused: bool = False
    # The last accepted operator poses, the consecutive jumped ticks, and each link's pose
    # at the latch (the centre of its reach limit).
    last_X_C: dict = field(default_factory=dict)
    jump_ticks: int = 0
    home: dict = field(default_factory=dict)

    def __deepcopy__(self, memo):
        # Drake copies abstract state on every update. Updates replace members and
        # never mutate them in place, so a shallow copy with fresh containers is
        # a faithful copy.
        twin = copy.copy(self)
        twin.anchors = dict(self.anchors)
        twin.status = copy.copy(self.status)
        return twin


def _MeanYaw(rotations) -> float:
    x = sum(R.matrix()[:, 0] for R in rotations)
    return math.atan2(x[1], x[0])


def _FeetMidpoint(poses: dict[str, RigidTransform]) -> RigidTransform:
    """The frame midway between the feet, level, with their mean yaw."""
    p = 0.5 * (poses["right_foot"].translation() + poses["left_foot"].translation())
    return RigidTransform(RotationMatrix.MakeZRotation(_MeanYaw([poses[f].rotation() for f in _FEET])), p)


def _PoseIsFinite(X) -> bool:
    return isinstance(X, RigidTransform) and bool(np.all(np.isfinite(X.GetAsMatrix34())))


class TargetPoseGenerator(LeafSystem):
    """Turns the operator's end-effector motion into robot end-effector targets (see module doc).

    .. pydrake_system::

        name: TargetPoseGenerator
        input_ports:
        - operator_state
        - tablis_command
        - state
        output_ports:
        - targets
        - status

    ``operator_state`` is an OperatorState, ``tablis_command`` a TablisCommand
    (unconnected: the default command), ``state`` the robot model instance's
    measured [q; v] (as the WholeBodyController reads it; unconnected: the robot
    stands in its reset pose). ``targets`` is an EndEffectorTargets (a zero-order
    hold of the last tick), ``status`` a TargetPoseGeneratorStatus. Non-finite
    operator input holds the last targets and is counted in ``status``.

    Args:
        params: TargetPoseGeneratorParams.
    """

    def __init__(self, params: TargetPoseGeneratorParams | None = None):
        super().__init__()
        self._params = params or TargetPoseGeneratorParams()
        # The private plant for forward kinematics of the measured state.
        self._plant, self._model = MakeControllerPlant()
        self._plant_context = self._plant.CreateDefaultContext()
        self._joints = RobotJoints(self._plant, self._model)
        self._frames = {
            name: self._plant.GetFrameByName(END_EFFECTOR_FRAMES[name], self._model) for name in END_EFFECTORS
        }
        self._head_frame = self._plant.GetBodyByName(HEAD_BODY, self._model).body_frame()
        self._scale = {
            name: self._params.hand_scale if name.endswith("hand") else self._params.foot_scale
            for name in END_EFFECTORS
        }
        self._q_reset = self._joints.ResetPositions()

        self._operator_state_port = self.DeclareAbstractInputPort(
            name="operator_state", model_value=AbstractValue.Make(OperatorState())
        )
        self._tablis_command_port = self.DeclareAbstractInputPort(
            name="tablis_command", model_value=AbstractValue.Make(TablisCommand())
        )
        nx = self._plant.num_positions(self._model) + self._plant.num_velocities(self._model)
        self._state_port = self.DeclareVectorInputPort(name="state", size=nx)

        # Before the latch the targets are the reset pose's, marked invalid.
        poses, R_WHead = self._RobotPoses(self._plant.GetPositionsFromArray(self._model, self._q_reset))
        initial_targets = EndEffectorTargets(
            X_W=poses,
            R_WHead=R_WHead,
            R_WRoot=RotationMatrix.MakeZRotation(_MeanYaw([poses[f].rotation() for f in _FEET])),
            valid=False,
        )
        initial = _TpgState(targets=initial_targets, status=TargetPoseGeneratorStatus())
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))

        self.DeclareAbstractOutputPort(
            "targets",
            alloc=lambda: AbstractValue.Make(EndEffectorTargets()),
            calc=self._CalcTargets,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)},
        )
        self.DeclareAbstractOutputPort(
            "status",
            alloc=lambda: AbstractValue.Make(TargetPoseGeneratorStatus()),
            calc=self._CalcStatus,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)},
        )

        self.DeclareInitializationUnrestrictedUpdateEvent(self._Update)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_sec=self._params.period, offset_sec=0.0, update=self._Update)

    @property
    def params(self) -> TargetPoseGeneratorParams:
        return self._params

    # ------------------------------------------------------------------ outputs
    def _CalcTargets(self, context, output):
        output.set_value(context.get_abstract_state(self._state_index).get_value().targets)

    def _CalcStatus(self, context, output):
        output.set_value(context.get_abstract_state(self._state_index).get_value().status)

    # --------------------------------------------------------------- kinematics
    def _RobotPoses(self, q_model: np.ndarray) -> tuple[dict[str, RigidTransform], RotationMatrix]:
        """World poses of the end effectors and the head's orientation."""
        self._plant.SetPositions(self._plant_context, self._model, q_model)
        poses = {name: frame.CalcPoseInWorld(self._plant_context) for name, frame in self._frames.items()}
        return poses, self._head_frame.CalcPoseInWorld(self._plant_context).rotation()

    def _MeasuredPositions(self, context) -> np.ndarray | None:
        """The robot model's q from ``state`` (reset pose when unconnected); None if not finite."""
        if not self._state_port.HasValue(context):
            return self._plant.GetPositionsFromArray(self._model, self._q_reset)
        x = np.asarray(self._state_port.Eval(context), dtype=float)
        q = x[: self._plant.num_positions(self._model)]
        if not np.all(np.isfinite(q)) or np.linalg.norm(q[self._joints.floating_q_model[:4]]) < 1e-6:
            return None
        return q

    def _R(self, s: _TpgState) -> RotationMatrix:
        return s.R_heading @ s.rotation

    def _Reach(self, s: _TpgState, name: str, X: RigidTransform) -> tuple[RigidTransform, bool]:
        """X with its position pulled back within the link's reach of its latched pose."""
        if name not in s.home:
            return X, False
        reach = self._params.hand_reach if name.endswith("hand") else self._params.foot_reach
        home = s.home[name].translation()
        d = X.translation() - home
        distance = float(np.linalg.norm(d))
        if distance <= reach:
            return X, False
        return RigidTransform(X.rotation(), home + d * (reach / distance)), True

    def _Target(self, s: _TpgState, name: str, X_COperator: RigidTransform) -> RigidTransform:
        anchor = s.anchors[name]
        R = self._R(s)
        dp_C = X_COperator.translation() - anchor.X_COperator.translation()
        p = anchor.X_WRobot.translation() + self._scale[name] * (R @ dp_C)
        R_relative = X_COperator.rotation() @ anchor.X_COperator.rotation().inverse()
        R_target = R @ R_relative @ R.inverse() @ anchor.X_WRobot.rotation()
        # Re-orthonormalize: sensor noise and long products must not drift off SO(3).
        return RigidTransform(RotationMatrix(R_target.ToQuaternion()), p)

    # ------------------------------------------------------------------ update
    def _Update(self, context, state):
        previous: _TpgState = context.get_abstract_state(self._state_index).get_value()
        s = copy.deepcopy(previous)
        s.status.time = context.get_time()
        operator = self._operator_state_port.Eval(context)
        command = self._tablis_command_port.Eval(context) if self._tablis_command_port.HasValue(context) else None
        command = command if isinstance(command, TablisCommand) else TablisCommand()
        fixed = tuple(name for name in END_EFFECTORS if name in tuple(command.fixed))
        self._Step(s, operator, command, fixed, context)
        state.get_mutable_abstract_state(self._state_index).set_value(s)

    def _Step(self, s: _TpgState, operator, command: TablisCommand, fixed: tuple[str, ...], context):
        status = s.status
        if not isinstance(operator, OperatorState) or not operator.valid:
            status.invalid_count += 1
            status.mode = "holding: operator state not valid" if status.latched else "waiting for operator"
            return
        X_C = operator.X_C
        if any(name not in X_C or not _PoseIsFinite(X_C[name]) for name in END_EFFECTORS):
            status.rejected_count += 1
            status.mode = "holding: operator pose missing or not finite"
            return
        rotation = command.rotation
        if not isinstance(rotation, RotationMatrix) or not np.all(np.isfinite(rotation.matrix())):
            status.rejected_count += 1
            status.mode = "holding: commanded rotation not finite"
            return
        if status.latched and s.last_X_C:
            jump = max(
                float(np.linalg.norm(X_C[name].translation() - s.last_X_C[name].translation()))
                for name in END_EFFECTORS
            )
            if jump > self._params.max_jump:
                s.jump_ticks += 1
                status.jump_count += 1
                if s.jump_ticks * self._params.period < self._params.jump_persist:
                    status.mode = f"holding: operator jumped {jump:.2f} m in one tick"
                    s.targets = copy.copy(s.targets)
                    s.targets.time = context.get_time()
                    return
                # The operator stays there: continue from the held targets.
                for name in END_EFFECTORS:
                    s.anchors[name] = _Anchor(X_C[name], s.targets.X_W[name])
                    s.status.rebases += 1
            s.jump_ticks = 0
        s.last_X_C = dict(X_C)

        restart = int(command.restart_count) != s.restart_count_seen
        if status.latched and int(command.reset_count) != s.reset_count_seen:
            s.reset_count_seen = int(command.reset_count)
            self._StartReset(s, context.get_time())
        if s.reset_start is not None:
            self._StepReset(s, X_C, context.get_time())
            return
        if not status.latched or restart:
            q = self._MeasuredPositions(context)
            if q is None:
                status.bad_state_count += 1
                status.mode = "holding: measured state not finite"
                return
            s.restart_count_seen = int(command.restart_count)
            self._Latch(s, X_C, q, rotation, fixed, bool(command.paused))
        else:
            self._Rebase(s, X_C, rotation, fixed, bool(command.paused))

        if command.paused:
            status.mode = "paused"
        else:
            status.mode = "following"
            X_W = dict(s.targets.X_W)
            clamped = False
            for name in END_EFFECTORS:
                if name not in fixed:
                    X_W[name], was_clamped = self._Reach(s, name, self._Target(s, name, X_C[name]))
                    clamped = clamped or was_clamped
            if clamped:
                status.clamped_count += 1
            root_yaw = _MeanYaw([X_W[f].rotation() for f in _FEET])
            s.targets = EndEffectorTargets(
                X_W=X_W,
                R_WHead=RotationMatrix.MakeZRotation(root_yaw - s.root_yaw_start) @ s.R_WHead_start,
                R_WRoot=RotationMatrix.MakeZRotation(root_yaw),
                fixed=fixed,
                valid=True,
                epoch=s.targets.epoch,
                time=context.get_time(),
            )
            return
        s.targets = copy.copy(s.targets)
        s.targets.fixed = fixed
        s.targets.time = context.get_time()

    def _StartReset(self, s: _TpgState, t: float):
        """Paper's Lb-2 + Lb-3: targets to the reset posture, placed at the feet's current targets."""
        poses, _ = self._RobotPoses(self._plant.GetPositionsFromArray(self._model, self._q_reset))
        X_WMid_reset = _FeetMidpoint(poses)
        X_WMid_now = _FeetMidpoint(s.targets.X_W)
        X_move = X_WMid_now @ X_WMid_reset.inverse()
        s.reset_from = dict(s.targets.X_W)
        s.reset_to = {name: X_move @ poses[name] for name in END_EFFECTORS}
        for foot in _FEET:  # the feet stay where they are
            s.reset_to[foot] = s.targets.X_W[foot]
        s.reset_start = t
        s.home = dict(s.reset_to)  # the reach limits are centred on the reset posture now
        s.status.resets += 1

    def _StepReset(self, s: _TpgState, X_C, t: float):
        duration = max(self._params.reset_duration, 1e-6)
        a = min(max((t - s.reset_start) / duration, 0.0), 1.0)
        a = a * a * a * (10 - 15 * a + 6 * a * a)
        X_W = {}
        for name in END_EFFECTORS:
            X0, X1 = s.reset_from[name], s.reset_to[name]
            q = X0.rotation().ToQuaternion().slerp(a, X1.rotation().ToQuaternion())
            X_W[name] = RigidTransform(RotationMatrix(q), (1 - a) * X0.translation() + a * X1.translation())
        s.targets = copy.copy(s.targets)
        s.targets.X_W, s.targets.time = X_W, t
        s.status.mode = "resetting pose"
        if a >= 1.0:
            # Done: the operator's current pose now maps onto the reset posture.
            s.anchors = {name: _Anchor(X_C[name], X_W[name]) for name in END_EFFECTORS}
            s.reset_start = None

    def _Latch(self, s: _TpgState, X_C, q_model, rotation, fixed, paused):
        """Start values from the robot's measured pose and the operator's (paper: start of maneuvering)."""
        poses, R_WHead = self._RobotPoses(q_model)
        s.anchors = {name: _Anchor(X_C[name], poses[name]) for name in END_EFFECTORS}
        s.home = dict(poses)
        s.last_X_C = dict(X_C)
        root_yaw = _MeanYaw([poses[f].rotation() for f in _FEET])
        s.R_heading = RotationMatrix.MakeZRotation(root_yaw if self._params.align_with_robot_heading else 0.0)
        s.rotation = rotation
        s.R_WHead_start = R_WHead
        s.root_yaw_start = root_yaw
        s.fixed, s.paused = fixed, paused
        s.targets = EndEffectorTargets(
            X_W=dict(poses),
            R_WHead=R_WHead,
            R_WRoot=RotationMatrix.MakeZRotation(root_yaw),
            fixed=fixed,
            valid=True,
            epoch=s.targets.epoch + 1,
        )
        s.status.latched = True
        s.status.latches += 1

    def _Rebase(self, s: _TpgState, X_C, rotation, fixed, paused):
        """Re-anchors links at their current targets where a change must not make them jump."""
        rotated = not np.allclose(rotation.matrix(), s.rotation.matrix(), atol=1e-9)
        resumed = s.paused and not paused
        for name in END_EFFECTORS:
            released = name in s.fixed and name not in fixed
            if rotated or resumed or released:
                s.anchors[name] = _Anchor(X_C[name], s.targets.X_W[name])
                s.status.rebases += 1
        s.rotation, s.fixed, s.paused = rotation, fixed, paused
