"""What a sweep is: its seeds, stages, ``--set`` and ``--grid`` checked against the stages'
own parsers, and the trials they make (a pure value each, so a Dask task is a function of
its spec alone). Trial ids are directory names, stable across runs, so a resumed sweep
finds its trials again.
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import hashlib
import io
import itertools
import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.common import config as cfgmod
from services.common.errors import ConfigError, ScaffoldError

PROJECT_ROOT = Path(__file__).resolve().parents[2]
SECTIONS = cfgmod.SECTIONS  # each service's config section and dataclass
# stage options the sweep sets itself for every trial
RESERVED = frozenset({"seed", "seeds", "json", "no_launch", "ns", "endpoint", "data_dir",
                      "runs_dir", "set", "config", "topology", "no_report"})
# stages that evaluate one generated demonstration per seed: a trial evaluates its own seed's
SEEDED_DEMOS = frozenset({"imitation-eval"})
# SCAFFOLD_* variables that name one stack; each trial has its own
BUS_ENV = frozenset({"SCAFFOLD_ENDPOINT", "SCAFFOLD_NS", "SCAFFOLD_DATA_DIR", "SCAFFOLD_CONFIG"})
MAX_TRIALS = 10_000
_TRUE = ("1", "true", "yes", "on")
_FALSE = ("0", "false", "no", "off")


class SweepUsageError(ScaffoldError):
    """A bad command line (seeds, stages, --set, --grid): exit 2."""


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
