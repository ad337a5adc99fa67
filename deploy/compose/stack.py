"""The stack a program holds: the supervisor and its processes, started and stopped.

It runs attached (``up``), detached in its own session (``up --detach``), or inside another
program through :class:`Stack` (the CLI's embedded stack, the tests); all three are a Stack.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from deploy.compose.process import ComposeError, StackRunning, StartupError, render
from deploy.compose.state import _Lock, state_dir_for
from deploy.compose.supervisor import _Proc, _Supervisor
from deploy.compose.topology import DEFAULT_TOPOLOGY, ProcessSpec, Topology, load_topology
from services.common.auth import ensure_credentials
from services.common.config import (
    DEFAULT_ENDPOINT,
    DEFAULT_NS,
    BusConfig,
)


def _previous_state(state_dir: Path) -> dict[str, Any] | None:
    """What the last supervisor of this state directory wrote (read under the lock, so that
    supervisor is gone): the processes it may have left running."""
    try:
        return json.loads((state_dir / "state.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None


class Stack(_Supervisor):
    """A supervised stack; a context manager that stops everything on exit.

    >>> with Stack("t1", "tcp/127.0.0.1:7601", tmp).start() as stack:
    ...     stack.status()["processes"]

    ``services`` limits the stack to those processes and what they depend on; without it
    the stack is every process not marked optional, plus ``extra`` (e.g. ``["recorder"]``).
    ``on_event`` receives the supervisor's event lines (they also go to ``compose.log``).
    """

    def __init__(
        self,
        ns: str = DEFAULT_NS,
        endpoint: str = DEFAULT_ENDPOINT,
        data_dir: str | os.PathLike[str] = ".scaffold",
        *,
        topology: Topology | str | os.PathLike[str] | None = None,
        services: Iterable[str] | None = None,
        extra: Iterable[str] = (),
        on_event: Callable[[str], None] | None = None,
        mode: str = "embedded",
        poll_s: float = 0.05,
        probe_interval_s: float = 1.0,
        peers: Iterable[str] = (),
        allow_remote: bool = False,
    ) -> None:
        self.ns = ns
        self.endpoint = endpoint
        self.data_dir = Path(data_dir).resolve()
        # every process of the stack logs in with these; the router refuses a session without
        self.credentials = ensure_credentials(self.data_dir)
        self.peers = tuple(peers)
        self.bus_cfg = BusConfig(endpoint=endpoint, ns=ns, credentials=str(self.credentials),
                                 peers=self.peers, allow_remote=allow_remote)
        # a child reads its login from the data dir; the router also its peers (other hosts)
        self._bus_env = {"SCAFFOLD_PEERS": ",".join(self.peers)} if self.peers else {}
        if allow_remote:
            self._bus_env["SCAFFOLD_ALLOW_REMOTE"] = "1"
        self.state_dir = state_dir_for(self.data_dir, ns)
        self.log_dir = self.state_dir / "logs"
        if isinstance(topology, Topology):
            topo = topology
        else:
            topo = load_topology(topology if topology is not None else DEFAULT_TOPOLOGY)
        self.topology = (topo.subset([*services, *extra]) if services is not None
                         else topo.default(extra))
        self.mode = mode
        self.poll_s = poll_s
        self.probe_interval_s = probe_interval_s
        self._on_event = on_event
        self._subs = {
            "python": sys.executable,
            "endpoint": endpoint,
            "ns": ns,
            "data_dir": str(self.data_dir),
            "state_dir": str(self.state_dir),
        }
        self._procs = {p.name: self._make_proc(p) for p in self.topology.processes}
        self._levels = self.topology.levels()
        self._lock = _Lock(self.state_dir / "lock")
        self._mutex = threading.Lock()
        self._stop_evt = threading.Event()
        self._started = threading.Event()
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._phase = "new"
        self._bus: Any = None
        self._pool: Any = None  # the watchdog's health-probe threads, made on first use
        self._bus_retry = 0.0
        self._alive_cache: tuple[float, set[str]] = (0.0, set())
        # an embedded stack dies with its program; up's and the daemon's children outlive a
        # killed supervisor, and the next one adopts them (supervisor.py, _adopt)
        self._die_with_parent = mode == "embedded"
        self._previous: dict[str, Any] | None = None
        self._snap: dict[str, Any] = {}
        self._refresh_snapshot()

    def _make_proc(self, spec: ProcessSpec) -> _Proc:
        where = f"process.{spec.name}"
        argv = [render(c, self._subs, f"{where}.command") for c in spec.command]
        env = dict(os.environ)
        env.update({k: render(v, self._subs, f"{where}.env.{k}") for k, v in spec.env.items()})
        env.update(self._bus_env)
        return _Proc(spec, argv, env, self.log_dir / f"{spec.name}.log")

    # ---- public API ---------------------------------------------------------------------
    def __enter__(self) -> Stack:
        if self._thread is None:
            self.start(wait=True)
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    def start(self, wait: bool = True, timeout: float | None = None) -> Stack:
        """Start the supervisor thread; with ``wait``, return once every process is ready."""
        if self._thread is not None:
            raise ComposeError("this Stack was already started")
        if not self._lock.acquire():
            raise StackRunning(
                f"a stack for ns {self.ns!r} is already running under {self.state_dir} "
                "(scaffold status / scaffold down)"
            )
        self._phase = "starting"
        self._previous = _previous_state(self.state_dir)
        self._rotate_logs()
        self._thread = threading.Thread(target=self._main, name=f"compose-{self.ns}", daemon=True)
        self._thread.start()
        if wait:
            self.wait_started(timeout)
        return self

    def wait_started(self, timeout: float | None = None) -> None:
        """Block until startup finished; re-raise its error (after everything was stopped)."""
        if timeout is None:
            timeout = sum(p.ready.timeout_s for p in self.topology.processes) + 30.0
        if not self._started.wait(timeout):
            self.stop()
            raise StartupError(f"stack not ready after {timeout:.0f} s")
        if self._error is not None:
            self._done.wait()
            raise self._error

    def wait_ready(self, names: Iterable[str] | None = None, timeout: float = 60.0) -> None:
        """Block until the named processes (default all) are ready again, e.g. after a restart."""
        want = list(names) if names is not None else self.topology.names
        deadline = time.monotonic() + timeout
        while True:
            procs = self.status()["processes"]
            ready = {p["name"] for p in procs if p["ready"]}
            missing = [n for n in want if n not in ready]
            if not missing:
                return
            failed = [p["name"] for p in procs if p["name"] in missing and p["status"] == "failed"]
            if failed or self._done.is_set():
                raise StartupError(f"gave up on {failed or missing}; see {self.log_dir}")
            if time.monotonic() >= deadline:
                raise StartupError(f"not ready after {timeout:g} s: {missing}")
            time.sleep(0.05)

    def request_stop(self) -> None:
        """Ask the supervisor to stop (safe from a signal handler)."""
        self._stop_evt.set()

    def stop(self, timeout: float | None = None) -> None:
        """Stop every process (SIGTERM to its group, SIGKILL after the grace period)."""
        self._stop_evt.set()
        if self._thread is None:
            return
        if timeout is None:
            timeout = sum(p.grace_s for p in self.topology.processes) + 10.0
        self._done.wait(timeout)
        self._thread.join(1.0)

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the supervisor has stopped (True) or timeout (False)."""
        return self._done.wait(timeout)

    @property
    def running(self) -> bool:
        return self._thread is not None and not self._done.is_set()

    @property
    def error(self) -> BaseException | None:
        return self._error

    def status(self) -> dict[str, Any]:
        """The same map as ``state.json``: ns, endpoint, phase, supervisor, processes."""
        with self._mutex:
            snap = json.loads(json.dumps(self._snap))
        snap["running"] = self.running
        return snap

    def process(self, name: str) -> dict[str, Any]:
        for p in self.status()["processes"]:
            if p["name"] == name:
                return p
        raise KeyError(name)

    def pid(self, name: str) -> int | None:
        return self.process(name)["pid"]

    @property
    def all_pids(self) -> list[int]:
        """Every pid this stack ever started (for checking nothing outlived it)."""
        with self._mutex:
            return [pid for p in self._procs.values() for pid in p.pids]
