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
from pydrake.math import RigidTransform
from wbil.systems.messages import END_EFFECTORS, OperatorState, TablisSourceStatus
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
    (m, cockpit frame; missing ones stay at the start), and the two triggers (0..1)."""

    t: float
    displacement: dict[str, list[float]] = field(default_factory=dict)
    triggers: tuple[float, float] = (0.0, 0.0)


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


def _MinimumJerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


class ScriptedOperator(TablisSource):
    """Streams an OperatorState that follows waypoints (valid from t = 0).

    .. pydrake_system::

        name: ScriptedOperator
        input_ports:
        - feedback (optional, unused)
        output_ports:
        - operator_state
        - source_status

    Args:
        waypoints: OperatorWaypoint list, strictly increasing in time.
    """

    def __init__(self, waypoints: list[OperatorWaypoint]):
        super().__init__()
        if not waypoints or any(b.t <= a.t for a, b in zip(waypoints, waypoints[1:], strict=False)):
            raise ValueError("ScriptedOperator: waypoints must be a non-empty list with increasing times")
        for waypoint in waypoints:
            unknown = set(waypoint.displacement) - set(END_EFFECTORS)
            if unknown:
                raise ValueError(f"ScriptedOperator: unknown end effectors {sorted(unknown)}")
        self._times = np.array([w.t for w in waypoints])
        self._offsets = np.array(
            [[w.displacement.get(name, [0.0, 0.0, 0.0]) for name in END_EFFECTORS] for w in waypoints], dtype=float
        )
        self._triggers = np.array([w.triggers for w in waypoints], dtype=float)

    def StateAt(self, t: float) -> OperatorState:
        k = int(np.searchsorted(self._times, t, side="right")) - 1
        if k < 0:
            offsets, triggers = self._offsets[0], self._triggers[0]
        elif k >= len(self._times) - 1:
            offsets, triggers = self._offsets[-1], self._triggers[-1]
        else:
            a = _MinimumJerk((t - self._times[k]) / (self._times[k + 1] - self._times[k]))
            offsets = (1 - a) * self._offsets[k] + a * self._offsets[k + 1]
            triggers = (1 - a) * self._triggers[k] + a * self._triggers[k + 1]
        X_C = {
            name: RigidTransform(OPERATOR_START[name].rotation(), OPERATOR_START[name].translation() + offsets[i])
            for i, name in enumerate(END_EFFECTORS)
        }
        return OperatorState(X_C=X_C, triggers=(float(triggers[0]), float(triggers[1])), time=t, valid=True)

    def _CalcOperatorState(self, context, output):
        output.set_value(self.StateAt(context.get_time()))

    def _CalcSourceStatus(self, context, output):
        output.set_value(TablisSourceStatus(received=1, last_receive_time=context.get_time()))
