import numpy as np
import pytest
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.sensors import ImageRgba8U
from wbil.learning.checkpoint import LoadRun, MakeUntrainedRun, SaveRun
from wbil.learning.episodes import SENSOR_NAMES
from wbil.learning.policy import LoadPolicy, Policy
from wbil.learning.synthetic import MakeSyntheticEpisode
from wbil.systems.learned_policy import BenchPolicyStep, LearnedPolicy, LearnedPolicyParams, PolicyStatus

PERIOD = 0.1


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return MakeUntrainedRun(tmp_path_factory.mktemp("run"))


@pytest.fixture(scope="module")
def episode():
    return MakeSyntheticEpisode(length=6, seed=1)


def _Image(rgb: np.ndarray) -> ImageRgba8U:
    image = ImageRgba8U(rgb.shape[1], rgb.shape[0])
    image.mutable_data[:, :, :3] = rgb
    image.mutable_data[:, :, 3] = 255
    return image


def _FixInputs(dut, context, episode, t, wrench=None):
    dut.GetInputPort("head_camera_rgb_image").FixValue(context, _Image(episode.image[t]))
    wrench = episode.wrench[t] if wrench is None else wrench
    for k, sensor in enumerate(SENSOR_NAMES):
        dut.GetInputPort(f"{sensor}_wrench_measured").FixValue(context, wrench[k].astype(float))
    dut.GetInputPort("q_measured").FixValue(context, episode.q_measured[t].astype(float))


def _Simulate(dut, episode, ticks, wrench=None):
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    commands = []
    for k in range(ticks):
        _FixInputs(dut, context, episode, min(k, len(episode) - 1), wrench if k == ticks - 1 else None)
        if k == 0:
            simulator.Initialize()
        simulator.AdvanceTo((k + 1) * PERIOD)  # runs the tick at k * PERIOD
        commands.append(dut.GetOutputPort("q_command").Eval(context).copy())
    return simulator, np.array(commands)


def test_outputs_the_policys_commands(run_dir, episode):
    q_initial = episode.q_command[0].astype(float)
    dut = LearnedPolicy(LoadPolicy(run_dir), q_initial, LearnedPolicyParams(period=PERIOD))
    context = dut.CreateDefaultContext()
    np.testing.assert_array_equal(dut.GetOutputPort("q_command").Eval(context), q_initial)
    simulator, commands = _Simulate(dut, episode, ticks=4)
    assert commands.shape == (4, 45) and np.all(np.isfinite(commands))
    assert not np.allclose(commands[0], q_initial)
    # The same as stepping the policy by hand.
    reference = LoadPolicy(run_dir)
    for k in range(4):
        expected = reference.Step(episode.image[k], episode.wrench[k], episode.q_measured[k])
        np.testing.assert_allclose(commands[k], expected, rtol=1e-6, atol=1e-6)
    status = dut.GetOutputPort("policy_status").Eval(simulator.get_context())
    assert isinstance(status, PolicyStatus)
    assert status.steps == 4 and status.held_count == 0 and status.step_ms > 0.0
    assert status.pb.shape == (2,) and np.isfinite(status.prediction_error)
    # A new simulation re-initializes the policy: the same inputs, the same commands.
    _, again = _Simulate(dut, episode, ticks=4)
    np.testing.assert_array_equal(again, commands)


def test_holds_on_bad_input(run_dir, episode):
    dut = LearnedPolicy(LoadPolicy(run_dir), episode.q_command[0].astype(float))
    bad = episode.wrench[3].copy()
    bad[2, 2] = np.inf
    simulator, commands = _Simulate(dut, episode, ticks=4, wrench=bad)
    np.testing.assert_array_equal(commands[3], commands[2])
    status = dut.GetOutputPort("policy_status").Eval(simulator.get_context())
    assert status.held and status.held_count == 1 and status.steps == 4
    # Good input again: it moves on from where it was.
    context = simulator.get_mutable_context()
    _FixInputs(dut, context, episode, 4)
    simulator.AdvanceTo(5 * PERIOD)
    status = dut.GetOutputPort("policy_status").Eval(context)
    assert not status.held and status.held_count == 1
    assert np.all(np.isfinite(dut.GetOutputPort("q_command").Eval(context)))


def test_holds_on_non_finite_predictions(tmp_path, run_dir, episode):
    run = LoadRun(run_dir)
    with torch.no_grad():
        run.pblstm.output_layers[-1].bias[40] = float("nan")
    SaveRun(tmp_path, run)
    q_initial = episode.q_command[0].astype(float)
    dut = LearnedPolicy(Policy(LoadRun(tmp_path)), q_initial)
    simulator, commands = _Simulate(dut, episode, ticks=3)
    np.testing.assert_array_equal(commands, np.tile(q_initial, (3, 1)))
    status = dut.GetOutputPort("policy_status").Eval(simulator.get_context())
    assert status.held_count == 3 and dut.policy.steps == 0


def test_waits_for_the_first_camera_frame(run_dir, episode):
    q_initial = episode.q_command[0].astype(float)
    dut = LearnedPolicy(LoadPolicy(run_dir), q_initial)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    _FixInputs(dut, context, episode, 0)
    dut.GetInputPort("head_camera_rgb_image").FixValue(context, ImageRgba8U(128, 96))  # not rendered yet
    simulator.Initialize()
    simulator.AdvanceTo(PERIOD)
    status = dut.GetOutputPort("policy_status").Eval(context)
    assert not status.camera_ready and status.held and status.steps == 0 and status.held_count == 0
    np.testing.assert_array_equal(dut.GetOutputPort("q_command").Eval(context), q_initial)
    _FixInputs(dut, context, episode, 0)
    simulator.AdvanceTo(2 * PERIOD)
    status = dut.GetOutputPort("policy_status").Eval(context)
    assert status.camera_ready and not status.held and status.steps == 1
    reference = LoadPolicy(run_dir).Step(episode.image[0], episode.wrench[0], episode.q_measured[0])
    np.testing.assert_allclose(dut.GetOutputPort("q_command").Eval(context), reference, rtol=1e-6, atol=1e-6)


def test_holds_q_initial_until_its_start_time_then_starts_from_it(run_dir, episode):
    # q_initial differs from the measured posture (a pose generator's command, not the
    # balance controller's legs): the first step's u_0 is q_initial, not q_measured.
    q_initial = episode.q_command[0].astype(float) + 0.05
    dut = LearnedPolicy(LoadPolicy(run_dir), q_initial, LearnedPolicyParams(period=PERIOD, start_time=2 * PERIOD))
    simulator, commands = _Simulate(dut, episode, ticks=4)
    np.testing.assert_array_equal(commands[:2], np.tile(q_initial, (2, 1)))  # ticks at 0 and 0.1 s: held
    status = dut.GetOutputPort("policy_status").Eval(simulator.get_context())
    assert status.steps == 2 and status.held_count == 0 and status.camera_ready
    reference = LoadPolicy(run_dir)
    reference.Reset(q_initial)
    for k in (2, 3):
        expected = reference.Step(episode.image[k], episode.wrench[k], episode.q_measured[k])
        np.testing.assert_allclose(commands[k], expected, rtol=1e-6, atol=1e-6)
    other = LoadPolicy(run_dir)  # u_0 from q_measured instead: another command
    assert not np.allclose(other.Step(episode.image[2], episode.wrench[2], episode.q_measured[2]), commands[2])


def test_camera_errors(run_dir, episode):
    dut = LearnedPolicy(LoadPolicy(run_dir), episode.q_command[0].astype(float))
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    _FixInputs(dut, context, episode, 0)
    dut.GetInputPort("head_camera_rgb_image").FixValue(context, ImageRgba8U(64, 48))
    simulator.Initialize()
    with pytest.raises(ValueError, match="64x48"):
        simulator.AdvanceTo(PERIOD)
    dut = LearnedPolicy(LoadPolicy(run_dir), episode.q_command[0].astype(float))
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    for k, sensor in enumerate(SENSOR_NAMES):
        dut.GetInputPort(f"{sensor}_wrench_measured").FixValue(context, episode.wrench[0, k].astype(float))
    dut.GetInputPort("q_measured").FixValue(context, episode.q_measured[0].astype(float))
    simulator.Initialize()
    with pytest.raises(RuntimeError, match="not connected"):
        simulator.AdvanceTo(PERIOD)
    with pytest.raises(ValueError, match="q_initial"):
        LearnedPolicy(LoadPolicy(run_dir), np.zeros(33))


def test_bench_policy_step():
    times = BenchPolicyStep(steps=10)
    assert len(times) == 10 and all(t > 0.0 for t in times)
