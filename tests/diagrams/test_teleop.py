"""The teleoperation diagram end to end: scripted operators doing the paper's tasks."""

import pytest
from wbil.diagrams.scenario import LoadScenario
from wbil.diagrams.teleop import MakeTeleopDiagram, RunTeleop
from wbil.systems.foot_step_commander import FootStepCommanderParams


def _Scenario(name):
    scenario = LoadScenario(name)
    scenario.camera.enabled = False
    return scenario


def test_teleop_diagram_wires_the_papers_pipeline():
    diagram, info = MakeTeleopDiagram(_Scenario("trash_can"), seed=3)
    names = {system.get_name() for system in diagram.GetSystems()}
    for name in (
        "station",
        "operator",
        "tablis_interface",
        "target_pose_generator",
        "opt_pose_generator",
        "high_freq_pose_generator",
        "foot_step_commander",
        "whole_body_controller",
    ):
        assert name in names
    assert info.task == "trash_can" and info.seed == 3 and info.script_end_s > 10
    # The feedback loop is closed: the operator's feedback input is connected.
    operator = diagram.GetSubsystemByName("operator")
    context = diagram.CreateDefaultContext()
    assert operator.GetInputPort("feedback").HasValue(operator.GetMyContextFromRoot(context))


@pytest.mark.slow
def test_scripted_trash_can_opens_the_lid_on_one_leg_and_comes_back():
    result = RunTeleop(_Scenario("trash_can"), seed=0)
    assert not result["fell"]
    assert result["success"], result["metrics"]
    metrics = result["metrics"]
    assert metrics["lid_max_deg"] > 45.0
    # The paper's mode switch: one-leg at the 6 cm commanded height difference, and back to
    # two legs only with the feet level and their x positions close.
    assert [mode for _, mode in metrics["mode_sequence"]] == ["double", "right", "double"]
    params = FootStepCommanderParams()
    to_one, to_two = metrics["mode_switch_geometry"]
    assert abs(to_one["at"]["dz"]) > params.lift_threshold
    assert abs(to_one["before"]["dz"]) < params.lift_threshold + 0.01
    assert abs(to_two["at"]["dz"]) < params.level_threshold
    assert abs(to_two["at"]["dx"]) < params.x_threshold
    assert result["opg_failures"] == 0


@pytest.mark.slow
def test_scripted_box_lift_hooks_the_handles_and_the_operator_feels_the_box():
    import numpy as np

    result = RunTeleop(_Scenario("box_lift"), seed=0)
    assert not result["fell"], result["fall_reason"]
    assert result["success"], result["metrics"]
    metrics = result["metrics"]
    assert metrics["box_rise_max_m"] > 0.12 and metrics["box_held_high_s"] >= 2.0
    assert result["opg_failures"] == 0
    # Force feedback: the sum of both hands' feedback z (cockpit frame) goes from about
    # nothing before the hooks take the box to about its weight (16 kg) while it is held:
    # the operator feels the box pull the hands down.
    trace = np.asarray(result["hand_feedback_z_trace_N"])
    dt = result["hand_feedback_z_N"]["trace_every_s"]
    second = round(1.0 / dt)
    # The weight comes on: the first sample from which the feedback stays below -40 N for 1 s.
    loaded = np.convolve(trace < -40.0, np.ones(second), "valid") == second
    assert loaded.any()
    onset = int(np.argmax(loaded))
    before = np.median(trace[onset - round(1.5 / dt) : onset - round(0.5 / dt)])
    held = np.median(trace[onset + 3 * second :])
    weight = 16.0 * 9.81
    assert abs(before) < 15.0
    assert abs((before - held) - weight) < 0.1 * weight, (before, held)
