"""Seeded random demonstrations: the held-out tasks imitation is evaluated on.

A fixed demo file measures one task; a figure over seeds needs a task per seed that no
stage has tuned against. ``random_demo(seed)`` draws one: an object of one of four kinds
(ball, cube, upright or lying cylinder) at sizes and masses around and beyond the explored
ones (orchestrator/stages/explore.py: a 3.5 cm ball, a 5 cm cube, a 3 x 10 cm cylinder,
50-100 g), a start anywhere in the reachable table area, 2-4 sub-goals (the waypoint ends;
the last one's pause is the goal's) and, in some, a last segment that carries the object
out of the camera's view (as fig8's). The same seed gives the same demo, with or without
the sub-goal pauses: the continuous presentation follows the very same path.

Pure data, like services/contracts/demo.py (no pybullet, no bus). Product code reaches it
by name (``random:SEED`` through the demo loader: the CLI's imitation-eval, the benchmarks),
so it lives here rather than beside the tests. Objects start anywhere in
services/contracts/scene.REACH_POLYGON, whose limits tests/unit/test_random_demos.py checks
again with the robot's kinematic model and the sim's camera.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.common.errors import BadRequest
from services.contracts import demo as demo_format
from services.contracts.scene import OBJECT_SPOT, REACH_POLYGON, reachable

KINDS = ("ball", "cube", "upright_cylinder", "lying_cylinder")
#: per kind: the size draws (m). The explored objects sit inside or at the edge of these.
SIZE_DRAWS: dict[str, dict[str, tuple[float, float]]] = {
    "ball": {"radius": (0.025, 0.045)},
    "cube": {"side": (0.035, 0.07)},
    "upright_cylinder": {"radius": (0.02, 0.04), "length": (0.07, 0.15)},
    "lying_cylinder": {"radius": (0.02, 0.035), "length": (0.07, 0.14)},
}
MASS_KG = (0.03, 0.30)  # explored: 0.05-0.1 kg
FRICTION = (0.6, 1.0)  # a ball is always rubber-like (1.0): a wooden one rolls away
N_SUBGOALS = (2, 4)
OUT_OF_VIEW_P = 0.3  # share of demos whose last segment leaves the view
LIFT_M = (0.10, 0.20)  # object bottom above the table when lifted (centre <= 0.30 m)
MOVE_M = (0.08, 0.22)  # across the table between sub-goals (long enough to read as one)
LIFT_SIDE_M = (0.0, 0.04)  # a lift from the table goes up, drifting a little
SPEED_MPS = (0.12, 0.20)  # average speed of a move (human-like, unhurried)
SUBGOAL_PAUSE_S = (0.8, 1.2)
END_PAUSE_S = (2.0, 2.6)  # initial and final pauses: longer than the sub-goal ones
OUT_MOVE_Y = -0.40  # out of view: towards the near (right) table edge, as fig8 removes it
SLIDE_P = 0.25  # share of first moves that slide the object over the table (a push)
TRIES = 200


def random_object(rng: np.random.Generator, kind: str) -> dict[str, Any]:
    """A demo object spec of the kind, sizes rounded to the millimetre."""
    d = {k: round(float(rng.uniform(*r)), 3) for k, r in SIZE_DRAWS[kind].items()}
    mass = round(float(rng.uniform(*MASS_KG)), 3)
    friction = round(float(rng.uniform(*FRICTION)), 2)
    if kind == "ball":
        return {"shape": "sphere", "size": [d["radius"]], "mass": mass, "friction": 1.0}
    if kind == "cube":
        return {"shape": "box", "size": [d["side"]] * 3, "mass": mass, "friction": friction}
    return {"shape": "cylinder", "size": [d["radius"], d["length"]], "mass": mass,
            "friction": friction, "lying": kind == "lying_cylinder"}


def _height(obj: dict[str, Any]) -> float:
    """Resting height of the object's centre (as services/contracts/demo.rest_height)."""
    s = obj["size"]
    if obj["shape"] == "sphere":
        return float(s[0])
    if obj["shape"] == "cylinder":
        return float(s[0] if obj.get("lying") else s[1] / 2)
    return float(s[2] / 2)


def _target(rng: np.random.Generator, p: np.ndarray, z: float,
            horiz_m: tuple[float, float]) -> np.ndarray | None:
    """A reachable centre at height z, horiz_m across from p (None if none found)."""
    dirs = rng.uniform(0.0, 2 * np.pi, TRIES)
    horiz = rng.uniform(*horiz_m, TRIES)
    cand = np.round(p[:2] + horiz[:, None] * np.c_[np.cos(dirs), np.sin(dirs)], 3)
    ok = reachable(cand)
    if not ok.any():
        return None
    return np.r_[cand[int(np.argmax(ok))], float(z)]


def _path(rng: np.random.Generator, start: np.ndarray, h: float, n: int, out: bool
          ) -> list[np.ndarray]:
    """n sub-goal centres from start (each reachable; the last off the view when out)."""
    p, pts = start, []
    lifted = False
    for i in range(n):
        last = i == n - 1
        if last and out:
            q = p + np.round([rng.uniform(0.0, 0.04), OUT_MOVE_Y, rng.uniform(0.0, 0.1)], 3)
            pts.append(q)
            break
        if not lifted:  # from the table: lift it, or slide it over the table first
            z = h if (i == 0 and rng.random() < SLIDE_P) else h + rng.uniform(*LIFT_M)
        elif last:  # put it down at the goal, or hold it up there
            z = h if rng.random() < 0.6 else h + rng.uniform(*LIFT_M)
        elif rng.random() < 0.25:  # a put-down in the middle: the next move lifts again
            z = h
        else:
            z = h + rng.uniform(*LIFT_M)
        lift = not lifted and z > h
        q = _target(rng, p, z, LIFT_SIDE_M if lift else MOVE_M)
        if q is None:  # nothing reachable that far: straight up or down instead
            q = np.r_[p[:2], h + LIFT_M[1] if p[2] - h < 0.05 else h]
        pts.append(q)
        lifted = q[2] - h > 1e-6
        p = q
    return pts


def random_demo_raw(seed: int, pauses: bool = True, *, kinds: tuple[str, ...] = KINDS,
                    n_subgoals: tuple[int, int] = N_SUBGOALS,
                    out_of_view_p: float = OUT_OF_VIEW_P) -> dict[str, Any]:
    """The demo map of ``seed`` (not yet validated: ``random_demo`` does).

    Every random number is drawn in the same order with or without ``pauses``, so the
    continuous presentation is the same path with only the sub-goal pauses taken out
    (the initial and final pauses stay: they mark the initial and goal states).
    """
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        raise ValueError(f"kinds: {bad or 'none'}: choose from {list(KINDS)}")
    lo, hi = (int(v) for v in n_subgoals)
    if not 1 <= lo <= hi <= 20:
        raise ValueError(f"n_subgoals: want 1 <= low <= high <= 20, got {n_subgoals}")
    rng = np.random.default_rng([int(seed), 0x5CAF])
    kind = kinds[int(rng.integers(len(kinds)))]
    obj = random_object(rng, kind)
    h = _height(obj)
    x0, y0, x1, y1 = (*REACH_POLYGON.min(axis=0), *REACH_POLYGON.max(axis=0))
    cand = np.round(rng.uniform((x0, y0), (x1, y1), size=(TRIES, 2)), 3)
    xy = cand[int(np.argmax(reachable(cand)))]
    n = int(rng.integers(lo, hi + 1))
    out = bool(rng.random() < out_of_view_p) and n >= 2
    pts = _path(rng, np.r_[xy, h], h, n, out)
    speeds = rng.uniform(*SPEED_MPS, size=n)
    sub = np.round(rng.uniform(*SUBGOAL_PAUSE_S, size=n), 1)
    ends = np.round(rng.uniform(*END_PAUSE_S, size=2), 1)
    moves = np.round(np.diff(np.vstack([np.r_[xy, h], *pts]), axis=0), 3)
    wps = []
    for i, m in enumerate(moves):
        dur = float(np.clip(round(float(np.linalg.norm(m)) / speeds[i], 1), 0.8, 3.0))
        wp: dict[str, Any] = {"move": m.tolist(), "duration": dur,
                              "pause": float(sub[i]) if (pauses and i < n - 1) else 0.0}
        if out and i == n - 1:
            wp["out_of_view"] = True
        wps.append(wp)
    label = "" if pauses else ":continuous"
    ov = ", the last out of view" if out else ""
    return {"name": f"random:{int(seed)}{label}", "object": obj,
            "start": np.round(xy - np.asarray(OBJECT_SPOT), 3).tolist(),
            "initial_pause": float(ends[0]), "waypoints": wps, "final_pause": float(ends[1]),
            "description": f"seeded random demonstration {int(seed)} "
                           f"({'pauses' if pauses else 'continuous'}): {kind.replace('_', ' ')}"
                           f", {n} sub-goals{ov}"}


def parse_name(text: str) -> tuple[int, bool] | None:
    """``random:N`` -> (N, True); ``random:N:continuous`` -> (N, False); else None.

    ValueError names what is wrong in a name that starts with ``random:``."""
    if not text.startswith("random:"):
        return None
    parts = text.split(":")[1:]
    if not 1 <= len(parts) <= 2 or (len(parts) == 2 and parts[1] not in ("pauses",
                                                                        "continuous")):
        raise ValueError(f"{text!r}: want random:SEED or random:SEED:continuous")
    try:
        seed = int(parts[0])
    except ValueError:
        raise ValueError(f"{text!r}: the seed {parts[0]!r} is not an integer") from None
    if not 0 <= seed < 2**32:
        raise ValueError(f"{text!r}: the seed must be in [0, 2**32)")
    return seed, len(parts) == 1 or parts[1] == "pauses"


def random_demo(seed: int, pauses: bool = True, **options: Any) -> dict:
    """The seeded random demonstration, validated as a demo file would be.

    Also loadable by name: ``random:SEED`` (with pauses), ``random:SEED:continuous``.
    ``options`` (kinds, n_subgoals, out_of_view_p) narrow the draw, e.g. for a test.
    """
    try:
        raw = random_demo_raw(int(seed), bool(pauses), **options)
    except ValueError as exc:
        raise BadRequest(str(exc), "demo") from exc
    return demo_format.validate_demo(raw)


def load_demo(name_or_path: Any) -> dict:
    """Any demo name the project accepts: ``random:SEED[:continuous]`` drawn here, anything
    else as services.contracts.demo.load_demo reads it (bundled name, JSON file, map)."""
    text = name_or_path if isinstance(name_or_path, str) else None
    if text is not None and text.startswith("random:"):
        try:
            seed, pauses = parse_name(text) or (0, True)
        except ValueError as exc:
            raise BadRequest(str(exc), "demo") from exc
        return random_demo(seed, pauses)
    return demo_format.load_demo(name_or_path)
