"""Motionese against continuous demonstrations, and pause-detection F1 (the imitation figures).

On a fresh data directory (or ``--data-dir`` holding an effect model already): the effect
model is learned first (``scaffold run explore``), then ``scaffold run imitation-eval``
imitates N seeded random demonstrations (services.common.demo.random_demo), each shown
once with sub-goal pauses and once continuous. Success = the object, by ground truth after
each step, passed every true waypoint of the tutor in order (visible ones within 3 cm).
Pause F1: detected against the tutor's true pauses, matched by interval overlap (one to
one, largest overlap first), pooled over the demonstrations with pauses.

    python -m bench.imitation [--n 10] [--data-dir DIR] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

from deploy.compose import Stack


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _scaffold(stack: Stack, data_dir: Path, args: list[str]) -> dict:
    exe = str(Path(sys.executable).with_name("scaffold"))
    cmd = [exe, *args, "--json", "--no-launch", "--ns", stack.ns, "--endpoint",
           stack.endpoint, "--data-dir", str(data_dir), "--runs-dir", str(data_dir / "runs")]
    proc = subprocess.run(cmd, capture_output=True, text=True,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed ({proc.returncode}): "
                           f"{proc.stderr[-2000:]}")
    return json.loads(proc.stdout)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench.imitation")
    ap.add_argument("--n", type=int, default=10)
    ap.add_argument("--data-dir", help="a data directory with an effect model already")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_imitation_") as tmp:
        data_dir = Path(args.data_dir or tmp).resolve()
        stack = Stack(f"bi{uuid.uuid4().hex[:8]}", f"tcp/127.0.0.1:{_free_port()}", data_dir)
        t0 = time.monotonic()
        stack.start(wait=True, timeout=180)
        try:
            explore = None
            if not args.data_dir:
                explore = _scaffold(stack, data_dir, ["run", "explore"])
            ev = _scaffold(stack, data_dir, ["run", "imitation-eval", "--n", str(args.n)])
        finally:
            stack.stop()
        wall = time.monotonic() - t0
    out = {"n": args.n, "success_with_pauses": ev["success_with_pauses"],
           "success_continuous": ev["success_continuous"],
           "pause_f1_pooled": ev["pause_f1_pooled"], "rows": ev["rows"],
           "explore": None if explore is None else {k: explore.get(k) for k in (
               "n_samples", "by_behavior", "metrics", "wall_s")},
           "wall_s": round(wall, 1), "run_dir": ev.get("run_dir")}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0

    def pct(x: float | None) -> str:
        return "-" if x is None else f"{x:.0%}"

    f1 = out["pause_f1_pooled"]
    print(f"imitation over {args.n} random demonstrations: with pauses "
          f"{pct(out['success_with_pauses'])} (goal >= 90%), continuous "
          f"{pct(out['success_continuous'])}; pause F1 "
          f"{'-' if f1 is None else f'{f1:.3f}'} (goal >= 0.95); {wall:.0f} s")
    if out["explore"]:
        e = out["explore"]
        print(f"  effect model from {e['n_samples']} samples {e['by_behavior']} "
              f"({e['wall_s']:.0f} s)")
    print(f"  report: {out['run_dir']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
