"""The whole curriculum as one tree: every stage of both halves in order, resumable.

Each stage is a Selector: "the data directory already holds its result" (asked of the
services that keep it, or read from the curriculum's own marker file for stages whose
result is a measurement rather than stored state), else run the stage and mark it done.
A stage that fails fails the curriculum, with its own reason.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import py_trees

from orchestrator.nodes import Compute, Condition, StepFailed, View, request

Node = py_trees.behaviour.Behaviour
#: sim/state counters whose change over a stage says where its wall time went: physics
#: steps (those on an idle controller's command), frames rendered (held ones, captures),
#: holds, and the sim's wall time held or waiting for force_control
COUNTERS = ("steps", "idle_steps", "frames", "held_frames", "captures", "holds", "held_s",
            "lockstep_wait_s")


def sim_counters(ns: str, key: str) -> Node:
    """sim/state on ``key`` (optional: a sim that cannot say leaves the stage's figures
    alone)."""
    return py_trees.decorators.FailureIsSuccess(f"sim counters ({key})", request(
        f"sim counters ({key})", "sim", "state", {}, namespace=ns, result_key=key,
        timeout_s=10.0))


def counter_delta(before: dict[str, Any] | None, after: dict[str, Any] | None,
                  dt: float = 1.0 / 240.0) -> dict[str, Any]:
    """What a stage cost the sim: the change of each counter, and its sim seconds."""
    if not before or not after:
        return {}
    out: dict[str, Any] = {}
    for k in COUNTERS:
        if isinstance(before.get(k), (int, float)) and isinstance(after.get(k), (int, float)):
            d = after[k] - before[k]
            out[k] = round(d, 2) if isinstance(d, float) else d
    for k, name in (("steps", "sim_s"), ("idle_steps", "idle_sim_s")):
        if k in out:
            out[name] = round(out[k] * dt, 1)
    return out
ORDER = ("calibrate", "guided-grasp", "train-handles", "autonomous-grasp", "explore",
         "observe-demo", "imitate")


@dataclass
class StagePlan:
    """One stage: its tree (built in its own blackboard namespace) and its done-check."""

    name: str
    ns: str
    build: Callable[[str], Node]
    done: Callable[[str], Node] | None = None  # None: the marker file decides
    initial: dict[str, Any] = field(default_factory=dict)
    keys: list[str] = field(default_factory=list)  # read back from its board afterwards


def read_marker(path: Path) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def write_marker(path: Path, stage: str, entry: dict[str, Any]) -> None:
    """Atomically add one stage to the marker (a crash never leaves half a file)."""
    doc = read_marker(path)
    doc[stage] = entry
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    tmp.replace(path)


def marker_done(ns: str, marker: Path, stage: str) -> Compute:
    def step(_v: View) -> str:
        entry = read_marker(marker).get(stage)
        if not entry:
            raise StepFailed(f"{stage}: not in {marker.name} yet")
        return f"{stage}: done at {entry.get('at', '?')}"

    return Condition(f"{stage} marked done?", step, namespace=ns)


def build_curriculum(ns: str, stages: list[StagePlan], marker: Path) -> Node:
    """Sequence of Selector(already done?, Sequence(start clock, stage, mark done))."""
    children: list[Node] = []
    for st in stages:
        def begin(v: View, name: str = st.name) -> str:
            v["clock"][name] = time.monotonic()
            v["sim_at"] = None
            return f"{name}: running"

        def finish(v: View, name: str = st.name) -> str:
            wall = time.monotonic() - v["clock"][name]
            v["ran"][name] = wall
            v["sim"][name] = counter_delta(v.get("sim_at"), v.get("sim_end"))
            write_marker(marker, name, {"at": time.strftime("%Y-%m-%dT%H:%M:%S"),
                                        "wall_s": round(wall, 1)})
            return f"{name}: done in {wall:.0f} s"

        def skipped(v: View, name: str = st.name) -> str:
            v["skipped"].append(name)
            return f"{name}: the data directory holds its result; skipped"

        check = st.done(ns) if st.done is not None else marker_done(ns, marker, st.name)
        children.append(py_trees.composites.Selector(st.name, memory=True, children=[
            py_trees.composites.Sequence(f"{st.name} done already?", memory=True, children=[
                check, Compute(f"skip {st.name}", skipped, namespace=ns, reads=["skipped"])]),
            py_trees.composites.Sequence(f"run {st.name}", memory=True, children=[
                Compute(f"start {st.name}", begin, namespace=ns, reads=["clock"],
                        writes=["sim_at"]),
                sim_counters(ns, "sim_at"),
                st.build(st.ns),
                sim_counters(ns, "sim_end"),
                Compute(f"mark {st.name} done", finish, namespace=ns,
                        reads=["clock", "ran", "sim", "sim_at", "sim_end"])])]))
    return py_trees.composites.Sequence("curriculum", memory=True, children=children)


def curriculum_initial() -> dict[str, Any]:
    return {"clock": {}, "ran": {}, "skipped": [], "sim": {}, "sim_at": None, "sim_end": None}
