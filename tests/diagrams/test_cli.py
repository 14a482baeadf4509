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


def test_teleop_json_reports_task_timing_and_outcome():
    result = _Run("teleop", "--task", "trash_can", "--duration", "1.0", "--no-camera", "--seed", "4", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    for key in ("task", "seed", "success", "fell", "duration_s", "real_time_factor", "metrics", "opg_failures"):
        assert key in report
    assert report["task"] == "trash_can" and report["seed"] == 4 and report["fell"] is False
    assert report["success"] is False  # one second is too short to open the lid
    for key in ("opg_p50", "opg_p95", "hfpg_p50", "hfpg_p95", "wbc_p50", "wbc_p95"):
        assert report["timing_ms"][key] > 0
    assert report["realtime_profile"] is False
    assert report["plant_time_step_s"] == 0.001 and report["wbc_rate_hz"] == 500.0


def test_teleop_realtime_profile_steps_the_plant_at_2_ms_and_the_wbc_at_250_hz():
    args = ("teleop", "--task", "trash_can", "--duration", "1.0", "--no-camera", "--seed", "4", "--json")
    result = _Run(*args, "--realtime-profile")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["realtime_profile"] is True
    assert report["plant_time_step_s"] == 0.002 and report["wbc_rate_hz"] == 250.0
    assert report["fell"] is False and report["timing_ms"]["wbc_p50"] > 0


def test_bench_rtf_unknown_task_is_a_clear_error():
    result = _Run("bench", "--rtf", "nope")
    assert result.returncode == 2 and "--rtf" in result.stderr and "nope" in result.stderr
    assert "Traceback" not in result.stderr
    result = _Run("bench", "--rtf", "stand")  # no task, no camera: refused before the benchmarks run
    assert result.returncode == 2 and "head camera" in result.stderr and "Traceback" not in result.stderr


def test_teleop_bad_operator_is_a_clear_error():
    for args, expected in (
        (("teleop", "--operator", "joystick"), "unknown operator 'joystick'"),
        (("teleop", "--task", "stand"), "names no task"),
        (("teleop", "--operator", "replay:/nonexistent.npz"), "/nonexistent.npz"),
        (("teleop", "--task", "box_lift", "--demonstrator", "clock"), "--demonstrator must be one of script, reactive"),
        (("teleop", "--task", "cloth", "--demonstrator", "reactive"), "box_lift only"),
        (("teleop", "--task", "cloth", "--realtime-profile"), "not for the cloth task"),
        (("teleop", "--task", "cloth", "--episodes", "2", "--realtime-profile"), "not for the cloth task"),
        (
            ("collect", "--task", "trash_can", "--episodes", "1", "--out", "/tmp/x", "--demonstrator", "reactive"),
            "box_lift only",
        ),
    ):
        result = _Run(*args)
        assert result.returncode == 2, result
        assert expected in result.stderr
        assert "Traceback" not in result.stderr


@pytest.mark.slow
def test_teleop_episodes_reports_the_scripted_success_count():
    result = _Run("teleop", "--task", "trash_can", "--episodes", "2", "--workers", "2", "--no-camera", "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["task"] == "trash_can" and report["episodes"] == 2 and report["seeds"] == [0, 1]
    assert report["camera"] is False and report["errors"] == []
    assert [run["seed"] for run in report["runs"]] == [0, 1]
    assert report["successes"] == sum(run["success"] for run in report["runs"]) == 2
    assert report["success_rate"] == 1.0 and report["falls"] == 0
    for run in report["runs"]:
        assert run["metrics"]["lid_max_deg"] > 45 and run["hand_error_rms_m"]["right_hand"] < 0.05


def test_teleop_episodes_is_for_the_scripted_demonstrator_only():
    for args, expected in (
        (("teleop", "--episodes", "2", "--operator", "meshcat"), "scripted demonstrator only"),
        (("teleop", "--episodes", "0"), "at least 1"),
    ):
        result = _Run(*args)
        assert result.returncode == 2, result
        assert expected in result.stderr


@pytest.mark.slow
def test_collect_records_loadable_episodes_and_a_kill_loses_only_the_one_in_progress(tmp_path):
    """A collection killed (SIGKILL) during its second episode leaves the first complete and
    loadable, with its video, and no trace of the second in the listing."""
    import signal
    import time

    from wbil.learning.episodes import ListEpisodes, LoadEpisode

    out = tmp_path / "episodes"
    process = subprocess.Popen(
        [*WBIL, "collect", "--task", "trash_can", "--episodes", "3", "--out", str(out), "--seed", "0", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 240
    while time.time() < deadline and not (out / "episode_000000.mp4").exists():
        time.sleep(0.5)
    time.sleep(5.0)  # well into the second run
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=30)
    listed = ListEpisodes(out, successful_only=False)
    assert [p.name for p in listed] == ["episode_000000.h5"]
    episode = LoadEpisode(listed[0])
    assert episode.metadata.task == "trash_can" and episode.metadata.seed == 0
    assert episode.image.shape[1:] == (96, 128, 3) and episode.q_command.shape[1] == 45
    assert episode.success  # the demonstration opened the lid and came back
    # Recording spans the demonstration: the record trigger at the start and at the end.
    assert episode.time[0] < 1.5 and episode.time[-1] > 10.0


def test_collect_with_a_missing_policy_is_a_clear_error(tmp_path):
    out, run = str(tmp_path / "d"), str(tmp_path / "no")
    result = _Run("collect", "--task", "box_lift", "--episodes", "1", "--out", out, "--policy", run)
    assert result.returncode == 2, result
    assert str(tmp_path / "no") in result.stderr and "Traceback" not in result.stderr


def test_probe_and_train_options_give_clear_errors(tmp_path):
    missing = str(tmp_path / "no_run")
    result = _Run("probe", "--policy", missing, "--data", str(tmp_path))
    assert result.returncode == 2, result
    assert missing in result.stderr and "Traceback" not in result.stderr
    result = _Run("train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), "--encoder", "fc")
    assert result.returncode == 2, result
    assert "--encoder 'fc' is not one of conv, keypoints" in result.stderr and "Traceback" not in result.stderr
    result = _Run("train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), "--ensemble", "0")
    assert result.returncode == 2, result
    assert "--ensemble 0 must be at least 1" in result.stderr and "Traceback" not in result.stderr
    result = _Run(
        "train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), "--ensemble", "3", "--select-members", "4"
    )
    assert result.returncode == 2, result
    assert "select_members 4 must be within [0, 3]" in result.stderr and "Traceback" not in result.stderr
    result = _Run("train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), "--select-members", "-1")
    assert result.returncode == 2 and "select_members -1 must be within [0, 4]" in result.stderr, result
    for option, value, message in (
        ("--command-hold", "1.5", "--command-hold 1.5 is not within [0, 1]"),
        ("--free-run", "-0.1", "--free-run -0.1 is not within [0, 1]"),
        ("--free-run-start", "2", "--free-run-start 2.0 is not within [0, 1]"),
        ("--state-loss-weight", "nan", "--state-loss-weight nan must be a finite number >= 0"),
        ("--layout-latent", "-1", "--layout-latent -1.0 must be a finite number >= 0"),
        ("--command-hold-joints", "arms", "--command-hold-joints 'arms' is not one of all, hands"),
        ("--layout-latent-target", "hand", "--layout-latent-target 'hand' is not one of place, place_and_grasp"),
        ("--onset-weight", "-2", "--onset-weight -2.0 must be a finite number >= 0"),
        ("--onset-stops", "some", "--onset-stops 'some' is not one of all, grasp, body"),
        ("--onset-joints", "arms", "--onset-joints 'arms' is not one of all, body"),
        ("--grasp-clock", "-1", "--grasp-clock -1.0 must be a finite number >= 0"),
    ):
        result = _Run("train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), option, value)
        assert result.returncode == 2, result
        assert message in result.stderr and "Traceback" not in result.stderr
    # The finger-only hold without a command hold does nothing: it says so (the empty
    # folder then fails the training, after the warning).
    warning = "warning: command hold joints hands has no effect: the command hold is 0"
    result = _Run("train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), "--command-hold-joints", "hands")
    assert warning in result.stderr and "Traceback" not in result.stderr
    args = ("--command-hold-joints", "hands", "--command-hold", "1")
    result = _Run("train", "--data", str(tmp_path), "--out", str(tmp_path / "r"), *args)
    assert warning not in result.stderr and "Traceback" not in result.stderr
    for probes in (("--stalls", "--aim"), ("--aim", "--readout")):
        result = _Run("probe", "--policy", missing, "--data", str(tmp_path), *probes)
        assert result.returncode == 2, result
        assert "--stalls, --aim and --readout are different probes" in result.stderr
        assert "Traceback" not in result.stderr


def test_sweep_options_give_clear_errors(tmp_path):
    for args, message in (
        (("--noise-joints", "right_arm,ELBOW", "--posture-noise-deg", "2"), "noise joint 'ELBOW' is neither a group"),
        (("--posture-noise-deg", "20"), "posture_noise_deg must be within [0, 10] degrees"),
        (("--layouts", "0"), "a sweep needs at least one layout"),
        ((), "no successful demonstrations in"),
    ):
        (tmp_path / "empty").mkdir(exist_ok=True)
        result = _Run("sweep", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "out"), *args)
        assert result.returncode == 2, result
        assert message in result.stderr and "Traceback" not in result.stderr


def test_train_with_missing_autoencoder_data_is_a_clear_error(tmp_path):
    from wbil.learning.episodes import WriteEpisode
    from wbil.learning.synthetic import MakeSyntheticEpisode

    for seed in range(2):
        WriteEpisode(tmp_path / "demos", MakeSyntheticEpisode(length=5, seed=seed))
    missing = str(tmp_path / "no_runs")
    args = ("--data", str(tmp_path / "demos"), "--out", str(tmp_path / "r"), "--autoencoder-data", missing)
    result = _Run("train", *args)
    assert result.returncode == 2, result
    assert missing in result.stderr and "Traceback" not in result.stderr


def test_train_takes_the_tasks_training_settings_from_the_demonstrations_scenario(tmp_path):
    from wbil.diagrams.cli import TaskTrainingSettings
    from wbil.diagrams.scenario import LoadScenario
    from wbil.learning.episodes import WriteEpisode
    from wbil.learning.synthetic import MakeSyntheticEpisode

    def Data(name, scenarios):
        for seed, scenario in enumerate(scenarios):
            episode = MakeSyntheticEpisode(length=5, seed=seed)
            episode.metadata.scenario = scenario
            WriteEpisode(tmp_path / name, episode)
        return str(tmp_path / name)

    hold = LoadScenario("trash_can").training.command_hold
    assert hold == 1.0
    assert TaskTrainingSettings([Data("trash", ["trash_can", "trash_can"])]) == ({"command_hold": hold}, ["trash_can"])
    box = LoadScenario("box_lift").training.command_hold
    assert box == 0.5
    assert TaskTrainingSettings([Data("box", ["box_lift"])]) == ({"command_hold": box}, ["box_lift"])
    # The cloth's scenario carries its whole recipe: the finger-only hold, the
    # layout-supervised latent and the grasp clock.
    cloth = {"command_hold": 1.0, "command_hold_joints": "hands", "layout_latent_weight": 0.05, "grasp_clock_s": 2.0}
    assert TaskTrainingSettings([Data("cloth", ["cloth"])]) == (cloth, ["cloth"])
    # A task without a training setting, demonstrations of tasks that disagree, or of a
    # scenario that no longer loads: no setting.
    assert LoadScenario("cloth_wide").training.command_hold is None
    assert TaskTrainingSettings([Data("wide", ["cloth_wide"])]) == ({}, ["cloth_wide"])
    assert TaskTrainingSettings([str(tmp_path / "trash"), str(tmp_path / "box")])[0] == {}
    assert TaskTrainingSettings([Data("gone", ["/nonexistent/x.scenario.yaml"])])[0] == {}
    # A scenario file's training block may also say which joints the hold holds.
    hands = tmp_path / "hands.scenario.yaml"
    hands.write_text(
        "name: hands\ntraining: {command_hold: 1.0, command_hold_joints: hands, layout_latent_weight: 0.05,\n"
        "  layout_latent_target: place_and_grasp_offset}\n"
    )
    settings = {
        "command_hold": 1.0,
        "command_hold_joints": "hands",
        "layout_latent_weight": 0.05,
        "layout_latent_target": "place_and_grasp_offset",
    }
    assert TaskTrainingSettings([Data("hands", [str(hands)])]) == (settings, [str(hands)])
    # And the onset weight.
    onset = tmp_path / "onset.scenario.yaml"
    onset.write_text("name: onset\ntraining: {onset_weight: 5.0, onset_stops: body, onset_joints: body}\n")
    assert TaskTrainingSettings([Data("onset", [str(onset)])]) == (
        {"onset_weight": 5.0, "onset_stops": "body", "onset_joints": "body"},
        [str(onset)],
    )
    # And the ensemble's size.
    ensemble = tmp_path / "ensemble.scenario.yaml"
    ensemble.write_text("name: ensemble\ntraining: {command_hold: 0.5, ensemble: 8, select_members: 4}\n")
    assert TaskTrainingSettings([Data("ensemble", [str(ensemble)])]) == (
        {"command_hold": 0.5, "ensemble": 8, "select_members": 4},
        [str(ensemble)],
    )
    # And the grasp clock.
    clock = tmp_path / "clock.scenario.yaml"
    clock.write_text("name: clock\ntraining: {grasp_clock_s: 2.0}\n")
    assert TaskTrainingSettings([Data("clock", [str(clock)])]) == ({"grasp_clock_s": 2.0}, [str(clock)])


def test_train_residual_command_option_reaches_the_network(tmp_path):
    from wbil.learning.episodes import WriteEpisode
    from wbil.learning.synthetic import MakeSyntheticEpisode

    for seed in range(2):
        WriteEpisode(tmp_path / "demos", MakeSyntheticEpisode(length=6, seed=seed))
    args = ("--data", str(tmp_path / "demos"), "--epochs", "1", "--budget", "60", "--ensemble", "1", "--json")
    result = _Run("train", *args, "--out", str(tmp_path / "r"), "--residual-command")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["config"]["pblstm"]["residual_command"] is True
    result = _Run("train", *args, "--out", str(tmp_path / "a"))
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["config"]["pblstm"]["residual_command"] is False


def test_train_takes_the_ensemble_size_from_the_scenario_unless_the_option_sets_it(tmp_path):
    from wbil.learning.episodes import WriteEpisode
    from wbil.learning.synthetic import MakeSyntheticEpisode

    scenario = tmp_path / "pair.scenario.yaml"
    scenario.write_text("name: pair\ntraining: {ensemble: 2}\n")
    for seed in range(2):
        episode = MakeSyntheticEpisode(length=6, seed=seed)
        episode.metadata.scenario = str(scenario)
        WriteEpisode(tmp_path / "demos", episode)
    args = ("--data", str(tmp_path / "demos"), "--epochs", "1", "--budget", "60", "--json")
    result = _Run("train", *args, "--out", str(tmp_path / "r"))
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["config"]["ensemble"] == 2 and summary["pblstm"]["ensemble"] == 2
    result = _Run("train", *args, "--out", str(tmp_path / "one"), "--ensemble", "1")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["config"]["ensemble"] == 1


def _ProbeData(tmp_path, length):
    """4 synthetic box demonstrations of ``length`` steps and an untrained run for them."""
    from wbil.learning.checkpoint import MakeUntrainedRun
    from wbil.learning.episodes import WriteEpisode
    from wbil.learning.synthetic import MakeSyntheticEpisode

    for seed in range(4):
        episode = MakeSyntheticEpisode(length=length, seed=seed)
        episode.metadata.scenario = "box_lift"
        WriteEpisode(tmp_path / "data", episode)
    MakeUntrainedRun(tmp_path / "run", num_demos=4)


def test_probe_json_on_a_small_run(tmp_path):
    _ProbeData(tmp_path, length=10)
    result = _Run("probe", "--policy", str(tmp_path / "run"), "--data", str(tmp_path / "data"), "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["num_episodes"] == 4 and len(report["frames"]) == 3
    # The stall probe on the same run: every stop of the demonstrations is reported.
    result = _Run(
        "probe",
        "--policy",
        str(tmp_path / "run"),
        "--data",
        str(tmp_path / "data"),
        "--stalls",
        "--episodes",
        "2",
        "--json",
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["num_episodes"] == 2 and report["stops"] == len(report["per_stop"])
    assert 0 <= report["started"] <= report["stops"]


def test_probe_aim_prints_the_slope_per_axis(tmp_path):
    _ProbeData(tmp_path, length=40)  # long enough that the synthetic reach has begun
    args = ("probe", "--policy", str(tmp_path / "run"), "--data", str(tmp_path / "data"), "--aim")
    result = _Run(*args, "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["num_episodes"] == 4 and report["networks"] == 1
    assert {"slope", "rms_cm", "map_loo_rms_cm", "truth_std_cm"} <= set(report["x"]) and "y" in report
    result = _Run(*args)
    assert result.returncode == 0, result.stderr
    assert "x: slope" in result.stdout and "y: slope" in result.stdout
    assert "right hand, network - demonstration (x, y, z): median" in result.stdout
    assert set(report["hands"]["left"]) == {"mean_cm", "median_cm", "rms_cm"}
