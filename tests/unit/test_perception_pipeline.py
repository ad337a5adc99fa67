"""Every step of the perception pipeline on analytic frames with known geometry."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from services.common.errors import ConfigError
from services.perception import pipeline as P
from services.perception import synthetic as S
from services.perception.config import PerceptionConfig

CFG = PerceptionConfig()
CAM = S.Camera()


def frame(shapes, noise=0.0, seed=0, table=True):
    return S.render(CAM, shapes, table=S.table_box() if table else None, noise_m=noise, seed=seed)


def run(shapes, noise=0.0, seed=0, cfg=CFG, transform=CAM.pose):
    r, a = frame(shapes, noise, seed)
    return P.process_frame(r, a, CAM.intrinsics, cfg, transform)


def test_config_validation_names_the_field():
    with pytest.raises(ConfigError) as e:
        PerceptionConfig(median_ksize=4)
    assert e.value.field == "median_ksize"
    with pytest.raises(ConfigError) as e:
        PerceptionConfig(jump_m=float("nan"))
    assert e.value.field == "jump_m"
    with pytest.raises(ConfigError):
        PerceptionConfig(table_x_min_m=1.0, table_x_max_m=0.5)


def test_black_removal():
    rng = np.array([[1.0, 1.0, 0.0, 1.0]], np.float32)
    amp = np.array([[5000, 100, 5000, 2000]], np.uint16)
    assert P.remove_black(rng, amp, 2000).tolist() == [[True, False, False, True]]
    r, a = frame([], table=True)
    assert (r > 0).sum() > 1000  # the table is in view ...
    assert not P.remove_black(r, a, CFG.min_amplitude).any()  # ... and all of it is black


def test_region_of_interest_window_and_range():
    r = np.full((144, 176), 1.0, np.float32)
    r[0, 0] = 9.0
    valid = np.ones_like(r, bool)
    cfg = dataclasses.replace(CFG, roi_row_min=10, roi_row_max=100, roi_col_min=5,
                              roi_col_max=50, max_range_m=5.0)
    out = P.region_of_interest(valid, r, cfg)
    assert out.sum() == 90 * 45
    assert out[10:100, 5:50].all()
    assert not P.region_of_interest(valid, r, CFG)[0, 0]


def test_boundary_mask_marks_jumps_and_outline():
    d = np.zeros((6, 8), np.float32)
    d[:, :4] = 1.0
    d[:, 4:] = 1.05  # a 5 cm step between columns 3 and 4
    valid = np.ones_like(d, bool)
    b = P.boundary_mask(d, valid, 0.02, at_invalid=True)
    assert b[:, 3].all() and b[:, 4].all()
    assert not b[:, [0, 1, 2, 5, 6, 7]].any()  # the image border is not a jump
    d2 = d.copy()
    d2[:, 4:] = 1.01  # 1 cm: same surface
    assert not P.boundary_mask(d2, valid, 0.02).any()
    valid[2, 6] = False  # a removed pixel: its 4-neighbours are outline
    b = P.boundary_mask(d2, valid, 0.02, at_invalid=True)
    assert b[1, 6] and b[3, 6] and b[2, 5] and b[2, 7] and not b[2, 6] and not b[1, 5]
    assert not P.boundary_mask(d2, valid, 0.02, at_invalid=False).any()


def test_labelling_removes_boundary_pixels():
    r, a = frame([S.Box((0.5, -0.05, 0.0), (0.6, 0.05, 0.1))])
    valid = P.region_of_interest(P.remove_black(r, a, CFG.min_amplitude), r, CFG)
    labels, n, removed = P.label_components(r, valid, CFG)
    assert n == 1
    obj = valid.sum()
    kept = (labels > 0).sum()
    assert 0.5 * obj < kept < obj
    assert not (labels > 0)[removed].any()
    # no kept pixel touches a removed pixel (the outline is gone)
    lab = labels > 0
    outside = ~valid
    assert not (lab[1:] & outside[:-1]).any() and not (lab[:-1] & outside[1:]).any()
    assert not (lab[:, 1:] & outside[:, :-1]).any() and not (lab[:, :-1] & outside[:, 1:]).any()


def test_jump_splits_touching_but_separated_objects():
    # a low box in front of a taller one (the camera looks along +y): adjacent in the
    # image, 5 cm apart in depth
    shapes = [S.Box((0.55, -0.13, 0.0), (0.65, -0.05, 0.06)),
              S.Box((0.55, 0.0, 0.0), (0.65, 0.07, 0.14))]
    r, a = frame(shapes)
    valid = P.remove_black(r, a, CFG.min_amplitude)
    n_touching = P.label_components(r, valid, dataclasses.replace(CFG, jump_m=1.0))[1]
    assert n_touching == 1  # without a depth criterion they are one blob
    for seed in range(3):
        res = run(shapes, noise=0.01, seed=seed)
        assert len(res.objects) == 2
        ys = sorted(o.center[1] for o in res.objects)
        assert abs(ys[0] + 0.09) < 0.025 and abs(ys[1] - 0.035) < 0.025


def test_noise_does_not_fragment_one_object():
    for seed in range(5):
        res = run([S.Cylinder(0.6, 0.0, 0.05, 0.0, 0.15)], noise=0.01, seed=seed)
        assert len(res.objects) == 1


def test_min_component_size():
    r, a = frame([S.Cylinder(0.6, 0.0, 0.03, 0.0, 0.08)])
    res = P.process_frame(r, a, CAM.intrinsics, CFG, CAM.pose)
    assert len(res.objects) == 1
    big = dataclasses.replace(CFG, min_component_px=res.objects[0].n_points + 1)
    assert P.process_frame(r, a, CAM.intrinsics, big, CAM.pose).objects == []


def test_filters_smooth_inside_objects_and_never_mix_them():
    h, w = 40, 60
    rng = np.random.default_rng(0)
    r = np.full((h, w), 1.0, np.float32)
    r[:, 30:] = 0.6
    r += rng.normal(0, 0.01, r.shape).astype(np.float32)
    r[10, 10] = 1.5  # a spike the median must remove
    labels = np.zeros((h, w), np.int32)
    labels[:, :30] = 1
    labels[:, 30:] = 2
    flat, out = P.filter_objects(r, labels, 5, 5, 1.0)
    assert flat.size == h * w
    img = out.reshape(h, w)
    assert img[:, :30].max() < 0.95 + 0.1 and img[:, :30].min() > 0.95
    assert img[:, 30:].max() < 0.65  # never pulled toward the other object
    assert abs(img[10, 10] - 1.0) < 0.02
    assert img[5:-5, 5:25].std() < 0.004  # noise 1 cm -> a few mm
    only_med = P.filter_objects(r, labels, 5, 1, 1.0)[1].reshape(h, w)
    assert only_med[5:-5, 5:25].std() < 0.006
    none = P.filter_objects(r, labels, 1, 1, 1.0)[1]
    np.testing.assert_array_equal(none, r.ravel())


def test_masked_median_is_the_median_of_the_object_pixels():
    r = np.arange(25, dtype=np.float32).reshape(5, 5)
    labels = np.zeros((5, 5), np.int32)
    labels[:, :3] = 1
    labels[:, 3:] = 2
    flat, out = P.filter_objects(r, labels, 5, 1, 1.0)
    img = out.reshape(5, 5)
    own = r[:, :3].ravel()  # centre pixel sees all of object 1 (15 values)
    assert img[2, 1] == np.sort(own)[7]
    assert img[2, 4] == np.sort(r[:, 3:].ravel())[4]


def test_point_cloud_geometry_matches_intrinsics():
    fx, fy, cx, cy = 200.0, 210.0, 87.5, 71.5
    rays = P.unit_rays(fx, fy, cx, cy, (144, 176))
    assert np.allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-6)
    flat = np.array([0, 71 * 176 + 87, 143 * 176 + 175])
    rng = np.array([2.0, 1.5, 1.0], np.float32)
    pts = P.point_cloud(flat, rng, rays)
    for (v, u), p, r in zip([(0, 0), (71, 87), (143, 175)], pts, rng, strict=True):
        d = np.array([(u - cx) / fx, (v - cy) / fy, 1.0])
        np.testing.assert_allclose(p, r * d / np.linalg.norm(d), atol=1e-6)
    # a fronto-parallel plane at z = 1 m, rendered as radial ranges, comes back flat
    rays64 = rays.astype(np.float64)
    radial = (1.0 / rays64[:, 2]).astype(np.float32)
    cloud = P.point_cloud(np.arange(rays.shape[0]), radial, rays)
    assert np.abs(cloud[:, 2] - 1.0).max() < 1e-5


def test_transform_and_workspace_box():
    pts = np.array([[0.0, 0.0, 1.0]], np.float32)
    tf = np.eye(4)
    tf[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]
    tf[:3, 3] = [0.1, 0.2, 0.3]
    np.testing.assert_allclose(P.to_frame(pts, tf), [[1.1, 0.2, 0.3]], atol=1e-6)
    assert P.to_frame(pts, None) is pts
    box = np.array([[0.5, 0, 0.002], [0.5, 0, 0.05], [0.1, 0, 0.05], [0.5, 0.7, 0.05],
                    [0.5, 0, 0.7]])
    assert P.workspace_box(box, CFG).tolist() == [False, True, False, False, False]


def test_voxelisation():
    pts = np.array([[0.001, 0.001, 0.001], [0.009, 0.002, 0.003], [0.011, 0.0, 0.0],
                    [0.5, 0.5, 0.5]], np.float32)
    obj = np.array([0, 0, 0, 1])
    objs = P.object_features(pts, obj, np.arange(4), 0.01, 1)
    assert [o.n_points for o in objs] == [3, 1]
    assert objs[0].n_voxels == 2
    np.testing.assert_allclose(
        sorted(map(tuple, objs[0].voxels)), [(0.005, 0.005, 0.005), (0.015, 0.005, 0.005)],
        atol=1e-6)
    np.testing.assert_allclose(objs[1].voxels, [[0.505, 0.505, 0.505]], atol=1e-6)
    np.testing.assert_allclose(objs[0].min, [0.001, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(objs[0].max, [0.011, 0.002, 0.003], atol=1e-6)
    np.testing.assert_allclose(objs[0].extent, objs[0].max - objs[0].min)
    assert P.object_features(pts, obj, np.arange(4), 0.01, 2)[0].n_points == 3
    assert len(P.object_features(pts, obj, np.arange(4), 0.01, 2)) == 1
    # negative coordinates floor correctly
    neg = P.object_features(np.array([[-0.001, -0.015, 0.0]], np.float32), np.array([0]),
                            np.arange(1), 0.01, 1)
    np.testing.assert_allclose(neg[0].voxels, [[-0.005, -0.015, 0.005]], atol=1e-6)


def test_voxels_cover_the_surface_of_a_box():
    res = run([S.Box((0.5, -0.05, 0.0), (0.6, 0.05, 0.1))], noise=0.01)
    (o,) = res.objects
    assert o.voxels.dtype == np.float32 and o.points.dtype == np.float32
    assert o.n_voxels == len(np.unique(np.floor(o.points / 0.01), axis=0))
    # all voxels lie near the box's surface
    assert o.voxels[:, 2].max() < 0.12 and o.voxels[:, 2].min() > 0.0


@pytest.mark.parametrize("shape,xy", [
    (S.Box((0.5, -0.05, 0.0), (0.6, 0.05, 0.12)), (0.55, 0.0)),
    (S.Cylinder(0.7, 0.15, 0.05, 0.0, 0.15), (0.7, 0.15)),
    (S.Cylinder(0.45, -0.2, 0.04, 0.0, 0.1), (0.45, -0.2)),
])
def test_centre_accuracy_in_robot_frame(shape, xy):
    errs = []
    for seed in range(3):
        res = run([shape], noise=0.01, seed=seed)
        assert res.frame == "robot" and len(res.objects) == 1
        o = res.objects[0]
        errs.append(np.hypot(o.center[0] - xy[0], o.center[1] - xy[1]))
        assert o.min[2] >= CFG.table_z_m + CFG.roi_min_height_m - 1e-6
    assert max(errs) < 0.02


def test_camera_frame_before_calibration_and_table_roi_after():
    shapes = [S.Box((0.5, -0.05, 0.0), (0.6, 0.05, 0.1)),
              S.Box((0.12, -0.05, 0.0), (0.2, 0.05, 0.1))]  # off the table, near the robot
    cam_res = run(shapes, transform=None)
    assert cam_res.frame == "camera"
    rob_res = run(shapes)
    assert len(cam_res.objects) == 2 and len(rob_res.objects) == 1
    # the same object, two frames: camera-frame centre maps onto the robot-frame one
    o_cam = min(cam_res.objects, key=lambda o: np.linalg.norm(
        P.to_frame(o.center[None].astype(np.float32), CAM.pose)[0] - [0.55, 0, 0.05]))
    mapped = P.to_frame(o_cam.points, CAM.pose)
    assert np.abs(np.median(mapped, axis=0) - np.median(rob_res.objects[0].points, axis=0)
                  ).max() < 0.01


def test_labels_image_and_timings():
    res = run([S.Cylinder(0.6, 0.0, 0.05, 0.0, 0.15)], noise=0.01)
    assert res.labels.shape == (144, 176)
    assert (res.labels == 1).sum() == res.objects[0].n_points
    assert set(P.STEPS) <= set(res.timings_ms) and res.timings_ms["total"] > 0


def test_empty_and_bad_frames():
    r = np.zeros((144, 176), np.float32)
    a = np.zeros((144, 176), np.uint16)
    res = P.process_frame(r, a, CAM.intrinsics, CFG, CAM.pose)
    assert res.objects == [] and res.labels.max() == 0
    with pytest.raises(ValueError, match="amplitude"):
        P.process_frame(r, a[:10], CAM.intrinsics, CFG)
    with pytest.raises(ValueError, match="fx"):
        P.process_frame(r, a, (0.0, 1.0, 1.0, 1.0), CFG)


def test_parts_touching_in_space_merge_separated_ones_do_not():
    rng = np.random.default_rng(0)
    body = rng.uniform([0, 0, 0], [0.08, 0.08, 0.1], (400, 3))
    handle = rng.uniform([0.09, 0.03, 0.03], [0.12, 0.05, 0.07], (60, 3))  # 1 cm from body
    far = rng.uniform([0.3, 0, 0], [0.35, 0.05, 0.05], (80, 3))
    pts = np.r_[body, handle, far].astype(np.float32)
    obj = np.r_[np.full(400, 4), np.full(60, 9), np.full(80, 2)]
    merged = P.merge_close(pts, obj, 0.02)
    assert len(set(merged[:400])) == 1 and merged[400] == merged[0]
    assert merged[-1] != merged[0]
    assert len(set(P.merge_close(pts, obj, 0.005))) == 3
    # in a frame: a box with a bar standing 1 cm in front of it is one object
    shapes = [S.Box((0.50, -0.06, 0.0), (0.58, 0.06, 0.12)),
              S.Box((0.59, -0.015, 0.03), (0.61, 0.015, 0.09))]
    assert len(run(shapes, noise=0.01).objects) == 1
    no_merge = dataclasses.replace(CFG, merge_gap_m=0.0)
    assert len(run(shapes, noise=0.01, cfg=no_merge).objects) >= 1


def test_small_part_joins_the_larger_object_next_to_it():
    """A handle seen apart from its body (4 cm gap, above the table) is part of the body."""
    body = S.Cylinder(0.6, 0.0, 0.05, 0.0, 0.13)
    handle = S.Box((0.57, -0.11, 0.03), (0.63, -0.09, 0.10))  # 4 cm in front of the body
    far = S.Box((0.85, 0.15, 0.10), (0.91, 0.21, 0.16))  # small but far from everything
    r, a = frame([body, handle, far])
    apart = P.process_frame(r, a, CAM.intrinsics, dataclasses.replace(CFG, attach_m=0.0),
                            CAM.pose)
    joined = P.process_frame(r, a, CAM.intrinsics, CFG, CAM.pose)
    assert len(apart.objects) == 3
    assert len(joined.objects) == 2
    big = max(joined.objects, key=lambda o: o.n_points)
    assert big.min[1] < -0.085  # the handle's points are in the body's object
