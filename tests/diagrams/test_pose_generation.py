"""The pose-generation layer wired between a scripted operator and the balance layer."""

import pytest
from wbil.diagrams.scenario import LoadScenario
from wbil.diagrams.simulate import RunSimulation


@pytest.mark.slow
def test_pose_generators_run_in_closed_loop_and_hold_the_start_posture():
    # The first second of reach_and_step: the operator holds still, so the targets are the
    # latched robot poses; the OPG, HFPG and WBC must hold the robot there.
    result = RunSimulation(LoadScenario("reach_and_step"), duration=1.0)
    assert not result["fell"]
    assert result["opg_failures"] == 0 and result["hfpg_failures"] == 0
    assert result["opg_solve_ms_p50"] is not None and result["hfpg_solve_ms_p50"] is not None
    for hand, error in result["hand_error_rms_m"].items():
        assert error < 0.03, hand


@pytest.mark.slow
def test_reach_down_then_stand_on_one_foot_through_the_pose_generators():
    """Issue 4's closed loop: hands 30 cm forward and 40 cm down, then the left foot up 10 cm
    and back, TargetPoseGenerator -> OPG (sqp) -> HFPG -> FootStepCommander / WBC."""
    result = RunSimulation(LoadScenario("reach_and_step"))
    assert not result["fell"]
    assert result["mode_switches"] == 2  # to one leg and back
    assert result["single_support_s"] > 2.0
    assert result["opg_failures"] == 0 and result["hfpg_failures"] == 0
    # The goal is < 2 cm RMS (measured 1.73 / 1.84 cm, `wbil sim --scenario reach_and_step
    # --json`, docs/opg.md); the bound leaves a margin for solver versions.
    for hand, error in result["hand_error_rms_m"].items():
        assert error < 0.025, hand


def _PoseSystems(scenario):
    """The pose generators AddPoseGeneration builds for ``scenario`` (station + operator)."""
    from pydrake.systems.framework import DiagramBuilder
    from wbil.diagrams.pose_generation import AddPoseGeneration
    from wbil.diagrams.station import InitialJointPositions, MakeStation
    from wbil.systems.scripted_operator import ReachAndStepScript, ScriptedOperator

    builder = DiagramBuilder()
    station, info = MakeStation(scenario)
    builder.AddSystem(station)
    operator = builder.AddSystem(ScriptedOperator(ReachAndStepScript()))
    return AddPoseGeneration(
        builder, station, info, scenario, operator.GetOutputPort("operator_state"), InitialJointPositions(info)
    )


def test_a_scenario_sets_its_tasks_opg_weight_and_joint_ranges():
    from wbil.diagrams.scenario import LoadScenarioFromString
    from wbil.systems.opt_pose_generator import OptPoseGeneratorParams

    def Opg(text):
        return _PoseSystems(LoadScenarioFromString(text + "\ncamera: {enabled: false}")).opt_pose_generator.params

    defaults = OptPoseGeneratorParams()
    params = Opg("controller: {opg_com_weight: 30.0, opg_joint_limits: {RLEG_JOINT3: [0.25, 1.0]}}")
    assert params.com_weight == 30.0
    assert params.root_orientation_weight == defaults.root_orientation_weight
    assert params.joint_limit_overrides["RLEG_JOINT3"] == [0.25, 1.0]
    assert params.joint_limit_overrides["LLEG_JOINT3"] == defaults.joint_limit_overrides["LLEG_JOINT3"]
    assert Opg("controller: {opg_root_orientation_weight: 20.0}").root_orientation_weight == 20.0
    params = Opg("name: plain")
    assert params.com_weight == defaults.com_weight
    assert params.joint_limit_overrides == defaults.joint_limit_overrides


def test_a_scenario_chooses_the_pelvis_the_hfpg_solves_the_arms_from():
    from wbil.diagrams.scenario import LoadScenario, LoadScenarioFromString, ScenarioError

    def Hfpg(scenario):
        return _PoseSystems(scenario).high_freq_pose_generator.params

    assert Hfpg(LoadScenarioFromString("name: plain\ncamera: {enabled: false}")).arms_pelvis == "balance"
    assert LoadScenario("cloth").controller.hfpg_arms_pelvis == "opg"
    scenario = LoadScenarioFromString("camera: {enabled: false}\ncontroller: {hfpg_arms_pelvis: opg}")
    assert Hfpg(scenario).arms_pelvis == "opg"
    with pytest.raises(ScenarioError, match="hfpg_arms_pelvis"):
        LoadScenarioFromString("controller: {hfpg_arms_pelvis: measured}")
