"""The scene around a behaviour: the demo's objects spawned, the camera's rate, the hand
out of the camera's view, and looking until the scene is still before judging it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import py_trees

from orchestrator.nodes import (
    BusLike,
    Condition,
    Procedure,
    StepFailed,
    View,
    request,
    request_retrying,
)
from orchestrator.stages.imitation.rows import visible_objects
from orchestrator.trees import Timeouts, settle, settle_time

Node = py_trees.behaviour.Behaviour


#: where an empty hand goes before the robot looks at what its behaviour did: behind and
#: above the object spot, out of the camera's line of sight (the camera stands on the
#: robot's right, where every behaviour ends: measured, a palm left there after a release
#: or a push hid the object, which then read as gone)
CLEAR_POSITION = np.array([0.35, -0.25, 0.40])


def clear_view(ns: str, t: Timeouts, result_key: str | None = None) -> Node:
    """An empty hand moves out of the camera's line of sight; a holding hand stays.
    ``result_key`` gets force_control/move_to's reply: where the hand went."""
    def holding(v: View) -> str:
        if (v.get("act") or {}).get("in_hand_after"):
            return "the hand holds the object: it stays"
        raise StepFailed("the hand is empty")

    return py_trees.composites.Selector("view clear", memory=True, children=[
        Condition("hand holds the object?", holding, namespace=ns, reads=["act"]),
        py_trees.decorators.FailureIsSuccess("clearing is optional", request(
            "hand out of the camera's view", "force_control", "move_to",
            {"position": CLEAR_POSITION, "duration_s": 1.5}, namespace=ns,
            result_key=result_key, timeout_s=t.motion_s,
            cancel=("force_control", "cancel")))])


STILL_M = 0.01  # an object that moved less than this between two looks has come to rest
STILL_EVERY_S = 0.25
STILL_MAX_S = 4.0  # a ball struck off the table takes about 2 s to leave the camera's view


def still(a: Mapping[str, Any], b: Mapping[str, Any], tol_m: float = STILL_M) -> bool:
    """Two snapshots show the same objects (as many, each within tol_m of one before)."""
    pa = np.array([o["center"] for o in visible_objects(a)], dtype=np.float64).reshape(-1, 3)
    pb = np.array([o["center"] for o in visible_objects(b)], dtype=np.float64).reshape(-1, 3)
    if len(pa) != len(pb):
        return False
    if not len(pa):
        return True
    d = np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)
    return bool(np.all(d.min(axis=1) <= tol_m))


def settle_and_perceive(ns: str, t: Timeouts, min_s: float, key: str = "snap",
                        max_s: float = STILL_MAX_S) -> Node:
    """Let min_s of sim time pass, then look every STILL_EVERY_S of sim time until the
    scene is still (or max_s): a released object drops
    and a pushed ball rolls on for seconds after the hand stops; judging the effect while
    it still moves records where it passed, not where it went. The robot's own camera
    decides; the last snapshot goes on ``key``."""

    def look(bus: BusLike, v: View, say: Any) -> dict:
        wait = settle_time(t, STILL_EVERY_S)
        bus.request("sim", "clock", {"step_s": float(min_s)}, timeout=settle_time(t, min_s))
        snap = request_retrying(bus, "perception", "snapshot", {"fresh": True}, timeout=t.query_s)
        n = 1
        for _ in range(int(round(max_s / STILL_EVERY_S))):
            bus.request("sim", "clock", {"step_s": STILL_EVERY_S}, timeout=wait)
            nxt = request_retrying(bus, "perception", "snapshot", {"fresh": True},
                                   timeout=t.query_s)
            n += 1
            if still(snap, nxt):
                return nxt
            say(f"the scene still moves ({n} looks)")
            snap = nxt
        return snap

    limit = settle_time(t, min_s + max_s) + (max_s / STILL_EVERY_S + 1) * t.query_s
    return py_trees.decorators.Timeout(
        f"settle and perceive (<= {limit:g} s)",
        Procedure("settle and perceive", look, namespace=ns, result_key=key),
        duration=limit)


def camera_rate(ns: str, t: Timeouts, hz: float) -> Node:
    """sim/camera/config: rendering a frame costs about 10 ms of the sim's loop."""
    return request(f"camera at {hz:g} Hz", "sim", "camera/config", {"rate_hz": float(hz)},
                   namespace=ns, timeout_s=t.query_s)


def spawn_objects(ns: str, t: Timeouts, seed: int, key: str = "spawned") -> list[Node]:
    """Reset (robot home, tutor idle), spawn every demo object, let them settle."""

    def spawn_all(bus: BusLike, v: View, say: Any) -> list[dict]:
        out = []
        for k, body in enumerate(v["spawns"]):
            say(f"spawn {k + 1} of {len(v['spawns'])}: {body['object']}")
            out.append(bus.request("sim", "scene/spawn", dict(body), timeout=t.query_s))
        return out

    return [
        request("reset", "sim", "scene/reset", {"seed": int(seed)}, namespace=ns,
                timeout_s=t.query_s),
        py_trees.decorators.Timeout(f"spawn objects (<= {t.query_s:g} s)", Procedure(
            "spawn objects", spawn_all, namespace=ns, result_key=key, reads=["spawns"]),
            duration=t.query_s),
        settle(ns, t, t.settle_s),
    ]
