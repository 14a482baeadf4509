"""ReactiveBoxDemonstrator: the box-lift operator whose phase follows the task state."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from wbil.diagrams.scenario import LoadScenario
from wbil.diagrams.station import MakeStation
from wbil.diagrams.teleop import TaskLayoutOf
from wbil.systems.reactive_demonstrator import (
    HANDS,
    ReactiveBoxDemonstrator,
    ReactiveBoxParams,
    _Memory,
)
from wbil.systems.task_demonstrators import (
    BOX_INSERT_BELOW,
    HANDLE_Y,
    HANDLE_Z,
    HOOK_POINT,
    DemonstratorStyle,
)


@pytest.fixture(scope="module")
def box_scene():
    scenario = LoadScenario("box_lift")
    scenario.camera.enabled = False
    station, info = MakeStation(scenario, seed=0)
    layout = TaskLayoutOf(info)
    box = next(p for p in info.objects if p.kind == "box").handles.box_body
    poses_model = station.GetOutputPort("body_poses").Allocate()
    station_context = station.CreateDefaultContext()
    poses = list(station.GetOutputPort("body_poses").Eval(station_context))
    x0 = station.GetOutputPort("state").Eval(station_context).copy()
    return layout, int(box.index()), poses_model, poses, x0


def _Demonstrator(box_scene, servo=True, style=None):
    layout, box_index, poses_model, _, _ = box_scene
    style = style or DemonstratorStyle()
    return ReactiveBoxDemonstrator(layout, style, box_index, poses_model, servo=servo)


def _Bar(X_WBox, side):
    return X_WBox @ np.array([0.0, side * HANDLE_Y, HANDLE_Z])


def _Hooks(X_WBox, out, up):
    """Hook points ``out`` outward of and ``up`` above each bar (world)."""
    hooks = {}
    for name, side in HANDS:
        outward = side * X_WBox.rotation().matrix()[:, 1]
        hooks[name] = _Bar(X_WBox, side) + out * outward + np.array([0.0, 0.0, up])
    return hooks


def _Lifted(X_WBox, dz):
    return RigidTransform(X_WBox.rotation(), X_WBox.translation() + [0.0, 0.0, dz])


@pytest.mark.parametrize(
    "phase, out, up, rise, expected",
    [
        # Policy ahead: hooks under the bars while the demonstrator still reaches.
        ("reach", 0.0, -0.03, 0.0, "lift"),
        ("lower", 0.005, -0.03, 0.0, "lift"),
        # The box up in the hooks while moving in.
        ("in", 0.0, -0.02, 0.05, "lift"),
        # A hook left its bar with the box on the stand: reach again.
        ("lift", 0.05, -0.03, 0.0, "reach"),
        # The box fell off the stand: stop, from any phase.
        ("lift", 0.0, -0.03, -0.10, "stop"),
        ("reach", 0.2, 0.2, -0.10, "stop"),
        # A finger at the bar's side at the bar's height while moving in: out and down again.
        ("in", 0.03, 0.0, 0.0, "lower"),
        # Outside and below the bars while reaching: lower.
        ("reach", 0.10, -0.02, 0.0, "lower"),
        # Far from everything: keep reaching.
        ("reach", 0.3, 0.2, 0.0, "reach"),
    ],
)
def test_phase_follows_the_task_state(box_scene, phase, out, up, rise, expected):
    demonstrator = _Demonstrator(box_scene)
    X_WBox = box_scene[0].objects["box"]
    X_now = _Lifted(X_WBox, rise)
    memory = _Memory(phase=phase, phase_since=5.0)
    assert demonstrator.NextPhase(memory, 6.0, _Hooks(X_now, out, up), X_now) == expected


def test_the_phases_wait_where_the_script_waits(box_scene):
    """At the lowering goal the demonstrator waits for the knees to settle (settle_s) before
    moving in; at the moving-in goal it pauses (the style's pause) before the lift."""
    params = ReactiveBoxParams()
    style = DemonstratorStyle(pause=0.4)
    demonstrator = _Demonstrator(box_scene, style=style)
    X_WBox = box_scene[0].objects["box"]
    below = -BOX_INSERT_BELOW
    at_lower = _Hooks(X_WBox, 0.10, below)
    lowered = _Memory("lower", 3.0, arrived_at=5.0)
    assert demonstrator.NextPhase(lowered, 5.0 + 0.5 * params.settle_s, at_lower, X_WBox) == "lower"
    assert demonstrator.NextPhase(lowered, 5.0 + params.settle_s, at_lower, X_WBox) == "in"
    at_in = _Hooks(X_WBox, 0.0, below)
    assert demonstrator.NextPhase(_Memory("in", 3.0, arrived_at=5.0), 5.2, at_in, X_WBox) == "in"
    assert demonstrator.NextPhase(_Memory("in", 3.0, arrived_at=5.0), 5.4, at_in, X_WBox) == "lift"
    # The lift ends at its goal: 13 cm above where the bars rested.
    top = _Hooks(_Lifted(X_WBox, 0.13), 0.0, 0.0)
    assert demonstrator.NextPhase(_Memory("lift", 3.0), 9.0, top, _Lifted(X_WBox, 0.15)) == "hold"


def _Context(demonstrator, box_scene, x=None):
    _, _, poses_model, poses, x0 = box_scene
    context = demonstrator.CreateDefaultContext()
    demonstrator.GetInputPort("state").FixValue(context, x0 if x is None else x)
    value = poses_model.Clone()
    value.set_value(poses)
    demonstrator.GetInputPort("body_poses").FixValue(context, value)
    return context


def _Run(demonstrator, context, t_end):
    from pydrake.systems.analysis import Simulator

    simulator = Simulator(demonstrator, context)
    simulator.AdvanceTo(t_end)
    return simulator.get_context()


@pytest.mark.parametrize("servo", [False, True])
def test_the_reference_waits_for_a_robot_that_does_not_follow(box_scene, servo):
    """The robot stands still (fixed state): the demonstrator reaches, but its hook
    references never lie more than the lead from the measured hook points, and the
    operator's hands start moving only at the reach."""
    demonstrator = _Demonstrator(box_scene, servo=servo)
    context = _Context(demonstrator, box_scene)
    start = demonstrator.get_output_port(0).Eval(context)
    context = _Run(demonstrator, context, 1.0)
    memory = demonstrator.Memory(context)
    assert memory.phase == "start"
    early = demonstrator.GetOutputPort("operator_state").Eval(context)
    for name, _ in HANDS:
        assert np.allclose(early.X_C[name].translation(), start.X_C[name].translation(), atol=1e-9)
    context = _Run(demonstrator, context, 4.0)
    memory = demonstrator.Memory(context)
    assert memory.phase == "reach"
    layout, params = box_scene[0], ReactiveBoxParams()
    for name, _ in HANDS:
        # Driven, the lead is the phase's speed times driven_lead_s (about 2 cm in the
        # reach); teleoperating, 3 cm.
        lead = params.lead if servo else max(params.driven_min_lead, memory.speed[name] * params.driven_lead_s)
        assert 0.01 < lead <= params.lead
        X_WHand = layout.X_WEndEffector[name]
        hook = X_WHand @ HOOK_POINT
        offset = np.linalg.norm(memory.reference[name] - hook)
        assert lead - 1e-3 < offset < lead + 1e-6
    assert [phase for _, phase in memory.transitions] == ["reach"]
    # Record (Rb-2 + Rb-3) at 0.5 s and the finger lock (Rb-4 + Lb-4) at 0.8 s.
    from wbil.systems.messages import OPERATOR_BUTTONS

    for t, buttons in ((0.6, {"Rb-2", "Rb-3"}), (0.9, {"Rb-4", "Lb-4"}), (1.5, set())):
        state = demonstrator.StateOf(t, memory)
        assert {b for b, down in zip(OPERATOR_BUTTONS, state.buttons, strict=True) if down} == buttons


def test_a_driven_reference_goes_on_from_where_the_robot_is(box_scene):
    """Under a driver (servo off) a robot that is further along than the reference pulls
    the reference with it; with the servo on (teleoperating) it does not."""
    X_WBox = box_scene[0].objects["box"]
    for servo, follows in ((False, True), (True, False)):
        demonstrator = _Demonstrator(box_scene, servo=servo)
        memory = _Memory("lift", 5.0, reference=dict(_Hooks(X_WBox, 0.0, -0.03)), speed={n: 0.04 for n, _ in HANDS})
        hooks = _Hooks(X_WBox, 0.0, 0.05)  # the hooks 8 cm higher, box on the stand
        reference = demonstrator.StepReferences(memory, hooks, demonstrator.Bars(X_WBox))
        for name, _ in HANDS:
            ahead = reference[name][2] > hooks[name][2] - 1e-3
            assert ahead == follows, (servo, name, reference[name] - hooks[name])


def test_bad_measurements_hold_the_memory(box_scene):
    demonstrator = _Demonstrator(box_scene)
    x = box_scene[4].copy()
    x[10] = np.nan
    context = _Context(demonstrator, box_scene, x)
    context = _Run(demonstrator, context, 2.0)
    assert demonstrator.Memory(context).phase == "start"
    state = demonstrator.GetOutputPort("operator_state").Eval(context)
    assert all(np.all(np.isfinite(X.GetAsMatrix4())) for X in state.X_C.values())
