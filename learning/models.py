"""The networks of the paper's imitation learning: an image autoencoder and the PB-LSTM.

``AutoEncoder`` compresses the 128x96 head camera image to 12 numbers (paper,
"Teaching and Learning"); ``PBLSTM`` is the recurrent predictor of eq. (1),
(s_{t+1}, u_{t+1}) = h(s_t, u_t, p), with a learned parametric bias per
demonstration; ``StackedPBLSTMs`` steps several of them (an ensemble) as one batched
computation at run time. ``Normalizer`` holds the per-dimension statistics that map s and u
to the normalized units the network works in.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import nn
from wbil.learning.config import AutoEncoderConfig, PBLSTMConfig

ENCODERS = ("conv", "keypoints")


class SpatialSoftArgmax(nn.Module):
    r"""Per channel, the expected image position under a softmax of its activations.

    (B, C, H, W) -> (B, 2C): for channel c, a = softmax(f_c / T) over the H x W pixels
    and the output is (sum a x, sum a y) with x, y in [-1, 1] across the image
    (x1..xC, then y1..yC). The temperature T is learned. This is the feature-point
    layer of deep spatial autoencoders (Finn, Tan, Duan, Darrell, Levine, Abbeel,
    ICRA 2016): the code is where things are, not what the image looks like.
    """

    def __init__(self, height: int, width: int):
        super().__init__()
        ys, xs = torch.meshgrid(torch.linspace(-1.0, 1.0, height), torch.linspace(-1.0, 1.0, width), indexing="ij")
        self.register_buffer("pos_x", xs.reshape(-1))
        self.register_buffer("pos_y", ys.reshape(-1))
        self.log_temperature = nn.Parameter(torch.zeros(1))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        attention = torch.softmax(features.flatten(2) / self.log_temperature.exp(), dim=-1)
        return torch.cat([attention @ self.pos_x, attention @ self.pos_y], dim=1)


class AutoEncoder(nn.Module):
    """Convolutional autoencoder: RGB image in [0, 1] (B, 3, H, W) -> latent in (-1, 1)^latent_dim.

    Encoder ``"conv"``: four 4x4 stride-2 convolutions with batch norm and ReLU (96x128
    -> 6x8) and a linear layer with tanh, so the latent is bounded like the PB-LSTM's
    tanh units. Encoder ``"keypoints"``: two 4x4 stride-2 and one 3x3 convolution with
    batch norm and ReLU (-> 24x32), a 1x1 convolution to latent_dim / 2 feature maps and
    a SpatialSoftArgmax: the latent is the (x, y) image position of latent_dim / 2
    learned feature points, in [-1, 1]. The decoder (the same for both) mirrors the
    "conv" encoder with transposed convolutions and ends in a sigmoid. Batch norm
    matters: without it training sat for hundreds of steps at the mean image (pixel
    MSE 0.0057 against 0.0013 with it after 600 steps of 32 synthetic frames), since
    the informative hands and objects cover only a few percent of the pixels.

    Args:
        config: AutoEncoderConfig.
    """

    def __init__(self, config: AutoEncoderConfig | None = None):
        super().__init__()
        self.config = config or AutoEncoderConfig()
        c = self.config
        downsample = 2 ** len(c.channels)
        if c.image_height % downsample or c.image_width % downsample:
            raise ValueError(f"image size {c.image_width}x{c.image_height} is not divisible by {downsample}")
        self._feature_shape = (c.channels[-1], c.image_height // downsample, c.image_width // downsample)
        features = int(np.prod(self._feature_shape))
        if c.encoder not in ENCODERS:
            raise ValueError(f"encoder {c.encoder!r} is not one of {ENCODERS}")
        layers, previous = [], 3
        if c.encoder == "conv":
            for width in c.channels:
                layers += [nn.Conv2d(previous, width, kernel_size=4, stride=2, padding=1), nn.BatchNorm2d(width)]
                layers.append(nn.ReLU())
                previous = width
            self.encoder_conv = nn.Sequential(*layers)
            self.encoder_fc = nn.Linear(features, c.latent_dim)
        else:
            if c.latent_dim % 2 or len(c.keypoint_channels) != 3:
                raise ValueError("the keypoint encoder needs an even latent_dim and 3 keypoint_channels")
            for k, width in enumerate(c.keypoint_channels):
                kernel, stride = (4, 2) if k < 2 else (3, 1)
                layers += [nn.Conv2d(previous, width, kernel_size=kernel, stride=stride, padding=1)]
                layers += [nn.BatchNorm2d(width), nn.ReLU()]
                previous = width
            layers.append(nn.Conv2d(previous, c.latent_dim // 2, kernel_size=1))
            self.encoder_conv = nn.Sequential(*layers)
            self.encoder_fc = SpatialSoftArgmax(c.image_height // 4, c.image_width // 4)
        self.decoder_fc = nn.Linear(c.latent_dim, features)
        layers = []
        widths = list(reversed(c.channels))
        for i, width in enumerate(widths):
            out = widths[i + 1] if i + 1 < len(widths) else 3
            layers.append(nn.ConvTranspose2d(width, out, kernel_size=4, stride=2, padding=1))
            layers += [nn.BatchNorm2d(out), nn.ReLU()] if i + 1 < len(widths) else [nn.Sigmoid()]
        self.decoder_conv = nn.Sequential(*layers)

    def Encode(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) float in [0, 1] -> (B, latent_dim) in (-1, 1)."""
        if self.config.encoder == "keypoints":
            return self.encoder_fc(self.encoder_conv(images))
        return torch.tanh(self.encoder_fc(self.encoder_conv(images).flatten(1)))

    def Decode(self, latent: torch.Tensor) -> torch.Tensor:
        """(B, latent_dim) -> (B, 3, H, W) in (0, 1)."""
        features = torch.relu(self.decoder_fc(latent)).view(-1, *self._feature_shape)
        return self.decoder_conv(features)

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns (reconstruction, latent)."""
        latent = self.Encode(images)
        return self.Decode(latent), latent


def ImagesToTensor(images: np.ndarray | torch.Tensor) -> torch.Tensor:
    """(B, H, W, 3|4) uint8 RGB(A) -> (B, 3, H, W) float32 in [0, 1] (alpha dropped)."""
    if isinstance(images, np.ndarray) and not images.flags.writeable:
        images = images.copy()  # e.g. a view of a Drake image
    tensor = torch.as_tensor(images)
    if tensor.dim() == 3:
        tensor = tensor.unsqueeze(0)
    return tensor[..., :3].permute(0, 3, 1, 2).float().div_(255.0)


class PBLSTM(nn.Module):
    r"""The recurrent predictor with parametric bias (RNNPB with LSTM cells), paper eq. (1).

    .. math::  (s_{t+1}, u_{t+1}) = h(s_t, u_t, p_k)

    Ten layers, as in the paper: four fully connected layers with tanh, two LSTM layers
    (one ``nn.LSTM`` with ``num_layers=2``; the LSTM's own gates use sigmoid/tanh), and
    four fully connected layers, the first three with tanh. The *last* layer is linear:
    s and u are z-scored (zero mean, unit std per dimension), so about a third of the
    targets lie outside (-1, 1), where a tanh output could not reach them. (The paper's
    "tanh activations" fits targets scaled into (-1, 1); with z-scores a bounded output
    would clip every large excursion, e.g. a gripper closing or a lifting force.)

    The input is concat(s_t, u_t, p). ``pb`` is a (num_demos, pb_dim) parameter
    initialized to zero and learned with the weights; row k belongs to demonstration k.
    With ``config.residual_command`` the command output is added to the input command
    (u_{t+1} = u_t + f(s_t, u_t, p)); the layers are the same.

    Args:
        config: PBLSTMConfig.
    """

    def __init__(self, config: PBLSTMConfig | None = None):
        super().__init__()
        self.config = config or PBLSTMConfig()
        c = self.config
        if len(c.input_widths) != 4 or len(c.output_widths) != 3:
            raise ValueError("PBLSTM has 4 input FC layers and 4 output FC layers (3 widths + the output)")
        input_dim = c.state_dim + c.command_dim + c.pb_dim
        self.output_dim = c.state_dim + c.command_dim
        layers, previous = [], input_dim
        for width in c.input_widths:
            layers += [nn.Linear(previous, width), nn.Tanh()]
            previous = width
        self.input_layers = nn.Sequential(*layers)
        self.lstm = nn.LSTM(input_size=previous, hidden_size=c.lstm_hidden, num_layers=2, batch_first=True)
        layers, previous = [], c.lstm_hidden
        for width in c.output_widths:
            layers += [nn.Linear(previous, width), nn.Tanh()]
            previous = width
        layers.append(nn.Linear(previous, self.output_dim))
        self.output_layers = nn.Sequential(*layers)
        self.pb = nn.Parameter(torch.zeros(c.num_demos, c.pb_dim))

    def forward(
        self,
        state: torch.Tensor,
        command: torch.Tensor,
        pb: torch.Tensor,
        hidden: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Predicts a sequence one step ahead.

        Args:
            state: (B, T, state_dim) normalized s_t.
            command: (B, T, command_dim) normalized u_t.
            pb: (B, pb_dim) parametric bias per sequence (e.g. ``self.pb[demo_index]``),
                or (B, T, pb_dim).
            hidden: LSTM (h, c), each (2, B, lstm_hidden); None: zeros.

        Returns:
            (predicted s_{t+1} (B, T, state_dim), predicted u_{t+1} (B, T, command_dim), (h, c)).
        """
        if pb.dim() == 2:
            pb = pb.unsqueeze(1).expand(-1, state.shape[1], -1)
        features = self.input_layers(torch.cat([state, command, pb], dim=-1))
        features, hidden = self.lstm(features, hidden)
        output = self.output_layers(features)
        predicted_u = output[..., self.config.state_dim :]
        if self.config.residual_command:
            predicted_u = command + predicted_u
        return output[..., : self.config.state_dim], predicted_u, hidden

    def Step(
        self,
        state: torch.Tensor,
        command: torch.Tensor,
        pb: torch.Tensor,
        hidden: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """One time step: s_t (state_dim,), u_t (command_dim,), p (pb_dim,), (h, c) each
        (2, 1, lstm_hidden) or None -> (s_{t+1}, u_{t+1}, (h, c))."""
        s, u, hidden = self(state.view(1, 1, -1), command.view(1, 1, -1), pb.view(1, -1), hidden)
        return s.view(-1), u.view(-1), hidden


class StackedPBLSTMs:
    r"""K PB-LSTMs of one architecture stepped together as one batched computation.

    The run-time step of an ensemble (``Policy``): each layer's weights are stacked over
    the networks, so a fully connected layer is one batched product
    ``torch.baddbmm(b, x, W^T)`` over K instead of K separate layers, and the two LSTM
    layers are the LSTM cell written out with batched products (PyTorch's gate order
    i, f, g, o):

    .. math::

        (i, f, g, o) = x W_{ih}^T + b_{ih} + h W_{hh}^T + b_{hh}, \qquad
        c' = \sigma(f) c + \sigma(i) \tanh(g), \qquad h' = \sigma(o) \tanh(c')

    Network k's result equals ``models[k]`` (``Step`` or a sequence; float32 rounding
    aside). The weights
    are copied at construction (a frozen, loaded run); later changes to the models are
    not seen.

    Args:
        models: the PB-LSTMs, all with the same PBLSTMConfig apart from ``num_demos``.
    """

    def __init__(self, models: list[PBLSTM]):
        if not models:
            raise ValueError("StackedPBLSTMs needs at least one network")
        first = models[0].config
        for model in models[1:]:
            if replace(model.config, num_demos=first.num_demos) != first:
                raise ValueError(f"the networks' architectures differ: {model.config} against {first}")
        self.size = len(models)
        self.state_dim = first.state_dim
        self.residual_command = first.residual_command
        self.hidden_size = first.lstm_hidden
        with torch.no_grad():
            self._input = [self._Linear(models, i) for i in range(0, 2 * len(first.input_widths), 2)]
            self._output = [
                self._Linear(models, i, "output_layers") for i in range(0, 2 * len(first.output_widths) + 1, 2)
            ]
            self._lstm = []
            for layer in range(models[0].lstm.num_layers):
                weights = [dict(m.lstm.named_parameters()) for m in models]
                self._lstm.append(
                    (
                        torch.stack([w[f"weight_ih_l{layer}"].T for w in weights]).contiguous(),
                        torch.stack([w[f"weight_hh_l{layer}"].T for w in weights]).contiguous(),
                        torch.stack([(w[f"bias_ih_l{layer}"] + w[f"bias_hh_l{layer}"]).view(1, -1) for w in weights]),
                    )
                )

    @staticmethod
    def _Linear(models: list[PBLSTM], index: int, block: str = "input_layers") -> tuple[torch.Tensor, torch.Tensor]:
        linears = [getattr(m, block)[index] for m in models]
        weight = torch.stack([linear.weight.T for linear in linears]).contiguous()  # (K, in, out)
        bias = torch.stack([linear.bias.view(1, -1) for linear in linears])  # (K, 1, out)
        return weight.detach().clone(), bias.detach().clone()

    def Forward(
        self,
        states: torch.Tensor,
        commands: torch.Tensor,
        pbs: torch.Tensor,
        hidden: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """Every network over one input sequence, the same for all of them.

        Autograd follows ``pbs`` (the weights are constants): the online PB update takes
        its gradient steps through this.

        Args:
            states: s_t (T, state_dim).
            commands: u_t (T, command_dim).
            pbs: (K, pb_dim), network k's parametric bias in row k.
            hidden: (h, c), each (lstm layers, K, lstm_hidden): network k's nn.LSTM state
                is ``(h[:, k:k+1], c[:, k:k+1])``; None: zeros.

        Returns:
            (s_{t+1} (K, T, state_dim), u_{t+1} (K, T, command_dim), (h, c) after the
            last step).
        """
        k, steps = self.size, states.shape[0]
        inputs = torch.cat([states, commands], dim=-1).unsqueeze(0).expand(k, -1, -1)
        x = torch.cat([inputs, pbs.unsqueeze(1).expand(-1, steps, -1)], dim=-1)  # (K, T, input)
        for weight, bias in self._input:
            x = torch.tanh(torch.baddbmm(bias, x, weight))
        if hidden is None:
            zeros = torch.zeros(len(self._lstm), k, self.hidden_size)
            hidden = (zeros, zeros)
        h_out, c_out = [], []
        for layer, (weight_ih, weight_hh, bias) in enumerate(self._lstm):
            # The input part of the gates for all steps at once; the recurrence step by step.
            gates_in = torch.baddbmm(bias, x, weight_ih)  # (K, T, 4 hidden)
            h, c = hidden[0][layer].unsqueeze(1), hidden[1][layer].unsqueeze(1)  # (K, 1, hidden)
            outputs = []
            for t in range(steps):
                gates = torch.baddbmm(gates_in[:, t : t + 1], h, weight_hh)
                i, f, g, o = gates.chunk(4, dim=-1)
                c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
                h = torch.sigmoid(o) * torch.tanh(c)
                outputs.append(h)
            x = torch.cat(outputs, dim=1)
            h_out.append(h.squeeze(1))
            c_out.append(c.squeeze(1))
        for index, (weight, bias) in enumerate(self._output):
            x = torch.baddbmm(bias, x, weight)
            if index + 1 < len(self._output):
                x = torch.tanh(x)
        predicted_u = x[..., self.state_dim :]
        if self.residual_command:
            predicted_u = commands.unsqueeze(0) + predicted_u
        return x[..., : self.state_dim], predicted_u, (torch.stack(h_out), torch.stack(c_out))

    def Step(
        self,
        state: torch.Tensor,
        command: torch.Tensor,
        pbs: torch.Tensor,
        hidden: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """One time step of every network (under ``torch.no_grad``): s_t (state_dim,) and
        u_t (command_dim,), the same for every network, and ``pbs`` and ``hidden`` as in
        ``Forward`` -> (s_{t+1} (K, state_dim), u_{t+1} (K, command_dim), (h, c))."""
        with torch.no_grad():
            s, u, hidden = self.Forward(state.view(1, -1), command.view(1, -1), pbs, hidden)
        return s[:, 0], u[:, 0], hidden


def LayerStructure(model: PBLSTM) -> list[str]:
    """The layers of ``model`` in order, one entry per paper layer: ``Linear+Tanh``,
    ``Linear`` (no activation), ``LSTM`` (one entry per stacked LSTM layer)."""
    layers = []
    for block in (model.input_layers, "lstm", model.output_layers):
        if block == "lstm":
            layers += ["LSTM"] * model.lstm.num_layers
            continue
        modules = list(block)
        for i, module in enumerate(modules):
            if isinstance(module, nn.Linear):
                tanh = i + 1 < len(modules) and isinstance(modules[i + 1], nn.Tanh)
                layers.append("Linear+Tanh" if tanh else "Linear")
            elif not isinstance(module, nn.Tanh):
                layers.append(type(module).__name__)
    return layers


def CheckLayerStructure(model: PBLSTM) -> None:
    """Raises ValueError unless ``model`` has the paper's 10 layers: 4 FC (tanh), 2 LSTM,
    3 FC (tanh) and a linear output FC."""
    expected = ["Linear+Tanh"] * 4 + ["LSTM"] * 2 + ["Linear+Tanh"] * 3 + ["Linear"]
    layers = LayerStructure(model)
    if layers != expected:
        raise ValueError(f"PBLSTM layers {layers} differ from {expected}")


@dataclass
class Normalizer:
    """Per-dimension z-scoring: x_normalized = (x - mean) / std, std floored for constant dims."""

    mean: np.ndarray
    std: np.ndarray

    @staticmethod
    def Fit(samples: np.ndarray, std_floor: float) -> Normalizer:
        """Statistics of (N, D) ``samples``; dims with std below ``std_floor`` get ``std_floor``."""
        samples = np.asarray(samples, dtype=np.float64)
        mean = samples.mean(axis=0)
        std = np.maximum(samples.std(axis=0), std_floor)
        return Normalizer(mean.astype(np.float32), std.astype(np.float32))

    def Normalize(self, x):
        if isinstance(x, torch.Tensor):
            return (x - torch.as_tensor(self.mean)) / torch.as_tensor(self.std)
        return (np.asarray(x, dtype=np.float32) - self.mean) / self.std

    def Denormalize(self, x):
        if isinstance(x, torch.Tensor):
            return x * torch.as_tensor(self.std) + torch.as_tensor(self.mean)
        return np.asarray(x, dtype=np.float32) * self.std + self.mean

    def ToDict(self) -> dict:
        return {"mean": torch.as_tensor(self.mean).clone(), "std": torch.as_tensor(self.std).clone()}

    @staticmethod
    def FromDict(data: dict) -> Normalizer:
        return Normalizer(np.asarray(data["mean"], np.float32), np.asarray(data["std"], np.float32))


def WrenchFeatures(wrench, force_scale: float, torque_scale: float):
    """(..., 4, 6) sensor wrenches [f; tau] -> (..., 24) scaled features (forces / force_scale,
    torques / torque_scale), numpy or torch."""
    if isinstance(wrench, torch.Tensor):
        scale = torch.tensor([force_scale] * 3 + [torque_scale] * 3, dtype=wrench.dtype)
        return (wrench / scale).flatten(-2)
    wrench = np.asarray(wrench, dtype=np.float32)
    scale = np.array([force_scale] * 3 + [torque_scale] * 3, dtype=np.float32)
    return (wrench / scale).reshape(*wrench.shape[:-2], -1)
