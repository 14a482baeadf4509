"""The teleoperation diagram end to end: scripted operators doing the paper's tasks."""

import numpy as np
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
    # Only the lifted (left) foot touched the can (the pedal); the stance foot held its
    # place on one leg (seed 0, 2026-12-21: right 3.1 cm, left 0.7 cm of slide).
    contacts = result["contacts"]
    assert list(contacts["scene"]) == ["LLEG_FOOT/trash_can"], contacts["scene"]
    assert contacts["foot_slide_m"]["right"] < 0.05 and contacts["foot_slide_m"]["left"] < 0.02, contacts


@pytest.mark.slow
def test_scripted_trash_can_keeps_the_pelvis_upright_on_one_leg():
    """Seed 24 (the pedal in front of the robot's middle) fell with the OPG's default
    root orientation weight: torque minimization rolled, pitched and yawed the pelvis by
    0.3-0.4 rad, and the stance leg hopped. The trash can's scenario weights it 20."""
    import numpy as np

    result = RunTeleop(_Scenario("trash_can"), seed=24, trace=True)
    assert not result["fell"]
    assert result["success"], result["metrics"]
    trace = result["trace"]
    one_leg = np.array([mode != "double" for mode in trace["mode"]])
    tilt = np.abs(trace["pelvis_rpy"][one_leg])
    # A transient as the COM shifts (the command lifts the foot while both are held), then level.
    assert tilt.max(axis=0)[:2].max() < 0.3, tilt.max(axis=0)
    assert np.median(tilt, axis=0).max() < 0.1, np.median(tilt, axis=0)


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
    # Before: the median over the 3 s that end 0.5 s before the onset. The hooks take the box
    # in stages, with bumps of up to 46 N and a first brief load of -69 N 0.6-1.4 s before
    # the lasting one (seed 0, measured 2026-12-18); the median of a 1 s window was 17 N
    # there, that of 3 s is robust to them.
    before = np.median(trace[onset - round(3.5 / dt) : onset - round(0.5 / dt)])
    held = np.median(trace[onset + 3 * second :])
    weight = 16.0 * 9.81
    assert abs(before) < 15.0
    assert abs((before - held) - weight) < 0.1 * weight, (before, held)
    # Only the hands and fingers touched the box; the feet held their place (seed 0,
    # 2026-12-21: 0.8 and 1.0 cm of slide in 20 s); each wrist carried its share.
    contacts = result["contacts"]
    assert contacts["scene"] and all("ARM_" in key and key.endswith("/box") for key in contacts["scene"]), contacts
    assert max(contacts["foot_slide_m"].values()) < 0.02, contacts
    assert min(peak["force_n"] for peak in contacts["peak_wrist_force"].values()) > 0.5 * weight / 2 + 29.0, contacts


@pytest.mark.slow
def test_box_hooks_in_the_crook_of_the_fingers_lift_with_one_hook_misplaced_outward(monkeypatch):
    """The demonstrator puts each bar in the crook of the fingers (BOX_HOOK_IN in from the
    bar's axis). With the right hook 3 cm further out (2.4 cm out of the axis, the finger
    tips 1 mm past it) the box still lifts; with the hook point on the bar's axis, the
    same 3 cm (the tips 5 mm short of the axis) lose the bar (docs/learning.md)."""
    import functools

    import wbil.systems.task_demonstrators as demonstrators

    demo = functools.partial(demonstrators.BoxLiftDemonstration, misplace={"right_hand": 0.03})
    monkeypatch.setitem(demonstrators.DEMONSTRATIONS, "box_lift", demo)
    result = RunTeleop(_Scenario("box_lift"), seed=0)
    assert not result["fell"], result["fall_reason"]
    assert result["success"], result["metrics"]
    monkeypatch.setattr(demonstrators, "BOX_HOOK_IN", 0.0)
    result = RunTeleop(_Scenario("box_lift"), seed=0)
    assert not result["success"] and not result["fell"], result["metrics"]
    assert result["metrics"]["box_rise_max_m"] < 0.1


def test_cloth_grasp_catches_only_a_closed_hand_near_the_tab_and_lets_go_when_it_opens():
    from wbil.diagrams.grasp import CAPTURE_DISTANCE, FingerClosure, NextGraspActive
    from wbil.systems.tablis_interface import TablisInterfaceParams

    closed = TablisInterfaceParams().closed_angles
    from wbil.models.jaxon import HAND_JOINT_SUFFIXES

    q_closed = [closed.get(s, 0.0) for s in HAND_JOINT_SUFFIXES]
    assert FingerClosure(q_closed) == pytest.approx(1.0)
    assert FingerClosure([0.0] * 6) == 0.0
    near, far = 0.5 * CAPTURE_DISTANCE, 1.5 * CAPTURE_DISTANCE
    assert NextGraspActive(False, 1.0, near)
    assert not NextGraspActive(False, 1.0, far)  # closed, but the tab is out of reach
    assert not NextGraspActive(False, 0.2, near)  # near, but the trigger is open
    assert NextGraspActive(True, 0.6, far)  # a held tab stays held while the trigger is pulled
    assert not NextGraspActive(True, 0.1, near)  # released when the trigger opens


def test_cloth_grasp_reports_how_far_the_tab_moved_before_the_close():
    """ClothGrasp on the real cloth station: the tab's place while the open hand is clear of
    it is the reference; the push is read when the (measured) fingers first close."""
    from pydrake.math import RigidTransform
    from wbil.diagrams.grasp import ClothGrasp
    from wbil.diagrams.station import MakeStation
    from wbil.systems.tablis_interface import TablisInterfaceParams

    station, info = MakeStation(_Scenario("cloth"), seed=2)
    (placement,) = [p for p in info.objects if p.kind == "cloth"]
    task = placement.handles
    grasp = ClothGrasp(station, info, task, "right")
    root = station.CreateDefaultContext()
    context = info.plant.GetMyContextFromRoot(root)
    grasp.Start(root)
    assert np.linalg.norm(grasp.Offset(root)) > 0.06  # the start pose's hand is far from the tab
    grasp.Sample(root)
    assert grasp.tab_moved is None  # the fingers have not closed
    X = task.grasp_tab_joint.GetPose(context)
    push = np.array([0.01, 0.02, -0.005])
    task.grasp_tab_joint.SetPose(context, RigidTransform(X.rotation(), X.translation() + push))
    for suffix, angle in TablisInterfaceParams().closed_angles.items():  # a fully pulled trigger
        info.plant.GetJointByName("R_" + suffix, info.robot).set_angle(context, angle)
    assert grasp.Closure(root) == pytest.approx(1.0)
    grasp.Sample(root)
    np.testing.assert_allclose(grasp.tab_moved, push, atol=1e-4)
    # Read once: later motion of the tab does not change it.
    task.grasp_tab_joint.SetPose(context, X)
    grasp.Sample(root)
    np.testing.assert_allclose(grasp.tab_moved, push, atol=1e-4)


def test_cloth_scene_weld_starts_off_and_the_layout_shows_the_tab():
    from wbil.diagrams.teleop import TaskLayoutOf
    from wbil.systems.task_demonstrators import DEMONSTRATIONS

    diagram, info = MakeTeleopDiagram(_Scenario("cloth"), seed=1)
    (placement,) = [p for p in info.station.objects if p.kind == "cloth"]
    task = placement.handles
    assert task.grasp_weld_id is not None and task.grasp_hand == "right"
    assert "cloth" in DEMONSTRATIONS and "cloth_grasp_tab" in TaskLayoutOf(info.station).objects


@pytest.mark.slow
def test_scripted_cloth_pulls_the_cloth_off_the_cube():
    result = RunTeleop(_Scenario("cloth"), seed=0)
    metrics = result["metrics"]
    print("uncovered fraction start/end:", metrics["uncovered_fraction_start"], metrics["uncovered_fraction_end"])
    assert not result["fell"], result["fall_reason"]
    assert metrics["uncovered_fraction_start"] <= 0.2
    assert [event for _, event, _ in metrics["grasp_events"]] == ["grasp", "release"]
    # The closest approach of the closed fingers with the grasp off is the catch itself.
    closed = metrics["grasp_closed_min_distance_m"]
    assert closed == pytest.approx(metrics["grasp_events"][0][2], abs=1e-4)
    assert np.linalg.norm(metrics["grasp_closed_offset_m"]) == pytest.approx(closed, abs=1e-3)
    # The demonstrator hovers over the tab with the fingers open, then closes (seed 0: 2.72 s
    # within the capture distance with CLOTH_HOVER_S 2 s, 1.72 s with the earlier 1 s); a
    # policy stalled at the tab runs this to the run's end.
    assert 1.5 < metrics["grasp_open_in_reach_s"] < 4.0, metrics
    # The demonstrator comes down onto the tab from straight above: seed 0's hand moved it
    # 0.2 cm before the close (seeds 34 and 1005: 3 cm forward, pressed down), never aside.
    moved = np.asarray(metrics["grasp_tab_moved_m"])
    assert moved.shape == (3,) and np.all(np.isfinite(moved)), metrics
    assert abs(moved[1]) < 0.01, metrics
    # Seed 0 uncovers 0.84 of the cube (success: >= 0.8). The pull barely clears the cube,
    # so this regression bound asks for most of it, not for the success margin.
    assert metrics["uncovered_fraction_end"] > 0.5, metrics
    # No part of the robot touched the table or the cube; the feet gave a little while the
    # robot swung the cloth aside (seed 0, 2026-12-21: 3.0 and 4.8 cm; seeds 0-19:
    # 2.6-5.1 cm; docs/learning.md "A cloth fall traced").
    contacts = result["contacts"]
    assert not [key for key in contacts["scene"] if key.endswith(("/cloth_table", "/cloth_object"))], contacts
    assert max(contacts["foot_slide_m"].values()) < 0.08, contacts


@pytest.mark.slow
def test_reactive_box_lift_goes_through_its_phases_and_lifts():
    """The state-driven demonstrator (the DAgger expert) teleoperates the box lift as the
    script does: reach, lower, in, lift, hold, in that order, the box up and held."""
    scenario = _Scenario("box_lift")
    scenario.teleop.demonstrator = "reactive"
    holder = {}

    def OnBuilt(diagram, teleop, simulator):
        holder["operator"], holder["simulator"] = diagram.GetSubsystemByName("operator"), simulator

    result = RunTeleop(scenario, seed=3, on_built=OnBuilt)
    assert not result["fell"], result["fall_reason"]
    assert result["success"], result["metrics"]
    assert result["metrics"]["box_rise_max_m"] > 0.14 and result["opg_failures"] == 0
    operator = holder["operator"]
    memory = operator.Memory(operator.GetMyContextFromRoot(holder["simulator"].get_context()))
    assert [phase for _, phase in memory.transitions] == ["reach", "lower", "in", "lift", "hold"]
    assert result["metrics"]["demonstrator_phases"] == [list(t) for t in memory.transitions]
    assert memory.stop_press_at is not None and memory.stop_press_at < result["duration_s"]
