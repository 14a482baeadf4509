"""`wbil collect`: scripted teleoperation over randomized layouts, each run recorded.

Each seed is one teleoperation run of the task (diagrams/teleop.py RunTeleop) with an
EpisodeRecorder in the diagram; the demonstrator presses the record trigger (Rb-2 +
Rb-3) around its demonstration, and after the run the recorder writes the episode
with the run's outcome (success, fall, task metrics) as one HDF5 file
(learning/episodes.py: a temporary name, renamed when complete), plus an MP4 of its
camera stream. Failed demonstrations are kept and marked (``success`` False);
training skips them by default.

Seeds run in worker processes (``workers``); each worker builds its own diagram.

Layouts are drawn per seed (diagrams/station.py SampleObjectPoses). By default the
seeds are consecutive, so the layouts are independent uniform draws, which leave gaps
and clusters in a few dozen. ``spread`` instead picks the seeds whose layouts fill the
range: from a pool of candidate seeds, each next seed is the one whose layout lies
farthest from every layout already chosen or already demonstrated successfully in the
folder (SpreadSeeds), so a second collection fills the first one's gaps.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from pathlib import Path

import numpy as np
from wbil.diagrams.scenario import LoadScenario, Scenario


def AddEpisodeRecorder(builder, parts, metadata, period: float = 0.1):
    """An EpisodeRecorder wired to the teleop diagram's ``parts`` (MakeTeleopDiagram ``extend``;
    ``parts["command"]``, if given, is the recorded joint command port instead of the HFPG's,
    ``parts["executed"]``, if given, the command the robot executed (a corrective episode:
    Episode.q_executed), and ``parts["tablis_interface"]`` may be any system whose output
    is a TablisCommand)."""
    from wbil.systems.episode_recorder import EpisodeRecorder, EpisodeRecorderParams

    station = parts["station"]
    if not station.HasOutputPort("head_camera_rgb_image"):
        raise ValueError("recording needs the head camera (scenario camera.enabled: true)")
    executed = parts.get("executed")
    params = EpisodeRecorderParams(period, record_executed=executed is not None)
    recorder = builder.AddNamedSystem("episode_recorder", EpisodeRecorder(params, metadata))
    if executed is not None:
        builder.Connect(executed, recorder.GetInputPort("q_executed"))
    builder.Connect(station.GetOutputPort("head_camera_rgb_image"), recorder.GetInputPort("head_camera_rgb_image"))
    for sensor in ("right_wrist", "left_wrist", "right_ankle", "left_ankle"):
        name = f"{sensor}_wrench_measured"
        builder.Connect(station.GetOutputPort(name), recorder.GetInputPort(name))
    builder.Connect(station.GetOutputPort("q_measured"), recorder.GetInputPort("q_measured"))
    command = parts.get("command") or parts["high_freq_pose_generator"].GetOutputPort("q_command")
    builder.Connect(command, recorder.GetInputPort("q_command"))
    builder.Connect(parts["foot_step_commander"].GetOutputPort("contact_mode"), recorder.GetInputPort("contact_mode"))
    interface = parts["tablis_interface"]
    record_port = interface.GetOutputPort("tablis_command") if interface.HasOutputPort("tablis_command") else None
    builder.Connect(record_port or interface.get_output_port(), recorder.GetInputPort("tablis_command"))
    return recorder


def WriteEpisodeVideo(episode_path: Path, fps: float = 10.0) -> Path | None:
    """An MP4 of the episode's camera stream next to its HDF5 file (None if OpenCV cannot encode)."""
    import cv2
    from wbil.learning.episodes import LoadEpisode

    episode = LoadEpisode(episode_path)
    frames = episode.image
    path = episode_path.with_suffix(".mp4")
    partial = path.with_name(f".{path.name}.partial.mp4")
    height, width = frames.shape[1:3]
    writer = cv2.VideoWriter(str(partial), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        return None
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    os.replace(partial, path)
    return path


def CollectOne(
    task: str, seed: int, out_dir: str, video: bool = True, policy: str | None = None, demonstrator: str | None = None
) -> dict:
    """One recorded scripted teleoperation of ``task`` (a scenario name or path) with ``seed``.

    With ``policy`` (a training run folder) the episode is corrective (DAgger): the
    learned policy drives the robot while the scripted demonstrator and the pose
    generators run beside it on the same robot, and the episode stores both the
    executed command (``q_executed``, the network's input) and the demonstrator's
    command (``q_command``, the label). The run lasts the scenario's
    ``teleop.autonomy_duration_s``, as an evaluation does. ``demonstrator`` overrides the
    scenario's ``teleop.demonstrator`` (script | reactive)."""
    from wbil.diagrams.teleop import RunTeleop
    from wbil.learning.episodes import EpisodeMetadata

    scenario = LoadScenario(task)
    if demonstrator is not None:
        scenario.teleop.demonstrator = demonstrator
    holder = {}
    operator = "scripted" if policy is None else "scripted+policy"

    def Extend(builder, parts):
        metadata = EpisodeMetadata(task=scenario.task, scenario=scenario.name, seed=seed, operator=operator)
        holder["recorder"] = AddEpisodeRecorder(builder, parts, metadata)

    def OnBuilt(diagram, teleop, simulator):
        metadata = EpisodeMetadata(
            task=scenario.task, scenario=scenario.name, seed=seed, operator=operator, style=teleop.style
        )
        holder["recorder"].SetMetadata(metadata)

    driver, duration = None, None
    if policy is not None:
        from wbil.diagrams.autonomy import AddLearnedPolicy

        def driver(builder, station, info):
            return AddLearnedPolicy(builder, station, info, policy).GetOutputPort("q_command")

        duration = scenario.teleop.autonomy_duration_s or scenario.duration_s

    start = time.perf_counter()
    result = RunTeleop(scenario, seed=seed, extend=Extend, on_built=OnBuilt, driver=driver, duration=duration)
    result.pop("hand_feedback_z_trace_N", None)
    outcome = {"success": result["success"], "fell": result["fell"], "metrics": _JsonSafe(result["metrics"])}
    paths = holder["recorder"].Finish(out_dir, outcome)
    videos = [str(v) for v in (WriteEpisodeVideo(p) for p in paths) if v is not None] if video else []
    return {
        "seed": seed,
        "success": result["success"],
        "fell": result["fell"],
        "episodes": [str(p) for p in paths],
        "videos": videos,
        "rejected": list(holder["recorder"].rejected),
        "real_time_factor": result["real_time_factor"],
        "wall_s": time.perf_counter() - start,
    }


def _JsonSafe(value):
    if isinstance(value, dict):
        return {k: _JsonSafe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_JsonSafe(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def _Worker(args):
    task, seed, out_dir, video, policy, demonstrator = args
    try:
        return CollectOne(task, seed, out_dir, video, policy, demonstrator)
    except Exception as error:  # a failed run is reported, the collection goes on
        return {
            "seed": seed,
            "success": False,
            "fell": False,
            "episodes": [],
            "error": f"{type(error).__name__}: {error}",
        }


def RunSeeds(function, jobs: list, workers: int = 1, progress: bool = True, ray_address: str | None = None):
    """Runs ``function(job)`` for every job, in ``workers`` processes (or on a Ray cluster at
    ``ray_address``), yielding results as they complete."""
    bar = None
    if progress:
        import sys

        from tqdm import tqdm

        bar = tqdm(total=len(jobs), unit="episode", file=sys.stderr)
    try:
        if ray_address:
            try:
                import ray
            except ImportError as error:
                raise RuntimeError("--ray-address needs Ray: pip install 'wbil[ray]'") from error
            ray.init(address=ray_address)
            remote = ray.remote(function)
            pending = [remote.remote(job) for job in jobs]
            while pending:
                done, pending = ray.wait(pending)
                for ref in done:
                    if bar is not None:
                        bar.update()
                    yield ray.get(ref)
        elif workers <= 1:
            for job in jobs:
                result = function(job)
                if bar is not None:
                    bar.update()
                yield result
        else:
            context = multiprocessing.get_context("spawn")
            with context.Pool(workers) as pool:
                for result in pool.imap_unordered(function, jobs):
                    if bar is not None:
                        bar.update()
                    yield result
    finally:
        if bar is not None:
            bar.close()


def _ObjectPoses(scenario: Scenario, seed: int) -> np.ndarray:
    """The seed's object poses as (x, y, z, yaw in degrees) per object."""
    from wbil.diagrams.station import SampleObjectPoses

    return np.array(
        [
            np.append(X.translation(), np.degrees(X.rotation().ToRollPitchYaw().yaw_angle()))
            for X in SampleObjectPoses(scenario, int(seed))
        ]
    )


def LayoutCoordinates(scenario: Scenario, layouts) -> np.ndarray:
    """Layouts as rows of the coordinates ``scenario`` randomizes: each object's x, y, z and
    yaw with a nonzero range, as the offset from its nominal divided by its range (-1..1
    spans the scenario's range). ``layouts``: (seed, layout scenario) pairs; a layout
    scenario must place the same kinds of objects (e.g. the same scene over another range)."""
    nominal = np.array([list(c.xyz) + [c.yaw_deg] for c in scenario.objects], dtype=float)
    ranges = np.array([list(c.xyz_range) + [c.yaw_range_deg] for c in scenario.objects], dtype=float)
    used = ranges > 0.0
    kinds = [c.kind for c in scenario.objects]
    rows = []
    for seed, source in layouts:
        if [c.kind for c in source.objects] != kinds:
            raise ValueError(
                f"layouts of scenario '{source.name}' (objects {[c.kind for c in source.objects]}) "
                f"cannot be compared with '{scenario.name}' ({kinds})"
            )
        rows.append((_ObjectPoses(source, seed) - nominal)[used] / ranges[used])
    return np.asarray(rows, dtype=float).reshape(len(rows), int(used.sum()))


def SpreadSeeds(scenario: Scenario, count: int, pool: range, covered=()) -> list[int]:
    """``count`` seeds from ``pool`` whose layouts fill the scenario's range: greedy
    farthest-point selection (each next seed's layout is the one farthest, in
    range-normalized coordinates, from the ``covered`` layouts, (seed, scenario) pairs,
    and from those picked; the first, with nothing covered, the one nearest nominal)."""
    pool = list(pool)
    if count > len(pool):
        raise ValueError(f"spread: {count} episodes need a pool of at least {count} seeds, got {len(pool)}")
    candidates = LayoutCoordinates(scenario, [(seed, scenario) for seed in pool])
    if candidates.shape[1] == 0:
        raise ValueError(f"spread: scenario '{scenario.name}' randomizes no object pose")
    covered = LayoutCoordinates(scenario, covered)
    if len(covered):
        nearest = np.min(np.linalg.norm(candidates[:, None] - covered[None], axis=2), axis=1)
        picked = []
    else:  # the first pick: the layout nearest nominal
        first = int(np.argmin(np.linalg.norm(candidates, axis=1)))
        nearest = np.linalg.norm(candidates - candidates[first], axis=1)
        picked, nearest[first] = [pool[first]], -np.inf
    while len(picked) < count:
        k = int(np.argmax(nearest))
        picked.append(pool[k])
        nearest = np.minimum(nearest, np.linalg.norm(candidates - candidates[k], axis=1))
        nearest[k] = -np.inf
    return picked


def CoveredLayouts(out: Path) -> list[tuple[int, Scenario]]:
    """The layouts, (seed, scenario) pairs, of the folder's successful episodes."""
    from wbil.learning.episodes import RebuildIndex

    if not out.is_dir():
        return []
    scenarios: dict[str, Scenario] = {}
    covered = []
    for e in RebuildIndex(out)["episodes"]:
        if e.get("success"):
            name = e.get("scenario") or e["task"]
            if name not in scenarios:
                scenarios[name] = LoadScenario(name)
            covered.append((int(e["seed"]), scenarios[name]))
    return covered


def Collect(
    task: str,
    episodes: int,
    out: str,
    seed: int = 0,
    workers: int = 1,
    progress: bool = True,
    ray_address: str | None = None,
    video: bool = True,
    policy: str | None = None,
    demonstrator: str | None = None,
    spread: int = 0,
) -> dict:
    """Records ``episodes`` scripted demonstrations of ``task`` with seeds ``seed``,
    ``seed + 1``, ... into ``out``; returns a summary. With ``policy`` (a training run)
    the episodes are corrective: the policy drives, the demonstrator labels (CollectOne).
    With ``spread`` N > 0 the seeds are the ``episodes`` of ``seed`` .. ``seed + N - 1``
    whose layouts fill the range around the folder's successful ones (SpreadSeeds)."""
    if spread < 0:
        raise ValueError(f"spread must be 0 (consecutive seeds) or a pool size, got {spread}")
    scenario = LoadScenario(task)  # fail early on a bad name
    seeds = list(range(seed, seed + episodes))
    if spread:
        seeds = SpreadSeeds(scenario, episodes, range(seed, seed + spread), CoveredLayouts(Path(out)))
    Path(out).mkdir(parents=True, exist_ok=True)
    if policy is not None:
        from wbil.learning.checkpoint import LoadRun

        LoadRun(Path(policy))  # fail early on a missing or mismatched run
    start = time.perf_counter()
    jobs = [(task, s, str(out), video, policy, demonstrator) for s in seeds]
    runs = sorted(RunSeeds(_Worker, jobs, workers, progress, ray_address), key=lambda r: r["seed"])
    from wbil.learning.episodes import RebuildIndex

    RebuildIndex(out)
    return {
        "task": task,
        "out": str(out),
        "policy": policy,
        "demonstrator": demonstrator or scenario.teleop.demonstrator,
        "episodes": episodes,
        "seeds": seeds,
        "successes": sum(bool(r["success"]) for r in runs),
        "failures": sum(not r["success"] for r in runs),
        "falls": sum(bool(r.get("fell")) for r in runs),
        "errors": [r for r in runs if "error" in r],
        "wall_time_s": time.perf_counter() - start,
        "runs": runs,
    }
