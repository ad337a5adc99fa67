"""``scaffold run imitation-eval``: motionese against continuous demonstrations.

Seeded random demonstrations, each shown with and without sub-goal pauses: imitation success
and pause-detection F1, one row per demonstration (kept in rows.jsonl as it ends, so an
evaluation cut short keeps what it got through).
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any, TextIO

import py_trees

from orchestrator import report
from orchestrator import report_imitation as rep
from orchestrator.cli.common import StageFailed, command, display, emit, run_dir_for
from orchestrator.cli.connect import Connector
from orchestrator.cli.imitation import (
    ALL,
    imitate_once,
    imitation_config,
    reporting,
    run_one,
    track_of,
)
from orchestrator.report import jsonable
from orchestrator.stages.imitation import build_observe
from orchestrator.trees import RunResult

HELD_OUT_SEEDS = "100-119"  # development uses seeds below 100


def eval_seeds(args: argparse.Namespace) -> list[int]:
    """The demonstrations' seeds: --seeds (default the held-out 100-119), or the older
    --n N (the N seeds from --seed)."""
    from orchestrator.sweep import SweepUsageError, parse_seeds

    text, n = getattr(args, "seeds", None), getattr(args, "n", None)
    if text is not None and n is not None:
        raise StageFailed("imitation-eval: give --seeds or --n, not both")
    if n is not None:
        if int(n) < 1:
            raise StageFailed("--n: must be >= 1")
        return [int(args.seed) + k for k in range(int(n))]
    try:
        return parse_seeds(HELD_OUT_SEEDS if text is None else str(text))
    except SweepUsageError as exc:
        raise StageFailed(str(exc)) from exc


def run(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    """Seeded random demonstrations (services/evaluation/random_demos.py), one per seed, each shown
    with and without sub-goal pauses: imitation success and pause-detection F1 (against
    the tutor's true pauses). Each demonstration runs with its own seed (tutor, scene), so
    a row is the same whether it runs here among others or alone in a sweep trial."""
    from services.evaluation.random_demos import random_demo

    rows: list[dict[str, Any]] = []
    pause_runs: list[dict[str, Any]] = []
    t0 = time.monotonic()
    disp = display(args, out)
    run_dir = None if args.no_report else run_dir_for(args, "imitation-eval")

    def keep(row: dict[str, Any]) -> None:
        """One line per demonstration as it ends: a long evaluation cut short keeps them."""
        rows.append(row)
        if run_dir is not None:
            with (run_dir / "rows.jsonl").open("a") as f:
                f.write(json.dumps(jsonable(row)) + "\n")
    seeds = eval_seeds(args)
    with reporting(args, connect, "imitation-eval", ALL, seeds) as (bus, box):
        box["run_dir"] = run_dir
        for k, seed in enumerate(seeds):
            own = argparse.Namespace(**{**vars(args), "seed": seed})
            for pauses in (True, False):
                demo = dict(random_demo(seed, pauses=pauses))
                if args.observe_only and not pauses:  # pause detection only
                    continue
                disp.write(f"== demonstration {2 * k + (0 if pauses else 1) + 1} of "
                           f"{2 * len(seeds)}: {demo['name']}, "
                           f"{'with pauses' if pauses else 'continuous'}\n")
                disp.flush()
                if args.observe_only:
                    cfg = imitation_config(own, demo)
                    _r, ov = run_one(bus, disp, "observe-demo", lambda ns, c=cfg: build_observe(
                        ns, c), cfg.initial(), ["observed", "pause_eval"])
                    ev = ov.get("pause_eval") or {}
                    keep({"seed": seed, "pauses": True, "success": None,
                          "demo": demo["description"],
                          "n_subgoals": len(ov["observed"].get("subgoals") or []),
                          "pause_f1": ev.get("f1"), "tp": ev.get("tp"), "fp": ev.get("fp"),
                          "fn": ev.get("fn")})
                    continue
                try:
                    v = imitate_once(bus, own, disp, demo, args.imitate_mode or "imitation")
                except StageFailed as exc:
                    keep({"seed": seed, "pauses": pauses, "success": False, "error": str(exc)})
                    continue
                ev = v.get("pause_eval") or {}
                r = v["result"]
                follows = (v["evaluation"].get("demo_score") or {}).get("success")
                keep({"seed": seed, "pauses": pauses, "demo": demo["description"],
                             "success": bool(r["success"] if follows is None else follows),
                             "subgoals_met": bool(r["success"]),
                             "n_subgoals": len(r["subgoals"]),
                             "n_true_subgoals": sum(1 for w in demo["waypoints"]
                                                    if float(w.get("pause", 0)) > 0) + 1,
                             "errors_cm": r["errors_cm"],
                             "plan": [p["behavior"] for p in r["plan"]],
                             "pause_f1": ev.get("f1"), "tp": ev.get("tp"), "fp": ev.get("fp"),
                             "fn": ev.get("fn"), "fallback": v["observed"].get("fallback"),
                             "replans": int(v["evaluation"].get("replans") or 0),
                             "plan_time_max_s": max(v["evaluation"].get("plan_times_s")
                                                    or [0.0]),
                             "wall_s": round(float(v.get("wall_s", 0.0)), 1)})
                track = track_of(v.get("track_record"))
                if track is not None and len(pause_runs) < 6:
                    pause_runs.append(rep.pause_run(demo["name"], track, v["observed"],
                                                    v.get("tutor"), ev))
    results = eval_summary(rows, time.monotonic() - t0)
    if run_dir is not None:
        figs = [rep.fig_comparison(rows, run_dir / "motionese_vs_continuous.png")]
        if pause_runs:
            figs.append(rep.fig_pauses(pause_runs, run_dir / "pauses.png"))
        rep.write(run_dir, "imitation-eval", "SUCCESS", results, figs, eval_lines(results),
                  command(args))
        report.stamp(run_dir, provenance=box["provenance"])
    text = "\n".join(eval_lines(results))
    res = RunResult(py_trees.common.Status.SUCCESS, 0, results["wall_s"])
    emit(args, out, "imitation-eval", res, results, run_dir, text)
    return 0


def eval_summary(rows: list[dict[str, Any]], wall_s: float) -> dict[str, Any]:
    def rate(p: bool) -> float | None:
        sel = [r for r in rows if r["pauses"] is p and r["success"] is not None]
        return sum(r["success"] for r in sel) / len(sel) if sel else None

    with_p = [r for r in rows if r["pauses"] and r.get("tp") is not None]
    tp, fp, fn = (sum(int(r[k]) for r in with_p) for k in ("tp", "fp", "fn"))
    pooled = pause_f1_counts(tp, fp, fn)
    return {"n_demos": len({r["seed"] for r in rows}), "seeds": sorted({r["seed"] for r in rows}),
            "pairs": side_by_side(rows), "success_with_pauses": rate(True),
            "success_continuous": rate(False), "pause_f1_pooled": pooled,
            "success_rule": "the object, by ground truth after each step, passed every true "
                            "waypoint of the tutor in order (visible ones within 3 cm, hidden "
                            "ones out of view)",
            "pause_rule": "a detected pause matches a true one when their intervals overlap "
                          "(one-to-one, largest overlap first); pooled over the demonstrations "
                          "with pauses", "rows": rows, "wall_s": round(wall_s, 1)}


def side_by_side(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per seed, the paused and the continuous presentation of the same demonstration."""
    def brief(r: dict[str, Any] | None) -> dict[str, Any] | None:
        if r is None:
            return None
        return {k: r.get(k) for k in ("success", "n_subgoals", "pause_f1", "errors_cm",
                                      "error") if r.get(k) is not None}
    out: dict[int, dict[str, Any]] = {}
    for r in rows:
        pair = out.setdefault(int(r["seed"]), {"seed": int(r["seed"]), "demo": r.get("demo"),
                                               "with_pauses": None, "continuous": None})
        pair["with_pauses" if r["pauses"] else "continuous"] = brief(r)
        pair["demo"] = pair["demo"] or r.get("demo")
    return list(out.values())


def pause_f1_counts(tp: int, fp: int, fn: int) -> float | None:
    if tp + fp + fn == 0:
        return None
    p = tp / (tp + fp) if tp + fp else 0.0
    r = tp / (tp + fn) if tp + fn else 0.0
    return 2 * p * r / (p + r) if p + r else 0.0


def eval_lines(results: dict[str, Any]) -> list[str]:
    def pct(x: float | None) -> str:
        return "-" if x is None else f"{x:.0%}"

    f1 = results["pause_f1_pooled"]
    lines = [f"- demonstrations: {results['n_demos']} seeds, each with and without sub-goal "
             f"pauses ({results['wall_s']:.0f} s)",
             f"- imitation success with pauses: {pct(results['success_with_pauses'])}; "
             f"continuous: {pct(results['success_continuous'])}",
             f"- pause detection F1 (pooled): {'-' if f1 is None else f'{f1:.3f}'} "
             f"({results['pause_rule']})", "",
             "| seed | demonstration | with pauses: success, sub-goals, pause F1 | "
             "continuous: success, sub-goals |", "| --- | --- | --- | --- |"]

    def cell(r: dict[str, Any] | None, f1: bool) -> str:
        if r is None:
            return "-"
        if "error" in r:
            return f"error: {str(r['error'])[:60]}"
        f = r.get("pause_f1")
        return ", ".join([str(r.get("success", "-")), str(r.get("n_subgoals", "-"))]
                         + ([f"{f:.2f}" if f is not None else "-"] if f1 else []))
    for pr in results.get("pairs") or []:
        lines.append(f"| {pr['seed']} | {pr.get('demo') or '-'} | {cell(pr['with_pauses'], True)}"
                     f" | {cell(pr['continuous'], False)} |")
    lines += ["",
             "| seed | pauses | sub-goals found / true | plan | errors (cm) | success | pause F1 |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in results["rows"]:
        if "error" in r:
            lines.append(f"| {r['seed']} | {r['pauses']} | - | - | - | False (error: "
                         f"{r['error'][:80]}) | - |")
            continue
        f = r.get("pause_f1")
        if "plan" not in r:  # observed only
            lines.append(f"| {r['seed']} | {r['pauses']} | {r['n_subgoals']} | - | - | - | "
                         f"{'-' if f is None else f'{f:.2f}'} |")
            continue
        lines.append(f"| {r['seed']} | {r['pauses']} | {r['n_subgoals']} / "
                     f"{r['n_true_subgoals']} | {' '.join(r['plan'])} | {r['errors_cm']} | "
                     f"{r['success']} | {'-' if f is None else f'{f:.2f}'} |")
    return lines
