"""A simple standing controller: joint PD to a posture plus static-balance feedforward."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import LeafSystem
from wbil.models.jaxon import END_EFFECTOR_FRAMES, MakeControllerPlant, RobotJoints


@dataclass
class StandingControllerParams:
    """Args of StandingController."""

    # Feedforward update period (s); the torque is held between updates.
    period: float = 0.02
    # Weight of contact moments relative to forces when the load is shared by the feet.
    moment_weight: float = 10.0


class StandingController(LeafSystem):
    r"""Holds a posture on both feet: the plant's implicit joint PD tracks
    ``q_desired`` while the feedforward torque balances gravity statically.

    The feedforward solves the floating-base statics with both soles in
    contact. With :math:`\tau_g(q)` the generalized gravity force and
    :math:`J_L, J_R` the soles' spatial-velocity Jacobians (world frame, at
    the foot frames), equilibrium :math:`0 = \tau_g + B u + J^T F` has six
    unactuated rows that fix the total contact wrench. The contact wrenches
    :math:`F = [F_L; F_R]` are the weighted least-norm deviation from an even
    split that satisfies them; the joint torques are then
    :math:`u = -B^T (\tau_g + J^T F)`, clipped to the effort limits.

    The robot state comes from the simulation (encoders for the joints, the
    simulator's pelvis pose where a real robot would run an IMU/kinematics
    estimator).

    .. pydrake_system::

        name: StandingController
        input_ports:
        - state
        output_ports:
        - desired_state
        - actuation
        - contact_wrenches

    Args:
        q_desired: joint angles (rad) in wbil's joint order.
        params: StandingControllerParams.
    """

    def __init__(self, q_desired: np.ndarray, params: StandingControllerParams | None = None):
        super().__init__()
        self._params = params or StandingControllerParams()
        self._plant, model = MakeControllerPlant()
        self._plant_context = self._plant.CreateDefaultContext()
        self._joints = RobotJoints(self._plant, model)
        q_desired = np.asarray(q_desired, dtype=float)
        if q_desired.shape != (self._joints.num_joints,):
            raise ValueError(f"q_desired needs {self._joints.num_joints} joint angles, got {q_desired.shape}")
        self._x_desired = np.concatenate([q_desired, np.zeros_like(q_desired)])
        self._foot_frames = [self._plant.GetFrameByName(END_EFFECTOR_FRAMES[f]) for f in ("left_foot", "right_foot")]
        self._B = self._plant.MakeActuationMatrix()
        self._effort_limit = self._joints.effort_limit
        nx = self._plant.num_multibody_states()
        nu = self._plant.num_actuators()

        self._state_port = self.DeclareVectorInputPort(name="state", size=nx)
        # The posture is state, published by a state output port: no Python call per plant step.
        self._x_desired_index = self.DeclareDiscreteState(self._x_desired)
        self._tau_index = self.DeclareDiscreteState(nu)
        self._wrench_index = self.DeclareDiscreteState(12)
        self.DeclareStateOutputPort("desired_state", self._x_desired_index)
        self.DeclareStateOutputPort("actuation", self._tau_index)
        self.DeclareStateOutputPort("contact_wrenches", self._wrench_index)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self._params.period, offset_sec=0.0, update=self._UpdateFeedforward
        )
        self.DeclareInitializationDiscreteUpdateEvent(update=self._UpdateFeedforward)

    @property
    def joints(self) -> RobotJoints:
        return self._joints

    def StaticFeedforward(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint torques (actuator order) and contact wrenches [F_L; F_R] ([tau, f] each, world)."""
        plant, context = self._plant, self._plant_context
        plant.SetPositionsAndVelocities(context, x)
        plant.SetVelocities(context, np.zeros(plant.num_velocities()))
        tau_g = plant.CalcGravityGeneralizedForces(context)
        W = plant.world_frame()
        J = np.vstack(
            [
                plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, frame, np.zeros(3), W, W)
                for frame in self._foot_frames
            ]
        )
        base = self._joints.floating_v
        A = J[:, base].T  # 6 x 12
        b = -tau_g[base]
        weight = np.tile(np.r_[np.full(3, self._params.moment_weight), np.ones(3)], 2)
        W_inv = np.diag(1.0 / weight)
        F_even = np.zeros(12)
        weight_force = -tau_g[base][5] / 2.0
        F_even[5] = F_even[11] = weight_force
        F = F_even + W_inv @ A.T @ np.linalg.solve(A @ W_inv @ A.T, b - A @ F_even)
        u = -self._B.T @ (tau_g + J.T @ F)
        return np.clip(u, -self._effort_limit, self._effort_limit), F

    def _UpdateFeedforward(self, context, discrete_state):
        x = self._state_port.Eval(context)
        if not np.all(np.isfinite(x)):
            return  # Hold the last good torque.
        u, F = self.StaticFeedforward(x)
        discrete_state.set_value(self._tau_index, u)
        discrete_state.set_value(self._wrench_index, F)
