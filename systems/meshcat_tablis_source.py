"""An interactive operator source: a person at a browser drives the operator through Meshcat.

Controls (added to the Meshcat's control panel by the constructor, removed by Delete()):

- sliders for each end effector's displacement from OPERATOR_START (systems/
  scripted_operator.py) in the cockpit frame C (x forward, y left, z up): hands
  +-``hand_range``, feet +-``foot_range`` (m); hand roll/pitch/yaw about C's axes (rad);
  the two triggers (0..1);
- one button per operator button, each bound to a keyboard key (MESHCAT_BUTTON_KEYS,
  left controller on QWERT, right on YUIOP). A click or key press reads as pressed for
  ``hold_time``, so a combination (the paper's Lb-2 + Lb-3 reset, Rb-2 + Rb-3 record) is
  two clicks or keys within that window;
- a gamepad, if the browser sees one (press any gamepad button in the Meshcat window once
  so the browser reports it). W3C "standard" layout: the left stick moves the left hand
  and the right stick the right hand, forward/back and left/right at up to
  ``gamepad_speed``; holding a bumper (LB / RB) turns its stick's forward/back into
  up/down; a stick click recenters that hand; the analog triggers drive the triggers; the
  buttons of GAMEPAD_BUTTONS press the operator buttons (held while down, plus
  ``hold_time``). Gamepad motion adds to the sliders' displacement.

A periodic unrestricted update (``period``, 50 Hz by default) reads Meshcat into abstract
state; the outputs are a zero-order hold of it. Meshcat is read as it is at each update
(wall clock), so run the simulator at a real-time rate of about 1. The output is always
valid: a person pauses with Lb-1, and a closed browser merely freezes the controls.
Key map and gamepad table: docs/operator_sources.md.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform, RollPitchYaw
from wbil.systems.messages import END_EFFECTORS, OPERATOR_BUTTONS, OperatorState, TablisSourceStatus
from wbil.systems.scripted_operator import OPERATOR_START
from wbil.systems.tablis_source import TablisSource

# Keyboard keys (JavaScript KeyboardEvent.code) that click each operator button.
MESHCAT_BUTTON_KEYS = {
    "Lb-1": "KeyQ",
    "Lb-2": "KeyW",
    "Lb-3": "KeyE",
    "Lb-4": "KeyR",
    "Lb-5": "KeyT",
    "Rb-1": "KeyY",
    "Rb-2": "KeyU",
    "Rb-3": "KeyI",
    "Rb-4": "KeyO",
    "Rb-5": "KeyP",
}

# Standard-gamepad button index that presses each operator button. The combinations of the
# paper's table are adjacent: Lb-2 + Lb-3 is the D-pad's up-left diagonal, Rb-2 + Rb-3 the
# X and Y face buttons under one thumb.
GAMEPAD_BUTTONS = {
    "Lb-1": 8,  # Back / Select
    "Lb-2": 14,  # D-pad left
    "Lb-3": 12,  # D-pad up
    "Lb-4": 15,  # D-pad right
    "Lb-5": 13,  # D-pad down
    "Rb-1": 9,  # Start
    "Rb-2": 2,  # X (left face button)
    "Rb-3": 3,  # Y (top)
    "Rb-4": 1,  # B (right)
    "Rb-5": 0,  # A (bottom)
}
# Standard-gamepad indices of the sticks, bumpers (z modifier), stick clicks (recenter)
# and analog triggers, per hand.
GAMEPAD_HANDS = {
    "left_hand": {"axis_x": 0, "axis_y": 1, "bumper": 4, "stick_click": 10, "trigger": 6},
    "right_hand": {"axis_x": 2, "axis_y": 3, "bumper": 5, "stick_click": 11, "trigger": 7},
}
_TRIGGER_HANDS = ("left_hand", "right_hand")  # OperatorState.triggers order
_AXES = ("dx", "dy", "dz")
_ANGLES = ("roll", "pitch", "yaw")
_HANDS = ("right_hand", "left_hand")


@dataclass
class MeshcatTablisSourceParams:
    """Args of MeshcatTablisSource."""

    # Update period (s) of reading Meshcat (30-100 Hz is plenty for a person).
    period: float = 0.02
    # A click or key press (or a released gamepad button) reads as pressed this long (s).
    hold_time: float = 0.3
    # Slider ranges: hand and foot displacement (m), hand rotation (rad).
    hand_range: float = 0.5
    foot_range: float = 0.2
    rotation_range: float = math.pi / 2
    # Slider resolution (m, rad).
    position_step: float = 0.005
    rotation_step: float = 0.01
    # Hand speed (m/s) at full stick deflection, and the stick dead zone (0..1).
    gamepad_speed: float = 0.25
    gamepad_deadzone: float = 0.15
    # Prepended to every control's name (two sources on one Meshcat need different ones).
    prefix: str = ""


@dataclass
class ButtonHolds:
    """Click counts seen so far and when each button was last active (click or held)."""

    clicks: tuple[int, ...] = (0,) * len(OPERATOR_BUTTONS)
    last_active: tuple[float, ...] = (-math.inf,) * len(OPERATOR_BUTTONS)


def UpdateButtonHolds(
    holds: ButtonHolds, t: float, clicks, held, hold_time: float
) -> tuple[ButtonHolds, tuple[bool, ...]]:
    """One tick of the click-to-pressed logic: returns the new holds and the pressed buttons.

    ``clicks`` are the cumulative click counts (Meshcat's GetButtonClicks), ``held`` whether
    each button is held down right now (gamepad). A button reads pressed while held and for
    ``hold_time`` after its last click or release. A count that went down (the button was
    re-added, which resets Meshcat's count) is taken as the new baseline, not as a click.
    """
    last_active = list(holds.last_active)
    for i, (count, seen, down) in enumerate(zip(clicks, holds.clicks, held, strict=True)):
        if count > seen or down:
            last_active[i] = t
    pressed = tuple(bool(down) or t - active < hold_time for down, active in zip(held, last_active, strict=True))
    return ButtonHolds(clicks=tuple(int(c) for c in clicks), last_active=tuple(last_active)), pressed


@dataclass
class _MeshcatSourceState:
    operator: OperatorState
    holds: ButtonHolds = field(default_factory=ButtonHolds)
    # Gamepad-driven hand displacement (m, C), per hand name.
    gamepad_offsets: dict[str, np.ndarray] = field(default_factory=lambda: {h: np.zeros(3) for h in _HANDS})
    last_update_time: float | None = None
    status: TablisSourceStatus = field(default_factory=TablisSourceStatus)


def _Deadzone(value: float, deadzone: float) -> float:
    """Stick value with the dead zone removed, rescaled so full deflection stays 1."""
    if abs(value) <= deadzone:
        return 0.0
    return math.copysign((abs(value) - deadzone) / (1.0 - deadzone), value)


class MeshcatTablisSource(TablisSource):
    """The operator from Meshcat sliders, buttons (keyboard keys) and a gamepad (see module doc).

    .. pydrake_system::

        name: MeshcatTablisSource
        input_ports:
        - feedback (optional, unused)
        output_ports:
        - operator_state
        - source_status

    ``operator_state`` is an always-valid OperatorState: OPERATOR_START moved by the
    sliders and the gamepad, triggers from the trigger sliders or the gamepad's triggers
    (the larger), buttons from clicks, keys and gamepad buttons. ``source_status.received``
    counts the updates that read Meshcat.

    Args:
        meshcat: the Meshcat to add the controls to.
        params: MeshcatTablisSourceParams.
    """

    def __init__(self, meshcat: Meshcat, params: MeshcatTablisSourceParams | None = None):
        super().__init__()
        self._meshcat = meshcat
        self._params = params or MeshcatTablisSourceParams()
        p = self._params
        if p.period <= 0 or p.hold_time < 0:
            raise ValueError("MeshcatTablisSource: period must be positive and hold_time non-negative")

        taken = set(meshcat.GetSliderNames()) | set(meshcat.GetButtonNames())
        if any(p.prefix + button in taken for button in OPERATOR_BUTTONS):
            raise ValueError(
                f"MeshcatTablisSource: the Meshcat already has operator controls named '{p.prefix}...'; "
                "Delete() the other source or give this one another prefix"
            )
        self._slider_names: dict[tuple[str, str], str] = {}
        for name in END_EFFECTORS:
            reach = p.hand_range if name in _HANDS else p.foot_range
            for axis in _AXES:
                self._AddSlider((name, axis), f"{name.replace('_', ' ')} {axis} (m)", reach, p.position_step)
            if name in _HANDS:
                for angle in _ANGLES:
                    label = f"{name.replace('_', ' ')} {angle} (rad)"
                    self._AddSlider((name, angle), label, p.rotation_range, p.rotation_step)
        for hand in _TRIGGER_HANDS:
            label = f"{hand.split('_')[0]} trigger"
            self._slider_names[(hand, "trigger")] = p.prefix + label
            meshcat.AddSlider(name=p.prefix + label, min=0.0, max=1.0, step=0.01, value=0.0)
        self._button_names = {button: p.prefix + button for button in OPERATOR_BUTTONS}
        for button, name in self._button_names.items():
            meshcat.AddButton(name=name, keycode=MESHCAT_BUTTON_KEYS[button])
        self._deleted = False

        initial = _MeshcatSourceState(operator=OperatorState(X_C=dict(OPERATOR_START), valid=True))
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))

        self.DeclareInitializationUnrestrictedUpdateEvent(self._UpdateFromMeshcat)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_sec=p.period, offset_sec=0.0, update=self._UpdateFromMeshcat)

    def _AddSlider(self, key: tuple[str, str], label: str, reach: float, step: float):
        name = self._params.prefix + label
        self._slider_names[key] = name
        self._meshcat.AddSlider(name=name, min=-reach, max=reach, step=step, value=0.0)

    @property
    def params(self) -> MeshcatTablisSourceParams:
        return self._params

    def slider_name(self, end_effector: str, quantity: str) -> str:
        """The Meshcat slider of ``end_effector`` (END_EFFECTORS, or "left_hand" /
        "right_hand" for the triggers) and ``quantity``: "dx", "dy", "dz", "roll", "pitch",
        "yaw" (hands) or "trigger"."""
        return self._slider_names[(end_effector, quantity)]

    def button_name(self, button: str) -> str:
        """The Meshcat button of an OPERATOR_BUTTONS name."""
        return self._button_names[button]

    def Delete(self):
        """Removes this source's sliders and buttons from Meshcat; the outputs then hold."""
        for name in self._slider_names.values():
            self._meshcat.DeleteSlider(name=name, strict=False)
        for name in self._button_names.values():
            self._meshcat.DeleteButton(name=name, strict=False)
        self._deleted = True

    # ------------------------------------------------------------------- update
    def _ReadGamepad(self):
        """(axes, button values) of the gamepad, or None when the browser reports none."""
        gamepad = self._meshcat.GetGamepad()
        if gamepad.index is None:
            return None
        return list(gamepad.axes), list(gamepad.button_values)

    def _UpdateFromMeshcat(self, context, state):
        if self._deleted:
            return
        p = self._params
        t = context.get_time()
        s = copy.copy(state.get_abstract_state(self._state_index).get_value())
        dt = 0.0 if s.last_update_time is None else min(max(t - s.last_update_time, 0.0), 2.0 * p.period)
        slider = {key: self._meshcat.GetSliderValue(name) for key, name in self._slider_names.items()}

        gamepad = self._ReadGamepad()
        axes, values = gamepad if gamepad is not None else ([], [])

        def Axis(i):
            return _Deadzone(float(axes[i]), p.gamepad_deadzone) if i < len(axes) else 0.0

        def Value(i):
            return float(values[i]) if i < len(values) else 0.0

        offsets = {}
        for hand in _HANDS:
            pad = GAMEPAD_HANDS[hand]
            offset = np.array(s.gamepad_offsets[hand], dtype=float)
            if Value(pad["stick_click"]) > 0.5:
                offset[:] = 0.0
            else:
                # Stick up is negative in the standard layout; y is to the operator's left.
                forward, left = -Axis(pad["axis_y"]), -Axis(pad["axis_x"])
                rate = np.array([0.0, left, forward] if Value(pad["bumper"]) > 0.5 else [forward, left, 0.0])
                offset = np.clip(offset + p.gamepad_speed * dt * rate, -p.hand_range, p.hand_range)
            offsets[hand] = offset

        X_C = {}
        for name in END_EFFECTORS:
            start = OPERATOR_START[name]
            displacement = np.array([slider[(name, axis)] for axis in _AXES])
            R = start.rotation()
            if name in _HANDS:
                displacement = displacement + offsets[name]
                R = RollPitchYaw(*(slider[(name, angle)] for angle in _ANGLES)).ToRotationMatrix() @ R
            X_C[name] = RigidTransform(R, start.translation() + displacement)
        triggers = tuple(
            float(np.clip(max(slider[(hand, "trigger")], Value(GAMEPAD_HANDS[hand]["trigger"])), 0.0, 1.0))
            for hand in _TRIGGER_HANDS
        )
        clicks = [self._meshcat.GetButtonClicks(self._button_names[b]) for b in OPERATOR_BUTTONS]
        held = [Value(GAMEPAD_BUTTONS[b]) > 0.5 for b in OPERATOR_BUTTONS]
        s.holds, buttons = UpdateButtonHolds(s.holds, t, clicks, held, p.hold_time)

        s.operator = OperatorState(X_C=X_C, triggers=triggers, buttons=buttons, time=t, valid=True)
        s.gamepad_offsets = offsets
        s.last_update_time = t
        s.status = replace(s.status, received=s.status.received + 1, last_receive_time=t)
        state.get_mutable_abstract_state(self._state_index).set_value(s)

    # ------------------------------------------------------------------ outputs
    def _CalcOperatorState(self, context, output):
        output.set_value(copy.copy(context.get_abstract_state(self._state_index).get_value().operator))

    def _CalcSourceStatus(self, context, output):
        output.set_value(replace(context.get_abstract_state(self._state_index).get_value().status))
