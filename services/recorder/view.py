"""The live view: a Foxglove WebSocket server on 127.0.0.1 fed by the same Bridge.

``scaffold view`` runs it in the CLI's process against a running stack: Foxglove (app or
web) connects to ``ws://127.0.0.1:8765`` and shows the channels a recording holds, live.
The server binds to a loopback address only.
"""

from __future__ import annotations

import ipaddress
import threading
from typing import Any

import foxglove
import numpy as np

from services.common.errors import ConfigError
from services.recorder.bridge import Bridge, SampleQueue, perception_calibration


def check_loopback(host: str) -> str:
    try:
        ok = ipaddress.ip_address(host).is_loopback
    except ValueError:
        ok = False
    if not ok:
        raise ConfigError("--host", f"{host!r}: the viewer binds to loopback addresses only "
                                    "(127.0.0.0/8)")
    return host


class LiveView:
    """Bus subscription -> queue -> Bridge (on its own thread) -> WebSocket server.

    The bridge runs on a thread of its own, not on zenoh's callbacks: it asks perception for
    the calibration, and a query from inside a callback could wait on itself."""

    def __init__(self, bus: Any, *, host: str = "127.0.0.1", port: int = 8765,
                 tf_hz: float = 30.0, max_queue: int = 5000) -> None:
        self.bus = bus
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=f"scaffold {bus.ns}", host=check_loopback(host),
                                            port=port, context=self.context)
        self.bridge = Bridge(bus.ns, self.context, tf_hz=tf_hz, calibration=self._calibration)
        self.queue = SampleQueue(max_queue)
        self.messages = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._pump, name="live-view", daemon=True)
        self._thread.start()
        self._sub = bus.subscribe("*", "**", self.queue.put)

    def _pump(self) -> None:
        while not self._stop.is_set():
            if self.queue.ready.wait(0.1):
                self.messages += self.queue.drain(self.bridge.handle, 1000)

    @property
    def port(self) -> int:
        return int(self.server.port)

    def _calibration(self) -> np.ndarray | None:
        return perception_calibration(self.bus)

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:  # noqa: BLE001 - the session may already be closed
            pass
        self._stop.set()
        self._thread.join(timeout=5.0)
        self.server.stop()
