"""The Foot Step Commander: one-leg / two-leg support from the commanded foot heights."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from wbil.models.jaxon import END_EFFECTOR_FRAMES, PELVIS_BODY, MakeControllerPlant, RobotJoints
from wbil.systems.messages import DOUBLE_SUPPORT, LEFT_SUPPORT, RIGHT_SUPPORT, ContactMode


@dataclass
class FootStepCommanderParams:
    """Args of FootStepCommander."""

    # Update period (s); the paper's pose generators run at 30 Hz.
    period: float = 1.0 / 30.0
    # Switch to one-leg support when the commanded feet differ in height by more than this (m).
    lift_threshold: float = 0.06
    # Back to two legs only when the feet are level within this (m) ...
    level_threshold: float = 0.01
    # ... and their x positions (in the pelvis frame) are this close (m).
    x_threshold: float = 0.05
    # Minimum time (s) between two switches, against chatter.
    min_dwell: float = 0.5


def FeetDifference(X_PLeftFoot, X_PRightFoot) -> tuple[float, float]:
    """(dz, dx): height and forward offset (m) of the left foot over the right, in the feet's
    own frames (averaged both ways): the commanded pelvis may be tilted (the OPG rolls it
    to lift a foot), which would shrink a difference measured in its frame."""
    L_in_R = (X_PRightFoot.inverse() @ X_PLeftFoot).translation()
    R_in_L = (X_PLeftFoot.inverse() @ X_PRightFoot).translation()
    return float(0.5 * (L_in_R[2] - R_in_L[2])), float(0.5 * (L_in_R[0] - R_in_L[0]))


class FootStepCommander(LeafSystem):
    """Switches the contact mode from the commanded posture (paper, "Foot Step Commander").

    Forward kinematics of the joint command gives both feet in the pelvis frame.
    When their height difference exceeds ``lift_threshold`` the lower foot becomes
    the only support; two-leg support returns only when the feet are level again
    (``level_threshold``) and their x positions are close (``x_threshold``). The
    two thresholds and a minimum dwell time give hysteresis against chatter.

    The output tells the optimization pose generator which links carry contact
    wrenches (``ContactMode.contact_links()``) and the WholeBodyController the
    commanded foot poses (in the pelvis frame).

    .. pydrake_system::

        name: FootStepCommander
        input_ports:
        - q_command
        output_ports:
        - contact_mode

    Args:
        params: FootStepCommanderParams.
        q_initial: the initial joint command (wbil joint order), which sets the initial mode.
    """

    def __init__(self, params: FootStepCommanderParams | None = None, q_initial: np.ndarray | None = None):
        super().__init__()
        self._params = params or FootStepCommanderParams()
        self._plant, model = MakeControllerPlant()
        self._context = self._plant.CreateDefaultContext()
        self._joints = RobotJoints(self._plant, model)
        self._pelvis = self._plant.GetBodyByName(PELVIS_BODY, model)
        self._feet = [self._plant.GetFrameByName(END_EFFECTOR_FRAMES[f], model) for f in ("left_foot", "right_foot")]
        self._q_command_port = self.DeclareVectorInputPort(name="q_command", size=self._joints.num_joints)
        initial = ContactMode()
        if q_initial is not None:
            initial = self.NextMode(initial, np.asarray(q_initial, dtype=float), time=0.0)
            initial.switches = 0
        self._mode_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        self.DeclareStateOutputPort("contact_mode", self._mode_index)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_sec=self._params.period, offset_sec=0.0, update=self._Update)

    def FeetInPelvis(self, q_command: np.ndarray):
        """(X_PLeftFoot, X_PRightFoot) for a joint command."""
        q = self._joints.SetJointPositions(self._joints.ResetPositions(), q_command)
        self._plant.SetPositions(self._context, q)
        P = self._pelvis.body_frame()
        return tuple(frame.CalcPose(self._context, P) for frame in self._feet)

    def NextMode(self, previous: ContactMode, q_command: np.ndarray, time: float) -> ContactMode:
        """The mode after seeing ``q_command`` at ``time`` (pure function of its inputs)."""
        params = self._params
        X_PL, X_PR = self.FeetInPelvis(q_command)
        dz, dx = FeetDifference(X_PL, X_PR)
        mode = previous.mode
        may_switch = time - previous.switch_time >= params.min_dwell or previous.switches == 0
        if mode == DOUBLE_SUPPORT:
            if abs(dz) > params.lift_threshold and may_switch:
                mode = RIGHT_SUPPORT if dz > 0 else LEFT_SUPPORT
        elif abs(dz) < params.level_threshold and abs(dx) < params.x_threshold and may_switch:
            mode = DOUBLE_SUPPORT
        switched = mode != previous.mode
        return ContactMode(
            mode=mode,
            X_PLeftFoot=X_PL,
            X_PRightFoot=X_PR,
            switches=previous.switches + int(switched),
            switch_time=time if switched else previous.switch_time,
        )

    def _Update(self, context, state):
        q_command = self._q_command_port.Eval(context)
        previous = context.get_abstract_state(self._mode_index).get_value()
        if not np.all(np.isfinite(q_command)):
            return  # Keep the last mode; the WholeBodyController rejects the command.
        state.get_mutable_abstract_state(self._mode_index).set_value(
            self.NextMode(previous, q_command, context.get_time())
        )
