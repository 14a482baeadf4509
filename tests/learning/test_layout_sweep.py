"""The layout sweep (learning/layout_sweep.py): the cloth's drape placed on a layout covers
its cube, the sweep's frames show the table where the layout puts it, and its episodes are
autoencoder data with their layouts known."""

import numpy as np
import pytest
from wbil.learning.episodes import ListEpisodes, LoadEpisode, WriteEpisode
from wbil.learning.synthetic import MakeSyntheticEpisode


def _StandingDemos(directory, seeds, length=4):
    """Successful synthetic cloth demonstrations that stand in the station's initial
    posture throughout (the hand far from the cloth)."""
    from wbil.diagrams.scenario import LoadScenario
    from wbil.diagrams.station import InitialJointPositions, MakeStation

    for seed in seeds:
        _, info = MakeStation(LoadScenario("cloth"), seed=seed)
        episode = MakeSyntheticEpisode(length=length, seed=seed, task="cloth")
        episode.metadata.scenario = "cloth"
        episode.q_measured = np.tile(InitialJointPositions(info), (length, 1)).astype(np.float32)
        episode.success = True
        WriteEpisode(directory, episode)


@pytest.fixture(scope="module")
def drape():
    from wbil.diagrams.scenario import LoadScenario
    from wbil.learning.layout_sweep import DrapedCloth

    return DrapedCloth(LoadScenario("cloth"))


def test_the_drape_placed_on_a_layout_covers_its_cube(drape):
    from wbil.diagrams.scenario import LoadScenario
    from wbil.diagrams.task_objects import ClothHangDepths, ObjectUncoveredFraction
    from wbil.learning.layout_sweep import _SweepScene

    scene = _SweepScene(LoadScenario("cloth"), 7, drape)
    task = scene.info.objects[0].handles
    plant, context = scene.info.plant, scene.plant_context
    assert ObjectUncoveredFraction(plant, context, task) <= 0.05
    assert min(ClothHangDepths(plant, context, task).values()) > 0.10
    # The cube sits on this layout's table, not on the origin's.
    X_WTable = scene.info.objects[0].X_WObject
    cube = plant.EvalBodyPoseInWorld(context, task.object_body).translation()
    np.testing.assert_allclose(cube[:2], X_WTable.translation()[:2], atol=0.005)


def test_sweep_frames_show_the_table_where_the_layout_puts_it(tmp_path, drape):
    from wbil.diagrams.scenario import LoadScenario
    from wbil.diagrams.station import SampleObjectPoses
    from wbil.learning.config import TrainConfig
    from wbil.learning.layout_sweep import SWEEP_OPERATOR, SweepLayouts
    from wbil.learning.train import LayoutTargets, LoadAutoEncoderEpisodes

    _StandingDemos(tmp_path / "demos", seeds=(3, 4))
    summary = SweepLayouts(
        tmp_path / "demos", tmp_path / "sweep", layouts=6, frames=2, seed=500, progress=False, drape=drape
    )
    assert summary["layouts"] == 6 and summary["seeds"] == [500, 505] and summary["postures"] == 8
    paths = ListEpisodes(tmp_path / "sweep", successful_only=False)
    assert len(paths) == 6
    episodes, _ = LoadAutoEncoderEpisodes(tmp_path / "sweep", TrainConfig())
    assert [e.metadata.seed for e in episodes] == list(range(500, 506))
    assert all(e.metadata.operator == SWEEP_OPERATOR and e.image.shape == (2, 96, 128, 3) for e in episodes)
    targets, scaling = LayoutTargets(episodes)
    assert all(t.shape == (2, 2) for t in targets)
    # Every posture is the same standing one: the frames differ by the layout only. The
    # cloth's blue pixels move in the image with the table: to the left (smaller column)
    # for a table further to the robot's left (+y), and not at all between two frames of
    # one layout.
    y = np.array([SampleObjectPoses(LoadScenario("cloth"), e.metadata.seed)[0].translation()[1] for e in episodes])
    columns = []
    for e in episodes:
        assert np.array_equal(e.image[0], e.image[1])
        image = e.image[0].astype(int)
        blue = (image[:, :, 2] > image[:, :, 0] + 40) & (image[:, :, 2] > image[:, :, 1] + 20)
        assert blue.sum() > 100, "the cloth is in view"
        columns.append(np.nonzero(blue)[1].mean())
    slope = np.polyfit(y, np.array(columns), 1)[0]
    assert slope < -20.0, f"{slope:.1f} pixels per metre of the table's y"  # -36 here: 0.36 px per cm


def test_sweep_moves_the_upper_body_by_the_posture_noise(tmp_path, drape):
    from wbil.learning.layout_sweep import POSTURE_NOISE_JOINTS, SweepLayouts
    from wbil.models.jaxon import JOINT_NAMES

    _StandingDemos(tmp_path / "demos", seeds=(3,))
    SweepLayouts(
        tmp_path / "demos",
        tmp_path / "sweep",
        layouts=1,
        frames=3,
        seed=9,
        posture_noise_deg=2.0,
        progress=False,
        drape=drape,
    )
    demo = LoadEpisode(ListEpisodes(tmp_path / "demos")[0], images=False)
    swept = LoadEpisode(ListEpisodes(tmp_path / "sweep", successful_only=False)[0])
    moved = np.degrees(np.abs(swept.q_measured - demo.q_measured[0]))
    noisy = [JOINT_NAMES.index(name) for name in POSTURE_NOISE_JOINTS]
    others = [k for k in range(len(JOINT_NAMES)) if k not in noisy]
    assert moved[:, noisy].max() <= 2.0 + 1e-3 and moved[:, noisy].max() > 0.2
    assert moved[:, others].max() < 1e-4
    assert not np.array_equal(swept.image[0], swept.image[1])  # another camera pose


def test_sweep_refuses_what_it_cannot_render(tmp_path):
    from wbil.learning.layout_sweep import SweepLayouts

    (tmp_path / "none").mkdir()
    with pytest.raises(ValueError, match="no successful demonstrations"):
        SweepLayouts(tmp_path / "none", tmp_path / "out", progress=False)
    box = MakeSyntheticEpisode(length=3, seed=1)
    box.metadata.scenario = "box_lift"
    box.success = True
    WriteEpisode(tmp_path / "box", box)
    with pytest.raises(ValueError, match="a layout sweep is for the cloth scene"):
        SweepLayouts(tmp_path / "box", tmp_path / "out", layouts=1, frames=1, progress=False)
    with pytest.raises(ValueError, match="posture_noise_deg"):
        SweepLayouts(tmp_path / "box", tmp_path / "out", posture_noise_deg=float("nan"), progress=False)
    with pytest.raises(ValueError, match="at least one layout"):
        SweepLayouts(tmp_path / "box", tmp_path / "out", layouts=0, progress=False)


def test_noise_joints_are_groups_or_joint_names():
    from wbil.learning.layout_sweep import NOISE_JOINT_GROUPS, NoiseJoints

    assert NoiseJoints("chest_head") == NOISE_JOINT_GROUPS["chest_head"]
    joints = NoiseJoints("right_arm, HEAD_JOINT0, RARM_JOINT3")
    assert joints == (*NOISE_JOINT_GROUPS["right_arm"], "HEAD_JOINT0")  # no joint twice
    with pytest.raises(ValueError, match="'ELBOW' is neither a group"):
        NoiseJoints("right_arm,ELBOW")
