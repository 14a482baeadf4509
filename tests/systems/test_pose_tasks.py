"""Every task and constraint Jacobian of the OPG (the SQP backend's linearization) and the
NLP backend's gradients, checked against finite differences."""

import time

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.tree import JacobianWrtVariable
from wbil.systems.messages import ContactMode
from wbil.systems.opt_pose_generator import OptPoseGenerator, OptPoseGeneratorParams
from wbil.systems.pose_tasks import (
    ClosestPointsOnSegments,
    Configuration,
    LeftJacobianInverse,
    RotationExp,
    RotationLog,
)

STEP = 1e-6


@pytest.fixture(scope="module")
def setup():
    """A problem with every term active, at a perturbed, unbalanced configuration."""
    opg = OptPoseGenerator(OptPoseGeneratorParams(backend="nlp"))
    targets = opg.TargetsFromSolution()
    for hand, offset, rpy in (
        ("right_hand", [0.2, 0.05, -0.1], [0.3, -0.2, 0.1]),
        ("left_hand", [0.1, 0, 0.1], [0, 0, 0]),
    ):
        X = targets.X_W[hand]
        targets.X_W[hand] = RigidTransform(
            RollPitchYaw(rpy).ToRotationMatrix() @ X.rotation(), X.translation() + offset
        )
    targets.R_WRoot = RollPitchYaw(0.1, 0.2, -0.1).ToRotationMatrix()
    targets.R_WHead = RollPitchYaw(0.0, 0.5, 0.2).ToRotationMatrix()
    problem = opg.problem
    rng = np.random.default_rng(7)
    x0 = opg.ToConfiguration(opg.InitialSolution(), ())
    x0 = x0.Integrate(rng.normal(0.0, 0.15, opg.model.num_theta))
    references = {"right_hand": np.r_[1.0, -2.0, 0.5, 10.0, -5.0, -80.0]}
    problem.Setup(targets, ("right_foot", "left_foot"), references, x0)
    w = problem.InitialWrenches({}) + rng.normal(0.0, 20.0, (len(problem.wrench_names), 6))
    x = Configuration(opg.model, x0.q, problem.wrench_names, w)
    return opg, problem, x


def _Terms(problem):
    terms = [(type(t).__name__ + ":" + getattr(t, "frame_name", ""), t, t.compute_error) for t in problem.tasks]
    terms += [
        (type(c).__name__ + ":" + getattr(c, "part", ""), c, c.compute_value) for c in problem.nonlinear_constraints
    ]
    terms += [(type(c).__name__, c, c.compute_value) for c in problem.linear_constraints + [problem.target_wrench]]
    terms.append(("WrenchBalanceTask", problem.balance_task, problem.balance_task.compute_error))
    return terms


def test_every_term_jacobian_matches_finite_differences(setup):
    opg, problem, x = setup
    nt, nw = opg.model.num_theta, x.num_wrench
    names = []
    for name, term, evaluate in _Terms(problem):
        J_theta, J_w = term.compute_jacobian(x)
        value = evaluate(x)
        assert J_theta.shape == (len(value), nt) and J_w.shape == (len(value), nw), name
        fd_theta = np.column_stack(
            [(evaluate(x.Integrate(STEP * e)) - evaluate(x.Integrate(-STEP * e))) / (2 * STEP) for e in np.eye(nt)]
        )
        zero = np.zeros(nt)
        fd_w = np.column_stack(
            [
                (evaluate(x.Integrate(zero, STEP * e)) - evaluate(x.Integrate(zero, -STEP * e))) / (2 * STEP)
                for e in np.eye(nw)
            ]
        )
        scale = max(1.0, np.max(np.abs(fd_theta), initial=0.0))
        np.testing.assert_allclose(J_theta, fd_theta, atol=1e-5 * scale, err_msg=name)
        np.testing.assert_allclose(J_w, fd_w, atol=1e-6 * max(1.0, np.max(np.abs(fd_w), initial=0.0)), err_msg=name)
        if term.depends_on_wrench:
            np.testing.assert_allclose(term.compute_wrench_jacobian(x), J_w, err_msg=name)
        names.append(name)
    # The statics terms are really there (with wrench columns) and so are the constraints.
    for expected in (
        "JointTorqueTask",
        "WrenchBalanceConstraint",
        "JointTorqueLimit",
        "LinkDistanceConstraint",
        "RootHeightConstraint",
        "ContactWrenchCone",
        "ContactPoseConstraint:orientation",
        "ComTask",
    ):
        assert any(n.startswith(expected) for n in names), expected


def test_generalized_force_matches_plant_inverse_dynamics(setup):
    """G = tau_g + sum J^T w (the statics every torque term uses) is the plant's own static
    inverse dynamics with the wrenches applied as external spatial forces, negated."""
    opg, _, x = setup
    plant = opg.model.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, x.q)
    forces = _ExternalForces(plant, context, opg.model, x)
    tau_id = plant.CalcInverseDynamics(context, np.zeros(plant.num_velocities()), forces)
    G = x.GeneralizedForce()
    np.testing.assert_allclose(-tau_id[opg.model.theta_v], G, rtol=1e-9, atol=1e-9 * np.max(np.abs(G)))


def _ExternalForces(plant, context, model, x):
    from pydrake.multibody.math import SpatialForce
    from pydrake.multibody.tree import MultibodyForces

    forces = MultibodyForces(plant)
    plant.CalcForceElementsContribution(context, forces)  # gravity
    for k, name in enumerate(x.wrench_names):
        frame = model.frames[name]
        body = frame.body()
        R_WB = body.EvalPoseInWorld(context).rotation()
        p_BQ_W = R_WB @ frame.GetFixedPoseInBodyFrame().translation()
        body.AddInForce(context, p_BQ_W, SpatialForce(x.w[k, :3], x.w[k, 3:]), plant.world_frame(), forces)
    return forces


def test_torque_gradient_is_analytic_and_cheaper_than_finite_differences(setup):
    opg, _, x = setup
    model = opg.model
    start = time.perf_counter()
    for _ in range(20):
        Configuration(model, x.q, x.wrench_names, x.w).GeneralizedForceJacobian()
    analytic_ms = (time.perf_counter() - start) / 20 * 1e3
    start = time.perf_counter()
    for _ in range(3):
        np.column_stack([x.Integrate(STEP * e).GeneralizedForce() for e in np.eye(model.num_theta)])
    fd_ms = (time.perf_counter() - start) / 3 * 1e3
    print(f"torque gradient: analytic {analytic_ms:.2f} ms, forward differences {fd_ms:.2f} ms")
    assert analytic_ms < fd_ms


def test_nlp_costs_and_constraints_gradients_match_finite_differences(setup):
    opg, problem, x = setup
    prog, q, w_hat, scale = opg._nlp.Build(problem, x)
    rng = np.random.default_rng(3)
    z0 = np.concatenate([x.q, x.w.ravel() / scale])
    z0 += rng.normal(0.0, 0.01, len(z0))
    j = opg.model.joints
    free = np.ones(len(z0), dtype=bool)
    free[j.q_index[j.num_body_joints :]] = False  # fingers are fixed parameters
    checked = set()
    for binding in list(prog.GetAllCosts()) + list(prog.GetAllConstraints()):
        evaluator = binding.evaluator()
        index = [prog.FindDecisionVariableIndex(v) for v in binding.variables()]
        z = z0[index]
        J = ExtractGradient(evaluator.Eval(InitializeAutoDiff(z)))
        fd = np.column_stack(
            [(evaluator.Eval(z + 1e-6 * e) - evaluator.Eval(z - 1e-6 * e)) / 2e-6 for e in np.eye(len(z))]
        )
        columns = free[index]
        np.testing.assert_allclose(
            J[:, columns], fd[:, columns], atol=1e-5 * max(1.0, np.max(np.abs(fd))), err_msg=type(evaluator).__name__
        )
        checked.add(type(evaluator).__name__)
    assert {
        "PositionCost",
        "OrientationCost",
        "PositionConstraint",
        "PyFunctionCost",
        "PyFunctionConstraint",
    } <= checked


def test_so3_helpers():
    rng = np.random.default_rng(1)
    for _ in range(5):
        axis = rng.normal(size=3)
        phi = axis / np.linalg.norm(axis) * rng.uniform(0.1, 2.5)
        R = RotationExp(phi)
        np.testing.assert_allclose(RotationLog(R), phi, atol=1e-9)
        delta = 1e-6 * rng.normal(size=3)
        # exp(phi + Jl^-1 delta) = exp(delta) exp(phi) to first order.
        lhs = RotationExp(phi + LeftJacobianInverse(phi) @ delta).matrix()
        rhs = (RotationExp(delta) @ R).matrix()
        np.testing.assert_allclose(lhs, rhs, atol=1e-10)


def test_segment_distance():
    c1, c2 = ClosestPointsOnSegments(
        np.zeros(3), np.array([1.0, 0, 0]), np.array([0.5, 1.0, 0]), np.array([0.5, 1.0, 1])
    )
    np.testing.assert_allclose(c1, [0.5, 0, 0])
    np.testing.assert_allclose(c2, [0.5, 1.0, 0])
    c1, c2 = ClosestPointsOnSegments(np.zeros(3), np.zeros(3), np.array([2.0, 0, 0]), np.array([3.0, 0, 0]))
    np.testing.assert_allclose(c2, [2.0, 0, 0])


def test_wrench_jacobian_is_the_end_effector_jacobian_transpose(setup):
    """dG/dw uses the frames' own Jacobians (the contact Jacobian-transpose terms)."""
    opg, _, x = setup
    plant, model = opg.model.plant, opg.model
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, x.q)
    _, dG_dw = x.GeneralizedForceJacobian()
    for k, name in enumerate(x.wrench_names):
        J = plant.CalcJacobianSpatialVelocity(
            context, JacobianWrtVariable.kV, model.frames[name], np.zeros(3), plant.world_frame(), plant.world_frame()
        )
        np.testing.assert_allclose(dG_dw[:, 6 * k : 6 * k + 6], J[:, model.theta_v].T, atol=1e-12)
    assert ContactMode().contact_links() == ["left", "right"]
