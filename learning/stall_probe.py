"""Does the policy start the next motion by itself? A probe of the stops of its demonstrations.

A scripted demonstrator stops between motions (the pedal held down, the foot over its
rest spot): its joint command is still for a while, then moves on. Teacher-forced, a
network can learn to copy that onset from its inputs, where it shows one step after it
starts (the demonstrator's own u_t, and the wrenches and image it changes), instead of
timing it from its memory. In closed loop its inputs only move when it moves, so such a
policy stays at the stop for ever (docs/learning.md, "The trash can's stalls").

The probe replays each demonstration through the policy (its own commands fed back,
as at run time) up to the first step of each stop, then freezes the observations
(image and wrenches) at that step and lets the policy run on. It counts the stop as
**started** when, within the stop's own length plus ``slack_s``, the policy's command
has moved from its pose at the stop by half of what the demonstration moved in the
``motion_s`` after its stop. A policy that copies the onset starts none; one that times
it starts them at about the demonstration's time.

    wbil probe --policy RUN --data DIR --stalls [--episodes N] [--json]
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from wbil.learning.config import TrainConfig
from wbil.learning.episodes import Episode, ListEpisodes, LoadEpisode


@dataclass
class Stop:
    """A stop of a demonstration: its command is still over steps [start, end), then moves."""

    start: int
    end: int


# A command step that moves no joint more than this (rad) is a still step.
STILL_RAD = 0.005


def FindStops(
    q_command: np.ndarray,
    period_s: float,
    min_stop_s: float = 0.3,
    still_rad: float = STILL_RAD,
    moved_rad: float = 0.01,
) -> list[Stop]:
    """The stops of a command sequence (T, joints): runs of at least ``min_stop_s`` in which
    no joint moves more than ``still_rad`` per step, each followed by a step that moves
    some joint more than ``still_rad`` and, within 0.5 s, by more than ``moved_rad`` in
    all (a motion, not a twitch). A sequence that never moves again after a run (its
    end) has no stop there."""
    q = np.asarray(q_command, dtype=float)
    speed = np.max(np.abs(np.diff(q, axis=0)), axis=1)  # (T - 1,): step k moves q[k] -> q[k + 1]
    still = speed <= still_rad
    min_steps = max(1, round(min_stop_s / period_s))
    look = max(1, round(0.5 / period_s))
    stops, k = [], 0
    while k < len(still):
        if not still[k]:
            k += 1
            continue
        run_start = k
        while k < len(still) and still[k]:
            k += 1
        # Steps run_start..k-1 are still; q[run_start] .. q[k] are the stop's poses.
        if k < len(still) and k - run_start >= min_steps:
            after = q[min(k + look, len(q) - 1)]
            if np.max(np.abs(after - q[k])) > moved_rad:
                stops.append(Stop(run_start, k))
    return stops


def _Replay(policy, episode: Episode, freeze: int, steps: int) -> np.ndarray:
    """The policy's commands (steps, joints) when it is fed the episode from its start with
    its own commands, the observations frozen from index ``freeze`` on."""
    policy.Reset(command=episode.q_command[0].astype(np.float64))
    out = []
    for t in range(steps):
        k = min(t, freeze, len(episode.time) - 1)
        out.append(policy.Step(episode.image[k], episode.wrench[k], episode.q_measured[k]))
    return np.asarray(out)


def ProbeStalls(
    policy,
    episodes: Iterable[Episode],
    slack_s: float = 1.0,
    motion_s: float = 0.5,
    train_config: TrainConfig | None = None,
) -> dict:
    """Runs the stall probe (module docstring) of ``policy`` (a learning.policy.Policy, or
    anything with its Reset(command) and Step(image, wrenches, q_measured)) on the
    demonstrations. Each starts where training starts it (TrimIdleStart). Returns the
    count of stops, how many the policy started, and per stop the episode, time, the
    demonstration's stop length and the policy's delay (s) past the stop's first step
    (None: not started)."""
    from wbil.learning.train import TrimIdleStart

    config = train_config or TrainConfig()
    rows = []
    for episode in episodes:
        episode = TrimIdleStart(episode, config)
        if len(episode.time) < 3:
            continue
        period = float(np.median(np.diff(episode.time)))
        q = episode.q_command.astype(np.float64)
        motion = max(1, round(motion_s / period))
        for stop in FindStops(q, period):
            length = stop.end - stop.start
            budget = length + max(1, round(slack_s / period))
            # Step i of the replay outputs the command for index i + 1; the stop's pose is
            # q[stop.start], and the observations freeze at that step.
            commands = _Replay(policy, episode, stop.start, stop.start + budget)
            at_stop = commands[stop.start - 1] if stop.start > 0 else q[0]
            demo_motion = np.abs(q[min(stop.end + motion, len(q) - 1)] - q[stop.end])
            joint = int(np.argmax(demo_motion))
            need = 0.5 * demo_motion[joint]
            target_sign = np.sign(q[min(stop.end + motion, len(q) - 1), joint] - q[stop.end, joint])
            moved = target_sign * (commands[stop.start :, joint] - at_stop[joint]) >= need
            started = int(np.argmax(moved)) if moved.any() else None
            rows.append(
                {
                    "episode": episode.episode_id,
                    "stop_t_s": round(float(episode.time[stop.start]), 2),
                    "stop_s": round(length * period, 2),
                    "delay_s": None if started is None else round((started + 1) * period, 2),
                    "joint": episode.joint_names[joint],
                }
            )
    return {
        "stops": len(rows),
        "started": sum(row["delay_s"] is not None for row in rows),
        "per_stop": rows,
    }


def ProbeRunStalls(
    run_dir: str | os.PathLike, data_dir: str | os.PathLike, episodes: int | None = None, **kwargs
) -> dict:
    """``ProbeStalls`` of the run's policy (fixed PB) on the first ``episodes`` successful
    demonstrations of ``data_dir`` (all: None)."""
    from wbil.learning.policy import LoadPolicy

    policy = LoadPolicy(run_dir)
    paths = ListEpisodes(data_dir)
    if episodes is not None:
        paths = paths[:episodes]
    if not paths:
        raise ValueError(f"no successful demonstrations in {data_dir}")
    result = ProbeStalls(policy, (LoadEpisode(p) for p in paths), **kwargs)  # one in memory at a time
    return {"run": str(run_dir), "data": str(data_dir), "num_episodes": len(paths), **result}
