"""Handle detection: the train-handles tree and the detect-handles attempt (paper 2.4).

Detection is the robot's: perceive, classify the voxels with the learned p_H / p_B. Scoring
is evaluation's: the sim's per-pixel handle labels projected onto the same voxels.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import py_trees

from orchestrator.nodes import Compute, StepFailed, View, request
from orchestrator.pictures import camera_view
from orchestrator.stages.calibrate import ensure_calibrated
from orchestrator.stages.grasping import (
    GraspConfig,
    attend,
    ensure_learner,
    require_experiences,
    train,
)
from orchestrator.stages.judge import (
    gt_handle_voxels,
    no_handle_reason,
    prf,
    scored,
    unscored,
)
from orchestrator.trees import Timeouts, loop, perceive, spawn_scene
from services.common.errors import ConfigError

PAPER_TAU = 0.13
Node = py_trees.behaviour.Behaviour


@dataclass(frozen=True)
class DetectConfig:
    """Which objects to score, at which orientations, with which learner and tau."""

    objects: tuple[dict, ...] = ()  # {"object": name, "set": "training"|"novel", "yaw": deg}
    learner: str = "scaffold"
    kinds: tuple[str, ...] = ("guided",)
    tau: float | None = None  # None: the learner's automatic tau
    compare_tau: float | None = PAPER_TAU
    detector: str | None = None  # None: the affordance service's default (shape)
    # beside it, the paper's detector trained on the same experiences (learner + "-paper")
    compare_paper: bool = True
    seed: int = 0
    xy: tuple[float, float] = (0.0, 0.0)
    timeouts: Timeouts = field(default_factory=Timeouts)

    def __post_init__(self) -> None:
        for o in self.objects:
            if not o.get("object") or not np.isfinite(float(o.get("yaw", 0.0))):
                raise ConfigError("objects", f"bad entry {o!r}")
        if self.tau is not None and not np.isfinite(self.tau):
            raise ConfigError("tau", "must be finite")


def detection_steps(ns: str, t: Timeouts, *, learner: str, tau: float | None,
                    compare_tau: float | None, seed: int, counter: str = "episode",
                    compare_learner: str | None = None) -> list[Node]:
    """Spawn, perceive, classify; then ground-truth labels and scores into ``detection``."""

    def classify_at(value: float | None, name: str = learner):
        def payload(v: View) -> dict:
            body = {"voxels": np.asarray(v["target"]["voxels"], dtype=np.float32),
                    "center": np.asarray(v["target"]["center"], dtype=np.float64),
                    "learner": name}
            if value is not None:
                body["tau"] = float(value)
            return body
        return payload

    def score(v: View) -> str:
        target, frame, labels = v["target"], v["frame"], v["labels"]
        spawned = v["spawned"]
        cal = v["calibration"]
        if not cal.get("calibrated"):
            raise StepFailed("the camera is not calibrated")
        gt = gt_handle_voxels(np.asarray(target["points"]), np.asarray(target["voxels"]),
                              np.asarray(labels["handle"]), np.asarray(labels["object"]),
                              int(spawned["id"]), np.asarray(cal["transform"]), frame)
        cls = v["classified"]
        pred = np.asarray(cls["handle"], dtype=np.uint8)
        # no handle link: nothing to score against; null scores, not misleading zeros
        reason = no_handle_reason(spawned)
        m = prf(pred, gt) if reason is None else unscored()
        rec: dict[str, Any] = {
            "object": str(v["object"]), "yaw_deg": float(v["yaw"]),
            "voxels": np.asarray(target["voxels"], dtype=np.float64),
            "center": np.asarray(target["center"], dtype=np.float64),
            "handle": pred, "gt_handle": gt, "score": np.asarray(cls.get("score", [])),
            "tau": float(cls["tau"]), **m,
            # for the report's picture: the frame the robot saw, and where it thinks the
            # camera is
            "view": camera_view(frame, cal), "extent": np.asarray(target["extent"])}
        if reason is not None:
            rec["gt_reason"] = reason
        other = v.get("classified_cmp")
        if other is not None:
            m2 = prf(np.asarray(other["handle"]), gt) if reason is None else unscored()
            rec["compare"] = {"tau": float(other["tau"]), **m2,
                              "learner": compare_learner or learner}
        v["detection"] = rec
        if reason is not None:
            return (f"{rec['object']} @ {rec['yaw_deg']:g} deg: {int(pred.sum())} of "
                    f"{len(pred)} voxels classified handle at tau {rec['tau']:.3f}; "
                    f"not scored: {reason}")
        return (f"{rec['object']} @ {rec['yaw_deg']:g} deg: F1 {m['f1']:.2f} (P "
                f"{m['precision']:.2f}, R {m['recall']:.2f}) at tau {rec['tau']:.3f}, "
                f"{int(gt.sum())} true handle voxels of {len(gt)}")

    nodes = [*spawn_scene(ns, t, caregiver=False, seed=seed, counter=counter),
             perceive(ns, t, "before"), attend(ns),
             request("classify voxels", "affordance", "classify", classify_at(tau),
                     namespace=ns, reads=["target"], result_key="classified",
                     timeout_s=t.query_s)]
    if compare_learner is not None:
        nodes.append(request(f"classify ({compare_learner})", "affordance", "classify",
                             classify_at(None, compare_learner), namespace=ns,
                             reads=["target"], result_key="classified_cmp",
                             timeout_s=t.query_s))
    elif compare_tau is not None:
        nodes.append(request(f"classify at tau {compare_tau:g}", "affordance", "classify",
                             classify_at(compare_tau), namespace=ns, reads=["target"],
                             result_key="classified_cmp", timeout_s=t.query_s))
    nodes += [
        # evaluation only: the frame's intrinsics, the sim's labels of it, our calibration
        request("capture (intrinsics)", "sim", "camera/capture", {}, namespace=ns,
                result_key="frame", timeout_s=t.query_s),
        request("gt labels (evaluation)", "sim", "gt/labels", {}, namespace=ns,
                result_key="labels", timeout_s=t.query_s),
        request("gt pose (evaluation)", "sim", "gt/objects", {}, namespace=ns,
                result_key="gt_objects", timeout_s=t.query_s),
        request("calibration", "perception", "calibration", {}, namespace=ns,
                result_key="calibration", timeout_s=t.query_s),
        Compute("score against ground truth", score, namespace=ns,
                reads=["target", "frame", "labels", "spawned", "calibration", "classified",
                       "classified_cmp", "object", "yaw"], writes=["detection"]),
    ]
    return nodes


def build_detect(ns: str, t: Timeouts, *, learner: str = "scaffold", tau: float | None = None,
                 compare_tau: float | None = None, seed: int = 0) -> Node:
    """One detection (scaffold detect-handles): the item is already on the blackboard."""

    def start(v: View) -> None:
        v["episode"] = 0

    cfg = GraspConfig(learner=learner, timeouts=t)
    return py_trees.composites.Sequence("detect-handles", memory=True, children=[
        ensure_learner(ns, cfg, learner), ensure_calibrated(ns, t),
        Compute("one object", start, namespace=ns, writes=["episode"]),
        *detection_steps(ns, t, learner=learner, tau=tau, compare_tau=compare_tau,
                         seed=seed)])


def build_train(ns: str, cfg: DetectConfig) -> Node:
    """Train the detector (automatic tau), then score it on training and novel objects;
    beside a shape detector, the paper's is trained and scored on the same views."""
    t = cfg.timeouts
    paper = (f"{cfg.learner}-paper" if cfg.compare_paper and cfg.detector != "paper"
             else None)

    def take(v: View) -> None:
        item = v["item"]
        v["object"], v["yaw"] = item["object"], float(item.get("yaw", 0.0))

    def keep(v: View) -> str:
        rec = dict(v["detection"])
        rec["set"] = v["item"].get("set", "training")
        v["detections"].append(rec)
        return f"{len(v['detections'])} objects scored"

    body = [Compute("object and yaw", take, namespace=ns, reads=["item"],
                    writes=["object", "yaw"]),
            *detection_steps(ns, t, learner=cfg.learner, tau=cfg.tau,
                             compare_tau=cfg.compare_tau, seed=cfg.seed,
                             compare_learner=paper),
            Compute("keep detection", keep, namespace=ns, reads=["detection", "item"],
                    writes=["detections"])]
    gcfg = GraspConfig(learner=cfg.learner, tau=cfg.tau, timeouts=t, detector=cfg.detector)
    children: list[Node] = [ensure_calibrated(ns, t)]
    for kind in cfg.kinds:
        children.append(require_experiences(ns, gcfg, kind))
    children.append(train(ns, gcfg, learner=cfg.learner, kinds=cfg.kinds))
    if paper is not None:
        children.append(train(ns, gcfg, learner=paper, kinds=cfg.kinds, detector="paper",
                              result_key="trained_paper"))
    if cfg.objects:
        children.append(loop("score objects", ns, len(cfg.objects), body, items="items",
                             item="item", label="object"))
    return py_trees.composites.Sequence("train-handles", memory=True, children=children)


def detect_initial(cfg: DetectConfig) -> dict[str, Any]:
    return {"items": list(cfg.objects), "episode": -1, "detections": [],
            "xy": np.asarray(cfg.xy, dtype=np.float64)}


def summarise(detections: Sequence[dict]) -> dict[str, Any]:
    """Pooled voxel-level precision/recall/F1 per set (training, novel), both taus.

    Records without ground-truth scores (an object with no handle link) are left out of the
    pool and listed under ``unscored`` with their reason; a set with none scored is left out.
    """
    out: dict[str, Any] = {}
    for name in sorted({d.get("set", "training") for d in detections}):
        every = [d for d in detections if d.get("set", "training") == name]
        ds = [d for d in every if scored(d)]
        if not ds:
            continue
        pred = np.concatenate([np.asarray(d["handle"], bool) for d in ds])
        gt = np.concatenate([np.asarray(d["gt_handle"], bool) for d in ds])
        entry = {"objects": [d["object"] for d in ds], "tau": ds[0]["tau"], **prf(pred, gt),
                 "per_object": {f"{d['object']}@{d['yaw_deg']:g}": d["f1"] for d in ds}}
        if all("compare" in d for d in ds):  # pool the per-object counts
            tp, fp, fn = (sum(d["compare"][k] for d in ds) for k in ("tp", "fp", "fn"))
            p = tp / (tp + fp) if tp + fp else 0.0
            r = tp / (tp + fn) if tp + fn else 0.0
            entry["compare"] = {"tau": ds[0]["compare"]["tau"], "precision": p, "recall": r,
                                "learner": ds[0]["compare"].get("learner"),
                                "f1": 2 * p * r / (p + r) if p + r else 0.0}
        skipped = {f"{d['object']}@{d['yaw_deg']:g}": d.get("gt_reason")
                   for d in every if not scored(d)}
        if skipped:
            entry["unscored"] = skipped
        out[name] = entry
    return out


def by_object(detections: Sequence[dict]) -> dict[str, dict]:
    """Per object, voxel-level precision/recall/F1 pooled over the yaws it was scored at.

    One view hides a handle behind its body at some yaws (the pitcher's at 30): scoring an
    object at one yaw says more about that view than about the detector. Records without
    ground-truth scores (no handle link) are skipped; an object with none scored is left out.
    """
    out: dict[str, dict] = {}
    detections = [d for d in detections if scored(d)]
    for name in sorted({d["object"] for d in detections}):
        ds = [d for d in detections if d["object"] == name]
        pred = np.concatenate([np.asarray(d["handle"], bool) for d in ds])
        gt = np.concatenate([np.asarray(d["gt_handle"], bool) for d in ds])
        out[name] = {"set": ds[0].get("set", "training"), "yaws": [d["yaw_deg"] for d in ds],
                     "f1_per_yaw": [round(float(d["f1"]), 3) for d in ds],
                     "gt_voxels_per_yaw": [int(np.sum(d["gt_handle"])) for d in ds],
                     **prf(pred, gt)}
        if all("compare" in d for d in ds):
            tp, fp, fn = (sum(d["compare"][k] for d in ds) for k in ("tp", "fp", "fn"))
            out[name]["compare_f1"] = 2 * tp / (2 * tp + fp + fn) if tp else 0.0
    return out
