"""Behaviour exploration (the paper's earlier stage, 3.1 and 3.5.1): learn the effects.

Episodes over simple convex objects (sphere, upright cylinder, lying cylinder, box) in
seeded poses. An episode pushes an object on the table, or grasps it from the table and
then applies a second behaviour from the hand (grasp again, release, push). Each behaviour
execution gives one sample (f0, b, rho_f, f1) from what perception saw before and after,
stored with affordance/effect/add; the end trains the effect model (affordance/effect/train)
and shows its held-out metrics. Whether the object is in the hand comes from the behaviour's
reply (the robot's own finger sensors), never from ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import py_trees

from orchestrator.nodes import Compute, Condition, StepFailed, View, request
from orchestrator.stages.calibrate import ensure_calibrated
from orchestrator.stages.imitation import (
    ACT_HZ,
    camera_rate,
    clear_view,
    params_cm,
    settle_and_perceive,
    target_of,
    visible_objects,
)
from orchestrator.trees import Timeouts, loop, perceive, settle
from services.common.errors import ConfigError
from services.contracts.scene import OBJECT_SPOT, REACH_POLYGON, reachable
from services.imitation.world_model import Rows, held_by, next_rows
from services.models.features import object_features

Node = py_trees.behaviour.Behaviour

SHAPES: tuple[dict[str, Any], ...] = (
    {"shape": "sphere", "size": [0.035], "mass": 0.05, "friction": 1.0},
    {"shape": "cylinder", "size": [0.03, 0.10], "mass": 0.1, "lying": False},
    {"shape": "cylinder", "size": [0.03, 0.10], "mass": 0.1, "lying": True},
    {"shape": "box", "size": [0.05, 0.05, 0.05], "mass": 0.1, "friction": 1.0},
)
# what an episode does, cycled: what the demonstrations need most is a lift from the table,
# a carry in the hand and a put-down (releases were the scarcest samples: 2-8 in 32
# episodes), then pushes on the table (whether one leaves the object in view is the hardest
# outcome to learn: 2 of 11 did in 32 episodes); a push from the hand least
KINDS: tuple[tuple[str, ...], ...] = (
    ("push",), ("grasp", "grasp", "release"), ("push",), ("grasp", "release"), ("push",),
    ("grasp", "grasp", "release"), ("grasp", "push"))
MAX_ACTS = 3
#: episodes per run: what the CLI's ``explore`` runs unless --trials says otherwise
EXPLORE_TRIALS = 32

# rho_f ranges (metres, robot frame x, y, z offsets from the perceived centre) per situation
RANGES: dict[str, tuple[tuple[float, float], ...]] = {
    # lateral: leftwards, and rightwards (toward the near edge: a push there works from the
    # object's left side and can sweep it off the table, out of view)
    "push@table": ((-0.05, 0.10), (-0.55, 0.10), (0.0, 0.05)),
    "grasp@table": ((-0.05, 0.05), (-0.10, 0.10), (0.08, 0.30)),
    "grasp@hand": ((-0.06, 0.06), (-0.22, 0.22), (-0.08, 0.15)),
    "release@hand": ((-0.05, 0.05), (-0.05, 0.05), (-0.40, 0.02)),  # down to the table
    "push@hand": ((-0.05, 0.10), (-0.05, 0.15), (-0.30, 0.05)),
}


def shape_name(spec: dict[str, Any]) -> str:
    return ("lying_" if spec.get("lying") else "") + str(spec["shape"])


SHAPE_NAMES = tuple(shape_name(s) for s in SHAPES)


def parse_acts(text: str) -> tuple[tuple[str, ...], ...]:
    """'push,grasp+release' -> (("push",), ("grasp", "release")); the first from the table,
    the others (up to MAX_ACTS in all) from the hand."""
    out = []
    for item in (x.strip() for x in text.split(",") if x.strip()):
        acts = tuple(a.strip() for a in item.split("+"))
        if not 1 <= len(acts) <= MAX_ACTS or any(a not in ("grasp", "release", "push")
                                                 for a in acts):
            raise ConfigError("kinds", f"{item!r}: one to {MAX_ACTS} of grasp, release, push "
                                       "joined by +")
        if acts[0] == "release":
            raise ConfigError("kinds", f"{item!r}: nothing to release from the table")
        if len(acts) >= 2 and acts[0] != "grasp":
            raise ConfigError("kinds", f"{item!r}: an in-hand behaviour needs a grasp first")
        out.append(acts)
    if not out:
        raise ConfigError("kinds", "empty")
    return tuple(out)


AREAS = ("table", "spot")


def table_point(rng: np.random.Generator) -> np.ndarray:
    """An object position (relative to the default spot) drawn uniformly over the area the
    arm reaches and the camera sees whole (services/contracts/scene.REACH_POLYGON)."""
    lo, hi = REACH_POLYGON.min(axis=0), REACH_POLYGON.max(axis=0)
    while True:
        p = rng.uniform(lo, hi, (16, 2))
        ok = np.flatnonzero(reachable(p))
        if len(ok):
            return np.round(p[ok[0]] - np.asarray(OBJECT_SPOT), 3)


@dataclass(frozen=True)
class ExploreConfig:
    trials: int = EXPLORE_TRIALS
    seed: int = 0
    #: where episodes put the object: "table", anywhere an imitation may find it (the
    #: reachable, visible area the random demonstrations start in); "spot", within
    #: xy_jitter_m of the default spot. An effect model whose samples all lie at the spot
    #: has never seen an object 20 cm away, and its kernels then answer with the prior
    area: str = "table"
    xy_jitter_m: float = 0.05
    settle_s: float = 0.6
    holdout: float = 0.25
    act_hz: float = ACT_HZ  # camera rate while acting (perceives before and after only)
    shapes: tuple[str, ...] = SHAPE_NAMES  # which of SHAPES, cycled
    kinds: tuple[tuple[str, ...], ...] = KINDS  # what episodes do, cycled
    timeouts: Timeouts = field(default_factory=Timeouts)

    def __post_init__(self) -> None:
        bad = [s for s in self.shapes if s not in SHAPE_NAMES]
        if bad or not self.shapes:
            raise ConfigError("shapes", f"{bad or 'none'}: choose from {list(SHAPE_NAMES)}")
        if not self.kinds:
            raise ConfigError("kinds", "empty")
        if self.trials < 1:
            raise ConfigError("trials", "must be >= 1")
        if self.area not in AREAS:
            raise ConfigError("area", f"{self.area!r}: choose from {list(AREAS)}")
        if not 0.0 <= self.xy_jitter_m <= 0.1:
            raise ConfigError("xy_jitter_m", "must be in [0, 0.1] m")
        if not 0.0 < self.holdout < 1.0:
            raise ConfigError("holdout", "must be in (0, 1)")

    def episodes(self) -> list[dict[str, Any]]:
        """Seeded episode plans: object, pose, and the behaviours with their rho_f."""
        out = []
        for k in range(self.trials):
            rng = np.random.default_rng([self.seed, k])
            spec = SHAPES[SHAPE_NAMES.index(self.shapes[k % len(self.shapes)])]
            kinds = self.kinds[(k // len(self.shapes) + k) % len(self.kinds)]
            xy = (table_point(rng) if self.area == "table"
                  else rng.uniform(-self.xy_jitter_m, self.xy_jitter_m, 2))
            acts = []
            for i, b in enumerate(kinds):
                lo, hi = np.array(RANGES[f"{b}@{'table' if i == 0 else 'hand'}"]).T
                acts.append({"behavior": b, "rho_f": rng.uniform(lo, hi)})
            out.append({"k": k, "shape": dict(spec), "name": shape_name(spec), "xy": xy,
                        "yaw_deg": float(rng.uniform(0.0, 180.0)), "acts": acts})
        return out

    def initial(self) -> dict[str, Any]:
        return {"plans": self.episodes(), "episode": -1, "samples": [], "outcomes": []}


def _act_nodes(ns: str, cfg: ExploreConfig, i: int, *, retry: bool = False) -> Node:
    """Behaviour i of the episode (skipped when the episode has none, or the object is not
    in the hand for an in-hand behaviour), then its effect sample.

    ``retry``: the episode's table grasp again, when it did not hold (the fingers say so)
    and an in-hand behaviour was to follow: one more grasp sample, and another chance at
    the in-hand one.
    """
    t = cfg.timeouts
    name = "grasp again" if retry else f"behaviour {i + 1}"

    def act_of(v: View) -> dict:
        return v["plan"]["acts"][0 if retry else i]

    def skip(v: View) -> str:
        acts = v["plan"]["acts"]
        if retry:
            if len(acts) < 2 or acts[0]["behavior"] != "grasp" or v.get("in_hand"):
                return "no grasp to retry"
            if v["rows"].state[0, 0] < 0.5:
                return "the object is out of view: no retry"
        elif i >= len(acts):
            return "no such behaviour in this episode"
        elif i > 0 and not v.get("in_hand"):
            v["outcomes"].append({"k": v["plan"]["k"], "i": i, "skipped": "not in hand"})
            return "the object is not in the hand: no in-hand behaviour"
        a = act_of(v)
        raise StepFailed(f"{a['behavior']} {params_cm(a['rho_f'])} to do")

    def payload(v: View) -> dict:
        a = act_of(v)
        return {"behavior": a["behavior"], **target_of(v["rows"], 0),
                "rho_f": np.asarray(a["rho_f"], np.float64)}

    def refused(v: View) -> str:
        v["act"] = None
        return "the behaviour did not run: no sample"

    def effect(v: View) -> str:
        act = v.get("act")
        rows = next_rows(v["snap"], v["rows"], held_by(act, 0))
        f0 = np.asarray(v["rows"].state[0], dtype=np.float64)
        f1 = np.asarray(rows.state[0], dtype=np.float64)
        a = act_of(v)
        v["rows"] = rows
        v["in_hand"] = bool(act.get("in_hand_after")) if act else False
        if act is None:
            v["sample"] = None
            return "no sample"
        v["sample"] = {"behavior": a["behavior"], "object": v["plan"]["name"], "f0": f0,
                       "rho_f": np.asarray(a["rho_f"], np.float64), "f1": f1,
                       "meta": {"episode": int(v["plan"]["k"]), "step": i, "retry": retry,
                                "in_hand_before": bool(act.get("in_hand_before", False)),
                                "in_hand_after": bool(act.get("in_hand_after", False))}}
        d = f1 - f0
        return (f"{a['behavior']}: visible {f0[0]:.0f} -> {f1[0]:.0f}, moved "
                f"{100 * float(np.linalg.norm(d[1:4])):.1f} cm"
                + (", in hand" if v["in_hand"] else ""))

    def nothing(v: View) -> str:
        if v["sample"] is not None:
            raise StepFailed("a sample to store")
        return "nothing to store"

    def add(v: View) -> dict:
        return dict(v["sample"])

    def keep(v: View) -> str:
        s = v["sample"]
        v["samples"].append({**s, "id": (v.get("added") or {}).get("id")})
        return f"{len(v['samples'])} samples stored"

    return py_trees.composites.Selector(name, memory=True, children=[
        Condition(f"skip {name}?", skip, namespace=ns,
                  reads=["plan", "in_hand", "outcomes", "rows"]),
        py_trees.composites.Sequence(f"{name} and its effect", memory=True, children=[
            py_trees.composites.Selector("behave", memory=True, children=[
                request(name, "force_control", "behavior", payload,
                        namespace=ns, reads=["plan", "rows"], result_key="act",
                        timeout_s=t.motion_s, cancel=("force_control", "cancel")),
                Compute("behaviour refused", refused, namespace=ns, writes=["act"])]),
            clear_view(ns, t),
            settle_and_perceive(ns, t, cfg.settle_s),
            Compute("effect", effect, namespace=ns, reads=["snap", "rows", "plan", "act"],
                    writes=["rows", "in_hand", "sample"]),
            py_trees.composites.Selector("store", memory=True, children=[
                Condition("nothing to store?", nothing, namespace=ns, reads=["sample"]),
                py_trees.composites.Sequence("store sample", memory=True, children=[
                    request("store effect", "affordance", "effect/add", add, namespace=ns,
                            reads=["sample"], result_key="added", timeout_s=t.query_s),
                    Compute("keep sample", keep, namespace=ns,
                            reads=["sample", "added", "samples"])])])])])


def cm(x: Any) -> str:
    return "-" if x is None else f"{100.0 * float(x):.1f}"


def metric_text(behavior: str, m: dict[str, Any]) -> str:
    """One behaviour's held-out metrics (RMSE is over test samples that stayed in view)."""
    acc = m.get("visibility_accuracy")
    return (f"{behavior}: position RMSE {cm(m.get('position_rmse_m'))} cm (mean-effect "
            f"baseline {cm(m.get('baseline_rmse_m'))}), visibility accuracy "
            f"{'-' if acc is None else f'{float(acc):.2f}'}, n_test {m.get('n_test')}")


def explored_row(snapshot: dict[str, Any]) -> Rows | None:
    """S0 of an episode from the robot's own look: the episode puts one object on the
    table, so the explored object is the largest one perception sees (where the
    experimenter put it is never used); None when it sees nothing."""
    objs = visible_objects(snapshot)
    if not objs:
        return None
    o = max(objs, key=lambda o: int(o.get("n_voxels", 0) or 0))
    return Rows([int(o["id"])], np.asarray([object_features(o)], dtype=np.float64))


def build_explore(ns: str, cfg: ExploreConfig) -> Node:
    t = cfg.timeouts

    def spawn(v: View) -> dict:
        p = v["plan"]
        return {"object": f"explore_{p['name']}", "shape": dict(p["shape"]),
                "xy": np.asarray(p["xy"], np.float64), "yaw_deg": float(p["yaw_deg"])}

    def see(v: View) -> str:
        """f0 is the row the check below found (perceived once per episode)."""
        return (f"{v['plan']['name']} seen at "
                f"{np.round(v['rows'].state[0, 1:4], 3).tolist()}")

    def unseen(v: View) -> str:
        """An object the robot does not see (hidden by the arm, at the view's edge) is not
        explored: the episode is skipped and said so, the others go on."""
        rows = explored_row(v["snap"])
        if rows is not None:
            v["rows"], v["in_hand"] = rows, False
            raise StepFailed("seen")
        p = v["plan"]
        v["outcomes"].append({"k": int(p["k"]), "i": 0, "skipped": "object not seen",
                              "xy": np.asarray(p["xy"], np.float64)})
        return f"perception does not see the {p['name']}: episode skipped"

    def take(v: View) -> str:
        k = int(v["episode"])
        v["plan"] = v["plans"][k]
        p = v["plan"]
        return (f"episode {k + 1} of {len(v['plans'])}: {p['name']}, "
                + " then ".join(a["behavior"] for a in p["acts"]))

    body: list[Node] = [
        Compute("episode plan", take, namespace=ns, reads=["plans", "episode"],
                writes=["plan"]),
        request("reset", "sim", "scene/reset", lambda v: {"seed": cfg.seed + int(v["episode"])},
                namespace=ns, reads=["episode"], timeout_s=t.query_s),
        request("spawn", "sim", "scene/spawn", spawn, namespace=ns, reads=["plan"],
                result_key="spawned", timeout_s=t.query_s),
        settle(ns, t, t.settle_s),
        perceive(ns, t, "snap", "perceive before"),
        py_trees.composites.Selector("seen?", memory=True, children=[
            Condition("object unseen? (skip the episode)", unseen, namespace=ns,
                      reads=["snap", "plan", "outcomes"], writes=["rows", "in_hand"]),
            py_trees.composites.Sequence("explore the object", memory=True, children=[
                Compute("f0", see, namespace=ns, reads=["plan", "rows"]),
                _act_nodes(ns, cfg, 0), _act_nodes(ns, cfg, 0, retry=True),
                *(_act_nodes(ns, cfg, i) for i in range(1, MAX_ACTS))])])]

    def index(v: View) -> None:
        v["indices"] = list(range(len(v["plans"])))

    def metrics(v: View) -> str:
        tr = v["trained"]
        return (f"effect model v{tr.get('version')} on {tr.get('n')} samples; "
                + "; ".join(metric_text(b, m) for b, m in (tr.get("metrics") or {}).items()))

    return py_trees.composites.Sequence("explore", memory=True, children=[
        ensure_calibrated(ns, t), camera_rate(ns, t, cfg.act_hz),
        Compute("episode indices", index, namespace=ns, reads=["plans"], writes=["indices"]),
        loop("behaviour exploration", ns, cfg.trials, body, items="indices", item="k",
             label="episode"),
        request("train the effect model", "affordance", "effect/train",
                {"holdout": cfg.holdout, "seed": cfg.seed}, namespace=ns,
                result_key="trained", timeout_s=t.train_s),
        Compute("held-out metrics", metrics, namespace=ns, reads=["trained"])])
