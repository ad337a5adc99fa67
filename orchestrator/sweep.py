"""``scaffold sweep``: the same stages over many seeds (and settings), each trial a whole stack.

Why: one run of a stage is one draw. The caregiver's seeded variability, perception noise and
the physics make every run's learner different (the README's "the spread between runs is the
honest error bar"), so a figure is a finding only with its interval over seeds. Each trial is
a whole isolated stack (its own namespace, loopback port and data directory) driven through
the very CLI a person types, so nothing learned leaks between trials and a trial's result
means what ``scaffold run`` would have printed. Dask distributed runs the trials because one
trial is minutes of CPU over six processes: the same sweep runs on this machine's
LocalCluster or on a scheduler with more workers, and ``as_completed`` reports progress and
failures as they happen. Everything a trial leaves is on disk, so a sweep cut short resumes
where it stopped, and a failed trial is recorded (error, exit code, log) rather than lost:
dropping failures would bias every rate. Intervals come from orchestrator/stats.py so the
sweep and the docs state the same interval for the same numbers.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import difflib
import fcntl
import hashlib
import importlib
import importlib.util
import io
import itertools
import json
import math
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from services.common import config as cfgmod
from services.common.errors import ConfigError, ScaffoldError

PROJECT_ROOT = Path(__file__).resolve().parents[1]
SECTIONS = cfgmod.SECTIONS  # each service's config section and dataclass
# stage options the sweep sets itself for every trial
RESERVED = frozenset({"seed", "seeds", "json", "no_launch", "ns", "endpoint", "data_dir",
                      "runs_dir", "set", "config", "topology", "no_report"})
# stages that evaluate one generated demonstration per seed: a trial evaluates its own seed's
SEEDED_DEMOS = frozenset({"imitation-eval"})
# SCAFFOLD_* variables that name one stack; each trial has its own
BUS_ENV = frozenset({"SCAFFOLD_ENDPOINT", "SCAFFOLD_NS", "SCAFFOLD_DATA_DIR", "SCAFFOLD_CONFIG"})
MAX_TRIALS = 10_000
PORT_ATTEMPTS = 4
STAGE_KILL_GRACE_S = 15.0
RESULT = "result.json"
_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


class SweepUsageError(ScaffoldError):
    """A bad command line (seeds, stages, --set, --grid): exit 2."""


class StackStartError(ScaffoldError):
    """A trial's stack did not come up."""


# ---------------------------------------------------------------------------------------
# Parsing the command line
# ---------------------------------------------------------------------------------------

_SEED_RE = re.compile(r"^\s*(\d+)\s*(?:-\s*(\d+)\s*)?$")


def parse_seeds(text: str) -> list[int]:
    """``100-109``, ``100,105,107``, ``100-102,200`` -> the seeds in order (no repeats)."""
    if not text or not text.strip():
        raise SweepUsageError("--seeds: empty (want e.g. 100-109 or 100,105,107)")
    seeds: list[int] = []
    seen: set[int] = set()
    for part in text.split(","):
        m = _SEED_RE.match(part)
        if not m:
            raise SweepUsageError(f"--seeds: {part.strip()!r} is not a seed or a range A-B "
                                  "(e.g. 100-109,200)")
        a = int(m.group(1))
        b = int(m.group(2)) if m.group(2) is not None else a
        if b < a:
            raise SweepUsageError(f"--seeds: range {a}-{b} runs backwards")
        if b >= 2**32:
            raise SweepUsageError(f"--seeds: {b} is not below 2**32")
        if len(seeds) + b - a + 1 > MAX_TRIALS:
            raise SweepUsageError(f"--seeds: more than {MAX_TRIALS} seeds")
        for s in range(a, b + 1):
            if s in seen:
                raise SweepUsageError(f"--seeds: seed {s} given twice")
            seen.add(s)
            seeds.append(s)
    return seeds


def format_seeds(seeds: Sequence[int]) -> str:
    """The inverse of parse_seeds: consecutive runs as ranges."""
    out: list[str] = []
    for _k, grp in itertools.groupby(enumerate(seeds), key=lambda p: p[1] - p[0]):
        run = [s for _i, s in grp]
        out.append(str(run[0]) if len(run) == 1 else f"{run[0]}-{run[-1]}")
    return ",".join(out)


# each stage's ``scaffold run STAGE`` parser: what a stage option must satisfy (the command
# line gives them, orchestrator/cli/sweep.py; this module imports no CLI)
StageParsers = Mapping[str, argparse.ArgumentParser]


def parse_stages(text: str, known: Sequence[str]) -> tuple[str, ...]:
    """``guided-grasp,autonomous-grasp`` -> the stages of one trial, in order."""
    known = tuple(known)
    stages = tuple(s.strip() for s in (text or "").split(",") if s.strip())
    if not stages:
        raise SweepUsageError(f"STAGES: empty (one or more of {', '.join(known)})")
    for s in stages:
        if s not in known:
            near = difflib.get_close_matches(s, known, n=1)
            raise SweepUsageError(f"STAGES: unknown stage {s!r}"
                                  + (f" (did you mean {near[0]}?)" if near else "")
                                  + f"; known: {', '.join(known)}")
    dup = [s for s in stages if stages.count(s) > 1]
    if dup:
        raise SweepUsageError(f"STAGES: {dup[0]} given twice (each stage's JSON is "
                              "<stage>.json in the trial)")
    return stages


normalise_key = cfgmod.normalise_key


def parse_assignment(item: str, what: str = "--set") -> tuple[str, str]:
    if "=" not in item:
        raise SweepUsageError(f"{what} {item!r}: want KEY=VALUE")
    key, value = item.split("=", 1)
    key = normalise_key(key)
    if not key or key.startswith(".") or key.endswith("."):
        raise SweepUsageError(f"{what} {item!r}: empty key")
    return key, value.strip()


def parse_grid_item(item: str) -> tuple[str, list[str]]:
    """``orientations=3,6`` -> ("orientations", ["3", "6"]); values holding commas: ``a|b``."""
    key, raw = parse_assignment(item, "--grid")
    sep = "|" if "|" in raw else ","
    values = [v.strip() for v in raw.split(sep)]
    if not raw or any(v == "" for v in values):
        raise SweepUsageError(f"--grid {item!r}: an empty value")
    if len(set(values)) != len(values):
        raise SweepUsageError(f"--grid {item!r}: a value given twice")
    return key, values


config_class = cfgmod.config_class
env_name = cfgmod.env_name


def service_env(key: str, value: str) -> tuple[str, str]:
    """Check ``section.field=value`` against the service's config dataclass; its env var."""
    try:
        return cfgmod.service_override(key, value)
    except ConfigError as exc:
        raise SweepUsageError(str(exc)) from exc


def _option(parser: argparse.ArgumentParser, opt: str) -> argparse.Action | None:
    return next((a for a in parser._actions if opt in a.option_strings), None)


def parse_bool(text: str) -> bool | None:
    t = str(text).strip().lower()
    return True if t in _TRUE else False if t in _FALSE else None


def stage_flags(key: str, value: str, parsers: StageParsers) -> list[str]:
    """``orientations=3`` -> ``--orientations=3``; a flag: true gives it, false omits it.
    Some stage of ``parsers`` (the trial's) must have the option."""
    opt = "--" + key.replace("_", "-")
    action = next((a for p in parsers.values() if (a := _option(p, opt)) is not None), None)
    if action is None:
        raise SweepUsageError(f"--set {key}: `scaffold run {'|'.join(parsers)}` has no option "
                              f"{opt} (a service config field is SECTION.FIELD, e.g. "
                              "sim.range_noise_m)")
    if key in RESERVED or action.dest in RESERVED:
        raise SweepUsageError(f"--set {key}: the sweep sets {opt} itself for every trial")
    if action.nargs == 0:  # store_true and friends: true gives the flag, false omits it
        b = parse_bool(value)
        if b is None:
            raise SweepUsageError(f"--set {key}={value}: {opt} is a flag; give true or false")
        return [opt] if b else []
    return [f"{opt}={value}"]


def check_stage_argv(stage: str, flags: Sequence[str], parser: argparse.ArgumentParser
                     ) -> None:
    """Parse ``scaffold run STAGE --seed 0 FLAGS`` with the real parser: bad values fail here."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            parser.parse_args(["--seed", "0", *flags])
    except SystemExit as exc:
        lines = [ln for ln in err.getvalue().splitlines() if ln.strip()]
        why = lines[-1] if lines else f"exit {exc.code}"
        raise SweepUsageError(f"`scaffold run {stage} {' '.join(flags)}` is rejected: "
                              f"{why}") from None


def settings_for(items: Mapping[str, str], parsers: StageParsers
                 ) -> tuple[dict[str, list[str]], dict[str, str]]:
    """One trial's settings -> (each stage's CLI flags, service environment): a stage option
    goes to every stage of the trial whose parser has it."""
    flags: dict[str, list[str]] = {stage: [] for stage in parsers}
    env: dict[str, str] = {}
    for key, value in items.items():
        if "." in key:
            name, v = service_env(key, value)
            env[name] = v
            continue
        given = stage_flags(key, value, parsers)
        opt = "--" + key.replace("_", "-")
        for stage, parser in parsers.items():
            if _option(parser, opt) is not None:
                flags[stage] += given
    return flags, env


def all_flags(items: Mapping[str, str], parsers: StageParsers) -> list[str]:
    """The trial's stage flags, each once, in the order given (a trial's fingerprint)."""
    return [f for key, value in items.items() if "." not in key
            for f in stage_flags(key, value, parsers)]


# ---------------------------------------------------------------------------------------
# Trials
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrialSpec:
    """Everything one trial needs; a pure value, so a Dask task is a function of it alone."""

    trial_id: str
    index: int
    seed: int
    grid: tuple[tuple[str, str], ...]
    stages: tuple[str, ...]
    flags: tuple[str, ...]
    env: tuple[tuple[str, str], ...]
    out_dir: str
    sweep_id: str
    stage_timeout_s: float = 3600.0
    startup_timeout_s: float = 360.0
    topology: str | None = None
    config: str | None = None
    cwd: str | None = None
    # each stage's share of ``flags`` (the options its parser has); a function of flags and
    # stages, so not in the fingerprint
    per_stage: tuple[tuple[str, tuple[str, ...]], ...] = ()

    @property
    def fingerprint(self) -> str:
        """What makes two trials the same experiment (a done trial is reused only if equal)."""
        doc = {"stages": list(self.stages), "seed": self.seed, "flags": list(self.flags),
               "env": sorted(self.env), "topology": self.topology, "config": self.config}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]

    @property
    def dir(self) -> Path:
        return Path(self.out_dir) / "trials" / self.trial_id

    @property
    def grid_label(self) -> str:
        return point_label(self.grid)

    @property
    def ns(self) -> str:
        return f"sw-{self.sweep_id}-{self.index}"


def point_label(point: Iterable[tuple[str, str]]) -> str:
    items = list(point)
    return " ".join(f"{k}={v}" for k, v in items) if items else "-"


def _slug(point: Sequence[tuple[str, str]]) -> str:
    raw = "_".join(f"{k}-{v}" for k, v in point)
    return re.sub(r"[^A-Za-z0-9._-]+", "-", raw).strip("-")


def grid_points(grid: Mapping[str, Sequence[str]]) -> list[tuple[tuple[str, str], ...]]:
    """The cartesian product of the grid, keys in the order given; [()] without a grid."""
    keys = list(grid)
    return [tuple(zip(keys, vals, strict=True))
            for vals in itertools.product(*(grid[k] for k in keys))]


def trial_ids(points: Sequence[tuple[tuple[str, str], ...]], seeds: Sequence[int]
              ) -> list[tuple[tuple[tuple[str, str], ...], int, str]]:
    """(point, seed, id) for every trial: ``s100``, or ``orientations-3-s100`` with a grid.

    Ids are directory names, stable across runs (resuming finds a trial by its id); a grid
    point whose name is too long, or two that read alike, get a short hash instead.
    """
    slugs = [_slug(p) for p in points]
    for i, p in enumerate(points):
        if len(slugs[i]) > 60 or slugs.count(slugs[i]) > 1:
            h = hashlib.sha256(json.dumps(p).encode()).hexdigest()[:8]
            slugs[i] = f"g{i}-{h}"
    out = []
    for p, slug in zip(points, slugs, strict=True):
        for s in seeds:
            out.append((p, s, f"{slug}-s{s}" if slug else f"s{s}"))
    return out


def build_trials(stages: Sequence[str], seeds: Sequence[int], settings: Mapping[str, str],
                 grid: Mapping[str, Sequence[str]], parsers: StageParsers, *,
                 out_dir: str | Path, sweep_id: str,
                 base_env: Mapping[str, str] | None = None, stage_timeout_s: float = 3600.0,
                 startup_timeout_s: float = 360.0, topology: str | None = None,
                 config: str | None = None, cwd: str | None = None) -> list[TrialSpec]:
    """Every grid point x every seed, validated (a bad key or value raises SweepUsageError)."""
    both = set(settings) & set(grid)
    if both:
        raise SweepUsageError(f"{sorted(both)[0]} is given by both --set and --grid")
    points = grid_points(grid)
    if len(points) * len(seeds) > MAX_TRIALS:
        raise SweepUsageError(f"{len(points) * len(seeds)} trials: more than {MAX_TRIALS}")
    own = {stage: parsers[stage] for stage in stages}
    per_point: dict[tuple, tuple[list[str], dict[str, list[str]], dict[str, str]]] = {}
    for p in points:
        items = {**settings, **dict(p)}
        per_stage, env = settings_for(items, own)
        for stage in stages:
            check_stage_argv(stage, per_stage[stage], own[stage])
        per_point[p] = (all_flags(items, own), per_stage, {**(base_env or {}), **env})
    trials = []
    for index, (p, seed, tid) in enumerate(trial_ids(points, seeds)):
        flags, per_stage, env = per_point[p]
        trials.append(TrialSpec(
            trial_id=tid, index=index, seed=int(seed), grid=p, stages=tuple(stages),
            flags=tuple(flags), env=tuple(sorted(env.items())), out_dir=str(out_dir),
            sweep_id=sweep_id, stage_timeout_s=float(stage_timeout_s),
            startup_timeout_s=float(startup_timeout_s), topology=topology, config=config,
            cwd=cwd, per_stage=tuple((s, tuple(per_stage[s])) for s in stages)))
    return trials


# ---------------------------------------------------------------------------------------
# One trial (runs inside a Dask worker process)
# ---------------------------------------------------------------------------------------


def free_port() -> int:
    """A port the kernel just handed out on 127.0.0.1 (the router takes it right after)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def last_json(text: str) -> dict[str, Any] | None:
    """The last top-level JSON object on stdout (``--json`` prints one, indented)."""
    dec = json.JSONDecoder()
    for m in reversed(list(re.finditer(r"(?m)^\{", text))):
        try:
            obj, end = dec.raw_decode(text, m.start())
        except json.JSONDecodeError:
            continue
        if isinstance(obj, dict) and not text[end:].lstrip().startswith((",", "]", "}")):
            return obj
    return None


def _write_json(path: Path, doc: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(doc, indent=2, default=str) + "\n")
    tmp.replace(path)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _preexec() -> Callable[[], None] | None:
    """Children of a worker die with its thread (PR_SET_PDEATHSIG), as compose's children do."""
    from deploy import compose

    return compose._make_preexec()


def _kill_group(popen: subprocess.Popen, grace_s: float) -> int:
    """SIGTERM the child's own process group, SIGKILL after the grace period; its exit code."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(popen.pid, sig)
        try:
            return popen.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            continue
    return popen.wait()


def trial_env(spec: TrialSpec) -> dict[str, str]:
    """The worker's environment without its own SCAFFOLD_* settings, plus the trial's."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SCAFFOLD_")}
    env.update(dict(spec.env))
    env["PYTHONUNBUFFERED"] = "1"
    if spec.config:
        env["SCAFFOLD_CONFIG"] = spec.config
    return env


@dataclass
class TrialStack:
    """The supervisor (``python -m deploy.compose up``) of one trial's stack."""

    popen: subprocess.Popen
    ns: str
    endpoint: str
    data_dir: Path
    log: Path
    grace_s: float = 40.0
    router_listening: list[dict[str, Any]] | None = None

    def stop(self) -> None:
        """SIGTERM the supervisor (it stops its processes in order); SIGKILL if it hangs."""
        from deploy import compose

        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.popen.pid, signal.SIGTERM)
            try:
                self.popen.wait(timeout=self.grace_s)
            except subprocess.TimeoutExpired:
                _kill_group(self.popen, 5.0)
        # a supervisor that had to be killed leaves its children to PDEATHSIG; any that
        # survive are killed by the pids it recorded, if they are still this stack's
        state = compose.read_state(self.data_dir, self.ns) or {}
        for p in state.get("processes", []):
            pid = p.get("last_pid") or p.get("pid")
            if pid and compose.group_alive(pid) and self._ours(pid):
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(pid, signal.SIGKILL)

    def _ours(self, pid: int) -> bool:
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            return False
        return self.ns.encode() in cmd and self.endpoint.encode() in cmd


def _router_sockets(state: Mapping[str, Any]) -> list[dict[str, Any]] | None:
    """The listening sockets of the stack's own router process (None: no router, no psutil)."""
    router = next((p for p in state.get("processes", []) if p.get("name") == "router"), None)
    if router is None or not router.get("pid"):
        return None
    try:
        return listening_sockets([int(router["pid"])])
    except ImportError:
        return None


def _port_race(error: str) -> bool:
    e = error.lower()
    return "already listens" in e or "address already in use" in e or "addrinuse" in e


def start_stack(spec: TrialSpec, data_dir: Path, log_dir: Path, env: Mapping[str, str],
                attempts: int = PORT_ATTEMPTS) -> TrialStack:
    """Start the trial's stack on a fresh loopback port; another port if that one was taken."""
    from deploy import compose

    log = log_dir / "stack.log"
    last = ""
    for attempt in range(1, attempts + 1):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        argv = [sys.executable, "-m", "deploy.compose", "up", "--ns", spec.ns,
                "--endpoint", endpoint, "--data-dir", str(data_dir)]
        if spec.topology:
            argv += ["--topology", spec.topology]
        if spec.config:
            argv += ["--config", spec.config]
        with log.open("ab") as fh:
            fh.write(f"--- sweep: attempt {attempt}: {shlex.join(argv)}\n".encode())
            fh.flush()
            popen = subprocess.Popen(argv, cwd=PROJECT_ROOT, env=dict(env),
                                     stdin=subprocess.DEVNULL, stdout=fh,
                                     stderr=subprocess.STDOUT, start_new_session=True,
                                     preexec_fn=_preexec())
        stack = TrialStack(popen, spec.ns, endpoint, data_dir, log)
        deadline = time.monotonic() + spec.startup_timeout_s
        error, race = None, False
        try:
            while True:
                state = compose.read_state(data_dir, spec.ns)
                mine = bool(state) and state.get("supervisor", {}).get("pid") == popen.pid
                if mine and state["phase"] == "running":
                    port = compose.endpoint_address(endpoint)[1]
                    socks = stack.router_listening = _router_sockets(state)
                    if socks is not None and not any(
                            x["port"] == port and x["ip"] == "127.0.0.1" for x in socks):
                        error = f"port {port} was taken by another process"
                        race = True
                    break
                rc = popen.poll()
                if rc is not None:
                    error = (state or {}).get("error") if mine else None
                    error = error or "\n".join(compose.tail_lines(log, 12))
                    error = f"the stack's supervisor {compose.describe_exit(rc)}: {error}"
                    break
                if time.monotonic() >= deadline:
                    error = (f"stack not ready after {spec.startup_timeout_s:g} s: "
                             + "\n".join(compose.tail_lines(log, 12)))
                    break
                time.sleep(0.2)
        except BaseException:
            stack.stop()
            raise
        if error is None:
            return stack
        stack.stop()
        last = error
        if not (race or _port_race(error) or compose.port_accepts(endpoint)):
            raise StackStartError(error)
    raise StackStartError(f"no free port after {attempts} attempts; last: {last}")


@dataclass
class StageOutcome:
    stage: str
    status: str  # done | failed | timeout
    exit_code: int | None
    wall_s: float
    doc: dict[str, Any] | None
    error: str | None
    log: str
    stdout: str
    argv: list[str] = field(default_factory=list)

    def record(self, json_path: Path | None) -> dict[str, Any]:
        return {"status": self.status, "exit_code": self.exit_code, "wall_s": self.wall_s,
                "error": self.error, "log": self.log, "stdout": self.stdout,
                "json": None if json_path is None else str(json_path),
                "run_dir": (self.doc or {}).get("run_dir"), "argv": self.argv}


def stage_argv(spec: TrialSpec, stage: str, stack: TrialStack, data_dir: Path) -> list[str]:
    """``python -m orchestrator.cli run STAGE --seed S --json --no-launch ...`` for one stage."""
    return [sys.executable, "-m", "orchestrator.cli", "run", stage, "--seed", str(spec.seed),
            "--json", "--no-launch", "--ns", stack.ns, "--endpoint", stack.endpoint,
            "--data-dir", str(data_dir), "--runs-dir", str(spec.dir / "runs"),
            *(["--seeds", str(spec.seed)] if stage in SEEDED_DEMOS else []),
            *dict(spec.per_stage).get(stage, spec.flags)]


def _error_line(log: Path) -> str | None:
    from deploy import compose

    lines = [ln for ln in compose.tail_lines(log, 40) if ln.strip()]
    errs = [ln for ln in lines if ln.startswith("error:")] or [
        ln for ln in lines if "Error" in ln or "Exception" in ln] or lines
    return errs[-1] if errs else None


def run_stage(spec: TrialSpec, stage: str, stack: TrialStack, data_dir: Path, log_dir: Path,
              env: Mapping[str, str]) -> StageOutcome:
    argv = stage_argv(spec, stage, stack, data_dir)
    log, out = log_dir / f"{stage}.log", log_dir / f"{stage}.stdout"
    cwd = spec.cwd if spec.cwd and Path(spec.cwd).is_dir() else str(PROJECT_ROOT)
    t0 = time.monotonic()
    with log.open("ab") as err_fh, out.open("wb") as out_fh:
        err_fh.write(f"--- sweep: {shlex.join(argv)}\n".encode())
        err_fh.flush()
        popen = subprocess.Popen(argv, cwd=cwd, env=dict(env), stdin=subprocess.DEVNULL,
                                 stdout=out_fh, stderr=err_fh, start_new_session=True,
                                 preexec_fn=_preexec())
        timed_out = False
        try:
            rc = popen.wait(timeout=spec.stage_timeout_s)
        except subprocess.TimeoutExpired:
            timed_out = True
            rc = _kill_group(popen, STAGE_KILL_GRACE_S)
        except BaseException:
            _kill_group(popen, STAGE_KILL_GRACE_S)
            raise
    wall = round(time.monotonic() - t0, 2)
    doc = last_json(out.read_text(errors="replace"))
    status, error = "done", None
    if timed_out:
        status, error = "timeout", (f"{stage}: timed out after {spec.stage_timeout_s:g} s; "
                                    "its process group was killed")
    elif rc != 0:
        status, error = "failed", f"{stage}: exit {rc}: {_error_line(log) or 'no message'}"
    elif doc is None:
        status, error = "failed", f"{stage}: no JSON document on stdout ({out})"
    elif doc.get("status", "SUCCESS") != "SUCCESS":
        status, error = "failed", f"{stage}: status {doc.get('status')}"
    return StageOutcome(stage, status, rc, wall, doc, error, str(log), str(out), argv)


def _base_result(spec: TrialSpec) -> dict[str, Any]:
    return {"trial_id": spec.trial_id, "index": spec.index, "seed": spec.seed,
            "grid": dict(spec.grid), "grid_label": spec.grid_label, "stages_run": list(spec.stages),
            "fingerprint": spec.fingerprint, "status": "running", "error": None,
            "exit_code": None, "failed_stage": None, "wall_s": None, "dir": str(spec.dir),
            "log": str(spec.dir / "logs" / "stack.log"), "logs": str(spec.dir / "logs"),
            "ns": spec.ns, "endpoint": None, "attempt": 1, "host": socket.gethostname(),
            "worker_pid": os.getpid(), "started_at": _now(), "ended_at": None, "stages": {}}


def failed_result(spec: TrialSpec, error: str, **extra: Any) -> dict[str, Any]:
    """The record of a trial that failed before or around its stages (e.g. a lost worker)."""
    r = _base_result(spec)
    r.update(status="failed", error=error, ended_at=_now(), **extra)
    return r


def _set_aside(spec: TrialSpec) -> int:
    """Move a previous attempt's directory to <out>/previous/; the new attempt's number."""
    prev = Path(spec.out_dir) / "previous"
    n = 1 + len(list(prev.glob(f"{spec.trial_id}.attempt-*"))) if prev.is_dir() else 1
    if spec.dir.exists():
        prev.mkdir(parents=True, exist_ok=True)
        shutil.move(str(spec.dir), str(prev / f"{spec.trial_id}.attempt-{n}"))
        return n + 1
    return n


def run_trial(spec: TrialSpec) -> dict[str, Any]:
    """One trial: its own stack, each stage in order, the stack stopped whatever happens.

    Returns the result record (also written to trials/<id>/result.json), with the stages'
    JSON documents under ``docs`` (they are in trials/<id>/<stage>.json too).
    """
    attempt = _set_aside(spec)
    tdir, logs, data = spec.dir, spec.dir / "logs", spec.dir / "data"
    for d in (logs, data, tdir / "runs"):
        d.mkdir(parents=True, exist_ok=True)
    result = _base_result(spec)
    result["attempt"] = attempt
    _write_json(tdir / RESULT, result)
    docs: dict[str, Any] = {}
    env = trial_env(spec)
    t0 = time.monotonic()
    try:
        stack = start_stack(spec, data, logs, env)
        result["endpoint"] = stack.endpoint
        result["router_listening"] = stack.router_listening
        try:
            for stage in spec.stages:
                o = run_stage(spec, stage, stack, data, logs, env)
                path = None
                if o.doc is not None:
                    path = tdir / f"{stage}.json"
                    _write_json(path, o.doc)
                    docs[stage] = o.doc
                result["stages"][stage] = o.record(path)
                if o.status != "done":
                    result.update(status="failed", error=o.error, exit_code=o.exit_code,
                                  failed_stage=stage, log=o.log)
                    break
            else:
                result["status"] = "done"
                last = spec.stages[-1]
                result["log"] = result["stages"][last]["log"]
        finally:
            stack.stop()
    except StackStartError as exc:
        result.update(status="failed", error=f"stack startup failed: {exc}"[:4000],
                      failed_stage="stack")
    except Exception as exc:  # noqa: BLE001 - recorded: a trial is never dropped
        result.update(status="failed", error=f"{type(exc).__name__}: {exc}"[:4000])
    result["wall_s"] = round(time.monotonic() - t0, 2)
    result["ended_at"] = _now()
    _write_json(tdir / RESULT, result)
    return {**result, "docs": docs}


# ---------------------------------------------------------------------------------------
# Figures: what each stage's JSON measures
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Measure:
    """One figure of one stage run: a rate (k of n), a value, or a curve of (x, rate)."""

    name: str
    kind: str  # "rate" | "value" | "curve"
    value: float | None = None
    k: int | None = None
    n: int | None = None
    points: tuple[tuple[float, float], ...] = ()

    def per_seed(self) -> Any:
        if self.kind == "rate":
            return (self.k or 0) / (self.n or 1)
        if self.kind == "curve":
            return [list(p) for p in self.points]
        return self.value


def _num(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    return float(x) if math.isfinite(float(x)) else None


def _count(x: Any) -> int | None:
    v = _num(x)
    return int(v) if v is not None and v == int(v) and v >= 0 else None


def rate(name: str, k: Any, n: Any) -> list[Measure]:
    kk, nn = _count(k), _count(n)
    if kk is None or not nn or kk > nn:
        return []
    return [Measure(name, "rate", k=kk, n=nn)]


def value(name: str, x: Any, scale: float = 1.0) -> list[Measure]:
    v = _num(x)
    return [] if v is None else [Measure(name, "value", value=v * scale)]


def curve(name: str, pts: Any) -> list[Measure]:
    out = []
    for p in pts if isinstance(pts, list) else []:
        if isinstance(p, dict) and _num(p.get("trials")) is not None \
                and _num(p.get("rate")) is not None:
            out.append((float(p["trials"]), float(p["rate"])))
    return [Measure(name, "curve", points=tuple(out))] if out else []


def _d(x: Any) -> dict:
    return x if isinstance(x, dict) else {}


def grasp_figures(doc: Mapping[str, Any]) -> list[Measure]:
    """guided-grasp, autonomous-grasp, self-explore: the robot's judgement, the truth, curve."""
    known = sum(1 for e in doc.get("episodes") or [] if isinstance(e, dict)
                and e.get("lifted") is not None)
    agree = doc.get("agreement")
    return (rate("judged", doc.get("successes"), doc.get("n"))
            + rate("lifted", doc.get("lifted"), doc.get("n"))
            + (rate("agreement", round(float(agree) * known), known)
               if _num(agree) is not None and known else [])
            + rate("unreachable", doc.get("unreachable"), doc.get("n"))
            + _reachable(doc) + _first_try(doc)
            + value("wall_s", doc.get("wall_s")) + curve("curve", doc.get("curve"))
            + _per_object(doc))


def _reachable(doc: Mapping[str, Any]) -> list[Measure]:
    """Lifted among the grasps not reported unreachable (counted apart, never dropped)."""
    n, u = _num(doc.get("n")), _num(doc.get("unreachable"))
    if n is None or not u:
        return []
    return rate("lifted_of_reachable", doc.get("lifted"), int(n - u))


def _per_object(doc: Mapping[str, Any]) -> list[Measure]:
    """An evaluation over several objects: each object's truth and unreachable count."""
    out: list[Measure] = []
    for o, r in sorted(_d(doc.get("by_object")).items()):
        r = _d(r)
        out += (rate(f"lifted[{o}]", r.get("lifted"), r.get("n"))
                + rate(f"first_try_lifted[{o}]", r.get("first_try_lifted"), r.get("n"))
                + rate(f"unreachable[{o}]", r.get("unreachable"), r.get("n")))
    return out


def _first_try(doc: Mapping[str, Any]) -> list[Measure]:
    """Autonomous grasps with retries: the first try's truth (a run that kept no tries, made
    before retries existed, had only a first try: its lifted count)."""
    if "first_try_lifted" in doc:
        return rate("first_try_lifted", doc.get("first_try_lifted"), doc.get("n"))
    eps = doc.get("episodes") or []
    if doc.get("mode") and eps and not any(isinstance(e, dict) and e.get("tries")
                                           for e in eps):
        return rate("first_try_lifted", doc.get("lifted"), doc.get("n"))
    return []


def calibrate_figures(doc: Mapping[str, Any]) -> list[Measure]:
    cal = _d(doc.get("calibration"))
    cam, wr = _d(cal.get("camera")), _d(cal.get("wrench"))
    return (value("camera_rms_mm", cam.get("rms_m"), 1000.0)
            + value("camera_max_mm", cam.get("max_m"), 1000.0)
            + value("wrench_rms_force_n", wr.get("rms_force_n"))
            + value("wrench_rms_torque_nm", wr.get("rms_torque_nm"))
            + value("wall_s", doc.get("wall_s")))


def train_figures(doc: Mapping[str, Any]) -> list[Measure]:
    out = value("tau", _d(doc.get("trained")).get("tau"))
    for name, s in sorted(_d(doc.get("sets")).items()):
        for k in ("f1", "precision", "recall"):
            out += value(f"{k}[{name}]", _d(s).get(k))
        cmp = _d(_d(s).get("compare"))  # the paper detector beside the default
        out += value(f"compare_f1[{name}]", cmp.get("f1"))
    return out + value("wall_s", doc.get("wall_s"))


def explore_figures(doc: Mapping[str, Any]) -> list[Measure]:
    out = value("n_samples", doc.get("n_samples"))
    for b, m in sorted(_d(doc.get("metrics")).items()):
        out += value(f"position_rmse_cm[{b}]", _d(m).get("position_rmse_m"), 100.0)
        out += value(f"visibility_accuracy[{b}]", _d(m).get("visibility_accuracy"))
    return out + value("wall_s", doc.get("wall_s"))


def observe_figures(doc: Mapping[str, Any]) -> list[Measure]:
    subgoals, pauses = doc.get("subgoals"), doc.get("pauses")
    return (value("pause_f1", _d(doc.get("pause_eval")).get("f1"))
            + (value("n_subgoals", len(subgoals)) if isinstance(subgoals, list) else [])
            + (value("n_pauses", len(pauses)) if isinstance(pauses, list) else [])
            + value("wall_s", doc.get("wall_s")))


def _errors(doc: Mapping[str, Any], prefix: str = "") -> list[Measure]:
    errs = [e for e in (doc.get("errors_cm") or []) if _num(e) is not None]
    if not errs:
        return []
    return (value(f"{prefix}error_mean_cm", sum(errs) / len(errs))
            + value(f"{prefix}error_max_cm", max(errs)))


def imitate_figures(doc: Mapping[str, Any]) -> list[Measure]:
    out = rate("success", int(doc["success"]), 1) if isinstance(doc.get("success"), bool) else []
    if isinstance(doc.get("plan"), list):
        out += value("plan_steps", len(doc["plan"]))
    return (out + _errors(doc) + value("pause_f1", _d(doc.get("pause_eval")).get("f1"))
            + value("wall_s", doc.get("wall_s")))


def imitation_eval_figures(doc: Mapping[str, Any]) -> list[Measure]:
    rows = [r for r in doc.get("rows") or [] if isinstance(r, dict)]
    out: list[Measure] = []
    for name, pauses in (("success_with_pauses", True), ("success_continuous", False)):
        sel = [r for r in rows if r.get("pauses") is pauses and isinstance(r.get("success"), bool)]
        out += rate(name, sum(r["success"] for r in sel), len(sel))
    return out + value("pause_f1_pooled", doc.get("pause_f1_pooled")) + value(
        "wall_s", doc.get("wall_s"))


def curriculum_figures(doc: Mapping[str, Any]) -> list[Measure]:
    out = value("wall_s", doc.get("wall_s"))
    for s in doc.get("stages") or []:
        if isinstance(s, dict) and s.get("ran"):
            out += value(f"wall_s[{s.get('stage')}]", s.get("wall_s"))
    for key, name in (("guided", "guided_judged"), ("autonomous", "autonomous_judged")):
        g = _d(doc.get(key))
        out += rate(name, g.get("successes"), g.get("n"))
    imit = _d(doc.get("imitate"))
    if isinstance(imit.get("success"), bool):
        out += rate("imitate_success", int(imit["success"]), 1)
    return out + _errors(imit, "imitate_")


@dataclass(frozen=True)
class FigureSpec:
    """A stage's known figures; ``consumed`` top-level keys the generic fallback skips."""

    extract: Callable[[Mapping[str, Any]], list[Measure]]
    consumed: frozenset[str] = frozenset()


_GRASP = FigureSpec(grasp_figures, frozenset({"n", "successes", "lifted", "wall_s", "curve",
                                              "by_object"}))
FIGURES: dict[str, FigureSpec] = {
    "calibrate": FigureSpec(calibrate_figures, frozenset({"wall_s"})),
    "guided-grasp": _GRASP,
    "autonomous-grasp": _GRASP,
    "self-explore": _GRASP,
    "train-handles": FigureSpec(train_figures, frozenset({"wall_s"})),
    "explore": FigureSpec(explore_figures, frozenset({"n_samples", "wall_s", "version"})),
    "observe-demo": FigureSpec(observe_figures, frozenset({"wall_s"})),
    "imitate": FigureSpec(imitate_figures, frozenset({"success", "wall_s"})),
    "imitation-eval": FigureSpec(imitation_eval_figures, frozenset(
        {"success_with_pauses", "success_continuous", "pause_f1_pooled", "wall_s"})),
    "curriculum": FigureSpec(curriculum_figures, frozenset({"wall_s"})),
}
SKIP_GENERIC = frozenset({"tree", "status", "run_dir"})


def generic_figures(doc: Mapping[str, Any], skip: Iterable[str] = ()) -> list[Measure]:
    """Top-level numbers as values and top-level booleans as 0/1 rates."""
    skip = set(skip) | SKIP_GENERIC
    out: list[Measure] = []
    for k, v in doc.items():
        if k in skip:
            continue
        if isinstance(v, bool):
            out += rate(k, int(v), 1)
        else:
            out += value(k, v)
    return out


def extract(stage: str, doc: Mapping[str, Any]) -> list[Measure]:
    """The stage's known figures, then any other top-level number (generic fallback)."""
    spec = FIGURES.get(stage)
    known = spec.extract(doc) if spec else []
    names = {m.name for m in known}
    skip = names | (spec.consumed if spec else set())
    return known + [m for m in generic_figures(doc, skip) if m.name not in names]


def _iv(values: Sequence[float]) -> dict[str, Any]:
    from orchestrator import stats  # scipy: only when summarising, not for every CLI call

    return stats.t_interval(values).to_dict()


def figure_stats(kind: str, per_seed: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Mean and 95 % intervals over seeds: t for values and per-seed rates (and each curve
    point); rates also pooled with Wilson's interval."""
    from orchestrator import stats

    if kind == "rate":
        ks = [int(e["k"]) for e in per_seed]
        ns = [int(e["n"]) for e in per_seed]
        iv = _iv([k / n for k, n in zip(ks, ns, strict=True)])
        return {"mean": iv["mean"], "interval": iv,
                "pooled": stats.pooled_rate(ks, ns).to_dict()}
    if kind == "curve":
        xs = sorted({float(x) for e in per_seed for x, _y in e["points"]})
        points = []
        for x in xs:
            ys = [float(y) for e in per_seed for px, y in e["points"] if float(px) == x]
            iv = _iv(ys)
            points.append({"x": x, "values": ys, "mean": iv["mean"], "interval": iv})
        return {"points": points}
    iv = _iv([float(e["value"]) for e in per_seed])
    return {"mean": iv["mean"], "interval": iv}


def _group(groups: dict[tuple[str, str, str], dict[str, Any]], t: TrialSpec, stage: str,
           name: str, kind: str) -> dict[str, Any]:
    return groups.setdefault((t.grid_label, stage, name), {
        "id": f"{stage}:{name}", "stage": stage, "name": name, "kind": kind,
        "grid": dict(t.grid), "grid_label": t.grid_label, "per_seed": []})


def completion_groups(trials: Sequence[TrialSpec], results: Mapping[str, Mapping[str, Any]]
                      ) -> dict[tuple[str, str, str], dict[str, Any]]:
    """Each stage's success over the finished trials that reached it (failures included);
    ``stack:started`` too when some trial's stack did not come up."""
    groups: dict[tuple[str, str, str], dict[str, Any]] = {}
    finished = [(t, results.get(t.trial_id) or {}) for t in trials]
    finished = [(t, r) for t, r in finished if r.get("status") in ("done", "failed")]
    stack_failed = any(r.get("failed_stage") == "stack" for _t, r in finished)
    for t, r in finished:
        rows = [("stack", "started", r.get("failed_stage") != "stack")] if stack_failed else []
        for stage in t.stages:
            st = (r.get("stages") or {}).get(stage)
            if isinstance(st, dict):
                rows.append((stage, "completed", st.get("status") == "done"))
        for stage, name, ok in rows:
            _group(groups, t, stage, name, "rate")["per_seed"].append(
                {"trial_id": t.trial_id, "seed": t.seed, "k": int(ok), "n": 1,
                 "rate": float(ok)})
    return groups


def summarise_figures(trials: Sequence[TrialSpec], results: Mapping[str, Mapping[str, Any]],
                      docs: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per grid point, stage and figure: the values over seeds, their mean and intervals.

    Stage completion counts every finished trial that reached the stage; a stage's own
    figures count every trial in which that stage completed, even if a later stage failed
    (dropping those would select the earlier stage's figures by the later stage's luck).
    """
    groups = completion_groups(trials, results)
    for t in trials:
        r = results.get(t.trial_id) or {}
        for stage in t.stages:
            doc = (docs.get(t.trial_id) or {}).get(stage)
            st = (r.get("stages") or {}).get(stage) or {}
            if not isinstance(doc, dict) or st.get("status") != "done":
                continue
            for m in extract(stage, doc):
                g = _group(groups, t, stage, m.name, m.kind)
                if g["kind"] != m.kind:
                    continue
                e: dict[str, Any] = {"trial_id": t.trial_id, "seed": t.seed}
                if m.kind == "rate":
                    e.update(k=m.k, n=m.n, rate=m.per_seed())
                elif m.kind == "curve":
                    e["points"] = m.per_seed()
                else:
                    e["value"] = m.value
                g["per_seed"].append(e)
    stage_at = {s: i for t in trials for i, s in enumerate(t.stages)}
    grid_at: dict[str, int] = {}
    name_at: dict[tuple[str, str], int] = {}
    for label, stage, name in groups:
        grid_at.setdefault(label, len(grid_at))
        name_at.setdefault((stage, name), len(name_at))
    out = []
    for _key, g in sorted(groups.items(), key=lambda kv: (
            stage_at.get(kv[0][1], -1), name_at[kv[0][1:]], grid_at[kv[0][0]])):
        g.update(figure_stats(g["kind"], g["per_seed"]))
        out.append(g)
    return out


def trial_figures(stages: Sequence[str], docs: Mapping[str, Any]) -> dict[str, Any]:
    """One trial's figure values by ``stage:name``."""
    out: dict[str, Any] = {}
    for stage in stages:
        doc = docs.get(stage)
        if isinstance(doc, dict):
            for m in extract(stage, doc):
                out[f"{stage}:{m.name}"] = (
                    {"k": m.k, "n": m.n, "rate": m.per_seed()} if m.kind == "rate"
                    else m.per_seed())
    return out


# ---------------------------------------------------------------------------------------
# Resume, progress
# ---------------------------------------------------------------------------------------


def read_result(out_dir: str | Path, trial_id: str) -> dict[str, Any] | None:
    doc = _read_json(Path(out_dir) / "trials" / trial_id / RESULT)
    return doc if isinstance(doc, dict) else None


def read_docs(out_dir: str | Path, trial: TrialSpec) -> dict[str, Any]:
    out = {}
    for stage in trial.stages:
        doc = _read_json(Path(out_dir) / "trials" / trial.trial_id / f"{stage}.json")
        if isinstance(doc, dict):
            out[stage] = doc
    return out


def is_reusable(trial: TrialSpec, result: Mapping[str, Any] | None) -> bool:
    """A trial is skipped on resume only if it finished and was the same experiment."""
    return bool(result) and result.get("status") == "done" \
        and result.get("fingerprint") == trial.fingerprint


def plan_resume(trials: Sequence[TrialSpec], existing: Mapping[str, Mapping[str, Any] | None]
                ) -> tuple[list[TrialSpec], list[TrialSpec]]:
    """(to run, to skip): failed, unfinished, changed and new trials run again."""
    todo, skip = [], []
    for t in trials:
        (skip if is_reusable(t, existing.get(t.trial_id)) else todo).append(t)
    return todo, skip


def fmt_duration(s: float | None) -> str:
    if s is None or not math.isfinite(s):
        return "?"
    s = int(round(s))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"


def progress_line(done: int, running: int, failed: int, total: int, elapsed_s: float,
                  remaining_s: float | None) -> str:
    return (f"sweep: {done} done, {running} running, {failed} failed / {total} trials; "
            f"elapsed {fmt_duration(elapsed_s)}, remaining ~{fmt_duration(remaining_s)}")


class Progress:
    """Counts and the estimate: mean trial time x trials left / workers."""

    def __init__(self, total: int, done: int, workers: int, err: TextIO,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.total, self.done, self.failed = total, done, 0
        self.workers = max(1, workers)
        self.walls: list[float] = []
        self.err, self.clock = err, clock
        self.t0 = clock()
        self._last = ""

    @property
    def left(self) -> int:
        return self.total - self.done - self.failed

    @property
    def running(self) -> int:
        return min(self.left, self.workers)

    def remaining_s(self) -> float | None:
        if not self.left:
            return 0.0
        if not self.walls:
            return None
        return sum(self.walls) / len(self.walls) * self.left / self.workers

    def finished(self, result: Mapping[str, Any]) -> None:
        if result.get("status") == "done":
            self.done += 1
        else:
            self.failed += 1
        if _num(result.get("wall_s")) is not None:
            self.walls.append(float(result["wall_s"]))

    def line(self) -> str:
        return progress_line(self.done, self.running, self.failed, self.total,
                             self.clock() - self.t0, self.remaining_s())

    def show(self, note: str = "") -> None:
        text = self.line() + (f"  ({note})" if note else "")
        if text != self._last:
            self.err.write(text + "\n")
            self.err.flush()
            self._last = text


# ---------------------------------------------------------------------------------------
# Dask
# ---------------------------------------------------------------------------------------


def local_cluster(workers: int, dashboard: bool = False) -> Any:
    """A LocalCluster whose every socket is on 127.0.0.1 (scheduler, nannies, workers, HTTP).

    Without --dashboard the scheduler's HTTP endpoint (health, metrics) still listens, so it
    gets a random loopback port rather than 8787, which a second sweep would find taken.
    """
    from distributed import LocalCluster

    return LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
        scheduler_port=0, dashboard_address="127.0.0.1:0" if dashboard else None,
        worker_dashboard_address=None,
        scheduler_kwargs=None if dashboard else {"dashboard": False,
                                                 "dashboard_address": "127.0.0.1:0"})


def listening_sockets(pids: Iterable[int]) -> list[dict[str, Any]]:
    """Every listening inet socket of these processes: {pid, ip, port}."""
    import psutil

    out = []
    for pid in pids:
        try:
            conns = psutil.Process(pid).net_connections(kind="inet")
        except (psutil.Error, OSError):
            continue
        for c in conns:
            if c.status == psutil.CONN_LISTEN and c.laddr:
                out.append({"pid": pid, "ip": c.laddr.ip, "port": c.laddr.port})
    return out


def cluster_info(client: Any, cluster: Any | None, dashboard: bool = False) -> dict[str, Any]:
    nthreads = dict(client.nthreads())
    info: dict[str, Any] = {
        "kind": "local" if cluster is not None else "scheduler",
        "scheduler": client.scheduler.address, "workers": sorted(nthreads),
        "nthreads": int(sum(nthreads.values())), "dashboard": None, "listening": None}
    if dashboard:
        with contextlib.suppress(Exception):
            info["dashboard"] = client.dashboard_link
    if cluster is not None:
        pids = [os.getpid(), *client.run(os.getpid).values()]
        listening = listening_sockets(pids)
        info["listening"] = listening
        info["loopback_only"] = all(s["ip"] == "127.0.0.1" for s in listening)
    return info


class DaskRunner:
    """Runs trials as Dask tasks; yields (trial, result) as they complete."""

    def __init__(self, workers: int = 1, scheduler: str | None = None, dashboard: bool = False,
                 err: TextIO | None = None) -> None:
        self.workers, self.scheduler, self.dashboard = workers, scheduler, dashboard
        self.err = err or sys.stderr
        self.info: dict[str, Any] = {}
        self.nthreads = workers
        self.on_ready: Callable[[int], Any] | None = None

    def __call__(self, trials: Sequence[TrialSpec]) -> Iterator[tuple[TrialSpec, dict]]:
        from distributed import Client, as_completed

        cluster = None
        if self.scheduler:
            client = Client(self.scheduler, timeout="20s")
        else:
            cluster = local_cluster(self.workers, self.dashboard)
            client = Client(cluster)
        futures: dict[Any, TrialSpec] = {}
        try:
            self.info = cluster_info(client, cluster, self.dashboard and cluster is not None)
            self.nthreads = max(1, self.info["nthreads"])
            if self.on_ready is not None:
                self.on_ready(self.nthreads)
            self.err.write(f"sweep: dask {self.info['kind']} cluster at "
                           f"{self.info['scheduler']}, {self.nthreads} worker thread(s)\n")
            if self.dashboard:
                if importlib.util.find_spec("bokeh") is None:
                    self.err.write("sweep: --dashboard needs bokeh (pip install bokeh)\n")
                self.err.write(f"sweep: dashboard {self.info.get('dashboard')}\n")
            for t in trials:
                key = f"sweep-{t.sweep_id}-{t.trial_id}-{uuid.uuid4().hex[:8]}"
                futures[client.submit(run_trial, t, key=key, pure=False)] = t
            for fut in as_completed(list(futures)):
                t = futures.pop(fut)
                try:
                    res = fut.result()
                except Exception as exc:  # noqa: BLE001 - a lost worker, an unpicklable...
                    res = failed_result(t, f"the Dask task failed: {type(exc).__name__}: "
                                           f"{exc}")
                yield t, res
        finally:
            if futures:
                with contextlib.suppress(Exception):
                    client.cancel(list(futures))
            with contextlib.suppress(Exception):
                client.close()
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close()


Runner = Callable[[Sequence[TrialSpec]], Iterable[tuple[TrialSpec, dict]]]


# ---------------------------------------------------------------------------------------
# The sweep
# ---------------------------------------------------------------------------------------


def _now() -> str:
    return _dt.datetime.now().astimezone().isoformat(timespec="seconds")


@dataclass
class SweepPlan:
    """A sweep ready to run: its spec (as saved in sweep.json) and its trials."""

    stages: tuple[str, ...]
    seeds: list[int]
    settings: dict[str, str]
    grid: dict[str, list[str]]
    out_dir: Path
    trials: list[TrialSpec]
    workers: int = 1
    scheduler: str | None = None
    dashboard: bool = False
    trial_timeout_s: float = 3600.0
    topology: str | None = None
    config: str | None = None
    env: dict[str, str] = field(default_factory=dict)
    argv: list[str] = field(default_factory=list)
    sweep_id: str = ""

    def spec_doc(self) -> dict[str, Any]:
        return {"stages": list(self.stages), "seeds": self.seeds,
                "seeds_text": format_seeds(self.seeds), "set": dict(self.settings),
                "grid": {k: list(v) for k, v in self.grid.items()}, "workers": self.workers,
                "scheduler": self.scheduler, "trial_timeout_s": self.trial_timeout_s,
                "topology": self.topology, "config": self.config, "env": dict(self.env),
                "out_dir": str(self.out_dir), "n_trials": len(self.trials)}


def _provenance(argv: list[str], seeds: list[int], started: float, ended: float
                ) -> dict[str, Any]:
    """orchestrator/provenance.py's block when it is there; never fails the sweep."""
    wall = ended - started
    try:
        from orchestrator import provenance

        block = dict(provenance.collect(argv=argv, seeds=seeds, wall_s=wall))
    except Exception:  # noqa: BLE001 - a missing or changed module: the small fallback
        block = _fallback_provenance(argv, seeds, wall)
    block.update(
        started_at=_dt.datetime.fromtimestamp(started).astimezone().isoformat(timespec="seconds"),
        ended_at=_dt.datetime.fromtimestamp(ended).astimezone().isoformat(timespec="seconds"),
        wall_s=round(wall, 3))
    return block


def _fallback_provenance(argv: list[str], seeds: list[int], wall: float) -> dict[str, Any]:
    import importlib.metadata as md
    import platform

    def git(*cmd: str) -> str | None:
        try:
            p = subprocess.run(["git", "-C", str(PROJECT_ROOT), *cmd], capture_output=True,
                               text=True, timeout=10, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return p.stdout if p.returncode == 0 else None

    head, status = git("rev-parse", "HEAD"), git("status", "--porcelain")
    packages = {"python": platform.python_version()}
    for name in ("numpy", "scipy", "pybullet", "eclipse-zenoh", "dask", "distributed",
                 "py_trees", "msgpack", "matplotlib"):
        try:
            packages[name] = md.version(name)
        except md.PackageNotFoundError:
            packages[name] = "absent"
    return {"git": {"commit": head.strip() if head else None,
                    "dirty": None if status is None else bool(status.strip())},
            "packages": packages, "seeds": seeds, "argv": argv, "command": shlex.join(argv),
            "cwd": os.getcwd(), "cpu_count": os.cpu_count(), "wall_s": round(wall, 3)}


def trial_entry(t: TrialSpec, r: Mapping[str, Any] | None, docs: Mapping[str, Any],
                resumed: bool) -> dict[str, Any]:
    r = r or {}
    return {"trial_id": t.trial_id, "seed": t.seed, "grid": dict(t.grid),
            "grid_label": t.grid_label, "status": r.get("status") or "not run",
            "wall_s": r.get("wall_s"), "error": r.get("error"), "exit_code": r.get("exit_code"),
            "failed_stage": r.get("failed_stage"), "log": r.get("log"),
            "dir": str(t.dir), "attempt": r.get("attempt"), "resumed": resumed,
            "stages": r.get("stages", {}), "figures": trial_figures(t.stages, docs)}


def build_summary(plan: SweepPlan, results: Mapping[str, Mapping[str, Any]],
                  docs: Mapping[str, Mapping[str, Any]], resumed: set[str],
                  started: float, ended: float, cluster: Mapping[str, Any] | None = None,
                  interrupted: bool = False) -> dict[str, Any]:
    trials = [trial_entry(t, results.get(t.trial_id), docs.get(t.trial_id, {}),
                          t.trial_id in resumed) for t in plan.trials]
    counts = {"total": len(trials),
              "done": sum(t["status"] == "done" for t in trials),
              "failed": sum(t["status"] == "failed" for t in trials),
              "not_run": sum(t["status"] in ("not run", "interrupted") for t in trials),
              "resumed": len(resumed),
              "trial_wall_s": round(sum(_num(t["wall_s"]) or 0.0 for t in trials), 1)}
    status = "interrupted" if interrupted else (
        "done" if counts["done"] == counts["total"] else "failed")
    return {"sweep": plan.out_dir.name, "out_dir": str(plan.out_dir), "status": status,
            "spec": plan.spec_doc(), "counts": counts, "cluster": dict(cluster or {}),
            "provenance": _provenance(plan.argv, plan.seeds, started, ended),
            "trials": trials, "figures": summarise_figures(plan.trials, results, docs),
            "plots": []}


def _fmt(x: Any, digits: int = 3) -> str:
    v = _num(x)
    return "-" if v is None else f"{v:.{digits}g}"


def _cell(text: Any, n: int = 120) -> str:
    s = " ".join(str(text).split()).replace("|", "\\|")
    return s if len(s) <= n else s[: n - 3] + "..."


def summary_md(summary: Mapping[str, Any]) -> str:
    from orchestrator import stats

    spec, counts = summary["spec"], summary["counts"]
    grid = " ".join(f"{k}={','.join(v)}" for k, v in spec["grid"].items()) or "-"
    prov = summary.get("provenance") or {}
    git, pk = prov.get("git") or {}, prov.get("packages") or {}
    cl = summary.get("cluster") or {}
    cluster = (f"{cl.get('kind')} {cl.get('scheduler')}, {cl.get('nthreads')} worker thread(s)"
               if cl else "none (no trial left to run)")
    lines = [f"# scaffold sweep: {','.join(spec['stages'])} ({summary['status']})", "",
             f"- command: `{prov.get('command', '')}`",
             f"- seeds: {spec['seeds_text']} ({len(spec['seeds'])})",
             f"- set: {' '.join(f'{k}={v}' for k, v in spec['set'].items()) or '-'}",
             f"- grid: {grid}",
             f"- trials: {counts['total']}: {counts['done']} done, {counts['failed']} failed, "
             f"{counts['not_run']} not run ({counts['resumed']} reused from an earlier run)",
             f"- wall: {fmt_duration(prov.get('wall_s'))} ({prov.get('started_at')} to "
             f"{prov.get('ended_at')}); trials' own wall time "
             f"{fmt_duration(counts.get('trial_wall_s'))}; cluster: {cluster}",
             f"- code: {git.get('commit') or '?'}{' (dirty)' if git.get('dirty') else ''}; "
             + ", ".join(f"{k} {v}" for k, v in pk.items()) + f"; {prov.get('cpu_count')} cores",
             "", "## Figures", "",
             "Each stage's figures over the trials in which it completed (`completed`: over "
             "those that reached it); 95 % intervals: Student t over the seeds, and for rates "
             "also Wilson's on the successes pooled over seeds.", "",
             "| grid | stage | figure | seeds | per seed | mean [t 95 %] | pooled [Wilson 95 %] |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for f in summary["figures"]:
        n = len(f["per_seed"])
        if f["kind"] == "curve":
            for p in f["points"]:
                iv = stats.Interval(**p["interval"])
                lines.append(f"| {f['grid_label']} | {f['stage']} | {f['name']} @ {p['x']:g} | "
                             f"{len(p['values'])} | {', '.join(_fmt(v) for v in p['values'])} | "
                             f"{stats.fmt_interval(iv)} | - |")
            continue
        iv = stats.Interval(**f["interval"])
        if f["kind"] == "rate":
            per = ", ".join(f"{e['k']}/{e['n']}" for e in f["per_seed"])
            pooled = stats.Interval(**f["pooled"])
            ks, ns = sum(e["k"] for e in f["per_seed"]), sum(e["n"] for e in f["per_seed"])
            lines.append(f"| {f['grid_label']} | {f['stage']} | {f['name']} | {n} | {per} | "
                         f"{stats.fmt_interval(iv)} | {ks}/{ns}: {stats.fmt_interval(pooled)} |")
        else:
            per = ", ".join(_fmt(e["value"]) for e in f["per_seed"])
            lines.append(f"| {f['grid_label']} | {f['stage']} | {f['name']} | {n} | {per} | "
                         f"{stats.fmt_interval(iv)} | - |")
    if not summary["figures"]:
        lines.append("| - | - | no completed trial | - | - | - | - |")
    lines += ["", "## Trials", "",
              "| trial | seed | grid | status | wall (s) | error | log |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for t in summary["trials"]:
        status = t["status"] + (" (reused)" if t["resumed"] else "")
        lines.append(f"| {t['trial_id']} | {t['seed']} | {t['grid_label']} | {status} | "
                     f"{_fmt(t['wall_s'], 4)} | {_cell(t['error'] or '-')} | "
                     f"{t['log'] or '-'} |")
    if summary.get("plots"):
        lines += ["", "## Plots", ""]
        lines += [f"![{Path(p).stem}]({Path(p).name})" for p in summary["plots"]]
    return "\n".join(lines) + "\n"


def _yerr(iv: Mapping[str, Any]) -> list[list[float]]:
    """Error bar lengths below and above the mean (a zero-width interval may sit a rounding
    error past its mean; matplotlib refuses negative lengths)."""
    return [[max(0.0, iv["mean"] - iv["low"])], [max(0.0, iv["high"] - iv["mean"])]]


def write_plots(out_dir: Path, figures: Sequence[Mapping[str, Any]]) -> list[Path]:
    """success_rates.png (pooled Wilson, per-seed t), learning_curves.png, values.png."""
    from orchestrator.report import _plt

    plt = _plt()
    paths: list[Path] = []
    rates = [f for f in figures if f["kind"] == "rate"]
    if rates:
        fig, ax = plt.subplots(figsize=(max(5.0, 0.9 * len(rates) + 2), 4.0))
        for i, f in enumerate(rates):
            p, t = f["pooled"], f["interval"]
            ax.bar(i, p["mean"], color="tab:blue", alpha=0.55,
                   label="pooled, Wilson 95 %" if i == 0 else None)
            ax.errorbar(i - 0.12, p["mean"], yerr=_yerr(p),
                        fmt="none", ecolor="tab:blue", capsize=4)
            ax.errorbar(i + 0.12, t["mean"], yerr=_yerr(t),
                        fmt="D", color="black", ms=4, capsize=4,
                        label="per-seed mean, t 95 %" if i == 0 else None)
            ys = [e["rate"] for e in f["per_seed"]]
            ax.scatter([i + 0.3] * len(ys), ys, s=10, color="tab:orange", zorder=3,
                       label="seeds" if i == 0 else None)
        ax.set_xticks(range(len(rates)))
        ax.set_xticklabels([f"{f['stage']}\n{f['name']}" + (
            f"\n{f['grid_label']}" if f["grid_label"] != "-" else "") for f in rates],
            fontsize=7)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("success rate")
        ax.set_title("success rates over seeds (95 % intervals)")
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
        fig.tight_layout()
        paths.append(out_dir / "success_rates.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    curves = [f for f in figures if f["kind"] == "curve" and f["points"]]
    if curves:
        fig, ax = plt.subplots(figsize=(6.5, 4.0))
        for f in curves:
            label = f"{f['stage']}" + (f" {f['grid_label']}" if f["grid_label"] != "-" else "")
            for e in f["per_seed"]:
                ax.plot([x for x, _ in e["points"]], [y for _, y in e["points"]], lw=0.6,
                        alpha=0.3, color="grey")
            xs = [p["x"] for p in f["points"]]
            ms = [p["mean"] for p in f["points"]]
            lo = [max(0.0, p["mean"] - p["interval"]["low"]) for p in f["points"]]
            hi = [max(0.0, p["interval"]["high"] - p["mean"]) for p in f["points"]]
            ax.errorbar(xs, ms, yerr=[lo, hi], marker="o", capsize=3,
                        label=f"{label} (n={len(f['per_seed'])})")
        ax.set_xlabel("trials")
        ax.set_ylabel("autonomous success rate")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title("learning curves: mean over seeds, t 95 %")
        ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(out_dir / "learning_curves.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    panels: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for f in figures:
        if f["kind"] == "value":
            panels.setdefault((f["stage"], f["name"]), []).append(f)
    if panels:
        items = list(panels.items())[:16]
        cols = min(4, len(items))
        rows = math.ceil(len(items) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.8 * rows), squeeze=False)
        for ax, ((stage, name), fs) in zip(axes.ravel(), items, strict=False):
            for i, f in enumerate(fs):
                t = f["interval"]
                ys = [e["value"] for e in f["per_seed"]]
                ax.errorbar([i], [t["mean"]], yerr=_yerr(t),
                            fmt="D", color="black", capsize=5)
                ax.scatter([i + 0.15] * len(ys), ys, s=10, color="tab:orange", zorder=3)
            ax.set_xticks(range(len(fs)))
            ax.set_xticklabels([f["grid_label"] for f in fs], fontsize=6)
            ax.set_xlim(-0.5, len(fs) - 0.5)
            ax.set_title(f"{stage}: {name}", fontsize=8)
        for ax in axes.ravel()[len(items):]:
            ax.axis("off")
        fig.suptitle("values over seeds: mean with t 95 % (black), seeds (orange)", fontsize=9)
        fig.tight_layout()
        paths.append(out_dir / "values.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def write_summary(plan: SweepPlan, summary: dict[str, Any]) -> None:
    try:
        summary["plots"] = [str(p) for p in write_plots(plan.out_dir, summary["figures"])]
    except Exception as exc:  # noqa: BLE001 - a plot must not lose the summary
        summary["plots"] = []
        summary["plot_error"] = f"{type(exc).__name__}: {exc}"
    _write_json(plan.out_dir / "summary.json", summary)
    (plan.out_dir / "summary.md").write_text(summary_md(summary))


@contextlib.contextmanager
def _locked(out_dir: Path) -> Iterator[None]:
    """One sweep at a time per output directory."""
    out_dir.mkdir(parents=True, exist_ok=True)
    fd = os.open(out_dir / "sweep.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise SweepUsageError(f"another sweep is running in {out_dir}") from None
        yield
    finally:
        os.close(fd)


def run_sweep(plan: SweepPlan, runner: Runner, err: TextIO | None = None) -> dict[str, Any]:
    """Run what is not done yet, record every trial, write summary.json/.md and the plots."""
    err = err or sys.stderr
    started = time.time()
    with _locked(plan.out_dir):
        saved = _read_json(plan.out_dir / "sweep.json") or {}
        history = [*(saved.get("history") or []), {"argv": plan.argv, "started_at": _now()}]
        _write_json(plan.out_dir / "sweep.json", {**plan.spec_doc(), "history": history})
        existing = {t.trial_id: read_result(plan.out_dir, t.trial_id) for t in plan.trials}
        todo, skipped = plan_resume(plan.trials, existing)
        results: dict[str, dict[str, Any]] = {t.trial_id: dict(existing[t.trial_id] or {})
                                              for t in skipped}
        docs = {t.trial_id: read_docs(plan.out_dir, t) for t in skipped}
        resumed = {t.trial_id for t in skipped}
        progress = Progress(len(plan.trials), len(skipped), plan.workers, err)
        if skipped:
            err.write(f"sweep: {len(skipped)} trial(s) already done in {plan.out_dir}; "
                      f"running {len(todo)}\n")
        progress.show()
        if hasattr(runner, "on_ready"):  # the real thread count, once the cluster is up
            runner.on_ready = lambda n: (setattr(progress, "workers", max(1, n)),
                                         progress.show())
        interrupted = False
        try:
            if todo:
                with contextlib.closing(iter(runner(todo))) as it:
                    for t, res in it:
                        res = dict(res)
                        tdocs = res.pop("docs", None)
                        tdocs = tdocs if tdocs is not None else read_docs(plan.out_dir, t)
                        for stage, doc in tdocs.items():  # a worker on another file system
                            path = t.dir / f"{stage}.json"
                            if not path.exists():
                                _write_json(path, doc)
                        _write_json(t.dir / RESULT, res)
                        results[t.trial_id], docs[t.trial_id] = res, tdocs
                        progress.finished(res)
                        note = f"{t.trial_id} {res.get('status')}"
                        if res.get("status") != "done":
                            note += f": {_cell(res.get('error'), 160)}"
                        progress.show(note)
        except KeyboardInterrupt:
            interrupted = True
            raise
        finally:
            for t in todo:  # cut short while running: its directory says so
                r = results.get(t.trial_id) or read_result(plan.out_dir, t.trial_id)
                if t.trial_id not in results and r and r.get("status") == "running":
                    results[t.trial_id] = {**r, "status": "interrupted"}
            summary = build_summary(plan, results, docs, resumed, started, time.time(),
                                    getattr(runner, "info", None), interrupted)
            summary["history"] = history
            write_summary(plan, summary)
            err.write(f"sweep: summary in {plan.out_dir / 'summary.md'}\n")
    return summary


# ---------------------------------------------------------------------------------------
# The exit code (the command line is orchestrator/cli/sweep.py)
# ---------------------------------------------------------------------------------------


def exit_code(summary: Mapping[str, Any]) -> int:
    c = summary["counts"]
    return 0 if c["done"] == c["total"] else 1
