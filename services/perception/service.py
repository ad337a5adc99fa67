"""perception service: sim/camera/range in, perception/objects out, calibration on request.

Frames are processed every one and in order (``every_frame``, the default for a lockstep
sim: the tracker's history is then a function of the seed) or newest-only (a real-time
camera; a replaced frame is counted as dropped). Snapshot and marker queries are deferred
replies that the next processed frame(s) answer; when the sim holds still, its ``held``
frame answers a fresh look at once, and a look asked while it moves waits for the next
held frame, so what the robot sees never depends on how fast this process ran.
"""

from __future__ import annotations

import sqlite3
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.common.errors import BadRequest, NotReady, ScaffoldError
from services.common.service import Request, Service
from services.common.store import KVStore
from services.contracts.keys.perception import (
    CAMERA_FRAME,
)
from services.perception.calibration import CalibrationError
from services.perception.config import PerceptionConfig
from services.perception.core import PerceptionCore

CALIBRATION_KEY = "calibration"
HISTORY_KEY = "calibration/history"


@dataclass
class _MarkerWait:
    req: Request
    frames: int
    seen: int = 0
    xyz: list[np.ndarray] = field(default_factory=list)
    px: list[int] = field(default_factory=list)


class PerceptionService(Service):
    name = "perception"
    config: PerceptionConfig

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if self.config is None:
            self.config = PerceptionConfig()
        self.core = PerceptionCore(self.config)
        self.bad_frames = 0
        self._snap_waiters: list[list] = []  # [request, frames not held seen since]
        self._last_held = False
        self._last_frame: dict | None = None
        self._marker_waiters: list[_MarkerWait] = []
        self.store: KVStore | None = None

    # --- lifecycle ------------------------------------------------------------------------
    def setup(self) -> None:
        self.store = KVStore(self.data_dir / "perception.sqlite")
        saved = self.store.get(CALIBRATION_KEY)
        if saved is not None:
            try:
                self.core.set_calibration(saved)
                self.log.info("loaded calibration (rms %.4f m)", self.core.fit["rms_m"])
            except (CalibrationError, KeyError, TypeError, ValueError) as exc:
                self.log.error("ignoring stored calibration: %s", exc)
        self.pub = self.publisher("objects", block=True)  # a demonstration records every one
        self.add_query("snapshot", self._q_snapshot)
        self.add_query("marker", self._q_marker)
        self.add_query("calibrate", self._q_calibrate)
        self.add_query("calibration", self._q_calibration)
        self.add_query("calibration/history", self._q_calibration_history)
        self.add_query("calibration/restore", self._q_calibration_restore)
        # newest frame only: a slow frame never builds a queue (replaced frames are counted)
        self.add_subscription("sim", "camera/range", self.handle_frame, CAMERA_FRAME,
                              latest=not self.config.every_frame)

    def loop(self) -> None:
        while not self.stopping:
            self.step(0.1)
            self._expire(time.monotonic())

    def teardown(self) -> None:
        for req in [w[0] for w in self._snap_waiters] + [w.req for w in self._marker_waiters]:
            req.fail(NotReady("perception is stopping"))
        self._snap_waiters, self._marker_waiters = [], []
        if self.store is not None:
            self.store.close()

    # --- frames ---------------------------------------------------------------------------
    def handle_frame(self, frame: dict) -> None:
        """Process one validated frame, publish, answer whoever waits for it."""
        held = bool(frame.get("held", True))  # a frame that says nothing answers at once
        self._last_frame = frame
        self._last_held = False
        if self._marker_waiters:
            self._feed_markers(frame)
        try:
            self.core.process(frame)
        except ValueError as exc:
            self.bad_frames += 1
            if self.bad_frames <= 3 or self.bad_frames % 1000 == 0:
                self.log.warning("skipped frame tick %s (%d so far): %s",
                                 frame.get("tick"), self.bad_frames, exc)
            return
        self.pub.put(self.core.message())
        self._last_held = held and "held" in frame
        if self._snap_waiters:
            due, keep = [], []
            for w in self._snap_waiters:
                w[1] += 1
                (due if held or w[1] >= self.config.held_wait_frames else keep).append(w)
            self._snap_waiters = keep
            if due:
                snap = self.core.message(clouds=True)
                for w in due:
                    w[0].reply(snap)

    def _feed_markers(self, frame: dict) -> None:
        try:
            m = self.core.marker(frame)
        except ValueError:
            return
        done = []
        held = bool(frame.get("held"))  # the world holds still: more frames add nothing
        # a sim that holds when idle says so in every frame: then a marker is read from the
        # held frame when one comes within held_wait_frames (the arm has stopped), whenever
        # the request arrived, so that a late request sees what an early one saw
        holds = "held" in frame
        for w in self._marker_waiters:  # per waiting request
            w.seen += 1
            if held:
                w.xyz.clear()
                w.px.clear()
            if m.found:
                w.xyz.append(m.camera_xyz)
                w.px.append(m.n_pixels)
            wait = self.config.held_wait_frames if holds else 0
            if held or w.seen >= max(w.frames, wait):
                done.append(w)
        for w in done:
            self._marker_waiters.remove(w)
            del w.xyz[:-w.frames], w.px[:-w.frames]
            found = bool(w.xyz)
            w.req.reply({
                "found": found,
                "camera_xyz": np.mean(w.xyz, axis=0) if found else np.zeros(3),
                "n_pixels": int(np.mean(w.px)) if found else 0,
                "n_frames": len(w.xyz),
            })

    def _expire(self, now: float) -> None:
        limit = self.config.wait_timeout_s
        msg = (f"no camera frame within {limit:g} s: is sim publishing sim/camera/range"
               " (sim/camera/config rate_hz > 0)?")
        keep = []
        for w in self._snap_waiters:
            if now - w[0].received > limit:
                w[0].fail(NotReady(msg))
            else:
                keep.append(w)
        self._snap_waiters = keep
        keep_m = []
        for w in self._marker_waiters:
            if now - w.req.received > limit * max(1, w.frames):
                w.req.fail(NotReady(msg))
            else:
                keep_m.append(w)
        self._marker_waiters = keep_m

    # --- queries --------------------------------------------------------------------------
    def _q_snapshot(self, req: Request) -> dict | None:
        if self.core.frames > 0 and (not req.payload["fresh"] or self._last_held):
            return self.core.message(clouds=True)
        self._snap_waiters.append([req, 0])
        return None

    def _q_marker(self, req: Request) -> None:
        self._marker_waiters.append(_MarkerWait(req, int(req.payload["frames"])))
        if self._last_held and self._last_frame is not None:
            self._feed_markers(self._last_frame)  # the held frame is what the camera sees
        return None

    def _q_calibrate(self, req: Request) -> dict:
        try:
            fit = self.core.calibrate(req.payload["camera"], req.payload["robot"])
        except CalibrationError as exc:
            raise BadRequest(exc.message, exc.field) from exc
        record = {"transform": fit.transform, "rms_m": fit.rms_m, "max_m": fit.max_m,
                  "n": fit.n, "at": time.time()}
        persisted = True
        try:
            self.store.put(CALIBRATION_KEY, record)
            history = [record, *(self.store.get(HISTORY_KEY) or [])]
            self.store.put(HISTORY_KEY, history[: self.config.calib_history])
        except (ScaffoldError, OSError, sqlite3.Error) as exc:
            persisted = False
            self.log.error("calibration not persisted: %s", exc)
        self.log.info("calibrated from %d poses: rms %.4f m, max %.4f m",
                      fit.n, fit.rms_m, fit.max_m)
        return dict({k: v for k, v in record.items() if k != "at"},
                    residuals_m=fit.residuals_m, persisted=persisted)

    def _q_calibration_history(self, _req: Request) -> dict:
        """Every kept fit, newest first (index 0 is the one in use unless one was restored)."""
        rows = (self.store.get(HISTORY_KEY) if self.store is not None else None) or []
        return {"fits": [{"index": i, "rms_m": float(r["rms_m"]), "max_m": float(r["max_m"]),
                          "n": int(r["n"]), "at": float(r.get("at", 0.0)),
                          "transform": np.asarray(r["transform"], dtype=np.float64)}
                         for i, r in enumerate(rows)]}

    def _q_calibration_restore(self, req: Request) -> dict:
        rows = (self.store.get(HISTORY_KEY) if self.store is not None else None) or []
        k = int(req.payload["index"])
        if not 0 <= k < len(rows):
            raise BadRequest(f"no kept calibration {k} ({len(rows)} kept: 0..{len(rows) - 1})",
                             "index")
        try:
            self.core.set_calibration(rows[k])
        except CalibrationError as exc:
            raise BadRequest(f"kept calibration {k} is unusable: {exc.message}",
                             "index") from exc
        self.store.put(CALIBRATION_KEY, rows[k])
        self.log.info("restored kept calibration %d (rms %.4f m)", k, rows[k]["rms_m"])
        return dict(self.core.fit, calibrated=True)

    def _q_calibration(self, _req: Request) -> dict:
        if self.core.fit is None:
            return {"calibrated": False}
        return dict(self.core.fit, calibrated=True)

    def state(self) -> dict:
        out = self.core.stats()
        out.update(
            dropped_frames=self.overwritten["sim/camera/range"],
            bad_frames=self.bad_frames,
            waiting={"snapshot": len(self._snap_waiters), "marker": len(self._marker_waiters)},
        )
        return out
