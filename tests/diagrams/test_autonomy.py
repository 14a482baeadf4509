"""The autonomy diagram: the learned policy (or the mean demonstration) through the balance layer."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from wbil.diagrams.autonomy import MakeAutonomyDiagram, MeanDemonstration
from wbil.diagrams.scenario import LoadScenario
from wbil.learning.checkpoint import MakeUntrainedRun
from wbil.learning.episodes import WriteEpisode
from wbil.learning.synthetic import MakeSyntheticEpisode


def test_mean_demonstration_aligns_at_the_first_sample_and_holds_finished_ones(tmp_path):
    short = MakeSyntheticEpisode(length=20, seed=1)
    long = MakeSyntheticEpisode(length=30, seed=2)
    for episode in (short, long):
        WriteEpisode(tmp_path, episode)
    t, q = MeanDemonstration(str(tmp_path))
    assert q.shape == (30, 45) and t.shape == (30,)
    np.testing.assert_allclose(q[:20], 0.5 * (short.q_command + long.q_command[:20]), atol=1e-5)
    np.testing.assert_allclose(q[25], 0.5 * (short.q_command[-1] + long.q_command[25]), atol=1e-5)
    np.testing.assert_allclose(np.diff(t), 0.1, atol=1e-9)


def test_replay_baseline_needs_demonstrations(tmp_path):
    scenario = LoadScenario("trash_can")
    with pytest.raises(ValueError, match="no successful episodes"):
        MakeAutonomyDiagram(scenario, baseline="replay", data_dir=str(tmp_path))
    with pytest.raises(ValueError, match="data_dir"):
        MakeAutonomyDiagram(scenario, baseline="replay")


def test_learned_policy_drives_the_balance_layer(tmp_path):
    """Wiring: camera, wrenches and encoders into the LearnedPolicy, its command into the
    FootStepCommander and the WholeBodyController (an untrained model: finite commands,
    the policy ticks at 10 Hz)."""
    run = MakeUntrainedRun(tmp_path / "run")
    scenario = LoadScenario("trash_can")
    diagram, info = MakeAutonomyDiagram(scenario, str(run), seed=3)
    names = {system.get_name() for system in diagram.GetSystems()}
    assert {"station", "learned_policy", "foot_step_commander", "whole_body_controller"} <= names
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.35)
    policy = diagram.GetSubsystemByName("learned_policy")
    context = policy.GetMyContextFromRoot(simulator.get_context())
    status = policy.GetOutputPort("policy_status").Eval(context)
    assert status.steps >= 3
    assert np.all(np.isfinite(policy.GetOutputPort("q_command").Eval(context)))


def test_a_missing_checkpoint_is_a_clear_error(tmp_path):
    from wbil.learning.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match=str(tmp_path / "nothing")):
        MakeAutonomyDiagram(LoadScenario("trash_can"), str(tmp_path / "nothing"))
