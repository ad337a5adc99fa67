"""Report pictures: the projection the camera view uses, and each figure renders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from orchestrator import pictures as pic

INTR = {"fx": 150.0, "fy": 150.0, "cx": 88.0, "cy": 72.0}


def _cam_to_robot() -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("xyz", [-120, 5, 10], degrees=True).as_matrix()
    m[:3, 3] = [0.6, -0.95, 0.8]
    return m


def test_projection_inverts_the_calibration() -> None:
    rng = np.random.default_rng(0)
    cam = np.c_[rng.uniform(-0.2, 0.2, (20, 2)), rng.uniform(0.5, 1.5, 20)]
    m = _cam_to_robot()
    robot = cam @ m[:3, :3].T + m[:3, 3]
    uv, front = pic.project(robot, m, INTR)
    want = np.c_[INTR["fx"] * cam[:, 0] / cam[:, 2] + INTR["cx"],
                 INTR["fy"] * cam[:, 1] / cam[:, 2] + INTR["cy"]]
    assert front.all() and np.allclose(uv, want)
    _, behind = pic.project(-cam, None, INTR)
    assert not behind.any()


def test_box_corners_span_the_extent() -> None:
    c = pic.box_corners(np.array([1.0, 2.0, 3.0]), np.array([0.2, 0.4, 0.6]))
    assert np.allclose(c.min(axis=0), [0.9, 1.8, 2.7]) and np.allclose(c.max(axis=0),
                                                                        [1.1, 2.2, 3.3])


def test_figures_render(tmp_path: Path) -> None:
    m = _cam_to_robot()
    frame = {"range": np.full((144, 176), 1.1, np.float32), **INTR}
    obj_cam = np.array([0.0, 0.0, 1.0])
    centre = m[:3, :3] @ obj_cam + m[:3, 3]
    vox = centre + np.random.default_rng(1).normal(scale=0.02, size=(200, 3))
    labels = np.r_[np.zeros(150, int), np.ones(40, int), np.full(10, 2)]
    paths = [
        pic.fig_camera_view(tmp_path / "view.png", frame, m,
                            [{"id": 1, "center": centre, "extent": np.full(3, 0.08)}],
                            vox, labels),
        pic.fig_wrench_pushes(tmp_path / "wrench.png", np.linspace(0, 2, 50),
                              np.random.default_rng(2).normal(size=(50, 6)),
                              np.linspace(0, 2, 50), np.c_[np.linspace(0, 3, 50),
                                                           np.zeros((50, 2))]),
        pic.fig_effects(tmp_path / "effects.png", [
            {"behavior": "push", "predicted": np.array([0.1, 0.0, 0.0]),
             "actual": np.array([0.12, 0.01, 0.0])},
            {"behavior": "grasp", "predicted": np.array([0.0, 0.0, 0.2]),
             "actual": np.array([0.0, 0.0, 0.18])}]),
    ]
    for p in paths:
        assert p.is_file() and p.stat().st_size > 5000
