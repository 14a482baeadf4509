"""The pose-generation layer between an operator and the balance layer.

    operator_state -> TargetPoseGenerator (100 Hz) -> OptPoseGenerator (10 Hz)
      -> HighFreqPoseGenerator (30 Hz) -> q_command -> FootStepCommander (30 Hz)
      -> WholeBodyController (500 Hz) -> station
    FootStepCommander.contact_mode -> OptPoseGenerator (which feet carry wrenches)

Every system publishes from its state (a zero-order hold), so the loops through
the Foot Step Commander and through the measured robot state are not algebraic.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram, DiagramBuilder
from wbil.diagrams.scenario import Scenario
from wbil.diagrams.station import StationInfo
from wbil.models.jaxon import END_EFFECTOR_FRAMES
from wbil.systems.high_freq_pose_generator import HighFreqPoseGenerator, HighFreqPoseGeneratorParams
from wbil.systems.opt_pose_generator import OptPoseGenerator, OptPoseGeneratorParams
from wbil.systems.target_pose_generator import TargetPoseGenerator, TargetPoseGeneratorParams


@dataclass
class PoseGenerationSystems:
    target_pose_generator: TargetPoseGenerator
    opt_pose_generator: OptPoseGenerator
    high_freq_pose_generator: HighFreqPoseGenerator

    def ConnectBalance(self, builder: DiagramBuilder, foot_step_commander, whole_body_controller):
        """The balance layer's feedback into the pose generators: the Foot Step
        Commander's contact mode to the OPG, the WholeBodyController's pelvis reference
        to the HFPG (its arms are solved from where the base is being put)."""
        builder.Connect(
            foot_step_commander.GetOutputPort("contact_mode"), self.opt_pose_generator.GetInputPort("contact_mode")
        )
        builder.Connect(
            whole_body_controller.GetOutputPort("pelvis_reference"),
            self.high_freq_pose_generator.GetInputPort("pelvis_reference"),
        )


def AddPoseGeneration(
    builder: DiagramBuilder, station: Diagram, info: StationInfo, scenario: Scenario, operator_state_port, q_initial
) -> PoseGenerationSystems:
    """Adds TargetPoseGenerator, OptPoseGenerator and HighFreqPoseGenerator, fed by
    ``operator_state_port`` and the station's measured state. The caller connects
    ``high_freq_pose_generator``'s ``q_command`` to the balance layer and the balance
    layer back (PoseGenerationSystems.ConnectBalance)."""
    config = scenario.controller
    tpg = builder.AddNamedSystem(
        "target_pose_generator", TargetPoseGenerator(TargetPoseGeneratorParams(period=1.0 / config.target_rate_hz))
    )
    # The initial pelvis pose, as the station places the robot.
    floating = info.joints.floating_q
    wxyz = np.asarray(info.q_initial[floating.start : floating.start + 4])
    X_WPelvis = RigidTransform(
        Quaternion(wxyz / np.linalg.norm(wxyz)), info.q_initial[floating.start + 4 : floating.stop]
    )
    opg_params = OptPoseGeneratorParams(
        period=1.0 / config.opg_rate_hz, backend=config.opg_backend, nlp_solver=config.opg_nlp_solver
    )
    # The task's OPG settings (scenario controller.opg_*).
    if config.opg_com_weight is not None:
        opg_params.com_weight = float(config.opg_com_weight)
    if config.opg_root_orientation_weight is not None:
        opg_params.root_orientation_weight = float(config.opg_root_orientation_weight)
    opg_params.joint_limit_overrides = {
        **opg_params.joint_limit_overrides,
        **{name: [float(lo), float(hi)] for name, (lo, hi) in config.opg_joint_limits.items()},
    }
    opg = builder.AddNamedSystem("opt_pose_generator", OptPoseGenerator(opg_params, q_initial, X_WPelvis))
    hfpg = builder.AddNamedSystem(
        "high_freq_pose_generator",
        HighFreqPoseGenerator(
            HighFreqPoseGeneratorParams(period=1.0 / config.hfpg_rate_hz, arms_pelvis=config.hfpg_arms_pelvis),
            q_initial,
        ),
    )
    builder.Connect(operator_state_port, tpg.GetInputPort("operator_state"))
    builder.Connect(station.GetOutputPort("state"), tpg.GetInputPort("state"))
    builder.Connect(tpg.GetOutputPort("targets"), opg.GetInputPort("targets"))
    builder.Connect(tpg.GetOutputPort("targets"), hfpg.GetInputPort("targets"))
    builder.Connect(opg.GetOutputPort("pose_solution"), hfpg.GetInputPort("opg_solution"))
    return PoseGenerationSystems(tpg, opg, hfpg)


class PoseRecorder:
    """Hand tracking and pose-generator timing of a run, sampled by RunSimulation.

    Hand error: the distance between the TargetPoseGenerator's hand targets and the
    simulated robot's hand frames, from the latch on. Timing: each new OPG / HFPG
    solution's own solve time; failures as counted by the generators."""

    def __init__(self, diagram: Diagram, info: StationInfo):
        self._info = info
        self._tpg = diagram.GetSubsystemByName("target_pose_generator")
        self._opg = diagram.GetSubsystemByName("opt_pose_generator")
        self._hfpg = diagram.GetSubsystemByName("high_freq_pose_generator")
        plant = info.plant
        self._hands = {
            name: plant.GetFrameByName(END_EFFECTOR_FRAMES[name], info.robot) for name in ("right_hand", "left_hand")
        }
        self.errors = {name: [] for name in self._hands}
        # Each new solution's solve time, the last solution seen, by generator.
        self.solve_ms = {"opg": [], "hfpg": []}
        self._last = {"opg": None, "hfpg": None}
        self.status = {"opg": None, "hfpg": None}

    def Sample(self, root):
        plant_context = self._info.plant.GetMyContextFromRoot(root)
        targets = self._tpg.GetOutputPort("targets").Eval(self._tpg.GetMyContextFromRoot(root))
        if targets.valid:
            for name, frame in self._hands.items():
                p = frame.CalcPoseInWorld(plant_context).translation()
                self.errors[name].append(float(np.linalg.norm(p - targets.X_W[name].translation())))
        for key, system, port in (("opg", self._opg, "pose_solution"), ("hfpg", self._hfpg, "status")):
            solution = system.GetOutputPort(port).Eval(system.GetMyContextFromRoot(root))
            self.status[key] = solution
            stamp = (solution.time, solution.solve_ms)
            if solution.solve_ms > 0 and stamp != self._last[key]:
                self._last[key] = stamp
                self.solve_ms[key].append(solution.solve_ms)

    def Metrics(self) -> dict:
        def Rms(values):
            return float(np.sqrt(np.mean(np.square(values)))) if values else None

        def Percentile(values, q):
            return float(np.percentile(values, q)) if values else None

        opg, hfpg = self.status["opg"], self.status["hfpg"]
        return {
            "hand_error_rms_m": {name: Rms(values) for name, values in self.errors.items()},
            "hand_error_max_m": {name: (max(values) if values else None) for name, values in self.errors.items()},
            "opg_solve_ms_p50": Percentile(self.solve_ms["opg"], 50),
            "opg_solve_ms_p95": Percentile(self.solve_ms["opg"], 95),
            "opg_failures": int(opg.failures) if opg else 0,
            "opg_status": opg.status if opg else "",
            "hfpg_solve_ms_p50": Percentile(self.solve_ms["hfpg"], 50),
            "hfpg_solve_ms_p95": Percentile(self.solve_ms["hfpg"], 95),
            "hfpg_failures": int(hfpg.failures) if hfpg else 0,
        }
