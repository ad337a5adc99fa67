"""The imitation world model alone: association from the robot's own observation (never
spawn positions), occlusion, "held", the sub-goal check with why, the step budget."""

from __future__ import annotations

import io

import numpy as np
import pytest
from py_trees.common import Status

from orchestrator.cli import imitation as ic
from orchestrator.stages.imitation import ImitationConfig
from orchestrator.trees import Timeouts, board, new_namespace, read_board, run_tree
from services.common.errors import BadRequest, Impossible
from services.contracts import state as E
from services.contracts.demo import load_demo
from services.contracts.keys import imitation as S
from services.imitation import world_model as W
from tests.unit.fake_stack import FakeImitationStack

CAMERA = np.array([0.60, -0.95, 0.80])
GOAL = [{"position": np.array([0.9, 0.35, 0.2]), "visible": True}]


def obj(i: int, c: list[float], e: float = 0.05, visible: bool = True) -> dict:
    return {"id": i, "center": np.array(c, np.float64), "extent": np.full(3, e),
            "visible": visible, "n_voxels": 40}


# --- association at the first look ---------------------------------------------------------


def test_rows_come_from_the_observation_not_from_where_anything_was_spawned() -> None:
    # far from the default spot (0.60, 0) and from any spawn offset a demo file could give
    first = [obj(7, [0.92, 0.38, 0.03]), obj(3, [0.40, -0.31, 0.05], 0.1)]
    rows, report = W.associate(first, moved_start=np.array([0.915, 0.37, 0.031]),
                               others_start=np.array([[0.405, -0.30, 0.05]]))
    assert rows.ids == [7, 3]
    assert rows.state[0, E.POS].tolist() == [0.92, 0.38, 0.03]
    assert [a["row"] for a in report] == [0, 1] and report[0]["distance_m"] < 0.02


def test_two_objects_perceived_in_swapped_order_keep_their_rows() -> None:
    a, b = obj(1, [0.55, -0.10, 0.03]), obj(2, [0.62, 0.12, 0.05])
    moved, other = np.array([0.62, 0.12, 0.05]), np.array([[0.55, -0.10, 0.03]])
    for first in ([a, b], [b, a]):
        rows, _ = W.associate(first, moved, other)
        assert rows.ids == [2, 1]


def test_an_object_nudged_since_the_observation_is_found_within_the_max_distance() -> None:
    # the Hungarian rule: the moved object 10 cm off, yet nearer its own anchor in total
    first = [obj(5, [0.70, 0.0, 0.03]), obj(6, [0.60, 0.20, 0.03])]
    rows, report = W.associate(first, np.array([0.60, 0.0, 0.03]),
                               np.array([[0.62, 0.25, 0.03]]))
    assert rows.ids == [5, 6]
    assert report[0]["distance_m"] == pytest.approx(0.10)


def test_an_object_beyond_the_max_distance_fails_naming_the_row_and_distance() -> None:
    first = [obj(5, [0.85, 0.0, 0.03])]
    with pytest.raises(Impossible) as err:
        W.associate(first, np.array([0.60, 0.0, 0.03]))
    assert err.value.field == "moved_start"
    assert "demonstrated object" in err.value.message and "nearest 0.250 m" in err.value.message
    # a scene object that is not there any more fails the same way, naming its row
    with pytest.raises(Impossible) as err:
        W.associate([obj(5, [0.6, 0.0, 0.03])], np.array([0.6, 0.0, 0.03]),
                    np.array([[0.6, 0.3, 0.03]]))
    assert err.value.field == "others_start[0]"
    with pytest.raises(Impossible, match="sees no object"):
        W.associate([], np.array([0.6, 0.0, 0.03]))


def test_the_observed_scene_is_where_each_object_was_seen_at_the_start() -> None:
    t = np.linspace(0.0, 3.0, 91)
    still = {"object_id": 4, "position": np.tile([0.6, 0.2, 0.05], (91, 1)),
             "extent": np.full((91, 3), 0.1), "visible": np.ones(91, bool)}
    moving = {"object_id": 9, "position": np.c_[np.full(91, 0.6), np.where(t > 1.5, t, 0.0),
                                                 np.full(91, 0.03)],
              "extent": np.full((91, 3), 0.05), "visible": np.ones(91, bool)}
    flicker = {"object_id": 11, "position": np.zeros((91, 3)), "extent": np.zeros((91, 3)),
               "visible": np.r_[True, np.zeros(90, bool)]}
    scene = W.observed_scene(t, [still, moving, flicker], moved_id=9)
    assert [(s["object_id"], s["moved"]) for s in scene] == [(4, False), (9, True)]
    assert scene[1]["position"].tolist() == [0.6, 0.0, 0.03]


# --- step to step ------------------------------------------------------------------------------


def world(*centres: list[float]) -> W.World:
    first = [obj(i + 1, c) for i, c in enumerate(centres)]
    others = np.array(centres[1:], np.float64).reshape(-1, 3)
    return W.World.reset(first, np.array(centres[0]), GOAL, others)


def test_an_object_the_hand_hides_keeps_its_row_and_one_truly_gone_leaves_view() -> None:
    w = world([0.6, 0.0, 0.03], [0.6, 0.2, 0.05])
    # object 1 unseen, the empty hand hovering in the camera's line of sight to it
    hand = np.array([0.6, 0.05, 0.20])
    assert W.in_shadow(np.array([0.6, 0.2, 0.05]), hand, CAMERA)
    out = w.update([obj(1, [0.6, 0.0, 0.03])], hand=hand, viewpoint=CAMERA)
    assert out["state"][1, E.VIS] == 1.0 and out["ids"] == [1, 2]
    assert out["state"][1, E.POS].tolist() == [0.6, 0.2, 0.05]
    assert [n["kind"] for n in out["notes"]] == ["hidden"] and out["why"] == []
    # the hand out of the way and still not seen: gone, said so, the reason of a re-plan
    goal = E.goal_state(w.s0, 1, np.array([0.6, 0.2, 0.05]), True)
    out = w.update([obj(1, [0.6, 0.0, 0.03])], hand=np.array([0.35, -0.25, 0.40]),
                   viewpoint=CAMERA, goal=goal)
    assert out["state"][1, E.VIS] == 0.0
    assert [n["kind"] for n in out["notes"]] == ["lost"]
    assert out["reached"] is False and [y["kind"] for y in out["why"]] == ["visibility", "lost"]


def test_a_held_object_is_where_the_hand_is_seen_or_not() -> None:
    w = world([0.6, 0.0, 0.03])
    act = {"behavior": "grasp", "in_hand_after": True, "hand_final": np.array([0.6, 0.0, 0.25])}
    out = w.update([], act=act, acted=0)  # the palm hides it from the camera
    assert out["held"] == [0]
    f = out["state"][0]
    assert f[E.VIS] == 1.0 and f[E.HELD] == 1.0 and f[E.POS].tolist() == [0.6, 0.0, 0.25]
    assert out["notes"] == []  # not declared gone
    # the fingers say empty: not held, and seen on the table again
    out = w.update([obj(1, [0.6, 0.0, 0.03])], act={**act, "in_hand_after": False}, acted=0)
    assert out["held"] == [] and out["state"][0, E.HELD] == 0.0


def test_a_release_that_left_the_object_elsewhere_is_a_reason_to_replan() -> None:
    w = world([0.6, 0.0, 0.03])
    act = {"behavior": "release", "in_hand_after": False,
           "hand_final": np.array([0.6, 0.0, 0.05])}
    goal = E.goal_state(w.s0, 0, np.array([0.6, 0.0, 0.03]), True)
    out = w.update([obj(1, [0.6, 0.09, 0.03])], act=act, acted=0, goal=goal)  # it rolled
    assert out["reached"] is False and out["error_m"] == pytest.approx(0.09)
    kinds = {y["kind"]: y for y in out["why"]}
    assert kinds["missed"]["message"] == "sub-goal missed by 9.0 cm as perceived (object 0)"
    assert kinds["not_where_released"]["distance_m"] == pytest.approx(0.09)


def test_a_cube_that_slips_out_during_a_carry_is_a_reason_to_replan_from_the_table() -> None:
    """Recovery: the carry's reply says the fingers feel nothing; the cube is seen back on
    the table, the check says why, and the real planner starts again with a grasp from
    where it now lies (not from where the hand went)."""
    from services.imitation.planner import plan
    from tests.unit.test_imitation_planner import HandMade

    w = world([0.6, 0.0, 0.03])
    lift = {"behavior": "grasp", "in_hand_after": True, "hand_final": np.array([0.6, 0.0, 0.2])}
    assert w.update([], act=lift, acted=0)["held"] == [0]
    goal = E.goal_state(w.s0, 0, np.array([0.6, 0.15, 0.2]), True)
    carry = {"behavior": "grasp", "in_hand_after": False,
             "hand_final": np.array([0.6, 0.15, 0.2])}
    out = w.update([obj(1, [0.62, 0.05, 0.03])], act=carry, acted=0, goal=goal)
    assert out["reached"] is False and out["held"] == []
    kinds = {y["kind"]: y for y in out["why"]}
    assert set(kinds) == {"missed", "dropped"}
    assert kinds["dropped"]["message"] == ("object 0 left the hand during the grasp (now seen "
                                           "at [0.62, 0.05, 0.03])")
    assert out["state"][0, E.POS].tolist() == [0.62, 0.05, 0.03]
    again = plan(HandMade(rest_z=0.03), out["state"], [goal], "imitation")
    first = again["plan"][0]
    assert first["behavior"] == "grasp" and again["feasible"]
    np.testing.assert_allclose(first["predicted"][0, E.POS], goal[0, E.POS], atol=0.03)


def test_a_ball_that_rolls_off_after_a_release_is_lost_and_said_so() -> None:
    """Recovery: released on the table, the ball rolled out of view: the row is unseen (not
    kept where it was let go), and the reasons name the loss, so the robot re-plans from
    what it sees and stops when nothing can reach the sub-goal."""
    w = world([0.6, 0.0, 0.03])
    act = {"behavior": "release", "in_hand_after": False,
           "hand_final": np.array([0.6, 0.1, 0.05])}
    goal = E.goal_state(w.s0, 0, np.array([0.6, 0.1, 0.03]), True)
    out = w.update([], act=act, acted=0, goal=goal, hand=np.array([0.35, -0.25, 0.4]),
                   viewpoint=CAMERA)
    assert out["state"][0, E.VIS] == 0.0 and out["reached"] is False
    assert [y["kind"] for y in out["why"]] == ["visibility", "lost"]


def test_a_bad_update_names_the_field_and_leaves_the_rows_as_they_were() -> None:
    w = world([0.6, 0.0, 0.03])
    before = w.rows.state.copy()
    with pytest.raises(BadRequest) as err:
        w.update([obj(1, [0.7, 0.0, 0.03])], goal=np.zeros((2, E.D)))
    assert err.value.field == "goal"
    with pytest.raises(BadRequest) as err:
        w.update([obj(1, [0.7, 0.0, 0.03])], acted=3)
    assert err.value.field == "acted"
    assert np.array_equal(w.rows.state, before) and w.updates == 0
    with pytest.raises(BadRequest) as err:
        S.WORLD_UPDATE.validate({"objects": [{"id": 1, "center": [0.6, 0.0],
                                              "extent": [0.05] * 3}]})
    assert err.value.field == "objects[0].center"


# --- the step budget -------------------------------------------------------------------------


def test_the_budget_is_per_perceived_subgoal() -> None:
    b = W.step_budget(3, retries=2)
    assert (b.steps_per_subgoal, b.max_steps, b.max_replans) == (4, 12, 9)
    assert W.step_budget(1, retries=0).max_steps == W.STEPS_PER_SUBGOAL


def budget_of(demo: dict) -> dict:
    fake = FakeImitationStack()
    cfg = ImitationConfig(demo=demo, settle_s=0.0, timeouts=Timeouts(settle_s=0.0))
    ns = new_namespace("t")
    board(ns, cfg.initial())
    res = run_tree(ic.imitate_tree(cfg)(ns), fake, out=io.StringIO(), period_s=0.001, tty=False)
    assert res.status == Status.SUCCESS, res.reason
    return read_board(ns, ["budget", "observed"])


def test_three_perceived_subgoals_get_the_same_budget_whatever_the_tutors_count() -> None:
    fig8 = load_demo("fig8")  # five waypoints
    three_of_five = {**fig8, "waypoints": [
        {**w, "pause": 0.0 if k in (1, 3) else max(float(w["pause"]), 1.0)}
        for k, w in enumerate(fig8["waypoints"])]}
    three_of_three = {**fig8, "waypoints": [three_of_five["waypoints"][k] for k in (0, 2, 4)]}
    seen = [budget_of(d) for d in (three_of_five, three_of_three)]
    for v in seen:
        assert len(v["observed"]["subgoals"]) == 3
        assert v["budget"]["imitation"]["n_subgoals"] == 3
        assert v["budget"]["imitation"]["max_steps"] == 3 * (W.STEPS_PER_SUBGOAL + 2)
    assert seen[0]["budget"] == seen[1]["budget"]


def test_a_replan_is_reported_with_why_and_the_run_never_reads_spawn_replies() -> None:
    fake = FakeImitationStack(miss=(1,))  # the second behaviour lands 6 cm off
    cfg = ImitationConfig(demo=load_demo("fig8"), settle_s=0.0,
                          timeouts=Timeouts(settle_s=0.0))
    ns = new_namespace("t")
    board(ns, cfg.initial())
    res = run_tree(ic.imitate_tree(cfg)(ns), fake, out=io.StringIO(), period_s=0.001, tty=False)
    assert res.status == Status.SUCCESS, res.reason
    v = read_board(ns, ["replans", "steps", "log", "budget"])
    assert len(v["replans"]) == 1
    why = v["replans"][0]["why"]
    assert why[0]["kind"] == "missed" and why[0]["distance_m"] == pytest.approx(0.06, abs=0.005)
    assert v["steps"][1]["replan"]["why"] == why
    assert any("sub-goal missed by 6.0 cm as perceived" in m for m in v["log"])
    # the world model's first look came from the observation, not from the spawn requests
    reset = next(c[2] for c in fake.calls if c[1] == "world/reset")
    assert set(reset) <= {"objects", "moved_start", "others_start", "subgoals", "candidates"}


# --- the service's keys ------------------------------------------------------------------------


def test_the_service_builds_its_world_from_what_it_observed(tmp_path) -> None:  # noqa: ANN001
    from types import SimpleNamespace

    from services.common.config import BusConfig
    from services.common.errors import NotReady
    from services.imitation.config import ImitationConfig as ServiceConfig
    from services.imitation.service import ImitationService
    from tests.unit.fakes import FakeBus

    def call(handler, schema, msg: dict) -> dict:  # noqa: ANN001
        return handler(SimpleNamespace(payload=schema.validate(msg)))

    svc = ImitationService(BusConfig(), tmp_path, ServiceConfig())
    svc.bus = FakeBus()  # type: ignore[assignment]
    svc.setup()
    with pytest.raises(NotReady):
        call(svc._q_world_update, S.WORLD_UPDATE, {"objects": []})
    call(svc._q_observe_start, S.OBSERVE_START, {"name": "lift"})
    t = np.arange(0.0, 6.0, 1 / 30)
    lift = np.clip((t - 2.0) / 1.5, 0.0, 1.0)  # rests 2 s, lifts 20 cm, rests
    ball = np.c_[np.full_like(t, 0.9), np.full_like(t, 0.3), 0.03 + 0.2 * lift]
    box = np.array([0.45, -0.2, 0.05])
    for i, ti in enumerate(t):
        svc._on_objects({"t": float(ti), "objects": [
            {"id": 4, "center": box, "extent": np.full(3, 0.1), "visible": True},
            {"id": 8, "center": ball[i], "extent": np.full(3, 0.05), "visible": True}]})
    obs = call(svc._q_observe_stop, S.OBSERVE_STOP, {})
    scene = {s["object_id"]: s for s in obs["scene"]}
    assert scene[8]["moved"] and not scene[4]["moved"]
    # the first look: both moved a few cm since, listed in another order, new track ids
    first = [obj(21, [0.44, -0.18, 0.05], 0.1), obj(22, [0.91, 0.32, 0.03])]
    rep = call(svc._q_world_reset, S.WORLD_RESET, {
        "objects": first, "moved_start": obs["initial"]["position"],
        "others_start": np.array([scene[4]["position"]]), "subgoals": obs["subgoals"]})
    assert rep["ids"] == [22, 21]
    goals = call(svc._q_world_goals, S.WORLD_GOALS, {"retries": 1})
    assert len(goals["goals"]) == len(obs["subgoals"])
    assert goals["budget"]["imitation"]["max_steps"] == len(obs["subgoals"]) * 3
    before = svc.world.rows.state.copy()
    with pytest.raises(BadRequest):
        call(svc._q_world_update, S.WORLD_UPDATE, {"objects": first, "acted": 5})
    assert np.array_equal(svc.world.rows.state, before)
    out = call(svc._q_world_update, S.WORLD_UPDATE, {"objects": first[:1]})
    assert out["state"][0, E.VIS] == 0.0 and out["why"][0]["kind"] == "lost"
    assert svc.state()["world"]["rows"] == 2
    svc.teardown()
