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


def RunBench(components: list[str] | None = None) -> dict:
    results = {}
    if components is None or "wbc" in components:
        results.update(BenchWholeBodyController())
    return results
