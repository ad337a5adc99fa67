"""Admittance (paper 2.3): the compensated wrench moves the commanded hand pose.

dp = K_f f_glob dt and dtheta = K_m m dt each tick, after a low-pass filter and a deadband,
accumulated as an offset that the controller adds to whatever Cartesian target the current
activity commands. So a push reshapes a running reach instead of replacing it. The gains
are velocities per unit load (m/s per N, rad/s per N.m), which keeps the behaviour
independent of the tick rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.common.errors import ConfigError


def _capped(x: np.ndarray, gain: float, cap: float) -> np.ndarray:
    """``gain * x``, shortened to length ``cap`` if longer (a speed limit)."""
    x = x * gain
    s = math.sqrt(float(x @ x))
    return x * (cap / s) if s > cap else x


@dataclass
class AdmittanceParams:
    """Gains and shaping; validated so a bad request cannot make the arm unstable."""

    k_f: float = 0.03  # m/s per N
    k_m: float = 0.4  # rad/s per N.m
    deadband_n: float = 0.5
    deadband_nm: float = 0.08
    smoothing: float = 0.2  # low-pass weight of the new sample per tick (1 = no filter)
    max_speed: float = 0.3  # m/s cap on the commanded offset rate
    max_rot_speed: float = 1.0  # rad/s

    def __post_init__(self) -> None:
        for name, lo, hi in (("k_f", 0.0, 0.5), ("k_m", 0.0, 10.0), ("deadband_n", 0.0, 50.0),
                             ("deadband_nm", 0.0, 10.0), ("smoothing", 1e-3, 1.0),
                             ("max_speed", 0.0, 2.0), ("max_rot_speed", 0.0, 5.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(name, f"expected a finite number, got {v!r}")
            if not lo <= v <= hi:
                raise ConfigError(name, f"must be within [{lo}, {hi}], got {v}")
            setattr(self, name, float(v))


def deadband(v: np.ndarray, width: float) -> np.ndarray:
    """Shrink a vector's magnitude by ``width`` (zero inside): continuous, no jump at the edge."""
    n = math.sqrt(float(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
    if n <= width:
        return _ZERO3
    return v * ((n - width) / n)


_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)


@dataclass
class Admittance:
    """Filter state and the accumulated pose offset (world frame)."""

    params: AdmittanceParams = field(default_factory=AdmittanceParams)
    enabled: bool = False
    offset_p: np.ndarray = field(default_factory=lambda: np.zeros(3))
    offset_rv: np.ndarray = field(default_factory=lambda: np.zeros(3))
    f_filt: np.ndarray = field(default_factory=lambda: np.zeros(3))
    m_filt: np.ndarray = field(default_factory=lambda: np.zeros(3))
    moving: bool = False

    def reset_filter(self) -> None:
        self.f_filt[:] = 0.0
        self.m_filt[:] = 0.0

    def clear_offset(self) -> None:
        self.offset_p[:] = 0.0
        self.offset_rv[:] = 0.0

    def update(self, f_world: np.ndarray, m_world: np.ndarray, dt: float) -> bool:
        """Filter the external wrench and integrate the offset; True if the offset changed."""
        P = self.params
        a = P.smoothing
        self.f_filt *= 1.0 - a
        self.f_filt += a * f_world
        self.m_filt *= 1.0 - a
        self.m_filt += a * m_world
        v = deadband(self.f_filt, P.deadband_n)
        w = deadband(self.m_filt, P.deadband_nm)
        changed = False
        if v is not _ZERO3 and P.k_f > 0.0:
            self.offset_p += _capped(v, P.k_f, P.max_speed) * dt
            changed = True
        if w is not _ZERO3 and P.k_m > 0.0:
            # rotations compose; for the small per-tick increments a sum is accurate enough
            self.offset_rv += _capped(w, P.k_m, P.max_rot_speed) * dt
            changed = True
        self.moving = changed
        return changed
