"""Wrist F/T and finger touch sensing on top of what pybullet's physics gives.

F/T reading (palm frame, fx fy fz N, mx my mz N·m) =
    physics (joint reaction of the fixed wrist joint: hand weight, contacts, pushes)
  + cable load(R)  (the sensor and hand cables pull on the hand depending on its pose)
  + bias (a constant offset, as every real F/T sensor has)
  + seeded Gaussian noise.

Cable load. With g = R_palm^T (0, 0, -1) the unit gravity direction seen in the palm frame
(smooth in the hand orientation) and e_z the palm's finger axis:
    f_cable = a * g + k * g_z * g              (a = cable_force, N, per axis; k = cable_quad)
    m_cable = c * g + (k / 10) * g_z * (e_z x g)   (c = cable_torque, N·m per axis)
The linear part looks like extra hanging mass with an anisotropic stiffness; the quadratic
part is what a plain "weight + offset" fit cannot absorb, so a richer compensation model
(e.g. quadratic terms in g) is rewarded, as in the paper's learned compensation.
"""

from __future__ import annotations

import numpy as np


class CableModel:
    """The orientation-dependent cable wrench, in the sensor (palm) frame."""

    def __init__(self, force: tuple[float, ...], torque: tuple[float, ...], quad: float,
                 bias: tuple[float, ...]) -> None:
        self.a = tuple(float(v) for v in force)
        self.c = tuple(float(v) for v in torque)
        self.k = float(quad)
        self.bias = tuple(float(v) for v in bias)

    def wrench_from_g(self, gx: float, gy: float, gz: float) -> list[float]:
        """Cable load + bias for gravity direction g in the palm frame (plain floats: hot path)."""
        a, c, b, k = self.a, self.c, self.bias, self.k
        kq = k * gz
        km = 0.1 * kq  # (k / 10) * g_z, times e_z x g = (-g_y, g_x, 0)
        return [a[0] * gx + kq * gx + b[0], a[1] * gy + kq * gy + b[1], a[2] * gz + kq * gz + b[2],
                c[0] * gx - km * gy + b[3], c[1] * gy + km * gx + b[4], c[2] * gz + b[5]]

    def reading(self, raw: tuple, gx: float, gy: float, gz: float, noise: list[float]
                ) -> list[float]:
        """raw (the joint reaction) + cable load + bias + noise, per axis in that order: the
        F/T reading as plain floats (the same sums as adding the three as arrays)."""
        a, c, b, k = self.a, self.c, self.bias, self.k
        kq = k * gz
        km = 0.1 * kq
        return [raw[0] + (a[0] * gx + kq * gx + b[0]) + noise[0],
                raw[1] + (a[1] * gy + kq * gy + b[1]) + noise[1],
                raw[2] + (a[2] * gz + kq * gz + b[2]) + noise[2],
                raw[3] + (c[0] * gx - km * gy + b[3]) + noise[3],
                raw[4] + (c[1] * gy + km * gx + b[4]) + noise[4],
                raw[5] + (c[2] * gz + b[5]) + noise[5]]

    def wrench(self, rot: np.ndarray) -> np.ndarray:
        """rot: (3, 3) palm orientation (world <- palm). Returns (6,) cable load + bias."""
        g = -np.asarray(rot, dtype=float)[2]  # R^T (0, 0, -1) = minus the third row of R
        return np.array(self.wrench_from_g(float(g[0]), float(g[1]), float(g[2])))


class NoiseBlock:
    """Seeded Gaussian noise drawn in blocks, so a tick costs a slice, not an RNG call."""

    def __init__(self, rng: np.random.Generator, sigma: np.ndarray, block: int = 4096) -> None:
        self.rng = rng
        self.sigma = np.asarray(sigma, dtype=float)
        self.block = block
        self._buf = np.empty((0, self.sigma.size))
        self._rows: list[list[float]] = []
        self._i = 0

    def _draw(self) -> None:
        self._buf = self.rng.standard_normal((self.block, self.sigma.size)) * self.sigma
        self._rows = self._buf.tolist()  # the same numbers as floats, converted once a block
        self._i = 0

    def next(self) -> np.ndarray:
        if self._i >= len(self._buf):
            self._draw()
        row = self._buf[self._i]
        self._i += 1
        return row

    def next_list(self) -> list[float]:
        """The next row as plain floats (same stream as next())."""
        if self._i >= len(self._buf):
            self._draw()
        row = self._rows[self._i]
        self._i += 1
        return row


class TouchMap:
    """Maps the robot's contact list to the per-link touch array in one lookup."""

    def __init__(self, robot: int, link_to_slot: dict[int, int], n_links: int) -> None:
        self.robot = robot
        self.n = len(link_to_slot)
        # index by link + 1 (base link -1 -> 0); slot n = "not a touch link" (discarded)
        self.lut = np.full(n_links + 1, self.n, dtype=np.int64)
        for link, slot in link_to_slot.items():
            self.lut[link + 1] = slot
        self._lut = self.lut.tolist()  # read per contact: a list index is cheaper

    def read(self, contacts: tuple) -> np.ndarray:
        """contacts: getContactPoints(bodyA=robot). 1 per touch link touching a non-robot body."""
        if not contacts:
            return np.zeros(self.n, dtype=np.uint8)
        robot, lut = self.robot, self._lut
        hit = [0] * (self.n + 1)
        for c in contacts:  # a dozen while holding: a loop beats building index arrays
            if c[2] != robot:
                hit[lut[c[3] + 1]] = 1
        return np.array(hit[: self.n], dtype=np.uint8)
