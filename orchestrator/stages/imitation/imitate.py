"""``imitate``: the experimenter respawns the objects where the demonstration started; the
robot perceives its first look and hands it to its world model (imitation/world/reset), which
associates the perceived objects with what the observation saw (the moved object's start,
the other objects at the observation's start) and turns every perceived sub-goal into a goal
state (imitation/world/goals, with the step budget). Then it loops: plan from the *observed*
state (imitation/plan), run plan[0] (force_control/behavior), perceive, update the world
model and check the sub-goal (imitation/world/update). A missed sub-goal is re-planned from
what was seen, with why, within the budget. ``auto`` is a Selector: imitation first, goal
emulation (from wherever imitation left the object) when imitation fails, with the reason on
the board and in the log.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import py_trees
from py_trees.common import Access, Status

from orchestrator.nodes import Compute, Condition, StepFailed, View, request
from orchestrator.stages.calibrate import ensure_calibrated
from orchestrator.stages.imitation.config import BEHAVIOR_IDS, ImitationConfig
from orchestrator.stages.imitation.evaluation import (
    eval_rows,
    gt_center,
    gt_lookup,
    row_spec,
    summarise,
)
from orchestrator.stages.imitation.observe import observe_nodes
from orchestrator.stages.imitation.rows import (
    act_of,
    params_cm,
    position_slice,
    robot_objects,
    target_of,
    visible_index,
)
from orchestrator.stages.imitation.scene import (
    camera_rate,
    clear_view,
    settle_and_perceive,
    spawn_objects,
)
from orchestrator.stages.imitation.world import world_nodes
from orchestrator.trees import perceive
from services.imitation.world_model import Rows

Node = py_trees.behaviour.Behaviour


class RepeatUntil(py_trees.decorators.Decorator):
    """Tick the child again after each success until the board's ``key`` is true; a
    failure fails. The child spends the budget and sets the key; ``ceiling`` only guards
    against a child that never does."""

    def __init__(self, name: str, child: Node, *, namespace: str, key: str,
                 ceiling: int = 1000) -> None:
        super().__init__(name=name, child=child)
        self.bb = self.attach_blackboard_client(name=name, namespace=namespace)
        self.bb.register_key(key=key, access=Access.READ)
        self.key, self.ceiling, self.count = key, ceiling, 0

    def initialise(self) -> None:
        self.count = 0

    def update(self) -> Status:
        st = self.decorated.status
        if st == Status.FAILURE:
            return Status.FAILURE
        if st != Status.SUCCESS:
            return Status.RUNNING
        self.count += 1
        if self.bb.exists(self.key) and self.bb.get(self.key):
            return Status.SUCCESS
        if self.count >= self.ceiling:
            self.feedback_message = f"{self.count} rounds and not done"
            return Status.FAILURE
        return Status.RUNNING


def attempt(ns: str, cfg: ImitationConfig, mode: str, *, must_succeed: bool) -> Node:
    """One way of reaching the goal: plan from what is seen, act, check, re-plan, within the
    budget the world model gave for the perceived sub-goals."""
    t = cfg.timeouts
    p = f"{mode}_"

    def start(v: View) -> str:
        goals = list(v["goals"])
        v[p + "goals"] = goals if mode == "imitation" else goals[-1:]
        v[p + "k"], v[p + "misses"], v[p + "done"], v[p + "why"] = 0, 0, False, ""
        v[p + "first_step"] = len(v["steps"])
        v[p + "replans"] = 0
        v["attempts"].append(mode)
        b = v["budget"][mode if mode == "imitation" else "emulation"]
        v[p + "budget"] = dict(b)
        return (f"{mode}: {len(v[p + 'goals'])} goal state(s) to reach in at most "
                f"{b['max_steps']} steps")

    def look_payload(v: View) -> dict:
        last = v["steps"][-1] if v["steps"] else None
        body: dict[str, Any] = {"objects": robot_objects(v["snap"])}
        if last and last.get("act"):
            body["act"], body["acted"] = dict(last["act"]), int(last["object"])
        return body

    def observe_state(v: View) -> str:
        seen = v["seen"]
        v["rows"] = Rows(list(seen["ids"]), np.asarray(seen["state"], np.float64))
        return f"observed state of {len(v['rows'].ids)} object(s)"

    def done(v: View) -> str:
        if not v[p + "done"]:
            raise StepFailed(f"{mode}: goal {int(v[p + 'k']) + 1} of {len(v[p + 'goals'])}"
                             " to go")
        return f"{mode} finished"

    def plan_payload(v: View) -> dict:
        goals = v[p + "goals"][int(v[p + "k"]):]
        body = {"state": np.asarray(v["rows"].state, dtype=np.float64),
                "goals": [np.asarray(g, dtype=np.float64) for g in goals],
                "mode": "imitation" if mode == "imitation" else "emulation",
                "tol_m": float(cfg.aim_m)}
        if mode == "imitation" and v.get("candidates") and int(v[p + "k"]) == 0:
            body["candidates"] = list(v["candidates"])
        return body

    def no_plan(v: View) -> str:
        plan = v["plan"]
        steps = plan.get("plan") or []
        fb = plan.get("fallback")
        if fb and mode == "imitation" and int(v[p + "k"]) == 0 and v.get("candidates"):
            # no sub-goal pause: the planner chose the intermediate state it reaches best
            i = int(fb["index"])
            v[p + "goals"][0] = v["candidates"][i]
            v["subgoals"][0] = v["candidate_subgoals"][i]
            msg = f"{mode}: {fb.get('reason', f'intermediate state {i} chosen')}"
            if not v["log"] or v["log"][-1] != msg:
                v["log"].append(msg)
        if steps:
            s = steps[0]
            if not plan.get("feasible", True):
                # the model predicts a miss; perception will tell: try the best it found
                msg = (f"{mode}: goal {int(v[p + 'k']) + 1}: the best plan is predicted to "
                       f"miss (cost {float(plan.get('cost', float('nan'))):.3f}); trying it")
                if not v["log"] or v["log"][-1] != msg:
                    v["log"].append(msg)
            raise StepFailed(f"planned {len(steps)} step(s) in {plan.get('plan_time_s', 0):.3f}"
                             f" s; next: {s['behavior']} {params_cm(s['rho_f'])}")
        v[p + "done"] = True
        v[p + "why"] = (f"no plan to goal {int(v[p + 'k']) + 1} of "
                        f"{len(v[p + 'goals'])} from the observed state")
        return v[p + "why"]

    def behave(v: View) -> dict:
        s = v["plan"]["plan"][0]
        row = int(s.get("object", 0))
        v["acting"] = {"row": row, **s}
        v["cleared"] = None  # set again only if the hand moves out of view after this one
        return {"behavior": str(s["behavior"]), **target_of(v["rows"], row),
                "rho_f": np.asarray(s["rho_f"], np.float64)}

    def refused(v: View) -> str:
        v["act"] = None
        return "the behaviour did not run; the step counts as a miss"

    def update_payload(v: View) -> dict:
        row = int(v["acting"]["row"])
        body: dict[str, Any] = {
            "objects": robot_objects(v["snap"]), "acted": row,
            "goal": np.asarray(v[p + "goals"][int(v[p + "k"])], np.float64),
            "tol_m": float(cfg.aim_m)}
        act = act_of(v.get("act"))
        if act:
            body["act"] = act
        # where the hand is now: out of view if it cleared, else where the behaviour ended
        cleared = v.get("cleared")
        hand = (cleared or {}).get("position")
        if hand is None and act and act.get("hand_final") is not None:
            hand = act["hand_final"]
        if hand is not None and v["snap"].get("viewpoint") is not None:
            body["hand"] = np.asarray(hand, np.float64)
            body["viewpoint"] = np.asarray(v["snap"]["viewpoint"], np.float64)
        return body

    def check(v: View) -> str:
        """The robot's own judgement: the world model's rows and sub-goal check."""
        seen = v["seen"]
        rows = Rows(list(seen["ids"]), np.asarray(seen["state"], np.float64))
        v["rows"] = rows
        goals, k = v[p + "goals"], int(v[p + "k"])
        ok, worst = bool(seen["reached"]), float(seen["error_m"])
        why = [dict(w) for w in seen.get("why") or []]
        s = v["acting"]
        row = int(s["row"])
        goal_index = (k if mode == "imitation" else len(v["goals"]) - 1)
        plan = v["plan"]["plan"]
        last_for_goal = len(plan) < 2 or int(plan[1].get("goal_index", 1)) > 0
        act = act_of(v.get("act")) or {}
        rec = {"mode": mode, "behavior": str(s["behavior"]),
               "id": BEHAVIOR_IDS.get(str(s["behavior"]), -1),
               "params_cm": params_cm(s["rho_f"]),
               "rho_f": np.asarray(s["rho_f"], dtype=np.float64), "object": row,
               "goal_index": goal_index, "reached": ok, "error_m": worst,
               "perceived": np.asarray(rows.state[row, position_slice()], dtype=np.float64),
               "perceived_visible": bool(rows.state[row, visible_index()] > 0.5),
               "predicted": np.asarray(s.get("predicted", []), dtype=np.float64),
               "act": act, "held": row in [int(h) for h in seen.get("held") or []],
               "in_hand_after": bool(act.get("in_hand_after", False)),
               "plan_time_s": float(v["plan"].get("plan_time_s") or 0.0),
               "notes": [n["message"] for n in seen.get("notes") or []]}
        v["steps"].append(rec)
        n_steps = len(v["steps"]) - int(v[p + "first_step"])
        label = f"goal {k + 1} of {len(goals)}"
        if ok:
            v[p + "k"], v[p + "misses"] = k + 1, 0
            msg = f"{label} reached ({rec['behavior']}, error {worst * 100:.1f} cm)"
        else:
            # every step that leaves the goal unreached counts: a goal gets at most
            # retries + 2 steps (one planned multi-step leg, then the re-plans)
            v[p + "misses"] = int(v[p + "misses"]) + 1
            reasons = "; ".join(w["message"] for w in why) or f"missed by {worst * 100:.1f} cm"
            if int(v[p + "misses"]) > cfg.retries + 1:
                v[p + "k"], v[p + "misses"] = k + 1, 0
                msg = (f"{label} not reached in {cfg.retries + 2} steps (error "
                       f"{worst * 100:.1f} cm: {reasons}); going on to the next")
                v["log"].append(f"{mode}: {msg}")
            elif not last_for_goal:
                msg = f"{label}: on the way ({len(plan) - 1} more planned); re-planning"
            else:
                v[p + "replans"] = int(v[p + "replans"]) + 1
                rec["replan"] = {"why": why, "error_m": worst}
                v["replans"].append({"mode": mode, "goal_index": goal_index,
                                     "step": len(v["steps"]) - 1, "error_m": worst,
                                     "why": why})
                msg = f"{label}: {reasons}: re-planning from the observed state"
                v["log"].append(f"{mode}: {msg}")
        if int(v[p + "k"]) >= len(goals):
            v[p + "done"] = True
        elif (n_steps >= int(v[p + "budget"]["max_steps"])
              or int(v[p + "replans"]) > int(v[p + "budget"]["max_replans"])):
            v[p + "done"] = True
            v[p + "why"] = (f"budget spent: {n_steps} step(s), {int(v[p + 'replans'])} "
                            f"re-plan(s) for {len(goals)} perceived goal state(s)")
        return msg

    def record_truth(v: View) -> str:
        """Evaluation only: where the acted-on object truly is, after the robot judged."""
        rec = v["steps"][-1]
        row = int(rec["object"])
        rows_to_sim = v.get("eval_rows") or []
        k = rows_to_sim[row] if row < len(rows_to_sim) else None
        truth: dict = {}
        spec = None
        if k is not None:
            truth = gt_lookup(v["gt"], int(v["spawned"][k]["id"])) or {}
            spec = row_spec(v["demo"], k)
        centre = gt_center(truth, spec) if truth else np.full(3, np.nan)
        # the sim's true view flag (a stand-in that names it "visible" is read as one);
        # unknown stays unknown: evaluation never borrows perception's
        in_view = truth.get("in_view", truth.get("visible"))
        rec["achieved"] = {"position": centre, "visible": bool(in_view),
                           "in_view": None if in_view is None else bool(in_view),
                           "visible_fraction": truth.get("visible_fraction")}
        return f"truly at {np.round(centre, 3).tolist()}"

    def verdict(v: View) -> str:
        steps = v["steps"][int(v[p + "first_step"]):]
        goals = v[p + "goals"]
        hit = [s for s in steps if s["reached"]]
        met = len({s["goal_index"] for s in hit})
        ok = (not v[p + "why"]) and met == len(goals) and bool(steps)
        msg = (f"{mode}: {met} of {len(goals)} goal state(s) reached by perception in "
               f"{len(steps)} step(s), {int(v[p + 'replans'])} re-plan(s)"
               + (f"; {v[p + 'why']}" if v[p + "why"] else ""))
        v[p + "ok"] = ok
        v["log"].append(msg)
        if must_succeed and not ok:
            v["log"].append(f"{mode} failed: " + (v[p + "why"] or "sub-goals missed")
                            + ("; falling back to goal emulation" if mode == "imitation"
                               else ""))
            raise StepFailed(msg)
        return msg

    keys = [p + s for s in ("goals", "k", "misses", "done", "why", "first_step", "replans",
                            "ok", "budget")]
    act = py_trees.composites.Selector("behave", memory=True, children=[
        request("behaviour", "force_control", "behavior", behave, namespace=ns,
                reads=["plan", "rows", "snap"], writes=["acting", "cleared"],
                result_key="act", timeout_s=t.motion_s, cancel=("force_control", "cancel")),
        Compute("behaviour refused", refused, namespace=ns, writes=["act"])])
    one_step = py_trees.composites.Sequence("one step", memory=True, children=[
        request("plan", "imitation", "plan", plan_payload, namespace=ns,
                reads=["rows", "candidates", *keys], result_key="plan", timeout_s=t.query_s),
        py_trees.composites.Selector("plan usable?", memory=True, children=[
            Condition("no feasible plan?", no_plan, namespace=ns,
                      reads=["plan", "candidates", "candidate_subgoals", *keys],
                      writes=[*keys, "subgoals", "log"]),
            py_trees.composites.Sequence("execute", memory=True, children=[
                act, clear_view(ns, t, "cleared"), settle_and_perceive(ns, t, cfg.settle_s),
                request("world model: update and check", "imitation", "world/update",
                        update_payload, namespace=ns,
                        reads=["snap", "acting", "act", "cleared", *keys],
                        result_key="seen", timeout_s=t.query_s),
                Compute("check the sub-goal", check, namespace=ns,
                        reads=["seen", "rows", "acting", "act", "plan", "goals", "steps",
                               "log", "replans", *keys],
                        writes=["rows", "steps", "log", "replans", *keys]),
                request("ground truth (evaluation)", "sim", "gt/objects", {"visibility": True},
                        namespace=ns, result_key="gt", timeout_s=t.query_s),
                Compute("record the truth (evaluation)", record_truth, namespace=ns,
                        reads=["gt", "steps", "eval_rows", "spawned", "demo"],
                        writes=["steps"])])])])
    steps = RepeatUntil(f"{mode} steps (within the budget)", py_trees.composites.Selector(
        "done or step", memory=True, children=[
            Condition(f"{mode} done?", done, namespace=ns, reads=keys), one_step]),
        namespace=ns, key=p + "done")
    return py_trees.composites.Sequence(mode, memory=True, children=[
        Compute(f"start {mode}", start, namespace=ns,
                reads=["goals", "steps", "attempts", "budget"], writes=[*keys, "attempts"]),
        perceive(ns, t, "snap", f"perceive ({mode})"),
        request("world model: look", "imitation", "world/update", look_payload,
                namespace=ns, reads=["snap", "steps"], result_key="seen",
                timeout_s=t.query_s),
        Compute("observed state", observe_state, namespace=ns, reads=["seen"],
                writes=["rows"]),
        steps,
        Compute(f"verdict ({mode})", verdict, namespace=ns, reads=["steps", "log", *keys],
                writes=[*keys, "log"])])


def build_imitate(ns: str, cfg: ImitationConfig) -> Node:
    """Observe (unless reusing), respawn at the start, S0 and goals, then the mode."""
    t = cfg.timeouts
    children: list[Node] = [ensure_calibrated(ns, t)]
    if cfg.observe:
        children += observe_nodes(ns, cfg)
    children += [camera_rate(ns, t, cfg.act_hz), *spawn_objects(ns, t, cfg.seed + 1),
                 perceive(ns, t, "snap", "perceive S0"), *world_nodes(ns, cfg),
                 request("ground truth at the start (evaluation)", "sim", "gt/objects", {},
                         namespace=ns, result_key="start_gt_objects", timeout_s=t.query_s),
                 eval_rows(ns)]
    if cfg.mode == "auto":
        children.append(py_trees.composites.Selector("auto: imitation, else emulation",
                                                     memory=True, children=[
            attempt(ns, cfg, "imitation", must_succeed=True),
            attempt(ns, cfg, "emulation", must_succeed=False)]))
    else:
        children.append(attempt(ns, cfg, cfg.mode, must_succeed=False))
    children.append(summarise(ns, cfg))
    return py_trees.composites.Sequence(f"imitate ({cfg.mode})", memory=True,
                                        children=children)
