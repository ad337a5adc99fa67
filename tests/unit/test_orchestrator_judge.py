"""The numpy the stages judge and score with: lift by perception, labels onto voxels, F1."""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator.stages.judge import (
    JudgeConfig,
    NothingSeen,
    contacted,
    gt_handle_voxels,
    judge_lift,
    pick_object,
    prf,
    touch_points,
    trials_to_reach,
)
from services.common.errors import ConfigError
from tests.unit.fake_stack import FakeStack, mug_voxels


def obj(center, zmin, n=100, visible=True) -> dict:
    c = np.asarray(center, dtype=np.float64)
    return {"id": 1, "center": c, "min": np.array([c[0] - 0.05, c[1] - 0.05, zmin]),
            "max": c + 0.05, "n_voxels": n, "visible": visible}


def test_lifted_when_the_perceived_bottom_rises() -> None:
    before = obj([0.6, 0.0, 0.05], 0.0)
    assert judge_lift(before, {"objects": [obj([0.61, 0.0, 0.15], 0.1)]})["success"]
    knocked = judge_lift(before, {"objects": [obj([0.7, 0.05, 0.03], 0.0)]})
    assert not knocked["success"] and knocked["rise_m"] == pytest.approx(0.0)
    gone = judge_lift(before, {"objects": []})
    assert not gone["success"] and not gone["seen"]
    far = judge_lift(before, {"objects": [obj([1.0, 0.3, 0.15], 0.1)]})
    assert not far["success"]  # something else, far away
    beside = judge_lift(before, {"objects": [obj([0.6, 0.0, 0.05], 0.0),
                                             obj([0.62, 0.0, 0.25], 0.15)]})
    assert not beside["success"] and beside["resting"]  # the hand rose, the mug stayed
    hidden = judge_lift(before, {"objects": [obj([0.6, 0.0, 0.15], 0.1, visible=False)]})
    assert not hidden["success"]  # a remembered (occluded) object is not evidence
    # the hand in front of a mug left standing hides its lower part: only the rim shows, its
    # bottom seems to rise, its top does not
    rim = {"id": 1, "center": np.array([0.6, 0.0, 0.09]), "min": np.array([0.55, -0.05, 0.08]),
           "max": np.array([0.65, 0.05, 0.10]), "n_voxels": 30, "visible": True}
    occluded = judge_lift(before, {"objects": [rim]})
    assert not occluded["success"] and occluded["top_rise_m"] < 0.03
    with pytest.raises(ConfigError):
        JudgeConfig(rise_m=0.0)


def test_pick_object_takes_the_largest_visible() -> None:
    snap = {"objects": [obj([0.5, 0, 0], 0, n=10), obj([0.6, 0, 0], 0, n=300),
                        obj([0.7, 0, 0], 0, n=900, visible=False)]}
    assert pick_object(snap)["n_voxels"] == 300
    with pytest.raises(NothingSeen):
        pick_object({"objects": []})


def test_touch_points_from_the_reply_or_fk_fallback() -> None:
    pts = touch_points({"points": np.ones((2, 3))})
    assert pts.shape == (2, 3)
    fk = {"touch_links": ["thumb_3", "index_3", "middle_3"],
          "fingers": np.arange(9.0).reshape(3, 3)}
    got = touch_points({"links": ["middle_3", "thumb_3"]}, fk)
    assert got.tolist() == [[0, 1, 2], [6, 7, 8]]
    assert touch_points(None).shape == (0, 3)


def test_contacted_voxels_within_radius() -> None:
    vox = np.array([[0, 0, 0], [0.01, 0, 0], [0.1, 0, 0]], dtype=np.float32)
    assert contacted(vox, np.array([[0.0, 0.0, 0.005]]), 0.015).tolist() == [0, 1]
    assert contacted(vox, np.zeros((0, 3)), 0.02).size == 0


def test_ground_truth_labels_project_onto_the_voxels() -> None:
    fake = FakeStack()
    for yaw in (0.0, 75.0, 210.0):
        fake.yaw = yaw
        vox, truth = mug_voxels(np.array([0.6, 0.0, 0.0]), yaw)
        labels = fake._sim_gt_labels({})
        frame = fake._sim_camera_capture({})
        cal = fake._perception_calibration({})["transform"]
        got = gt_handle_voxels(vox, vox, labels["handle"], labels["object"], 7, cal, frame)
        assert got.tolist() == truth.tolist(), yaw
        wrong_obj = gt_handle_voxels(vox, vox, labels["handle"], labels["object"], 3, cal,
                                     frame)
        assert wrong_obj.sum() == 0


def test_prf_and_trials_to_reach() -> None:
    m = prf(np.array([1, 1, 0, 0]), np.array([1, 0, 1, 0]))
    assert (m["precision"], m["recall"], m["f1"]) == (0.5, 0.5, 0.5)
    assert prf(np.zeros(3), np.zeros(3))["f1"] == 0.0
    assert trials_to_reach([(10, 0.2), (20, 0.8), (30, 1.0)]) == 20
    assert trials_to_reach([(10, 0.2)]) is None


def test_a_hidden_lift_is_judged_by_the_wrist_only_when_the_spot_is_empty() -> None:
    before = obj([0.6, 0.0, 0.05], 0.0)
    held = {"grasped": True, "lifted_by_force": True}
    hidden = judge_lift(before, {"objects": []}, felt=held)
    assert hidden["success"] and hidden["by_load"]
    assert not judge_lift(before, {"objects": []}, felt={"grasped": True,
                                                          "lifted_by_force": False})["success"]
    assert not judge_lift(before, {"objects": []}, felt={"grasped": False,
                                                          "lifted_by_force": True})["success"]
    # what perception still sees at the old place decides, whatever the wrist feels
    stayed = judge_lift(before, {"objects": [obj([0.6, 0.0, 0.05], 0.0)]}, felt=held)
    assert not stayed["success"] and not stayed["by_load"]


def test_fallback_region_is_the_lowest_scoring_connected_set() -> None:
    from orchestrator.stages.grasping import GraspConfig, fallback_regions

    body = np.stack(np.meshgrid(np.arange(10), np.arange(10), [0]), -1).reshape(-1, 3) * 0.01
    bar = np.c_[np.full(12, 0.2), np.arange(12) * 0.01, np.zeros(12)]
    speck = np.array([[0.05, 0.05, 0.05]])
    vox = np.r_[body, bar, speck]
    score = np.r_[np.linspace(0.2, 0.5, len(body)), np.linspace(0.12, 0.13, len(bar)), [0.11]]
    target = {"voxels": vox, "center": np.zeros(3)}
    regs = fallback_regions(target, {"score": score}, GraspConfig())
    assert len(regs) == 1 and regs[0]["fallback"]  # the bar; the lone speck is no region
    assert regs[0]["n"] >= 10 and np.isclose(regs[0]["offset"][0], 0.2)
    assert fallback_regions(target, {"score": score}, GraspConfig(fallback_fraction=0)) == []
    flat = fallback_regions(target, {"score": np.zeros(len(vox))}, GraspConfig())
    assert flat == []  # a flat score map singles nothing out
