r"""Writes ``jaxon.sdf``: a JAXON-like humanoid with two MSL-like hands.

The model is ours, written from the published figures in
``shared/reference/jaxon_facts.md`` (joint names, order, axes, offsets,
limits, masses, efforts, PD gains, sensor and end-effector offsets). Geometry
is made of primitives; inertias are those of the primitive that carries each
link's mass.

Run ``python -m wbil.models.jaxon.make_jaxon_sdf`` to regenerate the file; a
test checks that the committed file is what this script writes.

Modelling choices that the figures leave open:

- Each six-axis force/torque sensor is a weld joint between two bodies, so the
  simulator's joint reaction wrench is what a strain gauge would measure. The
  ankle-roll link (1.574 kg) is split into the link above the sensor (0.674 kg)
  and the sole below it (``*_FOOT``, 0.9 kg). The wrist-pitch link keeps its
  4.757 kg and the MSL-like hand (2.2 kg: palm 1.6, fingers and lock 0.6)
  hangs below the wrist sensor, so the model weighs about 116 kg.
- MSL HAND joint axes are given in each finger's own frame: index and middle
  fingers flex about their local z axis toward the palm side (+x of the hand),
  which puts the finger's local frame at a fixed rotation from the palm.
- Feet touch the ground with four corner spheres each (stable multi-point
  contact under SAP at 1 ms); a box slightly above the sole serves contact
  with objects (pedals).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape

DEG = math.pi / 180.0

# Gains for Drake's implicit PD (P Nm/rad, D Nm s/rad), from JSK's simulation
# settings for this robot.
LEG_GAINS = (33000.0, 240.0)
HIP_ROLL_GAINS = (83000.0, 240.0)
ANKLE_PITCH_GAINS = (47000.0, 240.0)
CHEST_GAINS = (83000.0, 240.0)
HEAD_GAINS = (10000.0, 200.0)
ARM_GAINS = (20000.0, 320.0)
# Not published: small finger servos, stiff enough to hold a hook posture.
FINGER_GAINS = (300.0, 3.0)
FINGER_EFFORT = 60.0
FINGER_VELOCITY = 4.0

COLORS = {
    "torso": "0.85 0.85 0.88 1",
    "leg": "0.75 0.1 0.1 1",
    "arm": "0.75 0.1 0.1 1",
    "joint": "0.25 0.25 0.28 1",
    "head": "0.92 0.92 0.95 1",
    "hand": "0.2 0.2 0.22 1",
    "foot": "0.3 0.3 0.33 1",
    "sensor": "0.9 0.75 0.1 1",
}

# Contact material: mu and the SAP dissipation time scale.
ROBOT_FRICTION = 1.0
FOOT_SPHERE_RADIUS = 0.01
# Support polygon of JSK's stabilizer (ankle frame): x -0.095..0.115, y +-0.065.
FOOT_CORNERS_XY = [(-0.095, -0.065), (-0.095, 0.065), (0.115, -0.065), (0.115, 0.065)]
SOLE_BELOW_ANKLE_ROLL = 0.1055
ANKLE_SENSOR_Z = -0.0825
WRIST_SENSOR_Z = -0.076
HAND_TIP_BELOW_WRIST_PITCH = 0.22
FOOT_TIP_BELOW_ANKLE_ROLL = 0.10


@dataclass
class Shape:
    """A primitive in the link frame: kind is box, cylinder (along z), sphere or capsule."""

    kind: str
    size: tuple
    xyz: tuple = (0.0, 0.0, 0.0)
    rpy: tuple = (0.0, 0.0, 0.0)
    color: str = "torso"
    collide: bool = True
    visual: bool = True
    name: str = ""


@dataclass
class Link:
    name: str
    mass: float
    com: tuple
    # Principal moments about the COM (link-frame aligned).
    inertia: tuple
    shapes: list = field(default_factory=list)
    # Pose of the link frame in the model frame at zero joint angles.
    xyz: tuple = (0.0, 0.0, 0.0)
    rpy: tuple = (0.0, 0.0, 0.0)


@dataclass
class Joint:
    name: str
    kind: str  # revolute or fixed
    parent: str
    child: str
    axis: tuple = (0.0, 0.0, 1.0)
    lower: float = 0.0
    upper: float = 0.0
    velocity: float = 0.0
    effort: float = 0.0
    gains: tuple = (0.0, 0.0)
    damping: float = 0.0


def BoxInertia(mass, size):
    x, y, z = size
    return (mass * (y * y + z * z) / 12.0, mass * (x * x + z * z) / 12.0, mass * (x * x + y * y) / 12.0)


def CylinderInertia(mass, radius, length):
    """Solid cylinder along z."""
    ixx = mass * (3 * radius * radius + length * length) / 12.0
    return (ixx, ixx, mass * radius * radius / 2.0)


def Add(a, b):
    return tuple(x + y for x, y in zip(a, b, strict=True))


class RobotBuilder:
    """Collects links and joints; link frames carry positions only (no fixed rotations)."""

    def __init__(self):
        self.links: dict[str, Link] = {}
        self.joints: list[Joint] = []
        self.frames: list[tuple] = []  # (name, link, xyz, rpy)

    def link(self, name, mass, com, inertia, shapes, xyz, rpy=(0.0, 0.0, 0.0)):
        self.links[name] = Link(name, mass, com, inertia, shapes, xyz, rpy)
        return self.links[name]

    def joint(self, joint):
        self.joints.append(joint)

    def frame(self, name, link, xyz, rpy=(0.0, 0.0, 0.0)):
        self.frames.append((name, link, xyz, rpy))


def _Limb(b, prefix, parent, parent_xyz, specs, color):
    """Chains revolute joints; each spec is (joint suffix, offset, axis, lo, hi, mass,
    shape-maker, gains, effort, velocity). Returns the last link name and its model-frame xyz."""
    xyz = parent_xyz
    for index, (offset, axis, lo, hi, mass, shapes, gains, effort, vel) in enumerate(specs):
        xyz = Add(xyz, offset)
        link_name = f"{prefix}_LINK{index}"
        com, inertia, link_shapes = shapes(mass, color)
        b.link(link_name, mass, com, inertia, link_shapes, xyz)
        b.joint(
            Joint(
                name=f"{prefix}_JOINT{index}",
                kind="revolute",
                parent=parent,
                child=link_name,
                axis=axis,
                lower=lo * DEG,
                upper=hi * DEG,
                velocity=vel,
                effort=effort,
                gains=gains,
            )
        )
        parent = link_name
    return parent, xyz


def Capsule(length, radius, color, extra=(), collide=True):
    """A segment hanging from the joint along -z; mass carried as a cylinder."""

    def make(mass, _color):
        com = (0.0, 0.0, -length / 2.0)
        inertia = CylinderInertia(mass, radius, length)
        shapes = [Shape("capsule", (radius, max(length - 2 * radius, 0.001)), com, color=color, collide=collide)]
        shapes += list(extra)
        return com, inertia, shapes

    return make


def Knob(radius, length, axis, color="joint", com=(0.0, 0.0, 0.0)):
    """A small actuator housing (visual only) around the joint axis."""
    rpy = {"x": (0.0, math.pi / 2, 0.0), "y": (math.pi / 2, 0.0, 0.0), "z": (0.0, 0.0, 0.0)}[axis]

    def make(mass, _color):
        inertia = CylinderInertia(mass, radius, length)
        # Reorder principal moments to the housing axis.
        if axis == "x":
            inertia = (inertia[2], inertia[0], inertia[1])
        elif axis == "y":
            inertia = (inertia[0], inertia[2], inertia[1])
        return com, inertia, [Shape("cylinder", (radius, length), com, rpy, color=color, collide=False)]

    return make


def BoxLink(size, center, color, collide=True):
    def make(mass, _color):
        return center, BoxInertia(mass, size), [Shape("box", size, center, color=color, collide=collide)]

    return make


def _Mirror(lo, hi, mirror):
    """Limits of a roll or yaw joint: the left side (mirror -1) mirrors the right's sign."""
    return (lo, hi) if mirror > 0 else (-hi, -lo)


def MakeJaxon() -> RobotBuilder:
    b = RobotBuilder()
    waist_z = 1.0185
    waist_xyz = (0.0, 0.0, waist_z)
    b.link(
        "WAIST",
        17.38,
        (0.0, 0.0, 0.03),
        BoxInertia(17.38, (0.20, 0.30, 0.18)),
        [Shape("box", (0.20, 0.30, 0.18), (0.0, 0.0, 0.03), color="torso")],
        waist_xyz,
    )
    b.frame("imu", "WAIST", (0.0, 0.0, 0.0))

    leg, hip_roll, ankle_pitch = LEG_GAINS, HIP_ROLL_GAINS, ANKLE_PITCH_GAINS
    for side, sy, prefix in (("right", -1.0, "RLEG"), ("left", 1.0, "LLEG")):
        mirror = 1.0 if side == "right" else -1.0

        y0, y1 = _Mirror(-58.8, 62.9, mirror)
        r0, r1 = _Mirror(-41.5, 30.0, mirror)
        a0, a1 = _Mirror(-60.0, 60.0, mirror)
        specs = [
            (
                (0.0, sy * 0.1, 0.0095),
                (0, 0, 1),
                y0,
                y1,
                2.915,
                Knob(0.05, 0.08, "z", com=(0, 0, -0.06)),
                leg,
                246.0,
                17.0,
            ),
            ((0.0, 0.0, -0.122), (1, 0, 0), r0, r1, 1.199, Knob(0.045, 0.09, "x"), hip_roll, 393.6, 17.0),
            ((0.0, 0.0, -0.01), (0, 1, 0), -121.4, 45.0, 5.783, Capsule(0.38, 0.065, "leg"), leg, 492.0, 17.0),
            ((0.0, 0.0, -0.38), (0, 1, 0), 0.0, 159.0, 3.156, Capsule(0.38, 0.055, "leg"), leg, 492.0, 17.0),
            ((0.0, 0.0, -0.38), (0, 1, 0), -79.4, 84.4, 0.836, Knob(0.04, 0.08, "y"), ankle_pitch, 295.2, 17.0),
            (
                (0.0, 0.0, -0.04),
                (1, 0, 0),
                a0,
                a1,
                0.674,
                Knob(0.035, 0.07, "x", color="sensor", com=(0, 0, -0.03)),
                leg,
                247.5,
                17.0,
            ),
        ]
        last, xyz = _Limb(b, prefix, "WAIST", waist_xyz, specs, "leg")
        # Ankle force/torque sensor: the sole hangs from a weld at the sensor frame.
        foot = f"{prefix}_FOOT"
        foot_xyz = Add(xyz, (0.0, 0.0, ANKLE_SENSOR_Z))
        sole_z = -(SOLE_BELOW_ANKLE_ROLL + ANKLE_SENSOR_Z)  # sole plane in the foot frame
        plate = (0.23, 0.14, 0.02)
        plate_center = (0.005, 0.0, sole_z + plate[2] / 2 + 0.002)
        shapes = [
            Shape("box", plate, plate_center, color="foot", collide=False),
            # Raised 5 mm so it touches objects (a pedal) but not flat ground.
            Shape(
                "box", (0.23, 0.14, 0.02), (0.005, 0.0, sole_z + 0.005 + 0.01), color="foot", visual=False, name="upper"
            ),
        ]
        for i, (x, y) in enumerate(FOOT_CORNERS_XY):
            shapes.append(
                Shape(
                    "sphere", (FOOT_SPHERE_RADIUS,), (x, y, sole_z + FOOT_SPHERE_RADIUS), color="joint", name=f"sole{i}"
                )
            )
        b.link(foot, 0.9, plate_center, BoxInertia(0.9, plate), shapes, foot_xyz)
        b.joint(Joint(f"{prefix}_FT_SENSOR_WELD", "fixed", last, foot))
        side_name = "Right" if side == "right" else "Left"
        b.frame(f"{side_name}AnkleFT", last, (0.0, 0.0, ANKLE_SENSOR_Z))
        # End effectors hang on the sensed side so that what they carry is measured.
        b.frame(f"{side_name}Foot", foot, (0.0, 0.0, -FOOT_TIP_BELOW_ANKLE_ROLL - ANKLE_SENSOR_Z))

    chest = CHEST_GAINS
    specs = [
        ((0.006, 0.0, 0.128), (1, 0, 0), -11.4, 11.4, 0.866, Knob(0.05, 0.08, "x"), chest, 787.2, 4.0),
        (
            (0.0, 0.0, 0.025),
            (0, 1, 0),
            -2.0,
            35.0,
            8.007,
            BoxLink((0.20, 0.26, 0.26), (0.0, 0.0, 0.14), "torso"),
            chest,
            787.2,
            4.0,
        ),
        (
            (0.0, 0.0, 0.3085),
            (0, 0, 1),
            -60.5,
            60.5,
            21.0,
            BoxLink((0.28, 0.34, 0.30), (-0.02, 0.0, -0.09), "torso"),
            chest,
            393.6,
            4.0,
        ),
    ]
    chest_top, chest_xyz = _Limb(b, "CHEST", "WAIST", waist_xyz, specs, "torso")
    specs = [
        (
            (-0.015, 0.0, 0.0835),
            (0, 0, 1),
            -33.0,
            31.0,
            1.086,
            Knob(0.04, 0.10, "z", com=(0, 0, 0.05)),
            HEAD_GAINS,
            472.3,
            4.0,
        ),
        (
            (0.0, 0.0, 0.102),
            (0, 1, 0),
            -33.0,
            40.0,
            4.274,
            BoxLink((0.20, 0.18, 0.21), (0.0, 0.0, 0.095), "head"),
            HEAD_GAINS,
            472.3,
            4.0,
        ),
    ]
    _Limb(b, "HEAD", chest_top, chest_xyz, specs, "head")
    # Head camera: optical frame C (z forward, x right, y down) in HEAD_LINK1.
    camera_rpy = (-math.pi / 2, 0.0, -math.pi / 2)
    b.frame("HeadCameraLeft", "HEAD_LINK1", (0.1005, 0.035, 0.05425), camera_rpy)
    b.frame("HeadCameraRight", "HEAD_LINK1", (0.1005, -0.035, 0.05425), camera_rpy)

    hands = []
    for side, sy, prefix in (("right", -1.0, "RARM"), ("left", 1.0, "LARM")):
        mirror = 1.0 if side == "right" else -1.0

        c0, c1 = _Mirror(-8.3, 81.4, mirror)
        s0, s1 = (-180.0, -15.8) if side == "right" else (15.8, 180.0)
        w0, w1 = _Mirror(-90.0, 88.5, mirror)
        arm = ARM_GAINS
        specs = [
            ((0.0, sy * 0.0875, 0.0), (0, 0, 1), c0, c1, 1.048, Knob(0.04, 0.06, "z"), arm, 472.3, 4.0),
            ((0.0, sy * 0.07275, 0.0), (0, 1, 0), -180.0, 180.0, 0.298, Knob(0.045, 0.05, "y"), arm, 472.3, 4.0),
            ((0.0, sy * 0.057, 0.0), (1, 0, 0), s0, s1, 2.168, Capsule(0.1965, 0.055, "arm"), arm, 472.3, 4.0),
            ((0.0, 0.0, -0.1965), (0, 0, 1), -180.0, 180.0, 1.315, Capsule(0.126, 0.05, "arm"), arm, 472.3, 4.0),
            ((0.0, 0.0, -0.126), (0, 1, 0), -125.5, 60.0, 2.641, Capsule(0.1275, 0.05, "arm"), arm, 472.3, 4.0),
            ((0.0, 0.0, -0.1275), (0, 0, 1), -180.0, 180.0, 1.305, Capsule(0.146, 0.045, "arm"), arm, 472.3, 4.0),
            ((0.0, 0.0, -0.146), (1, 0, 0), w0, w1, 0.505, Knob(0.035, 0.06, "x"), arm, 472.3, 4.0),
            ((0.0, 0.0, -0.04), (0, 1, 0), -81.0, 60.0, 4.757, Capsule(0.076, 0.045, "sensor"), arm, 475.3, 4.0),
        ]
        wrist, wrist_xyz = _Limb(b, prefix, chest_top, chest_xyz, specs, "arm")
        side_name = "Right" if side == "right" else "Left"
        b.frame(f"{side_name}WristFT", wrist, (0.0, 0.0, WRIST_SENSOR_Z))
        b.frame(f"{side_name}Hand", f"{prefix}_HAND", (0.0, 0.0, -HAND_TIP_BELOW_WRIST_PITCH - WRIST_SENSOR_Z))
        hands.append((side, prefix, wrist, Add(wrist_xyz, (0.0, 0.0, WRIST_SENSOR_Z))))
    # Hand joints come after all 33 body joints (wbil's joint order).
    for hand in hands:
        _AddHand(b, *hand)
    return b


def _AddHand(b, side, prefix, wrist, hand_xyz):
    """MSL-like hand: palm, thumb (2 joints), index (2), middle (1), lock lever (1)."""
    hp = "R" if side == "right" else "L"
    palm = f"{prefix}_HAND"
    palm_size = (0.05, 0.09, 0.10)
    palm_center = (0.0, 0.0, -0.06)
    b.link(
        palm,
        1.6,
        palm_center,
        BoxInertia(1.6, palm_size),
        [Shape("box", palm_size, palm_center, color="hand")],
        hand_xyz,
    )
    b.joint(Joint(f"{prefix}_FT_SENSOR_WELD", "fixed", wrist, palm))

    # Finger frames: local z is the flexion axis (hand -y), the finger extends along local -y.
    finger_rpy = (math.pi / 2, 0.0, 0.0)
    palm_bottom = -0.11
    radius = 0.011

    def finger_link(name, mass, length, xyz, rpy=finger_rpy):
        com = (0.0, -length / 2.0, 0.0)
        inertia = CylinderInertia(mass, radius, length)
        inertia = (inertia[0], inertia[2], inertia[1])  # cylinder along local y
        shape = Shape("capsule", (radius, length - 2 * radius), com, (math.pi / 2, 0.0, 0.0), color="hand")
        b.link(name, mass, com, inertia, [shape], xyz, rpy)

    def revolute(name, parent, child, axis, lo, hi):
        b.joint(
            Joint(
                f"{hp}_{name}",
                "revolute",
                parent,
                child,
                axis,
                lo,
                hi,
                FINGER_VELOCITY,
                FINGER_EFFORT,
                FINGER_GAINS,
                damping=0.05,
            )
        )

    mirror = 1.0 if side == "right" else -1.0
    index0 = f"{prefix}_INDEX_LINK0"
    finger_link(index0, 0.10, 0.045, Add(hand_xyz, (-0.01, mirror * -0.022, palm_bottom)))
    revolute("INDEX_JOINT0", palm, index0, (0, 0, 1), 0.0, 2.1)
    index1 = f"{prefix}_INDEX_LINK1"
    finger_link(index1, 0.07, 0.035, Add(hand_xyz, (-0.01, mirror * -0.022, palm_bottom - 0.045)))
    revolute("INDEX_JOINT1", index0, index1, (0, 0, 1), -1.58, 1.75)
    middle = f"{prefix}_MIDDLE_LINK0"
    finger_link(middle, 0.16, 0.08, Add(hand_xyz, (-0.01, mirror * 0.022, palm_bottom)))
    revolute("MIDDLE_JOINT0", palm, middle, (0, 0, 1), 0.0, 2.1)

    # Thumb: base swing about x, then flexion about y toward -x (toward the fingers).
    thumb0 = f"{prefix}_THUMB_LINK0"
    thumb0_xyz = Add(hand_xyz, (0.035, 0.0, palm_bottom + 0.01))
    b.link(
        thumb0,
        0.05,
        (0, 0, 0),
        CylinderInertia(0.05, 0.012, 0.02),
        [Shape("sphere", (0.014,), color="joint", collide=False)],
        thumb0_xyz,
    )
    lo, hi = (-2.1, 0.0) if side == "right" else (0.0, 2.1)
    revolute("THUMB_JOINT0", palm, thumb0, (1, 0, 0), lo, hi)
    thumb1 = f"{prefix}_THUMB_LINK1"
    length = 0.07
    com = (0.0, 0.0, -length / 2)
    shape = Shape("capsule", (radius, length - 2 * radius), com, color="hand")
    b.link(thumb1, 0.12, com, CylinderInertia(0.12, radius, length), [shape], thumb0_xyz)
    revolute("THUMB_JOINT1", thumb0, thumb1, (0, 1, 0), -1.58, 1.75)

    # Lock lever on the back of the palm (locks index and middle at 0/60/90/120 deg).
    lock = f"{prefix}_LOCK_LINK0"
    lock_xyz = Add(hand_xyz, (-0.03, 0.0, -0.03))
    lock_size = (0.01, 0.04, 0.04)
    b.link(
        lock,
        0.1,
        (0, 0, -0.02),
        BoxInertia(0.1, lock_size),
        [Shape("box", lock_size, (0, 0, -0.02), color="sensor", collide=False)],
        lock_xyz,
    )
    revolute("LOCK_JOINT0", palm, lock, (0, 1, 0), 0.0, 0.25)


# Collision filter groups: bodies that touch by construction.
def _FilterGroups(b):
    torso = ["WAIST", "CHEST_LINK0", "CHEST_LINK1", "CHEST_LINK2", "HEAD_LINK0", "HEAD_LINK1"]
    groups = {"torso": (torso, ["torso"])}
    for prefix in ("RLEG", "LLEG"):
        members = [n for n in b.links if n.startswith(prefix)]
        groups[prefix.lower()] = (members, [prefix.lower()])
        groups[prefix.lower() + "_hip"] = ([f"{prefix}_LINK{i}" for i in range(3)], ["torso"])
    for prefix in ("RARM", "LARM"):
        members = [n for n in b.links if n.startswith(prefix)]
        groups[prefix.lower()] = (members, [prefix.lower()])
        groups[prefix.lower() + "_shoulder"] = ([f"{prefix}_LINK{i}" for i in range(3)], ["torso"])
    return groups


def _Fmt(values):
    return " ".join(f"{v:.15g}" for v in values)


def _Geometry(shape):
    if shape.kind == "box":
        return f"<box><size>{_Fmt(shape.size)}</size></box>"
    if shape.kind == "cylinder":
        return f"<cylinder><radius>{shape.size[0]:.9g}</radius><length>{shape.size[1]:.9g}</length></cylinder>"
    if shape.kind == "sphere":
        return f"<sphere><radius>{shape.size[0]:.9g}</radius></sphere>"
    if shape.kind == "capsule":
        return f"<capsule><radius>{shape.size[0]:.9g}</radius><length>{shape.size[1]:.9g}</length></capsule>"
    raise ValueError(shape.kind)


def WriteSdf(b: RobotBuilder) -> str:
    out = [
        '<?xml version="1.0"?>',
        "<!-- Generated by make_jaxon_sdf.py from jaxon_facts.md; do not edit by hand. -->",
        '<sdf version="1.9" xmlns:drake="http://drake.mit.edu">',
        '<model name="jaxon">',
    ]
    for link in b.links.values():
        ixx, iyy, izz = link.inertia
        out.append(f'  <link name="{link.name}">')
        out.append(f"    <pose>{_Fmt(link.xyz + link.rpy)}</pose>")
        out.append(
            f"    <inertial><pose>{_Fmt(link.com + (0, 0, 0))}</pose><mass>{link.mass:.9g}</mass>"
            f"<inertia><ixx>{ixx:.9g}</ixx><iyy>{iyy:.9g}</iyy><izz>{izz:.9g}</izz>"
            "<ixy>0</ixy><ixz>0</ixz><iyz>0</iyz></inertia></inertial>"
        )
        for i, shape in enumerate(link.shapes):
            pose = f"<pose>{_Fmt(shape.xyz + shape.rpy)}</pose>"
            geometry = _Geometry(shape)
            tag = shape.name or str(i)
            if shape.visual:
                out.append(
                    f'    <visual name="visual_{tag}">{pose}<geometry>{geometry}</geometry>'
                    f"<material><diffuse>{COLORS[shape.color]}</diffuse></material></visual>"
                )
            if shape.collide:
                out.append(
                    f'    <collision name="collision_{tag}">{pose}<geometry>{geometry}</geometry>'
                    "<drake:proximity_properties>"
                    f"<drake:mu_dynamic>{ROBOT_FRICTION}</drake:mu_dynamic>"
                    f"<drake:mu_static>{ROBOT_FRICTION}</drake:mu_static>"
                    "<drake:hunt_crossley_dissipation>20</drake:hunt_crossley_dissipation>"
                    "<drake:relaxation_time>0.002</drake:relaxation_time>"
                    "</drake:proximity_properties></collision>"
                )
        out.append("  </link>")
    for joint in b.joints:
        out.append(f'  <joint name="{joint.name}" type="{joint.kind}">')
        out.append(f"    <parent>{joint.parent}</parent><child>{joint.child}</child>")
        if joint.kind == "revolute":
            out.append(
                f"    <axis><xyz>{_Fmt(joint.axis)}</xyz><limit><lower>{joint.lower:.9g}</lower>"
                f"<upper>{joint.upper:.9g}</upper><effort>{joint.effort:.9g}</effort>"
                f"<velocity>{joint.velocity:.9g}</velocity></limit>"
                f"<dynamics><damping>{joint.damping:.9g}</damping></dynamics></axis>"
            )
            out.append(f'    <drake:controller_gains p="{joint.gains[0]:.9g}" d="{joint.gains[1]:.9g}"/>')
        out.append("  </joint>")
    for name, link, xyz, rpy in b.frames:
        out.append(
            f'  <frame name="{escape(name)}" attached_to="{link}">'
            f'<pose relative_to="{link}">{_Fmt(xyz + rpy)}</pose></frame>'
        )
    for name, (members, ignored) in _FilterGroups(b).items():
        out.append(f'  <drake:collision_filter_group name="{name}">')
        out.extend(f"    <drake:member>{m}</drake:member>" for m in members)
        out.extend(
            f"    <drake:ignored_collision_filter_group>{g}</drake:ignored_collision_filter_group>" for g in ignored
        )
        out.append("  </drake:collision_filter_group>")
    out += ["</model>", "</sdf>", ""]
    return "\n".join(out)


SDF_PATH = Path(__file__).resolve().parent / "jaxon.sdf"


def main():
    SDF_PATH.write_text(WriteSdf(MakeJaxon()))
    print(f"wrote {SDF_PATH}")


if __name__ == "__main__":
    main()
