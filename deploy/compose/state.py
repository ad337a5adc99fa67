"""The state directory, and working on a stack from outside: status, down, logs, detach.

Everything about a running stack lives in its state directory ``<data_dir>/compose/<ns>/``:
``state.json`` (pids, up, ready, restarts), ``lock`` (held by the live supervisor, so a
dead one is never mistaken for a live one), and ``logs/<name>.log`` (each child's stdout
and stderr; ``compose.log`` holds the supervisor's own events). ``status``, ``logs`` and
``down`` work from that directory alone, so they need not be the process that ran ``up``.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from deploy.compose.process import (
    PROJECT_ROOT,
    ComposeError,
    StackRunning,
    StartupError,
    _signal_group,
    describe_exit,
    group_alive,
    pid_alive,
    same_process,
    tail_lines,
)
from deploy.compose.topology import DEFAULT_TOPOLOGY, Topology, load_topology
from services.common.errors import ConfigError


def state_dir_for(data_dir: str | os.PathLike[str], ns: str) -> Path:
    return Path(data_dir).resolve() / "compose" / ns



class _Lock:
    """An flock on ``<state_dir>/lock``: held exactly as long as a supervisor lives."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd: int | None = None

    def acquire(self) -> bool:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        self._fd = fd
        return True

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    @staticmethod
    def held(path: Path) -> bool:
        """Whether some live process holds the lock (without keeping it)."""
        if not path.exists():
            return False
        fd = os.open(path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        finally:
            os.close(fd)
        return False



def read_state(data_dir: str | os.PathLike[str], ns: str) -> dict[str, Any] | None:
    """The last state a supervisor wrote, with ``running`` (its lock is held) added."""
    sdir = state_dir_for(data_dir, ns)
    try:
        state = json.loads((sdir / "state.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    running = _Lock.held(sdir / "lock")
    state["running"] = running
    sup = state.setdefault("supervisor", {})
    sup["alive"] = running
    if not running:  # what a dead supervisor last wrote is stale: ask the processes
        if state.get("phase") not in ("stopped", "failed"):
            state["phase"] = "unsupervised"
        for p in state.get("processes", []):
            pid = p.get("pid")
            if p.get("start_ticks") is not None:
                alive = same_process(pid, p.get("start_ticks"), p.get("argv"))
            else:
                alive = bool(p.get("up")) and pid_alive(pid)
            p["up"], p["ready"] = alive, False
            if alive:
                p["status"] = "orphaned"
            elif p.get("status") in ("running", "backoff", "pending"):
                p["pid"], p["status"] = None, "gone"
    return state


def format_status(state: dict[str, Any] | None, ns: str = "", state_dir: str = "") -> str:
    if state is None:
        return f"no stack has run for ns {ns!r} (no state in {state_dir})"
    sup = state.get("supervisor", {})
    head = (f"ns {state['ns']}  endpoint {state['endpoint']}  phase {state['phase']}  "
            f"supervisor pid {sup.get('pid')} ({sup.get('mode')}"
            f"{', running' if state.get('running') else ', not running'})")
    orphans = [p["name"] for p in state.get("processes", []) if p.get("status") == "orphaned"]
    if not state.get("running") and orphans:
        head += (f"\nthe supervisor is gone; still running unsupervised: {', '.join(orphans)} "
                 "(scaffold up adopts them; scaffold down stops them)")
    rows = [f"{'NAME':<14} {'PID':>7}  {'UP':<4} {'READY':<6} {'RESTARTS':>8}  STATUS"]
    for p in state.get("processes", []):
        rows.append(
            f"{p['name']:<14} {p['pid'] or '-':>7}  {'yes' if p['up'] else 'no':<4} "
            f"{'yes' if p['ready'] else 'no':<6} {p['restarts']:>8}  {p['status']}"
            + (f" ({describe_exit(p['exit_code'])})" if p.get("exit_code") is not None else "")
            + (" (adopted)" if p.get("adopted") and p.get("up") and state.get("running")
               else "")
        )
    out = head + "\n" + "\n".join(rows)
    if state.get("error"):
        out += f"\nerror: {state['error']}"
    return out


def down(data_dir: str | os.PathLike[str], ns: str, timeout: float = 60.0) -> str:
    """Signal the supervisor of ``ns`` and wait for it; returns what was done."""
    sdir = state_dir_for(data_dir, ns)
    state = read_state(data_dir, ns)
    if state is not None and not state["running"]:
        left = [p for p in state.get("processes", []) if p.get("status") == "orphaned"]
        if left:
            return _stop_orphans(left, timeout)
    if state is None or not state["running"]:
        return f"no stack running for ns {ns!r}"
    sup = int(state["supervisor"]["pid"])
    if sup == os.getpid():
        raise ComposeError("refusing to signal this very process")
    with contextlib.suppress(ProcessLookupError):
        os.kill(sup, signal.SIGTERM)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not _Lock.held(sdir / "lock"):
            return f"stopped stack ns {ns!r} (supervisor pid {sup})"
        time.sleep(0.05)
    # The supervisor is wedged: finish its job with the pids it recorded.
    for p in state.get("processes", []):
        if p.get("pid") and group_alive(p["pid"]):
            _signal_group(p["pid"], signal.SIGKILL)
    with contextlib.suppress(ProcessLookupError):
        os.kill(sup, signal.SIGKILL)
    return f"supervisor pid {sup} did not stop in {timeout:g} s: killed it and its processes"


def _stop_orphans(procs: list[dict[str, Any]], timeout: float) -> str:
    """Stop what a killed supervisor left running (verified by pid and start time):
    dependents first (the reverse of the start order), the router last; SIGTERM, then
    SIGKILL after ``timeout``."""
    order = list(reversed(procs))
    for group in (order[:-1], order[-1:]):
        for p in group:
            _signal_group(p["pid"], signal.SIGTERM)
        deadline = time.monotonic() + min(timeout, 15.0)
        while time.monotonic() < deadline and any(
                same_process(p["pid"], p.get("start_ticks")) for p in group):
            time.sleep(0.05)
        for p in group:
            if group_alive(p["pid"]):
                _signal_group(p["pid"], signal.SIGKILL)
    names = ", ".join(f"{p['name']} (pid {p['pid']})" for p in procs)
    return f"no supervisor running; stopped what it left running: {names}"


class LogFollower:
    """Prints new lines of several log files as ``name | line``."""

    def __init__(self, files: list[tuple[str, Path]], out: TextIO, *, from_start: bool) -> None:
        self.out = out
        self._files = files
        self._pos: dict[str, tuple[int, int]] = {}  # name -> (inode, offset)
        self._partial: dict[str, bytes] = {}
        if not from_start:
            for name, path in files:
                with contextlib.suppress(OSError):
                    st = path.stat()
                    self._pos[name] = (st.st_ino, st.st_size)

    def poll(self) -> int:
        n = 0
        for name, path in self._files:
            try:
                st = path.stat()
            except OSError:
                continue
            ino, off = self._pos.get(name, (st.st_ino, 0))
            if ino != st.st_ino or st.st_size < off:  # rotated or truncated: start over
                ino, off = st.st_ino, 0
            if st.st_size == off:
                self._pos[name] = (ino, off)
                continue
            with path.open("rb") as fh:
                fh.seek(off)
                data = fh.read()
            self._pos[name] = (ino, off + len(data))
            data = self._partial.pop(name, b"") + data
            *lines, rest = data.split(b"\n")
            if rest:
                self._partial[name] = rest
            for line in lines:
                self.out.write(f"{name} | {line.decode(errors='replace')}\n")
                n += 1
        if n:
            self.out.flush()
        return n

    def run(self, stop: threading.Event, interval: float = 0.1) -> None:
        while not stop.is_set():
            self.poll()
            stop.wait(interval)
        self.poll()


def log_files(
    data_dir: str | os.PathLike[str], ns: str, topology: Topology, name: str | None = None
) -> list[tuple[str, Path]]:
    logs = state_dir_for(data_dir, ns) / "logs"
    names = ["compose", *topology.names]
    if name is not None:
        if name not in names:
            raise ConfigError("name", f"no process {name!r} (known: {names})")
        names = [name]
    return [(n, logs / f"{n}.log") for n in names]


def start_detached(
    ns: str,
    endpoint: str,
    data_dir: str | os.PathLike[str],
    topology: str | os.PathLike[str] = DEFAULT_TOPOLOGY,
    *,
    timeout: float | None = None,
    extra: Sequence[str] = (),
) -> dict[str, Any]:
    """Start a supervisor daemon in its own session; return its state once all are ready.
    ``extra``: optional processes to start too (the daemon inherits this environment)."""
    topo = load_topology(topology).default(extra)
    sdir = state_dir_for(data_dir, ns)
    if _Lock.held(sdir / "lock"):
        raise StackRunning(f"a stack for ns {ns!r} is already running (scaffold status)")
    sdir.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "deploy.compose", "supervise", "--ns", ns,
           "--endpoint", endpoint, "--data-dir", str(Path(data_dir).resolve()),
           "--topology", str(Path(topology).resolve())]
    for name in extra:
        cmd += ["--with", name]
    with (sdir / "supervisor.log").open("ab") as out:
        daemon = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out,
                                  stderr=subprocess.STDOUT, start_new_session=True,
                                  cwd=PROJECT_ROOT)
    if timeout is None:
        timeout = sum(p.ready.timeout_s for p in topo.processes) + 30.0
    deadline = time.monotonic() + timeout
    while True:
        state = read_state(data_dir, ns)
        mine = state is not None and state["supervisor"]["pid"] == daemon.pid
        if mine and state["phase"] == "running":
            return state
        rc = daemon.poll()
        if rc is not None:
            err = state.get("error") if mine else None
            if not err:
                err = "\n".join(tail_lines(sdir / "supervisor.log", 10))
            raise StartupError(f"the supervisor exited ({describe_exit(rc)}): {err}")
        if time.monotonic() >= deadline:
            down(data_dir, ns)
            raise StartupError(f"stack not ready after {timeout:.0f} s; stopped it")
        time.sleep(0.1)
