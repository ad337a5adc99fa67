"""Perception state without the bus: pipeline + tracker + calibration + timing statistics.

The service maps keys onto this class; tests drive it directly with synthetic frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.perception.calibration import (
    CalibrationError,
    Marker,
    RigidFit,
    check_transform,
    detect_marker,
    fit_rigid,
)
from services.perception.config import PerceptionConfig
from services.perception.pipeline import STEPS, FrameResult, ObjectObs, RayCache, process_frame
from services.perception.tracking import Tracker

_EMPTY3 = np.zeros((0, 3), np.float32)


@dataclass
class TrackedObject:
    id: int
    obs: ObjectObs  # last seen observation
    visible: bool
    missing: int


class PerceptionCore:
    """Processes frames one at a time; keeps the tracks, the transform and the timings."""

    def __init__(self, cfg: PerceptionConfig, history: int = 1000) -> None:
        self.cfg = cfg
        self.rays = RayCache()
        self.tracker = Tracker(cfg.track_max_dist_m, cfg.track_max_missing)
        self.scene: int | None = None
        self.transform: np.ndarray | None = None
        self.fit: dict | None = None  # {transform, rms_m, max_m, n}
        self._last_obs: dict[int, ObjectObs] = {}
        self.objects: list[TrackedObject] = []
        self.tick = -1
        self.t = 0.0
        self.frames = 0
        self._hist = np.zeros(history, np.float64)
        self._step_sum = dict.fromkeys(STEPS + ("total",), 0.0)
        self.last_result: FrameResult | None = None

    # --- calibration --------------------------------------------------------------------
    def set_calibration(self, fit: dict | None) -> None:
        """Install a camera -> robot transform ({transform, rms_m, ...}) or None (camera frame).

        Tracks are reset: their centres were in the other frame.
        """
        if fit is None:
            self.transform, self.fit = None, None
        else:
            tf = check_transform(fit["transform"])
            self.transform = tf
            self.fit = {
                "transform": tf,
                "rms_m": float(fit["rms_m"]),
                "max_m": float(fit.get("max_m", fit["rms_m"])),
                "n": int(fit.get("n", 0)),
            }
        self.tracker.reset()
        self._last_obs.clear()
        self.objects = []

    def calibrate(self, camera: np.ndarray, robot: np.ndarray) -> RigidFit:
        """Fit and install camera -> robot; a fit beyond ``calib_max_rms_m`` is refused and
        the calibration in use is kept."""
        fit = fit_rigid(camera, robot, min_points=self.cfg.calib_min_poses)
        if not fit.rms_m <= self.cfg.calib_max_rms_m:
            raise CalibrationError(
                f"the fit's rms residual is {fit.rms_m * 1000:.1f} mm, over the limit of "
                f"{self.cfg.calib_max_rms_m * 1000:.0f} mm (was the marker mistaken for "
                "something else, or did the camera move during the poses?); the calibration "
                "in use is kept", "camera")
        self.set_calibration(
            {"transform": fit.transform, "rms_m": fit.rms_m, "max_m": fit.max_m, "n": fit.n}
        )
        return fit

    @property
    def frame_name(self) -> str:
        return "robot" if self.transform is not None else "camera"

    # --- frames -------------------------------------------------------------------------
    def process(self, frame: dict) -> FrameResult:
        """One validated sim/camera/range message -> tracked objects (ValueError if unusable)."""
        scene = frame.get("scene")
        if scene is not None and scene != self.scene:
            # the sim reset its scene: nothing seen before is there now (a held sim shows a
            # new episode in one frame, too few for old tracks to expire on their own)
            self.tracker.reset()
            self._last_obs.clear()
            self.scene = scene
        intr = (frame["fx"], frame["fy"], frame["cx"], frame["cy"])
        res = process_frame(
            frame["range"], frame["amplitude"], intr, self.cfg, self.transform, self.rays
        )
        tracks = self.tracker.update(
            np.array([o.center for o in res.objects]).reshape(-1, 3)
        )
        objs: list[TrackedObject] = []
        seen: dict[int, ObjectObs] = {}
        for tr in tracks:  # per object
            obs = res.objects[tr.det] if tr.det >= 0 else self._last_obs[tr.id]
            seen[tr.id] = obs
            objs.append(TrackedObject(tr.id, obs, tr.det >= 0, tr.missing))
        self._last_obs = seen
        self.objects = sorted(objs, key=lambda o: o.id)
        self.tick, self.t = int(frame["tick"]), float(frame["t"])
        self._hist[self.frames % self._hist.size] = res.timings_ms["total"]
        for k, v in res.timings_ms.items():
            self._step_sum[k] += v
        self.frames += 1
        self.last_result = res
        return res

    def marker(self, frame: dict) -> Marker:
        rays = self.rays.get(frame["fx"], frame["fy"], frame["cx"], frame["cy"],
                             frame["range"].shape)
        c = self.cfg
        return detect_marker(
            frame["range"], frame["amplitude"], rays, min_amplitude=c.marker_min_amplitude,
            min_px=c.marker_min_px, max_px=c.marker_max_px, min_fill=c.marker_min_fill,
        )

    # --- messages -----------------------------------------------------------------------
    def message(self, *, clouds: bool = False) -> dict:
        """The perception/objects payload (with points and voxels for a snapshot)."""
        out = []
        for o in self.objects:
            ob = o.obs
            d = {
                "id": o.id,
                "center": ob.center,
                "centroid": ob.centroid,
                "extent": ob.extent,
                "min": ob.min,
                "max": ob.max,
                "n_points": ob.n_points,
                "n_voxels": ob.n_voxels,
                "visible": o.visible,
                "missing": o.missing,
            }
            if clouds:
                d["points"] = np.ascontiguousarray(ob.points, np.float32)
                d["voxels"] = np.ascontiguousarray(ob.voxels, np.float32)
            out.append(d)
        # where the camera is in the frame of the points: lets a consumer reason about what
        # the single view cannot see (e.g. a finger touching the hidden side of a handle)
        view = self.transform[:3, 3].copy() if self.transform is not None else np.zeros(3)
        return {"tick": self.tick, "t": self.t, "frame": self.frame_name, "viewpoint": view,
                "objects": out}

    def stats(self) -> dict:
        n = min(self.frames, self._hist.size)
        h = self._hist[:n]
        return {
            "frames_processed": self.frames,
            "ms_mean": float(h.mean()) if n else None,
            "ms_p99": float(np.percentile(h, 99)) if n else None,
            "ms_step_mean": {
                k: v / self.frames for k, v in self._step_sum.items()
            } if self.frames else {},
            "frame": self.frame_name,
            "calibrated": self.transform is not None,
            "rms_m": self.fit["rms_m"] if self.fit else None,
            "tracked_objects": len(self.objects),
            "visible_objects": sum(o.visible for o in self.objects),
            "object_ids": [o.id for o in self.objects],
            "last_tick": self.tick,
        }
