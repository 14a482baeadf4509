"""The simulation station: the robot, task objects and sensors in one Diagram.

``MakeStation(scenario, meshcat=None)`` builds a discrete MultibodyPlant (SAP,
1 ms by default) and SceneGraph from a typed scenario, with the sensors a
real JAXON has. Exported ports (stable names):

Inputs
  - ``desired_state``: [q_d; v_d] for the actuators' implicit PD, wbil joint order (90).
  - ``actuation``: feedforward joint torques (Nm), wbil joint order (45).
  - ``applied_spatial_force``: external forces on bodies (tests, pushes).

Outputs
  - ``state``: the robot model instance's state [q; v] (plant layout: floating base, joints).
  - ``plant_state``: the whole plant's state (robot and objects).
  - ``q_measured``, ``v_measured``: joint encoders, wbil joint order (45).
  - ``right_wrist_wrench_measured``, ``left_wrist_wrench_measured``,
    ``right_ankle_wrench_measured``, ``left_ankle_wrench_measured``:
    [f; tau] in each sensor frame, from the weld joints' reaction wrenches.
  - ``imu_acceleration_measured``, ``imu_angular_velocity_measured``: Drake
    Accelerometer and Gyroscope at the waist (IMU frame).
  - ``head_camera_rgb_image``: ImageRgba8U from the head camera (held between
    renders; only with ``camera.enabled``).
  - ``body_poses``, ``contact_results``, ``query_object``: from the plant and
    scene graph.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    AddContactMaterial,
    Box,
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    MakeRenderEngineVtk,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    ProximityProperties,
    RenderCameraCore,
    RenderEngineVtkParams,
    SceneGraph,
)
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.meshcat import ContactVisualizer, ContactVisualizerParams
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import ZeroOrderHold
from pydrake.systems.rendering import MultibodyPositionToGeometryPose
from pydrake.systems.sensors import Accelerometer, CameraInfo, Gyroscope, ImageRgba8U, RgbdSensor
from wbil.diagrams.scenario import ObjectConfig, Scenario
from wbil.models.jaxon import (
    END_EFFECTOR_FRAMES,
    FORCE_SENSORS,
    HEAD_CAMERA_FRAME,
    IMU_FRAME,
    AddJaxon,
    MakeControllerPlant,
    RobotJoints,
)
from wbil.systems.force_torque_sensor import ForceTorqueSensor
from wbil.systems.joint_encoders import JointEncoders

ROBOT_MODEL_NAME = "jaxon"
RENDERER_NAME = "vtk"
GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass
class ObjectPlacement:
    """Where one object of the scenario was put (after randomization)."""

    kind: str
    X_WObject: RigidTransform
    handles: object = None


@dataclass
class StationInfo:
    """What a caller needs besides the Diagram: the plant, the joint map and the objects."""

    plant: MultibodyPlant
    robot: object
    joints: RobotJoints
    objects: list[ObjectPlacement] = field(default_factory=list)
    q_initial: np.ndarray | None = None


def SampleObjectPose(config: ObjectConfig, rng: np.random.Generator) -> RigidTransform:
    """The object's pose: nominal plus uniform noise within its ranges."""
    offset = rng.uniform(-1.0, 1.0, 3) * np.asarray(config.xyz_range, dtype=float)
    yaw = config.yaw_deg + rng.uniform(-1.0, 1.0) * config.yaw_range_deg
    return RigidTransform(RollPitchYaw(0.0, 0.0, math.radians(yaw)), np.asarray(config.xyz, dtype=float) + offset)


def SampleObjectPoses(scenario: Scenario, seed: int) -> list[RigidTransform]:
    """The scenario's object poses on the layout of ``seed`` (as MakeStation places them)."""
    rng = np.random.default_rng(seed)
    return [SampleObjectPose(config, rng) for config in scenario.objects]


def _AddGround(plant: MultibodyPlant, friction: float):
    props = ProximityProperties()
    AddContactMaterial(dissipation=20.0, friction=CoulombFriction(friction, friction), properties=props)
    props.AddProperty("material", "relaxation_time", 0.002)
    # A thick box rather than a HalfSpace: deformable (FEM cloth) contact ignores half spaces.
    plant.RegisterCollisionGeometry(
        plant.world_body(), RigidTransform([0.0, 0.0, -0.5]), Box(20.0, 20.0, 1.0), "ground_collision", props
    )
    # A visible floor for Meshcat and the camera (a thin box just below z = 0).
    plant.RegisterVisualGeometry(
        plant.world_body(),
        RigidTransform([0.0, 0.0, -0.005]),
        Box(20.0, 20.0, 0.01),
        "ground_visual",
        np.array([0.55, 0.55, 0.5, 1.0]),
    )


def _AddHandPayload(plant: MultibodyPlant, robot, side: str, mass: float):
    """A solid 0.1 m cube of ``mass`` welded with its center 5 cm below the hand frame."""
    frame = plant.GetFrameByName(END_EFFECTOR_FRAMES[f"{side}_hand"], robot)
    body = plant.AddRigidBody(f"{side}_hand_payload", robot, SpatialInertia.SolidBoxWithMass(mass, 0.1, 0.1, 0.1))
    plant.RegisterVisualGeometry(
        body, RigidTransform(), Box(0.1, 0.1, 0.1), f"{side}_hand_payload", [0.9, 0.5, 0.1, 1.0]
    )
    plant.WeldFrames(frame, body.body_frame(), RigidTransform([0.0, 0.0, -0.05]))
    return body


def _AddObject(plant: MultibodyPlant, config: ObjectConfig, X_WObject: RigidTransform, robot=None):
    from wbil.diagrams import task_objects

    if config.kind == "box":
        return task_objects.AddBox(plant, X_WObject)
    if config.kind == "trash_can":
        return task_objects.AddTrashCan(plant, X_WObject)
    if config.kind == "table":
        return task_objects.AddTable(plant, X_WObject)
    if config.kind == "cloth":
        options = dict(config.options)
        kwargs = {}
        if "cloth" in options:
            kwargs["cloth"] = options["cloth"]
        if "grid" in options:
            kwargs["grid"] = int(options["grid"])
        if "grasp_hand" in options:  # the hand-tab weld (diagrams/grasp.py switches it)
            from wbil.diagrams.grasp import GraspHandBody

            kwargs["hand_body"], kwargs["X_HandTab"] = GraspHandBody(plant, robot, options["grasp_hand"])
        task = task_objects.AddClothTask(plant, X_WObject, **kwargs)
        task.grasp_hand = options.get("grasp_hand")
        return task
    raise ValueError(f"unknown object kind {config.kind}")


def _PopulatePlant(plant: MultibodyPlant, scenario: Scenario, poses: list[RigidTransform]):
    """Adds the robot, its payloads, the ground and the scenario's objects (at ``poses``)."""
    robot = AddJaxon(plant)
    plant.RenameModelInstance(robot, ROBOT_MODEL_NAME)
    _AddGround(plant, scenario.ground_friction)
    for side, mass in scenario.robot.hand_payload_kg.items():
        _AddHandPayload(plant, robot, side, mass)
    handles = [_AddObject(plant, config, X, robot) for config, X in zip(scenario.objects, poses, strict=True)]
    return robot, handles


def _AddCamera(builder, plant: MultibodyPlant, robot, scenario: Scenario, poses):
    """The head camera on its own render scene.

    A SceneGraph with a renderer updates the renderer's poses on every pose
    update, that is every plant step. The camera therefore renders a second
    SceneGraph that holds a copy of the scene (a never-stepped plant with the
    same models, posed from the simulation's positions by
    MultibodyPositionToGeometryPose), evaluated only when the camera samples.
    """
    config = scenario.camera
    render_scene_graph = builder.AddNamedSystem("camera_scene_graph", SceneGraph())
    render_scene_graph.AddRenderer(RENDERER_NAME, MakeRenderEngineVtk(RenderEngineVtkParams(backend=config.backend)))
    render_plant = MultibodyPlant(scenario.plant.time_step)
    render_plant.RegisterAsSourceForSceneGraph(render_scene_graph)
    render_robot, _ = _PopulatePlant(render_plant, scenario, poses)
    render_plant.Finalize()
    if render_plant.num_positions() != plant.num_positions():
        raise RuntimeError("the camera's scene copy differs from the simulated scene")
    to_pose = builder.AddNamedSystem(
        "camera_scene_poses", MultibodyPositionToGeometryPose(render_plant, input_multibody_state=True)
    )
    builder.Connect(plant.get_state_output_port(), to_pose.get_input_port())
    builder.Connect(to_pose.get_output_port(), render_scene_graph.get_source_pose_port(render_plant.get_source_id()))

    frame = render_plant.GetFrameByName(HEAD_CAMERA_FRAME, render_robot)
    X_BC = frame.GetFixedPoseInBodyFrame()
    info = CameraInfo(config.width, config.height, math.radians(config.fov_y_deg))
    core = RenderCameraCore(RENDERER_NAME, info, ClippingRange(0.02, 10.0), RigidTransform())
    color = ColorRenderCamera(core, show_window=False)
    depth = DepthRenderCamera(core, DepthRange(0.05, 9.5))
    camera = builder.AddNamedSystem(
        "head_camera", RgbdSensor(render_plant.GetBodyFrameIdOrThrow(frame.body().index()), X_BC, color, depth)
    )
    builder.Connect(render_scene_graph.get_query_output_port(), camera.query_object_input_port())
    # Sample only the color image at the camera rate (RgbdSensorDiscrete would also
    # render depth and hold every image type each period).
    hold = builder.AddNamedSystem(
        "head_camera_sampler",
        ZeroOrderHold(1.0 / config.rate_hz, AbstractValue.Make(ImageRgba8U(config.width, config.height))),
    )
    builder.Connect(camera.color_image_output_port(), hold.get_input_port())
    return hold, render_plant


def MakeStation(
    scenario: Scenario, meshcat: Meshcat | None = None, seed: int | None = None
) -> tuple[Diagram, StationInfo]:
    """Builds the station Diagram (named "station") for ``scenario``.

    ``seed`` overrides the scenario's seed for object-pose randomization.
    Returns the Diagram and a StationInfo (plant, joint map, object placements,
    the initial plant positions, also set as the plant's default positions).
    """
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant, builder)
    plant.set_name("plant")
    scene_graph.set_name("scene_graph")
    poses = SampleObjectPoses(scenario, scenario.seed if seed is None else seed)
    robot, handles = _PopulatePlant(plant, scenario, poses)
    placements = [
        ObjectPlacement(config.kind, X, handle)
        for config, X, handle in zip(scenario.objects, poses, handles, strict=True)
    ]
    plant.Finalize()

    joints = RobotJoints(plant, robot)
    controller_plant, controller_robot = MakeControllerPlant()
    if list(plant.GetStateNames(robot, add_model_instance_prefix=False)) != list(
        controller_plant.GetStateNames(controller_robot, add_model_instance_prefix=False)
    ):
        raise RuntimeError("the station's robot state layout differs from the controller plant's")

    # Initial robot posture: reset pose plus the scenario's overrides.
    robot_config = scenario.robot
    X_WPelvis = RigidTransform(
        RollPitchYaw(0.0, 0.0, math.radians(robot_config.pelvis_yaw_deg)),
        [robot_config.pelvis_xy[0], robot_config.pelvis_xy[1], robot_config.pelvis_height],
    )
    q0 = joints.ResetPositions(X_WPelvis, robot_config.pelvis_height, math.radians(robot_config.lean_back_deg))
    for name, value in robot_config.initial_joint_positions.items():
        if name not in joints.names:
            raise ValueError(f"robot.initial_joint_positions: unknown joint '{name}'")
        q0[joints.q_index[joints.index(name)]] = value
    plant.SetDefaultPositions(robot, q0[_ModelPositionIndices(plant, robot)])

    # Sensors.
    encoders = builder.AddNamedSystem("joint_encoders", JointEncoders(joints))
    builder.Connect(plant.get_state_output_port(robot), encoders.get_input_port())
    sensors = builder.AddNamedSystem(
        "ft_sensors", ForceTorqueSensor(plant, {name: joint for name, (joint, _frame) in FORCE_SENSORS.items()}, robot)
    )
    builder.Connect(plant.get_reaction_forces_output_port(), sensors.get_input_port())
    for sensor_name in FORCE_SENSORS:
        port = f"{sensor_name}_wrench_measured"
        builder.ExportOutput(sensors.GetOutputPort(port), port)
    imu_frame = plant.GetFrameByName(IMU_FRAME, robot)
    X_BS = imu_frame.GetFixedPoseInBodyFrame()
    accelerometer = builder.AddNamedSystem("imu_accelerometer", Accelerometer(imu_frame.body(), X_BS, GRAVITY))
    gyroscope = builder.AddNamedSystem("imu_gyroscope", Gyroscope(imu_frame.body(), X_BS))
    for imu in (accelerometer, gyroscope):
        builder.Connect(plant.get_body_poses_output_port(), imu.get_body_poses_input_port())
        builder.Connect(plant.get_body_spatial_velocities_output_port(), imu.get_body_velocities_input_port())
    builder.Connect(
        plant.get_body_spatial_accelerations_output_port(), accelerometer.get_body_accelerations_input_port()
    )
    if scenario.camera.enabled:
        camera, _ = _AddCamera(builder, plant, robot, scenario, poses)
        builder.ExportOutput(camera.get_output_port(), "head_camera_rgb_image")

    if meshcat is not None:
        params = MeshcatVisualizerParams(publish_period=scenario.visualization.publish_period)
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, params)
        if scenario.visualization.contact_forces:
            ContactVisualizer.AddToBuilder(
                builder,
                plant,
                meshcat,
                ContactVisualizerParams(publish_period=scenario.visualization.publish_period, newtons_per_meter=400.0),
            )

    builder.ExportInput(plant.get_desired_state_input_port(robot), "desired_state")
    builder.ExportInput(plant.get_actuation_input_port(robot), "actuation")
    builder.ExportInput(plant.get_applied_spatial_force_input_port(), "applied_spatial_force")
    builder.ExportOutput(plant.get_state_output_port(robot), "state")
    builder.ExportOutput(plant.get_state_output_port(), "plant_state")
    builder.ExportOutput(encoders.GetOutputPort("q_measured"), "q_measured")
    builder.ExportOutput(encoders.GetOutputPort("v_measured"), "v_measured")
    builder.ExportOutput(accelerometer.get_measurement_output_port(), "imu_acceleration_measured")
    builder.ExportOutput(gyroscope.get_measurement_output_port(), "imu_angular_velocity_measured")
    builder.ExportOutput(plant.get_body_poses_output_port(), "body_poses")
    builder.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    builder.ExportOutput(scene_graph.get_query_output_port(), "query_object")

    diagram = builder.Build()
    diagram.set_name("station")
    info = StationInfo(plant=plant, robot=robot, joints=joints, objects=placements, q_initial=q0)
    return diagram, info


def _ModelPositionIndices(plant: MultibodyPlant, model) -> np.ndarray:
    return plant.GetPositionsFromArray(model, np.arange(plant.num_positions(), dtype=float)).astype(int)


def InitialJointPositions(info: StationInfo) -> np.ndarray:
    """The initial joint angles (wbil joint order)."""
    return info.joints.JointPositions(info.q_initial)
