import numpy as np
import pytest
from wbil.systems.scripted_operator import OPERATOR_START, OperatorWaypoint, ReachAndStepScript, ScriptedOperator


def test_follows_waypoints_with_minimum_jerk_between():
    dut = ScriptedOperator([OperatorWaypoint(0.0), OperatorWaypoint(2.0, {"right_hand": [0.2, 0.0, -0.4]}, (0.0, 1.0))])
    context = dut.CreateDefaultContext()
    for t, fraction in ((0.0, 0.0), (1.0, 0.5), (2.0, 1.0), (5.0, 1.0)):
        context.SetTime(t)
        state = dut.GetOutputPort("operator_state").Eval(context)
        assert state.valid
        moved = state.X_C["right_hand"].translation() - OPERATOR_START["right_hand"].translation()
        np.testing.assert_allclose(moved, fraction * np.array([0.2, 0.0, -0.4]), atol=1e-12)
        np.testing.assert_allclose(state.X_C["left_foot"].translation(), OPERATOR_START["left_foot"].translation())
        assert state.triggers[1] == pytest.approx(fraction)
    # Minimum jerk: at rest at both ends (a quarter of the way the motion has done ~10 %).
    context.SetTime(0.5)
    quarter = dut.GetOutputPort("operator_state").Eval(context).X_C["right_hand"].translation()[2] - 1.0
    assert quarter == pytest.approx(-0.4 * 0.103515625)


def test_reach_and_step_moves_the_robot_hands_30_cm_forward_40_cm_down():
    dut = ScriptedOperator(ReachAndStepScript(scale=0.96))
    state = dut.StateAt(5.0)
    moved = 0.96 * (state.X_C["left_hand"].translation() - OPERATOR_START["left_hand"].translation())
    np.testing.assert_allclose(moved, [0.30, 0.0, -0.40], atol=1e-12)
    lift = 0.96 * (dut.StateAt(9.0).X_C["left_foot"].translation() - OPERATOR_START["left_foot"].translation())
    np.testing.assert_allclose(lift, [0.0, 0.0, 0.10], atol=1e-12)


def test_rejects_bad_waypoints():
    with pytest.raises(ValueError, match="increasing"):
        ScriptedOperator([OperatorWaypoint(1.0), OperatorWaypoint(1.0)])
    with pytest.raises(ValueError, match="unknown end effectors"):
        ScriptedOperator([OperatorWaypoint(0.0, {"nose": [0, 0, 0]})])
