"""``scaffold sweep`` without processes: figures, statistics and plots."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from orchestrator import stats, sweep
from tests.unit.sweep_trials import _result, _trials

# --- figures and statistics -----------------------------------------------------------


def grasp_doc(k: int, lifted: int, n: int = 6, wall: float = 50.0,
              curve: list[tuple[int, float]] | None = None) -> dict[str, Any]:
    return {"tree": "guided-grasp", "status": "SUCCESS", "wall_s": wall, "object": "mug",
            "n": n, "successes": k, "lifted": lifted, "episodes": [],
            "curve": [{"trials": x, "rate": r, "n": 5} for x, r in (curve or [])],
            "run_dir": "/x"}


def test_grasp_figures_and_generic_fallback() -> None:
    ms = {m.name: m for m in sweep.extract("guided-grasp", grasp_doc(5, 4, curve=[(2, .2)]))}
    assert set(ms) == {"judged", "lifted", "wall_s", "curve"}  # n/successes are not values
    assert (ms["judged"].k, ms["judged"].n, ms["lifted"].k) == (5, 6, 4)
    assert ms["curve"].points == ((2.0, 0.2),)
    assert ms["wall_s"].value == 50.0
    odd = {m.name: m for m in sweep.extract("some-new-stage", {
        "tree": "x", "status": "SUCCESS", "score": 1.5, "ok": True, "name": "s", "nan": None})}
    assert set(odd) == {"score", "ok"}
    assert odd["score"].kind == "value" and (odd["ok"].kind, odd["ok"].k, odd["ok"].n) == (
        "rate", 1, 1)


def test_other_stage_figures() -> None:
    cal = {m.name: m.value for m in sweep.extract("calibrate", {
        "status": "SUCCESS", "wall_s": 40.0,
        "calibration": {"camera": {"rms_m": 0.0025, "max_m": 0.005},
                        "wrench": {"rms_force_n": 0.01, "rms_torque_nm": 0.001}}})}
    assert cal["camera_rms_mm"] == pytest.approx(2.5) and cal["wall_s"] == 40.0
    assert cal["wrench_rms_force_n"] == 0.01
    imit = {m.name: m for m in sweep.extract("imitate", {
        "tree": "imitate", "success": True, "errors_cm": [1.0, None, 3.0], "plan": [{}, {}]})}
    assert (imit["success"].k, imit["success"].n) == (1, 1)
    assert imit["error_mean_cm"].value == 2.0 and imit["error_max_cm"].value == 3.0
    assert imit["plan_steps"].value == 2
    ev = {m.name: m for m in sweep.extract("imitation-eval", {
        "wall_s": 9.0, "pause_f1_pooled": 1.0, "n_demos": 2, "success_with_pauses": 0.5,
        "rows": [{"pauses": True, "success": True}, {"pauses": True, "success": False},
                 {"pauses": False, "success": False}, {"pauses": False, "success": None}]})}
    assert (ev["success_with_pauses"].k, ev["success_with_pauses"].n) == (1, 2)
    assert (ev["success_continuous"].k, ev["success_continuous"].n) == (0, 1)
    assert ev["pause_f1_pooled"].value == 1.0 and ev["n_demos"].value == 2
    cur = {m.name: m for m in sweep.extract("curriculum", {
        "wall_s": 449.0, "stages": [{"stage": "calibrate", "ran": True, "wall_s": 36.0},
                                    {"stage": "explore", "ran": False, "wall_s": 0.0}],
        "guided": {"n": 6, "successes": 6}, "imitate": {"success": False,
                                                        "errors_cm": [2.0]}})}
    assert "wall_s[calibrate]" in cur and "wall_s[explore]" not in cur
    assert (cur["guided_judged"].k, cur["imitate_success"].k) == (6, 0)


def test_rates_get_pooled_wilson_and_per_seed_t(tmp_path: Path) -> None:
    trials = _trials(tmp_path, seeds=[1, 2, 3, 4])
    docs = {trials[0].trial_id: {"guided-grasp": grasp_doc(4, 3, curve=[(2, .2), (4, .6)])},
            trials[1].trial_id: {"guided-grasp": grasp_doc(5, 5, curve=[(2, .4), (4, .8)])},
            trials[2].trial_id: {"guided-grasp": grasp_doc(6, 6, curve=[(2, .2), (4, 1.0)])},
            trials[3].trial_id: {"guided-grasp": grasp_doc(0, 0)}}
    results = {t.trial_id: _result(t) for t in trials[:3]}
    results[trials[3].trial_id] = _result(trials[3], "failed", failed_stage="guided-grasp")
    figs = {f["id"]: f for f in sweep.summarise_figures(trials, results, docs)}
    judged = figs["guided-grasp:judged"]
    assert [e["seed"] for e in judged["per_seed"]] == [1, 2, 3]  # the failed trial is out
    assert judged["pooled"] == stats.wilson(15, 18).to_dict()
    assert judged["interval"] == stats.t_interval([4 / 6, 5 / 6, 1.0]).to_dict()
    assert judged["mean"] == pytest.approx(0.8333333)
    assert figs["guided-grasp:lifted"]["pooled"] == stats.pooled_rate([3, 5, 6],
                                                                      [6, 6, 6]).to_dict()
    wall = figs["guided-grasp:wall_s"]
    assert wall["kind"] == "value" and wall["interval"]["method"] == "t"
    pts = {p["x"]: p for p in figs["guided-grasp:curve"]["points"]}
    assert pts[4.0]["values"] == [0.6, 0.8, 1.0]
    assert pts[4.0]["interval"] == stats.t_interval([0.6, 0.8, 1.0]).to_dict()
    assert pts[2.0]["mean"] == pytest.approx(0.8 / 3)
    done = figs["guided-grasp:completed"]  # completion counts the failure
    assert [e["k"] for e in done["per_seed"]] == [1, 1, 1, 0]
    assert done["pooled"] == stats.wilson(3, 4).to_dict()


def test_a_stage_that_completed_counts_even_if_a_later_one_failed(tmp_path: Path) -> None:
    a, b = _trials(tmp_path, seeds=[1, 2], stages=("guided-grasp", "autonomous-grasp"))
    docs = {a.trial_id: {"guided-grasp": grasp_doc(6, 6),
                         "autonomous-grasp": dict(grasp_doc(4, 3, n=5), tree="autonomous")},
            b.trial_id: {"guided-grasp": grasp_doc(3, 2)}}
    results = {a.trial_id: _result(a),
               b.trial_id: _result(b, "failed", failed_stage="autonomous-grasp")}
    figs = {f["id"]: f for f in sweep.summarise_figures([a, b], results, docs)}
    assert [e["k"] for e in figs["guided-grasp:judged"]["per_seed"]] == [6, 3]
    assert [e["k"] for e in figs["autonomous-grasp:judged"]["per_seed"]] == [4]
    assert [e["k"] for e in figs["autonomous-grasp:completed"]["per_seed"]] == [1, 0]
    assert list(figs)[:2] == ["guided-grasp:completed", "guided-grasp:judged"]  # by stage


def test_figures_are_per_grid_point(tmp_path: Path) -> None:
    trials = _trials(tmp_path, seeds=[1, 2], grid={"orientations": ["3", "6"]})
    docs = {t.trial_id: {"guided-grasp": grasp_doc(int(dict(t.grid)["orientations"]) - 1, 0,
                                                   n=int(dict(t.grid)["orientations"]))}
            for t in trials}
    figs = sweep.summarise_figures(trials, {t.trial_id: _result(t) for t in trials}, docs)
    judged = {f["grid_label"]: f for f in figs if f["name"] == "judged"}
    assert set(judged) == {"orientations=3", "orientations=6"}
    assert judged["orientations=6"]["pooled"]["mean"] == pytest.approx(10 / 12)
    assert len(judged["orientations=3"]["per_seed"]) == 2


def test_plots_survive_an_interval_a_rounding_error_past_its_mean(tmp_path) -> None:
    """59/60 over ten seeds once put the t interval's low 2e-16 above the mean; the plot
    must still be drawn (and with it the summary's PNG)."""
    from orchestrator.sweep import write_plots

    iv = {"mean": 1.0, "low": 1.0000000000000002, "high": 1.0000000000000002, "n": 3,
          "method": "t"}
    fig = {"id": "guided-grasp:judged", "stage": "guided-grasp", "name": "judged",
           "kind": "rate", "grid_label": "-", "grid": {}, "interval": iv, "pooled": iv,
           "per_seed": [{"seed": 100 + i, "k": 6, "n": 6, "rate": 1.0} for i in range(3)]}
    val = dict(fig, name="wall_s", kind="value", per_seed=[{"seed": 100, "value": 1.0}])
    paths = write_plots(tmp_path, [fig, val])
    assert [p.name for p in paths] == ["success_rates.png", "values.png"]
    assert all(p.stat().st_size > 1000 for p in paths)


def test_grasp_and_detector_figures_carry_truth_agreement_and_the_paper_detector() -> None:
    from orchestrator.sweep import grasp_figures, train_figures

    doc = {"n": 5, "successes": 3, "lifted": 2, "agreement": 0.8, "unreachable": 1,
           "episodes": [{"lifted": True}, {"lifted": True}, {"lifted": False},
                        {"lifted": False}, {"lifted": False}]}
    by = {m.name: m for m in grasp_figures(doc)}
    assert (by["lifted"].k, by["lifted"].n) == (2, 5)
    assert (by["agreement"].k, by["agreement"].n) == (4, 5)
    assert (by["unreachable"].k, by["unreachable"].n) == (1, 5)
    t = {m.name: m for m in train_figures({"sets": {"novel": {
        "f1": 0.8, "precision": 0.7, "recall": 0.9, "compare": {"f1": 0.4}}}})}
    assert t["f1[novel]"].value == 0.8 and t["compare_f1[novel]"].value == 0.4


def test_first_try_figures_with_and_without_retries() -> None:
    from orchestrator.sweep import grasp_figures

    with_tries = {"mode": "retarget", "n": 5, "lifted": 3, "first_try_lifted": 2,
                  "episodes": [{"tries": [{}]}]}
    old = {"mode": "retarget", "n": 5, "lifted": 3, "episodes": [{"lifted": True}]}
    guided = {"n": 3, "lifted": 3, "episodes": [{"lifted": True}]}
    first = [{m.name: m for m in grasp_figures(d)}.get("first_try_lifted")
             for d in (with_tries, old, guided)]
    assert (first[0].k, first[1].k) == (2, 3) and first[2] is None


def test_an_evaluation_over_objects_gives_per_object_and_reachable_figures() -> None:
    from orchestrator.sweep import extract

    doc = {"mode": "fit", "n": 6, "lifted": 2, "unreachable": 2, "first_try_lifted": 1,
           "by_object": {"pitcher": {"n": 3, "lifted": 2, "first_try_lifted": 1,
                                     "unreachable": 0},
                         "bucket": {"n": 3, "lifted": 0, "first_try_lifted": 0,
                                    "unreachable": 2}}}
    by = {m.name: m for m in extract("autonomous-grasp", doc)}
    assert (by["lifted_of_reachable"].k, by["lifted_of_reachable"].n) == (2, 4)
    assert (by["lifted[pitcher]"].k, by["lifted[pitcher]"].n) == (2, 3)
    assert (by["unreachable[bucket]"].k, by["unreachable[bucket]"].n) == (2, 3)
    assert "by_object" not in by
