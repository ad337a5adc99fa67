"""The three grasping trees, each a loop of the shared attempt with its own act."""

from __future__ import annotations

import py_trees

from orchestrator.stages.calibrate import ensure_calibrated
from orchestrator.stages.grasping.attempt import (
    attend,
    caregiver_off,
    episode_object,
    first_touch_fk,
    ground_truth,
    judge,
    look,
    reach,
    record,
    store,
)
from orchestrator.stages.grasping.autonomous import evaluation
from orchestrator.stages.grasping.config import GraspConfig
from orchestrator.stages.grasping.curves import curve_point, until_reached
from orchestrator.stages.grasping.learner import ensure_learner, require_fresh
from orchestrator.trees import loop, perceive, spawn_scene

Node = py_trees.behaviour.Behaviour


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
