"""The calibration procedure (orchestrator/calibration.py) against a fake robot on a fake bus."""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator.calibration import (
    CalibrationError,
    CameraCalibrationConfig,
    calibrate_camera,
    residuals,
)
from services.common.errors import ConfigError


def rot_z(deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def kabsch(cam: np.ndarray, rob: np.ndarray) -> np.ndarray:
    cc, rc = cam.mean(0), rob.mean(0)
    u, _, vt = np.linalg.svd((cam - cc).T @ (rob - rc))
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1, 1, d]) @ u.T
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = r, rc - r @ cc
    return t


class FakeRobot:
    """Palm goes where move_to says; the camera sees the LED (when on) through a hidden pose."""

    def __init__(self, hidden: np.ndarray, blind_below_z: float = -1.0, noise: float = 0.0,
                 glint_at: int | None = None):
        self.hidden = hidden  # camera -> robot (what calibration must recover)
        self.palm = np.array([0.6, 0.0, 0.3])
        self.led = False
        self.blind_below_z = blind_below_z
        self.rng = np.random.default_rng(0)
        self.noise = noise
        self.log: list[tuple[str, str]] = []
        self.glint_at = glint_at  # this sighting (0-based) is 10 cm off: a reflection
        self.sightings = 0
        self.fits = 0

    def marker(self) -> np.ndarray:
        return self.palm + np.array([0.0, -0.02, 0.01])

    def request(self, service: str, path: str, payload=None, *, timeout: float = 5.0):
        p = payload or {}
        self.log.append((service, path))
        if (service, path) == ("force_control", "fk"):
            return {"palm_position": self.palm, "palm_orientation": np.array([0, 0, 0, 1.0]),
                    "marker": self.marker()}
        if (service, path) == ("force_control", "move_to"):
            assert p["orientation"].shape == (4,) and p["duration_s"] > 0
            self.palm = np.asarray(p["position"], dtype=np.float64)
            return {"position": self.palm, "error_m": 0.001}
        if (service, path) == ("force_control", "move_joints"):
            assert p["q"].shape == (7,)
            self.palm = np.array([0.6, 0.0, 0.3])
            return {"q": p["q"], "error_rad": 0.0}
        if (service, path) == ("sim", "hand/led"):
            self.led = bool(p["on"])
            return {"on": self.led}
        if (service, path) == ("perception", "marker"):
            if not self.led or self.palm[2] < self.blind_below_z:
                return {"found": False, "camera_xyz": np.zeros(3), "n_pixels": 0}
            inv = np.linalg.inv(self.hidden)
            cam = inv[:3, :3] @ self.marker() + inv[:3, 3]
            if self.sightings == self.glint_at:
                cam = cam + np.array([0.1, 0.0, 0.0])
            self.sightings += 1
            return {"found": True, "camera_xyz": cam + self.rng.normal(0, self.noise, 3),
                    "n_pixels": 40}
        if (service, path) == ("perception", "calibrate"):
            cam, rob = p["camera"], p["robot"]
            assert cam.shape == rob.shape and cam.shape[0] >= 8 and cam.dtype == np.float64
            t = kabsch(cam, rob)
            self.fits += 1
            r = residuals(t, cam, rob)
            return {"transform": t, "rms_m": float(np.sqrt(np.mean(r**2))),
                    "max_m": float(r.max()), "n": len(r)}
        raise AssertionError(f"unexpected request {service}/{path}")


def hidden_pose() -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rot_z(130) @ np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0.0]])
    t[:3, 3] = [1.3, -0.45, 0.75]
    return t


def test_default_grid_has_enough_poses_in_3d() -> None:
    poses = CameraCalibrationConfig().poses()
    assert poses.shape == (19, 3)
    assert np.linalg.matrix_rank(poses - poses.mean(0)) == 3  # not coplanar: a unique fit


def test_recovers_the_hidden_camera_pose_and_reports_residuals() -> None:
    robot = FakeRobot(hidden_pose(), noise=0.002)
    cal = calibrate_camera(robot)
    assert np.allclose(cal.transform, hidden_pose(), atol=0.02)
    assert cal.residuals_m.shape == (19,) and cal.rms_m < 0.005 and not cal.dropped
    assert np.isclose(cal.rms_m, np.sqrt(np.mean(cal.residuals_m**2)))
    assert not robot.led  # LED switched off again
    assert robot.log[-2:] == [("force_control", "move_joints"), ("perception", "calibrate")]
    assert robot.log.index(("sim", "hand/led")) < robot.log.index(("perception", "marker"))


def test_unseen_poses_are_skipped_and_too_few_is_an_error() -> None:
    robot = FakeRobot(hidden_pose(), blind_below_z=0.2)  # the low layer is hidden
    cal = calibrate_camera(robot)
    assert len(cal.skipped) == 9 and len(cal.residuals_m) == 10
    small = CameraCalibrationConfig(x=(0.45, 0.62), y=(-0.12, 0.12))
    robot = FakeRobot(hidden_pose(), blind_below_z=0.3)
    with pytest.raises(CalibrationError, match="seen at 4 of 9 poses"):
        calibrate_camera(robot, small)
    assert not robot.led


def test_config_validation() -> None:
    with pytest.raises(ConfigError):
        CameraCalibrationConfig(min_poses=5)
    with pytest.raises(ConfigError):
        CameraCalibrationConfig(x=(0.5,), y=(0.0,), z=(0.2, 0.3))


def test_a_bad_sighting_is_dropped_and_the_fit_redone() -> None:
    robot = FakeRobot(hidden_pose(), noise=0.001, glint_at=5)
    cal = calibrate_camera(robot)
    assert robot.fits == 2 and len(cal.dropped) == 1 and len(cal.residuals_m) == 18
    assert cal.max_m < 0.005 and np.allclose(cal.transform, hidden_pose(), atol=0.01)


def test_the_coarse_camera_grid_is_the_fine_grids_corners_and_centre() -> None:
    import pytest

    from orchestrator.calibration import CameraCalibrationConfig
    from services.common.errors import ConfigError

    fine, coarse = (CameraCalibrationConfig.grid(n).poses() for n in ("fine", "coarse"))
    assert len(fine) == 19 and len(coarse) == 9
    assert np.allclose(coarse.min(axis=0), fine.min(axis=0))
    assert np.allclose(coarse.max(axis=0), fine.max(axis=0))
    with pytest.raises(ConfigError):
        CameraCalibrationConfig.grid("medium")
