"""The grasping trees: guided grasps, autonomous grasps, self-exploration, and the curve.

One attempt is the same shape in all three: set the scene, perceive, act, perceive again,
judge by perception, read ground truth for evaluation, store the experience, record. What
differs is the act: a reach toward the perceived centre with the caregiver pushing (guided),
a reach toward a random point near the object without one (self), or the learned
trajectory looked up from the largest handle region (autonomous).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import py_trees

from orchestrator.nodes import Compute, StepFailed, View, request
from orchestrator.pictures import camera_view
from orchestrator.stages import handle_pose as hp
from orchestrator.stages.calibrate import ensure_calibrated
from orchestrator.stages.judge import (
    JudgeConfig,
    NothingSeen,
    handle_yaw,
    judge_lift,
    pick_object,
    touch_points,
    wrap_angle,
)
from orchestrator.stages.reach_sampler import ReachSampler
from orchestrator.trees import Timeouts, loop, perceive, spawn_scene
from services.affordance.detector import regions as connected_regions
from services.affordance.detector import touched_region
from services.common.errors import ConfigError

MODES = ("lookup", "retarget", "fit")
FIT_MAX_IK_M = 0.02  # a fitted trajectory the arm cannot follow closer than this: unreachable
# a fit that tilts the taught grasp more than this keeps only the approach: the rows from
# the first with the palm within FIT_APPROACH_M of the taught handle
FIT_TILT_DEG = 20.0
FIT_APPROACH_M = 0.12
Node = py_trees.behaviour.Behaviour


def even_yaws(n: int, start_deg: float = 0.0) -> list[float]:
    """n orientations spread evenly over the full turn."""
    return [float((start_deg + 360.0 * k / n) % 360.0) for k in range(n)]


# Where this arm can hook a handle at the default spot (measured, scripts/measure_guided.py):
# yaw 0 = handle pointing away from the robot. Outside these arcs the palm comes too close to
# the robot (75-135 deg) or the wrist and elbow run into their limits (205-360 deg).
REACHABLE_ARCS: tuple[tuple[float, float], ...] = ((15.0, 60.0), (140.0, 195.0))
# Training and evaluation orientations apart: every evaluation yaw is >= 15 deg from every
# training yaw and inside the arcs (30, 60, 150, 165, 180, 195 were each guided 6/6).
GUIDED_YAWS: tuple[float, ...] = (45.0, 150.0, 180.0)
EVAL_YAWS: tuple[float, ...] = (15.0, 30.0, 60.0, 165.0, 195.0)


def yaw_gap(evaluation: Sequence[float], training: Sequence[float]) -> float:
    """The smallest angle (deg) between an evaluation and a training orientation."""
    if not evaluation or not training:
        return 180.0
    d = np.subtract.outer(np.asarray(evaluation, float), np.asarray(training, float))
    return float(np.abs((d + 180.0) % 360.0 - 180.0).min())


def reachable_yaws(n: int) -> list[float]:
    """n training orientations: the default three for n = 3, else spread along the arcs."""
    if n == len(GUIDED_YAWS):
        return list(GUIDED_YAWS)
    total = sum(b - a for a, b in REACHABLE_ARCS)
    out = []
    for k in range(n):
        s = total * (k + 0.5) / n
        for a, b in REACHABLE_ARCS:
            if s <= b - a:
                out.append(float(a + s))
                break
            s -= b - a
    return out


@dataclass(frozen=True)
class GraspConfig:
    """One grasping stage: what object, which orientations, how to act and to judge.

    ``eval_yaws`` is the fixed evaluation set of the autonomous stage and the learning
    curve; by default each is >= 15 deg from every training yaw (EVAL_YAWS, GUIDED_YAWS).
    """

    object: str = "mug"
    # guided grasps on several objects: episode k teaches objects[k] at yaws[k] (empty: the
    # one object at every yaw); see teaching_plan
    objects: tuple[str, ...] = ()
    xy: tuple[float, float] = (0.0, 0.0)
    yaws: tuple[float, ...] = GUIDED_YAWS
    eval_yaws: tuple[float, ...] = EVAL_YAWS
    # evaluation on several objects: grasp k is of eval_objects[k] at eval_yaws[k] (empty:
    # ``object`` at every yaw); see evaluation_plan
    eval_objects: tuple[str, ...] = ()
    seed: int = 0
    lift_m: float | None = None
    admittance: bool = True
    learner: str = "scaffold"
    mode: str = "retarget"
    store: bool = True
    caregiver: dict[str, Any] = field(default_factory=dict)
    judge: JudgeConfig = field(default_factory=JudgeConfig)
    timeouts: Timeouts = field(default_factory=Timeouts)
    # self-exploration: palm poses drawn around the perceived object (reach_sampler.py):
    # targets within explore_radius_m of its axis, up to explore_above_m over its top
    explore_radius_m: float = 0.18
    explore_above_m: float = 0.06
    # the learning curve: train and evaluate after every k trials (0 = no curve)
    eval_every: int = 0
    # ... and stop once a curve point's ground-truth rate reaches this (> 1: never stop)
    stop_at: float = 0.8
    tau: float | None = None
    detector: str | None = None  # None: the affordance service's default (shape)
    retries: int = 2  # autonomous-grasp: more tries after a failure the robot judged
    # admittance needs the wrench model; a quick run may follow pushes on a tare instead
    require_wrench_model: bool = True
    # no voxel under tau (a handle seen from a side no training grasp showed): take the
    # largest connected set of this lowest-scoring fraction of the voxels (0 = give up)
    fallback_fraction: float = 0.1
    voxel_m: float = 0.01

    def __post_init__(self) -> None:
        if not self.yaws:
            raise ConfigError("yaws", "need at least one orientation")
        if not all(math.isfinite(y) for y in (*self.yaws, *self.eval_yaws)):
            raise ConfigError("yaws", "orientations must be finite")
        if self.mode not in MODES:
            raise ConfigError("mode", f"must be one of {MODES}, not {self.mode!r}")
        if not (0.02 <= self.explore_radius_m <= 0.4 and 0.0 <= self.explore_above_m <= 0.3):
            raise ConfigError("explore_radius_m", "radius in [0.02, 0.4] m, above in [0, 0.3] m")
        if self.eval_every < 0:
            raise ConfigError("eval_every", "must be >= 0")
        if not (math.isfinite(self.stop_at) and self.stop_at > 0.0):
            raise ConfigError("stop_at", "must be a rate > 0 (above 1: never stop)")
        if not 0 <= self.retries <= 5:
            raise ConfigError("retries", "must be in 0..5")
        if not 0.0 <= self.fallback_fraction < 0.5:
            raise ConfigError("fallback_fraction", "must be in [0, 0.5)")
        if self.lift_m is not None and not 0.0 < self.lift_m <= 0.5:
            raise ConfigError("lift_m", "must be in (0, 0.5] m")
        if not self.object:
            raise ConfigError("object", "empty")
        if self.objects and len(self.objects) != len(self.yaws):
            raise ConfigError("objects", f"{len(self.objects)} objects for {len(self.yaws)} "
                                         "yaws: one object per guided episode")
        if self.eval_objects and len(self.eval_objects) != len(self.eval_yaws):
            raise ConfigError("eval_objects", f"{len(self.eval_objects)} objects for "
                                              f"{len(self.eval_yaws)} evaluation yaws: one "
                                              "object per evaluation grasp")

    def initial(self) -> dict[str, Any]:
        """The blackboard inputs of a grasping tree."""
        return {"object": self.object, "xy": np.asarray(self.xy, dtype=np.float64),
                "yaws": list(self.yaws), "eval_yaws": list(self.eval_yaws), "episode": -1,
                "eval_k": -1, "episodes": [], "evaluation": [], "curve": [], "learner":
                self.learner, "plan": None, "teach": list(self.objects),
                "eval_objects": list(self.eval_objects)}


def evaluation_plan(objects: Sequence[str], yaws: Sequence[float]
                    ) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """(object, yaw) per evaluation grasp: every object at every yaw, object by object."""
    if not objects or not yaws:
        raise ConfigError("eval_objects", "need at least one object and one yaw to evaluate")
    pairs = [(o, float(y)) for o in objects for y in yaws]
    return tuple(o for o, _ in pairs), tuple(y for _, y in pairs)


def teaching_plan(objects: Sequence[str], yaws: Sequence[float], per_object: int | None
                  ) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """(object, yaw) per guided episode: each object at ``per_object`` of the yaws (all when
    None), the yaws rotating from object to object so that together they cover every yaw."""
    if not objects or not yaws:
        raise ConfigError("objects", "need at least one object and one yaw to teach")
    k = len(yaws) if per_object is None else int(per_object)
    if not 1 <= k <= len(yaws):
        raise ConfigError("per_object", f"must be in 1..{len(yaws)}, not {per_object}")
    objs: list[str] = []
    ys: list[float] = []
    for o, name in enumerate(objects):
        for m in range(k):
            objs.append(name)
            ys.append(float(yaws[(o * k + m) % len(yaws)]))
    return tuple(objs), tuple(ys)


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


# --- steps ------------------------------------------------------------------------------------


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


# --- prerequisites ----------------------------------------------------------------------------


def learner_info(state: dict, learner: str) -> dict | None:
    """The learner's entry in affordance/state (a map by name or a list of maps)."""
    learners = state.get("learners") or {}
    if isinstance(learners, dict):
        info = learners.get(learner)
        return info if isinstance(info, dict) else ({} if info is not None else None)
    for item in learners:
        if isinstance(item, dict) and (item.get("learner") == learner
                                       or item.get("name") == learner):
            return item
    return None


def ensure_learner(ns: str, cfg: GraspConfig, learner: str | None = None) -> Node:
    """The learner is trained, or train it now from the stored experiences of its kind."""
    name = learner or cfg.learner
    kind = "guided" if name == "scaffold" else "self"

    def quiet(v: View, state: dict) -> None:
        if learner_info(state, name) is None:
            raise StepFailed(f"no trained handle detector {name!r}")

    trained = request("handle detector trained?", "affordance", "state", {}, namespace=ns,
                      check=quiet, timeout_s=cfg.timeouts.query_s)
    return py_trees.composites.Selector(f"learner {name}", memory=True, children=[
        trained, py_trees.composites.Sequence(f"train {name} first", memory=True, children=[
            require_experiences(ns, cfg, kind), train(ns, cfg, learner=name, kinds=[kind])])])


def require_fresh(ns: str, cfg: GraspConfig, kind: str) -> Node:
    """A learning curve counts trials from zero: the store must hold none of this kind yet.

    affordance/train learns from every stored experience of a kind, so earlier runs in the
    same data directory would leak into the early points of the curve.
    """
    def check(_v: View, reply: dict) -> None:
        n = len(reply.get("experiences", []))
        if n:
            raise StepFailed(f"the learner state already holds {n} {kind} experience(s); a "
                             "learning curve needs a fresh --data-dir")

    return request(f"no {kind} experiences yet?", "affordance", "experiences", {"kind": kind},
                   namespace=ns, check=check, timeout_s=cfg.timeouts.query_s)


def require_experiences(ns: str, cfg: GraspConfig, kind: str) -> Node:
    def check(_v: View, reply: dict) -> None:
        good = [e for e in reply.get("experiences", []) if e.get("success")]
        if not good:
            cmd = "guided-grasp" if kind == "guided" else "self-explore"
            raise StepFailed(f"no successful {kind} experiences to learn from: run "
                             f"`scaffold run {cmd}` first")

    return request(f"{kind} experiences?", "affordance", "experiences", {"kind": kind},
                   namespace=ns, check=check, timeout_s=cfg.timeouts.query_s)


# --- the autonomous act -----------------------------------------------------------------------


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


def train(ns: str, cfg: GraspConfig, *, learner: str, kinds: Sequence[str],
          detector: str | None = None, result_key: str = "trained") -> Node:
    body: dict[str, Any] = {"learner": learner, "kinds": list(kinds)}
    if cfg.tau is not None:
        body["tau"] = cfg.tau
    if (detector or cfg.detector) is not None:
        body["detector"] = detector or cfg.detector
    return request(f"train {learner}", "affordance", "train", body, namespace=ns,
                   result_key=result_key, timeout_s=cfg.timeouts.train_s)


def curve_rates(evaluation: Sequence[dict]) -> dict[str, Any]:
    """A curve point's rates: ``rate`` = lifted by ground truth (k of n), the figure; the
    robot's own judgement beside it, and how often the two agree."""
    n = len(evaluation)
    lifted = [bool(r.get("lifted")) for r in evaluation]
    judged = [bool(r.get("success")) for r in evaluation]
    known = [r.get("lifted") is not None for r in evaluation]
    agree = sum(a == b for a, b, ok in zip(lifted, judged, known, strict=True) if ok)
    return {"rate": sum(lifted) / max(n, 1), "k": int(sum(lifted)), "n": n,
            "judged_rate": sum(judged) / max(n, 1), "judged_k": int(sum(judged)),
            "agreement": agree / sum(known) if any(known) else None,
            "lifted": [r.get("lifted") for r in evaluation]}


def curve_point(ns: str, cfg: GraspConfig, *, learner: str, kinds: Sequence[str]) -> Node:
    """Every eval_every trials: train on what was stored so far, evaluate, add a point."""

    def due(v: View) -> str:
        k = int(v["episode"]) + 1
        last = k == len(v["yaws"])
        if cfg.eval_every <= 0 or not (k % cfg.eval_every == 0 or last):
            raise StepFailed("not due")
        v["learner"] = learner
        return f"curve point after {k} trials"

    def add(v: View) -> str:
        ev = v["evaluation"]
        trials = int(v["episode"]) + 1
        point = {"trials": trials, **curve_rates(ev)}
        v["curve"].append(point)
        return (f"{trials} trials: lifted {point['k']}/{point['n']} (ground truth), judged "
                f"{point['judged_k']}/{point['n']} by the robot")

    def untrained(v: View) -> str:
        # no learner could be trained (no successful trial yet): the robot cannot grasp alone
        trials = int(v["episode"]) + 1
        n = len(v["eval_yaws"])
        v["curve"].append({"trials": trials, "rate": 0.0, "k": 0, "n": n, "judged_rate": 0.0,
                           "judged_k": 0, "agreement": None, "untrained": True})
        return f"{trials} trials: nothing to learn from yet, 0 %"

    measured = py_trees.composites.Sequence("train and evaluate", memory=True, children=[
        train(ns, cfg, learner=learner, kinds=kinds), evaluation(ns, cfg),
        Compute("add curve point", add, namespace=ns, reads=["evaluation", "episode"],
                writes=["curve"])])
    point = py_trees.composites.Sequence("curve point", memory=True, children=[
        Compute("evaluation due?", due, namespace=ns, reads=["episode", "yaws"],
                writes=["learner"]),
        py_trees.composites.Selector("measure", memory=True, children=[
            measured, Compute("untrained point", untrained, namespace=ns,
                              reads=["episode", "eval_yaws"], writes=["curve"])])])
    return py_trees.decorators.FailureIsSuccess("maybe evaluate", point)


def until_reached(ns: str, cfg: GraspConfig, body: list[Node], label: str) -> list[Node]:
    """A curve's trial body that is skipped once a point reached cfg.stop_at: the curve
    runs until that rate or its last trial, whichever comes first."""
    if cfg.eval_every <= 0:
        return body

    def reached(v: View) -> str:
        last = v["curve"][-1] if v["curve"] else None
        if last is None or last["rate"] < cfg.stop_at:
            raise StepFailed("not reached")
        return f"{last['trials']} trials reached {last['rate']:.0%}: no more {label}s"

    return [py_trees.composites.Selector(f"until {cfg.stop_at:.0%}", memory=True, children=[
        Compute("stop rate reached?", reached, namespace=ns, reads=["curve"]),
        py_trees.composites.Sequence(label, memory=True, children=body)])]


# --- the trees --------------------------------------------------------------------------------


def build_guided(ns: str, cfg: GraspConfig) -> Node:
    """Paper 2.3: N caregiver-guided reach-grasp-lifts toward the perceived centre."""
    t = cfg.timeouts
    body = [episode_object(ns, cfg.object),
            *spawn_scene(ns, t, caregiver=True, seed=cfg.seed, caregiver_cfg=cfg.caregiver),
            perceive(ns, t, "before"), attend(ns), look(ns, t), reach(ns, cfg),
            perceive(ns, t, "after", "perceive after"), first_touch_fk(ns, cfg),
            judge(ns, cfg), ground_truth(ns, cfg)]
    if cfg.store:
        body.append(store(ns, cfg, "guided"))
    body.append(record(ns, "episodes"))
    first: list[Node] = []
    if cfg.eval_every > 0:
        body.append(curve_point(ns, cfg, learner="scaffold", kinds=["guided"]))
        first.append(require_fresh(ns, cfg, "guided"))
    return py_trees.composites.Sequence("guided-grasp", memory=True, children=[
        *first, ensure_calibrated(ns, t, wrench=cfg.admittance and cfg.require_wrench_model),
        loop("guided grasps", ns, len(cfg.yaws), until_reached(ns, cfg, body, "guided grasp"),
             label="guided grasp"),
        caregiver_off(ns, cfg)])


def build_autonomous(ns: str, cfg: GraspConfig) -> Node:
    """Paper 2.5: perceive, classify, look up, execute alone; judged by perception."""
    t = cfg.timeouts
    return py_trees.composites.Sequence("autonomous-grasp", memory=True, children=[
        ensure_learner(ns, cfg), ensure_calibrated(ns, t), caregiver_off(ns, cfg),
        evaluation(ns, cfg, retries=cfg.retries)])


def build_self_explore(ns: str, cfg: GraspConfig) -> Node:
    """The baseline: random reaches near the object, no caregiver, learner "self"."""
    t = cfg.timeouts
    body = [*spawn_scene(ns, t, caregiver=False, seed=cfg.seed + 5000),
            perceive(ns, t, "before"), attend(ns), reach(ns, cfg, explore=True),
            perceive(ns, t, "after", "perceive after"), first_touch_fk(ns, cfg),
            judge(ns, cfg), ground_truth(ns, cfg), store(ns, cfg, "self"),
            record(ns, "episodes")]
    first: list[Node] = []
    if cfg.eval_every > 0:
        body.append(curve_point(ns, cfg, learner="self", kinds=["self"]))
        first.append(require_fresh(ns, cfg, "self"))
    return py_trees.composites.Sequence("self-explore", memory=True, children=[
        *first, ensure_calibrated(ns, t, wrench=cfg.admittance and cfg.require_wrench_model),
        caregiver_off(ns, cfg),
        loop("self-exploration", ns, len(cfg.yaws), until_reached(ns, cfg, body, "trial"),
             label="trial")])
