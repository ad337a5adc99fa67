"""Camera-to-robot calibration: the rigid fit, its refusals, and the LED marker detector."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.perception import synthetic as S
from services.perception.calibration import (
    CalibrationError,
    check_transform,
    detect_marker,
    fit_rigid,
)
from services.perception.config import PerceptionConfig
from services.perception.pipeline import unit_rays

CFG = PerceptionConfig()
CAM = S.Camera()


def known_tf(seed=0):
    tf = np.eye(4)
    tf[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    tf[:3, 3] = [1.3, -0.45, 0.75]
    return tf


def test_fit_recovers_a_known_transform_with_noise():
    rng = np.random.default_rng(1)
    tf = known_tf()
    cam = rng.uniform(-0.3, 0.3, (12, 3)) + [0, 0, 1.0]
    rob = cam @ tf[:3, :3].T + tf[:3, 3]
    noisy = rob + rng.normal(0, 0.003, rob.shape)
    fit = fit_rigid(cam, noisy)
    assert fit.n == 12
    ang = Rotation.from_matrix(fit.transform[:3, :3] @ tf[:3, :3].T).magnitude()
    assert np.degrees(ang) < 1.0
    assert np.linalg.norm(fit.transform[:3, 3] - tf[:3, 3]) < 0.01
    assert 0.001 < fit.rms_m < 0.006 and fit.max_m >= fit.rms_m
    assert fit.residuals_m.shape == (12,)
    check_transform(fit.transform)
    exact = fit_rigid(cam, rob)
    np.testing.assert_allclose(exact.transform, tf, atol=1e-9)
    assert exact.rms_m < 1e-9


def test_fit_never_returns_a_reflection():
    rng = np.random.default_rng(2)
    cam = rng.uniform(-0.3, 0.3, (10, 3))
    mirrored = cam * [1, 1, -1]
    fit = fit_rigid(cam, mirrored)
    assert np.linalg.det(fit.transform[:3, :3]) == pytest.approx(1.0)
    assert fit.rms_m > 0.01  # a mirror image cannot be fitted rigidly: the residual says so


def test_planar_poses_are_enough():
    rng = np.random.default_rng(3)
    tf = known_tf(3)
    cam = np.c_[rng.uniform(-0.3, 0.3, (8, 2)), np.full(8, 1.0)]
    fit = fit_rigid(cam, cam @ tf[:3, :3].T + tf[:3, 3])
    np.testing.assert_allclose(fit.transform, tf, atol=1e-9)


@pytest.mark.parametrize("cam,rob,field", [
    (np.zeros((7, 3)), np.zeros((7, 3)), "camera"),  # too few
    (np.c_[np.linspace(0, 1, 9), np.zeros(9), np.zeros(9)], np.random.rand(9, 3), "camera"),
    (np.random.rand(9, 3), np.full((9, 3), 0.5), "robot"),  # coincident
    (np.random.rand(9, 2), np.random.rand(9, 3), "camera"),
    (np.random.rand(9, 3), np.random.rand(10, 3), "robot"),
    (np.r_[np.random.rand(8, 3), [[np.nan, 0, 0]]], np.random.rand(9, 3), "camera"),
])
def test_fit_refuses_bad_point_sets(cam, rob, field):
    with pytest.raises(CalibrationError) as e:
        fit_rigid(cam, rob)
    assert e.value.field == field


def test_check_transform_refuses_non_rigid():
    with pytest.raises(CalibrationError):
        check_transform(np.eye(4) * 2)
    with pytest.raises(CalibrationError):
        check_transform(np.eye(3))


def _marker(rng, ampl, rays, **kw):
    args = dict(min_amplitude=CFG.marker_min_amplitude, min_px=CFG.marker_min_px,
                max_px=CFG.marker_max_px, min_fill=CFG.marker_min_fill)
    args.update(kw)
    return detect_marker(rng, ampl, rays, **args)


def test_marker_detection_finds_the_led_centroid():
    rays = unit_rays(*CAM.intrinsics, (CAM.height, CAM.width))
    inv = np.linalg.inv(CAM.pose)
    for center in [(0.55, 0.0, 0.3), (0.7, 0.2, 0.15), (0.45, -0.2, 0.4)]:
        led = S.Sphere(center, 0.012)
        # the black hand behind the LED (the camera looks down on it)
        hand = S.Box((center[0] - 0.05, center[1] - 0.05, center[2] - 0.05),
                     (center[0] + 0.05, center[1] + 0.05, center[2] - 0.008), S.AMP_BLACK)
        obj = S.Cylinder(0.6, 0.0, 0.05, 0.0, 0.12)
        r, a = S.render(CAM, [led, hand, obj], table=S.table_box(), noise_m=0.01, seed=1)
        m = _marker(r, a, rays)
        assert m.found and 3 <= m.n_pixels <= 60
        cam_c = inv[:3, :3] @ np.asarray(center) + inv[:3, 3]
        # the visible cap of a 12 mm sphere sits about 8 mm in front of its centre
        assert np.linalg.norm(m.camera_xyz - cam_c) < 0.02


def test_marker_absent_or_not_compact():
    rays = unit_rays(*CAM.intrinsics, (CAM.height, CAM.width))
    r, a = S.render(CAM, [S.Cylinder(0.6, 0.0, 0.05, 0.0, 0.12)], table=S.table_box())
    assert not _marker(r, a, rays).found
    big_bright = S.Box((0.5, -0.15, 0.0), (0.7, 0.15, 0.2), S.AMP_MARKER)
    r, a = S.render(CAM, [big_bright], table=S.table_box())
    assert not _marker(r, a, rays).found  # a bright surface is not an LED
    thin = np.zeros((144, 176), np.uint16)
    thin[50, 20:40] = 65000  # a streak: 20 px in a 20 x 1 box is compact by fill ...
    thin[60:80, 60] = 65000
    thin[90:95, 100:105] = 65000  # ... the 5 x 5 blob is larger than each streak
    rng = np.ones((144, 176), np.float32)
    m = _marker(rng, thin, rays)
    assert m.found and m.n_pixels == 25
    diag = np.zeros_like(thin)
    idx = np.arange(30)
    diag[idx + 10, idx + 10] = 65000  # a diagonal line: 30 px in a 30 x 30 box
    assert not _marker(rng, diag, rays).found


def test_calibration_round_trip_from_rendered_marker():
    """The whole routine: LED at 10 hand poses -> camera positions -> fit -> camera pose."""
    rays = unit_rays(*CAM.intrinsics, (CAM.height, CAM.width))
    rng = np.random.default_rng(4)
    robot_pts = np.c_[rng.uniform(0.35, 0.8, 10), rng.uniform(-0.3, 0.3, 10),
                      rng.uniform(0.1, 0.45, 10)]
    cam_pts, seen = [], []
    for i, c in enumerate(robot_pts):
        r, a = S.render(CAM, [S.Sphere(tuple(c), 0.012)], table=S.table_box(),
                        noise_m=0.01, seed=i)
        m = _marker(r, a, rays)
        if m.found:  # one pose leaves the field of view; the routine skips it
            cam_pts.append(m.camera_xyz)
            seen.append(c)
    assert len(seen) >= 8
    fit = fit_rigid(np.array(cam_pts), np.array(seen))
    err_t = np.linalg.norm(fit.transform[:3, 3] - CAM.pose[:3, 3])
    ang = Rotation.from_matrix(fit.transform[:3, :3] @ CAM.pose[:3, :3].T).magnitude()
    assert fit.rms_m < 0.012
    assert err_t < 0.03 and np.degrees(ang) < 2.0
