r"""The TABLIS Interface: the hand controllers' buttons and triggers, and force feedback.

The paper's button table (section "TABLIS Interface"), acted on at the rising edge
of a press (a combination when its last button goes down while the others are held):

=============  ====================================================================
Lb-1           pause control: the TargetPoseGenerator holds the targets, so the
               HFPG's command holds; press again (or Rb-1) to resume
Lb-2 + Lb-3    reset robot pose (``TablisCommand.reset_count``)
Rb-1           restart control: re-latch the operator's and the robot's start
               poses (``restart_count``); also ends a pause
Rb-2 + Rb-3    record trigger: start / stop an episode (``recording``)
Lt-1 / Rt-1    trigger of that hand -> thumb, index and middle finger angles
Lb-4 / Rb-4    finger lock of that hand (the MSL hand's lock, for the box task):
               index and middle held at 90 deg, the lock lever engaged
=============  ====================================================================

Lb-5 and Rb-5 are free. Finger angles: trigger value :math:`a \in [0, 1]` gives
:math:`\theta = a\,\theta_{closed}` for the index (both joints), middle and thumb
flexion, the thumb's base swing fixed; a locked hand keeps index and middle at
90 deg whatever the trigger, and its thumb still follows it.

Force feedback (the paper's bilateral control): the wrist and ankle sensors'
wrenches, turned into what the environment applies to each robot end effector
(the hands' own weight removed), expressed in the cockpit frame (world frame turned
by the robot's heading), times ``feedback_gain`` (``one_leg_feedback_gain`` while
standing on one leg, as in the paper, so the operator is not pushed off balance).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RotationMatrix
from pydrake.systems.framework import LeafSystem
from wbil.models.jaxon import FORCE_SENSORS, HAND_JOINT_NAMES, HandMass, MakeControllerPlant
from wbil.systems.messages import (
    DOUBLE_SUPPORT,
    END_EFFECTORS,
    OPERATOR_BUTTONS,
    ContactMode,
    OperatorFeedback,
    OperatorState,
    TablisCommand,
)

G = 9.81
# Sensor of each end effector (FORCE_SENSORS names).
_SENSOR_OF = {
    "right_hand": "right_wrist",
    "left_hand": "left_wrist",
    "right_foot": "right_ankle",
    "left_foot": "left_ankle",
}


@dataclass
class TablisInterfaceParams:
    """Args of TablisInterface."""

    # Update period (s): the paper's master side runs at 100 Hz.
    period: float = 0.01
    # Closed finger angles (rad) at a fully pulled trigger, by joint suffix
    # (models/jaxon HAND_JOINT_SUFFIXES); joints not listed stay at 0.
    closed_angles: dict[str, float] = field(
        default_factory=lambda: {
            "INDEX_JOINT0": 1.3,
            "INDEX_JOINT1": 1.0,
            "MIDDLE_JOINT0": 1.3,
            "THUMB_JOINT1": 1.2,
        }
    )
    # A locked hand: index and middle at 90 deg, the lock lever at its stop.
    locked_angles: dict[str, float] = field(
        default_factory=lambda: {
            "INDEX_JOINT0": np.pi / 2,
            "INDEX_JOINT1": 0.0,
            "MIDDLE_JOINT0": np.pi / 2,
            "LOCK_JOINT0": 0.25,
        }
    )
    # Hands whose lock is engaged from the start (right, left).
    initial_finger_lock: tuple[bool, bool] = (False, False)
    # Feedback gain on the wrenches, and the lower one in one-leg mode.
    feedback_gain: float = 1.0
    one_leg_feedback_gain: float = 0.3


@dataclass
class _InterfaceState:
    command: TablisCommand
    buttons: tuple[bool, ...] = (False,) * 10
    # Ticks with an invalid or malformed operator state.
    invalid_count: int = 0


def _Button(buttons, name: str) -> bool:
    return bool(buttons[OPERATOR_BUTTONS.index(name)])


def _Rising(now, before, combo: tuple[str, ...]) -> bool:
    """The combination is down now and was not complete before."""
    return all(_Button(now, b) for b in combo) and not all(_Button(before, b) for b in combo)


class TablisInterface(LeafSystem):
    """Buttons -> TablisCommand, triggers -> finger angles, sensors -> feedback (module doc).

    .. pydrake_system::

        name: TablisInterface
        input_ports:
        - operator_state
        - contact_mode (optional)
        - state (optional)
        - right_wrist_wrench_measured (optional)
        - left_wrist_wrench_measured (optional)
        - right_ankle_wrench_measured (optional)
        - left_ankle_wrench_measured (optional)
        output_ports:
        - tablis_command
        - q_fingers_commanded
        - feedback

    ``state`` is the robot model instance's measured [q; v] (for the sensors'
    orientations); the wrench ports are the station's sensor outputs. An invalid or
    malformed operator state leaves the command as it was (no button acts).

    Args:
        params: TablisInterfaceParams.
    """

    def __init__(self, params: TablisInterfaceParams | None = None):
        super().__init__()
        self._params = p = params or TablisInterfaceParams()
        self._plant, self._model = MakeControllerPlant()
        self._plant_context = self._plant.CreateDefaultContext()
        self._sensor_bodies = {
            name: self._plant.GetJointByName(FORCE_SENSORS[sensor][0], self._model).child_body()
            for name, sensor in _SENSOR_OF.items()
        }
        self._hand_mass = {f"{side}_hand": HandMass(self._plant, self._model, side) for side in ("right", "left")}
        self._finger_open, self._finger_closed, self._finger_locked = self._FingerTables()

        self._operator_state_port = self.DeclareAbstractInputPort(
            name="operator_state", model_value=AbstractValue.Make(OperatorState())
        )
        self._contact_mode_port = self.DeclareAbstractInputPort(
            name="contact_mode", model_value=AbstractValue.Make(ContactMode())
        )
        nx = self._plant.num_positions(self._model) + self._plant.num_velocities(self._model)
        self._state_port = self.DeclareVectorInputPort(name="state", size=nx)
        self._wrench_ports = {
            name: self.DeclareVectorInputPort(name=f"{sensor}_wrench_measured", size=6)
            for name, sensor in _SENSOR_OF.items()
        }

        initial = _InterfaceState(
            command=TablisCommand(
                finger_lock=tuple(p.initial_finger_lock), q_fingers=self._Fingers((0.0, 0.0), p.initial_finger_lock)
            )
        )
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        self._feedback_index = self.DeclareAbstractState(AbstractValue.Make(OperatorFeedback()))
        state_ticket = {self.all_state_ticket()}
        self.DeclareAbstractOutputPort(
            "tablis_command",
            alloc=lambda: AbstractValue.Make(TablisCommand()),
            calc=self._CalcTablisCommand,
            prerequisites_of_calc=state_ticket,
        )
        self.DeclareVectorOutputPort(
            "q_fingers_commanded",
            size=len(HAND_JOINT_NAMES),
            calc=self._CalcFingers,
            prerequisites_of_calc=state_ticket,
        )
        self.DeclareAbstractOutputPort(
            "feedback",
            alloc=lambda: AbstractValue.Make(OperatorFeedback()),
            calc=self._CalcFeedback,
            prerequisites_of_calc=state_ticket,
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_sec=p.period, offset_sec=0.0, update=self._Update)

    @property
    def params(self) -> TablisInterfaceParams:
        return self._params

    # ------------------------------------------------------------------ tables
    def _FingerTables(self):
        p = self._params
        n = len(HAND_JOINT_NAMES)
        open_, closed, locked = np.zeros(n), np.zeros(n), np.full(n, np.nan)
        for i, name in enumerate(HAND_JOINT_NAMES):
            suffix = name[2:]
            joint = self._plant.GetJointByName(name, self._model)
            lower, upper = float(joint.position_lower_limits()[0]), float(joint.position_upper_limits()[0])
            # Angles are given for the right hand; mirrored joints (limits on the negative side) flip.
            sign = -1.0 if upper <= 0.0 < -lower else 1.0
            closed[i] = np.clip(sign * p.closed_angles.get(suffix, 0.0), lower, upper)
            if suffix in p.locked_angles:
                locked[i] = np.clip(sign * p.locked_angles[suffix], lower, upper)
        return open_, closed, locked

    def _Fingers(self, triggers, lock) -> np.ndarray:
        q = np.empty(len(HAND_JOINT_NAMES))
        half = len(HAND_JOINT_NAMES) // 2
        for k, (a, locked) in enumerate(zip(triggers, lock, strict=True)):  # 0 right, 1 left
            a = float(np.clip(a, 0.0, 1.0)) if np.isfinite(a) else 0.0
            sl = slice(k * half, (k + 1) * half)
            q[sl] = (1 - a) * self._finger_open[sl] + a * self._finger_closed[sl]
            if locked:
                fixed = self._finger_locked[sl]
                q[sl] = np.where(np.isnan(fixed), q[sl], fixed)
        return q

    # ------------------------------------------------------------------ outputs
    def _CalcTablisCommand(self, context, output):
        output.set_value(context.get_abstract_state(self._state_index).get_value().command)

    def _CalcFingers(self, context, output):
        output.SetFromVector(context.get_abstract_state(self._state_index).get_value().command.q_fingers)

    def _CalcFeedback(self, context, output):
        output.set_value(context.get_abstract_state(self._feedback_index).get_value())

    # ------------------------------------------------------------------ update
    def _Update(self, context, state):
        s: _InterfaceState = copy.copy(context.get_abstract_state(self._state_index).get_value())
        operator = self._operator_state_port.Eval(context)
        if (
            isinstance(operator, OperatorState)
            and operator.valid
            and len(operator.buttons) == len(OPERATOR_BUTTONS)
            and len(operator.triggers) == 2
        ):
            s.command = self._Command(s.command, s.buttons, operator, context.get_time())
            s.buttons = tuple(bool(b) for b in operator.buttons)
        else:
            s.invalid_count += 1
        state.get_mutable_abstract_state(self._state_index).set_value(s)
        state.get_mutable_abstract_state(self._feedback_index).set_value(self._Feedback(context, s.command))

    def _Command(self, previous: TablisCommand, before, operator: OperatorState, t: float) -> TablisCommand:
        now = operator.buttons
        c = copy.copy(previous)
        if _Rising(now, before, ("Lb-1",)):
            c.paused = not c.paused
        if _Rising(now, before, ("Lb-2", "Lb-3")):
            c.reset_count += 1
        if _Rising(now, before, ("Rb-1",)):
            c.restart_count += 1
            c.paused = False
        if _Rising(now, before, ("Rb-2", "Rb-3")):
            c.recording = not c.recording
            c.record_count += 1
        lock = list(c.finger_lock)
        for k, button in enumerate(("Rb-4", "Lb-4")):
            if _Rising(now, before, (button,)):
                lock[k] = not lock[k]
        c.finger_lock = (lock[0], lock[1])
        c.q_fingers = self._Fingers(operator.triggers, c.finger_lock)
        c.time = t
        return c

    def _Feedback(self, context, command: TablisCommand) -> OperatorFeedback:
        p = self._params
        mode = self._contact_mode_port.Eval(context) if self._contact_mode_port.HasValue(context) else ContactMode()
        gain = p.feedback_gain if mode.mode == DOUBLE_SUPPORT else p.one_leg_feedback_gain
        if not self._state_port.HasValue(context):
            return OperatorFeedback(gain=gain, time=context.get_time())
        x = np.asarray(self._state_port.Eval(context), dtype=float)
        q = x[: self._plant.num_positions(self._model)]
        if not np.all(np.isfinite(q)):
            return OperatorFeedback(gain=gain, time=context.get_time())
        self._plant.SetPositions(self._plant_context, self._model, q)
        # The cockpit frame: the world turned by the robot's heading (pelvis yaw).
        R_WP = self._plant.GetBodyByName("WAIST", self._model).EvalPoseInWorld(self._plant_context).rotation()
        yaw = float(np.arctan2(R_WP.matrix()[1, 0], R_WP.matrix()[0, 0]))
        R_CW = RotationMatrix.MakeZRotation(-yaw).matrix()
        wrenches = {}
        for name in END_EFFECTORS:
            port = self._wrench_ports[name]
            if not port.HasValue(context):
                continue
            w = np.asarray(port.Eval(context), dtype=float)
            if not np.all(np.isfinite(w)):
                continue
            R_WS = self._sensor_bodies[name].EvalPoseInWorld(self._plant_context).rotation().matrix()
            force, torque = R_WS @ w[:3], R_WS @ w[3:]
            if name in self._hand_mass:
                force = force + np.array([0.0, 0.0, self._hand_mass[name] * G])
            wrenches[name] = gain * np.concatenate([R_CW @ torque, R_CW @ force])
        return OperatorFeedback(wrenches=wrenches, gain=gain, time=context.get_time())
