"""The world model's start: S0 from the robot's first look, associated with what the
observation saw (imitation/world/reset), and the goal states and step budget from the
perceived sub-goals (imitation/world/goals).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import py_trees

from orchestrator.nodes import Compute, StepFailed, View, request
from orchestrator.stages.imitation.config import ImitationConfig
from orchestrator.stages.imitation.rows import robot_objects
from services.imitation.world_model import Rows

Node = py_trees.behaviour.Behaviour


def world_reset_payload(v: View) -> dict:
    """The robot's own knowledge only: the first look and what it observed."""
    obs = v["observed"]
    initial = (obs.get("initial") or {}).get("position")
    if initial is None:
        raise StepFailed("the observation has no initial state of the demonstrated object")
    others = [np.asarray(o["position"], np.float64) for o in obs.get("scene") or []
              if not o.get("moved")]
    body: dict[str, Any] = {"objects": robot_objects(v["snap"]),
                            "moved_start": np.asarray(initial, np.float64),
                            "subgoals": [dict(s) for s in obs.get("subgoals") or []],
                            "candidates": [dict(c) for c in obs.get("candidates") or []]}
    if others:
        body["others_start"] = np.array(others).reshape(-1, 3)
    return body


def world_nodes(ns: str, cfg: ImitationConfig) -> list[Node]:
    """S0 from the first look (imitation/world/reset), goal states and the step budget
    from the perceived sub-goals (imitation/world/goals)."""
    t = cfg.timeouts

    def rows(v: View) -> str:
        w = v["world"]
        v["rows"] = Rows(list(w["ids"]), np.asarray(w["state"], np.float64))
        v["s0"] = v["rows"].state
        far = max((float(a["distance_m"]) for a in w.get("association") or []), default=0.0)
        return (f"S0 of {len(w['ids'])} object(s), associated with the observation "
                f"(farthest {far * 100:.1f} cm)")

    def goals(v: View) -> str:
        g = v["world_goals"]
        subgoals = list(v["observed"].get("subgoals") or [])
        cands = list(v["observed"].get("candidates") or [])
        v["goals"] = [np.asarray(x, np.float64) for x in g["goals"]]
        v["candidates"] = [np.asarray(x, np.float64) for x in g["candidates"]]
        v["subgoals"], v["candidate_subgoals"] = subgoals, cands
        v["budget"] = dict(g["budget"])
        v["steps"], v["attempts"], v["replans"] = [], [], []
        b = v["budget"]["imitation"]
        return (f"{len(subgoals)} goal state(s); budget {b['max_steps']} steps, "
                f"{b['max_replans']} re-plans" + (
                    f"; {len(cands)} candidate intermediate states (no sub-goal pause)"
                    if cands else ""))

    return [
        request("world model: first look", "imitation", "world/reset", world_reset_payload,
                namespace=ns, reads=["snap", "observed"], result_key="world",
                timeout_s=t.query_s),
        Compute("S0 rows", rows, namespace=ns, reads=["world"], writes=["rows", "s0"]),
        request("world model: goal states", "imitation", "world/goals",
                {"retries": int(cfg.retries)}, namespace=ns, result_key="world_goals",
                timeout_s=t.query_s),
        Compute("goal states and budget", goals, namespace=ns,
                reads=["world_goals", "observed"],
                writes=["goals", "candidates", "subgoals", "candidate_subgoals", "budget",
                        "steps", "attempts", "replans"]),
    ]
