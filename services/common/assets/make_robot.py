"""Generate robot.urdf: a 7-DoF iiwa-like arm on a stand + a 16-DoF five-fingered hand.

Run `python -m services.common.assets.make_robot` to rewrite robot.urdf next to this file;
tests check that the committed file matches this script's output.

Why primitives: capsules and boxes keep collision checks cheap (the control loop runs at
>= 1 kHz) and make the geometry explicit. Kinematics follow the KUKA iiwa (joint offsets
0.36 / 0.42 / 0.40 / 0.126 m, alternating z/y axes); the hand follows SIM_NOTES (palm box
3 x 8.5 x 9.5 cm, capsule phalanges r = 8 mm of 45/27/22 mm, four-joint thumb).

Frames. Base frame = world frame (x forward, y left, z up); the stand column runs from the
floor (z = -STAND_HEIGHT) up to z = 0. Palm frame (link `palm`, origin at the box centre):
+z points along the fingers, +x is the palm's front (fingers curl toward +x), +y is the
index/thumb side. The hand is mounted on the flange through the fixed joint `ft_joint`
(the F/T sensor), tilted by MOUNT_DEG about the palm normal so that with fingers
horizontal the wrist sits above the hand and clears the table (SIM_NOTES pitfall).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

STAND_HEIGHT = 0.75  # base frame sits at the table-top height on a vertical column
MOUNT_DEG = 30.0  # hand tilt about the palm normal (radial deviation)
BLACK = "0.04 0.04 0.04 1"
LED_OFF = "0.03 0.03 0.03 1"

PALM = (0.03, 0.085, 0.095)  # thickness (x), width (y), length (z)
PALM_MASS = 0.42
FINGER_R = 0.008
FINGER_LEN = (0.045, 0.027, 0.022)
FINGER_MASS = (0.030, 0.018, 0.014)
FINGER_Y = {"index": 0.0315, "middle": 0.0105, "ring": -0.0105, "little": -0.0315}
FINGER_LIM = ((0.0, 1.6), (0.0, 1.7), (0.0, 1.6))
THUMB_LEN = (0.040, 0.030, 0.025)
THUMB_MASS = (0.025, 0.018, 0.014)
THUMB_BASE = (0.006, 0.034, -0.025)  # thumb root in the palm frame
THUMB_LIM = ((0.0, 1.6), (-0.3, 1.2), (0.0, 1.4), (0.0, 1.4))
MARKER_XYZ = (-PALM[0] / 2 - 0.004, 0.0, 0.0)  # LED disc centre on the back of the hand
MARKER_R = 0.012
HAND_EFFORT = 4.0
HAND_VEL = 2.0

# arm: (name, offset along parent z to this joint, axis, lower, upper, effort, velocity)
ARM = (
    ("arm_joint_1", 0.1575, (0, 0, 1), -2.967, 2.967, 320.0, 1.71),
    ("arm_joint_2", 0.2025, (0, 1, 0), -2.094, 2.094, 320.0, 1.71),
    ("arm_joint_3", 0.2045, (0, 0, 1), -2.967, 2.967, 176.0, 1.75),
    ("arm_joint_4", 0.2155, (0, -1, 0), -2.094, 2.094, 176.0, 2.27),
    ("arm_joint_5", 0.1845, (0, 0, 1), -2.967, 2.967, 110.0, 2.44),
    ("arm_joint_6", 0.2155, (0, 1, 0), -2.094, 2.094, 40.0, 3.14),
    ("arm_joint_7", 0.0810, (0, 0, 1), -3.054, 3.054, 40.0, 3.14),
)
# arm links after each joint: (length to next joint along z, capsule radius, mass)
ARM_LINKS = (
    (0.2025, 0.065, 4.0),
    (0.2045, 0.060, 4.0),
    (0.2155, 0.058, 3.0),
    (0.1845, 0.055, 2.7),
    (0.2155, 0.050, 1.7),
    (0.0810, 0.045, 1.8),
    (0.0450, 0.040, 0.3),
)
FLANGE_TO_SENSOR = 0.020  # F/T sensor disc between flange and palm (part of link 7)


@dataclass(frozen=True)
class Inertia:
    mass: float
    ixx: float
    iyy: float
    izz: float


def _box(m: float, x: float, y: float, z: float) -> Inertia:
    return Inertia(m, m * (y * y + z * z) / 12, m * (x * x + z * z) / 12, m * (x * x + y * y) / 12)


def _cyl_z(m: float, r: float, length: float) -> Inertia:
    i = m * (3 * r * r + length * length) / 12
    return Inertia(m, i, i, m * r * r / 2)


def _f(v: float) -> str:
    s = f"{v:.6f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _v(*xs: float) -> str:
    return " ".join(_f(x) for x in xs)


def _inertial(inr: Inertia, xyz: tuple[float, float, float]) -> str:
    return (
        f'    <inertial><origin xyz="{_v(*xyz)}" rpy="0 0 0"/><mass value="{_f(inr.mass)}"/>'
        f'<inertia ixx="{inr.ixx:.3e}" ixy="0" ixz="0" iyy="{inr.iyy:.3e}" iyz="0" '
        f'izz="{inr.izz:.3e}"/></inertial>\n'
    )


def _shape(kind: str, geom: str, xyz: tuple[float, float, float], rgba: str | None,
           name: str = "") -> str:
    mat = f'<material name="{name or "black"}"><color rgba="{rgba}"/></material>' if rgba else ""
    return (
        f'    <{kind}><origin xyz="{_v(*xyz)}" rpy="0 0 0"/><geometry>{geom}</geometry>'
        f"{mat}</{kind}>\n"
    )


def _link(name: str, body: str) -> str:
    return f'  <link name="{name}">\n{body}  </link>\n'


def _joint(name: str, kind: str, parent: str, child: str, xyz: tuple[float, ...],
           rpy: tuple[float, ...] = (0, 0, 0), axis: tuple[float, ...] | None = None,
           limit: tuple[float, float, float, float] | None = None) -> str:
    s = f'  <joint name="{name}" type="{kind}">\n'
    s += f'    <parent link="{parent}"/><child link="{child}"/>\n'
    s += f'    <origin xyz="{_v(*xyz)}" rpy="{_v(*rpy)}"/>\n'
    if axis is not None:
        s += f'    <axis xyz="{_v(*axis)}"/>\n'
    if limit is not None:
        lo, hi, eff, vel = limit
        s += (f'    <limit lower="{_f(lo)}" upper="{_f(hi)}" effort="{_f(eff)}" '
              f'velocity="{_f(vel)}"/>\n')
        s += '    <dynamics damping="0.0" friction="0.0"/>\n'
    return s + "  </joint>\n"


def _capsule_link(name: str, length: float, r: float, mass: float, along: str = "z") -> str:
    """A phalanx / arm segment from its joint to `length` along +z (or +y)."""
    cyl = max(length - r, 0.002)
    centre = (0.0, 0.0, length / 2) if along == "z" else (0.0, length / 2, 0.0)
    geom = f'<capsule radius="{_f(r)}" length="{_f(cyl)}"/>'
    body = _inertial(_cyl_z(mass, r, length), centre)
    if along == "z":
        body += _shape("visual", geom, centre, BLACK)
        body += _shape("collision", geom, centre, None)
    else:  # capsules are along z: rotate to +y
        body += (
            f'    <visual><origin xyz="{_v(*centre)}" rpy="{_f(-math.pi / 2)} 0 0"/>'
            f'<geometry>{geom}</geometry><material name="black"><color rgba="{BLACK}"/>'
            f"</material></visual>\n"
            f'    <collision><origin xyz="{_v(*centre)}" rpy="{_f(-math.pi / 2)} 0 0"/>'
            f"<geometry>{geom}</geometry></collision>\n"
        )
    return _link(name, body)


def palm_mount() -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Origin (xyz, rpy) of ft_joint in link 7's frame: sensor face, tilted, to palm centre."""
    b = math.radians(MOUNT_DEG)
    z0 = ARM_LINKS[-1][0] + FLANGE_TO_SENSOR
    # palm z = Rx(-b) z = (0, sin b, cos b) in link-7 coordinates
    half = PALM[2] / 2
    return (0.0, half * math.sin(b), z0 + half * math.cos(b)), (-b, 0.0, 0.0)


def build() -> str:
    out = ['<?xml version="1.0"?>\n',
           "<!-- generated by services/common/assets/make_robot.py -->\n",
           '<robot name="scaffold_robot">\n']
    # base + stand column (the column is part of the fixed base link)
    base = _inertial(Inertia(20.0, 1.0, 1.0, 1.0), (0, 0, -STAND_HEIGHT / 2))
    col = f'<cylinder radius="0.08" length="{_f(STAND_HEIGHT)}"/>'
    body = f'<cylinder radius="0.07" length="{_f(ARM[0][1])}"/>'
    base += _shape("visual", col, (0, 0, -STAND_HEIGHT / 2), BLACK)
    base += _shape("collision", col, (0, 0, -STAND_HEIGHT / 2), None)
    base += _shape("visual", body, (0, 0, ARM[0][1] / 2), BLACK)
    base += _shape("collision", body, (0, 0, ARM[0][1] / 2), None)
    out.append(_link("base", base))
    parent = "base"
    arm = zip(ARM, ARM_LINKS, strict=True)
    for i, ((jname, off, axis, lo, hi, eff, vel), (length, r, m)) in enumerate(arm):
        child = f"arm_link_{i + 1}"
        out.append(_joint(jname, "revolute", parent, child, (0, 0, off), axis=axis,
                          limit=(lo, hi, eff, vel)))
        if i == len(ARM) - 1:  # flange link carries the F/T sensor disc
            link = _inertial(_cyl_z(m, r, length + FLANGE_TO_SENSOR), (0, 0, length / 2))
            geom = f'<cylinder radius="{_f(r)}" length="{_f(length)}"/>'
            link += _shape("visual", geom, (0, 0, length / 2), BLACK)
            link += _shape("collision", geom, (0, 0, length / 2), None)
            ft = f'<cylinder radius="0.035" length="{_f(FLANGE_TO_SENSOR)}"/>'
            link += _shape("visual", ft, (0, 0, length + FLANGE_TO_SENSOR / 2), BLACK)
            link += _shape("collision", ft, (0, 0, length + FLANGE_TO_SENSOR / 2), None)
            out.append(_link(child, link))
        else:
            out.append(_capsule_link(child, length, r, m))
        parent = child

    # the wrist: fixed joint carrying the F/T sensor
    xyz, rpy = palm_mount()
    out.append(_joint("ft_joint", "fixed", parent, "palm", xyz, rpy))
    geom = f'<box size="{_v(*PALM)}"/>'
    palm = _inertial(_box(PALM_MASS, *PALM), (0, 0, 0))
    palm += _shape("visual", geom, (0, 0, 0), BLACK)
    palm += _shape("collision", geom, (0, 0, 0), None)
    out.append(_link("palm", palm))
    # LED marker: visual only, so it never changes contacts
    out.append(_joint("marker_joint", "fixed", "palm", "marker", MARKER_XYZ, (0, math.pi / 2, 0)))
    led = _inertial(Inertia(0.001, 1e-7, 1e-7, 1e-7), (0, 0, 0))
    led += _shape("visual", f'<cylinder radius="{_f(MARKER_R)}" length="0.004"/>', (0, 0, 0),
                  LED_OFF, "led")
    out.append(_link("marker", led))

    # thumb: rotation (opposition), abduction, two flexions; links extend along +y
    out.append(_joint("thumb_j0", "revolute", "palm", "thumb_base", THUMB_BASE,
                      axis=(0, 0, -1), limit=(*THUMB_LIM[0], HAND_EFFORT, HAND_VEL)))
    tb = _inertial(Inertia(0.01, 1e-6, 1e-6, 1e-6), (0, 0, 0))
    out.append(_link("thumb_base", tb))
    names = ("thumb_proximal", "thumb_middle", "thumb_distal")
    axes = ((1, 0, 0), (0, 0, -1), (0, 0, -1))
    prev, off = "thumb_base", 0.0
    for k, (lname, ax) in enumerate(zip(names, axes, strict=True)):
        out.append(_joint(f"thumb_j{k + 1}", "revolute", prev, lname, (0, off, 0), axis=ax,
                          limit=(*THUMB_LIM[k + 1], HAND_EFFORT, HAND_VEL)))
        out.append(_capsule_link(lname, THUMB_LEN[k], FINGER_R, THUMB_MASS[k], along="y"))
        prev, off = lname, THUMB_LEN[k]
    # fingers: three flexion joints each about +y (curl toward the palm front, +x)
    for finger, y in FINGER_Y.items():
        prev, z = "palm", PALM[2] / 2
        for k, seg in enumerate(("proximal", "middle", "distal")):
            lname = f"{finger}_{seg}"
            out.append(_joint(f"{finger}_j{k + 1}", "revolute", prev, lname,
                              (0.0, y if k == 0 else 0.0, z), axis=(0, 1, 0),
                              limit=(*FINGER_LIM[k], HAND_EFFORT, HAND_VEL)))
            out.append(_capsule_link(lname, FINGER_LEN[k], FINGER_R, FINGER_MASS[k]))
            prev, z = lname, FINGER_LEN[k]
    out.append("</robot>\n")
    return "".join(out)


def output_path() -> Path:
    return Path(__file__).with_name("robot.urdf")


def main() -> None:
    output_path().write_text(build())
    print(output_path())


if __name__ == "__main__":
    main()
