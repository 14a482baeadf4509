r"""Task and constraint terms of the OptPoseGenerator (paper, "whole-body pose generation").

The optimization variable is :math:`x = (\theta, w)`: :math:`\theta` the floating
base pose and the 33 body joints, :math:`w` the 6-D wrench :math:`[n; f]` (world
frame, about the end-effector frame's origin, applied *to* the robot) at each
end effector that carries one. Steps of :math:`\theta` live in the tangent space
(39 coordinates: the pelvis' angular velocity in the world, its translational
velocity in the world, the 33 joint rates, the columns of the plant's ``v`` that
belong to them); the finger joints are fixed parameters, not variables.

Shape of the terms, in the style of ``mink`` / ``pink``:

- a **task** has ``compute_error(configuration) -> e`` and
  ``compute_jacobian(configuration) -> (J_theta, J_w)`` with
  :math:`J = \partial e / \partial x`, and per-row ``weights``: it contributes
  :math:`\tfrac12 \| \mathrm{diag}(weights)\, e \|^2` to the objective;
- a **constraint** has ``compute_value(configuration) -> g``,
  ``compute_jacobian(configuration)`` and ``lower`` / ``upper`` bounds on g.

Errors, values and Jacobians are in physical units (m, rad, N, N m); the solvers
scale the wrench variables. Every Jacobian is checked against finite differences
in ``tests/systems/test_pose_tasks.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from wbil.models.jaxon import BODY_JOINT_NAMES, END_EFFECTOR_FRAMES, PELVIS_BODY, RobotJoints
from wbil.systems.messages import END_EFFECTORS

GRAVITY = np.array([0.0, 0.0, -9.81])
# The head orientation target (EndEffectorTargets.R_WHead) is the orientation of this
# body's frame (the camera mount; its frame is aligned with the pelvis in the zero pose).
HEAD_BODY = "HEAD_LINK1"


# ----------------------------------------------------------------- SO(3) helpers
def Skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def RotationLog(R: RotationMatrix) -> np.ndarray:
    r"""The axis-angle vector :math:`a(R)` (angle in [0, pi])."""
    aa = R.ToAngleAxis()
    return aa.axis() * aa.angle()


def RotationExp(phi: np.ndarray) -> RotationMatrix:
    angle = float(np.linalg.norm(phi))
    if angle < 1e-12:
        return RotationMatrix(np.eye(3) + Skew(phi))
    K = Skew(phi / angle)
    return RotationMatrix(np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * K @ K)


def LeftJacobianInverse(phi: np.ndarray) -> np.ndarray:
    r"""Inverse of the left Jacobian of SO(3): :math:`\exp(\phi + J_l^{-1}(\phi)\,\delta)
    \approx \exp(\delta) \exp(\phi)`,
    :math:`J_l^{-1} = I - \tfrac12 [\phi]_\times + \left(\tfrac1{\vartheta^2}
    - \tfrac{1 + \cos\vartheta}{2 \vartheta \sin\vartheta}\right) [\phi]_\times^2`."""
    angle = float(np.linalg.norm(phi))
    K = Skew(phi)
    if angle < 1e-6:
        return np.eye(3) - 0.5 * K + K @ K / 12.0
    angle = min(angle, math.pi - 1e-6)
    coefficient = 1.0 / angle**2 - (1.0 + math.cos(angle)) / (2.0 * angle * math.sin(angle))
    return np.eye(3) - 0.5 * K + coefficient * K @ K


# -------------------------------------------------------------------- geometry
@dataclass
class Capsule:
    """A sphere-swept segment fixed to a body, for link-distance constraints."""

    # Body (link) name in the robot model.
    body: str = ""
    # Segment end points in the body frame (m); equal points make a sphere.
    p0: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    p1: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    # Radius (m).
    radius: float = 0.05


def ClosestPointsOnSegments(p0, p1, q0, q1) -> tuple[np.ndarray, np.ndarray]:
    """Closest points of segments [p0, p1] and [q0, q1] (Ericson, Real-Time Collision
    Detection, 5.1.9), robust to degenerate (point) segments."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    eps = 1e-12
    if a <= eps and e <= eps:
        return p0.copy(), q0.copy()
    if a <= eps:
        s, t = 0.0, float(np.clip(f / e, 0.0, 1.0))
    else:
        c = d1 @ r
        if e <= eps:
            s, t = float(np.clip(-c / a, 0.0, 1.0)), 0.0
        else:
            b = d1 @ d2
            denominator = a * e - b * b
            s = float(np.clip((b * f - c * e) / denominator, 0.0, 1.0)) if denominator > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = float(np.clip(-c / a, 0.0, 1.0)), 0.0
            elif t > 1.0:
                s, t = float(np.clip((b - c) / a, 0.0, 1.0)), 1.0
    return p0 + s * d1, q0 + t * d2


# ------------------------------------------------------------------- the model
class PoseModel:
    """The optimizer's private robot model: plant, context, frames, and the tree
    structure the analytic torque gradient needs.

    Args:
        plant: a finalized robot-only MultibodyPlant (the optimizer's own).
        model: the robot's model instance.
        capsules: link-distance geometry by name.
    """

    def __init__(self, plant: MultibodyPlant, model, capsules: dict[str, Capsule] | None = None):
        self.plant = plant
        self.model = model
        self.context = plant.CreateDefaultContext()
        self.joints = RobotJoints(plant, model)
        self.world = plant.world_frame()
        self.frames = {name: plant.GetFrameByName(END_EFFECTOR_FRAMES[name], model) for name in END_EFFECTORS}
        self.pelvis = plant.GetBodyByName(PELVIS_BODY, model)
        self.frames["root"] = self.pelvis.body_frame()
        self.frames["head"] = plant.GetBodyByName(HEAD_BODY, model).body_frame()
        j = self.joints
        self.num_body_joints = j.num_body_joints
        # Tangent coordinates of theta: pelvis [w_W; v_W] then the body joints.
        self.theta_v = np.r_[np.arange(j.floating_v.start, j.floating_v.stop), j.v_index[: j.num_body_joints]]
        self.num_theta = len(self.theta_v)
        self.mass = plant.CalcTotalMass(self.context)
        self.weight = self.mass * float(np.linalg.norm(GRAVITY))
        self._active = None

        # Bodies (gravity at their centres of mass) and body joints (axes) for the torque gradient.
        self.bodies = [plant.get_body(b) for b in plant.GetBodyIndices(model)]
        self._body_list_index = np.array([int(b.index()) for b in self.bodies])
        self._body_mass = np.array([b.default_mass() for b in self.bodies])
        self._body_com = np.array([b.default_com() for b in self.bodies])
        joints = [plant.GetJointByName(name, model) for name in BODY_JOINT_NAMES]
        self._joint_child = np.array([int(jt.child_body().index()) for jt in joints])
        self._joint_axis_M = np.array([jt.revolute_axis() for jt in joints])
        X_BM = [jt.frame_on_child().GetFixedPoseInBodyFrame() for jt in joints]
        self._joint_R_BM = np.array([X.rotation().matrix() for X in X_BM])
        self._joint_p_BM = np.array([X.translation() for X in X_BM])
        affected = [set(int(b) for b in plant.GetBodiesKinematicallyAffectedBy([jt.index()])) for jt in joints]
        self._affected = affected
        n = len(joints)
        # body_in[i, k]: body k moves with joint i. ancestor[i, j]: joint j is a strict ancestor of joint i.
        self._body_in = np.array([[int(b.index()) in affected[i] for b in self.bodies] for i in range(n)], dtype=float)
        self._ancestor = np.array(
            [[i != jj and self._joint_child[i] in affected[jj] for jj in range(n)] for i in range(n)], dtype=float
        )
        self._descendant_or_self = self._ancestor.T + np.eye(n)
        position = {int(b.index()): k for k, b in enumerate(self.bodies)}
        self._joint_child_position = np.array([position[c] for c in self._joint_child])
        self._frame_in = {}
        for name, frame in self.frames.items():
            body = int(frame.body().index())
            self._frame_in[name] = np.array([body in a for a in affected], dtype=float)
        self.capsules = dict(capsules or {})
        self._capsule_body = {name: plant.GetBodyByName(c.body, model) for name, c in self.capsules.items()}

    def JointsMoving(self, frame_name: str) -> np.ndarray:
        """Which body joints move the frame (1.0) or not (0.0)."""
        return self._frame_in[frame_name]

    def Activate(self, configuration: Configuration):
        if self._active is not configuration:
            self.plant.SetPositions(self.context, configuration.q)
            self._active = configuration

    def Integrate(self, q: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
        r"""q \oplus d\theta: the pelvis turns by exp(dw) in the world frame, moves by dv,
        the body joints add."""
        j = self.joints
        q = np.array(q, dtype=float)
        base = j.floating_q.start
        quaternion = q[base : base + 4]
        R = RotationMatrix(_Quaternion(quaternion))
        q[base : base + 4] = (RotationExp(dtheta[0:3]) @ R).ToQuaternion().wxyz()
        q[base + 4 : base + 7] += dtheta[3:6]
        q[j.q_index[: j.num_body_joints]] += dtheta[6:]
        return q

    def ThetaVelocityFromQDot(self, q: np.ndarray) -> np.ndarray:
        r"""The matrix N (39 x nq) with d\theta = N dq for the plant's q (the quaternion
        entries normalized first): the chain rule from tangent to q-space gradients."""
        j = self.joints
        nq = self.plant.num_positions()
        N = np.zeros((self.num_theta, nq))
        base = j.floating_q.start
        quaternion = np.asarray(q[base : base + 4], dtype=float)
        norm = float(np.linalg.norm(quaternion))
        u = quaternion / norm
        w, x, y, z = u
        # World-frame angular velocity from the unit quaternion's rate: w_W = 2 E(u) du.
        E = np.array([[-x, w, -z, y], [-y, z, w, -x], [-z, -y, x, w]])
        normalize = (np.eye(4) - np.outer(u, u)) / norm
        N[0:3, base : base + 4] = 2.0 * E @ normalize
        N[3:6, base + 4 : base + 7] = np.eye(3)
        N[6:, j.q_index[: j.num_body_joints]] = np.eye(self.num_body_joints)
        return N


def _Cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products of (n, 3) arrays (np.cross is slow for small arrays)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        axis=1,
    )


def _Quaternion(wxyz):
    v = np.asarray(wxyz, dtype=float)
    return Quaternion(v / np.linalg.norm(v))


class Configuration:
    r"""One point :math:`(\theta, w)` with its kinematics evaluated lazily and cached.

    Args:
        model: the PoseModel.
        q: the plant's generalized positions (fingers included, fixed).
        wrench_names: end effectors that carry a wrench variable, in variable order.
        wrenches: (len(wrench_names), 6) array of [n; f] in the world (N m, N).
    """

    def __init__(self, model: PoseModel, q: np.ndarray, wrench_names=(), wrenches=None):
        self.model = model
        q = np.array(q, dtype=float)
        base = model.joints.floating_q.start
        q[base : base + 4] /= np.linalg.norm(q[base : base + 4])
        self.q = q
        self.wrench_names = tuple(wrench_names)
        self.w = np.zeros((len(self.wrench_names), 6)) if wrenches is None else np.array(wrenches, dtype=float)
        self.w = self.w.reshape(len(self.wrench_names), 6)
        self._cache = {}

    @property
    def num_wrench(self) -> int:
        return 6 * len(self.wrench_names)

    def Integrate(self, dtheta: np.ndarray, dw: np.ndarray | None = None) -> Configuration:
        w = self.w if dw is None else self.w + np.asarray(dw).reshape(self.w.shape)
        return Configuration(self.model, self.model.Integrate(self.q, dtheta), self.wrench_names, w)

    def Memo(self, key, compute):
        """compute() once per configuration (the plant context set to this point)."""
        if key not in self._cache:
            self.model.Activate(self)
            self._cache[key] = compute()
        return self._cache[key]

    # --- kinematics
    def Pose(self, frame_name: str) -> RigidTransform:
        m = self.model
        return self.Memo(("X", frame_name), lambda: m.frames[frame_name].CalcPoseInWorld(m.context))

    def Jacobian(self, frame_name: str) -> np.ndarray:
        """Spatial velocity Jacobian [w; v] (6 x 39) of the frame's origin, world frame."""
        m = self.model

        def compute():
            J = m.plant.CalcJacobianSpatialVelocity(
                m.context, JacobianWrtVariable.kV, m.frames[frame_name], np.zeros(3), m.world, m.world
            )
            return J[:, m.theta_v]

        return self.Memo(("J", frame_name), compute)

    def PointJacobian(self, body, p_BP: np.ndarray) -> np.ndarray:
        m = self.model
        m.Activate(self)
        J = m.plant.CalcJacobianTranslationalVelocity(
            m.context, JacobianWrtVariable.kV, body.body_frame(), p_BP, m.world, m.world
        )
        return J[:, m.theta_v]

    def BodyPose(self, body) -> RigidTransform:
        m = self.model
        return self.Memo(("B", int(body.index())), lambda: m.plant.EvalBodyPoseInWorld(m.context, body))

    def Com(self) -> np.ndarray:
        m = self.model
        return self.Memo("com", lambda: m.plant.CalcCenterOfMassPositionInWorld(m.context))

    def ComJacobian(self) -> np.ndarray:
        m = self.model

        def compute():
            J = m.plant.CalcJacobianCenterOfMassTranslationalVelocity(
                m.context, JacobianWrtVariable.kV, m.world, m.world
            )
            return J[:, m.theta_v]

        return self.Memo("J_com", compute)

    # --- statics
    def GeneralizedForce(self) -> np.ndarray:
        r"""The generalized force of gravity and the wrenches on the theta coordinates,
        :math:`G = \tau_g(\theta) + \sum_m J_m^T(\theta)\, w_m` (39): rows 0-5 are the net
        moment about the pelvis origin and the net force (the balance of eq:force1,
        eq:moment2), rows 6- the joint torques the wrenches and gravity exert; the
        actuators must supply :math:`\tau = -G_{6:}` to hold the posture (eq:torque)."""
        m = self.model

        def compute():
            G = m.plant.CalcGravityGeneralizedForces(m.context)[m.theta_v]
            for k, name in enumerate(self.wrench_names):
                G = G + self.Jacobian(name).T @ self.w[k]
            return G

        return self.Memo("G", compute)

    def GeneralizedForceJacobian(self) -> tuple[np.ndarray, np.ndarray]:
        r"""(dG/dtheta (39 x 39), dG/dw (39 x 6 n_w)), analytically.

        With external point forces :math:`F_k` at :math:`x_k` (gravity :math:`m_k g` at
        each body's COM, the contact forces at the end-effector origins) and pure
        moments :math:`N_k`, joint i (axis :math:`a_i` through :math:`p_i`) feels
        :math:`G_i = a_i \cdot V_i`, :math:`V_i = \sum_{k \in sub(i)} (x_k - p_i)
        \times F_k + N_k`. With the subtree sums :math:`S_i = \sum F_k`,
        :math:`P_i = \sum x_k F_k^T` and the forces fixed in the world, turning
        joint j moves the points of its subtree by :math:`a_j \times (x_k - p_j)`:

        - j in the subtree of i (or j = i): :math:`\partial G_i / \partial\theta_j
          = a_i \cdot D_j`, :math:`D_j = (P_j - p_j S_j^T) a_j - a_j (\mathrm{tr} P_j
          - p_j \cdot S_j)`;
        - j a strict ancestor of i (or a pelvis rotation axis): joint i's axis turns
          too, :math:`\partial G_i / \partial\theta_j = a_j \cdot c_i`,
          :math:`c_i = a_i \times V_i + P_i^T a_i - S_i (p_i \cdot a_i)
          - a_i (\mathrm{tr} P_i - p_i \cdot S_i)`;
        - pelvis translation: 0.

        The balance rows (net moment about the pelvis origin :math:`p_B`, net force):
        :math:`\partial M / \partial\theta_j = D_j`, :math:`\partial M / \partial\omega =
        (P - p_B S^T) - (\mathrm{tr} P - p_B \cdot S) I` (whole-body sums); a pelvis
        translation moves every point with the reference point, and the net force
        does not depend on theta.
        The wrench columns are :math:`J_m^T`.
        """

        def compute():
            return self._ComputeGeneralizedForceJacobian()

        return self.Memo("dG", compute)

    def _ComputeGeneralizedForceJacobian(self):
        m = self.model
        m.Activate(self)
        poses = m.plant.get_body_poses_output_port().Eval(m.context)
        X = np.array([poses[i].GetAsMatrix34() for i in m._body_list_index])
        R_WB, p_WB = X[:, :, :3], X[:, :, 3]
        x_com = p_WB + np.einsum("kab,kb->ka", R_WB, m._body_com)
        F_grav = m._body_mass[:, None] * GRAVITY[None, :]
        n_w = len(self.wrench_names)
        x_ee = np.array([self.Pose(name).translation() for name in self.wrench_names]).reshape(n_w, 3)
        f_ee = self.w[:, 3:6]
        n_ee = self.w[:, 0:3]
        ee_in = np.array([m.JointsMoving(name) for name in self.wrench_names]).reshape(n_w, -1).T  # (33, n_w)
        points = np.vstack([x_com, x_ee])
        forces = np.vstack([F_grav, f_ee])
        member = np.hstack([m._body_in, ee_in])  # (33, K + n_w)
        # Joint axes and points in the world.
        R_child = R_WB[m._joint_child_position]
        a = np.einsum("jab,jbc,jc->ja", R_child, m._joint_R_BM, m._joint_axis_M)
        p = p_WB[m._joint_child_position] + np.einsum("jab,jb->ja", R_child, m._joint_p_BM)
        S = member @ forces
        T = member @ _Cross(points, forces) + ee_in @ n_ee
        P = np.einsum("ik,ka,kb->iab", member, points, forces)
        V = T - _Cross(p, S)
        trace = np.einsum("iaa->i", P)
        pS = np.einsum("ia,ia->i", p, S)
        D = np.einsum("iab,ib->ia", P, a) - p * np.einsum("ia,ia->i", S, a)[:, None] - a * (trace - pS)[:, None]
        c = (
            _Cross(a, V)
            + np.einsum("iba,ib->ia", P, a)
            - S * np.einsum("ia,ia->i", p, a)[:, None]
            - a * (trace - pS)[:, None]
        )
        dG = np.zeros((m.num_theta, m.num_theta))
        dG[6:, 6:] = m._ancestor * (c @ a.T) + m._descendant_or_self * (a @ D.T)
        dG[6:, 0:3] = c
        # Whole-body sums about the pelvis origin.
        p_B = self.BodyPose(m.pelvis).translation()
        S_all = forces.sum(axis=0)
        P_all = points.T @ forces
        dG[0:3, 6:] = D.T
        dG[0:3, 0:3] = P_all - np.outer(p_B, S_all) - (np.trace(P_all) - p_B @ S_all) * np.eye(3)
        return dG, self.GeneralizedForceWrenchJacobian()

    def GeneralizedForceWrenchJacobian(self) -> np.ndarray:
        """dG/dw (39 x 6 n_w): the end effectors' Jacobians transposed."""

        def compute():
            dG_dw = np.zeros((self.model.num_theta, self.num_wrench))
            for k, name in enumerate(self.wrench_names):
                dG_dw[:, 6 * k : 6 * k + 6] = self.Jacobian(name).T
            return dG_dw

        return self.Memo("dG_dw", compute)


# ---------------------------------------------------------- tasks, constraints
class Constraint:
    """lower <= g(x) <= upper."""

    lower: np.ndarray
    upper: np.ndarray
    depends_on_wrench: bool = False

    def compute_value(self, configuration: Configuration) -> np.ndarray:
        raise NotImplementedError

    def compute_jacobian(self, configuration: Configuration) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def compute_wrench_jacobian(self, configuration: Configuration) -> np.ndarray:
        """dg/dw alone (cheaper where theta is held fixed)."""
        return self.compute_jacobian(configuration)[1]


class Task:
    """A weighted residual: contributes 0.5 || diag(weights) e ||^2."""

    weights: np.ndarray
    # Whether the error depends on the wrenches at all.
    depends_on_wrench: bool = False

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        raise NotImplementedError

    def compute_jacobian(self, configuration: Configuration) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def compute_wrench_jacobian(self, configuration: Configuration) -> np.ndarray:
        return self.compute_jacobian(configuration)[1]


class FrameTask(Task):
    r"""Kinematic target of one link (eq:kin2):

    .. math:: e = \begin{pmatrix} p^{tgt} - p(\theta) \\ a(R^{tgt} R(\theta)^T) \end{pmatrix},\quad
        \frac{\partial e}{\partial\theta} = -\begin{pmatrix} J_v \\ J_l^{-1}(a)\, R^{tgt} R^T J_\omega \end{pmatrix}

    (the orientation error's world-frame rate is :math:`-R_{err}\,\omega`). A zero
    position or orientation weight drops those rows (root and head: orientation only).
    """

    def __init__(self, frame_name: str, position_weight: float, orientation_weight: float):
        self.frame_name = frame_name
        self.position_weight = float(position_weight)
        self.orientation_weight = float(orientation_weight)
        self.target = RigidTransform()
        rows = []
        if self.position_weight > 0:
            rows.append(np.full(3, self.position_weight))
        if self.orientation_weight > 0:
            rows.append(np.full(3, self.orientation_weight))
        self.weights = np.concatenate(rows) if rows else np.zeros(0)

    def set_target(self, X_WT: RigidTransform):
        self.target = X_WT

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        X = configuration.Pose(self.frame_name)
        parts = []
        if self.position_weight > 0:
            parts.append(self.target.translation() - X.translation())
        if self.orientation_weight > 0:
            parts.append(RotationLog(self.target.rotation() @ X.rotation().inverse()))
        return np.concatenate(parts) if parts else np.zeros(0)

    def compute_jacobian(self, configuration: Configuration):
        X = configuration.Pose(self.frame_name)
        J = configuration.Jacobian(self.frame_name)
        rows = []
        if self.position_weight > 0:
            rows.append(-J[3:6])
        if self.orientation_weight > 0:
            R_err = self.target.rotation() @ X.rotation().inverse()
            rows.append(-LeftJacobianInverse(RotationLog(R_err)) @ R_err.matrix() @ J[0:3])
        J_theta = np.vstack(rows) if rows else np.zeros((0, configuration.model.num_theta))
        return J_theta, np.zeros((J_theta.shape[0], configuration.num_wrench))


class ComTask(Task):
    r"""COM position target (eq:com-tgt), horizontal components:
    :math:`e = p^{tgt}_{com,xy} - p_{com,xy}(\theta)`, :math:`\partial e/\partial\theta = -J_{com,xy}`."""

    def __init__(self, weight: float):
        self.weights = np.full(2, float(weight))
        self.target_xy = np.zeros(2)

    def set_target(self, target_xy: np.ndarray):
        self.target_xy = np.asarray(target_xy, dtype=float)[:2]

    def compute_error(self, configuration):
        return self.target_xy - configuration.Com()[:2]

    def compute_jacobian(self, configuration):
        return -configuration.ComJacobian()[:2], np.zeros((2, configuration.num_wrench))


class WrenchBalanceTask(Task):
    r"""Force and moment balance (eq:force1, eq:moment2) about the root link:

    .. math:: e = \begin{pmatrix} \sum_m \{(p_m - p^{root}) \times f_m + n_m\}
        + (p^{com} - p^{root}) \times M g \\ \sum_m f_m + M g \end{pmatrix}

    which are the pelvis rows of :math:`G = \tau_g + \sum_m J_m^T w_m`
    (``Configuration.GeneralizedForce``); :math:`p_m` is the end effector's current
    position. Rows are normalized by :math:`M g L` and :math:`M g`.
    """

    depends_on_wrench = True

    def __init__(self, weight: float, weight_newtons: float, length_scale: float):
        self.weights = np.r_[np.full(3, weight / (weight_newtons * length_scale)), np.full(3, weight / weight_newtons)]

    def compute_error(self, configuration):
        return configuration.GeneralizedForce()[0:6]

    def compute_jacobian(self, configuration):
        dG, dG_dw = configuration.GeneralizedForceJacobian()
        return dG[0:6], dG_dw[0:6]

    def compute_wrench_jacobian(self, configuration):
        return configuration.GeneralizedForceWrenchJacobian()[0:6]


class WrenchBalanceConstraint(Constraint):
    r"""The balance of eq:force1 / eq:moment2 as an equality, :math:`e^{eom}(\theta, w) = 0`
    (see WrenchBalanceTask for the rows)."""

    depends_on_wrench = True

    def __init__(self):
        self.lower = np.zeros(6)
        self.upper = np.zeros(6)

    def compute_value(self, configuration):
        return configuration.GeneralizedForce()[0:6]

    def compute_jacobian(self, configuration):
        dG, dG_dw = configuration.GeneralizedForceJacobian()
        return dG[0:6], dG_dw[0:6]

    def compute_wrench_jacobian(self, configuration):
        return configuration.GeneralizedForceWrenchJacobian()[0:6]


class JointTorqueTask(Task):
    r"""Joint torque balance (eq:torque) with :math:`\tau^{ref} = 0`: the static torques
    :math:`\tau(\theta, w) = -(\tau_g(\theta) + \sum_m J_m^T w_m)_{joints}` that hold the
    posture; :math:`e = \tau^{ref} - \tau = G_{joints}`, normalized by ``torque_scale``."""

    depends_on_wrench = True

    def __init__(self, weight: float, torque_scale: float, num_joints: int):
        self.weights = np.full(num_joints, weight / torque_scale)

    def compute_error(self, configuration):
        return configuration.GeneralizedForce()[6:]

    def compute_jacobian(self, configuration):
        dG, dG_dw = configuration.GeneralizedForceJacobian()
        return dG[6:], dG_dw[6:]

    def compute_wrench_jacobian(self, configuration):
        return configuration.GeneralizedForceWrenchJacobian()[6:]


class PostureTask(Task):
    r"""A small pull of the body joints toward a nominal posture, :math:`e = \theta^{nom}
    - \theta` (keeps redundant joints from drifting along flat directions)."""

    def __init__(self, weight: float, q_nominal_joints: np.ndarray):
        self.q_nominal = np.asarray(q_nominal_joints, dtype=float)
        self.weights = np.full(len(self.q_nominal), float(weight))

    def compute_error(self, configuration):
        j = configuration.model.joints
        return self.q_nominal - configuration.q[j.q_index[: j.num_body_joints]]

    def compute_jacobian(self, configuration):
        m = configuration.model
        J = np.zeros((m.num_body_joints, m.num_theta))
        J[:, 6:] = -np.eye(m.num_body_joints)
        return J, np.zeros((m.num_body_joints, configuration.num_wrench))


# ------------------------------------------------------------------ constraints
class ContactPoseConstraint(Constraint):
    r"""A foot in contact stays at its contact pose (the ground holds it): the position
    or the orientation rows of FrameTask's error are zero,
    :math:`p^{tgt}_m - p_m(\theta) = 0` or :math:`a(R^{tgt}_m R_m(\theta)^T) = 0`."""

    def __init__(self, part: str):
        if part not in ("position", "orientation"):
            raise ValueError(part)
        self.part = part
        self.tasks: list[FrameTask] = []
        self.lower = self.upper = np.zeros(0)

    def set_contacts(self, contacts: list[tuple[str, RigidTransform]]):
        weights = (1.0, 0.0) if self.part == "position" else (0.0, 1.0)
        self.tasks = []
        for name, X_WT in contacts:
            task = FrameTask(name, *weights)
            task.set_target(X_WT)
            self.tasks.append(task)
        self.lower = self.upper = np.zeros(3 * len(self.tasks))

    def compute_value(self, configuration):
        if not self.tasks:
            return np.zeros(0)
        return np.concatenate([task.compute_error(configuration) for task in self.tasks])

    def compute_jacobian(self, configuration):
        m = configuration.model
        if not self.tasks:
            return np.zeros((0, m.num_theta)), np.zeros((0, configuration.num_wrench))
        J = np.vstack([task.compute_jacobian(configuration)[0] for task in self.tasks])
        return J, np.zeros((J.shape[0], configuration.num_wrench))


class JointTorqueLimit(Constraint):
    r"""Joint torque limits (eq:minmax-torque): :math:`|\tau_i(\theta, w)| \le s\,\tau_{max,i}`."""

    depends_on_wrench = True

    def __init__(self, effort_limit: np.ndarray, fraction: float):
        self.upper = fraction * np.asarray(effort_limit, dtype=float)
        self.lower = -self.upper

    def compute_value(self, configuration):
        return -configuration.GeneralizedForce()[6:]

    def compute_jacobian(self, configuration):
        dG, dG_dw = configuration.GeneralizedForceJacobian()
        return -dG[6:], -dG_dw[6:]

    def compute_wrench_jacobian(self, configuration):
        return -configuration.GeneralizedForceWrenchJacobian()[6:]


class LinkDistanceConstraint(Constraint):
    r"""Minimum distance between link pairs (eq:collision): for capsules (segment + radius)
    :math:`d = \|c_1 - c_2\| - r_1 - r_2 \ge d_{margin}` with :math:`c_1, c_2` the
    closest points of the segments; :math:`\partial d/\partial\theta = n^T (J_{c_1} - J_{c_2})`,
    :math:`n = (c_1 - c_2)/\|c_1 - c_2\|` (the closest points held fixed on their
    bodies: the envelope theorem)."""

    def __init__(self, pairs: list[tuple[str, str]], margin: float):
        self.pairs = [tuple(p) for p in pairs]
        self.lower = np.full(len(self.pairs), float(margin))
        self.upper = np.full(len(self.pairs), np.inf)

    def _Closest(self, configuration, pair):
        return configuration.Memo(("closest", pair), lambda: self._ComputeClosest(configuration, pair))

    @staticmethod
    def _Segment(configuration, name):
        """A capsule's segment end points in the world, its body pose (R, p)."""

        def compute():
            m = configuration.model
            capsule = m.capsules[name]
            X = configuration.BodyPose(m._capsule_body[name]).GetAsMatrix34()
            R, p = X[:, :3], X[:, 3]
            return R @ np.asarray(capsule.p0, dtype=float) + p, R @ np.asarray(capsule.p1, dtype=float) + p, R, p

        return configuration.Memo(("segment", name), compute)

    def _ComputeClosest(self, configuration, pair):
        a0, a1, R1, p1 = self._Segment(configuration, pair[0])
        b0, b1, R2, p2 = self._Segment(configuration, pair[1])
        c1, c2 = ClosestPointsOnSegments(a0, a1, b0, b1)
        # The closest points in their bodies' frames, for the point Jacobians.
        return c1, c2, R1.T @ (c1 - p1), R2.T @ (c2 - p2)

    def compute_value(self, configuration):
        m = configuration.model
        values = []
        for pair in self.pairs:
            c1, c2, _, _ = self._Closest(configuration, pair)
            values.append(np.linalg.norm(c1 - c2) - m.capsules[pair[0]].radius - m.capsules[pair[1]].radius)
        return np.array(values)

    def compute_jacobian(self, configuration):
        m = configuration.model
        rows = []
        for pair in self.pairs:
            c1, c2, p_B1, p_B2 = self._Closest(configuration, pair)
            delta = c1 - c2
            n = delta / max(np.linalg.norm(delta), 1e-9)
            J1 = configuration.PointJacobian(m._capsule_body[pair[0]], p_B1)
            J2 = configuration.PointJacobian(m._capsule_body[pair[1]], p_B2)
            rows.append(n @ (J1 - J2))
        J = np.array(rows).reshape(len(self.pairs), m.num_theta)
        return J, np.zeros((len(self.pairs), configuration.num_wrench))


class RootHeightConstraint(Constraint):
    r"""Root link height (eq:root-link): :math:`p_z^{root} + p_{offset} \le
    \min(p_z^{r-hand}, p_z^{l-hand})`, one row per hand: :math:`g = p_z^{root} -
    p_z^{hand} + p_{offset} \le 0`."""

    def __init__(self, offset: float, hands=("right_hand", "left_hand")):
        self.offset = float(offset)
        self.hands = tuple(hands)
        self.lower = np.full(len(self.hands), -np.inf)
        self.upper = np.zeros(len(self.hands))

    def compute_value(self, configuration):
        z_root = configuration.Pose("root").translation()[2]
        return np.array([z_root - configuration.Pose(h).translation()[2] + self.offset for h in self.hands])

    def compute_jacobian(self, configuration):
        J_root = configuration.Jacobian("root")[5]
        J = np.array([J_root - configuration.Jacobian(h)[5] for h in self.hands])
        return J, np.zeros((len(self.hands), configuration.num_wrench))


class ContactWrenchCone(Constraint):
    r"""Foot contact wrench cone (eq:contact-matrix): :math:`0 \le A R^T w` per contact foot.

    In the contact frame C (the foot target's orientation R, the ground), with
    :math:`[n; f] = R^T w` about the foot frame origin, which lies ``sole_depth``
    above the sole plane (the centre of pressure on the sole is
    :math:`x = -(n_y + h f_x)/f_z`, :math:`y = (n_x - h f_y)/f_z`):
    :math:`f_z \ge f_{min}`, :math:`|f_{x,y}| \le \mu f_z`,
    :math:`x_{min} f_z \le -(n_y + h f_x) \le x_{max} f_z`,
    :math:`y_{min} f_z \le n_x - h f_y \le y_{max} f_z`, :math:`|n_z| \le \mu_z f_z`.
    Linear in w (the rows use the target orientation, so they do not depend on theta).
    """

    # Rows on [n_x, n_y, n_z, f_x, f_y, f_z] (local), each >= 0 except the first (>= f_min).
    depends_on_wrench = True

    def __init__(self, friction, yaw_coefficient, sole_x, sole_y, sole_depth, min_normal_force):
        mu, h = float(friction), float(sole_depth)
        x0, x1 = sole_x
        y0, y1 = sole_y
        self.local_rows = np.array(
            [
                [0, 0, 0, 0, 0, 1],  # f_z >= f_min
                [0, 0, 0, -1, 0, mu],  # mu f_z - f_x >= 0
                [0, 0, 0, 1, 0, mu],
                [0, 0, 0, 0, -1, mu],
                [0, 0, 0, 0, 1, mu],
                [0, -1, 0, -h, 0, -x0],  # -(n_y + h f_x) - x_min f_z >= 0
                [0, 1, 0, h, 0, x1],  # x_max f_z + (n_y + h f_x) >= 0
                [1, 0, 0, 0, -h, -y0],  # (n_x - h f_y) - y_min f_z >= 0
                [-1, 0, 0, 0, h, y1],  # y_max f_z - (n_x - h f_y) >= 0
                [0, 0, -1, 0, 0, yaw_coefficient],
                [0, 0, 1, 0, 0, yaw_coefficient],
            ],
            dtype=float,
        )
        self.min_normal_force = float(min_normal_force)
        self.feet: list[tuple[str, RotationMatrix]] = []
        self.lower = np.zeros(0)
        self.upper = np.zeros(0)

    def set_contacts(self, feet: list[tuple[str, RotationMatrix]]):
        """The contact feet with the orientation of their contact frames."""
        self.feet = list(feet)
        rows = len(self.local_rows)
        lower = np.zeros(rows)
        lower[0] = self.min_normal_force
        self.lower = np.tile(lower, len(self.feet))
        self.upper = np.full(rows * len(self.feet), np.inf)

    def matrix(self, wrench_names) -> np.ndarray:
        """A (rows x 6 n_w) with g = A w."""
        rows = len(self.local_rows)
        A = np.zeros((rows * len(self.feet), 6 * len(wrench_names)))
        for k, (name, R) in enumerate(self.feet):
            i = list(wrench_names).index(name)
            Rt = R.matrix().T
            block = np.zeros((6, 6))
            block[0:3, 0:3] = Rt
            block[3:6, 3:6] = Rt
            A[k * rows : (k + 1) * rows, 6 * i : 6 * i + 6] = self.local_rows @ block
        return A

    def compute_value(self, configuration):
        return self.matrix(configuration.wrench_names) @ configuration.w.ravel()

    def compute_jacobian(self, configuration):
        A = self.matrix(configuration.wrench_names)
        return np.zeros((A.shape[0], configuration.model.num_theta)), A


class TargetWrenchConstraint(Constraint):
    r"""End-effector wrench target (eq:tgt-wrench): :math:`w_m = w_{m,ref}` for the hands
    that exert a force."""

    depends_on_wrench = True

    def __init__(self):
        self.references: dict[str, np.ndarray] = {}
        self.lower = self.upper = np.zeros(0)

    def set_references(self, references: dict[str, np.ndarray]):
        self.references = {k: np.asarray(v, dtype=float) for k, v in references.items()}
        self.lower = self.upper = np.concatenate(list(self.references.values())) if self.references else np.zeros(0)

    def matrix(self, wrench_names) -> np.ndarray:
        A = np.zeros((6 * len(self.references), 6 * len(wrench_names)))
        for k, name in enumerate(self.references):
            i = list(wrench_names).index(name)
            A[6 * k : 6 * k + 6, 6 * i : 6 * i + 6] = np.eye(6)
        return A

    def compute_value(self, configuration):
        return self.matrix(configuration.wrench_names) @ configuration.w.ravel()

    def compute_jacobian(self, configuration):
        A = self.matrix(configuration.wrench_names)
        return np.zeros((A.shape[0], configuration.model.num_theta)), A
