"""Synthetic voxel objects (mug-, pan-, bucket-like) with handle labels, for tests and bench.

Surfaces are sampled densely, jittered like range noise and snapped to the perception
grid (voxel centres at (cell + 0.5) * voxel_m). ``view`` keeps only what one camera sees:
the surface facing the viewing direction plus the handle unless the body hides it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.contracts.scene import OBJECT_SPOT


@dataclass(frozen=True)
class SyntheticObject:
    voxels: np.ndarray  # f32[N,3]
    handle: np.ndarray  # bool[N] ground truth
    center: np.ndarray  # f64[3] bounding-box centre, as perception reports it
    handle_dir: np.ndarray  # f64[3] unit vector from the body axis towards the handle


def voxelise(points: np.ndarray, labels: np.ndarray, voxel_m: float = 0.01
             ) -> tuple[np.ndarray, np.ndarray]:
    """Grid voxel centres of the points; a voxel is labelled handle if most of its points are."""
    cells = np.floor(points / voxel_m).astype(np.int64)
    uniq, inv = np.unique(cells, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    frac = np.bincount(inv, weights=labels.astype(float), minlength=len(uniq)) / np.bincount(
        inv, minlength=len(uniq))
    return ((uniq + 0.5) * voxel_m).astype(np.float32), frac >= 0.5


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _cylinder_shell(rng: np.random.Generator, r: float, h: float, n: int) -> np.ndarray:
    th = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0, h, n)
    return np.c_[r * np.cos(th), r * np.sin(th), z]


def _disk(rng: np.random.Generator, r: float, z: float, n: int) -> np.ndarray:
    rr = r * np.sqrt(rng.uniform(0, 1, n))
    th = rng.uniform(0, 2 * np.pi, n)
    return np.c_[rr * np.cos(th), rr * np.sin(th), np.full(n, z)]


def _bar(rng: np.random.Generator, a: np.ndarray, b: np.ndarray, radius: float, n: int
         ) -> np.ndarray:
    """Surface of a round bar from a to b."""
    t = rng.uniform(0, 1, n)
    axis = b - a
    u = axis / np.linalg.norm(axis)
    w1 = np.cross(u, [0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0])
    w1 /= np.linalg.norm(w1)
    w2 = np.cross(u, w1)
    th = rng.uniform(0, 2 * np.pi, n)
    return a + t[:, None] * axis + radius * (np.cos(th)[:, None] * w1 + np.sin(th)[:, None] * w2)


def _finish(
    rng: np.random.Generator, body: np.ndarray, handle: np.ndarray, *, yaw_deg: float,
    origin: np.ndarray, view: np.ndarray | None, noise_m: float, voxel_m: float,
    occluder_r: float,
) -> SyntheticObject:
    pts = np.vstack([body, handle])
    lab = np.r_[np.zeros(len(body), bool), np.ones(len(handle), bool)]
    rot = _rot_z(np.radians(yaw_deg))
    pts = pts @ rot.T
    if view is not None:
        d = np.asarray(view, dtype=float)
        d = d / np.linalg.norm(d)  # from the object towards the camera
        dxy = d[:2] / max(1e-9, np.linalg.norm(d[:2]))
        radial = pts[:, :2] @ dxy
        perp = np.abs(pts[:, 0] * dxy[1] - pts[:, 1] * dxy[0])
        # body: the half facing the camera (+ its top rim); handle: unless behind the body
        keep_body = (radial > -0.003) | (pts[:, 2] > pts[:, 2].max() - 0.006)
        hidden = (radial < 0) & (perp < occluder_r)
        keep = np.where(lab, ~hidden, keep_body)
        pts, lab = pts[keep], lab[keep]
    pts = pts + rng.normal(0.0, noise_m, pts.shape) + origin
    vox, hl = voxelise(pts, lab, voxel_m)
    center = 0.5 * (vox.min(axis=0) + vox.max(axis=0)).astype(np.float64)
    hd = rot @ np.array([1.0, 0.0, 0.0])
    return SyntheticObject(vox, hl, center, hd)


def mug(
    rng: np.random.Generator, *, yaw_deg: float = 0.0, radius: float = 0.055,
    height: float = 0.13, gap: float = 0.03, bar: float = 0.02,
    view: tuple[float, float, float] | None = (-1.0, 0.0, 0.6), noise_m: float = 0.002,
    voxel_m: float = 0.01, origin: tuple[float, float, float] = (*OBJECT_SPOT, 0.05),
) -> SyntheticObject:
    """Cylinder shell + bottom + a C-shaped handle bar (thickness ``bar``) ``gap`` off the wall."""
    body = np.vstack([_cylinder_shell(rng, radius, height, 40_000),
                      _disk(rng, radius, 0.0, 8_000)])
    xo = radius + gap + bar / 2
    z0, z1 = 0.25 * height, 0.8 * height
    r = bar / 2
    handle = np.vstack([
        _bar(rng, np.array([radius - 0.003, 0, z0]), np.array([xo, 0, z0]), r, 4_000),
        _bar(rng, np.array([xo, 0, z0]), np.array([xo, 0, z1]), r, 8_000),
        _bar(rng, np.array([radius - 0.003, 0, z1]), np.array([xo, 0, z1]), r, 4_000),
    ])
    return _finish(rng, body, handle, yaw_deg=yaw_deg, origin=np.asarray(origin), view=view,
                   noise_m=noise_m, voxel_m=voxel_m, occluder_r=radius)


def pan(
    rng: np.random.Generator, *, yaw_deg: float = 0.0, radius: float = 0.10,
    depth: float = 0.04, length: float = 0.15, bar: float = 0.02,
    view: tuple[float, float, float] | None = (-1.0, 0.0, 0.6), noise_m: float = 0.002,
    voxel_m: float = 0.01, origin: tuple[float, float, float] = (*OBJECT_SPOT, 0.05),
) -> SyntheticObject:
    """A shallow pan (disk + low wall) with a long straight bar handle."""
    body = np.vstack([_disk(rng, radius, 0.0, 30_000),
                      _cylinder_shell(rng, radius, depth, 20_000)])
    z = depth * 0.8
    handle = _bar(rng, np.array([radius, 0, z]), np.array([radius + length, 0, z + 0.02]),
                  bar / 2, 12_000)
    return _finish(rng, body, handle, yaw_deg=yaw_deg, origin=np.asarray(origin), view=view,
                   noise_m=noise_m, voxel_m=voxel_m, occluder_r=radius)


def bucket(
    rng: np.random.Generator, *, yaw_deg: float = 0.0, radius: float = 0.08,
    height: float = 0.14, bar: float = 0.015,
    view: tuple[float, float, float] | None = (-1.0, 0.0, 0.6), noise_m: float = 0.002,
    voxel_m: float = 0.01, origin: tuple[float, float, float] = (*OBJECT_SPOT, 0.05),
) -> SyntheticObject:
    """A cylinder shell with an arched bail handle over its top."""
    body = np.vstack([_cylinder_shell(rng, radius, height, 50_000),
                      _disk(rng, radius, 0.0, 10_000)])
    th = rng.uniform(0, np.pi, 12_000)
    arc = np.c_[np.zeros_like(th), radius * np.cos(th), height + 0.02 + 0.07 * np.sin(th)]
    handle = arc + rng.normal(0, bar / 3, arc.shape)
    return _finish(rng, body, handle, yaw_deg=yaw_deg, origin=np.asarray(origin), view=view,
                   noise_m=noise_m, voxel_m=voxel_m, occluder_r=0.0)


def finger_points(obj: SyntheticObject, rng: np.random.Generator, n: int = 4,
                  spread_m: float = 0.05) -> np.ndarray:
    """Finger-axis points that touch part of the handle, as a first touch would.

    Fingers hook round the handle near its middle: ``n`` points spread along the handle's
    principal direction around a random handle voxel, one finger radius outside the bar.
    """
    hv = obj.voxels[obj.handle].astype(np.float64)
    if len(hv) < 2:
        raise ValueError("the handle is not visible in this view")
    c = hv.mean(axis=0)
    _, _, vt = np.linalg.svd(hv - c, full_matrices=False)
    along = vt[0]
    start = hv[rng.integers(len(hv))]
    t = np.linspace(-spread_m / 2, spread_m / 2, n)
    outward = obj.handle_dir
    return start + t[:, None] * along + 0.012 * outward
