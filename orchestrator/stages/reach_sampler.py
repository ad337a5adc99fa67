"""Where the self-exploration baseline reaches: a search space that holds what was taught.

A fair baseline must be able to find the grasps the caregiver shows. Those hook a handle
with the fingers horizontal, slid in along their own axis, the palm 11.6-12.9 cm from the
object's centre at handle height. So the explorer draws, around the perceived object:
- the palm's target anywhere in an upright cylinder about the object's vertical axis (radius
  ``radius_m``), from just above the table to above the object's top;
- the approach direction uniformly over the upper hemisphere, horizontal included; the
  fingers point along it, into the object (as they slide in during a hook);
- the palm's roll about the fingers uniformly over the full turn.
Only the robot's perception sets the frame (the perceived centre and voxels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from services.common.errors import ConfigError


@dataclass(frozen=True)
class ReachSample:
    target: np.ndarray  # palm centre, robot frame
    orientation: np.ndarray  # palm xyzw: z = finger direction, x = palm normal
    approach_dir: np.ndarray  # unit, from the target back to the pre-reach point


@dataclass(frozen=True)
class ReachSampler:
    radius_m: float = 0.18
    floor_m: float = 0.03  # the palm centre at least this above the perceived bottom
    above_m: float = 0.06  # ... and at most this above the perceived top

    def __post_init__(self) -> None:
        if not (0.02 <= self.radius_m <= 0.4 and 0.0 <= self.floor_m <= 0.2
                and 0.0 <= self.above_m <= 0.3):
            raise ConfigError("explore", "radius_m in [0.02, 0.4], floor_m in [0, 0.2], "
                                         "above_m in [0, 0.3] m")

    def bounds(self, center: np.ndarray, voxels: np.ndarray) -> tuple[float, float]:
        """The palm heights searched, from the perceived object's bottom and top."""
        v = np.asarray(voxels, dtype=np.float64).reshape(-1, 3)
        lo = float(v[:, 2].min()) if len(v) else float(center[2])
        hi = float(v[:, 2].max()) if len(v) else float(center[2])
        return lo + self.floor_m, max(hi + self.above_m, lo + self.floor_m + 0.01)

    def sample(self, rng: np.random.Generator, center: np.ndarray,
               voxels: np.ndarray) -> ReachSample:
        c = np.asarray(center, dtype=np.float64)
        z_lo, z_hi = self.bounds(c, voxels)
        r = self.radius_m * math.sqrt(rng.uniform())  # uniform over the disk
        a = rng.uniform(-math.pi, math.pi)
        target = np.array([c[0] + r * math.cos(a), c[1] + r * math.sin(a),
                           rng.uniform(z_lo, z_hi)])
        # approach over the upper hemisphere, uniform in solid angle: cos(polar) ~ U(0, 1)
        up = rng.uniform(0.0, 1.0)
        az = rng.uniform(-math.pi, math.pi)
        s = math.sqrt(max(0.0, 1.0 - up * up))
        approach = np.array([s * math.cos(az), s * math.sin(az), up])
        roll = rng.uniform(-math.pi, math.pi)
        return ReachSample(target, palm_rotation(-approach, roll).as_quat(), approach)

    def contains(self, center: np.ndarray, voxels: np.ndarray, target: np.ndarray,
                 rotation: np.ndarray) -> bool:
        """Is a palm pose (target, 3x3 rotation) inside the search space?"""
        c = np.asarray(center, dtype=np.float64)
        p = np.asarray(target, dtype=np.float64)
        z_lo, z_hi = self.bounds(c, voxels)
        fingers = np.asarray(rotation, dtype=np.float64)[:, 2]
        return bool(math.hypot(p[0] - c[0], p[1] - c[1]) <= self.radius_m
                    and z_lo <= p[2] <= z_hi and -fingers[2] >= -1e-9)

    def hit_probability(self, center: np.ndarray, voxels: np.ndarray, pos_tol_m: float,
                        ang_tol_deg: float) -> float:
        """Chance that one draw lands within pos_tol of a given pose inside the space, with
        its finger direction and its roll each within ang_tol: why random search is slow."""
        z_lo, z_hi = self.bounds(np.asarray(center, dtype=np.float64), voxels)
        volume = math.pi * self.radius_m ** 2 * (z_hi - z_lo)
        ball = 4.0 / 3.0 * math.pi * pos_tol_m ** 3
        t = math.radians(ang_tol_deg)
        cap = (1.0 - math.cos(t))  # solid angle of the cone / the hemisphere's 2 pi
        roll = 2.0 * t / (2.0 * math.pi)
        return min(1.0, ball / volume) * cap * roll


def palm_rotation(fingers: np.ndarray, roll: float) -> Rotation:
    """The palm rotation whose z (finger direction) is ``fingers``, rolled about it."""
    z = np.asarray(fingers, dtype=np.float64)
    z = z / np.linalg.norm(z)
    ref = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(ref, z)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(z, e1)
    x = math.cos(roll) * e1 + math.sin(roll) * e2
    y = np.cross(z, x)
    return Rotation.from_matrix(np.stack([x, y, z], axis=1))
