"""Structured messages passed between wbil's systems (abstract-valued ports)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

# Contact modes of the Foot Step Commander.
DOUBLE_SUPPORT = "double"
LEFT_SUPPORT = "left"  # standing on the left foot, the right foot swings
RIGHT_SUPPORT = "right"

FOOT_SIDES = ("left", "right")


@dataclass
class ContactMode:
    """Which feet carry the robot, and where the commanded posture puts the feet.

    ``X_PLeftFoot`` / ``X_PRightFoot`` are the feet's poses in the pelvis frame P
    in the commanded posture (forward kinematics of the joint command). The
    WholeBodyController anchors them in the world at the support feet.
    """

    mode: str = DOUBLE_SUPPORT
    X_PLeftFoot: RigidTransform = field(default_factory=RigidTransform)
    X_PRightFoot: RigidTransform = field(default_factory=RigidTransform)
    # Number of mode switches so far (for chatter checks).
    switches: int = 0
    # Time (s) of the last switch.
    switch_time: float = 0.0

    @property
    def supports(self) -> tuple[bool, bool]:
        """(left in support, right in support)."""
        return (self.mode != RIGHT_SUPPORT, self.mode != LEFT_SUPPORT)

    def contact_links(self) -> list[str]:
        """The feet that carry contact wrenches (for the optimization pose generator)."""
        left, right = self.supports
        return [side for side, on in zip(FOOT_SIDES, (left, right), strict=True) if on]


@dataclass
class WbcStatus:
    """What the WholeBodyController did on its last tick."""

    # Support phase: double, shift_to_left, left, landing_right, shift_to_double, ...
    phase: str = "double"
    # The last joint command was rejected (non-finite or wrong size) and the last good one held.
    command_rejected: bool = False
    rejected_count: int = 0
    # Joints clamped to their position limits on the last tick.
    clamped_joints: int = 0
    fell: bool = False
    # Wall time of the last tick (ms).
    step_ms: float = 0.0
    # Wrench distribution QP solved (False: fell back to the least-norm split).
    qp_success: bool = True
    # Measured and target quantities (world frame).
    p_WCom: np.ndarray = field(default_factory=lambda: np.zeros(3))
    p_WCom_target: np.ndarray = field(default_factory=lambda: np.zeros(3))
    p_WZmp: np.ndarray = field(default_factory=lambda: np.zeros(3))
    p_WDcm: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # COM offset (xy) from the measured hand forces.
    com_offset_load: np.ndarray = field(default_factory=lambda: np.zeros(2))
    # Feet carrying weight according to the ankle sensors (left, right).
    feet_loaded: tuple[bool, bool] = (True, True)
    # The environment's upward force on each hand (N, left, right; the press limit's
    # input) and each hand's upward yield from that limit (m).
    hand_press_n: tuple[float, float] = (0.0, 0.0)
    hand_yield_m: tuple[float, float] = (0.0, 0.0)


# End-effector names used by the pose generators (keys of EndEffectorTargets.X_W and
# PoseSolution.wrenches); their frames are models/jaxon END_EFFECTOR_FRAMES.
END_EFFECTORS = ("right_hand", "left_hand", "right_foot", "left_foot")


@dataclass
class EndEffectorTargets:
    """World-frame targets from the TargetPoseGenerator for the pose generators.

    ``X_W`` maps each name of ``END_EFFECTORS`` to the desired pose of its frame
    (RightHand, LeftHand, RightFoot, LeftFoot). ``R_WHead`` / ``R_WRoot`` are the
    head (camera) and root (pelvis) orientation targets, weighted lightly by the OPG.
    ``fixed`` names the links held at their latched pose. ``valid`` is False until
    the generator has latched its start poses (consumers then hold their posture).
    """

    X_W: dict[str, RigidTransform] = field(default_factory=dict)
    R_WHead: RotationMatrix = field(default_factory=RotationMatrix)
    R_WRoot: RotationMatrix = field(default_factory=RotationMatrix)
    fixed: tuple[str, ...] = ()
    valid: bool = False
    # Bumped on every (re)start latch, so downstream generators can re-latch too.
    epoch: int = 0
    time: float = 0.0


@dataclass
class PoseSolution:
    """A whole-body posture from a pose generator (OPG or HFPG), with its status.

    ``q`` holds the joint angles in wbil's joint order (models/jaxon JOINT_NAMES,
    fingers included); ``X_WPelvis`` the floating base. ``wrenches`` maps each end
    effector carrying a contact or exerted wrench to its 6-vector [torque; force]
    in the world frame, about the end-effector frame's origin, as applied *to the
    robot* by the environment. When ``held`` is True the posture is the last good
    one, kept because this tick failed; ``status`` says why.
    """

    q: np.ndarray = field(default_factory=lambda: np.zeros(0))
    X_WPelvis: RigidTransform = field(default_factory=RigidTransform)
    wrenches: dict[str, np.ndarray] = field(default_factory=dict)
    contact_links: tuple[str, ...] = ("left_foot", "right_foot")
    success: bool = False
    held: bool = False
    status: str = "no solution yet"
    solver: str = ""
    iterations: int = 0
    solve_ms: float = 0.0
    failures: int = 0
    time: float = 0.0


# Button order of OperatorState.buttons: the left controller's buttons 1-5 (Lb-1 ..
# Lb-5), then the right controller's (Rb-1 .. Rb-5), as named in the paper's button table.
OPERATOR_BUTTONS = tuple(f"Lb-{i}" for i in range(1, 6)) + tuple(f"Rb-{i}" for i in range(1, 6))


@dataclass
class OperatorState:
    """What TABLIS measures of the operator (the TablisSource's output).

    ``X_C`` maps each name of ``END_EFFECTORS`` to the operator's end-effector pose
    (hand tips and feet, jaxon_facts.md "TABLIS") in the cockpit frame C: a frame
    fixed to the cockpit, z up, x forward from the seated operator. Only
    displacements from a latched start matter downstream, so C's origin is free.
    """

    X_C: dict[str, RigidTransform] = field(default_factory=dict)
    # Trigger values (left, right) of the hand controllers, 0 (released) .. 1 (pulled).
    triggers: tuple[float, float] = (0.0, 0.0)
    # Ten buttons, pressed = True, in the order of OPERATOR_BUTTONS.
    buttons: tuple[bool, ...] = (False,) * 10
    # Time (s) the operator was measured.
    time: float = 0.0
    # False while the device streams nothing usable (not connected, calibrating).
    valid: bool = False


@dataclass
class TablisCommand:
    """What the TABLIS interface tells the TargetPoseGenerator (and HFPG) from the buttons.

    Restart requests are a counter rather than a flag so that a request survives
    sample-and-hold between systems running at different rates: every increment is
    one request, however many ticks it stays visible.
    """

    # Number of start/restart requests so far (Rb-1); each increment re-latches the
    # operator's and the robot's start poses.
    restart_count: int = 0
    # Control paused (Lb-1): the targets hold still while the operator moves.
    paused: bool = False
    # Names of END_EFFECTORS whose targets are held where they are, ignoring the operator.
    fixed: tuple[str, ...] = ()
    # Rotates the operator's frame: operator displacements and rotations are turned by
    # this rotation before they are applied to the robot (for easier maneuvering).
    rotation: RotationMatrix = field(default_factory=RotationMatrix)
    # Finger joint angles (rad), 12-vector in wbil's finger order (models/jaxon
    # HAND_JOINT_NAMES: right hand then left hand), from the triggers.
    q_fingers: np.ndarray = field(default_factory=lambda: np.zeros(12))
    # Number of reset-pose requests so far (Lb-2 + Lb-3): the robot goes back to its
    # initial posture, and control restarts from there.
    reset_count: int = 0
    # Recording (Rb-2 + Rb-3 toggles it): True from a record start to its stop.
    # ``record_count`` counts the toggles (odd while recording).
    recording: bool = False
    record_count: int = 0
    # Fingers held at their locked angles (right, left), for the box task.
    finger_lock: tuple[bool, bool] = (False, False)
    time: float = 0.0


@dataclass
class OperatorFeedback:
    """Force feedback from the robot to the operator (the TablisSource's input).

    ``wrenches`` maps each name of ``END_EFFECTORS`` to the 6-vector [torque; force]
    (N m, N) that the environment applies to that robot end effector, expressed in the
    cockpit frame C and already multiplied by ``gain`` (lowered in one-leg mode, as in
    the paper). A real device renders -force against the operator's hand or foot.
    """

    wrenches: dict[str, np.ndarray] = field(default_factory=dict)
    gain: float = 1.0
    time: float = 0.0


@dataclass
class TablisSourceStatus:
    """How an operator source is doing (the ``source_status`` port of a TablisSource)."""

    # Operator samples accepted / rejected (malformed, non-finite, out of order).
    received: int = 0
    rejected: int = 0
    # No usable input for longer than the source's stale timeout (the output is then
    # marked invalid, and the TargetPoseGenerator holds its targets).
    stale: bool = False
    # Number of times the stream went stale.
    stale_events: int = 0
    # Context time (s) of the last accepted sample; -1 before the first.
    last_receive_time: float = -1.0
    # A human-readable line on the last problem ("" when none).
    last_error: str = ""
