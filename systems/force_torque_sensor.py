"""Six-axis force/torque sensors read from the simulated physics."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, LeafSystem


class ForceTorqueSensor(LeafSystem):
    r"""A strain-gauge-like six-axis sensor at a weld joint of the robot.

    The robot carries each sensor as a weld joint whose child body (the sole,
    the hand) has its origin at the sensor frame S. The plant's joint reaction
    wrench ``F_CJc_Jc`` is what the robot side (parent) applies to the child at
    S; the sensor reports the reaction, the wrench that the child side (and
    what it touches) applies to the robot, expressed in S:

    .. math:: w_S = -F_{CS,S} = [f_x, f_y, f_z, \tau_x, \tau_y, \tau_z]

    Standing on a foot gives a positive :math:`f_z` (the weight above the
    sensor); a load hanging from a hand pulls :math:`f` toward the load. The
    order ``[f, tau]`` follows JSK's hrpsys sensors (Drake's SpatialForce
    stores ``[tau, f]``).

    .. pydrake_system::

        name: ForceTorqueSensor
        input_ports:
        - reaction_forces
        output_ports:
        - wrench_measured

    Args:
        plant: the simulation plant (finalized).
        weld_joint_name: the sensor's weld joint.
        model: the robot's model instance.
    """

    def __init__(self, plant: MultibodyPlant, weld_joint_name: str, model=None):
        super().__init__()
        joint = plant.GetJointByName(weld_joint_name) if model is None else plant.GetJointByName(weld_joint_name, model)
        X_CJc = joint.frame_on_child().GetFixedPoseInBodyFrame()
        if joint.type_name() != "weld" or not X_CJc.IsNearlyIdentity(1e-12):
            raise ValueError(
                f"sensor joint {weld_joint_name}: must be a weld joint whose child frame is the child body's frame"
            )
        self._joint_index = int(joint.index())
        self._reaction_forces_port = self.DeclareAbstractInputPort(
            name="reaction_forces", model_value=AbstractValue.Make([SpatialForce()])
        )
        self.DeclareVectorOutputPort(name="wrench_measured", size=6, calc=self._CalcWrench)

    def _CalcWrench(self, context, output: BasicVector):
        forces = self._reaction_forces_port.Eval(context)
        F_CJc_Jc = forces[self._joint_index]
        wrench = -np.concatenate([F_CJc_Jc.translational(), F_CJc_Jc.rotational()])
        output.SetFromVector(wrench)
