import json
import subprocess
import sys

import pytest

WBIL = [sys.executable, "-m", "wbil.diagrams.cli"]


def _Run(*args):
    return subprocess.run([*WBIL, *args], capture_output=True, text=True, timeout=300)


def test_sim_json_reports_metrics():
    result = _Run("sim", "--duration", "0.3", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    for key in ("scenario", "duration_s", "real_time_factor", "fell", "pelvis_height_min_m"):
        assert key in report
    assert report["scenario"] == "stand"
    assert report["fell"] is False
    assert report["duration_s"] == 0.3
    assert report["pelvis_height_min_m"] > 1.0


def test_bad_input_is_a_clear_error_without_traceback(tmp_path):
    bad = tmp_path / "bad.scenario.yaml"
    bad.write_text("name: x\nrobot: {pelvis_heigth: 1}\n")
    for args, expected in (
        (("sim", "--scenario", "nope"), "unknown scenario 'nope'"),
        (("sim", "--scenario", str(bad)), f"{bad}: unknown field 'robot.pelvis_heigth'"),
        (("sim", "--duration", "-1"), "--duration must be a positive"),
    ):
        result = _Run(*args)
        assert result.returncode == 2, result
        assert expected in result.stderr
        assert "Traceback" not in result.stderr


def test_sim_writes_a_static_html_replay(tmp_path):
    html = tmp_path / "run.html"
    result = _Run("sim", "--duration", "0.1", "--html", str(html), "--json")
    assert result.returncode == 0, result.stderr
    text = html.read_text()
    assert "<html" in text.lower() and "meshcat" in text.lower()
    assert len(text) > 100_000  # the recorded animation and the robot's geometry


@pytest.mark.slow
def test_bench_json_reports_component_percentiles():
    result = _Run("bench", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout.strip().splitlines()[-1])
    for component in ("wbc_step", "hfpg_solve", "opg_sqp_tick", "opg_nlp_solve"):
        p50, p95 = report[f"{component}_ms_p50"], report[f"{component}_ms_p95"]
        assert 0.0 < p50 <= p95
