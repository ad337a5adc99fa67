"""The imitation figures on held-out seeds, each effect model from its own exploration.

Per model seed M, one stack and one data directory (``--out``/model-M):

1. ``scaffold run calibrate --seed M`` and ``scaffold run explore --seed M``: the effect
   model M;
2. ``scaffold run imitate --demo fig8 --mode imitation --seed M``: fig8, judged strictly
   (orchestrator/imitation_eval.py); Table I's sequence is grasp, grasp, grasp, release,
   push with no re-plan;
3. ``--demo detour`` in imitation and in emulation mode: imitation should pass the detour,
   emulation (the goal only) should not;
4. for the ``--random-models``: ``scaffold run imitation-eval --seeds S``, every random
   demonstration with pauses and continuous (success, pause F1, plan time);
5. with ``--hand``: ``imitation-eval --observe-only --tutor-hand``, pause F1 with the
   tutor's visible hand.

Each step's JSON is kept (``<step>.json``) and skipped when present, so an interrupted run
resumes. ``--results FILE`` writes the figure group (docs/results/*.json, bench/results.py)
from whatever the model directories hold.

    python -m bench.imitation --models 101-105 --random-models 101-103 --seeds 100-119 \\
        --hand --workers 2 --out runs/bench-imitation --results docs/results/imitation_heldout.json
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from bench.record import earlier_notes
from bench.stackrun import free_port, task_doc
from deploy.compose import Stack

TABLE_I = ["grasp", "grasp", "grasp", "release", "push"]
_LIVE: set[Stack] = set()  # stacks running now: stopped on SIGINT / SIGTERM


def _scaffold(stack: Stack, data_dir: Path, args: list[str], log: Path) -> dict:
    exe = str(Path(sys.executable).with_name("scaffold"))
    cmd = [exe, *args, "--json", "--no-launch", "--ns", stack.ns, "--endpoint",
           stack.endpoint, "--data-dir", str(data_dir), "--runs-dir", str(data_dir / "runs")]
    with log.open("a") as err:
        err.write(f"$ {' '.join(cmd)}\n")
        err.flush()
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=err, text=True,
                              env={**os.environ, "PYTHONUNBUFFERED": "1"})
    doc = task_doc(proc.returncode, proc.stdout)
    if doc is None:
        raise RuntimeError(f"{' '.join(args)} failed ({proc.returncode}); see {log}")
    return doc


def steps_for(model: int, args: argparse.Namespace) -> list[tuple[str, list[str]]]:
    s = str(model)
    steps = [("calibrate", ["run", "calibrate", "--seed", s]),
             ("explore", ["run", "explore", "--seed", s]),
             ("fig8", ["run", "imitate", "--demo", "fig8", "--mode", "imitation", "--seed", s]),
             ("detour_imitation", ["run", "imitate", "--demo", "detour", "--mode",
                                   "imitation", "--seed", s]),
             ("detour_emulation", ["run", "imitate", "--demo", "detour", "--mode",
                                   "emulation", "--seed", s])]
    if model in args.random_models:
        steps.append(("random", ["run", "imitation-eval", "--seeds", args.seeds]))
    if args.hand and model in args.random_models:
        steps.append(("hand", ["run", "imitation-eval", "--seeds", args.seeds,
                               "--observe-only", "--tutor-hand"]))
    return steps


def run_model(model: int, args: argparse.Namespace) -> dict[str, Any]:
    """Every step of one model seed on its own stack; each step's JSON kept as it ends."""
    root = (args.out / f"model-{model}").resolve()
    data_dir = root / "data"
    data_dir.mkdir(parents=True, exist_ok=True)
    todo = [(name, a) for name, a in steps_for(model, args)
            if not (root / f"{name}.json").exists()]
    done: dict[str, Any] = {"model": model, "ran": [], "failed": None}
    if not todo:
        return done
    stack = Stack(f"bim{model}", f"tcp/127.0.0.1:{free_port()}", data_dir)
    _LIVE.add(stack)
    stack.start(wait=True, timeout=300)
    try:
        if args.retrain and (root / "explore.json").exists():
            retrain(stack, model, root)
        for name, a in todo:
            t0 = time.monotonic()
            try:
                doc = _scaffold(stack, data_dir, a, root / f"{name}.log")
            except RuntimeError as exc:
                done["failed"] = f"{name}: {exc}"
                break
            doc["bench_wall_s"] = round(time.monotonic() - t0, 1)
            (root / f"{name}.json").write_text(json.dumps(doc, indent=1))
            done["ran"].append(name)
    finally:
        stack.stop()
        _LIVE.discard(stack)
    return done


def retrain(stack: Stack, model: int, root: Path) -> None:
    """Refit the effect model on the stored samples with this code (the samples stay)."""
    from services.common.bus import Bus

    with Bus(stack.bus_cfg) as bus:
        out = bus.request("affordance", "effect/train", {"holdout": 0.25, "seed": model},
                          timeout=600)
    (root / "retrain.json").write_text(json.dumps(
        {k: out.get(k) for k in ("version", "n")}, default=str))


# --- figures ---------------------------------------------------------------------------------


def _load(root: Path, name: str) -> dict | None:
    p = root / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else None


def _success(doc: dict | None) -> bool | None:
    return None if doc is None else bool(doc.get("success"))


def _replans(doc: dict) -> int:
    return len(doc.get("replans") or [])


def model_rows(out: Path) -> list[dict[str, Any]]:
    rows = []
    for root in sorted(out.glob("model-*")):
        m = int(root.name.split("-", 1)[1])
        fig8, di, de = (_load(root, n) for n in ("fig8", "detour_imitation",
                                                  "detour_emulation"))
        rnd, hand, exp = _load(root, "random"), _load(root, "hand"), _load(root, "explore")
        row: dict[str, Any] = {"model": m}
        if exp:
            row["explore"] = {k: exp.get(k) for k in ("n_samples", "by_behavior", "wall_s")}
        if fig8:
            plan = [p["behavior"] for p in fig8.get("plan") or []]
            row["fig8"] = {"success": _success(fig8), "plan": plan,
                           "replans": _replans(fig8), "table_i": plan == TABLE_I
                           and _replans(fig8) == 0, "errors_cm": fig8.get("errors_cm")}
        if di and de:
            row["detour"] = {"imitation": _success(di), "emulation": _success(de),
                             "contrast": bool(_success(di)) and not _success(de),
                             "imitation_plan": [p["behavior"] for p in di.get("plan") or []],
                             "emulation_plan": [p["behavior"] for p in de.get("plan") or []]}
        for key, doc in (("random", rnd), ("hand", hand)):
            if doc is None:
                continue
            rr = doc.get("rows") or []
            part: dict[str, Any] = {}
            for label, p in (("with_pauses", True), ("continuous", False)):
                sel = [r for r in rr if r.get("pauses") is p and r.get("success") is not None]
                if sel:
                    part[label] = {"k": sum(bool(r["success"]) for r in sel), "n": len(sel)}
            paused = [r for r in rr if r.get("pauses") and r.get("tp") is not None]
            tp, fp, fn = (sum(int(r[k]) for r in paused) for k in ("tp", "fp", "fn"))
            part["pause"] = {"tp": tp, "fp": fp, "fn": fn, "f1": _f1(tp, fp, fn)}
            times = [float(r["plan_time_max_s"]) for r in rr if r.get("plan_time_max_s")]
            if times:
                part["plan_time_max_s"] = max(times)
                part["plan_time_median_s"] = float(sorted(times)[len(times) // 2])
            row[key] = part
        rows.append(row)
    return rows


def _f1(tp: int, fp: int, fn: int) -> float | None:
    if tp + fp + fn == 0:
        return None
    return 2 * tp / (2 * tp + fp + fn)


def figure_group(rows: Sequence[dict[str, Any]], args: argparse.Namespace,
                 commit: str) -> dict[str, Any]:
    def rate(name: str, per: list[dict], goal: str | None = None, note: str | None = None,
             met: bool | None = None) -> dict[str, Any]:
        return {"name": name, "kind": "rate", "per_seed": per, "goal": goal, "met": met,
                "note": note}

    figs: list[dict[str, Any]] = []
    f8 = [r for r in rows if "fig8" in r]
    if f8:
        k = sum(bool(r["fig8"]["success"]) for r in f8)
        figs.append(rate("fig8 imitation, strict success (one run per model seed)",
                         [{"seed": r["model"], "k": int(bool(r["fig8"]["success"])), "n": 1}
                          for r in f8], ">= 4 of 5", met=k >= 4 and len(f8) >= 5))
        figs.append(rate("fig8 executed exactly as Table I (grasp, grasp, grasp, release, "
                         "push; no re-plan)",
                         [{"seed": r["model"], "k": int(r["fig8"]["table_i"]), "n": 1}
                          for r in f8], note="plans: " + "; ".join(
                             f"{r['model']}: {' '.join(r['fig8']['plan'])} "
                             f"({r['fig8']['replans']} re-plans)" for r in f8)))
    dt = [r for r in rows if "detour" in r]
    if dt:
        k = sum(r["detour"]["contrast"] for r in dt)
        figs.append(rate("detour: imitation succeeds and emulation fails",
                         [{"seed": r["model"], "k": int(r["detour"]["contrast"]), "n": 1}
                          for r in dt], ">= 4 of 5", met=k >= 4 and len(dt) >= 5,
                         note="imitation / emulation success: " + "; ".join(
                             f"{r['model']}: {r['detour']['imitation']} / "
                             f"{r['detour']['emulation']}" for r in dt)))
    for label, goal in (("with_pauses", ">= 90 % on each model"), ("continuous", None)):
        rs = [r for r in rows if label in (r.get("random") or {})]
        if not rs:
            continue
        met = (all(r["random"][label]["k"] >= 0.9 * r["random"][label]["n"] for r in rs)
               and len(rs) >= 3) if goal else None
        figs.append(rate(f"random demonstrations {label.replace('_', ' ')} (seeds "
                         f"{args.seeds}), per effect model (seed = the model's exploration)",
                         [{"seed": r["model"], **r["random"][label]} for r in rs], goal,
                         met=met))
    for key, name in (("random", "pause F1 on the stack, realistic tutor (pooled per model)"),
                      ("hand", "pause F1 on the stack with the tutor's visible hand")):
        rs = [r for r in rows if (r.get(key) or {}).get("pause", {}).get("f1") is not None]
        if rs:
            figs.append({"name": name, "kind": "continuous", "per_seed": [
                {"seed": r["model"], "value": round(r[key]["pause"]["f1"], 4)} for r in rs],
                "goal": ">= 0.95", "met": all(r[key]["pause"]["f1"] >= 0.95 for r in rs),
                "note": "; ".join(f"{r['model']}: tp {r[key]['pause']['tp']} fp "
                                  f"{r[key]['pause']['fp']} fn {r[key]['pause']['fn']}"
                                  for r in rs)})
    rs = [r for r in rows if (r.get("random") or {}).get("plan_time_max_s")]
    if rs:
        figs.append({"name": "plan time, the slowest plan of each model's random "
                             "demonstrations", "kind": "continuous", "unit": "s",
                     "per_seed": [{"seed": r["model"], "value": round(
                         r["random"]["plan_time_max_s"], 3)} for r in rs],
                     "goal": "<= 0.5 s", "met": all(r["random"]["plan_time_max_s"] <= 0.5
                                                     for r in rs),
                     "note": "median over the demonstrations of each one's slowest plan: "
                             + "; ".join(f"{r['model']}: "
                                         f"{r['random'].get('plan_time_median_s', 0):.3f} s"
                                         for r in rs)})
    if getattr(args, "before_results", None):
        earlier_notes(figs, json.loads(Path(args.before_results).read_text()))
    seeds = sorted({r["model"] for r in rows})
    return {"id": Path(args.results).stem, "section": "imitation",
            "title": "Imitation on held-out seeds with the realistic tutor, each effect model "
                     "from its own exploration (strict ground-truth evaluation)",
            "paper": "Table I and Fig. 8 (one demonstration, one run); Fig. 9 (detour)",
            "goal": None, "command": " ".join(["python -m bench.imitation", *args.argv]),
            "commit": commit, "date": _dt.date.today().isoformat(), "seeds": seeds,
            "dev_seeds": any(s < 100 for s in seeds), "figures": figs,
            "notes": "Strict evaluation: every true tutor waypoint passed in order (visible "
                     "ones within 3 cm, judged at the step that reached it) and the goal state "
                     f"at the end. Random demonstrations: seeds {args.seeds}, each shown with "
                     "pauses and continuous, with its own tutor seed."}


def _seed_list(text: str) -> list[int]:
    from orchestrator.sweep import parse_seeds
    return parse_seeds(text)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="bench.imitation")
    ap.add_argument("--models", default="101-105", help="exploration seeds, one model each")
    ap.add_argument("--random-models", default="101-103",
                    help="the models that also imitate the random demonstrations")
    ap.add_argument("--seeds", default="100-119", help="random demonstrations' seeds")
    ap.add_argument("--hand", action="store_true", help="also pause F1 with the tutor's hand")
    ap.add_argument("--workers", type=int, default=2, help="stacks at once")
    ap.add_argument("--out", type=Path, default=Path("runs/bench-imitation"))
    ap.add_argument("--results", help="write the figure group here (docs/results/*.json)")
    ap.add_argument("--only-results", action="store_true", help="run nothing, only --results")
    ap.add_argument("--json", action="store_true", help="(the output is JSON already)")
    ap.add_argument("--before-results", type=Path,
                    help="an earlier version's figure group (docs/results/*.json): each "
                         "figure's earlier values go in its note")
    ap.add_argument("--retrain", action="store_true",
                    help="refit each explored model on its stored samples before the rest")
    args = ap.parse_args(argv)
    args.argv = argv
    models = _seed_list(args.models)
    args.random_models = set(_seed_list(args.random_models))
    if not args.only_results:
        args.out.mkdir(parents=True, exist_ok=True)

        def interrupted(_sig: int, _frame: object) -> None:
            raise KeyboardInterrupt

        signal.signal(signal.SIGTERM, interrupted)
        pool = ThreadPoolExecutor(max(1, args.workers))
        try:
            for res in pool.map(lambda m: run_model(m, args), models):
                print(json.dumps(res), flush=True)
        except KeyboardInterrupt:
            for stack in list(_LIVE):  # the steps' commands then fail and the workers end
                stack.stop()
            pool.shutdown(wait=True, cancel_futures=True)
            return 130
        pool.shutdown()
    rows = model_rows(args.out)
    (args.out / "rows.json").write_text(json.dumps(rows, indent=1))
    if args.results:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True).stdout.strip() or "0000000"
        Path(args.results).write_text(json.dumps(figure_group(rows, args, commit), indent=1)
                                      + "\n")
    print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
