"""The grasp half's held-out groups from their two sweeps: handle-detector F1 away from the
training views (docs/results/handle_detector_heldout.json) and autonomous mug grasps at yaws
away from every training yaw (grasp_mug_heldout_yaws.json).

The sweeps (each trial a fresh stack; ground truth only scores):

    scaffold sweep guided-grasp,train-handles,autonomous-grasp --seeds 101-105 \\
        --grid mode=lookup,retarget --set detect_yaws=0,90,120,210,270,315 --out MUG
    scaffold sweep guided-grasp,train-handles --seeds 101-105 --set teach=training \\
        --set per_object=1 --set detect_yaws=0,90,120,210,270,315 --out SIX

    python -m bench.handles --mug MUG --six SIX [--before-commit REV] [--record]

Each figure is read from the trials' stage JSON; with ``--before-commit`` each note also
gives that commit's stored group's values (``git show REV:docs/results/<id>.json``).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from bench.record import earlier_notes, write

DETECT = "--set detect_yaws=0,90,120,210,270,315"
MUG_CMD = ("scaffold sweep guided-grasp,train-handles,autonomous-grasp --seeds 101-105 --grid "
           f"mode=lookup,retarget {DETECT} --workers 1")
SIX_CMD = ("scaffold sweep guided-grasp,train-handles --seeds 101-105 --set teach=training "
           f"--set per_object=1 {DETECT} --workers 1")
# (set name in train-handles' JSON, how the figure names it)
MUG_SETS = (("training", "the mug (trained on) at non-training yaws"),
            ("unseen training-set", "the other 5 training-set objects (not taught)"),
            ("novel", "the 6 novel objects"))
SIX_SETS = (("training", "the 6 taught objects at non-training yaws"),
            ("novel", "the 6 novel objects"))


def trials(sweep: Path) -> list[tuple[dict[str, Any], dict[str, dict]]]:
    """(the trial's settings, {stage: its JSON}) for every finished trial, by seed."""
    out = []
    for d in sorted((sweep / "trials").iterdir()):
        res = d / "result.json"
        if not res.exists():
            continue
        meta = json.loads(res.read_text())
        stages = {p.stem: json.loads(p.read_text()) for p in d.glob("*.json")
                  if p.name != "result.json"}
        out.append((meta, stages))
    return out


def _seed(meta: dict[str, Any]) -> int:
    return int(meta["seed"])


def _mode(meta: dict[str, Any]) -> str | None:
    grid = meta.get("grid") or {}
    return grid.get("mode") if isinstance(grid, dict) else None


def f1_figures(rows: list[tuple[dict, dict]], sets: tuple[tuple[str, str], ...], label: str,
               paper_label: str, goals: dict[str, str]) -> list[dict[str, Any]]:
    figs = []
    for key, what in sets:
        for detector, name in (("shape", f"{label}: shape detector F1, {what}"),
                               ("paper", f"{paper_label}, {what}")):
            per = []
            for meta, st in rows:
                s = ((st.get("train-handles") or {}).get("sets") or {}).get(key) or {}
                v = s.get("f1") if detector == "shape" else (s.get("compare") or {}).get("f1")
                if v is not None:
                    per.append({"seed": _seed(meta), "value": round(float(v), 4)})
            figs.append({"name": name, "kind": "continuous", "per_seed": per,
                         "goal": goals.get(key) if detector == "shape" else None})
    return figs


def grasp_figures(rows: list[tuple[dict, dict]]) -> list[dict[str, Any]]:
    figs = []
    for mode in ("lookup", "retarget"):
        docs = [(_seed(m), st["autonomous-grasp"]) for m, st in rows
                if _mode(m) == mode and "autonomous-grasp" in st]

        def rate(name: str, k_of: Any, goal: str | None = None, docs: list = docs,
                 mode: str = mode) -> dict[str, Any]:
            return {"name": f"{mode}: {name}", "kind": "rate", "goal": goal,
                    "per_seed": [{"seed": s, "k": int(k_of(d)), "n": int(d["n"])}
                                 for s, d in docs]}

        figs.append(rate("lifted at the first try (ground truth)",
                         lambda d: d["first_try_lifted"],
                         ">= 4/5 (paper 4/5)" if mode == "lookup" else "5/5"))
        if mode == "retarget":
            figs.append(rate("lifted with up to 2 retries (ground truth)", lambda d: d["lifted"]))
        figs.append(rate("judged lifted by the robot (final)", lambda d: d["successes"]))
        figs.append(rate("the robot's judgement agrees with ground truth",
                         lambda d: round(float(d["agreement"]) * int(d["n"]))))
    return figs


def _commit(sweep: Path) -> str:
    doc = json.loads((sweep / "summary.json").read_text()) if (sweep / "summary.json"
                                                               ).exists() else {}
    commit = ((doc.get("provenance") or {}).get("git") or {}).get("commit")
    if commit:
        return str(commit)[:7]
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip() or "0000000"


def _earlier(rev: str | None, rid: str) -> dict[str, Any] | None:
    if not rev:
        return None
    p = subprocess.run(["git", "show", f"{rev}:docs/results/{rid}.json"], capture_output=True,
                       text=True)
    return json.loads(p.stdout) if p.returncode == 0 else None


def groups(mug: Path, six: Path | None, before: str | None) -> list[dict[str, Any]]:
    mrows = trials(mug)
    # the detector does not depend on the grasp mode: one trial per seed (lookup's)
    taught = [(m, st) for m, st in mrows if _mode(m) == "lookup"]
    figs = f1_figures(taught, MUG_SETS, "mug-taught (3 guided grasps)",
                      "mug-taught: paper detector F1 on the same views",
                      {"training": ">= 0.9", "unseen training-set": ">= 0.9", "novel": ">= 0.8"})
    if six is not None:
        figs += f1_figures(trials(six), SIX_SETS, "taught on 6 objects, one grasp each",
                           "taught on 6 objects: paper detector F1",
                           {"training": ">= 0.9", "novel": ">= 0.8"})
    today = _dt.date.today().isoformat()
    seeds = sorted({_seed(m) for m, _ in mrows})
    out = []
    for rid, title, command, group_figs, section in (
            ("handle_detector_heldout", "Handle detection on held-out views and objects "
             "(voxel F1, ground-truth labels for scoring only)", f"{MUG_CMD}; {SIX_CMD}",
             figs, "grasp"),
            ("grasp_mug_heldout_yaws", "Autonomous mug grasps at yaws >= 15 deg from every "
             "training yaw, after 3 guided grasps", MUG_CMD, grasp_figures(mrows), "grasp")):
        earlier = _earlier(before, rid)
        if earlier is not None:
            earlier_notes(group_figs, earlier)
        out.append({"id": rid, "section": section, "title": title, "paper": None, "goal": None,
                    "command": command + " (python -m bench.handles)", "seeds": seeds,
                    "dev_seeds": any(s < 100 for s in seeds), "figures": group_figs,
                    "commit": _commit(mug), "date": today,
                    "notes": (earlier or {}).get("notes")})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.handles", description=__doc__)
    ap.add_argument("--mug", type=Path, required=True, help="the mug-taught sweep's directory")
    ap.add_argument("--six", type=Path, help="the taught-on-six sweep's directory")
    ap.add_argument("--before-commit", help="the commit whose stored groups go in the notes")
    ap.add_argument("--record", action="store_true", help="store both groups in docs/results")
    args = ap.parse_args(argv)
    docs = groups(args.mug, args.six, args.before_commit)
    print(json.dumps(docs, indent=1))
    if args.record:
        for d in docs:
            print(write(d), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
