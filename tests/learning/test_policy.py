import numpy as np
import pytest
import torch
from wbil.learning.checkpoint import CheckpointError, LoadRun, MakeUntrainedRun, Run, SaveRun
from wbil.learning.config import AUTOENCODER_FILE, PBLSTM_FILE, PBLSTMConfig, PolicyConfig, TrainConfig
from wbil.learning.models import AutoEncoder, ImagesToTensor, Normalizer, WrenchFeatures
from wbil.learning.policy import LoadPolicy, Policy
from wbil.learning.synthetic import MakeSyntheticEpisode
from wbil.learning.train import MakeSequences, TrainPBLSTM

SMALL = PBLSTMConfig(input_widths=[32] * 4, lstm_hidden=32, output_widths=[32] * 3)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return MakeUntrainedRun(tmp_path_factory.mktemp("run"), num_demos=3)


@pytest.fixture(scope="module")
def episode():
    return MakeSyntheticEpisode(length=8, seed=2)


def _Expected(run: Run, image, wrench, command, pb, hidden):
    """One step computed by hand from the run's parts."""
    with torch.no_grad():
        latent = run.autoencoder.Encode(ImagesToTensor(image))[0].numpy()
        s = run.state_normalizer.Normalize(np.concatenate([latent, WrenchFeatures(wrench, 100.0, 10.0)]))
        u = run.command_normalizer.Normalize(command)
        _, u_next, hidden = run.pblstm.Step(torch.from_numpy(s), torch.from_numpy(u), pb, hidden)
    return run.command_normalizer.Denormalize(u_next.numpy()), hidden


def test_step_feeds_back_its_own_command(run_dir, episode):
    policy = LoadPolicy(run_dir)
    run = policy.run
    pb = run.pblstm.pb.detach().mean(dim=0)
    np.testing.assert_allclose(policy.pb, pb.numpy())
    # First step: u_t is q_measured.
    q1 = policy.Step(episode.image[0], episode.wrench[0], episode.q_measured[0])
    expected1, hidden = _Expected(run, episode.image[0], episode.wrench[0], episode.q_measured[0], pb, None)
    assert q1.shape == (45,) and np.all(np.isfinite(q1))
    np.testing.assert_allclose(q1, expected1, rtol=1e-5, atol=1e-5)
    # Second step: u_t is the previous output, not the measurement.
    q2 = policy.Step(episode.image[1], episode.wrench[1], episode.q_measured[1] + 0.3)
    expected2, _ = _Expected(run, episode.image[1], episode.wrench[1], q1.astype(np.float32), pb, hidden)
    np.testing.assert_allclose(q2, expected2, rtol=1e-5, atol=1e-5)
    assert policy.steps == 2 and np.isfinite(policy.prediction_error)
    # Reset: the same inputs give the same outputs again.
    policy.Reset()
    np.testing.assert_array_equal(policy.Step(episode.image[0], episode.wrench[0], episode.q_measured[0]), q1)


def test_non_finite_input_leaves_the_state_alone(run_dir, episode):
    policy = LoadPolicy(run_dir)
    reference = LoadPolicy(run_dir)
    for t in range(2):
        policy.Step(episode.image[t], episode.wrench[t], episode.q_measured[t])
        reference.Step(episode.image[t], episode.wrench[t], episode.q_measured[t])
    bad = episode.wrench[2].copy()
    bad[1, 2] = np.nan
    assert not np.any(np.isfinite(policy.Step(episode.image[2], bad, episode.q_measured[2])))
    assert policy.steps == 2
    np.testing.assert_array_equal(
        policy.Step(episode.image[2], episode.wrench[2], episode.q_measured[2]),
        reference.Step(episode.image[2], episode.wrench[2], episode.q_measured[2]),
    )
    with pytest.raises(ValueError, match="image must be"):
        policy.Step(np.zeros((48, 64, 3), np.uint8), episode.wrench[0], episode.q_measured[0])
    with pytest.raises(ValueError, match="q_measured"):
        policy.Step(episode.image[0], episode.wrench[0], np.zeros(33))


def test_fixed_pb_and_modes(run_dir, episode):
    policy = LoadPolicy(run_dir, PolicyConfig(pb=[0.3, -0.2]))
    np.testing.assert_allclose(policy.pb, [0.3, -0.2])
    with pytest.raises(ValueError, match="pb_mode"):
        LoadPolicy(run_dir, PolicyConfig(pb_mode="magic"))
    with pytest.raises(ValueError, match="entries"):
        LoadPolicy(run_dir, PolicyConfig(pb=[0.1]))
    online = LoadPolicy(run_dir, PolicyConfig(pb_mode="online", window=4, step_size=5.0))
    for t in range(8):
        q = online.Step(episode.image[t], episode.wrench[t], episode.q_measured[t])
        assert np.all(np.isfinite(q))
        assert np.all(online.pb >= online.pb_lower.numpy() - 1e-6)
        assert np.all(online.pb <= online.pb_upper.numpy() + 1e-6)
    assert not np.allclose(online.pb, policy.run.pblstm.pb.detach().mean(dim=0).numpy())


def test_load_errors_are_clear(tmp_path, run_dir):
    with pytest.raises(CheckpointError, match="does not exist"):
        LoadPolicy(tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match=f"{AUTOENCODER_FILE} is missing"):
        LoadPolicy(tmp_path / "empty")
    run = LoadRun(run_dir)

    def Saved(name, change_checkpoint=None, **changes):
        folder = tmp_path / name
        SaveRun(folder, Run(**{**run.__dict__, **changes}))
        if change_checkpoint:
            data = torch.load(folder / PBLSTM_FILE, weights_only=True)
            change_checkpoint(data)
            torch.save(data, folder / PBLSTM_FILE)
        return folder

    joints = list(run.joint_names)
    joints[40] = "R_PINKY_JOINT0"
    with pytest.raises(CheckpointError, match="joint names differ.*index 40.*R_PINKY_JOINT0"):
        LoadPolicy(Saved("joints", joint_names=tuple(joints)))
    with pytest.raises(CheckpointError, match="33 joint names in the checkpoint, 45"):
        LoadPolicy(Saved("fewer", joint_names=tuple(joints[:33])))
    with pytest.raises(CheckpointError, match="sensor names"):
        LoadPolicy(Saved("sensors", sensor_names=("right_wrist", "left_wrist")))
    with pytest.raises(CheckpointError, match="version 99"):
        LoadPolicy(Saved("version", change_checkpoint=lambda d: d.update(format_version=99)))
    with pytest.raises(CheckpointError, match="do not fit"):
        LoadPolicy(Saved("shapes", change_checkpoint=lambda d: d["config"].update(lstm_hidden=64)))
    garbage = Saved("garbage")
    (garbage / PBLSTM_FILE).write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match=f"{PBLSTM_FILE}: cannot read"):
        LoadPolicy(garbage)


def _WrenchStyleDemos(autoencoder, count_per_style=4, length=60):
    """Demos whose wrist force oscillates at a style-dependent frequency (the image is still)."""
    image = MakeSyntheticEpisode(length=2, seed=0).image[0]
    with torch.no_grad():
        latent = autoencoder.Encode(ImagesToTensor(image))[0].numpy()
    demos = []
    rng = np.random.default_rng(0)
    for style, omega in enumerate((0.12, 0.3)):
        for _ in range(count_per_style):
            t = np.arange(length)
            wrench = np.zeros((length, 4, 6), np.float32)
            wrench[:, 0, 2] = 100.0 * np.sin(omega * t + rng.uniform(-0.1, 0.1))
            wrench[:, 1, 2] = 100.0 * np.cos(omega * t)
            command = np.zeros((length, 45), np.float32)
            command[:, 20:26] = 0.5 * np.sin(omega * t[:, None] + np.arange(6) * 0.4)
            state = np.concatenate([np.tile(latent, (length, 1)), WrenchFeatures(wrench, 100.0, 10.0)], axis=1)
            demos.append((style, image, wrench, command, state))
    return demos


def test_online_pb_recognizes_the_style():
    torch.manual_seed(0)
    autoencoder = AutoEncoder().eval()
    demos = _WrenchStyleDemos(autoencoder)
    states = [d[4] for d in demos]
    commands = [d[3] for d in demos]
    state_normalizer = Normalizer.Fit(np.concatenate(states), 1e-2)
    command_normalizer = Normalizer.Fit(np.concatenate(commands), 1e-2)
    sequences = MakeSequences(states, commands, state_normalizer, command_normalizer)
    # Plain teacher forcing (no observation hold): the PB alone must tell the styles apart.
    config = TrainConfig(
        pblstm=SMALL, epochs=250, lr=3e-3, pb_lr=3e-2, batch=8, seq_length=30, input_noise=0.0, state_hold=0.0
    )
    torch.set_num_threads(1)
    pblstm, _ = TrainPBLSTM(sequences, config, progress=False)
    run = Run(autoencoder, pblstm, state_normalizer, command_normalizer, 100.0, 10.0)
    pb = pblstm.pb.detach().numpy()
    centers = [pb[:4].mean(axis=0), pb[4:].mean(axis=0)]
    for style in (0, 1):
        _, image, wrench, command, _ = demos[4 * style + 1]
        policy = Policy(run, PolicyConfig(pb_mode="online", window=10, iterations=3))
        start = policy.pb
        for t in range(40):
            policy.Step(image, wrench[t], command[t])
        distances = [np.linalg.norm(policy.pb - c) for c in centers]
        assert distances[style] < distances[1 - style], (style, start, policy.pb, centers)
        assert distances[style] < 0.6 * np.linalg.norm(start - centers[style])


@pytest.fixture(scope="module")
def ensemble_dir(tmp_path_factory):
    return MakeUntrainedRun(tmp_path_factory.mktemp("ensemble"), num_demos=3, ensemble=3)


def test_an_ensemble_run_round_trips_and_its_policy_averages_its_networks(ensemble_dir, episode):
    run = LoadRun(ensemble_dir)
    assert len(run.extra_pblstms) == 2
    policy = Policy(run)
    assert policy.ensemble_size == 3 and policy.pbs.shape == (3, 2)
    models = [run.pblstm, *run.extra_pblstms]
    pbs = [m.pb.detach().mean(dim=0) for m in models]
    np.testing.assert_allclose(policy.pbs, torch.stack(pbs).numpy())
    hiddens = [None] * 3
    command = episode.q_measured[0]
    for t in range(3):
        q = policy.Step(episode.image[t], episode.wrench[t], episode.q_measured[t])
        # By hand: each network from the same s and the same u (the mean of the last step),
        # with its own LSTM state; the command is the mean of their predictions.
        with torch.no_grad():
            latent = run.autoencoder.Encode(ImagesToTensor(episode.image[t]))[0].numpy()
            s = run.state_normalizer.Normalize(np.concatenate([latent, WrenchFeatures(episode.wrench[t], 100.0, 10.0)]))
            u = run.command_normalizer.Normalize(command)
            outputs = [
                m.Step(torch.from_numpy(s), torch.from_numpy(u.astype(np.float32)), pb, h)
                for m, pb, h in zip(models, pbs, hiddens, strict=True)
            ]
        hiddens = [o[2] for o in outputs]
        single = [run.command_normalizer.Denormalize(o[1].numpy()) for o in outputs]
        np.testing.assert_allclose(q, np.mean(single, axis=0), rtol=1e-5, atol=1e-5)
        assert not np.allclose(single[0], single[1])  # the networks differ
        command = q.astype(np.float32)


def test_an_ensemble_refuses_one_fixed_pb_and_runs_online(ensemble_dir, episode):
    with pytest.raises(ValueError, match="ensemble of 3 networks"):
        LoadPolicy(ensemble_dir, PolicyConfig(pb=[0.3, -0.2]))
    online = LoadPolicy(ensemble_dir, PolicyConfig(pb_mode="online", window=4, step_size=5.0))
    start = online.pbs
    for t in range(6):
        assert np.all(np.isfinite(online.Step(episode.image[t], episode.wrench[t], episode.q_measured[t])))
    assert np.all(np.any(np.abs(online.pbs - start) > 1e-6, axis=1)), "every network's PB was re-estimated"


def test_a_damaged_ensemble_member_is_refused(tmp_path, ensemble_dir):
    data = torch.load(ensemble_dir / PBLSTM_FILE, weights_only=True)
    data["extra_members"][1]["config"]["lstm_hidden"] = 64
    folder = tmp_path / "damaged"
    folder.mkdir()
    (folder / AUTOENCODER_FILE).write_bytes((ensemble_dir / AUTOENCODER_FILE).read_bytes())
    torch.save(data, folder / PBLSTM_FILE)
    with pytest.raises(CheckpointError, match="do not fit"):
        LoadPolicy(folder)


def _ReferenceOnlineUpdate(model, hidden0, states, commands, targets, pb, config, lower, upper):
    """The online rule of Policy's docstring for one network, with its own nn.LSTM."""
    for _ in range(config.iterations):
        pb.requires_grad_(True)
        predicted, _, _ = model(states, commands, pb.view(1, -1), hidden0)
        (gradient,) = torch.autograd.grad(torch.mean((predicted - targets) ** 2), pb)
        with torch.no_grad():
            change = -config.step_size * gradient
            norm = float(torch.linalg.norm(change))
            if norm > config.max_step:
                change *= config.max_step / norm
            pb = torch.maximum(torch.minimum(pb + change, upper), lower).detach()
    with torch.no_grad():
        _, _, hidden = model(states, commands, pb.view(1, -1), hidden0)
    return pb, hidden


@pytest.mark.parametrize("step_size", [200.0, 1e5])  # below and at the per-step limit max_step
def test_the_batched_online_update_is_each_networks_own_rule(ensemble_dir, episode, step_size):
    config = PolicyConfig(pb_mode="online", window=4, step_size=step_size, iterations=3, update_every=1000)
    policy = LoadPolicy(ensemble_dir, config)  # update_every 1000: no update in the first steps
    for t in range(5):
        policy.Step(episode.image[t], episode.wrench[t], episode.q_measured[t])
    window = list(policy._window)
    assert len(window) == 4 and window[0][0] is not None
    with torch.no_grad():
        current = policy._StateVector(episode.image[5], episode.wrench[5])
    states = torch.stack([e[1] for e in window]).unsqueeze(0)
    commands = torch.stack([e[2] for e in window]).unsqueeze(0)
    targets = torch.cat([states[:, 1:], current.view(1, 1, -1)], dim=1)
    models = [policy.run.pblstm, *policy.run.extra_pblstms]
    expected = []
    for k, model in enumerate(models):
        hidden0 = tuple(part[:, k : k + 1] for part in window[0][0])
        expected.append(
            _ReferenceOnlineUpdate(
                model,
                hidden0,
                states,
                commands,
                targets,
                policy._pbs[k].clone(),
                config,
                policy._pb_lower[k],
                policy._pb_upper[k],
            )
        )
    start = policy.pbs
    policy.UpdatePB(current)
    assert np.all(np.abs(policy.pbs - start).max(axis=1) > 1e-4), "every network's PB moved"
    for k, (pb, (h, c)) in enumerate(expected):
        np.testing.assert_allclose(policy.pbs[k], pb.numpy(), rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(policy._hidden[0][:, k : k + 1], h, rtol=1e-4, atol=1e-5)
        torch.testing.assert_close(policy._hidden[1][:, k : k + 1], c, rtol=1e-4, atol=1e-5)
