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


def test_a_policy_drives_the_teleop_diagram_and_the_demonstrator_labels(tmp_path):
    """DAgger wiring (wbil collect --policy): the learned policy's command feeds the balance
    layer while the scripted operator and the pose generators run beside it; the recorded
    episode holds the executed command and the HFPG's command as its label."""
    from wbil.diagrams.autonomy import AddLearnedPolicy
    from wbil.diagrams.collect import AddEpisodeRecorder
    from wbil.diagrams.teleop import MakeTeleopDiagram
    from wbil.learning.episodes import EpisodeMetadata, LoadEpisode

    run = MakeUntrainedRun(tmp_path / "run")
    holder = {}

    def Driver(builder, station, info):
        return AddLearnedPolicy(builder, station, info, str(run)).GetOutputPort("q_command")

    def Extend(builder, parts):
        holder["recorder"] = AddEpisodeRecorder(builder, parts, EpisodeMetadata(task="box_lift"))

    diagram, _ = MakeTeleopDiagram(LoadScenario("box_lift"), seed=2, extend=Extend, driver=Driver)
    simulator = Simulator(diagram)
    root = simulator.get_context()

    def Value(system_name, port, kind="output"):
        system = diagram.GetSubsystemByName(system_name)
        context = system.GetMyContextFromRoot(root)
        if kind == "input":
            return np.asarray(system.GetInputPort(port).Eval(context))
        return np.asarray(system.GetOutputPort(port).Eval(context))

    simulator.AdvanceTo(1.15)
    held = Value("learned_policy", "q_command")  # the command the recorder samples at 1.2 s
    simulator.AdvanceTo(1.25)
    executed = Value("learned_policy", "q_command")
    hfpg = Value("high_freq_pose_generator", "q_command")
    for name in ("foot_step_commander", "whole_body_controller"):
        np.testing.assert_array_equal(Value(name, "q_command", "input"), executed)
    assert np.max(np.abs(hfpg - executed)) > 1e-3  # an untrained policy is not the demonstrator
    # The demonstrator's visual servo does not watch the policy's robot (it would wind up).
    operator = diagram.GetSubsystemByName("operator")
    assert operator.HasInputPort("state") and not operator.GetInputPort("state").HasValue(
        operator.GetMyContextFromRoot(root)
    )
    (path,) = holder["recorder"].Finish(tmp_path / "episodes", {"success": False, "fell": False, "metrics": {}})
    episode = LoadEpisode(path)
    assert episode.corrective and len(episode) >= 4
    assert episode.time[-1] == pytest.approx(1.2)
    np.testing.assert_allclose(episode.q_executed[-1], held, atol=1e-6)
    assert np.max(np.abs(episode.q_command - episode.q_executed)) > 1e-3


def test_the_reactive_demonstrator_watches_the_task_while_a_policy_drives(tmp_path):
    """The DAgger expert (teleop.demonstrator: reactive) reads the robot and the box while
    the policy drives, to know its phase, with its servo off; teleoperating, its servo is on."""
    from wbil.diagrams.autonomy import AddLearnedPolicy
    from wbil.diagrams.teleop import MakeTeleopDiagram

    run = MakeUntrainedRun(tmp_path / "run")
    scenario = LoadScenario("box_lift")
    scenario.teleop.demonstrator = "reactive"

    def Driver(builder, station, info):
        return AddLearnedPolicy(builder, station, info, str(run)).GetOutputPort("q_command")

    for driver, servo in ((Driver, False), (None, True)):
        diagram, info = MakeTeleopDiagram(scenario, seed=2, driver=driver)
        operator = diagram.GetSubsystemByName("operator")
        assert type(operator).__name__ == "ReactiveBoxDemonstrator" and operator.servo == servo
        assert info.style["demonstrator"] == "reactive"
        simulator = Simulator(diagram)
        context = operator.GetMyContextFromRoot(simulator.get_context())
        for port in ("state", "body_poses"):
            assert operator.GetInputPort(port).HasValue(context)
        simulator.AdvanceTo(1.3)
        assert operator.Memory(context).phase == "reach"


def test_the_reactive_demonstrator_does_the_box_lift_only():
    from wbil.diagrams.teleop import MakeTeleopDiagram

    scenario = LoadScenario("trash_can")
    scenario.teleop.demonstrator = "reactive"
    with pytest.raises(ValueError, match="box_lift only"):
        MakeTeleopDiagram(scenario)
    scenario.teleop.demonstrator = "clock"
    with pytest.raises(ValueError, match="unknown demonstrator 'clock'"):
        MakeTeleopDiagram(scenario)
