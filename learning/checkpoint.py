"""A training run's folder: the two checkpoints, written by Train and read by LoadPolicy.

``autoencoder.pt`` and ``pblstm.pt`` are plain dicts of tensors, numbers, strings
and lists (loadable with ``torch.load(weights_only=True)``): the state dict, the
config the model was built from, the checkpoint version, and for the PB-LSTM the
normalization statistics, wrench scales, the robot's joint and sensor names and
the demonstrations each PB row belongs to. An ensemble run (``TrainConfig.ensemble``)
keeps its first PB-LSTM there as for a single network and the others, which share the
autoencoder, the statistics and the demonstrations, under ``extra_members`` (config
and state dict each); a run without that key is a single network. A run whose s
carries the grasp clock (learning/grasp_clock.py) keeps its setting under
``grasp_clock``; a run without it (or with None) has the paper's s.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from wbil.learning.config import (
    AUTOENCODER_FILE,
    CHECKPOINT_VERSION,
    PBLSTM_FILE,
    AutoEncoderConfig,
    PBLSTMConfig,
)
from wbil.learning.episodes import SENSOR_NAMES
from wbil.learning.grasp_clock import CLOCK_HANDS, GraspClock
from wbil.learning.models import PBLSTM, AutoEncoder, CheckLayerStructure, Normalizer
from wbil.models.jaxon import JOINT_NAMES


class CheckpointError(Exception):
    """A run folder or checkpoint that cannot be used (missing, damaged, or made for another robot)."""


@dataclass
class Run:
    """The models and data of a run folder."""

    autoencoder: AutoEncoder
    pblstm: PBLSTM
    state_normalizer: Normalizer
    command_normalizer: Normalizer
    force_scale: float
    torque_scale: float
    joint_names: tuple[str, ...] = tuple(JOINT_NAMES)
    sensor_names: tuple[str, ...] = SENSOR_NAMES
    # Episode file of each PB row, and its demonstrator style.
    demos: list[str] = field(default_factory=list)
    styles: list[dict] = field(default_factory=list)
    # The other PB-LSTMs of an ensemble run (same data and autoencoder, other seeds);
    # the policy averages their predictions with ``pblstm``'s.
    extra_pblstms: list[PBLSTM] = field(default_factory=list)
    # The grasp clock in s (learning/grasp_clock.py, TrainConfig.grasp_clock_s):
    # {"thresholds": per hand, "period_s", "horizon_s"}; None: s is latent + wrenches.
    grasp_clock: dict | None = None


def SaveRun(out_dir: str | os.PathLike, run: Run) -> tuple[Path, Path]:
    """Writes ``autoencoder.pt`` and ``pblstm.pt`` into ``out_dir``; returns their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    autoencoder = {
        "format_version": CHECKPOINT_VERSION,
        "kind": "autoencoder",
        "config": asdict(run.autoencoder.config),
        "state_dict": run.autoencoder.state_dict(),
    }
    pblstm = {
        "format_version": CHECKPOINT_VERSION,
        "kind": "pblstm",
        "config": asdict(run.pblstm.config),
        "state_dict": run.pblstm.state_dict(),
        "state_normalizer": run.state_normalizer.ToDict(),
        "command_normalizer": run.command_normalizer.ToDict(),
        "force_scale": float(run.force_scale),
        "torque_scale": float(run.torque_scale),
        "latent_dim": run.autoencoder.config.latent_dim,
        "joint_names": list(run.joint_names),
        "sensor_names": list(run.sensor_names),
        "demos": list(run.demos),
        "styles": [dict(s) for s in run.styles],
        "extra_members": [{"config": asdict(m.config), "state_dict": m.state_dict()} for m in run.extra_pblstms],
        "grasp_clock": None if run.grasp_clock is None else dict(run.grasp_clock),
    }
    paths = out_dir / AUTOENCODER_FILE, out_dir / PBLSTM_FILE
    for data, path in zip((autoencoder, pblstm), paths, strict=True):
        temp = path.with_name(f".{path.name}.partial")
        torch.save(data, temp)
        os.replace(temp, path)
    return paths


def _Load(path: Path, kind: str) -> dict:
    if not path.is_file():
        raise CheckpointError(f"{path} is missing (train a policy first: wbil train)")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many types for damaged or foreign files
        raise CheckpointError(f"{path}: cannot read the checkpoint ({type(error).__name__}: {error})") from error
    if not isinstance(data, dict) or data.get("kind") != kind:
        raise CheckpointError(f"{path}: not a wbil {kind} checkpoint")
    if data.get("format_version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {data.get('format_version')}, this wbil reads version {CHECKPOINT_VERSION}"
        )
    return data


def _NameMismatch(what: str, found: list[str], expected: list[str]) -> str:
    if len(found) != len(expected):
        return f"{len(found)} {what} in the checkpoint, {len(expected)} in the current robot model"
    first = next(i for i, (a, b) in enumerate(zip(found, expected, strict=True)) if a != b)
    return f"{what} differ from the current robot model (index {first}: {found[first]!r}, expected {expected[first]!r})"


def LoadRun(run_dir: str | os.PathLike) -> Run:
    """Reads a run folder written by Train; CheckpointError with a clear message when the
    folder or a file is missing or damaged, the version is not this wbil's, or the joint
    or sensor names differ from the current robot model."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CheckpointError(f"run folder {run_dir} does not exist")
    ae = _Load(run_dir / AUTOENCODER_FILE, "autoencoder")
    lstm = _Load(run_dir / PBLSTM_FILE, "pblstm")
    path = run_dir / PBLSTM_FILE
    if list(lstm["joint_names"]) != list(JOINT_NAMES):
        raise CheckpointError(f"{path}: " + _NameMismatch("joint names", list(lstm["joint_names"]), list(JOINT_NAMES)))
    if list(lstm["sensor_names"]) != list(SENSOR_NAMES):
        raise CheckpointError(
            f"{path}: " + _NameMismatch("sensor names", list(lstm["sensor_names"]), list(SENSOR_NAMES))
        )
    try:
        autoencoder = AutoEncoder(AutoEncoderConfig(**ae["config"]))
        autoencoder.load_state_dict(ae["state_dict"])
        pblstm = PBLSTM(PBLSTMConfig(**lstm["config"]))
        pblstm.load_state_dict(lstm["state_dict"])
        CheckLayerStructure(pblstm)
        extra = []
        for member in lstm.get("extra_members", []):
            model = PBLSTM(PBLSTMConfig(**member["config"]))
            model.load_state_dict(member["state_dict"])
            CheckLayerStructure(model)
            if model.config != pblstm.config:
                # The policy steps the networks as one batched computation (StackedPBLSTMs).
                raise ValueError(f"an ensemble member's architecture {model.config} differs from the first network's")
            extra.append(model.eval())
    except (TypeError, KeyError, RuntimeError, ValueError) as error:
        detail = str(error) if len(str(error)) < 400 else str(error)[:400] + " ..."
        raise CheckpointError(f"{run_dir}: the checkpoints do not fit their models ({detail})") from error
    grasp_clock = lstm.get("grasp_clock")  # absent in the runs written before the clock
    if grasp_clock is not None:
        try:
            GraspClock(grasp_clock["thresholds"], grasp_clock["period_s"], grasp_clock["horizon_s"])
        except (TypeError, KeyError, ValueError) as error:
            raise CheckpointError(f"{path}: a damaged grasp clock setting {grasp_clock!r} ({error})") from error
    state_dim = autoencoder.config.latent_dim + 6 * len(SENSOR_NAMES) + (len(CLOCK_HANDS) if grasp_clock else 0)
    if pblstm.config.state_dim != state_dim or pblstm.config.command_dim != len(JOINT_NAMES):
        raise CheckpointError(
            f"{path}: PB-LSTM sizes (s {pblstm.config.state_dim}, u {pblstm.config.command_dim}) do not match "
            f"the autoencoder and robot (s {state_dim}, u {len(JOINT_NAMES)})"
        )
    autoencoder.eval()
    pblstm.eval()
    return Run(
        autoencoder=autoencoder,
        pblstm=pblstm,
        state_normalizer=Normalizer.FromDict(lstm["state_normalizer"]),
        command_normalizer=Normalizer.FromDict(lstm["command_normalizer"]),
        force_scale=float(lstm["force_scale"]),
        torque_scale=float(lstm["torque_scale"]),
        joint_names=tuple(lstm["joint_names"]),
        sensor_names=tuple(lstm["sensor_names"]),
        demos=list(lstm["demos"]),
        styles=list(lstm["styles"]),
        extra_pblstms=extra,
        grasp_clock=grasp_clock,
    )


def MakeUntrainedRun(out_dir: str | os.PathLike, num_demos: int = 2, seed: int = 0, ensemble: int = 1) -> Path:
    """Saves freshly initialized models with identity-like normalization (mean 0, std 1)
    into ``out_dir`` (for benchmarks and tests), with ``ensemble`` PB-LSTMs; returns
    ``out_dir``."""
    torch.manual_seed(seed)
    autoencoder = AutoEncoder()
    config = PBLSTMConfig(num_demos=num_demos)
    pblstm, *extra = [PBLSTM(config) for _ in range(max(1, ensemble))]
    with torch.no_grad():
        for model in [pblstm, *extra]:
            model.pb.normal_(0.0, 0.1)
    state = Normalizer(torch.zeros(config.state_dim).numpy(), torch.ones(config.state_dim).numpy())
    command = Normalizer(torch.zeros(config.command_dim).numpy(), torch.ones(config.command_dim).numpy())
    run = Run(autoencoder, pblstm, state, command, force_scale=100.0, torque_scale=10.0, extra_pblstms=extra)
    run.demos = [f"untrained_{k}" for k in range(num_demos)]
    run.styles = [{} for _ in range(num_demos)]
    SaveRun(out_dir, run)
    return Path(out_dir)
