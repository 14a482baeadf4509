"""The WholeBodyController on the station: squat, push, bad commands."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from wbil.diagrams.scenario import LoadScenario, LoadScenarioFromString
from wbil.diagrams.simulate import MakeSimDiagram, RunSimulation


def _Run(scenario, duration, every=0.05):
    diagram, info = MakeSimDiagram(scenario)
    simulator = Simulator(diagram)
    root = simulator.get_context()
    wbc = diagram.GetSubsystemByName("whole_body_controller")
    context = wbc.GetMyContextFromRoot(root)
    plant_context = info.plant.GetMyContextFromRoot(root)
    log = []
    t = 0.0
    while t < duration - 1e-9:
        t += every
        simulator.AdvanceTo(t)
        status = wbc.GetOutputPort("status").Eval(context)
        pelvis = info.plant.EvalBodyPoseInWorld(plant_context, info.joints.pelvis).translation()
        log.append((t, pelvis.copy(), status))
    return log


@pytest.mark.slow
def test_squat_lowers_the_pelvis_without_a_fall():
    log = _Run(LoadScenario("squat"), 8.0, every=0.25)
    heights = np.array([p[2] for _, p, _ in log])
    assert not any(s.fell for _, _, s in log)
    assert heights.min() < 1.0185 - 0.2
    assert heights[-1] == pytest.approx(1.0185, abs=0.02)


@pytest.mark.slow
def test_survives_a_30_Ns_push_from_behind():
    result = RunSimulation(LoadScenario("push"), duration=3.0)
    assert not result["fell"]
    assert result["pelvis_height_min_m"] > 0.95


def test_non_finite_commands_do_not_topple_the_robot():
    scenario = LoadScenarioFromString(
        "name: bad\ncamera: {enabled: false}\ncontroller: {kind: wbc, script: bad_command}\n"
    )
    log = _Run(scenario, 2.0, every=0.1)
    assert not any(s.fell for _, _, s in log)
    rejected = [s.rejected_count for _, _, s in log]
    assert rejected[-1] > 0  # the NaN window (1.0-1.5 s) was seen and rejected
    pelvis = np.array([p for _, p, _ in log])
    assert np.max(np.abs(pelvis[:, 2] - 1.0185)) < 0.01


@pytest.mark.slow
def test_one_leg_switches_once_each_way_and_stands_on_the_right_foot():
    result = RunSimulation(LoadScenario("one_leg"))
    assert not result["fell"]
    assert result["mode_switches"] == 2  # to one leg and back, no chatter
    assert result["single_support_s"] > 9.5
    assert result["com_margin_min_m"] > 0.0


@pytest.mark.slow
def test_holding_16_kg_in_front_moves_the_com_back_and_keeps_the_zmp_inside():
    result = RunSimulation(LoadScenario("hold_load"))
    assert not result["fell"]
    assert result["com_offset_load_m"][0] < -0.03  # the WBC's overwrite opposes the load
    assert result["robot_com_shift_x_m"] < -0.03  # and the robot's own COM went back
    assert result["zmp_margin_min_m"] >= 0.0


@pytest.mark.slow
def test_a_hand_pressed_into_a_table_yields_at_the_press_limit_and_the_robot_stays_up():
    """The right hand commanded 8 cm into a fixed table top (hand_press: measured 2026-12-21,
    peak wrist force 381 N at the impact, yield 13 cm, feet slid 0.7 / 1.5 cm, no fall).
    Without the press limit the same command throws the robot off its feet (1132 N at the
    wrist, a fall at 3.1 s)."""
    limited = RunSimulation(LoadScenario("hand_press"))
    assert not limited["fell"], limited["fall_reason"]
    assert "RARM_MIDDLE_LINK0/table" in limited["contacts"]["scene"]
    assert limited["hand_press"]["yield_max_m"]["right"] > 0.05
    assert limited["hand_press"]["yield_max_m"]["left"] == 0.0
    assert limited["contacts"]["peak_wrist_force"]["right"]["force_n"] < 600.0
    assert max(limited["contacts"]["foot_slide_m"].values()) < 0.04
    scenario = LoadScenario("hand_press")
    scenario.controller.hand_press_limit_n = float("inf")
    free = RunSimulation(scenario)
    assert free["fell"]
    assert free["contacts"]["peak_wrist_force"]["right"]["force_n"] > 900.0
