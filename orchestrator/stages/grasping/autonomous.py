"""The autonomous act: classify the perceived voxels, take the largest handle region (or
the fallback's), look up a taught trajectory, adapt it (lookup as is, retarget by the
handle's turn, fit the seen handle's pose) and replay it; retries take the next candidate.
"""

from __future__ import annotations

import math

import numpy as np
import py_trees

from orchestrator.nodes import Compute, StepFailed, View, request
from orchestrator.stages import handle_pose as hp
from orchestrator.stages.grasping.attempt import (
    attend,
    episode_object,
    first_touch_fk,
    ground_truth,
    judge,
    look,
    record,
)
from orchestrator.stages.grasping.config import GraspConfig
from orchestrator.stages.judge import handle_yaw, wrap_angle
from orchestrator.trees import loop, perceive, spawn_scene
from services.affordance.detector import regions as connected_regions
from services.affordance.detector import touched_region

FIT_MAX_IK_M = 0.02  # a fitted trajectory the arm cannot follow closer than this: unreachable
# a fit that tilts the taught grasp more than this keeps only the approach: the rows from
# the first with the palm within FIT_APPROACH_M of the taught handle
FIT_TILT_DEG = 20.0
FIT_APPROACH_M = 0.12
Node = py_trees.behaviour.Behaviour


def fallback_regions(target: dict, classified: dict, cfg: GraspConfig) -> list[dict]:
    """Regions of the most handle-like voxels when none passes tau (beyond the paper).

    tau is fitted on the training views; a handle turned to a side no guided grasp saw can
    score a little above it everywhere while still scoring lowest on the object. The
    lowest-scoring ``fallback_fraction`` of the voxels, connected, largest first.
    """
    score = np.asarray(classified.get("score", []), dtype=np.float64)
    voxels = np.asarray(target["voxels"], dtype=np.float64).reshape(-1, 3)
    ok = np.isfinite(score)
    if cfg.fallback_fraction <= 0 or len(score) != len(voxels) or ok.sum() < 3:
        return []
    mask = ok & (score <= np.quantile(score[ok], cfg.fallback_fraction))
    if mask.sum() > 2 * cfg.fallback_fraction * ok.sum():
        return []  # tied scores (a flat score map) single nothing out
    label, regs = connected_regions(voxels, mask,
                                    np.asarray(target["center"], dtype=np.float64),
                                    cfg.voxel_m, min_voxels=2)
    return [{**r.to_dict(), "fallback": True, "members": np.flatnonzero(label == r.label)}
            for r in regs]


def autonomous_act(ns: str, cfg: GraspConfig, learner_key: str = "learner") -> list[Node]:
    """classify -> largest handle region -> lookup -> (retarget) -> replay, close on touch."""
    t = cfg.timeouts

    def classify(v: View) -> dict:
        body = {"voxels": np.asarray(v["target"]["voxels"], dtype=np.float32),
                "center": np.asarray(v["target"]["center"], dtype=np.float64),
                "learner": v[learner_key]}
        if cfg.tau is not None:
            body["tau"] = cfg.tau
        return body

    def region(v: View) -> str:
        regions = v["classified"].get("regions") or []
        how = "largest handle region"
        if not regions:
            regions = fallback_regions(v["target"], v["classified"], cfg)
            how = f"no voxel under tau; largest region of the lowest-scoring " \
                  f"{cfg.fallback_fraction:.0%}"
        if not regions:
            v["reason"] = "no handle region found"
            raise StepFailed("no handle region found on the perceived object")
        v["region"] = dict(regions[0])
        if "members" not in v["region"]:
            labels = np.asarray(v["classified"].get("region", []))
            v["region"]["members"] = np.flatnonzero(labels == 0)
        o = np.asarray(regions[0]["offset"], dtype=np.float64)
        return f"{how}: {int(regions[0]['n'])} voxels at offset " \
               f"[{o[0]:.3f}, {o[1]:.3f}, {o[2]:.3f}]"

    def lookup(v: View) -> dict:
        body = {"offset": np.asarray(v["region"]["offset"], dtype=np.float64),
                "learner": v[learner_key]}
        if v.get("tried"):  # a retry: the next candidate, not one that failed
            body["exclude"] = [int(x) for x in v["tried"]]
        return body

    def retarget(v: View) -> dict:
        yaw = wrap_angle(handle_yaw(v["region"]["offset"]) - handle_yaw(v["looked_up"]["key"]))
        return {"trajectory": np.asarray(v["looked_up"]["trajectory"], dtype=np.float64),
                "yaw_rad": yaw, "pivot": np.asarray(v["target"]["center"], dtype=np.float64)}

    def taught_classify(v: View) -> dict:
        e = v["taught"]
        return {"voxels": np.asarray(e["voxels"], dtype=np.float32),
                "center": np.asarray(e["center"], dtype=np.float64), "learner": v[learner_key]}

    def choose_fit(v: View) -> str:
        """The seen handle's pose against the taught one's: two candidate moves."""
        vox = np.asarray(v["target"]["voxels"], dtype=np.float64)
        members = np.asarray(v["region"]["members"], dtype=np.int64)
        if len(members) < 3:
            v["reason"] = "handle region too small to fit a pose"
            raise StepFailed(v["reason"])
        mask = np.zeros(len(vox), dtype=bool)
        mask[members] = True
        seen = hp.handle_pose(vox[mask], hp.body_centre(vox, mask))
        e = v["taught"]
        tv = np.asarray(e["voxels"], dtype=np.float64)
        labels = np.asarray(v["taught_classified"].get("region", []))
        contacted = np.asarray(e["contacted"], dtype=np.int64)
        touched = np.zeros(len(tv), dtype=bool)
        touched[contacted] = True
        # the taught handle as the detector sees it (the key rule), else what was touched
        best = touched_region(labels, contacted) if len(labels) == len(tv) else None
        tmask = labels == best if best is not None else touched
        if tmask.sum() < 3:
            v["reason"] = "the taught experience has no handle region to fit from"
            raise StepFailed(v["reason"])
        taught = hp.handle_pose(tv[tmask], hp.body_centre(tv, tmask))
        v["fits"] = hp.candidates(taught, seen)
        v["fit_k"] = 0
        v["unreachable"] = []
        c = v["fits"][0]
        return (f"seen handle fitted: turn {c['turn_deg']:.0f} deg, shift "
                f"{c['shift_m'] * 100:.1f} cm from the taught one ({len(v['fits'])} candidates)")

    def fitted(v: View) -> dict:
        c = v["fits"][int(v["fit_k"])]
        body = {"trajectory": np.asarray(v["looked_up"]["trajectory"], dtype=np.float64),
                "pivot": np.asarray(c["pivot"], dtype=np.float64),
                "rotation": np.asarray(c["rotation"], dtype=np.float64),
                "translation": np.asarray(c["translation"], dtype=np.float64)}
        if c["tilt_deg"] > FIT_TILT_DEG:  # the far part of the reach would go under the table
            body["start_near"] = np.asarray(c["taught_origin"], dtype=np.float64)
            body["start_within_m"] = FIT_APPROACH_M
        return body

    def reachable(v: View, reply: dict) -> None:
        err = float(reply.get("max_error_m", 0.0))
        if err > FIT_MAX_IK_M:
            k = int(v["fit_k"])
            v["unreachable"] = (v.get("unreachable") or []) + [round(err, 4)]
            v["fit_k"] = k + 1
            raise StepFailed(f"candidate {k + 1}: the arm reaches the fitted trajectory only "
                             f"within {err * 100:.1f} cm")

    def replay(v: View) -> dict:
        src = v.get("retargeted") if cfg.mode in ("retarget", "fit") else None
        looked = v["looked_up"]
        traj = (src or looked)["trajectory"]
        reg = v["region"]
        # what was chosen, for the report (the robot's own quantities only)
        v["plan"] = {"region_n": int(reg["n"]), "region_offset": np.asarray(reg["offset"]),
                     "fallback": bool(reg.get("fallback", False)),
                     "entry": looked.get("experience_id"),
                     "entry_yaw_deg": looked.get("orientation_deg"),
                     "key_distance_m": looked.get("distance_m"),
                     "turn_deg": (math.degrees(wrap_angle(handle_yaw(reg["offset"])
                                                          - handle_yaw(looked["key"])))
                                  if src and cfg.mode == "retarget" else
                                  v["fits"][int(v["fit_k"])]["turn_deg"] if src else None),
                     "candidate": int(v["fit_k"]) + 1 if cfg.mode == "fit" else None,
                     "ik_error_m": src.get("max_error_m") if src else None}
        return {"trajectory": np.asarray(traj, dtype=np.float64), "close_on_touch": True}

    nodes: list[Node] = [
        request("classify voxels", "affordance", "classify", classify, namespace=ns,
                reads=["target", learner_key], result_key="classified", timeout_s=t.query_s),
        Compute("largest handle region", region, namespace=ns,
                reads=["classified", "target"], writes=["region", "reason"]),
        request("lookup trajectory", "affordance", "lookup", lookup, namespace=ns,
                reads=["region", learner_key, "tried"], result_key="looked_up",
                timeout_s=t.query_s),
    ]
    if cfg.mode == "retarget":
        nodes.append(request("retarget to the handle", "force_control", "retarget", retarget,
                             namespace=ns, reads=["region", "looked_up", "target"],
                             # IK re-solved for every recorded pose (thousands): a motion's
                             # budget, not a query's, on a loaded machine
                             result_key="retargeted", timeout_s=t.motion_s))
    elif cfg.mode == "fit":
        def unreachable(v: View) -> str:
            errs = v.get("unreachable") or []
            v["reason"] = (f"unreachable: no fitted candidate the arm can follow (IK within "
                           f"{', '.join(f'{e * 100:.1f}' for e in errs)} cm; at most "
                           f"{FIT_MAX_IK_M * 100:g})")
            raise StepFailed(v["reason"])

        def try_fit(k: int) -> Node:
            def due(v: View) -> str:
                if int(v["fit_k"]) != k or k >= len(v["fits"]):
                    raise StepFailed("not this candidate")
                return f"candidate {k + 1}"
            return py_trees.composites.Sequence(f"fitted candidate {k + 1}", memory=True,
                                                children=[
                Compute(f"candidate {k + 1}?", due, namespace=ns, reads=["fit_k", "fits"]),
                request(f"retarget, candidate {k + 1}", "force_control", "retarget", fitted,
                        namespace=ns, reads=["fits", "fit_k", "looked_up", "unreachable"],
                        writes=["fit_k", "unreachable"], result_key="retargeted",
                        check=reachable, timeout_s=t.motion_s)])

        nodes += [
            request("taught experience", "affordance", "experience/get",
                    lambda v: {"id": int(v["looked_up"]["experience_id"])}, namespace=ns,
                    reads=["looked_up"], result_key="taught", timeout_s=t.query_s),
            request("classify the taught view", "affordance", "classify", taught_classify,
                    namespace=ns, reads=["taught", learner_key],
                    result_key="taught_classified", timeout_s=t.query_s),
            Compute("fit the seen handle", choose_fit, namespace=ns,
                    reads=["target", "region", "taught", "taught_classified"],
                    writes=["fits", "fit_k", "reason", "unreachable"]),
            py_trees.composites.Selector("a reachable candidate", memory=True, children=[
                try_fit(0), try_fit(1),
                Compute("unreachable", unreachable, namespace=ns, reads=["unreachable"],
                        writes=["reason"])])]
    nodes.append(request("replay, close on touch", "force_control", "replay", replay,
                         namespace=ns, reads=["looked_up", "retargeted", "region",
                                              *(["fits", "fit_k"] if cfg.mode == "fit"
                                                else [])],
                         writes=["plan"], result_key="act",
                         timeout_s=t.motion_s, cancel=("force_control", "cancel")))
    return nodes


def autonomous_attempt(ns: str, cfg: GraspConfig, *, counter: str, into: str,
                       learner_key: str = "learner", retries: int = 0) -> list[Node]:
    """One autonomous grasp, and up to ``retries`` more when the robot judges it failed: look
    again (the scene as the failed try left it) and take the next candidate (the next lookup
    entry). A missing handle is a failed attempt, not a failed tree; ground truth is read
    after every try for the first-try and with-retries figures (evaluation only)."""
    t = cfg.timeouts

    def start(v: View) -> None:
        v["plan"], v["tries"], v["tried"] = None, [], []

    def gave_up(v: View) -> str:
        v["verdict"] = {"success": False, "rise_m": None, "touch_points": np.zeros((0, 3))}
        v["act"] = {}
        return f"no grasp: {v.get('reason') or 'attempt failed'}"

    def keep(v: View) -> str:
        verdict, gt, plan = v.get("verdict") or {}, v.get("gt") or {}, v.get("plan") or {}
        acted = bool(v.get("act"))
        v["tries"].append({"success": bool(verdict.get("success")), "lifted": gt.get("lifted"),
                           "acted": acted, "entry": plan.get("entry"),
                           "reason": v.get("reason")})
        if plan.get("entry") is not None:
            v["tried"].append(int(plan["entry"]))
        return f"try {len(v['tries'])}: {'judged lifted' if verdict.get('success') else 'failed'}"

    def one_try(k: int) -> Node:
        def due(v: View) -> str:
            last = v["tries"][-1] if v["tries"] else None
            if last is not None and (last["success"] or not last["acted"]):
                raise StepFailed("no retry: lifted, or nothing to try differently")
            if last is not None:
                v["reason"] = None
            return f"try {k + 1} of at most {retries + 1}"

        act = py_trees.composites.Sequence("autonomous grasp", memory=True, children=[
            *autonomous_act(ns, cfg, learner_key),
            perceive(ns, t, "after", "perceive after"),
            first_touch_fk(ns, cfg), judge(ns, cfg)])
        attempt = py_trees.composites.Selector("grasp or give up", memory=True, children=[
            act, Compute("gave up", gave_up, namespace=ns, reads=["reason"],
                         writes=["verdict", "act"])])
        steps: list[Node] = [Compute(f"try {k + 1}?", due, namespace=ns, reads=["tries"],
                                     writes=["reason"])]
        if k > 0:
            steps += [perceive(ns, t, "before", "look again"), attend(ns)]
        steps += [attempt, ground_truth(ns, cfg),
                  Compute(f"keep try {k + 1}", keep, namespace=ns,
                          reads=["verdict", "gt", "plan", "act", "reason", "tries", "tried"],
                          writes=["tries", "tried"])]
        seq = py_trees.composites.Sequence(f"try {k + 1}", memory=True, children=steps)
        return seq if k == 0 else py_trees.decorators.FailureIsSuccess(f"retry {k}", seq)

    return [episode_object(ns, cfg.object, plan="eval_objects", counter=counter),
            *spawn_scene(ns, t, caregiver=False, seed=cfg.seed + 1000, counter=counter),
            Compute("start tries", start, namespace=ns, writes=["plan", "tries", "tried"]),
            perceive(ns, t, "before"), attend(ns), look(ns, t),
            *[one_try(k) for k in range(retries + 1)],
            record(ns, into, extra=[learner_key, "plan", "tries"])]


def evaluation(ns: str, cfg: GraspConfig, learner_key: str = "learner",
               retries: int = 0) -> Node:
    """Autonomous grasps on the fixed evaluation orientations, into ``evaluation``."""

    def start(v: View) -> None:
        v["evaluation"] = []

    body = autonomous_attempt(ns, cfg, counter="eval_k", into="evaluation",
                              learner_key=learner_key, retries=retries)
    return py_trees.composites.Sequence("evaluate", memory=True, children=[
        Compute("clear evaluation", start, namespace=ns, writes=["evaluation"]),
        loop("evaluation", ns, len(cfg.eval_yaws), body, counter="eval_k", items="eval_yaws",
             label="evaluation grasp")])
