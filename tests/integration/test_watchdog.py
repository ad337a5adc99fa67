"""compose's watchdog on a real stack: a SIGSTOPped service (its liveliness token stays,
its health never answers) is found by the health probes, killed and restarted; and a
killed supervisor takes nothing down: the stack keeps serving, status says so, and the
next ``up`` adopts the running processes."""

from __future__ import annotations

import contextlib
import os
import signal
import time
from dataclasses import replace
from pathlib import Path

import pytest

from deploy import compose
from deploy.compose import Stack
from services.common.auth import credentials_path
from services.common.bus import Bus
from services.common.config import BusConfig
from services.common.errors import ScaffoldError
from tests.integration.test_compose import scaffold

# the figure is detection + restart <= 5 s; a loaded 2-core machine gets some slack, but a
# hang that is never detected fails long before the test's timeout
FIGURE_S = 5.0
SLACK_S = 5.0


def hang_and_recover(stack: Stack, bus: Bus, victim: str) -> tuple[float, float]:
    """SIGSTOP ``victim``; return (seconds to its SIGKILL, seconds until a new pid is
    ready and answers health)."""
    old = stack.pid(victim)
    assert old is not None
    t0 = time.monotonic()
    os.kill(old, signal.SIGSTOP)
    try:
        detected = None
        deadline = t0 + FIGURE_S + SLACK_S
        while True:
            if detected is None and not compose.pid_alive(old):
                detected = time.monotonic() - t0
            p = stack.process(victim)
            if p["pid"] not in (None, old) and p["ready"]:
                break
            assert time.monotonic() < deadline, (
                f"{victim} pid {old} SIGSTOPped {time.monotonic() - t0:.1f} s ago: "
                f"not restarted (status {p})")
            time.sleep(0.02)
        back = time.monotonic() - t0
        new = stack.pid(victim)
        assert bus.request(victim, "health", timeout=10)["pid"] == new
        assert stack.process(victim)["hangs"] == 1
        return detected if detected is not None else back, back
    finally:
        if compose.pid_alive(old):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(old, signal.SIGKILL)


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_a_stopped_service_is_detected_and_restarted(bus_cfg: BusConfig, tmp_path: Path
                                                    ) -> None:
    events: list[str] = []
    with Stack(bus_cfg.ns, bus_cfg.endpoint, tmp_path, services=["perception"],
               on_event=events.append) as stack, Bus(stack.bus_cfg) as bus:
        # a hung router fails every probe: that is no reason to kill the services
        router, before = stack.pid("router"), {n: stack.pid(n) for n in ("sim", "perception")}
        os.kill(router, signal.SIGSTOP)
        try:
            time.sleep(4.0)
        finally:
            os.kill(router, signal.SIGCONT)
        assert {n: stack.pid(n) for n in before} == before
        assert not [e for e in events if " hung (" in e], events
        stack.wait_ready(timeout=30)
        figures = {}
        for victim in ("perception", "sim"):
            figures[victim] = hang_and_recover(stack, bus, victim)
        hung = [e for e in events if " hung (" in e]
        assert len(hung) == 2, events
        assert all("failed health probes" in e for e in hung)
        # each was asked for its threads' stacks before the kill (a SIGSTOPped one cannot
        # answer; test_stack_dump shows a running one does)
        asked = [e for e in events if "hung; its threads' stacks go to" in e]
        assert len(asked) == 2, events
        others = [p for p in stack.status()["processes"] if p["name"] == "router"]
        assert others[0]["restarts"] == 0
        for victim, (detect, back) in figures.items():
            print(f"{victim}: SIGSTOP -> killed {detect:.2f} s, ready again {back:.2f} s")
            assert back <= FIGURE_S + SLACK_S
        pids = stack.all_pids
    deadline = time.monotonic() + 5.0
    while any(compose.pid_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert [p for p in pids if compose.pid_alive(p)] == []


def stack_processes(ns: str) -> list[int]:
    """Every process on this machine running with ``--ns ns`` (duplicates would show)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            argv = compose.process.cmdline(int(entry.name)) or []
            if "--ns" in argv and argv[argv.index("--ns") + 1:][:1] == [ns] and \
                    "supervise" not in argv and compose.pid_alive(int(entry.name)):
                out.append(int(entry.name))
    return sorted(out)


@pytest.mark.integration
@pytest.mark.timeout(300)
def test_a_killed_supervisor_is_no_single_point_of_failure(bus_cfg: BusConfig,
                                                           tmp_path: Path) -> None:
    up = scaffold(["up", "--detach"], bus_cfg, tmp_path)
    pids: list[int] = []
    try:
        assert up.returncode == 0, up.stderr + up.stdout
        state = compose.read_state(tmp_path, bus_cfg.ns)
        assert state is not None
        sup = state["supervisor"]["pid"]
        pids = [p["pid"] for p in state["processes"]]
        assert stack_processes(bus_cfg.ns) == sorted(pids)
        logged_in = replace(bus_cfg, credentials=str(credentials_path(tmp_path)))
        with Bus(logged_in) as bus:
            t0 = time.monotonic()
            os.kill(sup, signal.SIGKILL)
            # the stack keeps serving: every service answers as the same process
            for name in ("sim", "perception", "force_control", "affordance", "imitation"):
                while True:
                    try:
                        assert bus.request(name, "health", timeout=2)["pid"] in pids
                        break
                    except ScaffoldError:
                        assert time.monotonic() - t0 < 10.0, f"{name} not answering"
            bus.request("sim", "state", timeout=10)
            served_s = time.monotonic() - t0
        deadline = time.monotonic() + 10
        while compose.read_state(tmp_path, bus_cfg.ns)["running"]:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(1.0)  # long enough for PDEATHSIG-style teardown to have shown
        assert stack_processes(bus_cfg.ns) == sorted(pids)
        st = scaffold(["status"], bus_cfg, tmp_path, timeout=30)
        assert st.returncode == 1, st.stdout + st.stderr
        assert "not running" in st.stdout and "the supervisor is gone" in st.stdout
        rows = [line.split() for line in st.stdout.splitlines()[2:] if line.strip()]
        got = {r[0]: (int(r[1]), r[-1]) for r in rows if r[0] in
               [p["name"] for p in state["processes"]]}
        assert got == {p["name"]: (p["pid"], "orphaned") for p in state["processes"]}
        # a new up adopts them: no duplicates, the same pids, everything ready and serving
        t1 = time.monotonic()
        again = scaffold(["up", "--detach"], bus_cfg, tmp_path)
        adopt_s = time.monotonic() - t1
        assert again.returncode == 0, again.stderr + again.stdout
        st2 = compose.read_state(tmp_path, bus_cfg.ns)
        assert st2["running"] and st2["supervisor"]["pid"] != sup
        assert [(p["pid"], p["adopted"], p["ready"]) for p in st2["processes"]] == [
            (pid, True, True) for pid in pids]
        assert all(str(pid) in again.stdout for pid in pids)
        assert again.stdout.count("(adopted)") == len(pids)
        assert stack_processes(bus_cfg.ns) == sorted(pids)
        with Bus(logged_in) as bus:
            assert bus.request("imitation", "health", timeout=5)["ok"]
        print(f"supervisor killed: serving after {served_s:.2f} s; adopted by a new up in "
              f"{adopt_s:.2f} s")
        down = scaffold(["down"], bus_cfg, tmp_path, timeout=120)
        assert down.returncode == 0, down.stderr
        deadline = time.monotonic() + 10
        while stack_processes(bus_cfg.ns) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert stack_processes(bus_cfg.ns) == []
    finally:
        scaffold(["down"], bus_cfg, tmp_path, timeout=120)
        for pid in pids:
            if compose.pid_alive(pid):
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(pid, signal.SIGKILL)
