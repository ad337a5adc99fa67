"""``observe-demo``: reset, spawn the demo's objects, imitation/observe/start, sim/tutor/play
(the tutor moves the object; deferred), imitation/observe/stop -> pauses and sub-goals. The
tutor's true pauses are kept beside them, for evaluation only (pause F1).
"""

from __future__ import annotations

import py_trees

from orchestrator.nodes import Compute, View, request
from orchestrator.stages.calibrate import ensure_calibrated
from orchestrator.stages.imitation.config import OBSERVE_HZ, ImitationConfig
from orchestrator.stages.imitation.evaluation import pause_f1
from orchestrator.stages.imitation.scene import camera_rate, spawn_objects
from services.contracts.scene import WATCH_POSITION

Node = py_trees.behaviour.Behaviour


def observe_nodes(ns: str, cfg: ImitationConfig) -> list[Node]:
    """Spawn, record, let the tutor play, stop: ``observed`` and ``tutor`` on the board."""
    t = cfg.timeouts
    play_s = max(60.0, 4.0 * cfg.demo_seconds() + 30.0)  # the sim runs at least real time
    name = str(cfg.demo.get("name") or "demo")

    def play(v: View) -> dict:
        return {"demo": dict(v["demo"]), "object_id": int(v["spawned"][0]["id"]),
                "seed": int(cfg.seed), "tutor_hand": bool(cfg.tutor_hand)}

    def evaluate(v: View) -> str:
        obs, tut = v["observed"], v["tutor"]
        ev = pause_f1(obs.get("pauses", []), tut.get("pauses", []))
        v["pause_eval"] = ev
        fb = obs.get("fallback")
        return (f"{len(obs.get('subgoals', []))} sub-goals, {len(obs.get('pauses', []))} pauses"
                f" detected ({len(tut.get('pauses', []))} true): F1 {ev['f1']:.2f}"
                + (f"; fallback: {fb}" if fb else ""))

    clear = request("hand out of the tutor's way", "force_control", "move_to",
                    {"position": WATCH_POSITION, "duration_s": 2.0}, namespace=ns,
                    timeout_s=t.motion_s, cancel=("force_control", "cancel"))
    return [
        *spawn_objects(ns, t, cfg.seed),
        py_trees.decorators.FailureIsSuccess("watch pose optional", clear),
        camera_rate(ns, t, OBSERVE_HZ),
        request("observe: start", "imitation", "observe/start", {"name": name}, namespace=ns,
                timeout_s=t.query_s),
        request("tutor plays the demonstration", "sim", "tutor/play", play, namespace=ns,
                reads=["demo", "spawned"], result_key="tutor", timeout_s=play_s,
                cancel=("sim", "tutor/stop")),
        request("observe: stop", "imitation", "observe/stop",
                lambda v: {"t_start": float(v["tutor"]["t_start"]),
                           "t_end": float(v["tutor"]["t_end"])}, namespace=ns,
                reads=["tutor"], result_key="observed", timeout_s=t.train_s),
        camera_rate(ns, t, cfg.act_hz),
        py_trees.decorators.FailureIsSuccess("track optional", request(
            "the recorded track", "imitation", "demo/get",
            lambda v: {"demo_id": v["observed"]["demo_id"]}, namespace=ns,
            reads=["observed"], result_key="track_record", timeout_s=t.query_s)),
        Compute("pauses against the tutor's (evaluation)", evaluate, namespace=ns,
                reads=["observed", "tutor"], writes=["pause_eval"]),
    ]


def build_observe(ns: str, cfg: ImitationConfig) -> Node:
    t = cfg.timeouts
    return py_trees.composites.Sequence("observe-demo", memory=True, children=[
        ensure_calibrated(ns, t), *observe_nodes(ns, cfg)])
