"""The aim probe (learning/aim_probe.py): its slope on known cases, the reference step,
and the whole probe on a small run."""

import numpy as np
import pytest
from wbil.learning.aim_probe import AimAtLayout, HandOffsets, ProbeAim, ReferenceStep
from wbil.learning.checkpoint import MakeUntrainedRun
from wbil.learning.episodes import WriteEpisode
from wbil.learning.synthetic import MakeSyntheticEpisode


def _Demonstrations(count=40, seed=0):
    """Commands (count, 6) that place a reach at the object (x, y) linearly, plus noise dims."""
    rng = np.random.default_rng(seed)
    truth = rng.uniform(-0.02, 0.02, size=(count, 2)) + np.array([0.35, 0.0])
    mixing = rng.normal(size=(2, 6))
    commands = (truth - truth.mean(axis=0)) @ mixing + 0.3 + 1e-4 * rng.normal(size=(count, 6))
    return commands, truth


def test_a_network_that_reaches_as_demonstrated_has_slope_one_and_one_that_reaches_the_mean_zero():
    demo, truth = _Demonstrations()
    follows = AimAtLayout(demo, demo, truth)
    np.testing.assert_allclose(follows["slope"], 1.0, atol=0.02)
    assert np.all(follows["rms"] < 0.1 * truth.std(axis=0))
    assert np.all(follows["map_loo_rms"] < 0.1 * truth.std(axis=0))
    np.testing.assert_allclose(follows["truth_std"], truth.std(axis=0))
    # The mean demonstration for every layout: slope 0, and it misses by the spread.
    mean = np.repeat(demo.mean(axis=0, keepdims=True), len(demo), axis=0)
    ignores = AimAtLayout(demo, mean, truth)
    np.testing.assert_allclose(ignores["slope"], 0.0, atol=1e-9)
    np.testing.assert_allclose(ignores["rms"], truth.std(axis=0), rtol=0.05)
    # Halfway between: slope one half.
    half = AimAtLayout(demo, 0.5 * (demo + mean), truth)
    np.testing.assert_allclose(half["slope"], 0.5, atol=0.02)


def test_aim_at_layout_refuses_too_few_or_unmatched_demonstrations():
    demo, truth = _Demonstrations(count=5)
    with pytest.raises(ValueError, match="at least 3"):
        AimAtLayout(demo[:2], demo[:2], truth[:2])
    with pytest.raises(ValueError, match="at least 3"):
        AimAtLayout(demo, demo[:4], truth)
    with pytest.raises(ValueError, match="do not vary"):
        AimAtLayout(np.ones((5, 3)), np.ones((5, 3)), truth)


def test_reference_step_is_the_first_grasp_or_a_fraction_of_the_demonstration():
    episode = MakeSyntheticEpisode(length=21, seed=0)
    episode.time = np.arange(21) * 0.1 + 3.0
    assert ReferenceStep(episode, fraction=0.5) == 10
    episode.metrics = {"grasp_events": [[4.52, "grasp", 0.012], [5.0, "release", 0.0]]}
    assert ReferenceStep(episode) == 15


def test_probe_aim_on_a_small_run(tmp_path):
    for seed in range(4):
        # Long enough that the synthetic reach has begun at the reference step.
        episode = MakeSyntheticEpisode(length=40, seed=seed)
        episode.metadata.scenario = "box_lift"
        WriteEpisode(tmp_path / "data", episode)
    run = MakeUntrainedRun(tmp_path / "run", num_demos=4, ensemble=2)
    result = ProbeAim(run, tmp_path / "data")
    assert result["num_episodes"] == 4 and result["networks"] == 2
    assert result["reference"] == "0.4 of each demonstration"
    for axis in "xy":
        assert set(result[axis]) == {"slope", "rms_cm", "map_loo_rms_cm", "truth_std_cm"}
        assert all(np.isfinite(v) for v in result[axis].values())
    assert set(result["hands"]) == {"right", "left"}
    assert all(np.all(np.isfinite(v["rms_cm"])) for v in result["hands"].values())


def test_hand_offsets_follow_the_robots_kinematics():
    from wbil.models.jaxon import END_EFFECTOR_FRAMES, JOINT_NAMES, MakeControllerPlant, ResetPosture

    reset = ResetPosture()
    demo = np.array([[reset.get(name, 0.0) for name in JOINT_NAMES]] * 3)
    # The same command: no offset. A finger only: none either (the hand frame is the palm's).
    zero = HandOffsets(demo, demo)
    assert zero["right"]["rms_cm"] == [0.0, 0.0, 0.0] and zero["left"]["mean_cm"] == [0.0, 0.0, 0.0]
    fingers = demo.copy()
    fingers[:, JOINT_NAMES.index("R_INDEX_JOINT0")] += 1.0
    assert HandOffsets(demo, fingers)["right"]["rms_cm"] == [0.0, 0.0, 0.0]
    # The right elbow bent 0.1 rad more in every row: the right hand moves as forward
    # kinematics says (the feet stay, so the world displacement), the same in every row
    # (mean = rms), and the left hand does not move.
    network = demo.copy()
    elbow = JOINT_NAMES.index("RARM_JOINT4")
    network[:, elbow] += 0.1
    offsets = HandOffsets(demo, network)
    plant, model = MakeControllerPlant()
    context = plant.CreateDefaultContext()
    frame = plant.GetFrameByName(END_EFFECTOR_FRAMES["right_hand"], model)
    moved = []
    for q in (demo[0], network[0]):
        for name, angle in zip(JOINT_NAMES, q, strict=True):
            plant.GetJointByName(name, model).set_angle(context, float(angle))
        moved.append(frame.CalcPoseInWorld(context).translation())
    displacement_cm = 100.0 * np.linalg.norm(moved[1] - moved[0])
    assert displacement_cm > 1.0
    assert np.linalg.norm(offsets["right"]["mean_cm"]) == pytest.approx(displacement_cm, abs=0.02)
    np.testing.assert_allclose(np.abs(offsets["right"]["mean_cm"]), offsets["right"]["rms_cm"], atol=0.01)
    assert offsets["right"]["median_cm"] == offsets["right"]["mean_cm"]
    # One row far off moves the mean, not the median.
    network[0, elbow] += 1.0
    skewed = HandOffsets(demo, network)["right"]
    assert skewed["median_cm"] == offsets["right"]["median_cm"] and skewed["mean_cm"] != skewed["median_cm"]
    assert offsets["left"]["rms_cm"] == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match="whole-body commands"):
        HandOffsets(demo[:, :10], network[:, :10])
