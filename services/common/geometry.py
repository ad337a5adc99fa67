"""Small geometry helpers that more than one service needs (no simulator, no bus)."""

from __future__ import annotations

import math

import numpy as np


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> axis-angle vector (log map), robust near 0 and pi."""
    c = (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) * 0.5
    c = min(1.0, max(-1.0, c))
    th = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-6:
        return 0.5 * w
    if math.pi - th < 1e-4:
        # near pi: axis from the symmetric part
        B = 0.5 * (R + np.eye(3))
        k = int(np.argmax(np.diag(B)))
        axis = B[:, k] / math.sqrt(max(B[k, k], 1e-12))
        if w @ axis < 0:
            axis = -axis
        return th * axis / np.linalg.norm(axis)
    return w * (th / (2.0 * math.sin(th)))


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera -> world 4x4 for a camera at eye looking at target, world z up (optical axes:
    x right, y down, z forward)."""
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, z, eye
    return t
