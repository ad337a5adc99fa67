"""The scene every part of the stack assumes: the table, the object spot, the camera's
default pose, where the arm waits while the tutor demonstrates, and the table area an
object can be acted on and seen in.

Robot base frame throughout (x forward, y left, z up, metres; the table top is z = 0). The
sim builds its world from these values; the demo format, the random demonstrations, the
explore stage and the benchmarks place objects with them. The camera pose is only the sim's
default: perception never reads it, it calibrates the pose with the hand's LED marker.
"""

from __future__ import annotations

import numpy as np

#: the default object spot on the table top: a demo's ``start`` is an offset from it
OBJECT_SPOT = (0.60, 0.0)
TABLE_TOP_Z = 0.0
TABLE_X = (0.25, 1.05)
TABLE_Y = (-0.5, 0.5)
TABLE_THICKNESS = 0.04
#: the range camera's default pose: to the robot's right, looking down across the spot
CAMERA_EYE = (0.60, -0.95, 0.80)
CAMERA_TARGET = (0.60, 0.0, 0.05)

# Two watch poses, both out of the tutor's path and of the camera's view: at HOME the palm
# hangs at (0.60, 0, 0.30), right where fig8 and detour carry the object (17 of 20 random
# demos touched it). They are different poses reached through different interfaces, and
# each is what its users were measured with, so neither is derived from the other.
#: joint-space: ARM_HOME_Q with the base joint turned +90 deg (0.427 -> 1.997 rad), palm at
#: (0, 0.6, 0.3), every link off the table. For code that drives the arm's joints directly
#: (the in-process sim in tests and scripts/measure_pauses.py: force_control/move_joints).
WATCH_ARM_Q = (1.997, 0.604, -0.583, -1.70, 0.511, 0.709, 1.186)
#: Cartesian: the palm target the imitation stage sends to force_control/move_to before a
#: demonstration, back and to the left (the camera looks from the robot's right).
WATCH_POSITION = np.array([0.30, 0.30, 0.45])

#: where an object's centre can be for the arm to act on it and the camera to see it whole,
#: robot base frame (x forward, y left). Measured: IK of the behaviours' sideways palm
#: pose (force_control.behaviors.R_SIDE, palm at the object's right side, and the
#: approach point 8 cm further right) from HOME over a 5 cm grid at centre heights 3, 15
#: and 30 cm, and the sim's camera frustum (services/sim/tutor.visible_mask). Nearer than
#: x = 0.45 or to the left while near (x < 0.65) the elbow limit or the IK bites; right of
#: y = -0.36 a resting object leaves the view; far right corner unreachable low down.
REACH_POLYGON = np.array([(0.45, -0.36), (0.80, -0.36), (0.85, -0.31), (0.85, 0.25),
                          (0.65, 0.25), (0.60, -0.10), (0.45, -0.25)])


def reachable(xy: np.ndarray) -> np.ndarray:
    """Which object centres (N, 2) lie in REACH_POLYGON (ray casting, vectorised)."""
    p = np.atleast_2d(np.asarray(xy, dtype=float))
    a, b = REACH_POLYGON, np.roll(REACH_POLYGON, -1, axis=0)
    x, y = p[:, :1], p[:, 1:2]  # (N, 1) against (E,) edges
    crosses = (a[:, 1] > y) != (b[:, 1] > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = a[:, 0] + (y - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (np.count_nonzero(crosses & (x < xi), axis=1) % 2) == 1

#: where any position a learner stores can be, robot base frame, ((lo, hi) per axis, m): a
#: range check against garbage and unit mistakes, not a reach test. Generous on purpose: it
#: holds the table (TABLE_X, TABLE_Y; perception keeps voxels up to 0.5 m above its top),
#: the arm's whole reach (1.26 m of links and the hand: <= 1.5 m from the base) and the
#: camera (CAMERA_EYE), with >= 0.5 m to spare on every side but below the table top.
WORKSPACE_BOX = ((-2.0, 2.0), (-2.0, 2.0), (-1.0, 2.0))
