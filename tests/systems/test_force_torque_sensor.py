import numpy as np
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import MultibodyPlant
from wbil.models.jaxon import AddJaxon
from wbil.systems.force_torque_sensor import ForceTorqueSensor


def _Plant():
    plant = MultibodyPlant(0.001)
    model = AddJaxon(plant)
    plant.Finalize()
    return plant, model


def test_reads_the_reaction_of_its_weld_joint_as_force_then_torque():
    plant, model = _Plant()
    joint = plant.GetJointByName("RARM_FT_SENSOR_WELD", model)
    other = plant.GetJointByName("LLEG_FT_SENSOR_WELD", model)
    dut = ForceTorqueSensor(plant, {"right_wrist": "RARM_FT_SENSOR_WELD", "left_ankle": "LLEG_FT_SENSOR_WELD"}, model)
    context = dut.CreateDefaultContext()
    forces = [SpatialForce(np.zeros(3), np.zeros(3)) for _ in range(plant.num_joints())]
    # The wrist holds the hand up: the parent pushes the child up with 30 N, twists it 1 Nm.
    forces[int(joint.index())] = SpatialForce(np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 30.0]))
    # The ground pushes the sole up with 500 N: the ankle's parent pushes it down.
    forces[int(other.index())] = SpatialForce(np.zeros(3), np.array([0.0, 0.0, -500.0]))
    dut.get_input_port().FixValue(context, forces)
    wrench = dut.GetOutputPort("right_wrist_wrench_measured").Eval(context)
    np.testing.assert_allclose(wrench, [0, 0, -30, 0, 0, -1])
    np.testing.assert_allclose(dut.GetOutputPort("left_ankle_wrench_measured").Eval(context), [0, 0, 500, 0, 0, 0])


def test_rejects_a_joint_whose_child_frame_is_not_the_sensor_frame():
    plant, model = _Plant()
    import pytest

    with pytest.raises(ValueError, match="weld joint"):
        ForceTorqueSensor(plant, {"bad": "RARM_JOINT1"}, model)
