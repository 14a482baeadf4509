"""A layout sweep: autoencoder-only camera frames of the cloth scene on many seeded layouts.

The demonstrations show the scene on as many layouts as there are demonstrations (34-50
for the cloth). The autoencoder's supervised layout numbers (TrainConfig.
layout_latent_weight) fit those layouts and carry little of a new one: on the policies'
own runs on the unseen layouts 1000-1019 they read the table's place with an error about
as large as the layouts' spread (docs/learning.md, "The layout readout on unseen
layouts"). A sweep gives the autoencoder many more layouts to learn the readout from,
without running the robot:

- the cloth drapes once, alone on a table at the origin (DRAPE_S of simulation with the
  scenario's plant step); the drape moves with the table, so every layout gets the same
  drape, translated and turned with the table;
- for each of N seeded layouts (seeds ``seed``, ``seed + 1``, ...: the scenario's own
  randomization, as MakeStation places the objects) the station is built with its head
  camera, and K frames are rendered with the robot in postures taken at random from the
  demonstrations' frames before the hand comes near the cloth (the grasp point at least
  CLEAR_DISTANCE from the tab, in the demonstration and on the new layout, so that the
  hand never sits in the undisturbed drape). The demonstrations do not record the base:
  the cloth task stands on both feet, so the base is placed from the measured joints by
  keeping the left foot where it starts (as probe.GraspOffsets does);
- each layout becomes one episode file (operator ``layout_sweep``, its seed in the
  metadata, so the layout supervision knows its place; the wrenches and commands are
  those of the frames the postures came from). They are for ``wbil train
  --autoencoder-data``: the autoencoder trains on them, the PB-LSTM never does.

Rendered with the station's own camera and scene copy, a sweep frame of a
demonstration's own layout and posture matched the recorded image to a mean absolute
difference of 1.2-4.6 (of 255) per channel (docs/learning.md, "The layout readout on
unseen layouts"). Measured there too: as autoencoder data for the cloth's recipe, a
sweep did not make a better policy.

    wbil sweep --data DIR --out DIR2 [--layouts 300] [--frames 20] [--seed 100000]
               [--posture-noise-deg D --noise-joints right_arm] [--json]
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from wbil.learning.episodes import Episode, EpisodeMetadata, ListEpisodes, LoadEpisode, WriteEpisode

# Seconds of simulation for the cloth to drape and come to rest (it drapes within about
# 0.25 s and is still by 1 s; docs/cloth.md).
DRAPE_S = 3.0
# Operator name of a sweep's episodes.
SWEEP_OPERATOR = "layout_sweep"
# Seeds of the sweep's layouts by default: far from the demonstrations' (0-60) and the
# evaluations' (1000-1019).
DEFAULT_SWEEP_SEED = 100000
# Sample period written into a sweep episode's time (s): the recorder's 10 Hz.
SWEEP_PERIOD_S = 0.1
# Postures drawn per frame at most before a layout is given up (the hand too near its tab).
MAX_DRAWS_PER_FRAME = 50
# Joints whose angles a sweep may perturb (``posture_noise_deg``): the ones between the
# feet and the camera above the legs. A policy's upper body is not where the
# demonstrator's was, and its camera looks from a pose about a degree off theirs; a
# readout that learned the table's place from where it lies in the image alone then reads
# it off by a centimetre or two (docs/learning.md).
POSTURE_NOISE_JOINTS = ("CHEST_JOINT0", "CHEST_JOINT1", "CHEST_JOINT2", "HEAD_JOINT0", "HEAD_JOINT1")
# Named groups for ``noise_joints`` (NoiseJoints): the camera's chain above the legs, and
# each arm (in the image the grasping arm moves wherever the policy puts it).
NOISE_JOINT_GROUPS = {
    "chest_head": POSTURE_NOISE_JOINTS,
    "right_arm": tuple(f"RARM_JOINT{k}" for k in range(8)),
    "left_arm": tuple(f"LARM_JOINT{k}" for k in range(8)),
}


def NoiseJoints(spec: str) -> tuple[str, ...]:
    """The joints of a comma-separated list of NOISE_JOINT_GROUPS names and joint names
    (JOINT_NAMES); ValueError naming an unknown one."""
    from wbil.models.jaxon import JOINT_NAMES

    joints: list[str] = []
    for item in (part.strip() for part in spec.split(",")):
        names = NOISE_JOINT_GROUPS.get(item, (item,))
        for name in names:
            if name not in JOINT_NAMES:
                groups = ", ".join(NOISE_JOINT_GROUPS)
                raise ValueError(f"noise joint {item!r} is neither a group ({groups}) nor a joint of the robot")
            if name not in joints:
                joints.append(name)
    return tuple(joints)


@dataclass
class _Posture:
    source: str  # demonstration file name
    frame: int
    q: np.ndarray  # measured joints (JOINT_NAMES order)
    wrench: np.ndarray
    q_command: np.ndarray
    contact_mode: int


def _ClothObject(scenario):
    cloth = scenario.objects[0] if scenario.objects else None
    if cloth is None or cloth.kind != "cloth":
        raise ValueError(f"scenario {scenario.name!r}: a layout sweep is for the cloth scene (first object a cloth)")
    options = dict(cloth.options)
    if options.get("cloth", "plates") != "plates":
        raise ValueError(f"scenario {scenario.name!r}: a layout sweep needs the plate cloth (FEM is not drawn)")
    return cloth, options


def DrapedCloth(scenario) -> dict:
    """{body name: X_TableBody} of the cube and every cloth body after the cloth has draped
    alone for DRAPE_S on a table at the origin (the scenario's plant step and cloth grid)."""
    from pydrake.math import RigidTransform
    from pydrake.systems.analysis import Simulator
    from wbil.diagrams.task_objects import MakeClothSceneAlone

    _, options = _ClothObject(scenario)
    diagram, plant, task = MakeClothSceneAlone(
        scenario.plant.time_step, grid=int(options.get("grid", 6)), X_WTable=RigidTransform()
    )
    simulator = Simulator(diagram)
    simulator.AdvanceTo(DRAPE_S)
    context = plant.GetMyContextFromRoot(simulator.get_context())
    poses = {body.name(): plant.EvalBodyPoseInWorld(context, body) for body in _SceneBodies(task)}
    for name, X in poses.items():
        if not np.all(np.isfinite(X.GetAsMatrix4())):
            raise RuntimeError(f"the cloth's drape diverged (body {name})")
    return poses


def _SceneBodies(task) -> list:
    bodies = [task.object_body, *task.cloth_bodies]
    if task.grasp_tab not in bodies:
        bodies.append(task.grasp_tab)
    return bodies


def _Postures(episodes: list[tuple[str, Episode]]) -> list[_Posture]:
    """Every frame of the demonstrations before the hand first comes within
    CLEAR_DISTANCE of the tab (and before the first grasp)."""
    from wbil.diagrams.grasp import CLEAR_DISTANCE
    from wbil.learning.probe import GraspOffsets

    postures = []
    for name, episode in episodes:
        offsets = GraspOffsets(episode)
        near = ~(np.linalg.norm(offsets, axis=1) >= CLEAR_DISTANCE)  # NaN counts as near
        last = int(np.argmax(near)) if near.any() else len(episode)
        postures += [
            _Posture(
                name,
                k,
                np.asarray(episode.q_measured[k], dtype=float),
                episode.wrench[k],
                episode.q_command[k],
                int(episode.contact_mode[k]),
            )
            for k in range(last)
        ]
    return postures


class _SweepScene:
    """One layout's station, posed and rendered."""

    def __init__(self, scenario, seed: int, drape: dict):
        from wbil.diagrams.grasp import GRASP_POINT
        from wbil.diagrams.station import MakeStation
        from wbil.diagrams.teleop import TaskLayoutOf
        from wbil.models.jaxon import END_EFFECTOR_FRAMES

        _, options = _ClothObject(scenario)
        self.station, self.info = MakeStation(scenario, seed=seed)
        self.context = self.station.CreateDefaultContext()
        plant = self.info.plant
        self.plant_context = plant.GetMyMutableContextFromRoot(self.context)
        task = self.info.objects[0].handles
        X_WTable = self.info.objects[0].X_WObject
        for body in _SceneBodies(task):
            plant.SetFreeBodyPose(self.plant_context, body, X_WTable @ drape[body.name()])
        layout = TaskLayoutOf(self.info)  # the robot's start and the tab at rest on this layout
        self.tab = layout.objects["cloth_grasp_tab"].translation()
        self.X_WFoot0 = layout.X_WEndEffector["left_foot"]
        self.foot = plant.GetFrameByName(END_EFFECTOR_FRAMES["left_foot"], self.info.robot)
        hand = options.get("grasp_hand", "right")
        self.hand = plant.GetFrameByName(END_EFFECTOR_FRAMES[f"{hand}_hand"], self.info.robot)
        self.grasp_point = GRASP_POINT
        self.camera = self.station.GetSubsystemByName("head_camera")

    def Pose(self, q_joints: np.ndarray) -> float:
        """Poses the robot (left foot where it starts); returns the grasp point's distance
        to this layout's tab at rest."""
        plant, context = self.info.plant, self.plant_context
        q = self.info.joints.SetJointPositions(plant.GetPositions(context).copy(), q_joints)
        plant.SetPositions(context, q)
        X_WFoot = self.foot.CalcPoseInWorld(context)
        X_WBase = plant.EvalBodyPoseInWorld(context, self.info.joints.pelvis)
        plant.SetFreeBodyPose(context, self.info.joints.pelvis, self.X_WFoot0 @ X_WFoot.inverse() @ X_WBase)
        point = self.hand.CalcPoseInWorld(context) @ self.grasp_point
        return float(np.linalg.norm(point - self.tab))

    def Render(self) -> np.ndarray:
        image = self.camera.color_image_output_port().Eval(self.camera.GetMyContextFromRoot(self.context))
        return np.array(image.data[:, :, :3], dtype=np.uint8)


def SweepLayouts(
    data_dir: str | Path,
    out_dir: str | Path,
    layouts: int = 300,
    frames: int = 20,
    seed: int = DEFAULT_SWEEP_SEED,
    posture_noise_deg: float = 0.0,
    progress: bool = True,
    drape: dict | None = None,
    noise_joints: tuple[str, ...] = POSTURE_NOISE_JOINTS,
) -> dict:
    """Writes ``layouts`` sweep episodes of ``frames`` frames each into ``out_dir``, from
    the successful demonstrations of ``data_dir`` (one cloth scenario). Each frame's
    posture has the ``noise_joints`` (NoiseJoints; default the chest and head) moved by
    a uniform draw within +-``posture_noise_deg`` (0: the demonstration's own). ``drape``: DrapedCloth's result
    to reuse (default: drape the cloth here). Returns a summary: layouts, frames, seeds,
    postures to draw from, seconds."""
    from tqdm import tqdm
    from wbil.diagrams.grasp import CLEAR_DISTANCE
    from wbil.diagrams.scenario import LoadScenario
    from wbil.models.jaxon import JOINT_NAMES

    if not (np.isfinite(posture_noise_deg) and 0.0 <= posture_noise_deg <= 10.0):
        raise ValueError(f"posture_noise_deg must be within [0, 10] degrees, got {posture_noise_deg}")
    if layouts < 1 or frames < 1:
        raise ValueError(f"a sweep needs at least one layout and one frame ({layouts} layouts, {frames} frames)")
    start = time.monotonic()
    paths = ListEpisodes(data_dir)
    if not paths:
        raise ValueError(f"no successful demonstrations in {data_dir}")
    episodes = [(p.name, LoadEpisode(p, images=False)) for p in paths]
    names = {e.metadata.scenario or e.metadata.task for _, e in episodes}
    if len(names) != 1:
        raise ValueError(f"the demonstrations of {data_dir} come from several scenarios: {', '.join(sorted(names))}")
    scenario_name = names.pop()
    scenario = LoadScenario(scenario_name)
    _ClothObject(scenario)
    if not scenario.camera.enabled:
        raise ValueError(f"scenario {scenario.name!r} has no head camera to render")
    postures = _Postures(episodes)
    if not postures:
        raise ValueError(f"no frame of the demonstrations in {data_dir} has the hand away from the cloth")
    drape = DrapedCloth(scenario) if drape is None else drape
    rng = np.random.default_rng(seed)
    noisy = np.array([JOINT_NAMES.index(name) for name in noise_joints], dtype=int)
    out_dir = Path(out_dir)
    written, skipped = [], 0
    for k in tqdm(range(layouts), desc="layout sweep", disable=not progress, unit="layout"):
        scene = _SweepScene(scenario, seed + k, drape)
        chosen, images = [], []
        for _ in range(MAX_DRAWS_PER_FRAME * frames):
            if len(chosen) == frames:
                break
            posture = postures[int(rng.integers(len(postures)))]
            q = posture.q.copy()
            q[noisy] += np.radians(posture_noise_deg) * rng.uniform(-1.0, 1.0, len(noisy))
            if scene.Pose(q) < CLEAR_DISTANCE:
                skipped += 1  # the hand would sit in this layout's drape
                continue
            chosen.append(dataclasses.replace(posture, q=q))
            images.append(scene.Render())
        if len(chosen) < frames:
            raise ValueError(
                f"layout of seed {seed + k}: {len(chosen)} of {MAX_DRAWS_PER_FRAME * frames} postures drawn keep the "
                f"hand {CLEAR_DISTANCE} m from the tab, {frames} needed"
            )
        episode = Episode(
            time=SWEEP_PERIOD_S * np.arange(frames, dtype=float),
            image=np.stack(images),
            wrench=np.stack([p.wrench for p in chosen]),
            q_measured=np.stack([p.q for p in chosen]).astype(np.float32),
            q_command=np.stack([p.q_command for p in chosen]),
            contact_mode=np.array([p.contact_mode for p in chosen], dtype=np.int8),
            metadata=EpisodeMetadata(
                task=scenario.task,
                scenario=scenario_name,
                seed=seed + k,
                operator=SWEEP_OPERATOR,
                style={"postures": [[p.source, p.frame] for p in chosen]},
            ),
            metrics={"layout_sweep": True, "drape_s": DRAPE_S},
        )
        written.append(str(WriteEpisode(out_dir, episode)))
    return {
        "data_dir": str(data_dir),
        "out_dir": str(out_dir),
        "scenario": scenario_name,
        "layouts": layouts,
        "frames_per_layout": frames,
        "posture_noise_deg": posture_noise_deg,
        "noise_joints": list(noise_joints) if posture_noise_deg > 0 else [],
        "seeds": [seed, seed + layouts - 1],
        "postures": len(postures),
        "postures_skipped_near_tab": skipped,
        "seconds": round(time.monotonic() - start, 1),
        "episodes": written,
    }
