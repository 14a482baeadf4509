"""The autonomy diagram: the learned policy drives the robot (no operator).

    station sensors (head camera, wrist/ankle wrenches, encoders) -> LearnedPolicy (10 Hz)
      -> q_command -> FootStepCommander (30 Hz) / WholeBodyController (500 Hz) -> station

``MakeAutonomyDiagram(scenario, run)`` builds it from a task scenario and a training
run folder (``wbil train``); ``RunAutonomy`` runs and judges one seeded layout with the
task's success test (diagrams/tasks.py). The baseline ``replay`` plays the mean
demonstration's joint command open loop through the same balance layer, so the
policy's closed-loop benefit can be measured against it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.framework import Diagram, DiagramBuilder
from wbil.diagrams.scenario import Scenario
from wbil.diagrams.simulate import AddBalanceController
from wbil.diagrams.station import InitialJointPositions, MakeStation, StationInfo

SENSORS = ("right_wrist", "left_wrist", "right_ankle", "left_ankle")


@dataclass
class AutonomyInfo:
    station: StationInfo
    task: str
    seed: int
    # "policy" or "replay".
    controller: str = "policy"
    policy: object = None
    extra: dict = field(default_factory=dict)


def MeanDemonstration(data_dir: str, successful_only: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(t, q_command) of the mean demonstration in ``data_dir``: the episodes' joint commands
    aligned at their first recorded sample (the record trigger) and averaged over the
    episodes still running at each time (a finished one holds its last command)."""
    from wbil.learning.episodes import ListEpisodes, LoadEpisode

    episodes = [LoadEpisode(p, images=False) for p in ListEpisodes(data_dir, successful_only=successful_only)]
    if not episodes:
        raise ValueError(f"{data_dir}: no {'successful ' if successful_only else ''}episodes to average")
    dt = float(np.median(np.diff(episodes[0].time)))
    length = max(len(e.time) for e in episodes)
    padded = np.stack(
        [np.concatenate([e.q_command, np.repeat(e.q_command[-1:], length - len(e.time), 0)]) for e in episodes]
    )
    t0 = float(np.mean([e.time[0] for e in episodes]))
    return t0 + dt * np.arange(length), padded.mean(axis=0)


def _DemonstrationStart(run: str) -> tuple[np.ndarray, float] | None:
    """(start command, start time) of the training demonstrations (train_summary.json), if recorded."""
    import json
    from pathlib import Path

    from wbil.learning.config import SUMMARY_FILE

    path = Path(run) / SUMMARY_FILE
    if not path.is_file():
        return None
    summary = json.loads(path.read_text())
    if "start_command" not in summary:
        return None
    return np.asarray(summary["start_command"], dtype=float), float(summary["start_time_s"])


def AddLearnedPolicy(builder: DiagramBuilder, station: Diagram, info: StationInfo, run: str, policy_config=None):
    """Adds the LearnedPolicy of training run ``run`` (named "learned_policy"), fed by the
    station's head camera, wrenches and encoders; it holds the demonstrations' start
    posture until their start time (train_summary.json). Returns the system (its
    ``q_command`` port is the policy's command; ``.policy`` the loaded Policy)."""
    from wbil.learning.policy import LoadPolicy
    from wbil.systems.learned_policy import LearnedPolicy, LearnedPolicyParams

    if not station.HasOutputPort("head_camera_rgb_image"):
        raise ValueError("the learned policy needs the head camera (scenario camera.enabled: true)")
    policy = LoadPolicy(run, policy_config) if policy_config is not None else LoadPolicy(run)
    q_start, params = InitialJointPositions(info), LearnedPolicyParams()
    start = _DemonstrationStart(run)
    if start is not None:  # hold the demonstrations' start posture until their start time
        q_start, params.start_time = start
    learned = builder.AddNamedSystem("learned_policy", LearnedPolicy(policy, q_start, params))
    builder.Connect(station.GetOutputPort("head_camera_rgb_image"), learned.GetInputPort("head_camera_rgb_image"))
    for sensor in SENSORS:
        name = f"{sensor}_wrench_measured"
        builder.Connect(station.GetOutputPort(name), learned.GetInputPort(name))
    builder.Connect(station.GetOutputPort("q_measured"), learned.GetInputPort("q_measured"))
    return learned


def MakeAutonomyDiagram(
    scenario: Scenario,
    run: str | None = None,
    seed: int | None = None,
    meshcat: Meshcat | None = None,
    baseline: str | None = None,
    data_dir: str | None = None,
    policy_config=None,
    record: bool = False,
) -> tuple[Diagram, AutonomyInfo]:
    """The autonomy diagram (named "autonomy"): the LearnedPolicy of training run ``run``
    (or, with ``baseline="replay"``, the mean demonstration of ``data_dir`` played open loop)
    through the FootStepCommander and WholeBodyController to the station. With ``record``
    an EpisodeRecorder records the whole run (``info.extra["recorder"]``), in the format
    of the demonstrations, for comparison plots (learning/figures.py)."""
    seed = scenario.seed if seed is None else int(seed)
    builder = DiagramBuilder()
    station, info = MakeStation(scenario, meshcat=meshcat, seed=seed)
    builder.AddNamedSystem("station", station)
    q0 = InitialJointPositions(info)
    if baseline == "replay":
        from pydrake.systems.primitives import TrajectorySource
        from pydrake.trajectories import PiecewisePolynomial

        if data_dir is None:
            raise ValueError("the replay baseline needs the demonstrations' folder (data_dir)")
        t, q = MeanDemonstration(data_dir)
        # Hold the start posture until the demonstrations' first sample, then follow their mean.
        times = np.concatenate([[0.0], t]) if t[0] > 0 else t
        values = np.vstack([q0, q]) if t[0] > 0 else q
        trajectory = PiecewisePolynomial.FirstOrderHold(times, values.T)
        command = builder.AddNamedSystem("mean_demonstration", TrajectorySource(trajectory))
        command_port = command.get_output_port()
        controller, policy = "replay", None
    elif baseline is not None:
        raise ValueError(f"unknown baseline '{baseline}' (have: replay)")
    else:
        if run is None:
            raise ValueError("the autonomy diagram needs a training run folder (wbil train --out RUN)")
        learned = AddLearnedPolicy(builder, station, info, run, policy_config)
        policy = learned.policy
        command_port = learned.GetOutputPort("q_command")
        controller = "policy"
    fsc, _ = AddBalanceController(builder, station, info, scenario, command_port)
    extra = {}
    if record:
        from pydrake.common.value import AbstractValue
        from pydrake.systems.primitives import ConstantValueSource
        from wbil.diagrams.collect import AddEpisodeRecorder
        from wbil.learning.episodes import EpisodeMetadata
        from wbil.systems.messages import TablisCommand

        always = builder.AddNamedSystem(
            "record_always", ConstantValueSource(AbstractValue.Make(TablisCommand(recording=True, record_count=1)))
        )
        parts = {
            "station": station,
            "foot_step_commander": fsc,
            "tablis_interface": always,
            "command": command_port,
        }
        metadata = EpisodeMetadata(task=scenario.task, scenario=scenario.name, seed=seed, operator=controller)
        extra["recorder"] = AddEpisodeRecorder(builder, parts, metadata)
    diagram = builder.Build()
    diagram.set_name("autonomy")
    return diagram, AutonomyInfo(
        station=info, task=scenario.task, seed=seed, controller=controller, policy=policy, extra=extra
    )


class _PolicyRecorder:
    """The LearnedPolicy's step times and held-command count."""

    def __init__(self, diagram: Diagram):
        self._policy = diagram.GetSubsystemByName("learned_policy")
        self.step_ms: list[float] = []
        self.status = None
        self._steps = -1

    def Sample(self, root):
        status = self._policy.GetOutputPort("policy_status").Eval(self._policy.GetMyContextFromRoot(root))
        if status.steps != self._steps:
            self._steps = status.steps
            if status.step_ms > 0:
                self.step_ms.append(status.step_ms)
        self.status = status


def RunAutonomy(
    scenario: Scenario,
    run: str | None = None,
    seed: int | None = None,
    duration: float | None = None,
    meshcat: Meshcat | None = None,
    html_path: str | None = None,
    baseline: str | None = None,
    data_dir: str | None = None,
    policy_config=None,
    record_dir: str | None = None,
) -> dict:
    """One autonomous run of ``scenario.task`` on the layout of ``seed``, judged by the task's
    success test; ``duration`` defaults to the scenario's ``duration_s``."""
    from pydrake.systems.analysis import Simulator
    from wbil.diagrams.tasks import Percentiles, RunTask

    diagram, auto = MakeAutonomyDiagram(
        scenario,
        run,
        seed=seed,
        meshcat=meshcat,
        baseline=baseline,
        data_dir=data_dir,
        policy_config=policy_config,
        record=record_dir is not None,
    )
    duration = scenario.duration_s if duration is None else float(duration)
    samplers = [_PolicyRecorder(diagram)] if auto.controller == "policy" else []
    result = RunTask(
        Simulator(diagram), diagram, auto.station, auto.task, duration, samplers, meshcat=meshcat, html_path=html_path
    )
    result = {"task": auto.task, "scenario": scenario.name, "seed": auto.seed, "controller": auto.controller, **result}
    if samplers:
        p50, p95 = Percentiles(samplers[0].step_ms)
        result["timing_ms"].update({"policy_p50": p50, "policy_p95": p95})
        status = samplers[0].status
        result["policy_held_count"] = int(status.held_count) if status is not None else 0
        result["pb"] = [float(v) for v in status.pb] if status is not None else []
    if record_dir is not None:
        from wbil.diagrams.collect import _JsonSafe

        outcome = {"success": result["success"], "fell": result["fell"], "metrics": _JsonSafe(result["metrics"])}
        result["episodes"] = [str(p) for p in auto.extra["recorder"].Finish(record_dir, outcome)]
    return result
