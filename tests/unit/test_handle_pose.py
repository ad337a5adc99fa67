"""The grasp-choice geometry: a handle's fitted pose and the move from a taught one."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from orchestrator.stages.handle_pose import (
    HandlePose,
    body_centre,
    candidates,
    fit,
    handle_pose,
)
from services.affordance import synthetic as sy


def _pose(obj: sy.SyntheticObject):
    return handle_pose(obj.voxels[obj.handle].astype(np.float64),
                       body_centre(obj.voxels, obj.handle))


def test_a_mug_side_handle_stands_off_radially_with_a_vertical_bar() -> None:
    rng = np.random.default_rng(0)
    for yaw in (0.0, 90.0, 150.0):
        mug = sy.mug(rng, yaw_deg=yaw, view=None)
        pose = _pose(mug)
        n, a = pose.frame[:, 0], pose.frame[:, 1]
        assert a[2] > 0.9  # the loop's long side is vertical
        assert n @ mug.handle_dir > 0.9  # standing off away from the body
        assert np.allclose(pose.frame.T @ pose.frame, np.eye(3), atol=1e-9)
        assert np.isclose(np.linalg.det(pose.frame), 1.0)


def test_the_fit_between_two_yaws_is_that_turn() -> None:
    rng = np.random.default_rng(1)
    a = sy.mug(rng, yaw_deg=150.0, view=None)
    b = sy.mug(rng, yaw_deg=195.0, view=None)
    m = fit(_pose(a), _pose(b))
    turn = Rotation.from_matrix(m["rotation"]).as_rotvec()
    assert abs(math.degrees(turn[2]) - 45.0) < 3.0 and np.linalg.norm(turn[:2]) < 0.1
    # the turn is about the taught body's axis, carried onto the seen body: the taught
    # handle lands on the seen one (the same mug: within a voxel)
    ta, tb = _pose(a), _pose(b)
    assert np.allclose(m["pivot"], ta.body)
    moved = m["rotation"] @ (ta.origin - m["pivot"]) + m["pivot"] + m["translation"]
    assert np.linalg.norm(moved - tb.origin) < 0.01
    # a handle seen 4 cm sideways (another part of the loop in view) is not followed; one
    # farther out is
    off = HandlePose(tb.origin + 0.04 * tb.frame[:, 2], tb.frame, tb.elongation,
                     tb.n_points, tb.body)
    m2 = fit(ta, off)
    assert np.allclose(m2["translation"], m["translation"], atol=1e-9)
    far = HandlePose(tb.origin + 0.02 * tb.frame[:, 0], tb.frame, tb.elongation,
                     tb.n_points, tb.body)
    m3 = fit(ta, far)
    assert np.isclose((m3["translation"] - m["translation"]) @ tb.frame[:, 0], 0.02)


def test_a_pan_rod_stands_off_upward_and_two_signs_are_offered() -> None:
    rng = np.random.default_rng(2)
    pan = sy.pan(rng, yaw_deg=30.0, view=None)
    pose = _pose(pan)
    n, a = pose.frame[:, 0], pose.frame[:, 1]
    assert abs(a @ pan.handle_dir) > 0.9 and n[2] > 0.9 and pose.elongation > 3.0
    mug = sy.mug(rng, yaw_deg=150.0, view=None)
    cands = candidates(_pose(mug), pose)
    assert len(cands) == 2 and cands[0]["turn_deg"] <= cands[1]["turn_deg"]
    for c in cands:
        assert np.allclose(c["rotation"].T @ c["rotation"], np.eye(3), atol=1e-9)


def test_a_bail_over_the_body_stands_off_upward() -> None:
    rng = np.random.default_rng(3)
    for yaw in (0.0, 60.0):
        bucket = sy.bucket(rng, yaw_deg=yaw, view=None)
        # one view shifts the body's centroid sideways: 2 cm across the bar
        side = np.array([math.cos(math.radians(yaw)), math.sin(math.radians(yaw)), 0.0])
        pose = handle_pose(bucket.voxels[bucket.handle].astype(np.float64),
                           body_centre(bucket.voxels, bucket.handle) + 0.02 * side)
        n, a = pose.frame[:, 0], pose.frame[:, 1]
        assert n[2] > 0.9 and abs(a[2]) < 0.3  # a horizontal bar, standing off upward
        assert np.isclose(np.linalg.det(pose.frame), 1.0)


def test_too_few_points_is_an_error() -> None:
    with pytest.raises(ValueError, match=">= 3 voxels"):
        handle_pose(np.zeros((2, 3)), np.zeros(3))
