"""A scripted operator: TABLIS-like end-effector motions from a list of waypoints.

The operator's start poses in the cockpit frame C (z up, x forward) are fixed;
each waypoint gives, at a time, the displacement of each end effector from its
start (m, in C) and the triggers; between waypoints the motion follows a
minimum-jerk profile, as a human reach does. Only displacements matter
downstream (the TargetPoseGenerator latches the start), so the start poses are
merely plausible ones for a seated operator.

The named scripts are the pose-generation checks; the task demonstrators of the
teleoperation layer build their own waypoint lists.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from wbil.systems.messages import END_EFFECTORS, OPERATOR_BUTTONS, OperatorState, TablisSourceStatus
from wbil.systems.tablis_source import TablisSource

# Plausible start poses of a seated TABLIS operator (cockpit frame, m).
OPERATOR_START = {
    "right_hand": RigidTransform([0.35, -0.25, 1.0]),
    "left_hand": RigidTransform([0.35, 0.25, 1.0]),
    "right_foot": RigidTransform([0.0, -0.1, 0.0]),
    "left_foot": RigidTransform([0.0, 0.1, 0.0]),
}


@dataclass
class OperatorWaypoint:
    """The operator's displacement from the start at ``t`` (s): end effector -> [dx, dy, dz]
    (m, cockpit frame; missing ones stay at the start), its rotation from the start pose
    (end effector -> rotation vector [rad], cockpit frame, applied before the start
    orientation; missing ones keep it), and the two triggers (0..1)."""

    t: float
    displacement: dict[str, list[float]] = field(default_factory=dict)
    triggers: tuple[float, float] = (0.0, 0.0)
    rotation: dict[str, list[float]] = field(default_factory=dict)


@dataclass
class VisualServo:
    """The operator watches the robot's end effector ``name`` and corrects what they
    command until it is where they want it: the scripted displacement, scaled by
    ``scale`` (the TargetPoseGenerator's) and added to the end effector's start pose in
    the world ``p_WStart``, is the goal; the operator's command gains the integral of
    ``gain`` x (goal - measured) / scale, at most ``limit`` (m) in each axis, from
    ``t0`` on. Needs the ``state`` input (the robot's measured [q; v])."""

    name: str
    p_WStart: list[float]
    scale: float = 0.96
    gain: float = 1.5
    limit: float = 0.08
    t0: float = 0.0


@dataclass
class ForceLimit:
    """From ``t0`` to ``t1`` the operator feels the force on ``name`` (the TablisSource's
    ``feedback``) and does not push harder than ``newtons``: above it, they stop going
    down and ease back ``backoff_rate`` (m/s of operator motion) until the force drops,
    as a person pressing a pedal does. The script's vertical displacement of ``name`` is
    then held no lower than that level until ``t1``."""

    t0: float
    t1: float
    name: str
    newtons: float
    backoff_rate: float = 0.1


@dataclass
class ButtonPress:
    """Buttons (names of OPERATOR_BUTTONS) held down together from ``t`` for ``duration`` s."""

    t: float
    buttons: tuple[str, ...]
    duration: float = 0.2


def ReachAndStepScript(scale: float = 0.96) -> list[OperatorWaypoint]:
    """Issue 4's closed-loop check, as robot displacements divided by the operator->robot
    ``scale``: both hands 30 cm forward and 40 cm down (1-4 s), held; then the left foot
    up 10 cm (6-8 s), held, and back down (11-13 s)."""
    hands = {"right_hand": [0.30 / scale, 0.0, -0.40 / scale], "left_hand": [0.30 / scale, 0.0, -0.40 / scale]}
    foot_up = dict(hands, left_foot=[0.0, 0.0, 0.10 / scale])
    return [
        OperatorWaypoint(0.0),
        OperatorWaypoint(1.0),
        OperatorWaypoint(4.0, hands),
        OperatorWaypoint(6.0, hands),
        OperatorWaypoint(8.0, foot_up),
        OperatorWaypoint(11.0, foot_up),
        OperatorWaypoint(13.0, hands),
    ]


OPERATOR_SCRIPTS = {"reach_and_step": ReachAndStepScript}


def _RotationFromVector(w) -> RotationMatrix:
    w = np.asarray(w, dtype=float)
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return RotationMatrix()
    return RotationMatrix(AngleAxis(angle, w / angle))


def _MinimumJerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


class ScriptedOperator(TablisSource):
    """Streams an OperatorState that follows waypoints (valid from t = 0).

    .. pydrake_system::

        name: ScriptedOperator
        input_ports:
        - feedback (optional: force limits)
        output_ports:
        - operator_state
        - source_status

    Args:
        waypoints: OperatorWaypoint list, strictly increasing in time.
        presses: ButtonPress list (buttons are released otherwise).
        force_limits: ForceLimit list (needs ``feedback`` connected; without it they do nothing).
        servos: VisualServo list (needs ``state`` connected; without it they do nothing).
        period: update period (s) of the force limits and servos.
    """

    def __init__(
        self,
        waypoints: list[OperatorWaypoint],
        presses: list[ButtonPress] | None = None,
        force_limits: list[ForceLimit] | None = None,
        servos: list[VisualServo] | None = None,
        period: float = 0.01,
    ):
        super().__init__()
        if not waypoints or any(b.t <= a.t for a, b in zip(waypoints, waypoints[1:], strict=False)):
            raise ValueError("ScriptedOperator: waypoints must be a non-empty list with increasing times")
        for waypoint in waypoints:
            unknown = set(waypoint.displacement) - set(END_EFFECTORS)
            if unknown:
                raise ValueError(f"ScriptedOperator: unknown end effectors {sorted(unknown)}")
        self._presses = list(presses or [])
        for press in self._presses:
            unknown = set(press.buttons) - set(OPERATOR_BUTTONS)
            if unknown:
                raise ValueError(f"ScriptedOperator: unknown buttons {sorted(unknown)}")
        self._times = np.array([w.t for w in waypoints])
        self._offsets = np.array(
            [[w.displacement.get(name, [0.0, 0.0, 0.0]) for name in END_EFFECTORS] for w in waypoints], dtype=float
        )
        self._triggers = np.array([w.triggers for w in waypoints], dtype=float)
        self._rotations = [
            {name: _RotationFromVector(w.rotation.get(name, [0.0, 0.0, 0.0])) for name in END_EFFECTORS}
            for w in waypoints
        ]
        self._servos = list(servos or [])
        self._state_port = None
        if self._servos:
            from wbil.models.jaxon import END_EFFECTOR_FRAMES, MakeControllerPlant

            self._plant, self._model = MakeControllerPlant()
            self._plant_context = self._plant.CreateDefaultContext()
            self._servo_frames = {
                servo.name: self._plant.GetFrameByName(END_EFFECTOR_FRAMES[servo.name], self._model)
                for servo in self._servos
            }
            nx = self._plant.num_positions(self._model) + self._plant.num_velocities(self._model)
            self._state_port = self.DeclareVectorInputPort(name="state", size=nx)
        self._force_limits = list(force_limits or [])
        for limit in self._force_limits:
            if limit.name not in END_EFFECTORS:
                raise ValueError(f"ScriptedOperator: unknown end effector '{limit.name}' in a force limit")
        self._period = period
        # The lowest vertical displacement the force limits allow, by end effector (None: free).
        self._floor_index = self.DeclareAbstractState(AbstractValue.Make({}))
        # The servos' corrections of the command (operator frame, m), by end effector.
        self._correction_index = self.DeclareAbstractState(AbstractValue.Make({}))
        if self._force_limits:
            self.DeclarePeriodicUnrestrictedUpdateEvent(period_sec=period, offset_sec=0.0, update=self._UpdateFloors)
        if self._servos:
            self.DeclarePeriodicUnrestrictedUpdateEvent(period_sec=period, offset_sec=0.0, update=self._UpdateServos)

    def _Segment(self, t: float) -> tuple[int, float]:
        """(k, a): between waypoints k and k + 1 at minimum-jerk fraction a."""
        k = int(np.searchsorted(self._times, t, side="right")) - 1
        if k < 0:
            return 0, 0.0
        if k >= len(self._times) - 1:
            return len(self._times) - 1, 0.0
        return k, _MinimumJerk((t - self._times[k]) / (self._times[k + 1] - self._times[k]))

    def _Offsets(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        k, a = self._Segment(t)
        if a == 0.0:
            return self._offsets[k], self._triggers[k]
        offsets = (1 - a) * self._offsets[k] + a * self._offsets[k + 1]
        triggers = (1 - a) * self._triggers[k] + a * self._triggers[k + 1]
        return offsets, triggers

    def _Rotation(self, t: float, name: str) -> RotationMatrix:
        k, a = self._Segment(t)
        if a == 0.0:
            return self._rotations[k][name]
        q0, q1 = self._rotations[k][name].ToQuaternion(), self._rotations[k + 1][name].ToQuaternion()
        return RotationMatrix(q0.slerp(a, q1))

    def StateAt(self, t: float, floors: dict | None = None, corrections: dict | None = None) -> OperatorState:
        """The operator at ``t`` (the script, with vertical floors from the force limits and
        the servos' corrections)."""
        offsets, triggers = self._Offsets(t)
        if floors or corrections:
            offsets = offsets.copy()
            for name, c in (corrections or {}).items():
                offsets[END_EFFECTORS.index(name)] += c
            for name, z in (floors or {}).items():
                i = END_EFFECTORS.index(name)
                offsets[i, 2] = max(offsets[i, 2], z)
        X_C = {
            name: RigidTransform(
                self._Rotation(t, name) @ OPERATOR_START[name].rotation(),
                OPERATOR_START[name].translation() + offsets[i],
            )
            for i, name in enumerate(END_EFFECTORS)
        }
        down = {b for press in self._presses if press.t <= t < press.t + press.duration for b in press.buttons}
        buttons = tuple(name in down for name in OPERATOR_BUTTONS)
        return OperatorState(
            X_C=X_C, triggers=(float(triggers[0]), float(triggers[1])), buttons=buttons, time=t, valid=True
        )

    @property
    def end_time(self) -> float:
        """Time of the last waypoint or button release (s)."""
        ends = [float(self._times[-1])] + [press.t + press.duration for press in self._presses]
        return max(ends)

    def _CalcOperatorState(self, context, output):
        output.set_value(
            self.StateAt(
                context.get_time(),
                context.get_abstract_state(self._floor_index).get_value(),
                context.get_abstract_state(self._correction_index).get_value(),
            )
        )

    def _UpdateServos(self, context, state):
        if not self._state_port.HasValue(context):
            return
        t = context.get_time()
        x = np.asarray(self._state_port.Eval(context), dtype=float)
        q = x[: self._plant.num_positions(self._model)]
        if not np.all(np.isfinite(q)):
            return
        self._plant.SetPositions(self._plant_context, self._model, q)
        corrections = dict(context.get_abstract_state(self._correction_index).get_value())
        offsets, _ = self._Offsets(t)
        for servo in self._servos:
            if t < servo.t0:
                continue
            goal = np.asarray(servo.p_WStart) + servo.scale * offsets[END_EFFECTORS.index(servo.name)]
            measured = self._servo_frames[servo.name].CalcPoseInWorld(self._plant_context).translation()
            c = corrections.get(servo.name, np.zeros(3)) + servo.gain * self._period * (goal - measured) / servo.scale
            corrections[servo.name] = np.clip(c, -servo.limit, servo.limit)
        state.get_mutable_abstract_state(self._correction_index).set_value(corrections)

    def _UpdateFloors(self, context, state):
        t = context.get_time()
        floors = dict(context.get_abstract_state(self._floor_index).get_value())
        feedback = self.EvalFeedback(context)
        for limit in self._force_limits:
            if not limit.t0 <= t <= limit.t1:
                floors.pop(limit.name, None)
                continue
            if feedback is None or limit.name not in feedback.wrenches or feedback.gain <= 0:
                continue
            force = float(np.linalg.norm(feedback.wrenches[limit.name][3:])) / feedback.gain
            if not np.isfinite(force) or force <= limit.newtons:
                continue
            i = END_EFFECTORS.index(limit.name)
            scripted = self._Offsets(t)[0][i, 2]
            current = max(scripted, floors.get(limit.name, -np.inf))
            floors[limit.name] = current + limit.backoff_rate * self._period
        state.get_mutable_abstract_state(self._floor_index).set_value(floors)

    def _CalcSourceStatus(self, context, output):
        output.set_value(TablisSourceStatus(received=1, last_receive_time=context.get_time()))
