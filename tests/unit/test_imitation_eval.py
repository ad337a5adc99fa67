"""The strict imitation evaluator on hand-made ground-truth sequences (no bus, no sim)."""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator.imitation_eval import evaluate, follow, true_waypoints

# fig8-like: lift, move, put down, then off the table out of view
LIFT = [0.60, -0.07, 0.245]
ACROSS = [0.57, 0.02, 0.375]
DOWN = [0.61, -0.19, 0.035]
REFS = [{"position": np.array(LIFT), "visible": True},
        {"position": np.array(ACROSS), "visible": True},
        {"position": np.array(DOWN), "visible": True},
        {"position": np.array([0.61, -0.7, 0.1]), "visible": False}]


def at(p: list[float], dx: float = 0.0, in_view: bool | None = True) -> dict:
    """A step's true state: the object's centre dx metres (along x) from p."""
    return {"position": np.array(p) + [dx, 0.0, 0.0], "in_view": in_view}


GONE = {"position": np.array([0.6, -0.8, -0.7]), "in_view": False}


def test_a_path_through_every_waypoint_in_order_passes() -> None:
    ev = evaluate(REFS, [at(LIFT, 0.01), at(ACROSS, 0.02), at(DOWN), GONE], "imitation",
                  replans=0)
    assert ev["success"] and ev["passed_in_order"] and ev["goal_reached"]
    assert [w["step"] for w in ev["waypoints"]] == [0, 1, 2, 3]
    assert [w["distance_cm"] for w in ev["waypoints"]] == [1.0, 2.0, 0.0, None]
    assert ev["errors_cm"] == [1.0, 2.0, 0.0] and ev["n_steps"] == 4


def test_a_skipped_waypoint_fails_and_emulation_needs_only_the_goal() -> None:
    skipped = [at(LIFT), at(DOWN), GONE]  # never carried across
    ev = evaluate(REFS, skipped, "imitation")
    assert not ev["success"] and ev["goal_reached"]
    wp = ev["waypoints"][1]
    assert not wp["passed"] and wp["step"] is None and wp["closest_cm"] > 3.0
    assert evaluate(REFS, skipped, "emulation")["success"]
    assert not evaluate(REFS, skipped[:-1], "emulation")["success"]  # left in view


def test_a_waypoint_reached_again_counts_once_and_order_holds() -> None:
    # the re-plan reaches the lift a second time: counted once, at the first step
    again = [at(LIFT), at(LIFT, 0.005), at(ACROSS), at(DOWN), GONE]
    ev = evaluate(REFS, again, "imitation", replans=1)
    assert ev["success"] and [w["step"] for w in ev["waypoints"]] == [0, 2, 3, 4]
    assert ev["replans"] == 1 and ev["n_steps"] == 5
    # across is reached only after a later re-plan, once the object is already down: the
    # put-down before it does not count, and none after it is there
    late = [at(LIFT), at(ACROSS, 0.06), at(DOWN), at(ACROSS), GONE]
    ev = evaluate(REFS, late, "imitation", replans=2)
    assert not ev["success"]
    assert [w["step"] for w in ev["waypoints"]] == [0, 3, None, 4]
    # one step passes one waypoint at most, even when two waypoints coincide
    twin = [{"position": np.array(DOWN), "visible": True}] * 2
    assert not evaluate(twin, [at(DOWN)], "imitation")["success"]
    assert evaluate(twin, [at(DOWN), at(DOWN, 0.01)], "imitation")["success"]


def test_a_waypoint_is_judged_at_the_step_that_reached_it() -> None:
    # the lift is met at step 0 by 2.8 cm; a later step comes back nearer (0.5 cm): the
    # judged distance stays step 0's, not the best of later states
    path = [at(LIFT, 0.028), at(ACROSS), at(LIFT, 0.005), at(ACROSS), at(DOWN), GONE]
    ev = evaluate(REFS, path, "imitation")
    assert ev["waypoints"][0]["step"] == 0 and ev["waypoints"][0]["distance_cm"] == 2.8
    # missed at its step (3.5 cm): a nearer state later, by a step that came after the next
    # waypoint's, cannot pass it then and be followed by the earlier one
    path = [at(LIFT, 0.035), at(ACROSS), at(DOWN), at(LIFT, 0.01), GONE]
    ev = evaluate(REFS, path, "imitation")
    assert not ev["success"]
    assert ev["waypoints"][0]["step"] == 3 and ev["waypoints"][1]["step"] is None
    # a goal met once but left again is not the goal state at the end
    ev = evaluate(REFS[:3], [at(LIFT), at(ACROSS), at(DOWN), at(DOWN, 0.05)], "imitation")
    assert ev["passed_in_order"] and not ev["goal_reached"] and not ev["success"]


def test_out_of_view_waypoints_are_judged_by_the_true_view_flag() -> None:
    # near the out-of-view target's position but truly in view: not passed
    near_but_seen = {"position": REFS[3]["position"], "in_view": True}
    assert not evaluate(REFS, [at(LIFT), at(ACROSS), at(DOWN), near_but_seen],
                        "imitation")["success"]
    # anywhere, truly out of view: passed
    far = {"position": np.array([2.0, 2.0, -0.7]), "in_view": False}
    assert evaluate(REFS, [at(LIFT), at(ACROSS), at(DOWN), far], "imitation")["success"]
    # a visible waypoint needs the object in view, and an unknown view flag meets nothing
    hidden_at = [at(LIFT, in_view=False), at(ACROSS), at(DOWN), GONE]
    assert evaluate(REFS, hidden_at, "imitation")["waypoints"][0]["step"] is None
    unknown = {"position": None, "in_view": None}
    assert not evaluate(REFS, [at(LIFT), at(ACROSS), at(DOWN), unknown], "emulation")["success"]


def test_bad_input_names_the_field() -> None:
    with pytest.raises(ValueError, match=r"waypoints\[1\].position"):
        follow([REFS[0], {"visible": True}], [at(LIFT)])
    with pytest.raises(ValueError, match=r"achieved\[0\].position"):
        follow(REFS, [{"position": [1.0, 2.0], "in_view": True}])
    with pytest.raises(ValueError, match="mode"):
        evaluate(REFS, [], "auto")
    assert not evaluate([], [], "imitation")["success"]
    assert not evaluate(REFS, [], "imitation")["success"]


def test_true_waypoints_come_from_the_tutors_reply() -> None:
    tutor = {"waypoints": [{"t": 1.0, "position": LIFT, "visible": True},
                           {"t": 2.0, "position": [0.6, -0.7, 0.1], "visible": False}]}
    wps = true_waypoints(tutor)
    assert [w["visible"] for w in wps] == [True, False] and wps[0]["source"] == "tutor"
    assert true_waypoints(None) == []
