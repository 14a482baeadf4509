"""The grasp clock in s (learning/grasp_clock.py): its values, training with it, and the
policy stepping it from its own input commands as the training did from the recorded ones."""

import math

import numpy as np
import pytest
import torch
from wbil.learning.checkpoint import CheckpointError, LoadRun
from wbil.learning.config import AutoEncoderConfig, PBLSTMConfig, TrainConfig
from wbil.learning.episodes import ListEpisodes, LoadEpisode, WriteEpisode
from wbil.learning.grasp_clock import ClockSeries, ClockThresholds, GraspClock, HandClosure
from wbil.learning.policy import LoadPolicy
from wbil.learning.synthetic import MakeSyntheticEpisode
from wbil.learning.train import Train
from wbil.models.jaxon import JOINT_NAMES, LEFT_HAND_JOINT_NAMES, RIGHT_HAND_JOINT_NAMES

RIGHT = [JOINT_NAMES.index(name) for name in RIGHT_HAND_JOINT_NAMES]
LEFT = [JOINT_NAMES.index(name) for name in LEFT_HAND_JOINT_NAMES]


def _Commands(right_closed_steps, length=12, closed=0.8):
    """(length, 45) commands: the right hand's fingers at ``closed`` on the given steps."""
    u = np.zeros((length, len(JOINT_NAMES)), np.float32)
    for t in right_closed_steps:
        u[t, RIGHT] = closed
    return u


def test_the_clock_rises_from_the_close_saturates_and_resets_on_opening():
    u = _Commands(range(3, 9))  # closed at steps 3-8, open again at 9
    clock = ClockSeries(u, thresholds=[0.4, math.inf], period_s=0.1, horizon_s=0.4)
    assert clock.shape == (12, 2) and clock.dtype == np.float32
    right = clock[:, 0]
    np.testing.assert_allclose(right[:3], -1.0)
    # The close's own step counts one period: -1 + 2 * 0.1 / 0.4.
    np.testing.assert_allclose(right[3:9], [-0.5, 0.0, 0.5, 1.0, 1.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(right[9:], -1.0)
    np.testing.assert_allclose(clock[:, 1], -1.0)  # a hand that never closes


def test_thresholds_are_the_middle_of_each_hands_range_and_inf_for_a_still_hand():
    u = _Commands(range(2, 5), closed=0.8)
    u[:, LEFT] = 0.05  # moves less than CLOSED_FINGER_RANGE_RAD
    u[0, LEFT] = 0.0
    thresholds = ClockThresholds([u, _Commands([], length=3)])
    assert thresholds[0] == pytest.approx(0.4) and thresholds[1] == math.inf
    np.testing.assert_allclose(HandClosure(u)[3], [0.8, 0.05])
    with pytest.raises(ValueError, match="whole-body"):
        HandClosure(np.zeros(10))


def test_a_non_finite_command_leaves_the_clock_and_bad_settings_are_refused():
    clock = GraspClock([0.4, math.inf], period_s=0.1, horizon_s=1.0)
    closed = _Commands([0], length=1)[0]
    clock.Step(closed)
    before = clock.Step(closed).copy()
    bad = closed.copy()
    bad[RIGHT[0]] = np.nan
    np.testing.assert_array_equal(clock.Step(bad), before)
    saved = clock.Save()
    clock.Step(closed)
    clock.Restore(saved)
    np.testing.assert_array_equal(clock.Value(), before)
    for kwargs in ({"period_s": 0.0, "horizon_s": 1.0}, {"period_s": 0.1, "horizon_s": math.nan}):
        with pytest.raises(ValueError, match="finite and > 0"):
            GraspClock([0.4, 0.4], **kwargs)
    with pytest.raises(ValueError, match="2 thresholds"):
        GraspClock([0.4], 0.1, 1.0)


@pytest.fixture(scope="module")
def clock_run(tmp_path_factory):
    """A small Train run with the grasp clock on synthetic demonstrations (whose hands close)."""
    data = tmp_path_factory.mktemp("episodes")
    for k in range(3):
        WriteEpisode(data, MakeSyntheticEpisode(length=40, seed=k, style={"speed": 3.0 + 0.5 * k}))
    out = tmp_path_factory.mktemp("run")
    config = TrainConfig(
        autoencoder=AutoEncoderConfig(channels=[8, 8, 8, 8]),
        autoencoder_frames_per_epoch=0,
        autoencoder_epochs=1,
        pblstm=PBLSTMConfig(input_widths=[16] * 4, lstm_hidden=16, output_widths=[16] * 3),
        num_threads=1,
        ensemble=1,
        epochs=2,
        batch=3,
        seq_length=10,
        figures=False,
        trim_idle_start=False,
        grasp_clock_s=1.5,
    )
    summary = Train(data, out, config, progress=False)
    return data, out, summary


def test_training_with_the_clock_appends_it_to_s_and_the_run_keeps_its_setting(clock_run):
    data, out, summary = clock_run
    assert summary["config"]["grasp_clock_s"] == 1.5
    run = LoadRun(out)
    assert run.pblstm.config.state_dim == 12 + 24 + 2
    assert run.grasp_clock["horizon_s"] == 1.5 and run.grasp_clock["period_s"] == pytest.approx(0.1)
    episodes = [LoadEpisode(p, images=False) for p in ListEpisodes(data)]
    assert run.grasp_clock["thresholds"] == pytest.approx(ClockThresholds([e.q_command for e in episodes]))
    assert all(math.isfinite(t) for t in run.grasp_clock["thresholds"])  # both hands close
    # The state statistics cover the clock: it spans -1 .. 1 in the demonstrations.
    clocks = np.concatenate([ClockSeries(e.q_command, **run.grasp_clock) for e in episodes])
    assert clocks.min() == -1.0 and clocks.max() > -1.0
    mean = run.state_normalizer.mean[-2:]
    assert np.all(mean > -1.0) and np.all(mean < 1.0)


def test_the_policy_steps_the_clock_from_its_input_commands_as_training_did(clock_run):
    data, out, _ = clock_run
    policy = LoadPolicy(out)
    episode = LoadEpisode(ListEpisodes(data)[0])
    expected = ClockSeries(episode.q_command, **policy.run.grasp_clock)
    assert expected[:, 0].max() > -1.0  # the episode closes its hand
    policy.Reset()
    seen = []
    for t in range(len(episode)):
        state = policy._StateVector(episode.image[t], episode.wrench[t], episode.q_command[t])
        seen.append(policy.run.state_normalizer.Denormalize(state)[-2:].numpy())
    np.testing.assert_allclose(np.array(seen), expected, atol=1e-5)
    # In the loop: the first step's input command is the one given to Reset; the clock
    # then follows the policy's own output, and a new episode starts it over.
    policy.Reset(command=episode.q_command[-1].astype(np.float64))
    q_next = policy.Step(episode.image[0], episode.wrench[0], episode.q_measured[0])
    assert q_next.shape == (len(JOINT_NAMES),) and np.all(np.isfinite(q_next))
    clock = policy._clock.Value()
    reference = GraspClock(**policy.run.grasp_clock)
    np.testing.assert_allclose(clock, reference.Step(episode.q_command[-1]))
    policy.Reset()
    np.testing.assert_allclose(policy._clock.Value(), -1.0)
    with pytest.raises(ValueError, match="input command"):
        policy._StateVector(episode.image[0], episode.wrench[0])


def test_a_damaged_clock_setting_is_refused_and_the_clock_needs_no_free_run(clock_run, tmp_path):
    _, out, _ = clock_run
    import shutil

    damaged = tmp_path / "damaged"
    shutil.copytree(out, damaged)
    checkpoint = torch.load(damaged / "pblstm.pt", weights_only=True)
    checkpoint["grasp_clock"] = {"thresholds": [0.4], "period_s": 0.1, "horizon_s": 1.0}
    torch.save(checkpoint, damaged / "pblstm.pt")
    with pytest.raises(CheckpointError, match="grasp clock"):
        LoadRun(damaged)
    with pytest.raises(ValueError, match="free-run"):
        Train(clock_run[0], tmp_path / "x", TrainConfig(grasp_clock_s=1.0, free_run=0.5), progress=False)
    with pytest.raises(ValueError, match="grasp_clock_s"):
        Train(clock_run[0], tmp_path / "x", TrainConfig(grasp_clock_s=-1.0), progress=False)
