"""Curriculum benchmark: ``scaffold run curriculum`` end to end on a fresh data directory.

Every stage of both halves runs (nothing to resume from); the command starts its own stack
(the embedded default) on a free port and namespace and stops it at the end. The goal is
10 minutes on 2 cores, headless. Prints the wall time of every stage.

    python -m bench.curriculum [--keep DIR] [--json] [-- extra scaffold run args]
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

GOAL_S = 600.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(data_dir: Path, extra: list[str]) -> dict:
    exe = str(Path(sys.executable).with_name("scaffold"))
    cmd = [exe, "run", "curriculum", "--json", "--data-dir", str(data_dir), "--runs-dir",
           str(data_dir / "runs"), "--ns", f"bc{uuid.uuid4().hex[:8]}", "--endpoint",
           f"tcp/127.0.0.1:{_free_port()}", *extra]
    t0 = time.monotonic()
    proc = subprocess.run(cmd, capture_output=True, text=True,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
    wall = time.monotonic() - t0
    if proc.returncode != 0:
        return {"ok": False, "wall_s": wall, "returncode": proc.returncode,
                "stderr_tail": proc.stderr[-3000:]}
    doc = json.loads(proc.stdout)
    return {"ok": True, "wall_s": wall, "curriculum_s": doc.get("wall_s"),
            "stages": doc.get("stages"), "imitate": doc.get("imitate"),
            "explore": doc.get("explore"), "run_dir": doc.get("run_dir"),
            "cpu_count": os.cpu_count()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench.curriculum")
    ap.add_argument("--keep", help="use (and keep) this fresh data directory")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("extra", nargs="*", help="more `scaffold run curriculum` arguments")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_curriculum_") as tmp:
        data_dir = Path(args.keep) if args.keep else Path(tmp)
        if data_dir.exists() and any(data_dir.iterdir()) and args.keep:
            print(f"{data_dir} is not empty: the benchmark needs a fresh data directory")
            return 2
        out = run(data_dir, args.extra)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0 if out["ok"] else 1
    if not out["ok"]:
        print(f"curriculum FAILED after {out['wall_s']:.0f} s (exit {out['returncode']}):\n"
              f"{out['stderr_tail']}")
        return 1
    verdict = "met" if out["wall_s"] <= GOAL_S else "missed"
    print(f"curriculum end to end: {out['wall_s']:.0f} s wall (goal <= {GOAL_S:.0f} s: "
          f"{verdict}), {out['cpu_count']} cores")
    for s in out["stages"] or []:
        print(f"  {s['stage']:<17} {'ran' if s['ran'] else 'skipped':<8} {s['wall_s']:6.0f} s")
    im = out.get("imitate")
    if im:
        print(f"  imitation: success {im['success']}; plan "
              + ", ".join(f"{p['behavior']}{tuple(p['params_cm'])}" for p in im["plan"])
              + f"; errors (cm) {im['errors_cm']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
