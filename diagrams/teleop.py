"""The teaching diagram: an operator teleoperates the robot through the paper's pipeline.

    TablisSource (100 Hz) -> TablisInterface (100 Hz) -> TargetPoseGenerator (100 Hz)
      -> OptPoseGenerator (10 Hz) -> HighFreqPoseGenerator (30 Hz)
      -> FootStepCommander (30 Hz) / WholeBodyController (500 Hz) -> station (1 ms)
    station sensors -> TablisInterface.feedback -> TablisSource.feedback (bilateral)
    FootStepCommander.contact_mode -> OptPoseGenerator, TablisInterface (feedback gain)

``MakeTeleopDiagram`` builds it from a scenario; the operator source is chosen by
name: ``scripted`` (the task's demonstrator: the scenario's ``teleop.demonstrator``,
"script" for systems/task_demonstrators.py or "reactive" for the box lift's state
machine, systems/reactive_demonstrator.py), or a TablisSource given by the caller
(Meshcat, LCM, replay).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import Diagram, DiagramBuilder
from wbil.diagrams.pose_generation import AddPoseGeneration, PoseGenerationSystems
from wbil.diagrams.scenario import Scenario
from wbil.diagrams.simulate import AddBalanceController
from wbil.diagrams.station import InitialJointPositions, MakeStation, StationInfo
from wbil.models.jaxon import END_EFFECTOR_FRAMES, PELVIS_BODY
from wbil.systems.messages import END_EFFECTORS
from wbil.systems.reactive_demonstrator import ReactiveBoxDemonstrator
from wbil.systems.tablis_interface import TablisInterface, TablisInterfaceParams
from wbil.systems.tablis_source import TablisSource
from wbil.systems.task_demonstrators import MakeDemonstrator, StyleOf, TaskLayout

SENSORS = ("right_wrist", "left_wrist", "right_ankle", "left_ankle")


@dataclass
class TeleopInfo:
    """What a caller of MakeTeleopDiagram needs besides the Diagram."""

    station: StationInfo
    task: str
    seed: int
    operator: str
    # The demonstrator's style (scripted operators) for the episode metadata.
    style: dict = field(default_factory=dict)
    # When the scripted operator's script ends (s); None for open-ended sources.
    script_end_s: float | None = None
    pose: PoseGenerationSystems | None = None


def TaskLayoutOf(info: StationInfo) -> TaskLayout:
    """The robot's start end-effector poses and the task objects' key frames (world), from the
    plant's default context (the scenario's randomized layout)."""
    plant = info.plant
    context = plant.CreateDefaultContext()
    X_WE = {
        name: plant.GetFrameByName(END_EFFECTOR_FRAMES[name], info.robot).CalcPoseInWorld(context)
        for name in END_EFFECTORS
    }
    objects = {}
    for placement in info.objects:
        objects[placement.kind] = placement.X_WObject
        if placement.kind == "trash_can":
            instance = placement.handles.model_instance
            for frame in ("pedal_press_point", "opening"):
                objects[frame] = plant.GetFrameByName(frame, instance).CalcPoseInWorld(context)
        if placement.kind == "cloth":
            # The operator sees where the tab lies once the cloth has draped (it starts flat).
            from wbil.diagrams.grasp import TAB_AT_REST

            objects["cloth_grasp_tab"] = placement.X_WObject @ RigidTransform(TAB_AT_REST)
    return TaskLayout(X_WEndEffector=X_WE, objects=objects)


DEMONSTRATORS = ("script", "reactive")


def _MakeScriptedOperator(scenario: Scenario, station, info: StationInfo, seed: int, driven: bool):
    """The scenario's scripted operator (``teleop.demonstrator``) and its style (a dict)."""
    kind = scenario.teleop.demonstrator
    if kind not in DEMONSTRATORS:
        raise ValueError(f"unknown demonstrator '{kind}' (have: {', '.join(DEMONSTRATORS)})")
    layout = TaskLayoutOf(info)
    if kind == "script":
        return MakeDemonstrator(scenario.task, layout, seed, scenario.teleop.approach_error_m)
    if scenario.task != "box_lift":
        raise ValueError(f"the reactive demonstrator does box_lift only, not '{scenario.task}'")
    style = StyleOf(seed)
    box = next(p for p in info.objects if p.kind == "box").handles.box_body
    end = (scenario.teleop.autonomy_duration_s or scenario.duration_s) - scenario.teleop.settle_s
    source = ReactiveBoxDemonstrator(
        layout, style, int(box.index()), station.GetOutputPort("body_poses").Allocate(), servo=not driven, end_time=end
    )
    return source, asdict(style) | {"demonstrator": "reactive"}


def MakeTeleopDiagram(
    scenario: Scenario,
    meshcat: Meshcat | None = None,
    operator: str | TablisSource = "scripted",
    seed: int | None = None,
    extend=None,
    driver=None,
) -> tuple[Diagram, TeleopInfo]:
    """The teleoperation diagram of ``scenario`` (named "teleop"); see the module doc.

    Args:
        scenario: a task scenario (``task`` names the task).
        meshcat: draw the run there.
        operator: "scripted", or a TablisSource to use as the operator.
        seed: the layout's and the demonstrator's seed (default: the scenario's).
        extend: ``extend(builder, parts)`` adds systems before the build (recorders);
            ``parts`` maps "station", "operator", "tablis_interface", "foot_step_commander",
            "whole_body_controller", "high_freq_pose_generator" to the systems (and
            "executed" to the driver's command port, with a driver).
        driver: ``driver(builder, station, info)`` adds a system that drives the robot in
            the operator's place and returns its joint command port, which then feeds the
            balance layer instead of the HFPG's command. The operator and pose generators
            still run and their command is the label of what the robot should do (DAgger:
            ``wbil collect --policy``). The operator then does not watch the robot (its
            ``state`` input, the scripted demonstrators' visual servo, stays unconnected).
    """
    seed = scenario.seed if seed is None else int(seed)
    task = scenario.task
    builder = DiagramBuilder()
    station, info = MakeStation(scenario, meshcat=meshcat, seed=seed)
    builder.AddNamedSystem("station", station)
    style, end = {}, None
    if isinstance(operator, TablisSource):
        source, operator_name = operator, type(operator).__name__
    elif operator == "scripted":
        source, style = _MakeScriptedOperator(scenario, station, info, seed, driven=driver is not None)
        end, operator_name = source.end_time, "scripted"
    else:
        raise ValueError(f"unknown operator '{operator}': 'scripted' or a TablisSource")
    builder.AddNamedSystem("operator", source)

    config = scenario.controller
    interface = builder.AddNamedSystem(
        "tablis_interface",
        TablisInterface(
            TablisInterfaceParams(
                period=1.0 / config.target_rate_hz, initial_finger_lock=tuple(scenario.teleop.initial_finger_lock)
            )
        ),
    )
    builder.Connect(source.GetOutputPort("operator_state"), interface.GetInputPort("operator_state"))
    builder.Connect(station.GetOutputPort("state"), interface.GetInputPort("state"))
    for sensor in SENSORS:
        name = f"{sensor}_wrench_measured"
        builder.Connect(station.GetOutputPort(name), interface.GetInputPort(name))
    builder.Connect(interface.GetOutputPort("feedback"), source.GetInputPort("feedback"))
    reactive = isinstance(source, ReactiveBoxDemonstrator)
    if source.HasInputPort("state") and (driver is None or reactive):  # a demonstrator that watches the robot
        # (Not a scripted one while another system drives: its visual servo corrects what its
        # own command achieves; watching the policy's hands it winds up to its limit and
        # its labels leave everything it demonstrated. The reactive one watches the task
        # state to know its phase, with its servo off under a driver.)
        builder.Connect(station.GetOutputPort("state"), source.GetInputPort("state"))
    if reactive:
        builder.Connect(station.GetOutputPort("body_poses"), source.GetInputPort("body_poses"))

    q0 = InitialJointPositions(info)
    pose = AddPoseGeneration(builder, station, info, scenario, source.GetOutputPort("operator_state"), q0)
    builder.Connect(
        interface.GetOutputPort("tablis_command"), pose.target_pose_generator.GetInputPort("tablis_command")
    )
    builder.Connect(
        interface.GetOutputPort("q_fingers_commanded"),
        pose.high_freq_pose_generator.GetInputPort("q_fingers_commanded"),
    )
    builder.Connect(interface.GetOutputPort("q_fingers_commanded"), pose.opt_pose_generator.GetInputPort("q_fingers"))
    executed = driver(builder, station, info) if driver is not None else None
    command = executed if executed is not None else pose.high_freq_pose_generator.GetOutputPort("q_command")
    fsc, wbc = AddBalanceController(builder, station, info, scenario, command)
    pose.ConnectBalance(builder, fsc, wbc)
    builder.Connect(fsc.GetOutputPort("contact_mode"), interface.GetInputPort("contact_mode"))
    if extend is not None:
        parts = {
            "station": station,
            "operator": source,
            "tablis_interface": interface,
            "foot_step_commander": fsc,
            "whole_body_controller": wbc,
            "high_freq_pose_generator": pose.high_freq_pose_generator,
        }
        if executed is not None:
            parts["executed"] = executed
        extend(builder, parts)
    diagram = builder.Build()
    diagram.set_name("teleop")
    return diagram, TeleopInfo(
        station=info, task=task, seed=seed, operator=operator_name, style=style, script_end_s=end, pose=pose
    )


def RunTeleop(
    scenario: Scenario,
    operator: str | TablisSource = "scripted",
    seed: int | None = None,
    duration: float | None = None,
    meshcat: Meshcat | None = None,
    html_path: str | None = None,
    realtime: bool = False,
    progress: bool = False,
    on_built=None,
    extend=None,
    trace: bool = False,
    driver=None,
) -> dict:
    """Runs a teleoperation of ``scenario.task`` and returns its results (JSON-ready):
    task, seed, success, fell, duration_s, real_time_factor, the task's metrics and
    per-component timing. A scripted operator runs to the end of its script plus
    ``teleop.settle_s``; other sources for ``duration`` (default: the scenario's).

    ``extend`` and ``driver`` are passed to MakeTeleopDiagram; ``on_built(diagram, teleop_info,
    simulator)`` is called before the run; with ``trace`` the result has ``trace``: time
    series (TeleopTrace) for plots; ``realtime`` paces the simulation at wall-clock rate (interactive and
    network operators)."""
    from pydrake.systems.analysis import Simulator
    from wbil.diagrams.pose_generation import PoseRecorder
    from wbil.diagrams.simulate import MONITOR_PERIOD
    from wbil.diagrams.tasks import RunTask

    diagram, teleop = MakeTeleopDiagram(
        scenario, meshcat=meshcat, operator=operator, seed=seed, extend=extend, driver=driver
    )
    info = teleop.station
    if duration is None:
        duration = teleop.script_end_s + scenario.teleop.settle_s if teleop.script_end_s else scenario.duration_s
    simulator = Simulator(diagram)
    poses = PoseRecorder(diagram, info)
    feedback = _HandFeedbackRecorder(diagram)
    samplers = [poses, feedback]
    tracer = TeleopTrace(diagram, info) if trace else None
    if tracer is not None:
        samplers.append(tracer)
    if on_built is not None:
        on_built(diagram, teleop, simulator)
    result = RunTask(
        simulator,
        diagram,
        info,
        teleop.task,
        duration,
        samplers,
        meshcat=meshcat,
        html_path=html_path,
        realtime=realtime,
        progress=progress,
    )
    pose_metrics = poses.Metrics()
    operator_system = diagram.GetSubsystemByName("operator")
    if isinstance(operator_system, ReactiveBoxDemonstrator):  # its phases, [t, phase] (episode metadata too)
        memory = operator_system.Memory(operator_system.GetMyContextFromRoot(simulator.get_context()))
        result["metrics"]["demonstrator_phases"] = [list(transition) for transition in memory.transitions]
    extra = {"trace": tracer.Arrays()} if tracer is not None else {}
    result["timing_ms"].update(
        {
            "opg_p50": pose_metrics["opg_solve_ms_p50"],
            "opg_p95": pose_metrics["opg_solve_ms_p95"],
            "hfpg_p50": pose_metrics["hfpg_solve_ms_p50"],
            "hfpg_p95": pose_metrics["hfpg_solve_ms_p95"],
        }
    )
    return extra | {
        "task": teleop.task,
        "scenario": scenario.name,
        "seed": teleop.seed,
        "operator": teleop.operator,
        "style": teleop.style,
        **result,
        "camera_rate_hz": scenario.camera.rate_hz if scenario.camera.enabled else 0.0,
        "hand_feedback_z_N": {
            "start": feedback.values[0] if feedback.values else None,
            "trace_every_s": MONITOR_PERIOD,
        },
        "hand_feedback_z_trace_N": [round(v, 2) for v in feedback.values],
        "opg_failures": pose_metrics["opg_failures"],
        "hfpg_failures": pose_metrics["hfpg_failures"],
        "hand_error_rms_m": pose_metrics["hand_error_rms_m"],
    }


class _HandFeedbackRecorder:
    """The sum of both hands' feedback force z (cockpit frame, N) at each sample."""

    def __init__(self, diagram: Diagram):
        self._interface = diagram.GetSubsystemByName("tablis_interface")
        self.values: list[float] = []

    def Sample(self, root):
        feedback = self._interface.GetOutputPort("feedback").Eval(self._interface.GetMyContextFromRoot(root))
        self.values.append(
            sum(float(feedback.wrenches[h][5]) for h in ("right_hand", "left_hand") if h in feedback.wrenches)
        )


class TeleopTrace:
    """Time series of a teleoperation run for plots: the TargetPoseGenerator's hand targets
    and the achieved hand positions, the measured foot heights, the pelvis orientation
    (world roll, pitch, yaw), the contact mode and the hands' feedback force (cockpit z)."""

    def __init__(self, diagram: Diagram, info: StationInfo):
        self._plant = info.plant
        self._tpg = diagram.GetSubsystemByName("target_pose_generator")
        self._fsc = diagram.GetSubsystemByName("foot_step_commander")
        self._interface = diagram.GetSubsystemByName("tablis_interface")
        self._frames = {
            name: info.plant.GetFrameByName(END_EFFECTOR_FRAMES[name], info.robot) for name in END_EFFECTORS
        }
        self._pelvis = info.plant.GetBodyByName(PELVIS_BODY, info.robot)
        self.rows = {key: [] for key in ("t", "hand_target", "hand", "foot_z", "pelvis_rpy", "mode", "feedback_z")}

    def Sample(self, root):
        plant_context = self._plant.GetMyContextFromRoot(root)
        targets = self._tpg.GetOutputPort("targets").Eval(self._tpg.GetMyContextFromRoot(root))
        hands = ("right_hand", "left_hand")
        self.rows["t"].append(root.get_time())
        self.rows["hand_target"].append([targets.X_W[h].translation() for h in hands])
        self.rows["hand"].append([self._frames[h].CalcPoseInWorld(plant_context).translation() for h in hands])
        self.rows["foot_z"].append(
            [self._frames[f].CalcPoseInWorld(plant_context).translation()[2] for f in ("right_foot", "left_foot")]
        )
        self.rows["pelvis_rpy"].append(RollPitchYaw(self._pelvis.EvalPoseInWorld(plant_context).rotation()).vector())
        fsc_context = self._fsc.GetMyContextFromRoot(root)
        self.rows["mode"].append(self._fsc.GetOutputPort("contact_mode").Eval(fsc_context).mode)
        feedback = self._interface.GetOutputPort("feedback").Eval(self._interface.GetMyContextFromRoot(root))
        self.rows["feedback_z"].append([float(feedback.wrenches.get(h, [0.0] * 6)[5]) for h in hands])

    def Arrays(self) -> dict:
        import numpy as np

        return {key: (values if key == "mode" else np.array(values)) for key, values in self.rows.items()}
