"""The grasp clock: per hand, the time since its finger command closed, as part of s.

An option of the PB-LSTM's state (TrainConfig.grasp_clock_s; off by default, the
paper's s is the image latent and the wrenches only). After the cloth's grasp the
caught tab moves neither the image nor the wrenches, and the policy's own command is
still while it waits: every input of the network is constant, and some trained
networks stay there for ever (the stall after the grasp, docs/learning.md "The cloth's
pull"). The clock is an input that keeps changing after the close, so the pull's onset
can be timed from it and not only from the LSTM's memory.

Per hand h, from the whole-body command u_t (JOINT_NAMES order) the network gets as
its input command (the demonstrator's recorded command in training, the policy's own
last command at run time, so both read the same thing):

    closed_t = mean of h's finger commands > threshold_h
    c_t = -1 while open; -1 + 2 min(tau_t / horizon, 1) while closed,

where tau_t is the period times the number of steps h has been closed (the step at
which it closed counts one, so the clock leaves -1 at the close itself), and
threshold_h the middle of h's mean finger command range over the training
demonstrations (a hand whose fingers move less than CLOSED_FINGER_RANGE_RAD there
never closes: its clock stays -1). Opening resets the clock.
"""

from __future__ import annotations

import math

import numpy as np
from wbil.models.jaxon import JOINT_NAMES, LEFT_HAND_JOINT_NAMES, RIGHT_HAND_JOINT_NAMES

# The hands of the clock, in the order of its dimensions in s.
CLOCK_HANDS = ("right", "left")
_FINGERS = [
    [JOINT_NAMES.index(name) for name in RIGHT_HAND_JOINT_NAMES],
    [JOINT_NAMES.index(name) for name in LEFT_HAND_JOINT_NAMES],
]
# The least range (rad) of a hand's mean finger command over the demonstrations for
# that hand to count as one that closes.
CLOSED_FINGER_RANGE_RAD = 0.1


def HandClosure(commands: np.ndarray) -> np.ndarray:
    """(..., 45) whole-body commands -> (..., 2) mean finger command per hand (CLOCK_HANDS)."""
    commands = np.asarray(commands, dtype=float)
    if commands.shape[-1] != len(JOINT_NAMES):
        raise ValueError(f"the grasp clock needs whole-body commands ({len(JOINT_NAMES)} joints), got {commands.shape}")
    return np.stack([commands[..., fingers].mean(axis=-1) for fingers in _FINGERS], axis=-1)


def ClockThresholds(commands: list[np.ndarray]) -> list[float]:
    """Per hand, the closing threshold from the demonstrations' commands (a list of
    (T, 45)): the middle of the hand's mean finger command range; inf for a hand whose
    range is under CLOSED_FINGER_RANGE_RAD."""
    closure = np.concatenate([HandClosure(u) for u in commands])
    low, high = closure.min(axis=0), closure.max(axis=0)
    moving = high - low >= CLOSED_FINGER_RANGE_RAD
    return [float(0.5 * (lo + hi)) if moves else math.inf for lo, hi, moves in zip(low, high, moving, strict=True)]


class GraspClock:
    """The clock of both hands, stepped once per command (see the module docstring).

    Args:
        thresholds: per hand (CLOCK_HANDS order), the closing threshold (rad; inf: never).
        period_s: the time between two steps (the policy's and the recording's period).
        horizon_s: the time over which the clock rises from -1 to 1.
    """

    def __init__(self, thresholds: list[float], period_s: float, horizon_s: float):
        if len(thresholds) != len(CLOCK_HANDS):
            raise ValueError(f"the grasp clock needs {len(CLOCK_HANDS)} thresholds, got {len(thresholds)}")
        if not (period_s > 0 and math.isfinite(period_s)) or not (horizon_s > 0 and math.isfinite(horizon_s)):
            raise ValueError(f"grasp clock period {period_s} s and horizon {horizon_s} s must be finite and > 0")
        self.thresholds = np.asarray(thresholds, dtype=float)
        self.period_s = float(period_s)
        self.horizon_s = float(horizon_s)
        self.Reset()

    def Reset(self) -> None:
        self._closed_steps = np.zeros(len(CLOCK_HANDS), dtype=int)  # steps closed, the close's counting one; 0: open

    def Step(self, command: np.ndarray) -> np.ndarray:
        """The clock (2,) at the step whose input command is ``command`` (45,). A
        non-finite command leaves the clock as it was and returns its current value."""
        closure = HandClosure(command)
        if np.all(np.isfinite(closure)):
            closed = closure > self.thresholds
            self._closed_steps = np.where(closed, self._closed_steps + 1, 0)
        return self.Value()

    def Save(self) -> np.ndarray:
        """The clock's state, for Restore."""
        return self._closed_steps.copy()

    def Restore(self, saved: np.ndarray) -> None:
        self._closed_steps = np.asarray(saved).copy()

    def Value(self) -> np.ndarray:
        elapsed = self._closed_steps * self.period_s
        return (-1.0 + 2.0 * np.minimum(elapsed / self.horizon_s, 1.0)).astype(np.float32)


def ClockSeries(commands: np.ndarray, thresholds: list[float], period_s: float, horizon_s: float) -> np.ndarray:
    """(T, 45) input commands of one sequence -> (T, 2) clock, stepped as at run time."""
    clock = GraspClock(thresholds, period_s, horizon_s)
    return np.stack([clock.Step(u) for u in np.asarray(commands)]) if len(commands) else np.zeros((0, 2), np.float32)
