"""compose's watchdog on a real stack: a SIGSTOPped service (its liveliness token stays,
its health never answers) is found by the health probes, killed and restarted."""

from __future__ import annotations

import contextlib
import os
import signal
import time
from pathlib import Path

import pytest

from deploy import compose
from deploy.compose import Stack
from services.common.bus import Bus
from services.common.config import BusConfig

# the figure is detection + restart <= 5 s; a loaded 2-core machine gets some slack, but a
# hang that is never detected fails long before the test's timeout
FIGURE_S = 5.0
SLACK_S = 5.0


def hang_and_recover(stack: Stack, bus: Bus, victim: str) -> tuple[float, float]:
    """SIGSTOP ``victim``; return (seconds to its SIGKILL, seconds until a new pid is
    ready and answers health)."""
    old = stack.pid(victim)
    assert old is not None
    t0 = time.monotonic()
    os.kill(old, signal.SIGSTOP)
    try:
        detected = None
        deadline = t0 + FIGURE_S + SLACK_S
        while True:
            if detected is None and not compose.pid_alive(old):
                detected = time.monotonic() - t0
            p = stack.process(victim)
            if p["pid"] not in (None, old) and p["ready"]:
                break
            assert time.monotonic() < deadline, (
                f"{victim} pid {old} SIGSTOPped {time.monotonic() - t0:.1f} s ago: "
                f"not restarted (status {p})")
            time.sleep(0.02)
        back = time.monotonic() - t0
        new = stack.pid(victim)
        assert bus.request(victim, "health", timeout=10)["pid"] == new
        assert stack.process(victim)["hangs"] == 1
        return detected if detected is not None else back, back
    finally:
        if compose.pid_alive(old):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(old, signal.SIGKILL)


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_a_stopped_service_is_detected_and_restarted(bus_cfg: BusConfig, tmp_path: Path
                                                    ) -> None:
    events: list[str] = []
    with Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, services=["perception"],
               on_event=events.append) as stack, Bus(bus_cfg) as bus:
        figures = {}
        for victim in ("perception", "sim"):
            figures[victim] = hang_and_recover(stack, bus, victim)
        hung = [e for e in events if " hung (" in e]
        assert len(hung) == 2, events
        assert all("failed health probes" in e for e in hung)
        others = [p for p in stack.status()["processes"] if p["name"] == "router"]
        assert others[0]["restarts"] == 0
        for victim, (detect, back) in figures.items():
            print(f"{victim}: SIGSTOP -> killed {detect:.2f} s, ready again {back:.2f} s")
            assert back <= FIGURE_S + SLACK_S
        pids = stack.all_pids
    deadline = time.monotonic() + 5.0
    while any(compose.pid_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert [p for p in pids if compose.pid_alive(p)] == []
