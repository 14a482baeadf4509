import dataclasses
import json
import time

import numpy as np
import pytest
import torch
from wbil.learning.checkpoint import LoadRun
from wbil.learning.config import (
    AUTOENCODER_FILE,
    PBLSTM_FILE,
    SUMMARY_FILE,
    AutoEncoderConfig,
    PBLSTMConfig,
    TrainConfig,
)
from wbil.learning.episodes import ListEpisodes, LoadEpisode, WriteEpisode
from wbil.learning.models import PBLSTM, Normalizer
from wbil.learning.synthetic import MakeSyntheticEpisode
from wbil.learning.train import MakeSequences, TeacherForcedMse, Train, TrainEnsemble, TrainPBLSTM

SMALL = PBLSTMConfig(input_widths=[32] * 4, lstm_hidden=32, output_widths=[32] * 3)


def _SmallConfig(channels=(8, 8, 8, 8), **overrides) -> TrainConfig:
    """A TrainConfig with small networks, every frame per autoencoder epoch, one thread and
    one PB-LSTM (unless ``overrides`` say otherwise)."""
    return TrainConfig(
        **{
            "autoencoder": AutoEncoderConfig(channels=list(channels)),
            "autoencoder_frames_per_epoch": 0,
            "pblstm": SMALL,
            "num_threads": 1,
            "ensemble": 1,
            **overrides,
        }
    )


def _StyleDemos(count_per_style=4, length=60, seed=0):
    """Demos whose dynamics differ by a style parameter (the oscillation frequency): every
    demo starts at the same (s, u), so only p can tell the network which way it goes."""
    rng = np.random.default_rng(seed)
    states, commands, styles = [], [], []
    for style, omega in enumerate((0.12, 0.3)):
        for _ in range(count_per_style):
            t = np.arange(length)
            amplitude = rng.uniform(0.9, 1.1)
            phase = omega * t
            commands.append(
                np.stack([amplitude * np.sin(phase + k * 0.4) for k in range(6)], axis=1).astype(np.float32)
            )
            states.append(np.stack([np.cos(phase + k) for k in range(4)], axis=1).astype(np.float32))
            styles.append(style)
    return states, commands, np.array(styles)


def test_pb_learns_the_demonstrators_style():
    # One thread: the net is small, and a second OpenMP thread spins badly when the machine is busy.
    torch.set_num_threads(1)
    states, commands, styles = _StyleDemos()
    state_normalizer = Normalizer.Fit(np.concatenate(states), 1e-2)
    command_normalizer = Normalizer.Fit(np.concatenate(commands), 1e-2)
    sequences = MakeSequences(states, commands, state_normalizer, command_normalizer)
    # Plain teacher forcing (no observation hold): the PB alone must tell the styles apart.
    config = TrainConfig(
        pblstm=SMALL, epochs=250, lr=3e-3, pb_lr=3e-2, batch=8, seq_length=30, input_noise=0.0, state_hold=0.0
    )
    model, history = TrainPBLSTM(sequences, config, progress=False)
    assert history["loss"][-1] < 0.2 * history["loss"][0]
    pb = model.pb.detach().numpy()
    assert np.all(np.linalg.norm(pb, axis=1) > 0.05), "every PB moved away from its initial 0"
    a, b = pb[styles == 0], pb[styles == 1]
    direction = b.mean(axis=0) - a.mean(axis=0)
    direction /= np.linalg.norm(direction)
    projection_a, projection_b = a @ direction, b @ direction
    # The two styles' PBs lie apart: a clear gap along the line through their means.
    gap = projection_b.min() - projection_a.max()
    spread = max(np.ptp(projection_a), np.ptp(projection_b))
    assert gap > 0.0 and gap > 0.5 * spread, (pb, styles)
    # The PB is used: swapping the PB rows of the two styles ruins the predictions.
    trained = TeacherForcedMse(model, sequences)
    with torch.no_grad():
        model.pb.copy_(torch.from_numpy(pb[np.r_[4:8, 0:4]]))
    assert TeacherForcedMse(model, sequences) > 2.0 * trained


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A complete Train run on four short synthetic episodes (two styles)."""
    data = tmp_path_factory.mktemp("episodes")
    for k in range(4):
        style = {"speed": 3.0, "amplitude": 0.8} if k % 2 else {"speed": 4.0, "amplitude": 1.2}
        WriteEpisode(data, MakeSyntheticEpisode(length=30, seed=k, style=style))
    WriteEpisode(data, MakeSyntheticEpisode(length=20, seed=9, success=False))  # not trained on
    out = tmp_path_factory.mktemp("run")
    config = _SmallConfig(
        channels=(8, 16, 16, 16),
        autoencoder_epochs=2,
        epochs=20,
        batch=4,
        seq_length=10,
        time_budget_s=60.0,
        trim_idle_start=False,  # every recorded frame counts in the checks below
    )
    start = time.monotonic()
    summary = Train(data, out, config, progress=False)
    return data, out, summary, time.monotonic() - start


def test_train_writes_the_run_folder(tiny_run):
    data, out, summary, _ = tiny_run
    figures = ("loss_curves.png", "reconstructions.png", "open_loop.png", "pb.png")
    for name in (AUTOENCODER_FILE, PBLSTM_FILE, SUMMARY_FILE, *figures):
        assert (out / name).is_file(), name
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads((out / SUMMARY_FILE).read_text()) == json.loads(json.dumps(summary))
    assert summary["num_episodes"] == 4 and summary["num_frames"] == 120
    assert len(summary["pb"]) == 4 and all(len(p) == 2 for p in summary["pb"].values())
    assert summary["autoencoder"]["epochs"] == 2 and len(summary["autoencoder"]["train_loss"]) == 2
    assert summary["pblstm"]["epochs"] == 20
    assert summary["pblstm"]["loss"][-1] < summary["pblstm"]["loss"][0]
    assert summary["pblstm"]["layers"] == ["Linear+Tanh"] * 4 + ["LSTM"] * 2 + ["Linear+Tanh"] * 3 + ["Linear"]
    step = summary["pblstm"]["command_step_rms"]
    # Every target step of the 4 episodes of 30 frames and their 30 padded idle frames.
    assert step["dims"] == 33 and step["steps"] == 4 * (30 + 30 - 1)
    assert step["network_rad"] > 0 and step["hold_rad"] > 0 and step["still_steps"] >= 4 * 29
    assert set(summary["timings"]) >= {"load_s", "autoencoder_s", "encode_s", "pblstm_s", "total_s"}


def test_an_ensemble_trains_its_members_in_processes_from_consecutive_seeds(tmp_path, tiny_run):
    states, commands, _ = _StyleDemos(count_per_style=2, length=30)
    sequences = MakeSequences(
        states, commands, Normalizer.Fit(np.concatenate(states), 1e-2), Normalizer.Fit(np.concatenate(commands), 1e-2)
    )
    config = TrainConfig(pblstm=SMALL, epochs=5, batch=4, seq_length=10, seed=3, ensemble=3, num_threads=2)
    members = TrainEnsemble(sequences, config, progress=False)
    assert len(members) == 3 and all(h["epochs"] == 5 for _, h in members)
    # Member k is the network a single training with seed 3 + k makes on one torch thread
    # (a member's, config.pblstm_threads), bit for bit. (On 2 threads the sums round
    # differently, by about 3e-8.)
    threads = torch.get_num_threads()
    torch.set_num_threads(config.pblstm_threads)
    try:
        for k in (0, 2):
            single, _ = TrainPBLSTM(sequences, dataclasses.replace(config, seed=3 + k, ensemble=1), progress=False)
            for a, b in zip(members[k][0].state_dict().values(), single.state_dict().values(), strict=True):
                assert torch.equal(a, b)
    finally:
        torch.set_num_threads(threads)
    assert not torch.equal(members[0][0].pb, members[1][0].pb)
    # A member that fails in its process is reported with its output.
    with pytest.raises(RuntimeError, match="(?s)member_0 failed.*ValueError"):
        TrainEnsemble(sequences, dataclasses.replace(config, batch=0), progress=False)
    # Through Train: the run folder holds every member, the summary says how they trained.
    config = _SmallConfig(autoencoder_epochs=1, epochs=3, batch=4, seq_length=10, ensemble=2, figures=False)
    summary = Train(tiny_run[0], tmp_path, config, progress=False)
    run = LoadRun(tmp_path)
    assert len(run.extra_pblstms) == 1 and summary["pblstm"]["ensemble"] == 2
    assert summary["pblstm"]["member_epochs"] == [3, 3] and len(summary["pblstm"]["member_teacher_forced_mse"]) == 2
    # Each member's seconds are its training time, within the run's PB-LSTM phase.
    assert all(0 < s <= summary["timings"]["pblstm_s"] for s in summary["pblstm"]["member_seconds"])
    assert not torch.equal(run.pblstm.pb, run.extra_pblstms[0].pb)


def test_train_stops_at_its_time_budget(tmp_path, tiny_run):
    data = tiny_run[0]
    config = _SmallConfig(
        autoencoder_epochs=1000,
        epochs=100000,
        time_budget_s=6.0,
        reserve_s=2.0,
        figures=False,
    )
    summary = Train(data, tmp_path, config, progress=False)
    # Both phases stopped at their share of the budget, long before their epoch counts.
    assert summary["autoencoder"]["epochs"] < 1000 and summary["pblstm"]["epochs"] < 100000


def test_train_needs_successful_episodes(tmp_path):
    WriteEpisode(tmp_path / "data", MakeSyntheticEpisode(length=5, seed=0, success=False))
    with pytest.raises(ValueError, match="no successful episodes"):
        Train(tmp_path / "data", tmp_path / "run", TrainConfig(), progress=False)


def test_trim_idle_start_drops_the_lead_in_before_the_command_moves():
    from wbil.learning.synthetic import MakeSyntheticEpisode
    from wbil.learning.train import TrimIdleStart

    episode = MakeSyntheticEpisode(length=60, seed=0)
    q = episode.q_command.copy()
    q[:15] = q[0]  # idle for 15 frames
    q[15:] += 0.05  # then the command moves
    episode.q_command = q
    trimmed = TrimIdleStart(episode, TrainConfig(idle_threshold=0.01, idle_keep=1))
    assert len(trimmed.time) == 46 and trimmed.time[0] == episode.time[14]
    for name in ("image", "wrench", "q_measured", "q_command", "contact_mode"):
        assert len(getattr(trimmed, name)) == 46
    # A command that never moves is left alone.
    still = MakeSyntheticEpisode(length=20, seed=1)
    still.q_command = np.repeat(still.q_command[:1], 20, axis=0)
    assert len(TrimIdleStart(still, TrainConfig()).time) == 20


class _InputRecorder(torch.nn.Module):
    """A PBLSTM that records the inputs of each forward call."""

    def __init__(self, model):
        super().__init__()
        self.model, self.pb, self.output_dim, self.calls = model, model.pb, model.output_dim, []

    def forward(self, state, command, pb, hidden=None):
        self.calls.append((state.detach().clone(), command.detach().clone()))
        return self.model(state, command, pb, hidden)


def _Window(count=6, length=12, state_dim=4, command_dim=3, seed=0):
    from wbil.learning.config import COMMAND, DEMO_INDEX, MASK, STATE

    g = torch.Generator().manual_seed(seed)
    return {
        STATE: torch.randn(count, length, state_dim, generator=g),
        COMMAND: torch.randn(count, length, command_dim, generator=g),
        MASK: torch.ones(count, length),
        DEMO_INDEX: torch.arange(count),
    }


def _SmallModel(count=6, state_dim=4, command_dim=3):
    from wbil.learning.models import PBLSTM

    torch.manual_seed(0)
    return PBLSTM(
        PBLSTMConfig(**{**SMALL.__dict__, "state_dim": state_dim, "command_dim": command_dim, "num_demos": count})
    )


def test_state_hold_holds_each_held_window_from_one_step_on():
    from wbil.learning.config import STATE
    from wbil.learning.train import PBLSTMLoss

    batch = _Window()
    recorder = _InputRecorder(_SmallModel())
    PBLSTMLoss(recorder, batch, state_hold=1.0, generator=torch.Generator().manual_seed(3))
    ((held, _),) = recorder.calls
    original = batch[STATE][:, :-1]
    onsets = []
    for k in range(len(held)):
        # Equal to the recording up to some step, then that step's value for good.
        same = [torch.equal(held[k, t], original[k, t]) for t in range(held.shape[1])]
        onset = same.index(False) - 1 if False in same else held.shape[1] - 1
        assert all(same[: onset + 1])
        assert torch.equal(held[k, onset:], original[k, onset].expand_as(held[k, onset:]))
        onsets.append(onset)
    assert len(set(onsets)) > 1, "the hold starts at random steps"
    # state_hold 0: the inputs are the recording.
    recorder.calls.clear()
    PBLSTMLoss(recorder, batch, state_hold=0.0)
    assert torch.equal(recorder.calls[0][0], original)


def test_command_hold_holds_the_commands_of_held_windows_from_the_states_onset():
    from wbil.learning.config import COMMAND, STATE
    from wbil.learning.train import PBLSTMLoss

    batch = _Window()
    recorder = _InputRecorder(_SmallModel())
    PBLSTMLoss(recorder, batch, state_hold=1.0, command_hold=1.0, generator=torch.Generator().manual_seed(3))
    ((held_s, held_u),) = recorder.calls
    original_s, original_u = batch[STATE][:, :-1], batch[COMMAND][:, :-1]
    for k in range(len(held_s)):
        same = [torch.equal(held_s[k, t], original_s[k, t]) for t in range(held_s.shape[1])]
        onset = same.index(False) - 1 if False in same else held_s.shape[1] - 1
        # The commands follow the recording up to the states' onset, then hold its value.
        assert torch.equal(held_u[k, : onset + 1], original_u[k, : onset + 1])
        assert torch.equal(held_u[k, onset:], original_u[k, onset].expand_as(held_u[k, onset:]))
    # command_hold 0 (the default): the commands are the recording, the states still held.
    recorder.calls.clear()
    PBLSTMLoss(recorder, batch, state_hold=1.0, generator=torch.Generator().manual_seed(3))
    ((again_s, again_u),) = recorder.calls
    assert torch.equal(again_u, original_u) and torch.equal(again_s, held_s)


def test_command_hold_of_the_hands_holds_only_the_finger_commands():
    from wbil.learning.config import COMMAND, STATE
    from wbil.learning.train import CommandHoldDims, PBLSTMLoss
    from wbil.models.jaxon import HAND_JOINT_NAMES, JOINT_NAMES

    assert CommandHoldDims("all", 3) is None
    hands = CommandHoldDims("hands", len(JOINT_NAMES))
    assert hands.sum().item() == len(HAND_JOINT_NAMES) == 12
    assert [JOINT_NAMES[i] for i in torch.nonzero(hands).flatten()] == HAND_JOINT_NAMES
    with pytest.raises(ValueError, match="needs the whole-body command"):
        CommandHoldDims("hands", 3)
    with pytest.raises(ValueError, match="'arms' is not one of all, hands"):
        CommandHoldDims("arms", len(JOINT_NAMES))

    batch = _Window(command_dim=len(JOINT_NAMES))
    recorder = _InputRecorder(_SmallModel(command_dim=len(JOINT_NAMES)))
    generator = torch.Generator().manual_seed(3)
    PBLSTMLoss(recorder, batch, state_hold=1.0, command_hold=1.0, generator=generator, command_hold_dims=hands)
    ((held_s, held_u),) = recorder.calls
    original_s, original_u = batch[STATE][:, :-1], batch[COMMAND][:, :-1]
    body = ~hands
    # The body's commands are the recording; the fingers' hold from the states' onset.
    assert torch.equal(held_u[:, :, body], original_u[:, :, body])
    assert not torch.equal(held_u[:, :, hands], original_u[:, :, hands]), "this seed holds some fingers"
    for k in range(len(held_s)):
        same = [torch.equal(held_s[k, t], original_s[k, t]) for t in range(held_s.shape[1])]
        onset = same.index(False) - 1 if False in same else held_s.shape[1] - 1
        fingers = held_u[k, :, hands]
        assert torch.equal(fingers[: onset + 1], original_u[k, : onset + 1, hands])
        assert torch.equal(fingers[onset:], original_u[k, onset, hands].expand_as(fingers[onset:]))


def test_command_hold_at_stops_holds_every_joint_where_the_hold_starts_at_a_stop():
    from wbil.learning.config import AT_STOP, COMMAND, STATE
    from wbil.learning.train import CommandHoldDims, PBLSTMLoss
    from wbil.models.jaxon import JOINT_NAMES

    hands = CommandHoldDims("hands_and_stops", len(JOINT_NAMES))
    assert torch.equal(hands, CommandHoldDims("hands", len(JOINT_NAMES)))
    count, length = 40, 12
    batch = _Window(count=count, length=length, command_dim=len(JOINT_NAMES))
    at_stop = torch.zeros(count, length, dtype=torch.bool)
    at_stop[:, 3:7] = True  # a stop of the demonstrator at steps 3-6 of every window
    batch[AT_STOP] = at_stop
    recorder = _InputRecorder(_SmallModel(count=count, command_dim=len(JOINT_NAMES)))
    generator = torch.Generator().manual_seed(5)
    PBLSTMLoss(
        recorder,
        batch,
        state_hold=1.0,
        command_hold=1.0,
        generator=generator,
        command_hold_dims=hands,
        command_hold_at_stops=True,
    )
    ((held_s, held_u),) = recorder.calls
    original_s, original_u = batch[STATE][:, :-1], batch[COMMAND][:, :-1]
    kinds = set()
    for k in range(count):
        same = [torch.equal(held_s[k, t], original_s[k, t]) for t in range(held_s.shape[1])]
        onset = same.index(False) - 1 if False in same else held_s.shape[1] - 1
        joints = torch.ones_like(hands) if at_stop[k, onset] else hands
        kinds.add(bool(at_stop[k, onset]))
        # The held joints keep the onset's command; the others stay the recording.
        assert torch.equal(held_u[k, :, ~joints], original_u[k, :, ~joints])
        assert torch.equal(held_u[k, : onset + 1], original_u[k, : onset + 1])
        assert torch.equal(held_u[k, onset:, joints], original_u[k, onset, joints].expand_as(held_u[k, onset:, joints]))
    assert kinds == {True, False}, "this seed starts holds both at the stop and elsewhere"
    del batch[AT_STOP]
    with pytest.raises(ValueError, match="needs the stops"):
        PBLSTMLoss(
            recorder, batch, state_hold=1.0, command_hold=1.0, command_hold_dims=hands, command_hold_at_stops=True
        )


def test_stop_steps_mark_the_demonstrators_stops_and_travel_with_the_sequences():
    from wbil.learning.config import AT_STOP
    from wbil.learning.synthetic import MakeSyntheticEpisode
    from wbil.learning.train import StopSteps

    episode = MakeSyntheticEpisode(length=60, seed=0)
    ramp = np.concatenate([0.05 * np.arange(10), np.full(8, 0.5), 0.5 + 0.05 * np.arange(1, 43)])
    episode.q_command = np.repeat(ramp[:, None], episode.q_command.shape[1], axis=1).astype(np.float32)
    (flags,) = StopSteps([episode], idle_end_steps=3)
    # Still from step 10 to 17 (0.8 s at 10 Hz), then moving on: a stop; the padded end is none.
    assert len(flags) == 63 and np.flatnonzero(flags).tolist() == list(range(10, 18))
    states, commands = [np.zeros((63, 2), np.float32)], [np.zeros((63, 3), np.float32)]
    normalizers = [Normalizer.Fit(np.concatenate(x), 1e-2) for x in (states, commands)]
    sequences = MakeSequences(states, commands, *normalizers, at_stop=[flags])
    assert sequences.Batch(torch.tensor([0]), 8, 12)[AT_STOP].tolist() == [[False, False, True, True]]
    with pytest.raises(ValueError, match="62 stop flags for 63 steps"):
        MakeSequences(states, commands, *normalizers, at_stop=[flags[:-1]])


def test_stop_steps_closed_only_keep_the_stops_where_the_fingers_are_closed():
    from wbil.learning.synthetic import MakeSyntheticEpisode
    from wbil.learning.train import StopSteps
    from wbil.models.jaxon import HAND_JOINT_NAMES, JOINT_NAMES

    episode = MakeSyntheticEpisode(length=60, seed=0)
    assert episode.q_command.shape[1] == len(JOINT_NAMES)
    # The body: a reach, a stop at steps 10-17, on to step 25, a stop at 25-33, a pull.
    body = np.concatenate([0.05 * np.arange(10), np.full(8, 0.5), 0.5 + 0.05 * np.arange(1, 9), np.full(8, 0.9)])
    body = np.concatenate([body, 0.9 + 0.05 * np.arange(1, 60 - len(body) + 1)])
    command = np.repeat(body[:, None], len(JOINT_NAMES), axis=1)
    fingers = [JOINT_NAMES.index(name) for name in HAND_JOINT_NAMES]
    command[:, fingers] = 0.0
    command[18:26, fingers[0]] = np.linspace(0.2, 1.3, 8)  # the close, between the two stops
    command[26:, fingers[0]] = 1.3  # closed at the second stop
    episode.q_command = command.astype(np.float32)
    (every,) = StopSteps([episode])
    assert np.flatnonzero(every).tolist() == list(range(10, 18)) + list(range(25, 34))
    (closed,) = StopSteps([episode], idle_end_steps=2, closed_only=True)
    assert len(closed) == 62 and np.flatnonzero(closed).tolist() == list(range(25, 34))
    # Fingers that never move (the box's locked ones) are never closed.
    command[:, fingers] = 1.57
    episode.q_command = command.astype(np.float32)
    assert not StopSteps([episode], closed_only=True)[0].any()
    episode.q_command = command[:, :3].astype(np.float32)
    with pytest.raises(ValueError, match="whole-body command"):
        StopSteps([episode], closed_only=True)


@pytest.mark.parametrize("joints", ["hands_and_stops", "hands_and_grasp_stops"])
def test_training_with_the_hold_at_stops_feeds_the_stops_to_every_window(tmp_path, tiny_run, joints):
    from wbil.learning import train as train_module
    from wbil.learning.config import AT_STOP

    seen, closed_only = [], []
    original, original_stops = train_module.PBLSTMLoss, train_module.StopSteps

    def Spy(model, batch, *args, **kw):
        if args:  # a training window (TeacherForcedMse's calls take no holds)
            seen.append((kw["command_hold_at_stops"], AT_STOP in batch))
        return original(model, batch, *args, **kw)

    def SpyStops(episodes, idle_end_steps=0, **kw):
        closed_only.append(kw.get("closed_only", False))
        return original_stops(episodes, idle_end_steps, **kw)

    train_module.PBLSTMLoss, train_module.StopSteps = Spy, SpyStops
    try:
        config = _SmallConfig(
            autoencoder_epochs=1,
            epochs=2,
            batch=4,
            seq_length=10,
            figures=False,
            command_hold=1.0,
            command_hold_joints=joints,
        )
        summary = Train(tiny_run[0], tmp_path, config, progress=False)
    finally:
        train_module.PBLSTMLoss, train_module.StopSteps = original, original_stops
    assert seen and set(seen) == {(True, True)}
    assert closed_only == [joints == "hands_and_grasp_stops"]
    assert summary["config"]["command_hold_joints"] == joints


def test_free_run_window_feeds_the_networks_own_commands_back_from_one_step_on():
    from wbil.learning.config import COMMAND, STATE
    from wbil.learning.train import PBLSTMLoss

    class Recorder(_InputRecorder):
        def forward(self, state, command, pb, hidden=None):
            s, u, hidden = super().forward(state, command, pb, hidden)
            self.outputs.append(u.detach().clone())
            self.raw.append(u)
            return s, u, hidden

    batch = _Window()
    recorder = Recorder(_SmallModel())
    recorder.outputs, recorder.raw = [], []
    loss, _ = PBLSTMLoss(recorder, batch, free_run=True, generator=torch.Generator().manual_seed(5))
    original_s, original_u = batch[STATE][:, :-1], batch[COMMAND][:, :-1]
    steps = original_s.shape[1]
    (first_s, first_u), later = recorder.calls[0], recorder.calls[1:]
    onset = first_s.shape[1] - 1
    assert onset < steps - 1, "this generator seed draws an onset inside the window"
    # Teacher-forced up to the onset, then one step per call: the recorded state, and the
    # network's own last predicted command as the input command.
    assert torch.equal(first_s, original_s[:, : onset + 1]) and torch.equal(first_u, original_u[:, : onset + 1])
    assert len(later) == steps - 1 - onset
    for i, (s, u) in enumerate(later):
        t = onset + 1 + i
        assert torch.equal(s, original_s[:, t : t + 1])
        assert torch.equal(u, recorder.outputs[i][:, -1:])
        assert not torch.allclose(u, original_u[:, t : t + 1])
    # The gradient flows through the fed-back command: with the onset step's own target
    # masked out, its prediction still gets a gradient, from the later steps it feeds.
    from wbil.learning.config import MASK

    batch[MASK][:, onset + 1] = 0.0
    recorder.calls, recorder.outputs, recorder.raw = [], [], []
    loss, _ = PBLSTMLoss(recorder, batch, free_run=True, generator=torch.Generator().manual_seed(5))
    (gradient,) = torch.autograd.grad(loss, recorder.raw[0])
    assert gradient[:, :-1].abs().sum() > 0 and gradient[:, -1].abs().sum() > 0
    # Teacher-forced, the same masked prediction gets none.
    recorder.raw = []
    teacher, _ = PBLSTMLoss(recorder, batch)
    (gradient,) = torch.autograd.grad(teacher, recorder.raw[0])
    assert gradient[:, onset].abs().sum() == 0 and gradient[:, :onset].abs().sum() > 0


def test_free_run_from_the_start_feeds_back_every_command_but_the_first():
    from wbil.learning.config import COMMAND, STATE
    from wbil.learning.train import PBLSTMLoss

    class Recorder(_InputRecorder):
        def forward(self, state, command, pb, hidden=None):
            s, u, hidden = super().forward(state, command, pb, hidden)
            self.outputs.append(u.detach().clone())
            return s, u, hidden

    batch = _Window()
    recorder = Recorder(_SmallModel())
    recorder.outputs = []
    PBLSTMLoss(recorder, batch, free_run=True, free_run_onset=0)
    original_s, original_u = batch[STATE][:, :-1], batch[COMMAND][:, :-1]
    (first_s, first_u), later = recorder.calls[0], recorder.calls[1:]
    # Only the first step is the recording's; every later input command is the network's.
    assert torch.equal(first_s, original_s[:, :1]) and torch.equal(first_u, original_u[:, :1])
    assert len(later) == original_s.shape[1] - 1
    for i, (s, u) in enumerate(later):
        assert torch.equal(s, original_s[:, i + 1 : i + 2])
        assert torch.equal(u, recorder.outputs[i][:, -1:])
    with pytest.raises(ValueError, match="onset 99 is outside"):
        PBLSTMLoss(recorder, batch, free_run=True, free_run_onset=99)


def test_free_run_start_runs_each_sequences_first_window_free_and_no_other():
    from wbil.learning import train as train_module
    from wbil.learning.config import TrainConfig

    calls = []
    original = train_module.PBLSTMLoss

    def Spy(model, batch, hidden, noise, generator, state_hold, command_hold, free, onset, *rest, **kw):
        calls.append((hidden is None, free, onset))
        return original(model, batch, hidden, noise, generator, state_hold, command_hold, free, onset, *rest, **kw)

    rng = np.random.default_rng(0)
    states = [rng.normal(size=(n, 4)).astype(np.float32) for n in (10, 13, 9)]
    commands = [rng.normal(size=(n, 3)).astype(np.float32) for n in (10, 13, 9)]
    normalizers = [Normalizer.Fit(np.concatenate(x), 1e-2) for x in (states, commands)]
    sequences = MakeSequences(states, commands, *normalizers)
    config = TrainConfig(pblstm=SMALL, epochs=2, batch=2, seq_length=4, free_run_start=1.0, figures=False)
    train_module.PBLSTMLoss = Spy
    try:
        train_module.TrainPBLSTM(sequences, config, progress=False)
    finally:
        train_module.PBLSTMLoss = original
    assert calls and any(not first for first, _, _ in calls)
    for first, free, onset in calls:
        # A minibatch's first window (fresh LSTM state) runs free from step 0; the rest are teacher-forced.
        assert (free, onset) == ((True, 0) if first else (False, None))


def test_state_loss_weight_scales_the_state_part_of_the_loss():
    from wbil.learning.train import PBLSTMLoss

    batch, model = _Window(), _SmallModel()
    full, info = PBLSTMLoss(model, batch)
    half, _ = PBLSTMLoss(model, batch, state_weight=0.5)
    none, _ = PBLSTMLoss(model, batch, state_weight=0.0)
    state_dims, command_dims = batch["state"].shape[-1], batch["command"].shape[-1]
    dims = state_dims + command_dims
    assert torch.allclose(none, info["command_loss"] * command_dims / dims)
    assert torch.allclose(full, (info["state_loss"] * state_dims + info["command_loss"] * command_dims) / dims)
    assert torch.allclose(half, (0.5 * info["state_loss"] * state_dims + info["command_loss"] * command_dims) / dims)


def test_onset_weights_weigh_the_first_steps_of_the_motion_after_each_stop():
    from wbil.learning.config import TARGET_WEIGHT
    from wbil.learning.train import OnsetWeights
    from wbil.models.jaxon import HAND_JOINT_NAMES, JOINT_NAMES

    episode = MakeSyntheticEpisode(length=60, seed=0)
    # As in the closed-only stop test: a stop at steps 10-17 with the fingers open, the
    # close, a stop at 25-33 with them closed, then the pull.
    body = np.concatenate([0.05 * np.arange(10), np.full(8, 0.5), 0.5 + 0.05 * np.arange(1, 9), np.full(8, 0.9)])
    body = np.concatenate([body, 0.9 + 0.05 * np.arange(1, 60 - len(body) + 1)])
    command = np.repeat(body[:, None], len(JOINT_NAMES), axis=1)
    fingers = [JOINT_NAMES.index(name) for name in HAND_JOINT_NAMES]
    command[:, fingers] = 0.0
    command[18:26, fingers[0]] = np.linspace(0.2, 1.3, 8)
    command[26:, fingers[0]] = 1.3
    episode.q_command = command.astype(np.float32)
    (every,) = OnsetWeights([episode], 4.0, 2, idle_end_steps=3)
    # Still up to q[17] and q[33]: the onsets are the targets q[18], q[19] and q[34], q[35].
    assert len(every) == 63 and every.dtype == np.float32
    assert np.flatnonzero(every != 1.0).tolist() == [18, 19, 34, 35] and set(every[[18, 19, 34, 35]]) == {5.0}
    (grasp,) = OnsetWeights([episode], 4.0, 3, stops="grasp")
    assert np.flatnonzero(grasp != 1.0).tolist() == [34, 35, 36]
    # "body": the first stop's onset starts the close (a finger moves), the second's the pull.
    (body,) = OnsetWeights([episode], 4.0, 2, stops="body")
    assert np.flatnonzero(body != 1.0).tolist() == [34, 35]
    short = dataclasses.replace(episode, q_command=episode.q_command[:, :3])
    with pytest.raises(ValueError, match="whole-body command"):
        OnsetWeights([short], 4.0, 2, stops="body")
    assert np.flatnonzero(OnsetWeights([short], 4.0, 2)[0] != 1.0).tolist() == [18, 19, 34, 35]
    assert not (OnsetWeights([episode], 0.0, 2)[0] != 1.0).any()
    for bad, match in (
        ({"weight": -1.0}, "onset_weight"),
        ({"weight": float("nan")}, "onset_weight"),
        ({"onset_steps": 0}, "onset_steps"),
        ({"stops": "some"}, "onset_stops"),
    ):
        args = {"weight": 1.0, "onset_steps": 2, **bad}
        with pytest.raises(ValueError, match=match):
            OnsetWeights([episode], **args)
    # The weights travel with the sequences' batches.
    states, commands = [np.zeros((63, 2), np.float32)], [np.zeros((63, 3), np.float32)]
    normalizers = [Normalizer.Fit(np.concatenate(x), 1e-2) for x in (states, commands)]
    sequences = MakeSequences(states, commands, *normalizers, target_weights=[every])
    assert sequences.Batch(torch.tensor([0]), 17, 21)[TARGET_WEIGHT].tolist() == [[1.0, 5.0, 5.0, 1.0]]
    with pytest.raises(ValueError, match="62 target weights for 63 steps"):
        MakeSequences(states, commands, *normalizers, target_weights=[every[:-1]])
    # The reported teacher-forced MSE is the plain one, whatever the training weighed.
    rng = np.random.default_rng(0)
    states, commands = [rng.normal(size=(63, 2)).astype(np.float32)], [rng.normal(size=(63, 3)).astype(np.float32)]
    normalizers = [Normalizer.Fit(np.concatenate(x), 1e-2) for x in (states, commands)]
    plain = MakeSequences(states, commands, *normalizers)
    weighted = MakeSequences(states, commands, *normalizers, target_weights=[every])
    model = _SmallModel(count=1, state_dim=2, command_dim=3)
    assert TeacherForcedMse(model, weighted) == TeacherForcedMse(model, plain)


def test_target_weights_make_the_loss_a_weighted_mean_over_the_target_steps():
    from wbil.learning.config import TARGET_WEIGHT
    from wbil.learning.train import PBLSTMLoss

    batch, model = _Window(count=2, length=5), _SmallModel(count=2)
    _, plain = PBLSTMLoss(model, batch)
    weight = torch.ones(2, 5)
    weight[0, 3] = 7.0  # target step 2 of the first sequence (its input is step 2)
    _, weighted = PBLSTMLoss(model, {**batch, TARGET_WEIGHT: weight})
    with torch.no_grad():
        predicted_s, predicted_u, _ = model(batch["state"][:, :-1], batch["command"][:, :-1], model.pb)
    errors = ((predicted_u - batch["command"][:, 1:]) ** 2).mean(dim=-1)  # (2, 4) per target step
    w = weight[:, 1:]
    assert torch.allclose(plain["command_loss"], errors.mean())
    assert torch.allclose(weighted["command_loss"], (errors * w).sum() / w.sum())
    # All ones: the paper's MSE, the same as no weights.
    _, ones = PBLSTMLoss(model, {**batch, TARGET_WEIGHT: torch.ones(2, 5)})
    assert torch.equal(ones["command_loss"], plain["command_loss"])


def test_onset_joints_body_weighs_the_body_joints_commands_only():
    from wbil.learning.config import TARGET_WEIGHT
    from wbil.learning.train import OnsetDims, PBLSTMLoss
    from wbil.models.jaxon import HAND_JOINT_NAMES, JOINT_NAMES

    batch, model = _Window(count=2, length=5), _SmallModel(count=2)
    weight = torch.ones(2, 5)
    weight[0, 3], weight[1, 1] = 7.0, 4.0
    weighted = {**batch, TARGET_WEIGHT: weight}
    dims = torch.tensor([True, False, True])
    _, plain = PBLSTMLoss(model, batch)
    _, everything = PBLSTMLoss(model, weighted)
    _, some = PBLSTMLoss(model, weighted, onset_dims=dims)
    with torch.no_grad():
        _, predicted_u, _ = model(batch["state"][:, :-1], batch["command"][:, :-1], model.pb)
    errors = (predicted_u - batch["command"][:, 1:]) ** 2  # (2, 4, 3) per target step and dim
    w = torch.where(dims, weight[:, 1:, None], torch.ones(2, 4, 1))
    assert torch.allclose(some["command_loss"], (errors * w).sum() / w.sum())
    assert not torch.allclose(some["command_loss"], everything["command_loss"])
    # The state's loss is the plain one; with every dim weighed it is the "all" loss.
    assert torch.equal(some["state_loss"], plain["state_loss"])
    _, every_dim = PBLSTMLoss(model, weighted, onset_dims=torch.ones(3, dtype=torch.bool))
    assert torch.allclose(every_dim["command_loss"], everything["command_loss"])
    # Without target weights the mask changes nothing.
    _, unweighted = PBLSTMLoss(model, batch, onset_dims=dims)
    assert torch.equal(unweighted["command_loss"], plain["command_loss"])
    # The masks: none for "all"; "body" every joint but the fingers of a whole-body command.
    assert OnsetDims("all", 3) is None
    body = OnsetDims("body", len(JOINT_NAMES))
    assert [name for name, b in zip(JOINT_NAMES, body.tolist(), strict=True) if not b] == [
        name for name in JOINT_NAMES if name in HAND_JOINT_NAMES
    ]
    assert int(body.sum()) == len(JOINT_NAMES) - len(HAND_JOINT_NAMES) > 0
    with pytest.raises(ValueError, match="onset_joints 'body' needs the whole-body command"):
        OnsetDims("body", 3)
    with pytest.raises(ValueError, match="onset_joints 'arms' is not one of all, body"):
        OnsetDims("arms", len(JOINT_NAMES))


def test_training_with_the_onset_weight_feeds_the_weights_to_every_window(tmp_path, tiny_run):
    from wbil.learning import train as train_module
    from wbil.learning.config import TARGET_WEIGHT

    seen = []
    original = train_module.PBLSTMLoss

    def Spy(model, batch, *args, **kw):
        if args:  # a training window
            seen.append(TARGET_WEIGHT in batch)
        return original(model, batch, *args, **kw)

    train_module.PBLSTMLoss = Spy
    try:
        config = _SmallConfig(autoencoder_epochs=1, epochs=1, batch=4, seq_length=10, figures=False, onset_weight=3.0)
        summary = Train(tiny_run[0], tmp_path, config, progress=False)
        assert seen and all(seen)
        assert summary["config"]["onset_weight"] == 3.0
        seen.clear()
        Train(tiny_run[0], tmp_path / "off", dataclasses.replace(config, onset_weight=0.0), progress=False)
        assert seen and not any(seen)
    finally:
        train_module.PBLSTMLoss = original
    with pytest.raises(ValueError, match="onset_stops"):
        Train(tiny_run[0], tmp_path / "bad", dataclasses.replace(config, onset_stops="most"), progress=False)
    with pytest.raises(ValueError, match="onset_joints"):
        Train(tiny_run[0], tmp_path / "bad", dataclasses.replace(config, onset_joints="arms"), progress=False)


def test_training_a_residual_command_network_saves_and_loads_it(tmp_path, tiny_run):
    from wbil.learning.checkpoint import LoadRun
    from wbil.learning.policy import LoadPolicy

    pblstm = dataclasses.replace(SMALL, residual_command=True)
    config = _SmallConfig(autoencoder_epochs=1, epochs=2, batch=4, seq_length=10, figures=False, pblstm=pblstm)
    summary = Train(tiny_run[0], tmp_path, config, progress=False)
    assert summary["config"]["pblstm"]["residual_command"] is True
    run = LoadRun(tmp_path)
    assert run.pblstm.config.residual_command
    # The policy's step is the loaded network's: the input command plus the network's output.
    policy = LoadPolicy(tmp_path)
    episode = LoadEpisode(ListEpisodes(tiny_run[0])[0])
    command = episode.q_command[0].astype(np.float64)
    policy.Reset(command=command)
    q_next = policy.Step(episode.image[0], episode.wrench[0], episode.q_measured[0])
    state = policy._StateVector(episode.image[0], episode.wrench[0])
    normalized = run.command_normalizer.Normalize(torch.as_tensor(command, dtype=torch.float32))
    absolute = PBLSTM(dataclasses.replace(run.pblstm.config, residual_command=False))
    absolute.load_state_dict(run.pblstm.state_dict())
    with torch.no_grad():
        _, output, _ = absolute.Step(state, normalized, torch.as_tensor(policy.pb), None)
    expected = run.command_normalizer.Denormalize(normalized + output).double().numpy()
    np.testing.assert_allclose(q_next, expected, rtol=1e-4, atol=1e-5)


def test_command_step_rms_compares_the_network_with_holding_the_command():
    from wbil.learning.train import CommandStepRms

    # Two sequences of 3 command dims: still for 4 steps, then a ramp of 0.1 rad a step.
    steps = np.arange(10)[:, None]
    commands = [np.where(steps < 4, 0.0, 0.1 * (steps - 3)) * np.ones((1, 3)) + k for k in range(2)]
    commands = [c.astype(np.float32) for c in commands]
    states = [np.zeros((10, 2), np.float32) for _ in range(2)]
    state_normalizer = Normalizer.Fit(np.concatenate(states), 1e-2)
    command_normalizer = Normalizer.Fit(np.concatenate(commands), 1e-2)
    sequences = MakeSequences(states, commands, state_normalizer, command_normalizer)
    config = dataclasses.replace(SMALL, state_dim=2, command_dim=3, num_demos=2, residual_command=True)
    model = PBLSTM(config)
    with torch.no_grad():
        model.output_layers[-1].weight.zero_()
        model.output_layers[-1].bias.zero_()
    # A residual network with a zero output is the hold: the same rms, exact at the stops.
    rms = CommandStepRms(model, sequences, command_normalizer.std)
    assert rms["steps"] == 18 and rms["still_steps"] == 6 and rms["dims"] == 3
    assert rms["network_rad"] == pytest.approx(rms["hold_rad"], rel=1e-5)
    assert rms["hold_rad"] == pytest.approx(0.1 * np.sqrt(12 / 18), rel=1e-4)  # 12 ramp steps of 0.1 rad
    assert rms["network_still_rad"] == pytest.approx(0.0, abs=1e-6)
    # An absolute network with a zero output predicts the mean command: worse than the hold.
    absolute = PBLSTM(dataclasses.replace(config, residual_command=False))
    absolute.load_state_dict(model.state_dict())
    rms = CommandStepRms(absolute, sequences, command_normalizer.std, dims=2)
    assert rms["dims"] == 2 and rms["network_rad"] > 2 * rms["hold_rad"] and rms["network_still_rad"] > 0.1


def test_pad_idle_end_repeats_the_last_frame():
    from wbil.learning.train import PadIdleEnd

    states = [np.arange(12, dtype=np.float32).reshape(4, 3), np.ones((2, 3), np.float32)]
    commands = [np.arange(8, dtype=np.float32).reshape(4, 2), np.zeros((2, 2), np.float32)]
    padded_s, padded_u = PadIdleEnd(states, commands, 3)
    assert [len(s) for s in padded_s] == [7, 5] and [len(u) for u in padded_u] == [7, 5]
    np.testing.assert_array_equal(padded_s[0][:4], states[0])
    np.testing.assert_array_equal(padded_s[0][4:], np.repeat(states[0][-1:], 3, axis=0))
    np.testing.assert_array_equal(padded_u[0][4:], np.repeat(commands[0][-1:], 3, axis=0))
    assert PadIdleEnd(states, commands, 0) == (states, commands)


def _Corrective(episode, offset=0.1, success=False, fell=False):
    import dataclasses

    return dataclasses.replace(episode, q_executed=episode.q_command + offset, success=success, fell=fell)


def test_training_takes_corrective_episodes_that_did_not_fall_from_several_folders(tmp_path):
    """Demonstrations count when successful; corrective (DAgger) episodes whenever the robot
    stayed up, failed or not; folders are read in the order given."""
    from wbil.learning.train import LoadTrainingEpisodes

    WriteEpisode(tmp_path / "demos", MakeSyntheticEpisode(length=8, seed=0))
    WriteEpisode(tmp_path / "demos", MakeSyntheticEpisode(length=8, seed=1, success=False))
    WriteEpisode(tmp_path / "dagger", _Corrective(MakeSyntheticEpisode(length=9, seed=2)))
    WriteEpisode(tmp_path / "dagger", _Corrective(MakeSyntheticEpisode(length=9, seed=3), fell=True))
    WriteEpisode(tmp_path / "dagger", _Corrective(MakeSyntheticEpisode(length=9, seed=4), success=True))
    episodes, names = LoadTrainingEpisodes([tmp_path / "demos", tmp_path / "dagger"], TrainConfig())
    assert names == ["demos/episode_000000.h5", "dagger/episode_000000.h5", "dagger/episode_000002.h5"]
    assert [e.corrective for e in episodes] == [False, True, True]
    assert [e.metadata.seed for e in episodes] == [0, 2, 4]
    with pytest.raises(ValueError, match="no episode folder"):
        LoadTrainingEpisodes([], TrainConfig())


def test_corrective_inputs_are_the_executed_command_and_targets_the_limited_label():
    """The loss feeds the executed command as u_t and scores u_t+1 against the label; the
    label's step from the executed command is limited to the demonstrations' largest step."""
    from wbil.learning.config import COMMAND_INPUT
    from wbil.learning.models import PBLSTM
    from wbil.learning.train import (
        MIN_CORRECTIVE_STEP,
        DemonstrationMaxStep,
        InputCommands,
        LimitCorrectiveSteps,
        PBLSTMLoss,
    )

    demo = MakeSyntheticEpisode(length=10, seed=0)
    corrective = _Corrective(MakeSyntheticEpisode(length=10, seed=1), offset=0.5)
    assert InputCommands([demo]) is None
    inputs = InputCommands([demo, corrective])
    np.testing.assert_array_equal(inputs[0], demo.q_command)
    np.testing.assert_array_equal(inputs[1], corrective.q_executed)

    max_step = DemonstrationMaxStep([demo, corrective])
    largest = np.abs(np.diff(demo.q_command, axis=0)).max(axis=0)
    np.testing.assert_allclose(max_step, np.maximum(largest, MIN_CORRECTIVE_STEP))
    limited = LimitCorrectiveSteps(corrective.q_command, corrective.q_executed, max_step)
    np.testing.assert_array_equal(limited[0], corrective.q_command[0])
    step = limited[1:] - corrective.q_executed[:-1]
    assert np.all(np.abs(step) <= max_step + 1e-6)
    # Where the label is within reach it is kept as is.
    near = LimitCorrectiveSteps(corrective.q_executed + 0.0, corrective.q_executed, np.full(45, 10.0))
    np.testing.assert_array_equal(near, corrective.q_executed)

    # With a gain below 1 the target follows the label's own motion from where the policy
    # is and closes that share of the gap per step; at 1 it is the label.
    t = np.arange(10, dtype=np.float32)[:, None]
    labels = np.repeat(0.01 * t, 45, axis=1)  # the demonstrator moves 0.01 rad a step
    executed = labels - 0.3  # the policy lags 0.3 rad behind it
    for gain in (1.0, 0.25):
        targets = LimitCorrectiveSteps(labels, executed, None, gain)
        np.testing.assert_allclose(targets[1:] - executed[:-1], 0.01 + gain * 0.3, atol=1e-6)
    np.testing.assert_array_equal(
        LimitCorrectiveSteps(corrective.q_command, corrective.q_executed, max_step, 1.0), limited
    )
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match="corrective gain"):
            LimitCorrectiveSteps(labels, executed, None, bad)

    torch.manual_seed(0)
    model = PBLSTM(PBLSTMConfig(**{**SMALL.__dict__, "state_dim": 3, "command_dim": 2, "num_demos": 1}))
    recorder = _InputRecorder(model)
    state, command = torch.randn(1, 6, 3), torch.randn(1, 6, 2)
    batch = {"state": state, "command": command, "mask": torch.ones(1, 6), "demo_index": torch.tensor([0])}
    plain, _ = PBLSTMLoss(recorder, batch)
    executed = command + 1.0
    with_input, _ = PBLSTMLoss(recorder, {**batch, COMMAND_INPUT: executed})
    torch.testing.assert_close(recorder.calls[0][1], command[:, :-1])
    torch.testing.assert_close(recorder.calls[1][1], executed[:, :-1])
    assert float(with_input.detach()) != float(plain.detach())


def test_train_on_demonstrations_and_corrective_episodes(tmp_path):
    """A run over a demonstration folder and a corrective one: both kinds are trained on,
    and the run starts where the demonstrations start."""
    import dataclasses

    for k in range(3):
        WriteEpisode(tmp_path / "demos", MakeSyntheticEpisode(length=20, seed=k))
    late = MakeSyntheticEpisode(length=20, seed=7)
    late = dataclasses.replace(late, time=late.time + 5.0)
    WriteEpisode(tmp_path / "dagger", _Corrective(late))
    config = _SmallConfig(autoencoder_epochs=1, epochs=3, batch=4, seq_length=10, figures=False, trim_idle_start=False)
    summary = Train([tmp_path / "demos", tmp_path / "dagger"], tmp_path / "run", config, progress=False)
    assert summary["num_episodes"] == 4 and summary["num_corrective_episodes"] == 1
    assert len(summary["pb"]) == 4 and "dagger/episode_000000.h5" in summary["pb"]
    demos = [MakeSyntheticEpisode(length=20, seed=k) for k in range(3)]
    assert summary["start_time_s"] == pytest.approx(np.mean([d.time[0] for d in demos]))


def test_layout_targets_are_each_episodes_object_place_standardized():
    from wbil.learning.probe import ObjectPose
    from wbil.learning.train import LayoutTargets

    episodes = []
    for seed in range(6):
        episode = MakeSyntheticEpisode(length=5 + seed, seed=seed)
        episode.metadata.scenario = "box_lift"
        episodes.append(episode)
    targets, scaling = LayoutTargets(episodes)
    assert [t.shape for t in targets] == [(len(e), 2) for e in episodes]
    firsts = np.array([t[0] for t in targets])
    for t in targets:  # one place per episode
        assert np.all(t == t[0])
    np.testing.assert_allclose(firsts.mean(axis=0), 0.0, atol=1e-6)
    np.testing.assert_allclose(firsts.std(axis=0), 0.5, atol=1e-6)  # (xy - mean) / (2 std)
    places = np.array([ObjectPose(e)[:2] for e in episodes])
    np.testing.assert_allclose(np.array(scaling["mean_m"]) + np.array(scaling["scale_m"]) * firsts, places, atol=1e-6)
    assert np.ptp(places, axis=0).min() > 1e-3  # the seeds' layouts differ
    no_objects = MakeSyntheticEpisode(length=3, seed=1)
    no_objects.metadata.scenario = "stand"
    with pytest.raises(ValueError, match="seed 1.*'stand'.*no objects"):
        LayoutTargets([episodes[0], no_objects])


def _CaughtClothEpisodes(count, length=8):
    """Synthetic episodes on the cloth scenario whose hand caught the tab at frame 4."""
    episodes = []
    for seed in range(count):
        episode = MakeSyntheticEpisode(length=length, seed=seed, task="cloth")
        episode.metadata.scenario = "cloth"
        episode.metrics = {
            "grasp_events": [[float(episode.time[4]), "grasp", 0.013]],
            "grasp_closed_offset_m": [0.005, 0.0, -0.012],
        }
        episodes.append(episode)
    return episodes


def test_layout_targets_with_the_grasp_offset_add_each_frames_squashed_offset_from_the_tab():
    from wbil.learning.probe import GraspOffsets
    from wbil.learning.train import GraspOffsetFromLatent, LayoutTargetDims, LayoutTargets

    episodes = _CaughtClothEpisodes(3)
    targets, scaling = LayoutTargets(episodes, "place_and_grasp_offset")
    place, _ = LayoutTargets(episodes)
    assert LayoutTargetDims("place") == 2 and LayoutTargetDims("place_and_grasp_offset") == 5
    assert [t.shape for t in targets] == [(8, 5)] * 3
    assert scaling["target"] == "place_and_grasp_offset" and scaling["grasp_offset_scale_m"] == 0.1
    for target, xy, episode in zip(targets, place, episodes, strict=True):
        np.testing.assert_array_equal(target[:, :2], xy)  # the place as before
        offsets = GraspOffsets(episode)
        assert np.all(offsets[4:] == 0.0)  # held from the catch on
        within = np.abs(offsets) < 0.3  # where 0.95 tanh(d / 0.1) is not saturated
        np.testing.assert_allclose(GraspOffsetFromLatent(target[:, 2:])[within], offsets[within], atol=1e-5)
    np.testing.assert_allclose(GraspOffsetFromLatent(np.array([0.95 * np.tanh(0.1)])), [0.01])  # 1 cm: 0.095
    assert abs(float(targets[0][3, 2]) - 0.95 * np.tanh(float(GraspOffsets(episodes[0])[3, 0]) / 0.1)) < 1e-6
    with pytest.raises(ValueError, match="'hand' is not one of"):
        LayoutTargets(episodes, "hand")
    box = [MakeSyntheticEpisode(length=3, seed=k) for k in range(2)]
    for episode in box:
        episode.metadata.scenario = "box_lift"
    assert LayoutTargets(box)[0][0].shape == (3, 2)
    with pytest.raises(ValueError, match="seed 0.*no cloth with a grasp hand"):
        LayoutTargets(box, "place_and_grasp_offset")


def test_layout_supervision_leaves_unknown_targets_out_of_the_loss():
    """The offset after the release is NaN: the loss is the MSE over the known targets
    only, so it stays finite and still falls."""
    from wbil.learning.train import TrainAutoEncoder

    torch.set_num_threads(1)
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 255, size=(64, 32, 48, 3), dtype=np.uint8)
    targets = np.tile(rng.uniform(-0.5, 0.5, size=(64, 1)), (1, 5)).astype(np.float32)
    targets[32:, 2:] = np.nan
    config = _SmallConfig(seed=0, autoencoder_epochs=8, autoencoder_batch=16, layout_latent_weight=1.0)
    config.layout_latent_target = "place_and_grasp_offset"
    config.autoencoder.image_height, config.autoencoder.image_width = 32, 48
    _, history = TrainAutoEncoder(frames, config, progress=False, layout=targets)
    assert np.all(np.isfinite(history["layout_loss"]))
    assert history["layout_loss"][-1] < 0.5 * history["layout_loss"][0]
    with pytest.raises(ValueError, match=r"expected \(64, 5\)"):
        TrainAutoEncoder(frames, config, progress=False, layout=targets[:, :2])


def test_layout_supervision_ties_the_first_two_latent_numbers_to_the_place():
    """Frames of a bright square whose image position is the layout: with the supervision
    the first two latent numbers give the place on frames never trained on; the pixel
    loss alone does not make them do so."""
    from wbil.learning.train import EncodeFrames, TrainAutoEncoder

    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    places = rng.uniform(-0.8, 0.8, size=(400, 2)).astype(np.float32)
    frames = np.full((len(places), 32, 48, 3), 40, np.uint8)
    for frame, (x, y) in zip(frames, places, strict=True):
        column, row = int(round(24 + 18 * x)), int(round(16 + 11 * y))
        frame[row - 3 : row + 3, column - 3 : column + 3] = 230
    train, held_out = np.arange(320), np.arange(320, 400)
    results = {}
    for weight in (0.0, 0.05):
        config = _SmallConfig(seed=0, autoencoder_epochs=20, autoencoder_batch=16, layout_latent_weight=weight)
        config.autoencoder.image_height, config.autoencoder.image_width = 32, 48
        model, history = TrainAutoEncoder(frames, config, progress=False, indices=train, layout=places)
        latent = EncodeFrames(model, frames[held_out])[:, :2]
        results[weight] = np.sqrt(np.mean((latent - places[held_out]) ** 2, axis=0))
        assert ("layout_loss" in history) == (weight > 0)
    assert history["layout_loss"][-1] < 0.2 * history["layout_loss"][0]
    assert np.all(results[0.05] < 0.15), results  # the places' spread is 0.46
    assert np.all(results[0.0] > 0.3), results
    with pytest.raises(ValueError, match="layout targets of shape"):
        TrainAutoEncoder(frames, config, progress=False, layout=places[:10])


def test_train_with_the_layout_supervision_reports_how_well_the_latent_gives_the_place(tmp_path):
    data = tmp_path / "data"
    for seed in range(4):
        episode = MakeSyntheticEpisode(length=20, seed=seed)
        episode.metadata.scenario = "box_lift"
        WriteEpisode(data, episode)
    config = _SmallConfig(
        autoencoder_epochs=2, epochs=2, batch=4, seq_length=10, layout_latent_weight=0.05, figures=False
    )
    summary = Train(data, tmp_path / "run", config, progress=False)
    layout = summary["autoencoder"]["layout_latent"]
    assert layout["weight"] == 0.05 and len(layout["loss"]) == 2
    assert len(layout["train_rms_cm"]) == 2 and all(np.isfinite(layout["train_rms_cm"]))
    assert all(s > 0 for s in layout["spread_cm"])
    assert summary["config"]["layout_latent_weight"] == 0.05
    plain = Train(data, tmp_path / "plain", dataclasses.replace(config, layout_latent_weight=0.0), progress=False)
    assert plain["autoencoder"]["layout_latent"] is None


def test_train_with_the_grasp_offset_reports_how_well_the_latent_gives_it_near_the_tab(tmp_path):
    data = tmp_path / "data"
    for episode in _CaughtClothEpisodes(4, length=20):
        WriteEpisode(data, episode)
    config = _SmallConfig(
        autoencoder_epochs=2, epochs=2, batch=4, seq_length=10, layout_latent_weight=0.05, figures=False
    )
    config.layout_latent_target = "place_and_grasp_offset"
    summary = Train(data, tmp_path / "run", config, progress=False)
    layout = summary["autoencoder"]["layout_latent"]
    assert layout["target"] == summary["config"]["layout_latent_target"] == "place_and_grasp_offset"
    assert len(layout["train_rms_cm"]) == 2  # the place
    near = layout["grasp_offset_near_train_rms_cm"]  # the frames from the catch on
    assert len(near) == 3 and all(np.isfinite(near))
    with pytest.raises(ValueError, match="supervises 5 latent numbers; the latent has 4"):
        bad = dataclasses.replace(config, autoencoder=dataclasses.replace(config.autoencoder, latent_dim=4))
        Train(data, tmp_path / "bad", bad, progress=False)


def test_autoencoder_episodes_are_every_episode_without_a_fall(tmp_path):
    """Autoencoder-only data (a policy's recorded runs): failed runs count, falls do not."""
    from wbil.learning.train import LoadAutoEncoderEpisodes

    WriteEpisode(tmp_path / "runs", MakeSyntheticEpisode(length=6, seed=10))
    WriteEpisode(tmp_path / "runs", MakeSyntheticEpisode(length=6, seed=11, success=False))
    fell = MakeSyntheticEpisode(length=6, seed=12, success=False)
    fell.fell = True
    WriteEpisode(tmp_path / "runs", fell)
    episodes, names = LoadAutoEncoderEpisodes(tmp_path / "runs", TrainConfig())
    assert [e.metadata.seed for e in episodes] == [10, 11]
    assert names == ["runs/episode_000000.h5", "runs/episode_000001.h5"]
    assert all(e.image.shape == (6, 96, 128, 3) for e in episodes)  # with their frames
    only_falls = tmp_path / "falls"
    WriteEpisode(only_falls, fell)
    with pytest.raises(ValueError, match="no episodes without a fall.*falls"):
        LoadAutoEncoderEpisodes(only_falls, TrainConfig())


def test_layout_targets_take_their_scaling_from_the_first_episodes():
    from wbil.learning.train import LayoutTargets

    episodes = []
    for seed in range(6):
        episode = MakeSyntheticEpisode(length=4, seed=seed)
        episode.metadata.scenario = "box_lift"
        episodes.append(episode)
    alone, alone_scaling = LayoutTargets(episodes[:4])
    together, scaling = LayoutTargets(episodes, scaling_from=4)
    assert scaling == alone_scaling  # the last two episodes do not move the scaling
    for a, b in zip(alone, together[:4], strict=True):
        np.testing.assert_array_equal(a, b)
    from wbil.learning.probe import ObjectPose

    for episode, target in zip(episodes[4:], together[4:], strict=True):  # mapped the same way
        expected = (ObjectPose(episode)[:2] - np.array(scaling["mean_m"])) / np.array(scaling["scale_m"])
        np.testing.assert_allclose(target[0], np.clip(expected, -0.95, 0.95), atol=1e-6)
    with pytest.raises(ValueError, match="scaling needs at least 2"):
        LayoutTargets(episodes, scaling_from=1)


def test_train_with_autoencoder_data_trains_the_autoencoder_on_its_frames_and_the_pblstm_not(tmp_path):
    """The autoencoder-only episodes' frames (here a scene of another look: inverted colours)
    are reconstructed better when they are in its training; the PB-LSTM, its PBs and the
    frame count stay the demonstrations'; the layout summary reports the latent's place
    error on them."""
    from wbil.learning.checkpoint import LoadRun
    from wbil.learning.train import ReconstructionLoss

    demos, runs = tmp_path / "demos", tmp_path / "runs"
    for seed in range(4):
        episode = MakeSyntheticEpisode(length=20, seed=seed)
        episode.metadata.scenario = "box_lift"
        WriteEpisode(demos, episode)
    extra = []
    for seed in (20, 21):
        episode = MakeSyntheticEpisode(length=20, seed=seed, success=False)
        episode.metadata.scenario = "box_lift"
        episode.image = (255 - episode.image).astype(np.uint8)
        extra.append(episode.image)
        WriteEpisode(runs, episode)
    config = _SmallConfig(
        autoencoder_epochs=30,
        autoencoder_batch=8,
        epochs=2,
        batch=4,
        seq_length=10,
        layout_latent_weight=0.05,
        figures=False,
    )
    with_runs = Train(demos, tmp_path / "with", config, progress=False, autoencoder_data=runs)
    without = Train(demos, tmp_path / "without", config, progress=False)
    assert with_runs["num_episodes"] == 4 and len(with_runs["pb"]) == 4
    assert with_runs["num_frames"] == without["num_frames"] == without["num_autoencoder_frames"]
    assert with_runs["num_autoencoder_only_episodes"] == 2  # not trimmed: every frame is a view
    assert with_runs["num_autoencoder_frames"] == with_runs["num_frames"] + 40
    assert without["num_autoencoder_only_episodes"] == 0 and without["autoencoder_data"] is None
    layout = with_runs["autoencoder"]["layout_latent"]
    assert len(layout["autoencoder_data_rms_cm"]) == 2 and all(np.isfinite(layout["autoencoder_data_rms_cm"]))
    assert without["autoencoder"]["layout_latent"]["autoencoder_data_rms_cm"] is None
    assert layout["mean_m"] == without["autoencoder"]["layout_latent"]["mean_m"]  # scaled as the demos
    frames = np.concatenate(extra)
    seen = ReconstructionLoss(LoadRun(tmp_path / "with").autoencoder, frames)
    unseen = ReconstructionLoss(LoadRun(tmp_path / "without").autoencoder, frames)
    assert seen < 0.5 * unseen, (seen, unseen)


def test_the_state_hold_keeps_the_clock_running_where_the_fingers_were_closed_at_its_onset():
    from wbil.learning.config import COMMAND, DEMO_INDEX, MASK, STATE
    from wbil.learning.grasp_clock import ClockSeries
    from wbil.learning.models import PBLSTM, Normalizer
    from wbil.learning.train import ClockHold, CommandHoldDims, PBLSTMLoss
    from wbil.models.jaxon import JOINT_NAMES, RIGHT_HAND_JOINT_NAMES

    right = [JOINT_NAMES.index(name) for name in RIGHT_HAND_JOINT_NAMES]

    period, horizon, length = 0.1, 1.0, 16
    # Sequence 0 closes its right hand at step 2, sequence 1 at step 10; the left never does.
    commands = [np.zeros((length, len(JOINT_NAMES)), np.float32) for _ in range(2)]
    commands[0][2:, right] = 0.8
    commands[1][10:, right] = 0.8
    setting = {"thresholds": [0.4, float("inf")], "period_s": period, "horizon_s": horizon}
    clocks = [ClockSeries(u, **setting) for u in commands]
    rng = np.random.default_rng(0)
    states = [np.concatenate([rng.normal(size=(length, 3)), c], axis=1).astype(np.float32) for c in clocks]
    mean = np.array([0, 0, 0, -0.5, -1.0], np.float32)
    std = np.array([1, 1, 1, 0.8, 0.01], np.float32)
    normalizer = Normalizer(mean, std)
    clock = ClockHold.For(setting, normalizer)
    batch = {
        STATE: torch.stack([torch.from_numpy(normalizer.Normalize(s)) for s in states]),
        COMMAND: torch.from_numpy(np.stack(commands)),
        MASK: torch.ones(2, length),
        DEMO_INDEX: torch.arange(2),
    }
    config = PBLSTMConfig(input_widths=[8] * 4, lstm_hidden=8, output_widths=[8] * 3)
    model = PBLSTM(PBLSTMConfig(**{**config.__dict__, "state_dim": 5, "command_dim": len(JOINT_NAMES), "num_demos": 2}))
    hands = CommandHoldDims("hands", len(JOINT_NAMES))
    onsets_seen = set()
    for seed in range(40):
        recorder = _InputRecorder(model)
        generator = torch.Generator().manual_seed(seed)
        kwargs = {"state_hold": 1.0, "generator": generator, "command_hold_dims": hands, "clock": clock}
        PBLSTMLoss(recorder, batch, command_hold=1.0, **kwargs)
        ((held_s, held_u),) = recorder.calls
        recorded = batch[STATE][:, :-1]
        for k in range(2):
            # The observations hold from the onset on; find it from them.
            same = [torch.equal(held_s[k, t, :3], recorded[k, t, :3]) for t in range(length - 1)]
            onset = same.index(False) - 1 if False in same else length - 2
            onsets_seen.add((k, onset > 10 - 1))
            # Expected: the clock of the held finger commands, stepped from the start.
            held_commands = held_u[k].numpy()
            expected = ClockSeries(held_commands, **setting)
            np.testing.assert_allclose(
                normalizer.Denormalize(held_s[k].numpy())[:, 3:], expected, atol=1e-4, err_msg=f"seed {seed} k {k}"
            )
        # Without the command hold the clock is the recorded one: it runs on.
        recorder.calls.clear()
        kwargs["generator"] = torch.Generator().manual_seed(seed)
        PBLSTMLoss(recorder, batch, command_hold=0.0, **kwargs)
        assert torch.allclose(recorder.calls[0][0][:, :, 3:], batch[STATE][:, :-1, 3:])
    assert len(onsets_seen) == 4, "onsets before and after the second sequence's close"
