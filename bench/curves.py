"""Scaffolded against self-explored learning curves, from two sweeps' stage results.

``python -m bench.curves --scaffold runs/sweep-curve-scaffold --self runs/sweep-baseline``
pools each curve's points over the seeds (k/n summed at each trial count, the Wilson 95 %
interval), plots both (``--fig``) and writes the figure group (``--out``, a
docs/results/*.json file, see bench/results.py). A trials-to-80 % figure is given only
for a curve that reached 80 %; the ratio only when both did, else its lower bound or
"not reached in N" with the best rate reached.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from orchestrator.report import fig_learning_curve
from orchestrator.stages.judge import trials_to_reach

STAGES = {"scaffolded": "guided-grasp", "self-explored": "self-explore"}


def seed_curves(sweep: Path, stage: str) -> dict[int, list[dict[str, Any]]]:
    """seed -> its curve points, from each trial's <stage>.json."""
    out: dict[int, list[dict[str, Any]]] = {}
    for res in sorted(sweep.glob("trials/*/result.json")):
        rec = json.loads(res.read_text())
        doc = res.parent / f"{stage}.json"
        if not doc.exists():
            continue
        curve = json.loads(doc.read_text()).get("curve") or []
        if curve:
            out[int(rec["seed"])] = curve
    return out


def pooled(curves: dict[int, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """One point per trial count: k, n and the judged count summed over the seeds there."""
    by: dict[int, dict[str, Any]] = {}
    for pts in curves.values():
        for p in pts:
            q = by.setdefault(int(p["trials"]), {"trials": int(p["trials"]), "k": 0, "n": 0,
                                                 "judged_k": 0, "seeds": 0})
            q["k"] += int(p["k"])
            q["n"] += int(p["n"])
            q["judged_k"] += int(p.get("judged_k", 0))
            q["seeds"] += 1
    out = []
    for t in sorted(by):
        q = by[t]
        q["rate"] = q["k"] / max(q["n"], 1)
        q["judged_rate"] = q["judged_k"] / max(q["n"], 1)
        out.append(q)
    return out


def reach_text(name: str, pts: Sequence[dict[str, Any]]) -> tuple[str, int | None]:
    n80 = trials_to_reach([(p["trials"], p["rate"]) for p in pts])
    if not pts:
        return f"{name}: no curve", None
    if n80 is not None:
        return f"{name}: 80 % after {n80} trials", n80
    best = max(pts, key=lambda p: p["rate"])
    return (f"{name}: not reached in {pts[-1]['trials']} trials (best {best['rate']:.0%}, "
            f"{best['k']}/{best['n']} after {best['trials']})"), None


def group(curves: dict[str, dict[int, list[dict[str, Any]]]], command: str, commit: str
          ) -> dict[str, Any]:
    figures: list[dict[str, Any]] = []
    texts, reach = [], {}
    for name, per_seed in curves.items():
        pts = pooled(per_seed)
        text, n80 = reach_text(name, pts)
        texts.append(text)
        reach[name] = (n80, pts)
        for p in pts:
            rows = [{"seed": s, "k": int(q["k"]), "n": int(q["n"])}
                    for s, c in sorted(per_seed.items()) for q in c
                    if int(q["trials"]) == p["trials"]]
            figures.append({"name": f"{name}: lifted after {p['trials']} trials (ground truth)",
                            "kind": "rate", "per_seed": rows})
    (ns, _), (ne, e_pts) = reach["scaffolded"], reach["self-explored"]
    if ns and ne:
        ratio = f"{ne / ns:.1f}x fewer trials with scaffolding"
    elif ns and e_pts:
        ratio = (f">= {e_pts[-1]['trials'] / ns:.1f}x fewer trials with scaffolding "
                 "(self-exploration did not reach 80 %)")
    else:
        ratio = "no ratio: " + "; ".join(texts)
    figures.append({"name": "trials to 80 % autonomous success", "kind": "text",
                    "text": "; ".join(texts), "goal": "both reach 80 %",
                    "met": bool(ns and ne)})
    figures.append({"name": "scaffolding against self-exploration", "kind": "text",
                    "text": ratio, "goal": ">= 5x fewer trials", "met": bool(
                        ns and ne and ne / ns >= 5)})
    seeds = sorted({s for c in curves.values() for s in c})
    return {"id": "learning_curves", "section": "grasp",
            "title": "Scaffolded against fair self-exploration: autonomous mug grasps at the "
                     "evaluation yaws against the number of trials",
            "paper": "Fig. 5: scaffolded learning reaches success in fewer trials",
            "goal": None, "command": command, "commit": commit,
            "date": _dt.date.today().isoformat(), "seeds": seeds,
            "dev_seeds": any(s < 100 for s in seeds), "figures": figures}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.curves", description=__doc__)
    ap.add_argument("--scaffold", type=Path, required=True, help="sweep dir of guided-grasp")
    ap.add_argument("--self", dest="self_dir", type=Path, required=True,
                    help="sweep dir of self-explore")
    ap.add_argument("--fig", type=Path, default=Path("docs/figures/learning_curves.png"))
    ap.add_argument("--out", type=Path, help="write the figure group here (docs/results/...)")
    ap.add_argument("--command", default="", help="the sweeps' commands, for the record")
    args = ap.parse_args(argv)
    curves = {"scaffolded": seed_curves(args.scaffold, STAGES["scaffolded"]),
              "self-explored": seed_curves(args.self_dir, STAGES["self-explored"])}
    if not any(curves.values()):
        print("no curve found in either sweep (each trial's <stage>.json)", file=sys.stderr)
        return 2
    args.fig.parent.mkdir(parents=True, exist_ok=True)
    fig_learning_curve({k: pooled(v) for k, v in curves.items()}, args.fig)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True, check=False).stdout.strip() or "0000000"
    doc = group(curves, args.command or " ".join(["python -m bench.curves", *(argv or
                                                                            sys.argv[1:])]),
                commit)
    text = json.dumps(doc, indent=1)
    if args.out:
        args.out.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
