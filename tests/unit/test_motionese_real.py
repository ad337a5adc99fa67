"""Motionese end to end on the real segmenter and the real planner, without the sim.

The orchestrator's tree tests run on a fake stack whose observer and planner return the
expected answer; these run the product's own pause segmenter (services/imitation/pauses.py)
on tracks of the realistic tutor model (services/imitation/synthetic.py: tremor, pace,
hesitations, camera noise, dropped frames, occlusions, the tutor's hand) and the product's
planner on a hand-made effect model, and judge the planned path with the strict
ground-truth rule of orchestrator/imitation_eval.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator.imitation_eval import evaluate
from services.contracts.demo import load_demo
from services.contracts.state import POS, VIS, goal_state
from services.evaluation.random_demos import random_demo
from services.imitation import synthetic as sy
from services.imitation.pauses import match_pauses, segment
from services.imitation.planner import plan
from tests.unit.test_imitation_planner import HandMade

TABLE_I = ["grasp", "grasp", "grasp", "release", "push"]


def _demo_without_pauses(demo: dict) -> dict:
    """The same path shown continuously: sub-goal pauses out, start and goal pauses kept."""
    return {**demo, "waypoints": [{**w, "pause": 0.0} for w in demo["waypoints"]]}


def _ball(p: np.ndarray) -> np.ndarray:
    """The state of fig8's ball at p (one object)."""
    s0 = sy.features("sphere")[None, :]
    s0[0, POS] = p
    return s0


def _imitate(track: sy.Track) -> tuple[dict, dict, list[dict]]:
    """(segmentation, plan, strict verdict) of one perceived demonstration of a ball."""
    seg = segment(track.t, track.position, track.visible)
    s0 = _ball(seg["initial"]["position"])
    goals = [goal_state(s0, 0, g["position"], g["visible"]) for g in seg["subgoals"]]
    cands = [goal_state(s0, 0, c["position"], c["visible"]) for c in seg["candidates"]]
    model = HandMade(rest_z=float(s0[0, POS.start + 2]))  # the table where it was seen
    out = plan(model, s0, goals, "imitation", candidates=cands or None)
    achieved = [{"position": s["predicted"][0, POS], "in_view": bool(s["predicted"][0, VIS]
                                                                    >= 0.5)}
                for s in out["plan"]]
    n = len(track.waypoints)
    refs = [{"position": w, "visible": not (k == n - 1 and not track.visible[-1])}
            for k, w in enumerate(track.waypoints)]
    return seg, out, [evaluate(refs, achieved, "imitation")]


def test_the_hand_made_model_reaches_fig8_only_by_table_is_sequence() -> None:
    """Without any one of the three behaviours, the fig8 sub-goals are out of reach: the
    model's predictions leave the planner Table I's sequence as the only way."""
    demo = load_demo("fig8")
    tr = sy.demo_track(demo, sy.IDEAL, seed=0)
    s0 = _ball(tr.waypoints[0] - demo["waypoints"][0]["move"])
    goals = [goal_state(s0, 0, w, k < 4) for k, w in enumerate(tr.waypoints)]
    rest = float(s0[0, POS.start + 2])
    out = plan(HandMade(rest_z=rest), s0, goals, "imitation")
    assert out["feasible"] and [s["behavior"] for s in out["plan"]] == TABLE_I
    for drop in ("grasp", "release", "push"):
        m = HandMade(rest_z=rest)
        m.behaviors = [b for b in m.behaviors if b != drop]
        assert not plan(m, s0, goals, "imitation")["feasible"], drop


@pytest.mark.parametrize("hand", [False, True])
def test_fig8_perceived_from_the_realistic_tutor_plans_table_i(hand: bool) -> None:
    model = sy.TutorModel(hand=hand)
    for seed in range(4):
        tr = sy.demo_track(load_demo("fig8"), model, seed)
        seg, out, (verdict,) = _imitate(tr)
        assert [q["kind"] for q in seg["pauses"]] == ["initial"] + ["subgoal"] * 4 + \
            ["final"], (seed, seg["pauses"])
        assert seg["fallback"] is None and seg["subgoals"][-1]["visible"] is False
        got = np.array([s["position"] for s in seg["subgoals"][:4]])
        assert np.abs(got - tr.waypoints[:4]).max() < 0.02, seed  # within 2 cm per axis
        assert out["feasible"] and [s["behavior"] for s in out["plan"]] == TABLE_I, seed
        lat, vert, front = out["plan"][0]["params_cm"]  # Table I: (-3, +21, -1)
        assert abs(vert - 21) < 3 and abs(lat) < 3 and abs(front) < 3, out["plan"][0]
        assert verdict["success"] and verdict["passed_in_order"], verdict["waypoints"]


def test_random_demos_subgoals_are_the_tutors_waypoints() -> None:
    """Seeded random demos (2-4 sub-goals, balls to lying cylinders), tutor's hand on half."""
    f1, hes_taken = [], 0
    for seed in range(30):
        demo = random_demo(seed, True)
        tr = sy.demo_track(demo, sy.TutorModel(hand=seed % 2 == 1), seed)
        seg = segment(tr.t, tr.position, tr.visible)
        det = [(q["t0"], q["t1"]) for q in seg["pauses"]]
        f1.append(match_pauses(det, [(a, b) for a, b, _ in tr.pauses])["f1"])
        hes_taken += sum(any(min(b, h1) > max(a, h0) for h0, h1 in tr.hesitations)
                         and not any(min(b, t1) > max(a, t0) for t0, t1, _ in tr.pauses)
                         for a, b in det)
        if f1[-1] == 1.0:
            n_sub = len(demo["waypoints"])
            assert len(seg["subgoals"]) == n_sub and seg["fallback"] is None
            vis = [s["visible"] for s in seg["subgoals"]]
            got = np.array([s["position"] for s, v in zip(seg["subgoals"], vis, strict=True)
                            if v])
            assert np.abs(got - tr.waypoints[np.array(vis)]).max() < 0.025, seed
    assert np.mean(f1) >= 0.97, f1
    assert hes_taken == 0


def test_motionese_passes_the_waypoints_a_continuous_demo_misses() -> None:
    """The same fig8 path without sub-goal pauses yields no sub-goal: the robot imitates
    from one intermediate state and the goal, and misses the waypoints between."""
    demo = load_demo("fig8")
    for seed in range(3):
        tr = sy.demo_track(demo, sy.TutorModel(), seed)
        seg, out, (verdict,) = _imitate(tr)
        assert len(seg["subgoals"]) == 5 and verdict["success"], verdict["waypoints"]
        ct = sy.demo_track(_demo_without_pauses(demo), sy.TutorModel(), seed)
        cseg, cout, (cverdict,) = _imitate(ct)
        assert [q["kind"] for q in cseg["pauses"]] == ["initial", "final"], cseg["pauses"]
        assert cseg["fallback"] is not None and len(cseg["subgoals"]) == 2
        assert cverdict["goal_reached"], cverdict  # it still ends where the demo ended
        assert not cverdict["success"]
        assert sum(w["passed"] for w in cverdict["waypoints"]) <= 3, cverdict["waypoints"]
        assert len(cout["plan"]) < len(out["plan"])
