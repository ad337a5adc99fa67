"""bench/manipulation.py's set-up: where it places objects (no physics here)."""

from __future__ import annotations

import numpy as np

from bench import manipulation as M
from services.contracts.scene import OBJECT_SPOT, reachable


def test_reach_placement_lies_in_the_reach_polygon() -> None:
    """The default draw puts every centre where the scene's reach polygon says the arm reaches."""
    spot = np.asarray(OBJECT_SPOT)
    for seed in range(50):
        xy = np.asarray(M.place(np.random.default_rng(seed), "reach")) + spot
        assert reachable(xy)[0], xy


def test_spot_placement_is_the_earlier_draw() -> None:
    """--place spot reproduces the earlier numbers: spot + U(-4, 8) x U(-10, 10) cm."""
    rng, ref = np.random.default_rng(3), np.random.default_rng(3)
    assert M.place(rng, "spot") == (float(ref.uniform(-0.04, 0.08)),
                                    float(ref.uniform(-0.10, 0.10)))
