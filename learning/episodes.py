"""The episode file format: one HDF5 file per demonstration, written atomically.

An episode is what the EpisodeRecorder samples at 10 Hz between a record start
and stop: the head camera image, the four force/torque sensors, the measured
joint angles, the whole-body joint command (what a policy must output) and the
Foot Step Commander's contact mode, with the run's metadata and outcome.

File ``episode_<NNNNNN>.h5`` (format version ``FORMAT_VERSION``):

    datasets
      time          (T,)            float64  simulation time (s)
      image         (T, 96, 128, 3) uint8    head camera RGB (alpha dropped)
      wrench        (T, 4, 6)       float32  [f; tau] (N, N m) in each sensor's frame, SENSOR_NAMES order
      q_measured    (T, 45)         float32  joint encoders (rad), JOINT_NAMES order
      q_command     (T, 45)         float32  whole-body joint command incl. fingers (rad)
      contact_mode  (T,)            int8     CONTACT_MODE_CODES (0 double, 1 left, 2 right support)
      q_executed    (T, 45)         float32  optional: the joint command the robot executed, when a
                                             policy drove it and q_command is the demonstrator's label
                                             (a corrective episode, ``wbil collect --policy``)
    attributes
      format_version, joint_names, sensor_names, contact_modes, task, scenario, seed,
      operator, success, fell, metrics_json, style_json, and ``complete`` (written last)

Writing is crash safe and works with several processes writing into one
directory: a writer claims its episode number with an exclusive create of a
hidden claim file, writes ``.episode_<NNNNNN>.h5.partial``, fsyncs it and
renames it to the final name (``os.replace`` is atomic on POSIX). A killed
writer leaves at most a hidden partial file and a claim, which no listing
shows. ``index.json`` is a convenience summary, updated under a lock after
each write and rebuildable with ``RebuildIndex``; loading never depends on it.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
from wbil.models.jaxon import FORCE_SENSORS, JOINT_NAMES
from wbil.systems.messages import DOUBLE_SUPPORT, LEFT_SUPPORT, RIGHT_SUPPORT

FORMAT_VERSION = 1
IMAGE_HEIGHT = 96
IMAGE_WIDTH = 128
SENSOR_NAMES = tuple(FORCE_SENSORS)
NUM_JOINTS = len(JOINT_NAMES)
# Codes of the contact_mode dataset, indexed by the messages' mode strings.
CONTACT_MODES = (DOUBLE_SUPPORT, LEFT_SUPPORT, RIGHT_SUPPORT)
CONTACT_MODE_CODES = {mode: code for code, mode in enumerate(CONTACT_MODES)}
INDEX_FILE = "index.json"

_EPISODE_NAME = re.compile(r"^episode_(\d{6,})\.h5$")
_CLAIM_NAME = re.compile(r"^\.episode_(\d{6,})\.claim$")
# (dataset, dtype, shape after T)
_DATASETS = (
    ("time", np.float64, ()),
    ("image", np.uint8, (IMAGE_HEIGHT, IMAGE_WIDTH, 3)),
    ("wrench", np.float32, (len(SENSOR_NAMES), 6)),
    ("q_measured", np.float32, (NUM_JOINTS,)),
    ("q_command", np.float32, (NUM_JOINTS,)),
    ("contact_mode", np.int8, ()),
)
# Optional datasets (absent in plain demonstrations).
_OPTIONAL_DATASETS = (("q_executed", np.float32, (NUM_JOINTS,)),)


class EpisodeError(Exception):
    """An episode file that cannot be read or fails validation (the message names the file)."""


@dataclass
class EpisodeMetadata:
    """Who and what produced an episode (HDF5 attributes)."""

    # Task name (box_lift, trash_can, cloth).
    task: str = ""
    # Scenario file or name the run was built from.
    scenario: str = ""
    # Seed of the run (object randomization, demonstrator noise).
    seed: int = 0
    # Operator: the demonstrator's name (scripted, meshcat, network, replay).
    operator: str = ""
    # The demonstrator's style parameters (speed, amplitude, ...), JSON-serializable.
    style: dict = field(default_factory=dict)


@dataclass
class Episode:
    """One demonstration: T samples of the recorded signals, its metadata and outcome."""

    # (T,) float64 simulation time (s).
    time: np.ndarray
    # (T, 96, 128, 3) uint8 RGB.
    image: np.ndarray
    # (T, 4, 6) float32 [f; tau] in each sensor's frame, SENSOR_NAMES order.
    wrench: np.ndarray
    # (T, 45) float32 measured joint angles (rad), JOINT_NAMES order.
    q_measured: np.ndarray
    # (T, 45) float32 whole-body joint command incl. fingers (rad).
    q_command: np.ndarray
    # (T,) int8 CONTACT_MODE_CODES.
    contact_mode: np.ndarray
    metadata: EpisodeMetadata = field(default_factory=EpisodeMetadata)
    # The task's success test passed at the end of the run.
    success: bool = False
    # The robot fell during the run.
    fell: bool = False
    # Task metrics (JSON-serializable).
    metrics: dict = field(default_factory=dict)
    joint_names: tuple[str, ...] = tuple(JOINT_NAMES)
    sensor_names: tuple[str, ...] = SENSOR_NAMES
    # The number in the file name, set by WriteEpisode / LoadEpisode.
    episode_id: int | None = None
    # (T, 45) float32 the command the robot executed, or None. Set in a corrective
    # episode: a policy drove the robot (q_executed, the network's input u_t) while the
    # demonstrator ran beside it (q_command, the label u_t+1), DAgger style.
    q_executed: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.time.shape[0])

    @property
    def corrective(self) -> bool:
        """A policy drove the robot; q_command is the demonstrator's label."""
        return self.q_executed is not None


def EpisodePath(directory: str | os.PathLike, episode_id: int) -> Path:
    """The final file name of episode ``episode_id`` in ``directory``."""
    return Path(directory) / f"episode_{episode_id:06d}.h5"


def _PartialPath(directory: Path, episode_id: int) -> Path:
    return directory / f".episode_{episode_id:06d}.h5.partial"


def _ClaimPath(directory: Path, episode_id: int) -> Path:
    return directory / f".episode_{episode_id:06d}.claim"


def _UsedNumbers(directory: Path) -> set[int]:
    used = set()
    for name in os.listdir(directory):
        match = _EPISODE_NAME.match(name) or _CLAIM_NAME.match(name)
        if match:
            used.add(int(match.group(1)))
    return used


def _FsyncDirectory(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _ClaimNumber(directory: Path, episode_id: int | None) -> int:
    """Claims an episode number with an exclusive create, so that concurrent writers
    never share one. The claim is removed once the final file exists; a number whose
    final file already exists is never claimed again."""
    explicit = episode_id is not None
    candidate = episode_id if explicit else max(_UsedNumbers(directory), default=-1) + 1
    while True:
        try:
            os.close(os.open(_ClaimPath(directory, candidate), os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
        except FileExistsError:
            if explicit:
                raise FileExistsError(f"episode {candidate} is being written in {directory}") from None
            candidate += 1
            continue
        # Another writer may have finished this number and dropped its claim between
        # our scan and our claim.
        if EpisodePath(directory, candidate).exists():
            os.unlink(_ClaimPath(directory, candidate))
            if explicit:
                raise FileExistsError(f"{EpisodePath(directory, candidate)} already exists")
            candidate += 1
            continue
        return candidate


def _JsonValue(value):
    """numpy scalars and arrays as plain JSON values (metrics often hold them)."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def _Json(data: dict, what: str) -> str:
    try:
        return json.dumps(data, sort_keys=True, default=_JsonValue)
    except (TypeError, ValueError) as error:
        raise ValueError(f"the episode's {what} cannot be stored as JSON ({error})") from error


def _Validated(episode: Episode) -> dict[str, np.ndarray]:
    """The datasets of ``episode`` cast to the file's dtypes, checked like LoadEpisode checks."""
    arrays = {}
    for name, dtype, _ in _DATASETS:
        value = np.asarray(getattr(episode, name))
        if name == "image" and value.ndim == 4 and value.shape[-1] == 4:
            value = value[..., :3]
        arrays[name] = np.ascontiguousarray(value, dtype=dtype)
    for name, dtype, _ in _OPTIONAL_DATASETS:
        if getattr(episode, name) is not None:
            arrays[name] = np.ascontiguousarray(getattr(episode, name), dtype=dtype)
    _Check(arrays, "episode to write")
    if tuple(episode.joint_names) != tuple(JOINT_NAMES):
        raise ValueError("the episode's joint_names differ from wbil's JOINT_NAMES")
    if tuple(episode.sensor_names) != SENSOR_NAMES:
        raise ValueError(f"the episode's sensor_names {tuple(episode.sensor_names)} differ from {SENSOR_NAMES}")
    return arrays


def _Check(arrays: dict[str, np.ndarray], where: str) -> None:
    length = arrays["time"].shape[0] if arrays["time"].ndim == 1 else -1
    if length < 2:
        raise EpisodeError(f"{where}: time must be (T,) with T >= 2, got shape {arrays['time'].shape}")
    for name, dtype, shape in _DATASETS + _OPTIONAL_DATASETS:
        if name not in arrays:
            continue  # images not read, optional datasets absent
        value = arrays[name]
        if value.shape != (length, *shape):
            raise EpisodeError(f"{where}: {name} has shape {value.shape}, expected {(length, *shape)}")
        if value.dtype != dtype:
            raise EpisodeError(f"{where}: {name} has dtype {value.dtype}, expected {np.dtype(dtype)}")
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
            raise EpisodeError(f"{where}: {name} holds non-finite values")
    if np.any(np.diff(arrays["time"]) <= 0):
        raise EpisodeError(f"{where}: time is not strictly increasing")
    codes = arrays["contact_mode"]
    if np.any((codes < 0) | (codes >= len(CONTACT_MODES))):
        raise EpisodeError(f"{where}: contact_mode holds codes outside 0..{len(CONTACT_MODES) - 1}")


def WriteEpisode(directory: str | os.PathLike, episode: Episode, episode_id: int | None = None) -> Path:
    """Writes ``episode`` into ``directory`` (created if missing) and returns its path.

    The number is the next free one unless ``episode_id`` is given (FileExistsError if
    that file exists or is being written). Safe against crashes (a reader never sees a
    partial file under a final name) and against concurrent writers. Sets
    ``episode.episode_id``. Updates ``index.json`` afterwards.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    arrays = _Validated(episode)
    style_json, metrics_json = _Json(episode.metadata.style, "style"), _Json(episode.metrics, "metrics")
    number = _ClaimNumber(directory, episode_id)
    partial = _PartialPath(directory, number)
    final = EpisodePath(directory, number)
    try:
        with h5py.File(partial, "w") as f:
            for name, value in arrays.items():
                if name == "image":
                    # One frame per chunk: training reads whole episodes, viewers single frames.
                    f.create_dataset(
                        name, data=value, chunks=(1, *value.shape[1:]), compression="gzip", compression_opts=1
                    )
                else:
                    f.create_dataset(name, data=value)
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["joint_names"] = json.dumps(list(episode.joint_names))
            f.attrs["sensor_names"] = json.dumps(list(episode.sensor_names))
            f.attrs["contact_modes"] = json.dumps(list(CONTACT_MODES))
            f.attrs["task"] = episode.metadata.task
            f.attrs["scenario"] = episode.metadata.scenario
            f.attrs["seed"] = int(episode.metadata.seed)
            f.attrs["operator"] = episode.metadata.operator
            f.attrs["style_json"] = style_json
            f.attrs["success"] = bool(episode.success)
            f.attrs["fell"] = bool(episode.fell)
            f.attrs["metrics_json"] = metrics_json
            f.flush()
            f.attrs["complete"] = True
        fd = os.open(partial, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(partial, final)
        _FsyncDirectory(directory)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(partial)
        raise
    finally:
        with contextlib.suppress(OSError):
            os.unlink(_ClaimPath(directory, number))
    episode.episode_id = number
    _UpdateIndex(directory)
    return final


def _Attr(f: h5py.File, name: str, path: Path):
    if name not in f.attrs:
        raise EpisodeError(f"{path}: attribute {name!r} is missing")
    value = f.attrs[name]
    if isinstance(value, bytes):
        value = value.decode()
    return value


def _OpenChecked(path: Path) -> h5py.File:
    try:
        f = h5py.File(path, "r")
    except (OSError, ValueError) as error:
        raise EpisodeError(f"{path}: not a readable HDF5 episode file ({error})") from error
    try:
        if not bool(_Attr(f, "complete", path)):
            raise EpisodeError(f"{path}: the episode is not marked complete")
        version = int(_Attr(f, "format_version", path))
        if version != FORMAT_VERSION:
            raise EpisodeError(f"{path}: format version {version}, this wbil reads version {FORMAT_VERSION}")
    except BaseException:
        f.close()
        raise
    return f


def _Summary(f: h5py.File, path: Path) -> dict:
    match = _EPISODE_NAME.match(path.name)
    return {
        "file": path.name,
        "episode_id": int(match.group(1)) if match else None,
        "task": str(_Attr(f, "task", path)),
        "scenario": str(_Attr(f, "scenario", path)),
        "seed": int(_Attr(f, "seed", path)),
        "operator": str(_Attr(f, "operator", path)),
        "success": bool(_Attr(f, "success", path)),
        "fell": bool(_Attr(f, "fell", path)),
        "length": int(f["time"].shape[0]) if "time" in f else 0,
    }


def EpisodeSummary(path: str | os.PathLike) -> dict:
    """An episode file's attributes (task, scenario, seed, operator, success, fell,
    length), without reading its arrays; EpisodeError names an unreadable file."""
    path = Path(path)
    with _OpenChecked(path) as f:
        return _Summary(f, path)


def LoadEpisode(path: str | os.PathLike, images: bool = True) -> Episode:
    """Reads and validates one episode file (EpisodeError, naming the file, on any problem).

    Checks: a readable HDF5 file, ``complete`` set, the format version, every dataset
    present with its dtype and shape, one length T >= 2, strictly increasing time,
    finite values, valid contact-mode codes, and joint and sensor names matching
    wbil's robot model. ``images=False`` skips reading the images (an empty
    (T, 0, 0, 3) array is returned in their place), for quick scans.
    """
    path = Path(path)
    try:
        with _OpenChecked(path) as f:
            missing = [name for name, _, _ in _DATASETS if name not in f]
            if missing:
                raise EpisodeError(f"{path}: datasets {missing} are missing")
            arrays = {}
            for name, _, _ in _DATASETS:
                if name == "image" and not images:
                    continue
                arrays[name] = f[name][...]
            for name, _, _ in _OPTIONAL_DATASETS:
                if name in f:
                    arrays[name] = f[name][...]
            _Check(arrays, str(path))
            length = arrays["time"].shape[0]
            if not images:
                if f["image"].shape != (length, IMAGE_HEIGHT, IMAGE_WIDTH, 3):
                    raise EpisodeError(f"{path}: image has shape {f['image'].shape}, time has {length} samples")
                arrays["image"] = np.zeros((length, 0, 0, 3), np.uint8)
            joint_names = tuple(json.loads(_Attr(f, "joint_names", path)))
            sensor_names = tuple(json.loads(_Attr(f, "sensor_names", path)))
            if joint_names != tuple(JOINT_NAMES):
                raise EpisodeError(f"{path}: its joint names differ from wbil's robot model (JOINT_NAMES)")
            if sensor_names != SENSOR_NAMES:
                raise EpisodeError(f"{path}: sensor names {sensor_names} differ from {SENSOR_NAMES}")
            summary = _Summary(f, path)
            metadata = EpisodeMetadata(
                task=summary["task"],
                scenario=summary["scenario"],
                seed=summary["seed"],
                operator=summary["operator"],
                style=json.loads(_Attr(f, "style_json", path)),
            )
            return Episode(
                **arrays,
                metadata=metadata,
                success=summary["success"],
                fell=summary["fell"],
                metrics=json.loads(_Attr(f, "metrics_json", path)),
                joint_names=joint_names,
                sensor_names=sensor_names,
                episode_id=summary["episode_id"],
            )
    except EpisodeError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as error:
        # h5py raises OSError/KeyError on damaged chunks, json ValueError on bad attributes.
        raise EpisodeError(f"{path}: damaged episode file ({type(error).__name__}: {error})") from error


def ListEpisodes(directory: str | os.PathLike, successful_only: bool = True, strict: bool = True) -> list[Path]:
    """Final episode files in ``directory``, sorted by number; hidden partial files are ignored.

    With ``successful_only`` only episodes whose ``success`` attribute is True. A file
    under a final name that cannot be opened raises EpisodeError when ``strict``,
    else it is skipped. Reads only attributes (use LoadEpisode for full validation).
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"episode directory {directory} does not exist")
    paths = sorted(
        (directory / name for name in os.listdir(directory) if _EPISODE_NAME.match(name)),
        key=lambda p: int(_EPISODE_NAME.match(p.name).group(1)),
    )
    listed = []
    for path in paths:
        try:
            with _OpenChecked(path) as f:
                success = bool(_Attr(f, "success", path))
        except EpisodeError:
            if strict:
                raise
            continue
        if success or not successful_only:
            listed.append(path)
    return listed


def _WriteJsonAtomic(path: Path, data: dict) -> None:
    fd, temp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        os.replace(temp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temp)
        raise


@contextlib.contextmanager
def _IndexLock(directory: Path):
    with open(directory / ".index.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _ScanIndex(directory: Path, known: dict[str, dict]) -> dict:
    episodes, invalid = [], []
    for name in sorted(n for n in os.listdir(directory) if _EPISODE_NAME.match(n)):
        if name in known:
            episodes.append(known[name])
            continue
        path = directory / name
        try:
            with _OpenChecked(path) as f:
                episodes.append(_Summary(f, path))
        except EpisodeError as error:
            invalid.append({"file": name, "error": str(error)})
    episodes.sort(key=lambda e: e["episode_id"])
    return {
        "format_version": FORMAT_VERSION,
        "num_episodes": len(episodes),
        "num_successful": sum(e["success"] for e in episodes),
        "episodes": episodes,
        "invalid": invalid,
    }


def _UpdateIndex(directory: Path) -> None:
    with _IndexLock(directory):
        known = {}
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
            old = json.loads((directory / INDEX_FILE).read_text())
            if old.get("format_version") == FORMAT_VERSION:
                known = {e["file"]: e for e in old["episodes"]}
        _WriteJsonAtomic(directory / INDEX_FILE, _ScanIndex(directory, known))


def RebuildIndex(directory: str | os.PathLike) -> dict:
    """Rewrites ``index.json`` from the episode files themselves and returns it.

    Files that cannot be read are listed under ``invalid`` with the reason.
    """
    directory = Path(directory)
    with _IndexLock(directory):
        index = _ScanIndex(directory, known={})
        _WriteJsonAtomic(directory / INDEX_FILE, index)
    return index
