"""The topology: which processes a stack runs, how each is ready, when it is restarted.

Parsed from ``deploy/stack.toml`` (``[defaults]`` and ``[process.<name>]``) into frozen
dataclasses, checked as they are built, so a bad file fails before anything starts.
"""

from __future__ import annotations

import dataclasses
import os
import re
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.common.errors import ConfigError

DEFAULT_TOPOLOGY = Path(__file__).resolve().parent.with_name("stack.toml")

READY_KINDS = ("tcp", "alive", "health", "log", "none")
RESTART_POLICIES = ("no", "on-failure", "always")
PLACEHOLDERS = ("python", "endpoint", "ns", "data_dir", "state_dir")
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]{0,63}$")


# ---------------------------------------------------------------------------------------
# Topology
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Restart:
    """When to restart a process that exited or hung, and how long to wait first.

    The watchdog (bus services only: ready kind "alive" or "health") queries
    ``<service>/health`` every ``health_period_s``, each query allowed ``health_timeout_s``;
    after ``health_failures`` consecutive failed probes (no reply, an error, or ``ok:
    false``) the process is hung: its group is SIGKILLed (a stopped process cannot handle
    SIGTERM) and it is restarted as if it had crashed. Probes overlap, so the defaults
    find a SIGSTOPped service 2-2.5 s after it stopped. 0 failures turns the watchdog off.
    """

    policy: str = "on-failure"
    backoff_s: float = 0.5
    backoff_max_s: float = 8.0
    max_restarts: int = 5
    reset_after_s: float = 30.0
    health_failures: int = 3
    health_period_s: float = 0.5
    health_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        if self.policy not in RESTART_POLICIES:
            raise ConfigError("restart.policy", f"{self.policy!r} not in {RESTART_POLICIES}")
        if not self.backoff_s > 0 or not self.backoff_max_s >= self.backoff_s:
            raise ConfigError("restart.backoff_s", "need 0 < backoff_s <= backoff_max_s")
        if self.max_restarts < 0:
            raise ConfigError("restart.max_restarts", "must be >= 0")
        if self.reset_after_s <= 0:
            raise ConfigError("restart.reset_after_s", "must be > 0")
        if self.health_failures < 0:
            raise ConfigError("restart.health_failures", "must be >= 0 (0: no watchdog)")
        if not self.health_period_s > 0:
            raise ConfigError("restart.health_period_s", "must be > 0")
        if not self.health_timeout_s > 0:
            raise ConfigError("restart.health_timeout_s", "must be > 0")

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
