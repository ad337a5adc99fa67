"""The curriculum's report holds both halves beside the paper (from its stages' values)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from orchestrator.cli.curriculum import curriculum_lines, curriculum_results, scoring_objects


def _ep(success: bool, lifted: bool) -> dict:
    return {"success": success, "lifted": lifted, "object": "mug", "yaw_deg": 45.0}


def _det(obj: str, which: str, pred: list[int], gt: list[int]) -> dict:
    p, g = np.array(pred, bool), np.array(gt, bool)
    tp, fp, fn = int((p & g).sum()), int((p & ~g).sum()), int((~p & g).sum())
    prec = tp / (tp + fp) if tp + fp else 0.0
    rec = tp / (tp + fn) if tp + fn else 0.0
    f1 = 2 * prec * rec / (prec + rec) if prec + rec else 0.0
    return {"object": obj, "set": which, "yaw_deg": 30.0, "handle": p, "gt_handle": g,
            "tau": 0.1, "precision": prec, "recall": rec, "f1": f1, "tp": tp, "fp": fp,
            "fn": fn}


def test_both_halves_are_in_the_report_lines() -> None:
    values = {
        "guided-grasp": {"episodes": [_ep(True, True), _ep(True, True), _ep(False, True)]},
        "train-handles": {"detections": [_det("mug", "training", [1, 1, 0, 0], [1, 0, 0, 0]),
                                         _det("pan", "novel", [1, 0, 0, 0], [1, 1, 0, 0])]},
        "autonomous-grasp": {"evaluation": [_ep(True, True)] * 3 + [_ep(False, False)] * 2},
        "imitate": {},
    }
    top = {"ran": {"guided-grasp": 10.0}, "skipped": []}
    results = curriculum_results(top, values, 100.0)
    results["grasp_mode"] = "retarget"
    assert results["guided"]["lifted"] == 3 and results["guided"]["successes"] == 2
    assert results["autonomous"]["lifted"] == 3 and results["autonomous"]["n"] == 5
    assert set(results["handles"]) == {"training", "novel"}
    text = "\n".join(curriculum_lines(results))
    assert "## Both halves, beside the paper" in text
    assert "guided grasps lifted (ground truth) | 6/6 | 3/3" in text
    assert "handle-voxel F1, novel objects" in text and "handle-voxel F1, training" in text
    assert "autonomous grasps, mug in 5 orientations, retarget" in text and "3/5" in text
    assert "learning curve" in text


def test_the_curriculum_scores_the_taught_objects_and_the_novel_handled_ones() -> None:
    objs = scoring_objects(SimpleNamespace(objects=(), object="mug"))
    sets = {o["object"]: o["set"] for o in objs}
    assert sets["mug"] == "training" and sets["pan"] == "novel" and "box" not in sets
    assert all(o["yaw"] == 30.0 for o in objs)


def test_the_explore_report_compares_predicted_with_actual_displacements(tmp_path) -> None:
    from orchestrator.cli.imitation import effect_rows
    from orchestrator.pictures import fig_effects
    from services.contracts.state import POS
    from services.imitation import synthetic as sy
    from services.models.effects import EffectModel

    f0, behavior, rho, f1 = sy.samples(30, seed=3)
    model = EffectModel().fit(f0, behavior, rho, f1)
    samples = [{"behavior": str(b), "f0": a, "rho_f": r, "f1": c}
               for a, b, r, c in zip(f0, behavior, rho, f1, strict=True)]
    rows = effect_rows(samples, {"model": model.to_dict()})
    assert len(rows) == len(samples)
    actual = np.array([r["actual"] for r in rows])
    assert np.allclose(actual, f1[:, POS] - f0[:, POS])
    err = np.linalg.norm(np.array([r["predicted"] for r in rows]) - actual, axis=1)
    assert np.median(err) < 0.05  # in-sample: the fit follows its own samples
    assert effect_rows(samples, None) == []
    assert fig_effects(tmp_path / "e.png", rows).stat().st_size > 5000


def test_a_curve_measured_in_the_curriculum_is_in_its_report() -> None:
    values = {"guided-grasp": {"episodes": [_ep(True, True)] * 2,
                               "curve": [{"trials": 1, "rate": 0.2, "k": 1, "n": 5},
                                         {"trials": 2, "rate": 0.8, "k": 4, "n": 5}]}}
    results = curriculum_results({"ran": {}, "skipped": []}, values, 10.0)
    text = "\n".join(curriculum_lines(results))
    assert "1: 1/5, 2: 4/5" in text
    assert "trials to 80 % autonomous success, scaffolded | (not measured) | 2" in text
