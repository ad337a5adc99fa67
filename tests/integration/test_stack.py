"""The whole stack in separate processes: health, malformed payloads, perception, admittance."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from deploy.compose import Stack
from services.common.bus import Bus
from services.common.errors import RemoteError
from services.contracts.access import publisher

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

SERVICES = ("sim", "perception", "force_control", "affordance", "imitation")
GARBAGE = (b"\xc1\xff\x00", b"[1, 2, 3] is not msgpack", b"\x93\x01\x02\x03")


def _scaffold(stack: Stack, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    exe = str(Path(sys.executable).with_name("scaffold"))
    cmd = [exe, *args, "--no-launch",
           "--ns", stack.ns, "--endpoint", stack.endpoint, "--data-dir", str(stack.data_dir)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})


def test_all_services_healthy(bus: Bus) -> None:
    assert set(SERVICES) <= bus.alive()
    for svc in SERVICES:
        h = bus.request(svc, "health", timeout=10)
        assert h["ok"] is True and h["service"] == svc
        st = bus.request(svc, "state", timeout=10)
        assert isinstance(st, dict) and "bus" in st


def test_malformed_payloads_get_error_replies(stack: Stack, bus: Bus) -> None:
    from dataclasses import replace

    for svc in SERVICES:
        st = bus.request(svc, "state", timeout=10)
        paths = st["bus"]["queryables"]
        assert "health" in paths and "state" in paths
        for path in paths:
            for raw in GARBAGE:
                with pytest.raises(RemoteError) as info:
                    bus.request_raw(bus.key(svc, path), raw, timeout=10)
                assert info.value.code == "bad_request", (svc, path, info.value)
                assert info.value.field, (svc, path)
            if path not in ("health", "state"):
                with pytest.raises(RemoteError) as info:
                    bus.request(svc, path, {"definitely_not_a_field": [1, "x"]}, timeout=10)
                assert info.value.code in ("bad_request", "impossible"), (svc, path, info.value)
        for sub in st["bus"]["subscriptions"]:
            owner, _, sub_path = sub.partition("/")
            with Bus(replace(stack.bus_cfg, role=publisher(owner, sub_path))) as pub:
                for raw in GARBAGE:
                    pub.session.put(pub.key(owner, sub_path), raw)
                time.sleep(0.2)
    time.sleep(0.5)
    for svc in SERVICES:
        assert bus.request(svc, "health", timeout=10)["ok"] is True
        st = bus.request(svc, "state", timeout=10)
        if st["bus"]["subscriptions"]:
            assert sum(st["bus"]["dropped"].values()) >= 1, (svc, st["bus"])


@pytest.fixture(scope="module")
def calibrated(stack: Stack) -> subprocess.CompletedProcess:
    proc = _scaffold(stack, "calibrate", "--wrench-poses", "12", "--camera-grid", "coarse")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc


@pytest.mark.parametrize("obj,xy", [("cylinder", (0.03, -0.04)), ("box", (-0.02, 0.05))])
def test_perception_finds_spawned_object(bus: Bus, calibrated, obj: str, xy: tuple) -> None:
    bus.request("sim", "scene/reset", {"seed": 3}, timeout=30)
    bus.request("sim", "scene/spawn", {"object": obj, "xy": list(xy), "yaw_deg": 25}, timeout=30)
    time.sleep(0.5)
    snap = bus.request("perception", "snapshot", {"fresh": True}, timeout=30)
    assert snap["frame"] == "robot"
    assert len(snap["objects"]) == 1, snap["objects"]
    truth = bus.request("sim", "gt/objects", timeout=10)["objects"][0]
    # the object's centre as perceived from one view (its visible points) against the true
    # position of its base origin, horizontally
    err = np.linalg.norm(np.asarray(snap["objects"][0]["center"])[:2] - truth["position"][:2])
    assert err < 0.02, (snap["objects"][0]["center"], truth["position"])


def test_admittance_follows_a_push(bus: Bus, calibrated) -> None:
    bus.request("sim", "scene/reset", {"seed": 4}, timeout=30)
    bus.request("force_control", "admittance", {"enabled": True}, timeout=10)
    p0 = np.asarray(bus.request("force_control", "fk", timeout=10)["palm_position"])
    time.sleep(1.0)
    p_still = np.asarray(bus.request("force_control", "fk", timeout=10)["palm_position"])
    assert np.linalg.norm(p_still - p0) < 0.01
    push = np.array([0.0, 10.0, 0.0])
    out = bus.request("sim", "caregiver/push", {"force": push, "duration_s": 1.0}, timeout=10)
    assert not out["clipped"]
    t_end = bus.request("sim", "state", timeout=10)["t"] + 1.5
    while bus.request("sim", "state", timeout=10)["t"] < t_end:
        time.sleep(0.1)
    p1 = np.asarray(bus.request("force_control", "fk", timeout=10)["palm_position"])
    d = p1 - p_still
    assert d @ (push / np.linalg.norm(push)) > 0.03, d
    assert np.linalg.norm(d - (d @ [0, 1, 0]) * np.array([0, 1, 0])) < 0.5 * abs(d[1]), d
    bus.request("force_control", "admittance", {"enabled": False}, timeout=10)


def test_an_idle_stack_holds_still_and_time_passes_on_request(bus: Bus) -> None:
    """Nothing acts: no physics step, whatever the wall time; sim/clock step_s lets exactly
    that much sim time pass and answers once it has, held again."""
    bus.request("sim", "scene/reset", {"seed": 5}, timeout=30)
    bus.request("force_control", "admittance", {"enabled": False}, timeout=10)
    deadline = time.monotonic() + 10.0
    while not bus.request("sim", "state", timeout=10)["held"]:
        assert time.monotonic() < deadline, "the sim never held still"
        time.sleep(0.05)
    s0 = bus.request("sim", "state", timeout=10)
    time.sleep(2.0)
    s1 = bus.request("sim", "state", timeout=10)
    assert s1["tick"] == s0["tick"] and s1["held"]
    assert s1["uncommanded_steps"] == 0 and s1["stalled"] is None
    out = bus.request("sim", "clock", {"step_s": 0.5}, timeout=30)
    assert out["tick"] == s1["tick"] + 120 and out["held"]  # dt = 1/240 s
    time.sleep(0.5)
    assert bus.request("sim", "state", timeout=10)["tick"] == out["tick"]
