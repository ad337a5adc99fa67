"""The steps every grasp attempt shares: choose the perceived object, reach, judge by
perception, read ground truth (evaluation only), store the experience, record the outcome;
and the look at the scene that only the report's picture uses.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import py_trees

from orchestrator.nodes import Compute, StepFailed, View, request
from orchestrator.pictures import camera_view
from orchestrator.stages.grasping.config import GraspConfig
from orchestrator.stages.judge import NothingSeen, judge_lift, pick_object, touch_points
from orchestrator.stages.reach_sampler import ReachSampler
from orchestrator.trees import Timeouts

Node = py_trees.behaviour.Behaviour


def episode_object(ns: str, default: str, plan: str = "teach", counter: str = "episode"
                   ) -> Compute:
    """The object of this episode: the plan's (several objects taught or evaluated) or
    ``default`` (a curve's evaluation grasps and guided grasps take turns on one board)."""

    def step(v: View) -> str:
        objects = v.get(plan) or []
        v["object"] = objects[int(v[counter])] if objects else default
        return f"object {v['object']}"

    return Compute("episode object", step, namespace=ns, reads=[plan, counter, "object"],
                   writes=["object"])


def attend(ns: str, src: str = "before") -> Compute:
    """Choose the perceived object; its centre is the reach target."""

    def step(v: View) -> str:
        try:
            obj = pick_object(v[src], v.get("spawned"))  # the spawn warning, if any
        except NothingSeen as exc:
            raise StepFailed(str(exc)) from exc
        v["target"] = obj
        c = np.asarray(obj["center"], dtype=np.float64)
        return f"object {obj['id']} at [{c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f}], " \
               f"{int(obj['n_voxels'])} voxels"

    return Compute("attend", step, namespace=ns, reads=[src, "spawned"], writes=["target"])


def reach(ns: str, cfg: GraspConfig, *, explore: bool = False) -> Node:
    """reach_grasp_lift toward the perceived centre (the caregiver guides it), or, exploring, a
    random palm pose around the perceived object (ReachSampler)."""

    def payload(v: View) -> dict:
        target = np.asarray(v["target"]["center"], dtype=np.float64).copy()
        body: dict[str, Any] = {}
        if explore:
            rng = np.random.default_rng([cfg.seed, int(v["episode"])])
            pick = ReachSampler(cfg.explore_radius_m, above_m=cfg.explore_above_m).sample(
                rng, target, np.asarray(v["target"]["voxels"], dtype=np.float64))
            target = pick.target
            body["orientation"] = pick.orientation
            body["approach_dir"] = pick.approach_dir
        v["aim"] = target
        body.update({"target": target, "admittance": cfg.admittance})
        if cfg.lift_m is not None:
            body["lift_m"] = cfg.lift_m
        return body

    return request("reach-grasp-lift", "force_control", "reach_grasp_lift", payload,
                   namespace=ns, reads=["target", "episode"], writes=["aim"],
                   result_key="act", timeout_s=cfg.timeouts.motion_s,
                   cancel=("force_control", "cancel"))


def first_touch_fk(ns: str, cfg: GraspConfig) -> Node:
    """FK of the joints at first touch: the fallback for replies without touch points."""

    def payload(v: View) -> dict:
        ft = v["act"].get("first_touch") or {}
        q = ft.get("q")
        return {"q": np.asarray(q, dtype=np.float64)} if q is not None and len(q) == 23 else {}

    return request("first-touch fk", "force_control", "fk", payload, namespace=ns,
                   reads=["act"], result_key="fk", timeout_s=cfg.timeouts.query_s)


def judge(ns: str, cfg: GraspConfig) -> Compute:
    def step(v: View) -> str:
        act = v["act"]
        verdict = judge_lift(v["target"], v["after"], cfg.judge, felt=act)
        pts = touch_points(act.get("first_touch") if act.get("touched", True) else None,
                           v.get("fk"))
        verdict["touch_points"] = pts
        v["verdict"] = verdict
        rise = verdict["rise_m"]
        return (f"{'LIFTED' if verdict['success'] else 'not lifted'} (perceived rise "
                f"{'-' if rise is None else f'{rise * 100:.1f} cm'}"
                f"{'; hidden, wrist load' if verdict['by_load'] else ''}), "
                f"{len(pts)} touch points")

    return Compute("judge by perception", step, namespace=ns,
                   reads=["act", "target", "after", "fk"], writes=["verdict"])


def ground_truth(ns: str, cfg: GraspConfig) -> Node:
    """sim/gt/lifted, for evaluation only; a sim without it leaves the record blank."""
    node = request("ground truth (evaluation)", "sim", "gt/lifted",
                   lambda v: {"id": int(v["spawned"]["id"])}, namespace=ns,
                   reads=["spawned"], result_key="gt", timeout_s=cfg.timeouts.query_s)
    return py_trees.decorators.FailureIsSuccess("gt optional", node)


def store(ns: str, cfg: GraspConfig, kind: str) -> Node:
    def payload(v: View) -> dict:
        target, act, verdict = v["target"], v["act"], v["verdict"]
        traj = np.asarray(act.get("trajectory", np.zeros((0, 23))), dtype=np.float64)
        gt = v.get("gt") or {}
        return {"kind": kind, "object": str(v["object"]), "orientation_deg": float(v["yaw"]),
                "voxels": np.asarray(target["voxels"], dtype=np.float32),
                "center": np.asarray(target["center"], dtype=np.float64),
                "touch_points": np.asarray(verdict["touch_points"], dtype=np.float64),
                "trajectory": traj.reshape(-1, 23), "success": bool(verdict["success"]),
                "meta": {"lifted_gt": gt.get("lifted"), "lift_height_m": gt.get(
                    "lift_height_m"), "dt": act.get("dt"), "seed": cfg.seed},
                # where the camera was: the affordance service marks the visible face of a
                # part the fingers touched from behind as contacted too
                **({"viewpoint": np.asarray(v["before"]["viewpoint"], dtype=np.float64)}
                   if (v.get("before") or {}).get("viewpoint") is not None else {})}

    return request("store experience", "affordance", "experience/add", payload, namespace=ns,
                   reads=["target", "act", "verdict", "object", "yaw", "gt", "before"],
                   result_key="stored", timeout_s=cfg.timeouts.query_s)


def look(ns: str, t: Timeouts) -> Node:
    """For the report's picture only: the frame the robot just perceived (the held sim
    renders the same tick again) and the robot's camera calibration. Never in the robot's
    decisions; a failure here is no failure of the attempt."""
    return py_trees.decorators.FailureIsSuccess("look (for the report)",
                                                py_trees.composites.Sequence(
        "look", memory=True, children=[
            request("capture the view", "sim", "camera/capture", {}, namespace=ns,
                    result_key="view_frame", timeout_s=t.query_s),
            request("camera calibration", "perception", "calibration", {}, namespace=ns,
                    result_key="view_cal", timeout_s=t.query_s)]))


def record(ns: str, into: str, extra: Sequence[str] = ()) -> Compute:
    """Append this attempt's outcome (what the report and the JSON need) to a list."""

    def step(v: View) -> str:
        verdict = v.get("verdict") or {}
        gt = v.get("gt") or {}
        target = v.get("target") or {}
        rec = {"object": str(v.get("object")), "yaw_deg": float(v["yaw"]),
               "success": bool(verdict.get("success", False)),
               "rise_m": verdict.get("rise_m"), "lifted": gt.get("lifted"),
               "lift_height_m": gt.get("lift_height_m"), "gt_touching": gt.get("touching"),
               "touched": bool((v.get("act") or {}).get("touched", False)),
               "touch_points": np.asarray(verdict.get("touch_points", np.zeros((0, 3)))),
               "voxels": np.asarray(target.get("voxels", np.zeros((0, 3)))),
               "center": np.asarray(target.get("center", np.full(3, np.nan))),
               "experience": (v.get("stored") or {}).get("id"),
               "region_offset": (v.get("stored") or {}).get("region_offset"),
               "reason": v.get("reason"),
               # a handle this arm cannot hook is counted apart, never dropped
               "unreachable": str(v.get("reason") or "").startswith("unreachable"),
               "extent": np.asarray(target.get("extent", np.full(3, np.nan))),
               "view": camera_view(v.get("view_frame"), v.get("view_cal")),
               "handle": (np.asarray(v["classified"]["handle"])
                          if v.get("classified") else None)}
        for key in extra:
            rec[key] = v.get(key)
        v[into].append(rec)
        v["verdict"], v["gt"], v["stored"], v["reason"] = None, None, None, None
        v["view_frame"], v["classified"] = None, None
        n_ok = sum(r["success"] for r in v[into])
        return f"{n_ok} of {len(v[into])} succeeded so far"

    return Compute(f"record ({into})", step, namespace=ns,
                   reads=[into, "yaw", "object", "view_frame", "view_cal", "classified",
                          *extra],
                   writes=[into, "verdict", "gt", "stored", "reason", "target", "act",
                           "view_frame", "classified"])


def caregiver_off(ns: str, cfg: GraspConfig) -> Node:
    return request("caregiver off", "sim", "caregiver/config", {"enabled": False},
                   namespace=ns, timeout_s=cfg.timeouts.query_s)
