"""Curriculum benchmark: ``scaffold run curriculum`` end to end on a fresh data directory.

Every stage of both halves runs (nothing to resume from); the command starts its own stack
(the embedded default) on a free port and namespace and stops it at the end. The goal is
5 minutes on 2 idle cores, headless. Prints the wall time of every stage and what the sim
did in it; ``--record`` stores docs/results/curriculum_time.json with the run's figures, and
``--before`` an earlier commit's run on the same machine beside them.

    python -m bench.curriculum [--keep DIR] [--json] [--record] [-- extra scaffold run args]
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

from bench.record import write

GOAL_S = 300.0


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
    return summarise(json.loads(proc.stdout), wall)


def summarise(doc: dict, wall: float | None = None) -> dict:
    """What the benchmark keeps of a ``scaffold run curriculum --json`` document."""
    keep = ("stages", "imitate", "explore", "guided", "autonomous", "handles", "run_dir")
    return {"ok": True, "wall_s": doc.get("wall_s") if wall is None else wall,
            "curriculum_s": doc.get("wall_s"), **{k: doc.get(k) for k in keep},
            "cpu_count": os.cpu_count()}


def _stage_text(out: dict) -> str:
    return ", ".join(f"{s['stage']} {s['wall_s']:.0f}" for s in out.get("stages") or []
                     if s.get("ran"))


def result_doc(out: dict, seed: int, command: str, before: dict | None,
               before_commit: str | None) -> dict:
    """docs/results/curriculum_time.json: the wall time and the run's figures."""
    def rate(o: dict, half: str) -> dict:
        return {"seed": seed, "k": int(o[half]["lifted"]), "n": int(o[half]["n"])}

    wall = {"name": "wall time of the curriculum tree (s per stage: " + _stage_text(out) + ")",
            "kind": "continuous", "unit": "s",
            "per_seed": [{"seed": seed, "value": round(float(out["curriculum_s"]), 1)}],
            "goal": f"<= {GOAL_S:.0f} s", "met": bool(out["curriculum_s"] <= GOAL_S)}
    if before:
        wall["note"] = (f"before ({before_commit}, same machine, same day): "
                        f"{before['curriculum_s']:.0f} s ({_stage_text(before)})")
    im = out["imitate"]
    figs = [wall,
            {"name": "its fig8 imitation, strict evaluation", "kind": "rate",
             "per_seed": [{"seed": seed, "k": int(bool(im["success"])), "n": 1}],
             "note": "waypoint errors (cm) " + ", ".join(f"{e:.2f}" for e in im["errors_cm"])
             + (("; before " + ", ".join(f"{e:.2f}" for e in before["imitate"]["errors_cm"]))
                if before and before.get("imitate") else "")},
            {"name": "its grasp half: guided grasps lifted (ground truth)", "kind": "rate",
             "per_seed": [rate(out, "guided")]},
            {"name": "its grasp half: autonomous grasps of the mug lifted (ground truth)",
             "kind": "rate", "per_seed": [rate(out, "autonomous")]}]
    h = out.get("handles") or {}
    if h.get("training") and h.get("novel"):
        figs.append({"name": "its grasp half: handle-voxel F1, taught object / 6 novel objects",
                     "kind": "text", "text": f"{h['training']['f1']:.2f} / {h['novel']['f1']:.2f}"})
    if before:
        for f, half in ((figs[2], "guided"), (figs[3], "autonomous")):
            f["note"] = f"before {before[half]['lifted']}/{before[half]['n']}"
    return {"id": "curriculum_time", "section": "imitation",
            "title": "scaffold run curriculum end to end on a fresh data directory (every "
                     "stage of both halves)", "paper": None, "goal": f"<= {GOAL_S:.0f} s on 2 "
            "idle cores", "command": command, "seeds": [seed], "figures": figs,
            "notes": "One run on one held-out seed: a timing, not a rate."}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench.curriculum")
    ap.add_argument("--keep", help="use (and keep) this fresh data directory")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--from", dest="source", type=Path,
                    help="summarise this `scaffold run curriculum --json` output instead of "
                         "running one")
    ap.add_argument("--before", type=Path, help="an earlier commit's curriculum JSON on this "
                    "machine, shown beside the figures")
    ap.add_argument("--before-commit", default=None)
    ap.add_argument("--seed", type=int, default=101, help="the run's seed (held out: >= 100)")
    ap.add_argument("--record", action="store_true",
                    help="store docs/results/curriculum_time.json")
    ap.add_argument("extra", nargs="*", help="more `scaffold run curriculum` arguments")
    args = ap.parse_args(argv)
    if args.source:
        out = summarise(json.loads(args.source.read_text()))
    else:
        with tempfile.TemporaryDirectory(prefix="bench_curriculum_") as tmp:
            data_dir = Path(args.keep) if args.keep else Path(tmp)
            if data_dir.exists() and any(data_dir.iterdir()) and args.keep:
                print(f"{data_dir} is not empty: the benchmark needs a fresh data directory")
                return 2
            out = run(data_dir, [*args.extra, "--seed", str(args.seed)])
    if out["ok"] and args.record:
        before = summarise(json.loads(args.before.read_text())) if args.before else None
        command = ("scaffold run curriculum --seed " + str(args.seed)
                   + " --json (python -m bench.curriculum --seed " + str(args.seed) + ")")
        print(write(result_doc(out, args.seed, command, before, args.before_commit)),
              file=sys.stderr)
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
        sim = s.get("sim") or {}
        print(f"  {s['stage']:<17} {'ran' if s['ran'] else 'skipped':<8} {s['wall_s']:6.0f} s"
              + (f"  sim {sim.get('sim_s', 0):.0f} s, waiting for force_control "
                 f"{sim.get('lockstep_wait_s', 0):.0f} s, held {sim.get('held_s', 0):.0f} s, "
                 f"{sim.get('frames', 0)} frames" if sim else ""))
    im = out.get("imitate")
    if im:
        print(f"  imitation: success {im['success']}; plan "
              + ", ".join(f"{p['behavior']}{tuple(p['params_cm'])}" for p in im["plan"])
              + f"; errors (cm) {im['errors_cm']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
