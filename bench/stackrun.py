"""A stack of its own for a long benchmark, and the scaffold CLI run against it as a user would.

The chaos and soak benchmarks drive a composed stack only through public interfaces: the
compose :class:`Stack` (start, status, pids, stop) and ``python -m orchestrator.cli`` as a
subprocess (stages, ``call``, ``state``), so that they measure what a user gets and keep
working when the services' internals change. Each CLI run gets its own process group, so a
run that hangs past its deadline is stopped without touching anything else.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deploy.compose import PROJECT_ROOT, Stack

SERVICES = ("sim", "perception", "force_control", "affordance", "imitation")
PROCESSES = ("router", *SERVICES)
# a cheap calibration (12 wrench poses, the 9-pose camera grid): the benches measure the
# stack's robustness and resources, not the calibration's accuracy
CALIBRATE = ["run", "calibrate", "--wrench-poses", "12", "--camera-grid", "coarse"]


@contextlib.contextmanager
def environ(updates: Mapping[str, str]) -> Iterator[None]:
    """Set environment variables for the stacks started inside, and put back what was."""
    old = {k: os.environ.get(k) for k in updates}
    os.environ.update(updates)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def task_doc(returncode: int | None, stdout: str) -> dict[str, Any] | None:
    """A ``scaffold ... --json`` command's document when it ran to the end: exit 0 (done), or
    exit 1 with its document on stdout (it ran, and the robot's task failed: an outcome to
    count, not an error). None for anything else (a stage that failed prints no document,
    usage errors, no stack)."""
    if returncode not in (0, 1):
        return None
    try:
        doc = json.loads(stdout)
    except ValueError:
        return None
    return doc if isinstance(doc, dict) else None


@dataclass
class Target:
    """Where a CLI run points: the stack's namespace, endpoint and data dir."""

    ns: str
    endpoint: str
    data_dir: Path
    out_dir: Path

    def args(self) -> list[str]:
        return ["--ns", self.ns, "--endpoint", self.endpoint, "--data-dir", str(self.data_dir)]


@dataclass
class CliRun:
    """One finished (or abandoned) CLI run: exit code (None if it hung), output, wall time."""

    argv: list[str]
    rc: int | None
    wall_s: float
    stdout: str
    stderr: str
    hung: bool = False
    started: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def doc(self) -> dict[str, Any] | None:
        """The run's JSON document on stdout (None when it printed none)."""
        try:
            out = json.loads(self.stdout)
        except json.JSONDecodeError:
            return None
        return out if isinstance(out, dict) else None

    def error(self) -> dict[str, Any] | None:
        """The ``{"error": {...}}`` object a failed ``--json`` run prints last on stderr."""
        for line in reversed(self.stderr.splitlines()):
            line = line.strip()
            if line.startswith("{") and '"error"' in line:
                try:
                    err = json.loads(line).get("error")
                except (json.JSONDecodeError, AttributeError):
                    continue
                if isinstance(err, dict):
                    return err
        return None


def _env() -> dict[str, str]:
    """The caller's environment without SCAFFOLD_* settings (the flags say where to go)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SCAFFOLD_")}
    if "SCAFFOLD_VALIDATE_REPLIES" in os.environ:
        env["SCAFFOLD_VALIDATE_REPLIES"] = os.environ["SCAFFOLD_VALIDATE_REPLIES"]
    env["PYTHONPATH"] = os.pathsep.join(
        p for p in (str(PROJECT_ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return env


class CliProcess:
    """A CLI run in its own session; output goes to files (no pipe can fill and block it)."""

    def __init__(self, args: list[str], target: Target, name: str) -> None:
        self.argv = [sys.executable, "-m", "orchestrator.cli", *args, *target.args()]
        target.out_dir.mkdir(parents=True, exist_ok=True)
        self.out_path = target.out_dir / f"{name}.out"
        self.err_path = target.out_dir / f"{name}.err"
        self._out = self.out_path.open("wb")
        self._err = self.err_path.open("wb")
        self.started = time.monotonic()
        self.popen = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=self._out,
                                      stderr=self._err, cwd=PROJECT_ROOT, env=_env(),
                                      start_new_session=True)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self) -> int | None:
        return self.popen.poll()

    def finish(self, deadline_s: float) -> CliRun:
        """Wait until the run ends or ``deadline_s`` after its start; a run still going then
        is a hang: its process group is stopped (SIGTERM, then SIGKILL)."""
        hung = False
        left = self.started + deadline_s - time.monotonic()
        try:
            self.popen.wait(timeout=max(0.0, left))
        except subprocess.TimeoutExpired:
            hung = True
            self._signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._signal(signal.SIGKILL)
                self.popen.wait()
        wall = time.monotonic() - self.started
        self._out.close()
        self._err.close()
        return CliRun(self.argv, None if hung else self.popen.returncode, wall,
                      self.out_path.read_text(errors="replace"),
                      self.err_path.read_text(errors="replace"), hung, self.started)

    def _signal(self, sig: int) -> None:
        try:
            os.killpg(self.popen.pid, sig)  # its own session: the group is this run alone
        except ProcessLookupError:
            pass


def run_cli(args: list[str], target: Target, name: str, deadline_s: float = 120.0) -> CliRun:
    return CliProcess(args, target, name).finish(deadline_s)


def start_stack(ns: str, data_dir: Path, port: int | None = None,
                timeout_s: float = 180.0) -> Stack:
    """A composed stack (router + five services) on its own loopback port and namespace."""
    endpoint = f"tcp/127.0.0.1:{port or free_port()}"
    stack = Stack(ns, endpoint, data_dir, mode="embedded")
    stack.start(wait=True, timeout=timeout_s)
    return stack


def whole(status: dict[str, Any]) -> bool:
    """Every process of the stack up and ready."""
    procs = status.get("processes", [])
    return bool(procs) and all(p["up"] and p["ready"] for p in procs)


def pids(stack: Stack) -> dict[str, int]:
    """name -> pid of every process of the stack that is up now."""
    return {p["name"]: int(p["pid"]) for p in stack.status()["processes"] if p.get("pid")}


def wait_whole(stack: Stack, timeout_s: float = 120.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if whole(stack.status()):
            return True
        time.sleep(0.05)
    return False
