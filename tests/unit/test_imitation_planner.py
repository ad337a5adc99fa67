"""The planner on hand-made effect models: Eq. 6 search, forward chaining, Eq. 7 chaining."""

from __future__ import annotations

import numpy as np
import pytest

from services.common.errors import BadRequest
from services.contracts.state import POS, VIS, goal_state, reached
from services.imitation import synthetic as sy
from services.imitation.planner import PlannerParams, plan
from services.models.effects import EffectModel

TABLE_Z = {"sphere": 0.058, "box": 0.06}


class HandMade:
    """grasp: the object follows the hand to centre + rho_f (not below the table); release:
    it drops to the table under the hand; push: an object on the table slides by 0.7 rho_f,
    and a rollable one pushed further than 7 cm rolls out of view."""

    behaviors = ["grasp", "release", "push"]

    def __init__(self, rollable: bool = True, push_only: bool = False,
                 rest_z: float = TABLE_Z["sphere"]) -> None:
        self.rollable = rollable
        self.rest_z = rest_z  # the object's centre height on the table
        if push_only:
            self.behaviors = ["push"]

    def predict(self, f0: np.ndarray, behavior: str, rho: np.ndarray) -> np.ndarray:
        rho = np.atleast_2d(rho)
        d = np.zeros((len(rho), len(f0)))
        z, rest = f0[POS.start + 2], self.rest_z
        if behavior == "grasp":
            d[:, POS] = rho
            d[:, POS.start + 2] = np.maximum(z + rho[:, 2], rest) - z
        elif behavior == "release":
            d[:, POS.start:POS.start + 2] = rho[:, :2]
            d[:, POS.start + 2] = rest - z
        else:
            on_table = z < rest + 0.03
            d[:, POS.start:POS.start + 2] = 0.7 * rho[:, :2] * on_table
            if self.rollable and on_table:
                d[:, VIS] = -(np.linalg.norm(rho[:, :2], axis=1) > 0.07).astype(float)
        return d


def _fig8() -> tuple[np.ndarray, list[np.ndarray]]:
    s0 = sy.features("sphere")[None, :]
    p = s0[0, POS].copy()
    p1 = p + [0.0, -0.03, 0.21]
    p2 = p1 + [0.0, 0.09, 0.13]
    p3 = p2 + [0.0, -0.21, 0.05]
    p4 = np.r_[p3[:2], p[2]]
    goals = [goal_state(s0, 0, q, True) for q in (p1, p2, p3, p4)]
    return s0, goals + [goal_state(s0, 0, p4, False)]


def test_fig8_chain_is_grasp_grasp_grasp_release_push() -> None:
    s0, goals = _fig8()
    out = plan(HandMade(), s0, goals, "imitation")
    assert out["feasible"]
    assert [s["behavior"] for s in out["plan"]] == ["grasp", "grasp", "grasp", "release", "push"]
    assert [s["goal_index"] for s in out["plan"]] == [0, 1, 2, 3, 4]
    for step, g in zip(out["plan"], goals, strict=True):
        assert reached(step["predicted"], g)
    lat, vert, front = out["plan"][0]["params_cm"]  # Table I: (-3, +21, -1)
    assert abs(lat + 3) < 3 and abs(vert - 21) < 3 and abs(front) < 3
    assert np.linalg.norm(out["plan"][4]["rho_f"][:2]) > 0.07
    assert out["plan_time_s"] >= 0.0  # reported; how fast it plans is bench.planner's figure


def test_emulation_goes_straight_to_the_goal() -> None:
    s0, goals = _fig8()
    out = plan(HandMade(), s0, goals, "emulation")
    assert out["feasible"] and [s["behavior"] for s in out["plan"]] == ["push"]
    assert out["plan"][0]["goal_index"] == 4


def test_multi_step_plan_for_a_far_push() -> None:
    """A box slides 0.7 x the hand's travel: 30 cm needs two or three pushes."""
    s0 = sy.features("box")[None, :]
    goal = goal_state(s0, 0, s0[0, POS] + [0.0, 0.30, 0.0], True)
    out = plan(HandMade(rollable=False, push_only=True), s0, [goal], "emulation",
               params=PlannerParams(rho_lo=(-0.2, -0.2, 0.0), rho_hi=(0.2, 0.2, 0.05)))
    assert out["feasible"] and 2 <= len(out["plan"]) <= 3
    assert all(s["behavior"] == "push" for s in out["plan"])
    one = plan(HandMade(rollable=False, push_only=True), s0, [goal], "emulation",
               params=PlannerParams(max_depth=1, rho_lo=(-0.2, -0.2, 0.0),
                                    rho_hi=(0.2, 0.2, 0.05)))
    assert not one["feasible"]  # depth 1 cannot: the multi-step search is what reaches it


def test_unrollable_object_cannot_be_made_to_disappear() -> None:
    s0, goals = _fig8()
    out = plan(HandMade(rollable=False), s0, [goals[-1]], "emulation")
    assert not out["feasible"]


def test_two_objects_only_the_moved_one_acts() -> None:
    s0 = np.vstack([sy.features("sphere"), sy.features("box", (0.6, 0.2))])
    goal = goal_state(s0, 1, s0[1, POS] + [0.0, 0.0, 0.15], True)
    out = plan(HandMade(), s0, [goal], "imitation")
    assert out["feasible"] and [(s["behavior"], s["object"]) for s in out["plan"]] == \
        [("grasp", 1)]


def test_fallback_picks_the_reachable_candidate() -> None:
    s0, goals = _fig8()
    unreachable = goal_state(s0, 0, s0[0, POS] + [0.0, 0.0, -0.2], True)  # below the table
    reachable = goals[0]
    out = plan(HandMade(), s0, [reachable, goals[-1]], "imitation",
               candidates=[unreachable, reachable])
    assert out["fallback"]["index"] == 1 and out["feasible"]
    assert "lowest predicted plan cost" in out["fallback"]["reason"]


def test_learned_model_plans_fig8() -> None:
    m = EffectModel().fit(*sy.samples(40, seed=1))
    s0, goals = _fig8()
    out = plan(m, s0, goals, "imitation")
    assert [s["behavior"] for s in out["plan"]] == ["grasp", "grasp", "grasp", "release", "push"]
    assert out["feasible"]  # how fast it plans is bench.planner's figure (goal <= 0.5 s)


@pytest.mark.parametrize("kw,field", [
    ({"state": np.zeros((1, 4))}, "state"),
    ({"goals": []}, "goals"),
    ({"goals": [np.zeros((2, 10))]}, "goals[0]"),
    ({"mode": "copy"}, "mode"),
])
def test_bad_requests_name_the_field(kw: dict, field: str) -> None:
    s0, goals = _fig8()
    args = {"state": s0, "goals": goals, "mode": "imitation", **kw}
    with pytest.raises(BadRequest) as info:
        plan(HandMade(), args["state"], args["goals"], args["mode"])
    assert info.value.field == field


class DoubtfulGrasp(HandMade):
    """As HandMade, with a hold score (predict_outcome's third return): a grasp lifting more
    than 23 cm holds only half the time, a lower one surely."""

    def predict_outcome(self, f0: np.ndarray, behavior: str, rho: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = self.predict(f0, behavior, rho)
        vis = (f0[VIS] + d[:, VIS] >= 0.5).astype(float)
        rho = np.atleast_2d(rho)
        hold = np.where(rho[:, 2] > 0.23, 0.5, 1.0) if behavior == "grasp" \
            else np.zeros(len(rho))
        return d, vis, hold


def test_the_planner_prefers_a_sure_hold() -> None:
    """A 25 cm lift, 3 cm tolerance: a sure 23 cm grasp beats an exact but doubtful one."""
    s0 = sy.features("sphere")[None, :]
    goal = goal_state(s0, 0, s0[0, POS] + [0.0, 0.0, 0.25], True)
    sure = plan(DoubtfulGrasp(), s0, [goal], "emulation")
    assert sure["feasible"] and [s["behavior"] for s in sure["plan"]] == ["grasp"]
    assert 0.22 <= sure["plan"][0]["rho_f"][2] <= 0.23 + 1e-9, sure["plan"]
    blind = plan(DoubtfulGrasp(), s0, [goal], "emulation",
                 params=PlannerParams(hold_margin=0.0))
    assert blind["plan"][0]["rho_f"][2] > 0.24, blind["plan"]


class TableOnlyPush(HandMade):
    """As HandMade, but push was explored only on the table (knows says so), and here it
    would (wrongly) carry a held object like a grasp; listed first, so a tie goes its way."""

    behaviors = ["push", "grasp", "release"]

    def knows(self, behavior: str, f0: np.ndarray) -> bool:
        return behavior != "push" or f0[POS.start + 2] < TABLE_Z["sphere"] + 0.03

    def predict(self, f0: np.ndarray, behavior: str, rho: np.ndarray) -> np.ndarray:
        if behavior == "push" and not self.knows("push", f0):
            return super().predict(f0, "grasp", rho)
        return super().predict(f0, behavior, rho)


def test_the_planner_uses_a_behaviour_only_where_it_was_explored() -> None:
    s0, goals = _fig8()
    out = plan(TableOnlyPush(), s0, goals, "imitation")
    assert out["feasible"]
    for st in out["plan"]:
        if st["behavior"] == "push":  # only the last step, from the table
            assert st["goal_index"] == len(goals) - 1, out["plan"]


class Vanishing(HandMade):
    """A push model learned from long pushes only (6-40 cm), which made every ball roll out
    of view, and which wrongly "predicts" the same for a push that barely touches it."""

    behaviors = ["push"]

    def rho_norm_bounds(self, behavior: str, f0: np.ndarray) -> tuple[float, float]:
        return 0.06, 0.40

    def predict(self, f0: np.ndarray, behavior: str, rho: np.ndarray) -> np.ndarray:
        d = np.zeros((len(rho), len(f0)))
        d[:, VIS] = -f0[VIS]
        return d


def test_the_planner_keeps_the_hand_travel_within_what_was_explored() -> None:
    """Asked to make a ball vanish, the planner picks a push at least as long as the shortest
    explored, not a 1 cm touch the model knows nothing of."""
    s0, _ = _fig8()
    goal = goal_state(s0, 0, s0[0, POS] + [0.0, -0.005, 0.0], False)
    out = plan(Vanishing(), s0, [goal], "emulation")
    rho = np.asarray(out["plan"][0]["rho_f"])
    assert 0.06 - 1e-9 <= float(np.linalg.norm(rho)) <= 0.40 + 1e-9, rho
