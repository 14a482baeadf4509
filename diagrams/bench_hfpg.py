"""HFPG solve times on a realistic stream of hand targets (``python -m wbil.diagrams.bench_hfpg``).

The stream: both hands move smoothly (minimum jerk, 2.5 s) from the reset pose
30 cm forward and 40 cm down, 5 cm outward and rotated (pitch 0.3 rad, yaw 0.2
rad), with a 3 cm sideways sway on top, sampled at the HFPG's 30 Hz for 3 s.

The HFPG corrects the OPG's posture, so the bench needs OPG solutions that lag
the targets as the real ones do. A stand-in whole-body IK plays the OPG (feet
held, pelvis kept upright over the feet, hands to the targets, posture near the
reset pose) at 10 Hz, each solution published one OPG period after the targets
it was solved for. The stand-in runs before the timing starts; only the HFPG's
own ``status.solve_ms`` (IK set-up and SNOPT solve) is measured, with the HFPG
run as a system through its periodic update. ``--no-keep-out`` runs the same stream
with the arms' keep-out off; ``hfpg_keep_out_solves`` counts the ticks that needed the
second, constrained solve (the HFPG's module doc).
"""

from __future__ import annotations

import json
import math

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import SnoptSolver, SolverOptions
from pydrake.systems.analysis import Simulator
from wbil.models.jaxon import END_EFFECTOR_FRAMES, PELVIS_BODY, MakeControllerPlant, RobotJoints
from wbil.systems.high_freq_pose_generator import HEAD_BODY, HighFreqPoseGenerator, HighFreqPoseGeneratorParams
from wbil.systems.messages import END_EFFECTORS, EndEffectorTargets, PoseSolution

HFPG_RATE = 30.0
OPG_RATE = 10.0


def _MinimumJerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


class _OpgStandIn:
    """A whole-body IK that plays the OPG for the bench (not the OPG: no statics or torques)."""

    def __init__(self):
        self.plant, self.model = MakeControllerPlant()
        self.joints = RobotJoints(self.plant, self.model)
        self.context = self.plant.CreateDefaultContext()
        self.q_reset = self.joints.ResetPositions()
        self.plant.SetPositions(self.context, self.q_reset)
        self.frames = {n: self.plant.GetFrameByName(END_EFFECTOR_FRAMES[n], self.model) for n in END_EFFECTORS}
        self.pelvis = self.plant.GetBodyByName(PELVIS_BODY, self.model).body_frame()
        self.start = {n: f.CalcPoseInWorld(self.context) for n, f in self.frames.items()}
        head = self.plant.GetBodyByName(HEAD_BODY, self.model).body_frame()
        self.R_WHead = head.CalcPoseInWorld(self.context).rotation()
        self.q = self.q_reset.copy()
        self.solver = SnoptSolver()

    def Solve(self, targets: EndEffectorTargets) -> PoseSolution:
        plant, W = self.plant, self.plant.world_frame()
        ik = InverseKinematics(plant, plant.CreateDefaultContext(), with_joint_limits=True)
        q, prog = ik.q(), ik.get_mutable_prog()
        for foot in ("right_foot", "left_foot"):
            X = targets.X_W[foot]
            ik.AddPositionConstraint(self.frames[foot], np.zeros(3), W, X.translation(), X.translation())
            ik.AddOrientationConstraint(W, X.rotation(), self.frames[foot], RotationMatrix(), 0.0)
        for hand in ("right_hand", "left_hand"):
            X = targets.X_W[hand]
            ik.AddPositionCost(W, X.translation(), self.frames[hand], np.zeros(3), 100.0 * np.eye(3))
            ik.AddOrientationCost(W, X.rotation(), self.frames[hand], RotationMatrix(), 10.0)
        ik.AddOrientationCost(W, targets.R_WRoot, self.pelvis, RotationMatrix(), 10.0)
        feet_mid = 0.5 * (targets.X_W["right_foot"].translation() + targets.X_W["left_foot"].translation())
        ik.AddPositionCost(W, feet_mid, self.pelvis, np.zeros(3), np.diag([30.0, 30.0, 0.0]))
        fingers = self.joints.q_index[self.joints.num_body_joints :]
        prog.AddBoundingBoxConstraint(self.q_reset[fingers], self.q_reset[fingers], q[fingers])
        body = self.joints.q_index[: self.joints.num_body_joints]
        prog.AddQuadraticErrorCost(0.01 * np.eye(len(body)), self.q_reset[body], q[body])
        options = SolverOptions()
        options.SetOption(SnoptSolver.id(), "Major optimality tolerance", 1e-6)
        result = self.solver.Solve(prog, self.q, options)
        success = bool(result.is_success())
        if success:
            self.q = result.GetSolution(q)
            self.q[:4] /= np.linalg.norm(self.q[:4])
        self.plant.SetPositions(self.context, self.q)
        # Like the OPG, a failed tick holds the last good posture and says so.
        return PoseSolution(
            q=self.joints.JointPositions(self.q),
            X_WPelvis=self.pelvis.CalcPoseInWorld(self.context),
            success=success,
            held=not success,
            status="stand-in OPG" if success else "stand-in OPG: failed, last posture held",
        )


def HandTargetStream(start: dict[str, RigidTransform], R_WHead: RotationMatrix, count: int = 90, rate=HFPG_RATE):
    """The bench's targets (module doc), one EndEffectorTargets per HFPG tick."""
    stream = []
    for k in range(count):
        t = k / rate
        s = _MinimumJerk(t / 2.5)
        X_W = dict(start)
        for hand, side in (("right_hand", -1.0), ("left_hand", 1.0)):
            X0 = start[hand]
            dp = s * np.array([0.30, side * 0.05, -0.40]) + np.array([0.0, 0.03 * math.sin(2.0 * t), 0.0])
            R = RotationMatrix(RollPitchYaw(0.0, 0.3 * s, -side * 0.2 * s)) @ X0.rotation()
            X_W[hand] = RigidTransform(R, X0.translation() + dp)
        stream.append(EndEffectorTargets(X_W=X_W, R_WHead=R_WHead, valid=True, epoch=1, time=t))
    return stream


def BenchHighFreqPoseGenerator(count: int = 90, params: HighFreqPoseGeneratorParams | None = None) -> dict:
    """HFPG solve times (p50 / p95, ms) and hand errors on the module doc's stream
    (``params``: the HFPG's, default its defaults)."""
    opg = _OpgStandIn()
    stream = HandTargetStream(opg.start, opg.R_WHead, count)
    per_opg = int(round(HFPG_RATE / OPG_RATE))
    # OPG solutions for the targets at each OPG tick; the HFPG at tick k sees the
    # solution of OPG tick (k // per_opg) - 1: one OPG period of latency.
    opg_solutions = [opg.Solve(stream[k]) for k in range(0, count, per_opg)]
    initial = PoseSolution(q=opg.joints.JointPositions(opg.q_reset), X_WPelvis=RigidTransform([0, 0, 1.0185]))
    initial.success = True

    dut = HighFreqPoseGenerator(params)
    context = dut.CreateDefaultContext()
    simulator = Simulator(dut, context)
    targets_port, opg_port = dut.GetInputPort("targets"), dut.GetInputPort("opg_solution")
    status_port, q_port = dut.GetOutputPort("status"), dut.GetOutputPort("q_command")
    period = dut.params.period
    samples, errors, opg_errors, angle_errors, held, keep_out = [], [], [], [], 0, 0
    for k in range(count):
        j = k // per_opg - 1
        opg_solution = opg_solutions[j] if j >= 0 else initial
        targets_port.FixValue(context, stream[k])
        opg_port.FixValue(context, opg_solution)
        if k == 0:
            simulator.Initialize()  # the initialization event also solves
        simulator.AdvanceTo((k + 0.5) * period)  # the periodic update at k * period
        status = status_port.Eval(context)
        if status.solve_ms > 0.0:  # a tick that ran the IK
            samples.append(status.solve_ms)
        held += int(status.held)
        keep_out += int("keep-out constraint solved" in status.status)
        X_PW = opg_solution.X_WPelvis.inverse()
        for q, out in ((q_port.Eval(context), errors), (opg_solution.q, opg_errors)):
            for X, hand in zip(dut.HandPoses(q[dut.upper_body_indices]), ("right_hand", "left_hand"), strict=True):
                X_PT = X_PW @ stream[k].X_W[hand]
                out.append(np.linalg.norm(X.translation() - X_PT.translation()))
                if out is errors:
                    angle_errors.append((X_PT.rotation().inverse() @ X.rotation()).ToAngleAxis().angle())
    values = np.asarray(samples[3:])  # skip the first ticks (warm-up of the solver's memory)
    return {
        "hfpg_solve_ms_p50": float(np.percentile(values, 50)),
        "hfpg_solve_ms_p95": float(np.percentile(values, 95)),
        "hfpg_solve_ms_max": float(np.max(values)),
        "hfpg_solve_samples": int(values.size),
        "hfpg_held": int(held),
        # Ticks whose posture without the keep-out entered its margin (a second solve ran).
        "hfpg_keep_out_solves": int(keep_out),
        "hfpg_hand_error_mm_p50": float(1e3 * np.percentile(errors, 50)),
        "hfpg_hand_error_mm_max": float(1e3 * np.max(errors)),
        "hfpg_hand_angle_error_deg_max": float(np.degrees(np.max(angle_errors))),
        # The hands' error had the lagging OPG posture been sent as it is (no HFPG).
        "opg_posture_hand_error_mm_p50": float(1e3 * np.percentile(opg_errors, 50)),
        "opg_posture_hand_error_mm_max": float(1e3 * np.max(opg_errors)),
    }


if __name__ == "__main__":
    import sys

    # --no-keep-out: the same stream without the arms' keep-out, for comparison.
    off = "--no-keep-out" in sys.argv[1:]
    print(
        json.dumps(
            BenchHighFreqPoseGenerator(params=HighFreqPoseGeneratorParams(keep_out_arm_bodies=()) if off else None),
            indent=2,
        )
    )
