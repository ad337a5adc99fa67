"""Strict evaluation of an imitation run from ground truth alone (reports and scores only).

Nothing here feeds the robot's loop: the robot plans and checks its steps from perception;
this module reads what the sim says truly happened after each step (sim/gt/objects: the
object's true centre and whether any of it is in the camera's view) and the tutor's true
waypoints, and says whether the object followed the demonstration.

The rule, for imitation:

- the robot's steps are taken in order; each step's true state is judged as it was after
  that step, never as the best of later states;
- waypoint k is passed by the first step after the one that passed waypoint k-1 whose true
  state meets it: a visible waypoint when the object is in view and its centre within
  ``tol_m``, an out-of-view waypoint when the object is truly out of view. A step passes one
  waypoint at most, so a re-plan that reaches a waypoint again does not count it twice, and a
  waypoint reached before its predecessor does not count;
- a waypoint no step passes fails the run (the next waypoints are still looked for after the
  last step that passed one, for the report);
- the run must end in the goal state: the last step's state meets the last waypoint.

Emulation is judged on the goal state at the end only. A state whose view flag is unknown
meets no waypoint.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

TOL_M = 0.03  # a visible waypoint is met within 3 cm of its true centre
MODES = ("imitation", "emulation")
RULE = ("in order, each waypoint by the first later step whose true state meets it "
        "(visible: in view within tol; out of view: truly out of view), judged at that step; "
        "the last step ends in the goal state")


def _vec3(value: Any, where: str) -> np.ndarray:
    try:
        p = np.asarray(value, dtype=np.float64).reshape(3)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: expected 3 numbers") from exc
    return p


def waypoints_of(refs: Sequence[Mapping[str, Any]], where: str = "waypoints"
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(positions f64[n, 3], visible bool[n]) from [{position, visible}]; names a bad entry."""
    pos = np.zeros((len(refs), 3))
    vis = np.zeros(len(refs), dtype=bool)
    for k, r in enumerate(refs):
        if "position" not in r:
            raise ValueError(f"{where}[{k}].position: missing")
        pos[k] = _vec3(r["position"], f"{where}[{k}].position")
        if not np.isfinite(pos[k]).all():
            raise ValueError(f"{where}[{k}].position: must be finite")
        vis[k] = bool(r.get("visible", True))
    return pos, vis


def states_of(achieved: Sequence[Mapping[str, Any]], where: str = "achieved"
              ) -> tuple[np.ndarray, np.ndarray]:
    """(true centres f64[m, 3] (NaN: unknown), in_view i8[m]: 1 in, 0 out, -1 unknown)."""
    pos = np.full((len(achieved), 3), np.nan)
    view = np.full(len(achieved), -1, dtype=np.int8)
    for j, a in enumerate(achieved):
        if a.get("position") is not None:
            pos[j] = _vec3(a["position"], f"{where}[{j}].position")
        flag = a.get("in_view")
        if flag is not None:
            view[j] = 1 if bool(flag) else 0
    return pos, view


def meets(ref_pos: np.ndarray, ref_visible: np.ndarray, pos: np.ndarray, view: np.ndarray,
          tol_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(met bool[n, m], distance f64[n, m]) of every waypoint against every step's state."""
    d = np.linalg.norm(ref_pos[:, None, :] - pos[None, :, :], axis=2)  # NaN where unknown
    close = np.nan_to_num(d, nan=np.inf) <= tol_m
    met = np.where(ref_visible[:, None], close & (view[None, :] == 1),
                   view[None, :] == 0)
    return met, d


def _cm(x: float) -> float | None:
    return None if not np.isfinite(x) else round(100.0 * float(x), 2)


def follow(refs: Sequence[Mapping[str, Any]], achieved: Sequence[Mapping[str, Any]],
           tol_m: float = TOL_M) -> list[dict[str, Any]]:
    """Per waypoint: the step that passed it (None: none did), its distance there, and, for a
    visible waypoint no step passed, the closest any eligible step came (a diagnosis only)."""
    rp, rv = waypoints_of(refs)
    pos, view = states_of(achieved)
    met, d = meets(rp, rv, pos, view, tol_m)
    out: list[dict[str, Any]] = []
    start = 0  # the first step that may pass the next waypoint
    for k in range(len(rp)):
        hits = np.flatnonzero(met[k, start:])
        row: dict[str, Any] = {"waypoint": k, "visible": bool(rv[k]), "passed": bool(len(hits)),
                               "step": None, "distance_cm": None, "closest_cm": None}
        if len(hits):
            j = start + int(hits[0])
            row["step"] = j
            row["distance_cm"] = _cm(d[k, j]) if rv[k] else None
            start = j + 1
        elif rv[k] and start < len(pos):
            row["closest_cm"] = _cm(np.nanmin(np.append(d[k, start:], np.inf)))
        out.append(row)
    return out


def evaluate(refs: Sequence[Mapping[str, Any]], achieved: Sequence[Mapping[str, Any]],
             mode: str, tol_m: float = TOL_M, replans: int = 0) -> dict[str, Any]:
    """The strict verdict of one run: waypoints [{waypoint, visible, passed, step,
    distance_cm, closest_cm}], goal_reached (the last step ends at the last waypoint),
    success, n_steps, replans, and errors_cm (one per visible waypoint: the distance where
    it was passed, else the closest approach, else None)."""
    if mode not in MODES:
        raise ValueError(f"mode: must be one of {MODES}, not {mode!r}")
    if not 0.0 < tol_m <= 0.2:
        raise ValueError("tol_m: must be in (0, 0.2] m")
    rows = follow(refs, achieved, tol_m)
    goal_ok, goal_cm = False, None
    if refs and achieved:
        rp, rv = waypoints_of(refs[-1:])
        pos, view = states_of(achieved[-1:])
        met, d = meets(rp, rv, pos, view, tol_m)
        goal_ok = bool(met[0, 0])
        goal_cm = _cm(d[0, 0]) if rv[0] else None
    in_order = bool(rows) and all(r["passed"] for r in rows)
    success = goal_ok if mode == "emulation" else (in_order and goal_ok)
    errors = [r["distance_cm"] if r["passed"] else r["closest_cm"] for r in rows
              if r["visible"]]
    return {"success": bool(success), "mode": mode, "waypoints": rows,
            "passed_in_order": in_order, "goal_reached": goal_ok, "goal_distance_cm": goal_cm,
            "n_steps": len(achieved), "replans": int(replans), "errors_cm": errors,
            "tol_m": float(tol_m), "rule": "goal state at the end only" if mode == "emulation"
            else RULE}


def true_waypoints(tutor: Mapping[str, Any] | None) -> list[dict[str, Any]]:
    """The tutor's reply's waypoints (ground-truth centres at the end of every move)."""
    return [{"position": np.asarray(w["position"], dtype=np.float64),
             "visible": bool(w.get("visible", True)), "source": "tutor"}
            for w in (tutor or {}).get("waypoints", [])]
