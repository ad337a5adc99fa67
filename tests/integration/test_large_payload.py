"""A payload over the size limits is refused or dropped, and the service goes on answering.

Under the transport's limit (services.common.bus.MAX_MESSAGE_BYTES) a payload reaches the
service and is answered with an error naming the field; over it the router drops the message
before reassembling it, so no reply comes. Memory figures: bench/memory.py.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from deploy.compose import Stack, Topology, load_topology
from services.common.bus import MAX_MESSAGE_BYTES, Bus
from services.common.config import BusConfig
from services.common.errors import BusTimeout, RemoteError


def _topology() -> Topology:
    full = load_topology()
    aff = dataclasses.replace(full.get("affordance"), depends_on=("router",))
    return Topology((full.get("router"), aff), full.source)


def _experience(rows: int) -> dict:
    return {"kind": "guided", "object": "mug", "voxels": np.full((10, 3), 0.5, np.float32),
            "center": np.full(3, 0.5), "touch_points": np.full((1, 3), 0.5),
            "trajectory": np.zeros((rows, 23)), "success": True}


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_an_oversized_payload_is_dropped_and_the_service_answers_on(bus_cfg: BusConfig,
                                                                    tmp_path: Path) -> None:
    with Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topology=_topology()) as stack, \
            Bus(stack.bus_cfg) as bus:
        assert bus.request("affordance", "experience/add", _experience(5), timeout=10)["id"] == 1
        with pytest.raises(RemoteError) as info:  # 16 MB: read, refused by its row limit
            bus.request("affordance", "experience/add", _experience(110_000), timeout=20)
        assert info.value.code == "bad_request" and info.value.field == "trajectory"
        deadline = time.monotonic() + 5  # the service gave the heap it took back (glibc)
        while bus.request("affordance", "state", timeout=10)["bus"]["heap_trims"] < 1:
            assert time.monotonic() < deadline, "no heap trim after a 16 MB request"
            time.sleep(0.1)
        rows = int(1.25 * MAX_MESSAGE_BYTES / (23 * 8))  # 42 MB: over the transport's limit
        with pytest.raises((RemoteError, BusTimeout)) as dropped:
            bus.request("affordance", "experience/add", _experience(rows), timeout=4)
        if isinstance(dropped.value, RemoteError):  # zenoh's own timeout reply
            assert dropped.value.code == "transport"
        assert bus.request("affordance", "health", timeout=10)["ok"]
        assert bus.request("affordance", "experience/add", _experience(5), timeout=10)["id"] == 2
        st = bus.request("affordance", "state", timeout=10)
        assert st["experiences"]["total"] == 2
        assert st["bus"]["heap_trims"] == 1  # small requests never trim
