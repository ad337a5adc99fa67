"""Analytic range frames (table + boxes + vertical cylinders + a bright marker) for tests and
the benchmark: exact geometry to check the pipeline against, no simulator needed.

Rays are cast from a camera with known intrinsics and pose; every shape is intersected for
all pixels at once and the nearest hit wins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.common.geometry import look_at
from services.contracts.scene import CAMERA_EYE, TABLE_THICKNESS, TABLE_TOP_Z, TABLE_X, TABLE_Y
from services.perception.pipeline import unit_rays

AMP_BLACK = 400
AMP_OBJECT = 20000
AMP_MARKER = 65535  # an active emitter: saturates, whatever the range


@dataclass(frozen=True)
class Box:
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    amplitude: int = AMP_OBJECT


@dataclass(frozen=True)
class Cylinder:
    """Vertical cylinder standing on z0."""

    x: float
    y: float
    radius: float
    z0: float
    z1: float
    amplitude: int = AMP_OBJECT


@dataclass(frozen=True)
class Sphere:
    center: tuple[float, float, float]
    radius: float
    amplitude: int = AMP_MARKER


@dataclass
class Camera:
    width: int = 176
    height: int = 144
    hfov_deg: float = 43.6
    eye: tuple[float, float, float] = CAMERA_EYE  # the sim's default pose
    target: tuple[float, float, float] = (0.55, 0.0, 0.05)
    pose: np.ndarray = field(init=False)  # camera -> world 4x4 (OpenCV axes)

    def __post_init__(self) -> None:
        self.pose = look_at(np.asarray(self.eye, float), np.asarray(self.target, float))

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        f = (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)  # square pixels
        return f, f, (self.width - 1) / 2, (self.height - 1) / 2


def _hit_box(o: np.ndarray, d: np.ndarray, b: Box) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1 = (np.asarray(b.lo) - o) * inv
        t2 = (np.asarray(b.hi) - o) * inv
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    return np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)


def _hit_cylinder(o: np.ndarray, d: np.ndarray, c: Cylinder) -> np.ndarray:
    ox, oy = o[0] - c.x, o[1] - c.y
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (ox * d[:, 0] + oy * d[:, 1])
    cc = ox * ox + oy * oy - c.radius ** 2
    disc = b * b - 4 * a * cc
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(disc)) / (2 * a)
        z = o[2] + t_side * d[:, 2]
        side = np.where((disc >= 0) & (t_side > 0) & (z >= c.z0) & (z <= c.z1), t_side, np.inf)
        t_cap = (c.z1 - o[2]) / d[:, 2]
        px = o[0] + t_cap * d[:, 0] - c.x
        py = o[1] + t_cap * d[:, 1] - c.y
        cap = np.where((t_cap > 0) & (px * px + py * py <= c.radius ** 2), t_cap, np.inf)
    return np.minimum(side, cap)


def _hit_sphere(o: np.ndarray, d: np.ndarray, s: Sphere) -> np.ndarray:
    oc = o - np.asarray(s.center)
    b = d @ oc
    disc = b * b - (oc @ oc - s.radius ** 2)
    with np.errstate(invalid="ignore"):
        t = -b - np.sqrt(disc)
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def render(
    cam: Camera,
    shapes: list[Box | Cylinder | Sphere],
    *,
    table: Box | None = None,
    noise_m: float = 0.0,
    seed: int = 0,
    falloff: bool = False,
    amplitude_ref: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(range f32[H,W] radial m with 0 = no return, amplitude u16[H,W]).

    falloff: amplitude = shape amplitude / range^2 (shape amplitude read at 1 m), as the sim's
    camera does; amplitude_ref: range noise grows as sqrt(ref / amplitude), at most 5x.
    """
    d_cam = unit_rays(*cam.intrinsics, (cam.height, cam.width)).astype(np.float64)
    d = d_cam @ cam.pose[:3, :3].T
    o = cam.pose[:3, 3]
    best = np.full(d.shape[0], np.inf)
    amp = np.zeros(d.shape[0], np.uint16)
    for s in ([table] if table is not None else []) + list(shapes):  # per shape, not pixel
        if isinstance(s, Box):
            t = _hit_box(o, d, s)
        elif isinstance(s, Cylinder):
            t = _hit_cylinder(o, d, s)
        else:
            t = _hit_sphere(o, d, s)
        closer = t < best
        best[closer] = t[closer]
        amp[closer] = s.amplitude
    hit = np.isfinite(best)
    rng = np.where(hit, best, 0.0)
    ampf = amp.astype(np.float64)
    if falloff:
        emit = amp == AMP_MARKER
        ampf = np.clip(ampf / np.maximum(rng, 0.1) ** 2, 0, 65535) * hit
        ampf[emit] = AMP_MARKER
        amp = ampf.astype(np.uint16)
    if noise_m > 0:
        sigma = np.full(rng.shape, noise_m)
        if amplitude_ref is not None:
            sigma *= np.clip(np.sqrt(amplitude_ref / np.maximum(ampf, 1.0)), 1.0, 5.0)
        rng = rng + np.random.default_rng(seed).normal(0.0, 1.0, rng.shape) * sigma * hit
    return (
        rng.reshape(cam.height, cam.width).astype(np.float32),
        amp.reshape(cam.height, cam.width),
    )


def table_box(
    z: float = TABLE_TOP_Z, x: tuple[float, float] = TABLE_X, y: tuple[float, float] = TABLE_Y
) -> Box:
    """The scene's black table slab (4 cm thick) with its top at z."""
    return Box((x[0], y[0], z - TABLE_THICKNESS), (x[1], y[1], z), AMP_BLACK)
