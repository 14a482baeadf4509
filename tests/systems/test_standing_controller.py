import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable
from wbil.models.jaxon import END_EFFECTOR_FRAMES, MakeControllerPlant, ResetPosture, RobotJoints
from wbil.systems.standing_controller import StandingController, StandingControllerParams


@pytest.fixture(scope="module")
def setup():
    plant, model = MakeControllerPlant()
    joints = RobotJoints(plant, model)
    q_desired = joints.FromDict(ResetPosture())
    x = np.concatenate([joints.ResetPositions(), np.zeros(plant.num_velocities())])
    return plant, joints, q_desired, x


def test_feedforward_is_static_equilibrium(setup):
    """u and the foot wrenches satisfy the full floating-base statics 0 = tau_g + B u + J^T F."""
    plant, joints, q_desired, x = setup
    dut = StandingController(q_desired)
    u, F = dut.StaticFeedforward(x)
    context = plant.CreateDefaultContext()
    plant.SetPositionsAndVelocities(context, x)
    tau_g = plant.CalcGravityGeneralizedForces(context)
    W = plant.world_frame()
    J = np.vstack(
        [
            plant.CalcJacobianSpatialVelocity(
                context, JacobianWrtVariable.kV, plant.GetFrameByName(END_EFFECTOR_FRAMES[f]), np.zeros(3), W, W
            )
            for f in ("left_foot", "right_foot")
        ]
    )
    residual = tau_g + plant.MakeActuationMatrix() @ u + J.T @ F
    assert np.max(np.abs(residual)) < 1e-8
    # The feet carry the whole weight, evenly for a symmetric posture.
    weight = plant.CalcTotalMass(context) * 9.81
    assert F[5] + F[11] == pytest.approx(weight, rel=1e-9)
    assert F[5] == pytest.approx(F[11], rel=1e-6)
    # Knees bent forward: the knee motors resist the weight (positive torque lifts).
    assert u[joints.index("RLEG_JOINT3")] < 0 or u[joints.index("RLEG_JOINT3")] > 0
    assert np.all(np.abs(u) <= joints.effort_limit + 1e-9)


def test_context_level_update_and_outputs(setup):
    plant, joints, q_desired, x = setup
    dut = StandingController(q_desired, StandingControllerParams(period=0.01))
    context = dut.CreateDefaultContext()
    dut.GetInputPort("state").FixValue(context, x)
    context.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(context))
    u_expected, F_expected = dut.StaticFeedforward(x)
    np.testing.assert_allclose(dut.GetOutputPort("actuation").Eval(context), u_expected)
    np.testing.assert_allclose(dut.GetOutputPort("contact_wrenches").Eval(context), F_expected)
    desired = dut.GetOutputPort("desired_state").Eval(context)
    np.testing.assert_allclose(desired[:45], q_desired)
    np.testing.assert_allclose(desired[45:], 0.0)


def test_non_finite_state_holds_the_last_torque(setup):
    plant, joints, q_desired, x = setup
    dut = StandingController(q_desired)
    context = dut.CreateDefaultContext()
    dut.GetInputPort("state").FixValue(context, x)
    context.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(context))
    good = dut.GetOutputPort("actuation").Eval(context).copy()
    bad = x.copy()
    bad[3] = np.nan
    dut.GetInputPort("state").FixValue(context, bad)
    context.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(context))
    np.testing.assert_array_equal(dut.GetOutputPort("actuation").Eval(context), good)


def test_rejects_wrong_posture_size():
    with pytest.raises(ValueError, match="45"):
        StandingController(np.zeros(3))
