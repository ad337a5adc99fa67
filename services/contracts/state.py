"""The state vocabulary: what one object's row of a state says, and when a goal is reached.

A state is f64[m, D], one row per object (``FEATURES``): visibility, the bounding-box
centre and extent, perception's shape cue (services/models/features.py) and whether the
robot's hand holds it. Perception, the learner, the planner and the orchestrator read and
write these rows, so their layout and the goal test are defined once, here (paper
section 3.1).
"""

from __future__ import annotations

import numpy as np

from services.common.errors import BadRequest

CUE_NAMES: tuple[str, ...] = ("slant",)
FEATURES: tuple[str, ...] = ("visible", "x", "y", "z", "ex", "ey", "ez") + CUE_NAMES + ("held",)
D = len(FEATURES)
VIS, POS, EXT, CUES = 0, slice(1, 4), slice(4, 7), slice(7, 7 + len(CUE_NAMES))
HELD = D - 1  # the robot's hand holds this object (its finger sensors), not perception
BEHAVIORS: tuple[str, ...] = ("grasp", "release", "push")
TOL_M = 0.03
INVISIBLE_PENALTY = 1.0  # error (m-equivalent) of a visibility mismatch


def invisible_features(last: np.ndarray | None = None) -> np.ndarray:
    """An unseen object: visible 0, not in the hand, the rest kept from its last sighting."""
    f = np.zeros(D) if last is None else np.array(last, dtype=np.float64).reshape(D)
    f[VIS] = 0.0
    f[HELD] = 0.0
    return f


def check_state(s: np.ndarray, field: str = "state") -> np.ndarray:
    """f64[m, D] or BadRequest naming the field."""
    a = np.asarray(s, dtype=np.float64)
    if a.ndim == 1 and a.size == D:
        a = a[None, :]
    if a.ndim != 2 or a.shape[1] != D:
        raise BadRequest(f"expected [m, {D}] ({', '.join(FEATURES)}), got {a.shape}", field)
    if not np.isfinite(a).all():
        raise BadRequest("contains NaN or infinity", field)
    return a


def goal_state(s0: np.ndarray, obj_index: int, position: np.ndarray, visible: bool
               ) -> np.ndarray:
    """S0 with one object moved to ``position`` (and shown or hidden): a sub-goal state."""
    s = check_state(s0, "s0").copy()
    if not 0 <= obj_index < len(s):
        raise BadRequest(f"object {obj_index} not in 0..{len(s) - 1}", "obj_index")
    s[obj_index, POS] = np.asarray(position, dtype=np.float64).reshape(3)
    s[obj_index, VIS] = 1.0 if visible else 0.0
    return s


def state_distance(s: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Per-object error (m) of states s [..., m, D] against goal [m, D].

    A hidden goal needs only visible = 0; a visible goal needs visible = 1 (else
    INVISIBLE_PENALTY) and is then the centre distance.
    """
    s = np.asarray(s, dtype=np.float64)
    g = np.asarray(goal, dtype=np.float64)
    s_vis = s[..., VIS] >= 0.5
    g_vis = g[..., VIS] >= 0.5
    dist = np.linalg.norm(s[..., POS] - g[..., POS], axis=-1)
    return np.where(g_vis, np.where(s_vis, dist, INVISIBLE_PENALTY),
                    np.where(s_vis, INVISIBLE_PENALTY, 0.0))


def reached(s: np.ndarray, goal: np.ndarray, tol_m: float = TOL_M) -> np.ndarray:
    """Every object within tol_m of its goal (and visible as the goal says)."""
    return np.all(state_distance(s, goal) <= tol_m, axis=-1)
