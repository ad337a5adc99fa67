"""compose's supervisor on a tiny topology of dummy python processes (no zenoh)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from deploy import compose
from deploy.compose import Stack, StackRunning, StartupError, parse_topology

DUMMY = textwrap.dedent(
    """
    import argparse, os, signal, socket, subprocess, sys, time
    p = argparse.ArgumentParser()
    p.add_argument("--ready-after", type=float, default=0.0)
    p.add_argument("--never-ready", action="store_true")
    p.add_argument("--exit-after", type=float)
    p.add_argument("--code", type=int, default=0)
    p.add_argument("--ignore-term", action="store_true")
    p.add_argument("--grandchild", action="store_true")
    p.add_argument("--listen", type=int)
    a = p.parse_args()
    if a.ignore_term:
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    else:
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    if a.grandchild:
        g = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
        print("grandchild", g.pid, flush=True)
    srv = None
    if a.listen:
        srv = socket.create_server(("127.0.0.1", a.listen))
    print("hello from", os.getpid(), flush=True)
    t0 = time.monotonic()
    time.sleep(a.ready_after)
    if not a.never_ready:
        print("READY", flush=True)
    while True:
        if a.exit_after is not None and time.monotonic() - t0 >= a.exit_after:
            print("bye", a.code, flush=True)
            sys.exit(a.code)
        time.sleep(0.02)
    """
)


@pytest.fixture
def dummy(tmp_path: Path) -> str:
    path = tmp_path / "dummy.py"
    path.write_text(DUMMY)
    return str(path)


def topo(dummy: str, procs: dict[str, dict], **defaults: object) -> compose.Topology:
    """A topology of dummy processes; each entry: args (list), plus any ProcessSpec keys."""
    table: dict = {"defaults": {"grace_s": 1.0, "ready_timeout_s": 10.0,
                                "restart": {"backoff_s": 0.2, "backoff_max_s": 1.0,
                                            "max_restarts": 3}, **defaults},
                   "process": {}}
    for name, spec in procs.items():
        spec = dict(spec)
        args = spec.pop("args", [])
        spec.setdefault("ready", {"kind": "log", "pattern": "^READY$"})
        table["process"][name] = {"command": ["{python}", dummy, *args], **spec}
    return parse_topology(table)


def alive(pid: int) -> bool:
    return compose.pid_alive(pid)


def wait_until(pred, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.02)


def grandchild_pid(log: Path) -> int:
    for line in log.read_text().splitlines():
        if line.startswith("grandchild "):
            return int(line.split()[1])
    raise AssertionError(f"no grandchild line in {log}")


@pytest.mark.timeout(30)
def test_starts_in_dependency_order_each_awaited(dummy: str, tmp_path: Path, bus_cfg) -> None:
    t = topo(dummy, {
        "c": {"args": ["--ready-after", "0.1"], "depends_on": ["b"]},
        "a": {"args": ["--ready-after", "0.3"]},
        "b": {"args": ["--ready-after", "0.3"], "depends_on": ["a"]},
    })
    events: list[tuple[float, str]] = []
    with Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topology=t,
               on_event=lambda m: events.append((time.monotonic(), m))) as stack:
        st = stack.status()
        assert [p["name"] for p in st["processes"]] == ["a", "b", "c"]
        assert all(p["up"] and p["ready"] and p["restarts"] == 0 for p in st["processes"])
        assert st["phase"] == "running"
        on_disk = compose.read_state(tmp_path, bus_cfg.ns)
        assert on_disk["running"] and on_disk["processes"][2]["pid"] == stack.pid("c")
        pids = stack.all_pids
    msgs = [m for _, m in events]
    order = [m.split(":")[0] + (" ready" if "ready after" in m else " started")
             for m in msgs if "started pid" in m or "ready after" in m]
    assert order == ["a started", "a ready", "b started", "b ready", "c started", "c ready"]
    assert not any(alive(p) for p in pids)
    after = compose.read_state(tmp_path, bus_cfg.ns)
    assert after["running"] is False and after["phase"] == "stopped"
    # stopped in reverse dependency order
    stopped = [m.split(":")[0] for m in msgs if "stopped (" in m]
    assert stopped == ["c", "b", "a"]


@pytest.mark.timeout(30)
def test_readiness_timeout_is_a_clear_error_and_cleans_up(dummy: str, tmp_path: Path,
                                                           bus_cfg) -> None:
    t = topo(dummy, {
        "a": {},
        "slow": {"args": ["--never-ready"], "depends_on": ["a"],
                 "ready": {"kind": "log", "pattern": "^READY$", "timeout_s": 1.0}},
        "never": {"depends_on": ["slow"]},
    })
    stack = Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topology=t)
    t0 = time.monotonic()
    with pytest.raises(StartupError) as info:
        stack.start(wait=True)
    assert time.monotonic() - t0 < 6.0  # gave up at the 1 s readiness timeout, did not hang
    msg = str(info.value)
    assert "slow" in msg and "not ready after 1 s" in msg and "hello from" in msg
    assert len(stack.all_pids) == 2  # "never" was never started
    assert not any(alive(p) for p in stack.all_pids)
    state = compose.read_state(tmp_path, bus_cfg.ns)
    assert state["phase"] == "failed" and "slow" in state["error"]


@pytest.mark.timeout(30)
def test_crash_before_ready_gives_up_after_max_restarts(dummy: str, tmp_path: Path,
                                                        bus_cfg) -> None:
    t = topo(dummy, {"bad": {"args": ["--never-ready", "--exit-after", "0", "--code", "3"],
                             "restart": {"max_restarts": 2, "backoff_s": 0.1}}})
    stack = Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topology=t)
    with pytest.raises(StartupError, match=r"bad exited with code 3 before it was ready "
                                           r"\(after 2 restarts\)"):
        stack.start()
    assert len(stack.all_pids) == 3


@pytest.mark.timeout(40)
def test_restart_after_kill_with_doubling_backoff(dummy: str, tmp_path: Path, bus_cfg) -> None:
    t = topo(dummy, {"a": {}, "b": {"depends_on": ["a"]}})
    events: list[tuple[float, str]] = []
    with Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topology=t,
               on_event=lambda m: events.append((time.monotonic(), m))) as stack:
        delays = []
        for n in (1, 2, 3):
            old = stack.pid("b")
            t_kill = time.monotonic()
            os.kill(old, signal.SIGKILL)
            wait_until(lambda old=old: stack.pid("b") not in (None, old))
            delays.append(time.monotonic() - t_kill)
            stack.wait_ready(["b"], timeout=10)
            p = stack.process("b")
            assert p["restarts"] == n and p["up"] and p["ready"]
            assert not alive(old)
        assert stack.process("a")["restarts"] == 0
        assert any("killed by SIGKILL; restart 1 in 0.2 s" in m for _, m in events)
        assert any("restart 3 in 0.8 s" in m for _, m in events)
    # backoff 0.2, 0.4, 0.8 s: never sooner (the doubling), and not held up past it by more
    # than the 50 ms supervisor poll plus a loaded machine's spawn time
    for got, want in zip(delays, (0.2, 0.4, 0.8), strict=True):
        assert want - 0.05 <= got <= want + 0.7, delays


@pytest.mark.timeout(30)
def test_gives_up_after_max_consecutive_crashes(dummy: str, tmp_path: Path, bus_cfg) -> None:
    t = topo(dummy, {"flaky": {"args": ["--exit-after", "0.3", "--code", "1"],
                               "restart": {"max_restarts": 2, "backoff_s": 0.1}}})
    with Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topology=t) as stack:
        wait_until(lambda: stack.process("flaky")["status"] == "failed", timeout=10)
        p = stack.process("flaky")
        assert p["restarts"] == 2 and not p["up"] and p["exit_code"] == 1
        with pytest.raises(StartupError, match="gave up"):
            stack.wait_ready(timeout=1)


@pytest.mark.timeout(30)
def test_clean_exit_is_not_restarted_on_failure_policy(dummy: str, tmp_path: Path,
                                                       bus_cfg) -> None:
    t = topo(dummy, {"once": {"args": ["--exit-after", "0.2", "--code", "0"]}})
    with Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topology=t) as stack:
        wait_until(lambda: stack.process("once")["status"] == "exited")
        time.sleep(0.4)
        assert stack.process("once")["restarts"] == 0


@pytest.mark.timeout(30)
def test_stop_kills_whole_groups_and_stubborn_processes(dummy: str, tmp_path: Path,
                                                        bus_cfg) -> None:
    t = topo(dummy, {
        "parent": {"args": ["--grandchild"]},
        "stubborn": {"args": ["--ignore-term"], "grace_s": 0.5},
    })
    stack = Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topology=t).start()
    gc = grandchild_pid(stack.log_dir / "parent.log")
    pids = [*stack.all_pids, gc]
    assert all(alive(p) for p in pids)
    t0 = time.monotonic()
    stack.stop()
    assert time.monotonic() - t0 < 4.0  # the stubborn one is killed after its 0.5 s grace
    wait_until(lambda: not any(alive(p) for p in pids), timeout=3)
    log = (stack.log_dir / "compose.log").read_text()
    assert "stubborn: still running after 0.5 s, SIGKILL" in log


@pytest.mark.timeout(30)
def test_crashed_leader_takes_its_group_with_it(dummy: str, tmp_path: Path, bus_cfg) -> None:
    t = topo(dummy, {"parent": {"args": ["--grandchild"]}})
    with Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topology=t) as stack:
        log = stack.log_dir / "parent.log"
        gc = grandchild_pid(log)
        os.kill(stack.pid("parent"), signal.SIGKILL)
        wait_until(lambda: not alive(gc), timeout=5)
        stack.wait_ready(timeout=10)
        pids = [*stack.all_pids]
    assert not any(alive(p) for p in pids)


@pytest.mark.timeout(30)
def test_one_supervisor_per_state_dir(dummy: str, tmp_path: Path, bus_cfg) -> None:
    t = topo(dummy, {"a": {}})
    with Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topology=t):
        with pytest.raises(StackRunning):
            Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topology=t).start()
        # another namespace in the same data dir is independent
        with Stack(bus_cfg.ns + "b", bus_cfg.endpoint, tmp_path, topology=t) as other:
            assert other.process("a")["ready"]


@pytest.mark.timeout(30)
def test_tcp_readiness_and_busy_port(dummy: str, tmp_path: Path, bus_cfg) -> None:
    port = int(bus_cfg.endpoint.rsplit(":", 1)[1])
    t = topo(dummy, {"router": {"args": ["--listen", str(port)], "ready": {"kind": "tcp"}},
                     "svc": {"depends_on": ["router"]}})
    with Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topology=t) as stack:
        assert stack.process("router")["ready"]
        with pytest.raises(StartupError, match="already listens"):
            Stack(bus_cfg.ns + "x", bus_cfg.endpoint, tmp_path, topology=t).start()
    assert not compose.port_accepts(bus_cfg.endpoint)


def write_topology(path: Path, dummy: str) -> Path:
    path.write_text(textwrap.dedent(f"""
        [defaults]
        grace_s = 1.0
        ready_timeout_s = 10.0
        [process.a]
        command = ["{{python}}", "{dummy}", "--grandchild"]
        ready = {{ kind = "log", pattern = "^READY$" }}
        [process.b]
        command = ["{{python}}", "{dummy}", "--ready-after", "0.2"]
        depends_on = ["a"]
        ready = {{ kind = "log", pattern = "^READY$" }}
        env = {{ DUMMY_NS = "{{ns}}" }}
    """))
    return path


@pytest.mark.timeout(40)
def test_detached_up_status_logs_down(dummy: str, tmp_path: Path, bus_cfg) -> None:
    topo_file = write_topology(tmp_path / "tiny.toml", dummy)
    common = ["--ns", bus_cfg.ns, "--endpoint", bus_cfg.endpoint, "--data-dir", str(tmp_path),
              "--topology", str(topo_file)]
    run = [sys.executable, "-m", "deploy.compose"]
    up = subprocess.run([*run, "up", "--detach", *common], capture_output=True, text=True,
                        timeout=30, cwd=compose.PROJECT_ROOT)
    assert up.returncode == 0, up.stderr
    state = compose.read_state(tmp_path, bus_cfg.ns)
    assert state["running"] and state["supervisor"]["mode"] == "detached"
    sup = state["supervisor"]["pid"]
    pids = [p["pid"] for p in state["processes"]]
    gc = grandchild_pid(Path(state["state_dir"]) / "logs" / "a.log")
    assert os.getsid(pids[0]) == pids[0] and os.getsid(sup) == sup  # own sessions
    st = subprocess.run([*run, "status", "--json", *common], capture_output=True, text=True,
                        timeout=10, cwd=compose.PROJECT_ROOT)
    assert st.returncode == 0 and '"ready": true' in st.stdout
    logs = subprocess.run([*run, "logs", "b", *common], capture_output=True, text=True,
                          timeout=10, cwd=compose.PROJECT_ROOT)
    assert "b | READY" in logs.stdout
    down = subprocess.run([*run, "down", *common], capture_output=True, text=True, timeout=30,
                          cwd=compose.PROJECT_ROOT)
    assert down.returncode == 0 and "stopped" in down.stdout
    wait_until(lambda: not any(alive(p) for p in [sup, gc, *pids]), timeout=5)
    st = subprocess.run([*run, "status", *common], capture_output=True, text=True, timeout=10,
                        cwd=compose.PROJECT_ROOT)
    assert st.returncode == 1 and "not running" in st.stdout


@pytest.mark.timeout(30)
def test_attached_up_multiplexes_and_stops_on_sigint(dummy: str, tmp_path: Path,
                                                     bus_cfg) -> None:
    topo_file = write_topology(tmp_path / "tiny.toml", dummy)
    proc = subprocess.Popen(
        [sys.executable, "-m", "deploy.compose", "up", "--ns", bus_cfg.ns, "--endpoint",
         bus_cfg.endpoint, "--data-dir", str(tmp_path), "--topology", str(topo_file)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=compose.PROJECT_ROOT,
        start_new_session=True,
    )
    try:
        wait_until(lambda: (st := compose.read_state(tmp_path, bus_cfg.ns)) is not None
                   and st["phase"] == "running", timeout=15)
        pids = [p["pid"] for p in compose.read_state(tmp_path, bus_cfg.ns)["processes"]]
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0
    assert "a | READY" in out and "b | READY" in out and "compose | " in out
    assert "b: stopped" in out
    assert not any(alive(p) for p in pids)


PAIR = """
    [process.a]
    command = ["{{python}}", "{dummy}"]
    ready = {{ kind = "log", pattern = "^READY$" }}
    [process.b]
    command = ["{{python}}", "{dummy}"]
    depends_on = ["a"]
    ready = {{ kind = "log", pattern = "^READY$" }}
"""


@pytest.mark.timeout(60)
def test_killed_supervisor_leaves_its_children_to_be_adopted(dummy: str, tmp_path: Path,
                                                             bus_cfg) -> None:
    topo_file = tmp_path / "pair.toml"
    topo_file.write_text(textwrap.dedent(PAIR.format(dummy=dummy)))
    state = compose.start_detached(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topo_file)
    sup = state["supervisor"]["pid"]
    pids = [p["pid"] for p in state["processes"]]
    try:
        assert all(alive(p) for p in pids)
        os.kill(sup, signal.SIGKILL)  # no chance to clean up
        # its lock goes with its last thread (the main one may be a zombie a moment earlier)
        wait_until(lambda: not compose.read_state(tmp_path, bus_cfg.ns)["running"], timeout=5)
        time.sleep(0.5)
        assert all(alive(p) for p in pids)  # the children outlive it
        after = compose.read_state(tmp_path, bus_cfg.ns)
        assert after["running"] is False and after["phase"] == "unsupervised"
        assert [(p["pid"], p["up"], p["status"]) for p in after["processes"]] == [
            (pid, True, "orphaned") for pid in pids]
        text = compose.format_status(after)
        assert "not running" in text and "unsupervised: a, b" in text
        # one dies meanwhile: status says so, and the next supervisor starts it again
        os.killpg(pids[1], signal.SIGKILL)
        wait_until(lambda: not alive(pids[1]), timeout=5)
        after = compose.read_state(tmp_path, bus_cfg.ns)
        assert [p["status"] for p in after["processes"]] == ["orphaned", "gone"]
        again = compose.start_detached(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topo_file)
        new = {p["name"]: p for p in again["processes"]}
        assert new["a"]["pid"] == pids[0] and new["a"]["adopted"] and new["a"]["ready"]
        assert new["b"]["pid"] not in (None, pids[1]) and not new["b"]["adopted"]
        assert "a: adopted pid" in (tmp_path / "compose" / bus_cfg.ns / "logs" /
                                    "compose.log").read_text()
        pids.append(new["b"]["pid"])
        assert compose.down(tmp_path, bus_cfg.ns).startswith("stopped stack")
        wait_until(lambda: not any(alive(p) for p in pids), timeout=10)
    finally:
        for p in pids:
            if alive(p):
                os.killpg(p, signal.SIGKILL)


@pytest.mark.timeout(40)
def test_down_stops_what_a_killed_supervisor_left(dummy: str, tmp_path: Path,
                                                 bus_cfg) -> None:
    topo_file = tmp_path / "pair.toml"
    topo_file.write_text(textwrap.dedent(PAIR.format(dummy=dummy)))
    state = compose.start_detached(bus_cfg.ns, bus_cfg.endpoint, tmp_path, topo_file)
    pids = [p["pid"] for p in state["processes"]]
    try:
        os.kill(state["supervisor"]["pid"], signal.SIGKILL)
        wait_until(lambda: not compose.read_state(tmp_path, bus_cfg.ns)["running"], timeout=5)
        assert compose.down(tmp_path, bus_cfg.ns).startswith("no supervisor running; stopped")
        wait_until(lambda: not any(alive(p) for p in pids), timeout=10)
        after = compose.read_state(tmp_path, bus_cfg.ns)
        assert [p["status"] for p in after["processes"]] == ["gone", "gone"]
        assert compose.down(tmp_path, bus_cfg.ns).startswith("no stack running")
    finally:
        for p in pids:
            if alive(p):
                os.killpg(p, signal.SIGKILL)
