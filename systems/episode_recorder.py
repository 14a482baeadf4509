"""The EpisodeRecorder: samples the demonstration signals while the operator records."""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U
from wbil.learning.episodes import (
    CONTACT_MODE_CODES,
    IMAGE_HEIGHT,
    IMAGE_WIDTH,
    SENSOR_NAMES,
    Episode,
    EpisodeError,
    EpisodeMetadata,
    WriteEpisode,
)
from wbil.models.jaxon import JOINT_NAMES
from wbil.systems.messages import ContactMode, TablisCommand


@dataclass
class EpisodeRecorderParams:
    """Args of EpisodeRecorder."""

    # Sampling period (s); the paper records at the camera rate, 10 Hz.
    period: float = 0.1
    # Also record the joint command the robot executed (input port ``q_executed``), for
    # corrective episodes in which a policy drives the robot and ``q_command`` is the
    # demonstrator's label (Episode.q_executed).
    record_executed: bool = False


@dataclass
class _Buffer:
    """Samples of one episode, kept in memory until Finish writes them."""

    record_count: int
    time: list = field(default_factory=list)
    image: list = field(default_factory=list)
    wrench: list = field(default_factory=list)
    q_measured: list = field(default_factory=list)
    q_command: list = field(default_factory=list)
    contact_mode: list = field(default_factory=list)
    q_executed: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.time)


class EpisodeRecorder(LeafSystem):
    """Records demonstrations (paper: RGB image and whole-body joint command, plus the
    wrist and ankle wrenches, joint encoders and contact mode) at a fixed rate.

    A periodic publish event samples every input while ``tablis_command.recording`` is
    True. A rising edge of ``recording`` (or a change of ``record_count``, for a stop and
    start between two samples) opens a new episode; a falling edge closes it. Closed
    episodes stay in memory until ``Finish`` adds the run's outcome and writes each one
    with WriteEpisode (atomically: a crash loses only what is not yet written). Episodes
    with fewer than two samples are dropped (``dropped_count``). Samples before the
    camera's first render (an all-zero image, alpha 0, as the station's camera hold
    starts) are skipped (``unrendered_count``). Episodes that fail the
    file format's checks (non-finite values) are not written, and ``rejected`` says why.

    The samples live in the system object, not in the context (a recorder, like Drake's
    loggers kept outside the state to avoid copying images on every step): use one
    recorder per simulation.

    .. pydrake_system::

        name: EpisodeRecorder
        input_ports:
        - head_camera_rgb_image
        - right_wrist_wrench_measured
        - left_wrist_wrench_measured
        - right_ankle_wrench_measured
        - left_ankle_wrench_measured
        - q_measured
        - q_command
        - contact_mode
        - tablis_command
        - q_executed (with params.record_executed)

    Args:
        params: EpisodeRecorderParams.
        metadata: task, scenario, seed, operator and style written with every episode
            (also settable with SetMetadata before Finish).
    """

    def __init__(self, params: EpisodeRecorderParams | None = None, metadata: EpisodeMetadata | None = None):
        super().__init__()
        self._params = params or EpisodeRecorderParams()
        self._metadata = copy.deepcopy(metadata) if metadata is not None else EpisodeMetadata()
        self._image_port = self.DeclareAbstractInputPort(
            name="head_camera_rgb_image", model_value=AbstractValue.Make(ImageRgba8U(IMAGE_WIDTH, IMAGE_HEIGHT))
        )
        self._wrench_ports = [
            self.DeclareVectorInputPort(name=f"{sensor}_wrench_measured", size=6) for sensor in SENSOR_NAMES
        ]
        self._q_measured_port = self.DeclareVectorInputPort(name="q_measured", size=len(JOINT_NAMES))
        self._q_command_port = self.DeclareVectorInputPort(name="q_command", size=len(JOINT_NAMES))
        self._contact_mode_port = self.DeclareAbstractInputPort(
            name="contact_mode", model_value=AbstractValue.Make(ContactMode())
        )
        self._tablis_command_port = self.DeclareAbstractInputPort(
            name="tablis_command", model_value=AbstractValue.Make(TablisCommand())
        )
        self._q_executed_port = (
            self.DeclareVectorInputPort(name="q_executed", size=len(JOINT_NAMES))
            if self._params.record_executed
            else None
        )
        self.DeclarePeriodicPublishEvent(period_sec=self._params.period, offset_sec=0.0, publish=self._Sample)
        self._closed: list[_Buffer] = []
        self._current: _Buffer | None = None
        self._was_recording = False
        self._last_record_count = None
        self.dropped_count = 0
        # Samples skipped because the camera had not delivered a render yet.
        self.unrendered_count = 0
        self.rejected: list[str] = []

    def SetMetadata(self, metadata: EpisodeMetadata) -> None:
        """Metadata written with every episode that Finish writes from now on."""
        self._metadata = copy.deepcopy(metadata)

    @property
    def metadata(self) -> EpisodeMetadata:
        return copy.deepcopy(self._metadata)

    @property
    def num_closed_episodes(self) -> int:
        return len(self._closed)

    @property
    def recording(self) -> bool:
        """An episode is open (the last sample saw ``recording``)."""
        return self._current is not None

    def _Close(self) -> None:
        if self._current is not None:
            if len(self._current) >= 2:
                self._closed.append(self._current)
            else:
                self.dropped_count += 1
        self._current = None

    def _Sample(self, context):
        command = self._tablis_command_port.Eval(context)
        recording = bool(command.recording)
        if recording and (not self._was_recording or command.record_count != self._last_record_count):
            self._Close()
            self._current = _Buffer(record_count=command.record_count)
        elif not recording:
            self._Close()
        self._was_recording = recording
        self._last_record_count = command.record_count
        if self._current is None:
            return
        if not self._image_port.HasValue(context):
            raise RuntimeError("EpisodeRecorder: head_camera_rgb_image is not connected (enable the head camera)")
        image = self._image_port.Eval(context)
        if (image.width(), image.height()) != (IMAGE_WIDTH, IMAGE_HEIGHT):
            raise ValueError(
                f"EpisodeRecorder: the camera image is {image.width()}x{image.height()}, "
                f"episodes hold {IMAGE_WIDTH}x{IMAGE_HEIGHT}"
            )
        if not image.data[:, :, 3].any():
            # The camera hold has not sampled a render yet (renders are opaque, alpha 255).
            self.unrendered_count += 1
            return
        buffer = self._current
        buffer.time.append(context.get_time())
        buffer.image.append(np.array(image.data[:, :, :3], dtype=np.uint8))
        buffer.wrench.append(np.stack([port.Eval(context) for port in self._wrench_ports]).astype(np.float32))
        buffer.q_measured.append(np.asarray(self._q_measured_port.Eval(context), dtype=np.float32))
        buffer.q_command.append(np.asarray(self._q_command_port.Eval(context), dtype=np.float32))
        buffer.contact_mode.append(CONTACT_MODE_CODES[self._contact_mode_port.Eval(context).mode])
        if self._q_executed_port is not None:
            buffer.q_executed.append(np.asarray(self._q_executed_port.Eval(context), dtype=np.float32))

    def Finish(self, directory: str | os.PathLike, outcome: dict) -> list[Path]:
        """Writes every closed episode (and the open one, closed at its last sample) into
        ``directory`` with the run's ``outcome`` and returns the paths; the written
        episodes leave memory. A new episode opens only at the next record start.

        Args:
            directory: the episode folder.
            outcome: ``success`` (bool), ``fell`` (bool), ``metrics`` (JSON-serializable dict).
        """
        unknown = set(outcome) - {"success", "fell", "metrics"}
        if unknown:
            raise ValueError(f"outcome has unknown keys {sorted(unknown)} (expected success, fell, metrics)")
        self._Close()
        paths = []
        while self._closed:
            buffer = self._closed[0]
            episode = Episode(
                time=np.array(buffer.time, dtype=np.float64),
                image=np.stack(buffer.image),
                wrench=np.stack(buffer.wrench),
                q_measured=np.stack(buffer.q_measured),
                q_command=np.stack(buffer.q_command),
                contact_mode=np.array(buffer.contact_mode, dtype=np.int8),
                metadata=copy.deepcopy(self._metadata),
                success=bool(outcome.get("success", False)),
                fell=bool(outcome.get("fell", False)),
                metrics=dict(outcome.get("metrics", {})),
                q_executed=np.stack(buffer.q_executed) if self._q_executed_port is not None else None,
            )
            try:
                paths.append(WriteEpisode(directory, episode))
            except (ValueError, EpisodeError) as error:
                # e.g. a non-finite command was recorded: keep the other episodes.
                self.rejected.append(f"episode from t={buffer.time[0]:.2f} s: {error}")
            self._closed.pop(0)
        return paths
