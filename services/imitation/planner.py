"""Goal emulation and imitation by forward chaining over predicted effects (paper 3.2-3.4).

A node holds a state S (f64[m, D]); an edge is one behaviour on one visible object, its
next state S + [0.., delta f, ..0] (Eq. 5) with delta f from the effect model (Eq. 4). The
edge's parameters rho_f are found by the iterative search of Eq. 6: seeded uniform samples
in the explored rho_f box plus the "move by the wanted displacement" guess, then a few rounds
of Gaussian refinement around the best ones (cross-entropy style, shrinking spread); every
round is one vectorised ``predict`` call for all its candidates. When the model scores
visibility (EffectModel.predict_outcome), its doubt is added to the cost, so the
search prefers parameters whose outcome is sure (a push well past the learned roll-off
boundary); so is its doubt whether the hand will hold the object (a grasp of a shape that
slipped half the time costs more than a sure one).
The tree is searched breadth first with a beam, up to ``max_depth`` behaviours
per sub-goal, and stops at the first depth where some branch reaches the goal (every object
within tol_m and visible as the goal says). Emulation plans S0 -> S*; imitation chains
through the sub-goals (Eq. 7), each leg starting from the state the previous leg is
predicted to reach.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from services.common.errors import BadRequest
from services.contracts.state import POS, TOL_M, VIS, check_state, state_distance

MODES = ("imitation", "emulation")


class Predictor(Protocol):
    """What the planner needs of an effect model (EffectModel, or a hand-made one)."""

    @property
    def behaviors(self) -> list[str]: ...

    def predict(self, f0: np.ndarray, behavior: str, rho_f: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class PlannerParams:
    n_samples: int = 160
    n_elite: int = 8
    per_elite: int = 12
    n_rounds: int = 3
    max_depth: int = 3
    beam: int = 3
    tol_m: float = TOL_M
    step_cost: float = 0.005  # per behaviour: the shorter of two plans that both reach
    rho_cost: float = 0.01  # per metre of rho_f: the gentler of two equal motions
    # weight (m) of the model's visibility doubt: a push that surely rolls the ball off
    # beats one at the edge of the learned boundary
    visibility_margin: float = 0.1
    # weight (m) of the model's doubt whether the hand will hold the object afterwards
    hold_margin: float = 0.05
    rho_lo: tuple[float, float, float] = (-0.25, -0.30, -0.05)
    rho_hi: tuple[float, float, float] = (0.25, 0.30, 0.40)
    seed: int = 0


@dataclass
class Step:
    behavior: str
    object: int
    rho_f: np.ndarray
    predicted: np.ndarray  # state after the step
    goal_index: int
    cost: float  # the goal error of the predicted state (m)

    def to_dict(self) -> dict:
        r = self.rho_f
        return {"behavior": self.behavior, "object": int(self.object),
                "rho_f": np.asarray(r, dtype=np.float64),
                "params_cm": [round(100 * float(r[1]), 1), round(100 * float(r[2]), 1),
                              round(100 * float(r[0]), 1)],
                "predicted": np.asarray(self.predicted, dtype=np.float64),
                "goal_index": int(self.goal_index), "cost": float(self.cost)}


@dataclass
class Leg:
    steps: list[Step] = field(default_factory=list)
    state: np.ndarray | None = None
    error: float = 0.0
    reached: bool = False


def _bounds(model: Predictor, behavior: str, p: PlannerParams, f0: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.array(p.rho_lo, dtype=float), np.array(p.rho_hi, dtype=float)
    get = getattr(model, "rho_bounds", None)
    if get is not None:  # search where the behaviour was explored (no wild extrapolation)
        blo, bhi = get(behavior, f0)  # the box of the object's context (table / hand)
        lo, hi = np.asarray(blo, dtype=float), np.asarray(bhi, dtype=float)
    return lo, np.maximum(hi, lo + 1e-6)


def _norm_bounds(model: Predictor, behavior: str, f0: np.ndarray) -> tuple[float, float]:
    get = getattr(model, "rho_norm_bounds", None)
    if get is None:
        return 0.0, float("inf")
    lo, hi = get(behavior, f0)
    return float(lo), float(hi)


def _within_travel(rho: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Scale each rho_f (in place) so the hand travels as far as some explored sample did,
    no shorter and no longer: outside that the model's outcome is a guess."""
    n = np.linalg.norm(rho, axis=1)
    want = np.clip(n, lo, hi)
    scale = np.where(n > 1e-9, want / np.maximum(n, 1e-9), 1.0)
    rho *= scale[:, None]
    return rho


def search_rho(model: Predictor, state: np.ndarray, obj: int, behavior: str, goal: np.ndarray,
               p: PlannerParams, rng: np.random.Generator
               ) -> tuple[np.ndarray, np.ndarray, float]:
    """Eq. 6 for one (behaviour, object) edge: (rho_f, next state, goal error)."""
    f0 = state[obj]
    lo, hi = _bounds(model, behavior, p, f0)
    others = np.delete(np.arange(len(state)), obj)
    fixed = float(state_distance(state[others], goal[others]).sum()) if len(others) else 0.0
    g = goal[obj]

    outcome = getattr(model, "predict_outcome", None)

    def score(rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pv = ph = None
        if outcome is not None:
            delta, pv, ph = outcome(f0, behavior, rho)
        else:
            delta = model.predict(f0, behavior, rho)
        f1 = f0 + np.asarray(delta, dtype=np.float64)
        f1[:, VIS] = (f1[:, VIS] >= 0.5).astype(np.float64)
        err = state_distance(f1[:, None, :], g[None, :])[:, 0] + fixed
        if pv is not None:  # prefer parameters whose visibility outcome is surest
            err = err + p.visibility_margin * (1.0 - pv if g[VIS] >= 0.5 else pv)
        if ph is not None:  # prefer parameters whose holding outcome is surest
            err = err + p.hold_margin * (1.0 - np.abs(2.0 * ph - 1.0))
        return err, f1

    nlo, nhi = _norm_bounds(model, behavior, f0)
    wanted = np.clip(g[POS] - f0[POS], lo, hi)
    cand = _within_travel(np.vstack([wanted, rng.uniform(lo, hi, (p.n_samples, 3))]), nlo,
                          nhi)
    err, f1 = score(cand)
    total = err + p.rho_cost * np.linalg.norm(cand, axis=1)
    sigma = 0.15 * (hi - lo)
    for _ in range(p.n_rounds):
        elite = cand[np.argsort(total)[:p.n_elite]]
        new = _within_travel(np.clip(np.repeat(elite, p.per_elite, axis=0)
                                     + rng.normal(0.0, 1.0, (len(elite) * p.per_elite, 3))
                                     * sigma, lo, hi), nlo, nhi)
        e2, f2 = score(new)
        cand = np.vstack([cand, new])
        err = np.concatenate([err, e2])
        f1 = np.vstack([f1, f2])
        total = np.concatenate([total, e2 + p.rho_cost * np.linalg.norm(new, axis=1)])
        sigma = sigma * 0.5
    k = int(np.argmin(total))
    nxt = state.copy()
    nxt[obj] = f1[k]
    return cand[k].copy(), nxt, float(err[k])


def plan_leg(model: Predictor, state: np.ndarray, goal: np.ndarray, goal_index: int,
             p: PlannerParams, rng: np.random.Generator) -> Leg:
    """Forward chaining S -> goal: beam search over (behaviour, object) edges, depth-limited."""
    err0 = float(state_distance(state, goal).sum())
    if np.all(state_distance(state, goal) <= p.tol_m):
        return Leg([], state.copy(), err0, True)
    frontier: list[tuple[np.ndarray, list[Step]]] = [(state, [])]
    best = Leg([], state.copy(), err0, False)
    best_total = err0
    behaviors = list(model.behaviors)
    knows = getattr(model, "knows", None)  # explored from this object's context?
    for _depth in range(p.max_depth):
        children: list[tuple[float, np.ndarray, list[Step], float, bool]] = []
        for s, steps in frontier:
            for obj in np.flatnonzero(s[:, VIS] >= 0.5).tolist():  # it can act only on what it sees
                for b in behaviors:
                    if knows is not None and not knows(b, s[obj]):
                        continue  # never tried from such a state: no prediction to trust
                    rho, nxt, err = search_rho(model, s, obj, b, goal, p, rng)
                    done = bool(np.all(state_distance(nxt, goal) <= p.tol_m))
                    chain = steps + [Step(b, obj, rho, nxt, goal_index, err)]
                    children.append((err + p.step_cost * len(chain), nxt, chain, err, done))
        if not children:
            break
        children.sort(key=lambda c: c[0])
        hits = [c for c in children if c[4]]
        if hits:
            total, nxt, chain, err, _ = hits[0]
            return Leg(chain, nxt, err, True)
        if children[0][0] < best_total:
            best_total, nxt, chain, err = children[0][0], children[0][1], children[0][2], \
                children[0][3]
            best = Leg(chain, nxt, err, False)
        frontier = [(c[1], c[2]) for c in children[:p.beam]]
    return best


def _chain(model: Predictor, s0: np.ndarray, goals: list[np.ndarray], indices: list[int],
           p: PlannerParams, rng: np.random.Generator) -> tuple[list[Step], bool, float]:
    s = s0
    steps: list[Step] = []
    ok = True
    cost = 0.0
    for g, gi in zip(goals, indices, strict=True):
        leg = plan_leg(model, s, g, gi, p, rng)
        steps += leg.steps
        ok = ok and leg.reached
        cost += leg.error
        s = leg.state if leg.state is not None else s
    return steps, ok, cost + p.step_cost * len(steps)


def plan(model: Predictor, state: np.ndarray, goals: list[np.ndarray], mode: str = "imitation",
         candidates: list[np.ndarray] | None = None, params: PlannerParams | None = None
         ) -> dict:
    """{plan: [step dicts], plan_time_s, feasible, cost, fallback?}.

    candidates (imitation only): intermediate states when no sub-goal pause was seen; each
    replaces the sub-goals and the one with the lowest predicted plan cost is kept.
    """
    t0 = time.perf_counter()
    p = params or PlannerParams()
    if mode not in MODES:
        raise BadRequest(f"must be one of {list(MODES)}, got {mode!r}", "mode")
    s0 = check_state(state, "state")
    if not goals:
        raise BadRequest("need at least the goal state", "goals")
    gs = [check_state(g, f"goals[{i}]") for i, g in enumerate(goals)]
    for i, g in enumerate(gs):
        if g.shape != s0.shape:
            raise BadRequest(f"shape {g.shape} != state {s0.shape}", f"goals[{i}]")
    cs = [check_state(c, f"candidates[{i}]") for i, c in enumerate(candidates or [])]
    for i, c in enumerate(cs):
        if c.shape != s0.shape:
            raise BadRequest(f"shape {c.shape} != state {s0.shape}", f"candidates[{i}]")
    if not list(model.behaviors):
        raise BadRequest("the effect model knows no behaviour", "model")
    rng = np.random.default_rng(p.seed)
    fallback = None
    if mode == "emulation":
        steps, ok, cost = _chain(model, s0, [gs[-1]], [len(gs) - 1], p, rng)
    elif cs:
        results = [_chain(model, s0, [c, gs[-1]], [0, 1], p, rng) for c in cs]
        costs = [r[2] + (0.0 if r[1] else 1.0) for r in results]
        k = int(np.argmin(costs))
        steps, ok, cost = results[k]
        fallback = {"index": k, "costs": [float(c) for c in costs],
                    "reason": f"no sub-goal pause: of {len(cs)} intermediate states, {k} has"
                              f" the lowest predicted plan cost ({costs[k]:.3f}"
                              f"{'' if ok else ', not reachable'})"}
    else:
        steps, ok, cost = _chain(model, s0, gs, list(range(len(gs))), p, rng)
    out = {"plan": [s.to_dict() for s in steps], "feasible": bool(ok), "cost": float(cost),
           "mode": mode, "plan_time_s": time.perf_counter() - t0}
    if fallback is not None:
        out["fallback"] = fallback
    return out
