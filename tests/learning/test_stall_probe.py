"""The stall probe: it finds a demonstration's stops and tells a policy that times the
next motion from one that copies it from its observations."""

import numpy as np
from wbil.learning.episodes import Episode
from wbil.learning.stall_probe import FindStops, ProbeStalls

PERIOD = 0.1


def _Command() -> np.ndarray:
    """(T, 2): joint 0 ramps up, stops, ramps on, stops, ramps back; joint 1 still. Each
    ramp starts at the value before it, so the stops are 1.1 s and 0.6 s still."""
    pieces = [np.linspace(0.0, 0.3, 10), np.full(10, 0.3), np.linspace(0.3, 0.6, 10), np.full(5, 0.6)]
    pieces.append(np.linspace(0.6, 0.0, 10))
    joint0 = np.concatenate(pieces)
    return np.stack([joint0, np.zeros_like(joint0)], axis=1)


def _Episode() -> Episode:
    q = _Command()
    count = len(q)
    image = np.zeros((count, 96, 128, 3), np.uint8)
    image[:, 0, 0, 0] = np.arange(count)  # each frame carries its index
    return Episode(
        time=np.arange(count) * PERIOD,
        image=image,
        wrench=np.zeros((count, 4, 6), np.float32),
        q_measured=q.astype(np.float32),
        q_command=q.astype(np.float32),
        contact_mode=np.zeros(count, np.int8),
        joint_names=("A", "B"),
        episode_id=7,
    )


class _Copycat:
    """Outputs the demonstration's next command for the frame it sees: it moves on only
    when the observations do (a network that copies the onset from its inputs)."""

    def __init__(self, q):
        self.q = q

    def Reset(self, command=None):
        pass

    def Step(self, image, wrenches, q_measured):
        return self.q[min(int(image[0, 0, 0]) + 1, len(self.q) - 1)]


class _Clock(_Copycat):
    """Outputs the demonstration's command by its own step count (a network that times it)."""

    def Reset(self, command=None):
        self.steps = 0

    def Step(self, image, wrenches, q_measured):
        self.steps += 1
        return self.q[min(self.steps, len(self.q) - 1)]


def test_find_stops_finds_the_still_runs_followed_by_motion():
    stops = FindStops(_Command(), PERIOD)
    # q[9] = ... = q[20] (steps 9..19 still) and q[29] = ... = q[35]; the end is no stop.
    assert [(s.start, s.end) for s in stops] == [(9, 20), (29, 35)]
    assert FindStops(_Command(), PERIOD, min_stop_s=0.7) == FindStops(_Command(), PERIOD)[:1]
    assert FindStops(np.zeros((20, 2)), PERIOD) == []


def test_the_probe_tells_a_timing_policy_from_a_copying_one():
    episode = _Episode()
    q = episode.q_command.astype(np.float64)
    copycat = ProbeStalls(_Copycat(q), [episode])
    assert copycat["stops"] == 2 and copycat["started"] == 0
    assert all(row["delay_s"] is None for row in copycat["per_stop"])
    clock = ProbeStalls(_Clock(q), [episode])
    assert clock["stops"] == 2 and clock["started"] == 2
    # It starts when the demonstration does: after the stop's length and the steps the
    # ramp needs to cover half its first 0.5 s.
    rows = clock["per_stop"]
    assert [row["stop_s"] for row in rows] == [1.1, 0.6]
    for row in rows:
        assert row["stop_s"] < row["delay_s"] <= row["stop_s"] + 0.5
        assert row["episode"] == 7 and row["joint"] == "A"
