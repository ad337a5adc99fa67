"""Evaluation only, never the robot's decisions: pause F1, the true references of the
sub-goals, which sim object each row is, true centres, and the run's JSON fields.

Ground truth (sim/gt/objects, the tutor's reply, the spawn replies) is read in nodes named
"(evaluation)", after the robot's own check, for the evaluation columns of the report.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from orchestrator.nodes import Compute, View
from orchestrator.stages.imitation.config import ImitationConfig


def intervals_overlap(a0: float, a1: float, b0: float, b1: float) -> float:
    return max(0.0, min(a1, b1) - max(a0, b0))


def pause_f1(detected: Sequence[Mapping[str, Any]], true: Sequence[Mapping[str, Any]]
             ) -> dict[str, Any]:
    """Detected against true pauses. Rule: a detected pause matches a true one when their
    time intervals overlap; pairs are taken one-to-one by largest overlap first (a detected
    pause spanning two true ones matches only one of them)."""
    d = [(float(p["t0"]), float(p["t1"])) for p in detected]
    t = [(float(p["t0"]), float(p["t1"])) for p in true]
    pairs = sorted(((intervals_overlap(*a, *b), i, j) for i, a in enumerate(d)
                    for j, b in enumerate(t)), reverse=True)
    used_d: set[int] = set()
    used_t: set[int] = set()
    matches = []
    for ov, i, j in pairs:
        if ov <= 0.0 or i in used_d or j in used_t:
            continue
        used_d.add(i)
        used_t.add(j)
        matches.append((i, j))
    tp = len(matches)
    fp, fn = len(d) - tp, len(t) - tp
    p = tp / (tp + fp) if tp + fp else (1.0 if not t else 0.0)
    r = tp / (tp + fn) if tp + fn else 1.0
    f1 = 2 * p * r / (p + r) if p + r else 0.0
    return {"tp": tp, "fp": fp, "fn": fn, "precision": p, "recall": r, "f1": f1,
            "matches": sorted(matches), "rule": "interval overlap, one-to-one"}


def subgoal_references(subgoals: Sequence[Mapping[str, Any]], tutor: Mapping[str, Any] | None,
                       ) -> list[dict]:
    """Evaluation: where the object truly was at each detected sub-goal.

    The tutor reports the ground-truth centre at the end of every waypoint (where it then
    pauses, if it does); a sub-goal takes the waypoint whose end is nearest its time. Without
    the tutor's reply the perceived position stands in (source "perceived").
    """
    wps = list((tutor or {}).get("waypoints") or [])
    times = np.array([float(w["t"]) for w in wps])
    out = []
    for sg in subgoals:
        vis = bool(sg.get("visible", True))
        if len(times):
            k = int(np.argmin(np.abs(times - float(sg.get("t", times[-1])))))
            out.append({"position": np.asarray(wps[k]["position"], dtype=np.float64),
                        "visible": bool(wps[k].get("visible", vis)), "source": "tutor",
                        "waypoint": k})
        else:
            out.append({"position": np.asarray(sg["position"], dtype=np.float64),
                        "visible": vis, "source": "perceived", "waypoint": None})
    return out


def eval_rows(ns: str) -> Compute:
    """Evaluation: which spawned sim object each of the robot's rows is (nearest true start
    to the row's perceived S0 position, one-to-one), for the ground-truth columns only."""

    def step(v: View) -> str:
        s0 = np.asarray(v["s0"], np.float64)
        spawned = list(v.get("spawned") or [])
        true = [gt_lookup(v["start_gt_objects"], int(sp["id"])) for sp in spawned]
        have = [i for i, o in enumerate(true) if o is not None]
        out: list[int | None] = [None] * len(s0)
        if have:
            pos = np.array([np.asarray(true[i]["position"], np.float64)[:2] for i in have])
            d = np.linalg.norm(s0[:, None, 1:3] - pos[None, :, :], axis=2)
            for r, c in zip(*linear_sum_assignment(d), strict=True):
                out[int(r)] = have[int(c)]
        v["eval_rows"] = out
        return f"rows -> spawned objects {out}"

    return Compute("rows to sim objects (evaluation)", step, namespace=ns,
                   reads=["s0", "spawned", "start_gt_objects"], writes=["eval_rows"])


def gt_lookup(gt: Mapping[str, Any], sim_id: int) -> dict | None:
    return next((o for o in gt.get("objects", []) if int(o.get("id", -1)) == sim_id), None)


def row_spec(demo: Mapping[str, Any], row: int) -> Mapping[str, Any]:
    return demo["object"] if row == 0 else demo["scene"][row - 1]["object"]


def gt_center(obj: Mapping[str, Any], spec: Mapping[str, Any] | None) -> np.ndarray:
    """Evaluation: the object's true centre. sim/gt/objects gives the URDF origin, which for
    the generated shapes is the bottom point (it turns with the object: a rolled ball's
    origin is anywhere on its surface); the centre is that origin plus the rotated rest
    height. The tutor's waypoints are centres too, so both compare like with like."""
    if obj.get("center") is not None:
        return np.asarray(obj["center"], dtype=np.float64)
    from scipy.spatial.transform import Rotation

    from services.contracts.demo import rest_height

    pos = np.asarray(obj["position"], dtype=np.float64)
    h = rest_height(dict(spec)) if spec is not None else None
    if not h:
        return pos
    q = np.asarray(obj.get("orientation", (0.0, 0.0, 0.0, 1.0)), dtype=np.float64)
    return pos + Rotation.from_quat(q).apply([0.0, 0.0, float(h)])


def summarise(ns: str, cfg: ImitationConfig) -> Compute:
    """The contract's JSON fields from the run; success is the strict ground-truth verdict
    (orchestrator/imitation_eval.py), never the robot's own judgement."""
    from orchestrator import imitation_eval as ie

    def step(v: View) -> str:
        chosen = list(v.get("subgoals") or v["observed"]["subgoals"])
        subgoals = [{"position": np.asarray(s["position"], dtype=np.float64),
                     "visible": bool(s.get("visible", True))} for s in chosen]
        refs = subgoal_references(chosen, v.get("tutor"))
        steps = v["steps"]
        used = steps[-1]["mode"] if steps else ("imitation" if cfg.mode != "emulation"
                                                 else "emulation")
        achieved = [s["achieved"] for s in steps]
        replans = sum(int(v.get(f"{m}_replans") or 0) for m in ("imitation", "emulation"))
        # did the object follow the whole demonstration: every true waypoint of the tutor
        # (paused at or not), in order? This is what motionese vs continuous compares. Without
        # the tutor's reply the sub-goals' references (perceived) stand in.
        true_refs = ie.true_waypoints(v.get("tutor"))
        demo = ie.evaluate(true_refs or refs, achieved, used, cfg.tol_m, replans)
        # the detected sub-goals' own references: the contract's errors_cm, one per visible one
        per_subgoal = ie.evaluate(refs, achieved, used, cfg.tol_m, replans)
        v["result"] = {
            "subgoals": subgoals,
            "plan": [{"behavior": s["behavior"], "id": s["id"], "params_cm": s["params_cm"]}
                     for s in steps],
            "achieved": [{"position": a["position"], "visible": a["visible"]}
                         for a in achieved],
            "errors_cm": per_subgoal["errors_cm"], "success": bool(demo["success"]),
            "mode": cfg.mode}
        v["evaluation"] = {"success": demo["success"], "demo_score": demo,
                           "subgoal_score": per_subgoal, "references": refs,
                           "true_references": bool(true_refs), "used": used,
                           "attempts": list(v["attempts"]), "replans": replans,
                           "plan_times_s": [float(s.get("plan_time_s", 0.0)) for s in steps],
                           "visible_fraction": [a.get("visible_fraction") for a in achieved]}
        passed = sum(r["passed"] for r in demo["waypoints"])
        return (f"{'SUCCESS' if demo['success'] else 'failure'} ({used}): {passed} of "
                f"{len(demo['waypoints'])} true waypoint(s) passed in order, goal "
                f"{'reached' if demo['goal_reached'] else 'missed'}; {len(steps)} step(s), "
                f"{replans} re-plan(s); errors (cm) {per_subgoal['errors_cm']}")

    return Compute("evaluate against ground truth", step, namespace=ns,
                   reads=["observed", "tutor", "steps", "attempts", "subgoals",
                          "imitation_replans", "emulation_replans"],
                   writes=["result", "evaluation"])
