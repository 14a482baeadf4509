"""How much of the task layout a trained autoencoder's 12 numbers keep: a linear probe.

The policy sees the scene only through the image latent. If the latent does not carry
where the object is, no amount of PB-LSTM training can put the hands on it. The probe
regresses each demonstration's object pose (x, y, yaw of the scenario's first object,
recomputed from the episode's scenario and seed as the station samples it) on the
latent of one frame of that demonstration, a ridge-regularized linear map with an
intercept, and reports the leave-one-out RMS error next to the spread of the truth.
An error close to the spread means the latent says nothing about the pose; zero means
it says all of it (linearly).

    wbil probe --policy RUN --data DIR [--json]
"""

from __future__ import annotations

import math
import os

import numpy as np
from wbil.learning.episodes import Episode

# Frames probed, as fractions of each (idle-start-trimmed) demonstration's length.
PROBE_FRACTIONS = (0.0, 1.0 / 3.0, 0.5)


def LeaveOneOutRms(features: np.ndarray, targets: np.ndarray, ridge: float = 1e-3) -> np.ndarray:
    """Leave-one-out RMS error, per target column, of ridge regression with an intercept.

    Args:
        features: (N, F).
        targets: (N, K).
        ridge: the ridge weight (the intercept is regularized too, lightly).
    """
    features, targets = np.asarray(features, dtype=float), np.asarray(targets, dtype=float)
    if len(features) != len(targets) or len(features) < 3:
        raise ValueError(f"the probe needs at least 3 samples with features and targets ({len(features)} given)")
    A = np.hstack([features, np.ones((len(features), 1))])
    errors = np.empty_like(targets)
    for i in range(len(A)):
        keep = np.arange(len(A)) != i
        weights = np.linalg.solve(A[keep].T @ A[keep] + ridge * np.eye(A.shape[1]), A[keep].T @ targets[keep])
        errors[i] = A[i] @ weights - targets[i]
    return np.sqrt(np.mean(errors**2, axis=0))


def ObjectPose(episode: Episode) -> np.ndarray:
    """(x, y, yaw) of the first object of the episode's scenario on the layout of its seed."""
    from pydrake.math import RollPitchYaw
    from wbil.diagrams.scenario import LoadScenario
    from wbil.diagrams.station import SampleObjectPoses

    scenario = LoadScenario(episode.metadata.scenario or episode.metadata.task)
    if not scenario.objects:
        raise ValueError(f"scenario {scenario.name!r} has no objects to probe for")
    X = SampleObjectPoses(scenario, episode.metadata.seed)[0]
    return np.array([X.translation()[0], X.translation()[1], RollPitchYaw(X.rotation()).yaw_angle()])


def GraspOffsets(episode: Episode) -> np.ndarray:
    """(T, 3) world offset (m) of the cloth's grasp tab from the grasping hand's grasp
    point (diagrams/grasp.py GRASP_POINT) at each frame of a cloth episode; NaN where it
    is not known.

    The episode holds no base pose, but the cloth task stands on both feet throughout: the
    hand's place comes from the measured joints by forward kinematics from the left foot,
    welded where it starts on the layout (TaskLayoutOf). The tab's place is where it lay
    when the hand caught it: the grasp point at the first grasp event plus the recorded
    offset there (``grasp_closed_offset_m``), since the draped tab is still until then and
    the layout's rest place is only the demonstrator's first aim (mm to 2 cm off). From
    the grasp to the release the tab is welded at the grasp point (offset 0); after the
    release, NaN. An episode whose hand never caught the tab gets the offset from the
    layout's rest place on every frame."""
    from pydrake.multibody.plant import MultibodyPlant
    from wbil.diagrams.grasp import GRASP_POINT
    from wbil.diagrams.scenario import LoadScenario
    from wbil.diagrams.station import MakeStation
    from wbil.diagrams.teleop import TaskLayoutOf
    from wbil.models.jaxon import END_EFFECTOR_FRAMES, JOINT_NAMES, AddJaxon

    name = episode.metadata.scenario or episode.metadata.task
    scenario = LoadScenario(name)
    cloth = [o for o in scenario.objects if o.kind == "cloth" and o.options.get("grasp_hand")]
    if not cloth:
        raise ValueError(f"scenario {scenario.name!r} has no cloth with a grasp hand: no grasp offset to supervise")
    if tuple(episode.joint_names) != tuple(JOINT_NAMES):
        raise ValueError("the grasp offset needs the whole-body joint order of the episode")
    _, info = MakeStation(scenario, seed=episode.metadata.seed)
    layout = TaskLayoutOf(info)
    plant = MultibodyPlant(0.0)
    robot = AddJaxon(plant)
    foot = plant.GetFrameByName(END_EFFECTOR_FRAMES["left_foot"], robot)
    plant.WeldFrames(plant.world_frame(), foot, layout.X_WEndEffector["left_foot"])
    plant.Finalize()
    context = plant.CreateDefaultContext()
    joints = [plant.GetJointByName(joint, robot) for joint in JOINT_NAMES]
    hand = plant.GetFrameByName(END_EFFECTOR_FRAMES[f"{cloth[0].options['grasp_hand']}_hand"], robot)

    def GraspPoint(q):
        for joint, value in zip(joints, q, strict=True):
            joint.set_angle(context, float(value))
        return hand.CalcPoseInWorld(context) @ GRASP_POINT

    points = np.array([GraspPoint(q) for q in np.asarray(episode.q_measured, dtype=float)])
    events = episode.metrics.get("grasp_events") or []
    grasps = [float(e[0]) for e in events if e[1] == "grasp"]
    offset_at_grasp = episode.metrics.get("grasp_closed_offset_m")
    if not grasps or offset_at_grasp is None:
        return layout.objects["cloth_grasp_tab"].translation() - points
    offsets = np.full(points.shape, np.nan)
    time = np.asarray(episode.time, dtype=float)
    grasp = min(int(np.searchsorted(time, grasps[0])), len(time) - 1)
    p_tab = points[grasp] + np.asarray(offset_at_grasp, dtype=float)
    offsets[:grasp] = p_tab - points[:grasp]
    releases = [float(e[0]) for e in events if e[1] == "release" and float(e[0]) >= grasps[0]]
    release = int(np.searchsorted(time, releases[0])) if releases else len(time)
    offsets[grasp:release] = 0.0
    return offsets


def ProbeLatent(run_dir: str | os.PathLike, data_dir: str | os.PathLike, fractions=PROBE_FRACTIONS) -> dict:
    """The probe of run ``run_dir``'s autoencoder on the training demonstrations of
    ``data_dir``. Returns {"num_episodes", "truth_std": {x_cm, y_cm, yaw_deg}, "frames":
    [{"fraction", "loo_rms": {...}, "explained": {...}}]}, where explained is
    1 - (rms / std)^2 (the leave-one-out R^2)."""
    from wbil.learning.checkpoint import LoadRun
    from wbil.learning.config import TrainConfig
    from wbil.learning.train import EncodeFrames, LoadTrainingEpisodes

    run = LoadRun(run_dir)
    episodes, _ = LoadTrainingEpisodes(data_dir, TrainConfig())
    truth = np.array([ObjectPose(e) for e in episodes])
    scale = np.array([100.0, 100.0, 180.0 / math.pi])
    keys = ("x_cm", "y_cm", "yaw_deg")
    std = truth.std(axis=0)
    result = {
        "num_episodes": len(episodes),
        "truth_std": dict(zip(keys, (std * scale).round(3).tolist(), strict=True)),
        "frames": [],
    }
    for fraction in fractions:
        frames = np.stack([e.image[min(len(e) - 1, int(fraction * len(e)))] for e in episodes])
        rms = LeaveOneOutRms(EncodeFrames(run.autoencoder, frames), truth)
        explained = 1.0 - (rms / np.maximum(std, 1e-12)) ** 2
        result["frames"].append(
            {
                "fraction": round(float(fraction), 3),
                "loo_rms": dict(zip(keys, (rms * scale).round(3).tolist(), strict=True)),
                "explained": dict(zip(keys, explained.round(3).tolist(), strict=True)),
            }
        )
    return result


# Frames (10 Hz samples from each episode's first) that ReadLayout reports: the arm down
# (20), the reach at the approach height (40-60) and the descent (70) of a cloth run.
READOUT_FRAMES = (20, 40, 50, 60, 70)


def ReadLayout(run_dir: str | os.PathLike, data_dir: str | os.PathLike, frames=READOUT_FRAMES) -> dict:
    """How well a run's layout-supervised latent numbers (TrainConfig.layout_latent_weight)
    read the object's place on the episodes of ``data_dir``, e.g. a policy's recorded runs
    on unseen layouts (``wbil eval --record``): at each of ``frames`` the place they read
    (the run's summary scaling, xy = mean + scale * latent) minus the place of the
    episode's seed, over every readable episode (any outcome) long enough for the frame.
    Returns {"num_episodes", "spread_cm" (the run's), "frames": [{"frame", "episodes",
    "rms_cm", "mean_cm", "std_cm"} (x, y)]}; ValueError for a run without the supervision."""
    import json
    from pathlib import Path

    from wbil.learning.checkpoint import LoadRun
    from wbil.learning.episodes import ListEpisodes, LoadEpisode
    from wbil.learning.train import LAYOUT_DIMS, EncodeFrames

    summary_path = Path(run_dir) / "train_summary.json"
    try:
        layout = json.loads(summary_path.read_text())["autoencoder"].get("layout_latent")
    except (OSError, ValueError, KeyError) as e:
        raise ValueError(f"{summary_path}: no training summary to read the layout scaling from ({e})") from None
    if not layout:
        raise ValueError(f"run {run_dir} was trained without the layout supervision (--layout-latent): nothing to read")
    mean, scale = np.array(layout["mean_m"]), np.array(layout["scale_m"])
    run = LoadRun(run_dir)
    errors = {frame: [] for frame in frames}
    paths = ListEpisodes(data_dir, successful_only=False)
    for path in paths:
        episode = LoadEpisode(path)
        true = ObjectPose(episode)[:LAYOUT_DIMS]
        kept = [frame for frame in frames if frame < len(episode)]
        if not kept:
            continue
        latent = EncodeFrames(run.autoencoder, episode.image[kept])[:, :LAYOUT_DIMS]
        for frame, value in zip(kept, latent, strict=True):
            errors[frame].append(100.0 * (mean + scale * value - true))
    rows = []
    for frame in frames:
        e = np.array(errors[frame]).reshape(-1, LAYOUT_DIMS)
        rows.append(
            {
                "frame": frame,
                "episodes": len(e),
                "rms_cm": np.sqrt((e**2).mean(axis=0)).round(2).tolist() if len(e) else None,
                "mean_cm": e.mean(axis=0).round(2).tolist() if len(e) else None,
                "std_cm": e.std(axis=0).round(2).tolist() if len(e) else None,
            }
        )
    return {"num_episodes": len(paths), "spread_cm": layout.get("spread_cm"), "frames": rows}
