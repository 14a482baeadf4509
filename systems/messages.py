"""Structured messages passed between wbil's systems (abstract-valued ports)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform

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
