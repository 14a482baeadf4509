"""Training: the image autoencoder, then the PB-LSTM over all successful demonstrations.

``Train(data_dir, out_dir, config)`` runs the paper's two stages ("Teaching and
Learning"):

1. the autoencoder learns to compress every recorded 128x96 frame to 12 numbers
   (optionally, ``config.layout_latent_weight``, with two of them tied to the object's
   place on the layout: a training signal from the scenario, LayoutTargets);
2. every frame is encoded, s_t = (latent, scaled wrenches) and u_t = q_command
   are z-scored (a corrective episode of ``wbil collect --policy``, where a policy
   drove the robot, feeds its executed command q_executed as the input u_t and the
   demonstrator's q_command as the target u_{t+1}: DAgger), and the PB-LSTM
   learns (s_{t+1}, u_{t+1}) = h(s_t, u_t, p_k) with Adam on the MSE of the
   next-step prediction (teacher forcing, truncated BPTT with the LSTM state
   carried across windows), each demonstration k with its own parametric bias
   p_k, initialized to 0 and learned with the weights. With ``config.ensemble`` > 1
   several PB-LSTMs learn the same sequences from different seeds, in parallel
   processes (TrainEnsemble, learning/train_member.py); the policy averages them.
   With ``config.select_members`` the run keeps the subset of them whose mean aims best
   in a free run on the demonstrations (learning/member_selection.py).

The run folder gets ``autoencoder.pt``, ``pblstm.pt``, ``train_summary.json`` and
the figures ``loss_curves.png``, ``reconstructions.png``, ``open_loop.png`` and
``pb.png``.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm.auto import tqdm
from wbil.learning.checkpoint import Run, SaveRun
from wbil.learning.config import (
    AT_STOP,
    COMMAND,
    COMMAND_HOLD_AT_STOPS,
    COMMAND_HOLD_JOINTS,
    COMMAND_INPUT,
    DEMO_INDEX,
    MASK,
    ONSET_JOINTS,
    ONSET_STOPS,
    STATE,
    SUMMARY_FILE,
    TARGET_WEIGHT,
    PBLSTMConfig,
    TrainConfig,
)
from wbil.learning.episodes import SENSOR_NAMES, Episode, EpisodeError, ListEpisodes, LoadEpisode
from wbil.learning.grasp_clock import ClockSeries, ClockThresholds
from wbil.learning.models import PBLSTM, AutoEncoder, ImagesToTensor, LayerStructure, Normalizer, WrenchFeatures
from wbil.learning.stall_probe import STILL_RAD, FindStops
from wbil.models.jaxon import BODY_JOINT_NAMES, HAND_JOINT_NAMES, JOINT_NAMES


@dataclass
class ClockHold:
    """The grasp clock (learning/grasp_clock.py) as the last ``len(open_value)`` numbers of
    the normalized s: per hand its normalized value while open (-1), its rise per step and
    its top (1). The state hold does not hold the clock with the observations: at run
    time it runs from the policy's own commands whatever the observations do. Held
    with them it would also tell the network which windows are held (a frozen clock),
    and a network trained so pulled with a frozen clock and waited with a running one.
    Where the finger commands are held too (the command hold), the clock is the one of
    the held commands: it keeps rising from its value at the hold's onset where that
    hand was closed there, and stays at its onset value (open) where it was not."""

    open_value: torch.Tensor
    step: torch.Tensor
    top: torch.Tensor

    @staticmethod
    def For(grasp_clock: dict, state_normalizer: Normalizer) -> ClockHold:
        count = len(grasp_clock["thresholds"])
        mean = torch.as_tensor(state_normalizer.mean[-count:], dtype=torch.float32)
        std = torch.as_tensor(state_normalizer.std[-count:], dtype=torch.float32)
        rise = 2.0 * grasp_clock["period_s"] / grasp_clock["horizon_s"]
        return ClockHold((-1.0 - mean) / std, rise / std, (1.0 - mean) / std)

    def Held(self, recorded: torch.Tensor, onset: torch.Tensor, fingers_held: torch.Tensor) -> torch.Tensor:
        """The clock inputs (count, L, k) of state-held windows: ``recorded`` (the
        sequences' own clock), except in the windows ``fingers_held`` after their hold's
        ``onset`` step (count,), where it is the held finger commands' clock."""
        length = recorded.shape[1]
        steps = torch.arange(length)
        at_onset = torch.gather(recorded, 1, onset[:, None, None].expand(-1, 1, recorded.shape[2]))  # (count, 1, k)
        closed = at_onset > self.open_value + 1e-4
        since = (steps[None, :] - onset[:, None]).clamp(min=0)[:, :, None].float()
        rising = torch.minimum(at_onset + since * self.step, self.top)
        held = torch.where(closed, rising, at_onset)
        after = fingers_held[:, None] & (steps[None, :] > onset[:, None])
        return torch.where(after[:, :, None], held, recorded)


@dataclass
class Sequences:
    """Normalized training sequences, padded to one length (lerobot-style batch keys)."""

    # (K, T_max, state_dim), (K, T_max, command_dim), (K, T_max) float32 (1 = real step).
    state: torch.Tensor
    command: torch.Tensor
    mask: torch.Tensor
    lengths: list[int]
    # (K, T_max, command_dim): the input u_t, where some sequences' inputs differ from
    # their targets (corrective episodes); None: the inputs are ``command``.
    command_input: torch.Tensor | None = None
    # (K, T_max) bool: True at the steps of a stop of the demonstrator (StopSteps); None:
    # not known.
    at_stop: torch.Tensor | None = None
    # (K, T_max) float32: the loss weight of each step as a target (OnsetWeights); None:
    # every step weighs 1.
    target_weight: torch.Tensor | None = None
    # The grasp clock's place in s and its normalized values (ClockHold); None: no clock.
    clock: ClockHold | None = None

    def Batch(self, demo_index: torch.Tensor, start: int, stop: int) -> dict[str, torch.Tensor]:
        batch = {
            STATE: self.state[demo_index, start:stop],
            COMMAND: self.command[demo_index, start:stop],
            MASK: self.mask[demo_index, start:stop],
            DEMO_INDEX: demo_index,
        }
        if self.command_input is not None:
            batch[COMMAND_INPUT] = self.command_input[demo_index, start:stop]
        if self.at_stop is not None:
            batch[AT_STOP] = self.at_stop[demo_index, start:stop]
        if self.target_weight is not None:
            batch[TARGET_WEIGHT] = self.target_weight[demo_index, start:stop]
        return batch


def _Deadline(seconds: float | None) -> float:
    return math.inf if seconds is None else time.monotonic() + seconds


def TrimIdleStart(episode: Episode, config: TrainConfig) -> Episode:
    """The episode from ``idle_keep`` frames before its joint command first moves (TrainConfig)."""
    moved = np.max(np.abs(episode.q_command - episode.q_command[0]), axis=1) > config.idle_threshold
    if not moved.any():
        return episode
    start = max(int(np.argmax(moved)) - config.idle_keep, 0)
    if start == 0 or len(episode.time) - start < 2:
        return episode
    arrays = ("time", "image", "wrench", "q_measured", "q_command", "contact_mode")
    if episode.q_executed is not None:
        arrays += ("q_executed",)
    return dataclasses.replace(episode, **{name: getattr(episode, name)[start:] for name in arrays})


def _DataDirs(data_dir) -> list[Path]:
    if isinstance(data_dir, str | os.PathLike):
        return [Path(data_dir)]
    dirs = [Path(d) for d in data_dir]
    if not dirs:
        raise ValueError("no episode folder given")
    return dirs


def _ReadEpisodes(dirs: list[Path], config: TrainConfig, keep) -> list[tuple[Episode, tuple[str, str]]]:
    """The episodes of ``dirs`` whose header (loaded without images) passes ``keep``, each
    loaded with its images, with its (folder name, file name); an unreadable file raises
    EpisodeError unless ``config.skip_invalid_episodes``, which skips it."""
    kept = []
    for directory in dirs:
        for path in ListEpisodes(directory, successful_only=False, strict=not config.skip_invalid_episodes):
            try:
                if keep(LoadEpisode(path, images=False)):
                    kept.append((LoadEpisode(path), (directory.name, path.name)))
            except EpisodeError:
                if not config.skip_invalid_episodes:
                    raise
    return kept


def LoadTrainingEpisodes(data_dir, config: TrainConfig) -> tuple[list[Episode], list[str]]:
    """The training episodes of ``data_dir`` (a folder or a list of folders) and their
    names (file names for one folder, "folder/file" for several).

    Trained on: every successful demonstration, and every corrective episode
    (Episode.corrective) in which the robot did not fall, successful or not: its label
    is the demonstrator's, and the states a failing policy reached are the ones it must
    learn to recover from. A fall ends the demonstrator's meaning."""
    dirs = _DataDirs(data_dir)
    kept = _ReadEpisodes(dirs, config, lambda e: e.success or (e.corrective and not e.fell))
    episodes = [TrimIdleStart(e, config) if config.trim_idle_start else e for e, _ in kept]
    names = [name if len(dirs) == 1 else f"{folder}/{name}" for _, (folder, name) in kept]
    if not episodes:
        raise ValueError(f"no successful episodes in {', '.join(str(d) for d in dirs)}")
    return episodes, names


def LoadAutoEncoderEpisodes(data_dir, config: TrainConfig) -> tuple[list[Episode], list[str]]:
    """The episodes of ``data_dir`` (a folder or a list of folders) that only the
    autoencoder trains on (``Train(..., autoencoder_data=)``): every readable episode in
    which the robot did not fall, whatever its outcome or operator, e.g. the recorded
    runs of a policy on seeded layouts (``wbil eval --record``). Their images show the
    scene as the policy's own motions leave it, and the layout supervision knows their
    layout from the seed. Returns them with their names, "folder/file"."""
    dirs = _DataDirs(data_dir)
    kept = _ReadEpisodes(dirs, config, lambda e: not e.fell)
    episodes = [e for e, _ in kept]
    names = [f"{folder}/{name}" for _, (folder, name) in kept]
    if not episodes:
        raise ValueError(f"no episodes without a fall in {', '.join(str(d) for d in dirs)} (autoencoder data)")
    return episodes, names


def TrainAutoEncoder(
    frames: np.ndarray,
    config: TrainConfig,
    validation_frames: np.ndarray | None = None,
    time_budget_s: float | None = None,
    progress: bool = True,
    indices: np.ndarray | None = None,
    layout: np.ndarray | None = None,
) -> tuple[AutoEncoder, dict]:
    """Trains an AutoEncoder on (N, 96, 128, 3) uint8 ``frames`` (only those at ``indices``
    if given) with Adam on the pixel MSE.

    With ``layout`` ((N, D) targets of each frame, LayoutTargets; D =
    LayoutTargetDims(config.layout_latent_target)) and ``config.layout_latent_weight`` >
    0, the loss adds that weight times the MSE of the first D latent numbers against
    them, over the targets that are finite (NaN: not known, unsupervised).
    Each epoch draws ``config.autoencoder_frames_per_epoch`` frames at random (0: all).
    Returns the model (eval mode) and {"train_loss", "validation_loss" (pixel MSE per
    epoch), "epochs", "seconds"} (and "layout_loss", the layout term's unweighted MSE per
    epoch, when supervised).
    """
    start = time.monotonic()
    deadline = _Deadline(time_budget_s)
    generator = torch.Generator().manual_seed(config.seed)
    model = AutoEncoder(config.autoencoder)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.autoencoder_lr)
    frames_tensor = torch.from_numpy(np.ascontiguousarray(frames))
    pool = torch.as_tensor(np.arange(len(frames)) if indices is None else np.asarray(indices), dtype=torch.long)
    per_epoch = min(config.autoencoder_frames_per_epoch or len(pool), len(pool))
    supervised = layout is not None and config.layout_latent_weight > 0
    dims = LayoutTargetDims(config.layout_latent_target)
    if supervised and layout.shape != (len(frames), dims):
        raise ValueError(f"layout targets of shape {layout.shape}, expected ({len(frames)}, {dims})")
    if supervised:
        known = torch.as_tensor(np.isfinite(layout))
        layout_tensor = torch.nan_to_num(torch.as_tensor(layout, dtype=torch.float32))
    history = {"train_loss": [], "validation_loss": [], "epochs": 0}
    if supervised:
        history["layout_loss"] = []
    bar = tqdm(range(config.autoencoder_epochs), desc="autoencoder", disable=not progress, unit="epoch")
    for _ in bar:
        model.train()
        order = pool[torch.randperm(len(pool), generator=generator)[:per_epoch]]
        total, layout_total, count = 0.0, 0.0, 0
        for i in range(0, per_epoch, config.autoencoder_batch):
            batch = order[i : i + config.autoencoder_batch]
            images = ImagesToTensor(frames_tensor[batch])
            reconstruction, latent = model(images)
            pixel_loss = torch.nn.functional.mse_loss(reconstruction, images)
            loss = pixel_loss
            if supervised:
                mask = known[batch]
                squared = (latent[:, :dims] - layout_tensor[batch]) ** 2 * mask
                layout_loss = squared.sum() / mask.sum().clamp(min=1)
                loss = loss + config.layout_latent_weight * layout_loss
                layout_total += layout_loss.item() * len(images)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += pixel_loss.item() * len(images)
            count += len(images)
            if time.monotonic() > deadline:
                break
        history["train_loss"].append(total / count)
        if supervised:
            history["layout_loss"].append(layout_total / count)
        history["epochs"] += 1
        if validation_frames is not None and len(validation_frames):
            history["validation_loss"].append(ReconstructionLoss(model, validation_frames))
        bar.set_postfix(loss=f"{history['train_loss'][-1]:.5f}")
        if time.monotonic() > deadline:
            break
    model.eval()
    history["seconds"] = time.monotonic() - start
    return model, history


# Latent numbers that the layout supervision ties to the object's place (x, y).
LAYOUT_DIMS = 2
# Largest standardized layout target: the conv latent is a tanh, bounded by 1.
_LAYOUT_CLIP = 0.95
# The grasp offset's length scale (m, TrainConfig.layout_latent_target
# "place_and_grasp_offset"): its supervised numbers are 0.95 tanh(d / L) per axis of the
# tab's offset d from the grasp point, fine where the hand closes (1 cm: 0.095, 3 cm:
# 0.28) and saturating on the way there (20 cm: 0.92).
GRASP_OFFSET_SCALE_M = 0.10


def LayoutTargetDims(target: str) -> int:
    """How many latent numbers a layout target supervises (TrainConfig.layout_latent_target)."""
    from wbil.learning.config import LAYOUT_LATENT_TARGETS

    if target not in LAYOUT_LATENT_TARGETS:
        raise ValueError(f"layout_latent_target {target!r} is not one of {', '.join(LAYOUT_LATENT_TARGETS)}")
    return LAYOUT_DIMS + (3 if target == "place_and_grasp_offset" else 0)


def LayoutTargets(
    episodes: list[Episode], target: str = "place", scaling_from: int | None = None
) -> tuple[list[np.ndarray], dict]:
    """The layout supervision's targets (TrainConfig.layout_latent_weight): per episode,
    each frame's (x, y) of the first object of its scenario on its seed's layout
    (probe.ObjectPose), standardized over these episodes to (xy - mean) / (2 std) and
    clipped to +-0.95. With ``target`` "place_and_grasp_offset" three more numbers per
    frame: 0.95 tanh(d / GRASP_OFFSET_SCALE_M) of the cloth tab's offset d from the hand's
    grasp point (probe.GraspOffsets; NaN where not known, unsupervised). Returns the
    per-episode (T, LayoutTargetDims(target)) targets and {"target", "mean_m", "scale_m"}
    (xy = mean + scale * target) plus "grasp_offset_scale_m" with the offset. The mean and
    std come from the first ``scaling_from`` episodes (default: all), e.g. the
    demonstrations ahead of autoencoder-only episodes."""
    from wbil.learning.probe import GraspOffsets, ObjectPose

    dims = LayoutTargetDims(target)
    if len(episodes) < 2:
        raise ValueError("the layout supervision needs at least 2 episodes")
    places, offsets = [], []
    for episode in episodes:
        try:
            places.append(ObjectPose(episode)[:LAYOUT_DIMS])
            if dims > LAYOUT_DIMS:
                offsets.append(GraspOffsets(episode))
        except (ValueError, KeyError, FileNotFoundError) as e:
            raise ValueError(
                f"the layout supervision needs each episode's scenario and its objects: "
                f"episode of seed {episode.metadata.seed} ({episode.metadata.scenario or episode.metadata.task!r}): {e}"
            ) from e
    places = np.array(places)
    fit = places[: len(places) if scaling_from is None else scaling_from]
    if len(fit) < 2:
        raise ValueError("the layout supervision's scaling needs at least 2 episodes")
    mean = fit.mean(axis=0)
    scale = 2.0 * np.maximum(fit.std(axis=0), 1e-3)  # a layout that does not vary: targets 0
    targets = np.clip((places - mean) / scale, -_LAYOUT_CLIP, _LAYOUT_CLIP).astype(np.float32)
    per_episode = [np.tile(t, (len(e), 1)) for e, t in zip(episodes, targets, strict=True)]
    scaling = {"target": target, "mean_m": mean.tolist(), "scale_m": scale.tolist()}
    if dims > LAYOUT_DIMS:
        per_episode = [
            np.hstack([t, _LAYOUT_CLIP * np.tanh(d / GRASP_OFFSET_SCALE_M)]).astype(np.float32)
            for t, d in zip(per_episode, offsets, strict=True)
        ]
        scaling["grasp_offset_scale_m"] = GRASP_OFFSET_SCALE_M
    return per_episode, scaling


def GraspOffsetFromLatent(values: np.ndarray) -> np.ndarray:
    """The grasp offset (m) that supervised latent numbers stand for (LayoutTargets' inverse)."""
    ratio = np.clip(np.asarray(values, dtype=float) / _LAYOUT_CLIP, -0.999, 0.999)
    return GRASP_OFFSET_SCALE_M * np.arctanh(ratio)


@torch.no_grad()
def ReconstructionLoss(model: AutoEncoder, frames: np.ndarray, batch: int = 256) -> float:
    """Mean pixel MSE of ``model`` on (N, H, W, 3) uint8 ``frames``."""
    model.eval()
    total = 0.0
    for i in range(0, len(frames), batch):
        images = ImagesToTensor(frames[i : i + batch])
        total += torch.nn.functional.mse_loss(model(images)[0], images, reduction="sum").item()
    return total / (len(frames) * np.prod(frames.shape[1:]))


@torch.no_grad()
def EncodeFrames(model: AutoEncoder, frames: np.ndarray, batch: int = 256) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, latent_dim) float32 latents."""
    model.eval()
    out = [model.Encode(ImagesToTensor(frames[i : i + batch])) for i in range(0, len(frames), batch)]
    return torch.cat(out).numpy()


def StatesAndCommands(
    episodes: list[Episode], latents: list[np.ndarray], config: TrainConfig
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Raw s_t = (latent, scaled wrenches) and u_t = q_command of every episode."""
    states = [
        np.concatenate([z, WrenchFeatures(e.wrench, config.force_scale, config.torque_scale)], axis=1)
        for e, z in zip(episodes, latents, strict=True)
    ]
    commands = [e.q_command.astype(np.float32) for e in episodes]
    return states, commands


def PadIdleEnd(
    states: list[np.ndarray], commands: list[np.ndarray], steps: int
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Each sequence with its last (s, u) repeated ``steps`` more times (TrainConfig.idle_end_steps)."""
    if steps <= 0:
        return states, commands
    return (
        [np.concatenate([s, np.repeat(s[-1:], steps, axis=0)]) for s in states],
        [np.concatenate([u, np.repeat(u[-1:], steps, axis=0)]) for u in commands],
    )


def GraspClockSetting(episodes: list[Episode], config: TrainConfig) -> dict | None:
    """The grasp clock of a run (TrainConfig.grasp_clock_s; None when off): the closing
    thresholds from the episodes' commands, their recording period and the horizon, as
    GraspClock's keyword arguments (and Run.grasp_clock)."""
    if config.grasp_clock_s <= 0:
        return None
    periods = [float(np.median(np.diff(e.time))) for e in episodes if len(e.time) >= 2]
    if not periods:
        raise ValueError("the grasp clock needs episodes of at least two steps")
    return {
        "thresholds": ClockThresholds([e.q_command for e in episodes]),
        "period_s": float(np.median(periods)),
        "horizon_s": float(config.grasp_clock_s),
    }


# The least range (rad) over an episode of a finger command that StopSteps' closed_only
# counts as opening and closing.
CLOSED_FINGER_RANGE_RAD = 0.1


def StopSteps(episodes: list[Episode], idle_end_steps: int = 0, closed_only: bool = False) -> list[np.ndarray]:
    """Per episode, a bool per step (and per ``idle_end_steps`` padded step, never a stop):
    True from the first to the last still step of each stop of its command
    (stall_probe.FindStops), where the next motion's onset is the demonstrator's timing.
    ``closed_only`` keeps the stops where some finger's command (a whole-body command,
    JOINT_NAMES order) is closed at the stop's first step: past the middle of that finger's
    range over the episode, a range of at least CLOSED_FINGER_RANGE_RAD (the grasp's wait
    before the pull; fingers that never move, the box's locked ones, are never closed)."""
    flags = []
    fingers = [JOINT_NAMES.index(name) for name in HAND_JOINT_NAMES]
    for episode in episodes:
        at_stop = np.zeros(len(episode.time) + max(0, idle_end_steps), dtype=bool)
        if len(episode.time) >= 3:
            period = float(np.median(np.diff(episode.time)))
            q = np.asarray(episode.q_command, dtype=float)
            if closed_only and q.shape[1] != len(JOINT_NAMES):
                raise ValueError(
                    f"the stops with the fingers closed need the whole-body command ({len(JOINT_NAMES)} joints), "
                    f"got {q.shape[1]}"
                )
            if closed_only:
                low, high = q[:, fingers].min(axis=0), q[:, fingers].max(axis=0)
                moves = high - low >= CLOSED_FINGER_RANGE_RAD
            for stop in FindStops(q, period):
                if closed_only and not (moves & (q[stop.start, fingers] > 0.5 * (low + high))).any():
                    continue
                at_stop[stop.start : stop.end + 1] = True
        flags.append(at_stop)
    return flags


# The most a finger command may move over an onset that OnsetWeights' "body" keeps (rad).
ONSET_FINGER_RAD = 0.01


def OnsetWeights(
    episodes: list[Episode], weight: float, onset_steps: int, idle_end_steps: int = 0, stops: str = "all"
) -> list[np.ndarray]:
    """Per episode, the loss weight of each step as a target (and of each of the
    ``idle_end_steps`` padded steps: 1): 1 + ``weight`` at the first ``onset_steps`` steps
    of the motion after each stop of its command (stall_probe.FindStops: a stop
    Stop(start, end) is still up to q[end], and the targets q[end + 1], ... are the onset),
    1 elsewhere (TrainConfig.onset_weight). ``stops``: "all"; "grasp" for the stops with
    the fingers closed only (StopSteps' closed_only); "body" for those whose onset moves
    no finger command (a whole-body command, JOINT_NAMES order) by more than
    ONSET_FINGER_RAD over its ``onset_steps`` (the close is a finger onset)."""
    if stops not in ONSET_STOPS:
        raise ValueError(f"onset_stops {stops!r} is not one of {', '.join(ONSET_STOPS)}")
    if not (weight >= 0.0 and math.isfinite(weight)):
        raise ValueError(f"onset_weight {weight} must be a finite number >= 0")
    if onset_steps < 1:
        raise ValueError(f"onset_steps {onset_steps} must be at least 1")
    closed = StopSteps(episodes, idle_end_steps, closed_only=True) if stops == "grasp" else None
    fingers = [JOINT_NAMES.index(name) for name in HAND_JOINT_NAMES]
    weights = []
    for k, episode in enumerate(episodes):
        w = np.ones(len(episode.time) + max(0, idle_end_steps), dtype=np.float32)
        if len(episode.time) >= 3:
            period = float(np.median(np.diff(episode.time)))
            q = np.asarray(episode.q_command, dtype=float)
            if stops == "body" and q.shape[1] != len(JOINT_NAMES):
                raise ValueError(f"onset_stops 'body' needs the whole-body command ({len(JOINT_NAMES)} joints)")
            for stop in FindStops(q, period):
                if closed is not None and not closed[k][stop.start]:
                    continue
                end = min(stop.end + 1 + onset_steps, len(episode.time))
                if stops == "body":
                    finger_motion = np.abs(q[stop.end + 1 : end, fingers] - q[stop.end, fingers]).max()
                    if finger_motion > ONSET_FINGER_RAD:
                        continue
                w[stop.end + 1 : end] = 1.0 + weight
        weights.append(w)
    return weights


def InputCommands(episodes: list[Episode]) -> list[np.ndarray] | None:
    """The input u_t of every episode: q_executed for corrective episodes, q_command for
    demonstrations; None when no episode is corrective (inputs = targets)."""
    if not any(e.corrective for e in episodes):
        return None
    return [(e.q_executed if e.corrective else e.q_command).astype(np.float32) for e in episodes]


# The least step a corrective target may take per joint (rad per 10 Hz step), so that a
# joint the demonstrations held still (the box task's locked fingers) can still be
# brought back when a policy moved it.
MIN_CORRECTIVE_STEP = 0.02


def DemonstrationMaxStep(episodes: list[Episode]) -> np.ndarray | None:
    """The largest one-step change of each joint's command over the demonstrations (not the
    corrective episodes), at least MIN_CORRECTIVE_STEP; None without demonstrations."""
    demos = [e.q_command for e in episodes if not e.corrective and len(e) >= 2]
    if not demos:
        return None
    largest = np.max(np.concatenate([np.abs(np.diff(q, axis=0)) for q in demos]), axis=0)
    return np.maximum(largest, MIN_CORRECTIVE_STEP).astype(np.float32)


def LimitCorrectiveSteps(
    targets: np.ndarray, inputs: np.ndarray, max_step: np.ndarray | None, gain: float = 1.0
) -> np.ndarray:
    """The targets u_t+1 of a corrective episode, from its labels and its inputs u_t (the
    executed command); the first row, never a target, is kept.

    ``gain`` (TrainConfig.corrective_gain) in (0, 1]: the target is u_t plus the label's
    own step plus ``gain`` x (label_t - u_t), the demonstrator's motion from where the
    policy is and a pull toward the demonstrator's posture that closes ``gain`` of the
    gap per step. At 1 it is the label itself. The step from u_t is then limited to
    ``max_step`` per joint (TrainConfig.limit_corrective_steps; None: not limited)."""
    if not 0.0 < gain <= 1.0:
        raise ValueError(f"the corrective gain must lie in (0, 1], got {gain}")
    limited = targets.copy()
    step = targets[1:] - targets[:-1] + gain * (targets[:-1] - inputs[:-1])
    if max_step is not None:
        step = np.clip(step, -max_step, max_step)
    limited[1:] = inputs[:-1] + step
    return limited


def MakeSequences(
    states: list[np.ndarray],
    commands: list[np.ndarray],
    state_normalizer: Normalizer,
    command_normalizer: Normalizer,
    input_commands: list[np.ndarray] | None = None,
    at_stop: list[np.ndarray] | None = None,
    target_weights: list[np.ndarray] | None = None,
) -> Sequences:
    """Normalized, zero-padded sequences with their mask; ``input_commands`` (normalized
    with the commands' statistics) are the input u_t where they differ from the targets;
    ``at_stop`` (StopSteps) marks the demonstrator's stops; ``target_weights``
    (OnsetWeights) weigh each step as a target."""
    lengths = [len(s) for s in states]
    count, longest = len(states), max(lengths)
    state = torch.zeros(count, longest, states[0].shape[1])
    command = torch.zeros(count, longest, commands[0].shape[1])
    mask = torch.zeros(count, longest)
    for k, (s, u) in enumerate(zip(states, commands, strict=True)):
        state[k, : len(s)] = torch.from_numpy(state_normalizer.Normalize(s))
        command[k, : len(u)] = torch.from_numpy(command_normalizer.Normalize(u))
        mask[k, : len(s)] = 1.0
    command_input = None
    if input_commands is not None:
        command_input = torch.zeros_like(command)
        for k, u in enumerate(input_commands):
            if len(u) != lengths[k]:
                raise ValueError(f"sequence {k}: {len(u)} input commands for {lengths[k]} steps")
            command_input[k, : len(u)] = torch.from_numpy(command_normalizer.Normalize(u))
    stops = None
    if at_stop is not None:
        stops = torch.zeros(count, longest, dtype=torch.bool)
        for k, flags in enumerate(at_stop):
            if len(flags) != lengths[k]:
                raise ValueError(f"sequence {k}: {len(flags)} stop flags for {lengths[k]} steps")
            stops[k, : len(flags)] = torch.from_numpy(np.asarray(flags, dtype=bool))
    weight = None
    if target_weights is not None:
        weight = torch.ones(count, longest)
        for k, w in enumerate(target_weights):
            if len(w) != lengths[k]:
                raise ValueError(f"sequence {k}: {len(w)} target weights for {lengths[k]} steps")
            weight[k, : len(w)] = torch.from_numpy(np.asarray(w, dtype=np.float32))
    return Sequences(state, command, mask, lengths, command_input, stops, weight)


def _MaskedMse(prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    error = ((prediction - target) ** 2).mean(dim=-1)
    return (error * mask).sum() / mask.sum().clamp(min=1.0)


def _DimWeightedMse(
    prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, step_weight: torch.Tensor, dims: torch.Tensor
) -> torch.Tensor:
    """The weighted mean of the squared errors over (step, dim): each weighs its step's
    ``mask`` times ``step_weight`` in the dims ``dims`` (a boolean mask over the last axis),
    times 1 in the others (TrainConfig.onset_joints). With every dim in ``dims`` it is
    _MaskedMse with the mask ``mask * step_weight``."""
    weight = mask[..., None] * torch.where(dims, step_weight[..., None], torch.ones_like(step_weight)[..., None])
    weight = weight.expand_as(prediction)
    return (((prediction - target) ** 2) * weight).sum() / weight.sum().clamp(min=1.0)


def OnsetDims(joints: str, command_dim: int) -> torch.Tensor | None:
    """The mask over the command's dimensions that the onset weight weighs
    (TrainConfig.onset_joints): None for "all" (the whole target, state included); for
    "body", the joints of a whole-body command (JOINT_NAMES order) that are not fingers."""
    if joints not in ONSET_JOINTS:
        raise ValueError(f"onset_joints {joints!r} is not one of {', '.join(ONSET_JOINTS)}")
    if joints == "all":
        return None
    return ~_FingerJoints("onset_joints", joints, command_dim)


def _FingerJoints(setting: str, choice: str, command_dim: int) -> torch.Tensor:
    """True at the finger joints of a whole-body command (JOINT_NAMES order); the
    TrainConfig ``setting``'s ``choice`` that needs it names the error otherwise."""
    if command_dim != len(JOINT_NAMES):
        raise ValueError(
            f"{setting} {choice!r} needs the whole-body command ({len(JOINT_NAMES)} joints), got {command_dim}"
        )
    return torch.tensor([name in HAND_JOINT_NAMES for name in JOINT_NAMES])


def PBLSTMLoss(
    model: PBLSTM,
    batch: dict[str, torch.Tensor],
    hidden=None,
    input_noise: float = 0.0,
    generator=None,
    state_hold: float = 0.0,
    command_hold: float = 0.0,
    free_run: bool = False,
    free_run_onset: int | None = None,
    state_weight: float = 1.0,
    command_hold_dims: torch.Tensor | None = None,
    command_hold_at_stops: bool = False,
    onset_dims: torch.Tensor | None = None,
    clock: ClockHold | None = None,
) -> tuple[torch.Tensor, dict]:
    """Next-step MSE over a window (lerobot-style ``forward(batch) -> (loss, info)``).

    Inputs are steps [0, L-1) of the window, targets steps [1, L); the mask of the
    target step weights it. The input u is ``batch[COMMAND_INPUT]`` where given (the
    executed command of corrective episodes), else the command itself. ``state_hold``:
    the share of windows whose observed states are held from a random step on;
    ``command_hold``: the share of those whose input commands are held from the same
    step too (TrainConfig); ``command_hold_dims``, a boolean mask over the command's
    dimensions, limits that hold to those (None: all; TrainConfig.command_hold_joints),
    except in the windows whose hold starts at a stop (``batch[AT_STOP]``) where
    ``command_hold_at_stops`` holds every joint ("hands_and_stops", and
    "hands_and_grasp_stops" with only the fingers-closed stops marked, StopSteps).
    ``free_run``: this window feeds each sequence's own
    predicted u back as its input u_t from a random step on (TrainConfig.free_run; the
    holds are skipped), or from step ``free_run_onset`` on where given (0: all but the
    window's first input command are the network's own). ``state_weight`` scales the
    state part of the loss (TrainConfig.state_loss_weight; 1: the MSE over all of s and
    u). ``onset_dims`` (OnsetDims): where the batch has target weights
    (``batch[TARGET_WEIGHT]``), the command dims they weigh, the state and the other
    dims at weight 1 (None: the whole target). ``clock`` (ClockHold): the grasp clock at
    the end of s, which the state hold does not hold with the observations. Returns (loss,
    {"hidden": (h, c) after the window's inputs, "state_loss", "command_loss"}).
    """
    state, command = batch[STATE], batch[COMMAND]
    inputs_s, inputs_u = state[:, :-1], batch.get(COMMAND_INPUT, command)[:, :-1]
    if free_run:
        pb = model.pb[batch[DEMO_INDEX]]
        predictions = _FreeRunPredictions(model, pb, inputs_s, inputs_u, hidden, input_noise, generator, free_run_onset)
        return _WindowLoss(model, batch, *predictions, state_weight, onset_dims)
    if state_hold > 0:
        # In a random share of the windows, hold the observed state from a random step on.
        count, length = inputs_s.shape[:2]
        held = torch.rand(count, generator=generator) < state_hold
        onset = torch.randint(0, length, (count,), generator=generator)
        steps = torch.arange(length)
        source = torch.where(held[:, None] & (steps[None, :] > onset[:, None]), onset[:, None], steps[None, :])
        recorded_s = inputs_s
        inputs_s = torch.gather(inputs_s, 1, source[:, :, None].expand_as(inputs_s))
        fingers_held = torch.zeros(count, dtype=torch.bool)
        if command_hold > 0:
            both = held & (torch.rand(count, generator=generator) < command_hold)
            source_u = torch.where(both[:, None], source, steps[None, :])
            held_u = torch.gather(inputs_u, 1, source_u[:, :, None].expand_as(inputs_u))
            if command_hold_dims is None:
                inputs_u = held_u
            else:
                dims = command_hold_dims[None, None, :]
                if command_hold_at_stops:
                    if AT_STOP not in batch:
                        raise ValueError("the command hold at stops needs the stops (Sequences.at_stop)")
                    onset_at_stop = torch.gather(batch[AT_STOP][:, :-1], 1, onset[:, None])[:, 0]
                    dims = dims | onset_at_stop[:, None, None]
                inputs_u = torch.where(dims, held_u, inputs_u)
            # Every choice of held joints holds the fingers (CommandHoldDims).
            fingers_held = both
        if clock is not None:
            k = len(clock.open_value)
            held_clock = clock.Held(recorded_s[:, :, -k:], onset, fingers_held)
            inputs_s = torch.cat([inputs_s[:, :, :-k], held_clock], dim=2)
    if input_noise > 0:
        inputs_s = inputs_s + input_noise * torch.randn(inputs_s.shape, generator=generator)
        inputs_u = inputs_u + input_noise * torch.randn(inputs_u.shape, generator=generator)
    pb = model.pb[batch[DEMO_INDEX]]
    predicted_s, predicted_u, hidden = model(inputs_s, inputs_u, pb, hidden)
    return _WindowLoss(model, batch, predicted_s, predicted_u, hidden, state_weight, onset_dims)


def CommandHoldDims(joints: str, command_dim: int) -> torch.Tensor | None:
    """The mask over the command's dimensions that the command hold holds
    (TrainConfig.command_hold_joints): None for "all"; for "hands" and the "hands_and_..."
    choices, the finger joints of a whole-body command (JOINT_NAMES order; at their stops,
    the latter hold every joint, PBLSTMLoss)."""
    if joints not in COMMAND_HOLD_JOINTS:
        raise ValueError(f"command_hold_joints {joints!r} is not one of {', '.join(COMMAND_HOLD_JOINTS)}")
    if joints == "all":
        return None
    return _FingerJoints("command_hold_joints", joints, command_dim)


def _FreeRunPredictions(model, pb, inputs_s, inputs_u, hidden, input_noise, generator, onset=None):
    """The predictions (s, u, hidden) of a free-run window: teacher-forced up to step
    ``onset`` of the window (None: a random one, one for the minibatch), then stepped one
    step at a time with the network's own last predicted u as the input u_t (not detached)."""
    length = inputs_s.shape[1]
    if onset is None:
        onset = int(torch.randint(0, length, (1,), generator=generator))
    elif not 0 <= onset < length:
        raise ValueError(f"free-run onset {onset} is outside the window's {length} input steps")
    if input_noise > 0:
        inputs_s = inputs_s + input_noise * torch.randn(inputs_s.shape, generator=generator)
        inputs_u = inputs_u + input_noise * torch.randn(inputs_u.shape, generator=generator)
    s, u, hidden = model(inputs_s[:, : onset + 1], inputs_u[:, : onset + 1], pb, hidden)
    outputs_s, outputs_u = [s], [u]
    for t in range(onset + 1, length):
        s, u, hidden = model(inputs_s[:, t : t + 1], u[:, -1:], pb, hidden)
        outputs_s.append(s)
        outputs_u.append(u)
    return torch.cat(outputs_s, dim=1), torch.cat(outputs_u, dim=1), hidden


def _WindowLoss(model, batch, predicted_s, predicted_u, hidden, state_weight=1.0, onset_dims=None):
    state, command, mask = batch[STATE], batch[COMMAND], batch[MASK]
    target_mask = mask[:, 1:]
    if TARGET_WEIGHT in batch and onset_dims is not None:
        # TrainConfig.onset_joints "body": the weights on the body joints' commands only.
        state_loss = _MaskedMse(predicted_s, state[:, 1:], target_mask)
        step_weight = batch[TARGET_WEIGHT][:, 1:]
        command_loss = _DimWeightedMse(predicted_u, command[:, 1:], target_mask, step_weight, onset_dims)
    else:
        if TARGET_WEIGHT in batch:  # TrainConfig.onset_weight: a weighted mean over the targets
            target_mask = target_mask * batch[TARGET_WEIGHT][:, 1:]
        state_loss = _MaskedMse(predicted_s, state[:, 1:], target_mask)
        command_loss = _MaskedMse(predicted_u, command[:, 1:], target_mask)
    dims = model.output_dim
    # MSE over all of (s, u): weight each part by its share of the output dims (the state's
    # share scaled by state_weight).
    loss = (state_weight * state_loss * predicted_s.shape[-1] + command_loss * predicted_u.shape[-1]) / dims
    return loss, {"hidden": hidden, "state_loss": state_loss.detach(), "command_loss": command_loss.detach()}


def TrainPBLSTM(
    sequences: Sequences,
    config: TrainConfig,
    time_budget_s: float | None = None,
    progress: bool = True,
) -> tuple[PBLSTM, dict]:
    """Trains a PBLSTM (one PB row per sequence) on normalized ``sequences``.

    Each epoch visits every demonstration once, ``config.batch`` at a time; each batch
    runs through its sequences in windows of ``config.seq_length`` steps, one Adam step
    per window, the LSTM state carried across windows (detached: truncated BPTT).
    Windows overlap by one step so that every transition t -> t+1 is a target once.
    Returns the model (eval mode) and {"loss", "epochs", "steps", "seconds"}.
    """
    start = time.monotonic()
    deadline = _Deadline(time_budget_s)
    torch.manual_seed(config.seed)
    generator = torch.Generator().manual_seed(config.seed + 1)
    count, longest, state_dim = sequences.state.shape
    model_config = PBLSTMConfig(**{**asdict(config.pblstm), "num_demos": count, "state_dim": state_dim})
    model_config.command_dim = sequences.command.shape[2]
    hold_dims = CommandHoldDims(config.command_hold_joints, model_config.command_dim)
    onset_dims = OnsetDims(config.onset_joints, model_config.command_dim)
    model = PBLSTM(model_config)
    weights = [p for name, p in model.named_parameters() if name != "pb"]
    optimizer = torch.optim.Adam([{"params": weights, "lr": config.lr}, {"params": [model.pb], "lr": config.pb_lr}])
    history = {"loss": [], "state_loss": [], "command_loss": [], "epochs": 0, "steps": 0}
    window = max(2, config.seq_length + 1)
    bar = tqdm(range(config.epochs), desc="pb-lstm", disable=not progress, unit="epoch")
    for _ in bar:
        model.train()
        totals = np.zeros(3)
        weight = 0.0
        order = torch.randperm(count, generator=generator)
        for b in range(0, count, config.batch):
            demo_index = order[b : b + config.batch]
            hidden = None
            for t0 in range(0, longest - 1, window - 1):
                batch = sequences.Batch(demo_index, t0, min(t0 + window, longest))
                steps = batch[MASK][:, 1:].sum().item()
                if steps == 0:
                    break
                # The first window of a sequence may run free from its first step (the reach
                # from the start pose, TrainConfig.free_run_start); any window from a random one.
                from_start = t0 == 0 and config.free_run_start > 0
                from_start = from_start and bool(torch.rand(1, generator=generator) < config.free_run_start)
                free = from_start or (
                    config.free_run > 0 and bool(torch.rand(1, generator=generator) < config.free_run)
                )
                loss, info = PBLSTMLoss(
                    model,
                    batch,
                    hidden,
                    config.input_noise,
                    generator,
                    config.state_hold,
                    config.command_hold,
                    free,
                    0 if from_start else None,
                    config.state_loss_weight,
                    command_hold_dims=hold_dims,
                    command_hold_at_stops=config.command_hold_joints in COMMAND_HOLD_AT_STOPS,
                    onset_dims=onset_dims,
                    clock=sequences.clock,
                )
                optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(weights, config.grad_clip)
                optimizer.step()
                hidden = tuple(h.detach() for h in info["hidden"])
                totals += steps * np.array([loss.item(), info["state_loss"].item(), info["command_loss"].item()])
                weight += steps
                history["steps"] += 1
        for key, value in zip(("loss", "state_loss", "command_loss"), totals / weight, strict=True):
            history[key].append(float(value))
        history["epochs"] += 1
        bar.set_postfix(loss=f"{history['loss'][-1]:.4f}")
        if time.monotonic() > deadline:
            break
    model.eval()
    history["seconds"] = time.monotonic() - start
    return model, history


def _RunMember(job: tuple[Path, Path, Path, dict]) -> None:
    job_path, result_path, log_path, env = job
    with open(log_path, "w") as log:
        command = [sys.executable, "-m", "wbil.learning.train_member", str(job_path), str(result_path)]
        returncode = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, env=env).returncode
    if returncode != 0:
        tail = log_path.read_text()[-2000:]
        raise RuntimeError(f"PB-LSTM ensemble member {job_path.stem} failed (exit {returncode}):\n{tail}")


def TrainEnsemble(
    sequences: Sequences,
    config: TrainConfig,
    time_budget_s: float | None = None,
    progress: bool = True,
) -> list[tuple[PBLSTM, dict]]:
    """Trains ``config.ensemble`` PB-LSTMs on ``sequences``, member k with seed
    ``config.seed + k`` (member 0 is the network TrainPBLSTM makes with the config's own
    seed). A single network trains in this process. An ensemble trains in up to
    ``config.num_threads`` processes at once (``python -m wbil.learning.train_member``,
    one torch thread each); each member gets ``time_budget_s`` divided by the rounds
    that takes. Returns [(model, history)] in member order; RuntimeError with the
    member's output when one fails."""
    count = max(1, int(config.ensemble))
    if count == 1:
        return [TrainPBLSTM(sequences, config, time_budget_s, progress)]
    workers = max(1, min(count, config.num_threads))
    budget = None if time_budget_s is None else time_budget_s / math.ceil(count / workers)
    threads = str(max(1, config.pblstm_threads))
    env = {**os.environ, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads, "OMP_WAIT_POLICY": "PASSIVE"}
    with tempfile.TemporaryDirectory(prefix="wbil_ensemble_") as temp:
        jobs = []
        for k in range(count):
            job_path = Path(temp) / f"member_{k}.pt"
            member_config = dataclasses.replace(config, seed=config.seed + k)
            torch.save({"sequences": sequences, "config": member_config, "budget": budget}, job_path)
            jobs.append((job_path, Path(temp) / f"result_{k}.pt", Path(temp) / f"member_{k}.log", env))
        with concurrent.futures.ThreadPoolExecutor(workers) as pool:
            for _ in tqdm(pool.map(_RunMember, jobs), total=count, desc="pb-lstm ensemble", disable=not progress):
                pass
        members = []
        for _, result_path, _, _ in jobs:
            result = torch.load(result_path, map_location="cpu", weights_only=True)
            model = PBLSTM(PBLSTMConfig(**result["config"]))
            model.load_state_dict(result["state_dict"])
            members.append((model.eval(), result["history"]))
    return members


@torch.no_grad()
def OneStepPredictions(model: PBLSTM, sequences: Sequences, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Teacher-forced one-step predictions (normalized) of demo ``k``: rows t predict step t+1."""
    n = sequences.lengths[k]
    s, u, _ = model(sequences.state[k : k + 1, : n - 1], sequences.command[k : k + 1, : n - 1], model.pb[k : k + 1])
    return s[0].numpy(), u[0].numpy()


@torch.no_grad()
def FreeRun(model: PBLSTM, sequences: Sequences, k: int, recorded_state: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Demo ``k`` generated by the network from its first step, feeding back its own
    predicted u, and its own predicted s too unless ``recorded_state`` (then s_t comes
    from the recording, as the policy runs: u_t is always its own last output). Rows t
    are steps t+1 (normalized)."""
    n = sequences.lengths[k]
    s, u, hidden = sequences.state[k, 0], sequences.command[k, 0], None
    out_s, out_u = [], []
    for t in range(n - 1):
        if recorded_state:
            s = sequences.state[k, t]
        s, u, hidden = model.Step(s, u, model.pb[k], hidden)
        out_s.append(s.numpy())
        out_u.append(u.numpy())
    return np.array(out_s), np.array(out_u)


@torch.no_grad()
def TeacherForcedMse(model: PBLSTM, sequences: Sequences) -> float:
    """Next-step MSE (normalized units) over every demonstration, without input noise, every
    step weighing the same (the onset weight, a training objective, is left out)."""
    batch = sequences.Batch(torch.arange(sequences.state.shape[0]), 0, sequences.state.shape[1])
    batch.pop(TARGET_WEIGHT, None)
    loss, _ = PBLSTMLoss(model, batch)
    return float(loss)


@torch.no_grad()
def CommandStepRms(model: PBLSTM, sequences: Sequences, command_std: np.ndarray, dims: int | None = None) -> dict:
    """How precisely the network predicts the next command, teacher-forced, against holding
    the input command (u_{t+1} = u_t): the rms over the steps the loss counts (the padded
    rest after the task, TrainConfig.idle_end_steps, included) and the first ``dims``
    command dimensions (None: all; a whole-body command's body joints, not its fingers),
    in the command's own units (rad), both over all steps and over the demonstrator's
    still steps (its command moves no joint more than STILL_RAD, 0.005 rad), where holding is exact.
    A network that does no better than the hold over all steps, and errs at the still
    steps, is too coarse for a fine aim (docs/learning.md, "The command as a step")."""
    batch = sequences.Batch(torch.arange(sequences.state.shape[0]), 0, sequences.state.shape[1])
    inputs_u = batch.get(COMMAND_INPUT, batch[COMMAND])[:, :-1]
    _, predicted_u, _ = model(batch[STATE][:, :-1], inputs_u, model.pb[batch[DEMO_INDEX]])
    scale = torch.as_tensor(np.asarray(command_std, dtype=np.float32))
    dims = dims or scale.shape[0]
    target = batch[COMMAND][:, 1:, :dims] * scale[:dims]
    network = predicted_u[..., :dims] * scale[:dims] - target
    hold = inputs_u[..., :dims] * scale[:dims] - target
    real = batch[MASK][:, 1:] > 0
    still = real & (hold.abs().amax(dim=-1) <= STILL_RAD)

    def Rms(error, where):
        return float(torch.sqrt((error[where] ** 2).mean())) if bool(where.any()) else None

    return {
        "network_rad": Rms(network, real),
        "hold_rad": Rms(hold, real),
        "network_still_rad": Rms(network, still),
        "still_steps": int(still.sum()),
        "steps": int(real.sum()),
        "dims": int(dims),
    }


def Train(
    data_dir,
    out_dir: str | os.PathLike,
    config: TrainConfig | None = None,
    progress: bool = True,
    autoencoder_data=None,
) -> dict:
    """Trains the autoencoder and the PB-LSTM on the training episodes of ``data_dir`` (a
    folder or a list of folders; LoadTrainingEpisodes) and writes the run folder
    ``out_dir``. Returns the summary (also ``train_summary.json``).

    ``autoencoder_data`` (a folder or a list of folders; LoadAutoEncoderEpisodes): more
    episodes whose frames the autoencoder trains on too (pixels, and the layout
    supervision from their seeds' layouts, scaled as the training episodes'), and the
    PB-LSTM not: e.g. a policy's recorded runs on layouts away from the test seeds, so
    that the latent is also right on the scenes the policy's own motions make."""
    config = config or TrainConfig()
    CommandHoldDims(config.command_hold_joints, len(JOINT_NAMES))  # a bad name fails before the work
    OnsetWeights([], config.onset_weight, config.onset_steps, stops=config.onset_stops)  # and a bad onset setting
    OnsetDims(config.onset_joints, len(JOINT_NAMES))
    if not 0 <= config.select_members <= max(1, config.ensemble):
        raise ValueError(
            f"select_members {config.select_members} must be within [0, {max(1, config.ensemble)}] "
            "(0 keeps every network of the ensemble)"
        )
    if not (config.grasp_clock_s >= 0 and math.isfinite(config.grasp_clock_s)):
        raise ValueError(f"grasp_clock_s {config.grasp_clock_s} must be a finite number >= 0 (0: off)")
    if config.grasp_clock_s > 0 and (config.free_run > 0 or config.free_run_start > 0):
        raise ValueError(
            "the grasp clock does not combine with free-run windows (they would read the recorded clock "
            "beside the network's own commands): set grasp_clock_s 0 or free_run and free_run_start 0"
        )
    supervised_dims = LayoutTargetDims(config.layout_latent_target)
    if supervised_dims > config.autoencoder.latent_dim:
        raise ValueError(
            f"layout_latent_target {config.layout_latent_target!r} supervises {supervised_dims} latent numbers; "
            f"the latent has {config.autoencoder.latent_dim}"
        )
    threads = torch.get_num_threads()
    torch.set_num_threads(config.num_threads)
    try:
        extra = None if autoencoder_data is None else _DataDirs(autoencoder_data)
        return _Train(_DataDirs(data_dir), Path(out_dir), config, progress, extra)
    finally:
        torch.set_num_threads(threads)


def _Train(
    data_dirs: list[Path], out_dir: Path, config: TrainConfig, progress: bool, ae_dirs: list[Path] | None = None
) -> dict:
    start = time.monotonic()
    budget_end = start + config.time_budget_s
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    timings = {}

    episodes, names = LoadTrainingEpisodes(data_dirs, config)
    ae_episodes, _ = LoadAutoEncoderEpisodes(ae_dirs, config) if ae_dirs else ([], [])
    # The training episodes' frames first, then the autoencoder-only ones'.
    frames = np.concatenate([e.image for e in episodes + ae_episodes])
    offsets = np.cumsum([0] + [len(e) for e in episodes + ae_episodes])
    for k, episode in enumerate(episodes + ae_episodes):
        episode.image = frames[offsets[k] : offsets[k + 1]]  # one copy of the images in memory
    num_frames = int(offsets[len(episodes)])  # the training episodes' frames
    timings["load_s"] = time.monotonic() - start

    # Hold out whole episodes to measure how the autoencoder does on unseen scenes (all
    # episodes still feed the PB-LSTM).
    held_out = set(rng.choice(len(episodes), size=len(episodes) // 10, replace=False).tolist())
    in_training = np.ones(len(frames), dtype=bool)
    for k in held_out:
        in_training[offsets[k] : offsets[k + 1]] = False
    layout, layout_scaling = None, None
    if config.layout_latent_weight > 0:
        per_episode, layout_scaling = LayoutTargets(
            episodes + ae_episodes, config.layout_latent_target, scaling_from=len(episodes)
        )
        layout = np.concatenate(per_episode)
    ae_budget = max(1.0, config.autoencoder_budget_share * config.time_budget_s - (time.monotonic() - start))
    autoencoder, ae_history = TrainAutoEncoder(
        frames, config, frames[~in_training], ae_budget, progress, indices=np.flatnonzero(in_training), layout=layout
    )
    timings["autoencoder_s"] = ae_history["seconds"]

    t = time.monotonic()
    all_latents = EncodeFrames(autoencoder, frames)
    latents = [all_latents[offsets[k] : offsets[k + 1]] for k in range(len(episodes))]
    layout_summary = None
    if layout is not None:
        # How well the supervised numbers give the place, in cm, on the training episodes'
        # frames, on the held-out ones (never trained on) and on the autoencoder-only ones.
        scale = np.array(layout_scaling["scale_m"])
        error_cm = 100.0 * (all_latents[:, :LAYOUT_DIMS] - layout[:, :LAYOUT_DIMS]) * scale
        demo = np.arange(len(frames)) < num_frames
        layout_summary = {
            **layout_scaling,
            "weight": config.layout_latent_weight,
            "train_rms_cm": np.sqrt(np.mean(error_cm[in_training & demo] ** 2, axis=0)).tolist(),
            "validation_rms_cm": np.sqrt(np.mean(error_cm[~in_training] ** 2, axis=0)).tolist()
            if (~in_training).any()
            else None,
            "autoencoder_data_rms_cm": np.sqrt(np.mean(error_cm[~demo] ** 2, axis=0)).tolist()
            if (~demo).any()
            else None,
            "spread_cm": (100.0 * scale / 2.0).tolist(),
            "loss": ae_history["layout_loss"],
        }
        if layout.shape[1] > LAYOUT_DIMS:
            # The grasp offset where the hand closes: per axis, on the frames whose tab lies
            # within 5 cm of the grasp point on every axis (cm; NaN: no such frame).
            true = GraspOffsetFromLatent(layout[:, LAYOUT_DIMS:])
            error = 100.0 * (GraspOffsetFromLatent(all_latents[:, LAYOUT_DIMS : layout.shape[1]]) - true)
            near = np.all(np.abs(true) < 0.05, axis=1)

            def NearRms(rows):
                return np.sqrt(np.mean(error[rows & near] ** 2, axis=0)).tolist() if (rows & near).any() else None

            layout_summary["grasp_offset_near_train_rms_cm"] = NearRms(in_training & demo)
            layout_summary["grasp_offset_near_validation_rms_cm"] = NearRms(~in_training)
            layout_summary["grasp_offset_near_autoencoder_data_rms_cm"] = NearRms(~demo)
    states, commands = StatesAndCommands(episodes, latents, config)
    inputs = InputCommands(episodes)
    grasp_clock = GraspClockSetting(episodes, config)
    if grasp_clock is not None:
        # The clock of the input command u_t of each step (the executed one where it differs).
        sources = inputs if inputs is not None else commands
        states = [
            np.concatenate([s, ClockSeries(u, **grasp_clock)], axis=1) for s, u in zip(states, sources, strict=True)
        ]
    state_normalizer = Normalizer.Fit(np.concatenate(states), config.std_floor)
    command_normalizer = Normalizer.Fit(np.concatenate(commands), config.std_floor)
    max_step = DemonstrationMaxStep(episodes) if config.limit_corrective_steps else None
    if inputs is not None and (max_step is not None or config.corrective_gain < 1.0):
        commands = [
            LimitCorrectiveSteps(u, x, max_step, config.corrective_gain) if e.corrective else u
            for e, u, x in zip(episodes, commands, inputs, strict=True)
        ]
    padded_states, padded_commands = PadIdleEnd(states, commands, config.idle_end_steps)
    if inputs is not None:
        inputs = PadIdleEnd(inputs, inputs, config.idle_end_steps)[0]  # the executed command rests too
    closed_only = config.command_hold_joints == "hands_and_grasp_stops"
    at_stop = StopSteps(episodes, config.idle_end_steps, closed_only=closed_only)
    target_weights = None
    if config.onset_weight > 0:
        target_weights = OnsetWeights(
            episodes, config.onset_weight, config.onset_steps, config.idle_end_steps, config.onset_stops
        )
    sequences = MakeSequences(
        padded_states, padded_commands, state_normalizer, command_normalizer, inputs, at_stop, target_weights
    )
    if grasp_clock is not None:
        sequences.clock = ClockHold.For(grasp_clock, state_normalizer)
    timings["encode_s"] = time.monotonic() - t

    selecting = 0 < config.select_members < max(1, config.ensemble)
    reserve = config.reserve_s + (config.selection_reserve_s if selecting else 0.0)
    lstm_budget = max(1.0, budget_end - reserve - time.monotonic())
    torch.set_num_threads(config.pblstm_threads)
    t = time.monotonic()
    members = TrainEnsemble(sequences, config, lstm_budget, progress)
    timings["pblstm_s"] = time.monotonic() - t

    run = Run(
        autoencoder=autoencoder,
        pblstm=members[0][0],
        state_normalizer=state_normalizer,
        command_normalizer=command_normalizer,
        force_scale=config.force_scale,
        torque_scale=config.torque_scale,
        demos=names,
        styles=[e.metadata.style for e in episodes],
        extra_pblstms=[model for model, _ in members[1:]],
        grasp_clock=grasp_clock,
    )
    selection = None
    if selecting:
        # Keep the networks whose mean aims best in a free run on the demonstrations.
        from wbil.learning.member_selection import RunWithMembers, SelectMembers

        t = time.monotonic()
        selection = SelectMembers(run, episodes, config.select_members)
        selection["trained"] = len(members)
        selection["kept_seeds"] = [config.seed + k for k in selection["kept"]]
        run = RunWithMembers(run, selection["kept"])
        members = [members[k] for k in selection["kept"]]
        timings["selection_s"] = time.monotonic() - t
    pblstm, lstm_history = members[0]
    SaveRun(out_dir, run)

    t = time.monotonic()
    figures = []
    if config.figures:
        figures = _Figures(out_dir, run, episodes, sequences, ae_history, lstm_history, sorted(held_out))
    timings["figures_s"] = time.monotonic() - t
    timings["total_s"] = time.monotonic() - start

    member_mse = [TeacherForcedMse(m, sequences) for m, _ in members]
    body_dims = len(BODY_JOINT_NAMES) if sequences.command.shape[-1] == len(JOINT_NAMES) else None
    command_step = CommandStepRms(pblstm, sequences, command_normalizer.std, body_dims)
    pb = pblstm.pb.detach().numpy()
    # The run starts as the demonstrations start (corrective episodes start where a policy was).
    starts = [e for e in episodes if not e.corrective] or episodes
    summary = {
        "data_dir": str(data_dirs[0]) if len(data_dirs) == 1 else [str(d) for d in data_dirs],
        "out_dir": str(out_dir),
        "num_episodes": len(episodes),
        "num_corrective_episodes": sum(e.corrective for e in episodes),
        "num_frames": num_frames,
        # The autoencoder-only episodes (Train's autoencoder_data; none: 0).
        "autoencoder_data": [str(d) for d in ae_dirs] if ae_dirs else None,
        "num_autoencoder_only_episodes": len(ae_episodes),
        "num_autoencoder_frames": int(len(frames)),
        "episode_lengths": [len(e) for e in episodes],
        # Where the (trimmed) demonstrations start: the mean first joint command and its
        # mean time; an autonomous run holds that command until then (diagrams/autonomy.py).
        "start_command": np.mean([e.q_command[0] for e in starts], axis=0).tolist(),
        "start_time_s": float(np.mean([e.time[0] for e in starts])),
        "autoencoder": {
            "epochs": ae_history["epochs"],
            "train_loss": ae_history["train_loss"],
            "validation_loss": ae_history["validation_loss"],
            "validation_episodes": [names[k] for k in sorted(held_out)],
            # The layout supervision (TrainConfig.layout_latent_weight; None when off).
            "layout_latent": layout_summary,
        },
        "pblstm": {
            "epochs": lstm_history["epochs"],
            "optimizer_steps": lstm_history["steps"],
            "loss": lstm_history["loss"],
            "state_loss": lstm_history["state_loss"],
            "command_loss": lstm_history["command_loss"],
            "teacher_forced_mse": member_mse[0],
            # The next command's rms error teacher-forced against holding the input command
            # (rad; the body joints of a whole-body command), member 0 (CommandStepRms).
            "command_step_rms": command_step,
            "layers": LayerStructure(pblstm),
            # An ensemble's members (the figures and the fields above are member 0's).
            "ensemble": len(members),
            "member_epochs": [h["epochs"] for _, h in members],
            "member_seconds": [h["seconds"] for _, h in members],
            "member_teacher_forced_mse": member_mse,
            # TrainConfig.select_members: the networks kept of those trained (their indices
            # and seeds), and every subset's free-run aim error (None: all kept).
            "member_selection": selection,
        },
        "pb": {name: pb[k].tolist() for k, name in enumerate(names)},
        "styles": {name: e.metadata.style for name, e in zip(names, episodes, strict=True)},
        "timings": timings,
        "figures": figures,
        "config": asdict(config),
    }
    (out_dir / SUMMARY_FILE).write_text(json.dumps(summary, indent=1))
    return summary


def _Figures(out_dir, run: Run, episodes, sequences, ae_history, lstm_history, held_out) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    axes[0].plot(ae_history["train_loss"], label="train")
    if ae_history["validation_loss"]:
        axes[0].plot(ae_history["validation_loss"], label="held-out episodes")
    axes[0].set(title="autoencoder", xlabel="epoch", ylabel="pixel MSE", yscale="log")
    axes[0].legend()
    for key in ("loss", "state_loss", "command_loss"):
        axes[1].plot(lstm_history[key], label={"loss": "(s, u)", "state_loss": "s", "command_loss": "u"}[key])
    axes[1].set(title="PB-LSTM next-step", xlabel="epoch", ylabel="MSE (normalized)", yscale="log")
    axes[1].legend()
    fig.tight_layout()
    fig.savefig(out_dir / "loss_curves.png", dpi=100)
    plt.close(fig)
    written.append("loss_curves.png")

    # Originals against their decodings, from held-out episodes when there are some.
    sources = held_out or list(range(len(episodes)))
    picks = [(sources[i % len(sources)], f) for i, f in enumerate(np.linspace(0.0, 0.99, 6))]
    originals = np.stack([episodes[k].image[int(f * len(episodes[k]))] for k, f in picks])
    with torch.no_grad():
        decoded = run.autoencoder(ImagesToTensor(originals))[0].permute(0, 2, 3, 1).numpy()
    fig, axes = plt.subplots(2, len(picks), figsize=(2.2 * len(picks), 3.6))
    for i in range(len(picks)):
        axes[0, i].imshow(originals[i])
        axes[1, i].imshow(np.clip(decoded[i], 0.0, 1.0))
        axes[0, i].set_title(f"ep {picks[i][0]}, t={int(picks[i][1] * len(episodes[picks[i][0]]))}", fontsize=8)
        for ax in axes[:, i]:
            ax.axis("off")
    axes[0, 0].text(-10, 48, "original", rotation=90, va="center", ha="right")
    axes[1, 0].text(-10, 48, "decoded", rotation=90, va="center", ha="right")
    fig.suptitle("held-out episodes" if held_out else "training episodes", fontsize=9)
    fig.tight_layout()
    fig.savefig(out_dir / "reconstructions.png", dpi=100)
    plt.close(fig)
    written.append("reconstructions.png")

    k = 0
    one_step_s, one_step_u = OneStepPredictions(run.pblstm, sequences, k)
    loop_s, loop_u = FreeRun(run.pblstm, sequences, k, recorded_state=True)
    free_s, free_u = FreeRun(run.pblstm, sequences, k)
    recorded = episodes[k]
    time_axis = recorded.time[1:]
    n = len(time_axis)  # the recording only, without the rest appended in training
    u_one, u_loop, u_free = (run.command_normalizer.Denormalize(x[:n]) for x in (one_step_u, loop_u, free_u))
    s_one, s_loop, s_free = (run.state_normalizer.Denormalize(x[:n]) for x in (one_step_s, loop_s, free_s))
    spread = recorded.q_command[:, : len(JOINT_NAMES) - len(HAND_JOINT_NAMES)].std(axis=0)
    body = [int(i) for i in np.argsort(spread)[::-1][:3]]
    finger = JOINT_NAMES.index(HAND_JOINT_NAMES[0])
    fz = run.autoencoder.config.latent_dim + 6 * SENSOR_NAMES.index("right_wrist") + 2
    panels = [
        (JOINT_NAMES[i], recorded.q_command[1:, i], (u_one[:, i], u_loop[:, i], u_free[:, i]), "rad")
        for i in body + [finger]
    ]
    force = run.force_scale
    predicted_fz = tuple(x[:, fz] * force for x in (s_one, s_loop, s_free))
    panels.append(("right_wrist f_z", recorded.wrench[1:, 0, 2], predicted_fz, "N"))
    fig, axes = plt.subplots(len(panels), 1, figsize=(8, 2.0 * len(panels)), sharex=True)
    for ax, (title, actual, (one, loop, free), unit) in zip(axes, panels, strict=True):
        ax.plot(time_axis, actual, "k", label="recorded")
        ax.plot(time_axis, one, "C0--", label="one step (s, u recorded)")
        ax.plot(time_axis, loop, "C2", label="u fed back, s recorded (as the policy runs)")
        ax.plot(time_axis, free, "C1", label="free run (s, u fed back)")
        ax.set_ylabel(f"{title} ({unit})", fontsize=8)
    axes[0].legend(fontsize=7, loc="best")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(f"{run.demos[k]}: PB-LSTM predictions, p = {np.round(run.pblstm.pb[k].detach().numpy(), 3)}")
    fig.tight_layout()
    fig.savefig(out_dir / "open_loop.png", dpi=100)
    plt.close(fig)
    written.append("open_loop.png")

    pb = run.pblstm.pb.detach().numpy()
    labels = [json.dumps(style, sort_keys=True) for style in run.styles]
    fig, ax = plt.subplots(figsize=(5, 4))
    for i, label in enumerate(sorted(set(labels))):
        rows = [k for k, lab in enumerate(labels) if lab == label]
        ax.scatter(pb[rows, 0], pb[rows, 1], color=f"C{i}", label=label[:60])
    ax.set(title="parametric bias per demonstration", xlabel="p1", ylabel="p2")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_dir / "pb.png", dpi=100)
    plt.close(fig)
    written.append("pb.png")
    return written
