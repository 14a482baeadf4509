import numpy as np
import pytest
import torch
from torch import nn
from wbil.learning.checkpoint import LoadRun, Run, SaveRun
from wbil.learning.config import AutoEncoderConfig, PBLSTMConfig
from wbil.learning.models import (
    PBLSTM,
    AutoEncoder,
    CheckLayerStructure,
    ImagesToTensor,
    LayerStructure,
    Normalizer,
    SpatialSoftArgmax,
    StackedPBLSTMs,
    WrenchFeatures,
)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def test_autoencoder_shapes_and_ranges():
    model = AutoEncoder()
    images = ImagesToTensor(np.random.default_rng(0).integers(0, 256, (5, 96, 128, 4), dtype=np.uint8))
    assert images.shape == (5, 3, 96, 128) and 0.0 <= images.min() and images.max() <= 1.0
    reconstruction, latent = model(images)
    assert latent.shape == (5, 12) and torch.all(latent.abs() < 1.0)
    assert reconstruction.shape == (5, 3, 96, 128)
    assert torch.all((reconstruction > 0.0) & (reconstruction < 1.0))
    # Small enough for CPU training.
    assert sum(p.numel() for p in model.parameters()) < 400_000
    with pytest.raises(ValueError, match="divisible"):
        AutoEncoder(AutoEncoderConfig(image_height=100))


def test_keypoint_autoencoder_shapes_ranges_and_gradients():
    model = AutoEncoder(AutoEncoderConfig(encoder="keypoints"))
    images = ImagesToTensor(np.random.default_rng(0).integers(0, 256, (5, 96, 128, 3), dtype=np.uint8))
    reconstruction, latent = model(images)
    assert latent.shape == (5, 12) and torch.all(latent.abs() <= 1.0)
    assert reconstruction.shape == (5, 3, 96, 128)
    torch.nn.functional.mse_loss(reconstruction, images).backward()
    for name, parameter in model.named_parameters():
        assert parameter.grad is not None and torch.isfinite(parameter.grad).all(), name
    assert model.encoder_fc.log_temperature.grad.abs() > 0
    assert sum(p.numel() for p in model.parameters()) < 400_000
    with pytest.raises(ValueError, match="even latent_dim"):
        AutoEncoder(AutoEncoderConfig(encoder="keypoints", latent_dim=11))
    with pytest.raises(ValueError, match="not one of"):
        AutoEncoder(AutoEncoderConfig(encoder="fc"))


def test_spatial_soft_argmax_finds_the_peak():
    layer = SpatialSoftArgmax(24, 32)
    features = torch.zeros(2, 3, 24, 32)
    for b, c, row, col in ((0, 0, 0, 0), (0, 1, 23, 31), (0, 2, 12, 8), (1, 0, 6, 24), (1, 1, 18, 2), (1, 2, 3, 3)):
        features[b, c, row, col] = 50.0  # a sharp peak: the softmax is about one-hot
    points = layer(features)
    assert points.shape == (2, 6)
    x, y = points[:, :3], points[:, 3:]
    expected_x = torch.tensor([[0, 31, 8], [24, 2, 3]]) / 31 * 2 - 1
    expected_y = torch.tensor([[0, 23, 12], [6, 18, 3]]) / 23 * 2 - 1
    torch.testing.assert_close(x, expected_x.float(), atol=1e-4, rtol=0)
    torch.testing.assert_close(y, expected_y.float(), atol=1e-4, rtol=0)
    # A flat map points at the image centre.
    torch.testing.assert_close(layer(torch.zeros(1, 1, 24, 32)), torch.zeros(1, 2), atol=1e-6, rtol=0)


def test_pblstm_shapes_and_step_matches_sequence():
    config = PBLSTMConfig(num_demos=3)
    model = PBLSTM(config)
    s, u = torch.randn(2, 7, 36), torch.randn(2, 7, 45)
    pb = model.pb[torch.tensor([0, 2])]
    predicted_s, predicted_u, (h, c) = model(s, u, pb)
    assert predicted_s.shape == (2, 7, 36) and predicted_u.shape == (2, 7, 45)
    assert h.shape == c.shape == (2, 2, 128)
    assert model.pb.shape == (3, 2) and torch.all(model.pb == 0.0)
    # Stepping one sample at a time with (h, c) carried gives the same predictions.
    with torch.no_grad():
        hidden = None
        for t in range(7):
            step_s, step_u, hidden = model.Step(s[1, t], u[1, t], model.pb[2], hidden)
            torch.testing.assert_close(step_s, predicted_s[1, t], atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(step_u, predicted_u[1, t], atol=1e-5, rtol=1e-5)


def test_layer_structure_is_the_papers():
    model = PBLSTM(PBLSTMConfig())
    assert LayerStructure(model) == ["Linear+Tanh"] * 4 + ["LSTM", "LSTM"] + ["Linear+Tanh"] * 3 + ["Linear"]
    assert len(LayerStructure(model)) == 10
    CheckLayerStructure(model)
    assert sum(isinstance(m, nn.Linear) for m in model.modules()) == 8
    assert sum(isinstance(m, nn.Tanh) for m in model.modules()) == 7
    assert isinstance(model.lstm, nn.LSTM) and model.lstm.num_layers == 2
    # The first FC layer sees concat(s, u, p).
    assert model.input_layers[0].in_features == 36 + 45 + 2
    assert model.output_layers[-1].out_features == 36 + 45
    model.output_layers.append(nn.Tanh())
    with pytest.raises(ValueError, match="differ"):
        CheckLayerStructure(model)
    with pytest.raises(ValueError, match="4 input FC"):
        PBLSTM(PBLSTMConfig(input_widths=[64, 64, 64]))


def test_gradients_reach_every_parameter_including_pb():
    model = PBLSTM(PBLSTMConfig(num_demos=4))
    with torch.no_grad():
        model.pb.normal_(0.0, 0.3)
    s, u = torch.randn(4, 6, 36), torch.randn(4, 6, 45)
    predicted_s, predicted_u, _ = model(s[:, :-1], u[:, :-1], model.pb[torch.arange(4)])
    loss = ((predicted_s - s[:, 1:]) ** 2).mean() + ((predicted_u - u[:, 1:]) ** 2).mean()
    loss.backward()
    for name, parameter in model.named_parameters():
        assert parameter.grad is not None, name
        assert torch.count_nonzero(parameter.grad) > 0, name
    assert torch.all(model.pb.grad.abs().sum(dim=1) > 0), "every demonstration's PB row gets a gradient"


def test_pb_gradient_matches_finite_differences():
    model = PBLSTM(PBLSTMConfig(num_demos=2, input_widths=[16] * 4, lstm_hidden=16, output_widths=[16] * 3)).double()
    with torch.no_grad():
        model.pb.normal_(0.0, 0.5)
    s, u = torch.randn(2, 5, 36, dtype=torch.float64), torch.randn(2, 5, 45, dtype=torch.float64)

    def Loss():
        predicted_s, predicted_u, _ = model(s[:, :-1], u[:, :-1], model.pb[torch.arange(2)])
        return ((predicted_s - s[:, 1:]) ** 2).mean() + ((predicted_u - u[:, 1:]) ** 2).mean()

    (gradient,) = torch.autograd.grad(Loss(), model.pb)
    numeric = torch.zeros_like(gradient)
    with torch.no_grad():
        for index in np.ndindex(*model.pb.shape):
            model.pb[index] += 1e-6
            plus = Loss()
            model.pb[index] -= 2e-6
            minus = Loss()
            model.pb[index] += 1e-6
            numeric[index] = (plus - minus) / 2e-6
    torch.testing.assert_close(gradient, numeric, atol=1e-8, rtol=1e-5)


def test_normalizer_floors_constant_dimensions():
    rng = np.random.default_rng(0)
    samples = np.stack([rng.normal(3.0, 2.0, 1000), np.full(1000, 0.7), rng.normal(0.0, 1e-4, 1000)], axis=1)
    normalizer = Normalizer.Fit(samples, std_floor=1e-2)
    np.testing.assert_allclose(normalizer.mean, [3.0, 0.7, 0.0], atol=0.2)
    np.testing.assert_allclose(normalizer.std[1:], [1e-2, 1e-2])
    assert normalizer.std[0] == pytest.approx(2.0, rel=0.1)
    z = normalizer.Normalize(samples)
    assert np.all(np.isfinite(z)) and np.abs(z[:, 1]).max() < 1e-4
    np.testing.assert_allclose(normalizer.Denormalize(z), samples, atol=1e-5)
    z_torch = normalizer.Normalize(torch.tensor(samples[:3], dtype=torch.float32))
    torch.testing.assert_close(z_torch, torch.tensor(z[:3]))
    back = Normalizer.FromDict(normalizer.ToDict())
    np.testing.assert_array_equal(back.mean, normalizer.mean)


def test_wrench_features():
    wrench = np.zeros((2, 4, 6), np.float32)
    wrench[:, 2] = [10.0, 0.0, 600.0, 1.0, 0.0, 5.0]
    features = WrenchFeatures(wrench, force_scale=100.0, torque_scale=10.0)
    assert features.shape == (2, 24)
    np.testing.assert_allclose(features[0, 12:18], [0.1, 0.0, 6.0, 0.1, 0.0, 0.5])
    np.testing.assert_allclose(WrenchFeatures(torch.tensor(wrench), 100.0, 10.0).numpy(), features)


@pytest.mark.parametrize("encoder", ["conv", "keypoints"])
def test_checkpoint_round_trip_is_exact(tmp_path, encoder):
    autoencoder = AutoEncoder(AutoEncoderConfig(encoder=encoder))
    pblstm = PBLSTM(PBLSTMConfig(num_demos=3))
    with torch.no_grad():
        pblstm.pb.normal_()
    rng = np.random.default_rng(1)
    state = Normalizer(rng.normal(size=36).astype(np.float32), rng.uniform(0.5, 2, 36).astype(np.float32))
    command = Normalizer(rng.normal(size=45).astype(np.float32), rng.uniform(0.5, 2, 45).astype(np.float32))
    run = Run(autoencoder, pblstm, state, command, 100.0, 10.0, demos=["a", "b", "c"], styles=[{"speed": 1}, {}, {}])
    SaveRun(tmp_path, run)
    loaded = LoadRun(tmp_path)
    images = ImagesToTensor(rng.integers(0, 256, (2, 96, 128, 3), dtype=np.uint8))
    s, u = torch.randn(3, 4, 36), torch.randn(3, 4, 45)
    with torch.no_grad():
        autoencoder.eval()
        assert torch.equal(autoencoder(images)[0], loaded.autoencoder(images)[0])
        for a, b in zip(pblstm(s, u, pblstm.pb), loaded.pblstm(s, u, loaded.pblstm.pb), strict=True):
            if isinstance(a, tuple):
                assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
            else:
                assert torch.equal(a, b)
    assert torch.equal(loaded.pblstm.pb, pblstm.pb)
    np.testing.assert_array_equal(loaded.state_normalizer.std, state.std)
    assert loaded.demos == ["a", "b", "c"] and loaded.styles[0] == {"speed": 1}
    assert loaded.pblstm.config == pblstm.config


def _RandomizedPBLSTM(config: PBLSTMConfig, seed: int) -> PBLSTM:
    """A PB-LSTM with weights of a trained network's size (default init is too small
    for the LSTM state to matter much) and distinct PB rows."""
    torch.manual_seed(seed)
    model = PBLSTM(config)
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.normal_(0.0, 0.3)
    return model.eval()


def _ThreeStacked() -> tuple[PBLSTMConfig, list[PBLSTM], StackedPBLSTMs]:
    config = PBLSTMConfig(input_widths=[24] * 4, lstm_hidden=16, output_widths=[20] * 3, num_demos=3)
    models = [_RandomizedPBLSTM(config, seed) for seed in range(3)]
    return config, models, StackedPBLSTMs(models)


def test_the_stacked_step_equals_each_network_stepped_alone():
    config, models, stack = _ThreeStacked()
    rng = torch.Generator().manual_seed(1)
    pbs = torch.randn(3, config.pb_dim, generator=rng)
    hiddens, stacked_hidden = [None] * 3, None
    for _ in range(5):  # the LSTM state carries over, so later steps check h and c too
        state = torch.randn(config.state_dim, generator=rng)
        command = torch.randn(config.command_dim, generator=rng)
        states, commands, stacked_hidden = stack.Step(state, command, pbs, stacked_hidden)
        with torch.no_grad():
            alone = [m.Step(state, command, pbs[k], hiddens[k]) for k, m in enumerate(models)]
        hiddens = [o[2] for o in alone]
        for k, (s, u, (h, c)) in enumerate(alone):
            torch.testing.assert_close(states[k], s, rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(commands[k], u, rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(stacked_hidden[0][:, k : k + 1], h, rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(stacked_hidden[1][:, k : k + 1], c, rtol=1e-5, atol=1e-5)
        assert not torch.allclose(commands[0], commands[1])  # the networks differ
    assert float(stacked_hidden[1].abs().max()) > 0.1  # the cell state is not negligible


def test_stacking_networks_of_different_architectures_is_refused():
    small = PBLSTM(PBLSTMConfig(input_widths=[8] * 4, lstm_hidden=8, output_widths=[8] * 3))
    wider = PBLSTM(PBLSTMConfig(input_widths=[8] * 4, lstm_hidden=16, output_widths=[8] * 3))
    with pytest.raises(ValueError, match="architectures differ"):
        StackedPBLSTMs([small, wider])
    with pytest.raises(ValueError, match="at least one"):
        StackedPBLSTMs([])


def test_the_stacked_sequence_and_its_pb_gradient_equal_each_network_alone():
    config, models, stack = _ThreeStacked()
    rng = torch.Generator().manual_seed(2)
    states = torch.randn(6, config.state_dim, generator=rng)
    commands = torch.randn(6, config.command_dim, generator=rng)
    hidden = (torch.randn(2, 3, 16, generator=rng), torch.randn(2, 3, 16, generator=rng))
    pbs = torch.randn(3, config.pb_dim, generator=rng).requires_grad_(True)
    s, u, (h, c) = stack.Forward(states, commands, pbs, hidden)
    (gradient,) = torch.autograd.grad((s**2).mean(dim=(1, 2)).sum(), pbs)
    for k, model in enumerate(models):
        pb = pbs[k].detach().clone().requires_grad_(True)
        hk = (hidden[0][:, k : k + 1], hidden[1][:, k : k + 1])
        s_k, u_k, (h_k, c_k) = model(states.unsqueeze(0), commands.unsqueeze(0), pb.view(1, -1), hk)
        (gradient_k,) = torch.autograd.grad((s_k**2).mean(), pb)
        torch.testing.assert_close(s[k], s_k[0], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(u[k], u_k[0], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(h[:, k : k + 1], h_k, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(c[:, k : k + 1], c_k, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(gradient[k], gradient_k, rtol=1e-4, atol=1e-6)
        assert float(gradient_k.abs().max()) > 1e-4


def test_the_residual_command_is_the_absolute_output_plus_the_input_command(tmp_path):
    config = PBLSTMConfig(input_widths=[24] * 4, lstm_hidden=16, output_widths=[20] * 3, num_demos=2)
    absolute = _RandomizedPBLSTM(config, 0)
    residual = PBLSTM(PBLSTMConfig(**{**config.__dict__, "residual_command": True})).eval()
    residual.load_state_dict(absolute.state_dict())
    assert LayerStructure(residual) == LayerStructure(absolute)  # the same ten layers
    s, u = torch.randn(2, 5, config.state_dim), torch.randn(2, 5, config.command_dim)
    with torch.no_grad():
        s_abs, u_abs, (h_abs, _) = absolute(s, u, absolute.pb[[0, 1]])
        s_res, u_res, (h_res, _) = residual(s, u, residual.pb[[0, 1]])
    torch.testing.assert_close(s_res, s_abs)
    torch.testing.assert_close(h_res, h_abs)
    torch.testing.assert_close(u_res, u + u_abs)
    # The ensemble's batched step adds the input command too.
    stack = StackedPBLSTMs([residual, PBLSTM(residual.config).eval()])
    with torch.no_grad():
        _, commands, _ = stack.Step(s[0, 0], u[0, 0], residual.pb[[0, 0]])
        _, alone, _ = residual.Step(s[0, 0], u[0, 0], residual.pb[0])
    torch.testing.assert_close(commands[0], alone, rtol=1e-5, atol=1e-5)
    # A checkpoint keeps the choice.
    rng = np.random.default_rng(0)
    normalizer = Normalizer(np.zeros(config.state_dim, np.float32), np.ones(config.state_dim, np.float32))
    std = rng.uniform(0.5, 2, config.command_dim).astype(np.float32)
    command = Normalizer(np.zeros(config.command_dim, np.float32), std)
    SaveRun(tmp_path, Run(AutoEncoder(), residual, normalizer, command, 100.0, 10.0, demos=["a", "b"], styles=[{}, {}]))
    loaded = LoadRun(tmp_path).pblstm
    assert loaded.config.residual_command
    with torch.no_grad():
        torch.testing.assert_close(loaded(s, u, loaded.pb[[0, 1]])[1], u_res)


def test_a_residual_network_and_an_absolute_one_are_not_stacked():
    config = PBLSTMConfig(input_widths=[8] * 4, lstm_hidden=8, output_widths=[8] * 3)
    with pytest.raises(ValueError, match="architectures differ"):
        StackedPBLSTMs([PBLSTM(config), PBLSTM(PBLSTMConfig(**{**config.__dict__, "residual_command": True}))])
