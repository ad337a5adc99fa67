"""``scaffold run curriculum``: every stage in order on one stack, each skipped when the data
directory already holds its result (so a curriculum cut short resumes where it stopped).

It takes the options of the stages it runs (the grasp stages', explore's and imitation's)
and forwards each to its stage.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any, TextIO

import py_trees

from orchestrator import report
from orchestrator import report_imitation as rep
from orchestrator.cli.common import (
    StageFailed,
    command,
    display,
    emit,
    failure_report,
    run_dir_for,
    timeouts,
)
from orchestrator.cli.connect import Connector
from orchestrator.cli.grasp import grasp_config, grasp_counts
from orchestrator.cli.imitation import (
    ALL,
    IMITATE_KEYS,
    camera_restored,
    contract_doc,
    explore_config,
    imitate_tree,
    imitation_config,
    load_demo,
    load_observation,
    observation_path,
    report_values,
    reporting,
    save_observation,
)
from orchestrator.nodes import Compute, StepFailed, View, request
from orchestrator.stages import calibrate as cal_stage
from orchestrator.stages.curriculum import ORDER, StagePlan, build_curriculum, curriculum_initial
from orchestrator.stages.explore import build_explore
from orchestrator.stages.grasping import build_autonomous, build_guided, learner_info
from orchestrator.stages.handles import DetectConfig, build_train, detect_initial
from orchestrator.stages.imitation import MODES as IMITATION_MODES
from orchestrator.stages.imitation import build_observe, camera_rate
from orchestrator.trees import RunResult, board, new_namespace, read_board, run_tree
from services.common.config import data_dir_from_args


def run(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    """Every stage in order; each skipped when the data directory holds its result."""
    # --mode is either half's: a grasp mode for the grasp stages, an imitation mode for
    # imitate (the grasp stages then keep their default)
    args.imitate_mode = args.mode if args.mode in IMITATION_MODES else None
    if args.mode in IMITATION_MODES:
        args.mode = "retarget"
    data_dir = data_dir_from_args(args)
    marker = data_dir / "curriculum.json"
    t = timeouts(args, settle_s=True)
    demo = load_demo(args.demo or "fig8")
    obs_path = observation_path(data_dir, str(demo.get("name") or "demo"))
    gcfg = grasp_config(args)
    acfg = grasp_config(args, store=False)
    dcfg = DetectConfig(objects=scoring_objects(gcfg), learner="scaffold", kinds=("guided",),
                        seed=args.seed, timeouts=t)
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
                  has_guided, gcfg.initial(), ["episodes", "curve"]),
        StagePlan("train-handles", stage_ns["train-handles"], lambda ns: build_train(ns, dcfg),
                  has_detector, detect_initial(dcfg), ["trained", "detections"]),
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
    with reporting(args, connect, "curriculum", ALL, int(args.seed)) as (bus, box), \
            camera_restored(bus):
        # every stage perceives by fresh snapshots only (observe-demo raises the rate to
        # 30 Hz for its recording): frames no one reads would halve the sim's speed
        root = py_trees.composites.Sequence("curriculum", memory=True, children=[
            camera_rate(ns, t, float(args.camera_hz)), build_curriculum(ns, plans, marker)])
        result = run_tree(root, bus, out=display(args, out))
    wall = time.monotonic() - t0
    top = read_board(ns, ["ran", "skipped", "sim"])
    stage_values = {p.name: read_board(p.ns, p.keys) for p in plans}
    py_trees.blackboard.Blackboard.clear()
    if result.status != py_trees.common.Status.SUCCESS:
        reason = result.reason or "curriculum failed"
        failed = failure_report(args, "curriculum", reason, box["provenance"])
        raise StageFailed(reason + (f" (report: {failed / 'report.md'})" if failed else ""))
    results = curriculum_results(top, stage_values, wall)
    results["grasp_mode"] = args.mode
    run_dir = None
    if not args.no_report:
        iv = stage_values.get("imitate") or {}
        if iv.get("result"):
            run_dir = rep.imitation_report(args.runs_dir, "curriculum", "SUCCESS",
                                           report_values(iv, demo), command(args),
                                           run_dir=getattr(args, "run_dir", None))
            md = run_dir / "report.md"
            md.write_text(md.read_text().replace(
                "# scaffold run: curriculum (SUCCESS)",
                "# scaffold run: curriculum (SUCCESS)\n\n" + "\n".join(
                    curriculum_lines(results)), 1))
        else:
            run_dir = run_dir_for(args, "curriculum")
            rep.write(run_dir, "curriculum", "SUCCESS", results, [], curriculum_lines(results),
                      command(args))
        report.stamp(run_dir, provenance=box["provenance"])
    emit(args, out, "curriculum", RunResult(result.status, result.ticks, wall), results,
          run_dir, "\n".join(curriculum_lines(results)))
    return 0


def scoring_objects(gcfg: Any, yaw: float = 30.0) -> tuple[dict, ...]:
    """What train-handles scores in the curriculum: the taught objects (training) and the
    bundled novel objects with a handle, each once at ``yaw`` (the catalogue, read locally)."""
    from services.sim.objects import catalog

    taught = list(dict.fromkeys(gcfg.objects or (gcfg.object,)))
    novel = [o["name"] for o in catalog() if o.get("handled") and o.get("set") == "novel"
             and o["name"] not in taught]
    return tuple({"object": n, "set": "training", "yaw": yaw} for n in taught) + tuple(
        {"object": n, "set": "novel", "yaw": yaw} for n in novel)


def both_halves(results: dict[str, Any], mode: str) -> list[str]:
    """The grasp half's figures beside the paper's (report.summary_rows on this run's
    results), then the imitation half's."""
    from orchestrator import report

    latest: dict[str, Any] = {}
    if "guided" in results:
        latest["guided-grasp"] = {"results": results["guided"], "dir": "this run"}
    if results.get("curve"):
        latest["guided-grasp:curve"] = {"results": {"curve": results["curve"]},
                                        "dir": "this run"}
    if "handles" in results:
        latest["train-handles"] = {"results": {"sets": results["handles"]}, "dir": "this run"}
    if "autonomous" in results:
        latest[f"autonomous-grasp:{mode}"] = {"results": results["autonomous"],
                                              "dir": "this run"}
    rows = [r for r in report.summary_rows(latest) if r[3] == "this run" or "curve" in r[0]
            or "scaffolding" in r[0]]
    lines = ["", "## Both halves, beside the paper", "",
             "| figure | paper / goal | this run |", "| --- | --- | --- |"]
    lines += [f"| {f} | {p} | {m} |" for f, p, m, _d in rows]
    if results.get("curve"):
        lines.append("| learning curve: autonomous lifted after K guided grasps | (paper: "
                     "Fig. 5) | " + ", ".join(f"{p['trials']}: {p.get('k', '?')}/"
                                               f"{p.get('n', '?')}" for p in results["curve"])
                     + " |")
    elif "autonomous" in results and "guided" in results:
        a = results["autonomous"]
        lines.append(f"| learning curve: autonomous lifted after {results['guided']['n']} "
                     f"guided grasps | (paper: Fig. 5) | {a['lifted']}/{a['n']} (one point; "
                     "the whole curve: `--eval-every 1`, docs/results.md) |")
    if "imitate" in results:
        r = results["imitate"]
        lines.append(f"| imitation of the demonstration ({r['mode']}) | Table I: 5 steps, "
                     f"errors 0.5-4 cm | {'success' if r['success'] else 'failure'}; errors "
                     f"(cm) {', '.join('-' if e is None else f'{e:.1f}' for e in r['errors_cm'])}"
                     " |")
    return lines


def curriculum_results(top: dict[str, Any], stage_values: dict[str, dict], wall: float
                       ) -> dict[str, Any]:
    ran, skipped = top.get("ran") or {}, top.get("skipped") or []
    sim = top.get("sim") or {}
    out: dict[str, Any] = {"wall_s": round(wall, 1),
                           "stages": [{"stage": s, "ran": s in ran,
                                       "wall_s": round(float(ran.get(s, 0.0)), 1),
                                       "skipped": s in skipped,
                                       **({"sim": sim[s]} if sim.get(s) else {})}
                                      for s in ORDER]}
    g = stage_values.get("guided-grasp", {}).get("episodes")
    if g:
        out["guided"] = grasp_counts(g)
    curve = stage_values.get("guided-grasp", {}).get("curve")
    if curve:
        out["curve"] = curve
    dets = stage_values.get("train-handles", {}).get("detections")
    if dets:
        from orchestrator.stages.handles import summarise

        out["handles"] = summarise(dets)
    a = stage_values.get("autonomous-grasp", {}).get("evaluation")
    if a:
        out["autonomous"] = {"object": a[0].get("object", "mug"), **grasp_counts(a)}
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
             "| stage | ran | wall (s) | sim (s) | of it, controller idle (s) | frames (held) "
             "| held (s) | waiting for force_control (s) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for s in results["stages"]:
        c = s.get("sim") or {}

        def num(k: str, c: dict = c) -> str:
            return "-" if c.get(k) is None else f"{c[k]:.0f}"

        lines.append(f"| {s['stage']} | {'ran' if s['ran'] else 'skipped (resumed)'} | "
                     f"{s['wall_s']:.0f} | {num('sim_s')} | {num('idle_sim_s')} | {num('frames')} "
                     f"({num('held_frames')}) | {num('held_s')} | {num('lockstep_wait_s')} |")
    if "imitate" in results:
        r = results["imitate"]
        lines += ["", f"- imitation of the demonstration: success {r['success']}; plan "
                  + ", ".join(f"{p['behavior']} {tuple(p['params_cm'])}" for p in r["plan"])
                  + f"; errors (cm) {r['errors_cm']}"]
    return lines + both_halves(results, results.get("grasp_mode", "retarget"))
