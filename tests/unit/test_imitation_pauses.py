"""Pause detection on synthetic demonstrations: the idealised tutor with 1 cm noise (sy.track)
and the realistic one (sy.tutor_track: tremor, pace, hesitations, drops, occlusions)."""

from __future__ import annotations

import numpy as np
import pytest

from services.common.errors import BadRequest
from services.imitation import synthetic as sy
from services.imitation.pauses import PauseParams, match_pauses, segment

FIG8 = [(0.0, -0.03, 0.21), (0.0, 0.09, 0.13), (0.0, -0.21, 0.05), (0.0, 0.0, -0.39),
        (0.0, -0.6, 0.0)]


def _random(seed: int, pauses: bool) -> tuple:
    """Random moves of 8-25 cm at the tutor's 12-20 cm/s, by the realistic tutor."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 6))
    moves, durations = [], []
    for _ in range(n):
        d = rng.normal(size=3)
        length = rng.uniform(0.08, 0.25)
        moves.append(tuple(d / np.linalg.norm(d) * length))
        durations.append(float(np.clip(length / rng.uniform(0.12, 0.2), 0.8, 3.0)))
    hold = [float(rng.uniform(0.6, 1.5)) if pauses else 0.0 for _ in range(n)]
    tr = sy.tutor_track(moves, hold, durations=durations, seed=seed,
                        out_of_view_end=bool(rng.integers(2)))
    return tr.t, tr.position, tr.visible, tr.pauses


def test_fig8_five_subgoals_last_one_hidden() -> None:
    t, p, v, truth = sy.track(FIG8, [1.0, 1.0, 1.0, 1.0, 0.0], out_of_view_end=True, seed=3)
    out = segment(t, p, v)
    kinds = [q["kind"] for q in out["pauses"]]
    assert kinds == ["initial", "subgoal", "subgoal", "subgoal", "subgoal", "final"]
    assert out["pauses"][-1]["visible"] is False and out["fallback"] is None
    subs = out["subgoals"]
    assert len(subs) == 5 and [s["visible"] for s in subs] == [True] * 4 + [False]
    want = np.cumsum(np.array(FIG8), axis=0)[:4] + [0.6, 0.0, 0.058]
    got = np.array([s["position"] for s in subs[:4]])
    assert np.abs(got - want).max() < 0.01  # the median of a held pause beats the noise
    m = match_pauses([(q["t0"], q["t1"]) for q in out["pauses"]], [(a, b) for a, b, _ in truth])
    assert m["f1"] == 1.0


def test_pause_f1_over_seeded_tracks_and_no_false_subgoals_without_pauses() -> None:
    f1, false_sub = [], 0
    for seed in range(25):
        t, p, v, truth = _random(seed, True)
        out = segment(t, p, v)
        f1.append(match_pauses([(q["t0"], q["t1"]) for q in out["pauses"]],
                               [(a, b) for a, b, _ in truth])["f1"])
        t, p, v, _ = _random(seed, False)  # the hand still stops at each waypoint
        cont = segment(t, p, v)
        n_sub = sum(q["kind"] == "subgoal" for q in cont["pauses"])
        false_sub += n_sub
        assert (cont["fallback"] is not None and len(cont["candidates"]) == 5) == (n_sub == 0)
    assert np.mean(f1) >= 0.95, f1
    assert false_sub <= 3  # of about 60 waypoints where the hand stops for an instant


def test_short_pauses_are_subgoals_and_hesitations_are_not() -> None:
    """0.52-0.58 s pauses (the real tutor's shortest) and 0.28 s hesitations (its longest):
    the rule before (0.6 s at 0.04 m/s over 0.8 s) missed most such pauses; a shorter
    pause_min_s (0.45 s) finds them all but takes 2 of these hesitations for pauses."""
    model = sy.TutorModel(pause_s=None, max_hesitations=2, hesitation_s=(0.28, 0.28))
    missed = taken = n_hes = 0
    for seed in range(20):
        tr = sy.tutor_track(FIG8, [0.52, 0.58, 0.52, 0.55, 0.0], durations=1.6,
                            out_of_view_end=True, model=model, seed=seed)
        det = [(q["t0"], q["t1"]) for q in segment(tr.t, tr.position, tr.visible)["pauses"]]
        m = match_pauses(det, [(a, b) for a, b, _ in tr.pauses])
        missed += m["n_true"] - m["tp"]
        n_hes += len(tr.hesitations)
        taken += sum(any(min(b, h1) > max(a, h0) for h0, h1 in tr.hesitations)
                     for a, b in det)
    assert n_hes >= 20 and taken == 0
    assert missed <= 10, missed  # of 80 sub-goal pauses


def test_a_jolt_inside_a_pause_does_not_split_it() -> None:
    """An occlusion moves the perceived centre by 1.5 cm for 0.3 s in the middle of a
    pause: without the merge the pause breaks into two, both too short."""
    tr = sy.tutor_track(FIG8[:2], [0.9, 0.0], model=sy.IDEAL, seed=2)
    a, b, _ = tr.pauses[1]
    p = tr.position.copy()
    jolt = (tr.t > (a + b) / 2 - 0.15) & (tr.t < (a + b) / 2 + 0.15)
    p[jolt] += [0.0, 0.015, 0.0]
    kinds = [q["kind"] for q in segment(tr.t, p, tr.visible)["pauses"]]
    assert kinds == ["initial", "subgoal", "final"]
    split = segment(tr.t, p, tr.visible, PauseParams(merge_gap_s=0.0))
    assert [q["kind"] for q in split["pauses"]] != kinds


def test_noise_needs_the_smoothing() -> None:
    """Without the window fit the 1 cm noise breaks every pause apart: the test can fail."""
    t, p, v, truth = sy.track(FIG8[:3], [1.0, 1.0, 0.0], seed=5)
    raw = segment(t, p, v, PauseParams(smooth_s=0.1))
    assert len(raw["pauses"]) < len(truth)
    assert len(segment(t, p, v)["pauses"]) == len(truth)


def test_no_pause_falls_back_to_an_intermediate_state() -> None:
    t, p, v, _ = sy.track([(0.0, 0.1, 0.15), (0.0, -0.2, 0.0)], [0.0, 0.0], seed=1)
    out = segment(t, p, v, PauseParams(seed=4, n_candidates=5))
    assert [q["kind"] for q in out["pauses"]] == ["initial", "final"]
    assert len(out["candidates"]) == 5 and "random" in out["fallback"]
    assert len(out["subgoals"]) == 2
    assert any(out["subgoals"][0] is c for c in out["candidates"])
    ts = [c["t"] for c in out["candidates"]]
    assert out["pauses"][0]["t1"] < ts[0] < ts[-1] < out["pauses"][1]["t0"]


def test_bad_tracks_name_the_field() -> None:
    t = np.arange(10) / 30
    with pytest.raises(BadRequest) as info:
        segment(t, np.zeros((10, 2)), np.ones(10, bool))
    assert info.value.field == "position"
    with pytest.raises(BadRequest) as info:
        segment(t[::-1], np.zeros((10, 3)), np.ones(10, bool))
    assert info.value.field == "t"
    with pytest.raises(BadRequest) as info:
        segment(t, np.zeros((10, 3)), np.ones(9, bool))
    assert info.value.field == "visible"


def _from_demo(demo: dict, seed: int) -> tuple:
    wps = demo["waypoints"]
    return sy.track([tuple(w["move"]) for w in wps], [w["pause"] for w in wps],
                    initial=demo["initial_pause"], final=demo["final_pause"],
                    seg_s=[w["duration"] for w in wps], seed=seed,
                    out_of_view_end=bool(wps[-1].get("out_of_view")))


def test_the_projects_demonstrations() -> None:
    """The bundled fig8 file and the seeded random demos, as tracks."""
    from services.contracts.demo import load_demo
    from services.evaluation.random_demos import random_demo

    t, p, v, truth = _from_demo(load_demo("fig8"), 0)
    out = segment(t, p, v)
    assert len(out["subgoals"]) == 5 and out["subgoals"][-1]["visible"] is False
    f1 = []
    for seed in range(12):
        t, p, v, truth = _from_demo(random_demo(seed, True), seed)
        out = segment(t, p, v)
        f1.append(match_pauses([(q["t0"], q["t1"]) for q in out["pauses"]],
                               [(a, b) for a, b, _ in truth])["f1"])
        t, p, v, _ = _from_demo(random_demo(seed, False), seed)
        assert not any(q["kind"] == "subgoal" for q in segment(t, p, v)["pauses"]), seed
    assert np.mean(f1) >= 0.95, f1
