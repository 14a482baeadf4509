r"""The learned policy at run time: image + wrenches + joints -> next whole-body joint command.

``LoadPolicy(run_dir)`` reads a run folder written by Train. ``Policy.Step`` runs
the paper's loop once per control period (10 Hz):

1. encode the head camera image to the 12-d latent z_t with the autoencoder;
2. s_t = (z_t, scaled wrenches), u_t = the command the policy output last step
   (q_measured on the first step), both z-scored with the training statistics; a run
   trained with the grasp clock (learning/grasp_clock.py) appends to s_t the clock of
   u_t, stepped as in training;
3. one PB-LSTM step with the carried LSTM state (h, c) gives
   (\hat s_{t+1}, \hat u_{t+1}) = h(s_t, u_t, p) (for an ensemble run, the mean over
   its networks, each with its own (h, c) and p);
4. return the de-normalized \hat u_{t+1} as the joint command.

The parametric bias p is ``fixed`` (a given p, by default the mean of the training
PBs) or ``online``: the recognition mode of RNNPB, see ``Policy.UpdatePB``.
"""

from __future__ import annotations

import collections
import os
from pathlib import Path

import numpy as np
import torch
from wbil.learning.checkpoint import LoadRun, Run
from wbil.learning.config import PolicyConfig
from wbil.learning.episodes import IMAGE_HEIGHT, IMAGE_WIDTH, SENSOR_NAMES
from wbil.learning.grasp_clock import GraspClock
from wbil.learning.models import ImagesToTensor, StackedPBLSTMs, WrenchFeatures
from wbil.models.jaxon import JOINT_NAMES

PB_MODES = ("fixed", "online")


class Policy:
    r"""A loaded PB-LSTM policy with its recurrent state.

    A run may hold an ensemble of PB-LSTMs trained on the same autoencoder and data
    with different seeds (``TrainConfig.ensemble``). Each keeps its own LSTM state and
    parametric bias; the policy's prediction is the mean of theirs (normalized units),
    and that mean is every member's u_t at the next step. The networks are stepped as
    one batched computation (``StackedPBLSTMs``), so an ensemble costs little more per
    step than one network.

    Online parametric bias (``config.pb_mode == "online"``, after Tani's RNNPB
    recognition), per member: the policy keeps the last W = ``config.window`` steps'
    inputs (s_\tau, u_\tau) and the LSTM state before the oldest of them. Before each
    step (every ``update_every`` steps, once W >= 1 past steps are known) it takes
    ``config.iterations`` gradient steps on p alone, the network weights frozen:

    .. math::

        E(p) = \frac{1}{W\,n_s} \sum_{\tau=t-W}^{t-1} \lVert \hat s_{\tau+1}(p) - s_{\tau+1} \rVert^2,
        \qquad
        p \leftarrow \Pi\bigl(p - \mathrm{clip}_{\delta}(\eta \, \nabla_p E)\bigr)

    where \hat s_{\tau+1}(p) re-runs the window from its stored LSTM state with the
    candidate p, s are the observed (normalized) sensory states, \eta =
    ``config.step_size``, clip_\delta limits the norm of one change to \delta =
    ``config.max_step``, and \Pi clamps p to the training PBs' bounding box widened
    by ``config.pb_margin``. Only s enters E: u is the policy's own output and says
    nothing about the demonstrator. The LSTM state at t is then recomputed over the
    window with the new p. Each network's E depends on its own p only, so the
    networks take these steps together, through one batched forward pass over the
    window (``StackedPBLSTMs.Forward``) and the gradient of the sum of their E.

    Args:
        run: the models and statistics of a run folder (LoadRun).
        config: PolicyConfig.
    """

    def __init__(self, run: Run, config: PolicyConfig | None = None):
        self.run = run
        self.config = config or PolicyConfig()
        if self.config.pb_mode not in PB_MODES:
            raise ValueError(f"pb_mode {self.config.pb_mode!r} is not one of {PB_MODES}")
        if self.config.num_threads is not None:
            torch.set_num_threads(self.config.num_threads)
        for parameter in run.autoencoder.parameters():
            parameter.requires_grad_(False)
        models = [run.pblstm, *run.extra_pblstms]
        initial = None
        if self.config.pb is not None:
            initial = torch.as_tensor(self.config.pb, dtype=torch.float32)
            if initial.shape != (run.pblstm.config.pb_dim,):
                raise ValueError(f"pb {self.config.pb} must have {run.pblstm.config.pb_dim} entries")
            if len(models) > 1:
                raise ValueError(
                    f"pb {self.config.pb} is a point in one network's PB space; this run is an ensemble of "
                    f"{len(models)} networks, each with its own (use the default, each network's mean PB)"
                )
        # Per network (one row each): the training PBs' bounding box widened by pb_margin
        # (the online PB's bounds) and the PB a new episode starts from.
        training = [model.pb.detach() for model in models]
        self._pb_lower = torch.stack([pb.min(dim=0).values for pb in training]) - self.config.pb_margin
        self._pb_upper = torch.stack([pb.max(dim=0).values for pb in training]) + self.config.pb_margin
        self._initial_pbs = (
            initial.view(1, -1) if initial is not None else torch.stack([pb.mean(dim=0) for pb in training])
        )
        self._stack = StackedPBLSTMs(models)
        self._state_mean = torch.as_tensor(run.state_normalizer.mean)
        self._state_std = torch.as_tensor(run.state_normalizer.std)
        self._command_mean = torch.as_tensor(run.command_normalizer.mean)
        self._command_std = torch.as_tensor(run.command_normalizer.std)
        self._clock = None if run.grasp_clock is None else GraspClock(**run.grasp_clock)
        self.Reset()

    @property
    def pb(self) -> np.ndarray:
        """The parametric bias in use (of the first network of an ensemble)."""
        return self._pbs[0].numpy().copy()

    @property
    def pbs(self) -> np.ndarray:
        """The parametric bias in use of each network, (networks, pb_dim)."""
        return self._pbs.numpy().copy()

    @property
    def pb_lower(self) -> torch.Tensor:
        """Lower bound of the online PB (of the first network)."""
        return self._pb_lower[0]

    @property
    def pb_upper(self) -> torch.Tensor:
        """Upper bound of the online PB (of the first network)."""
        return self._pb_upper[0]

    @property
    def ensemble_size(self) -> int:
        """How many PB-LSTMs the policy averages (1: a single network)."""
        return self._stack.size

    @property
    def steps(self) -> int:
        return self._steps

    @property
    def prediction_error(self) -> float:
        """RMS (normalized units) of the last step's observed s against its prediction (nan before)."""
        return self._prediction_error

    def Reset(self, command: np.ndarray | None = None) -> None:
        """Forgets the recurrent state, the last command and the PB estimate (new episode).

        ``command``: the joint command in force at the start (u_0 of the first step). The
        demonstrations' u is the pose generators' command, whose legs differ from the
        measured ones (the balance controller solves its own leg IK): the measured
        posture as u_0 is off the training data, and the policy then stays put. Without
        it the first step uses q_measured."""
        self._pbs = self._initial_pbs.clone()  # (networks, pb_dim), the PBs in use
        self._hidden = None  # (h, c), each (LSTM layers, networks, hidden); None: zeros
        # The online window: (LSTM state before the step, s, u) of the last W steps.
        self._window = collections.deque(maxlen=max(1, self.config.window))
        self._previous_command = None if command is None else torch.as_tensor(np.asarray(command, dtype=np.float32))
        self._predicted_state = None
        self._prediction_error = float("nan")
        self._steps = 0
        if self._clock is not None:
            self._clock.Reset()

    def _StateVector(self, image_rgb: np.ndarray, wrenches: np.ndarray, command=None) -> torch.Tensor:
        """The normalized s_t; for a run with the grasp clock, ``command`` (45,) is the input
        u_t (raw), and the clock steps once with it."""
        latent = self.run.autoencoder.Encode(ImagesToTensor(image_rgb))[0]
        parts = [latent, torch.as_tensor(WrenchFeatures(wrenches, self.run.force_scale, self.run.torque_scale))]
        if self._clock is not None:
            if command is None:
                raise ValueError("this run's s has the grasp clock: the state needs the input command")
            parts.append(torch.as_tensor(self._clock.Step(np.asarray(command))))
        return (torch.cat(parts) - self._state_mean) / self._state_std

    def Step(self, image_rgb: np.ndarray, wrenches: np.ndarray, q_measured: np.ndarray) -> np.ndarray:
        """The next joint command (45, wbil joint order, rad).

        Args:
            image_rgb: (96, 128, 3) uint8 RGB (or RGBA; alpha is dropped).
            wrenches: (4, 6) [f; tau] per sensor, SENSOR_NAMES order.
            q_measured: (45,) measured joint angles.

        Returns the prediction; when an input or the prediction is not finite the result
        is not finite and the policy's state is left as it was (the caller holds).
        """
        image_rgb = np.asarray(image_rgb)
        wrenches = np.asarray(wrenches, dtype=np.float32)
        q_measured = np.asarray(q_measured, dtype=np.float32)
        if image_rgb.shape[:2] != (IMAGE_HEIGHT, IMAGE_WIDTH) or image_rgb.ndim != 3 or image_rgb.shape[2] < 3:
            raise ValueError(f"image must be ({IMAGE_HEIGHT}, {IMAGE_WIDTH}, 3), got {image_rgb.shape}")
        if wrenches.shape != (len(SENSOR_NAMES), 6):
            raise ValueError(f"wrenches must be ({len(SENSOR_NAMES)}, 6), got {wrenches.shape}")
        if q_measured.shape != (len(JOINT_NAMES),):
            raise ValueError(f"q_measured must be ({len(JOINT_NAMES)},), got {q_measured.shape}")
        if not (np.all(np.isfinite(wrenches)) and np.all(np.isfinite(q_measured))):
            return np.full(len(JOINT_NAMES), np.nan)
        clock_before = None if self._clock is None else self._clock.Save()
        with torch.no_grad():
            raw_command = self._previous_command if self._previous_command is not None else torch.from_numpy(q_measured)
            state = self._StateVector(image_rgb, wrenches, raw_command.numpy())
            command = (raw_command - self._command_mean) / self._command_std
        if self._predicted_state is not None:
            self._prediction_error = float(torch.sqrt(torch.mean((state - self._predicted_state) ** 2)))
        online = self.config.pb_mode == "online"
        before = (self._pbs, self._hidden)
        if online and self._window and self._steps % max(1, self.config.update_every) == 0:
            self.UpdatePB(state)
        with torch.no_grad():
            states, commands, hidden = self._stack.Step(state, command, self._pbs, self._hidden)
            predicted_state = states.mean(dim=0)
            q_next = commands.mean(dim=0) * self._command_std + self._command_mean
        if not bool(torch.all(torch.isfinite(q_next))):
            self._pbs, self._hidden = before
            if self._clock is not None:
                self._clock.Restore(clock_before)
            return q_next.double().numpy()
        if online:
            self._window.append((self._hidden, state, command))
        self._hidden = hidden
        self._previous_command = q_next
        self._predicted_state = predicted_state
        self._steps += 1
        return q_next.double().numpy()

    def UpdatePB(self, current_state: torch.Tensor) -> float:
        """The online PB update (see the class docstring) of every network with the newest
        observed s ``current_state`` (normalized); returns the mean over the networks of
        the window error E after the update (nan before any past step is known). A
        network whose new p or E is not finite keeps its p and LSTM state."""
        if not self._window:
            return float("nan")
        hidden0 = self._window[0][0]
        states = torch.stack([entry[1] for entry in self._window])
        commands = torch.stack([entry[2] for entry in self._window])
        targets = torch.cat([states[1:], current_state.view(1, -1)])
        pb = self._pbs.clone()
        for _ in range(self.config.iterations):
            pb.requires_grad_(True)
            predicted, _, _ = self._stack.Forward(states, commands, pb, hidden0)
            errors = torch.mean((predicted - targets) ** 2, dim=(1, 2))
            (gradient,) = torch.autograd.grad(errors.sum(), pb)
            with torch.no_grad():
                change = -self.config.step_size * gradient
                norms = torch.linalg.norm(change, dim=1, keepdim=True)
                change = torch.where(norms > self.config.max_step, change * (self.config.max_step / norms), change)
                pb = torch.maximum(torch.minimum(pb + change, self._pb_upper), self._pb_lower).detach()
        with torch.no_grad():
            predicted, _, hidden = self._stack.Forward(states, commands, pb, hidden0)
            errors = torch.mean((predicted - targets) ** 2, dim=(1, 2))
        accepted = torch.isfinite(errors) & torch.all(torch.isfinite(pb), dim=1)
        self._pbs = torch.where(accepted.view(-1, 1), pb, self._pbs)
        old = self._hidden if self._hidden is not None else tuple(torch.zeros_like(part) for part in hidden)
        keep = accepted.view(1, -1, 1)
        self._hidden = tuple(torch.where(keep, new, previous) for new, previous in zip(hidden, old, strict=True))
        return float(errors.mean())


def LoadPolicy(run_dir: str | os.PathLike, config: PolicyConfig | None = None) -> Policy:
    """The policy of a run folder written by Train.

    Raises CheckpointError (wbil.learning.checkpoint) with a clear message for a missing
    folder or file, a damaged checkpoint, another checkpoint version, or joint or sensor
    names that differ from the current robot model.
    """
    return Policy(LoadRun(Path(run_dir)), config)
