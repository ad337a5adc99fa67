"""Soak: a stack running stages in a loop for a long time must not grow: ``python -m bench
soak --minutes 30``.

A composed stack (router + five services, own loopback port, namespace and data dir) is
calibrated, then runs guided-grasp, train-handles and autonomous-grasp (one grasp each) in a
loop as a user would (``python -m orchestrator.cli run ...``) for ``--minutes``. Every
``--interval`` seconds each process is sampled from /proc: resident memory (VmRSS) and open
file descriptors; the processes are the router, every service, the stage runner (whichever
CLI run is going; a new process each stage) and this process (which hosts the compose
supervisor). Per process the report gives start and end values and the least-squares slope
over the run after a warm-up (``--warmup-s``, at most a third of the run): memory in MB per
hour, descriptors per hour. A leak shows as a slope that does not fall as the run gets
longer; goals: below 10 MB/h and 5 descriptors/h for every long-lived process. Each
process's samples are in the JSON as ``series`` ([t_s, pid, rss_mb, fds] rows).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from bench.record import record_if
from bench.stackrun import CALIBRATE, CliProcess, Target, run_cli, start_stack, whole

RUNNER = "stage runner"
SELF = "supervisor (this process)"
LOOP = (["run", "guided-grasp", "--orientations", "1"],
        ["run", "train-handles", "--objects", "mug"],
        ["run", "autonomous-grasp", "--eval-yaws", "30"])
RSS_GOAL_MB_H = 10.0
FD_GOAL_H = 5.0


def read_proc(pid: int) -> tuple[float, int] | None:
    """(VmRSS in MB, open descriptors) of a live process; None once it is gone."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            rss_kb = next((int(line.split()[1]) for line in fh if line.startswith("VmRSS:")),
                          None)
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (FileNotFoundError, ProcessLookupError, PermissionError, StopIteration):
        return None
    if rss_kb is None:
        return None
    return rss_kb / 1024.0, fds


def slope_per_hour(t_s: list[float], y: list[float]) -> float | None:
    """Least-squares slope of y over time, per hour (None with fewer than 3 samples)."""
    if len(t_s) < 3 or max(t_s) - min(t_s) <= 0:
        return None
    a = np.polyfit(np.asarray(t_s) / 3600.0, np.asarray(y, dtype=np.float64), 1)
    return float(a[0])


class Sampler(threading.Thread):
    """Samples every process of the stack, the current stage runner and this process."""

    def __init__(self, stack: Any, interval_s: float) -> None:
        super().__init__(name="soak-sampler", daemon=True)
        self.stack = stack
        self.interval_s = interval_s
        self.runner_pid: int | None = None
        self.samples: dict[str, list[tuple[float, int, float, int]]] = {}
        self.t0 = time.monotonic()
        self._stop_evt = threading.Event()

    def sample_once(self) -> None:
        t = time.monotonic() - self.t0
        targets = {p["name"]: p["pid"] for p in self.stack.status()["processes"] if p["pid"]}
        targets[SELF] = os.getpid()
        if self.runner_pid:
            targets[RUNNER] = self.runner_pid
        for name, pid in targets.items():
            got = read_proc(int(pid))
            if got is not None:
                self.samples.setdefault(name, []).append((t, int(pid), got[0], got[1]))

    def run(self) -> None:
        while not self._stop_evt.is_set():
            self.sample_once()
            self._stop_evt.wait(self.interval_s)

    def stop(self) -> None:
        self._stop_evt.set()
        self.join(5.0)
        self.sample_once()


def per_process(samples: dict[str, list[tuple[float, int, float, int]]], warmup_s: float
                ) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for name, rows in samples.items():
        kept = [r for r in rows if r[0] >= warmup_s] or rows
        t = [r[0] for r in kept]
        out[name] = {
            "n_samples": len(rows), "n_fitted": len(kept),
            "pids": sorted({r[1] for r in rows}),
            "rss_start_mb": round(rows[0][2], 1), "rss_end_mb": round(rows[-1][2], 1),
            "rss_max_mb": round(max(r[2] for r in rows), 1),
            "rss_slope_mb_per_h": _round(slope_per_hour(t, [r[2] for r in kept])),
            "fd_start": rows[0][3], "fd_end": rows[-1][3],
            "fd_slope_per_h": _round(slope_per_hour(t, [float(r[3]) for r in kept])),
            "series": [[round(r[0], 1), r[1], round(r[2], 1), r[3]] for r in rows]}
    return out


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 2)


def measure(minutes: float, interval_s: float = 10.0, warmup_s: float = 120.0,
            seed: int = 100, keep: Path | None = None, stage_deadline_s: float = 300.0
            ) -> dict[str, Any]:
    """Run the loop for ``minutes`` (after calibration), sampling; stop and summarise."""
    with tempfile.TemporaryDirectory(prefix="scaffold_soak_") as tmp:
        root = keep or Path(tmp)
        ns = f"soak{uuid.uuid4().hex[:8]}"
        data = root / "data"
        stack = start_stack(ns, data)
        target = Target(ns, stack.endpoint, data, root / "out")
        stages: list[dict[str, Any]] = []
        try:
            cal = run_cli([*CALIBRATE, "--json", "--no-launch", "--no-report"], target,
                          "calibrate", stage_deadline_s * 2)
            if cal.rc != 0:
                raise RuntimeError(f"calibration failed (exit {cal.rc}): {cal.stderr[-500:]}")
            sampler = Sampler(stack, interval_s)
            sampler.start()
            end = sampler.t0 + 60.0 * minutes
            i = 0
            while time.monotonic() < end:
                args = [*LOOP[i % len(LOOP)], "--json", "--no-launch", "--no-report",
                        "--seed", str(seed + i // len(LOOP))]
                proc = CliProcess(args, target, f"{i:04d}-{args[1]}")
                sampler.runner_pid = proc.pid
                run = proc.finish(stage_deadline_s)
                sampler.runner_pid = None
                stages.append({"stage": args[1], "rc": run.rc, "wall_s": round(run.wall_s, 1),
                               "hung": run.hung})
                i += 1
            sampler.stop()
            wall = time.monotonic() - sampler.t0
            restarts = {p["name"]: p["restarts"] for p in stack.status()["processes"]}
            whole_at_end = whole(stack.status())
        finally:
            stack.stop()
    warm = min(warmup_s, wall / 3.0)
    procs = per_process(sampler.samples, warm)
    long_lived = [n for n in procs if n != RUNNER]
    met = all((procs[n]["rss_slope_mb_per_h"] or 0.0) < RSS_GOAL_MB_H
              and (procs[n]["fd_slope_per_h"] or 0.0) < FD_GOAL_H for n in long_lived)
    return {"minutes": round(wall / 60.0, 2), "interval_s": interval_s,
            "warmup_excluded_s": round(warm, 1), "processes": procs,
            "stages": {"n": len(stages), "ok": sum(s["rc"] == 0 for s in stages),
                       "failed": sum(s["rc"] not in (0, None) for s in stages),
                       "hung": sum(s["hung"] for s in stages)},
            "stage_runs": stages, "restarts": restarts, "whole_at_end": whole_at_end,
            "goal": f"RSS slope < {RSS_GOAL_MB_H:g} MB/h and FD slope < {FD_GOAL_H:g}/h for "
                    "every long-lived process", "met": met}


def print_summary(out: dict[str, Any], file: Any = sys.stderr) -> None:
    lines = [f"soak: {out['minutes']:.1f} min, {out['stages']['n']} stages "
             f"({out['stages']['ok']} ok, {out['stages']['failed']} failed, "
             f"{out['stages']['hung']} hung), warm-up {out['warmup_excluded_s']:.0f} s "
             f"excluded; restarts {out['restarts']}",
             f"{'process':28} {'RSS start':>9} {'end':>7} {'MB/h':>8} {'FD start':>8} "
             f"{'end':>5} {'FD/h':>7}   goal < {RSS_GOAL_MB_H:g} MB/h, < {FD_GOAL_H:g} FD/h"]
    for name, p in out["processes"].items():
        def f(x: float | None) -> str:
            return "-" if x is None else f"{x:.1f}"

        ok = "" if name == RUNNER else (
            "met" if (p["rss_slope_mb_per_h"] or 0) < RSS_GOAL_MB_H
            and (p["fd_slope_per_h"] or 0) < FD_GOAL_H else "NOT MET")
        lines.append(f"{name:28} {p['rss_start_mb']:9.1f} {p['rss_end_mb']:7.1f} "
                     f"{f(p['rss_slope_mb_per_h']):>8} {p['fd_start']:8d} {p['fd_end']:5d} "
                     f"{f(p['fd_slope_per_h']):>7}   {ok}")
    print("\n".join(lines), file=file, flush=True)


def result_doc(out: dict[str, Any], command: str) -> dict[str, Any]:
    figs: list[dict[str, Any]] = []
    for name, p in out["processes"].items():
        if p["rss_slope_mb_per_h"] is None:
            continue
        runner = name == RUNNER
        figs.append({"name": f"{name}: RSS slope ({p['rss_start_mb']:.0f} -> "
                             f"{p['rss_end_mb']:.0f} MB)", "kind": "continuous",
                     "per_seed": [{"seed": 0, "value": p["rss_slope_mb_per_h"]}],
                     "unit": "MB/h", "goal": None if runner else f"< {RSS_GOAL_MB_H:g}",
                     "met": None if runner else p["rss_slope_mb_per_h"] < RSS_GOAL_MB_H,
                     "note": "a new process each stage" if runner else None})
        figs.append({"name": f"{name}: FD slope ({p['fd_start']} -> {p['fd_end']})",
                     "kind": "continuous",
                     "per_seed": [{"seed": 0, "value": p["fd_slope_per_h"] or 0.0}],
                     "unit": "/h", "goal": None if runner else f"< {FD_GOAL_H:g}",
                     "met": None if runner else (p["fd_slope_per_h"] or 0.0) < FD_GOAL_H})
    st = out["stages"]
    figs.append({"name": "stages run", "kind": "text",
                 "text": f"{st['n']} ({st['ok']} ok, {st['failed']} failed, {st['hung']} hung)"
                         f"; restarts {out['restarts']}"})
    return {"id": "soak", "title": f"Soak: {out['minutes']:.0f} min of stages in a loop, "
            "memory and descriptors per process", "section": "performance", "paper": None,
            "goal": out["goal"], "command": command, "seeds": [], "figures": figs,
            "notes": f"slopes fitted after the first {out['warmup_excluded_s']:.0f} s, "
                     f"sampled every {out['interval_s']:g} s"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench soak", description=__doc__.split(
        "\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--interval", type=float, default=10.0, help="seconds between samples")
    ap.add_argument("--warmup-s", type=float, default=120.0,
                    help="left out of the slopes (at most a third of the run)")
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--keep", type=Path, help="keep the stack's data and outputs here")
    ap.add_argument("--json", action="store_true", help="(the output is always JSON)")
    ap.add_argument("--record", action="store_true", help="store docs/results/soak.json")
    args = ap.parse_args(argv)
    out = measure(args.minutes, args.interval, args.warmup_s, args.seed, args.keep)
    print(json.dumps(out, indent=2))
    print_summary(out)
    record_if(args, lambda: result_doc(out, f"python -m bench soak --minutes {args.minutes:g}"))
    return 0 if out["met"] and out["stages"]["hung"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
