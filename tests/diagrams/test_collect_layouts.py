"""Space-filling layouts for `wbil collect --spread` (diagrams/collect.py SpreadSeeds)."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from wbil.diagrams.collect import CoveredLayouts, LayoutCoordinates, SpreadSeeds
from wbil.diagrams.scenario import LoadScenario
from wbil.diagrams.station import SampleObjectPoses
from wbil.learning.episodes import LoadEpisode, WriteEpisode
from wbil.learning.synthetic import MakeSyntheticEpisode


def test_layout_coordinates_are_the_offsets_over_the_range():
    cloth, margin = LoadScenario("cloth"), LoadScenario("cloth_margin")
    seeds = list(range(40))
    rows = LayoutCoordinates(cloth, [(s, cloth) for s in seeds])
    assert rows.shape == (40, 2)  # the cloth randomizes the table's x and y only
    for s, row in zip(seeds, rows, strict=True):
        p = SampleObjectPoses(cloth, s)[0].translation()
        np.testing.assert_allclose(row, (p[:2] - np.array([0.55, 0.0])) / np.array([0.02, 0.03]), atol=1e-12)
    assert np.all(np.abs(rows) <= 1.0)
    # cloth_margin's layouts in the cloth's coordinates: up to 1.3 of its range.
    wide = LayoutCoordinates(cloth, [(s, margin) for s in range(200)])
    assert np.all(np.abs(wide) <= 1.3 + 1e-12) and np.max(np.abs(wide)) > 1.2
    with pytest.raises(ValueError, match="cannot be compared"):
        LayoutCoordinates(cloth, [(0, LoadScenario("box_lift"))])


def _Distances(a, b):
    return np.linalg.norm(a[:, None] - b[None], axis=2)


def test_spread_seeds_fill_the_range_better_than_consecutive_seeds():
    cloth = LoadScenario("cloth")
    pool = range(3000, 3400)
    every = LayoutCoordinates(cloth, [(s, cloth) for s in pool])
    picked = SpreadSeeds(cloth, 8, pool)
    assert len(set(picked)) == 8 and set(picked) <= set(pool)
    # The first pick, with nothing covered, is the layout nearest nominal.
    assert picked[0] == pool[int(np.argmin(np.linalg.norm(every, axis=1)))]
    chosen = LayoutCoordinates(cloth, [(s, cloth) for s in picked])
    consecutive = every[:8]
    # The largest gap (a pool layout's distance to the nearest chosen one) is smaller, and
    # the chosen layouts lie farther apart.
    assert _Distances(every, chosen).min(axis=1).max() < _Distances(every, consecutive).min(axis=1).max()
    off = ~np.eye(8, dtype=bool)
    assert _Distances(chosen, chosen)[off].min() > _Distances(consecutive, consecutive)[off].min()


def test_spread_seeds_fill_the_gaps_of_covered_layouts_of_another_range():
    cloth, margin = LoadScenario("cloth"), LoadScenario("cloth_margin")
    covered = [(s, cloth) for s in range(30)]
    pool = range(2000, 2300)
    picked = SpreadSeeds(margin, 6, pool, covered)
    every = LayoutCoordinates(margin, [(s, margin) for s in pool])
    gap = _Distances(every, LayoutCoordinates(margin, covered)).min(axis=1)
    assert picked[0] == pool[int(np.argmax(gap))]  # the widest gap first
    # Nothing covers cloth_margin's margin: its picks lie outside the cloth's range.
    assert np.all(np.max(np.abs(LayoutCoordinates(cloth, [(s, margin) for s in picked])), axis=1) > 1.0)
    assert not set(picked) & set(range(30))


def test_spread_seeds_refusals():
    cloth = LoadScenario("cloth")
    with pytest.raises(ValueError, match="need a pool of at least 5 seeds, got 4"):
        SpreadSeeds(cloth, 5, range(4))
    fixed = dataclasses.replace(cloth, objects=[dataclasses.replace(cloth.objects[0], xyz_range=[0.0, 0.0, 0.0])])
    with pytest.raises(ValueError, match="randomizes no object pose"):
        SpreadSeeds(fixed, 1, range(4))


def _Episode(seed, success, scenario):
    task = LoadScenario(scenario).task
    episode = MakeSyntheticEpisode(20, seed=seed, success=success, task=task)
    episode.metadata = dataclasses.replace(episode.metadata, task=task, scenario=scenario, seed=seed)
    return episode


def test_covered_layouts_are_the_folders_successful_episodes(tmp_path):
    assert CoveredLayouts(tmp_path / "none") == []
    WriteEpisode(tmp_path, _Episode(3, True, "cloth"))
    WriteEpisode(tmp_path, _Episode(4, False, "cloth"))
    WriteEpisode(tmp_path, _Episode(5, True, "cloth_margin"))
    covered = CoveredLayouts(tmp_path)
    assert [(seed, scenario.name) for seed, scenario in covered] == [(3, "cloth"), (5, "cloth_margin")]


@pytest.mark.slow
def test_collect_spread_records_the_chosen_seeds(tmp_path):
    """`wbil collect --spread` runs the seeds SpreadSeeds picks around the folder's
    successful episode and reports them; a bad pool size is a clear error."""
    out = tmp_path / "episodes"
    WriteEpisode(out, _Episode(0, True, "trash_can"))
    wbil = [sys.executable, "-m", "wbil.diagrams.cli", "collect", "--task", "trash_can", "--out", str(out)]
    result = subprocess.run(
        [*wbil, "--episodes", "1", "--seed", "100", "--spread", "30", "--no-video", "--json"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    trash = LoadScenario("trash_can")
    expected = SpreadSeeds(trash, 1, range(100, 130), [(0, trash)])
    assert summary["seeds"] == expected and [r["seed"] for r in summary["runs"]] == expected
    recorded = LoadEpisode(summary["runs"][0]["episodes"][0], images=False)
    assert recorded.metadata.seed == expected[0] and recorded.metadata.scenario == "trash_can"
    result = subprocess.run([*wbil, "--episodes", "2", "--spread", "-1"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "spread must be 0" in result.stderr and "Traceback" not in result.stderr
