"""A TABLIS-like device in another process drives the teleop diagram over LCM (udpm on
this host): the robot follows, feedback comes back, and a malformed message and a
stalled stream are handled without a fall."""

import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from wbil.diagrams.scenario import LoadScenario
from wbil.diagrams.teleop import MakeTeleopDiagram
from wbil.systems.lcm_tablis_source import DEVICE_LCM_URL, LcmTablisSource, LcmTablisSourceParams

_DEVICE = textwrap.dedent(
    """
    import sys, time
    import lcm
    from wbil.systems.lcmtypes.wbil_lcm import operator_feedback_t, operator_state_t
    from wbil.systems.scripted_operator import OPERATOR_START

    url, state_channel, feedback_channel = sys.argv[1:4]
    lc = lcm.LCM(url)
    feedback = []
    lc.subscribe(feedback_channel, lambda channel, data: feedback.append(operator_feedback_t.decode(data)))
    order = ("right_hand", "left_hand", "right_foot", "left_foot")
    print("ready", flush=True)
    start = time.monotonic()
    i = 0
    while True:
        t = time.monotonic() - start
        if t > 6.0:
            break
        if 3.0 < t < 4.2:  # the device stalls
            lc.handle_timeout(10)
            continue
        if i == 50:
            lc.publish(state_channel, b"not an operator_state_t")
        msg = operator_state_t()
        msg.utime = int(t * 1e6)
        dx = 0.08 * min(max((t - 0.5) / 1.5, 0.0), 1.0) / 0.96  # right hand 8 cm forward
        msg.position = [list(OPERATOR_START[n].translation()) for n in order]
        msg.position[0][0] += dx
        msg.quaternion = [[1.0, 0.0, 0.0, 0.0]] * 4
        msg.triggers = [0.0, 0.0]
        msg.buttons = [False] * 10
        msg.valid = True
        lc.publish(state_channel, msg.encode())
        i += 1
        lc.handle_timeout(10)
    forces = [m.wrench[0][5] for m in feedback]
    print(f"feedback {len(feedback)} {max(abs(f) for f in forces) if forces else 0.0}", flush=True)
    """
)


def _MulticastWorks(url):
    import lcm

    probe = lcm.LCM(url)
    got = []
    probe.subscribe(f"WBIL_PROBE_{os.getpid()}", lambda channel, data: got.append(data))
    probe.publish(f"WBIL_PROBE_{os.getpid()}", b"probe")
    deadline = time.monotonic() + 1.0
    while not got and time.monotonic() < deadline:
        probe.handle_timeout(50)
    return bool(got)


@pytest.mark.slow
def test_a_device_in_another_process_teleoperates_the_robot_over_udpm(tmp_path):
    if not _MulticastWorks(DEVICE_LCM_URL):
        pytest.skip(f"multicast on {DEVICE_LCM_URL} does not loop back on this host")
    suffix = os.getpid()
    params = LcmTablisSourceParams(
        lcm_url=DEVICE_LCM_URL, state_channel=f"WBIL_TEST_STATE_{suffix}", feedback_channel=f"WBIL_TEST_FB_{suffix}"
    )
    scenario = LoadScenario("trash_can")
    scenario.camera.enabled = False
    diagram, info = MakeTeleopDiagram(scenario, operator=LcmTablisSource(params), seed=0)
    simulator = Simulator(diagram)
    root = simulator.get_mutable_context()
    simulator.Initialize()
    script = tmp_path / "device.py"
    script.write_text(_DEVICE)
    device = subprocess.Popen(
        [sys.executable, str(script), DEVICE_LCM_URL, params.state_channel, params.feedback_channel],
        stdout=subprocess.PIPE,
        text=True,
    )
    tpg = diagram.GetSubsystemByName("target_pose_generator")
    source = diagram.GetSubsystemByName("operator")
    wbc = diagram.GetSubsystemByName("whole_body_controller")
    try:
        assert device.stdout.readline().strip() == "ready"
        start_target = None
        # Advance the simulation while the device streams (the sim may run slower than
        # real time; the source stamps messages with the simulation time they arrive).
        while device.poll() is None:
            simulator.AdvanceTo(root.get_time() + 0.05)
            targets = tpg.GetOutputPort("targets").Eval(tpg.GetMyContextFromRoot(root))
            if targets.valid and start_target is None:
                start_target = targets.X_W["right_hand"].translation().copy()
        line = device.stdout.readline().split()
        simulator.AdvanceTo(root.get_time() + 0.5)  # the stream has ended: stale, hold
        status = source.GetOutputPort("source_status").Eval(source.GetMyContextFromRoot(root))
    finally:
        device.kill()
        device.wait()
    assert status.rejected >= 1  # the malformed message
    assert status.stale_events >= 2 and status.stale  # the stall, and the end of the stream
    assert status.received > 200
    target = tpg.GetOutputPort("targets").Eval(tpg.GetMyContextFromRoot(root)).X_W["right_hand"].translation()
    np.testing.assert_allclose(target - start_target, [0.08, 0.0, 0.0], atol=0.01)
    assert not wbc.GetOutputPort("status").Eval(wbc.GetMyContextFromRoot(root)).fell
    # Feedback arrived at the device.
    assert line[0] == "feedback" and int(line[1]) > 50
