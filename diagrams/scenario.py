"""Typed scenario files: what a simulation contains and how it runs.

A scenario is a ``*.scenario.yaml`` file loaded into the ``Scenario``
dataclass below with Drake's ``yaml_load_typed`` (the pattern of the
``manipulation`` course's ``LoadScenario``). Built-in scenarios live in
``diagrams/scenarios/`` and are addressed by name (``stand``); any other path
is read as a file. Every field is documented where it is declared.

Errors name the file and the offending field (``ScenarioError``).
"""

import copy
import dataclasses
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from pydrake.common.yaml import yaml_load_typed
from pydrake.multibody.plant import MultibodyPlantConfig

SCENARIOS_DIR = Path(__file__).resolve().parent / "scenarios"
SCENARIO_SUFFIX = ".scenario.yaml"


class ScenarioError(ValueError):
    """A scenario that cannot be found or parsed; the message names file and field."""


def _DefaultPlantConfig() -> MultibodyPlantConfig:
    # Discrete SAP at 1 ms: stable stiff contact and implicit PD for 45 actuators.
    return MultibodyPlantConfig(
        time_step=0.001,
        discrete_contact_approximation="sap",
        contact_model="point",
    )


@dataclass
class RobotConfig:
    """The robot and its initial posture."""

    # Initial pelvis height (m); the legs are bent so that the soles rest on z = 0.
    pelvis_height: float = 1.0185
    # Initial pelvis position in the world x, y (m) and yaw (deg).
    pelvis_xy: list[float] = field(default_factory=lambda: [0.0, 0.0])
    pelvis_yaw_deg: float = 0.0
    # The legs lean back about the ankles by this much (deg, pelvis upright): the reset
    # posture's COM is then 1.2 cm ahead of the sole centres rather than 2.7 cm, which
    # leaves more room before the toes for pushes from behind (models/jaxon ResetPosture).
    lean_back_deg: float = 1.5
    # Joint angle overrides (rad) on top of the reset posture, by joint name.
    initial_joint_positions: dict[str, float] = field(default_factory=dict)
    # Payloads (kg) welded at the hand frames, by side ("right", "left"): a held load
    # without grasp dynamics (sensor calibration, load tests).
    hand_payload_kg: dict[str, float] = field(default_factory=dict)


@dataclass
class ObjectConfig:
    """One task object and the randomization range of its pose."""

    # Which object: box, trash_can, cloth or table (see diagrams/task_objects.py).
    kind: str = ""
    # Nominal position (m) of the object's base frame in the world.
    xyz: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Nominal yaw (deg) about the world z axis.
    yaw_deg: float = 0.0
    # Half-widths of uniform randomization of x, y, z (m) and yaw (deg), drawn with the scenario seed.
    xyz_range: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    yaw_range_deg: float = 0.0
    # Object-specific options (for example {cloth: fem}); see task_objects.py.
    options: dict[str, str] = field(default_factory=dict)


@dataclass
class CameraConfig:
    """The head RGB camera (RgbdSensor with the VTK render engine)."""

    enabled: bool = True
    width: int = 128
    height: int = 96
    # Vertical field of view (deg); 73.7 deg vertical is 90 deg horizontal at 4:3.
    fov_y_deg: float = 73.74
    # Image rate (Hz); images are held between renders.
    rate_hz: float = 10.0
    # VTK backend: "EGL" renders headless.
    backend: str = "EGL"


@dataclass
class VisualizationConfig:
    """Meshcat drawing options (used only when a Meshcat is given)."""

    # Draw contact forces.
    contact_forces: bool = True
    # Meshcat publish period (s).
    publish_period: float = 0.04


@dataclass
class ControllerConfig:
    """Which controller drives the robot in ``wbil sim``."""

    # "standing": joint PD to the initial posture plus static-balance feedforward.
    # "wbc": a scripted joint command through the FootStepCommander and the WholeBodyController.
    # "pose": the pose generators between a scripted operator and the balance layer (below).
    kind: str = "standing"
    # Feedforward update rate (Hz) of the standing controller; standing statics change slowly.
    rate_hz: float = 50.0
    # The scripted joint command for "wbc": hold, squat, hold_load, one_leg, bad_command,
    # press_table.
    script: str = "hold"
    # Rates (Hz) of the WholeBodyController and the FootStepCommander.
    wbc_rate_hz: float = 500.0
    # The most a hand may press down on what it touches (N; .inf: no limit), the
    # WholeBodyController's hand_press_limit (systems/whole_body_controller.py).
    hand_press_limit_n: float = 150.0
    foot_step_rate_hz: float = 30.0
    # "pose": a scripted operator through TargetPoseGenerator -> OptPoseGenerator ->
    # HighFreqPoseGenerator -> FootStepCommander / WholeBodyController. The operator
    # script (systems/scripted_operator.py OPERATOR_SCRIPTS) and the rates (Hz).
    operator_script: str = "reach_and_step"
    target_rate_hz: float = 100.0
    opg_rate_hz: float = 10.0
    hfpg_rate_hz: float = 30.0
    # OPG backend: "sqp" (real time) or "nlp"; the NLP solver: "snopt" or "ipopt".
    opg_backend: str = "sqp"
    opg_nlp_solver: str = "snopt"
    # Task-specific OPG settings (the paper tunes the OPG's weights per task): the COM
    # task's weight (1/m, OptPoseGeneratorParams.com_weight; unset: the OPG's default),
    # and joint ranges (rad, [lower, upper] by joint name) that replace or add to the
    # OPG's joint_limit_overrides (e.g. the knees of the box lift, kept out of the stand).
    opg_com_weight: float | None = None
    # The root (pelvis) orientation task's weight (1/rad, OptPoseGeneratorParams.
    # root_orientation_weight; unset: the OPG's default).
    opg_root_orientation_weight: float | None = None
    opg_joint_limits: dict[str, list[float]] = field(default_factory=dict)
    # The pelvis the HFPG solves the arms from (HighFreqPoseGeneratorParams.arms_pelvis):
    # "balance" (default: the hands hold their world targets wherever the balance
    # controller puts the base) or "opg" (the hands move with the base, a compliance:
    # the cloth task's, whose cloth snags on the cube; docs/opg.md).
    hfpg_arms_pelvis: str = "balance"


@dataclass
class TeleopConfig:
    """Teleoperation options (`wbil teleop`, diagrams/teleop.py)."""

    # Finger locks engaged from the start (right, left): the box task's MSL-hand lock.
    initial_finger_lock: list[bool] = field(default_factory=lambda: [False, False])
    # Simulated seconds after the operator's script ends (scripted operators).
    settle_s: float = 1.0
    # Simulated seconds of an autonomous run (wbil eval); 0: the scenario's duration_s.
    autonomy_duration_s: float = 0.0
    # The scripted operator: "script" (task_demonstrators.py: waypoints in time) or
    # "reactive" (a state machine on the task state, systems/reactive_demonstrator.py;
    # box_lift only), the DAgger expert.
    demonstrator: str = "script"
    # The script demonstrator's deliberate reach error (m, per horizontal axis, drawn per
    # seed; cloth only): its first reach misses by up to this and it then corrects
    # (corrective demonstrations, task_demonstrators.MakeDemonstrator). 0: none.
    approach_error_m: float = 0.0


@dataclass
class TrainingConfig:
    """The task's training settings: what `wbil train` uses on demonstrations recorded
    with this scenario, unless its own options say otherwise (learning/config.py
    TrainConfig; unset: TrainConfig's default)."""

    # TrainConfig.command_hold: the trash can's policy must time its next motion at the
    # demonstrator's stops (docs/learning.md, "The trash can's stalls"); the box's too,
    # but it must also react to what it touches: a hold of 1.0 made it worse there, 0.5
    # is its setting ("The box's hooks").
    command_hold: float | None = None
    # TrainConfig.command_hold_joints: "all", "hands" (the hold holds the finger
    # commands only), "hands_and_stops" (and every joint's where the hold starts at a
    # stop of the demonstrator) or "hands_and_grasp_stops" (at its stops with the fingers
    # closed only).
    command_hold_joints: str | None = None
    # TrainConfig.layout_latent_weight: the weight of the loss that makes the image
    # latent tell the object's layout (the cloth's reach, docs/learning.md "The cloth's
    # reach with a layout-supervised latent").
    layout_latent_weight: float | None = None
    # TrainConfig.layout_latent_target: "place", or "place_and_grasp_offset" (the cloth's
    # tab offset from the grasp point too).
    layout_latent_target: str | None = None
    # TrainConfig.onset_weight: the extra loss weight of the demonstrator's motion onsets
    # after its stops (the cloth's stall after the grasp, docs/learning.md "The onset
    # weight"), and TrainConfig.onset_stops: at "all" its stops, the "grasp" ones or the
    # "body" ones (not the close); TrainConfig.onset_joints: "all" the targets of an onset
    # step, or the "body" joints' commands only.
    onset_weight: float | None = None
    onset_stops: str | None = None
    onset_joints: str | None = None
    # TrainConfig.ensemble: how many PB-LSTMs (seeds seed, seed + 1, ...) the policy
    # averages. No scenario sets it: 8 did no better than TrainConfig's 4 on the cloth
    # (docs/learning.md, "An ensemble of 8 on the cloth").
    ensemble: int | None = None
    # TrainConfig.select_members: keep this many of the ensemble's networks, those whose
    # mean aims best in a free run on the demonstrations (learning/member_selection.py).
    # No scenario sets it: 4 of 6 did 52 / 60 on the cloth against the 4's 53 / 60
    # (docs/learning.md, "Keeping the networks that aim").
    select_members: int | None = None
    # TrainConfig.grasp_clock_s: the horizon (s) of the grasp clock in s, per hand the
    # time since its finger command closed (learning/grasp_clock.py; 0: off).
    grasp_clock_s: float | None = None


@dataclass
class PushConfig:
    """An optional impulse at the pelvis (world-frame force held for a duration)."""

    start_s: float = 0.0
    duration_s: float = 0.0
    force: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclass
class Scenario:
    """Everything a simulation run needs, from one YAML file."""

    # Short name, reported in results.
    name: str = ""
    # One line on what the scenario is for.
    description: str = ""
    # Seed for object-pose randomization (overridable from the command line).
    seed: int = 0
    # Default simulated duration (s) of `wbil sim`.
    duration_s: float = 10.0
    # The task of a teleoperation scenario: box_lift, trash_can or cloth ("" for none).
    task: str = ""
    # Drake's MultibodyPlantConfig: time_step, discrete_contact_approximation, contact_model, ...
    plant: MultibodyPlantConfig = field(default_factory=_DefaultPlantConfig)
    # Ground friction coefficient.
    ground_friction: float = 1.0
    robot: RobotConfig = field(default_factory=RobotConfig)
    objects: list[ObjectConfig] = field(default_factory=list)
    camera: CameraConfig = field(default_factory=CameraConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    visualization: VisualizationConfig = field(default_factory=VisualizationConfig)
    pushes: list[PushConfig] = field(default_factory=list)
    teleop: TeleopConfig = field(default_factory=TeleopConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)


OBJECT_KINDS = ("box", "trash_can", "cloth", "table")
CONTROLLER_KINDS = ("standing", "wbc", "pose")


def BuiltinScenarioNames() -> list[str]:
    return sorted(p.name[: -len(SCENARIO_SUFFIX)] for p in SCENARIOS_DIR.glob(f"*{SCENARIO_SUFFIX}"))


def ResolveScenarioPath(name_or_path: str) -> Path:
    """A built-in scenario name, or a path to a YAML file."""
    candidate = SCENARIOS_DIR / f"{name_or_path}{SCENARIO_SUFFIX}"
    if candidate.is_file():
        return candidate
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise ScenarioError(f"{path}: no such scenario file")
        return path
    raise ScenarioError(
        f"unknown scenario '{name_or_path}': not a file, and not one of the built-in scenarios {BuiltinScenarioNames()}"
    )


def _FieldsOf(schema) -> dict[str, object] | None:
    """Field name -> type for a dataclass or a Drake config struct, else None."""
    if dataclasses.is_dataclass(schema):
        hints = typing.get_type_hints(schema)
        return {f.name: hints[f.name] for f in dataclasses.fields(schema)}
    fields = getattr(schema, "__fields__", None)
    if fields is not None:
        return {f.name: f.type for f in fields}
    return None


def _CheckFields(data, schema, where: str, problems: list[str]):
    """Collects unknown fields with their dotted path, recursing through nested schemas."""
    fields = _FieldsOf(schema)
    if fields is None:
        origin = typing.get_origin(schema)
        args = typing.get_args(schema)
        if origin is list and args and isinstance(data, list):
            for i, item in enumerate(data):
                _CheckFields(item, args[0], f"{where}[{i}]", problems)
        elif origin is dict and len(args) == 2 and isinstance(data, dict):
            for key, item in data.items():
                _CheckFields(item, args[1], f"{where}.{key}", problems)
        return
    if not isinstance(data, dict):
        problems.append(f"field '{where or '<top>'}' must be a mapping, got {type(data).__name__}")
        return
    for key, value in data.items():
        path = f"{where}.{key}" if where else str(key)
        if key not in fields:
            problems.append(f"unknown field '{path}' (known: {', '.join(sorted(fields))})")
        else:
            _CheckFields(value, fields[key], path, problems)


def _Validate(scenario: Scenario, source: str):
    def fail(field_name, message):
        raise ScenarioError(f"{source}: field '{field_name}': {message}")

    if scenario.plant.time_step <= 0:
        fail("plant.time_step", "must be positive (wbil simulates a discrete plant)")
    if scenario.duration_s <= 0:
        fail("duration_s", "must be positive")
    for i, obj in enumerate(scenario.objects):
        if obj.kind not in OBJECT_KINDS:
            fail(f"objects[{i}].kind", f"'{obj.kind}' is not one of {list(OBJECT_KINDS)}")
        for name in ("xyz", "xyz_range"):
            if len(getattr(obj, name)) != 3:
                fail(f"objects[{i}].{name}", "needs three numbers")
    for side, mass in scenario.robot.hand_payload_kg.items():
        if side not in ("right", "left"):
            fail(f"robot.hand_payload_kg.{side}", "sides are 'right' and 'left'")
        if not mass > 0:
            fail(f"robot.hand_payload_kg.{side}", "must be a positive mass in kg")
    if len(scenario.robot.pelvis_xy) != 2:
        fail("robot.pelvis_xy", "needs two numbers")
    if scenario.controller.kind not in CONTROLLER_KINDS:
        fail("controller.kind", f"'{scenario.controller.kind}' is not one of {list(CONTROLLER_KINDS)}")
    from wbil.systems.scripted_joint_command import SCRIPTS

    if scenario.controller.script not in SCRIPTS:
        fail("controller.script", f"'{scenario.controller.script}' is not one of {list(SCRIPTS)}")
    from wbil.systems.scripted_operator import OPERATOR_SCRIPTS

    controller = scenario.controller
    if controller.operator_script not in OPERATOR_SCRIPTS:
        fail("controller.operator_script", f"'{controller.operator_script}' is not one of {list(OPERATOR_SCRIPTS)}")
    if not controller.hand_press_limit_n > 0:
        fail("controller.hand_press_limit_n", "must be a positive force in N (.inf: no limit)")
    if controller.opg_backend not in ("sqp", "nlp"):
        fail("controller.opg_backend", f"'{controller.opg_backend}' is not one of ['sqp', 'nlp']")
    if controller.opg_nlp_solver not in ("snopt", "ipopt"):
        fail("controller.opg_nlp_solver", f"'{controller.opg_nlp_solver}' is not one of ['snopt', 'ipopt']")
    if controller.opg_com_weight is not None and not controller.opg_com_weight > 0:
        fail("controller.opg_com_weight", "must be positive")
    if controller.opg_root_orientation_weight is not None and not controller.opg_root_orientation_weight > 0:
        fail("controller.opg_root_orientation_weight", "must be positive")
    from wbil.systems.task_demonstrators import APPROACH_ERROR_TASKS, MAX_APPROACH_ERROR_M

    error = scenario.teleop.approach_error_m
    if not 0.0 <= error <= MAX_APPROACH_ERROR_M:
        fail("teleop.approach_error_m", f"must be within [0, {MAX_APPROACH_ERROR_M}] m, got {error}")
    if error > 0.0 and scenario.task not in APPROACH_ERROR_TASKS:
        fail("teleop.approach_error_m", f"is for the {', '.join(APPROACH_ERROR_TASKS)} demonstrator only")
    hold = scenario.training.command_hold
    if hold is not None and not 0.0 <= hold <= 1.0:
        fail("training.command_hold", "must be within [0, 1]")
    from wbil.learning.config import (
        COMMAND_HOLD_JOINTS,
        LAYOUT_LATENT_TARGETS,
        ONSET_JOINTS,
        ONSET_STOPS,
        TrainConfig,
    )

    training = scenario.training
    if training.ensemble is not None and training.ensemble < 1:
        fail("training.ensemble", "must be a whole number of networks >= 1")
    networks = training.ensemble if training.ensemble is not None else TrainConfig().ensemble
    if training.select_members is not None and not 0 <= training.select_members <= networks:
        fail("training.select_members", f"must be within [0, {networks}] (the ensemble's networks)")
    for name in ("layout_latent_weight", "onset_weight", "grasp_clock_s"):
        weight = getattr(training, name)
        if weight is not None and not (weight >= 0.0 and math.isfinite(weight)):
            fail(f"training.{name}", "must be a finite number >= 0")
    choices = (
        ("command_hold_joints", COMMAND_HOLD_JOINTS),
        ("layout_latent_target", LAYOUT_LATENT_TARGETS),
        ("onset_stops", ONSET_STOPS),
        ("onset_joints", ONSET_JOINTS),
    )
    for name, allowed in choices:
        choice = getattr(training, name)
        if choice is not None and choice not in allowed:
            fail(f"training.{name}", f"'{choice}' is not one of {list(allowed)}")
    from wbil.models.jaxon import JOINT_NAMES

    if controller.hfpg_arms_pelvis not in ("balance", "opg"):
        fail("controller.hfpg_arms_pelvis", "must be 'balance' or 'opg'")
    for name, limits in controller.opg_joint_limits.items():
        if name not in JOINT_NAMES:
            fail(f"controller.opg_joint_limits.{name}", "unknown joint")
        if len(limits) != 2 or not limits[0] < limits[1]:
            fail(f"controller.opg_joint_limits.{name}", "needs [lower, upper] with lower < upper (rad)")
    for rate in ("rate_hz", "wbc_rate_hz", "foot_step_rate_hz", "target_rate_hz", "opg_rate_hz", "hfpg_rate_hz"):
        if not getattr(controller, rate) > 0:
            fail(f"controller.{rate}", "must be positive")
    if scenario.camera.enabled and (scenario.camera.width <= 0 or scenario.camera.height <= 0):
        fail("camera.width", "image size must be positive")
    if scenario.camera.rate_hz <= 0:
        fail("camera.rate_hz", "must be positive")
    for i, push in enumerate(scenario.pushes):
        if len(push.force) != 3:
            fail(f"pushes[{i}].force", "needs three numbers")


def LoadScenarioFromString(text: str, source: str = "<string>") -> Scenario:
    """Parses scenario YAML text; ``source`` names it in errors."""
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise ScenarioError(f"{source}: malformed YAML{where}: {getattr(e, 'problem', e)}") from None
    if data is None:
        data = {}
    problems: list[str] = []
    _CheckFields(data, Scenario, "", problems)
    if problems:
        raise ScenarioError(f"{source}: " + "; ".join(problems))
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text, defaults=Scenario())
    except (RuntimeError, ValueError, TypeError) as e:
        raise ScenarioError(f"{source}: {e}") from None
    _Validate(scenario, source)
    return scenario


# The real-time profile (docs/teleop.md "Real-time budget"), for live operators (Meshcat,
# a device over LCM): the plant stepped at 2 ms (JAXON's own control period) instead of
# 1 ms, and the WholeBodyController at 250 Hz instead of 500 (its model update at 50 Hz).
# On this 2-core machine it ran the trash can and the box lift 1.4-1.6 times faster than
# the defaults: past real time at the machine's faster hours (1.48, 1.30), not at its
# slower (trash 0.72); scripted seeds 0-19: 20 / 20 each. The cloth is refused: it stays at a third of real time
# and its scripted seeds 0-19 did 17 / 20 with a fall (19 / 20, no fall, at 1 ms). Every
# task and policy figure of the docs is measured with the scenarios' own settings.
REALTIME_PLANT_TIME_STEP = 0.002
REALTIME_WBC_RATE_HZ = 250.0
REALTIME_PROFILE_REFUSED_TASKS = ("cloth",)


def RealTimeProfile(scenario: Scenario) -> Scenario:
    """A copy of ``scenario`` with the real-time profile's plant step and WBC rate."""
    if scenario.task in REALTIME_PROFILE_REFUSED_TASKS:
        raise ScenarioError(
            f"{scenario.name}: the real-time profile is not for the {scenario.task} task (at a 2 ms step its "
            "scripted runs missed the grasp and fell; it stays below real time): run it without --realtime-profile"
        )
    fast = copy.deepcopy(scenario)  # nothing shared with the original
    fast.plant.time_step = REALTIME_PLANT_TIME_STEP
    fast.controller.wbc_rate_hz = REALTIME_WBC_RATE_HZ
    return fast


def LoadScenario(name_or_path: str) -> Scenario:
    """Loads a built-in scenario by name or a scenario file by path."""
    path = ResolveScenarioPath(name_or_path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ScenarioError(f"{path}: {e.strerror}") from None
    scenario = LoadScenarioFromString(text, source=str(path))
    if not scenario.name:
        scenario.name = path.name.removesuffix(SCENARIO_SUFFIX).removesuffix(".yaml")
    return scenario
