"""``scaffold sweep`` end to end: real stacks per trial, on Dask clusters bound to 127.0.0.1.

The shortest real stage is ``calibrate --camera-only`` (~50 s on 2 loaded cores); a module
fixture runs two seeds of it once and the tests read what it left.
"""

from __future__ import annotations

import io
import json
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import psutil
import pytest

from deploy import compose
from orchestrator import sweep
from orchestrator.cli.app import main
from orchestrator.cli.parser import stage_parsers
from orchestrator.sweep import trial as sweep_trial

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

STAGE = ["calibrate", "--set", "camera_only=true", "--set", "camera_grid=coarse"]


def run_cli(argv: list[str]) -> tuple[int, dict[str, Any] | None]:
    out = io.StringIO()
    rc = main(argv, out=out)
    text = out.getvalue()
    return rc, json.loads(text) if text.strip() else None


def assert_loopback(info: dict[str, Any]) -> None:
    assert info["scheduler"].startswith("tcp://127.0.0.1:")
    assert info["workers"] and all(w.startswith("tcp://127.0.0.1:") for w in info["workers"])


def assert_stack_gone(trial: dict[str, Any], data_dir: Path, ns: str) -> None:
    state = compose.read_state(data_dir, ns)
    assert state is not None and not state["running"] and state["phase"] == "stopped"
    for p in state["processes"]:
        assert not compose.pid_alive(p["last_pid"]), (trial["trial_id"], p)


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, int, dict,
                                                                            float]]:
    out = tmp_path_factory.mktemp("sweep") / "sw"
    t0 = time.monotonic()
    rc, doc = run_cli(["sweep", *STAGE, "--seeds", "1-2", "--workers", "1", "--out", str(out),
                       "--json"])
    yield out, rc, doc or {}, time.monotonic() - t0


def test_two_seeds_on_a_local_cluster(local_sweep: tuple[Path, int, dict, float]) -> None:
    out, rc, doc, _wall = local_sweep
    errors = [(t["trial_id"], t["error"], t["log"]) for t in doc.get("trials", [])
              if t["status"] != "done"]
    assert rc == 0, f"trials failed (inside the services?): {errors}"
    assert doc["counts"] == {"total": 2, "done": 2, "failed": 0, "not_run": 0, "resumed": 0,
                             "trial_wall_s": doc["counts"]["trial_wall_s"]}
    assert doc == json.loads((out / "summary.json").read_text())
    assert [t["seed"] for t in doc["trials"]] == [1, 2]
    for t in doc["trials"]:
        tdir = Path(t["dir"])
        stage = json.loads((tdir / "calibrate.json").read_text())
        assert stage["tree"] == "calibrate" and stage["status"] == "SUCCESS"
        assert "camera" in stage["calibration"] and "wrench" not in stage["calibration"]
        assert t["figures"]["calibrate:camera_rms_mm"] == pytest.approx(
            stage["calibration"]["camera"]["rms_m"] * 1000)
        assert Path(t["stages"]["calibrate"]["run_dir"]).parent == tdir / "runs"
        assert "--seed" in t["stages"]["calibrate"]["argv"]
        assert t["stages"]["calibrate"]["argv"][
            t["stages"]["calibrate"]["argv"].index("--seed") + 1] == str(t["seed"])
        assert Path(t["log"]).is_file() and (tdir / "logs" / "stack.log").is_file()
        res = json.loads((tdir / "result.json").read_text())
        assert res["endpoint"].startswith("tcp/127.0.0.1:")
        port = int(res["endpoint"].rsplit(":", 1)[1])
        assert {"ip": "127.0.0.1", "port": port} in [
            {"ip": s["ip"], "port": s["port"]} for s in res["router_listening"]]
        assert_stack_gone(t, tdir / "data", res["ns"])
    ends = {json.loads((Path(t["dir"]) / "result.json").read_text())["endpoint"]
            for t in doc["trials"]}
    assert len(ends) == 2  # each trial its own router port
    rms = next(f for f in doc["figures"] if f["id"] == "calibrate:camera_rms_mm")
    assert [e["seed"] for e in rms["per_seed"]] == [1, 2]
    assert rms["interval"]["n"] == 2 and rms["interval"]["low"] <= rms["mean"] \
        <= rms["interval"]["high"]
    done = next(f for f in doc["figures"] if f["id"] == "calibrate:completed")
    assert done["pooled"]["mean"] == 1.0 and done["pooled"]["low"] < 1.0  # Wilson at 2/2
    for name in ("summary.md", "success_rates.png", "values.png"):
        assert (out / name).stat().st_size > 0, name
    md = (out / "summary.md").read_text()
    assert "| s1 | 1 | - | done |" in md and "camera_rms_mm" in md
    prov = doc["provenance"]
    assert prov["git"]["commit"] and prov["packages"]["distributed"] != "absent"
    assert prov["argv"][:2] == ["scaffold", "sweep"]


def test_the_local_cluster_listened_on_loopback_only(
        local_sweep: tuple[Path, int, dict, float]) -> None:
    _out, _rc, doc, _wall = local_sweep
    info = doc["cluster"]
    assert info["kind"] == "local" and info["nthreads"] == 1
    assert_loopback(info)
    # psutil's view of every listening socket of the sweep process (scheduler, nanny) and
    # of the worker process, taken while the cluster ran
    assert len({s["pid"] for s in info["listening"]}) == 2
    assert info["listening"] and info["loopback_only"]
    assert all(s["ip"] == "127.0.0.1" for s in info["listening"])


def test_resume_skips_done_trials(local_sweep: tuple[Path, int, dict, float]) -> None:
    out, rc, first, _wall = local_sweep
    assert rc == 0
    rc, doc = run_cli(["sweep", "--resume", str(out), "--json"])
    assert rc == 0 and doc is not None
    # no trial ran and no cluster was started
    assert doc["counts"]["resumed"] == 2 and doc["counts"]["done"] == 2
    assert all(t["resumed"] for t in doc["trials"]) and doc["cluster"] == {}
    assert [t["figures"] for t in doc["trials"]] == [t["figures"] for t in first["trials"]]


@pytest.mark.parametrize("dashboard", [False, True])
def test_local_cluster_sockets_are_all_on_loopback(dashboard: bool) -> None:
    from distributed import Client

    with sweep.local_cluster(1, dashboard=dashboard) as cluster, Client(cluster) as client:
        pids = [os.getpid(), *client.run(os.getpid).values()]
        info = sweep.cluster_info(client, cluster, dashboard)
        socks = [(p.pid, c.laddr) for p in map(psutil.Process, pids)
                 for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
    assert_loopback(info)
    assert socks and all(addr.ip == "127.0.0.1" for _pid, addr in socks), socks
    assert all(addr.port != 8787 for _pid, addr in socks)  # a second sweep would clash
    assert (info["dashboard"] or "").startswith("http://127.0.0.1:") is dashboard


def test_a_stage_timeout_kills_it_and_is_recorded(tmp_path: Path) -> None:
    out = tmp_path / "sw"
    rc, doc = run_cli(["sweep", *STAGE, "--seeds", "5", "--trial-timeout", "4", "--out",
                       str(out), "--json"])
    assert rc == 1 and doc is not None and doc["status"] == "failed"
    (t,) = doc["trials"]
    assert t["status"] == "failed" and t["failed_stage"] == "calibrate"
    assert "timed out after 4 s" in t["error"] and Path(t["log"]).is_file()
    assert t["stages"]["calibrate"]["status"] == "timeout"
    res = json.loads((Path(t["dir"]) / "result.json").read_text())
    assert_stack_gone(t, Path(t["dir"]) / "data", res["ns"])
    assert next(f for f in doc["figures"] if f["id"] == "calibrate:completed")[
        "per_seed"][0]["k"] == 0
    assert "timed out" in (out / "summary.md").read_text()


ROUTER_ONLY = """
[process.router]
command = ["{python}", "-m", "services.common.router", "--endpoint", "{endpoint}", "--ns", "{ns}"]
ready = { kind = "tcp", timeout_s = 20.0 }
grace_s = 3.0
"""


def test_a_taken_port_is_retried_on_another(tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    topo = tmp_path / "router.toml"
    topo.write_text(ROUTER_ONLY)
    (t,) = sweep.build_trials(["calibrate"], [1], {}, {}, stage_parsers(), out_dir=tmp_path,
                              sweep_id="race01",
                              topology=str(topo), startup_timeout_s=60)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        ports = iter([taken.getsockname()[1], sweep.free_port()])
        # start_stack looks free_port up in orchestrator/sweep/trial.py
        monkeypatch.setattr(sweep_trial, "free_port", lambda: next(ports))
        logs, data = tmp_path / "logs", tmp_path / "data"
        logs.mkdir()
        stack = sweep.start_stack(t, data, logs, sweep.trial_env(t))
        try:
            assert int(stack.endpoint.rsplit(':', 1)[1]) != taken.getsockname()[1]
            assert [s["ip"] for s in stack.router_listening] == ["127.0.0.1"]
        finally:
            stack.stop()
    log = (logs / "stack.log").read_text()
    assert "attempt 1" in log and "attempt 2" in log and "already listens" in log
    assert stack.popen.poll() is not None
    assert_stack_gone({"trial_id": t.trial_id}, data, t.ns)


def test_an_external_scheduler(tmp_path: Path) -> None:
    from distributed import LocalCluster

    with LocalCluster(host="127.0.0.1", dashboard_address=None, n_workers=1,
                      threads_per_worker=1, processes=True) as cluster:
        rc, doc = run_cli(["sweep", *STAGE, "--seeds", "3", "--scheduler",
                           cluster.scheduler_address, "--out", str(tmp_path / "sw"), "--json"])
        assert doc is not None
        errors = [(t["error"], t["log"]) for t in doc["trials"] if t["status"] != "done"]
        assert rc == 0, f"the trial failed (inside the services?): {errors}"
        assert doc["cluster"]["kind"] == "scheduler"
        assert doc["cluster"]["scheduler"] == cluster.scheduler_address
        assert_loopback(doc["cluster"])
        assert doc["trials"][0]["figures"]["calibrate:camera_rms_mm"] > 0
        assert cluster.status.name == "running"  # the sweep left someone else's cluster up
