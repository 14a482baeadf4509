"""The cloth grasp: the hand-tab weld switched by the operator's trigger and the geometry.

Rigid fingers cannot pinch the simulated cloth reliably, so the grasp is modelled by the
weld constraint that ``AddClothTask(..., hand_body=...)`` adds between a hand and the
cloth's grasp tab (docs/cloth.md). ``ClothGrasp`` decides when it holds:

- it is off at the start (``Start``: Drake's constraints are active in a new context);
- it turns on when that hand's finger closure reaches ``CLOSE_THRESHOLD`` while the tab's
  centre lies within ``CAPTURE_DISTANCE`` of the hand's grasp point ``GRASP_POINT``
  (between the thumb and the finger tips);
- it turns off when the closure drops below ``OPEN_THRESHOLD`` (the trigger opens).

The finger closure is the commanded one (the TablisInterface's ``q_fingers_commanded``,
i.e. the trigger) where the diagram has a TablisInterface, the measured finger joints
otherwise (autonomous runs); either way 0 is open and 1 is the fully pulled trigger.

When the weld turns on, it holds the tab at ``X_HandTab`` in the hand frame: at the
grasp point, lying flat when the hand has the grasp orientation ``R_WGRASP``. The tab
(10 g) jumps there from where it was caught, at most the capture distance.
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from wbil.models.jaxon import END_EFFECTOR_FRAMES, HAND_BODIES, HAND_JOINT_SUFFIXES

# The grasp point in the hand frame (RightHand / LeftHand, m): halfway between the open
# thumb tip (x = 0.035, z = -0.026) and the open index tip (x = -0.01, z = -0.046).
GRASP_POINT = np.array([0.0125, 0.0, -0.036])
CAPTURE_DISTANCE = 0.03
CLOSE_THRESHOLD = 0.5
OPEN_THRESHOLD = 0.3
# How far (m) the tab's centre lies from the grasp point when the hand is still clear of
# the cloth: the tab's place there is the reference of ``ClothGrasp.tab_moved``.
CLEAR_DISTANCE = 0.06
# The hand's grasp orientation (world): palm toward the robot and tilted down, fingers
# pointing down and 24 deg forward, so that the open thumb and finger tips are level
# (the thumb tip's axis is 2 cm higher than the index tip's in the hand frame).
GRASP_TILT = float(np.arctan2(0.02, 0.045))
R_WGRASP = RotationMatrix.MakeYRotation(-GRASP_TILT) @ RotationMatrix.MakeZRotation(np.pi)
# The tab's pose in the hand frame while welded: at the grasp point, flat (world-aligned)
# when the hand has the grasp orientation.
X_HAND_TAB = RigidTransform(R_WGRASP.inverse(), GRASP_POINT)
# Where the tab lies (cloth-task table frame) once the cloth has draped over the cube:
# measured with the cloth scene alone (6 x 6 plates, 1 ms) after 1-1.5 s.
TAB_AT_REST = np.array([-0.205, 0.0, 0.7224])
# Finger closure: the closed angles of a fully pulled trigger (TablisInterfaceParams).
_CLOSED = {"INDEX_JOINT0": 1.3, "MIDDLE_JOINT0": 1.3, "THUMB_JOINT1": 1.2}


def GraspHandBody(plant, robot, side: str):
    """The hand body the cloth's weld attaches to, and the tab's pose in that body."""
    body = plant.GetBodyByName(HAND_BODIES[side], robot)
    frame = plant.GetFrameByName(END_EFFECTOR_FRAMES[f"{side}_hand"], robot)
    return body, frame.GetFixedPoseInBodyFrame() @ X_HAND_TAB


def FingerClosure(q_hand) -> float:
    """Closure (0 open .. 1 closed) of one hand's finger angles, ordered as HAND_JOINT_SUFFIXES."""
    q = np.asarray(q_hand, dtype=float)
    ratios = [q[HAND_JOINT_SUFFIXES.index(s)] / closed for s, closed in _CLOSED.items()]
    return float(np.clip(np.mean(ratios), 0.0, 1.0))


def NextGraspActive(active: bool, closure: float, distance: float) -> bool:
    """The grasp logic: catch when closed enough and near enough, let go when opened."""
    if active:
        return closure >= OPEN_THRESHOLD
    return closure >= CLOSE_THRESHOLD and distance <= CAPTURE_DISTANCE


class ClothGrasp:
    """Samples a run (``Sample(root)``, RunTask's samplers) and switches the cloth task's
    hand-tab weld (module doc). ``events`` lists (t, "grasp" | "release", distance)."""

    def __init__(self, diagram, info, task, side: str):
        self._plant = info.plant
        self._task = task
        self._side = side
        self._frame = self._plant.GetFrameByName(END_EFFECTOR_FRAMES[f"{side}_hand"], info.robot)
        k = 0 if side == "right" else 1
        self._slice = slice(6 * k, 6 * k + 6)
        self._interface = (
            diagram.GetSubsystemByName("tablis_interface") if diagram.HasSubsystemNamed("tablis_interface") else None
        )
        prefix = "R_" if side == "right" else "L_"
        self._joints = [self._plant.GetJointByName(prefix + s, info.robot) for s in HAND_JOINT_SUFFIXES]
        self.active = False
        self.events: list[tuple[float, str, float]] = []
        self.min_distance = float("inf")
        # The closest approach while the fingers were closed enough to catch and the grasp was
        # off (a missed catch, or the catch itself): the distance, and the tab's offset from
        # the grasp point (world x forward, y left, z up, m) there.
        self.closed_min_distance = float("inf")
        self.closed_offset: list[float] | None = None
        # Before the first catch: how long the tab lay within the capture distance while the
        # fingers were open (s). The demonstrator hovers there for 1-2 s, then closes; a
        # policy that stalls at the tab (never closes) runs it up to the end of the run.
        self.open_in_reach_s = 0.0
        # How far the hand pushed the tab before the fingers closed (world, m): the tab's
        # centre when the closure first reached CLOSE_THRESHOLD, from where it lay the last
        # time the grasp point was CLEAR_DISTANCE or more away with the fingers open. The
        # demonstrator's vertical descent onto the tab presses it forward and down on most
        # layouts (seeds 34 and 1005: +3.1 / +3.0 cm in x, -0.2 / -0.05 in y, -1.8 in z; seed
        # 0: 0.2 cm); a hand landing beside it and steering onto it drags it aside.
        self.tab_moved: list[float] | None = None
        self._p_tab_clear: np.ndarray | None = None
        self._last_time: float | None = None

    def Start(self, root):
        """Turns the weld off (call once, before the run)."""
        from wbil.diagrams.task_objects import SetClothGraspActive

        SetClothGraspActive(self._plant, self._plant.GetMyContextFromRoot(root), self._task, False)
        self.active = False

    def Closure(self, root) -> float:
        if self._interface is not None:
            q = self._interface.GetOutputPort("q_fingers_commanded").Eval(self._interface.GetMyContextFromRoot(root))
            return FingerClosure(np.asarray(q)[self._slice])
        plant_context = self._plant.GetMyContextFromRoot(root)
        return FingerClosure([j.get_angle(plant_context) for j in self._joints])

    def TabPosition(self, root) -> np.ndarray:
        """The tab's centre (world, m)."""
        return self._task.grasp_tab.EvalPoseInWorld(self._plant.GetMyContextFromRoot(root)).translation()

    def Offset(self, root) -> np.ndarray:
        """The tab's centre from the hand's grasp point (world, m)."""
        plant_context = self._plant.GetMyContextFromRoot(root)
        p_grasp = self._frame.CalcPoseInWorld(plant_context) @ GRASP_POINT
        return self.TabPosition(root) - p_grasp

    def Sample(self, root):
        from wbil.diagrams.task_objects import SetClothGraspActive

        offset = self.Offset(root)
        distance = float(np.linalg.norm(offset))
        self.min_distance = min(self.min_distance, distance)
        closure = self.Closure(root)
        time = root.get_time()
        in_reach_open = not self.events and closure < CLOSE_THRESHOLD and distance <= CAPTURE_DISTANCE
        if in_reach_open and self._last_time is not None:
            self.open_in_reach_s += time - self._last_time
        self._last_time = time
        if not self.events and closure < CLOSE_THRESHOLD and distance >= CLEAR_DISTANCE:
            self._p_tab_clear = self.TabPosition(root)
        elif self.tab_moved is None and closure >= CLOSE_THRESHOLD and self._p_tab_clear is not None:
            self.tab_moved = [round(float(v), 4) for v in self.TabPosition(root) - self._p_tab_clear]
        if not self.active and closure >= CLOSE_THRESHOLD and distance < self.closed_min_distance:
            self.closed_min_distance = distance
            self.closed_offset = [round(float(v), 4) for v in offset]
        active = NextGraspActive(self.active, closure, distance)
        if active != self.active:
            SetClothGraspActive(self._plant, self._plant.GetMyContextFromRoot(root), self._task, active)
            self.events.append((round(time, 3), "grasp" if active else "release", round(distance, 4)))
            self.active = active
