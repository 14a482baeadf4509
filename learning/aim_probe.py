"""Does the trained network aim its reach at the layout? A free-run probe.

The latent probe (learning/probe.py) asks whether the image latent carries where the
object is; this one asks whether the network uses it. The run's policy
(``LoadPolicy``: fixed PB, the ensemble's mean, u_t its own last command) is fed each
training demonstration's recorded observations from its first step (the stall probe's
replay; the images show the demonstrator's hand arriving at the object). At a
reference step of each demonstration (its first grasp event where its metrics have
one, the cloth; else ``fraction`` of its length) a ridge map from the
demonstrated joint command to the object's (x, y) (``ObjectPose``) is fitted over the
demonstrations. Applied to the network's command at that step it gives the place the
network aims at. Per axis the probe reports:

- ``slope``: of the aimed place on the true one over the demonstrations. 1: the network
  follows the layout as the demonstrator did; 0: it reaches the same place whatever the
  layout (the mean demonstration);
- ``rms_cm``: of aimed minus true. Where it is many times the layout's spread the
  policy is at another phase of the task at the reference step (the linear map is far
  outside its data) and the slope says nothing;
- ``map_loo_rms_cm``: the map's own leave-one-out error on the demonstrations (how well
  the command says where the object is at all), and ``truth_std_cm``.

And, for a whole-body command, where the network's commanded hands are against the
demonstrator's at the reference step (``hands``: per hand the median, mean and rms
offset in x, y, z, by the robot's kinematics, ``HandOffsets``): the cloth's policies held the
grasping hand about 1 cm above the demonstrator's at the close (docs/learning.md,
"The command as a step").

    wbil probe --policy RUN --data DIR --aim [--json]
"""

from __future__ import annotations

import os

import numpy as np
from wbil.learning.probe import LeaveOneOutRms, ObjectPose

# The reference step where a demonstration has no grasp event: this fraction of its length.
AIM_FRACTION = 0.4
# Ridge weight of the command -> object map, on commands standardized over the demonstrations.
AIM_RIDGE = 1e-1


def _Standardized(reference: np.ndarray, *others: np.ndarray) -> list[np.ndarray]:
    """``reference`` and ``others`` z-scored by the reference's columns; constant columns dropped."""
    mean, std = reference.mean(axis=0), reference.std(axis=0)
    keep = std > 1e-6
    return [(x[:, keep] - mean[keep]) / std[keep] for x in (reference, *others)]


def AimAtLayout(
    demo_commands: np.ndarray, network_commands: np.ndarray, truth: np.ndarray, ridge: float = AIM_RIDGE
) -> dict:
    """The aim of ``network_commands`` (N, U) against the demonstrations' ``demo_commands``
    (N, U) for objects at ``truth`` (N, K): {"slope", "rms", "map_loo_rms", "truth_std"},
    each per column of ``truth`` (module doc)."""
    demo_commands, network_commands = np.asarray(demo_commands, float), np.asarray(network_commands, float)
    truth = np.asarray(truth, float)
    if not (len(demo_commands) == len(network_commands) == len(truth)) or len(truth) < 3:
        raise ValueError(
            f"the aim probe needs at least 3 demonstrations with commands and layouts "
            f"({len(demo_commands)}, {len(network_commands)}, {len(truth)} given)"
        )
    features, network = _Standardized(demo_commands, network_commands)
    if features.shape[1] == 0:
        raise ValueError("the demonstrated commands do not vary at the reference step")
    A = np.hstack([features, np.ones((len(features), 1))])
    weights = np.linalg.solve(A.T @ A + ridge * np.eye(A.shape[1]), A.T @ truth)
    aim = np.hstack([network, np.ones((len(network), 1))]) @ weights
    centered = truth - truth.mean(axis=0)
    variance = np.maximum((centered**2).sum(axis=0), 1e-24)
    return {
        "slope": ((aim - aim.mean(axis=0)) * centered).sum(axis=0) / variance,
        "rms": np.sqrt(((aim - truth) ** 2).mean(axis=0)),
        "map_loo_rms": LeaveOneOutRms(features, truth, ridge),
        "truth_std": truth.std(axis=0),
    }


def HandOffsets(demo_commands: np.ndarray, network_commands: np.ndarray) -> dict:
    """Where the network's commanded hands are against the demonstrator's, by the robot's
    kinematics: each hand's end-effector frame (RightHand, LeftHand) at the commanded
    joint angles (N, 45 whole-body commands, JOINT_NAMES order), in the frame midway
    between the commanded feet (the right foot's axes: x forward, y left, z up), network
    minus demonstration. Returns per side {"mean_cm", "median_cm", "rms_cm"}, each
    [x, y, z]: the median is the bias common to most layouts (the hand too high, say),
    robust to the few where the network is at another phase of the task by then (its
    hand already lifting), which the mean and the rms (the whole error) take in. The
    commanded, not the executed, pose: the balance controller's leg IK and the tracking
    are left out (they move both alike)."""
    from wbil.models.jaxon import END_EFFECTOR_FRAMES, JOINT_NAMES, MakeControllerPlant

    demo_commands, network_commands = np.asarray(demo_commands, float), np.asarray(network_commands, float)
    if demo_commands.shape != network_commands.shape or demo_commands.shape[1:] != (len(JOINT_NAMES),):
        raise ValueError(
            f"hand offsets need whole-body commands ({len(JOINT_NAMES)} joints) for the demonstrations and the "
            f"network alike, got {demo_commands.shape} and {network_commands.shape}"
        )
    plant, model = MakeControllerPlant()
    context = plant.CreateDefaultContext()
    joints = [plant.GetJointByName(name, model) for name in JOINT_NAMES]
    frames = {side: plant.GetFrameByName(END_EFFECTOR_FRAMES[f"{side}_hand"], model) for side in ("right", "left")}
    feet = [plant.GetFrameByName(END_EFFECTOR_FRAMES[f"{side}_foot"], model) for side in ("right", "left")]

    def Hands(q) -> np.ndarray:
        for joint, angle in zip(joints, q, strict=True):
            joint.set_angle(context, float(angle))
        X_right, X_left = (foot.CalcPoseInWorld(context) for foot in feet)
        middle = 0.5 * (X_right.translation() + X_left.translation())
        R = X_right.rotation().inverse()
        return np.array([R @ (frames[side].CalcPoseInWorld(context).translation() - middle) for side in frames])

    offsets = np.array([Hands(n) - Hands(d) for d, n in zip(demo_commands, network_commands, strict=True)])
    return {
        side: {
            "mean_cm": np.round(100.0 * offsets[:, k].mean(axis=0), 2).tolist(),
            "median_cm": np.round(100.0 * np.median(offsets[:, k], axis=0), 2).tolist(),
            "rms_cm": np.round(100.0 * np.sqrt((offsets[:, k] ** 2).mean(axis=0)), 2).tolist(),
        }
        for k, side in enumerate(frames)
    }


def ReferenceStep(episode, fraction: float = AIM_FRACTION) -> int:
    """The step of ``episode`` (trimmed as trained) where the reach is judged (module doc)."""
    events = (episode.metrics or {}).get("grasp_events") or []
    if events:
        return int(np.clip(np.argmin(np.abs(np.asarray(episode.time) - float(events[0][0]))), 1, len(episode) - 1))
    return int(np.clip(round(fraction * (len(episode) - 1)), 1, len(episode) - 1))


def ProbeAim(run_dir: str | os.PathLike, data_dir: str | os.PathLike, fraction: float = AIM_FRACTION) -> dict:
    """The aim probe of run ``run_dir``'s policy on the training demonstrations of
    ``data_dir``: {"num_episodes", "networks", "reference", "hands", "x": {...}, "y": {...}}
    with slope, rms_cm, map_loo_rms_cm and truth_std_cm per axis (module doc)."""
    from wbil.learning.config import TrainConfig
    from wbil.learning.policy import LoadPolicy
    from wbil.learning.train import LoadTrainingEpisodes

    policy = LoadPolicy(run_dir)
    episodes, _ = LoadTrainingEpisodes(data_dir, TrainConfig())  # trimmed as trained
    return AimOfPolicy(policy, episodes, fraction)


def AimOfPolicy(policy, episodes, fraction: float = AIM_FRACTION, hands: bool = True) -> dict:
    """ProbeAim's result for ``policy`` (a learning.policy.Policy) on ``episodes`` (the
    demonstrations, trimmed as trained); ``hands`` False leaves out the hands' offsets
    (``hands`` None), which need the robot's kinematics."""
    from wbil.learning.stall_probe import _Replay
    from wbil.models.jaxon import JOINT_NAMES

    demo, network, truth, grasp = [], [], [], 0
    for episode in episodes:
        step = ReferenceStep(episode, fraction)
        grasp += bool((episode.metrics or {}).get("grasp_events"))
        # Row t of the replay is the command for step t + 1.
        network.append(_Replay(policy, episode, freeze=len(episode), steps=step)[step - 1])
        demo.append(episode.q_command[step])
        truth.append(ObjectPose(episode)[:2])
    aim = AimAtLayout(np.array(demo), np.array(network), np.array(truth))
    whole_body = np.shape(demo)[1] == len(JOINT_NAMES)
    result = {
        "num_episodes": len(episodes),
        "networks": policy.ensemble_size,
        "reference": "first grasp event" if grasp == len(episodes) else f"{fraction} of each demonstration",
        # The commanded hands' place, network minus demonstration (HandOffsets); None for a
        # command that is not the whole body's.
        "hands": HandOffsets(np.array(demo), np.array(network)) if hands and whole_body else None,
    }
    for c, axis in enumerate("xy"):
        result[axis] = {
            "slope": round(float(aim["slope"][c]), 3),
            "rms_cm": round(100.0 * float(aim["rms"][c]), 3),
            "map_loo_rms_cm": round(100.0 * float(aim["map_loo_rms"][c]), 3),
            "truth_std_cm": round(100.0 * float(aim["truth_std"][c]), 3),
        }
    return result


def AimErrorCm(result: dict) -> float:
    """One number for an aim probe's result: the aim error's length over x and y,
    sqrt(rms_x^2 + rms_y^2) (cm)."""
    return float(np.hypot(result["x"]["rms_cm"], result["y"]["rms_cm"]))
