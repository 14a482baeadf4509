"""The LearnedPolicy: the trained PB-LSTM in the loop, in place of the operator's chain."""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U
from wbil.learning.config import PolicyConfig
from wbil.learning.episodes import IMAGE_HEIGHT, IMAGE_WIDTH, SENSOR_NAMES
from wbil.learning.policy import LoadPolicy, Policy
from wbil.models.jaxon import JOINT_NAMES


@dataclass
class LearnedPolicyParams:
    """Args of LearnedPolicy."""

    # Control period (s); the paper's policy runs at the camera rate, 10 Hz. Keep it equal
    # to the EpisodeRecorder's period: the network predicts one recorded step ahead.
    period: float = 0.1
    # The command stays at q_initial until this time (s), then the policy starts from its
    # initial state (u_0 = q_initial): the robot first settles into the posture the
    # demonstrations start from (their recordings begin after the pose generators have
    # settled, with the head and legs where those put them, not in the station's reset
    # pose).
    start_time: float = 0.0


@dataclass
class PolicyStatus:
    """What the LearnedPolicy did on its last tick (the ``policy_status`` port)."""

    # Wall time of the last tick (ms): input evaluation, encoding, LSTM step, PB update.
    step_ms: float = 0.0
    # Parametric bias in use (of the first network of an ensemble run; Policy.pbs has all).
    pb: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # Ticks run (with a camera image), and those whose prediction (or input) was not
    # finite, the last good command held.
    steps: int = 0
    held_count: int = 0
    # The command was not updated on the last tick (bad input or prediction, or no image yet).
    held: bool = False
    # The camera has delivered a rendered image (before that the policy waits, holding q_initial).
    camera_ready: bool = False
    # RMS (normalized units) of the observed s against the previous tick's prediction.
    prediction_error: float = float("nan")
    time: float = 0.0


class LearnedPolicy(LeafSystem):
    """Runs a trained Policy at a fixed rate: camera image, wrenches, joints -> joint command.

    Every ``period`` it evaluates its inputs, runs ``Policy.Step`` and keeps the predicted
    command in discrete state (a zero-order hold, initialized to ``q_initial``). A
    non-finite input or prediction leaves the command at its last good value and is
    counted in ``policy_status``. Until the camera delivers its first render (the
    station's camera hold starts with an all-zero image, alpha 0) the policy does not
    step and the command stays at ``q_initial``. The initialization event resets the
    policy (LSTM state, last command, online PB), so each simulation starts a fresh
    episode.

    The policy's recurrent state lives in the ``Policy`` object, outside the context:
    use one LearnedPolicy per simulated episode stream (one context).

    Timing: an update at t_k reads the camera's zero-order hold before that hold's own
    update at t_k, i.e. the frame sampled at t_(k-1); the EpisodeRecorder's publish at
    t_k sees the same values, so training data and run time agree.

    .. pydrake_system::

        name: LearnedPolicy
        input_ports:
        - head_camera_rgb_image
        - right_wrist_wrench_measured
        - left_wrist_wrench_measured
        - right_ankle_wrench_measured
        - left_ankle_wrench_measured
        - q_measured
        output_ports:
        - q_command
        - policy_status

    Args:
        policy: a loaded Policy (LoadPolicy(run_dir)).
        q_initial: the command held until the first tick (wbil joint order, 45).
        params: LearnedPolicyParams.
    """

    def __init__(self, policy: Policy, q_initial: np.ndarray, params: LearnedPolicyParams | None = None):
        super().__init__()
        self._params = params or LearnedPolicyParams()
        self._policy = policy
        q_initial = np.asarray(q_initial, dtype=float)
        if q_initial.shape != (len(JOINT_NAMES),):
            raise ValueError(f"q_initial must have {len(JOINT_NAMES)} entries, got {q_initial.shape}")
        self._q_initial = q_initial
        self._image_port = self.DeclareAbstractInputPort(
            name="head_camera_rgb_image", model_value=AbstractValue.Make(ImageRgba8U(IMAGE_WIDTH, IMAGE_HEIGHT))
        )
        self._wrench_ports = [
            self.DeclareVectorInputPort(name=f"{sensor}_wrench_measured", size=6) for sensor in SENSOR_NAMES
        ]
        self._q_measured_port = self.DeclareVectorInputPort(name="q_measured", size=len(JOINT_NAMES))
        self._command_index = self.DeclareDiscreteState(q_initial)
        self._status_index = self.DeclareAbstractState(AbstractValue.Make(PolicyStatus(pb=policy.pb)))
        self.DeclareStateOutputPort("q_command", self._command_index)
        self.DeclareStateOutputPort("policy_status", self._status_index)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._Initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            period_sec=self._params.period, offset_sec=0.0, update=self._UpdateCommand
        )

    @property
    def policy(self) -> Policy:
        return self._policy

    def _Initialize(self, context, state):
        self._policy.Reset(self._q_initial)
        state.get_mutable_discrete_state().get_mutable_vector(self._command_index).SetFromVector(self._q_initial)
        state.get_mutable_abstract_state(self._status_index).set_value(PolicyStatus(pb=self._policy.pb))

    def _UpdateCommand(self, context, state):
        start = time.perf_counter()
        if not self._image_port.HasValue(context):
            raise RuntimeError("LearnedPolicy: head_camera_rgb_image is not connected (enable the head camera)")
        image = self._image_port.Eval(context)
        if (image.width(), image.height()) != (IMAGE_WIDTH, IMAGE_HEIGHT):
            raise ValueError(
                f"LearnedPolicy: the camera image is {image.width()}x{image.height()}, "
                f"the policy was trained on {IMAGE_WIDTH}x{IMAGE_HEIGHT}"
            )
        previous = context.get_abstract_state(self._status_index).get_value()
        # A camera hold that has not sampled a render yet holds an all-zero image (a
        # render is opaque: alpha 255). Wait for the first frame without stepping.
        camera_ready = bool(image.data[:, :, 3].any())
        # Until start_time the command stays q_initial and the policy is not stepped (it
        # is still as its initialization event reset it).
        stepping = camera_ready and context.get_time() >= self._params.start_time - 1e-9
        held = True
        if stepping:
            wrenches = np.stack([port.Eval(context) for port in self._wrench_ports])
            q_measured = self._q_measured_port.Eval(context)
            q_next = self._policy.Step(image.data[:, :, :3], wrenches, q_measured)
            held = not np.all(np.isfinite(q_next))
            if not held:
                state.get_mutable_discrete_state().get_mutable_vector(self._command_index).SetFromVector(q_next)
        status = PolicyStatus(
            step_ms=1e3 * (time.perf_counter() - start),
            pb=self._policy.pb,
            steps=previous.steps + int(stepping),
            held_count=previous.held_count + int(held and stepping),
            held=held,
            camera_ready=camera_ready,
            prediction_error=self._policy.prediction_error,
            time=context.get_time(),
        )
        state.get_mutable_abstract_state(self._status_index).set_value(status)


def BenchPolicyStep(run_dir=None, steps: int = 200, config: PolicyConfig | None = None) -> list[float]:
    """Wall time (ms) of ``steps`` LearnedPolicy ticks with fixed inputs (a synthetic scene
    image, standing wrenches, the reset posture), as reported on ``policy_status``.

    ``run_dir`` None: a freshly initialized model saved to a temporary run folder, with
    as many PB-LSTMs as the training configuration's ensemble.
    """
    from wbil.learning.checkpoint import MakeUntrainedRun
    from wbil.learning.config import TrainConfig
    from wbil.learning.synthetic import MakeSyntheticEpisode

    with tempfile.TemporaryDirectory(prefix="wbil_bench_") as temp:
        if run_dir is None:
            run_dir = MakeUntrainedRun(Path(temp) / "run", ensemble=TrainConfig().ensemble)
        policy = LoadPolicy(run_dir, config)
        episode = MakeSyntheticEpisode(length=2, seed=0)
        dut = LearnedPolicy(policy, episode.q_command[0], LearnedPolicyParams())
        context = dut.CreateDefaultContext()
        image = ImageRgba8U(IMAGE_WIDTH, IMAGE_HEIGHT)
        image.mutable_data[:, :, :3] = episode.image[0]
        image.mutable_data[:, :, 3] = 255
        dut.GetInputPort("head_camera_rgb_image").FixValue(context, image)
        for k, sensor in enumerate(SENSOR_NAMES):
            dut.GetInputPort(f"{sensor}_wrench_measured").FixValue(context, episode.wrench[0, k].astype(float))
        dut.GetInputPort("q_measured").FixValue(context, episode.q_measured[0].astype(float))
        simulator = Simulator(dut, context)
        simulator.Initialize()
        period = LearnedPolicyParams().period
        times = []
        status_port = dut.GetOutputPort("policy_status")
        for k in range(1, steps + 1):
            # Reaching k * period has run the tick at (k - 1) * period.
            simulator.AdvanceTo(k * period)
            times.append(status_port.Eval(context).step_ms)
        return times
