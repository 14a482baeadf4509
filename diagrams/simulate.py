"""`wbil sim`: the station driven by the standing controller, with run metrics."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from wbil.diagrams.scenario import Scenario
from wbil.diagrams.station import InitialJointPositions, MakeStation, StationInfo
from wbil.models.jaxon import END_EFFECTOR_FRAMES, FOOT_BODIES
from wbil.systems.foot_step_commander import FootStepCommander, FootStepCommanderParams
from wbil.systems.scheduled_push import ScheduledPush
from wbil.systems.scripted_joint_command import ScriptedJointCommand
from wbil.systems.standing_controller import StandingController, StandingControllerParams
from wbil.systems.support_polygon import SignedMargin, SupportPolygon
from wbil.systems.whole_body_controller import WholeBodyController, WholeBodyControllerParams

# A fall: the pelvis below this height (m), or a robot link other than a sole on the ground.
FALL_PELVIS_HEIGHT = 0.55
MONITOR_PERIOD = 0.02


def AddBalanceController(
    builder: DiagramBuilder, station: Diagram, info: StationInfo, scenario: Scenario, command_port
):
    """FootStepCommander + WholeBodyController between a joint command and the station.

    Returns (foot_step_commander, whole_body_controller)."""
    config = scenario.controller
    q0 = InitialJointPositions(info)
    x0 = np.concatenate(
        [
            info.plant.GetPositionsFromArray(info.robot, info.q_initial),
            np.zeros(info.joints.num_model_velocities),
        ]
    )
    fsc = builder.AddNamedSystem(
        "foot_step_commander",
        FootStepCommander(FootStepCommanderParams(period=1.0 / config.foot_step_rate_hz), q_initial=q0),
    )
    wbc = builder.AddNamedSystem(
        "whole_body_controller",
        WholeBodyController(
            q0,
            x0,
            WholeBodyControllerParams(period=1.0 / config.wbc_rate_hz, hand_press_limit=config.hand_press_limit_n),
        ),
    )
    builder.Connect(command_port, fsc.GetInputPort("q_command"))
    builder.Connect(command_port, wbc.GetInputPort("q_command"))
    builder.Connect(fsc.GetOutputPort("contact_mode"), wbc.GetInputPort("contact_mode"))
    builder.Connect(station.GetOutputPort("state"), wbc.GetInputPort("state"))
    for sensor in ("left_ankle", "right_ankle", "left_wrist", "right_wrist"):
        name = f"{sensor}_wrench_measured"
        builder.Connect(station.GetOutputPort(name), wbc.GetInputPort(name))
    builder.Connect(wbc.GetOutputPort("desired_state"), station.GetInputPort("desired_state"))
    builder.Connect(wbc.GetOutputPort("actuation"), station.GetInputPort("actuation"))
    return fsc, wbc


def MakeSimDiagram(
    scenario: Scenario, meshcat: Meshcat | None = None, seed: int | None = None
) -> tuple[Diagram, StationInfo]:
    """Station + a controller (+ scheduled pushes), named "sim".

    ``controller.kind``: "standing" (StandingController), "wbc" (a
    ScriptedJointCommand through FootStepCommander and WholeBodyController) or "pose"
    (a ScriptedOperator through the pose generators, diagrams/pose_generation.py, to
    the FootStepCommander and WholeBodyController)."""
    builder = DiagramBuilder()
    station, info = MakeStation(scenario, meshcat=meshcat, seed=seed)
    builder.AddNamedSystem("station", station)
    if scenario.controller.kind == "wbc":
        command = builder.AddNamedSystem(
            "joint_command", ScriptedJointCommand(scenario.controller.script, InitialJointPositions(info))
        )
        AddBalanceController(builder, station, info, scenario, command.get_output_port())
    elif scenario.controller.kind == "pose":
        from wbil.diagrams.pose_generation import AddPoseGeneration
        from wbil.systems.scripted_operator import OPERATOR_SCRIPTS, ScriptedOperator

        operator = builder.AddNamedSystem(
            "operator", ScriptedOperator(OPERATOR_SCRIPTS[scenario.controller.operator_script]())
        )
        q0 = InitialJointPositions(info)
        pose = AddPoseGeneration(builder, station, info, scenario, operator.GetOutputPort("operator_state"), q0)
        fsc, wbc = AddBalanceController(
            builder, station, info, scenario, pose.high_freq_pose_generator.GetOutputPort("q_command")
        )
        pose.ConnectBalance(builder, fsc, wbc)
    else:
        params = StandingControllerParams(period=1.0 / scenario.controller.rate_hz)
        controller = builder.AddNamedSystem(
            "standing_controller", StandingController(InitialJointPositions(info), params)
        )
        builder.Connect(station.GetOutputPort("state"), controller.GetInputPort("state"))
        builder.Connect(controller.GetOutputPort("desired_state"), station.GetInputPort("desired_state"))
        builder.Connect(controller.GetOutputPort("actuation"), station.GetInputPort("actuation"))
    if scenario.pushes:
        pushes = [(p.start_s, p.duration_s, p.force) for p in scenario.pushes]
        push = builder.AddNamedSystem("push", ScheduledPush(info.joints.pelvis.index(), pushes))
        builder.Connect(push.get_output_port(), station.GetInputPort("applied_spatial_force"))
    diagram = builder.Build()
    diagram.set_name("sim")
    return diagram, info


class _ContactGeometries:
    """The station's collision geometries by what they belong to: the robot's (the body's
    name), the feet among them (the side), the ground's, and the other models' (the
    model's name). FallMonitor and ContactMonitor read the point pairs through it."""

    def __init__(self, info: StationInfo):
        plant, robot = info.plant, info.robot
        foot_names = {name: side for side, name in FOOT_BODIES.items()}
        self.robot, self.feet, self.ground, self.other = {}, {}, set(), {}
        for i in range(plant.num_bodies()):
            body = plant.get_body(BodyIndex(i))
            for geometry_id in plant.GetCollisionGeometriesForBody(body):
                if body.index() == plant.world_body().index():
                    self.ground.add(geometry_id)
                elif body.model_instance() == robot:
                    self.robot[geometry_id] = body.name()
                    if body.name() in foot_names:
                        self.feet[geometry_id] = foot_names[body.name()]
                else:
                    self.other[geometry_id] = plant.GetModelInstanceName(body.model_instance())


class FallMonitor:
    """Detects a fall from the simulation state: the pelvis too low, or a robot
    link other than a sole touching the ground (a geometry query, no contact solve).

    Args:
        info: the station's StationInfo.
    """

    def __init__(self, info: StationInfo):
        geometries = _ContactGeometries(info)
        self._watched = {g: name for g, name in geometries.robot.items() if g not in geometries.feet}
        self._ground = geometries.ground

    def GroundContacts(self, pairs) -> list[str]:
        """Names of robot bodies other than the soles that touch the ground, from the
        scene's point pairs (``QueryObject.ComputePointPairPenetration()``)."""
        names = []
        for pair in pairs:
            for mine, other in ((pair.id_A, pair.id_B), (pair.id_B, pair.id_A)):
                if mine in self._watched and other in self._ground:
                    names.append(self._watched[mine])
        return names

    def Fell(self, pelvis_height: float, pairs) -> bool:
        return pelvis_height < FALL_PELVIS_HEIGHT or bool(self.GroundContacts(pairs))


class ContactMonitor:
    """What the robot touched and how well its feet held their place, sampled with the
    fall check (the same point pairs), until a fall.

    - **Scene contacts**: each robot body touching a body of another model that is not
      the ground (the table, the box, the cloth's plates, ...), keyed ``"BODY/MODEL"``,
      with the first time and the time in contact (s). A hand on the box is the task; a
      thigh on the table is not.
    - **Foot slide**: the horizontal path (m) of each foot body while it touches the
      ground at two consecutive samples. The balance controller holds a support foot in
      place: a foot that keeps its place slides well under a centimetre.
    - **Peak wrist force**: the largest force magnitude (N) each wrist sensor measured
      (the hand's own weight included), and when.

    Args:
        info: the station's StationInfo.
    """

    def __init__(self, info: StationInfo):
        plant, robot = info.plant, info.robot
        geometries = _ContactGeometries(info)
        self._robot, self._feet = geometries.robot, geometries.feet
        self._ground, self._other = geometries.ground, geometries.other
        self._foot_bodies = {side: plant.GetBodyByName(name, robot) for side, name in FOOT_BODIES.items()}
        self._scene: dict[str, dict] = {}
        self._slide = {side: 0.0 for side in FOOT_BODIES}
        self._previous = {side: None for side in FOOT_BODIES}  # foot xy at the last sample on the ground
        self._wrist = {side: {"force_n": 0.0, "t": None} for side in ("right", "left")}
        self._last_t = None

    def Sample(self, t: float, pairs, plant_context, station: Diagram, station_context) -> None:
        dt = 0.0 if self._last_t is None else t - self._last_t
        self._last_t = t
        grounded, touching = set(), set()
        for pair in pairs:
            for mine, other in ((pair.id_A, pair.id_B), (pair.id_B, pair.id_A)):
                if mine not in self._robot:
                    continue
                if other in self._ground and mine in self._feet:
                    grounded.add(self._feet[mine])
                elif other in self._other:
                    touching.add(f"{self._robot[mine]}/{self._other[other]}")
        for key in touching:
            entry = self._scene.setdefault(key, {"first_s": round(t, 3), "duration_s": 0.0})
            entry["duration_s"] = round(entry["duration_s"] + dt, 3)
        for side, body in self._foot_bodies.items():
            xy = body.EvalPoseInWorld(plant_context).translation()[:2].copy()
            if side in grounded:
                if self._previous[side] is not None:
                    self._slide[side] += float(np.linalg.norm(xy - self._previous[side]))
                self._previous[side] = xy
            else:
                self._previous[side] = None
        for side, peak in self._wrist.items():
            wrench = station.GetOutputPort(f"{side}_wrist_wrench_measured").Eval(station_context)
            force = float(np.linalg.norm(wrench[:3]))
            if force > peak["force_n"]:
                peak["force_n"], peak["t"] = force, round(t, 3)

    def Summary(self) -> dict:
        return {
            "scene": dict(sorted(self._scene.items(), key=lambda item: item[1]["first_s"])),
            "foot_slide_m": {side: round(value, 4) for side, value in self._slide.items()},
            "peak_wrist_force": {
                side: {"force_n": round(peak["force_n"], 1), "t": peak["t"]} for side, peak in self._wrist.items()
            },
        }


class HandPressRecorder:
    """The WholeBodyController's press limit over a run (WholeBodyControllerParams.
    hand_press_limit), from its status: the largest upward push on each hand (N) and how far
    that hand yielded (m). RunTask and BalanceRecorder report it as ``hand_press``."""

    def __init__(self):
        self._press, self._yield = [0.0, 0.0], [0.0, 0.0]

    def Sample(self, status):
        for k in range(2):
            self._press[k] = max(self._press[k], float(status.hand_press_n[k]))
            self._yield[k] = max(self._yield[k], float(status.hand_yield_m[k]))

    def Summary(self) -> dict:
        return {
            "press_max_n": {"left": round(self._press[0], 1), "right": round(self._press[1], 1)},
            "yield_max_m": {"left": round(self._yield[0], 4), "right": round(self._yield[1], 4)},
        }


class BalanceRecorder:
    """Balance metrics of a run with the WholeBodyController, sampled by RunSimulation.

    The COM is the robot's true one (payloads included, from the simulation); the
    support polygon is that of the feet whose ankle sensors carry more than 25 N;
    the ZMP is the WholeBodyController's, measured with the ankle sensors.
    """

    def __init__(self, diagram, info: StationInfo):
        self._info = info
        self._wbc = diagram.GetSubsystemByName("whole_body_controller")
        self._fsc = diagram.GetSubsystemByName("foot_step_commander")
        self._station = diagram.GetSubsystemByName("station")
        plant = info.plant
        self._feet = [plant.GetFrameByName(END_EFFECTOR_FRAMES[f"{s}_foot"], info.robot) for s in ("left", "right")]
        self.com_margins, self.zmp_margins, self.single_time = [], [], 0.0
        self.first_status = None
        self.status = None
        self.hand_press = HandPressRecorder()
        # Time series for plots (see TraceBalance).
        self.trace = {key: [] for key in ("t", "p_WCom", "p_WZmp", "p_WCom_target", "polygon", "phase")}

    def Sample(self, root, dt: float):
        plant, robot = self._info.plant, self._info.robot
        plant_context = plant.GetMyContextFromRoot(root)
        station_context = self._station.GetMyContextFromRoot(root)
        status = self._wbc.GetOutputPort("status").Eval(self._wbc.GetMyContextFromRoot(root))
        self.first_status = self.first_status or status
        self.status = status
        self.hand_press.Sample(status)
        loaded = []
        for side, frame in zip(("left", "right"), self._feet, strict=True):
            wrench = self._station.GetOutputPort(f"{side}_ankle_wrench_measured").Eval(station_context)
            X_WF = frame.CalcPoseInWorld(plant_context)
            if (X_WF.rotation().matrix() @ wrench[:3])[2] > 25.0:
                loaded.append(X_WF)
        if len(loaded) == 1:
            self.single_time += dt
        com = plant.CalcCenterOfMassPositionInWorld(plant_context, [robot])
        polygon = SupportPolygon(loaded) if loaded else np.zeros((0, 2))
        self.trace["t"].append(root.get_time())
        self.trace["p_WCom"].append(com.copy())
        self.trace["p_WZmp"].append(np.array(status.p_WZmp, dtype=float))
        self.trace["p_WCom_target"].append(np.array(status.p_WCom_target, dtype=float))
        self.trace["polygon"].append(polygon)
        self.trace["phase"].append(status.phase)
        if not loaded:
            self.com_margins.append(-1.0)  # airborne: no support at all
            return
        self.com_margins.append(SignedMargin(com[:2], polygon))
        if np.all(np.isfinite(status.p_WZmp)):
            self.zmp_margins.append(SignedMargin(status.p_WZmp[:2], polygon))

    def Metrics(self, root) -> dict:
        mode = self._fsc.GetOutputPort("contact_mode").Eval(self._fsc.GetMyContextFromRoot(root))
        status = self.status
        return {
            "com_margin_min_m": float(np.min(self.com_margins)) if self.com_margins else None,
            "zmp_margin_min_m": float(np.min(self.zmp_margins)) if self.zmp_margins else None,
            "mode_switches": int(mode.switches),
            "single_support_s": round(self.single_time, 3),
            "rejected_commands": int(status.rejected_count),
            "wbc_fell": bool(status.fell),
            "com_offset_load_m": [float(v) for v in status.com_offset_load],
            "robot_com_shift_x_m": float(status.p_WCom[0] - self.first_status.p_WCom[0]),
            "hand_press": self.hand_press.Summary(),
        }


def TraceBalance(scenario: Scenario, duration: float | None = None, every: float = 0.02) -> dict:
    """Runs a WholeBodyController scenario and returns its balance time series:
    ``t`` (N,), the robot's true ``p_WCom``, the WBC's measured ``p_WZmp`` and its
    ``p_WCom_target`` (N, 3), the support ``polygon`` (list of (k, 2) vertex arrays of
    the loaded feet), the WBC ``phase`` (list of str), and ``metrics`` (as in the JSON)."""
    if scenario.controller.kind != "wbc":
        raise ValueError(f"scenario '{scenario.name}': TraceBalance needs controller.kind 'wbc'")
    duration = scenario.duration_s if duration is None else float(duration)
    diagram, info = MakeSimDiagram(scenario)
    simulator = Simulator(diagram)
    root = simulator.get_context()
    recorder = BalanceRecorder(diagram, info)
    t = 0.0
    while t < duration - 1e-9:
        t = min(duration, t + every)
        simulator.AdvanceTo(t)
        recorder.Sample(root, every)
    trace = {
        key: (np.array(v) if key in ("t", "p_WCom", "p_WZmp", "p_WCom_target") else v)
        for key, v in recorder.trace.items()
    }
    trace["metrics"] = recorder.Metrics(root)
    return trace


@dataclass
class MonitoredRun:
    """What SimulateWithFallMonitor saw: the first fall (time, reason) and the wall time."""

    fell: bool = False
    fall_time: float | None = None
    fall_reason: str = ""
    wall_time: float = 0.0
    # ContactMonitor.Summary() up to the fall (or the end).
    contacts: dict = field(default_factory=dict)


def SimulateWithFallMonitor(
    simulator: Simulator,
    diagram: Diagram,
    info: StationInfo,
    duration: float,
    sample=None,
    meshcat: Meshcat | None = None,
    html_path: str | None = None,
    progress: bool = False,
) -> MonitoredRun:
    """Advances an initialized ``simulator`` of a diagram with the station to ``duration``
    in steps of ``MONITOR_PERIOD``; after each step calls ``sample(root)`` and checks for
    a fall (FallMonitor: the first one is kept); until then a ContactMonitor samples the
    same point pairs (``MonitoredRun.contacts``). With ``meshcat`` and ``html_path`` it
    records the run and writes Meshcat's static HTML replay there; ``progress`` shows a
    bar on stderr. The loop of ``wbil sim`` (RunSimulation) and of the task runs
    (diagrams/tasks.py RunTask)."""
    root = simulator.get_mutable_context()
    station = diagram.GetSubsystemByName("station")
    station_context = station.GetMyContextFromRoot(root)
    plant_context = info.plant.GetMyContextFromRoot(root)
    query_port = station.GetOutputPort("query_object")
    falls = FallMonitor(info)
    contacts = ContactMonitor(info)
    if meshcat is not None and html_path:
        meshcat.StartRecording(set_visualizations_while_recording=True)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=round(duration, 2), unit="sim s", file=sys.stderr, bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s"
        )
    run = MonitoredRun()
    wall_start = time.perf_counter()
    t = 0.0
    while t < duration - 1e-9:
        t = min(duration, t + MONITOR_PERIOD)
        simulator.AdvanceTo(t)
        if sample is not None:
            sample(root)
        if not run.fell:
            height = info.plant.EvalBodyPoseInWorld(plant_context, info.joints.pelvis).translation()[2]
            pairs = query_port.Eval(station_context).ComputePointPairPenetration()
            contacts.Sample(t, pairs, plant_context, station, station_context)
            if falls.Fell(height, pairs):
                names = falls.GroundContacts(pairs)
                run.fell, run.fall_time = True, t
                run.fall_reason = f"{', '.join(names)} on the ground" if names else "pelvis too low"
        if bar is not None:
            bar.n = round(t, 2)
            bar.refresh()
    run.wall_time = time.perf_counter() - wall_start
    run.contacts = contacts.Summary()
    if bar is not None:
        bar.close()
    if meshcat is not None and html_path:
        meshcat.StopRecording()
        meshcat.PublishRecording()
        with open(html_path, "w") as f:
            f.write(meshcat.StaticHtml())
    return run


def RunSimulation(
    scenario: Scenario,
    duration: float | None = None,
    meshcat: Meshcat | None = None,
    html_path: str | None = None,
    seed: int | None = None,
    progress: bool = False,
) -> dict:
    """Simulates the scenario and returns its metrics (JSON-ready)."""
    duration = scenario.duration_s if duration is None else float(duration)
    diagram, info = MakeSimDiagram(scenario, meshcat=meshcat, seed=seed)
    plant = info.plant
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    simulator = Simulator(diagram, context)
    simulator.Initialize()
    recorder = BalanceRecorder(diagram, info) if scenario.controller.kind in ("wbc", "pose") else None
    pose_recorder = None
    if scenario.controller.kind == "pose":
        from wbil.diagrams.pose_generation import PoseRecorder

        pose_recorder = PoseRecorder(diagram, info)
    pelvis = info.joints.pelvis
    p_start = plant.EvalBodyPoseInWorld(plant_context, pelvis).translation().copy()
    heights = [p_start[2]]

    def Sample(root):
        heights.append(plant.EvalBodyPoseInWorld(plant_context, pelvis).translation()[2])
        if recorder is not None:
            recorder.Sample(root, MONITOR_PERIOD)
        if pose_recorder is not None:
            pose_recorder.Sample(root)

    run = SimulateWithFallMonitor(simulator, diagram, info, duration, Sample, meshcat, html_path, progress)
    fell, fall_time, fall_reason, wall = run.fell, run.fall_time, run.fall_reason, run.wall_time
    p_end = plant.EvalBodyPoseInWorld(plant_context, pelvis).translation()
    result = {
        "scenario": scenario.name,
        "seed": scenario.seed if seed is None else seed,
        "duration_s": duration,
        "time_step_s": scenario.plant.time_step,
        "wall_time_s": wall,
        "real_time_factor": duration / wall if wall > 0 else float("inf"),
        "fell": fell,
        "fall_time_s": fall_time,
        "fall_reason": fall_reason,
        "pelvis_height_start_m": float(p_start[2]),
        "pelvis_height_end_m": float(p_end[2]),
        "pelvis_height_min_m": float(np.min(heights)),
        "pelvis_drift_m": float(np.linalg.norm(p_end - p_start)),
        "contacts": run.contacts,
        "objects": [{"kind": o.kind, "xyz": [float(x) for x in o.X_WObject.translation()]} for o in info.objects],
    }
    if recorder is not None:
        result.update(recorder.Metrics(context))
    if pose_recorder is not None:
        result.update(pose_recorder.Metrics())
    return result
