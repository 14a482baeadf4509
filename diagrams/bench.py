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


def _StationAloneSecondsPerSecond(scenario, duration: float) -> float:
    """Wall seconds per simulated second of the station alone: the plant (and its sensors)
    stepped with constant inputs (PD to the initial posture, no feedforward), no camera."""
    import dataclasses
    import time

    from wbil.diagrams.station import InitialJointPositions, MakeStation

    scenario = dataclasses.replace(scenario, camera=dataclasses.replace(scenario.camera, enabled=False))
    station, info = MakeStation(scenario)
    context = station.CreateDefaultContext()
    q_desired = InitialJointPositions(info)  # the actuators are in wbil's joint order (RobotJoints)
    station.GetInputPort("desired_state").FixValue(context, np.concatenate([q_desired, np.zeros(len(q_desired))]))
    station.GetInputPort("actuation").FixValue(context, np.zeros(len(q_desired)))
    simulator = Simulator(station, context)
    simulator.AdvanceTo(0.1)  # warm-up
    start = time.perf_counter()
    simulator.AdvanceTo(0.1 + duration)
    return (time.perf_counter() - start) / duration


def _CameraRenderMs(scenario, renders: int = 30) -> list[float]:
    """Wall time (ms) of head-camera renders of the scenario's scene, the robot moving between them."""
    import time

    from wbil.diagrams.station import MakeStation

    station, info = MakeStation(scenario)
    context = station.CreateDefaultContext()
    camera = station.GetSubsystemByName("head_camera")
    camera_context = camera.GetMyContextFromRoot(context)
    port = camera.color_image_output_port()
    port.Eval(camera_context)  # the renderer's first-use set-up
    plant = info.plant
    plant_context = plant.GetMyContextFromRoot(context)
    q = plant.GetPositions(plant_context)
    joints = info.joints
    times = []
    for k in range(renders):
        # Every robot joint moves a little, so the poses differ between renders.
        plant.SetPositions(plant_context, joints.SetJointPositions(q, joints.JointPositions(q) + 1e-3 * (k + 1)))
        start = time.perf_counter()
        port.Eval(camera_context)
        times.append(1e3 * (time.perf_counter() - start))
    return times


def BenchRealTimeBudget(task: str = "trash_can", duration: float = 6.0, seed: int = 0) -> dict:
    """Where the wall time of a scripted teleoperation of ``task`` goes (seconds of wall time
    per simulated second; 1.0 is real time):

    - ``rtf_total``: 1 / the real-time factor of the whole teleop diagram (camera on);
    - ``rtf_station_alone``: the plant at its time step with its sensors, constant inputs, no camera;
    - ``rtf_camera``: the head camera's render time (p50) times its rate;
    - ``rtf_wbc`` / ``rtf_opg`` / ``rtf_hfpg``: each one's own measured step (p50, also
      reported as ``rtf_<name>_step_ms_p50``) times its rate;
    - ``rtf_rest``: the remainder (the other LeafSystems, the framework's event dispatch and
      the copies of abstract state, the metrics sampling).
    """
    from wbil.diagrams.teleop import RunTeleop

    scenario = LoadScenario(task)
    if not scenario.camera.enabled:
        raise ValueError(f"{task}: the real-time budget is measured with the camera on")
    config = scenario.controller
    run = RunTeleop(scenario, seed=seed, duration=duration)
    timing = run["timing_ms"]
    render_ms = float(np.percentile(_CameraRenderMs(scenario), 50))
    budget = {
        "rtf_task": scenario.name,
        "rtf_real_time_factor": run["real_time_factor"],
        "rtf_total": 1.0 / run["real_time_factor"],
        "rtf_station_alone": _StationAloneSecondsPerSecond(scenario, duration=2.0),
        "rtf_camera": render_ms * scenario.camera.rate_hz / 1e3,
        "rtf_camera_render_ms_p50": render_ms,
        "rtf_wbc": timing["wbc_p50"] * config.wbc_rate_hz / 1e3,
        "rtf_opg": timing["opg_p50"] * config.opg_rate_hz / 1e3,
        "rtf_hfpg": timing["hfpg_p50"] * config.hfpg_rate_hz / 1e3,
        "rtf_wbc_step_ms_p50": timing["wbc_p50"],
        "rtf_opg_step_ms_p50": timing["opg_p50"],
        "rtf_hfpg_step_ms_p50": timing["hfpg_p50"],
        "rtf_plant_time_step_s": scenario.plant.time_step,
    }
    parts = ("station_alone", "camera", "wbc", "opg", "hfpg")
    budget["rtf_rest"] = budget["rtf_total"] - sum(budget[f"rtf_{k}"] for k in parts)
    return budget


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
