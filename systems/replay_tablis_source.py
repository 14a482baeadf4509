"""Recording and replaying an operator stream (the TablisSource outputs over time).

An operator stream is a sampled OperatorState sequence, saved as one ``.npz`` file
(numpy's zip of arrays; no pickles) with these arrays, N samples, E = 4 end effectors in
``END_EFFECTORS`` order, B = 10 buttons in ``OPERATOR_BUTTONS`` order:

- ``format``: the string ``OPERATOR_STREAM_FORMAT`` (version of this layout);
- ``t`` (N,): sample times (s), strictly increasing;
- ``positions`` (N, E, 3): p_C of each end effector (m, cockpit frame);
- ``quaternions`` (N, E, 4): R_C as unit quaternions [w, x, y, z];
- ``triggers`` (N, 2): left, right (0..1);
- ``buttons`` (N, B) bool;
- ``valid`` (N,) bool;
- ``end_effectors`` (E,), ``button_names`` (B,): the names, for readers outside wbil.

``OperatorStreamRecorder`` samples a source's ``operator_state`` into memory and saves
the file atomically; ``LoadOperatorStream`` reads and checks one; ``ReplayTablisSource``
plays it back as a TablisSource.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem
from wbil.systems.messages import END_EFFECTORS, OPERATOR_BUTTONS, OperatorState, TablisSourceStatus
from wbil.systems.scripted_operator import OPERATOR_START
from wbil.systems.tablis_source import TablisSource

OPERATOR_STREAM_FORMAT = "wbil_operator_stream/1"

_ARRAYS = ("t", "positions", "quaternions", "triggers", "buttons", "valid")


class OperatorStreamError(ValueError):
    """An operator stream file is missing, unreadable or inconsistent (the message names it)."""


@dataclass
class OperatorStream:
    """A recorded operator stream (arrays as in the module doc)."""

    t: np.ndarray
    positions: np.ndarray
    quaternions: np.ndarray
    triggers: np.ndarray
    buttons: np.ndarray
    valid: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def Check(self, origin: str = "operator stream"):
        """Raises OperatorStreamError (naming ``origin``) unless shapes, order and values are sound."""
        n = len(self.t)
        expected = {
            "t": (n,),
            "positions": (n, len(END_EFFECTORS), 3),
            "quaternions": (n, len(END_EFFECTORS), 4),
            "triggers": (n, 2),
            "buttons": (n, len(OPERATOR_BUTTONS)),
            "valid": (n,),
        }
        if n == 0:
            raise OperatorStreamError(f"{origin}: no samples")
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise OperatorStreamError(f"{origin}: '{name}' has shape {getattr(self, name).shape}, expected {shape}")
        for name in ("t", "positions", "quaternions", "triggers"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise OperatorStreamError(f"{origin}: '{name}' has non-finite values")
        if np.any(np.diff(self.t) <= 0):
            raise OperatorStreamError(f"{origin}: sample times 't' are not strictly increasing")
        if np.any(np.linalg.norm(self.quaternions, axis=-1) < 1e-6):
            raise OperatorStreamError(f"{origin}: zero quaternion")

    def StateAt(self, k: int) -> OperatorState:
        """Sample ``k`` as an OperatorState (its recorded time)."""
        return OperatorState(
            X_C={name: _Pose(self.positions[k, i], self.quaternions[k, i]) for i, name in enumerate(END_EFFECTORS)},
            triggers=(float(self.triggers[k, 0]), float(self.triggers[k, 1])),
            buttons=tuple(bool(b) for b in self.buttons[k]),
            time=float(self.t[k]),
            valid=bool(self.valid[k]),
        )


def _Pose(p: np.ndarray, wxyz: np.ndarray) -> RigidTransform:
    return RigidTransform(RotationMatrix(Quaternion(wxyz / np.linalg.norm(wxyz))), p)


def _Slerp(q0: np.ndarray, q1: np.ndarray, s: float) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions (wxyz) along the shorter arc."""
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        # Nearly equal: the normalized lerp is accurate and avoids dividing by sin(~0).
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1.0 - s) * theta) * q0 + np.sin(s * theta) * q1) / np.sin(theta)


def SaveOperatorStream(stream: OperatorStream, path: str | Path) -> Path:
    """Writes ``stream`` to ``path`` (.npz) atomically: a temporary file in the same folder,
    renamed over ``path`` once complete, so a reader never sees half a file."""
    stream.Check("SaveOperatorStream")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(descriptor, "wb") as file:
            np.savez(
                file,
                format=np.array(OPERATOR_STREAM_FORMAT),
                end_effectors=np.array(END_EFFECTORS),
                button_names=np.array(OPERATOR_BUTTONS),
                **{name: getattr(stream, name) for name in _ARRAYS},
            )
            file.flush()
            os.fsync(file.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def LoadOperatorStream(path: str | Path) -> OperatorStream:
    """Reads and checks an operator stream file.

    Raises:
        FileNotFoundError: no such file.
        OperatorStreamError: not a readable .npz (corrupt, truncated), another format,
            missing arrays or inconsistent contents; the message names the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"operator stream {path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: np.array(data[name]) for name in data.files}
    except Exception as error:  # zipfile, zlib, numpy format and OS errors alike mean "unreadable"
        raise OperatorStreamError(f"operator stream {path}: unreadable ({type(error).__name__}: {error})") from error
    stream_format = str(arrays.get("format", ""))
    if stream_format != OPERATOR_STREAM_FORMAT:
        raise OperatorStreamError(
            f"operator stream {path}: format {stream_format!r}, expected {OPERATOR_STREAM_FORMAT!r}"
        )
    missing = [name for name in _ARRAYS if name not in arrays]
    if missing:
        raise OperatorStreamError(f"operator stream {path}: missing {', '.join(repr(m) for m in missing)}")
    if "end_effectors" in arrays and tuple(str(n) for n in arrays["end_effectors"]) != END_EFFECTORS:
        raise OperatorStreamError(f"operator stream {path}: end effectors {arrays['end_effectors']} != {END_EFFECTORS}")
    try:
        stream = OperatorStream(
            t=arrays["t"].astype(float),
            positions=arrays["positions"].astype(float),
            quaternions=arrays["quaternions"].astype(float),
            triggers=arrays["triggers"].astype(float),
            buttons=arrays["buttons"].astype(bool),
            valid=arrays["valid"].astype(bool),
        )
    except (TypeError, ValueError) as error:
        raise OperatorStreamError(f"operator stream {path}: bad array type ({error})") from error
    stream.Check(f"operator stream {path}")
    return stream


class OperatorStreamRecorder(LeafSystem):
    """Samples an ``operator_state`` input into memory at a fixed rate; ``Save`` writes it.

    .. pydrake_system::

        name: OperatorStreamRecorder
        input_ports:
        - operator_state

    Sampling is a periodic publish event from t = 0 (the samples are a log, kept in the
    system like Drake's VectorLogSink keeps its per-system log); each simulator
    initialization starts a new stream. Missing end effectors are recorded at
    OPERATOR_START.

    Args:
        period: sampling period (s); 0.01 is TABLIS's 100 Hz master rate.
    """

    def __init__(self, period: float = 0.01):
        super().__init__()
        if period <= 0:
            raise ValueError("OperatorStreamRecorder: period must be positive")
        self._period = period
        self._operator_state_port = self.DeclareAbstractInputPort(
            name="operator_state", model_value=AbstractValue.Make(OperatorState())
        )
        self._samples: list[tuple] = []
        self.DeclareInitializationPublishEvent(self._Restart)
        self.DeclarePeriodicPublishEvent(period_sec=period, offset_sec=0.0, publish=self._Sample)

    def num_samples(self) -> int:
        return len(self._samples)

    def Clear(self):
        self._samples.clear()

    def _Restart(self, context):
        self._samples.clear()

    def _Sample(self, context):
        t = context.get_time()
        if self._samples and t <= self._samples[-1][0]:
            return  # the same tick published twice (e.g. an initialization at t = 0)
        state = self._operator_state_port.Eval(context)
        poses = [state.X_C.get(name, OPERATOR_START[name]) for name in END_EFFECTORS]
        self._samples.append(
            (
                t,
                np.array([X.translation() for X in poses]),
                np.array([X.rotation().ToQuaternion().wxyz() for X in poses]),
                np.array(state.triggers, dtype=float),
                np.array(state.buttons, dtype=bool),
                bool(state.valid),
            )
        )

    def Stream(self) -> OperatorStream:
        """The samples so far as an OperatorStream."""
        if not self._samples:
            raise OperatorStreamError("OperatorStreamRecorder: nothing recorded yet")
        columns = list(zip(*self._samples, strict=True))
        return OperatorStream(
            t=np.array(columns[0], dtype=float),
            positions=np.stack(columns[1]),
            quaternions=np.stack(columns[2]),
            triggers=np.stack(columns[3]),
            buttons=np.stack(columns[4]),
            valid=np.array(columns[5], dtype=bool),
        )

    def Save(self, path: str | Path) -> Path:
        """Writes the stream to ``path`` (.npz, atomically); returns the path."""
        return SaveOperatorStream(self.Stream(), path)


class ReplayTablisSource(TablisSource):
    """Plays an operator stream back at the context time.

    .. pydrake_system::

        name: ReplayTablisSource
        input_ports:
        - feedback (optional, unused)
        output_ports:
        - operator_state
        - source_status

    At context time t the stream is read at s = t - ``time_offset``: positions and
    triggers interpolate linearly, quaternions by slerp, between the samples around s
    (when both are valid; else the earlier sample holds); buttons and ``valid`` hold
    the earlier sample. Before the first sample and after the last the nearest sample
    holds. ``operator_state.time`` is the context time. ``source_status.received``
    counts the samples played so far (never stale: a file does not drop out).

    Args:
        stream: an OperatorStream, or the path of a file to load (LoadOperatorStream).
        time_offset: context time (s) at which the stream's time 0 plays.
    """

    def __init__(self, stream: OperatorStream | str | Path, time_offset: float = 0.0):
        super().__init__()
        if not isinstance(stream, OperatorStream):
            stream = LoadOperatorStream(stream)
        else:
            stream.Check("ReplayTablisSource")
        self._stream = stream
        self._time_offset = float(time_offset)

    def stream(self) -> OperatorStream:
        return self._stream

    def _Index(self, s: float) -> int:
        """Index of the last sample at or before s (-1 before the first)."""
        return int(np.searchsorted(self._stream.t, s, side="right")) - 1

    def StateAt(self, t: float) -> OperatorState:
        """The replayed OperatorState at context time ``t``."""
        stream = self._stream
        s = t - self._time_offset
        k = self._Index(s)
        last = len(stream) - 1
        if k < 0 or k >= last or not (stream.valid[k] and stream.valid[k + 1]):
            state = stream.StateAt(min(max(k, 0), last))
        else:
            a = (s - stream.t[k]) / (stream.t[k + 1] - stream.t[k])
            p = (1 - a) * stream.positions[k] + a * stream.positions[k + 1]
            triggers = (1 - a) * stream.triggers[k] + a * stream.triggers[k + 1]
            X_C = {
                name: _Pose(p[i], _Slerp(stream.quaternions[k, i], stream.quaternions[k + 1, i], a))
                for i, name in enumerate(END_EFFECTORS)
            }
            state = OperatorState(
                X_C=X_C,
                triggers=(float(triggers[0]), float(triggers[1])),
                buttons=tuple(bool(b) for b in stream.buttons[k]),
                valid=True,
            )
        state.time = t
        return state

    def _CalcOperatorState(self, context, output):
        output.set_value(self.StateAt(context.get_time()))

    def _CalcSourceStatus(self, context, output):
        k = self._Index(context.get_time() - self._time_offset)
        played = max(0, min(k + 1, len(self._stream)))
        last_time = float(self._stream.t[k]) + self._time_offset if k >= 0 else -1.0
        output.set_value(TablisSourceStatus(received=played, last_receive_time=last_time))
