"""Observing a demonstration and imitating it (paper section 3.4-3.5), as py_trees trees.

``observe-demo``: reset, spawn the demo's objects, imitation/observe/start, sim/tutor/play
(the tutor moves the object; deferred), imitation/observe/stop -> pauses and sub-goals. The
tutor's true pauses are kept beside them, for evaluation only (pause F1).

``imitate``: the experimenter respawns the objects where the demonstration started; the
robot perceives its first look and hands it to its world model (imitation/world/reset), which
associates the perceived objects with what the observation saw (the moved object's start,
the other objects at the observation's start) and turns every perceived sub-goal into a goal
state (imitation/world/goals, with the step budget). Then it loops: plan from the *observed*
state (imitation/plan), run plan[0] (force_control/behavior), perceive, update the world
model and check the sub-goal (imitation/world/update). A missed sub-goal is re-planned from
what was seen, with why, within the budget. ``auto`` is a Selector: imitation first, goal
emulation (from wherever imitation left the object) when imitation fails, with the reason on
the board and in the log.

The robot decides from its own sensors only: rows, association, occlusion and "held" live
in the imitation service (services/imitation/world_model.py); this tree only sequences.
Ground truth (sim/gt/objects, the tutor's reply, the spawn replies) is read in nodes named
"(evaluation)", after the robot's own check, for the evaluation columns of the report.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Access, Status
from scipy.optimize import linear_sum_assignment

from orchestrator.nodes import (
    BusLike,
    Compute,
    Condition,
    Procedure,
    StepFailed,
    View,
    request,
)
from orchestrator.stages.calibrate import ensure_calibrated
from orchestrator.trees import Timeouts, perceive, settle, settle_time
from services.common.errors import ConfigError
from services.contracts.scene import WATCH_POSITION
from services.contracts.state import FEATURES
from services.imitation.world_model import Rows

Node = py_trees.behaviour.Behaviour
MODES = ("imitation", "emulation", "auto")
BEHAVIOR_IDS = {"grasp": 0, "push": 1, "release": 2}  # the paper's Table I ids
TOL_M = 0.03  # a visible sub-goal is reached within 3 cm
OBSERVE_HZ = 30.0  # the demonstration is recorded at the camera's full rate (>= 30 Hz)
ACT_HZ = 5.0  # while the robot acts it perceives only before and after: frames cost physics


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
        snap = bus.request("perception", "snapshot", {"fresh": True}, timeout=t.query_s)
        n = 1
        for _ in range(int(round(max_s / STILL_EVERY_S))):
            bus.request("sim", "clock", {"step_s": STILL_EVERY_S}, timeout=wait)
            nxt = bus.request("perception", "snapshot", {"fresh": True}, timeout=t.query_s)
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


# --- pure helpers (tested without a bus) --------------------------------------------------------


def params_cm(rho_f: Any) -> list[float]:
    """The paper's printed parameters: [lateral, vertical, frontal] = 100 * [y, z, x]."""
    r = np.asarray(rho_f, dtype=np.float64).reshape(3)
    return [round(float(100.0 * r[1]), 1), round(float(100.0 * r[2]), 1),
            round(float(100.0 * r[0]), 1)]


def demo_spawns(demo: Mapping[str, Any]) -> list[dict]:
    """The experimenter's spawn requests (the demonstrated object first, then the scene
    objects): for the sim only, never for the robot's rows."""
    from services.contracts.demo import spawn_requests  # one spawn rule

    return spawn_requests(dict(demo))


def visible_objects(snapshot: Mapping[str, Any]) -> list[dict]:
    return [o for o in snapshot.get("objects", []) if o.get("visible", True)
            and int(o.get("n_voxels", 1)) > 0]


def robot_objects(snapshot: Mapping[str, Any]) -> list[dict]:
    """What the world model needs of perception's objects (no raw points on the bus)."""
    keep = ("id", "center", "extent", "visible", "n_voxels", "voxels")
    return [{k: o[k] for k in keep if k in o} for o in snapshot.get("objects", [])]


def act_of(reply: Mapping[str, Any] | None) -> dict | None:
    """A behaviour's reply without its trajectory: what the world model reads of it."""
    if not reply:
        return None
    return {k: v for k, v in reply.items() if k != "trajectory"}


def target_of(rows: Rows, row: int) -> dict[str, np.ndarray]:
    """A behaviour's object: the centre and extent the robot believes (seen or held)."""
    f = rows.state[row]
    if f[visible_index()] < 0.5:
        raise StepFailed(f"object {row} is neither in view nor in the hand: nothing to act on")
    names = list(FEATURES)
    e = names.index("ex")
    return {"center": np.array(f[position_slice()], np.float64),
            "extent": np.array(f[e:e + 3], np.float64)}


def position_slice() -> slice:
    names = list(FEATURES)
    i = names.index("x")
    if names[i:i + 3] != ["x", "y", "z"]:
        raise StepFailed("state.FEATURES has no x, y, z run")
    return slice(i, i + 3)


def names_index(name: str) -> int:
    return list(FEATURES).index(name)


def visible_index() -> int:
    return names_index("visible")


def held_index() -> int:
    return names_index("held")


def intervals_overlap(a0: float, a1: float, b0: float, b1: float) -> float:
    return max(0.0, min(a1, b1) - max(a0, b0))


def pause_f1(detected: Sequence[Mapping[str, Any]], true: Sequence[Mapping[str, Any]]
             ) -> dict[str, Any]:
    """Detected against true pauses. Rule: a detected pause matches a true one when their
    time intervals overlap; pairs are taken one-to-one by largest overlap first (a detected
    pause spanning two true ones matches only one of them)."""
    d = [(float(p["t0"]), float(p["t1"])) for p in detected]
    t = [(float(p["t0"]), float(p["t1"])) for p in true]
    pairs = sorted(((intervals_overlap(*a, *b), i, j) for i, a in enumerate(d)
                    for j, b in enumerate(t)), reverse=True)
    used_d: set[int] = set()
    used_t: set[int] = set()
    matches = []
    for ov, i, j in pairs:
        if ov <= 0.0 or i in used_d or j in used_t:
            continue
        used_d.add(i)
        used_t.add(j)
        matches.append((i, j))
    tp = len(matches)
    fp, fn = len(d) - tp, len(t) - tp
    p = tp / (tp + fp) if tp + fp else (1.0 if not t else 0.0)
    r = tp / (tp + fn) if tp + fn else 1.0
    f1 = 2 * p * r / (p + r) if p + r else 0.0
    return {"tp": tp, "fp": fp, "fn": fn, "precision": p, "recall": r, "f1": f1,
            "matches": sorted(matches), "rule": "interval overlap, one-to-one"}


def subgoal_references(subgoals: Sequence[Mapping[str, Any]], tutor: Mapping[str, Any] | None,
                       ) -> list[dict]:
    """Evaluation: where the object truly was at each detected sub-goal.

    The tutor reports the ground-truth centre at the end of every waypoint (where it then
    pauses, if it does); a sub-goal takes the waypoint whose end is nearest its time. Without
    the tutor's reply the perceived position stands in (source "perceived").
    """
    wps = list((tutor or {}).get("waypoints") or [])
    times = np.array([float(w["t"]) for w in wps])
    out = []
    for sg in subgoals:
        vis = bool(sg.get("visible", True))
        if len(times):
            k = int(np.argmin(np.abs(times - float(sg.get("t", times[-1])))))
            out.append({"position": np.asarray(wps[k]["position"], dtype=np.float64),
                        "visible": bool(wps[k].get("visible", vis)), "source": "tutor",
                        "waypoint": k})
        else:
            out.append({"position": np.asarray(sg["position"], dtype=np.float64),
                        "visible": vis, "source": "perceived", "waypoint": None})
    return out


# --- configuration ------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImitationConfig:
    """One observation / imitation run."""

    demo: Mapping[str, Any] = field(default_factory=dict)  # a loaded demo (demo.load_demo)
    mode: str = "imitation"
    seed: int = 0
    retries: int = 2  # re-plans of one missed sub-goal before moving on
    tol_m: float = TOL_M  # the evaluation's: a visible sub-goal is met within 3 cm
    # the robot's own: it plans and checks its steps to within 2 cm of the *perceived*
    # sub-goal, so that perception's 1-2 cm errors (a palm-hidden object is the hand point,
    # a put-down drifts as the fingers open) still land within tol_m of the true one;
    # measured: with 3 cm here too, 5 of 10 random demos missed a sub-goal by 3.0-3.4 cm
    aim_m: float = 0.02
    settle_s: float = 0.6  # after a behaviour: let a released or pushed object come to rest
    observe: bool = True  # False: reuse the observation already on the board
    tutor_hand: bool = False  # the tutor's (black) hand is visible while it demonstrates
    act_hz: float = ACT_HZ  # camera rate while acting
    timeouts: Timeouts = field(default_factory=Timeouts)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError("mode", f"must be one of {MODES}, not {self.mode!r}")
        if self.retries < 0:
            raise ConfigError("retries", "must be >= 0")
        if not 0.0 < self.tol_m <= 0.2:
            raise ConfigError("tol_m", "must be in (0, 0.2] m")
        if not 0.005 <= self.aim_m <= self.tol_m:
            raise ConfigError("aim_m", "must be in [0.005 m, tol_m]")
        if self.settle_s < 0:
            raise ConfigError("settle_s", "must be >= 0")

    def demo_seconds(self) -> float:
        d = self.demo
        return float(d.get("initial_pause", 0.0)) + float(d.get("final_pause", 0.0)) + sum(
            float(w.get("duration", 0.0)) + float(w.get("pause", 0.0))
            for w in d.get("waypoints", []))

    def initial(self) -> dict[str, Any]:
        spawns = demo_spawns(self.demo)
        return {"demo": dict(self.demo), "spawns": spawns, "steps": [], "log": [],
                "attempts": [], "replans": []}





# --- trees --------------------------------------------------------------------------------------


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


def eval_rows(ns: str) -> Compute:
    """Evaluation: which spawned sim object each of the robot's rows is (nearest true start
    to the row's perceived S0 position, one-to-one), for the ground-truth columns only."""

    def step(v: View) -> str:
        s0 = np.asarray(v["s0"], np.float64)
        spawned = list(v.get("spawned") or [])
        true = [gt_lookup(v["start_gt_objects"], int(sp["id"])) for sp in spawned]
        have = [i for i, o in enumerate(true) if o is not None]
        out: list[int | None] = [None] * len(s0)
        if have:
            pos = np.array([np.asarray(true[i]["position"], np.float64)[:2] for i in have])
            d = np.linalg.norm(s0[:, None, 1:3] - pos[None, :, :], axis=2)
            for r, c in zip(*linear_sum_assignment(d), strict=True):
                out[int(r)] = have[int(c)]
        v["eval_rows"] = out
        return f"rows -> spawned objects {out}"

    return Compute("rows to sim objects (evaluation)", step, namespace=ns,
                   reads=["s0", "spawned", "start_gt_objects"], writes=["eval_rows"])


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


def gt_lookup(gt: Mapping[str, Any], sim_id: int) -> dict | None:
    return next((o for o in gt.get("objects", []) if int(o.get("id", -1)) == sim_id), None)


def row_spec(demo: Mapping[str, Any], row: int) -> Mapping[str, Any]:
    return demo["object"] if row == 0 else demo["scene"][row - 1]["object"]


def gt_center(obj: Mapping[str, Any], spec: Mapping[str, Any] | None) -> np.ndarray:
    """Evaluation: the object's true centre. sim/gt/objects gives the URDF origin, which for
    the generated shapes is the bottom point (it turns with the object: a rolled ball's
    origin is anywhere on its surface); the centre is that origin plus the rotated rest
    height. The tutor's waypoints are centres too, so both compare like with like."""
    if obj.get("center") is not None:
        return np.asarray(obj["center"], dtype=np.float64)
    from scipy.spatial.transform import Rotation

    from services.contracts.demo import rest_height

    pos = np.asarray(obj["position"], dtype=np.float64)
    h = rest_height(dict(spec)) if spec is not None else None
    if not h:
        return pos
    q = np.asarray(obj.get("orientation", (0.0, 0.0, 0.0, 1.0)), dtype=np.float64)
    return pos + Rotation.from_quat(q).apply([0.0, 0.0, float(h)])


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


def summarise(ns: str, cfg: ImitationConfig) -> Compute:
    """The contract's JSON fields from the run; success is the strict ground-truth verdict
    (orchestrator/imitation_eval.py), never the robot's own judgement."""
    from orchestrator import imitation_eval as ie

    def step(v: View) -> str:
        chosen = list(v.get("subgoals") or v["observed"]["subgoals"])
        subgoals = [{"position": np.asarray(s["position"], dtype=np.float64),
                     "visible": bool(s.get("visible", True))} for s in chosen]
        refs = subgoal_references(chosen, v.get("tutor"))
        steps = v["steps"]
        used = steps[-1]["mode"] if steps else ("imitation" if cfg.mode != "emulation"
                                                 else "emulation")
        achieved = [s["achieved"] for s in steps]
        replans = sum(int(v.get(f"{m}_replans") or 0) for m in ("imitation", "emulation"))
        # did the object follow the whole demonstration: every true waypoint of the tutor
        # (paused at or not), in order? This is what motionese vs continuous compares. Without
        # the tutor's reply the sub-goals' references (perceived) stand in.
        true_refs = ie.true_waypoints(v.get("tutor"))
        demo = ie.evaluate(true_refs or refs, achieved, used, cfg.tol_m, replans)
        # the detected sub-goals' own references: the contract's errors_cm, one per visible one
        per_subgoal = ie.evaluate(refs, achieved, used, cfg.tol_m, replans)
        v["result"] = {
            "subgoals": subgoals,
            "plan": [{"behavior": s["behavior"], "id": s["id"], "params_cm": s["params_cm"]}
                     for s in steps],
            "achieved": [{"position": a["position"], "visible": a["visible"]}
                         for a in achieved],
            "errors_cm": per_subgoal["errors_cm"], "success": bool(demo["success"]),
            "mode": cfg.mode}
        v["evaluation"] = {"success": demo["success"], "demo_score": demo,
                           "subgoal_score": per_subgoal, "references": refs,
                           "true_references": bool(true_refs), "used": used,
                           "attempts": list(v["attempts"]), "replans": replans,
                           "plan_times_s": [float(s.get("plan_time_s", 0.0)) for s in steps],
                           "visible_fraction": [a.get("visible_fraction") for a in achieved]}
        passed = sum(r["passed"] for r in demo["waypoints"])
        return (f"{'SUCCESS' if demo['success'] else 'failure'} ({used}): {passed} of "
                f"{len(demo['waypoints'])} true waypoint(s) passed in order, goal "
                f"{'reached' if demo['goal_reached'] else 'missed'}; {len(steps)} step(s), "
                f"{replans} re-plan(s); errors (cm) {per_subgoal['errors_cm']}")

    return Compute("evaluate against ground truth", step, namespace=ns,
                   reads=["observed", "tutor", "steps", "attempts", "subgoals",
                          "imitation_replans", "emulation_replans"],
                   writes=["result", "evaluation"])


def build_observe(ns: str, cfg: ImitationConfig) -> Node:
    t = cfg.timeouts
    return py_trees.composites.Sequence("observe-demo", memory=True, children=[
        ensure_calibrated(ns, t), *observe_nodes(ns, cfg)])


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
