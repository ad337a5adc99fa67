"""Two stacks side by side on one machine, and namespaces isolated on one router."""

from __future__ import annotations

import uuid
from dataclasses import replace
from pathlib import Path

import pytest

from deploy.compose import Stack
from services.common.bus import Bus
from services.common.config import BusConfig
from tests.conftest import free_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]


def test_two_stacks_do_not_cross_talk(tmp_path: Path) -> None:
    a = BusConfig(endpoint=f"tcp/127.0.0.1:{free_port()}", ns=f"a{uuid.uuid4().hex[:6]}")
    b = BusConfig(endpoint=f"tcp/127.0.0.1:{free_port()}", ns=f"b{uuid.uuid4().hex[:6]}")
    with Stack(a.ns, a.endpoint, tmp_path / "a", services=["sim"]) as st_a, \
            Stack(b.ns, b.endpoint, tmp_path / "b", services=["sim"]) as st_b, \
            Bus(st_a.bus_cfg) as bus_a, Bus(st_b.bus_cfg) as bus_b, \
            Bus(replace(st_a.bus_cfg, ns=b.ns)) as b_on_a:
        bus_a.request("sim", "scene/spawn", {"object": "box"}, timeout=30)
        assert len(bus_a.request("sim", "gt/objects", timeout=10)["objects"]) == 1
        assert bus_b.request("sim", "gt/objects", timeout=10)["objects"] == []
        assert bus_a.alive() == {"sim"} and bus_b.alive() == {"sim"}
        # namespace b on stack a's router sees nothing of namespace a
        assert b_on_a.alive() == set()
