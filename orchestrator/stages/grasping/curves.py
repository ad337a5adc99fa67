"""The learning curve: every eval_every trials train on what was stored so far and evaluate
on the fixed orientations; the rates by ground truth and by the robot's own judgement.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import py_trees

from orchestrator.nodes import Compute, StepFailed, View
from orchestrator.stages.grasping.autonomous import evaluation
from orchestrator.stages.grasping.config import GraspConfig
from orchestrator.stages.grasping.learner import train

Node = py_trees.behaviour.Behaviour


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
