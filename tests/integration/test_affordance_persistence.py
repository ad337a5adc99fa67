"""The real affordance process: acknowledged experiences and a trained learner survive SIGKILL."""

from __future__ import annotations

import dataclasses
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from deploy.compose import Stack, Topology, load_topology
from services.affordance import synthetic as sy
from services.common.bus import Bus
from services.common.config import BusConfig
from services.common.errors import RemoteError


def _topology() -> Topology:
    """Router + affordance only: the store needs no sim, so the test stays lean."""
    full = load_topology()
    aff = dataclasses.replace(full.get("affordance"), depends_on=("router",))
    return Topology((full.get("router"), aff), full.source)


@pytest.mark.integration
@pytest.mark.timeout(120)
def test_affordance_survives_sigkill(bus_cfg: BusConfig, tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    with Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topology=_topology()) as stack, \
            Bus(stack.bus_cfg) as bus:
        with pytest.raises(RemoteError) as info:  # nothing trained yet
            bus.request("affordance", "classify", {"voxels": np.zeros((4, 3), np.float32),
                                                   "center": np.zeros(3)}, timeout=10)
        assert info.value.code == "not_ready" and "train-handles" in info.value.message
        with pytest.raises(RemoteError) as info:  # malformed: named field, service lives on
            bus.request("affordance", "experience/add", {"kind": "guided"}, timeout=10)
        assert info.value.field == "object"
        ids = []
        for yaw in (120, 180, 240):
            o = sy.mug(rng, yaw_deg=yaw, view=None)
            out = bus.request("affordance", "experience/add", {
                "kind": "guided", "object": "mug", "orientation_deg": float(yaw),
                "voxels": o.voxels, "center": o.center,
                "touch_points": sy.finger_points(o, rng),
                "trajectory": np.full((8, 23), yaw / 200.0), "success": True}, timeout=10)
            ids.append(out["id"])
        trained = bus.request("affordance", "train", {"delta_m": 0.1}, timeout=30)
        assert trained["n_experiences"] == 3
        # acknowledged, then killed without any chance to flush
        old = stack.pid("affordance")
        os.kill(old, signal.SIGKILL)
        deadline = time.monotonic() + 30
        while stack.pid("affordance") in (None, old):
            assert time.monotonic() < deadline, "affordance not restarted"
            time.sleep(0.05)
        stack.wait_ready(["affordance"], timeout=60)
        assert bus.request("affordance", "health", timeout=10)["pid"] != old
        st = bus.request("affordance", "state", timeout=10)
        assert st["experiences"]["total"] == 3
        assert st["experiences"]["by_object"]["mug"]["success"] == 3
        learner = st["learners"]["scaffold"]
        assert learner["tau"] == pytest.approx(trained["tau"])
        assert [e["experience_id"] for e in learner["lookup"]] == ids
        o = sy.mug(rng, yaw_deg=170, view=None)
        cl = bus.request("affordance", "classify", {"voxels": o.voxels, "center": o.center},
                         timeout=10)
        assert len(cl["handle"]) == len(o.voxels) and cl["regions"]
        lk = bus.request("affordance", "lookup", {"offset": cl["regions"][0]["offset"]},
                         timeout=10)
        assert lk["experience_id"] in ids and lk["trajectory"].shape == (8, 23)
