"""A network operator source: a real TABLIS-like device streaming over LCM.

The device publishes ``operator_state_t`` (systems/lcmtypes/operator_state_t.lcm) on
``WBIL_OPERATOR_STATE`` at its own rate; this system polls the LCM socket at its
``period``, decodes and checks every message, and outputs the latest accepted one. It
publishes the robot's end-effector wrenches back as ``operator_feedback_t`` on
``WBIL_OPERATOR_FEEDBACK`` (bilateral control). Message definitions, URLs and the
handling of bad input: docs/operator_sources.md.

Why a direct subscription with the ``lcm`` package instead of Drake's LCM systems:
LcmSubscriberSystem keeps only the newest raw message between updates and decodes it
inside the update, so it can neither count every received and rejected message nor
survive a malformed payload (the decode error would abort the simulation), and it does
not record when a sample arrived. And pydrake's ``DrakeLcm.Subscribe`` returns no
subscription handle, so its queue stays at DrakeLcm's default depth of one message
between ``HandleSubscriptions`` calls: over UDP the receive thread then discards all but
the oldest message of each polling period (measured here: 1 of 100 messages queued
while not polling), which would hand a 1 kHz device's oldest sample to the robot and
make the counters meaningless. ``lcm.LCM`` (the same C library) lets the subscription
queue grow (``set_queue_capacity``). Its handler only queues the raw bytes; the periodic
unrestricted update dispatches everything pending without blocking, decodes the queue in
arrival order and stamps each accepted sample with the context time. Staleness is then
a comparison of simulation times, deterministic for a given arrival pattern, and the
diagram needs no LcmInterfaceSystem.

The queue lives in the system, not the context (messages arrive from outside the
simulation), so one system should be driven by one simulator context at a time.
"""

from __future__ import annotations

import copy
import struct
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np
from lcm import LCM
from pydrake.common.eigen_geometry import Quaternion
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from wbil.systems.lcmtypes import OPERATOR_FEEDBACK_CHANNEL, OPERATOR_STATE_CHANNEL
from wbil.systems.lcmtypes.wbil_lcm import operator_feedback_t, operator_state_t
from wbil.systems.messages import END_EFFECTORS, OperatorFeedback, OperatorState, TablisSourceStatus
from wbil.systems.scripted_operator import OPERATOR_START
from wbil.systems.tablis_source import TablisSource

# LCM's default multicast URL; ttl=0 keeps packets on this host, ttl=1 reaches the LAN
# (a device on another machine). Pass it as LcmTablisSourceParams.lcm_url.
DEVICE_LCM_URL = "udpm://239.255.76.67:7667?ttl=0"

_STATE_MESSAGE_SIZE = len(operator_state_t().encode())
# Raw messages kept between two updates; older ones are dropped (and counted as
# rejected) if a flood outruns the polling.
_MAX_PENDING = 1000


@dataclass
class LcmTablisSourceParams:
    """Args of LcmTablisSource."""

    # LCM URL. "memq://" is in-process (tests, a device simulated in the same Python
    # process); a real device: DEVICE_LCM_URL ("udpm://239.255.76.67:7667?ttl=0" on this
    # host, ttl=1 across the LAN). "" means LCM's default (LCM_DEFAULT_URL or udpm).
    lcm_url: str = "memq://"
    # Channel the device publishes operator_state_t on.
    state_channel: str = OPERATOR_STATE_CHANNEL
    # Channel this system publishes operator_feedback_t on.
    feedback_channel: str = OPERATOR_FEEDBACK_CHANNEL
    # Polling / update period (s): the paper's master side runs at 100 Hz.
    period: float = 0.01
    # The output is invalid (and ``stale`` set) once the last accepted message is older
    # than this (s, simulation clock).
    stale_timeout: float = 0.2
    # Period (s) of the feedback publication (only while ``feedback`` is connected).
    feedback_period: float = 0.01


@dataclass
class _LcmSourceState:
    """Abstract state: the latest accepted sample, when it arrived, and the counters."""

    # Latest accepted sample as the device sent it (``valid`` is the device's flag).
    sample: OperatorState
    status: TablisSourceStatus = field(default_factory=TablisSourceStatus)
    # Device clock of the latest accepted sample (us); None before the first.
    last_utime: int | None = None
    # Context time the source started listening (staleness counts from here before the
    # first sample, so a device that never connects also reads stale).
    start_time: float = 0.0


def OperatorStateToLcm(state: OperatorState, utime: int = 0) -> operator_state_t:
    """An OperatorState as the device message (missing end effectors at OPERATOR_START)."""
    msg = operator_state_t()
    msg.utime = int(utime)
    for i, name in enumerate(END_EFFECTORS):
        X = state.X_C.get(name, OPERATOR_START[name])
        msg.position[i] = [float(v) for v in X.translation()]
        msg.quaternion[i] = [float(v) for v in X.rotation().ToQuaternion().wxyz()]
    msg.triggers = [float(v) for v in state.triggers]
    msg.buttons = [bool(b) for b in state.buttons]
    msg.valid = bool(state.valid)
    return msg


def DecodeOperatorState(data: bytes) -> tuple[OperatorState, int]:
    """Decodes and checks one ``operator_state_t`` payload; returns (state, utime).

    Raises ValueError with a one-line reason for a payload of the wrong size or type
    (fingerprint), non-finite numbers or a zero quaternion. Quaternions are normalized,
    triggers clipped to [0, 1]; ``time`` is left 0 (the receiver stamps it).
    """
    if len(data) != _STATE_MESSAGE_SIZE:
        raise ValueError(f"malformed: {len(data)} bytes, an operator_state_t has {_STATE_MESSAGE_SIZE}")
    try:
        msg = operator_state_t.decode(data)
    except (ValueError, struct.error) as error:
        raise ValueError(f"malformed: not an operator_state_t ({error})") from error
    positions = np.asarray(msg.position, dtype=float)
    quaternions = np.asarray(msg.quaternion, dtype=float)
    triggers = np.asarray(msg.triggers, dtype=float)
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(quaternions)) and np.all(np.isfinite(triggers))):
        raise ValueError("non-finite value in operator_state_t")
    norms = np.linalg.norm(quaternions, axis=1)
    if np.any(norms < 1e-6):
        raise ValueError("zero quaternion in operator_state_t")
    X_C = {
        name: RigidTransform(RotationMatrix(Quaternion(quaternions[i] / norms[i])), positions[i])
        for i, name in enumerate(END_EFFECTORS)
    }
    state = OperatorState(
        X_C=X_C,
        triggers=tuple(float(v) for v in np.clip(triggers, 0.0, 1.0)),
        buttons=tuple(bool(b) for b in msg.buttons),
        valid=bool(msg.valid),
    )
    return state, int(msg.utime)


def OperatorFeedbackToLcm(feedback: OperatorFeedback, utime: int = 0) -> operator_feedback_t:
    """An OperatorFeedback as the device message. Missing or non-finite wrenches go out as
    zeros: a device must never be asked to render NaN."""
    msg = operator_feedback_t()
    msg.utime = int(utime)
    for i, name in enumerate(END_EFFECTORS):
        wrench = np.asarray(feedback.wrenches.get(name, np.zeros(6)), dtype=float).reshape(-1)
        if wrench.shape != (6,) or not np.all(np.isfinite(wrench)):
            wrench = np.zeros(6)
        msg.wrench[i] = [float(v) for v in wrench]
    msg.gain = float(feedback.gain) if np.isfinite(feedback.gain) else 0.0
    return msg


def DecodeOperatorFeedback(data: bytes) -> OperatorFeedback:
    """Decodes an ``operator_feedback_t`` payload (the device's side; tests)."""
    msg = operator_feedback_t.decode(data)
    wrenches = {name: np.array(msg.wrench[i], dtype=float) for i, name in enumerate(END_EFFECTORS)}
    return OperatorFeedback(wrenches=wrenches, gain=float(msg.gain), time=msg.utime * 1e-6)


class LcmTablisSource(TablisSource):
    """Operator state from a device over LCM, force feedback back to it (see module doc).

    .. pydrake_system::

        name: LcmTablisSource
        input_ports:
        - feedback (optional)
        output_ports:
        - operator_state
        - source_status

    ``operator_state`` is the latest accepted message, stamped with the context time it
    arrived; it is valid while the device says so and the message is younger than
    ``stale_timeout``, and keeps the last poses (OPERATOR_START before the first message)
    when invalid. Malformed or non-finite messages, and messages older (device clock)
    than the accepted one while the stream is live, are rejected and counted in
    ``source_status`` (received, rejected, last_error, stale, stale_events). Both outputs
    are a zero-order hold of the last update. ``feedback`` (an OperatorFeedback), when
    connected, is published on the feedback channel every ``feedback_period``.

    Args:
        params: LcmTablisSourceParams.
        lcm: an ``lcm.LCM`` to use instead of one made from ``params.lcm_url`` (e.g. a
            memq:// instance that a test or an in-process device also publishes on).
    """

    def __init__(self, params: LcmTablisSourceParams | None = None, lcm: LCM | None = None):
        super().__init__()
        self._params = params or LcmTablisSourceParams()
        if self._params.period <= 0 or self._params.feedback_period <= 0 or self._params.stale_timeout <= 0:
            raise ValueError("LcmTablisSource: period, feedback_period and stale_timeout must be positive")
        self._lcm = lcm if lcm is not None else LCM(self._params.lcm_url)
        self._pending: deque[bytes] = deque(maxlen=_MAX_PENDING)
        self._arrived = 0
        self._subscription = self._lcm.subscribe(self._params.state_channel, self._OnMessage)
        self._subscription.set_queue_capacity(_MAX_PENDING)

        initial = _LcmSourceState(sample=OperatorState(X_C=dict(OPERATOR_START), valid=False))
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))

        self.DeclareInitializationUnrestrictedUpdateEvent(self._Initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            period_sec=self._params.period, offset_sec=0.0, update=self._UpdateFromMessages
        )
        self.DeclarePeriodicPublishEvent(
            period_sec=self._params.feedback_period, offset_sec=0.0, publish=self._PublishFeedback
        )

    @property
    def params(self) -> LcmTablisSourceParams:
        return self._params

    def lcm(self) -> LCM:
        """The LCM instance this source listens and publishes on."""
        return self._lcm

    # ------------------------------------------------------------------ receive
    def _OnMessage(self, channel: str, data: bytes):
        self._pending.append(bytes(data))
        self._arrived += 1

    def _DispatchPending(self) -> str:
        """Runs the handler on every message waiting in LCM (bounded, never blocks); returns
        an error line if LCM failed."""
        try:
            for _ in range(_MAX_PENDING):
                if self._lcm.handle_timeout(0) <= 0:
                    break
        except OSError as error:
            return f"{self._params.state_channel}: LCM error ({error})"
        return ""

    def _TakePending(self) -> tuple[list[bytes], int]:
        """The queued payloads and how many were dropped since the last call."""
        pending = list(self._pending)
        dropped = self._arrived - len(pending)
        self._pending.clear()
        self._arrived = 0
        return pending, dropped

    def _Initialize(self, context, state):
        s = copy.copy(context.get_abstract_state(self._state_index).get_value())
        s.start_time = context.get_time()
        state.get_mutable_abstract_state(self._state_index).set_value(s)
        self._UpdateFromMessages(context, state)

    def _UpdateFromMessages(self, context, state):
        p = self._params
        now = context.get_time()
        s = copy.copy(state.get_abstract_state(self._state_index).get_value())
        status = replace(s.status)
        network_error = self._DispatchPending()
        pending, dropped = self._TakePending()
        if network_error:
            status.last_error = network_error
        if dropped > 0:
            status.rejected += dropped
            status.last_error = f"{dropped} messages dropped (more than {_MAX_PENDING} per update)"
        for data in pending:
            try:
                sample, utime = DecodeOperatorState(data)
            except ValueError as error:
                status.rejected += 1
                status.last_error = f"{p.state_channel}: {error}"
                continue
            # A stale stream may have restarted with a fresh device clock, so order is only
            # enforced while the stream is live.
            if s.last_utime is not None and utime < s.last_utime and not status.stale:
                status.rejected += 1
                status.last_error = f"{p.state_channel}: out of order (utime {utime} < {s.last_utime})"
                continue
            sample.time = now
            s.sample, s.last_utime = sample, utime
            status.received += 1
            status.last_receive_time = now
            status.stale = False
        since = status.last_receive_time if status.last_receive_time >= 0 else s.start_time
        stale = now - since > p.stale_timeout
        if stale and not status.stale:
            status.stale_events += 1
            status.last_error = f"{p.state_channel}: no message for more than {p.stale_timeout} s"
        status.stale = stale
        s.status = status
        state.get_mutable_abstract_state(self._state_index).set_value(s)

    # ------------------------------------------------------------------ outputs
    def _CalcOperatorState(self, context, output):
        s = context.get_abstract_state(self._state_index).get_value()
        sample = s.sample
        valid = sample.valid and not s.status.stale and s.status.last_receive_time >= 0
        output.set_value(
            OperatorState(
                X_C=dict(sample.X_C),
                triggers=sample.triggers,
                buttons=sample.buttons,
                time=sample.time,
                valid=valid,
            )
        )

    def _CalcSourceStatus(self, context, output):
        output.set_value(replace(context.get_abstract_state(self._state_index).get_value().status))

    # ----------------------------------------------------------------- feedback
    def _PublishFeedback(self, context):
        feedback = self.EvalFeedback(context)
        if feedback is None:
            return
        msg = OperatorFeedbackToLcm(feedback, utime=round(context.get_time() * 1e6))
        self._lcm.publish(self._params.feedback_channel, msg.encode())
