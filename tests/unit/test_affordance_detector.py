"""The handle detector's maths on synthetic voxel sets (paper 2.4), contacts and regions."""

from __future__ import annotations

import numpy as np
import pytest

from services.affordance import detector as det
from services.affordance import synthetic as sy


def _samples(objs: list[sy.SyntheticObject], rng: np.random.Generator) -> list:
    out = []
    for o in objs:
        c = det.contacted_voxels(o.voxels, sy.finger_points(o, rng), 0.02)
        m = np.zeros(len(o.voxels), dtype=bool)
        m[c] = True
        out.append(det.TrainingSample(o.voxels, m))
    return out


def test_histograms_match_brute_force() -> None:
    rng = np.random.default_rng(0)
    v = (np.unique(rng.integers(0, 12, (400, 3)), axis=0) + 0.5) * 0.01
    got = det.distance_histograms(v, 0.05, 10)
    d = np.linalg.norm(v[:, None] - v[None], axis=2)
    want = np.zeros_like(got)
    for a in range(len(v)):  # the reference is deliberately naive
        for b in range(len(v)):
            k = int(d[a, b] / 0.005 + 1e-4)  # a distance on a bin edge goes up
            if a != b and k < 10:  # at delta (to rounding) is outside, as in ``< delta``
                want[a, k] += 1
    assert np.array_equal(got, want)


def test_similarity_by_hand() -> None:
    p_h = np.array([0.5, 0.3, 0.2, 0.0])
    p_v = np.array([[0.1, 0.2, 0.3, 0.4], [0.5, 0.3, 0.2, 0.0], [0.7, 0.1, 0.1, 0.1]])
    # cumulative p_h - p_v at s = 1/4, 2/4, 3/4: [0.4, 0.5, 0.4], [0, 0, 0], [-0.2, 0, 0.1]
    assert np.allclose(det.similarity(p_h, p_v), [0.5, 0.0, 0.1])
    p_b = np.array([0.25, 0.25, 0.25, 0.25])
    # sim_B, cumulative p_b - p_v: [.15, .2, .15] -> .2; [-.25, -.3, -.25] -> 0;
    # [-.45, -.3, -.15] -> 0
    assert np.allclose(det.scores(p_h, p_b, p_v), [0.3, 0.0, 0.1])
    assert det.scores(p_h, p_b, np.zeros((1, 4)))[0] == np.inf  # no neighbour: never handle


def test_choose_tau_separates_and_prf() -> None:
    s = np.array([0.0, 0.1, 0.2, 0.5, 0.6, 0.7])
    y = np.array([1, 1, 1, 0, 0, 0], dtype=bool)
    tau = det.choose_tau(s, y, "loeo-youden")
    assert 0.2 < tau < 0.5
    assert det.prf(s < tau, y) == (1.0, 1.0, 1.0)
    assert 0.2 < det.choose_tau(s, y, "loeo-f1") < 0.5


def test_p_h_and_p_b_differ_and_held_out_mug_is_found() -> None:
    rng = np.random.default_rng(3)
    train = [sy.mug(rng, yaw_deg=y, view=None) for y in (90, 120, 150, 180, 210, 240)]
    d = det.train(_samples(train, rng), delta_m=0.10, bins=20, smooth_m=0.035)
    ks = np.abs(np.cumsum(d.p_h - d.p_b)).max()
    assert ks > 0.04 and np.isclose(d.p_h.sum(), 1) and np.isclose(d.p_b.sum(), 1)
    assert d.metrics["loeo"] and "leave-one-experience-out" in d.tau_rule
    test = sy.mug(rng, yaw_deg=165, view=None)
    handle, score = d.classify(test.voxels)
    p, r, f = det.prf(handle, test.handle)
    assert f >= 0.75, (p, r, f)
    assert np.mean(handle[~test.handle]) < 0.1  # body voxels rejected
    # a handle region is found and it lies towards the true handle
    _, regs = det.regions(test.voxels, handle, test.center)
    assert regs and regs[0].offset[:2] @ test.handle_dir[:2] > 0.03


def test_half_shell_view_still_ranks_handles_lower() -> None:
    """One camera view is much harder: on the half-shell mug the score ranks barely above chance
    (measured AUC about 0.55); on a novel one-view bucket it still ranks handles first."""
    rng = np.random.default_rng(4)
    train = [sy.mug(rng, yaw_deg=y) for y in (90, 120, 150, 180, 210, 240)]
    d = det.train(_samples(train, rng), delta_m=0.06, bins=20, smooth_m=0.025)
    for obj in (sy.bucket(rng),):
        s = d.score(obj.voxels)
        ok = np.isfinite(s)
        h, b = s[ok & obj.handle], s[ok & ~obj.handle]
        auc = (h[:, None] < b[None, :]).mean()  # P(handle voxel scores below a body voxel)
        assert auc > 0.7, auc


def test_given_tau_and_single_experience_rule() -> None:
    rng = np.random.default_rng(5)
    s = _samples([sy.mug(rng, yaw_deg=180)], rng)
    d = det.train(s, tau=0.13)
    assert d.tau == 0.13 and d.tau_rule == "given"
    d1 = det.train(s)
    assert "in-sample" in d1.tau_rule and not d1.metrics["loeo"]
    with pytest.raises(ValueError):
        det.train([])
    back = det.HandleDetector.from_dict(d1.to_dict())
    assert np.array_equal(back.p_h, d1.p_h) and back.tau == d1.tau


def test_contacts_and_touch_region() -> None:
    v = (np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [10, 0, 0], [11, 0, 0], [20, 0, 0]])
         + 0.5) * 0.01
    pts = np.array([[0.015, 0.0, 0.0], [0.105, 0.0, 0.012]])
    idx = det.contacted_voxels(v, pts, 0.02)
    assert idx.tolist() == [0, 1, 2, 3, 4]
    assert det.contacted_voxels(v, np.zeros((0, 3)), 0.02).size == 0
    reg = det.touch_region(v, idx, np.zeros(3))
    assert reg is not None and reg.n == 3 and np.allclose(reg.offset, [0.015, 0.005, 0.005])


def test_regions_26_connectivity_largest_first() -> None:
    cells = np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2], [5, 5, 5], [6, 5, 5], [9, 9, 9]])
    v = (cells + 0.5) * 0.01
    label, regs = det.regions(v, np.ones(len(v), bool), np.zeros(3), min_voxels=2)
    assert [r.n for r in regs] == [3, 2]  # diagonal neighbours join; the singleton is dropped
    assert label.tolist() == [0, 0, 0, 1, 1, -1]
    # the KD-tree graph fallback agrees with the dense grid
    assert np.array_equal(det._labels_graph(cells)[:3], [0, 0, 0])
    empty_label, none = det.regions(v, np.zeros(len(v), bool), np.zeros(3))
    assert none == [] and (empty_label == -1).all()


def test_occlusion_aware_contacts_mark_the_visible_face_of_a_touched_bar() -> None:
    """A finger touching the hidden side of a 2 cm bar: the visible face counts as contacted."""
    # visible face of a bar at y = 0 (camera at y = -1 looking along +y); the bar is 2 cm
    # thick, the finger touches its far face at y = 0.02; a body face lies 5 cm aside in x
    face = np.array([[x, 0.0, z] for x in (0.0, 0.01, 0.02) for z in (0.0, 0.01, 0.02)])
    body = face + [0.05, 0.0, 0.0]
    voxels = np.vstack([face, body])
    touch = np.array([[0.01, 0.025, 0.01]])
    camera = np.array([0.01, -1.0, 0.01])
    plain = det.contacted_voxels(voxels, touch, 0.02)
    seen = det.contacted_voxels(voxels, touch, 0.02, camera, occlusion_m=0.03, ray_m=0.012)
    assert len(plain) < len(seen)
    assert set(seen.tolist()) <= set(range(len(face)))  # nothing of the body
    assert 4 in seen.tolist()  # the face voxel right in front of the touch
