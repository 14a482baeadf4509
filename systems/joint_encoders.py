"""Joint encoders: the robot's joint positions and velocities in wbil's joint order."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem
from wbil.models.jaxon import RobotJoints


class JointEncoders(LeafSystem):
    """Reads joint angles and rates from the robot's model-instance state.

    Outputs are in the documented joint order of ``wbil.models.jaxon``
    (33 body joints, then both hands). Optional quantization models an encoder's
    resolution.

    .. pydrake_system::

        name: JointEncoders
        input_ports:
        - state
        output_ports:
        - q_measured
        - v_measured

    Args:
        joints: the RobotJoints map of the simulation plant.
        resolution: encoder quantum (rad); 0 for exact readings.
    """

    def __init__(self, joints: RobotJoints, resolution: float = 0.0):
        super().__init__()
        self._joints = joints
        self._resolution = float(resolution)
        nq, nv = joints.num_model_positions, joints.num_model_velocities
        self._state_port = self.DeclareVectorInputPort(name="state", size=nq + nv)
        self.DeclareVectorOutputPort(name="q_measured", size=joints.num_joints, calc=self._CalcPositions)
        self.DeclareVectorOutputPort(name="v_measured", size=joints.num_joints, calc=self._CalcVelocities)

    def _CalcPositions(self, context, output: BasicVector):
        x = self._state_port.Eval(context)
        q = x[self._joints.q_model_index]
        if self._resolution > 0:
            q = np.round(q / self._resolution) * self._resolution
        output.SetFromVector(q)

    def _CalcVelocities(self, context, output: BasicVector):
        x = self._state_port.Eval(context)
        output.SetFromVector(x[self._joints.num_model_positions + self._joints.v_model_index])
