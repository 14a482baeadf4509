"""Synthetic demonstrations for testing and timing the learning stack without a simulation.

``MakeSyntheticEpisode`` draws a box-lift-like demonstration at 10 Hz: the arms
reach to a box (whose image position is randomized by the seed), the fingers
close, the knees straighten and the box rises, with the wrist sensors taking its
weight. Images are 128x96 renderings of a simple scene (wall, table, box, two
hands) with sensor noise, so the autoencoder has real structure to compress. The
demonstrator's ``style`` (``speed``, ``amplitude``) changes the trajectory the way
an operator's style would, which is what the parametric bias should pick up.

This is machinery test data, not a stand-in for recorded demonstrations.
"""

from __future__ import annotations

import math

import numpy as np
from wbil.learning.episodes import IMAGE_HEIGHT, IMAGE_WIDTH, Episode, EpisodeMetadata
from wbil.models.jaxon import JOINT_NAMES, ResetPosture

PERIOD = 0.1
_J = {name: i for i, name in enumerate(JOINT_NAMES)}
_GRASP_JOINTS = [f"{side}_{j}" for side in "RL" for j in ("INDEX_JOINT0", "INDEX_JOINT1", "MIDDLE_JOINT0")]
_THUMB_JOINTS = [f"{side}_THUMB_JOINT1" for side in "RL"]


def _Smooth(x: np.ndarray) -> np.ndarray:
    """Smoothstep from 0 (x <= 0) to 1 (x >= 1)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def SyntheticPhases(length: int, speed: float) -> dict[str, np.ndarray]:
    """Progress (0..1) of the reach, grasp and lift phases at each sample."""
    # A nominal demonstration takes 22 s; `speed` scales how fast the operator moves.
    tau = np.arange(length) * PERIOD * speed / 22.0
    return {
        "reach": _Smooth((tau - 0.05) / 0.3),
        "grasp": _Smooth((tau - 0.38) / 0.1),
        "lift": _Smooth((tau - 0.5) / 0.3),
    }


def _Render(phases, box_offset, amplitude, rng) -> np.ndarray:
    length = phases["reach"].shape[0]
    rows = np.arange(IMAGE_HEIGHT, dtype=np.float32)[:, None]
    cols = np.arange(IMAGE_WIDTH, dtype=np.float32)[None, :]
    # Static background: a lit wall fading down to a table top and the floor.
    background = np.empty((IMAGE_HEIGHT, IMAGE_WIDTH, 3), np.float32)
    background[:] = (170.0, 175.0, 185.0)
    background -= rows[..., None] * 0.4
    table = (rows >= 48) & (rows < 72) & (cols >= 10) & (cols < 118)
    background[table] = (120.0, 90.0, 60.0)
    background[rows[:, 0] >= 72] = (60.0, 60.0, 70.0)
    images = np.empty((length, IMAGE_HEIGHT, IMAGE_WIDTH, 3), np.uint8)
    box_x = 64.0 + box_offset
    for t in range(length):
        frame = background.copy()
        lift = phases["lift"][t]
        top = 34.0 - 22.0 * lift
        box = (rows >= top) & (rows < top + 18.0) & (np.abs(cols - box_x) < 16.0)
        frame[box] = (200.0, 140.0, 70.0)
        frame[box & (np.abs(cols - box_x) > 13.0)] = (150.0, 100.0, 50.0)  # handles
        for side in (-1.0, 1.0):
            start = np.array([IMAGE_HEIGHT + 8.0, 64.0 + side * 60.0])
            goal = np.array([top + 9.0, box_x + side * 17.0])
            reach = phases["reach"][t] * min(amplitude, 1.3)
            center = start + reach * (goal - start)
            radius = 9.0 - 2.0 * phases["grasp"][t]
            hand = (rows - center[0]) ** 2 + (cols - center[1]) ** 2 < radius**2
            frame[hand] = (210.0, 210.0, 215.0)
        frame += rng.normal(0.0, 3.0, frame.shape).astype(np.float32)
        images[t] = np.clip(frame, 0.0, 255.0).astype(np.uint8)
    return images


def MakeSyntheticEpisode(
    length: int = 250, seed: int = 0, style: dict | None = None, task: str = "box_lift", success: bool = True
) -> Episode:
    """A synthetic demonstration of ``length`` samples at 10 Hz.

    Args:
        length: number of samples T.
        seed: randomizes the box position, the load and the sensor noise.
        style: ``speed`` (phase rate, 1 nominal) and ``amplitude`` (reach and knee
            motion, 1 nominal).
        task: the task name stored in the metadata.
        success: the outcome stored in the episode.
    """
    style = {"speed": 1.0, "amplitude": 1.0, **(style or {})}
    rng = np.random.default_rng(seed)
    speed, amplitude = float(style["speed"]), float(style["amplitude"])
    phases = SyntheticPhases(length, speed)
    box_offset = rng.uniform(-10.0, 10.0)
    load = rng.uniform(120.0, 170.0)  # N, shared by the hands

    q0 = np.array([ResetPosture()[name] for name in JOINT_NAMES])
    q = np.tile(q0, (length, 1))
    reach, grasp, lift = phases["reach"], phases["grasp"], phases["lift"]
    for arm, sign in (("RARM", 1.0), ("LARM", -1.0)):
        q[:, _J[f"{arm}_JOINT1"]] -= amplitude * 0.9 * reach - 0.5 * lift  # shoulder pitch: forward, then up
        q[:, _J[f"{arm}_JOINT2"]] += sign * 0.002 * box_offset * reach
        q[:, _J[f"{arm}_JOINT4"]] += amplitude * 0.5 * reach
    crouch = amplitude * 0.35 * (reach - lift)
    for leg in ("RLEG", "LLEG"):
        q[:, _J[f"{leg}_JOINT2"]] -= crouch
        q[:, _J[f"{leg}_JOINT3"]] += 2.0 * crouch
        q[:, _J[f"{leg}_JOINT4"]] -= crouch
    q[:, _J["CHEST_JOINT1"]] += amplitude * 0.25 * (reach - 0.7 * lift)
    q[:, _J["HEAD_JOINT1"]] += 0.15 * reach - 0.25 * lift
    for name in _GRASP_JOINTS:
        q[:, _J[name]] += 1.2 * grasp
    for name in _THUMB_JOINTS:
        q[:, _J[name]] += 0.8 * grasp
    q_command = q.astype(np.float32)
    # The joints follow their command with a lag, plus encoder noise.
    q_measured = np.empty_like(q_command)
    q_measured[0] = q_command[0]
    for t in range(1, length):
        q_measured[t] = q_measured[t - 1] + 0.6 * (q_command[t - 1] - q_measured[t - 1])
    q_measured += rng.normal(0.0, 1e-3, q_measured.shape).astype(np.float32)

    wrench = np.zeros((length, 4, 6), np.float32)
    carried = load * lift * grasp
    sway = 5.0 * np.sin(2.0 * math.pi * 0.7 * np.arange(length) * PERIOD + rng.uniform(0, 6.0))
    for k, sign in ((0, 1.0), (1, -1.0)):  # wrists: the box's weight, and a twisting moment
        wrench[:, k, 2] = -0.5 * carried
        wrench[:, k, 0] = 0.1 * carried * sign
        wrench[:, k, 3] = 0.02 * carried * sign
    for k, sign in ((2, 1.0), (3, -1.0)):  # ankles: half the robot's weight, the load, the sway
        wrench[:, k, 2] = 584.0 + 0.5 * carried + sign * sway
        wrench[:, k, 4] = 30.0 * amplitude * reach + 0.05 * carried
    wrench += rng.normal(0.0, 1.5, wrench.shape).astype(np.float32)

    return Episode(
        time=np.arange(length) * PERIOD,
        image=_Render(phases, box_offset, amplitude, rng),
        wrench=wrench,
        q_measured=q_measured,
        q_command=q_command,
        contact_mode=np.zeros(length, np.int8),
        metadata=EpisodeMetadata(task=task, scenario="synthetic", seed=seed, operator="synthetic", style=style),
        success=success,
        fell=False,
        metrics={"box_height": float(0.3 * lift[-1])},
    )


def WriteSyntheticDataset(
    directory, num_episodes: int = 45, length: int = 250, styles: list[dict] | None = None, seed: int = 0
) -> list:
    """Writes ``num_episodes`` synthetic demonstrations into ``directory``, cycling through
    ``styles`` (default: two operators, slow-small and fast-large), lengths varying by
    +-10 %. Returns the paths."""
    from wbil.learning.episodes import WriteEpisode

    styles = styles or [{"speed": 0.8, "amplitude": 0.8}, {"speed": 1.2, "amplitude": 1.2}]
    rng = np.random.default_rng(seed)
    paths = []
    for k in range(num_episodes):
        n = int(length * rng.uniform(0.9, 1.1))
        paths.append(WriteEpisode(directory, MakeSyntheticEpisode(n, seed=seed + k, style=styles[k % len(styles)])))
    return paths
