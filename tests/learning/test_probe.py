"""The latent probe (learning/probe.py): its regression, the object poses it regresses on,
and the whole probe on a small run."""

import numpy as np
import pytest
from wbil.learning.checkpoint import MakeUntrainedRun
from wbil.learning.episodes import WriteEpisode
from wbil.learning.probe import LeaveOneOutRms, ObjectPose, ProbeLatent, ReadLayout
from wbil.learning.synthetic import MakeSyntheticEpisode


def test_leave_one_out_rms_of_a_linear_target_is_near_zero_and_of_noise_is_its_spread():
    rng = np.random.default_rng(0)
    features = rng.normal(size=(40, 12))
    weights = rng.normal(size=(12, 2))
    exact = LeaveOneOutRms(features, features @ weights + 0.3)
    assert np.all(exact < 1e-3)
    noise = rng.normal(0.0, 2.0, size=(40, 2))
    unrelated = LeaveOneOutRms(features, noise)
    # Held-out predictions from unrelated features miss by about the spread (more: overfit).
    assert np.all(unrelated > 0.9 * noise.std(axis=0))
    with pytest.raises(ValueError, match="at least 3"):
        LeaveOneOutRms(features[:2], noise[:2])


def test_object_pose_is_the_station_layout_of_the_seed():
    from pydrake.math import RollPitchYaw
    from wbil.diagrams.scenario import LoadScenario
    from wbil.diagrams.station import MakeStation

    episode = MakeSyntheticEpisode(length=3, seed=7)
    episode.metadata.scenario = "box_lift"
    _, info = MakeStation(LoadScenario("box_lift"), seed=7)
    X = info.objects[0].X_WObject
    expected = [X.translation()[0], X.translation()[1], RollPitchYaw(X.rotation()).yaw_angle()]
    np.testing.assert_allclose(ObjectPose(episode), expected, atol=1e-12)
    other = MakeSyntheticEpisode(length=3, seed=8)
    other.metadata.scenario = "box_lift"
    assert np.abs(ObjectPose(other) - ObjectPose(episode)).max() > 1e-3


def test_probe_reports_each_frame(tmp_path):
    for seed in range(5):
        episode = MakeSyntheticEpisode(length=12, seed=seed)
        episode.metadata.scenario = "box_lift"
        WriteEpisode(tmp_path / "data", episode)
    run = MakeUntrainedRun(tmp_path / "run", num_demos=5)
    result = ProbeLatent(run, tmp_path / "data", fractions=(0.0, 0.5))
    assert result["num_episodes"] == 5
    assert [f["fraction"] for f in result["frames"]] == [0.0, 0.5]
    for frame in result["frames"]:
        assert set(frame["loo_rms"]) == {"x_cm", "y_cm", "yaw_deg"}
        assert all(np.isfinite(v) and v >= 0 for v in frame["loo_rms"].values())
    assert all(v > 0 for v in result["truth_std"].values())


def _ClothEpisode(seed, length=12):
    """A synthetic episode on the cloth scenario whose measured joints start at the
    station's initial posture and whose right shoulder then turns (the hand moves)."""
    from wbil.diagrams.scenario import LoadScenario
    from wbil.diagrams.station import InitialJointPositions, MakeStation
    from wbil.models.jaxon import JOINT_NAMES

    _, info = MakeStation(LoadScenario("cloth"), seed=seed)
    episode = MakeSyntheticEpisode(length=length, seed=seed, task="cloth")
    episode.metadata.scenario = "cloth"
    q = np.tile(InitialJointPositions(info), (length, 1))
    q[:, JOINT_NAMES.index("RARM_JOINT1")] -= np.linspace(0.0, 0.4, length)
    episode.q_measured = q.astype(np.float32)
    return episode, info


def test_grasp_offsets_are_the_tab_from_the_grasp_point_by_kinematics_from_the_standing_foot():
    from wbil.diagrams.grasp import GRASP_POINT
    from wbil.diagrams.teleop import TaskLayoutOf
    from wbil.learning.probe import GraspOffsets

    episode, info = _ClothEpisode(seed=3)
    layout = TaskLayoutOf(info)
    # No grasp: the offset from the layout's rest place. At the initial posture, the
    # kinematics from the welded left foot put the hand where the floating-base station
    # has it.
    offsets = GraspOffsets(episode)
    p_tab = layout.objects["cloth_grasp_tab"].translation()
    np.testing.assert_allclose(offsets[0], p_tab - layout.X_WEndEffector["right_hand"] @ GRASP_POINT, atol=1e-6)
    assert np.linalg.norm(offsets[-1] - offsets[0]) > 0.05  # the hand moved
    # Caught at frame 6 (0.1 s frames) 1 cm from the tab, released at frame 9: before the
    # grasp the offset from where the tab lay then, welded until the release, unknown after.
    t = episode.time
    episode.metrics = {
        "grasp_events": [[float(t[6]), "grasp", 0.014], [float(t[9]), "release", 0.0]],
        "grasp_closed_offset_m": [0.01, 0.0, -0.01],
    }
    caught = GraspOffsets(episode)
    np.testing.assert_allclose(caught[6 - 1] + (offsets[6] - offsets[6 - 1]), [0.01, 0.0, -0.01], atol=1e-9)
    np.testing.assert_allclose(caught[:6] - caught[0], offsets[:6] - offsets[0], atol=1e-9)  # a fixed tab
    assert np.all(caught[6:9] == 0.0) and np.all(np.isnan(caught[9:]))
    box = MakeSyntheticEpisode(length=3, seed=1)
    box.metadata.scenario = "box_lift"
    with pytest.raises(ValueError, match="'box_lift' has no cloth with a grasp hand"):
        GraspOffsets(box)


def test_read_layout_is_the_supervised_numbers_place_minus_the_seed_place(tmp_path):
    import json

    from wbil.learning.checkpoint import LoadRun
    from wbil.learning.train import EncodeFrames

    lengths = {3: 30, 4: 45, 5: 60}
    for seed, length in lengths.items():
        episode = MakeSyntheticEpisode(length=length, seed=seed)
        episode.metadata.scenario = "box_lift"
        WriteEpisode(tmp_path / "data", episode)
    run_dir = MakeUntrainedRun(tmp_path / "run", num_demos=2)
    with pytest.raises(ValueError, match="no training summary"):
        ReadLayout(run_dir, tmp_path / "data")
    (run_dir / "train_summary.json").write_text(json.dumps({"autoencoder": {"layout_latent": None}}))
    with pytest.raises(ValueError, match="without the layout supervision"):
        ReadLayout(run_dir, tmp_path / "data")
    scaling = {"mean_m": [0.45, 0.0], "scale_m": [0.04, 0.06], "spread_cm": [2.0, 3.0]}
    (run_dir / "train_summary.json").write_text(json.dumps({"autoencoder": {"layout_latent": scaling}}))
    result = ReadLayout(run_dir, tmp_path / "data", frames=(20, 40, 50))
    assert result["num_episodes"] == 3 and result["spread_cm"] == [2.0, 3.0]
    # Frame 40 exists in the 45- and 60-frame episodes only, frame 50 in the 60-frame one.
    assert [row["episodes"] for row in result["frames"]] == [3, 2, 1]
    run = LoadRun(run_dir)
    episode = MakeSyntheticEpisode(length=60, seed=5)
    episode.metadata.scenario = "box_lift"
    latent = EncodeFrames(run.autoencoder, episode.image[[50]])[0, :2]
    expected = 100.0 * (np.array(scaling["mean_m"]) + np.array(scaling["scale_m"]) * latent - ObjectPose(episode)[:2])
    np.testing.assert_allclose(result["frames"][2]["mean_cm"], expected, atol=0.006)
    np.testing.assert_allclose(result["frames"][2]["rms_cm"], np.abs(expected), atol=0.006)
