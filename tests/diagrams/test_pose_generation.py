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
