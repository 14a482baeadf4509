import re

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from wbil.systems.messages import END_EFFECTORS, OperatorState
from wbil.systems.replay_tablis_source import (
    OPERATOR_STREAM_FORMAT,
    LoadOperatorStream,
    OperatorStream,
    OperatorStreamError,
    OperatorStreamRecorder,
    ReplayTablisSource,
    SaveOperatorStream,
)
from wbil.systems.scripted_operator import OPERATOR_START, ReachAndStepScript, ScriptedOperator
from wbil.systems.tablis_source import TablisSource


def _AssertRotationsClose(R_a: RotationMatrix, R_b: RotationMatrix):
    np.testing.assert_allclose(R_a.matrix(), R_b.matrix(), atol=1e-12)


@pytest.fixture(scope="module")
def recorded():
    """ReachAndStepScript recorded at 100 Hz for 14 s."""
    builder = DiagramBuilder()
    scripted = builder.AddNamedSystem("operator", ScriptedOperator(ReachAndStepScript()))
    recorder = builder.AddNamedSystem("recorder", OperatorStreamRecorder(period=0.01))
    builder.Connect(scripted.GetOutputPort("operator_state"), recorder.GetInputPort("operator_state"))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(14.0)
    return scripted, recorder


def _Stream(n=3, valid=None) -> OperatorStream:
    t = np.arange(n, dtype=float)
    positions = np.zeros((n, 4, 3))
    positions[:, 0, 0] = t
    quaternions = np.tile([1.0, 0.0, 0.0, 0.0], (n, 4, 1))
    triggers = np.zeros((n, 2))
    triggers[:, 1] = t / max(n - 1, 1)
    buttons = np.zeros((n, 10), dtype=bool)
    buttons[1, 0] = True
    return OperatorStream(
        t=t,
        positions=positions,
        quaternions=quaternions,
        triggers=triggers,
        buttons=buttons,
        valid=np.ones(n, dtype=bool) if valid is None else np.asarray(valid),
    )


def test_recorder_samples_at_100_hz(recorded):
    _, recorder = recorded
    stream = recorder.Stream()
    assert len(stream) == 1401
    np.testing.assert_allclose(stream.t, np.arange(1401) * 0.01, atol=1e-9)
    assert stream.valid.all()


def test_replay_of_a_saved_stream_matches_the_scripted_operator(recorded, tmp_path):
    scripted, recorder = recorded
    path = recorder.Save(tmp_path / "reach_and_step.npz")
    assert path.exists() and not list(tmp_path.glob(".*tmp"))  # renamed into place, no leftovers
    dut = ReplayTablisSource(path)
    assert isinstance(dut, TablisSource)
    context = dut.CreateDefaultContext()
    worst = 0.0
    # Between samples: linear interpolation of the minimum-jerk motion (peak acceleration
    # ~0.3 m/s^2 -> error below a h^2 / 8 ~ 4 um).
    for t in np.arange(0.0, 14.0, 0.0137):
        context.SetTime(t)
        replayed = dut.GetOutputPort("operator_state").Eval(context)
        original = scripted.StateAt(t)
        assert replayed.valid and replayed.time == t
        for name in END_EFFECTORS:
            worst = max(worst, np.max(np.abs(replayed.X_C[name].translation() - original.X_C[name].translation())))
            _AssertRotationsClose(replayed.X_C[name].rotation(), original.X_C[name].rotation())
        assert replayed.triggers == pytest.approx(original.triggers, abs=1e-6)
    assert worst < 1e-5
    # After the end the last sample holds.
    context.SetTime(30.0)
    late = dut.GetOutputPort("operator_state").Eval(context)
    assert late.X_C["left_foot"].IsNearlyEqualTo(scripted.StateAt(14.0).X_C["left_foot"], 1e-12)
    status = dut.GetOutputPort("source_status").Eval(context)
    assert status.received == 1401 and not status.stale


def test_time_offset_delays_the_replay(recorded):
    scripted, recorder = recorded
    dut = ReplayTablisSource(recorder.Stream(), time_offset=2.0)
    context = dut.CreateDefaultContext()
    context.SetTime(1.0)
    before = dut.GetOutputPort("operator_state").Eval(context)
    assert before.X_C["right_hand"].IsNearlyEqualTo(OPERATOR_START["right_hand"], 1e-12)
    assert dut.GetOutputPort("source_status").Eval(context).received == 0
    context.SetTime(7.0)
    moved = dut.GetOutputPort("operator_state").Eval(context).X_C["right_hand"].translation()
    np.testing.assert_allclose(moved, scripted.StateAt(5.0).X_C["right_hand"].translation(), atol=1e-9)


def test_quaternions_are_slerped_and_buttons_held():
    stream = _Stream()
    R0, R1 = RotationMatrix(), RotationMatrix(RollPitchYaw(0.0, 0.0, 1.2))
    stream.quaternions[1, 1] = R1.ToQuaternion().wxyz()
    stream.quaternions[0, 1] = R0.ToQuaternion().wxyz()
    dut = ReplayTablisSource(stream)
    state = dut.StateAt(0.25)
    _AssertRotationsClose(state.X_C["left_hand"].rotation(), RotationMatrix(RollPitchYaw(0.0, 0.0, 0.3)))
    assert state.X_C["right_hand"].translation()[0] == pytest.approx(0.25)
    assert state.triggers[1] == pytest.approx(0.125)
    assert not state.buttons[0]  # zero-order hold of sample 0
    assert dut.StateAt(1.0).buttons[0] and dut.StateAt(1.99).buttons[0]
    # Slerp takes the short way even when the samples' quaternions have opposite signs.
    stream.quaternions[1, 1] *= -1
    flipped = ReplayTablisSource(stream).StateAt(0.25)
    _AssertRotationsClose(flipped.X_C["left_hand"].rotation(), state.X_C["left_hand"].rotation())


def test_invalid_samples_hold_instead_of_interpolating():
    dut = ReplayTablisSource(_Stream(valid=[True, False, True]))
    state = dut.StateAt(0.5)
    assert state.valid and state.X_C["right_hand"].translation()[0] == 0.0
    assert not dut.StateAt(1.5).valid


def test_stream_round_trip_and_format(tmp_path):
    path = SaveOperatorStream(_Stream(), tmp_path / "sub" / "stream.npz")
    with np.load(path) as data:
        assert str(data["format"]) == OPERATOR_STREAM_FORMAT
        assert tuple(data["end_effectors"]) == END_EFFECTORS
    loaded = LoadOperatorStream(path)
    for name in ("t", "positions", "quaternions", "triggers", "buttons", "valid"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(_Stream(), name))


def test_corrupt_truncated_and_incomplete_files_name_the_file(tmp_path):
    good = SaveOperatorStream(_Stream(), tmp_path / "good.npz").read_bytes()
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"this is not a zip file" * 10)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good[: len(good) // 2])
    for path in (garbage, truncated):
        with pytest.raises(OperatorStreamError, match=re.escape(str(path))):
            LoadOperatorStream(path)
    incomplete = tmp_path / "incomplete.npz"
    np.savez(incomplete, format=np.array(OPERATOR_STREAM_FORMAT), t=np.arange(3.0))
    with pytest.raises(OperatorStreamError, match=re.escape(str(incomplete)) + ".*missing 'positions'"):
        LoadOperatorStream(incomplete)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(OperatorStreamError, match=re.escape(f"{other}: format")):
        ReplayTablisSource(other)
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        LoadOperatorStream(tmp_path / "missing.npz")
    bad = _Stream()
    bad.t[2] = 0.5
    with pytest.raises(OperatorStreamError, match="increasing"):
        SaveOperatorStream(bad, tmp_path / "bad.npz")


def test_recorder_fills_missing_end_effectors_and_restarts_on_initialize():
    builder = DiagramBuilder()
    recorder = builder.AddSystem(OperatorStreamRecorder(period=0.1))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = recorder.GetMyContextFromRoot(simulator.get_mutable_context())
    state = OperatorState(X_C={"left_hand": RigidTransform([1.0, 2.0, 3.0])}, valid=True)
    recorder.GetInputPort("operator_state").FixValue(context, state)
    simulator.AdvanceTo(0.5)
    stream = recorder.Stream()
    assert len(stream) == 6
    np.testing.assert_allclose(stream.positions[-1, 1], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(stream.positions[-1, 0], OPERATOR_START["right_hand"].translation())
    simulator.get_mutable_context().SetTime(0.0)
    simulator.Initialize()
    assert recorder.num_samples() == 1
