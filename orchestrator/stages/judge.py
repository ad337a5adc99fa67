"""What the robot concludes from its own senses, and what evaluation reads from ground truth.

Everything here is plain numpy over decoded payloads, so it is tested without a bus. The
robot's judgement of a grasp uses only perception: an object whose perceived points rose
well above where they rested has left the table. Ground truth (sim/gt/*) enters only the
evaluation helpers at the bottom, never a decision.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from services.common.errors import ConfigError


class NothingSeen(Exception):
    """Perception reported no visible object."""


@dataclass(frozen=True)
class JudgeConfig:
    """How far the perceived bottom must rise (m) and how near it must stay (m) to count."""

    rise_m: float = 0.03
    near_m: float = 0.20

    def __post_init__(self) -> None:
        if not 0.005 <= self.rise_m <= 0.5:
            raise ConfigError("rise_m", "must be in 0.005..0.5 m")
        if not self.near_m > 0:
            raise ConfigError("near_m", "must be > 0")


def visible_objects(snapshot: dict) -> list[dict]:
    return [o for o in snapshot.get("objects", []) if o.get("visible", True)
            and int(o.get("n_voxels", 0)) > 0]


def nothing_seen_message(spawned: Mapping[str, Any] | None = None) -> str:
    """What to tell the human when perception sees nothing: with the sim's spawn reply, its
    warning (the object was placed outside the camera's view) if it gave one."""
    msg = "no object was seen: perception sees no object on the table"
    spawned = spawned or {}
    if spawned.get("warning"):
        return f"{msg}; at spawn the sim warned: {spawned['warning']}"
    if spawned.get("in_view") is False:
        return f"{msg}; the spawned object is outside the camera's view"
    return f"{msg} (is the object inside the camera's view?)"


def pick_object(snapshot: dict, spawned: Mapping[str, Any] | None = None) -> dict:
    """The object the robot attends to: the largest visible one (one object on the table).

    ``spawned`` (the sim's spawn reply) only words the NothingSeen message for the human;
    the choice itself is perception's alone.
    """
    objs = visible_objects(snapshot)
    if not objs:
        raise NothingSeen(nothing_seen_message(spawned))
    return max(objs, key=lambda o: int(o.get("n_voxels", 0)))


def judge_lift(before: dict, after: dict, cfg: JudgeConfig | None = None,
               felt: dict | None = None) -> dict:
    """Did the attended object leave the table? From two perceived snapshots (and the wrist).

    ``before`` is the attended object before the reach; ``after`` the snapshot once the
    hand has lifted. Success needs something visible near the old place whose lowest and
    highest perceived points are both at least ``rise_m`` above the old ones, and nothing
    visible still resting there (so the rising hand beside a mug left standing is no
    success). An
    object knocked over or pushed along the table keeps its bottom near the table and fails.

    ``felt`` is the grasp's reply (force_control): when nothing at all is visible near the
    old place after the lift (the raised object hidden by the hand or above the view), the
    spot is empty and the robot's own wrist decides: grasped and carrying a load
    (``lifted_by_force``). Whatever perception still sees there always decides.
    """
    cfg = cfg or JudgeConfig()
    base_z = float(np.asarray(before["min"], dtype=np.float64)[2])
    top_z = float(np.asarray(before["max"], dtype=np.float64)[2])
    xy0 = np.asarray(before["center"], dtype=np.float64)[:2]
    rises, top_rises = [], []
    for o in visible_objects(after):
        c = np.asarray(o["center"], dtype=np.float64)
        if np.linalg.norm(c[:2] - xy0) <= cfg.near_m:
            rises.append(float(np.asarray(o["min"], dtype=np.float64)[2]) - base_z)
            top_rises.append(float(np.asarray(o["max"], dtype=np.float64)[2]) - top_z)
    best = max(rises) if rises else None
    k = int(np.argmax(rises)) if rises else -1
    # the hand in front of an object left standing hides its lower part, so its visible
    # bottom "rises"; a lifted object's top rises with it, a hidden one's does not
    top = top_rises[k] if rises else None
    resting = any(r < cfg.rise_m / 2 for r in rises)
    success = (best is not None and best >= cfg.rise_m and top >= cfg.rise_m
               and not resting)
    rule = (f"perceived bottom and top rose >= {cfg.rise_m:g} m within {cfg.near_m:g} m, "
            "nothing left resting there")
    by_load = bool(not rises and felt and felt.get("grasped") and felt.get("lifted_by_force"))
    if by_load:
        success = True
        rule = (f"nothing visible within {cfg.near_m:g} m of where it stood; the wrist "
                "carries the grasped load")
    return {"success": bool(success), "rise_m": best, "top_rise_m": top, "seen": bool(rises),
            "resting": bool(resting), "by_load": by_load, "rule": rule}


def touch_points(first_touch: dict | None, fk: dict | None = None) -> np.ndarray:
    """(K, 3) robot-frame points where the fingers first touched.

    force_control's reply carries them (FK of the touching links); an older reply without
    ``points`` falls back to the touching links' origins from a force_control/fk answer.
    """
    if not first_touch:
        return np.zeros((0, 3))
    pts = first_touch.get("points")
    if pts is not None:
        return np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    if fk is None:
        return np.zeros((0, 3))
    links = list(fk.get("touch_links", []))
    fingers = np.asarray(fk.get("fingers", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    want = set(first_touch.get("links", []))
    idx = [i for i, name in enumerate(links) if name in want and i < len(fingers)]
    return fingers[idx]


def contacted(voxels: np.ndarray, points: np.ndarray, radius_m: float) -> np.ndarray:
    """Indices of voxels within ``radius_m`` of any touch point (for the figures)."""
    v = np.asarray(voxels, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(v) == 0 or len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    d, _ = cKDTree(p).query(v, k=1, distance_upper_bound=radius_m)
    return np.flatnonzero(np.isfinite(d))


def handle_yaw(offset: Any) -> float:
    """Direction (rad) of a handle offset from the object centre, about the vertical."""
    o = np.asarray(offset, dtype=np.float64)
    return float(math.atan2(o[1], o[0]))


def wrap_angle(a: float) -> float:
    return float((a + math.pi) % (2 * math.pi) - math.pi)


# --- evaluation only (ground truth) ---------------------------------------------------------


def project(points: np.ndarray, camera_to_robot: np.ndarray, fx: float, fy: float, cx: float,
            cy: float) -> tuple[np.ndarray, np.ndarray]:
    """Robot-frame points -> integer pixel (row, col) of the pinhole camera."""
    t = np.asarray(camera_to_robot, dtype=np.float64)
    rot, trans = t[:3, :3], t[:3, 3]
    cam = (np.asarray(points, dtype=np.float64) - trans) @ rot  # R^T (p - t)
    z = np.where(cam[:, 2] > 1e-6, cam[:, 2], np.nan)
    col = np.rint(fx * cam[:, 0] / z + cx)
    row = np.rint(fy * cam[:, 1] / z + cy)
    return row, col


def gt_handle_voxels(points: np.ndarray, voxels: np.ndarray, handle_px: np.ndarray,
                     object_px: np.ndarray, object_id: int | None, camera_to_robot: np.ndarray,
                     intrinsics: dict) -> np.ndarray:
    """Ground-truth handle flag per voxel: majority of its points on handle pixels.

    Each perceived point came from one pixel; projecting it back through the calibrated
    transform finds that pixel, whose ground-truth label says handle or not. A voxel takes
    the majority label of the points inside it (nearest voxel centre = containing cell).
    """
    vox = np.asarray(voxels, dtype=np.float64).reshape(-1, 3)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(vox), dtype=np.uint8)
    if len(vox) == 0 or len(pts) == 0:
        return out
    h, w = handle_px.shape
    row, col = project(pts, camera_to_robot, float(intrinsics["fx"]), float(intrinsics["fy"]),
                       float(intrinsics["cx"]), float(intrinsics["cy"]))
    ok = np.isfinite(row) & np.isfinite(col)
    ok &= (row >= 0) & (row < h) & (col >= 0) & (col < w)
    r = np.where(ok, row, 0).astype(np.int64)
    c = np.where(ok, col, 0).astype(np.int64)
    is_handle = ok & (handle_px[r, c] > 0)
    if object_id is not None:
        is_handle &= object_px[r, c] == object_id
    _, owner = cKDTree(vox).query(pts, k=1)
    n = np.bincount(owner, minlength=len(vox))
    nh = np.bincount(owner, weights=is_handle.astype(np.float64), minlength=len(vox))
    out[(n > 0) & (nh * 2 >= n) & (nh > 0)] = 1
    return out


def prf(pred: np.ndarray, truth: np.ndarray) -> dict:
    """Precision, recall, F1 of binary labels (0 when undefined)."""
    p = np.asarray(pred, dtype=bool)
    t = np.asarray(truth, dtype=bool)
    tp = int(np.sum(p & t))
    fp = int(np.sum(p & ~t))
    fn = int(np.sum(~p & t))
    precision = tp / (tp + fp) if tp + fp else 0.0
    recall = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": precision, "recall": recall, "f1": f1, "tp": tp, "fp": fp, "fn": fn}


SCORE_KEYS = ("precision", "recall", "f1", "tp", "fp", "fn")


def unscored() -> dict:
    """prf's keys, all None: no ground truth to score against (not a score of zero)."""
    return dict.fromkeys(SCORE_KEYS)


def scored(record: Mapping[str, Any]) -> bool:
    """A detection record with ground-truth scores (pooling skips the others)."""
    return record.get("f1") is not None


def no_handle_reason(spawned: Mapping[str, Any]) -> str | None:
    """Why a spawned object has no handle ground truth (None: it has one).

    The sim's spawn reply says ``handled`` (a ``handle*`` link in the URDF); a reply
    without it (an older sim) is taken as handled, as before.
    """
    if spawned.get("handled", True):
        return None
    return (f"{spawned.get('name', 'the object')} has no handle link (no URDF link named "
            "handle*): no ground truth to score the handle voxels against")


def trials_to_reach(curve: list[tuple[int, float]], level: float = 0.8) -> int | None:
    """The first number of trials at which the success rate reached ``level`` (None: never)."""
    for trials, rate in sorted(curve):
        if rate >= level:
            return int(trials)
    return None
