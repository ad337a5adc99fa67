"""Camera-to-robot calibration: find the hand's LED in the range image, fit a rigid transform.

The robot shows the LED at >= 8 hand poses; forward kinematics gives each LED position in
the robot frame, the range image gives it in the camera frame; a least-squares rigid fit
(Kabsch, no scale) maps one onto the other. The camera pose is never read from the sim.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from services.common.errors import ScaffoldError


class CalibrationError(ScaffoldError):
    """The point sets cannot give a transform; field names the offending input."""

    def __init__(self, message: str, field: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


@dataclass(frozen=True)
class RigidFit:
    transform: np.ndarray  # f64[4,4], camera -> robot
    rms_m: float
    max_m: float
    n: int
    residuals_m: np.ndarray  # f64[N] per-pose distance after the fit


def _check_points(name: str, pts: np.ndarray, min_points: int, min_spread_m: float) -> None:
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise CalibrationError(f"expected an [N,3] array, got shape {pts.shape}", name)
    if pts.shape[0] < min_points:
        raise CalibrationError(f"need >= {min_points} poses, got {pts.shape[0]}", name)
    if not np.isfinite(pts).all():
        raise CalibrationError("contains NaN or infinity", name)
    sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False) / np.sqrt(pts.shape[0])
    if sv[1] < min_spread_m:
        raise CalibrationError(
            f"points are (nearly) collinear or coincident (spread {sv[0]:.4f}, {sv[1]:.4f} m);"
            " move the hand to poses that span a plane or a volume",
            name,
        )


def fit_rigid(
    camera: np.ndarray, robot: np.ndarray, *, min_points: int = 8, min_spread_m: float = 0.01
) -> RigidFit:
    """Least-squares rotation + translation with robot ~= R @ camera + t (Kabsch)."""
    cam = np.asarray(camera, dtype=np.float64)
    rob = np.asarray(robot, dtype=np.float64)
    _check_points("camera", cam, min_points, min_spread_m)
    _check_points("robot", rob, min_points, min_spread_m)
    if cam.shape != rob.shape:
        raise CalibrationError(f"{rob.shape[0]} robot points for {cam.shape[0]} camera points",
                               "robot")
    mc, mr = cam.mean(axis=0), rob.mean(axis=0)
    h = (cam - mc).T @ (rob - mr)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0  # keep a rotation, never a reflection
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = mr - rot @ mc
    tf = np.eye(4)
    tf[:3, :3], tf[:3, 3] = rot, t
    res = np.linalg.norm(cam @ rot.T + t - rob, axis=1)
    return RigidFit(tf, float(np.sqrt(np.mean(res ** 2))), float(res.max()), cam.shape[0], res)


def check_transform(tf: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """A 4x4 rigid transform as f64, or CalibrationError (e.g. a corrupted stored value)."""
    tf = np.asarray(tf, dtype=np.float64)
    if tf.shape != (4, 4) or not np.isfinite(tf).all():
        raise CalibrationError(f"expected a finite 4x4 matrix, got shape {tf.shape}", "transform")
    rot = tf[:3, :3]
    if (np.abs(rot @ rot.T - np.eye(3)).max() > tol or abs(np.linalg.det(rot) - 1) > tol
            or np.abs(tf[3] - [0, 0, 0, 1]).max() > tol):
        raise CalibrationError("not a rigid transform", "transform")
    return tf


@dataclass(frozen=True)
class Marker:
    found: bool
    camera_xyz: np.ndarray  # f64[3]; zeros when not found
    n_pixels: int


def detect_marker(
    range_m: np.ndarray,
    amplitude: np.ndarray,
    rays: np.ndarray,
    *,
    min_amplitude: int,
    min_px: int,
    max_px: int,
    min_fill: float,
) -> Marker:
    """The LED: the largest compact very-bright blob with a range; its 3-D centroid.

    Compact = at most max_px pixels and filling at least min_fill of its bounding box, so
    a bright large surface or a glint streak is not taken for the LED. rays are the unit
    rays (f32[H*W,3]) of the frame's intrinsics.
    """
    bright = ((amplitude >= min_amplitude) & (range_m > 0) & np.isfinite(range_m))
    none = Marker(False, np.zeros(3), 0)
    if not bright.any():
        return none
    n, lab, stats, _ = cv2.connectedComponentsWithStats(
        bright.view(np.uint8), connectivity=8, ltype=cv2.CV_32S
    )
    area = stats[1:, cv2.CC_STAT_AREA]
    box = stats[1:, cv2.CC_STAT_WIDTH] * stats[1:, cv2.CC_STAT_HEIGHT]
    ok = (area >= min_px) & (area <= max_px) & (area >= min_fill * box)
    if not ok.any():
        return none
    best = 1 + int(np.argmax(np.where(ok, area, -1)))
    flat = np.flatnonzero(lab.ravel() == best)
    pts = rays[flat].astype(np.float64) * range_m.ravel()[flat, None]
    return Marker(True, pts.mean(axis=0), int(flat.size))
