"""The recorder: every publication of one namespace into an MCAP file, stamped with sim time.

An optional process of the stack (``scaffold up --record``, ``scaffold run STAGE
--record``). It subscribes to ``scaffold/<ns>/*/**``, so a service a user adds is recorded
with no change here, and writes through a ``Bridge`` (bridge.py) into a foxglove MCAP sink.
Samples are queued by zenoh's threads into a bounded deque and written on the main thread;
a full queue drops the newest and counts them.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

from services.common.service import Service
from services.recorder.bridge import Bridge, SampleQueue, perception_calibration
from services.recorder.config import RecorderConfig

_COMPRESSION = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}


def default_path(data_dir: Path) -> Path:
    return data_dir / "recordings" / (time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + ".mcap")


def open_writer(path: Path, context: foxglove.Context, cfg: RecorderConfig) -> Any:
    path.parent.mkdir(parents=True, exist_ok=True)
    opts = MCAPWriteOptions(compression=_COMPRESSION[cfg.compression],
                            chunk_size=cfg.chunk_kb * 1024, compression_threads=0)
    return foxglove.open_mcap(path, context=context, writer_options=opts)


class RecorderService(Service):
    name = "recorder"

    def setup(self) -> None:
        cfg: RecorderConfig = self.config or RecorderConfig()
        self.cfg = cfg
        self.path = Path(cfg.path) if cfg.path else default_path(self.data_dir)
        self.context = foxglove.Context()
        self.writer = open_writer(self.path, self.context, cfg)
        self.writer.write_metadata("scaffold", {"ns": self.bus_cfg.ns,
                                                "started_utc": time.strftime(
                                                    "%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
        self.bridge = Bridge(self.bus_cfg.ns, self.context, tf_hz=cfg.tf_hz,
                             calibration=self._calibration, camera_hz=cfg.camera_hz)
        self.pending = SampleQueue(cfg.max_queue)
        self._last_flush = time.monotonic()
        self.written = 0
        self.declare(self.bus.subscribe("*", "**", self.pending.put), subscribed="*/**")
        self.log.info("recording ns %s to %s", self.bus_cfg.ns, self.path)

    def _calibration(self) -> np.ndarray | None:
        return perception_calibration(self.bus)

    def _write(self, key: str, obj: Any) -> None:
        try:
            self.bridge.handle(key, obj)
        except Exception:  # noqa: BLE001 - one odd sample must not end a recording
            self.counters["errors"] += 1
            if self.counters["errors"] <= 3:
                self.log.exception("could not record a sample on %s", key)

    def drain(self, limit: int = 5000) -> int:
        n = self.pending.drain(self._write, limit)
        self.written += n
        return n

    def loop(self) -> None:
        while not self.stopping:
            self.step(0.0 if self.pending else 0.05)
            self.drain()
            now = time.monotonic()
            if now - self._last_flush >= self.cfg.flush_s:
                self.writer.flush()
                self._last_flush = now

    def state(self) -> dict:
        return {"path": str(self.path), "written": self.written, "pending": len(self.pending),
                "dropped": self.pending.dropped, "channels": len(self.bridge.counts),
                "camera_frames_thinned": self.bridge.skipped_frames,
                "bytes": self.path.stat().st_size if self.path.exists() else 0}

    def teardown(self) -> None:
        self.drain(limit=10**9)
        dropped = self.pending.dropped
        if dropped:
            self.bridge.log(f"recorder dropped {dropped} samples (queue full)", "recorder",
                            "WARNING")
        self.writer.close()
        if self.bridge.robot is not None:
            self.bridge.robot.close()
        self.log.info("recording closed: %s (%d messages, %d dropped)", self.path,
                      self.written, self.pending.dropped)
