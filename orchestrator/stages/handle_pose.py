"""A handle's pose from perceived voxels, and the rigid move from a taught handle to a new one.

The lookup table's trajectories hooked a handle somewhere else: another yaw, another object.
Turning them about the vertical (the paper's setting) fits a mug's side loop only. Here the
handle region's own pose is fitted, a frame F = [n, a, n x a] at its centroid: ``a`` the
bar's axis (the region's principal direction), ``n`` how the bar stands off the body
(horizontal, outward from the object's axis, made normal to ``a``; "up" for a bar that
points outward, such as a pan's rod, and for a bar over the body, such as a bucket's bail).
The taught trajectory is then moved by the rigid
transform that takes the taught frame onto the new one; the bar axis has two signs, so
every taught entry gives two candidates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class HandlePose:
    origin: np.ndarray  # the region's centroid (robot frame)
    frame: np.ndarray  # 3x3, columns n (stand-off), a (bar axis), n x a
    elongation: float  # sqrt(l1 / l2) of the region's spread: how bar-like it is
    n_points: int
    body: np.ndarray | None = None  # the point on the body's axis the pose was taken from

    def to_dict(self) -> dict:
        return {"origin": self.origin, "frame": self.frame, "elongation": self.elongation,
                "n_points": self.n_points}


def handle_pose(points: np.ndarray, center: np.ndarray) -> HandlePose:
    """The pose of a handle region (>= 3 points); ``center`` is a point on the body's axis:
    the centroid of the object's other voxels (not the bounding-box centre, which a handle
    drags off the axis at oblique yaws)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) < 3:
        raise ValueError(f"a handle region needs >= 3 voxels, got {len(p)}")
    o = p.mean(axis=0)
    w, vec = np.linalg.eigh(np.cov((p - o).T))
    a = vec[:, 2]
    elong = float(math.sqrt(max(w[2], 1e-12) / max(w[1], 1e-12)))
    off = o - np.asarray(center, dtype=np.float64)
    out = off.copy()
    out[2] = 0.0
    over = float(np.linalg.norm(out)) < 0.5 * max(off[2], 0.0)  # above the body: a bail
    if np.linalg.norm(out) < 1e-6:
        out = np.array([1.0, 0.0, 0.0])
    out /= np.linalg.norm(out)
    n = out - (out @ a) * a
    if over or np.linalg.norm(n) < 0.3:  # a bail, or a bar pointing outward: stands off up
        n = UP - (UP @ a) * a
    n /= np.linalg.norm(n)
    # a's sign: upward for a steep bar, else turning positively about the vertical
    third = np.cross(n, a)
    if abs(a[2]) > 0.3:
        if a[2] < 0:
            a = -a
    elif third[2] < 0:
        a = -a
    frame = np.stack([n, a, np.cross(n, a)], axis=1)
    return HandlePose(o, frame, elong, len(p), np.asarray(center, dtype=np.float64))


def body_centre(voxels: np.ndarray, handle: np.ndarray) -> np.ndarray:
    """The centroid of the voxels outside the handle region (all of them if none are)."""
    v = np.asarray(voxels, dtype=np.float64).reshape(-1, 3)
    rest = v[~np.asarray(handle, dtype=bool)]
    return (rest if len(rest) else v).mean(axis=0)


def flipped(pose: HandlePose) -> HandlePose:
    """The same handle with its bar axis the other way (a half turn about n)."""
    f = pose.frame * np.array([1.0, -1.0, -1.0])
    return HandlePose(pose.origin, f, pose.elongation, pose.n_points, pose.body)


def fit(taught: HandlePose, seen: HandlePose, max_shift_m: float = 0.03) -> dict:
    """The rigid move taught -> seen as force_control/retarget wants it: a rotation about the
    taught body's axis point and a shift; with its size (turn in degrees, shift in metres).

    A handle region's centroid moves sideways with what one view shows of it (2-5 cm between
    views of the same mug), the body's axis much less; so the move turns about the taught
    body and carries it onto the seen body, and of the handles' remaining offset the parts
    along the stand-off direction (farther out, closer in) and along the bar (higher, lower:
    another object's handle) are followed, each up to max_shift_m; the sideways part is not.
    Without body points it falls back to the handle centroids. ``tilt_deg``: how far the
    move turns the vertical (0 for a side loop at another yaw; ~90 onto a bail)."""
    rot = seen.frame @ taught.frame.T
    turn = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(rot) - 1.0) / 2.0))))
    if taught.body is None or seen.body is None:
        pivot, shift = taught.origin, seen.origin - taught.origin
    else:
        pivot = taught.body
        shift = seen.body - taught.body
        landed = rot @ (taught.origin - pivot) + pivot + shift
        rest = seen.origin - landed
        for axis in (seen.frame[:, 0], seen.frame[:, 1]):  # stand-off, along the bar
            shift = shift + float(np.clip(rest @ axis, -max_shift_m, max_shift_m)) * axis
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, float((rot @ UP) @ UP)))))
    return {"rotation": rot, "pivot": np.asarray(pivot, dtype=np.float64),
            "translation": np.asarray(shift, dtype=np.float64), "turn_deg": turn,
            "shift_m": float(np.linalg.norm(shift)), "tilt_deg": tilt,
            "taught_origin": np.asarray(taught.origin, dtype=np.float64)}


def candidates(taught: HandlePose, seen: HandlePose) -> list[dict]:
    """Both bar-axis signs of the seen handle, the smaller turn first."""
    out = [fit(taught, seen), fit(taught, flipped(seen))]
    return sorted(out, key=lambda c: c["turn_deg"])
