"""The imitation half's commands: ``run explore|observe-demo|imitate|curriculum|imitation-eval``,
``scaffold imitate`` (a fixed JSON contract, docs/contract_imitation.md) and ``scaffold demos``.

Each builds its tree, ticks it against the stack (the embedded default applies), draws it
live (stderr when --json), and writes ``runs/<timestamp>/``. An observation is cached under
the data directory (observations/<name>.json) so ``--reuse`` and the curriculum can imitate a
demonstration seen earlier without the tutor showing it again.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shlex
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import py_trees

from orchestrator import provenance, report
from orchestrator import report_imitation as rep
from orchestrator.nodes import BusLike, Compute, StepFailed, View, request
from orchestrator.report import jsonable
from orchestrator.stages.curriculum import (
    ORDER,
    StagePlan,
    build_curriculum,
    curriculum_initial,
)
from orchestrator.stages.explore import (
    AREAS,
    KINDS,
    SHAPE_NAMES,
    ExploreConfig,
    build_explore,
    cm,
    metric_text,
    parse_acts,
)
from orchestrator.stages.imitation import (
    MODES,
    ImitationConfig,
    build_imitate,
    build_observe,
    camera_rate,
    gt_center,
    gt_lookup,
)
from orchestrator.trees import RunResult, Timeouts, board, new_namespace, read_board, run_tree
from services.common.config import data_dir_from_args
from services.common.errors import ScaffoldError

TREES = ("explore", "observe-demo", "imitate", "curriculum", "imitation-eval")
ALL = ["sim", "perception", "force_control", "affordance", "imitation"]
NEEDS = {"explore": ["sim", "perception", "force_control", "affordance"]}
IMITATE_KEYS = ["result", "evaluation", "steps", "observed", "tutor", "pause_eval", "log",
                "track_record", "start_gt_objects", "spawned", "attempts", "replans", "budget"]
EXPLORE_TRIALS = 32


class StageFailed(ScaffoldError):
    """A tree ended in FAILURE; the message is the failing step's reason."""


def _cli() -> Any:
    from orchestrator import cli

    return cli


def _display(args: argparse.Namespace, out: TextIO) -> TextIO:
    return sys.stderr if getattr(args, "json", False) else out


def _command(args: argparse.Namespace) -> str:
    return "scaffold " + " ".join(shlex.quote(a) for a in (getattr(args, "argv", None) or []))


def _provenance(args: argparse.Namespace, bus: Any, seeds: Any, wall_s: float
                ) -> dict[str, Any] | None:
    if getattr(args, "no_report", True):
        return None
    return provenance.collect(argv=["scaffold", *(getattr(args, "argv", None) or [])],
                              seeds=seeds, wall_s=wall_s, bus=bus)


def failure_report(args: argparse.Namespace, tree: str, reason: str,
                   prov: dict[str, Any] | None, run_dir: Path | None = None) -> Path | None:
    """A failed run still leaves its report (headed FAILED, with the reason)."""
    if getattr(args, "no_report", True):
        return None
    run_dir = run_dir or rep.new_run_dir(args.runs_dir, tree)
    rep.write(run_dir, tree, "FAILURE", {"reason": reason}, [], [], _command(args))
    report.stamp(run_dir, provenance=prov, status="FAILURE", error=reason)
    return run_dir


@contextlib.contextmanager
def reporting(args: argparse.Namespace, tree: str, needs: list[str], seeds: Any
              ) -> Iterator[tuple[Any, dict[str, Any]]]:
    """The stack for one command, and a dict that gets the run's provenance on the way out
    (the stack still up, so the services' configs are in it). A StageFailed inside writes
    the failed run's report (into ``box["run_dir"]`` if the command made one) first."""
    box: dict[str, Any] = {"provenance": None, "run_dir": None}
    t0 = time.monotonic()
    with _cli().services(args, needs) as bus:
        try:
            yield bus, box
        except StageFailed as exc:
            box["provenance"] = _provenance(args, bus, seeds, time.monotonic() - t0)
            run_dir = failure_report(args, tree, str(exc), box["provenance"], box["run_dir"])
            if run_dir is None:
                raise
            raise StageFailed(f"{exc} (report: {run_dir / 'report.md'})") from exc
        box["provenance"] = _provenance(args, bus, seeds, time.monotonic() - t0)


def _timeouts(args: argparse.Namespace) -> Timeouts:
    return Timeouts(query_s=max(float(args.timeout), 1.0),
                    motion_s=float(getattr(args, "motion_timeout", 180.0)),
                    settle_s=_settle(args))


def _settle(args: argparse.Namespace) -> float:
    return float(getattr(args, "settle_s", None) if getattr(args, "settle_s", None)
                 is not None else 0.6)


def load_demo(spec: str) -> dict:
    from services.common.demo import load_demo as _load

    return _load(spec)


def run_one(bus: BusLike, out: TextIO | None, tree: str, build: Callable[[str], Any],
            initial: dict[str, Any], keys: list[str]) -> tuple[RunResult, dict[str, Any]]:
    """One tree on a bus already open; FAILURE raises StageFailed with the step's reason."""
    ns = new_namespace(tree)
    board(ns, initial)
    root = build(ns)
    with camera_restored(bus):
        result = run_tree(root, bus, out=out)
    values = read_board(ns, keys)
    py_trees.blackboard.Blackboard.clear()
    if result.status != py_trees.common.Status.SUCCESS:
        raise StageFailed(result.reason or f"{tree} failed")
    return result, values


@contextlib.contextmanager
def camera_restored(bus: BusLike) -> Iterator[None]:
    """The trees lower the camera rate while the robot acts: give the stack back as found."""
    try:
        rate = float(bus.request("sim", "state", {}, timeout=5.0).get("camera_rate_hz"))
    except (ScaffoldError, TypeError, ValueError):
        rate = None
    try:
        yield
    finally:
        if rate is not None:
            with contextlib.suppress(ScaffoldError):
                bus.request("sim", "camera/config", {"rate_hz": rate}, timeout=5.0)


# --- observations cached in the data directory -------------------------------------------------


def observation_path(data_dir: Path, name: str) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in name) or "demo"
    return data_dir / "observations" / f"{safe}.json"


def save_observation(path: Path, demo: dict, v: dict[str, Any]) -> None:
    doc = {"demo": demo, "observed": v.get("observed"), "tutor": v.get("tutor"),
           "pause_eval": v.get("pause_eval"), "track_record": v.get("track_record")}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(jsonable(doc)) + "\n")
    tmp.replace(path)


def load_observation(path: Path) -> dict[str, Any]:
    doc = json.loads(path.read_text())
    for k in ("observed", "tutor"):
        if not isinstance(doc.get(k), dict):
            raise StageFailed(f"{path}: no {k} in the cached observation")
    return doc


# --- values for the report -----------------------------------------------------------------------


def track_of(record: dict | None) -> dict | None:
    """The moved object's track from imitation/demo/get ({t, tracks: [{object_id, position,
    visible}], object_id}; or arrays at the top level)."""
    if not record or "t" not in record:
        return None
    t = np.asarray(record["t"], dtype=np.float64)
    src: dict = record
    tracks = record.get("tracks")
    if isinstance(tracks, list) and tracks:
        src = next((tr for tr in tracks if tr.get("object_id") == record.get("object_id")),
                   tracks[0])
    pos = src.get("position")
    if pos is None:
        return None
    return {"t": t, "position": np.asarray(pos, dtype=np.float64).reshape(-1, 3),
            "visible": np.asarray(src.get("visible", np.ones(len(t), bool)), bool)}


def report_values(v: dict[str, Any], demo: dict) -> dict[str, Any]:
    out = dict(v)
    out["demo_name"] = demo.get("name") or "demo"
    out["track"] = track_of(v.get("track_record"))
    start = None
    if v.get("start_gt_objects") and v.get("spawned"):
        obj = gt_lookup(v["start_gt_objects"], int(v["spawned"][0]["id"]))
        if obj is not None:
            start = gt_center(obj, demo["object"])
    out["start_gt"] = start
    return out


# --- run explore ---------------------------------------------------------------------------------


def explore_trials(args: argparse.Namespace) -> int:
    """--trials is shared with self-explore (default 60): explore's own default is smaller."""
    argv = getattr(args, "argv", None) or []
    given = any(a == "--trials" or a.startswith("--trials=") for a in argv)
    return int(args.trials) if given else EXPLORE_TRIALS


def explore_config(args: argparse.Namespace) -> ExploreConfig:
    shapes = tuple(x for x in (args.explore_shapes or "").split(",") if x) or SHAPE_NAMES
    kinds = parse_acts(args.explore_acts) if args.explore_acts else KINDS
    return ExploreConfig(trials=explore_trials(args), seed=int(args.seed), shapes=shapes,
                         kinds=kinds, area=str(getattr(args, "explore_area", None) or "table"),
                         settle_s=_settle(args), timeouts=_timeouts(args))


def run_explore(args: argparse.Namespace, out: TextIO) -> int:
    cfg = explore_config(args)
    t0 = time.monotonic()
    with reporting(args, "explore", NEEDS["explore"], int(args.seed)) as (bus, box):
        res, v = run_one(bus, _display(args, out), "explore", lambda ns: build_explore(ns, cfg),
                         cfg.initial(), ["trained", "samples", "outcomes"])
    return finish_explore(args, out, res, v, time.monotonic() - t0, box["provenance"])


def explore_results(v: dict[str, Any], wall_s: float) -> dict[str, Any]:
    samples = v.get("samples") or []
    by: dict[str, int] = {}
    for s in samples:
        by[s["behavior"]] = by.get(s["behavior"], 0) + 1
    tr = v.get("trained") or {}
    unseen = [int(o["k"]) for o in v.get("outcomes") or []
              if o.get("skipped") == "object not seen"]
    return {"n_samples": len(samples), "by_behavior": by, "metrics": tr.get("metrics"),
            "skipped_unseen": unseen,
            "version": tr.get("version"), "n_trained": tr.get("n"), "wall_s": round(wall_s, 1),
            "samples": [{"behavior": s["behavior"], "object": s["object"],
                         "params_cm": [round(100 * float(x), 1) for x in
                                       np.asarray(s["rho_f"])[[1, 2, 0]]],
                         "f0": s["f0"], "f1": s["f1"]} for s in samples]}


def finish_explore(args: argparse.Namespace, out: TextIO, res: RunResult, v: dict[str, Any],
                   wall_s: float, prov: dict[str, Any] | None = None) -> int:
    results = explore_results(v, wall_s)
    lines = [f"- samples: {results['n_samples']} {results['by_behavior']} in "
             f"{results['wall_s']:.0f} s", "", "| behaviour | position RMSE (cm) | "
             "mean-effect baseline (cm) | visibility accuracy | n test |",
             "| --- | --- | --- | --- | --- |"]
    for b, m in (results["metrics"] or {}).items():
        acc = m.get("visibility_accuracy")
        lines.append(f"| {b} | {cm(m.get('position_rmse_m'))} | {cm(m.get('baseline_rmse_m'))} "
                     f"| {'-' if acc is None else f'{float(acc):.2f}'} | {m.get('n_test')} |")
    run_dir = None
    if not args.no_report:
        run_dir = rep.new_run_dir(args.runs_dir, "explore")
        rep.write(run_dir, "explore", res.status.value, results, [], lines, _command(args))
        report.stamp(run_dir, provenance=prov)
    text = (f"explore: {results['n_samples']} effect samples {results['by_behavior']}; "
            f"model v{results['version']}: " + "; ".join(
                metric_text(b, m) for b, m in (results["metrics"] or {}).items()))
    _emit(args, out, "explore", res, results, run_dir, text)
    return 0


def _emit(args: argparse.Namespace, out: TextIO, tree: str, res: RunResult,
          results: dict[str, Any], run_dir: Path | None, text: str) -> None:
    if getattr(args, "json", False):
        doc = {"tree": tree, "status": res.status.value, "wall_s": round(res.wall_s, 2),
               **results, "run_dir": None if run_dir is None else str(run_dir)}
        out.write(_cli().dumps(doc) + "\n")
    else:
        out.write(text + (f"\nreport: {run_dir / 'report.md'}" if run_dir else "") + "\n")


# --- observe-demo, imitate -----------------------------------------------------------------------


def imitation_config(args: argparse.Namespace, demo: dict, *, observe: bool = True,
                     mode: str | None = None) -> ImitationConfig:
    return ImitationConfig(demo=demo, mode=mode or getattr(args, "imitate_mode", None)
                           or "imitation", seed=int(args.seed), retries=int(args.retries),
                           observe=observe, settle_s=_settle(args), timeouts=_timeouts(args),
                           tutor_hand=bool(getattr(args, "tutor_hand", False)))


def require_effect_model(ns: str, t: Timeouts) -> Any:
    """The planner needs the learned effects: stop naming the command that learns them."""
    def check(_v: View, reply: dict) -> None:
        if not reply.get("model"):
            raise StepFailed("no effect model: run `scaffold run explore` first")

    def missing(_v: View) -> None:
        raise StepFailed("no effect model (affordance/effect/model): run `scaffold run "
                         "explore` first")

    return py_trees.composites.Selector("effect model", memory=True, children=[
        request("effect model trained?", "affordance", "effect/model", {}, namespace=ns,
                check=check, timeout_s=t.query_s),
        Compute("no effect model", missing, namespace=ns)])


def imitate_tree(cfg: ImitationConfig) -> Callable[[str], Any]:
    def build(ns: str) -> Any:
        root = build_imitate(ns, cfg)
        return py_trees.composites.Sequence("imitate", memory=True, children=[
            require_effect_model(ns, cfg.timeouts), root])
    return build


def imitate_initial(cfg: ImitationConfig, cached: dict | None) -> dict[str, Any]:
    init = cfg.initial()
    if cached is not None:
        for k in ("observed", "tutor", "pause_eval", "track_record"):
            init[k] = cached.get(k)
    return init


def imitate_once(bus: BusLike, args: argparse.Namespace, out: TextIO | None, demo: dict,
                 mode: str, *, reuse: bool = False) -> dict[str, Any]:
    """Observe (or reuse the cached observation) and imitate; the board's values."""
    path = observation_path(data_dir_from_args(args), str(demo.get("name") or "demo"))
    cached = load_observation(path) if reuse and path.is_file() else None
    cfg = imitation_config(args, demo, observe=cached is None, mode=mode)
    _res, v = run_one(bus, out, "imitate", imitate_tree(cfg), imitate_initial(cfg, cached),
                      IMITATE_KEYS)
    if cached is None and v.get("observed"):
        save_observation(path, demo, v)
    v["wall_s"] = _res.wall_s
    return v


def run_observe(args: argparse.Namespace, out: TextIO) -> int:
    demo = load_demo(args.demo)
    cfg = imitation_config(args, demo)
    with reporting(args, "observe-demo", ALL, int(args.seed)) as (bus, box):
        res, v = run_one(bus, _display(args, out), "observe-demo",
                         lambda ns: build_observe(ns, cfg), cfg.initial(),
                         ["observed", "tutor", "pause_eval", "track_record"])
    save_observation(observation_path(data_dir_from_args(args), str(demo.get("name") or "demo")),
                     demo, v)
    return finish_observe(args, out, res, v, demo, box["provenance"])


def observe_results(v: dict[str, Any]) -> dict[str, Any]:
    obs = v.get("observed") or {}
    return {"demo_id": obs.get("demo_id"), "n_frames": obs.get("n_frames"),
            "rate_hz": obs.get("rate_hz"), "pauses": obs.get("pauses"),
            "subgoals": obs.get("subgoals"), "fallback": obs.get("fallback"),
            "true_pauses": (v.get("tutor") or {}).get("pauses"),
            "pause_eval": v.get("pause_eval")}


def finish_observe(args: argparse.Namespace, out: TextIO, res: RunResult, v: dict[str, Any],
                   demo: dict, prov: dict[str, Any] | None = None) -> int:
    results = observe_results(v)
    ev = results["pause_eval"] or {}
    run_dir = None
    if not args.no_report:
        run_dir = rep.new_run_dir(args.runs_dir, "observe-demo")
        figs = []
        track = track_of(v.get("track_record"))
        name = str(demo.get("name") or "demo")
        if track is not None:
            figs.append(rep.fig_pauses([rep.pause_run(name, track, v["observed"], v.get("tutor"),
                                                      ev)], run_dir / "pauses.png"))
        figs.append(rep.fig_paths(v.get("tutor"), v["observed"].get("subgoals", []), None, [],
                                  run_dir / "demonstration.png", f"{name}: demonstration"))
        lines = [f"- sub-goals: {len(results['subgoals'] or [])}; pauses detected "
                 f"{len(results['pauses'] or [])}, true {len(results['true_pauses'] or [])}; "
                 f"F1 {ev.get('f1', float('nan')):.2f} ({ev.get('rule')})"]
        rep.write(run_dir, "observe-demo", res.status.value, results, figs, lines,
                  _command(args))
        report.stamp(run_dir, provenance=prov)
    text = (f"observed {demo.get('name')}: {len(results['subgoals'] or [])} sub-goal(s), "
            f"{len(results['pauses'] or [])} pause(s) (true {len(results['true_pauses'] or [])})"
            f", pause F1 {ev.get('f1', float('nan')):.2f}"
            + (f"; fallback: {results['fallback']}" if results["fallback"] else ""))
    _emit(args, out, "observe-demo", res, results, run_dir, text)
    return 0


def contract_doc(v: dict[str, Any]) -> dict[str, Any]:
    """Exactly the fields of the contract's JSON out."""
    r = v["result"]
    return {"subgoals": [{"position": [float(x) for x in np.asarray(s["position"]).ravel()],
                          "visible": bool(s["visible"])} for s in r["subgoals"]],
            "plan": [{"behavior": str(p["behavior"]), "id": int(p["id"]),
                      "params_cm": [float(x) for x in p["params_cm"]]} for p in r["plan"]],
            "achieved": [{"position": [float(x) for x in np.asarray(a["position"]).ravel()],
                          "visible": bool(a["visible"])} for a in r["achieved"]],
            "errors_cm": [None if e is None else float(e) for e in r["errors_cm"]],
            "success": bool(r["success"]), "mode": str(r["mode"])}


def imitation_text(v: dict[str, Any]) -> str:
    r = v["result"]
    lines = [f"imitate ({r['mode']}, used {v['evaluation'].get('used')}): "
             f"{'SUCCESS' if r['success'] else 'failure'}; {len(r['subgoals'])} sub-goal(s); "
             f"plan " + ", ".join(f"{p['behavior']} {tuple(p['params_cm'])}" for p in r["plan"]),
             f"errors (cm, visible sub-goals): {r['errors_cm']}"]
    lines += [f"  {m}" for m in v.get("log", [])]
    return "\n".join(lines)


def run_imitate_cmd(args: argparse.Namespace, out: TextIO, *, contract: bool) -> int:
    demo = load_demo(args.demo)
    mode = args.imitate_mode or "imitation"
    with reporting(args, "imitate", ALL, int(args.seed)) as (bus, box):
        v = imitate_once(bus, args, _display(args, out), demo, mode, reuse=args.reuse)
    run_dir = None
    if not args.no_report:
        run_dir = rep.imitation_report(args.runs_dir, "imitate", "SUCCESS",
                                       report_values(v, demo), _command(args))
        report.stamp(run_dir, provenance=box["provenance"])
    if args.json:
        doc = contract_doc(v) if contract else {
            "tree": "imitate", **contract_doc(v), "log": v.get("log", []),
            "replans": v.get("replans", []), "budget": v.get("budget"),
            "pause_eval": v.get("pause_eval"), "evaluation": v.get("evaluation"),
            "run_dir": str(run_dir) if run_dir else None}
        out.write(_cli().dumps(doc) + "\n")
    else:
        out.write(imitation_text(v) + (f"\nreport: {run_dir / 'report.md'}" if run_dir else "")
                  + "\n")
    return 0


def run_imitate(args: argparse.Namespace, out: TextIO) -> int:
    return run_imitate_cmd(args, out, contract=False)


def cmd_imitate(args: argparse.Namespace, out: TextIO) -> int:
    return run_imitate_cmd(args, out, contract=True)


def cmd_demos(args: argparse.Namespace, out: TextIO) -> int:
    from services.common.demo import bundled_demos

    demos = bundled_demos()
    if args.json:
        out.write(_cli().dumps(demos) + "\n")
        return 0
    width = max([len(d["name"]) for d in demos] + [4])
    out.write(f"{'NAME':<{width}}  DESCRIPTION\n")
    for d in demos:
        out.write(f"{d['name']:<{width}}  {d.get('description', '')}\n")
    return 0


# --- imitation-eval: motionese against continuous ------------------------------------------------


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


def run_imitation_eval(args: argparse.Namespace, out: TextIO) -> int:
    """Seeded random demonstrations (services/common/demo_gen.py), one per seed, each shown
    with and without sub-goal pauses: imitation success and pause-detection F1 (against
    the tutor's true pauses). Each demonstration runs with its own seed (tutor, scene), so
    a row is the same whether it runs here among others or alone in a sweep trial."""
    from services.common.demo import random_demo

    rows: list[dict[str, Any]] = []
    pause_runs: list[dict[str, Any]] = []
    t0 = time.monotonic()
    disp = _display(args, out)
    run_dir = None if args.no_report else rep.new_run_dir(args.runs_dir, "imitation-eval")

    def keep(row: dict[str, Any]) -> None:
        """One line per demonstration as it ends: a long evaluation cut short keeps them."""
        rows.append(row)
        if run_dir is not None:
            with (run_dir / "rows.jsonl").open("a") as f:
                f.write(json.dumps(jsonable(row)) + "\n")
    seeds = eval_seeds(args)
    with reporting(args, "imitation-eval", ALL, seeds) as (bus, box):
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
                  _command(args))
        report.stamp(run_dir, provenance=box["provenance"])
    text = "\n".join(eval_lines(results))
    res = RunResult(py_trees.common.Status.SUCCESS, 0, results["wall_s"])
    _emit(args, out, "imitation-eval", res, results, run_dir, text)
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


# --- curriculum ---------------------------------------------------------------------------------


def run_curriculum(args: argparse.Namespace, out: TextIO) -> int:
    """Every stage in order; each skipped when the data directory holds its result."""
    from orchestrator import commands
    from orchestrator.stages import calibrate as cal_stage
    from orchestrator.stages.grasping import build_autonomous, build_guided, learner_info
    from orchestrator.stages.handles import DetectConfig, build_train, detect_initial

    data_dir = data_dir_from_args(args)
    marker = data_dir / "curriculum.json"
    t = _timeouts(args)
    demo = load_demo(args.demo or "fig8")
    obs_path = observation_path(data_dir, str(demo.get("name") or "demo"))
    gcfg = commands._grasp_config(args)
    acfg = commands._grasp_config(args, store=False)
    dcfg = DetectConfig(objects=(), learner="scaffold", kinds=("guided",), seed=args.seed,
                        timeouts=t)
    ecfg = explore_config(args)
    icfg = imitation_config(args, demo, observe=True)
    ncfg = imitation_config(args, demo, observe=False, mode=args.imitate_mode or "imitation")

    def calibrated(ns: str) -> Any:
        return py_trees.composites.Sequence("calibrated?", memory=True, children=[
            cal_stage.has_wrench_model(ns, t), cal_stage.is_calibrated(ns, t)])

    def has_guided(ns: str) -> Any:
        def check(_v: View, reply: dict) -> None:
            if not any(e.get("success") for e in reply.get("experiences", [])):
                raise StepFailed("no successful guided experience stored")
        return request("guided experiences stored?", "affordance", "experiences",
                       {"kind": "guided"}, namespace=ns, check=check, timeout_s=t.query_s)

    def has_detector(ns: str) -> Any:
        def check(_v: View, reply: dict) -> None:
            if learner_info(reply, "scaffold") is None:
                raise StepFailed("no trained handle detector")
        return request("handle detector trained?", "affordance", "state", {}, namespace=ns,
                       check=check, timeout_s=t.query_s)

    def has_effects(ns: str) -> Any:
        def check(_v: View, reply: dict) -> None:
            if not reply.get("model"):
                raise StepFailed("no effect model")
        return request("effect model stored?", "affordance", "effect/model", {}, namespace=ns,
                       check=check, timeout_s=t.query_s)

    def has_observation(ns: str) -> Any:
        def check(_v: View) -> str:
            if not obs_path.is_file():
                raise StepFailed(f"no cached observation {obs_path.name}")
            return f"observation cached: {obs_path}"
        return Compute("demonstration observed?", check, namespace=ns)

    def save_obs_after(build: Callable[[str], Any]) -> Callable[[str], Any]:
        def wrapped(ns: str) -> Any:
            def save(v: View) -> str:
                save_observation(obs_path, demo, {k: v.get(k) for k in (
                    "observed", "tutor", "pause_eval", "track_record")})
                return f"observation cached in {obs_path}"
            return py_trees.composites.Sequence("observe and keep", memory=True, children=[
                build(ns), Compute("keep the observation", save, namespace=ns,
                                   reads=["observed", "tutor", "pause_eval", "track_record"])])
        return wrapped

    def imitate_from_cache(ns: str) -> Any:
        def load(v: View) -> str:
            doc = load_observation(obs_path)
            for k in ("observed", "tutor", "pause_eval", "track_record"):
                v[k] = doc.get(k)
            return f"observation of {demo.get('name')} loaded"
        return py_trees.composites.Sequence("imitate the observed demo", memory=True,
                                            children=[
            Compute("load the observation", load, namespace=ns,
                    writes=["observed", "tutor", "pause_eval", "track_record"]),
            imitate_tree(ncfg)(ns)])

    stage_ns = {name: new_namespace(name) for name in ORDER}
    plans = [
        StagePlan("calibrate", stage_ns["calibrate"],
                  lambda ns: cal_stage.build_calibrate(ns, t), calibrated),
        StagePlan("guided-grasp", stage_ns["guided-grasp"], lambda ns: build_guided(ns, gcfg),
                  has_guided, gcfg.initial(), ["episodes"]),
        StagePlan("train-handles", stage_ns["train-handles"], lambda ns: build_train(ns, dcfg),
                  has_detector, detect_initial(dcfg), ["trained"]),
        StagePlan("autonomous-grasp", stage_ns["autonomous-grasp"],
                  lambda ns: build_autonomous(ns, acfg), None, acfg.initial(), ["evaluation"]),
        StagePlan("explore", stage_ns["explore"], lambda ns: build_explore(ns, ecfg),
                  has_effects, ecfg.initial(), ["trained", "samples"]),
        StagePlan("observe-demo", stage_ns["observe-demo"],
                  save_obs_after(lambda ns: build_observe(ns, icfg)), has_observation,
                  icfg.initial(), ["observed", "tutor", "pause_eval"]),
        StagePlan("imitate", stage_ns["imitate"], imitate_from_cache, None, ncfg.initial(),
                  IMITATE_KEYS),
    ]
    for p in plans:
        board(p.ns, p.initial)
    ns = new_namespace("curriculum")
    board(ns, curriculum_initial())
    t0 = time.monotonic()
    with reporting(args, "curriculum", ALL, int(args.seed)) as (bus, box), \
            camera_restored(bus):
        # every stage perceives by fresh snapshots only (observe-demo raises the rate to
        # 30 Hz for its recording): frames no one reads would halve the sim's speed
        root = py_trees.composites.Sequence("curriculum", memory=True, children=[
            camera_rate(ns, t, float(args.camera_hz)), build_curriculum(ns, plans, marker)])
        result = run_tree(root, bus, out=_display(args, out))
    wall = time.monotonic() - t0
    top = read_board(ns, ["ran", "skipped"])
    stage_values = {p.name: read_board(p.ns, p.keys) for p in plans}
    py_trees.blackboard.Blackboard.clear()
    if result.status != py_trees.common.Status.SUCCESS:
        reason = result.reason or "curriculum failed"
        failed = failure_report(args, "curriculum", reason, box["provenance"])
        raise StageFailed(reason + (f" (report: {failed / 'report.md'})" if failed else ""))
    results = curriculum_results(top, stage_values, wall)
    run_dir = None
    if not args.no_report:
        iv = stage_values.get("imitate") or {}
        if iv.get("result"):
            run_dir = rep.imitation_report(args.runs_dir, "curriculum", "SUCCESS",
                                           report_values(iv, demo), _command(args))
            md = run_dir / "report.md"
            md.write_text(md.read_text().replace(
                "# scaffold run: curriculum (SUCCESS)",
                "# scaffold run: curriculum (SUCCESS)\n\n" + "\n".join(
                    curriculum_lines(results)), 1))
        else:
            run_dir = rep.new_run_dir(args.runs_dir, "curriculum")
            rep.write(run_dir, "curriculum", "SUCCESS", results, [], curriculum_lines(results),
                      _command(args))
        report.stamp(run_dir, provenance=box["provenance"])
    _emit(args, out, "curriculum", RunResult(result.status, result.ticks, wall), results,
          run_dir, "\n".join(curriculum_lines(results)))
    return 0


def curriculum_results(top: dict[str, Any], stage_values: dict[str, dict], wall: float
                       ) -> dict[str, Any]:
    ran, skipped = top.get("ran") or {}, top.get("skipped") or []
    out: dict[str, Any] = {"wall_s": round(wall, 1),
                           "stages": [{"stage": s, "ran": s in ran,
                                       "wall_s": round(float(ran.get(s, 0.0)), 1),
                                       "skipped": s in skipped} for s in ORDER]}
    g = stage_values.get("guided-grasp", {}).get("episodes")
    if g:
        out["guided"] = {"n": len(g), "successes": sum(bool(e["success"]) for e in g)}
    a = stage_values.get("autonomous-grasp", {}).get("evaluation")
    if a:
        out["autonomous"] = {"n": len(a), "successes": sum(bool(e["success"]) for e in a)}
    e = stage_values.get("explore", {})
    if e.get("trained"):
        out["explore"] = {"n_samples": len(e.get("samples") or []),
                          "metrics": e["trained"].get("metrics")}
    i = stage_values.get("imitate", {})
    if i.get("result"):
        out["imitate"] = contract_doc(i)
    return out


def curriculum_lines(results: dict[str, Any]) -> list[str]:
    lines = [f"- curriculum wall time: {results['wall_s']:.0f} s", "",
             "| stage | ran | wall (s) |", "| --- | --- | --- |"]
    for s in results["stages"]:
        lines.append(f"| {s['stage']} | {'ran' if s['ran'] else 'skipped (resumed)'} | "
                     f"{s['wall_s']:.0f} |")
    if "imitate" in results:
        r = results["imitate"]
        lines += ["", f"- imitation of the demonstration: success {r['success']}; plan "
                  + ", ".join(f"{p['behavior']} {tuple(p['params_cm'])}" for p in r["plan"])
                  + f"; errors (cm) {r['errors_cm']}"]
    return lines


# --- parsers ------------------------------------------------------------------------------------


RUNNERS: dict[str, Callable[[argparse.Namespace, TextIO], int]] = {
    "explore": run_explore, "observe-demo": run_observe, "imitate": run_imitate,
    "curriculum": run_curriculum, "imitation-eval": run_imitation_eval}


def _imitation_args(p: argparse.ArgumentParser, *, demo_required: bool,
                    mode: bool = True) -> None:
    p.add_argument("--demo", required=demo_required, metavar="NAME|PATH",
                   help="a bundled demonstration (scaffold demos) or a demo JSON file")
    if mode:
        p.add_argument("--mode", dest="imitate_mode", choices=MODES, default=None,
                       help="imitation (through the sub-goals), emulation (the goal only), "
                            "auto (imitation, else emulation)")
    p.add_argument("--retries", type=int, default=2,
                   help="re-plans of a missed sub-goal before going on")
    p.add_argument("--reuse", action="store_true",
                   help="imitate the cached observation of this demo instead of observing again")
    p.add_argument("--settle-s", type=float, default=None, metavar="S",
                   help="wall seconds to let objects come to rest after a spawn or a behaviour "
                        "(default 0.6)")
    p.add_argument("--tutor-hand", action="store_true",
                   help="the tutor's hand is visible (black, as in the paper) and hides part of "
                        "the object while it demonstrates")


def extend_run(run: argparse.ArgumentParser) -> None:
    """Add this half's trees to ``scaffold run`` (its parser belongs to commands.py)."""
    for action in run._actions:
        if action.dest == "tree":
            action.choices = tuple(action.choices or ()) + TREES
            break
    for action in run._actions:  # --mode: the grasp modes, and the imitation modes too
        if "--mode" in action.option_strings:
            action.choices = tuple(action.choices or ()) + MODES
            action.help = ("autonomous-grasp: lookup|retarget; imitate, curriculum, "
                           "imitation-eval: imitation|emulation|auto")
    _imitation_args(run, demo_required=False, mode=False)
    run.add_argument("--seeds", metavar="SEEDS", default=None,
                     help="imitation-eval: one generated demonstration (random:SEED) per seed, "
                          "each shown with and without pauses, with its own tutor seed; e.g. "
                          f"100-109 or 100,105 (default {HELD_OUT_SEEDS}, held out: development "
                          "uses seeds below 100). On Dask, one demonstration per trial: "
                          "`scaffold sweep explore,imitation-eval --seeds 100-119`")
    run.add_argument("--n", type=int, default=None,
                     help="imitation-eval: instead of --seeds, the N seeds from --seed")
    run.add_argument("--observe-only", action="store_true",
                     help="imitation-eval: pause detection only (the demos with pauses)")
    run.add_argument("--camera-hz", type=float, default=5.0,
                     help="curriculum: camera rate between recordings (default 5 Hz)")
    run.add_argument("--explore-shapes", metavar="S1,S2,...",
                     help=f"explore: objects, cycled (default {','.join(SHAPE_NAMES)})")
    run.add_argument("--explore-area", choices=AREAS, default="table",
                     help="explore: where episodes put the object (default table: anywhere "
                          "reachable and in view; spot: within 5 cm of the default spot)")
    run.add_argument("--explore-acts", metavar="A,B+C,...",
                     help="explore: what an episode does, cycled (default "
                          + ",".join("+".join(k) for k in KINDS) + ")")
    previous = run.get_default("func")

    def dispatch(args: argparse.Namespace, out: TextIO) -> int:
        if args.tree in RUNNERS:
            args.imitate_mode = args.mode if args.mode in MODES else None
            if args.mode in MODES:  # the grasp stages of the curriculum keep their default
                args.mode = "retarget"
            if args.tree in ("observe-demo", "imitate") and not args.demo:
                raise StageFailed(f"`scaffold run {args.tree}` needs --demo NAME|PATH "
                                  "(see `scaffold demos`)")
            return RUNNERS[args.tree](args, out)
        return previous(args, out)

    run.set_defaults(func=dispatch)


def add_parsers(sub: Any, common: Callable[..., argparse.ArgumentParser]) -> None:
    extend_run(sub.choices["run"])
    p = common(sub.add_parser("imitate", help="observe a demonstration and imitate it "
                                              "(JSON contract)"), bus=True)
    _imitation_args(p, demo_required=True)
    p.add_argument("--json", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--motion-timeout", type=float, default=180.0)
    p.add_argument("--runs-dir", default="runs")
    p.add_argument("--no-report", action="store_true")
    p.set_defaults(func=cmd_imitate)
    p = sub.add_parser("demos", help="the bundled demonstrations")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_demos)
