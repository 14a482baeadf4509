"""Task objects for the wbil humanoid scenes: a box with handles, a pedal bin, a cloth task.

All ``Add*`` functions add models to a MultibodyPlant that is not finalized yet
and may already hold other models (the robot).  The plant must be discrete and
use the SAP solver (``MultibodyPlantConfig(discrete_contact_approximation="sap")``)
because the pedal bin uses a coupler constraint and the plate cloth uses ball
constraints.

World conventions: z up, floor at z = 0 (the caller adds the floor), the robot
stands at the origin facing +x.

Contact: every geometry here carries point-contact properties
(``drake:point_contact_stiffness``, ``drake:hunt_crossley_dissipation``,
``drake:relaxation_time`` and friction); none carries hydroelastic properties,
so under ``contact_model="hydroelastic_with_fallback"`` these objects use point
contact.  Strict ``"hydroelastic"`` is not supported.
"""

from __future__ import annotations

import hashlib
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.geometry import (
    AddContactMaterial,
    Box,
    GeometryInstance,
    Mesh,
    ProximityProperties,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.fem import DeformableBodyConfig, MaterialModel
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import (
    DeformableBodyId,
    ModelInstanceIndex,
    MultibodyConstraintId,
    QuaternionFloatingJoint,
    RevoluteJoint,
    RigidBody,
)
from wbil.models import AddWbilPackage

# --------------------------------------------------------------------------
# Box with handles (models/objects/box.sdf) and its stand (stand.sdf).
# --------------------------------------------------------------------------

BOX_URL = "package://wbil/objects/box.sdf"
STAND_URL = "package://wbil/objects/stand.sdf"
TRASH_CAN_URL = "package://wbil/objects/trash_can.sdf"

BOX_MASS = 16.0
"""Total mass of the box model (box + handles), kg."""
BOX_SIZE = (0.40, 0.36, 0.30)
"""Outer size (x, y, z) of the box body, m (handles stick out of the +-y faces)."""
BOX_HANDLE_OFFSET = (0.0, 0.2375, 0.10)
"""Position of the +y handle bar's axis in the box frame (the -y one is mirrored), m."""
BOX_SUPPORT_DROP = 0.151
"""Distance from the box frame (its centre) down to its lowest contact points, m."""
STAND_SIZE = (0.44, 0.40, 0.40)
"""Stand size (x, y, height), m; the stand frame is the centre of its footprint."""


def BoxOnStandPose(x: float = 0.45, y: float = 0.0, yaw: float = 0.0) -> RigidTransform:
    """Returns X_WBox for a box resting on a stand that stands on the floor at (x, y).

    With the default stand (0.40 m) the handle bars end up 0.651 m above the floor.
    """
    z = STAND_SIZE[2] + BOX_SUPPORT_DROP
    return RigidTransform(RollPitchYaw(0, 0, yaw), [x, y, z])


def BoxOnFloorPose(x: float = 0.45, y: float = 0.0, yaw: float = 0.0) -> RigidTransform:
    """Returns X_WBox for the box resting directly on the floor at (x, y)."""
    return RigidTransform(RollPitchYaw(0, 0, yaw), [x, y, BOX_SUPPORT_DROP])


@dataclass
class BoxModels:
    """What AddBox added."""

    box: ModelInstanceIndex
    """Model instance of the box (one rigid body, named "box")."""
    box_body: RigidBody
    stand: ModelInstanceIndex | None = None
    """Model instance of the stand (welded to the world), or None."""
    stand_body: RigidBody | None = None


def _YawOnly(R: RotationMatrix) -> RotationMatrix:
    x_axis = R.matrix()[:, 0]
    return RotationMatrix.MakeZRotation(float(np.arctan2(x_axis[1], x_axis[0])))


def AddBox(
    plant: MultibodyPlant,
    X_WBox: RigidTransform | None = None,
    with_stand: bool = True,
    name_prefix: str = "",
) -> BoxModels:
    """Adds the 16 kg box with two hook handles and, optionally, the stand it rests on.

    Args:
        plant: a plant that is not finalized yet.
        X_WBox: default pose of the box frame (the box's geometric centre).
            Defaults to BoxOnStandPose() (or BoxOnFloorPose() without stand).
        with_stand: if True, also adds the stand and welds it to the world right
            under the box (same x, y and yaw; stand top at the box's lowest
            contact points, so the box starts in contact without penetration).
            Raises ValueError if that would put the stand more than 5 mm into the
            floor: use BoxOnStandPose() to get a consistent X_WBox.
        name_prefix: optional scoped-name prefix for the model instances.

    Returns:
        BoxModels with the model instances and bodies.  The box body is a free
        body whose default pose is set with SetDefaultFloatingBaseBodyPose.
    """
    if X_WBox is None:
        X_WBox = BoxOnStandPose() if with_stand else BoxOnFloorPose()
    parser = Parser(plant, name_prefix)
    parser.SetAutoRenaming(True)
    AddWbilPackage(parser.package_map())
    (box,) = parser.AddModelsFromUrl(BOX_URL)
    box_body = plant.GetBodyByName("box", box)
    plant.SetDefaultFloatingBaseBodyPose(box_body, X_WBox)
    result = BoxModels(box=box, box_body=box_body)
    if with_stand:
        z_bottom = X_WBox.translation()[2] - BOX_SUPPORT_DROP - STAND_SIZE[2]
        if z_bottom < -0.005:
            raise ValueError(
                f"AddBox: a stand under a box at z={X_WBox.translation()[2]:.3f} would sink "
                f"{-z_bottom:.3f} m into the floor; use BoxOnStandPose()."
            )
        (stand,) = parser.AddModelsFromUrl(STAND_URL)
        stand_body = plant.GetBodyByName("stand", stand)
        p = X_WBox.translation()
        X_WStand = RigidTransform(_YawOnly(X_WBox.rotation()), [p[0], p[1], z_bottom])
        plant.WeldFrames(plant.world_frame(), stand_body.body_frame(), X_WStand)
        result.stand = stand
        result.stand_body = stand_body
    return result


# --------------------------------------------------------------------------
# Pedal bin (models/objects/trash_can.sdf).
# --------------------------------------------------------------------------

TRASH_CAN_GEAR_RATIO = 3.6
"""Coupler ratio: lid angle = TRASH_CAN_GEAR_RATIO * pedal angle (rad/rad)."""
TRASH_CAN_PEDAL_MAX = 0.38
"""Pedal travel (upper joint limit), rad; the lid then opens to ~78 deg."""
TRASH_CAN_PRESS_POINT = (-0.06, 0.0, 0.0075)
"""Top centre of the pedal plate in the pedal body frame, m (frame "pedal_press_point")."""


@dataclass
class TrashCan:
    """What AddTrashCan added."""

    model_instance: ModelInstanceIndex
    can_body: RigidBody
    lid_body: RigidBody
    pedal_body: RigidBody
    lid_joint: RevoluteJoint
    """Positive angle opens the lid (0 = closed)."""
    pedal_joint: RevoluteJoint
    """Positive angle presses the pedal down (0 = released)."""
    coupler_id: MultibodyConstraintId
    """The coupler constraint lid = gear_ratio * pedal."""
    gear_ratio: float = TRASH_CAN_GEAR_RATIO


def AddTrashCan(
    plant: MultibodyPlant,
    X_WCan: RigidTransform | None = None,
    weld_to_world: bool = False,
    name_prefix: str = "",
) -> TrashCan:
    """Adds the pedal bin and couples its lid to its pedal.

    The model frame is the centre of the can's footprint on the floor; the pedal
    points along the model's -x axis (toward a robot at the origin when the can
    is placed at +x with identity rotation).

    The lid and pedal hinges are tied by a coupler constraint
    (``q_lid = TRASH_CAN_GEAR_RATIO * q_pedal``).  The pedal hinge carries a
    return spring (declared in the SDFormat ``<dynamics>`` of the joint); the lid's
    own weight also closes the lid and lifts the pedal.  The pedal starts to move
    at ~70 N on the plate centre (~40 N near its tip; measured); fully pressed
    (0.38 rad) the lid is at ~78 deg.  Released, it closes in ~0.3 s.

    Args:
        plant: a SAP discrete plant, not finalized yet.
        X_WCan: default pose of the can frame; default 0.6 m in front of the
            robot, pedal toward it.  Keep it upright (z = 0).
        weld_to_world: weld the can to the world instead of leaving it a free
            body standing on the floor.
        name_prefix: optional scoped-name prefix for the model instance.
    """
    if X_WCan is None:
        X_WCan = RigidTransform([0.6, 0.0, 0.0])
    parser = Parser(plant, name_prefix)
    parser.SetAutoRenaming(True)
    AddWbilPackage(parser.package_map())
    (instance,) = parser.AddModelsFromUrl(TRASH_CAN_URL)
    can_body = plant.GetBodyByName("can", instance)
    if weld_to_world:
        plant.WeldFrames(plant.world_frame(), can_body.body_frame(), X_WCan)
    else:
        plant.SetDefaultFloatingBaseBodyPose(can_body, X_WCan)
    lid_joint = plant.GetJointByName("lid_hinge", instance)
    pedal_joint = plant.GetJointByName("pedal_hinge", instance)
    coupler_id = plant.AddCouplerConstraint(lid_joint, pedal_joint, TRASH_CAN_GEAR_RATIO, 0.0)
    return TrashCan(
        model_instance=instance,
        can_body=can_body,
        lid_body=plant.GetBodyByName("lid", instance),
        pedal_body=plant.GetBodyByName("pedal", instance),
        lid_joint=lid_joint,
        pedal_joint=pedal_joint,
        coupler_id=coupler_id,
    )


def LidAngle(plant: MultibodyPlant, context, can: TrashCan) -> float:
    """Returns the lid opening angle in rad (0 = closed, ~1.37 = fully open).

    ``context`` is the plant's context (not the diagram's).
    """
    del plant  # The joint knows its plant; kept for a uniform signature.
    return float(can.lid_joint.get_angle(context))


def PedalAngle(plant: MultibodyPlant, context, can: TrashCan) -> float:
    """Returns the pedal angle in rad (0 = released, 0.38 = fully pressed)."""
    del plant
    return float(can.pedal_joint.get_angle(context))


# --------------------------------------------------------------------------
# Cloth task: table + object + cloth (rigid plates or FEM).
# --------------------------------------------------------------------------

TABLE_TOP_SIZE = (0.60, 0.80, 0.04)
"""Table top (x depth, y width, thickness), m."""
TABLE_HEIGHT = 0.72
"""Height of the table's top surface above the table frame (the floor), m."""
CLOTH_OBJECT_SIZE = 0.15
"""Edge of the cube under the cloth, m."""
CLOTH_OBJECT_MASS = 0.5
COVERED_THRESHOLD = 0.2
"""ObjectUncoveredFraction() at or below this value counts as "covered"."""

_SUPPORT_SPHERE_RADIUS = 0.005
_SUPPORT_SPHERE_DROP = 0.001  # How far the support spheres stick out below a body.


def _ProximityXml(mu: float, stiffness: float, dissipation: float = 10.0, relaxation_time: float = 0.01) -> str:
    return (
        "<drake:proximity_properties>"
        f"<drake:mu_dynamic>{mu}</drake:mu_dynamic>"
        f"<drake:mu_static>{mu}</drake:mu_static>"
        f"<drake:point_contact_stiffness>{stiffness}</drake:point_contact_stiffness>"
        f"<drake:hunt_crossley_dissipation>{dissipation}</drake:hunt_crossley_dissipation>"
        f"<drake:relaxation_time>{relaxation_time}</drake:relaxation_time>"
        "</drake:proximity_properties>"
    )


def _BoxXml(name: str, pose, size, rgba, proximity: str | None) -> str:
    pose_s = " ".join(f"{v:.6g}" for v in pose)
    size_s = " ".join(f"{v:.6g}" for v in size)
    rgba_s = " ".join(f"{v:.3g}" for v in rgba)
    xml = (
        f'<visual name="{name}_visual"><pose>{pose_s}</pose>'
        f"<geometry><box><size>{size_s}</size></box></geometry>"
        f"<material><diffuse>{rgba_s}</diffuse></material></visual>"
    )
    if proximity is not None:
        xml += (
            f'<collision name="{name}"><pose>{pose_s}</pose>'
            f"<geometry><box><size>{size_s}</size></box></geometry>{proximity}</collision>"
        )
    return xml


def _SphereCollisionXml(name: str, position, radius: float, proximity: str) -> str:
    pose_s = " ".join(f"{v:.6g}" for v in position) + " 0 0 0"
    return (
        f'<collision name="{name}"><pose>{pose_s}</pose>'
        f"<geometry><sphere><radius>{radius}</radius></sphere></geometry>{proximity}</collision>"
    )


def _InertialXml(mass: float, size, com=(0.0, 0.0, 0.0)) -> str:
    a, b, c = size
    ixx, iyy, izz = (mass / 12 * (b * b + c * c), mass / 12 * (a * a + c * c), mass / 12 * (a * a + b * b))
    com_s = " ".join(f"{v:.6g}" for v in com)
    return (
        f"<inertial><pose>{com_s} 0 0 0</pose><mass>{mass:.9g}</mass><inertia>"
        f"<ixx>{ixx:.9g}</ixx><ixy>0</ixy><ixz>0</ixz><iyy>{iyy:.9g}</iyy>"
        f"<iyz>0</iyz><izz>{izz:.9g}</izz></inertia></inertial>"
    )


def _TableSdf(name: str = "cloth_table") -> str:
    """The table: frame at the centre of its footprint on the floor, top at TABLE_HEIGHT."""
    lx, ly, lt = TABLE_TOP_SIZE
    prox = _ProximityXml(mu=0.6, stiffness=1.0e5)
    wood, legs = (0.55, 0.42, 0.30, 1.0), (0.30, 0.25, 0.20, 1.0)
    xml = _BoxXml("top", (0, 0, TABLE_HEIGHT - lt / 2, 0, 0, 0), (lx, ly, lt), wood, prox)
    leg_h = TABLE_HEIGHT - lt
    for sx in (1, -1):
        for sy in (1, -1):
            xml += _BoxXml(
                f"leg_{'p' if sx > 0 else 'm'}{'p' if sy > 0 else 'm'}",
                (sx * (lx / 2 - 0.04), sy * (ly / 2 - 0.04), leg_h / 2, 0, 0, 0),
                (0.04, 0.04, leg_h),
                legs,
                prox,
            )
    return (
        '<?xml version="1.0"?><sdf version="1.9" xmlns:drake="http://drake.mit.edu">'
        f'<model name="{name}"><link name="table">'
        + _InertialXml(20.0, (lx, ly, TABLE_HEIGHT), (0, 0, TABLE_HEIGHT / 2))
        + xml
        + "</link></model></sdf>"
    )


def _ObjectSdf() -> str:
    """The cube under the cloth; frame at its centre; four support spheres below."""
    s = CLOTH_OBJECT_SIZE
    prox = _ProximityXml(mu=0.6, stiffness=2.0e4)
    xml = _BoxXml("cube", (0, 0, 0, 0, 0, 0), (s, s, s), (0.85, 0.25, 0.15, 1.0), prox)
    r = _SUPPORT_SPHERE_RADIUS
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        xml += _SphereCollisionXml(
            f"support_{i}",
            (sx * (s / 2 - r), sy * (s / 2 - r), -s / 2 + r - _SUPPORT_SPHERE_DROP),
            r,
            prox,
        )
    return (
        '<?xml version="1.0"?><sdf version="1.9" xmlns:drake="http://drake.mit.edu">'
        '<model name="cloth_object"><link name="object">'
        + _InertialXml(CLOTH_OBJECT_MASS, (s, s, s))
        + xml
        + "</link></model></sdf>"
    )


def _PlateClothSdf(
    grid: int,
    plate: float,
    thickness: float,
    plate_mass: float,
    tab_size: float,
    tab_mass: float,
    stiffness: float,
    mu: float,
) -> str:
    """N x N plates plus one grasp tab, all in one collision filter group (no self contact)."""
    prox = _ProximityXml(mu=mu, stiffness=stiffness, dissipation=5.0)
    colors = ((0.20, 0.35, 0.75, 1.0), (0.25, 0.45, 0.85, 1.0))
    links = []
    for i in range(grid):
        for j in range(grid):
            links.append(
                f'<link name="plate_{i}_{j}">'
                + _InertialXml(plate_mass, (plate, plate, thickness))
                + _BoxXml("plate", (0, 0, 0, 0, 0, 0), (plate, plate, thickness), colors[(i + j) % 2], prox)
                + "</link>"
            )
    tab_dims = (tab_size, tab_size, thickness * 1.5)
    links.append(
        '<link name="grasp_tab">'
        + _InertialXml(tab_mass, tab_dims)
        + _BoxXml("tab", (0, 0, 0, 0, 0, 0), tab_dims, (0.95, 0.80, 0.10, 1.0), prox)
        + "</link>"
    )
    members = "".join(f"<drake:member>plate_{i}_{j}</drake:member>" for i in range(grid) for j in range(grid))
    members += "<drake:member>grasp_tab</drake:member>"
    group = (
        f'<drake:collision_filter_group name="cloth_self">{members}'
        "<drake:ignored_collision_filter_group>cloth_self"
        "</drake:ignored_collision_filter_group></drake:collision_filter_group>"
    )
    return (
        '<?xml version="1.0"?><sdf version="1.9" xmlns:drake="http://drake.mit.edu">'
        '<model name="cloth">' + "".join(links) + group + "</model></sdf>"
    )


@dataclass
class ClothTask:
    """What AddClothTask added, plus what the cloth measures need."""

    cloth: str
    """"plates" or "fem"."""
    table: ModelInstanceIndex
    table_body: RigidBody
    object: ModelInstanceIndex
    object_body: RigidBody
    cloth_instance: ModelInstanceIndex
    cloth_bodies: list[RigidBody]
    """The plates, row-major: cloth_bodies[i * grid + j] is plate (i, j); i along x
    (i = 0 is the edge nearest the robot, -x), j along y.  Empty for "fem"."""
    grasp_tab: RigidBody
    """Light rigid tab at the middle of the cloth's -x edge: the grasp point."""
    grid: int
    cloth_size: float
    thickness: float
    object_size: float = CLOTH_OBJECT_SIZE
    deformable_id: DeformableBodyId | None = None
    """The FEM cloth's id ("fem" only)."""
    grasp_weld_id: MultibodyConstraintId | None = None
    """Weld between the tab and the hand body passed to AddClothTask, if any.
    ACTIVE in a new context (Drake has no default-inactive constraints): call
    SetClothGraspActive(plant, context, task, False) after creating the context."""
    grasp_hand: str | None = None
    """"right" or "left": the robot hand of the weld, where the station adds one
    (diagrams/grasp.py switches it)."""
    joints: list[QuaternionFloatingJoint] = field(default_factory=list)
    """Floating joints (with drag-like damping) of the plates and of the tab."""
    fem_top_triangles: np.ndarray | None = None
    """(M, 3) vertex indices of the FEM mesh's top surface ("fem" only)."""
    fem_mesh_path: Path | None = None

    @property
    def grasp_tab_joint(self) -> QuaternionFloatingJoint:
        """The tab's floating joint (its default pose is the tab's start pose)."""
        return self.joints[-1]


_PLATE_SURFACE_SCALE = 1.1
"""ClothSurface() draws each plate 10 % larger than it is, to close the seams that open
between plates (they are joined at edge mid-points only)."""


def _ClothPlatePoints(plant, context, task: ClothTask) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) and triangles (T, 3) of the plates' mid-surfaces in the world."""
    h = _PLATE_SURFACE_SCALE * task.cloth_size / task.grid / 2
    corners = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]])
    verts, tris = [], []
    for k, body in enumerate(task.cloth_bodies):
        X = plant.EvalBodyPoseInWorld(context, body)
        verts.append((X.rotation().matrix() @ corners.T).T + X.translation())
        tris += [[4 * k, 4 * k + 1, 4 * k + 2], [4 * k, 4 * k + 2, 4 * k + 3]]
    return np.vstack(verts), np.array(tris, dtype=int)


def ClothSurface(plant: MultibodyPlant, context, task: ClothTask) -> tuple[np.ndarray, np.ndarray]:
    """Returns the cloth surface as (vertices (V, 3) in world, triangles (T, 3)).

    Plates: each plate's mid-plane as two triangles, enlarged by 10 % so that the
    seams between plates do not count as holes.  FEM: the top face of the
    tetrahedral slab.  ``context`` is the plant's context.
    """
    if task.cloth == "plates":
        return _ClothPlatePoints(plant, context, task)
    q = plant.deformable_model().GetPositions(context, task.deformable_id)
    return np.asarray(q).T.copy(), task.fem_top_triangles


def _ObjectTopSamples(plant, context, task: ClothTask, n: int) -> tuple[np.ndarray, float]:
    """n x n sample points on the object's currently up-facing face (inset 10 %)."""
    X = plant.EvalBodyPoseInWorld(context, task.object_body)
    R = X.rotation().matrix()
    # The face whose outward normal points most upward: +-(column k of R).
    k = int(np.argmax(np.abs(R[2, :])))
    sign = 1.0 if R[2, k] > 0 else -1.0
    a, b = [m for m in range(3) if m != k]
    half = task.object_size / 2
    u = np.linspace(-0.8 * half, 0.8 * half, n)
    pts = []
    for ua in u:
        for ub in u:
            p = np.zeros(3)
            p[k], p[a], p[b] = sign * half, ua, ub
            pts.append(X @ p)
    pts = np.array(pts)
    return pts, float(pts[:, 2].max())


def ObjectUncoveredFraction(
    plant: MultibodyPlant,
    context,
    task: ClothTask,
    samples: int = 5,
    max_gap: float = 0.05,
    tolerance: float = 0.01,
) -> float:
    """The "object uncovered" measure, in [0, 1]: 0 = fully covered, 1 = fully bare.

    Definition: take ``samples`` x ``samples`` points evenly spread over the
    object's up-facing face (the face whose normal is closest to world +z, so the
    measure still works if the object is knocked over), inset by 10 % from its
    edges.  A point is covered if a vertical line through it crosses the cloth
    surface (ClothSurface) at a height between ``tolerance`` below and
    ``max_gap`` above the point, i.e. the cloth lies on (or just above) that part
    of the face; a cloth held up in the air above the object does not count.
    The measure is the fraction of points that are not covered.  The object
    counts as covered when the measure is <= COVERED_THRESHOLD.

    ``context`` is the plant's context.
    """
    points, _ = _ObjectTopSamples(plant, context, task, samples)
    verts, tris = ClothSurface(plant, context, task)
    if not np.all(np.isfinite(verts)):
        return 1.0
    A, B, C = verts[tris[:, 0]], verts[tris[:, 1]], verts[tris[:, 2]]
    # Barycentric coordinates of each point's xy in each triangle's xy projection.
    e1, e2 = (B - A)[:, :2], (C - A)[:, :2]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]  # (T,)
    valid = np.abs(det) > 1e-12
    covered = np.zeros(len(points), dtype=bool)
    for n, p in enumerate(points):
        d = p[:2] - A[:, :2]
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]) / det
            t = (e1[:, 0] * d[:, 1] - e1[:, 1] * d[:, 0]) / det
        inside = valid & (s >= -1e-9) & (t >= -1e-9) & (s + t <= 1 + 1e-9)
        if not np.any(inside):
            continue
        z = A[inside, 2] + s[inside] * (B - A)[inside, 2] + t[inside] * (C - A)[inside, 2]
        gap = z - p[2]
        covered[n] = bool(np.any((gap >= -tolerance) & (gap <= max_gap)))
    return float(1.0 - covered.mean())


def ObjectIsCovered(plant: MultibodyPlant, context, task: ClothTask) -> bool:
    """True iff ObjectUncoveredFraction() <= COVERED_THRESHOLD."""
    return ObjectUncoveredFraction(plant, context, task) <= COVERED_THRESHOLD


def ClothHangDepths(plant: MultibodyPlant, context, task: ClothTask) -> dict[str, float]:
    """How far the cloth hangs below the object's top on each side, m.

    For each side ("+x", "-x", "+y", "-y" of the object's frame) it takes the cloth
    vertices that lie horizontally beyond that face and returns (object top z) -
    (their lowest z); NaN if no cloth lies beyond that side.  A draped cloth has
    all four values clearly positive (~ the object height when it reaches the
    table).
    """
    verts, _ = ClothSurface(plant, context, task)
    X = plant.EvalBodyPoseInWorld(context, task.object_body)
    p_O = (X.inverse().rotation().matrix() @ verts.T).T + X.inverse().translation()
    half = task.object_size / 2
    top_z = X.translation()[2] + half
    out = {}
    for name, axis, sign in (("+x", 0, 1), ("-x", 0, -1), ("+y", 1, 1), ("-y", 1, -1)):
        beyond = sign * p_O[:, axis] > half
        out[name] = float(top_z - verts[beyond, 2].min()) if np.any(beyond) else float("nan")
    return out


def ClothGraspBodies(task: ClothTask) -> list[RigidBody]:
    """Rigid bodies a hand may grasp (weld to): the tab first, then the plates on
    the cloth's -x edge (the edge facing the robot), if the cloth is made of plates."""
    edge = [task.cloth_bodies[j] for j in range(task.grid)] if task.cloth_bodies else []
    return [task.grasp_tab] + edge


def SetClothGraspActive(plant: MultibodyPlant, context, task: ClothTask, active: bool) -> None:
    """Turns the hand-tab weld (if AddClothTask was given a hand body) on or off."""
    if task.grasp_weld_id is None:
        raise ValueError("AddClothTask was called without a hand body: no grasp weld.")
    plant.SetConstraintActiveStatus(context, task.grasp_weld_id, active)


def _WriteClothVtk(cells: int, size: float, thickness: float) -> tuple[Path, np.ndarray]:
    """Writes (or reuses) a one-layer tetrahedral slab (cells x cells x 1 hexes, six
    tets each) centred at the origin, in the mesh frame; returns its path and the
    top-surface triangles (vertex indices)."""
    n = cells + 1
    xs = np.linspace(-size / 2, size / 2, n)
    zs = (-thickness / 2, thickness / 2)

    def V(i, j, k):  # Vertex index; k = 0 bottom layer, 1 top layer.
        return k * n * n + i * n + j

    verts = np.array([[xs[i], xs[j], zs[k]] for k in range(2) for i in range(n) for j in range(n)])
    # Freudenthal (Kuhn) split of a hex into 6 tets sharing the main diagonal: it is
    # conforming across neighbouring hexes.
    corner = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0), (0, 0, 1), (1, 0, 1), (0, 1, 1), (1, 1, 1)]
    paths = [(1, 3), (1, 5), (2, 3), (2, 6), (4, 5), (4, 6)]
    tets = []
    for i in range(cells):
        for j in range(cells):
            c = [V(i + di, j + dj, dk) for di, dj, dk in corner]
            for a, b in paths:
                tet = [c[0], c[a], c[b], c[7]]
                P = verts[tet]
                if np.dot(np.cross(P[1] - P[0], P[2] - P[0]), P[3] - P[0]) < 0:
                    tet[1], tet[2] = tet[2], tet[1]
                tets.append(tet)
    top = []
    for i in range(cells):
        for j in range(cells):
            a, b, c, d = V(i, j, 1), V(i + 1, j, 1), V(i + 1, j + 1, 1), V(i, j + 1, 1)
            top += [[a, b, c], [a, c, d]]
    text = [
        "# vtk DataFile Version 3.0",
        "wbil cloth slab",
        "ASCII",
        "DATASET UNSTRUCTURED_GRID",
        f"POINTS {len(verts)} double",
    ]
    text += [f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in verts]
    text.append(f"CELLS {len(tets)} {5 * len(tets)}")
    text += [f"4 {a} {b} {c} {d}" for a, b, c, d in tets]
    text.append(f"CELL_TYPES {len(tets)}")
    text += ["10"] * len(tets)
    body = "\n".join(text) + "\n"
    digest = hashlib.sha1(body.encode()).hexdigest()[:12]
    folder = Path(tempfile.gettempdir()) / "wbil_cloth"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"cloth_{cells}_{digest}.vtk"
    if not path.exists():
        tmp = path.with_suffix(f".{np.random.randint(1 << 30)}.tmp")
        tmp.write_text(body)
        tmp.replace(path)
    return path, np.array(top, dtype=int)


def AddTable(plant: MultibodyPlant, X_WTable: RigidTransform | None = None, name_prefix: str = "") -> RigidBody:
    """Adds the cloth task's table alone (model "table"), welded to the world at ``X_WTable``
    (the centre of its footprint on the floor; default 0.55 m in front of the robot), its
    top at TABLE_HEIGHT: a fixed surface to press on. Returns the table body."""
    parser = Parser(plant, name_prefix)
    parser.SetAutoRenaming(True)
    (table,) = parser.AddModelsFromString(_TableSdf("table"), "sdf")
    body = plant.GetBodyByName("table", table)
    plant.WeldFrames(plant.world_frame(), body.body_frame(), X_WTable or RigidTransform([0.55, 0.0, 0.0]))
    return body


def AddClothTask(
    plant: MultibodyPlant,
    X_WTable: RigidTransform | None = None,
    cloth: str = "plates",
    grid: int = 6,
    cloth_size: float = 0.56,
    cloth_mass: float = 0.25,
    drop_height: float = 0.01,
    drag_time_constant: float = 0.2,
    shear_stiffness: float = 30.0,
    shear_damping: float = 0.1,
    hand_body: RigidBody | None = None,
    X_HandTab: RigidTransform | None = None,
    fem_cells: int = 14,
    fem_thickness: float = 0.006,
    fem_youngs_modulus: float = 3.0e4,
    name_prefix: str = "",
) -> ClothTask:
    """Adds a table, a 0.15 m cube (0.5 kg) on it, and a cloth spread flat above the cube.

    The cloth starts flat, ``drop_height`` above the cube's top and centred on it,
    and drapes by itself within ~1 s of simulation (it is not pre-draped).

    Args:
        plant: a SAP discrete plant, not finalized yet (may hold other models).
        X_WTable: pose of the table frame (centre of its footprint on the floor;
            top surface at TABLE_HEIGHT); the cube stands at the centre of the
            top.  Default: 0.55 m in front of the robot.
        cloth: "plates" (default): ``grid`` x ``grid`` thin rigid plates joined at
            the mid-points of their shared edges by ball constraints; or "fem":
            a Drake FEM deformable slab (``fem_cells`` x ``fem_cells`` x 1 hexes
            split into tetrahedra, written to a .vtk in the temp dir).  Meshcat
            does not draw deformable bodies in Drake 1.51.
        grid: plates per side ("plates").
        cloth_size: side length of the square cloth, m.
        cloth_mass: total cloth mass, kg (plus a 10 g grasp tab).
        drop_height: initial gap between the cube's top and the cloth, m.
        drag_time_constant: each plate (and the tab) hangs on a floating joint with
            viscous damping m / drag_time_constant (N s/m) and a matching angular
            damping: a crude air drag that lets the cloth settle ("plates" and
            the tab only; the FEM cloth uses Rayleigh mass damping instead).
        hand_body: if given, a weld constraint between this body and the tab is
            added (the tab at ``X_HandTab`` in the hand frame, default identity).
            It is active in a new context: switch it with SetClothGraspActive().
        fem_cells, fem_thickness, fem_youngs_modulus: FEM mesh and material.
        name_prefix: optional scoped-name prefix for the model instances.
    """
    if cloth not in ("plates", "fem"):
        raise ValueError(f"cloth must be 'plates' or 'fem', not {cloth!r}")
    if grid < 2:
        raise ValueError("grid must be >= 2")
    if X_WTable is None:
        X_WTable = RigidTransform([0.55, 0.0, 0.0])
    parser = Parser(plant, name_prefix)
    parser.SetAutoRenaming(True)
    AddWbilPackage(parser.package_map())

    (table,) = parser.AddModelsFromString(_TableSdf(), "sdf")
    table_body = plant.GetBodyByName("table", table)
    plant.WeldFrames(plant.world_frame(), table_body.body_frame(), X_WTable)

    (obj,) = parser.AddModelsFromString(_ObjectSdf(), "sdf")
    object_body = plant.GetBodyByName("object", obj)
    s = CLOTH_OBJECT_SIZE
    z_obj = TABLE_HEIGHT + s / 2 + _SUPPORT_SPHERE_DROP
    plant.SetDefaultFloatingBaseBodyPose(object_body, X_WTable @ RigidTransform([0, 0, z_obj]))

    z_cloth = TABLE_HEIGHT + s + _SUPPORT_SPHERE_DROP + drop_height
    R_WT = X_WTable.rotation()
    tab_size, tab_mass = 0.04, 0.01

    if cloth == "plates":
        plate = cloth_size / grid
        thickness = 0.004
        plate_mass = cloth_mass / grid**2
        (cloth_instance,) = parser.AddModelsFromString(
            _PlateClothSdf(grid, plate, thickness, plate_mass, tab_size, tab_mass, stiffness=2.0e3, mu=0.6),
            "sdf",
        )
        bodies = [plant.GetBodyByName(f"plate_{i}_{j}", cloth_instance) for i in range(grid) for j in range(grid)]
        z_cloth += thickness / 2
    else:
        thickness = fem_thickness
        (cloth_instance,) = parser.AddModelsFromString(
            '<?xml version="1.0"?><sdf version="1.9" xmlns:drake="http://drake.mit.edu">'
            '<model name="cloth"><link name="grasp_tab">'
            + _InertialXml(tab_mass, (tab_size, tab_size, 0.006))
            + _BoxXml("tab", (0, 0, 0, 0, 0, 0), (tab_size, tab_size, 0.006), (0.95, 0.80, 0.10, 1.0), None)
            + "</link></model></sdf>",
            "sdf",
        )
        bodies = []
        z_cloth += thickness / 2
    tab = plant.GetBodyByName("grasp_tab", cloth_instance)

    def AddDampedFloatingJoint(body: RigidBody, p_TB) -> QuaternionFloatingJoint:
        m = body.default_mass()
        inertia = body.default_rotational_inertia().get_moments().max()
        joint = plant.AddJoint(
            QuaternionFloatingJoint(
                f"{body.name()}_floating",
                plant.world_frame(),
                body.body_frame(),
                angular_damping=inertia / drag_time_constant,
                translational_damping=m / drag_time_constant,
            )
        )
        joint.SetDefaultPose(X_WTable @ RigidTransform(p_TB))
        return joint

    joints = []
    L = cloth_size
    # Tab: centred 2 cm outside the middle of the -x edge.
    p_T_tab = np.array([-L / 2 - tab_size / 2, 0.0, z_cloth])
    task_kwargs = {}
    if cloth == "plates":
        plate = L / grid
        for i in range(grid):
            for j in range(grid):
                p = np.array([(i - (grid - 1) / 2) * plate, (j - (grid - 1) / 2) * plate, z_cloth])
                joints.append(AddDampedFloatingJoint(bodies[i * grid + j], p))
        h = plate / 2
        for i in range(grid):
            for j in range(grid):
                b = bodies[i * grid + j]
                if i + 1 < grid:
                    plant.AddBallConstraint(b, [h, 0, 0], bodies[(i + 1) * grid + j], [-h, 0, 0])
                if j + 1 < grid:
                    plant.AddBallConstraint(b, [0, h, 0], bodies[i * grid + j + 1], [0, -h, 0])
        if shear_stiffness > 0:
            # Soft springs across both ends of every shared edge resist the in-plane
            # "rotating squares" mechanism that mid-point joints alone allow (and
            # twist), but hardly resist bending about the edge, so the cloth drapes.
            # Spring ends: d = 5 mm inside each plate, at 2 mm and 8 mm from the
            # corner along the edge.  Their distances to the joint point differ by
            # ~6 mm, so the spring can never collapse to zero length (Drake rejects
            # that), even with the cloth folded flat onto itself.
            d, e1, e2 = 0.005, 0.002, 0.008
            rest = float(np.hypot(2 * d, e2 - e1))
            for i in range(grid):
                for j in range(grid):
                    b = bodies[i * grid + j]
                    for s_ in (1, -1):
                        if i + 1 < grid:
                            plant.AddDistanceConstraint(
                                b,
                                [h - d, s_ * (h - e1), 0],
                                bodies[(i + 1) * grid + j],
                                [-h + d, s_ * (h - e2), 0],
                                rest,
                                shear_stiffness,
                                shear_damping,
                            )
                        if j + 1 < grid:
                            plant.AddDistanceConstraint(
                                b,
                                [s_ * (h - e1), h - d, 0],
                                bodies[i * grid + j + 1],
                                [s_ * (h - e2), -h + d, 0],
                                rest,
                                shear_stiffness,
                                shear_damping,
                            )
        joints.append(AddDampedFloatingJoint(tab, p_T_tab))
        p_tab_anchor = [tab_size / 2, 0, 0]  # On the tab's +x edge = cloth edge midpoint.
        if grid % 2 == 0:
            jl, jr = grid // 2 - 1, grid // 2  # Plates left/right of the middle (in y).
            plant.AddBallConstraint(tab, p_tab_anchor, bodies[jl], [-h, h, 0])
            plant.AddBallConstraint(tab, p_tab_anchor, bodies[jr], [-h, -h, 0])
        else:
            plant.AddBallConstraint(tab, p_tab_anchor, bodies[grid // 2], [-h, 0, 0])
    else:
        joints.append(AddDampedFloatingJoint(tab, p_T_tab))
        mesh_path, top_tris = _WriteClothVtk(fem_cells, L, thickness)
        X_WCloth = RigidTransform(R_WT, X_WTable @ np.array([0, 0, z_cloth]))
        # Drake scopes the name with the (auto-renamed, unique) model instance.
        geometry = GeometryInstance(X_WCloth, Mesh(str(mesh_path)), "cloth_fem")
        props = ProximityProperties()
        AddContactMaterial(friction=CoulombFriction(0.6, 0.6), properties=props)
        geometry.set_proximity_properties(props)
        config = DeformableBodyConfig()
        config.set_youngs_modulus(fem_youngs_modulus)
        config.set_poissons_ratio(0.3)
        config.set_mass_density(cloth_mass / (L * L * thickness))
        config.set_material_model(MaterialModel.kLinearCorotated)
        config.set_mass_damping_coefficient(1.0 / drag_time_constant)
        config.set_stiffness_damping_coefficient(0.002)
        deformable_id = plant.deformable_model().RegisterDeformableBody(geometry, cloth_instance, config, L / fem_cells)
        # Glue the vertices near the -x edge midpoint to the tab.
        X_WTab = X_WTable @ RigidTransform(p_T_tab)
        cell = L / fem_cells
        plant.deformable_model().AddFixedConstraint(
            deformable_id,
            tab,
            X_WTab.inverse() @ X_WCloth,
            Box(2 * cell * 0.6, 2.2 * cell, 4 * thickness),
            RigidTransform([tab_size / 2, 0, 0]),
        )
        task_kwargs = dict(deformable_id=deformable_id, fem_top_triangles=top_tris, fem_mesh_path=mesh_path)

    task = ClothTask(
        cloth=cloth,
        table=table,
        table_body=table_body,
        object=obj,
        object_body=object_body,
        cloth_instance=cloth_instance,
        cloth_bodies=bodies,
        grasp_tab=tab,
        grid=grid if cloth == "plates" else fem_cells,
        cloth_size=L,
        thickness=thickness,
        joints=joints,
        **task_kwargs,
    )
    if hand_body is not None:
        task.grasp_weld_id = plant.AddWeldConstraint(
            hand_body, X_HandTab if X_HandTab is not None else RigidTransform(), tab, RigidTransform()
        )
    return task


def MakeClothSceneAlone(
    time_step: float = 0.001,
    cloth: str = "plates",
    grid: int = 6,
    X_WTable: RigidTransform | None = None,
):
    """The cloth scene alone (a floor half-space, the table, the cube and the cloth of
    AddClothTask at ``X_WTable``) on a SAP plant: returns (diagram, plant, task), the
    plant finalized."""
    from pydrake.geometry import HalfSpace
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=time_step, discrete_contact_approximation="sap"), builder
    )
    ground = ProximityProperties()
    AddContactMaterial(dissipation=10.0, point_stiffness=1.0e5, friction=CoulombFriction(1.0, 1.0), properties=ground)
    plant.RegisterCollisionGeometry(plant.world_body(), RigidTransform(), HalfSpace(), "ground", ground)
    task = AddClothTask(plant, X_WTable, cloth=cloth, grid=grid)
    plant.Finalize()
    return builder.Build(), plant, task


def MeasureClothScene(
    cloth: str = "plates",
    time_step: float = 0.001,
    sim_time: float = 2.0,
    grid: int = 6,
    settle_time: float = 1.0,
) -> dict:
    """Simulates the cloth scene alone (floor + table + cube + cloth) and reports
    speed and drape.

    Returns a dict with the real-time factors (simulated time / wall time) over
    the whole run, over the first ``settle_time`` s (the cloth falls and drapes)
    and over the rest (cloth at rest), plus, at the end: ObjectUncoveredFraction,
    ClothHangDepths, whether all cloth vertices are finite, and the cube's
    displacement.  Used for docs/cloth.md (``python -m wbil.diagrams.task_objects``).
    """
    import time

    from pydrake.systems.analysis import Simulator

    t_build = time.perf_counter()
    diagram, plant, task = MakeClothSceneAlone(time_step, cloth, grid)
    simulator = Simulator(diagram)
    simulator.Initialize()
    build_s = time.perf_counter() - t_build
    context = plant.GetMyContextFromRoot(simulator.get_mutable_context())
    p0 = plant.EvalBodyPoseInWorld(context, task.object_body).translation()
    t0 = time.perf_counter()
    simulator.AdvanceTo(settle_time)
    t1 = time.perf_counter()
    simulator.AdvanceTo(sim_time)
    t2 = time.perf_counter()
    verts, _ = ClothSurface(plant, context, task)
    p1 = plant.EvalBodyPoseInWorld(context, task.object_body).translation()
    return {
        "cloth": cloth,
        "grid": task.grid,
        "time_step": time_step,
        "sim_time": sim_time,
        "build_s": round(build_s, 2),
        "rtf_total": round(sim_time / (t2 - t0), 3),
        "rtf_draping": round(settle_time / (t1 - t0), 3),
        "rtf_at_rest": round((sim_time - settle_time) / (t2 - t1), 3),
        "uncovered_fraction": ObjectUncoveredFraction(plant, context, task),
        "hang_depths": {k: round(v, 3) for k, v in ClothHangDepths(plant, context, task).items()},
        "finite": bool(np.all(np.isfinite(verts))),
        "cloth_z_range": [round(float(verts[:, 2].min()), 3), round(float(verts[:, 2].max()), 3)],
        "object_moved": round(float(np.linalg.norm(p1 - p0)), 4),
    }


if __name__ == "__main__":
    import argparse
    import json

    _parser = argparse.ArgumentParser(description="Measure the cloth scene alone.")
    _parser.add_argument("--cloth", choices=("plates", "fem"), default="plates")
    _parser.add_argument("--time-step", type=float, default=0.001)
    _parser.add_argument("--sim-time", type=float, default=2.0)
    _parser.add_argument("--grid", type=int, default=6)
    _args = _parser.parse_args()
    print(json.dumps(MeasureClothScene(_args.cloth, _args.time_step, _args.sim_time, _args.grid)))
