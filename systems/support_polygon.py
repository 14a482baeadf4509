"""Support polygon geometry: sole corners, convex hull, signed margins, ZMP."""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform

# Sole rectangle in the foot end-effector frame (ankle-roll axis above it), the
# support polygon JSK's stabilizer uses: x -0.095..0.115, y +-0.065.
SOLE_X = (-0.095, 0.115)
SOLE_Y = (-0.065, 0.065)


def SoleCorners(X_WFoot: RigidTransform) -> np.ndarray:
    """The four sole corners (4 x 2, world xy) of a foot frame."""
    corners = np.array([[x, y, 0.0] for x in SOLE_X for y in SOLE_Y])
    return (X_WFoot.rotation().matrix() @ corners.T).T[:, :2] + X_WFoot.translation()[:2]


def SoleCenter(X_WFoot: RigidTransform) -> np.ndarray:
    return (X_WFoot @ np.array([np.mean(SOLE_X), np.mean(SOLE_Y), 0.0]))[:2]


def ConvexHull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise hull of 2-D points (monotone chain)."""
    pts = sorted(map(tuple, np.asarray(points, dtype=float)))
    if len(pts) <= 2:
        return np.array(pts)

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def SupportPolygon(foot_poses: list[RigidTransform]) -> np.ndarray:
    """Counter-clockwise polygon (N x 2) spanned by the soles of the given feet."""
    return ConvexHull(np.vstack([SoleCorners(X) for X in foot_poses]))


def SignedMargin(point_xy: np.ndarray, polygon: np.ndarray) -> float:
    """Distance from the point to the polygon's boundary: positive inside, negative outside."""
    p = np.asarray(point_xy, dtype=float)[:2]
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    edges = b - a
    lengths = np.linalg.norm(edges, axis=1)
    normals_in = np.stack([-edges[:, 1], edges[:, 0]], axis=1) / lengths[:, None]  # left of a CCW edge
    distances = np.einsum("ij,ij->i", p - a, normals_in)
    if np.all(distances >= 0):
        return float(distances.min())
    # Outside: the distance to the nearest edge segment.
    t = np.clip(np.einsum("ij,ij->i", p - a, edges) / lengths**2, 0.0, 1.0)
    nearest = a + t[:, None] * edges
    return -float(np.min(np.linalg.norm(p - nearest, axis=1)))


class ConvexPolygon:
    """A counter-clockwise convex polygon with its inward edge normals precomputed, for
    fast repeated clamping in a control loop (plain floats, no small-array numpy)."""

    def __init__(self, polygon: np.ndarray):
        self.vertices = np.asarray(polygon, dtype=float)
        edges = np.roll(self.vertices, -1, axis=0) - self.vertices
        normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1) / np.linalg.norm(edges, axis=1)[:, None]
        self._rows = [(float(n[0]), float(n[1]), float(n @ a)) for n, a in zip(normals, self.vertices, strict=True)]

    def Clamp(self, x: float, y: float, margin: float = 0.0) -> tuple[float, float]:
        """Nearest point at least ``margin`` inside (iterated half-plane projections)."""
        for _ in range(8):
            worst, row = 0.0, None
            for nx, ny, c in self._rows:
                d = nx * x + ny * y - c - margin
                if d < worst:
                    worst, row = d, (nx, ny)
            if row is None:
                break
            x -= worst * row[0]
            y -= worst * row[1]
        return x, y


def ClampIntoPolygon(point_xy: np.ndarray, polygon: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """The point if it lies at least ``margin`` inside, else the nearest such point
    (the polygon's edges moved inward by ``margin``; iterative projection)."""
    p = np.asarray(point_xy, dtype=float)[:2].copy()
    a = polygon
    edges = np.roll(polygon, -1, axis=0) - a
    normals_in = np.stack([-edges[:, 1], edges[:, 0]], axis=1) / np.linalg.norm(edges, axis=1)[:, None]
    for _ in range(8):
        distances = np.einsum("ij,ij->i", p - a, normals_in) - margin
        worst = int(np.argmin(distances))
        if distances[worst] >= -1e-12:
            break
        p = p - distances[worst] * normals_in[worst]
    return p


def ZmpFromFootWrenches(foot_poses: list[RigidTransform], wrenches_S: list[np.ndarray], sensor_offsets_z: list[float]):
    r"""The zero-moment point on the ground (z = sole height) from ankle sensor readings.

    Each reading ``[f; tau]`` is in its sensor frame S, located ``sensor_offset_z``
    above the foot frame's origin (on the sole). With the wrench expressed in the
    world at the sensor point :math:`p_S`, the ZMP on the plane :math:`z = z_0`
    satisfies :math:`\sum_i (p_{S_i} - p) \times f_i + \tau_i = (0, 0, *)`.

    Returns (p_WZmp (3,), total vertical force). With no load, the ZMP is NaN.
    """
    numerator_x = numerator_y = total_fz = 0.0
    z0 = sum(X.translation()[2] for X in foot_poses) / len(foot_poses)
    for X_WF, wrench, offset in zip(foot_poses, wrenches_S, sensor_offsets_z, strict=True):
        R = X_WF.rotation().matrix()
        f = R @ wrench[:3]
        tau = R @ wrench[3:]
        p_S = X_WF.translation() + R[:, 2] * offset
        h = p_S[2] - z0
        # Moment about the ground point p: tau + (p_S - p) x f; zero x and y components give:
        numerator_x += p_S[0] * f[2] - h * f[0] - tau[1]
        numerator_y += p_S[1] * f[2] - h * f[1] + tau[0]
        total_fz += f[2]
    if total_fz < 1e-6:
        return np.full(3, np.nan), total_fz
    return np.array([numerator_x / total_fz, numerator_y / total_fz, z0]), total_fz
