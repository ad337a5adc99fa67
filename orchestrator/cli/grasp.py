"""The grasp half's commands: ``run calibrate|guided-grasp|train-handles|autonomous-grasp|
self-explore``, ``detect-handles`` and ``grasp``.

Each builds a tree, ticks it against the stack its connector gives, draws it live on stderr
(stdout when not --json), and writes the run's report under runs/<timestamp>/. The JSON
shapes of detect-handles and grasp are fixed contracts (docs/contract_grasp.md).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import py_trees

from orchestrator import report
from orchestrator.cli.common import (
    EXIT_DONE,
    EXIT_FAILED,
    StageFailed,
    command,
    display,
    dumps,
    emit,
    object_arg,
    provenance,
    run_dir_for,
    timeouts,
    writes_report,
)
from orchestrator.cli.connect import Connector
from orchestrator.stages import calibrate as cal_stage
from orchestrator.stages.grasping import (
    EVAL_YAWS,
    GUIDED_YAWS,
    GraspConfig,
    build_autonomous,
    build_guided,
    build_self_explore,
    curve_rates,
    evaluation_plan,
    even_yaws,
    reachable_yaws,
    teaching_plan,
    yaw_gap,
)
from orchestrator.stages.handles import (
    DetectConfig,
    build_detect,
    build_train,
    by_object,
    detect_initial,
    summarise,
)
from orchestrator.stages.judge import JudgeConfig
from orchestrator.trees import RunResult, Timeouts, board, new_namespace, read_board, run_tree

NEEDS = {
    "calibrate": ["sim", "perception", "force_control"],
    "guided-grasp": ["sim", "perception", "force_control", "affordance"],
    "train-handles": ["sim", "perception", "affordance"],
    "autonomous-grasp": ["sim", "perception", "force_control", "affordance"],
    "self-explore": ["sim", "perception", "force_control", "affordance"],
}
EPISODE_KEYS = ("object", "yaw_deg", "success", "lifted", "lift_height_m", "gt_touching",
                "rise_m", "touched", "experience", "region_offset", "reason", "unreachable",
                "plan", "tries")


def _execute(args: argparse.Namespace, out: TextIO, connect: Connector, tree: str,
             build: Callable[[str], Any], initial: dict[str, Any], keys: list[str],
             prepare: Callable[[Any], tuple[Callable[[str], Any], dict[str, Any]]] | None = None,
             ) -> tuple[RunResult, dict[str, Any]]:
    """Build, tick against the stack, read back the blackboard; FAILURE raises StageFailed.

    ``prepare(bus)`` may ask the stack something first and return the tree and its inputs
    (the one stack serves both, embedded or not). While the stack is still up, the run's
    provenance (the services' configs among it) is kept in ``args.provenance`` for
    ``_finish``; a failed stage run writes its report (headed FAILED) before raising.
    """
    ns = new_namespace(tree)
    t0 = time.monotonic()
    with connect(args, NEEDS.get(tree, ["sim", "perception", "force_control",
                                        "affordance"])) as bus:
        if prepare is not None:
            build, initial = prepare(bus)
        board(ns, initial)
        root = build(ns)
        if tree == "guided-grasp" and writes_report(args):  # the report's wrench picture
            from orchestrator.trace import WrenchTrace

            args.trace = WrenchTrace(bus)
        result = run_tree(root, bus, out=display(args, out))
        args.provenance = provenance(args, bus, time.monotonic() - t0)
    values = read_board(ns, keys)
    py_trees.blackboard.Blackboard.clear()
    if result.status != py_trees.common.Status.SUCCESS:
        reason = result.reason or f"{tree} failed"
        run_dir = _failure_report(args, tree, result, values, reason)
        raise StageFailed(reason + (f" (report: {run_dir / 'report.md'})" if run_dir else ""))
    return result, values


def _failure_report(args: argparse.Namespace, tree: str, result: RunResult,
                    values: dict[str, Any], reason: str) -> Path | None:
    """A failed grasp stage's report: the reason, and the episodes it got through."""
    if not writes_report(args):
        return None
    run_dir = run_dir_for(args, tree)
    results: dict[str, Any] = {"reason": reason, "ticks": result.ticks,
                               "wall_s": round(result.wall_s, 2)}
    for key in ("episodes", "evaluation"):
        try:
            if values.get(key):
                got = _outcome(values[key])
                # the episodes as a successful run reports them (counts beside the list); an
                # evaluation's under its own name
                results.update(got if key == "episodes" else {key: got})
        except (KeyError, TypeError, ValueError):  # a half-written record: the reason stands
            pass
    report.write_report(run_dir, tree, result.status.value, results, [], Path(args.runs_dir),
                        command(args), provenance=getattr(args, "provenance", None),
                        error=reason)
    return run_dir


def _training_yaws(args: argparse.Namespace) -> tuple[float, ...]:
    """--yaw-start spreads --orientations over the full turn; else over the reachable arcs
    (a stage without training orientations, autonomous-grasp, gets the default ones)."""
    n = getattr(args, "orientations", len(GUIDED_YAWS))
    if getattr(args, "yaw_start", None) is not None:
        return tuple(even_yaws(n, args.yaw_start))
    return tuple(reachable_yaws(n))


def grasp_config(args: argparse.Namespace, **over: Any) -> GraspConfig:
    yaws = getattr(args, "yaws", None) or _training_yaws(args)
    fields: dict[str, Any] = dict(
        object=object_arg(args.object), xy=tuple(args.xy), yaws=yaws, seed=args.seed,
        lift_m=args.lift_m, learner=getattr(args, "learner", None) or "scaffold",
        mode=args.mode, eval_every=getattr(args, "eval_every", 0),
        stop_at=getattr(args, "stop_at", 0.8), tau=args.tau,
        detector=getattr(args, "detector", None),
        retries=getattr(args, "grasp_retries", 2),
        timeouts=timeouts(args),
        judge=JudgeConfig(rise_m=args.rise_m), require_wrench_model=not args.allow_tare)
    if args.eval_yaws:
        fields["eval_yaws"] = args.eval_yaws
    teach = _teach_objects(getattr(args, "teach", None))
    if teach:
        fields["objects"], fields["yaws"] = teaching_plan(teach, yaws,
                                                          getattr(args, "per_object", None))
    evaluated = _teach_objects(getattr(args, "eval_objects", None))
    if evaluated:
        fields["eval_objects"], fields["eval_yaws"] = evaluation_plan(
            evaluated, fields.get("eval_yaws", EVAL_YAWS))
    fields.update(over)
    return GraspConfig(**fields)


def _teach_objects(text: str | None) -> tuple[str, ...]:
    """--teach, --eval-objects: comma-separated names or paths; a set's name (``training``,
    ``novel``) stands for the bundled objects of that set."""
    if not text:
        return ()
    from services.sim.objects import SET_NAMES, catalog
    names: list[str] = []
    for item in (x.strip() for x in text.split(",")):
        if item in SET_NAMES:
            names += [o["name"] for o in catalog() if o["set"] == item]
        elif item:
            names.append(object_arg(item))
    return tuple(names)


def _episodes(recs: list[dict]) -> list[dict]:
    out = []
    for r in recs:
        e = {k: r.get(k) for k in EPISODE_KEYS}
        e["n_touch_points"] = int(len(np.asarray(r.get("touch_points", [])).reshape(-1, 3)))
        out.append(e)
    return out


def _outcome(recs: list[dict]) -> dict[str, Any]:
    """The counts of grasp_counts and the episodes themselves."""
    return {**grasp_counts(recs), "episodes": _episodes(recs)}


def grasp_counts(recs: list[dict]) -> dict[str, Any]:
    """Counts: ``lifted`` by ground truth (the figure), ``successes`` by the robot's own
    judgement, and their agreement over the episodes where ground truth is known."""
    rates = curve_rates(recs)
    agree = rates["agreement"]
    return {"n": len(recs), "successes": rates["judged_k"], "lifted": rates["k"],
            "agreement": None if agree is None else round(agree, 4),
            "unreachable": int(sum(bool(r.get("unreachable")) for r in recs)),
            # with retries: the first try's figures beside the final ones
            "first_try_successes": int(sum(bool((r.get("tries") or [{}])[0].get("success"))
                                           for r in recs)),
            "first_try_lifted": int(sum(bool((r.get("tries") or [{}])[0].get("lifted"))
                                        for r in recs))}


def _finish(args: argparse.Namespace, out: TextIO, tree: str, result: RunResult,
            results: dict[str, Any], figures: Callable[[Path], list[Path]],
            text: str) -> int:
    run_dir = None
    if not args.no_report:
        run_dir = run_dir_for(args, tree)
        figs = figures(run_dir)
        report.write_report(run_dir, tree, result.status.value, results, figs,
                            Path(args.runs_dir), command(args),
                            provenance=getattr(args, "provenance", None))
    emit(args, out, tree, result, results, run_dir, text)
    return 0


# --- run <tree> ---------------------------------------------------------------------------------


def calibrate(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    t = Timeouts(query_s=max(args.timeout, 1.0))
    res, v = _execute(args, out, connect, "calibrate", lambda ns: cal_stage.build_calibrate(
        ns, t, camera=not args.wrench_only, wrench=not args.camera_only,
        wrench_poses=args.wrench_poses, camera_grid=args.camera_grid), {}, ["calibration"])
    cal = v.get("calibration", {})
    return _finish(args, out, "calibrate", res, {"calibration": cal}, lambda _d: [],
                   cal_stage.summary(cal))


def guided(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    cfg = grasp_config(args)
    res, v = _execute(args, out, connect, "guided-grasp", lambda ns: build_guided(ns, cfg),
                      cfg.initial(), ["episodes", "curve"])
    recs = v.get("episodes", [])
    results = {"object": cfg.object, **_outcome(recs), "curve": v.get("curve", [])}

    def figs(d: Path) -> list[Path]:
        out_figs = [report.fig_first_contacts(recs, d / "first_contacts.png"),
                    *report.fig_views(recs, d, "view", handles=False)]
        wrench = report.fig_wrench(getattr(args, "trace", None), d / "wrench_pushes.png")
        if wrench is not None:
            out_figs.append(wrench)
        if results["curve"]:
            out_figs += _curve_figures(args, "scaffolded", results["curve"], d)
        return out_figs

    text = (f"guided grasps of {cfg.object}: {results['successes']}/{results['n']} lifted "
            f"(robot's judgement), {results['lifted']}/{results['n']} (ground truth)")
    return _finish(args, out, "guided-grasp", res, results, figs, text)


def _scoring_objects(args: argparse.Namespace, bus: Any) -> tuple[dict, ...]:
    """Training = objects with guided experiences; novel = the other handled objects."""
    cat = bus.request("sim", "scene/catalog", {}, timeout=args.timeout)
    exps = bus.request("affordance", "experiences", {"kind": "guided"}, timeout=args.timeout)
    trained = {e["object"] for e in exps.get("experiences", [])}
    names = args.objects or [o["name"] for o in cat.get("objects", []) if o.get("handled")]
    # the catalog's novel set stays novel; a training-set object no guided grasp touched yet
    # is neither (it would blur both figures)
    listed = {o["name"]: o.get("set") for o in cat.get("objects", [])}

    def which(n: str) -> str:
        if n in trained:
            return "training"
        return "unseen training-set" if listed.get(n) == "training" else "novel"

    yaws = args.detect_yaws or (30.0,)
    return tuple({"object": n, "set": which(n), "yaw": y} for n in names for y in yaws)


def _compare_label(c: dict) -> str:
    return f"learner {c['learner']}" if c.get("learner") else f"at tau {c['tau']:g}"


def train(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    chosen: dict[str, DetectConfig] = {}

    def prepare(bus: Any) -> tuple[Callable[[str], Any], dict[str, Any]]:
        objects = () if args.no_score else _scoring_objects(args, bus)
        cfg = DetectConfig(objects=objects, learner=args.learner or "scaffold",
                           kinds=tuple(args.kinds), tau=args.tau, seed=args.seed,
                           detector=getattr(args, "detector", None),
                           timeouts=timeouts(args))
        chosen["cfg"] = cfg
        return (lambda ns: build_train(ns, cfg)), detect_initial(cfg)

    res, v = _execute(args, out, connect, "train-handles", lambda ns: None, {},
                      ["trained", "detections"], prepare=prepare)
    cfg = chosen["cfg"]
    trained, dets = v.get("trained", {}), v.get("detections", [])
    sets = summarise(dets) if dets else {}
    per = [{k: d.get(k) for k in ("object", "set", "yaw_deg", "tau", "precision", "recall",
                                  "f1", "compare", "gt_reason")} for d in dets]
    results = {"learner": cfg.learner, "trained": trained, "sets": sets, "detections": per,
               "by_object": by_object(dets) if dets else {}}

    def figs(d: Path) -> list[Path]:
        out_figs = [report.fig_detector(trained, d / "detector.png")]
        if dets:
            out_figs.append(report.fig_classification(dets, d / "classification.png"))
            out_figs += report.fig_views(dets, d, "detection_view", most=4)
            out_figs.append(report.save_views(dets, d / "views.npz"))
        return out_figs

    lines = [f"trained {cfg.learner}: tau {float(trained.get('tau', float('nan'))):.3f} "
             f"({trained.get('tau_rule', '')}), {trained.get('n_experiences')} experiences"]
    for name, o in results["by_object"].items():
        if len(o["yaws"]) > 1:
            lines.append(f"{name} ({o['set']}): F1 {o['f1']:.2f} over yaws "
                         f"{','.join(f'{y:g}' for y in o['yaws'])} (per yaw "
                         f"{', '.join(f'{f:.2f}' for f in o['f1_per_yaw'])})")
    for name, s in sets.items():
        lines.append(f"{name}: F1 {s['f1']:.2f} (P {s['precision']:.2f}, R {s['recall']:.2f})"
                     + (f"; {_compare_label(s['compare'])}: F1 {s['compare']['f1']:.2f} (P "
                        f"{s['compare']['precision']:.2f}, R {s['compare']['recall']:.2f})"
                        if "compare" in s else ""))
    return _finish(args, out, "train-handles", res, results, figs, "\n".join(lines))


def autonomous(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    cfg = grasp_config(args, store=False)
    trained: dict[str, list[float]] = {}

    def prepare(bus: Any) -> tuple[Callable[[str], Any], dict[str, Any]]:
        # the orientations taught so far (of any object): the evaluation's distance from them
        kind = "guided" if cfg.learner == "scaffold" else "self"
        rows = bus.request("affordance", "experiences", {"kind": kind},
                           timeout=args.timeout).get("experiences", [])
        trained["yaws"] = sorted({float(r["orientation_deg"]) for r in rows
                                  if r.get("success")})
        return (lambda ns: build_autonomous(ns, cfg)), cfg.initial()

    res, v = _execute(args, out, connect, "autonomous-grasp", lambda ns: None, {}, ["evaluation"],
                      prepare=prepare)
    recs = v.get("evaluation", [])
    yaws = trained.get("yaws", [])
    objects = list(dict.fromkeys(cfg.eval_objects)) or [cfg.object]
    results = {"object": cfg.object if not cfg.eval_objects else ",".join(objects),
               "mode": cfg.mode, "learner": cfg.learner,
               "eval_yaws": list(cfg.eval_yaws), "training_yaws": yaws,
               "eval_gap_deg": round(yaw_gap(cfg.eval_yaws, yaws), 2) if yaws else None,
               **_outcome(recs)}
    if cfg.eval_objects:
        results["eval_objects"] = list(cfg.eval_objects)
        results["by_object"] = {o: grasp_counts([r for r in recs if r.get("object") == o])
                                for o in objects}
    text = (f"autonomous grasps of {results['object']} ({cfg.mode}): lifted {results['lifted']}/"
            f"{results['n']} (ground truth; first try {results['first_try_lifted']}), judged "
            f"{results['successes']}/{results['n']} by the robot; agreement "
            f"{results['agreement']}; unreachable {results['unreachable']}")
    for o, r in results.get("by_object", {}).items():
        text += (f"\n  {o}: lifted {r['lifted']}/{r['n']} (first try {r['first_try_lifted']}), "
                 f"judged {r['successes']}, unreachable {r['unreachable']}")
    return _finish(args, out, "autonomous-grasp", res, results,
                   lambda d: [report.fig_first_contacts(recs, d / "autonomous_contacts.png"),
                              *report.fig_views(recs, d, "view")],
                   text)


def self_explore(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    base = args.yaws or _training_yaws(args)
    trials = tuple(base[k % len(base)] for k in range(args.trials))
    cfg = grasp_config(args, yaws=trials, learner="self",
                        eval_every=args.eval_every or max(args.trials // 6, 1))
    res, v = _execute(args, out, connect, "self-explore", lambda ns: build_self_explore(ns, cfg),
                      cfg.initial(), ["episodes", "curve"])
    recs = v.get("episodes", [])
    results = {"object": cfg.object, **_outcome(recs), "curve": v.get("curve", [])}
    text = (f"self-exploration on {cfg.object}: {results['successes']}/{results['n']} "
            f"reaches judged lifted ({results['lifted']} by ground truth); curve (trials, "
            f"lifted rate) {[(p['trials'], p['rate']) for p in results['curve']]}")
    return _finish(args, out, "self-explore", res, results,
                   lambda d: _curve_figures(args, "self-explored", results["curve"], d), text)


def _curve_figures(args: argparse.Namespace, label: str, curve: list[dict],
                   d: Path) -> list[Path]:
    """This run's curve; beside it, the newest curve of the other kind under --runs-dir."""
    figs = [report.fig_learning_curve({label: curve}, d / "learning_curve.png")]
    others = {k: v for k, v in report.latest_curves(Path(args.runs_dir)).items() if k != label}
    if others:
        figs.append(report.fig_learning_curve({**others, label: curve},
                                              d / "learning_curves_compared.png"))
    return figs


# --- detect-handles, grasp (fixed JSON contracts) -----------------------------------------------


def detect(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    t = timeouts(args)
    learner = args.learner or "scaffold"
    initial = {"object": object_arg(args.object), "yaw": float(args.yaw),
               "xy": np.asarray(args.xy, dtype=np.float64), "episode": 0}
    _res, v = _execute(args, out, connect, "detect-handles", lambda ns: build_detect(
        ns, t, learner=learner, tau=args.tau, seed=args.seed), initial,
        ["detection", "gt_objects", "spawned"])
    d, spawned = v["detection"], v["spawned"]
    gt = [o for o in v["gt_objects"].get("objects", []) if o.get("id") == spawned["id"]]
    if not gt:
        raise StageFailed("sim/gt/objects does not list the spawned object")
    doc = {"object_pose": {"position": [float(x) for x in gt[0]["position"]],
                           "yaw_deg": float(gt[0].get("yaw_deg", args.yaw))},
           "voxels": np.asarray(d["voxels"], dtype=np.float64).tolist(),
           "handle": [int(x) for x in d["handle"]],
           "gt_handle": [int(x) for x in d["gt_handle"]],
           "tau": float(d["tau"]),
           **{k: None if d.get(k) is None else float(d[k]) for k in ("precision", "recall",
                                                                      "f1")}}
    if d.get("gt_reason"):
        doc["gt_reason"] = str(d["gt_reason"])
    if args.picture:
        pic = Path(args.picture)
        pic.parent.mkdir(parents=True, exist_ok=True)
        made = report.fig_views([{**d, "object": spawned["name"]}], pic.parent,
                                pic.stem, most=1)
        if made and made[0] != pic:
            made[0].replace(pic)
    if args.json:
        out.write(dumps(doc) + "\n")
    else:
        scores = (f"precision {doc['precision']:.2f}, recall {doc['recall']:.2f}, F1 "
                  f"{doc['f1']:.2f}" if doc["f1"] is not None
                  else f"not scored: {doc.get('gt_reason')}")
        out.write(f"{spawned['name']} at yaw {doc['object_pose']['yaw_deg']:g}: "
                  f"{sum(doc['handle'])} of {len(doc['handle'])} voxels handle "
                  f"(truth {sum(doc['gt_handle'])}); tau {doc['tau']:.3f}: {scores}\n")
    return 0


def grasp(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    cfg = GraspConfig(object=object_arg(args.object), xy=tuple(args.xy),
                      eval_yaws=(float(args.yaw),), mode=args.mode, seed=args.seed,
                      learner=args.learner or "scaffold", tau=args.tau, store=False,
                      detector=args.detector, retries=0,  # the contract: one grasp
                      timeouts=timeouts(args))
    _res, v = _execute(args, out, connect, "autonomous-grasp", lambda ns: build_autonomous(ns, cfg),
                       cfg.initial(), ["evaluation"])
    rec = v["evaluation"][-1]
    doc = {"success": bool(rec["success"]), "lifted": bool(rec.get("lifted")),
           "lift_height_m": float(rec.get("lift_height_m") or 0.0), "mode": cfg.mode}
    if args.json:
        out.write(dumps(doc) + "\n")
    else:
        out.write(f"grasp ({cfg.mode}): {'success' if doc['success'] else 'failure'} "
                  f"(robot's judgement); ground truth lifted {doc['lifted']}, "
                  f"{doc['lift_height_m'] * 100:.1f} cm\n")
    return EXIT_DONE if doc["success"] else EXIT_FAILED  # the robot's own judgement


