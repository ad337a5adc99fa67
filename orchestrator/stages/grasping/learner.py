"""Prerequisites of the grasping trees and training: a learner trained (or trained now from
the stored experiences of its kind), a learning curve started on an empty store.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import py_trees

from orchestrator.nodes import StepFailed, View, request
from orchestrator.stages.grasping.config import GraspConfig

Node = py_trees.behaviour.Behaviour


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



def train(ns: str, cfg: GraspConfig, *, learner: str, kinds: Sequence[str],
          detector: str | None = None, result_key: str = "trained") -> Node:
    body: dict[str, Any] = {"learner": learner, "kinds": list(kinds)}
    if cfg.tau is not None:
        body["tau"] = cfg.tau
    if (detector or cfg.detector) is not None:
        body["detector"] = detector or cfg.detector
    return request(f"train {learner}", "affordance", "train", body, namespace=ns,
                   result_key=result_key, timeout_s=cfg.timeouts.train_s)
