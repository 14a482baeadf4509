"""The paper's comparison figures: teleoperated vs learned motion, aligned at task start.

For each hand: the thumb, index and middle finger angles (the joint command), and the
hand's wrench z (the wrist sensor's force turned into the world frame by the measured
posture, the hand's own weight included), for every demonstration (thin) and every
autonomous rollout, all aligned at the task start: the first frame whose joint command
has moved (learning/train.py TrimIdleStart's rule).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from wbil.learning.config import TrainConfig
from wbil.learning.episodes import SENSOR_NAMES, Episode, ListEpisodes, LoadEpisode
from wbil.models.jaxon import FORCE_SENSORS, JOINT_NAMES, MakeControllerPlant, RobotJoints

FINGERS = ("THUMB_JOINT1", "INDEX_JOINT0", "MIDDLE_JOINT0")


def TaskStart(episode: Episode, threshold: float | None = None) -> float:
    """Time (s) of the first frame whose joint command moved by more than ``threshold`` rad."""
    threshold = TrainConfig().idle_threshold if threshold is None else threshold
    moved = np.max(np.abs(episode.q_command - episode.q_command[0]), axis=1) > threshold
    return float(episode.time[int(np.argmax(moved))]) if moved.any() else float(episode.time[0])


class _HandWrenchZ:
    """World-frame z force at each wrist sensor from an episode's measured joints."""

    def __init__(self):
        self._plant, self._model = MakeControllerPlant()
        self._joints = RobotJoints(self._plant, self._model)
        self._context = self._plant.CreateDefaultContext()
        self._bodies = {
            side: self._plant.GetJointByName(FORCE_SENSORS[f"{side}_wrist"][0], self._model).child_body()
            for side in ("right", "left")
        }

    def __call__(self, episode: Episode) -> dict[str, np.ndarray]:
        out = {side: np.empty(len(episode.time)) for side in self._bodies}
        for k, q_joints in enumerate(episode.q_measured):
            q = self._joints.SetJointPositions(self._joints.ResetPositions(), q_joints)
            self._plant.SetPositions(self._context, self._model, self._plant.GetPositionsFromArray(self._model, q))
            for side, body in self._bodies.items():
                R = body.EvalPoseInWorld(self._context).rotation().matrix()
                f = episode.wrench[k, SENSOR_NAMES.index(f"{side}_wrist"), :3]
                out[side][k] = (R @ f)[2]
        return out


def PlotTeleopVsLearned(demos_dir: str, rollouts_dir: str, out: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    demos = [LoadEpisode(p, images=False) for p in ListEpisodes(demos_dir, successful_only=True)]
    rollouts = [LoadEpisode(p, images=False) for p in ListEpisodes(rollouts_dir, successful_only=False)]
    if not demos or not rollouts:
        raise ValueError(f"need episodes in both {demos_dir} ({len(demos)}) and {rollouts_dir} ({len(rollouts)})")
    wrench_z = _HandWrenchZ()
    fig, axes = plt.subplots(4, 2, figsize=(12, 10), sharex=True)
    for group, episodes, style in (
        ("teleop", demos, dict(color="tab:blue", alpha=0.35, lw=0.8)),
        ("learned", rollouts, dict(color="tab:red", alpha=0.8, lw=1.4)),
    ):
        for n, episode in enumerate(episodes):
            t = episode.time - TaskStart(episode)
            forces = wrench_z(episode)
            label = group if n == 0 else None
            for col, (side, prefix) in enumerate((("right", "R_"), ("left", "L_"))):
                for row, finger in enumerate(FINGERS):
                    q = episode.q_command[:, JOINT_NAMES.index(prefix + finger)]
                    axes[row, col].plot(t, np.degrees(q), label=label, **style)
                    axes[row, col].set_ylabel(f"{prefix}{finger} (deg)")
                axes[3, col].plot(t, forces[side], label=label, **style)
                axes[3, col].set_ylabel(f"{side} hand wrench z (N)")
    for col in range(2):
        axes[3, col].set_xlabel("time from task start (s)")
    axes[0, 0].legend()
    fig.suptitle(f"teleoperated ({len(demos)}) vs learned ({len(rollouts)}), aligned at task start")
    fig.tight_layout()
    path = Path(out)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
