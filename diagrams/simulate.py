"""`wbil sim`: the station driven by the standing controller, with run metrics."""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from wbil.diagrams.scenario import Scenario
from wbil.diagrams.station import InitialJointPositions, MakeStation, StationInfo
from wbil.models.jaxon import FOOT_BODIES
from wbil.systems.scheduled_push import ScheduledPush
from wbil.systems.standing_controller import StandingController, StandingControllerParams

# A fall: the pelvis below this height (m), or a robot link other than a sole on the ground.
FALL_PELVIS_HEIGHT = 0.55
MONITOR_PERIOD = 0.01


def MakeSimDiagram(
    scenario: Scenario, meshcat: Meshcat | None = None, seed: int | None = None
) -> tuple[Diagram, StationInfo]:
    """Station + StandingController (+ scheduled pushes), named "sim"."""
    builder = DiagramBuilder()
    station, info = MakeStation(scenario, meshcat=meshcat, seed=seed)
    builder.AddNamedSystem("station", station)
    params = StandingControllerParams(period=1.0 / scenario.controller.rate_hz)
    controller = builder.AddNamedSystem("standing_controller", StandingController(InitialJointPositions(info), params))
    builder.Connect(station.GetOutputPort("state"), controller.GetInputPort("state"))
    builder.Connect(controller.GetOutputPort("desired_state"), station.GetInputPort("desired_state"))
    builder.Connect(controller.GetOutputPort("actuation"), station.GetInputPort("actuation"))
    if scenario.pushes:
        pushes = [(p.start_s, p.duration_s, p.force) for p in scenario.pushes]
        push = builder.AddNamedSystem("push", ScheduledPush(info.joints.pelvis.index(), pushes))
        builder.Connect(push.get_output_port(), station.GetInputPort("applied_spatial_force"))
    diagram = builder.Build()
    diagram.set_name("sim")
    return diagram, info


@dataclass
class FallMonitor:
    """Detects a fall from the simulation state: pelvis too low or a non-sole link on the ground."""

    info: StationInfo

    def __post_init__(self):
        plant, robot = self.info.plant, self.info.robot
        self._feet = {plant.GetBodyByName(name, robot).index() for name in FOOT_BODIES.values()}
        self._robot_bodies = set(plant.GetBodyIndices(robot))
        self._world = plant.world_body().index()

    def GroundContacts(self, contact_results) -> list[str]:
        """Names of robot bodies other than the soles that touch the ground."""
        plant = self.info.plant
        names = []
        for i in range(contact_results.num_point_pair_contacts()):
            pair = contact_results.point_pair_contact_info(i)
            a, b = pair.bodyA_index(), pair.bodyB_index()
            for body, other in ((a, b), (b, a)):
                if other == self._world and body in self._robot_bodies and body not in self._feet:
                    names.append(plant.get_body(body).name())
        return names

    def Fell(self, pelvis_height: float, contact_results) -> bool:
        return pelvis_height < FALL_PELVIS_HEIGHT or bool(self.GroundContacts(contact_results))


def RunSimulation(
    scenario: Scenario,
    duration: float | None = None,
    meshcat: Meshcat | None = None,
    html_path: str | None = None,
    seed: int | None = None,
    progress: bool = False,
) -> dict:
    """Simulates the scenario and returns its metrics (JSON-ready)."""
    duration = scenario.duration_s if duration is None else float(duration)
    diagram, info = MakeSimDiagram(scenario, meshcat=meshcat, seed=seed)
    plant = info.plant
    context = diagram.CreateDefaultContext()
    station = diagram.GetSubsystemByName("station")
    station_context = station.GetMyContextFromRoot(context)
    plant_context = plant.GetMyContextFromRoot(context)
    monitor = FallMonitor(info)
    simulator = Simulator(diagram, context)
    simulator.Initialize()
    if meshcat is not None and html_path:
        meshcat.StartRecording(set_visualizations_while_recording=True)

    pelvis = info.joints.pelvis
    p_start = plant.EvalBodyPoseInWorld(plant_context, pelvis).translation().copy()
    heights = [p_start[2]]
    fell, fall_time, fall_reason = False, None, ""
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=round(duration, 3), unit="sim s", file=sys.stderr, bar_format="{l_bar}{bar}| {n:.2f}/{total:.2f} s"
        )
    wall_start = time.perf_counter()
    t = 0.0
    while t < duration - 1e-9:
        t = min(duration, t + MONITOR_PERIOD)
        simulator.AdvanceTo(t)
        height = plant.EvalBodyPoseInWorld(plant_context, pelvis).translation()[2]
        heights.append(height)
        if not fell:
            contacts = station.GetOutputPort("contact_results").Eval(station_context)
            if monitor.Fell(height, contacts):
                fell, fall_time = True, t
                names = monitor.GroundContacts(contacts)
                fall_reason = f"{', '.join(names)} on the ground" if names else "pelvis too low"
        if bar is not None:
            bar.n = round(t, 3)
            bar.refresh()
    wall = time.perf_counter() - wall_start
    if bar is not None:
        bar.close()
    p_end = plant.EvalBodyPoseInWorld(plant_context, pelvis).translation()
    if meshcat is not None and html_path:
        meshcat.StopRecording()
        meshcat.PublishRecording()
        with open(html_path, "w") as f:
            f.write(meshcat.StaticHtml())

    return {
        "scenario": scenario.name,
        "seed": scenario.seed if seed is None else seed,
        "duration_s": duration,
        "time_step_s": scenario.plant.time_step,
        "wall_time_s": wall,
        "real_time_factor": duration / wall if wall > 0 else float("inf"),
        "fell": fell,
        "fall_time_s": fall_time,
        "fall_reason": fall_reason,
        "pelvis_height_start_m": float(p_start[2]),
        "pelvis_height_end_m": float(p_end[2]),
        "pelvis_height_min_m": float(np.min(heights)),
        "pelvis_drift_m": float(np.linalg.norm(p_end - p_start)),
        "objects": [{"kind": o.kind, "xyz": [float(x) for x in o.X_WObject.translation()]} for o in info.objects],
    }
