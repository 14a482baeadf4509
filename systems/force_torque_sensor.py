"""Six-axis force/torque sensors read from the simulated physics."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import LeafSystem, ValueProducer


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

    One system reads all of the robot's sensors from one evaluation of the plant's
    reaction forces (a list of every joint's wrench, costly to hand to Python), so
    each sensor has an output port ``<name>_wrench_measured``.

    .. pydrake_system::

        name: ForceTorqueSensor
        input_ports:
        - reaction_forces
        output_ports:
        - <name>_wrench_measured (one per sensor)

    Args:
        plant: the simulation plant (finalized).
        sensors: sensor name -> its weld joint (for example models/jaxon FORCE_SENSORS).
        model: the robot's model instance.
    """

    def __init__(self, plant: MultibodyPlant, sensors: dict[str, str], model=None):
        super().__init__()
        self._joint_indices = []
        for weld_joint_name in sensors.values():
            joint = (
                plant.GetJointByName(weld_joint_name) if model is None else plant.GetJointByName(weld_joint_name, model)
            )
            X_CJc = joint.frame_on_child().GetFixedPoseInBodyFrame()
            if joint.type_name() != "weld" or not X_CJc.IsNearlyIdentity(1e-12):
                raise ValueError(
                    f"sensor joint {weld_joint_name}: must be a weld joint whose child frame is the child body's frame"
                )
            self._joint_indices.append(int(joint.index()))
        self._reaction_forces_port = self.DeclareAbstractInputPort(
            name="reaction_forces", model_value=AbstractValue.Make([SpatialForce()])
        )
        self._wrenches_cache = self.DeclareCacheEntry(
            description="wrenches",
            value_producer=ValueProducer(
                allocate=AbstractValue.Make(np.zeros((len(sensors), 6))).Clone, calc=self._CalcWrenches
            ),
            prerequisites_of_calc={self._reaction_forces_port.ticket()},
        )
        for k, name in enumerate(sensors):
            self.DeclareVectorOutputPort(
                name=f"{name}_wrench_measured",
                size=6,
                calc=lambda context, output, k=k: output.SetFromVector(self._wrenches_cache.Eval(context)[k]),
                prerequisites_of_calc={self._wrenches_cache.ticket()},
            )

    def _CalcWrenches(self, context, value):
        forces = self._reaction_forces_port.Eval(context)
        wrenches = np.empty((len(self._joint_indices), 6))
        for k, index in enumerate(self._joint_indices):
            F_CJc_Jc = forces[index]
            wrenches[k, :3] = -F_CJc_Jc.translational()
            wrenches[k, 3:] = -F_CJc_Jc.rotational()
        value.set_value(wrenches)
