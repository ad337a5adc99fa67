"""A hot subscription runs its handler on zenoh's thread when the main thread is free (no
handoff: force_control's answer to the sim's state), and queues it, in order, when not."""

from __future__ import annotations

import threading
from pathlib import Path

from services.common.config import BusConfig
from services.common.service import Service
from tests.unit.fakes import FakeBus


class Hot(Service):
    name = "force_control"

    def setup(self) -> None:
        self.seen: list[tuple[int, str]] = []
        self.add_subscription("sim", "robot/state", self._on_state, hot=True)

    def _on_state(self, msg: dict) -> None:
        self.seen.append((msg["tick"], threading.current_thread().name))


def make(tmp_path: Path) -> tuple[Hot, object]:
    svc = Hot(BusConfig(endpoint="tcp/127.0.0.1:7447", ns="t"), tmp_path)
    svc.bus = FakeBus()  # type: ignore[assignment]
    svc.setup()
    callback, _schema = svc.bus.subs["sim/robot/state"]  # type: ignore[attr-defined]
    return svc, callback


def deliver(callback, ticks: range) -> None:
    """As zenoh does: on its own thread, in order."""
    t = threading.Thread(target=lambda: [callback({"tick": k}, "k") for k in ticks],
                         name="zenoh-rx")
    t.start()
    t.join(5.0)


def test_runs_at_once_on_the_receiving_thread_while_the_main_thread_is_free(tmp_path):
    svc, callback = make(tmp_path)
    deliver(callback, range(3))
    assert svc.seen == [(0, "zenoh-rx"), (1, "zenoh-rx"), (2, "zenoh-rx")]
    assert svc.step(0.0) == 0  # nothing was queued


def test_queued_in_order_while_the_main_thread_is_busy(tmp_path):
    svc, callback = make(tmp_path)
    release, started = threading.Event(), threading.Event()

    def busy() -> None:  # a long request handler on the main thread
        started.set()
        release.wait(5.0)

    svc.post(busy)
    main = threading.Thread(target=lambda: svc.step(1.0), name="main")
    main.start()
    assert started.wait(5.0)
    deliver(callback, range(2))  # the main thread holds the domain: both queue
    assert svc.seen == []
    release.set()
    main.join(5.0)
    assert svc.seen == [(0, "main"), (1, "main")]
    deliver(callback, range(2, 3))  # nothing queued any more: at once again
    assert svc.seen[-1] == (2, "zenoh-rx")


def test_a_sample_behind_a_queued_one_queues_too(tmp_path):
    """Order is kept: once one sample waits for the main thread, the next one waits after
    it, even if the main thread is free by the time it comes."""
    svc, callback = make(tmp_path)
    with svc._main_lock:  # the main thread busy
        callback({"tick": 0}, "k")
    callback({"tick": 1}, "k")  # free now, but tick 0 is still queued
    assert svc.seen == []
    svc.step(0.0)
    assert [t for t, _ in svc.seen] == [0, 1]
