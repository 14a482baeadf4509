"""A box-lift demonstrator that advances with the task state, not with the clock.

The scripted demonstrators (task_demonstrators.py) are waypoint scripts in time. That
serves teleoperation, but not DAgger: while a learned policy drives the robot, the
demonstrator's command is the label of what the robot should do next, and a script
on the clock answers "what would I command at 8 s" rather than "what would I command
here" (docs/learning.md, "Corrective episodes"). ``ReactiveBoxDemonstrator``
is the same operator as ``BoxLiftDemonstration`` (the same hook geometry, goals,
durations and buttons) written as a state machine that watches the robot's hands and
the box:

====== ================================================ ==============================
phase  the hook points (both hands) go                  on to the next phase when
====== ================================================ ==============================
start  nowhere; Rb-2 + Rb-3 (record), then Rb-4 + Lb-4  1.1 s have passed
reach  outside and above their bars; the hands turn     both hooks within 2.5 cm
lower  outside, below the bars (the knees bend)          both within 1.5 cm, then a wait
in     in under the bars                                both within 1.2 cm, then a pause
lift   up: slowly to the bar, then 13 cm above it       both within 1.5 cm of the top
hold   on to the top; Rb-2 + Rb-3 after 3 s             (the last phase)
stop   nowhere (the box fell off the stand)             (never)
====== ================================================ ==============================

It also jumps ahead and falls back with the state: hooks under the bars (or the box
up in them) from any earlier phase go on to ``lift``; a hook that leaves its bar while
the box is on the stand goes back to ``reach``; a hook at or above its bar while
moving in goes back to ``lower``; a box off the stand ends it (``stop``).

Each hook point follows a reference that moves toward the phase's goal at the phase's
speed (the distance to the goal at the phase's start over the script's duration of
that move, times the style's slowness), slowing exponentially near the goal. The
reference never lies more than the lead from the measured hook point (3 cm; while
another system drives, the phase's speed times 0.25 s): where the robot lags, the
demonstrator waits for it. While another system drives, the reference is never behind
the hook point on the way to the goal either: where the robot is ahead, the
demonstrator goes on from there. Teleoperating the robot itself (``servo=True``), the
demonstrator also corrects what its command achieves, as ``VisualServo`` does; while
another system drives the robot (DAgger), ``servo=False``: correcting a command that
nobody executes only winds up.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from wbil.systems.messages import END_EFFECTORS, OPERATOR_BUTTONS, OperatorState, TablisSourceStatus
from wbil.systems.scripted_operator import OPERATOR_START, _MinimumJerk
from wbil.systems.tablis_source import TablisSource
from wbil.systems.task_demonstrators import (
    BAR_RADIUS,
    BOX_APPROACH_ABOVE,
    BOX_APPROACH_OUT,
    BOX_HOOK_IN,
    BOX_INSERT_BELOW,
    BOX_LIFT,
    FINGER_RADIUS,
    HANDLE_Y,
    HANDLE_Z,
    HOOK_POINT,
    RECORD,
    DemonstratorStyle,
    HookRotation,
    TaskLayout,
)

HANDS = (("left_hand", 1.0), ("right_hand", -1.0))
LOCK = ("Rb-4", "Lb-4")


@dataclass
class ReactiveBoxParams:
    """Speeds (m/s, robot, before the style's slowness), tolerances (m) and waits (s)."""

    # Durations (s, before the style's slowness) of the scripted demonstration's moves:
    # the reference moves at constant speed, the distance to the phase goal at the
    # phase's start over this duration (at least min_speed).
    reach_s: float = 3.0
    lower_s: float = 3.0
    in_s: float = 2.0
    lift_s: float = 4.0
    min_speed: float = 0.01
    # Up to the bar (the first 1.2 cm of the lift), slowly: where the hand force changes most.
    touch_speed: float = 0.012
    # Near the goal the reference slows as gain x distance (1/s).
    arrive_gain: float = 3.0
    # The reference lies at most this far from the measured hook point (teleoperating).
    lead: float = 0.03
    # While another system drives, at most the phase's speed times this far (at least
    # driven_min_lead): the command leads the hand by about what the demonstrations'
    # tracking lag puts between them. A fixed 3 cm lead, where the policy lagged, made
    # labels 3 cm ahead, which a network trained on them took as 3 cm steps every 0.1 s
    # (0.3 m/s where the demonstrator lifts at 0.04).
    driven_lead_s: float = 0.25
    driven_min_lead: float = 0.005
    # Phase tolerances: the hooks' distance to the phase goal that ends it.
    reach_tol: float = 0.025
    lower_tol: float = 0.015
    in_tol: float = 0.012
    lift_tol: float = 0.015
    # A hook is "under its bar" within this of the bar's axis sideways and between
    # these heights below it.
    engaged_out: float = 0.015
    engaged_below: tuple[float, float] = (0.06, 0.0)
    # A hook further than this out from its bar has left it.
    slipped_out: float = 0.03
    # The box counts as up above this rise, as off the stand below this drop (m).
    box_up: float = 0.03
    box_dropped: float = 0.05
    # Waits: after the lowering (the knees settle), before the lift, holding.
    settle_s: float = 2.0
    hold_s: float = 3.0
    # Start: the record press at 0.5 s, the lock at 0.8 s, the reach at 1.1 s.
    record_at: float = 0.5
    lock_at: float = 0.8
    reach_at: float = 1.1
    press_s: float = 0.2
    # Visual servo (servo=True): gain (1/s) and limit (m) of the correction, as VisualServo.
    servo_gain: float = 2.0
    servo_limit: float = 0.08
    # The hands turn to the hook orientation over this long (s, before slowness).
    turn_s: float = 3.0


@dataclass
class _Memory:
    """The demonstrator's discrete state."""

    phase: str = "start"
    phase_since: float = 0.0
    # When the references reached the phase goal (None: not yet).
    arrived_at: float | None = None
    # Hook-point references (world) by hand, and the servo corrections (operator frame).
    reference: dict = field(default_factory=dict)
    correction: dict = field(default_factory=dict)
    # The references' speeds in this phase (m/s), by hand.
    speed: dict = field(default_factory=dict)
    # When the record-stop press began (None: not yet).
    stop_press_at: float | None = None
    transitions: list = field(default_factory=list)


class ReactiveBoxDemonstrator(TablisSource):
    """The box-lift operator as a state machine on the robot's hands and the box.

    .. pydrake_system::

        name: ReactiveBoxDemonstrator
        input_ports:
        - feedback (optional)
        - state
        - body_poses
        output_ports:
        - operator_state
        - source_status

    Args:
        layout: the robot's start end-effector poses and the box's pose (``objects["box"]``).
        style: the operator's style (its slowness scales every speed and the hold; its
            pause is the wait before the lift; its path offset, extra lift and depth move
            the goals as in BoxLiftDemonstration).
        box_body_index: index of the box's body in the simulation plant (``body_poses``).
        body_poses_model: an AbstractValue of the station's ``body_poses`` output
            (``port.Allocate()``), the type of the ``body_poses`` input.
        servo: correct what the command achieves (teleoperation); False while another
            system drives the robot.
        end_time: when the run may end (s): the recording stops in ``hold``; this bounds it.
        params: ReactiveBoxParams.
        period: update period (s).
    """

    def __init__(
        self,
        layout: TaskLayout,
        style: DemonstratorStyle,
        box_body_index: int,
        body_poses_model: AbstractValue,
        servo: bool = True,
        end_time: float = 23.0,
        params: ReactiveBoxParams | None = None,
        period: float = 0.01,
    ):
        super().__init__()
        from wbil.models.jaxon import END_EFFECTOR_FRAMES, MakeControllerPlant

        self._p = params or ReactiveBoxParams()
        self._style, self._layout = style, layout
        self._servo, self._end_time, self._period = bool(servo), float(end_time), float(period)
        self._box_index = int(box_body_index)
        X_WBox0 = layout.objects["box"]
        self._box_z0 = float(X_WBox0.translation()[2])
        self._p0 = {name: layout.X_WEndEffector[name].translation().copy() for name, _ in HANDS}
        self._R_start = {name: layout.X_WEndEffector[name].rotation() for name, _ in HANDS}
        self._scale = layout.hand_scale
        self._plant, self._model = MakeControllerPlant()
        self._plant_context = self._plant.CreateDefaultContext()
        self._frames = {name: self._plant.GetFrameByName(END_EFFECTOR_FRAMES[name], self._model) for name, _ in HANDS}
        nx = self._plant.num_positions(self._model) + self._plant.num_velocities(self._model)
        self._state_port = self.DeclareVectorInputPort(name="state", size=nx)
        self._poses_port = self.DeclareAbstractInputPort(name="body_poses", model_value=body_poses_model)
        self._memory_index = self.DeclareAbstractState(AbstractValue.Make(_Memory()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_sec=period, offset_sec=0.0, update=self._Update)

    @property
    def end_time(self) -> float:
        return self._end_time

    # --- geometry -----------------------------------------------------------------------

    @property
    def servo(self) -> bool:
        """Whether it corrects what its own command achieves (False while another system drives)."""
        return self._servo

    def Bars(self, X_WBox: RigidTransform) -> dict:
        """By hand: (bar axis point, horizontal outward unit vector) for this box pose."""
        R_WBox = X_WBox.rotation()
        out = {}
        for name, side in HANDS:
            bar = X_WBox @ np.array([0.0, side * HANDLE_Y, HANDLE_Z])
            outward = side * R_WBox.matrix()[:, 1]
            outward = outward - outward[2] * np.array([0.0, 0.0, 1.0])
            outward /= max(np.linalg.norm(outward), 1e-9)
            out[name] = (bar, outward)
        return out

    def _Below(self) -> float:
        """How far below its bar's axis a hook point goes in (m)."""
        return BOX_INSERT_BELOW + 0.5 * self._style.depth_extra

    def HookRelative(self, p_hook: np.ndarray, bar: np.ndarray, outward: np.ndarray) -> tuple[float, float]:
        """(out, up): the hook point's distance outward of and above its bar's axis (m)."""
        d = p_hook - bar
        return float(d @ outward), float(d[2])

    def _Goal(self, phase: str, name: str, bars: dict) -> np.ndarray:
        """The hook point's goal (world) in ``phase``."""
        s = self._style
        bar, outward = bars[name]
        below = self._Below()
        up = np.array([0.0, 0.0, 1.0])
        if phase == "reach":
            return bar + (BOX_APPROACH_OUT + s.path_offset) * outward + (BOX_APPROACH_ABOVE + s.lift_extra) * up
        if phase == "lower":
            return bar + BOX_APPROACH_OUT * outward - below * up
        if phase == "in":
            return bar - BOX_HOOK_IN * outward - below * up
        if phase in ("lift", "hold"):
            # The bar's place on the stand (the box rises with the hooks), 13 cm above it.
            rest = bar - BOX_HOOK_IN * outward
            rest[2] = self._box_z0 + HANDLE_Z
            return rest + BOX_LIFT * up
        raise ValueError(phase)

    def _Speed(self, m: _Memory, name: str, r: np.ndarray) -> float:
        """The reference's speed (m/s) in the current phase at ``r``."""
        if m.phase == "lift" and r[2] < self._box_z0 + HANDLE_Z - (BAR_RADIUS + FINGER_RADIUS):
            return self._p.touch_speed / self._style.slowness
        return m.speed.get(name, self._p.min_speed)

    def _PhaseSpeed(self, phase: str, distance: float) -> float:
        p = self._p
        seconds = {"reach": p.reach_s, "lower": p.lower_s, "in": p.in_s, "lift": p.lift_s, "hold": p.lift_s}[phase]
        return max(distance / (seconds * self._style.slowness), p.min_speed)

    # --- the state machine --------------------------------------------------------------

    def _Measure(self, context):
        x = np.asarray(self._state_port.Eval(context), dtype=float)
        q = x[: self._plant.num_positions(self._model)]
        poses = self._poses_port.Eval(context)
        X_WBox = poses[self._box_index]
        if not np.all(np.isfinite(q)) or not np.all(np.isfinite(X_WBox.GetAsMatrix4())):
            return None
        self._plant.SetPositions(self._plant_context, self._model, q)
        hooks = {name: self._frames[name].CalcPoseInWorld(self._plant_context) @ HOOK_POINT for name, _ in HANDS}
        return hooks, X_WBox

    def NextPhase(self, m: _Memory, t: float, hooks: dict, X_WBox: RigidTransform) -> str:
        """The phase after memory ``m`` at ``t`` for the measured hook points (world, by hand)
        and box pose."""
        p = self._p
        bars = self.Bars(X_WBox)
        rise = float(X_WBox.translation()[2]) - self._box_z0
        rel = {name: self.HookRelative(hooks[name], *bars[name]) for name, _ in HANDS}
        engaged = all(abs(o) < p.engaged_out and -p.engaged_below[0] < u < p.engaged_below[1] for o, u in rel.values())
        slipped = any(abs(o) > p.slipped_out for o, _ in rel.values())
        phase = m.phase
        if phase == "start":
            return "reach" if t >= p.reach_at else phase
        if phase == "stop" or rise < -p.box_dropped:
            return "stop"
        if phase == "hold":
            return "hold"
        below = self._Below()
        up_in_hooks = rise > p.box_up and not slipped
        if (phase in ("reach", "lower") and engaged) or (phase in ("reach", "lower", "in") and up_in_hooks):
            return "lift"  # the hooks are under the bars, or the box is up in them
        if phase == "in" and engaged and all(u > -below + 0.005 for _, u in rel.values()):
            return "lift"  # in under the bars and already going up
        if phase == "lift" and slipped and rise < 0.01:
            return "reach"
        touch = BAR_RADIUS + FINGER_RADIUS
        if phase == "in" and any(p.engaged_out < abs(o) < 0.06 and u > -touch + 0.003 for o, u in rel.values()):
            return "lower"  # a finger at the bar's side: out and down again
        if phase == "reach" and all(o > 0.07 and u < 0.0 for o, u in rel.values()):
            return "lower"
        errors = [np.linalg.norm(hooks[name] - self._Goal(phase, name, bars)) for name, _ in HANDS]
        waited = t - m.arrived_at if m.arrived_at is not None else -1.0  # since the reference arrived (s)
        if phase == "reach" and max(errors) < p.reach_tol:
            return "lower"
        if phase == "lower" and max(errors) < p.lower_tol and waited >= p.settle_s:
            return "in"
        if phase == "in" and max(errors) < p.in_tol and waited >= self._style.pause:
            return "lift"
        if phase == "lift" and max(errors) < p.lift_tol:
            return "hold"
        return phase

    def _Update(self, context, state):
        t = context.get_time()
        m = context.get_abstract_state(self._memory_index).get_value()
        m = _Memory(
            m.phase,
            m.phase_since,
            m.arrived_at,
            dict(m.reference),
            dict(m.correction),
            dict(m.speed),
            m.stop_press_at,
            list(m.transitions),
        )
        measured = self._Measure(context)
        if measured is None:  # hold everything (bad input: the last good command stays)
            state.get_mutable_abstract_state(self._memory_index).set_value(m)
            return
        hooks, X_WBox = measured
        bars = self.Bars(X_WBox)
        if not m.reference:  # the hook points of the start pose (where the command starts)
            m.reference = {name: self._p0[name] + self._R_start[name].matrix() @ HOOK_POINT for name, _ in HANDS}
        phase = self.NextPhase(m, t, hooks, X_WBox)
        if phase != m.phase:
            m.transitions.append((round(t, 3), phase))
            m.phase, m.phase_since, m.arrived_at = phase, t, None
            if phase not in ("start", "hold", "stop"):
                for name, _ in HANDS:
                    goal = self._Goal(phase, name, bars)
                    r = self._Origin(goal, m.reference[name], hooks[name])
                    m.speed[name] = self._PhaseSpeed(phase, float(np.linalg.norm(goal - r)))
        p = self._p
        if m.phase == "hold" and m.stop_press_at is None and t - m.phase_since >= p.hold_s * self._style.slowness:
            m.stop_press_at = t
        if m.phase not in ("start", "stop"):
            m.reference = self.StepReferences(m, hooks, bars)
            goals = [self._Goal(m.phase, name, bars) for name, _ in HANDS]
            arrived = all(
                np.linalg.norm(g - m.reference[name]) < 2e-3 for g, (name, _) in zip(goals, HANDS, strict=True)
            )
            if arrived and m.arrived_at is None:
                m.arrived_at = t
        if self._servo and m.phase not in ("start", "reach", "stop"):
            for name, _ in HANDS:
                c = m.correction.get(name, np.zeros(3))
                c = c + p.servo_gain * self._period * (m.reference[name] - hooks[name]) / self._scale
                m.correction[name] = np.clip(c, -p.servo_limit, p.servo_limit)
        state.get_mutable_abstract_state(self._memory_index).set_value(m)

    def _Origin(self, goal: np.ndarray, r: np.ndarray, hook: np.ndarray) -> np.ndarray:
        """Where the reference goes on from: ``r``, or, under a driver, the measured hook
        where it is nearer the goal (never behind a robot that someone else drives).
        (Teleoperating, the servo's correction puts the robot ahead of the reference at
        times; following it there would wind the two up.)"""
        if not self._servo and np.linalg.norm(goal - hook) < np.linalg.norm(goal - r):
            return hook.copy()
        return r

    def StepReferences(self, m: _Memory, hooks: dict, bars: dict) -> dict:
        """The hook-point references one period on in memory ``m``'s phase (by hand)."""
        p = self._p
        references = {}
        for name, _ in HANDS:
            goal = self._Goal(m.phase, name, bars)
            r = self._Origin(goal, m.reference[name], hooks[name])
            d = goal - r
            dist = float(np.linalg.norm(d))
            speed = self._Speed(m, name, r)
            step = min(speed, p.arrive_gain * dist) * self._period
            if dist > 1e-9:
                r = r + d / dist * min(step, dist)
            # Never further than the lead from the robot: where it lags, wait for it.
            lead = p.lead if self._servo else max(p.driven_min_lead, speed * p.driven_lead_s)
            offset = r - hooks[name]
            n = float(np.linalg.norm(offset))
            if n > lead:
                r = hooks[name] + offset * (lead / n)
            references[name] = r
        return references

    # --- output -------------------------------------------------------------------------

    def _HookRotation(self, name: str) -> RotationMatrix:
        side = dict(HANDS)[name]
        return HookRotation(self._layout.objects["box"].rotation(), side)

    def StateOf(self, t: float, m: _Memory) -> OperatorState:
        """The operator's state at ``t`` for the demonstrator's memory ``m``."""
        p = self._p
        X_C = {name: RigidTransform(OPERATOR_START[name]) for name in END_EFFECTORS}
        a = _MinimumJerk((t - p.reach_at) / (p.turn_s * self._style.slowness)) if t > p.reach_at else 0.0
        for name, _ in HANDS:
            R_hook = self._HookRotation(name)
            R_rel_full = R_hook @ self._R_start[name].inverse()
            R_rel = RotationMatrix(RotationMatrix().ToQuaternion().slerp(a, R_rel_full.ToQuaternion()))
            if m.reference:
                # The hand frame that puts the hook point at the reference in the
                # commanded orientation.
                p_hand = m.reference[name] - (R_rel @ self._R_start[name]).matrix() @ HOOK_POINT
                d = (p_hand - self._p0[name]) / self._scale + m.correction.get(name, np.zeros(3))
            else:
                d = np.zeros(3)
            X_C[name] = RigidTransform(R_rel @ OPERATOR_START[name].rotation(), OPERATOR_START[name].translation() + d)
        down = set()
        for at, buttons in ((p.record_at, RECORD), (p.lock_at, LOCK), (m.stop_press_at, RECORD)):
            if at is not None and at <= t < at + p.press_s:
                down.update(buttons)
        buttons = tuple(b in down for b in OPERATOR_BUTTONS)
        return OperatorState(X_C=X_C, triggers=(0.0, 0.0), buttons=buttons, time=t, valid=True)

    def Memory(self, context) -> _Memory:
        return context.get_abstract_state(self._memory_index).get_value()

    def _CalcOperatorState(self, context, output):
        output.set_value(self.StateOf(context.get_time(), self.Memory(context)))

    def _CalcSourceStatus(self, context, output):
        output.set_value(TablisSourceStatus(received=1, last_receive_time=context.get_time()))
