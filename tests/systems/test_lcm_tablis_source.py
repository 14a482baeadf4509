import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from lcm import LCM
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from wbil.systems.lcm_tablis_source import (
    DEVICE_LCM_URL,
    DecodeOperatorFeedback,
    LcmTablisSource,
    LcmTablisSourceParams,
    OperatorStateToLcm,
)
from wbil.systems.lcmtypes import (
    LCM_FILES,
    LCM_PACKAGE,
    LCMTYPES_DIR,
    OPERATOR_FEEDBACK_CHANNEL,
    OPERATOR_STATE_CHANNEL,
    FindLcmGen,
    GenerateLcmTypes,
)
from wbil.systems.lcmtypes.wbil_lcm import operator_feedback_t, operator_state_t
from wbil.systems.messages import END_EFFECTORS, OperatorFeedback, OperatorState
from wbil.systems.scripted_operator import OPERATOR_START


def _Sample(dx: float = 0.0, valid: bool = True) -> OperatorState:
    X_C = dict(OPERATOR_START)
    X_C["right_hand"] = RigidTransform(RollPitchYaw(0.1, -0.2, 0.3), OPERATOR_START["right_hand"].translation() + dx)
    buttons = (False, True, True) + (False,) * 7
    return OperatorState(X_C=X_C, triggers=(0.25, 0.75), buttons=buttons, valid=valid)


def _MakeSimulator(**params):
    lcm = LCM("memq://")
    dut = LcmTablisSource(LcmTablisSourceParams(**params), lcm=lcm)
    simulator = Simulator(dut)
    simulator.Initialize()
    return lcm, dut, simulator


def _Outputs(dut, simulator):
    context = simulator.get_context()
    return dut.GetOutputPort("operator_state").Eval(context), dut.GetOutputPort("source_status").Eval(context)


def _StripVersion(text: str) -> str:
    # The generator stamps its version in the header; the code below it is what matters.
    return "\n".join(line for line in text.splitlines() if not line.startswith("lcm-gen "))


def test_committed_lcm_types_match_lcm_gen(tmp_path):
    if FindLcmGen() is None:
        pytest.skip("lcm-gen is not installed")
    generated = GenerateLcmTypes(tmp_path)
    committed = LCMTYPES_DIR / LCM_PACKAGE
    names = sorted(p.name for p in generated.glob("*.py"))
    assert names == sorted(p.name for p in committed.glob("*.py"))
    assert len(names) == len(LCM_FILES) + 1
    for name in names:
        assert _StripVersion((committed / name).read_text()) == _StripVersion((generated / name).read_text()), (
            f"{committed / name} is out of date: run `python -m wbil.systems.lcmtypes`"
        )
    assert OPERATOR_STATE_CHANNEL == "WBIL_OPERATOR_STATE"
    assert OPERATOR_FEEDBACK_CHANNEL == "WBIL_OPERATOR_FEEDBACK"


def test_messages_over_memq_appear_on_operator_state():
    lcm, dut, simulator = _MakeSimulator()
    state, status = _Outputs(dut, simulator)
    assert not state.valid and status.received == 0
    assert set(state.X_C) == set(END_EFFECTORS)

    msg = OperatorStateToLcm(_Sample(dx=0.05), utime=1000)
    msg.quaternion[0] = [2.0 * v for v in msg.quaternion[0]]  # not unit length: normalized on receipt
    simulator.AdvanceTo(0.1)
    lcm.publish(OPERATOR_STATE_CHANNEL, msg.encode())
    simulator.AdvanceTo(0.125)
    state, status = _Outputs(dut, simulator)
    assert state.valid
    assert status.received == 1 and status.rejected == 0 and not status.stale
    # Stamped with the update that polled it: AdvanceTo(0.1) leaves the tick at 0.1 s to the next step.
    assert state.time == pytest.approx(0.1)
    assert status.last_receive_time == pytest.approx(0.1)
    expected = _Sample(dx=0.05).X_C["right_hand"]
    assert state.X_C["right_hand"].IsNearlyEqualTo(expected, 1e-12)
    np.testing.assert_allclose(state.X_C["left_foot"].translation(), OPERATOR_START["left_foot"].translation())
    assert state.triggers == pytest.approx((0.25, 0.75))
    assert state.buttons == (False, True, True) + (False,) * 7


def test_malformed_and_non_finite_messages_are_rejected_and_counted():
    lcm, dut, simulator = _MakeSimulator()
    lcm.publish(OPERATOR_STATE_CHANNEL, OperatorStateToLcm(_Sample(dx=0.02), utime=1).encode())
    simulator.AdvanceTo(0.02)
    good, _ = _Outputs(dut, simulator)
    assert good.valid

    nan_message = OperatorStateToLcm(_Sample(dx=0.1), utime=2)
    nan_message.position[1][2] = float("nan")
    zero_quaternion = OperatorStateToLcm(_Sample(dx=0.1), utime=3)
    zero_quaternion.quaternion[2] = [0.0, 0.0, 0.0, 0.0]
    good_bytes = OperatorStateToLcm(_Sample(dx=0.1), utime=4).encode()
    wrong_type = operator_feedback_t().encode()
    wrong_type += bytes(len(good_bytes) - len(wrong_type))  # right size, wrong fingerprint
    for payload in (
        b"\x00garbage bytes\xff" * 3,
        good_bytes[: len(good_bytes) // 2],
        wrong_type,
        nan_message.encode(),
        zero_quaternion.encode(),
    ):
        lcm.publish(OPERATOR_STATE_CHANNEL, payload)
    simulator.AdvanceTo(0.05)
    state, status = _Outputs(dut, simulator)
    assert status.received == 1 and status.rejected == 5
    assert "zero quaternion" in status.last_error
    assert state.valid
    assert state.X_C["right_hand"].IsNearlyEqualTo(good.X_C["right_hand"], 1e-12)
    assert state.time == good.time


def test_stale_stream_goes_invalid_and_recovers():
    lcm, dut, simulator = _MakeSimulator(stale_timeout=0.2)
    utime = 0

    def PublishUntil(t_end):
        nonlocal utime
        while simulator.get_context().get_time() < t_end - 1e-9:
            utime += 10_000
            lcm.publish(OPERATOR_STATE_CHANNEL, OperatorStateToLcm(_Sample(), utime).encode())
            simulator.AdvanceTo(simulator.get_context().get_time() + 0.01)

    PublishUntil(0.5)
    state, status = _Outputs(dut, simulator)
    assert state.valid and not status.stale and status.stale_events == 0
    last = status.last_receive_time
    simulator.AdvanceTo(last + 0.15)
    assert _Outputs(dut, simulator)[0].valid
    simulator.AdvanceTo(last + 0.25)
    state, status = _Outputs(dut, simulator)
    assert not state.valid and status.stale and status.stale_events == 1
    # Poses hold the last sample while invalid.
    assert state.X_C["right_hand"].IsNearlyEqualTo(_Sample().X_C["right_hand"], 1e-12)
    PublishUntil(simulator.get_context().get_time() + 0.05)
    state, status = _Outputs(dut, simulator)
    assert state.valid and not status.stale and status.stale_events == 1


def test_a_device_that_never_connects_reads_stale():
    _, dut, simulator = _MakeSimulator(stale_timeout=0.2)
    simulator.AdvanceTo(0.3)
    state, status = _Outputs(dut, simulator)
    assert not state.valid and status.stale and status.stale_events == 1 and status.received == 0


def test_out_of_order_messages_are_rejected_while_live_and_a_restarted_device_is_accepted():
    lcm, dut, simulator = _MakeSimulator()
    for utime, dx in ((2000, 0.01), (1000, 0.02)):
        lcm.publish(OPERATOR_STATE_CHANNEL, OperatorStateToLcm(_Sample(dx=dx), utime).encode())
    simulator.AdvanceTo(0.01)
    state, status = _Outputs(dut, simulator)
    assert status.received == 1 and status.rejected == 1 and "out of order" in status.last_error
    assert state.X_C["right_hand"].translation()[0] == pytest.approx(0.36)
    simulator.AdvanceTo(0.5)  # stale; the device restarts with its clock at zero
    lcm.publish(OPERATOR_STATE_CHANNEL, OperatorStateToLcm(_Sample(dx=0.03), 10).encode())
    simulator.AdvanceTo(0.52)
    state, status = _Outputs(dut, simulator)
    assert state.valid and status.received == 2
    assert state.X_C["right_hand"].translation()[0] == pytest.approx(0.38)


def test_device_valid_flag_passes_through():
    lcm, dut, simulator = _MakeSimulator()
    lcm.publish(OPERATOR_STATE_CHANNEL, OperatorStateToLcm(_Sample(valid=False), 1).encode())
    simulator.AdvanceTo(0.02)
    state, status = _Outputs(dut, simulator)
    assert not state.valid and status.received == 1 and not status.stale


def test_feedback_is_published_and_decodes():
    lcm, dut, simulator = _MakeSimulator(feedback_period=0.02)
    received = []
    lcm.subscribe(OPERATOR_FEEDBACK_CHANNEL, lambda channel, data: received.append(data))
    wrenches = {name: np.arange(6.0) + 10 * i for i, name in enumerate(END_EFFECTORS)}
    wrenches["left_foot"] = np.full(6, np.nan)
    feedback = OperatorFeedback(wrenches=wrenches, gain=0.5)
    dut.GetInputPort("feedback").FixValue(simulator.get_mutable_context(), feedback)
    simulator.AdvanceTo(0.1)
    while lcm.handle_timeout(0) > 0:
        pass
    assert 5 <= len(received) <= 6  # 50 Hz from t = 0
    decoded = DecodeOperatorFeedback(received[-1])
    assert decoded.gain == 0.5
    assert decoded.time == pytest.approx(0.1)
    for name in END_EFFECTORS[:3]:
        np.testing.assert_array_equal(decoded.wrenches[name], wrenches[name])
    np.testing.assert_array_equal(decoded.wrenches["left_foot"], np.zeros(6))  # never send NaN to a device


def test_no_feedback_is_published_while_the_port_is_unconnected():
    lcm, _, simulator = _MakeSimulator()
    received = []
    lcm.subscribe(OPERATOR_FEEDBACK_CHANNEL, lambda channel, data: received.append(data))
    simulator.AdvanceTo(0.05)
    while lcm.handle_timeout(0) > 0:
        pass
    assert received == []


_PUBLISHER = textwrap.dedent(
    """
    import sys, time
    import lcm
    from wbil.systems.lcmtypes.wbil_lcm import operator_state_t

    url, channel, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
    lc = lcm.LCM(url)
    print("ready", flush=True)
    start = time.monotonic()
    for i in range(count):
        msg = operator_state_t()
        msg.utime = i * 10_000
        msg.position = [[0.35 + 0.001 * i, -0.25, 1.0], [0.35, 0.25, 1.0], [0.0, -0.1, 0.0], [0.0, 0.1, 0.0]]
        msg.quaternion = [[1.0, 0.0, 0.0, 0.0]] * 4
        msg.triggers = [0.0, 1.0]
        msg.buttons = [False] * 10
        msg.valid = True
        lc.publish(channel, msg.encode())
        time.sleep(max(0.0, start + 0.01 * (i + 1) - time.monotonic()))
    """
)


def _MulticastWorks(url: str) -> str | None:
    """None if an LCM multicast message comes back to this process, else why not."""
    try:
        probe = LCM(url)
    except (RuntimeError, OSError) as error:
        return f"cannot open {url}: {error}"
    got = []
    probe.subscribe(f"WBIL_PROBE_{os.getpid()}", lambda channel, data: got.append(data))
    probe.publish(f"WBIL_PROBE_{os.getpid()}", b"probe")
    deadline = time.monotonic() + 1.0
    while not got and time.monotonic() < deadline:
        probe.handle_timeout(50)
    return None if got else f"multicast on {url} does not loop back on this host"


def test_messages_from_another_process_over_udpm(tmp_path):
    url = DEVICE_LCM_URL
    reason = _MulticastWorks(url)
    if reason is not None:
        pytest.skip(reason)
    channel = f"WBIL_TEST_OPERATOR_{os.getpid()}"
    dut = LcmTablisSource(LcmTablisSourceParams(lcm_url=url, state_channel=channel))
    simulator = Simulator(dut)
    simulator.set_target_realtime_rate(1.0)
    simulator.Initialize()
    script = tmp_path / "publisher.py"
    script.write_text(_PUBLISHER)
    count = 150
    publisher = subprocess.Popen(
        [sys.executable, str(script), url, channel, str(count)], stdout=subprocess.PIPE, text=True
    )
    try:
        assert publisher.stdout.readline().strip() == "ready"
        deadline = time.monotonic() + 10.0
        while _Outputs(dut, simulator)[1].received < 50 and time.monotonic() < deadline:
            simulator.AdvanceTo(simulator.get_context().get_time() + 0.05)
        state, status = _Outputs(dut, simulator)
        assert status.received >= 50 and status.rejected == 0
        assert state.valid and not status.stale
        i = (state.X_C["right_hand"].translation()[0] - 0.35) / 0.001
        assert i == pytest.approx(round(i), abs=1e-6) and 0 <= round(i) < count
        assert state.triggers == (0.0, 1.0)
        assert publisher.wait(timeout=10) == 0
        simulator.AdvanceTo(simulator.get_context().get_time() + 0.4)
        state, status = _Outputs(dut, simulator)
        assert not state.valid and status.stale
        # Over UDP on one host nothing should be lost or reordered at 100 Hz, but allow a few.
        assert status.received >= count - 5
    finally:
        publisher.kill()
        publisher.wait()


def test_lcm_message_round_trip_keeps_rotations():
    R = RotationMatrix(RollPitchYaw(0.4, 0.2, -1.0))
    state = OperatorState(X_C={"left_hand": RigidTransform(R, [1.0, 2.0, 3.0])}, valid=True)
    msg = operator_state_t.decode(OperatorStateToLcm(state, utime=7).encode())
    assert msg.utime == 7 and msg.valid
    q = Quaternion(np.array(msg.quaternion[1]))
    np.testing.assert_allclose(RotationMatrix(q).matrix(), R.matrix(), atol=1e-12)
    assert list(msg.position[1]) == [1.0, 2.0, 3.0]
