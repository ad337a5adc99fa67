"""One guided grasp on the real stack: the caregiver's pushes turn a centre reach into a
handle grasp (sim, perception and force_control in their own processes)."""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np
import pytest

from deploy.compose import Stack
from orchestrator.calibration import calibrate_camera, calibrate_wrench
from services.common.bus import Bus
from tests.conftest import free_port

pytestmark = [
    pytest.mark.integration,
    pytest.mark.timeout(300),
]

YAW_DEG = 180.0  # handle toward the robot: one of the guided yaws (scripts/measure_guided.py)


def test_caregiver_guides_a_centre_reach_into_a_handle_grasp(tmp_path: Path) -> None:
    ns, endpoint = f"gg{uuid.uuid4().hex[:8]}", f"tcp/127.0.0.1:{free_port()}"
    with Stack(ns, endpoint, tmp_path, services=["sim", "perception", "force_control"]) as st, \
            Bus(st.bus_cfg) as bus:
        bus.request("sim", "scene/reset", {"seed": 1}, timeout=30)
        calibrate_wrench(bus, 20, timeout=240)
        calibrate_camera(bus)
        bus.request("sim", "scene/reset", {"seed": 1}, timeout=30)
        cfg = bus.request("sim", "caregiver/config", {"enabled": True, "seed": 3}, timeout=10)
        assert cfg["enabled"] and cfg["max_force_n"] <= 30.0
        bus.request("sim", "scene/spawn", {"object": "mug", "yaw_deg": YAW_DEG}, timeout=30)
        snap = bus.request("perception", "snapshot", {"fresh": True}, timeout=30)
        assert len(snap["objects"]) == 1
        centre = np.asarray(snap["objects"][0]["center"], dtype=np.float64)
        truth = bus.request("sim", "gt/objects", {}, timeout=10)["objects"][0]  # before lifting
        out = bus.request("force_control", "reach_grasp_lift",
                          {"target": centre, "admittance": True}, timeout=200)
        lifted = bus.request("sim", "gt/lifted", {}, timeout=10)
        care = bus.request("sim", "caregiver/state", {}, timeout=10)

        assert care["pushes"] == 1 and care["impulse_ns"] > 1.0  # it did push, through physics
        assert out["touched"] and out["grasped"], out["first_touch"]["links"]
        assert lifted["lifted"], lifted
        assert out["lifted_by_force"]  # the robot's own wrist felt the mug's weight
        pts = np.asarray(out["first_touch"]["points"])
        assert pts.shape[1] == 3 and len(pts) > 10
        handle = np.asarray(truth["handle_position"])
        body = np.asarray(truth["position"]) + [0.0, 0.0, 0.065]
        c = pts.mean(axis=0)
        # the first contact was on the handle, not the body the reach aimed at
        assert np.linalg.norm(c - handle) < 0.05, (c, handle)
        assert np.linalg.norm(c - handle) < np.linalg.norm(c - body)
        traj = np.asarray(out["trajectory"])
        assert traj.ndim == 2 and traj.shape[1] == 23 and len(traj) > 100
