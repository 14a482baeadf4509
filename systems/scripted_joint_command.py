"""Scripted whole-body joint commands for balance scenarios (squat, load, one leg)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem
from wbil.models.jaxon import JOINT_NAMES, RESET_PELVIS_HEIGHT, LegBend

SCRIPTS = ("hold", "squat", "hold_load", "one_leg", "bad_command", "press_table")
# press_table: the right arm's angles (rad) that put the right hand's grasp point
# (diagrams/grasp.py GRASP_POINT) at (0.38, -0.26, 0.64) m in the world from the reset
# posture, 8 cm below the top of a table at x 0.55 (diagrams/task_objects.py AddTable, top
# at 0.72 m): found with InverseKinematics on the right arm's joints alone.
PRESS_TABLE_ARM = {
    "RARM_JOINT0": 0.731,
    "RARM_JOINT1": -0.067,
    "RARM_JOINT2": -0.284,
    "RARM_JOINT3": 0.007,
    "RARM_JOINT4": -0.219,
    "RARM_JOINT5": 0.001,
    "RARM_JOINT6": 0.004,
    "RARM_JOINT7": 0.119,
}
_THIGH = 0.38


def _MinimumJerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


def _Ramp(t: float, start: float, duration: float) -> float:
    return _MinimumJerk((t - start) / duration)


@dataclass
class ScriptParams:
    """Timing and sizes of the scripts (s, m)."""

    # squat: pelvis down by `squat_depth` over `move_time`, held `hold_time`, back up.
    squat_depth: float = 0.25
    move_time: float = 3.0
    hold_time: float = 1.0
    # one_leg: left foot raised by `lift_height`, held `lift_hold_time`.
    lift_height: float = 0.10
    lift_time: float = 2.0
    lift_hold_time: float = 10.0
    # Start of the motion (s).
    start_time: float = 1.0
    # bad_command: NaN commands between these times (s).
    bad_window: tuple = (1.0, 1.5)
    # press_table: the arm moves into the table over ``press_move_time``, holds
    # ``press_hold_time``, and moves back.
    press_move_time: float = 3.0
    press_hold_time: float = 2.0


class ScriptedJointCommand(LeafSystem):
    """A whole-body joint command q(t) (wbil joint order) from a named script.

    Scripts: ``hold`` (the initial posture), ``squat`` (knees bend, pelvis down
    ``squat_depth`` and back), ``hold_load`` (arms forward, hands about 0.4 m in
    front of the pelvis), ``one_leg`` (left foot raised ``lift_height``, held,
    lowered), ``bad_command`` (non-finite values in a time window, to test the
    controller's rejection), ``press_table`` (the right hand pressed 8 cm into the top of
    a table in front, ``PRESS_TABLE_ARM``, held, and back: the controller's press limit).

    .. pydrake_system::

        name: ScriptedJointCommand
        output_ports:
        - q_command

    Args:
        script: one of SCRIPTS.
        q_initial: the initial posture (wbil joint order).
        params: ScriptParams.
    """

    def __init__(self, script: str, q_initial: np.ndarray, params: ScriptParams | None = None):
        super().__init__()
        if script not in SCRIPTS:
            raise ValueError(f"unknown command script '{script}' (known: {', '.join(SCRIPTS)})")
        self._script = script
        self._params = params or ScriptParams()
        self._q0 = np.asarray(q_initial, dtype=float).copy()
        self._index = {name: i for i, name in enumerate(JOINT_NAMES)}
        self.DeclareVectorOutputPort(name="q_command", size=len(JOINT_NAMES), calc=self._Calc)

    def Duration(self) -> float:
        """How long the script takes, including a settling second at the end."""
        p = self._params
        if self._script == "squat":
            return p.start_time + 2 * p.move_time + p.hold_time + 1.0
        if self._script == "one_leg":
            return p.start_time + 2 * p.lift_time + p.lift_hold_time + 2.0
        if self._script == "press_table":
            return p.start_time + 2 * p.press_move_time + p.press_hold_time + 1.0
        return p.start_time + 3.0

    def CommandAt(self, t: float) -> np.ndarray:
        p = self._params
        q = self._q0.copy()
        if self._script == "squat":
            down = _Ramp(t, p.start_time, p.move_time) - _Ramp(t, p.start_time + p.move_time + p.hold_time, p.move_time)
            bend = LegBend(RESET_PELVIS_HEIGHT - p.squat_depth * down)
            for leg in ("RLEG", "LLEG"):
                i2, i3, i4 = (self._index[f"{leg}_JOINT{k}"] for k in (2, 3, 4))
                lean = self._Lean(leg)
                q[i2], q[i3], q[i4] = -bend - lean, 2 * bend, -bend + lean
        elif self._script == "hold_load":
            a = _Ramp(t, p.start_time, 2.0)
            for arm, sign in (("RARM", 1.0), ("LARM", -1.0)):
                target = {
                    f"{arm}_JOINT1": 0.1,
                    f"{arm}_JOINT2": sign * math.radians(-20.0),
                    f"{arm}_JOINT3": sign * 0.4,
                    f"{arm}_JOINT4": -1.3,
                }
                for name, value in target.items():
                    i = self._index[name]
                    q[i] = (1 - a) * self._q0[i] + a * value
        elif self._script == "one_leg":
            up = _Ramp(t, p.start_time, p.lift_time) - _Ramp(
                t, p.start_time + p.lift_time + p.lift_hold_time, p.lift_time
            )
            # Sagittal two-link IK: the ankle rises by `up * lift_height`, the sole stays level.
            i2, i3, i4 = (self._index[f"LLEG_JOINT{k}"] for k in (2, 3, 4))
            bend0 = 0.5 * self._q0[i3]
            length = 2 * _THIGH * math.cos(bend0) - up * p.lift_height
            bend = math.acos(min(1.0, length / (2 * _THIGH)))
            lean = self._Lean("LLEG")
            q[i2], q[i3], q[i4] = -bend - lean, 2 * bend, -bend + lean
        elif self._script == "press_table":
            a = _Ramp(t, p.start_time, p.press_move_time) - _Ramp(
                t, p.start_time + p.press_move_time + p.press_hold_time, p.press_move_time
            )
            for name, value in PRESS_TABLE_ARM.items():
                i = self._index[name]
                q[i] = (1 - a) * self._q0[i] + a * value
        elif self._script == "bad_command":
            if p.bad_window[0] <= t < p.bad_window[1]:
                q[:] = np.nan
        return q

    def _Lean(self, leg: str) -> float:
        """The initial posture's backward lean of a leg (models/jaxon ResetPosture)."""
        return -(self._q0[self._index[f"{leg}_JOINT2"]] + 0.5 * self._q0[self._index[f"{leg}_JOINT3"]])

    def _Calc(self, context, output: BasicVector):
        output.SetFromVector(self.CommandAt(context.get_time()))
