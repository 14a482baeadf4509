"""OptPoseGenerator timings on a realistic target stream (p50 / p95, ms).

The stream is a box-lift approach at 10 Hz: from the reset pose the hands move 30 cm
forward and 40 cm down in 40 target sets, then rise 10 cm in 10 more while the box's
weight comes onto them (ramped to 80 N down on each hand). Each backend is warm started from its own last solution,
as in the running system:

- ``opg_sqp_tick``: one tick of the sqp backend (``sqp_iterations`` QPs, default one,
  plus a second-order correction when a step is refused), the time the system's
  update spends in ``Solve``;
- ``opg_nlp_solve``: one SNOPT solve of the full nonlinear program.

Run ``python -m wbil.diagrams.bench_opg`` for JSON.
"""

from __future__ import annotations

import json
import time

import numpy as np
from pydrake.math import RigidTransform
from wbil.systems.opt_pose_generator import OptPoseGenerator, OptPoseGeneratorParams
from wbil.systems.pose_tasks import Configuration

APPROACH = np.array([0.3, 0.0, -0.4])  # hands: forward, down (m)
LIFT = np.array([0.0, 0.0, 0.1])
BOX_WRENCHES = np.r_[0, 0, 0, 0, 0, -80.0, 0, 0, 0, 0, 0, -80.0]


def TargetStream(opg: OptPoseGenerator, approach_steps: int = 40, lift_steps: int = 10):
    """[(targets, hand_wrench_reference)] for the box-lift approach and lift."""
    stream = []
    for k in range(1, approach_steps + lift_steps + 1):
        offset = APPROACH * min(k, approach_steps) / approach_steps
        wrenches = None
        if k > approach_steps:
            # The box's weight comes onto the hands as they lift it (ramped over the lift).
            fraction = (k - approach_steps) / lift_steps
            offset = offset + LIFT * fraction
            wrenches = BOX_WRENCHES * fraction
        targets = opg.TargetsFromSolution()
        for hand in ("right_hand", "left_hand"):
            X = targets.X_W[hand]
            targets.X_W[hand] = RigidTransform(X.rotation(), X.translation() + offset)
        stream.append((targets, wrenches))
    return stream


def _Percentiles(prefix: str, samples_ms) -> dict:
    values = np.asarray(samples_ms, dtype=float)
    return {
        f"{prefix}_ms_p50": float(np.percentile(values, 50)),
        f"{prefix}_ms_p95": float(np.percentile(values, 95)),
        f"{prefix}_samples": int(values.size),
    }


def _RunStream(opg: OptPoseGenerator, stream) -> tuple[list[float], object]:
    # Warm-up: the first solve settles the initial posture (not a tick of the stream).
    solution = opg.Solve(opg.TargetsFromSolution(), warm_start=opg.InitialSolution(), iterations=50)
    times, postures = [], []
    for targets, wrenches in stream:
        solution = opg.Solve(targets, None, wrenches, solution)
        times.append(solution.solve_ms)
        postures.append(solution.q[: opg.model.num_body_joints])
    return times, solution, np.asarray(postures)


def BenchTorqueGradient(repeats: int = 50) -> dict:
    """The analytic static-torque gradient against forward differences of the plant's
    gravity generalized forces and contact Jacobians (39 evaluations)."""
    opg = OptPoseGenerator()
    x0 = opg.ToConfiguration(opg.InitialSolution())
    names = ("right_foot", "left_foot", "right_hand", "left_hand")
    w = np.tile(np.r_[0, 0, 0, 0, 0, 300.0], (4, 1))
    start = time.perf_counter()
    for _ in range(repeats):
        Configuration(opg.model, x0.q, names, w).GeneralizedForceJacobian()
    analytic = (time.perf_counter() - start) / repeats * 1e3
    x = Configuration(opg.model, x0.q, names, w)
    start = time.perf_counter()
    for _ in range(max(1, repeats // 10)):
        base = x.GeneralizedForce()
        np.column_stack([(x.Integrate(1e-6 * e).GeneralizedForce() - base) / 1e-6 for e in np.eye(opg.model.num_theta)])
    differences = (time.perf_counter() - start) / max(1, repeats // 10) * 1e3
    return {"torque_gradient_analytic_ms": analytic, "torque_gradient_fd_ms": differences}


def BenchOptPoseGenerator() -> dict:
    """Tick / solve time percentiles of both backends on the box-lift stream, with the
    final tracking errors (the sqp backend keeps up with one QP a tick)."""
    results = {}
    finals = {}
    for backend, prefix in (("sqp", "opg_sqp_tick"), ("nlp", "opg_nlp_solve")):
        opg = OptPoseGenerator(OptPoseGeneratorParams(backend=backend))
        stream = TargetStream(opg)
        times, solution, postures = _RunStream(opg, stream)
        results.update(_Percentiles(prefix, times))
        # Smoothness of the posture stream: the largest second difference of a joint (rad).
        results[f"{prefix}_max_joint_second_difference_rad"] = float(np.max(np.abs(np.diff(postures, 2, axis=0))))
        x = opg.ToConfiguration(solution)
        targets = stream[-1][0]
        finals[backend] = (opg.problem.Objective(x), solution)
        results[f"{prefix}_final_hand_error_mm"] = 1e3 * max(
            float(np.linalg.norm(x.Pose(h).translation() - targets.X_W[h].translation()))
            for h in ("right_hand", "left_hand")
        )
        results[f"{prefix}_failures"] = int(solution.failures)
        results[f"{prefix}_final_pelvis_z_m"] = float(solution.X_WPelvis.translation()[2])
    results["opg_final_objective_sqp"] = float(finals["sqp"][0])
    results["opg_final_objective_nlp"] = float(finals["nlp"][0])
    results.update(BenchTorqueGradient())
    return results


if __name__ == "__main__":
    print(json.dumps(BenchOptPoseGenerator(), indent=2))
