"""Scripted demonstrators: model operators who see the scene and teleoperate a task.

A demonstrator plays the part of the person in the TABLIS cockpit. It looks at
the scene the way an operator looks through the robot's eyes and at the room
(here: it reads the task objects' poses and the robot's start pose from the
scenario), plans the robot's end-effector motion, and produces the operator
motion that yields it (robot displacement / the TargetPoseGenerator's scale),
with the buttons and triggers a person would use: Rb-2 + Rb-3 to start and stop
recording, the triggers to close the hands, Rb-4 / Lb-4 to lock the fingers.

Its style varies with the seed within human-like ranges, so that demonstrations
differ as the paper's parametric bias expects: overall speed, the pauses between
phases, the path (via-point offsets and lift height) and how deep it presses.
Each demonstrator returns a ScriptedOperator with its style recorded.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from wbil.systems.scripted_operator import ButtonPress, ForceLimit, OperatorWaypoint, ScriptedOperator, VisualServo

RECORD = ("Rb-2", "Rb-3")
# The most a demonstrator pushes the pedal with (N).
PEDAL_FORCE = 150.0


@dataclass
class TaskLayout:
    """What the operator sees: the robot's start end-effector poses and the task objects' poses (world)."""

    X_WEndEffector: dict[str, RigidTransform]
    objects: dict[str, RigidTransform] = field(default_factory=dict)
    # TargetPoseGenerator scales (operator -> robot).
    hand_scale: float = 0.96
    foot_scale: float = 0.96


@dataclass
class DemonstratorStyle:
    """How this operator moves (drawn per seed)."""

    # Time scale of every motion (> 1: slower).
    slowness: float = 1.0
    # Extra pause (s) between phases.
    pause: float = 0.3
    # Lateral via-point offset (m) of the swing path, and extra lift (m).
    path_offset: float = 0.0
    lift_extra: float = 0.0
    # Extra depth (m) of a press or a grasp.
    depth_extra: float = 0.0

    @staticmethod
    def Sample(rng: np.random.Generator) -> DemonstratorStyle:
        return DemonstratorStyle(
            slowness=float(rng.uniform(0.85, 1.25)),
            pause=float(rng.uniform(0.2, 0.7)),
            path_offset=float(rng.uniform(-0.02, 0.02)),
            lift_extra=float(rng.uniform(0.0, 0.02)),
            depth_extra=float(rng.uniform(0.0, 0.01)),
        )


class _Plan:
    """Builds waypoints of robot end-effector displacements, converted to operator ones."""

    def __init__(self, layout: TaskLayout, style: DemonstratorStyle):
        self.layout, self.style = layout, style
        self.t = 0.0
        self.current: dict[str, np.ndarray] = {}
        self.rotation: dict[str, np.ndarray] = {}
        self.servos: list[VisualServo] = []
        self.triggers = (0.0, 0.0)
        self.waypoints = [OperatorWaypoint(0.0)]
        self.presses: list[ButtonPress] = []
        self.force_limits: list[ForceLimit] = []

    def _Operator(self) -> dict[str, list[float]]:
        out = {}
        for name, d in self.current.items():
            scale = self.layout.hand_scale if name.endswith("hand") else self.layout.foot_scale
            out[name] = list(np.asarray(d) / scale)
        return out

    def Wait(self, seconds: float):
        self.t += seconds
        rotation = {name: list(w) for name, w in self.rotation.items()}
        self.waypoints.append(OperatorWaypoint(self.t, self._Operator(), self.triggers, rotation))

    def Turn(self, name: str, R_WTarget: RotationMatrix):
        """From the next waypoint on, ``name`` turns to the world orientation ``R_WTarget``
        (the operator turns their hand by the same relative rotation)."""
        R_rel = R_WTarget @ self.layout.X_WEndEffector[name].rotation().inverse()
        angle_axis = R_rel.ToAngleAxis()
        self.rotation[name] = angle_axis.angle() * angle_axis.axis()

    def Servo(self, *names: str, gain: float = 1.5):
        """From now on the operator corrects ``names`` by watching them (VisualServo)."""
        for name in names:
            scale = self.layout.hand_scale if name.endswith("hand") else self.layout.foot_scale
            p_WStart = list(self.layout.X_WEndEffector[name].translation())
            self.servos.append(VisualServo(name, p_WStart, scale=scale, gain=gain, t0=self.t))

    def Pause(self):
        self.Wait(self.style.pause)

    def Move(self, seconds: float, triggers: tuple[float, float] | None = None, **targets):
        """Moves the named end effectors to robot displacements (m, world) in ``seconds`` x slowness."""
        for name, d in targets.items():
            self.current[name] = np.asarray(d, dtype=float)
        if triggers is not None:
            self.triggers = triggers
        self.Wait(seconds * self.style.slowness)

    def Press(self, *buttons: str):
        self.presses.append(ButtonPress(self.t, tuple(buttons)))
        self.Wait(0.3)

    def Operator(self) -> ScriptedOperator:
        return ScriptedOperator(self.waypoints, self.presses, self.force_limits, self.servos)


def TrashCanDemonstration(layout: TaskLayout, style: DemonstratorStyle) -> ScriptedOperator:
    """Lift the foot nearest the pedal (one-leg mode), step over the pedal, press it until
    the lid opens, hold, release, bring the foot back and put it down (two-leg mode)."""
    X_WPedal = layout.objects["pedal_press_point"]
    p_pedal = X_WPedal.translation()
    feet = {name: layout.X_WEndEffector[name].translation() for name in ("left_foot", "right_foot")}
    foot = min(feet, key=lambda name: abs(feet[name][1] - p_pedal[1]))
    p0 = feet[foot]
    # Press with the sole's front edge on the pedal plate's outer half (the tip side, the
    # long lever about the hinge): a flat sole over the whole plate would push next to the
    # hinge, and its toe would land on the pedal housing.
    forward = X_WPedal.rotation().matrix()[:, 0]  # the pedal's +x points at the can, away from the robot
    over = p_pedal - 0.14 * forward
    dx, dy = over[0] - p0[0], over[1] - p0[1]
    lift = 0.09 + style.lift_extra
    clear = p_pedal[2] + 0.05 + style.lift_extra - p0[2]
    touch = p_pedal[2] + 0.01 - p0[2]
    press = p_pedal[2] - 0.05 - style.depth_extra - p0[2]
    plan = _Plan(layout, style)
    plan.Wait(0.5)
    plan.Press(*RECORD)
    plan.Wait(0.5)
    plan.Move(1.5, **{foot: [0.0, 0.0, lift]})
    plan.Pause()
    plan.Move(1.5, **{foot: [0.6 * dx, 0.6 * dy + style.path_offset, clear]})
    plan.Move(1.0, **{foot: [dx, dy, clear]})
    plan.Pause()
    # Down to the pedal, then press slowly; the operator feels the pedal through the force
    # feedback and pushes no harder than PEDAL_FORCE (the pedal needs 40-70 N; much more
    # on one leg would tip the robot over its stance foot's edge).
    plan.Move(0.8, **{foot: [dx, dy, touch]})
    t_press = plan.t
    plan.Move(1.5, **{foot: [dx, dy, press]})
    plan.Wait(1.5)
    plan.Move(1.0, **{foot: [dx, dy, clear]})
    plan.force_limits.append(ForceLimit(t_press, plan.t, foot, PEDAL_FORCE))
    plan.Pause()
    plan.Move(1.5, **{foot: [0.3 * dx, 0.3 * dy, lift]})
    plan.Move(1.0, **{foot: [0.0, 0.0, lift]})
    plan.Move(1.5, **{foot: [0.0, 0.0, 0.0]})
    plan.Wait(1.5)
    plan.Press(*RECORD)
    plan.Wait(0.5)
    return plan.Operator()


# Hook posture of the locked hand (models/jaxon; index and middle at 90 deg): the fingers
# lie along the hand frame's +x, from x = -0.01 to 0.07 m, their axes 0.034 m above the frame
# origin (capsules of radius 0.011 m, at y = +-0.022); the palm's front face is at
# x = 0.025 m. The bar rests on the fingers at the hook point, between palm and tips.
FINGER_HEIGHT = 0.034
FINGER_REACH = 0.07
PALM_FRONT = 0.025
FINGER_RADIUS = 0.011
HOOK_POINT = np.array([0.045, 0.0, FINGER_HEIGHT])
# The box's handle bars (models/objects/box.sdf, box frame): along x at y = +-0.2375,
# z = 0.10, radius 0.0125 m.
HANDLE_Y = 0.2375
HANDLE_Z = 0.10
BAR_RADIUS = 0.0125
# The operator's path of the hook point relative to its bar (m): the approach stays this
# far out from the bar (the finger tips, 0.025 m further in than the hook point, clear the
# bar by 6 cm) and above it; the fingers go in this far below the bar's axis (1.2 cm
# under the bar); the lift raises the hook point this far above the bar's axis (the
# box rises about 15 cm).
BOX_APPROACH_OUT = 0.10
BOX_APPROACH_ABOVE = 0.06
BOX_INSERT_BELOW = 0.035
BOX_LIFT = 0.13
# How far in from the bar's axis the hook point goes (m), so that the bar sits in the crook
# of the fingers, 1.5 mm clear of the palm (the palm's face touches the bar at 7.5 mm):
# the finger tips then reach 3.1 cm past the bar's axis instead of 2.5. A hook placed too
# far in is stopped by the palm at the bar and still lifts; one placed 3 cm out loses the
# bar (scripted lifts with one hook misplaced, docs/learning.md, "The box's hooks").
BOX_HOOK_IN = 0.006


def HookRotation(R_WBox: RotationMatrix, side: float) -> RotationMatrix:
    """The locked hand's orientation that points its hook at the box from the handle on
    ``side`` (+1 left, -1 right): the hand's +x (the fingers) back at the box, its z up."""
    return R_WBox @ RotationMatrix.MakeZRotation(-side * np.pi / 2)


def BoxLiftDemonstration(
    layout: TaskLayout, style: DemonstratorStyle, misplace: dict[str, float] | None = None
) -> ScriptedOperator:
    """Lock the fingers (Rb-4, Lb-4) and turn the hands so that the hooks point at the box
    (the palms face the handles from outside, fingers level); bring each hook point
    outside and above its handle bar, lower it below the bar (the OPG bends the knees:
    the scenario's task settings keep the knees clear of the stand and the COM over the
    feet), wait for the robot to settle, move in under the bar until the bar is over the
    crook of the fingers (``BOX_HOOK_IN``), raise the hooks slowly to
    the bar until the weight comes on (the paper: slowly where the hand force changes
    most), lift the box vertically and hold it. From the reach on, the operator watches
    the hands and corrects what they command (VisualServo): the balance controller moves
    the base away from the plan (most when it leans back against the load), and the
    hands with it.

    ``misplace``: hand name -> how much further out (m) than ``BOX_HOOK_IN`` that hand
    puts its hook point from the move-in on (a clumsy operator; it tests the grip's margin).
    """
    misplace = misplace or {}
    unknown = set(misplace) - {"left_hand", "right_hand"}
    if unknown:
        raise ValueError(f"misplace: unknown hands {sorted(unknown)} (have left_hand, right_hand)")
    X_WBox = layout.objects["box"]
    R_WBox = X_WBox.rotation()
    hands = {}
    for name, side in (("left_hand", 1.0), ("right_hand", -1.0)):
        bar = X_WBox @ np.array([0.0, side * HANDLE_Y, HANDLE_Z])
        outward = side * R_WBox.matrix()[:, 1]  # from the box toward this handle
        R_hook = HookRotation(R_WBox, side)
        hands[name] = (bar, outward, R_hook)
    plan = _Plan(layout, style)
    p0 = {name: layout.X_WEndEffector[name].translation() for name in hands}

    def At(name, out, dz):
        """The displacement that puts the hook point ``out`` outward of and ``dz`` above the bar's axis."""
        bar, outward, R_hook = hands[name]
        p_hook = bar + out * outward + np.array([0.0, 0.0, dz])
        return p_hook - R_hook @ HOOK_POINT - p0[name]

    below = BOX_INSERT_BELOW + 0.5 * style.depth_extra
    touch = BAR_RADIUS + FINGER_RADIUS
    plan.Wait(0.5)
    plan.Press(*RECORD)
    plan.Press("Rb-4", "Lb-4")
    for name, (_, _, R_hook) in hands.items():
        plan.Turn(name, R_hook)
    out, above = BOX_APPROACH_OUT + style.path_offset, BOX_APPROACH_ABOVE + style.lift_extra
    plan.Move(3.0, **{n: At(n, out, above) for n in hands})
    plan.Servo(*hands, gain=2.0)
    plan.Move(3.0, **{n: At(n, BOX_APPROACH_OUT, -below) for n in hands})
    plan.Wait(2.0)
    hook = {n: misplace.get(n, 0.0) - BOX_HOOK_IN for n in hands}
    plan.Move(2.0, **{n: At(n, hook[n], -below) for n in hands})
    plan.Pause()
    plan.Move(1.0, **{n: At(n, hook[n], -touch) for n in hands})
    plan.Move(4.0, **{n: At(n, hook[n], BOX_LIFT) for n in hands})
    plan.Wait(3.0)
    plan.Press(*RECORD)
    plan.Wait(0.5)
    return plan.Operator()


# The cloth pull (m, world, relative to where the tab lay): how far above the tab the
# grasp point waits before going down, how far back (toward the robot), aside (to the
# grasping hand's side) and up it carries the tab, and how high above the table it lets go.
CLOTH_APPROACH_ABOVE = 0.08
CLOTH_GRASP_ABOVE = 0.015
# How long (s) the hand hovers still at the grasp height before the trigger closes. 2 s
# (was 1 s): a policy trained on the 1 s hover closed ~1 cm higher than the demonstrator,
# a blur of the short still hover with the lift after it (docs/learning.md, "The cloth's
# misses: the hand 1 cm too high"); the operator keeps correcting the hand meanwhile.
CLOTH_HOVER_S = 2.0
# Back and up from the tab's rest place (m). Up high enough that the cloth hangs from
# the hand clear of the cube's far side: at 0.30 m its far edge stayed on the table and
# dragged against the cube (3 of seeds 0-5 ended covered, 0.2-0.5 uncovered).
CLOTH_PULL_BACK = 0.22
CLOTH_PULL_UP = 0.50
CLOTH_ASIDE = 0.30
CLOTH_DROP_ABOVE = 0.12


def ClothDemonstration(
    layout: TaskLayout, style: DemonstratorStyle, approach_error: tuple[float, float] = (0.0, 0.0)
) -> ScriptedOperator:
    """Reach the cloth's grasp tab with the right hand (the grasp orientation of
    diagrams/grasp.py: palm toward the robot, finger tips level just above the tab), pull
    the trigger (the grasp catches the tab), pull the cloth back and up off the cube,
    carry it aside to the right, lower it beside the table and open the trigger to drop
    it, then bring the hand back. From the reach on the operator watches the hand and
    corrects it (VisualServo).

    ``approach_error`` (m, world x and y) misplaces the first reach on purpose: the hand
    arrives at the approach height that far from where the operator meant, and the next
    move (to straight above the tab) corrects it. Demonstrations with such errors show a
    learner how to recover from a reach that went astray (noise injected into the
    demonstrator, as in DART; ``teleop.approach_error_m``)."""
    from wbil.diagrams.grasp import GRASP_POINT, R_WGRASP

    hand = "right_hand"
    p_tab = layout.objects["cloth_grasp_tab"].translation()
    p0 = layout.X_WEndEffector[hand].translation()
    side = -1.0  # the right hand carries the cloth to the robot's right (-y)

    def At(dx, dy, dz):
        """The displacement that puts the grasp point at the tab's rest position + (dx, dy, dz)."""
        return p_tab + np.array([dx, dy, dz]) - R_WGRASP @ GRASP_POINT - p0

    plan = _Plan(layout, style)
    plan.Wait(0.5)
    plan.Press(*RECORD)
    plan.Turn(hand, R_WGRASP)
    above = CLOTH_APPROACH_ABOVE + style.lift_extra
    ex, ey = approach_error
    plan.Move(3.0, **{hand: At(-0.03 + ex, style.path_offset + ey, above)})
    plan.Servo(hand, gain=2.0)
    plan.Move(1.5, **{hand: At(0.0, 0.0, above)})
    plan.Move(1.5, **{hand: At(0.0, 0.0, CLOTH_GRASP_ABOVE - 0.5 * style.depth_extra)})
    plan.Wait(CLOTH_HOVER_S)
    plan.Move(0.6, triggers=(1.0, 0.0))
    plan.Pause()
    back, up = CLOTH_PULL_BACK, CLOTH_PULL_UP + style.lift_extra
    plan.Move(2.0, **{hand: At(-back, 0.0, up)})
    # Aside at the same distance (the cloth on the table is dragged off the cube sideways).
    aside = side * CLOTH_ASIDE + style.path_offset
    plan.Move(2.5, **{hand: At(-back, aside, up)})
    plan.Move(1.5, **{hand: At(-back, aside, CLOTH_DROP_ABOVE)})
    plan.Pause()
    plan.Move(0.6, triggers=(0.0, 0.0))
    plan.Wait(1.0)
    plan.Turn(hand, layout.X_WEndEffector[hand].rotation())
    plan.Move(2.5, **{hand: [0.0, 0.0, 0.0]})
    plan.Wait(1.5)
    plan.Press(*RECORD)
    plan.Wait(0.5)
    return plan.Operator()


DEMONSTRATIONS = {"trash_can": TrashCanDemonstration, "box_lift": BoxLiftDemonstration, "cloth": ClothDemonstration}


# The tasks whose demonstrator takes an approach error (MakeDemonstrator).
APPROACH_ERROR_TASKS = ("cloth",)
# The largest approach error a demonstrator accepts (m): beyond it the correcting move
# (1.5 s x slowness) would be a second reach, not a correction.
MAX_APPROACH_ERROR_M = 0.08


def MakeDemonstrator(
    task: str, layout: TaskLayout, seed: int, approach_error_m: float = 0.0
) -> tuple[ScriptedOperator, dict]:
    """The scripted operator of ``task`` for this layout, in the style drawn from ``seed``;
    returns it with its style (a dict, for the episode metadata).

    ``approach_error_m`` > 0 (cloth only): the first reach misses by an error drawn
    uniformly in [-approach_error_m, approach_error_m] per horizontal axis from ``seed``
    (its own stream: the style stays the seed's), recorded in the style dict as
    ``approach_error`` (ClothDemonstration)."""
    if task not in DEMONSTRATIONS:
        raise ValueError(f"no scripted demonstrator for task '{task}' (have: {sorted(DEMONSTRATIONS)})")
    if not (np.isfinite(approach_error_m) and 0.0 <= approach_error_m <= MAX_APPROACH_ERROR_M):
        raise ValueError(f"approach_error_m must lie in [0, {MAX_APPROACH_ERROR_M}] m, got {approach_error_m}")
    style = StyleOf(seed)
    if approach_error_m == 0.0:
        return DEMONSTRATIONS[task](layout, style), asdict(style)
    if task not in APPROACH_ERROR_TASKS:
        raise ValueError(f"approach_error_m is implemented for {', '.join(APPROACH_ERROR_TASKS)} only, not '{task}'")
    error = ApproachErrorOf(seed, approach_error_m)
    return DEMONSTRATIONS[task](layout, style, approach_error=error), asdict(style) | {"approach_error": list(error)}


def ApproachErrorOf(seed: int, approach_error_m: float) -> tuple[float, float]:
    """The (x, y) approach error (m) of ``seed``: uniform in +-approach_error_m per axis."""
    ex, ey = np.random.default_rng([seed, 11]).uniform(-approach_error_m, approach_error_m, 2)
    return float(ex), float(ey)


def StyleOf(seed: int) -> DemonstratorStyle:
    """The demonstrator's style drawn from ``seed`` (every demonstrator of a seed moves alike)."""
    return DemonstratorStyle.Sample(np.random.default_rng([seed, 7]))
