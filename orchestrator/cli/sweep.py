"""``scaffold sweep``: the command line of the orchestrator/sweep/ package.

It validates the command line into a plan, giving the sweep the parsers of ``scaffold run``'s
stages (a stage option must satisfy them), and runs it on Dask; orchestrator/sweep/ knows no
CLI. Usage errors exit 2, a sweep with a failed trial exits 1.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import re
import sys
import uuid
from pathlib import Path
from typing import Any, TextIO

from orchestrator.cli.connect import Connector
from orchestrator.cli.parser import STAGES, stage_parsers
from orchestrator.sweep import (
    BUS_ENV,
    DaskRunner,
    SweepPlan,
    SweepUsageError,
    _read_json,
    build_trials,
    exit_code,
    parse_assignment,
    parse_grid_item,
    parse_seeds,
    parse_stages,
    run_sweep,
    settings_for,
)
from services.common.errors import ConfigError


def _new_out_dir(root: Path) -> Path:
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    for n in range(100):
        path = root / (f"sweep-{stamp}" if n == 0 else f"sweep-{stamp}-{n}")
        if not path.exists():
            return path
    raise SweepUsageError(f"cannot make a sweep directory under {root}")


def _startup_timeout(topology: str | None) -> float:
    from deploy import compose

    try:
        topo = compose.load_topology(topology or compose.DEFAULT_TOPOLOGY)
    except ConfigError as exc:
        raise SweepUsageError(f"--topology: {exc}") from exc
    return sum(p.ready.timeout_s for p in topo.processes) + 30.0


def plan_from_args(args: argparse.Namespace) -> SweepPlan:
    """Validate the command line into a plan; a resumed sweep fills in what was not given."""
    for opt in ("endpoint", "ns", "data_dir"):
        if getattr(args, opt, None):
            raise SweepUsageError(f"--{opt.replace('_', '-')}: every trial has its own "
                                  "(sweep does not take it)")
    if args.resume and args.out and Path(args.resume).resolve() != Path(args.out).resolve():
        raise SweepUsageError("--resume and --out name different directories")
    saved: dict[str, Any] = {}
    if args.resume:
        out_dir = Path(args.resume).resolve()
        saved = _read_json(out_dir / "sweep.json") or {}
        if not saved:
            raise SweepUsageError(f"--resume {args.resume}: no sweep.json there")
    elif args.out:
        out_dir = Path(args.out).resolve()
        saved = _read_json(out_dir / "sweep.json") or {}
    else:
        out_dir = _new_out_dir(Path("runs").resolve())
    stages_text = args.stages or ",".join(saved.get("stages") or [])
    if not stages_text:
        raise SweepUsageError("STAGES is required (e.g. calibrate or guided-grasp,"
                              "autonomous-grasp)")
    stages = parse_stages(stages_text, STAGES)
    if args.seeds:
        seeds = parse_seeds(args.seeds)
    elif saved.get("seeds"):
        seeds = [int(s) for s in saved["seeds"]]
    else:
        raise SweepUsageError("--seeds is required (e.g. --seeds 100-109)")
    settings: dict[str, str] = {}
    given = list(args.set or []) or [f"{k}={v}" for k, v in (saved.get("set") or {}).items()]
    for item in given:
        k, v = parse_assignment(item, "--set")
        if k in settings:
            raise SweepUsageError(f"--set {k} given twice")
        settings[k] = v
    grid: dict[str, list[str]] = {}
    gitems = list(args.grid or []) or [f"{k}={'|'.join(v)}"
                                       for k, v in (saved.get("grid") or {}).items()]
    for item in gitems:
        k, vals = parse_grid_item(item)
        if k in grid:
            raise SweepUsageError(f"--grid {k} given twice")
        grid[k] = vals
    if args.workers < 1:
        raise SweepUsageError("--workers must be >= 1")
    if not args.trial_timeout > 0:
        raise SweepUsageError("--trial-timeout must be > 0")
    if args.scheduler and not re.match(r"^(tcp|tls|inproc|ucx|ws|wss)://\S+$", args.scheduler):
        raise SweepUsageError(f"--scheduler {args.scheduler!r}: want tcp://HOST:PORT")
    config = args.config or os.environ.get("SCAFFOLD_CONFIG")
    if config:
        if not Path(config).is_file():
            raise SweepUsageError(f"--config: no such file {config}")
        config = str(Path(config).resolve())
    topology = str(Path(args.topology).resolve()) if getattr(args, "topology", None) else None
    base_env = {k: v for k, v in os.environ.items()
                if k.startswith("SCAFFOLD_") and k not in BUS_ENV}
    sweep_id = uuid.uuid4().hex[:6]
    parsers = stage_parsers()
    set_env = settings_for(settings, {s: parsers[s] for s in stages})[1]
    trials = build_trials(stages, seeds, settings, grid, parsers, out_dir=out_dir,
                          sweep_id=sweep_id,
                          base_env=base_env, stage_timeout_s=args.trial_timeout,
                          startup_timeout_s=_startup_timeout(topology), topology=topology,
                          config=config, cwd=os.getcwd())
    return SweepPlan(stages=stages, seeds=seeds, settings=settings, grid=grid, out_dir=out_dir,
                     trials=trials, workers=args.workers, scheduler=args.scheduler,
                     dashboard=args.dashboard, trial_timeout_s=args.trial_timeout,
                     topology=topology, config=config, env={**base_env, **set_env},
                     argv=["scaffold", *(getattr(args, "argv", None) or [])],
                     sweep_id=sweep_id)


def sweep(args: argparse.Namespace, out: TextIO, _connect: Connector) -> int:
    err = sys.stderr
    try:
        plan = plan_from_args(args)
    except (SweepUsageError, ConfigError) as exc:
        print(f"error: {exc}", file=err)
        return 2
    runner = DaskRunner(plan.workers, plan.scheduler, plan.dashboard, err)
    try:
        summary = run_sweep(plan, runner, err)
    except SweepUsageError as exc:
        print(f"error: {exc}", file=err)
        return 2
    except Exception as exc:  # noqa: BLE001 - e.g. no scheduler at --scheduler; summary written
        print(f"error: the sweep stopped: {type(exc).__name__}: {exc}", file=err)
        return 1
    if args.json:
        out.write(json.dumps(summary, indent=2, default=str) + "\n")
    else:
        c = summary["counts"]
        out.write(f"sweep {summary['status']}: {c['done']} done, {c['failed']} failed of "
                  f"{c['total']} trials\nsummary: {plan.out_dir / 'summary.md'}\n")
    return exit_code(summary)
