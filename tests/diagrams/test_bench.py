import pytest
from wbil.diagrams.bench import BenchRealTimeBudget
from wbil.diagrams.scenario import LoadScenario


def test_real_time_budget_splits_the_teleop_run():
    budget = BenchRealTimeBudget("trash_can", duration=1.0)
    parts = ("station_alone", "camera", "wbc", "opg", "hfpg")
    for part in parts:
        assert budget[f"rtf_{part}"] > 0.0, part
    assert budget["rtf_total"] == pytest.approx(1.0 / budget["rtf_real_time_factor"])
    assert budget["rtf_rest"] == pytest.approx(budget["rtf_total"] - sum(budget[f"rtf_{p}"] for p in parts))
    assert budget["rtf_camera_render_ms_p50"] > 0.0 and budget["rtf_plant_time_step_s"] == 0.001
    # The teleop run costs more than the station alone: the station is part of it.
    assert budget["rtf_total"] > budget["rtf_station_alone"]


def test_real_time_budget_needs_the_camera():
    assert not LoadScenario("stand").camera.enabled
    with pytest.raises(ValueError, match="camera"):
        BenchRealTimeBudget("stand", duration=0.5)
