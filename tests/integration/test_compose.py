"""compose and the scaffold CLI on the real stack (router + five services), own port and ns."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from deploy import compose
from deploy.compose import Stack
from services.common.bus import Bus
from services.common.config import BusConfig

SERVICES = ("sim", "perception", "force_control", "affordance", "imitation")


def scaffold(args: list[str], cfg: BusConfig, data_dir: Path, timeout: float = 180.0,
             ) -> subprocess.CompletedProcess[str]:
    """Run the CLI as a user would (python -m keeps it independent of the console script).
    Past ``timeout`` it is asked where its threads are (SIGUSR1) before it is killed, and the
    failure shows that with its stderr."""
    cmd = [sys.executable, "-m", "orchestrator.cli", *args, "--ns", cfg.ns,
           "--endpoint", cfg.endpoint, "--data-dir", str(data_dir)]
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          cwd=compose.PROJECT_ROOT) as proc:
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGUSR1)
            time.sleep(1.0)
            proc.kill()
            out, err = proc.communicate()
            pytest.fail(f"{' '.join(args)} still running after {timeout:g} s; its stderr, "
                        f"with each thread's stack at the end:\n{err}")
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def assert_all_gone(pids: list[int], cfg: BusConfig) -> None:
    deadline = time.monotonic() + 5.0
    while any(compose.pid_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert [p for p in pids if compose.pid_alive(p)] == []
    assert not compose.port_accepts(cfg.endpoint)


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_compose_restarts_a_killed_service(bus_cfg: BusConfig, tmp_path: Path) -> None:
    with Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path) as stack:
        st = stack.status()
        assert [p["name"] for p in st["processes"]] == ["router", *SERVICES]
        assert all(p["up"] and p["ready"] and p["restarts"] == 0 for p in st["processes"])
        with Bus(stack.bus_cfg) as bus:
            assert set(SERVICES) <= bus.alive()
            for name in SERVICES:
                assert bus.request(name, "health", timeout=5)["pid"] == stack.pid(name)

            victim = "sim"
            old = stack.pid(victim)
            t_kill = time.monotonic()
            os.kill(old, signal.SIGKILL)
            deadline = time.monotonic() + 30
            while stack.pid(victim) in (None, old):
                assert time.monotonic() < deadline, "not restarted"
                time.sleep(0.05)
            stack.wait_ready([victim], timeout=90)
            back_s = time.monotonic() - t_kill
            p = stack.process(victim)
            assert p["restarts"] == 1 and p["up"] and p["ready"] and p["pid"] != old
            assert not compose.pid_alive(old)
            # the new process serves; everything else was left alone
            assert bus.request(victim, "health", timeout=10)["pid"] == p["pid"]
            others = [q for q in stack.status()["processes"] if q["name"] != victim]
            assert all(q["restarts"] == 0 and q["ready"] for q in others)
        print(f"{victim} killed -> ready again in {back_s:.2f} s")
        pids = stack.all_pids
    assert_all_gone(pids, bus_cfg)


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_cli_detached_stack_status_state_down(bus_cfg: BusConfig, tmp_path: Path) -> None:
    up = scaffold(["up", "--detach"], bus_cfg, tmp_path)
    try:
        assert up.returncode == 0, up.stderr + up.stdout
        st = scaffold(["status", "--json"], bus_cfg, tmp_path)
        assert st.returncode == 0, st.stderr
        doc = json.loads(st.stdout)
        procs = {p["name"]: p for p in doc["processes"]}
        assert set(SERVICES) <= set(procs) and all(p["ready"] for p in procs.values())
        pids = [p["pid"] for p in procs.values()] + [doc["supervisor"]["pid"]]
        for name in SERVICES:
            r = scaffold(["state", name, "--json", "--no-launch"], bus_cfg, tmp_path, 60)
            assert r.returncode == 0, f"{name}: {r.stderr}"
            assert "bus" in json.loads(r.stdout)
        r = scaffold(["state", "nobody", "--no-launch", "--wait", "1"], bus_cfg, tmp_path, 60)
        assert r.returncode == 3 and "nobody" in r.stderr and "Traceback" not in r.stderr
        logs = scaffold(["logs", "sim"], bus_cfg, tmp_path, 30)
        assert logs.stdout.startswith("sim | ")
    finally:
        down = scaffold(["down"], bus_cfg, tmp_path)
    assert down.returncode == 0 and "stopped" in down.stdout, down.stderr
    assert_all_gone(pids, bus_cfg)
    st = scaffold(["status"], bus_cfg, tmp_path)
    assert st.returncode == 1 and "not running" in st.stdout


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_cli_embedded_default_starts_and_stops_a_stack(bus_cfg: BusConfig,
                                                       tmp_path: Path) -> None:
    r = scaffold(["scene", "reset", "--seed", "4", "--json"], bus_cfg, tmp_path)
    assert r.returncode == 0, r.stderr
    assert "starting one" in r.stderr
    assert json.loads(r.stdout)["seed"] == 4
    state = compose.read_state(tmp_path, bus_cfg.ns)
    assert state is not None and state["supervisor"]["mode"] == "embedded"
    assert not state["running"]
    pids = [p["last_pid"] for p in state["processes"]]
    assert all(pids) and len(pids) == 6
    assert_all_gone(pids, bus_cfg)
    r = scaffold(["scene", "reset", "--no-launch"], bus_cfg, tmp_path, 30)
    assert r.returncode == 3 and "scaffold up" in r.stderr


def test_cli_set_reaches_the_services_of_the_stack_it_starts(bus_cfg: BusConfig,
                                                             tmp_path: Path) -> None:
    """`--set SECTION.FIELD=VALUE` on a command that starts a stack is what that service
    runs with; a typo fails before anything starts, naming the field."""
    r = scaffold(["state", "sim", "--json", "--set", "sim.stall_limit_s=7.25"], bus_cfg,
                 tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["stall_limit_s"] == 7.25
    r = scaffold(["state", "sim", "--set", "sim.stall_limit=7"], bus_cfg, tmp_path, 60)
    assert r.returncode != 0 and "did you mean sim.stall_limit_s" in r.stderr
    assert "starting one" not in r.stderr
    shown = scaffold(["config", "show", "--json", "--set", "sim.stall_limit_s=7.25"],
                     bus_cfg, tmp_path, 60)
    assert shown.returncode == 0, shown.stderr
    assert json.loads(shown.stdout)["sim"]["stall_limit_s"] == 7.25


def test_a_cli_run_past_its_deadline_shows_where_its_threads_are(bus_cfg: BusConfig,
                                                                 tmp_path: Path) -> None:
    """The CLI writes each thread's stack on SIGUSR1, so a hang in this suite says where."""
    with pytest.raises(pytest.fail.Exception) as info:
        scaffold(["state", "sim", "--json"], bus_cfg, tmp_path, timeout=1.0)  # starts a stack
    text = str(info.value)
    assert "still running after 1 s" in text
    assert "thread 0x" in text.lower() and 'File "' in text, text[-3000:]


def test_an_embedded_stack_dies_with_its_killed_program(bus_cfg: BusConfig,
                                                        tmp_path: Path) -> None:
    """SIGKILL the command that started a stack for itself: no process of it is left
    (PR_SET_PDEATHSIG, set in each child by the exec wrapper, not by a preexec_fn)."""
    cmd = [sys.executable, "-m", "orchestrator.cli", "run", "calibrate", "--ns", bus_cfg.ns,
           "--endpoint", bus_cfg.endpoint, "--data-dir", str(tmp_path)]
    cli = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           cwd=compose.PROJECT_ROOT, start_new_session=True)
    try:
        deadline, pids = time.monotonic() + 120.0, []
        while time.monotonic() < deadline:
            state = compose.read_state(tmp_path, bus_cfg.ns) or {}
            procs = state.get("processes") or []
            if procs and all(p.get("ready") for p in procs):
                pids = [int(p["pid"]) for p in procs]
                break
            time.sleep(0.2)
        assert len(pids) == 6, state
        for pid in pids:  # each is its command now, not the wrapper
            assert Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[1] == b"-m"
        cli.kill()
        cli.wait(timeout=10)
        assert_all_gone(pids, bus_cfg)
    finally:
        if cli.poll() is None:
            cli.kill()
