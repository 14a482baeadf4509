"""`wbil bench`: per-component step times on realistic streams (p50 / p95, ms)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.analysis import Simulator
from wbil.diagrams.scenario import LoadScenario
from wbil.diagrams.simulate import MakeSimDiagram


def _Percentiles(prefix: str, samples_ms: list[float]) -> dict:
    values = np.asarray(samples_ms, dtype=float)
    return {
        f"{prefix}_ms_p50": float(np.percentile(values, 50)),
        f"{prefix}_ms_p95": float(np.percentile(values, 95)),
        f"{prefix}_samples": int(values.size),
    }


def BenchWholeBodyController(scenario_name: str = "squat", duration: float = 4.0) -> dict:
    """WholeBodyController tick times (its own wall-clock measurement of each 500 Hz
    update) while the squat script runs through the real controller and plant."""
    diagram, _ = MakeSimDiagram(LoadScenario(scenario_name))
    simulator = Simulator(diagram)
    root = simulator.get_context()
    wbc = diagram.GetSubsystemByName("whole_body_controller")
    context = wbc.GetMyContextFromRoot(root)
    status_port = wbc.GetOutputPort("status")
    samples = []
    last = [None]

    def Monitor(_root):
        status = status_port.Eval(context)
        if status is not last[0]:
            last[0] = status
            samples.append(status.step_ms)
        from pydrake.systems.framework import EventStatus

        return EventStatus.Succeeded()

    simulator.set_monitor(Monitor)
    simulator.AdvanceTo(duration)
    return _Percentiles("wbc_step", samples[10:])  # skip the first ticks (warm-up)


def BenchLearnedPolicy(run_dir: str | None = None, steps: int = 200) -> dict:
    """LearnedPolicy step times (ms): image encoding, one PB-LSTM step, online PB update
    (a freshly initialized model of the training configuration when ``run_dir`` is None)."""
    from wbil.systems.learned_policy import BenchPolicyStep

    times = np.asarray(BenchPolicyStep(run_dir, steps=steps))
    return {
        "policy_step_ms_p50": float(np.percentile(times, 50)),
        "policy_step_ms_p95": float(np.percentile(times, 95)),
    }


def RunBench(push: bool = False) -> dict:
    """The benchmark figures; with ``push``, also the largest survived pushes (slow)."""
    from wbil.diagrams.bench_hfpg import BenchHighFreqPoseGenerator
    from wbil.diagrams.bench_opg import BenchOptPoseGenerator

    results = BenchWholeBodyController()
    results.update(BenchHighFreqPoseGenerator())
    results.update(BenchOptPoseGenerator())
    results.update(BenchLearnedPolicy())
    if push:
        for direction in ("front", "back", "side"):
            results[f"push_{direction}_max_Ns"] = LargestSurvivedPush(direction)
    return results


PUSH_DIRECTIONS = {"front": (1.0, 0.0), "back": (-1.0, 0.0), "side": (0.0, 1.0)}


def SurvivesPush(impulse: float, direction: str, duration: float = 0.1, settle: float = 2.5) -> bool:
    """Whether the WholeBodyController keeps the robot up after an impulse (N s) at the
    pelvis, delivered as a constant force over ``duration`` seconds after 1 s of standing.
    ``front`` pushes from behind (toward +x), ``side`` toward +y."""
    from wbil.diagrams.scenario import PushConfig
    from wbil.diagrams.simulate import RunSimulation

    scenario = LoadScenario("push")
    dx, dy = PUSH_DIRECTIONS[direction]
    force = impulse / duration
    scenario.pushes = [PushConfig(start_s=1.0, duration_s=duration, force=[dx * force, dy * force, 0.0])]
    result = RunSimulation(scenario, duration=1.0 + duration + settle)
    return not result["fell"]


def LargestSurvivedPush(direction: str, low: float = 10.0, high: float = 100.0, tolerance: float = 1.0) -> float:
    """Bisection for the largest survived impulse (N s) in [low, high]."""
    if not SurvivesPush(low, direction):
        return 0.0
    if SurvivesPush(high, direction):
        return high
    while high - low > tolerance:
        middle = 0.5 * (low + high)
        if SurvivesPush(middle, direction):
            low = middle
        else:
            high = middle
    return low
