import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from wbil.learning.episodes import (
    INDEX_FILE,
    EpisodeError,
    EpisodeMetadata,
    EpisodePath,
    ListEpisodes,
    LoadEpisode,
    RebuildIndex,
    WriteEpisode,
)
from wbil.learning.synthetic import MakeSyntheticEpisode


@pytest.fixture(scope="module")
def episode():
    return MakeSyntheticEpisode(length=12, seed=3, style={"speed": 1.5, "amplitude": 0.7})


def test_round_trip(tmp_path, episode):
    episode.metadata = EpisodeMetadata(task="box_lift", scenario="box_lift.scenario.yaml", seed=7, operator="scripted")
    episode.metadata.style = {"speed": 1.5}
    episode.metrics = {"box_height": np.float32(0.25), "max_tilt_deg": 2.0, "lifted": np.bool_(True)}
    path = WriteEpisode(tmp_path, episode)
    episode.metrics = {"box_height": 0.25, "max_tilt_deg": 2.0, "lifted": True}
    assert path == tmp_path / "episode_000000.h5" and episode.episode_id == 0
    loaded = LoadEpisode(path)
    for name in ("time", "image", "wrench", "q_measured", "q_command", "contact_mode"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(episode, name).astype(getattr(loaded, name).dtype))
    assert loaded.image.dtype == np.uint8 and loaded.image.shape == (12, 96, 128, 3)
    assert loaded.wrench.dtype == np.float32 and loaded.q_command.dtype == np.float32
    assert loaded.contact_mode.dtype == np.int8
    assert loaded.metadata == episode.metadata
    assert loaded.metrics == episode.metrics
    assert loaded.success and not loaded.fell and loaded.episode_id == 0
    with h5py.File(path) as f:
        assert f.attrs["complete"] and f.attrs["format_version"] == 1
        assert json.loads(f.attrs["sensor_names"]) == ["right_wrist", "left_wrist", "right_ankle", "left_ankle"]
    # Metadata-only load.
    quick = LoadEpisode(path, images=False)
    assert len(quick) == 12 and quick.image.shape == (12, 0, 0, 3)


def test_numbers_index_and_listing(tmp_path, episode):
    failed = MakeSyntheticEpisode(length=5, seed=1, success=False)
    paths = [WriteEpisode(tmp_path, e) for e in (episode, failed, episode)]
    assert [p.name for p in paths] == ["episode_000000.h5", "episode_000001.h5", "episode_000002.h5"]
    assert ListEpisodes(tmp_path) == [paths[0], paths[2]]
    assert ListEpisodes(tmp_path, successful_only=False) == paths
    index = json.loads((tmp_path / INDEX_FILE).read_text())
    assert [e["file"] for e in index["episodes"]] == [p.name for p in paths]
    assert [e["success"] for e in index["episodes"]] == [True, False, True]
    assert [e["length"] for e in index["episodes"]] == [12, 5, 12]
    # An explicit number, and a taken one.
    assert WriteEpisode(tmp_path, episode, episode_id=10).name == "episode_000010.h5"
    with pytest.raises(FileExistsError):
        WriteEpisode(tmp_path, episode, episode_id=10)
    assert WriteEpisode(tmp_path, episode).name == "episode_000011.h5"
    # The index is a convenience: deleting it changes nothing for the loader, and it rebuilds.
    (tmp_path / INDEX_FILE).unlink()
    assert len(ListEpisodes(tmp_path)) == 4
    assert RebuildIndex(tmp_path)["num_episodes"] == 5


def test_write_refuses_bad_episodes(tmp_path, episode):
    bad = MakeSyntheticEpisode(length=4, seed=0)
    bad.q_command[2, 5] = np.nan
    with pytest.raises(EpisodeError, match="non-finite"):
        WriteEpisode(tmp_path, bad)
    short = MakeSyntheticEpisode(length=1, seed=0)
    with pytest.raises(EpisodeError, match="T >= 2"):
        WriteEpisode(tmp_path, short)
    wrong = MakeSyntheticEpisode(length=4, seed=0)
    wrong.q_measured = wrong.q_measured[:, :30]
    with pytest.raises(EpisodeError, match="q_measured"):
        WriteEpisode(tmp_path, wrong)
    unstorable = MakeSyntheticEpisode(length=4, seed=0)
    unstorable.metrics = {"pose": object()}
    with pytest.raises(ValueError, match="metrics cannot be stored"):
        WriteEpisode(tmp_path, unstorable)
    assert os.listdir(tmp_path) == []


def test_corrupted_files_are_refused_with_their_name(tmp_path, episode):
    good = WriteEpisode(tmp_path, episode)
    data = good.read_bytes()
    truncated = EpisodePath(tmp_path, 1)
    truncated.write_bytes(data[: len(data) // 2])
    garbage = EpisodePath(tmp_path, 2)
    garbage.write_bytes(np.random.default_rng(0).bytes(4096))
    # Damaged bytes inside the image data (HDF5 header intact): gzip fails on read.
    flipped = EpisodePath(tmp_path, 3)
    damaged = bytearray(data)
    for offset in range(len(data) // 3, 2 * len(data) // 3, 97):
        damaged[offset] ^= 0xFF
    flipped.write_bytes(bytes(damaged))
    for path in (truncated, garbage, flipped):
        with pytest.raises(EpisodeError) as error:
            LoadEpisode(path)
        assert path.name in str(error.value)
    # The listing names a file it cannot open, or skips it when asked to.
    with pytest.raises(EpisodeError, match="episode_00000[12].h5"):
        ListEpisodes(tmp_path)
    assert good in ListEpisodes(tmp_path, strict=False)
    index = RebuildIndex(tmp_path)
    assert {e["file"] for e in index["invalid"]} >= {truncated.name, garbage.name}


def test_incomplete_or_inconsistent_files_are_refused(tmp_path, episode):
    path = WriteEpisode(tmp_path, episode)
    with h5py.File(path, "r+") as f:
        f.attrs["complete"] = False
    with pytest.raises(EpisodeError, match="not marked complete"):
        LoadEpisode(path)
    assert ListEpisodes(tmp_path, strict=False) == []
    path = WriteEpisode(tmp_path, episode)
    with h5py.File(path, "r+") as f:
        del f["wrench"]
        f["wrench"] = np.zeros((5, 4, 6), np.float32)
    with pytest.raises(EpisodeError, match="wrench has shape"):
        LoadEpisode(path)
    path = WriteEpisode(tmp_path, episode)
    with h5py.File(path, "r+") as f:
        f["q_measured"][3, 0] = np.inf
    with pytest.raises(EpisodeError, match="non-finite"):
        LoadEpisode(path)
    path = WriteEpisode(tmp_path, episode)
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = 99
    with pytest.raises(EpisodeError, match="format version 99"):
        LoadEpisode(path)


_WRITER = textwrap.dedent(
    """
    import sys
    from wbil.learning.episodes import WriteEpisode
    from wbil.learning.synthetic import MakeSyntheticEpisode

    episode = MakeSyntheticEpisode(length=int(sys.argv[2]), seed=int(sys.argv[3]))
    for _ in range(int(sys.argv[4])):
        WriteEpisode(sys.argv[1], episode)
    """
)


def _Writer(directory, length, seed, count):
    return subprocess.Popen([sys.executable, "-c", _WRITER, str(directory), str(length), str(seed), str(count)])


def test_writer_killed_mid_write_leaves_only_complete_episodes(tmp_path):
    for attempt in range(2):
        writer = _Writer(tmp_path, 60, attempt, 1000)
        deadline = time.monotonic() + 60.0
        # Kill it while it is writing a file, once it has finished a few.
        writing = False
        while time.monotonic() < deadline and not writing:
            names = os.listdir(tmp_path)
            finished = [n for n in names if n.startswith("episode_")]
            writing = len(finished) >= 3 * (attempt + 1) and any(n.endswith(".partial") for n in names)
            time.sleep(0.001)
        writer.send_signal(signal.SIGKILL)
        writer.wait()
        assert writing and writer.returncode == -signal.SIGKILL
    # What the killed writers left: partial files and claims, hidden from the listing.
    leftovers = [n for n in os.listdir(tmp_path) if n.endswith((".partial", ".claim"))]
    assert leftovers
    listed = ListEpisodes(tmp_path, successful_only=False)
    assert len(listed) >= 6
    for path in listed:
        assert len(LoadEpisode(path)) == 60
    assert not any(p.name.endswith(".partial") for p in listed)
    # Writing goes on past any number a killed writer left claimed.
    new = WriteEpisode(tmp_path, MakeSyntheticEpisode(length=3, seed=0))
    assert LoadEpisode(new).episode_id > max(LoadEpisode(p).episode_id for p in listed)
    assert RebuildIndex(tmp_path)["num_episodes"] == len(listed) + 1


def test_concurrent_writers_get_distinct_numbers(tmp_path):
    writers = [_Writer(tmp_path, 4, seed, 6) for seed in range(3)]
    for writer in writers:
        assert writer.wait(timeout=120) == 0
    paths = ListEpisodes(tmp_path)
    assert len(paths) == 18
    assert sorted({LoadEpisode(p).metadata.seed for p in paths}) == [0, 1, 2]
    index = json.loads((tmp_path / INDEX_FILE).read_text())
    assert index["num_episodes"] == 18
    assert not [n for n in os.listdir(tmp_path) if n.endswith((".partial", ".claim"))]


def test_missing_directory(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere"):
        ListEpisodes(Path(tmp_path) / "nowhere")


def test_corrective_episodes_keep_the_executed_command(tmp_path, episode):
    """A corrective (DAgger) episode stores the executed command beside the label; a
    plain demonstration has none; a wrong shape is refused."""
    import dataclasses

    plain = LoadEpisode(WriteEpisode(tmp_path, episode))
    assert plain.q_executed is None and not plain.corrective
    executed = episode.q_command + 0.1
    corrective = dataclasses.replace(episode, q_executed=executed)
    loaded = LoadEpisode(WriteEpisode(tmp_path, corrective))
    assert loaded.corrective
    np.testing.assert_array_equal(loaded.q_executed, executed.astype(np.float32))
    np.testing.assert_array_equal(loaded.q_command, episode.q_command.astype(np.float32))
    with pytest.raises(EpisodeError, match="q_executed has shape"):
        WriteEpisode(tmp_path, dataclasses.replace(episode, q_executed=executed[:-1]))
    bad = dataclasses.replace(episode, q_executed=np.full_like(executed, np.nan))
    with pytest.raises(EpisodeError, match="q_executed holds non-finite"):
        WriteEpisode(tmp_path, bad)
