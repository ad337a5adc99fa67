"""Start, supervise and stop the scaffold stack described by ``deploy/stack.toml``.

One supervisor owns the processes: it starts the router, then each service in dependency
order, waiting for each to be ready; restarts a crashed one with exponential backoff up to
a maximum; and stops them all (SIGTERM to each process group, SIGKILL after a grace
period). It runs attached (``up``), detached in its own session (``up --detach``), or
inside another program through :class:`Stack` (the CLI's embedded stack, the tests).

Everything about a running stack lives in its state directory ``<data_dir>/compose/<ns>/``:
``state.json`` (pids, up, ready, restarts), ``lock`` (held by the live supervisor, so a
dead one is never mistaken for a live one), and ``logs/<name>.log`` (each child's stdout
and stderr; ``compose.log`` holds the supervisor's own events). ``status``, ``logs`` and
``down`` work from that directory alone, so they need not be the process that ran ``up``.

Processes are only ever signalled by the pids and process groups compose started itself.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import fcntl
import json
import os
import re
import signal
import socket
import string
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from services.common.config import (
    DEFAULT_ENDPOINT,
    DEFAULT_NS,
    BusConfig,
    bus_config_from_args,
    data_dir_from_args,
)
from services.common.errors import ConfigError, ScaffoldError

DEFAULT_TOPOLOGY = Path(__file__).resolve().with_name("stack.toml")
PROJECT_ROOT = Path(__file__).resolve().parents[1]

READY_KINDS = ("tcp", "alive", "health", "log", "none")
RESTART_POLICIES = ("no", "on-failure", "always")
PLACEHOLDERS = ("python", "endpoint", "ns", "data_dir", "state_dir")
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]{0,63}$")


class ComposeError(ScaffoldError):
    """A stack could not be started, reached or stopped."""


class StartupError(ComposeError):
    """A process did not become ready (timeout, crash, or gave up restarting)."""


class StackRunning(ComposeError):
    """Another supervisor already owns this state directory."""


# ---------------------------------------------------------------------------------------
# Topology
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Restart:
    """When to restart a process that exited, and how long to wait first."""

    policy: str = "on-failure"
    backoff_s: float = 0.5
    backoff_max_s: float = 8.0
    max_restarts: int = 5
    reset_after_s: float = 30.0

    def __post_init__(self) -> None:
        if self.policy not in RESTART_POLICIES:
            raise ConfigError("restart.policy", f"{self.policy!r} not in {RESTART_POLICIES}")
        if not self.backoff_s > 0 or not self.backoff_max_s >= self.backoff_s:
            raise ConfigError("restart.backoff_s", "need 0 < backoff_s <= backoff_max_s")
        if self.max_restarts < 0:
            raise ConfigError("restart.max_restarts", "must be >= 0")
        if self.reset_after_s <= 0:
            raise ConfigError("restart.reset_after_s", "must be > 0")

    def delay(self, n: int) -> float:
        """Delay before the n-th consecutive restart (n >= 1): doubling, capped."""
        return min(self.backoff_max_s, self.backoff_s * 2.0 ** max(0, n - 1))

    def wants_restart(self, returncode: int) -> bool:
        if self.policy == "always":
            return True
        return self.policy == "on-failure" and returncode != 0


@dataclass(frozen=True)
class Ready:
    """How compose decides a process is ready; ``service`` defaults to the process name."""

    kind: str = "alive"
    timeout_s: float = 60.0
    service: str | None = None
    pattern: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in READY_KINDS:
            raise ConfigError("ready.kind", f"{self.kind!r} not in {READY_KINDS}")
        if not self.timeout_s > 0:
            raise ConfigError("ready.timeout_s", "must be > 0")
        if self.kind == "log":
            if not self.pattern:
                raise ConfigError("ready.pattern", "kind 'log' needs a pattern")
            try:
                re.compile(self.pattern)
            except re.error as exc:
                raise ConfigError("ready.pattern", str(exc)) from exc


@dataclass(frozen=True)
class ProcessSpec:
    """One process of the topology, with its command still holding placeholders."""

    name: str
    command: tuple[str, ...]
    depends_on: tuple[str, ...] = ()
    ready: Ready = field(default_factory=Ready)
    restart: Restart = field(default_factory=Restart)
    env: Mapping[str, str] = field(default_factory=dict)
    grace_s: float = 5.0
    cwd: str | None = None
    optional: bool = False  # started only when asked for by name (e.g. the recorder)

    def __post_init__(self) -> None:
        if not _NAME_RE.match(self.name) or self.name == "compose":
            raise ConfigError("process", f"bad process name {self.name!r}")
        if not self.command or not all(isinstance(c, str) for c in self.command):
            raise ConfigError(f"process.{self.name}.command", "must be a non-empty list of strings")
        if self.name in self.depends_on:
            raise ConfigError(f"process.{self.name}.depends_on", "cannot depend on itself")
        if self.grace_s <= 0:
            raise ConfigError(f"process.{self.name}.grace_s", "must be > 0")

    @property
    def ready_service(self) -> str:
        return self.ready.service or self.name


@dataclass(frozen=True)
class Topology:
    """Processes in a valid start order (dependencies first, file order otherwise)."""

    processes: tuple[ProcessSpec, ...]
    source: str = "<memory>"

    def __post_init__(self) -> None:
        names = [p.name for p in self.processes]
        if len(set(names)) != len(names):
            raise ConfigError("process", f"duplicate process names in {names}")
        known = set(names)
        seen: set[str] = set()
        for p in self.processes:
            for d in p.depends_on:
                if d not in known:
                    raise ConfigError(f"process.{p.name}.depends_on", f"unknown process {d!r}")
                if d not in seen:
                    raise ConfigError(
                        f"process.{p.name}.depends_on", f"{d!r} must start before {p.name!r}"
                    )
            seen.add(p.name)

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.processes]

    def get(self, name: str) -> ProcessSpec:
        for p in self.processes:
            if p.name == name:
                return p
        raise ConfigError("process", f"no process {name!r} (known: {self.names})")

    def levels(self) -> dict[str, int]:
        """Dependency depth: 0 for roots; stop order is deepest first."""
        depth: dict[str, int] = {}
        for p in self.processes:
            depth[p.name] = 1 + max((depth[d] for d in p.depends_on), default=-1)
        return depth

    def default(self, extra: Iterable[str] = ()) -> Topology:
        """The processes a plain start runs: every one not optional, plus ``extra``."""
        for n in extra:
            self.get(n)
        return self.subset([p.name for p in self.processes if not p.optional] + list(extra))

    def without(self, names: Iterable[str]) -> Topology:
        """The topology with ``names`` left out; a process that depended on one of them
        depends on what that one depended on (a replay runs perception with no sim)."""
        drop = set(names)
        for n in drop:
            self.get(n)
        deps = {p.name: p.depends_on for p in self.processes}

        def through(d: str) -> list[str]:
            return [x for dd in deps[d] for x in through(dd)] if d in drop else [d]

        kept = []
        for p in self.processes:
            if p.name in drop:
                continue
            new = tuple(dict.fromkeys(x for d in p.depends_on for x in through(d)))
            kept.append(dataclasses.replace(p, depends_on=new))
        return Topology(tuple(kept), self.source)

    def subset(self, names: Iterable[str]) -> Topology:
        """The named processes plus everything they depend on, in start order."""
        want: set[str] = set()
        todo = list(names)
        while todo:
            n = todo.pop()
            if n not in want:
                want.add(n)
                todo.extend(self.get(n).depends_on)
        return Topology(tuple(p for p in self.processes if p.name in want), self.source)


def _order(specs: list[ProcessSpec]) -> list[ProcessSpec]:
    """Topological order, stable with respect to file order; names a cycle if there is one."""
    by_name = {s.name: s for s in specs}
    for s in specs:
        for d in s.depends_on:
            if d not in by_name:
                raise ConfigError(f"process.{s.name}.depends_on", f"unknown process {d!r}")
    done: list[ProcessSpec] = []
    placed: set[str] = set()
    remaining = list(specs)
    while remaining:
        for s in remaining:
            if all(d in placed for d in s.depends_on):
                done.append(s)
                placed.add(s.name)
                remaining.remove(s)
                break
        else:
            raise ConfigError("depends_on", f"dependency cycle among {[s.name for s in remaining]}")
    return done


def _typed(where: str, value: Any, kinds: type | tuple[type, ...]) -> Any:
    if not isinstance(value, kinds) or isinstance(value, bool) and kinds is not bool:
        raise ConfigError(where, f"wrong type {type(value).__name__}")
    return value


def _build(cls: type, where: str, raw: Any, defaults: dict) -> Any:
    if not isinstance(raw, dict):
        raise ConfigError(where, "must be a table")
    known = set(cls.__dataclass_fields__)
    extra = set(raw) - known
    if extra:
        raise ConfigError(f"{where}.{sorted(extra)[0]}", f"unknown key (known: {sorted(known)})")
    try:
        return cls(**{**defaults, **raw})
    except ConfigError as exc:
        raise ConfigError(f"{where}.{exc.field.split('.')[-1]}", exc.message) from exc
    except TypeError as exc:
        raise ConfigError(where, str(exc)) from exc


def parse_topology(data: Mapping[str, Any], source: str = "<memory>") -> Topology:
    """Build a Topology from the TOML structure (``[defaults]`` and ``[process.<name>]``)."""
    extra = set(data) - {"defaults", "process"}
    if extra:
        raise ConfigError(sorted(extra)[0], "unknown top-level table (known: defaults, process)")
    d = dict(data.get("defaults", {}))
    d_restart = dict(_typed("defaults.restart", d.pop("restart", {}), dict))
    d_env = dict(_typed("defaults.env", d.pop("env", {}), dict))
    d_ready_timeout = float(_typed("defaults.ready_timeout_s", d.pop("ready_timeout_s", 60.0),
                                   (int, float)))
    d_grace = float(_typed("defaults.grace_s", d.pop("grace_s", 5.0), (int, float)))
    if d:
        raise ConfigError(f"defaults.{sorted(d)[0]}", "unknown key")
    procs = data.get("process")
    if not isinstance(procs, dict) or not procs:
        raise ConfigError("process", "the topology declares no [process.<name>] tables")
    specs = []
    for name, raw in procs.items():
        where = f"process.{name}"
        if not isinstance(raw, dict):
            raise ConfigError(where, "must be a table")
        raw = dict(raw)
        unknown = set(raw) - {"command", "depends_on", "ready", "restart", "env", "grace_s", "cwd",
                              "optional"}
        if unknown:
            raise ConfigError(f"{where}.{sorted(unknown)[0]}", "unknown key")
        command = _typed(f"{where}.command", raw.get("command"), list)
        depends = _typed(f"{where}.depends_on", raw.get("depends_on", []), list)
        env = {**d_env, **_typed(f"{where}.env", raw.get("env", {}), dict)}
        for k, v in env.items():
            _typed(f"{where}.env.{k}", v, str)
        specs.append(
            ProcessSpec(
                name=name,
                command=tuple(command),
                depends_on=tuple(str(x) for x in depends),
                ready=_build(Ready, f"{where}.ready", raw.get("ready", {}),
                             {"timeout_s": d_ready_timeout}),
                restart=_build(Restart, f"{where}.restart", raw.get("restart", {}), d_restart),
                env=env,
                grace_s=float(_typed(f"{where}.grace_s", raw.get("grace_s", d_grace),
                                     (int, float))),
                cwd=raw.get("cwd"),
                optional=bool(_typed(f"{where}.optional", raw.get("optional", False), bool)),
            )
        )
    return Topology(tuple(_order(specs)), source)


def load_topology(path: str | os.PathLike[str] = DEFAULT_TOPOLOGY) -> Topology:
    p = Path(path)
    try:
        with p.open("rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ConfigError("topology", f"no such file {p}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("topology", f"{p}: {exc}") from exc
    return parse_topology(data, str(p.resolve()))


# ---------------------------------------------------------------------------------------
# Small helpers
# ---------------------------------------------------------------------------------------


def state_dir_for(data_dir: str | os.PathLike[str], ns: str) -> Path:
    return Path(data_dir).resolve() / "compose" / ns


def endpoint_address(endpoint: str) -> tuple[str, int]:
    """``tcp/127.0.0.1:7448`` -> ("127.0.0.1", 7448)."""
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if proto != "tcp" or not host or not port.isdigit():
        raise ConfigError("endpoint", f"{endpoint!r} is not tcp/HOST:PORT")
    return host.strip("[]"), int(port)


def port_accepts(endpoint: str, timeout: float = 0.3) -> bool:
    """Whether something listens at the endpoint (a TCP connect succeeds)."""
    host, port = endpoint_address(endpoint)
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def render(template: str, subs: Mapping[str, str], where: str) -> str:
    """Fill ``{placeholder}``s; an unknown one is a ConfigError naming where it was."""
    for _lit, fname, spec, conv in string.Formatter().parse(template):
        if fname is not None and (fname not in subs or spec or conv):
            raise ConfigError(where, f"unknown placeholder {{{fname}}} (known: {sorted(subs)})")
    return template.format_map(subs)


def describe_exit(returncode: int) -> str:
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exited with code {returncode}"


def tail_lines(path: Path, n: int = 15) -> list[str]:
    try:
        with path.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 16384))
            data = fh.read()
    except OSError:
        return []
    return data.decode(errors="replace").splitlines()[-n:]


def pid_alive(pid: int | None) -> bool:
    if not pid:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie has exited; it only waits to be reaped
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[1].split()[0] != b"Z"
    except (OSError, IndexError):
        return True


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _signal_group(pgid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


def _make_preexec() -> Callable[[], None] | None:
    """Children get SIGTERM if the supervisor dies, so a killed supervisor leaves no orphans.

    PR_SET_PDEATHSIG fires when the *thread* that forked the child exits, which is why every
    child is started from the one supervisor thread. The libc function is bound here, before
    any fork, so the child runs nothing but the syscall.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    sigterm = int(signal.SIGTERM)

    def preexec() -> None:
        prctl(1, sigterm, 0, 0, 0)  # PR_SET_PDEATHSIG

    return preexec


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


# ---------------------------------------------------------------------------------------
# The supervisor
# ---------------------------------------------------------------------------------------


@dataclass
class _Proc:
    """Runtime record of one supervised process (touched only by the supervisor thread)."""

    spec: ProcessSpec
    argv: list[str]
    env: dict[str, str]
    log_path: Path
    popen: subprocess.Popen[bytes] | None = None
    pid: int | None = None
    status: str = "pending"  # pending running backoff failed exited stopped
    up: bool = False
    ready: bool = False
    restarts: int = 0
    streak: int = 0
    exit_code: int | None = None
    spawned_at: float = 0.0
    started_wall: float | None = None
    ready_at: float | None = None
    next_start: float = 0.0
    next_probe: float = 0.0
    log_offset: int = 0
    pids: list[int] = field(default_factory=list)

    def snapshot(self) -> dict[str, Any]:
        return {
            "name": self.spec.name,
            "pid": self.pid if self.up else None,
            "last_pid": self.pid,
            "up": self.up,
            "ready": self.ready,
            "restarts": self.restarts,
            "status": self.status,
            "exit_code": self.exit_code,
            "started_at": self.started_wall,
            "log": str(self.log_path),
        }


class _Aborted(Exception):
    """Startup interrupted by a stop request."""


class Stack:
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
    ) -> None:
        self.bus_cfg = BusConfig(endpoint=endpoint, ns=ns)
        self.ns = ns
        self.endpoint = endpoint
        self.data_dir = Path(data_dir).resolve()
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
        self._bus_retry = 0.0
        self._alive_cache: tuple[float, set[str]] = (0.0, set())
        self._preexec = _make_preexec()
        self._snap: dict[str, Any] = {}
        self._refresh_snapshot()

    def _make_proc(self, spec: ProcessSpec) -> _Proc:
        where = f"process.{spec.name}"
        argv = [render(c, self._subs, f"{where}.command") for c in spec.command]
        env = dict(os.environ)
        env.update({k: render(v, self._subs, f"{where}.env.{k}") for k, v in spec.env.items()})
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

    # ---- supervisor thread --------------------------------------------------------------
    def _main(self) -> None:
        try:
            self._prepare()
            for proc in self._procs.values():
                self._spawn(proc, time.monotonic())
                self._await_ready(proc)
            self._phase = "running"
            self._event(f"stack ready: {', '.join(self.topology.names)} (ns {self.ns})")
            self._publish()
            self._started.set()
            while not self._stop_evt.is_set():
                self._tick()
                self._stop_evt.wait(self.poll_s)
        except _Aborted:
            self._event("startup interrupted by a stop request")
        except BaseException as exc:  # noqa: BLE001 - reported to start() and state.json
            self._error = exc if isinstance(exc, ScaffoldError) else StartupError(
                f"supervisor failed: {type(exc).__name__}: {exc}"
            )
            self._phase = "failed"
            self._event(f"error: {self._error}")
        finally:
            try:
                self._shutdown()
            finally:
                self._close_bus()
                if self._phase != "failed":
                    self._phase = "stopped"
                self._publish()
                self._lock.release()
                self._started.set()
                self._done.set()

    def _rotate_logs(self) -> None:
        """Keep one previous run's logs as ``<name>.log.1``."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        for path in [p.log_path for p in self._procs.values()] + [self.log_dir / "compose.log"]:
            if path.exists():
                path.replace(path.with_suffix(".log.1"))

    def _prepare(self) -> None:
        self._event(f"supervisor pid {os.getpid()} ({self.mode}) ns {self.ns} "
                    f"endpoint {self.endpoint} topology {self.topology.source}")
        self._publish()
        if any(p.ready.kind == "tcp" for p in self.topology.processes) and port_accepts(
            self.endpoint
        ):
            raise StartupError(
                f"something already listens on {self.endpoint}: another stack? "
                "pick a free port with --endpoint tcp/127.0.0.1:PORT"
            )

    def _await_ready(self, proc: _Proc) -> None:
        while True:
            if self._stop_evt.is_set():
                raise _Aborted()
            self._tick()
            if proc.ready:
                return
            if proc.status in ("failed", "exited"):
                last = "\n    ".join(tail_lines(proc.log_path, 12))
                raise StartupError(
                    f"{proc.spec.name} {describe_exit(proc.exit_code or 0)} before it was ready "
                    f"(after {proc.restarts} restarts); last lines of {proc.log_path}:\n    {last}"
                )
            if proc.up and time.monotonic() - proc.spawned_at > proc.spec.ready.timeout_s:
                last = "\n    ".join(tail_lines(proc.log_path, 12))
                raise StartupError(
                    f"{proc.spec.name} (pid {proc.pid}) not ready after "
                    f"{proc.spec.ready.timeout_s:g} s ({self._ready_text(proc)}); "
                    f"last lines of {proc.log_path}:\n    {last}"
                )
            self._stop_evt.wait(self.poll_s)

    def _ready_text(self, proc: _Proc) -> str:
        r = proc.spec.ready
        return {
            "tcp": f"waiting for {self.endpoint} to accept",
            "alive": "waiting for liveliness token "
                     f"scaffold/{self.ns}/alive/{proc.spec.ready_service}",
            "health": f"waiting for {proc.spec.ready_service}/health to answer",
            "log": f"waiting for a log line matching {r.pattern!r}",
            "none": "ready when started",
        }[r.kind]

    def _tick(self) -> None:
        now = time.monotonic()
        changed = False
        for proc in self._procs.values():
            if proc.popen is not None:
                rc = proc.popen.poll()
                if rc is not None:
                    self._on_exit(proc, rc, now)
                    changed = True
            elif proc.status == "backoff" and now >= proc.next_start:
                self._spawn(proc, now)
                changed = True
        changed |= self._probe(now)
        if changed:
            self._publish()

    def _spawn(self, proc: _Proc, now: float) -> None:
        proc.log_path.parent.mkdir(parents=True, exist_ok=True)
        with proc.log_path.open("ab") as log:
            what = f"restart {proc.restarts}" if proc.restarts else "start"
            log.write(f"--- compose: {what} {time.strftime('%H:%M:%S')}: "
                      f"{' '.join(proc.argv)}\n".encode())
            log.flush()
            proc.log_offset = log.tell()
            try:
                proc.popen = subprocess.Popen(
                    proc.argv,
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    env=proc.env,
                    cwd=proc.spec.cwd or PROJECT_ROOT,
                    start_new_session=True,
                    preexec_fn=self._preexec,
                    close_fds=True,
                )
            except OSError as exc:
                proc.popen = None
                proc.status, proc.up, proc.exit_code = "failed", False, 127
                self._event(f"{proc.spec.name}: cannot start {proc.argv[0]}: {exc}")
                return
        with self._mutex:
            proc.pids.append(proc.popen.pid)
        proc.pid = proc.popen.pid
        proc.status, proc.up, proc.ready, proc.exit_code = "running", True, False, None
        proc.spawned_at, proc.started_wall, proc.ready_at = now, time.time(), None
        proc.next_probe = now
        self._event(f"{proc.spec.name}: started pid {proc.pid}")
        if proc.spec.ready.kind == "none":
            self._mark_ready(proc, now)

    def _on_exit(self, proc: _Proc, rc: int, now: float) -> None:
        pgid = proc.pid
        proc.popen, proc.up, proc.ready, proc.exit_code = None, False, False, rc
        if pgid and group_alive(pgid):  # the leader died; its group must not linger
            _signal_group(pgid, signal.SIGKILL)
        if self._stop_evt.is_set():
            proc.status = "stopped"
            return
        policy = proc.spec.restart
        if proc.ready_at is not None and now - proc.ready_at >= policy.reset_after_s:
            proc.streak = 0
        if policy.wants_restart(rc) and proc.streak < policy.max_restarts:
            proc.streak += 1
            proc.restarts += 1
            delay = policy.delay(proc.streak)
            proc.status, proc.next_start = "backoff", now + delay
            self._event(f"{proc.spec.name}: pid {proc.pid} {describe_exit(rc)}; "
                        f"restart {proc.restarts} in {delay:g} s")
        else:
            proc.status = "exited" if rc == 0 else "failed"
            why = "" if not policy.wants_restart(rc) else \
                f" (gave up after {policy.max_restarts} restarts)"
            self._event(f"{proc.spec.name}: pid {proc.pid} {describe_exit(rc)}{why}")

    def _mark_ready(self, proc: _Proc, now: float) -> None:
        proc.ready, proc.ready_at = True, now
        self._event(f"{proc.spec.name}: ready after {now - proc.spawned_at:.2f} s")

    def _probe(self, now: float) -> bool:
        changed = False
        for proc in self._procs.values():
            if not proc.up or proc.spec.ready.kind == "none" or now < proc.next_probe:
                continue
            ok = self._check(proc, now)
            proc.next_probe = now + (self.probe_interval_s if proc.ready else 0.1)
            if ok and not proc.ready:
                self._mark_ready(proc, now)
                changed = True
            elif not ok and proc.ready:
                proc.ready = False
                self._event(f"{proc.spec.name}: no longer ready ({self._ready_text(proc)})")
                changed = True
        return changed

    def _check(self, proc: _Proc, now: float) -> bool:
        kind = proc.spec.ready.kind
        if kind == "tcp":
            return port_accepts(self.endpoint, timeout=0.2)
        if kind == "log":
            try:
                with proc.log_path.open("rb") as fh:
                    fh.seek(proc.log_offset)
                    text = fh.read().decode(errors="replace")
            except OSError:
                return False
            return re.search(proc.spec.ready.pattern or "", text, re.MULTILINE) is not None
        bus = self._get_bus(now)
        if bus is None:
            return False
        if kind == "alive":
            stamp, names = self._alive_cache
            if now - stamp > 0.05:
                try:
                    names = bus.alive(timeout=1.0)
                except Exception:  # noqa: BLE001 - a probe failure only means "not ready yet"
                    names = set()
                self._alive_cache = (now, names)
            return proc.spec.ready_service in names
        try:  # health
            reply = bus.request(proc.spec.ready_service, "health", timeout=1.0)
        except ScaffoldError:
            return False
        return isinstance(reply, dict) and bool(reply.get("ok"))

    def _get_bus(self, now: float) -> Any:
        """The supervisor's own client session, opened once a router accepts."""
        if self._bus is not None:
            return self._bus
        if now < self._bus_retry or not port_accepts(self.endpoint, timeout=0.2):
            return None
        from services.common.bus import Bus  # zenoh only where a probe needs it

        try:
            self._bus = Bus(self.bus_cfg, connect_timeout=2.0)
        except ScaffoldError as exc:
            self._bus_retry = now + 1.0
            self._event(f"cannot open a probe session yet: {exc}")
            return None
        return self._bus

    def _close_bus(self) -> None:
        if self._bus is not None:
            with contextlib.suppress(Exception):
                self._bus.close()
            self._bus = None

    def _shutdown(self) -> None:
        """Stop deepest dependents first, each level in parallel: SIGTERM, grace, SIGKILL."""
        self._phase = "stopping" if self._phase != "failed" else "failed"
        for proc in self._procs.values():
            if proc.status in ("backoff", "pending"):
                proc.status = "stopped"
        by_level: dict[int, list[_Proc]] = {}
        for proc in self._procs.values():
            by_level.setdefault(self._levels[proc.spec.name], []).append(proc)
        for level in sorted(by_level, reverse=True):
            group = [p for p in by_level[level] if p.popen is not None]
            if not group:
                continue
            if level == 0:  # the router goes last: close the probe session first
                self._close_bus()
            for p in group:
                _signal_group(p.pid or 0, signal.SIGTERM)
            deadline = time.monotonic() + max(p.spec.grace_s for p in group)
            while time.monotonic() < deadline and any(
                p.popen.poll() is None or group_alive(p.pid or 0) for p in group if p.popen
            ):
                time.sleep(0.02)
            for p in group:
                assert p.popen is not None
                if p.popen.poll() is None or group_alive(p.pid or 0):
                    self._event(f"{p.spec.name}: still running after {p.spec.grace_s:g} s, "
                                "SIGKILL")
                    _signal_group(p.pid or 0, signal.SIGKILL)
                rc = p.popen.wait()
                p.popen, p.up, p.ready, p.exit_code, p.status = None, False, False, rc, "stopped"
                self._event(f"{p.spec.name}: stopped ({describe_exit(rc)})")
            self._publish()

    # ---- state --------------------------------------------------------------------------
    def _event(self, msg: str) -> None:
        line = f"{time.strftime('%H:%M:%S')} {msg}"
        try:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            with (self.log_dir / "compose.log").open("a") as fh:
                fh.write(line + "\n")
        except OSError:
            pass
        if self._on_event is not None:
            self._on_event(msg)

    def _refresh_snapshot(self) -> None:
        snap = {
            "ns": self.ns,
            "endpoint": self.endpoint,
            "data_dir": str(self.data_dir),
            "state_dir": str(self.state_dir),
            "topology": self.topology.source,
            "phase": self._phase,
            "error": str(self._error) if self._error else None,
            "supervisor": {"pid": os.getpid(), "mode": self.mode},
            "updated_at": time.time(),
            "processes": [p.snapshot() for p in self._procs.values()],
        }
        with self._mutex:
            self._snap = snap

    def _publish(self) -> None:
        self._refresh_snapshot()
        try:
            self.state_dir.mkdir(parents=True, exist_ok=True)
            tmp = self.state_dir / f"state.json.{os.getpid()}.tmp"
            tmp.write_text(json.dumps(self._snap, indent=1))
            tmp.replace(self.state_dir / "state.json")
        except OSError as exc:
            self._event(f"cannot write state: {exc}")


# ---------------------------------------------------------------------------------------
# Working on a stack from outside: status, down, logs, detach
# ---------------------------------------------------------------------------------------


def read_state(data_dir: str | os.PathLike[str], ns: str) -> dict[str, Any] | None:
    """The last state a supervisor wrote, with ``running`` (its lock is held) added."""
    sdir = state_dir_for(data_dir, ns)
    try:
        state = json.loads((sdir / "state.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    running = _Lock.held(sdir / "lock")
    state["running"] = running
    if not running:  # a dead supervisor's children are not "up", whatever it last wrote
        for p in state.get("processes", []):
            p["up"] = p["up"] and pid_alive(p.get("pid"))
            p["ready"] = False
    return state


def format_status(state: dict[str, Any] | None, ns: str = "", state_dir: str = "") -> str:
    if state is None:
        return f"no stack has run for ns {ns!r} (no state in {state_dir})"
    sup = state.get("supervisor", {})
    head = (f"ns {state['ns']}  endpoint {state['endpoint']}  phase {state['phase']}  "
            f"supervisor pid {sup.get('pid')} ({sup.get('mode')}"
            f"{', running' if state.get('running') else ', not running'})")
    rows = [f"{'NAME':<14} {'PID':>7}  {'UP':<4} {'READY':<6} {'RESTARTS':>8}  STATUS"]
    for p in state.get("processes", []):
        rows.append(
            f"{p['name']:<14} {p['pid'] or '-':>7}  {'yes' if p['up'] else 'no':<4} "
            f"{'yes' if p['ready'] else 'no':<6} {p['restarts']:>8}  {p['status']}"
            + (f" ({describe_exit(p['exit_code'])})" if p.get("exit_code") is not None else "")
        )
    out = head + "\n" + "\n".join(rows)
    if state.get("error"):
        out += f"\nerror: {state['error']}"
    return out


def down(data_dir: str | os.PathLike[str], ns: str, timeout: float = 60.0) -> str:
    """Signal the supervisor of ``ns`` and wait for it; returns what was done."""
    sdir = state_dir_for(data_dir, ns)
    state = read_state(data_dir, ns)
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
) -> dict[str, Any]:
    """Start a supervisor daemon in its own session; return its state once all are ready."""
    topo = load_topology(topology)
    sdir = state_dir_for(data_dir, ns)
    if _Lock.held(sdir / "lock"):
        raise StackRunning(f"a stack for ns {ns!r} is already running (scaffold status)")
    sdir.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, str(Path(__file__).resolve()), "supervise", "--ns", ns,
           "--endpoint", endpoint, "--data-dir", str(Path(data_dir).resolve()),
           "--topology", str(Path(topology).resolve())]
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


def _install_stop_signals(stack: Stack) -> None:
    def on_signal(_signo: int, _frame: Any) -> None:
        stack.request_stop()

    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, on_signal)


def run_attached(stack: Stack, out: TextIO = sys.stdout) -> int:
    """``up`` in the foreground: print every child's output as ``name | line`` until a signal."""
    files = [("compose", stack.log_dir / "compose.log")] + [
        (n, stack.log_dir / f"{n}.log") for n in stack.topology.names
    ]
    follower = LogFollower(files, out, from_start=True)
    stop_follow = threading.Event()
    printer = threading.Thread(target=follower.run, args=(stop_follow,), daemon=True)
    _install_stop_signals(stack)
    stack.start(wait=False)
    printer.start()
    try:
        while not stack.wait(0.2):
            pass
    finally:
        stop_follow.set()
        printer.join(2.0)
    return 1 if stack.error is not None else 0


def run_supervisor(stack: Stack) -> int:
    """The body of the detached daemon: supervise until SIGTERM."""
    _install_stop_signals(stack)
    stack.start(wait=False)
    while not stack.wait(0.5):
        pass
    return 1 if stack.error is not None else 0


# ---------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------


def forward_config(args: argparse.Namespace) -> None:
    """A ``--config`` file and ``--set SECTION.FIELD=VALUE`` reach every child the way
    services read them: SCAFFOLD_CONFIG and SCAFFOLD_<SECTION>_<FIELD> (checked here
    against the service's config dataclass, so a typo fails before anything starts)."""
    path = getattr(args, "config", None)
    if path:
        if not Path(path).is_file():
            raise ConfigError("--config", f"no such file {path}")
        os.environ["SCAFFOLD_CONFIG"] = str(Path(path).resolve())
    for name, value in scoped_overrides(getattr(args, "set", None) or []).items():
        os.environ[name] = value


def scoped_overrides(items: Sequence[str]) -> dict[str, str]:
    """``["sim.range_noise_m=0.02", ...]`` -> {SCAFFOLD_SIM_RANGE_NOISE_M: "0.02", ...}."""
    from services.common.config import normalise_key, service_override

    out: dict[str, str] = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or "." not in key:
            raise ConfigError(f"--set {item}", "want SECTION.FIELD=VALUE, e.g. "
                              "sim.range_noise_m=0.02 (a service's config field)")
        name, v = service_override(normalise_key(key), value.strip())
        out[name] = v
    return out


def add_stack_args(parser: argparse.ArgumentParser, *, topology: bool = True) -> None:
    parser.add_argument("--endpoint", help=f"router endpoint (env SCAFFOLD_ENDPOINT, default "
                                           f"{DEFAULT_ENDPOINT})")
    parser.add_argument("--ns", help=f"namespace (env SCAFFOLD_NS, default {DEFAULT_NS})")
    parser.add_argument("--data-dir", help="data directory (env SCAFFOLD_DATA_DIR, default "
                                           "./.scaffold); compose state in <data-dir>/compose/<ns>")
    parser.add_argument("--config", help="TOML config file for the services (env SCAFFOLD_CONFIG)")
    if topology:
        parser.add_argument("--topology", default=str(DEFAULT_TOPOLOGY),
                            help="topology TOML (default deploy/stack.toml)")


def build_parser(prog: str = "compose") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("up", help="start the stack (attached unless --detach)")
    p.add_argument("--detach", "-d", action="store_true", help="run a supervisor daemon")
    p.add_argument("--only", action="append", metavar="NAME",
                   help="start only these processes and their dependencies (repeatable)")
    add_stack_args(p)
    p = sub.add_parser("down", help="stop a detached (or attached) stack")
    p.add_argument("--timeout", type=float, default=60.0)
    add_stack_args(p)
    p = sub.add_parser("status", help="per process: pid, up, ready, restarts")
    p.add_argument("--json", action="store_true")
    add_stack_args(p)
    p = sub.add_parser("logs", help="the processes' output as 'name | line'")
    p.add_argument("name", nargs="?", help="one process (default all, plus compose)")
    p.add_argument("--follow", "-f", action="store_true")
    add_stack_args(p)
    p = sub.add_parser("supervise", help=argparse.SUPPRESS)
    add_stack_args(p)
    return parser


def main(argv: list[str] | None = None, prog: str = "compose") -> int:
    args = build_parser(prog).parse_args(argv)
    return run_command(args)


def run_command(args: argparse.Namespace, out: TextIO | None = None) -> int:
    """Run a parsed compose command (shared with the ``scaffold`` CLI)."""
    out = out or sys.stdout
    try:
        cfg = bus_config_from_args(args)
        data_dir = data_dir_from_args(args)
        topology = getattr(args, "topology", None) or str(DEFAULT_TOPOLOGY)
        cmd = args.command
        forward_config(args)
        if cmd == "up" and args.detach:
            if getattr(args, "only", None):
                raise ConfigError("--only", "not supported with --detach")
            state = start_detached(cfg.ns, cfg.endpoint, data_dir, topology)
            out.write(format_status(state) + "\n")
            return 0
        if cmd in ("up", "supervise"):
            stack = Stack(cfg.ns, cfg.endpoint, data_dir, topology=topology,
                          services=getattr(args, "only", None),
                          mode="attached" if cmd == "up" else "detached")
            return run_attached(stack, out) if cmd == "up" else run_supervisor(stack)
        if cmd == "down":
            out.write(down(data_dir, cfg.ns, args.timeout) + "\n")
            return 0
        if cmd == "status":
            state = read_state(data_dir, cfg.ns)
            if args.json:
                out.write(json.dumps(state if state is not None else
                                     {"ns": cfg.ns, "running": False, "processes": []},
                                     indent=2) + "\n")
            else:
                out.write(format_status(state, cfg.ns, str(state_dir_for(data_dir, cfg.ns)))
                          + "\n")
            return 0 if state is not None and state["running"] else 1
        if cmd == "logs":
            files = log_files(data_dir, cfg.ns, load_topology(topology), args.name)
            follower = LogFollower(files, out, from_start=True)
            if not args.follow:
                follower.poll()
                return 0
            stop = threading.Event()
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: stop.set())
            follower.run(stop)
            return 0
    except ScaffoldError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    raise AssertionError(f"unhandled command {args.command}")


__all__ = [
    "ComposeError", "StartupError", "StackRunning", "Restart", "Ready", "ProcessSpec",
    "Topology", "parse_topology", "load_topology", "Stack", "read_state", "format_status",
    "down", "start_detached", "LogFollower", "log_files", "state_dir_for", "port_accepts",
    "endpoint_address", "main", "run_command", "build_parser",
]

if __name__ == "__main__":
    sys.exit(main())
