"""Reading the robot's rows and perception's snapshots, without a bus: the objects in
view, what the world model is sent, a behaviour's target, the state's feature columns.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from orchestrator.nodes import StepFailed
from services.contracts.state import FEATURES
from services.imitation.world_model import Rows


def params_cm(rho_f: Any) -> list[float]:
    """The paper's printed parameters: [lateral, vertical, frontal] = 100 * [y, z, x]."""
    r = np.asarray(rho_f, dtype=np.float64).reshape(3)
    return [round(float(100.0 * r[1]), 1), round(float(100.0 * r[2]), 1),
            round(float(100.0 * r[0]), 1)]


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
