"""Where is a process stuck? Every service and the router write each thread's Python stack
to their log on STACK_DUMP_SIGNAL and run on; compose sends it before it kills a hung one."""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

from deploy.compose import Stack, supervisor
from services.common.bus import Bus
from services.common.config import BusConfig
from services.common.stackdump import STACK_DUMP_SIGNAL


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_a_running_service_and_the_router_dump_their_stacks_and_run_on(
        bus_cfg: BusConfig, tmp_path: Path) -> None:
    assert supervisor.STACK_DUMP_SIGNAL == STACK_DUMP_SIGNAL  # compose sends what they handle
    with Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, services=["perception"]) as stack, \
            Bus(stack.bus_cfg) as bus:
        for name in ("perception", "router"):
            pid = stack.pid(name)
            log = Path(stack.process(name)["log"])
            before = log.stat().st_size
            os.kill(pid, STACK_DUMP_SIGNAL)
            deadline = time.monotonic() + 10.0
            text = ""
            while "File " not in text and time.monotonic() < deadline:
                time.sleep(0.1)
                text = log.read_bytes()[before:].decode(errors="replace")
            assert "thread 0x" in text.lower() and "File " in text, text[-2000:]
            assert stack.pid(name) == pid  # still the same process
        assert bus.request("perception", "health", timeout=10)["ok"] is True
