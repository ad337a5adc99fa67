"""The service base's watchdog: health says ok: false once the main loop stops turning, and
a long request handler is measured against its own, wider limit."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from services.common.config import BusConfig
from services.common.service import Request, Service
from tests.unit.fakes import FakeBus, FakeQuery


class Slow(Service):
    """A service whose ``experiences`` handler blocks until released (a long training)."""

    name = "affordance"

    def setup(self) -> None:
        self.release = threading.Event()
        self.add_query("experiences", self._q_experiences)

    def _q_experiences(self, _req: Request) -> dict:
        self.release.wait(10.0)
        return {"experiences": []}


def make(tmp_path: Path) -> Slow:
    svc = Slow(BusConfig(endpoint="tcp/127.0.0.1:7447", ns="t"), tmp_path)
    svc.bus = FakeBus()  # type: ignore[assignment]
    svc.setup()
    svc.add_query("health", lambda _r: svc.health(), inline=True)
    svc.loop_stall_s, svc.handler_stall_s = 0.2, 0.6
    return svc


def health(svc: Service) -> dict:
    q = FakeQuery("affordance/health", {})
    svc.bus.session._bus.queryables["affordance/health"](q)  # type: ignore[attr-defined]
    assert q.err is None, q.err
    return q.ok


def test_health_is_not_ok_when_the_main_loop_stops_turning(tmp_path: Path) -> None:
    svc = make(tmp_path)
    assert health(svc)["ok"]  # before the loop's first turn: not stalled
    svc.step(0.0)
    assert health(svc)["ok"] and svc.watchdog_reason() is None
    time.sleep(0.3)  # nobody calls step(): the loop is hung
    h = health(svc)
    assert not h["ok"] and h["loop_age_s"] > 0.2
    assert svc.watchdog_reason().startswith("main loop stalled")
    svc.step(0.0)
    assert health(svc)["ok"]


def test_a_long_handler_has_its_own_limit(tmp_path: Path) -> None:
    svc = make(tmp_path)
    q = FakeQuery("affordance/experiences", {})
    svc.bus.session._bus.queryables["affordance/experiences"](q)  # type: ignore[attr-defined]
    worker = threading.Thread(target=svc.step, args=(1.0,))  # the main loop, running it
    worker.start()
    time.sleep(0.35)  # past the loop limit, within the handler limit
    assert health(svc)["ok"], svc.watchdog_reason()
    time.sleep(0.4)  # past the handler limit
    h = health(svc)
    assert not h["ok"]
    assert "handler for affordance/experiences running" in (svc.watchdog_reason() or "")
    svc.release.set()
    worker.join(5.0)
    assert q.ok is not None and health(svc)["ok"]
