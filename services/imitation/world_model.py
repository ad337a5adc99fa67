"""The robot's world model while it imitates: which perceived object is which state row.

Everything here comes from the robot's own senses: perception's objects (track ids, centres,
extents, voxels), the finger sensors' "in hand" and the joints' hand point from the last
behaviour's reply, the hand's current position. Nothing of the experimenter's (spawn
positions, the demo file) and nothing of the sim's ground truth enters: a run's rows are
what the robot saw during the demonstration and at its first look since.

Association at the first look (``associate``), the documented rule:

- anchors: row 0 is where the robot saw the demonstrated object (the one that moved) start,
  the observation's initial state; rows 1.. are where it saw every other object at the
  observation's start (``observed_scene``: the first ``OBSERVED_HEAD_S`` of the recording);
- cost: distance on the table plane (both looks are of objects at rest; a partly hidden top
  shifts a centre's height, not its footprint) from each anchor to each perceived centre;
- one object per row by the Hungarian assignment (least total distance), so two objects
  perceived in swapped order, or moved a little, still land in their own rows;
- a row whose object is farther than ``max_m`` (``ASSOCIATE_M``) fails with Impossible
  naming the row and how far the nearest perceived object was.

Step to step (``track``): perception's track id, else the nearest unclaimed visible object
within ``MATCH_M`` of the row's last position (Hungarian again), else not seen. A row the
hand holds is where the hand is; a row not seen whose last position lies in the hand's
shadow (the hand near the line of sight from the camera) is hidden, not gone; a row seen
shrunk beside the one acted on is partly hidden and keeps its state.

Reasons to re-plan (``why``, each with the row and a message): the sub-goal missed as
perceived or seen with the wrong visibility; an object lost from view; a released object
resting away from where the hand let it go (it rolled or was kicked); an object that was in
the hand and left it during a carry (it slipped).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from services.common.errors import BadRequest, Impossible
from services.contracts import state as E
from services.models.features import object_features

ASSOCIATE_M = 0.15  # first look against the observation: perception's noise plus a nudge
# a perceived object this near a row's last position can be that row's object: generous,
# because a released object drops from the hand's height (and perception, at a low camera
# rate, may give it a new track id); rows take the nearest objects first
MATCH_M = 0.45
#: an object the robot did not act on that now looks this much smaller in some dimension
#: (and no larger in any) is taken as partly hidden, not moved: measured on the stack, the
#: arm lifting a cube hid the top of a 10 cm obstacle beside it, whose perceived centre then
#: dropped 3 cm and the planner set out to "fix" it
OCCLUDED_SHRINK = 0.7
OCCLUDED_GROW_M = 0.01
HAND_SHADOW_M = 0.07  # half a palm's width and a margin: what the hand hides around its point
RELEASE_OFF_M = 0.04  # a released object resting farther than this from the hand rolled or fell
OBSERVED_HEAD_S = 1.0  # the observation's start: the initial pause is at least this long
TOL_M = E.TOL_M
#: steps per perceived sub-goal before its re-plans: one planned leg can be two behaviours
#: (a grasp, then a release); each re-plan of the sub-goal adds one step
STEPS_PER_SUBGOAL = 2


# --- rows ------------------------------------------------------------------------------------


@dataclass
class Rows:
    """Which perceived object is which state row, carried from one snapshot to the next."""

    ids: list[int | None]
    state: np.ndarray  # f64[m, D]


@dataclass(frozen=True)
class Budget:
    """How many steps and re-plans one attempt may spend, from the perceived sub-goals."""

    n_subgoals: int
    retries: int

    @property
    def steps_per_subgoal(self) -> int:
        return STEPS_PER_SUBGOAL + self.retries

    @property
    def max_steps(self) -> int:
        return self.n_subgoals * self.steps_per_subgoal

    @property
    def max_replans(self) -> int:
        return self.n_subgoals * (self.retries + 1)

    def to_dict(self) -> dict[str, Any]:
        return {"n_subgoals": self.n_subgoals, "retries": self.retries,
                "steps_per_subgoal": self.steps_per_subgoal, "max_steps": self.max_steps,
                "max_replans": self.max_replans,
                "rule": f"per perceived sub-goal {STEPS_PER_SUBGOAL} steps + retries "
                        "re-planned steps; at most retries + 1 re-plans each"}


def step_budget(n_subgoals: int, retries: int) -> Budget:
    """The budget of an attempt at ``n_subgoals`` perceived sub-goals (never the tutor's)."""
    if n_subgoals < 0 or retries < 0:
        raise BadRequest("must be >= 0", "retries" if retries < 0 else "subgoals")
    return Budget(int(n_subgoals), int(retries))


def visible_objects(objects: Sequence[Mapping[str, Any]]) -> list[dict]:
    return [dict(o) for o in objects if o.get("visible", True)
            and int(o.get("n_voxels", 1) or 0) > 0]


def assign(centres: np.ndarray, anchors: np.ndarray, max_m: float) -> list[int | None]:
    """One object per anchor (min total distance); None where the assigned one is too far."""
    if len(centres) == 0 or len(anchors) == 0:
        return [None] * len(anchors)
    d = np.linalg.norm(anchors[:, None, :] - centres[None, :, :], axis=2)
    rows, cols = linear_sum_assignment(d)
    out: list[int | None] = [None] * len(anchors)
    for r, c in zip(rows, cols, strict=True):
        if d[r, c] <= max_m:
            out[int(r)] = int(c)
    return out


def held_by(act: Mapping[str, Any] | None, row: int | None) -> dict[int, np.ndarray]:
    """{row: hand point} when the last behaviour's reply says the hand holds the object.

    in_hand_after comes from the robot's own finger sensors and hand_final from its joints:
    the camera, which looks from the robot's right, cannot see an object the palm holds from
    that side, but the robot still knows it has it and where.
    """
    if (row is not None and act and act.get("in_hand_after")
            and act.get("hand_final") is not None):
        return {int(row): np.asarray(act["hand_final"], dtype=np.float64).reshape(3)}
    return {}


def partly_hidden(before: np.ndarray, after: np.ndarray) -> bool:
    """Perceived extents (3,) before and after: shrunk, not reshaped (a toppled cylinder
    grows along its new long side)."""
    return bool(np.all(after <= before + OCCLUDED_GROW_M)
                and np.any(after < OCCLUDED_SHRINK * before))


def in_shadow(point: np.ndarray, hand: np.ndarray, viewpoint: np.ndarray,
              radius: float = HAND_SHADOW_M) -> bool:
    """Is ``point`` hidden by a hand at ``hand`` seen from ``viewpoint``: the hand within
    ``radius`` of the line of sight (the segment camera -> point) or of the point itself."""
    a, b, h = (np.asarray(x, dtype=np.float64).reshape(3) for x in (viewpoint, point, hand))
    ab = b - a
    s = float(np.clip(np.dot(h - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    return bool(np.linalg.norm(a + s * ab - h) <= radius)


# --- the first look --------------------------------------------------------------------------


def observed_scene(t: np.ndarray, tracks: Sequence[Mapping[str, Any]], moved_id: int,
                   head_s: float = OBSERVED_HEAD_S) -> list[dict]:
    """Where the robot saw each object at the observation's start: the median of its
    visible frames in the first ``head_s`` (at least 3 frames); objects seen in fewer than
    half of those frames (a flicker, a hand entering) are not part of the scene."""
    t = np.asarray(t, dtype=np.float64)
    if not len(t):
        return []
    head = max(int(np.searchsorted(t, t[0] + head_s, side="right")), min(3, len(t)))
    out = []
    for tr in tracks:
        vis = np.asarray(tr["visible"], dtype=bool)[:head]
        if vis.sum() * 2 < head:
            continue
        pos = np.asarray(tr["position"], dtype=np.float64)[:head][vis]
        ext = np.asarray(tr["extent"], dtype=np.float64)[:head][vis]
        out.append({"object_id": int(tr["object_id"]), "position": np.median(pos, axis=0),
                    "extent": np.median(ext, axis=0),
                    "moved": int(tr["object_id"]) == int(moved_id)})
    return out


def associate(objects: Sequence[Mapping[str, Any]], moved_start: np.ndarray,
              others_start: np.ndarray | None = None, max_m: float = ASSOCIATE_M
              ) -> tuple[Rows, list[dict]]:
    """S0 rows from the first look, by the module's association rule: row 0 the object the
    demonstration moved, then the other objects the observation saw at its start."""
    anchors = np.vstack([np.asarray(moved_start, np.float64).reshape(1, 3),
                         np.asarray(others_start if others_start is not None else
                                    np.zeros((0, 3)), np.float64).reshape(-1, 3)])
    objs = visible_objects(objects)
    if not objs:
        raise Impossible("perception sees no object at the first look", "objects")
    centres = np.array([np.asarray(o["center"], np.float64).reshape(3) for o in objs])
    d = np.linalg.norm(anchors[:, None, :2] - centres[None, :, :2], axis=2)
    pick = dict(zip(*(a.tolist() for a in linear_sum_assignment(d)), strict=True))
    ids: list[int | None] = []
    state, report = [], []
    for r in range(len(anchors)):
        k = pick.get(r)
        if k is None or d[r, k] > max_m:
            who = ("the demonstrated object" if r == 0 else f"scene object {r} (seen at the"
                   " observation's start)")
            near = float(d[r].min())
            taken = "" if k is None else f"; the one it would take is {d[r, k]:.3f} m away"
            raise Impossible(
                f"{who}: no perceived object within {max_m:g} m of where the robot saw it "
                f"at {np.round(anchors[r], 3).tolist()} (nearest {near:.3f} m{taken})",
                "moved_start" if r == 0 else f"others_start[{r - 1}]")
        o = objs[k]
        ids.append(int(o["id"]))
        state.append(object_features(o))
        report.append({"row": r, "object_id": int(o["id"]), "distance_m": float(d[r, k]),
                       "anchor": anchors[r].copy(),
                       "source": "demonstrated object's start" if r == 0
                       else "seen at the observation's start"})
    return Rows(ids, np.asarray(state, dtype=np.float64)), report


# --- step to step ----------------------------------------------------------------------------


def track(objects: Sequence[Mapping[str, Any]], prev: Rows,
          held: Mapping[int, np.ndarray] | None = None, acted: int | None = None,
          hand: np.ndarray | None = None, viewpoint: np.ndarray | None = None
          ) -> tuple[Rows, list[dict]]:
    """The rows after a look, and notes of what was reasoned (hidden, partly hidden, lost).

    By perception's track id, else the nearest unclaimed object to the last position, else
    unseen. An object in the hand (``held``: row -> hand point) is where the hand is, seen or
    not: visible 1, held 1, the rest from its last sighting. An unseen object whose last
    position lies in the hand's shadow (``hand`` and the camera's ``viewpoint`` given) keeps
    its state: hidden, not gone. An object other than ``acted`` seen shrunk keeps its state:
    the arm hides part of it, it did not move.
    """
    held = dict(held or {})
    objs = visible_objects(objects)
    by_id = {int(o["id"]): o for o in objs}
    chosen: list[dict | None] = [by_id.get(i) if i is not None else None for i in prev.ids]
    claimed = {id(o) for o in chosen if o is not None}
    free = [o for o in objs if id(o) not in claimed]
    lost = [r for r, o in enumerate(chosen) if o is None]
    if free and lost:
        centres = np.array([np.asarray(o["center"], dtype=np.float64) for o in free])
        anchors = prev.state[lost][:, E.POS]
        for r, k in zip(lost, assign(centres, anchors, MATCH_M), strict=True):
            if k is not None:
                chosen[r] = free[k]
    ids: list[int | None] = []
    state, notes = [], []
    for r, o in enumerate(chosen):
        was_seen = bool(prev.state[r, E.VIS] >= 0.5)
        last = np.asarray(prev.state[r, E.POS], np.float64)
        if r in held:
            # shape cues and extent from this look if seen, else from the last sighting
            f = np.array(prev.state[r] if o is None else object_features(o), np.float64)
            f[E.VIS], f[E.POS], f[E.HELD] = 1.0, held[r], 1.0
            ids.append(prev.ids[r] if o is None else int(o["id"]))
        elif o is None:
            ids.append(prev.ids[r])
            if (was_seen and hand is not None and viewpoint is not None
                    and in_shadow(last, hand, viewpoint)):
                f = np.array(prev.state[r], np.float64)
                f[E.HELD] = 0.0
                notes.append({"row": r, "kind": "hidden",
                              "message": f"object {r} is in the hand's shadow: kept where "
                                         f"last seen {np.round(last, 3).tolist()}"})
            else:
                f = E.invisible_features(prev.state[r])
                if was_seen:
                    notes.append({"row": r, "kind": "lost", "position": last,
                                  "message": f"object {r} lost from view (last seen at "
                                             f"{np.round(last, 3).tolist()})"})
        else:
            ids.append(int(o["id"]))
            f = object_features(o)
            if (acted is not None and r != acted and was_seen
                    and partly_hidden(prev.state[r, E.EXT], f[E.EXT])):
                f = np.array(prev.state[r], np.float64)
                notes.append({"row": r, "kind": "partly_hidden",
                              "message": f"object {r} looks shrunk beside the acted one: "
                                         "partly hidden, kept"})
        state.append(f)
    return Rows(ids, np.asarray(state, dtype=np.float64).reshape(-1, E.D)), notes


def next_rows(snapshot: Mapping[str, Any], prev: Rows,
              held: Mapping[int, np.ndarray] | None = None, acted: int | None = None) -> Rows:
    """``track`` on a perception/snapshot, for callers that need only the rows."""
    return track(snapshot.get("objects", []), prev, held, acted)[0]


def as_goal(s0: np.ndarray, sg: Mapping[str, Any], row: int = 0) -> np.ndarray:
    """A sub-goal {position, visible, object?} as a state: S0 with that object moved."""
    return np.asarray(E.goal_state(s0, int(sg.get("object", row)),
                                   np.asarray(sg["position"], dtype=np.float64),
                                   bool(sg.get("visible", True))), dtype=np.float64)


def reached(state: np.ndarray, goal: np.ndarray, tol_m: float = TOL_M
            ) -> tuple[bool, float, np.ndarray]:
    """(every object at its goal?, the worst error in metres, per-object errors)."""
    errs = np.asarray(E.state_distance(state, goal), dtype=np.float64).reshape(-1)
    worst = float(errs.max()) if errs.size else 0.0
    return bool(np.all(errs <= tol_m)), worst, errs


# --- the world: rows, goals, budget ----------------------------------------------------------


@dataclass
class World:
    """One imitation run's model: S0, the rows now, the perceived sub-goals as states."""

    rows: Rows
    association: list[dict]
    subgoals: list[dict]
    candidates: list[dict] = field(default_factory=list)
    moved_row: int = 0
    updates: int = 0

    def __post_init__(self) -> None:
        self.s0 = np.array(self.rows.state, dtype=np.float64)

    @classmethod
    def reset(cls, objects: Sequence[Mapping[str, Any]], moved_start: np.ndarray,
              subgoals: Sequence[Mapping[str, Any]], others_start: np.ndarray | None = None,
              candidates: Sequence[Mapping[str, Any]] | None = None,
              max_m: float = ASSOCIATE_M) -> World:
        if not subgoals:
            raise Impossible("the observation found no sub-goal or goal state", "subgoals")
        rows, report = associate(objects, moved_start, others_start, max_m)
        return cls(rows, report, [dict(s) for s in subgoals],
                   [dict(c) for c in candidates or []])

    def goals(self, retries: int) -> dict[str, Any]:
        """Goal states from S0 (one per perceived sub-goal), candidates, budgets per mode."""
        return {"goals": [as_goal(self.s0, sg, self.moved_row) for sg in self.subgoals],
                "candidates": [as_goal(self.s0, c, self.moved_row) for c in self.candidates],
                "s0": self.s0.copy(), "moved_row": self.moved_row,
                "budget": {"imitation": step_budget(len(self.subgoals), retries).to_dict(),
                           "emulation": step_budget(1, retries).to_dict()}}

    def update(self, objects: Sequence[Mapping[str, Any]],
               act: Mapping[str, Any] | None = None, acted: int | None = None,
               goal: np.ndarray | None = None, tol_m: float = TOL_M,
               hand: np.ndarray | None = None, viewpoint: np.ndarray | None = None
               ) -> dict[str, Any]:
        """One look after ``act`` on row ``acted``: the new rows, what was reasoned, and,
        given the goal state, whether it is reached and why not. Nothing is kept unless the
        whole look is usable."""
        m = len(self.rows.ids)
        if acted is not None and not 0 <= acted < m:
            raise BadRequest(f"row {acted} not in 0..{m - 1}", "acted")
        if goal is not None:
            goal = np.asarray(goal, dtype=np.float64)
            if goal.shape != (m, E.D):
                raise BadRequest(f"shape {goal.shape} does not match ({m}, {E.D})", "goal")
        held = held_by(act, acted)
        rows, notes = track(objects, self.rows, held, acted, hand, viewpoint)
        out: dict[str, Any] = {"ids": list(rows.ids), "state": rows.state,
                               "held": sorted(held), "notes": notes}
        why = [n for n in notes if n["kind"] == "lost"]
        if (act and acted is not None and act.get("behavior") == "grasp"
                and self.rows.state[acted, E.HELD] >= 0.5 and acted not in held):
            # it was in the hand before this carry and the fingers now feel nothing: it
            # slipped out (a release or a push from the hand opens it on purpose)
            seen = rows.state[acted, E.VIS] >= 0.5
            where = (f"now seen at {np.round(rows.state[acted, E.POS], 3).tolist()}" if seen
                     else "not seen since")
            why.append({"row": acted, "kind": "dropped",
                        "message": f"object {acted} left the hand during the "
                                   f"{act.get('behavior')} ({where})"})
        if (act and acted is not None and act.get("behavior") == "release"
                and acted not in held and act.get("hand_final") is not None
                and rows.state[acted, E.VIS] >= 0.5):
            off = float(np.linalg.norm(rows.state[acted, 1:3]
                                       - np.asarray(act["hand_final"], np.float64)[:2]))
            if off > RELEASE_OFF_M:
                why.append({"row": acted, "kind": "not_where_released", "distance_m": off,
                            "message": f"object {acted} rests {off * 100:.1f} cm from where "
                                       "the hand released it"})
        if goal is not None:
            ok, worst, errs = reached(rows.state, goal, tol_m)
            out.update(reached=ok, error_m=worst, errors_m=errs)
            if not ok:
                r = int(np.argmax(errs))
                vis_wrong = bool((rows.state[r, E.VIS] >= 0.5) != (goal[r, E.VIS] >= 0.5))
                msg = (f"object {r} {'visible' if rows.state[r, E.VIS] >= 0.5 else 'unseen'}"
                       f" where the sub-goal wants it {'seen' if goal[r, E.VIS] >= 0.5 else 'gone'}"
                       if vis_wrong else
                       f"sub-goal missed by {worst * 100:.1f} cm as perceived (object {r})")
                why.insert(0, {"row": r, "kind": "visibility" if vis_wrong else "missed",
                               "distance_m": worst, "message": msg})
        out["why"] = why
        self.rows = rows
        self.updates += 1
        return out

    def summary(self) -> dict[str, Any]:
        return {"rows": len(self.rows.ids), "ids": list(self.rows.ids),
                "subgoals": len(self.subgoals), "updates": self.updates,
                "association": [{k: v for k, v in a.items() if k != "anchor"}
                                for a in self.association]}
