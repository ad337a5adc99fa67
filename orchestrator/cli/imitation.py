"""The imitation half's commands: ``run explore|observe-demo|imitate``, ``scaffold imitate``
(a fixed JSON contract, docs/contract_imitation.md) and ``scaffold demos``.

Each builds its tree, ticks it against the stack its connector gives, draws it live (stderr
when --json), and writes ``runs/<timestamp>/``. An observation is cached under the data
directory (observations/<name>.json) so ``--reuse`` and the curriculum can imitate a
demonstration seen earlier without the tutor showing it again.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import py_trees

from orchestrator import report
from orchestrator import report_imitation as rep
from orchestrator.cli.common import (
    EXIT_DONE,
    EXIT_FAILED,
    StageFailed,
    UsageError,
    command,
    display,
    dumps,
    emit,
    failure_report,
    provenance,
    run_dir_for,
    settle,
    timeouts,
)
from orchestrator.cli.connect import Connector
from orchestrator.nodes import BusLike, Compute, StepFailed, View, request
from orchestrator.report import jsonable
from orchestrator.stages.explore import (
    KINDS,
    SHAPE_NAMES,
    ExploreConfig,
    build_explore,
    cm,
    metric_text,
    parse_acts,
)
from orchestrator.stages.imitation import (
    ImitationConfig,
    build_imitate,
    build_observe,
    gt_center,
    gt_lookup,
)
from orchestrator.trees import RunResult, Timeouts, board, new_namespace, read_board, run_tree
from services.common.config import data_dir_from_args
from services.common.errors import ScaffoldError

ALL = ["sim", "perception", "force_control", "affordance", "imitation"]
NEEDS = {"explore": ["sim", "perception", "force_control", "affordance"]}
IMITATE_KEYS = ["result", "evaluation", "steps", "observed", "tutor", "pause_eval", "log",
                "track_record", "start_gt_objects", "spawned", "attempts", "replans", "budget"]


@contextlib.contextmanager
def reporting(args: argparse.Namespace, connect: Connector, tree: str, needs: list[str],
              seeds: Any) -> Iterator[tuple[Any, dict[str, Any]]]:
    """The stack for one command, and a dict that gets the run's provenance on the way out
    (the stack still up, so the services' configs are in it). A StageFailed inside writes
    the failed run's report (into ``box["run_dir"]`` if the command made one) first."""
    box: dict[str, Any] = {"provenance": None, "run_dir": None}
    t0 = time.monotonic()
    with connect(args, needs) as bus:
        try:
            yield bus, box
        except StageFailed as exc:
            box["provenance"] = provenance(args, bus, time.monotonic() - t0, seeds)
            run_dir = failure_report(args, tree, str(exc), box["provenance"], box["run_dir"])
            if run_dir is None:
                raise
            raise StageFailed(f"{exc} (report: {run_dir / 'report.md'})") from exc
        box["provenance"] = provenance(args, bus, time.monotonic() - t0, seeds)


def load_demo(spec: str) -> dict:
    from services.evaluation.random_demos import load_demo as _load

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


def explore_config(args: argparse.Namespace) -> ExploreConfig:
    shapes = tuple(x for x in (args.explore_shapes or "").split(",") if x) or SHAPE_NAMES
    kinds = parse_acts(args.explore_acts) if args.explore_acts else KINDS
    return ExploreConfig(trials=int(args.trials), seed=int(args.seed), shapes=shapes,
                         kinds=kinds, area=str(getattr(args, "explore_area", None) or "table"),
                         settle_s=settle(args), timeouts=timeouts(args, settle_s=True))


def explore(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    cfg = explore_config(args)
    t0 = time.monotonic()
    with reporting(args, connect, "explore", NEEDS["explore"], int(args.seed)) as (bus, box):
        res, v = run_one(bus, display(args, out), "explore", lambda ns: build_explore(ns, cfg),
                         cfg.initial(), ["trained", "samples", "outcomes"])
        if not args.no_report:  # the model as fitted, for the predicted-vs-actual picture
            v["model_doc"] = bus.request("affordance", "effect/model", {},
                                         timeout=args.timeout)
    return finish_explore(args, out, res, v, time.monotonic() - t0, box["provenance"])


def effect_rows(samples: list[dict], model_doc: dict | None) -> list[dict]:
    """Per sample: its behaviour, the object's displacement the model predicts (the model
    fitted to these samples, so in-sample) and the displacement that happened, in metres."""
    if not samples or not model_doc or not model_doc.get("model"):
        return []
    from services.contracts.state import POS
    from services.models.effects import EffectModel

    model = EffectModel.from_dict(model_doc["model"])
    rows = []
    for s in samples:
        f0 = np.asarray(s["f0"], dtype=np.float64)
        f1 = np.asarray(s["f1"], dtype=np.float64)
        if not model.knows(str(s["behavior"]), f0):
            continue
        pred = model.predict(f0, str(s["behavior"]),
                             np.asarray(s["rho_f"], dtype=np.float64).reshape(1, 3))[0]
        rows.append({"behavior": str(s["behavior"]), "predicted": pred[POS],
                     "actual": f1[POS] - f0[POS]})
    return rows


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
        run_dir = run_dir_for(args, "explore")
        figs = []
        rows = effect_rows(v.get("samples") or [], v.get("model_doc"))
        if rows:
            from orchestrator.pictures import fig_effects

            figs.append(fig_effects(run_dir / "effects.png", rows,
                                    "exploration: the effect model's prediction against what "
                                    "happened (in-sample)"))
        rep.write(run_dir, "explore", res.status.value, results, figs, lines, command(args))
        report.stamp(run_dir, provenance=prov)
    text = (f"explore: {results['n_samples']} effect samples {results['by_behavior']}; "
            f"model v{results['version']}: " + "; ".join(
                metric_text(b, m) for b, m in (results["metrics"] or {}).items()))
    emit(args, out, "explore", res, results, run_dir, text)
    return 0


# --- observe-demo, imitate -----------------------------------------------------------------------


def imitation_config(args: argparse.Namespace, demo: dict, *, observe: bool = True,
                     mode: str | None = None) -> ImitationConfig:
    return ImitationConfig(demo=demo, mode=mode or getattr(args, "imitate_mode", None)
                           or "imitation", seed=int(args.seed),
                           retries=int(getattr(args, "retries", 2)),
                           observe=observe, settle_s=settle(args),
                           timeouts=timeouts(args, settle_s=True),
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


def needs_demo(args: argparse.Namespace, tree: str) -> None:
    """A usage error (exit 2): observe-demo and imitate need a demonstration."""
    if not getattr(args, "demo", None):
        raise UsageError(f"`scaffold run {tree}` needs --demo NAME|PATH (see `scaffold demos`)")


def observe(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    needs_demo(args, "observe-demo")
    demo = load_demo(args.demo)
    cfg = imitation_config(args, demo)
    with reporting(args, connect, "observe-demo", ALL, int(args.seed)) as (bus, box):
        res, v = run_one(bus, display(args, out), "observe-demo",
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
        run_dir = run_dir_for(args, "observe-demo")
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
                  command(args))
        report.stamp(run_dir, provenance=prov)
    text = (f"observed {demo.get('name')}: {len(results['subgoals'] or [])} sub-goal(s), "
            f"{len(results['pauses'] or [])} pause(s) (true {len(results['true_pauses'] or [])})"
            f", pause F1 {ev.get('f1', float('nan')):.2f}"
            + (f"; fallback: {results['fallback']}" if results["fallback"] else ""))
    emit(args, out, "observe-demo", res, results, run_dir, text)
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


def _imitate(args: argparse.Namespace, out: TextIO, connect: Connector, *,
             contract: bool) -> int:
    demo = load_demo(args.demo)
    mode = args.imitate_mode or "imitation"
    with reporting(args, connect, "imitate", ALL, int(args.seed)) as (bus, box):
        v = imitate_once(bus, args, display(args, out), demo, mode, reuse=args.reuse)
    ok = bool(v["result"]["success"])
    run_dir = None
    if not args.no_report:
        run_dir = rep.imitation_report(args.runs_dir, "imitate", "SUCCESS" if ok else "FAILURE",
                                       report_values(v, demo), command(args),
                                       run_dir=getattr(args, "run_dir", None))
        report.stamp(run_dir, provenance=box["provenance"], status="SUCCESS" if ok else
                     "FAILURE")
    if args.json:
        doc = contract_doc(v) if contract else {
            "tree": "imitate", **contract_doc(v), "log": v.get("log", []),
            "replans": v.get("replans", []), "budget": v.get("budget"),
            "pause_eval": v.get("pause_eval"), "evaluation": v.get("evaluation"),
            "run_dir": str(run_dir) if run_dir else None}
        out.write(dumps(doc) + "\n")
    else:
        out.write(imitation_text(v) + (f"\nreport: {run_dir / 'report.md'}" if run_dir else "")
                  + "\n")
    return EXIT_DONE if ok else EXIT_FAILED


def imitate_stage(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    """``scaffold run imitate``: the contract's fields and the run's log, replans, budget."""
    needs_demo(args, "imitate")
    return _imitate(args, out, connect, contract=False)


def imitate(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    """``scaffold imitate``: exactly the contract's JSON (docs/contract_imitation.md)."""
    return _imitate(args, out, connect, contract=True)


def demos(args: argparse.Namespace, out: TextIO, _connect: Connector) -> int:
    from services.contracts.demo import bundled_demos

    found = bundled_demos()
    if args.json:
        out.write(dumps(found) + "\n")
        return 0
    width = max([len(d["name"]) for d in found] + [4])
    out.write(f"{'NAME':<{width}}  DESCRIPTION\n")
    for d in found:
        out.write(f"{d['name']:<{width}}  {d.get('description', '')}\n")
    return 0


