import os

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import ImageRgba8U
from wbil.learning.episodes import SENSOR_NAMES, EpisodeMetadata, ListEpisodes, LoadEpisode
from wbil.systems.episode_recorder import EpisodeRecorder, EpisodeRecorderParams
from wbil.systems.messages import DOUBLE_SUPPORT, LEFT_SUPPORT, ContactMode, TablisCommand

PERIOD = 0.1


def _Image(value: int, width=128, height=96) -> ImageRgba8U:
    image = ImageRgba8U(width, height)
    image.mutable_data[:, :, 0] = value
    image.mutable_data[:, :, 1] = 2 * value
    image.mutable_data[:, :, 2] = 3
    image.mutable_data[:, :, 3] = 255
    return image


def _FixInputs(dut, context, k, recording, record_count, image=True):
    """Inputs for the sample at t = k * PERIOD; every signal carries k so samples can be told apart."""
    if image:
        dut.GetInputPort("head_camera_rgb_image").FixValue(context, _Image(k))
    for i, sensor in enumerate(SENSOR_NAMES):
        dut.GetInputPort(f"{sensor}_wrench_measured").FixValue(context, np.full(6, 10.0 * i + k))
    dut.GetInputPort("q_measured").FixValue(context, np.full(45, 0.01 * k))
    dut.GetInputPort("q_command").FixValue(context, np.full(45, 0.02 * k))
    mode = ContactMode(mode=LEFT_SUPPORT if k % 2 else DOUBLE_SUPPORT)
    dut.GetInputPort("contact_mode").FixValue(context, mode)
    command = TablisCommand(recording=recording, record_count=record_count)
    dut.GetInputPort("tablis_command").FixValue(context, command)


def _Run(dut, schedule, image=True):
    """schedule[k] = (recording, record_count) for the sample at k * PERIOD."""
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    for k, (recording, count) in enumerate(schedule):
        _FixInputs(dut, context, k, recording, count, image)
        if k == 0:
            simulator.Initialize()  # publishes the sample at t = 0
        else:
            simulator.AdvanceTo(k * PERIOD)
    return simulator


def test_records_only_while_recording(tmp_path):
    metadata = EpisodeMetadata(task="box_lift", scenario="box_lift", seed=4, operator="scripted", style={"speed": 1.2})
    dut = EpisodeRecorder(EpisodeRecorderParams(period=PERIOD), metadata)
    off, first, second = (False, 0), (True, 1), (True, 3)
    schedule = [off] * 3 + [first] * 4 + [(False, 2)] * 2 + [second] * 3
    _Run(dut, schedule)
    assert dut.num_closed_episodes == 1 and dut.recording
    paths = dut.Finish(tmp_path, {"success": True, "fell": False, "metrics": {"box_height": 0.2}})
    assert [p.name for p in paths] == ["episode_000000.h5", "episode_000001.h5"]
    assert ListEpisodes(tmp_path) == paths
    assert not [n for n in os.listdir(tmp_path) if n.endswith((".partial", ".claim"))]
    episodes = [LoadEpisode(p) for p in paths]
    for episode, ks in zip(episodes, ([3, 4, 5, 6], [9, 10, 11]), strict=True):
        ks = np.array(ks)
        np.testing.assert_allclose(episode.time, ks * PERIOD, atol=1e-9)
        np.testing.assert_array_equal(episode.image[:, 0, 0], np.stack([ks, 2 * ks, np.full_like(ks, 3)], axis=1))
        assert episode.image.shape == (len(ks), 96, 128, 3)
        np.testing.assert_allclose(episode.q_measured[:, 7], 0.01 * ks, rtol=1e-6)
        np.testing.assert_allclose(episode.q_command[:, 44], 0.02 * ks, rtol=1e-6)
        np.testing.assert_allclose(episode.wrench[:, 2, 5], 20.0 + ks)  # right_ankle, in sensor order
        np.testing.assert_array_equal(episode.contact_mode, ks % 2)  # 1: left support
        assert episode.metadata == metadata
        assert episode.success and not episode.fell and episode.metrics == {"box_height": 0.2}
    # Written episodes leave memory; nothing is written twice.
    assert dut.Finish(tmp_path, {"success": True}) == []


def test_stop_and_start_between_samples_splits_episodes(tmp_path):
    dut = EpisodeRecorder()
    # record_count jumps from 1 to 3 while `recording` looks continuously on at 10 Hz.
    _Run(dut, [(True, 1)] * 3 + [(True, 3)] * 2 + [(False, 4)] + [(True, 5)])
    # The last episode has a single sample: too short to keep.
    paths = dut.Finish(tmp_path, {"success": False, "fell": True})
    assert [len(LoadEpisode(p)) for p in paths] == [3, 2]
    assert dut.dropped_count == 1
    assert ListEpisodes(tmp_path) == [] and all(LoadEpisode(p).fell for p in paths)


def test_finish_while_recording_and_restart(tmp_path):
    dut = EpisodeRecorder()
    simulator = _Run(dut, [(True, 1)] * 4)
    assert len(dut.Finish(tmp_path / "a", {"success": True})) == 1
    # Still recording the same take: no new episode until the next record start.
    context = simulator.get_mutable_context()
    for k in range(4, 7):
        _FixInputs(dut, context, k, True, 1)
        simulator.AdvanceTo(k * PERIOD)
    assert not dut.recording and dut.num_closed_episodes == 0
    for k, (recording, count) in zip(range(7, 12), [(False, 2)] + [(True, 3)] * 4, strict=True):
        _FixInputs(dut, context, k, recording, count)
        simulator.AdvanceTo(k * PERIOD)
    (path,) = dut.Finish(tmp_path / "b", {"success": True})
    np.testing.assert_allclose(LoadEpisode(path).time, np.arange(8, 12) * PERIOD, atol=1e-9)


def test_unwritten_episodes_stay_in_memory(tmp_path):
    dut = EpisodeRecorder()
    _Run(dut, [(True, 1)] * 3 + [(False, 2)])
    blocked = tmp_path / "file"
    blocked.write_text("not a directory")
    with pytest.raises(OSError):
        dut.Finish(blocked, {"success": True})
    assert dut.num_closed_episodes == 1
    assert len(dut.Finish(tmp_path / "episodes", {"success": True})) == 1
    with pytest.raises(ValueError, match="unknown keys"):
        dut.Finish(tmp_path, {"succes": True})


def test_camera_errors_are_clear():
    dut = EpisodeRecorder()
    # Not recording: the camera is not needed.
    _Run(dut, [(False, 0)] * 2, image=False)
    with pytest.raises(RuntimeError, match="head_camera_rgb_image is not connected"):
        _Run(EpisodeRecorder(), [(True, 1)] * 2, image=False)
    dut = EpisodeRecorder()
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    _FixInputs(dut, context, 0, True, 1)
    dut.GetInputPort("head_camera_rgb_image").FixValue(context, _Image(0, width=64, height=48))
    with pytest.raises(ValueError, match="64x48"):
        simulator.Initialize()


def test_samples_before_the_first_render_are_skipped(tmp_path):
    dut = EpisodeRecorder()
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    _FixInputs(dut, context, 0, True, 1)
    # What the station's camera hold outputs before its first sample: all zeros.
    dut.GetInputPort("head_camera_rgb_image").FixValue(context, ImageRgba8U(128, 96))
    simulator.Initialize()
    for k in range(1, 4):
        _FixInputs(dut, context, k, True, 1)
        simulator.AdvanceTo(k * PERIOD)
    assert dut.unrendered_count == 1
    (path,) = dut.Finish(tmp_path, {"success": True})
    np.testing.assert_allclose(LoadEpisode(path).time, [0.1, 0.2, 0.3], atol=1e-9)


def test_records_the_executed_command_when_asked(tmp_path):
    """With record_executed the recorder has a q_executed port and every sample stores it."""
    dut = EpisodeRecorder(EpisodeRecorderParams(PERIOD, record_executed=True), EpisodeMetadata(task="box_lift"))
    assert not EpisodeRecorder().HasInputPort("q_executed")
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    for k in range(4):
        _FixInputs(dut, context, k, True, 1)
        dut.GetInputPort("q_executed").FixValue(context, np.full(45, -0.03 * k))
        if k == 0:
            simulator.Initialize()
        else:
            simulator.AdvanceTo(k * PERIOD)
    (path,) = dut.Finish(tmp_path, {"success": False, "fell": False, "metrics": {}})
    episode = LoadEpisode(path)
    assert episode.corrective
    np.testing.assert_allclose(episode.q_executed[:, 0], [-0.03 * k for k in range(4)], atol=1e-6)
    np.testing.assert_allclose(episode.q_command[:, 0], [0.02 * k for k in range(4)], atol=1e-6)
