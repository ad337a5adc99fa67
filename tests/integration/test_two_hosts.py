"""Two hosts on two loopback addresses, a router each, joined: the sim and force_control on
one, perception, affordance and imitation on the other, and a guided grasp across them."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.common.auth import CREDENTIALS_FILE, ensure_credentials
from services.common.bus import Bus
from services.common.config import BusConfig
from services.contracts.keys.common import SERVICES
from tests.conftest import free_port

pytestmark = [pytest.mark.integration, pytest.mark.timeout(420)]

EXE = str(Path(sys.executable).with_name("scaffold"))


def _up(only: str, endpoint: str, ns: str, data: Path, *extra: str) -> subprocess.Popen:
    log = open(data / "up.log", "wb")  # noqa: SIM115 - closed with the process
    return subprocess.Popen([EXE, "up", "--only", only, "--endpoint", endpoint, "--ns", ns,
                             "--data-dir", str(data), *extra], stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=40)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.fixture(scope="module")
def hosts(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:
    ns = f"h{uuid.uuid4().hex[:8]}"
    a, b = tmp_path_factory.mktemp("host_a"), tmp_path_factory.mktemp("host_b")
    shutil.copy2(ensure_credentials(a), b / CREDENTIALS_FILE)  # one stack, one set of logins
    ep_a, ep_b = f"tcp/127.0.0.2:{free_port()}", f"tcp/127.0.0.3:{free_port()}"
    host_a = _up("sim,force_control", ep_a, ns, a)
    host_b = _up("perception,affordance,imitation", ep_b, ns, b, "--peer", ep_a)
    try:
        cfg_b = BusConfig(endpoint=ep_b, ns=ns, credentials=str(b / CREDENTIALS_FILE))
        with Bus(cfg_b, connect_timeout=60) as bus:
            bus.wait_for(SERVICES, timeout=120)
            yield {"ns": ns, "a": a, "b": b, "ep_a": ep_a, "ep_b": ep_b, "bus": bus}
    finally:
        _stop(host_b)
        _stop(host_a)
        for d in (a, b):
            print((d / "up.log").read_text(errors="replace")[-3000:])


def test_each_host_runs_its_own_services(hosts: dict) -> None:
    bus = hosts["bus"]
    pids = {s: bus.request(s, "health", timeout=10)["pid"] for s in SERVICES}
    assert len(set(pids.values())) == len(SERVICES)
    for data, names in ((hosts["a"], ("sim", "force_control")),
                        (hosts["b"], ("perception", "affordance", "imitation"))):
        state = json.loads(next((data / "compose").glob("*/state.json")).read_text())
        started = {p["name"] for p in state["processes"]}
        assert started == {"router", *names}


def test_a_guided_grasp_across_two_hosts(hosts: dict, tmp_path: Path) -> None:
    at = ["--no-launch", "--ns", hosts["ns"], "--endpoint", hosts["ep_b"],
          "--data-dir", str(hosts["b"])]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cal = subprocess.run([EXE, "calibrate", "--wrench-poses", "12", "--camera-grid", "coarse",
                          *at], capture_output=True, text=True, timeout=300, env=env)
    assert cal.returncode == 0, cal.stdout[-2000:] + cal.stderr[-3000:]
    cmd = [EXE, "run", "guided-grasp", "--orientations", "1", "--yaw-start", "180", "--json",
           "--runs-dir", str(tmp_path / "runs"), *at]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    doc = json.loads(proc.stdout)
    assert doc["status"] == "SUCCESS" and doc["n"] == 1
    ep = doc["episodes"][0]
    stored = hosts["bus"].request("affordance", "experiences", {"kind": "guided"}, timeout=10)
    assert [e["id"] for e in stored["experiences"]] == [ep["experience"]]
    assert ep["success"] is True, json.dumps(ep, default=str)[:3000] + proc.stderr[-6000:]
