"""Keeping the ensemble's networks that aim best (learning/member_selection.py): a spoiled
network is dropped, the run keeps the chosen ones, bad requests are refused, and Train
and wbil train select when asked."""

import json

import pytest
import torch
from wbil.learning import member_selection
from wbil.learning.checkpoint import LoadRun, MakeUntrainedRun
from wbil.learning.config import TrainConfig
from wbil.learning.episodes import WriteEpisode
from wbil.learning.member_selection import RunWithMembers, SelectMembers
from wbil.learning.synthetic import MakeSyntheticEpisode
from wbil.learning.train import LoadTrainingEpisodes


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """Six synthetic box demonstrations on six seeded layouts, loaded as training loads them."""
    data = tmp_path_factory.mktemp("demos")
    for seed in range(6):
        # Long enough that the synthetic reach has begun at the aim probe's reference step.
        episode = MakeSyntheticEpisode(length=40, seed=seed)
        episode.metadata.scenario = "box_lift"  # its layouts (the synthetic scenario has none)
        WriteEpisode(data, episode)
    episodes, _ = LoadTrainingEpisodes(data, TrainConfig())
    return data, episodes


def _SmallConfig(**overrides) -> TrainConfig:
    """Three small PB-LSTMs on a one-epoch autoencoder, two processes at a time, no figures."""
    from wbil.learning.models import PBLSTMConfig

    return TrainConfig(
        **{
            "pblstm": PBLSTMConfig(input_widths=[32] * 4, lstm_hidden=32, output_widths=[32] * 3),
            "autoencoder_epochs": 1,
            "autoencoder_frames_per_epoch": 0,
            "ensemble": 3,
            "num_threads": 2,
            "figures": False,
            **overrides,
        }
    )


@pytest.fixture(scope="module")
def trained(tmp_path_factory, demos):
    """A run of three small PB-LSTMs trained on the demonstrations (none dropped)."""
    from wbil.learning.train import Train

    out = tmp_path_factory.mktemp("run")
    Train(demos[0], out, _SmallConfig(epochs=150, batch=6, seq_length=20), progress=False)
    return out


def _Spoiled(run, member: int, gain: float = 30.0):
    """``run`` with network ``member``'s command outputs ``gain`` times too large: whatever
    it sees sends its (and the ensemble's) command far off, and its free run with them."""
    networks = [run.pblstm, *run.extra_pblstms]
    command_dim = networks[member].config.command_dim
    with torch.no_grad():
        networks[member].output_layers[-1].weight[-command_dim:] *= gain
    return run


def test_run_with_members_keeps_the_chosen_networks_in_their_order(tmp_path):
    run = LoadRun(MakeUntrainedRun(tmp_path, ensemble=3))
    networks = [run.pblstm, *run.extra_pblstms]
    kept = RunWithMembers(run, [2, 0])
    assert kept.pblstm is networks[2] and kept.extra_pblstms == [networks[0]]
    assert kept.autoencoder is run.autoencoder and len(run.extra_pblstms) == 2  # the run itself unchanged
    for bad in ([], [0, 0], [3], [-1]):
        with pytest.raises(ValueError, match="distinct indices of the run's 3 networks"):
            RunWithMembers(run, bad)


def test_select_members_drops_the_network_that_spoils_the_free_run(demos, trained):
    _, episodes = demos
    run = _Spoiled(LoadRun(trained), member=1)
    selection = SelectMembers(run, episodes, keep=2)
    # Every pair scored, best first; the pair without the spoiled network wins, by far.
    assert [row["members"] for row in selection["subsets"]][0] == [0, 2] == selection["kept"]
    assert sorted(map(tuple, (row["members"] for row in selection["subsets"]))) == [(0, 1), (0, 2), (1, 2)]
    errors = [row["aim_error_cm"] for row in selection["subsets"]]
    assert errors == sorted(errors) and errors[0] == selection["aim_error_cm"]
    assert 2 * errors[0] < errors[1]
    # All three networks aim worse than the best pair: the spoiled one is in the mean.
    assert selection["all_aim_error_cm"] > 1.5 * selection["aim_error_cm"]
    assert selection["seconds"] > 0
    # Keeping all: the one subset is the whole ensemble.
    everyone = SelectMembers(run, episodes, keep=3)
    assert everyone["kept"] == [0, 1, 2] and everyone["aim_error_cm"] == everyone["all_aim_error_cm"]


def test_select_members_refuses_what_it_cannot_do(tmp_path, demos, monkeypatch):
    _, episodes = demos
    run = LoadRun(MakeUntrainedRun(tmp_path, num_demos=len(episodes), ensemble=3))
    for keep in (0, 4):
        with pytest.raises(ValueError, match=r"select_members .* within \[1, 3\]"):
            SelectMembers(run, episodes, keep=keep)
    monkeypatch.setattr(member_selection, "MAX_SUBSETS", 2)
    with pytest.raises(ValueError, match="3 subsets, more than 2"):
        SelectMembers(run, episodes, keep=2)


def test_train_keeps_the_selected_members_and_says_which(tmp_path, demos):
    from wbil.learning.train import Train

    data, _ = demos
    config = _SmallConfig(epochs=3, batch=4, seq_length=10, seed=5, select_members=2)
    summary = Train(data, tmp_path / "run", config, progress=False)
    selection = summary["pblstm"]["member_selection"]
    assert selection["trained"] == 3 and len(selection["subsets"]) == 3
    assert len(selection["kept"]) == 2 and selection["kept_seeds"] == [5 + k for k in selection["kept"]]
    assert summary["pblstm"]["ensemble"] == 2 and len(summary["pblstm"]["member_epochs"]) == 2
    assert summary["timings"]["selection_s"] > 0
    run = LoadRun(tmp_path / "run")
    assert 1 + len(run.extra_pblstms) == 2
    # The kept networks are the selection's: its score is the saved run's own free run.
    again = SelectMembers(run, LoadTrainingEpisodes(data, TrainConfig())[0], keep=2)
    assert again["aim_error_cm"] == pytest.approx(selection["aim_error_cm"], abs=1e-3)
    assert (
        json.loads((tmp_path / "run" / "train_summary.json").read_text())["pblstm"]["member_selection"]["kept"]
        == (selection["kept"])
    )
    with pytest.raises(ValueError, match=r"select_members 4 must be within \[0, 3\]"):
        Train(data, tmp_path / "bad", TrainConfig(ensemble=3, select_members=4), progress=False)
