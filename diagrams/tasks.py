"""Success tests of the paper's three tasks, computed from the simulation state.

A TaskMonitor is sampled during a teleoperation (or autonomy) run and reports the
task's metrics and its success at the end. Every task also fails on a fall (the
run loop's FallMonitor).

- trash_can: the lid opens past ``LID_OPEN_DEG`` at some time, and at the end the
  robot stands on both feet again (the Foot Step Commander went to one-leg mode and
  came back: at least two mode switches, double support at the end).
- box_lift: the box rises at least ``BOX_LIFT_M`` above where it rested and stays
  that high for ``BOX_HOLD_S`` without interruption.
- cloth: at the end the object is uncovered: task_objects.ObjectUncoveredFraction
  (the share of the object's top samples with no cloth above them) is at least
  ``CLOTH_UNCOVERED``. Its monitor also runs the grasp (diagrams/grasp.py ClothGrasp:
  the hand-tab weld follows the trigger and the tab's distance to the hand).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import Diagram
from wbil.diagrams.station import StationInfo
from wbil.systems.foot_step_commander import FeetDifference
from wbil.systems.messages import DOUBLE_SUPPORT

LID_OPEN_DEG = 45.0
BOX_LIFT_M = 0.10
BOX_HOLD_S = 2.0
CLOTH_UNCOVERED = 0.8


def _FeetDifference(contact) -> dict:
    """The Foot Step Commander's own measure of the commanded feet (FeetDifference)."""
    dz, dx = FeetDifference(contact.X_PLeftFoot, contact.X_PRightFoot)
    return {"dz": dz, "dx": dx}


class TaskMonitor:
    """Base: samples the run (``Sample(root, dt)``) and reports ``Metrics(root)`` with ``success``."""

    task = ""

    def __init__(self, diagram: Diagram, info: StationInfo):
        self._info = info
        self._plant = info.plant
        self._fsc = diagram.GetSubsystemByName("foot_step_commander")
        self.modes: list[tuple[float, str]] = []
        # At each mode change: the commanded feet's height and x difference (left over
        # right, in the feet's frames, as the Foot Step Commander measures them) at the
        # switch and at the sample before it.
        self.switch_geometry: list[dict] = []
        self._previous_geometry = None

    def _Object(self, kind: str):
        for placement in self._info.objects:
            if placement.kind == kind:
                return placement
        raise ValueError(f"task '{self.task}': the scenario has no '{kind}' object")

    def Sample(self, root, dt: float):
        contact = self._fsc.GetOutputPort("contact_mode").Eval(self._fsc.GetMyContextFromRoot(root))
        geometry = _FeetDifference(contact)
        if not self.modes or self.modes[-1][1] != contact.mode:
            self.modes.append((root.get_time(), contact.mode))
            if len(self.modes) > 1:
                self.switch_geometry.append(
                    {"t": root.get_time(), "mode": contact.mode, "at": geometry, "before": self._previous_geometry}
                )
        self._previous_geometry = geometry
        self._Sample(self._plant.GetMyContextFromRoot(root), root.get_time(), dt)

    def _Sample(self, plant_context, t: float, dt: float):
        pass

    def Samplers(self, root) -> list:
        """Samplers the task itself needs in the run (RunTask adds them before it starts)."""
        return []

    def Metrics(self, root) -> dict:
        metrics = self._Metrics(self._plant.GetMyContextFromRoot(root))
        metrics["mode_sequence"] = [[round(t, 3), mode] for t, mode in self.modes]
        metrics["mode_switch_geometry"] = self.switch_geometry
        return metrics

    def _Metrics(self, plant_context) -> dict:
        return {"success": False}


class TrashCanMonitor(TaskMonitor):
    task = "trash_can"

    def __init__(self, diagram, info):
        super().__init__(diagram, info)
        self._can = self._Object("trash_can").handles
        self.lid_max = 0.0
        self.open_time = None

    def _Sample(self, plant_context, t, dt):
        lid = float(self._can.lid_joint.get_angle(plant_context))
        self.lid_max = max(self.lid_max, lid)
        if self.open_time is None and math.degrees(lid) > LID_OPEN_DEG:
            self.open_time = t

    def _Metrics(self, plant_context):
        switches = max(0, len(self.modes) - 1)
        back = bool(self.modes) and self.modes[-1][1] == DOUBLE_SUPPORT
        one_leg = any(mode != DOUBLE_SUPPORT for _, mode in self.modes)
        opened = math.degrees(self.lid_max) > LID_OPEN_DEG
        return {
            "success": bool(opened and one_leg and back),
            "lid_max_deg": math.degrees(self.lid_max),
            "lid_open_time_s": self.open_time,
            "lid_end_deg": math.degrees(float(self._can.lid_joint.get_angle(plant_context))),
            "went_one_leg": one_leg,
            "two_legs_at_end": back,
            "mode_switches": switches,
        }


class BoxLiftMonitor(TaskMonitor):
    task = "box_lift"

    def __init__(self, diagram, info):
        super().__init__(diagram, info)
        boxes = self._Object("box").handles
        self._box = boxes.box_body
        self._z0 = None
        self.rise_max = 0.0
        self.held = 0.0
        self.held_max = 0.0

    def _Sample(self, plant_context, t, dt):
        z = float(self._box.EvalPoseInWorld(plant_context).translation()[2])
        if self._z0 is None:
            self._z0 = z
        rise = z - self._z0
        self.rise_max = max(self.rise_max, rise)
        self.held = self.held + dt if rise >= BOX_LIFT_M else 0.0
        self.held_max = max(self.held_max, self.held)

    def _Metrics(self, plant_context):
        z = float(self._box.EvalPoseInWorld(plant_context).translation()[2])
        return {
            "success": bool(self.held_max >= BOX_HOLD_S - 1e-9),
            "box_rise_max_m": self.rise_max,
            "box_rise_end_m": z - (self._z0 if self._z0 is not None else z),
            "box_held_high_s": self.held_max,
        }


def _Finite(value: float) -> float | None:
    """``value``, or None where it is not finite (JSON has no infinity)."""
    return float(value) if math.isfinite(value) else None


class ClothMonitor(TaskMonitor):
    task = "cloth"

    def __init__(self, diagram, info):
        super().__init__(diagram, info)
        self._cloth = self._Object("cloth").handles
        self.start_fraction = None
        # The trigger-and-geometry grasp (diagrams/grasp.py), where the station added a weld.
        self.grasp = None
        if self._cloth.grasp_weld_id is not None and self._cloth.grasp_hand is not None:
            from wbil.diagrams.grasp import ClothGrasp

            self.grasp = ClothGrasp(diagram, info, self._cloth, self._cloth.grasp_hand)

    def Samplers(self, root):
        if self.grasp is None:
            return []
        self.grasp.Start(root)
        return [self.grasp]

    def _Fraction(self, plant_context) -> float:
        from wbil.diagrams.task_objects import ObjectUncoveredFraction

        return float(ObjectUncoveredFraction(self._plant, plant_context, self._cloth))

    def _Sample(self, plant_context, t, dt):
        if self.start_fraction is None:
            self.start_fraction = self._Fraction(plant_context)

    def _Metrics(self, plant_context):
        fraction = self._Fraction(plant_context)
        return {
            "success": bool(fraction >= CLOTH_UNCOVERED),
            "uncovered_fraction_start": self.start_fraction,
            "uncovered_fraction_end": fraction,
            "grasp_events": list(self.grasp.events) if self.grasp is not None else [],
            "grasp_min_distance_m": self.grasp.min_distance if self.grasp is not None else None,
            # While the fingers were closed and the grasp off (diagrams/grasp.py): where the
            # hand missed the tab, or where it caught it.
            "grasp_closed_min_distance_m": _Finite(self.grasp.closed_min_distance) if self.grasp is not None else None,
            "grasp_closed_offset_m": self.grasp.closed_offset if self.grasp is not None else None,
            # Before the first catch, the time the tab lay within reach of the open fingers.
            "grasp_open_in_reach_s": round(self.grasp.open_in_reach_s, 3) if self.grasp is not None else None,
            # How far the hand pushed the tab before the fingers closed (diagrams/grasp.py).
            "grasp_tab_moved_m": self.grasp.tab_moved if self.grasp is not None else None,
        }


TASK_MONITORS = {m.task: m for m in (TrashCanMonitor, BoxLiftMonitor, ClothMonitor)}


def MakeTaskMonitor(task: str, diagram: Diagram, info: StationInfo) -> TaskMonitor:
    if task not in TASK_MONITORS:
        raise ValueError(f"unknown task '{task}': one of {sorted(TASK_MONITORS)}")
    return TASK_MONITORS[task](diagram, info)


def Percentiles(values, qs=(50, 95)) -> list[float | None]:
    values = [v for v in values if v is not None and np.isfinite(v)]
    return [float(np.percentile(values, q)) if values else None for q in qs]


def RunTask(
    simulator,
    diagram: Diagram,
    info: StationInfo,
    task: str,
    duration: float,
    samplers=(),
    meshcat=None,
    html_path: str | None = None,
    realtime: bool = False,
    progress: bool = False,
) -> dict:
    """Simulates a task run to ``duration`` (teleoperated or autonomous: any diagram with the
    station, a FootStepCommander and a WholeBodyController) and judges it: the task's success
    and metrics, falls, the real-time factor and the WBC's step time. Every
    ``MONITOR_PERIOD`` the task monitor and each of ``samplers`` (objects with
    ``Sample(root)``) sample the run."""
    from wbil.diagrams.simulate import MONITOR_PERIOD, HandPressRecorder, SimulateWithFallMonitor

    root = simulator.get_mutable_context()
    if realtime:
        simulator.set_target_realtime_rate(1.0)
    monitor = MakeTaskMonitor(task, diagram, info)
    samplers = list(samplers) + monitor.Samplers(root)
    wbc = diagram.GetSubsystemByName("whole_body_controller")
    wbc_context = wbc.GetMyContextFromRoot(root)
    simulator.Initialize()
    wbc_ms = []
    press = HandPressRecorder()

    def Sample(root):
        monitor.Sample(root, MONITOR_PERIOD)
        for sampler in samplers:
            sampler.Sample(root)
        status = wbc.GetOutputPort("status").Eval(wbc_context)
        wbc_ms.append(status.step_ms)
        press.Sample(status)

    run = SimulateWithFallMonitor(simulator, diagram, info, duration, Sample, meshcat, html_path, progress)
    fell, fall_time, fall_reason, wall = run.fell, run.fall_time, run.fall_reason, run.wall_time
    metrics = monitor.Metrics(root)
    wbc_p50, wbc_p95 = Percentiles(wbc_ms)
    return {
        "success": bool(metrics.pop("success") and not fell),
        "fell": fell,
        "fall_time_s": fall_time,
        "fall_reason": fall_reason,
        "duration_s": duration,
        "wall_time_s": wall,
        "real_time_factor": duration / wall if wall > 0 else float("inf"),
        "metrics": metrics,
        # What the robot touched, its feet's slide and its wrists' peak force (simulate.py ContactMonitor).
        "contacts": run.contacts,
        # The WBC's press limit: the largest upward push on each hand and its yield.
        "hand_press": press.Summary(),
        "timing_ms": {"wbc_p50": wbc_p50, "wbc_p95": wbc_p95},
        "objects": [{"kind": o.kind, "xyz": [float(x) for x in o.X_WObject.translation()]} for o in info.objects],
    }
