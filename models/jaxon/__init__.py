"""The JAXON-like robot: names, joint order, reset posture and loading helpers.

Joint order (the one documented order used for every joint vector in wbil) is
the actuator order of the model, which follows jaxon_facts.md: RLEG 0-5,
LLEG 0-5, CHEST 0-2, HEAD 0-1, RARM 0-7, LARM 0-7 (33 body joints), then the
right hand and the left hand (THUMB0, THUMB1, INDEX0, INDEX1, MIDDLE0, LOCK0
each, in the order of ``HAND_JOINT_SUFFIXES``). ``RobotJoints`` maps between
that order and the plant's generalized positions and velocities.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from wbil.models import AddWbilPackage

JAXON_URL = "package://wbil/jaxon/jaxon.sdf"

BODY_JOINT_NAMES = (
    [f"RLEG_JOINT{i}" for i in range(6)]
    + [f"LLEG_JOINT{i}" for i in range(6)]
    + [f"CHEST_JOINT{i}" for i in range(3)]
    + [f"HEAD_JOINT{i}" for i in range(2)]
    + [f"RARM_JOINT{i}" for i in range(8)]
    + [f"LARM_JOINT{i}" for i in range(8)]
)
HAND_JOINT_SUFFIXES = ("INDEX_JOINT0", "INDEX_JOINT1", "MIDDLE_JOINT0", "THUMB_JOINT0", "THUMB_JOINT1", "LOCK_JOINT0")
RIGHT_HAND_JOINT_NAMES = [f"R_{s}" for s in HAND_JOINT_SUFFIXES]
LEFT_HAND_JOINT_NAMES = [f"L_{s}" for s in HAND_JOINT_SUFFIXES]
HAND_JOINT_NAMES = RIGHT_HAND_JOINT_NAMES + LEFT_HAND_JOINT_NAMES
JOINT_NAMES = BODY_JOINT_NAMES + HAND_JOINT_NAMES

PELVIS_BODY = "WAIST"
FOOT_BODIES = {"right": "RLEG_FOOT", "left": "LLEG_FOOT"}
HAND_BODIES = {"right": "RARM_HAND", "left": "LARM_HAND"}
# End-effector frames (monogram names: X_WRightHand, ...).
END_EFFECTOR_FRAMES = {
    "right_hand": "RightHand",
    "left_hand": "LeftHand",
    "right_foot": "RightFoot",
    "left_foot": "LeftFoot",
}
# Six-axis force/torque sensors: weld joint and the frame it measures in.
FORCE_SENSORS = {
    "right_wrist": ("RARM_FT_SENSOR_WELD", "RightWristFT"),
    "left_wrist": ("LARM_FT_SENSOR_WELD", "LeftWristFT"),
    "right_ankle": ("RLEG_FT_SENSOR_WELD", "RightAnkleFT"),
    "left_ankle": ("LLEG_FT_SENSOR_WELD", "LeftAnkleFT"),
}
IMU_FRAME = "imu"
HEAD_CAMERA_FRAME = "HeadCameraLeft"

RESET_PELVIS_HEIGHT = 1.0185
# Leg geometry (jaxon_facts.md): hip pitch sits 0.1225 m below the waist origin
# (+0.0095 - 0.122 - 0.01), thigh and shank 0.38 m, ankle pitch 0.1455 m above the sole.
_HIP_PITCH_BELOW_WAIST = 0.1225
_THIGH = 0.38
_ANKLE_PITCH_HEIGHT = 0.1455


def LegBend(pelvis_height: float = RESET_PELVIS_HEIGHT) -> float:
    """The leg bend b (rad) that puts the pelvis at ``pelvis_height`` over flat soles:
    hip pitch -b, knee 2b, ankle pitch -b (the reset posture's legs)."""
    hip_height = pelvis_height - _HIP_PITCH_BELOW_WAIST - _ANKLE_PITCH_HEIGHT
    ratio = hip_height / (2 * _THIGH)
    if not 0.0 < ratio <= 1.0:
        raise ValueError(f"pelvis height {pelvis_height} m is out of the legs' reach")
    return math.acos(ratio)


def ResetPosture(pelvis_height: float = RESET_PELVIS_HEIGHT, lean_back: float = 0.0) -> dict[str, float]:
    """Joint angles (rad) of the reset pose: soles flat on z = 0 with the pelvis at
    ``pelvis_height``, arms relaxed with elbows bent, head tilted down to the workspace.
    ``lean_back`` (rad) tilts both legs back about the ankles (hip pitch -, ankle pitch +),
    the pelvis staying upright: about 6.7 mm of COM per 0.01 rad."""
    bend = LegBend(pelvis_height)
    q = {name: 0.0 for name in JOINT_NAMES}
    for leg in ("RLEG", "LLEG"):
        q[f"{leg}_JOINT2"] = -bend - lean_back
        q[f"{leg}_JOINT3"] = 2 * bend
        q[f"{leg}_JOINT4"] = -bend + lean_back
    q["HEAD_JOINT1"] = math.radians(35.0)
    for arm, sign in (("RARM", 1.0), ("LARM", -1.0)):
        q[f"{arm}_JOINT1"] = math.radians(10.0)
        q[f"{arm}_JOINT2"] = sign * math.radians(-20.0)
        q[f"{arm}_JOINT4"] = math.radians(-60.0)
    return q


def MakeControllerPlant(time_step: float = 0.0) -> tuple[MultibodyPlant, object]:
    """A finalized robot-only plant (no ground, no objects) for controllers and
    optimizers, which own it and never touch the simulation's plant."""
    plant = MultibodyPlant(time_step)
    model = AddJaxon(plant)
    plant.Finalize()
    return plant, model


def AddJaxon(plant: MultibodyPlant, parser: Parser | None = None, name: str | None = None):
    """Adds the robot to ``plant`` (before Finalize) and returns its model instance."""
    parser = parser or Parser(plant)
    AddWbilPackage(parser.package_map())
    if name is not None:
        parser.SetAutoRenaming(True)
    (model,) = parser.AddModels(url=JAXON_URL)
    if name is not None:
        plant.RenameModelInstance(model, name)
    return model


def HandMass(plant: MultibodyPlant, model, side: str) -> float:
    """Mass (kg) below a wrist force sensor: the hand body and its fingers and lock (the
    bodies named after the hand's prefix with INDEX, MIDDLE, THUMB or LOCK)."""
    hand = plant.GetBodyByName(HAND_BODIES[side], model)
    prefix = HAND_BODIES[side].split("_")[0]
    fingers = [
        plant.get_body(b)
        for b in plant.GetBodyIndices(model)
        if plant.get_body(b).name().startswith(prefix)
        and any(k in plant.get_body(b).name() for k in ("INDEX", "MIDDLE", "THUMB", "LOCK"))
    ]
    return hand.default_mass() + sum(body.default_mass() for body in fingers)


class RobotJoints:
    """Maps between wbil's joint order and a finalized plant's q / v vectors.

    Args:
        plant: a finalized MultibodyPlant that contains the robot.
        model: the robot's model instance.
    """

    def __init__(self, plant: MultibodyPlant, model):
        self.plant = plant
        self.model = model
        self.names = list(JOINT_NAMES)
        joints = [plant.GetJointByName(n, model) for n in self.names]
        self.q_index = np.array([j.position_start() for j in joints], dtype=int)
        self.v_index = np.array([j.velocity_start() for j in joints], dtype=int)
        self.lower = np.array([j.position_lower_limits()[0] for j in joints])
        self.upper = np.array([j.position_upper_limits()[0] for j in joints])
        self.velocity_limit = np.array([j.velocity_upper_limits()[0] for j in joints])
        actuators = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices(model)]
        actuator_joints = [a.joint().name() for a in actuators]
        if actuator_joints != self.names:
            raise ValueError("the robot's actuator order differs from wbil's joint order")
        self.effort_limit = np.array([a.effort_limit() for a in actuators])
        pelvis = plant.GetBodyByName(PELVIS_BODY, model)
        self.pelvis = pelvis
        self.floating_q = slice(pelvis.floating_positions_start(), pelvis.floating_positions_start() + 7)
        self.floating_v = slice(pelvis.floating_velocities_start_in_v(), pelvis.floating_velocities_start_in_v() + 6)
        # The same indices within the robot model instance's own q and v
        # (plant.GetPositions(context, model), the station's `state` port).
        q_local = plant.GetPositionsFromArray(model, np.arange(plant.num_positions(), dtype=float))
        v_local = plant.GetVelocitiesFromArray(model, np.arange(plant.num_velocities(), dtype=float))
        q_where = {int(g): i for i, g in enumerate(q_local)}
        v_where = {int(g): i for i, g in enumerate(v_local)}
        self.q_model_index = np.array([q_where[i] for i in self.q_index], dtype=int)
        self.v_model_index = np.array([v_where[i] for i in self.v_index], dtype=int)
        self.floating_q_model = np.array([q_where[i] for i in range(self.floating_q.start, self.floating_q.stop)])
        self.floating_v_model = np.array([v_where[i] for i in range(self.floating_v.start, self.floating_v.stop)])
        self.num_model_positions = len(q_local)
        self.num_model_velocities = len(v_local)
        self.num_joints = len(self.names)
        self.num_body_joints = len(BODY_JOINT_NAMES)

    def index(self, name: str) -> int:
        return self.names.index(name)

    def FromDict(self, values: dict[str, float], default: np.ndarray | None = None) -> np.ndarray:
        out = np.zeros(self.num_joints) if default is None else np.array(default, dtype=float)
        for name, value in values.items():
            out[self.index(name)] = value
        return out

    def JointPositions(self, q_plant: np.ndarray) -> np.ndarray:
        return np.asarray(q_plant)[self.q_index]

    def JointVelocities(self, v_plant: np.ndarray) -> np.ndarray:
        return np.asarray(v_plant)[self.v_index]

    def SetJointPositions(self, q_plant: np.ndarray, q_joints: np.ndarray) -> np.ndarray:
        q_plant = np.array(q_plant, dtype=float)
        q_plant[self.q_index] = q_joints
        return q_plant

    def ResetPositions(
        self,
        X_WPelvis: RigidTransform | None = None,
        pelvis_height: float = RESET_PELVIS_HEIGHT,
        lean_back: float = 0.0,
    ):
        """The full plant q of the robot in its reset pose (other models at defaults)."""
        q = np.array(self.plant.GetDefaultPositions())
        q = self.SetJointPositions(q, self.FromDict(ResetPosture(pelvis_height, lean_back)))
        if X_WPelvis is None:
            X_WPelvis = RigidTransform([0.0, 0.0, pelvis_height])
        quat = X_WPelvis.rotation().ToQuaternion()
        q[self.floating_q] = np.concatenate([quat.wxyz(), X_WPelvis.translation()])
        return q
