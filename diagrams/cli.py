"""The `wbil` command line: one entry point for every job a user runs."""

from __future__ import annotations

import json
import math
import os
import sys

# Before torch loads: on a shared 2-core machine torch's OpenMP threads otherwise spin on
# barriers and training runs several times slower (docs/learning.md).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import typer
from wbil.diagrams.scenario import BuiltinScenarioNames, LoadScenario, RealTimeProfile, ScenarioError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="wbil: teach a JAXON-like humanoid whole-body work in Drake (teleoperation, recording, imitation learning).",
)

DEFAULT_SCENARIO = "stand"


def _Fail(message: str, code: int = 2):
    typer.echo(f"wbil: error: {message}", err=True)
    raise typer.Exit(code)


def _JsonReady(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _JsonReady(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_JsonReady(v) for v in value]
    return value


def _PrintResult(result: dict, as_json: bool):
    if as_json:
        typer.echo(json.dumps(_JsonReady(result)))
        return
    for key, value in result.items():
        if isinstance(value, float):
            value = f"{value:.4g}"
        typer.echo(f"{key:>24}: {value}")


def _MakeMeshcat(wanted: bool, html: str | None):
    if not wanted and not html:
        return None
    from pydrake.geometry import StartMeshcat

    meshcat = StartMeshcat()
    typer.echo(f"Meshcat: {meshcat.web_url()}", err=True)
    return meshcat


@app.command()
def sim(
    scenario: str = typer.Option(
        DEFAULT_SCENARIO, help=f"built-in name ({', '.join(BuiltinScenarioNames())}) or a YAML path"
    ),
    duration: float | None = typer.Option(None, help="simulated seconds (default: the scenario's duration_s)"),
    seed: int | None = typer.Option(None, help="override the scenario's randomization seed"),
    meshcat: bool = typer.Option(False, "--meshcat", help="draw the run in Meshcat (prints its URL)"),
    html: str | None = typer.Option(None, help="write a static HTML replay of the run to this path"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object with the results"),
):
    """Simulate a scenario (default: the robot standing) and report its metrics."""
    try:
        loaded = LoadScenario(scenario)
    except ScenarioError as e:
        _Fail(str(e))
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        _Fail(f"--duration must be a positive number of seconds, got {duration}")
    from wbil.diagrams.simulate import RunSimulation

    viewer = _MakeMeshcat(meshcat, html)
    try:
        result = RunSimulation(
            loaded, duration=duration, meshcat=viewer, html_path=html, seed=seed, progress=not as_json
        )
    except ValueError as e:
        _Fail(f"{loaded.name}: {e}")
    _PrintResult(result, as_json)


TASKS = ("box_lift", "trash_can", "cloth")


def _SetDemonstrator(loaded, demonstrator: str | None):
    """Overrides the scenario's scripted demonstrator (--demonstrator), or a clear error."""
    from wbil.diagrams.teleop import DEMONSTRATORS

    if demonstrator is None:
        return
    if demonstrator not in DEMONSTRATORS:
        _Fail(f"--demonstrator must be one of {', '.join(DEMONSTRATORS)}, got '{demonstrator}'")
    if demonstrator == "reactive" and loaded.task != "box_lift":
        _Fail(f"--demonstrator reactive does box_lift only, not '{loaded.task}'")
    loaded.teleop.demonstrator = demonstrator


def _LoadTaskScenario(name: str):
    """The scenario of a task (a task name, a scenario name or a YAML path), or a clear error."""
    try:
        loaded = LoadScenario(name)
    except ScenarioError as e:
        _Fail(str(e))
    if not loaded.task:
        _Fail(f"scenario '{loaded.name}' names no task (set task: box_lift | trash_can | cloth)")
    return loaded


def MakeOperatorSource(spec: str, meshcat=None, lcm_url: str | None = None):
    """ "scripted" (returned as is), or a TablisSource for "meshcat", "lcm" or "replay:PATH"."""
    if spec == "scripted":
        return spec
    if spec == "meshcat":
        from wbil.systems.meshcat_tablis_source import MeshcatTablisSource

        return MeshcatTablisSource(meshcat)
    if spec == "lcm":
        from wbil.systems.lcm_tablis_source import DEVICE_LCM_URL, LcmTablisSource, LcmTablisSourceParams

        return LcmTablisSource(LcmTablisSourceParams(lcm_url=lcm_url or DEVICE_LCM_URL))
    if spec.startswith("replay:"):
        from wbil.systems.replay_tablis_source import ReplayTablisSource

        return ReplayTablisSource(spec[len("replay:") :])
    raise ValueError(f"unknown operator '{spec}': scripted, meshcat, lcm or replay:PATH")


@app.command()
def teleop(
    task: str = typer.Option("trash_can", help=f"the task ({', '.join(TASKS)}), or a scenario name or YAML path"),
    operator: str = typer.Option("scripted", help="scripted | meshcat | lcm | replay:PATH"),
    seed: int | None = typer.Option(None, help="layout and demonstrator seed (default: the scenario's)"),
    duration: float | None = typer.Option(None, help="simulated seconds (scripted: its script's end + settle)"),
    meshcat: bool = typer.Option(False, "--meshcat", help="draw the run in Meshcat (prints its URL)"),
    html: str | None = typer.Option(None, help="write a static HTML replay of the run to this path"),
    lcm_url: str | None = typer.Option(None, help="LCM URL for --operator lcm (default: udpm multicast on this host)"),
    save_operator: str | None = typer.Option(None, help="save the operator stream to this .npz (for replay:PATH)"),
    no_camera: bool = typer.Option(False, "--no-camera", help="run without the head camera (faster)"),
    realtime_profile: bool = typer.Option(
        False,
        "--realtime-profile",
        help="the plant at 2 ms and the balance controller at 250 Hz (live operators: 1.4-1.6x faster, "
        "about real time on a 2-core machine; the docs' task figures use the scenario's settings)",
    ),
    episodes: int | None = typer.Option(
        None, help="scripted: run this many seeds (seed, seed + 1, ...; seed default 0) and report the success count"
    ),
    workers: int = typer.Option(1, help="with --episodes: parallel worker processes"),
    demonstrator: str | None = typer.Option(
        None, help="scripted operator: script | reactive (box_lift; default: the scenario's teleop.demonstrator)"
    ),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object with the results"),
):
    """Teleoperate a task through the paper's pipeline and report success and timing."""
    loaded = _LoadTaskScenario(task)
    _SetDemonstrator(loaded, demonstrator)
    if realtime_profile:
        try:
            loaded = RealTimeProfile(loaded)  # refused tasks fail here, before any run
        except ScenarioError as e:
            _Fail(str(e))
    if episodes is not None:
        if operator != "scripted" or meshcat or html or save_operator or duration is not None:
            _Fail(
                "--episodes runs the scripted demonstrator only "
                "(no --operator, --meshcat, --html, --save-operator, --duration)"
            )
        if episodes < 1 or workers < 1:
            _Fail("--episodes and --workers must be at least 1")
        _PrintResult(
            _TeleopEpisodes(
                task, loaded, episodes, seed or 0, workers, not no_camera, as_json, demonstrator, realtime_profile
            ),
            as_json,
        )
        return
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        _Fail(f"--duration must be a positive number of seconds, got {duration}")
    if no_camera:
        loaded.camera.enabled = False
    viewer = _MakeMeshcat(meshcat or operator == "meshcat", html)
    from wbil.diagrams.teleop import RunTeleop

    try:
        source = MakeOperatorSource(operator, meshcat=viewer, lcm_url=lcm_url)
    except (ValueError, OSError) as e:
        _Fail(str(e))
    recorder = {}

    def Extend(builder, parts):
        if save_operator:
            from wbil.systems.replay_tablis_source import OperatorStreamRecorder

            recorder["system"] = builder.AddNamedSystem("operator_recorder", OperatorStreamRecorder())
            builder.Connect(parts["operator"].GetOutputPort("operator_state"), recorder["system"].get_input_port())

    if isinstance(source, str) or duration is not None:
        run_duration = duration
    elif hasattr(source, "stream"):  # replay: to the end of the recorded stream
        run_duration = float(source.stream().t[-1]) + loaded.teleop.settle_s
    else:
        run_duration = loaded.duration_s
    try:
        result = RunTeleop(
            loaded,
            operator=source,
            seed=seed,
            duration=run_duration,
            meshcat=viewer,
            html_path=html,
            realtime=operator in ("meshcat", "lcm"),
            progress=not as_json,
            extend=Extend,
        )
    except ValueError as e:
        _Fail(f"{loaded.name}: {e}")
    if save_operator:
        recorder["system"].Save(save_operator)
        result["operator_stream"] = save_operator
    result.pop("hand_feedback_z_trace_N", None)
    result["realtime_profile"] = realtime_profile
    result["plant_time_step_s"] = loaded.plant.time_step
    result["wbc_rate_hz"] = loaded.controller.wbc_rate_hz
    _PrintResult(result, as_json)


@app.command()
def collect(
    task: str = typer.Option(..., help=f"the task ({', '.join(TASKS)}) or a task scenario name or YAML path"),
    episodes: int = typer.Option(..., help="number of demonstrations (seeds seed, seed + 1, ...)"),
    out: str = typer.Option(..., help="episode folder (created if missing)"),
    seed: int = typer.Option(0, help="first seed"),
    spread: int = typer.Option(
        0,
        help="pick the seeds among seed .. seed + SPREAD - 1 whose layouts fill the range, away from each "
        "other and from the folder's successful episodes (0: consecutive seeds)",
    ),
    workers: int = typer.Option(1, help="parallel worker processes"),
    ray_address: str | None = typer.Option(None, help="run on a Ray cluster instead (needs the ray extra)"),
    no_video: bool = typer.Option(False, "--no-video", help="skip the MP4 of each episode's camera stream"),
    policy: str | None = typer.Option(
        None,
        help="training run: record corrective episodes (DAgger) in which this policy drives "
        "and the scripted demonstrator's command is the label",
    ),
    demonstrator: str | None = typer.Option(
        None, help="scripted operator: script | reactive (box_lift; default: the scenario's teleop.demonstrator)"
    ),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object with the summary"),
):
    """Record scripted teleoperation demonstrations over randomized layouts (HDF5 + MP4 per episode).

    With --policy RUN the learned policy drives the robot and the demonstrator runs beside
    it: each episode holds the executed command and the demonstrator's label (DAgger);
    train on them with the demonstrations (wbil train --data DEMOS --data THIS)."""
    if episodes < 1 or workers < 1:
        _Fail("--episodes and --workers must be at least 1")
    loaded = _LoadTaskScenario(task)
    _SetDemonstrator(loaded, demonstrator)
    if not loaded.camera.enabled:
        _Fail(f"scenario '{loaded.name}': recording needs the head camera (camera.enabled: true)")
    from wbil.diagrams.collect import Collect
    from wbil.learning.checkpoint import CheckpointError

    try:
        summary = Collect(
            task,
            episodes,
            out,
            seed=seed,
            workers=workers,
            progress=not as_json,
            ray_address=ray_address,
            video=not no_video,
            policy=policy,
            demonstrator=demonstrator,
            spread=spread,
        )
    except (RuntimeError, ValueError, CheckpointError) as e:
        _Fail(str(e))
    if not as_json:
        summary = {k: v for k, v in summary.items() if k != "runs"}
    _PrintResult(summary, as_json)


@app.command()
def train(
    data: list[str] = typer.Option(  # noqa: B008 (typer reads its options from the defaults)
        ..., help="episode folder (wbil collect --out); repeat to train on several (demonstrations, DAgger rounds)"
    ),
    out: str = typer.Option(..., help="run folder for checkpoints, loss curves and plots"),
    autoencoder_data: list[str] | None = typer.Option(  # noqa: B008
        None,
        help="episode folder whose frames only the autoencoder trains on (e.g. a policy's runs, wbil eval "
        "--record, on seeds away from the test seeds; falls left out); repeat for several",
    ),
    budget: float | None = typer.Option(None, help="wall-clock budget in seconds (default: the config's)"),
    epochs: int | None = typer.Option(None, help="PB-LSTM epochs (default: the config's)"),
    seed: int = typer.Option(0, help="training seed"),
    state_hold: float | None = typer.Option(
        None, help="share of PB-LSTM training windows whose observations are held (default: the config's)"
    ),
    command_hold: float | None = typer.Option(
        None,
        help="share of the state-held training windows whose input commands are held too (default: the "
        "scenario's training.command_hold, else the config's)",
    ),
    command_hold_joints: str | None = typer.Option(
        None,
        help="joints whose input commands the command hold holds: all, hands, hands_and_stops (the "
        "fingers', and every joint's where the hold starts at a stop of the demonstrator) or "
        "hands_and_grasp_stops (as that, at the stops with the fingers closed only) (default: the "
        "scenario's training.command_hold_joints, else the config's)",
    ),
    free_run: float | None = typer.Option(
        None,
        help="share of training windows that feed the network's own predicted commands back "
        "as their input (default: the config's)",
    ),
    free_run_start: float | None = typer.Option(
        None,
        help="share of minibatches whose first window runs free from the sequence's first step "
        "(the reach from the start pose; default: the config's)",
    ),
    state_loss_weight: float | None = typer.Option(
        None, help="weight of the state part of the PB-LSTM loss, >= 0 (1: MSE over s and u; default: the config's)"
    ),
    onset_weight: float | None = typer.Option(
        None,
        help="extra loss weight w >= 0 of the first steps of the demonstrator's motion after each of its "
        "stops (each weighs 1 + w; 0: off; default: the scenario's training.onset_weight, else the config's)",
    ),
    onset_stops: str | None = typer.Option(
        None,
        help="the stops whose onsets --onset-weight weighs: all, grasp (the fingers closed) or body (the "
        "onsets that move no finger, not the close); default: the scenario's training.onset_stops, else the "
        "config's",
    ),
    onset_joints: str | None = typer.Option(
        None,
        help="the targets --onset-weight weighs at an onset step: all (state and command) or body (the body "
        "joints' commands, not the fingers' nor the state); default: the scenario's training.onset_joints, "
        "else the config's",
    ),
    residual_command: bool | None = typer.Option(
        None,
        "--residual-command/--absolute-command",
        help="the PB-LSTM's command output as a step from its input command (u_t+1 = u_t + f) or as the "
        "command itself (the paper's form); default: the config's (absolute)",
    ),
    encoder: str | None = typer.Option(
        None, help="autoencoder encoder: conv (linear code) or keypoints (spatial soft-argmax); default: the config's"
    ),
    layout_latent: float | None = typer.Option(
        None,
        help="weight of the autoencoder loss that ties two latent numbers to the object's place on the "
        "layout, >= 0 (0: off, the paper's autoencoder; default: the scenario's training.layout_latent_weight, "
        "else the config's)",
    ),
    layout_latent_target: str | None = typer.Option(
        None,
        help="what the layout supervision ties latent numbers to: place, or place_and_grasp_offset (cloth: "
        "also the tab's offset from the grasp point on each frame); default: the scenario's "
        "training.layout_latent_target, else the config's",
    ),
    grasp_clock: float | None = typer.Option(
        None,
        help="append to s, per hand, the time since its finger command closed, rising from -1 to 1 over "
        "this many seconds (learning/grasp_clock.py; 0: off, the paper's s; default: the scenario's "
        "training.grasp_clock_s, else the config's, off)",
    ),
    corrective_gain: float | None = typer.Option(
        None,
        help="corrective episodes: the share of the gap to the label a target closes per step, "
        "in (0, 1] (1: the label; default: the config's)",
    ),
    ensemble: int | None = typer.Option(
        None,
        help="PB-LSTMs trained from seeds seed, seed + 1, ... whose predictions the policy averages "
        "(default: the scenario's training.ensemble, else the config's)",
    ),
    select_members: int | None = typer.Option(
        None,
        help="keep this many of the ensemble's networks: the subset whose mean aims best in a free run on "
        "the demonstrations (0: keep all; default: the scenario's training.select_members, else the config's)",
    ),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object with the summary"),
):
    """Train the autoencoder and the PB-LSTM on the successful recorded demonstrations
    (and on the corrective episodes of wbil collect --policy that did not fall)."""
    from wbil.learning.config import TrainConfig
    from wbil.learning.episodes import EpisodeError
    from wbil.learning.train import Train

    config = TrainConfig(seed=seed)
    if budget is not None:
        config.time_budget_s = budget
    if epochs is not None:
        config.epochs = epochs
    if residual_command is not None:
        config.pblstm.residual_command = residual_command
    if encoder is not None:
        from wbil.learning.models import ENCODERS

        if encoder not in ENCODERS:
            _Fail(f"--encoder {encoder!r} is not one of {', '.join(ENCODERS)}")
        config.autoencoder.encoder = encoder
    # The shares (0..1) of the training windows: each option sets the TrainConfig field of its name.
    shares = {
        "state_hold": state_hold,
        "command_hold": command_hold,
        "free_run": free_run,
        "free_run_start": free_run_start,
    }
    for name, share in shares.items():
        if share is not None:
            if not 0.0 <= share <= 1.0:
                _Fail(f"--{name.replace('_', '-')} {share} is not within [0, 1]")
            setattr(config, name, share)
    # The loss weights (finite, >= 0) and the choices: (option, value, TrainConfig field).
    from wbil.learning.config import COMMAND_HOLD_JOINTS, LAYOUT_LATENT_TARGETS, ONSET_JOINTS, ONSET_STOPS

    weights = (
        ("onset-weight", onset_weight, "onset_weight"),
        ("state-loss-weight", state_loss_weight, "state_loss_weight"),
        ("layout-latent", layout_latent, "layout_latent_weight"),
        ("grasp-clock", grasp_clock, "grasp_clock_s"),
    )
    for option, weight, name in weights:
        if weight is not None:
            if not (weight >= 0.0 and math.isfinite(weight)):
                _Fail(f"--{option} {weight} must be a finite number >= 0")
            setattr(config, name, weight)
    choices = (
        ("command-hold-joints", command_hold_joints, "command_hold_joints", COMMAND_HOLD_JOINTS),
        ("onset-stops", onset_stops, "onset_stops", ONSET_STOPS),
        ("onset-joints", onset_joints, "onset_joints", ONSET_JOINTS),
        ("layout-latent-target", layout_latent_target, "layout_latent_target", LAYOUT_LATENT_TARGETS),
    )
    for option, choice, name, allowed in choices:
        if choice is not None:
            if choice not in allowed:
                _Fail(f"--{option} {choice!r} is not one of {', '.join(allowed)}")
            setattr(config, name, choice)
    if corrective_gain is not None:
        if not 0.0 < corrective_gain <= 1.0:
            _Fail(f"--corrective-gain {corrective_gain} is not within (0, 1]")
        config.corrective_gain = corrective_gain
    if ensemble is not None:
        if ensemble < 1:
            _Fail(f"--ensemble {ensemble} must be at least 1")
        config.ensemble = ensemble
    if select_members is not None:
        config.select_members = select_members
    # The task's training settings (scenario ``training``) where no option set them.
    settings, scenarios = TaskTrainingSettings(data)
    given = {
        "command_hold": command_hold,
        "command_hold_joints": command_hold_joints,
        "layout_latent_weight": layout_latent,
        "layout_latent_target": layout_latent_target,
        "onset_weight": onset_weight,
        "onset_stops": onset_stops,
        "onset_joints": onset_joints,
        "ensemble": ensemble,
        "select_members": select_members,
        "grasp_clock_s": grasp_clock,
    }
    for name, value in settings.items():
        if given[name] is None:
            setattr(config, name, value)
            if not as_json:
                typer.echo(f"{name.replace('_', ' ')} {value} (scenario {', '.join(scenarios)}: training.{name})")
    if config.command_hold_joints != "all" and config.command_hold == 0:
        typer.echo(
            f"warning: command hold joints {config.command_hold_joints} has no effect: the command hold is 0 "
            "(set --command-hold P)",
            err=True,
        )
    try:
        summary = Train(data, out, config, progress=not as_json, autoencoder_data=autoencoder_data or None)
    except (EpisodeError, ValueError, FileNotFoundError) as e:
        _Fail(str(e))
    _PrintResult(summary if as_json else {k: v for k, v in summary.items() if not isinstance(v, dict | list)}, as_json)


def TaskTrainingSettings(data_dirs: list[str]) -> tuple[dict, list[str]]:
    """The training settings of the scenarios the demonstrations in ``data_dirs`` were
    recorded with (scenario ``training``; their episodes' metadata), and those scenarios'
    names. A setting is returned only when every scenario sets it to the same value; a
    scenario that no longer loads contributes nothing."""
    from wbil.learning.episodes import EpisodeError, EpisodeSummary, ListEpisodes

    names = set()
    for directory in data_dirs:
        if not os.path.isdir(directory):
            continue
        for path in ListEpisodes(directory, strict=False):
            try:
                summary = EpisodeSummary(path)
                names.add(summary["scenario"] or summary["task"])
            except EpisodeError:
                continue  # training reports it
    values = {}
    for name in sorted(names):
        try:
            values[name] = LoadScenario(name).training
        except ScenarioError:
            values[name] = None
    settings = {}
    if values and all(v is not None for v in values.values()):
        for name in TRAINING_SETTINGS:
            chosen = {getattr(v, name) for v in values.values()}
            if len(chosen) == 1 and None not in chosen:
                settings[name] = chosen.pop()
    return settings, sorted(names)


# The TrainConfig fields a scenario's ``training`` block may set (TrainingConfig).
TRAINING_SETTINGS = (
    "command_hold",
    "command_hold_joints",
    "layout_latent_weight",
    "layout_latent_target",
    "onset_weight",
    "onset_stops",
    "onset_joints",
    "ensemble",
    "select_members",
    "grasp_clock_s",
)


def _TeleopWorker(job):
    from wbil.diagrams.teleop import RunTeleop

    task, seed, camera, demonstrator, realtime_profile = job
    try:
        scenario = LoadScenario(task)
        scenario.camera.enabled = scenario.camera.enabled and camera
        if demonstrator is not None:
            scenario.teleop.demonstrator = demonstrator
        if realtime_profile:
            scenario = RealTimeProfile(scenario)
        result = RunTeleop(scenario, seed=seed)
    except Exception as error:  # one failed run is reported, the others go on
        return {"seed": seed, "success": False, "fell": False, "error": f"{type(error).__name__}: {error}"}
    result.pop("hand_feedback_z_trace_N", None)
    return result


def _TeleopEpisodes(
    task: str,
    loaded,
    episodes: int,
    seed: int,
    workers: int,
    camera: bool,
    as_json: bool,
    demonstrator=None,
    realtime_profile: bool = False,
) -> dict:
    """Scripted teleoperation of ``episodes`` seeded layouts: the success count (issue 5's
    figure), falls, and each run's outcome, metrics, hand tracking and timing."""
    import time

    from wbil.diagrams.collect import RunSeeds

    start = time.perf_counter()
    jobs = [(task, seed + k, camera, demonstrator, realtime_profile) for k in range(episodes)]
    runs = sorted(RunSeeds(_TeleopWorker, jobs, workers, not as_json), key=lambda r: r["seed"])
    header = {
        "task": loaded.task,
        "operator": "scripted",
        "demonstrator": loaded.teleop.demonstrator,
        "camera": bool(loaded.camera.enabled and camera),
        "realtime_profile": realtime_profile,
    }
    result = _SeedsSummary(header, runs, seed, episodes, "hand_error_rms_m", as_json)
    result["wall_time_s"] = time.perf_counter() - start
    return result


def _SeedsSummary(header: dict, runs: list, seed: int, episodes: int, extra: str, as_json: bool) -> dict:
    """The report of runs over seeded layouts (wbil teleop --episodes, wbil eval): ``header``,
    the seeds, success count and rate, falls, errors, and (JSON only) each run's outcome,
    metrics, ``extra`` and real-time factor."""
    successes = sum(bool(r["success"]) for r in runs)
    result = {
        **header,
        "episodes": episodes,
        "seeds": [seed, seed + episodes - 1],
        "success_rate": successes / episodes,
        "successes": successes,
        "falls": sum(bool(r.get("fell")) for r in runs),
        "errors": [r for r in runs if "error" in r],
    }
    if as_json:
        keys = (
            "seed",
            "success",
            "fell",
            "fall_reason",
            "metrics",
            extra,
            "contacts",
            "hand_press",
            "real_time_factor",
        )
        result["runs"] = [{k: r.get(k) for k in keys} for r in runs]
    return result


def _EvalWorker(job):
    from wbil.diagrams.autonomy import RunAutonomy

    task, seed, run, baseline, data_dir, duration, record_dir = job
    try:
        scenario = LoadScenario(task)
        result = RunAutonomy(
            scenario, run, seed=seed, duration=duration, baseline=baseline, data_dir=data_dir, record_dir=record_dir
        )
    except Exception as error:  # one failed run is reported, the evaluation goes on
        return {"seed": seed, "success": False, "fell": False, "error": f"{type(error).__name__}: {error}"}
    return result


@app.command(name="eval")
def evaluate(
    task: str = typer.Option(..., help=f"the task ({', '.join(TASKS)}) or a task scenario name or YAML path"),
    policy: str | None = typer.Option(None, help="training run folder (wbil train --out)"),
    episodes: int = typer.Option(20, help="number of seeded layouts"),
    seed: int = typer.Option(1000, help="first seed (keep it away from the training seeds)"),
    baseline: str | None = typer.Option(None, help="replay: the mean demonstration played open loop"),
    data: str | None = typer.Option(None, help="the demonstrations (for --baseline replay)"),
    duration: float | None = typer.Option(None, help="simulated seconds per run (default: the scenario's)"),
    workers: int = typer.Option(1, help="parallel worker processes"),
    ray_address: str | None = typer.Option(None, help="run on a Ray cluster instead (needs the ray extra)"),
    record: str | None = typer.Option(None, help="record every run as an episode into this folder (for figures)"),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object with the results"),
):
    """Run the learned policy (or the replay baseline) on unseen seeded layouts; report the success rate."""
    loaded = _LoadTaskScenario(task)
    if baseline is None and policy is None:
        _Fail("give --policy RUN (or --baseline replay --data DIR)")
    if baseline not in (None, "replay"):
        _Fail(f"unknown baseline '{baseline}' (have: replay)")
    if baseline == "replay" and data is None:
        _Fail("--baseline replay needs --data DIR (the demonstrations)")
    if policy is not None and baseline is None:
        from wbil.learning.policy import LoadPolicy

        try:
            LoadPolicy(policy)  # a missing or mismatched checkpoint fails here, clearly
        except Exception as e:
            _Fail(f"{policy}: {e}")
    from wbil.diagrams.collect import RunSeeds

    duration = duration if duration is not None else (loaded.teleop.autonomy_duration_s or loaded.duration_s)
    if record is not None and not loaded.camera.enabled:
        _Fail("--record needs the head camera (camera.enabled: true)")
    jobs = [(task, seed + k, policy, baseline, data, duration, record) for k in range(episodes)]
    runs = sorted(RunSeeds(_EvalWorker, jobs, workers, not as_json, ray_address), key=lambda r: r["seed"])
    header = {"task": loaded.task, "controller": baseline or "policy", "policy": policy}
    _PrintResult(_SeedsSummary(header, runs, seed, episodes, "timing_ms", as_json), as_json)


@app.command()
def figures(
    demos: str = typer.Option(..., help="teleoperated episodes (wbil collect --out)"),
    rollouts: str = typer.Option(..., help="autonomous episodes (wbil eval --record)"),
    out: str = typer.Option("teleop_vs_learned.png", help="the figure (PNG)"),
):
    """The paper's comparison: finger angles and hand wrench z, teleoperated vs learned, aligned at task start."""
    from wbil.learning.figures import PlotTeleopVsLearned

    try:
        path = PlotTeleopVsLearned(demos, rollouts, out)
    except ValueError as e:
        _Fail(str(e))
    typer.echo(str(path))


@app.command()
def probe(
    policy: str = typer.Option(..., help="training run folder (wbil train --out)"),
    data: str = typer.Option(..., help="its demonstrations (wbil collect --out)"),
    stalls: bool = typer.Option(
        False, "--stalls", help="instead: does the policy start each next motion after a stop by itself"
    ),
    episodes: int | None = typer.Option(None, help="--stalls: probe the first N demonstrations (default: all)"),
    aim: bool = typer.Option(
        False, "--aim", help="instead: does the network's free-run reach follow the object's place (x, y)"
    ),
    readout: bool = typer.Option(
        False,
        "--readout",
        help="instead: the place the layout-supervised latent numbers read on --data's episodes (any outcome, "
        "e.g. a policy's runs), error per frame",
    ),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object with the results"),
):
    """How well the run's 12-number image latent carries the object's pose (x, y, yaw):
    leave-one-out RMS error of a linear probe on the demonstrations' frames, next to the
    spread of the truth (learning/probe.py). With --stalls: at each stop of the
    demonstrations, the observations frozen, does the policy start the next motion
    (learning/stall_probe.py). With --aim: generated from the demonstrations' own
    observations, does the networks' reach follow where the object is (slope 1) or go to
    the same place whatever the layout (slope 0) (learning/aim_probe.py). With --readout: the
    place the two layout-supervised numbers read at frames 20-70 of any episodes against
    their seeds' layouts (learning/probe.py ReadLayout)."""
    from wbil.learning.aim_probe import ProbeAim
    from wbil.learning.checkpoint import CheckpointError
    from wbil.learning.episodes import EpisodeError
    from wbil.learning.probe import ProbeLatent, ReadLayout
    from wbil.learning.stall_probe import ProbeRunStalls

    if episodes is not None and episodes < 1:
        _Fail(f"--episodes {episodes} must be at least 1")
    if stalls + aim + readout > 1:
        _Fail("--stalls, --aim and --readout are different probes: give one")
    try:
        if readout:
            result = ReadLayout(policy, data)
        elif stalls:
            result = ProbeRunStalls(policy, data, episodes)
        elif aim:
            result = ProbeAim(policy, data)
        else:
            result = ProbeLatent(policy, data)
    except (CheckpointError, EpisodeError, ValueError, FileNotFoundError) as e:
        _Fail(str(e))
    if as_json:
        _PrintResult(result, True)
        return
    if readout:
        typer.echo(f"{result['num_episodes']} episodes; the run's layout spread (std) {result['spread_cm']} cm")
        for row in result["frames"]:
            typer.echo(
                f"  frame {row['frame']} ({row['episodes']} episodes): read - true (x, y) rms {row['rms_cm']} cm, "
                f"mean {row['mean_cm']} cm, std {row['std_cm']} cm"
            )
        return
    if aim:
        typer.echo(
            f"{result['num_episodes']} demonstrations, {result['networks']} networks, reach judged at the "
            f"{result['reference']}"
        )
        for axis in "xy":
            r = result[axis]
            typer.echo(
                f"  {axis}: slope {r['slope']} (1 follows the layout, 0 ignores it), aim error RMS {r['rms_cm']} cm; "
                f"map LOO RMS {r['map_loo_rms_cm']} cm, layout spread {r['truth_std_cm']} cm"
            )
        for side, r in (result.get("hands") or {}).items():
            typer.echo(
                f"  {side} hand, network - demonstration (x, y, z): median {r['median_cm']} cm, "
                f"mean {r['mean_cm']} cm, rms {r['rms_cm']} cm"
            )
        return
    if stalls:
        typer.echo(
            f"{result['num_episodes']} demonstrations: the policy started {result['started']} of their "
            f"{result['stops']} stops' next motions with the observations frozen"
        )
        for row in result["per_stop"]:
            typer.echo(
                f"  episode {row['episode']} at {row['stop_t_s']} s, stop {row['stop_s']} s: "
                f"{'started after ' + str(row['delay_s']) + ' s' if row['delay_s'] is not None else 'stalled'}"
            )
        return
    typer.echo(f"{result['num_episodes']} demonstrations; object pose spread (std): {result['truth_std']}")
    for frame in result["frames"]:
        rms, explained = frame["loo_rms"], frame["explained"]
        typer.echo(f"frame at {frame['fraction']:.2f} of each: LOO RMS {rms}, explained {explained}")


@app.command()
def sweep(
    data: str = typer.Option(..., help="cloth demonstrations (wbil collect --out): the postures to render"),
    out: str = typer.Option(..., help="folder for the sweep's episodes (for wbil train --autoencoder-data)"),
    layouts: int = typer.Option(300, help="number of seeded layouts (seeds seed, seed + 1, ...)"),
    frames: int = typer.Option(20, help="frames rendered per layout"),
    seed: int = typer.Option(100000, help="the first layout's seed (keep clear of the evaluation seeds)"),
    posture_noise_deg: float = typer.Option(
        0.0, help="move the --noise-joints of each posture by up to this many degrees"
    ),
    noise_joints: str = typer.Option(
        "chest_head",
        help="what the posture noise moves: groups (chest_head, right_arm, left_arm) or joint names, by commas",
    ),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object with the summary"),
):
    """Render the cloth scene's head-camera image on many seeded layouts with the robot in
    postures from the demonstrations, the cloth draped, without running the robot
    (learning/layout_sweep.py): autoencoder-only training frames whose layouts the layout
    supervision knows from their seeds."""
    from wbil.learning.episodes import EpisodeError
    from wbil.learning.layout_sweep import NoiseJoints, SweepLayouts

    try:
        summary = SweepLayouts(
            data,
            out,
            layouts,
            frames,
            seed,
            posture_noise_deg,
            progress=not as_json,
            noise_joints=NoiseJoints(noise_joints),
        )
    except (EpisodeError, ScenarioError, ValueError, FileNotFoundError) as e:
        _Fail(str(e))
    summary.pop("episodes")
    _PrintResult(summary, as_json)


@app.command()
def bench(
    push: bool = typer.Option(False, "--push", help="also search the largest survived pelvis pushes (minutes)"),
    rtf: str | None = typer.Option(
        None, "--rtf", help="also split a scripted teleop run of this task into wall seconds per simulated second"
    ),
    as_json: bool = typer.Option(False, "--json", help="print one JSON object with the results"),
):
    """Time the components on realistic streams (keys <component>_<what>_ms_p50 / _p95)."""
    from wbil.diagrams.bench import BenchRealTimeBudget, RunBench

    if rtf is not None:
        try:
            budget_scenario = LoadScenario(rtf)
        except ScenarioError as e:
            _Fail(f"--rtf: {e}")
        if not budget_scenario.task or not budget_scenario.camera.enabled:
            _Fail(f"--rtf: scenario '{rtf}' needs a task and the head camera (the budget times a teleop run with it)")
    results = RunBench(push=push)
    if rtf is not None:
        results.update(BenchRealTimeBudget(rtf))
    _PrintResult(results, as_json)


@app.command()
def scenarios():
    """List the built-in scenarios."""
    for name in BuiltinScenarioNames():
        loaded = LoadScenario(name)
        typer.echo(f"{name:>12}  {loaded.description}")


def main():
    try:
        app()
    except KeyboardInterrupt:
        typer.echo("wbil: interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
