import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from wbil.models.jaxon import AddJaxon, ResetPosture, RobotJoints
from wbil.systems.joint_encoders import JointEncoders


def test_outputs_follow_wbil_joint_order():
    plant = MultibodyPlant(0.001)
    model = AddJaxon(plant)
    plant.Finalize()
    joints = RobotJoints(plant, model)
    dut = JointEncoders(joints, resolution=0.0)
    context = dut.CreateDefaultContext()
    plant_context = plant.CreateDefaultContext()
    q_expected = joints.FromDict(ResetPosture())
    plant.SetPositions(plant_context, joints.SetJointPositions(joints.ResetPositions(), q_expected))
    v = np.zeros(plant.num_velocities())
    v[joints.v_index] = np.arange(45) * 0.01
    plant.SetVelocities(plant_context, v)
    dut.get_input_port().FixValue(context, plant.GetPositionsAndVelocities(plant_context, model))
    np.testing.assert_allclose(dut.GetOutputPort("q_measured").Eval(context), q_expected)
    np.testing.assert_allclose(dut.GetOutputPort("v_measured").Eval(context), np.arange(45) * 0.01)
    knee = joints.index("RLEG_JOINT3")
    assert dut.GetOutputPort("q_measured").Eval(context)[knee] > 0.1


def test_quantization():
    plant = MultibodyPlant(0.001)
    model = AddJaxon(plant)
    plant.Finalize()
    joints = RobotJoints(plant, model)
    dut = JointEncoders(joints, resolution=0.01)
    context = dut.CreateDefaultContext()
    x = np.zeros(joints.num_model_positions + joints.num_model_velocities)
    x[joints.q_model_index[0]] = 0.123456
    dut.get_input_port().FixValue(context, x)
    assert dut.GetOutputPort("q_measured").Eval(context)[0] == 0.12
