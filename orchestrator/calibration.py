"""Stage 1, calibration: the wrench-compensation model and the camera-to-robot transform.

The camera is calibrated the way the paper does it, from the robot's own senses: the hand
shows its LED marker at poses over the table; perception finds the blob in the range image
(camera frame) and forward kinematics gives the same point from the joint angles (robot
frame); a least-squares rigid fit of the pairs is the extrinsic. Nothing here reads the
camera pose out of the simulator.

The procedure talks to the services through anything with Bus.request's signature, so it
is tested against a fake.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from services.common import robot_model
from services.common.errors import ConfigError, ScaffoldError


class Requester(Protocol):
    def request(self, service: str, path: str, payload: Any = None, *,
                timeout: float = 5.0) -> Any: ...


class CalibrationError(ScaffoldError):
    """The camera calibration could not collect enough marker sightings."""


@dataclass(frozen=True)
class CameraCalibrationConfig:
    """Where the hand shows the marker: a grid over the table in the robot frame (metres).

    The defaults bracket the default object spot (0.55, 0) at heights the arm reaches with
    the hand in its home orientation (back of the hand, where the LED is, toward the
    camera side of the table). 19 poses leave room to drop a bad sighting or two.
    """

    x: tuple[float, ...] = (0.45, 0.535, 0.62)
    y: tuple[float, ...] = (-0.12, 0.0, 0.12)
    z: tuple[float, ...] = (0.18, 0.34)
    centre: bool = True
    min_poses: int = 8
    min_pixels: int = 6  # a smaller blob is more likely a glint than the LED
    # a pair whose residual exceeds both of these is dropped and the fit redone once
    outlier_factor: float = 4.0  # x the median residual
    outlier_min_m: float = 0.01
    move_duration_s: float = 1.5
    move_timeout_s: float = 60.0
    query_timeout_s: float = 10.0
    return_home: bool = True

    @classmethod
    def grid(cls, name: str) -> CameraCalibrationConfig:
        """``fine`` (the default: 19 poses) or ``coarse`` (the grid's 8 corners and its
        centre: 9 poses, about half the time, for quick set-ups and tests)."""
        if name == "fine":
            return cls()
        if name == "coarse":
            return cls(x=(0.45, 0.62), y=(-0.12, 0.12))
        raise ConfigError("camera_grid", f"{name!r} is neither fine nor coarse")

    def __post_init__(self) -> None:
        for name in ("x", "y", "z"):
            v = getattr(self, name)
            if len(v) < 1 or not all(np.isfinite(v)):
                raise ConfigError(name, f"need finite grid values, got {v!r}")
        if self.min_poses < 8:
            raise ConfigError("min_poses", "perception/calibrate needs at least 8 poses")
        if len(self.poses()) < self.min_poses:
            raise ConfigError("x", f"the grid has {len(self.poses())} poses, fewer than "
                                   f"min_poses={self.min_poses}")
        if not self.move_duration_s > 0:
            raise ConfigError("move_duration_s", "must be > 0")

    def poses(self) -> np.ndarray:
        """(N, 3) palm positions: the grid corners (plus its centre), z varying fastest."""
        gx, gy, gz = np.meshgrid(self.x, self.y, self.z, indexing="ij")
        pts = np.stack([gx.ravel(), gy.ravel(), gz.ravel()], axis=1)
        if self.centre:
            centre = np.array([np.mean(self.x), np.mean(self.y), np.mean(self.z)])
            if not np.any(np.all(np.isclose(pts, centre), axis=1)):
                pts = np.vstack([pts, centre])
        return pts


@dataclass
class CameraCalibration:
    transform: np.ndarray  # (4, 4) camera -> robot
    rms_m: float
    max_m: float
    camera: np.ndarray  # (N, 3) marker in the camera frame
    robot: np.ndarray  # (N, 3) marker in the robot frame (FK)
    residuals_m: np.ndarray  # (N,) |T camera - robot|
    skipped: list[list[float]] = field(default_factory=list)  # poses with no marker seen
    dropped: list[list[float]] = field(default_factory=list)  # robot points rejected as outliers


def residuals(transform: np.ndarray, camera: np.ndarray, robot: np.ndarray) -> np.ndarray:
    """Per-pair distance between the transformed camera point and the FK point."""
    t = np.asarray(transform, dtype=np.float64)
    mapped = np.asarray(camera, dtype=np.float64) @ t[:3, :3].T + t[:3, 3]
    return np.linalg.norm(mapped - np.asarray(robot, dtype=np.float64), axis=1)


def calibrate_wrench(bus: Requester, n_poses: int | None = None,
                     timeout: float = 900.0) -> dict:
    """force_control samples static wrist orientations and fits hand weight + cable load."""
    payload = {} if n_poses is None else {"n_poses": int(n_poses)}
    return bus.request("force_control", "compensation/calibrate", payload, timeout=timeout)


def _finish(bus: Requester, cfg: CameraCalibrationConfig) -> None:
    """LED off and, by default, the arm back home, out of the camera's view of the table."""
    bus.request("sim", "hand/led", {"on": False}, timeout=cfg.query_timeout_s)
    if cfg.return_home:
        bus.request("force_control", "move_joints",
                    {"q": np.asarray(robot_model.ARM_HOME_Q, dtype=np.float64),
                     "duration_s": cfg.move_duration_s}, timeout=cfg.move_timeout_s)


def calibrate_camera(
    bus: Requester,
    cfg: CameraCalibrationConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> CameraCalibration:
    """Show the LED at every pose, pair blob and FK marker, fit; the LED is off afterwards."""
    cfg = cfg or CameraCalibrationConfig()
    say = progress or (lambda _m: None)
    q_timeout = cfg.query_timeout_s
    # the home hand orientation (from FK of the home joints, not wherever the hand is now):
    # it shows the back of the hand, where the LED is, to the camera side of the table
    home = np.asarray(robot_model.HOME_Q, dtype=np.float64)
    orientation = np.asarray(bus.request("force_control", "fk", {"q": home}, timeout=q_timeout)
                             ["palm_orientation"], dtype=np.float64)
    cams: list[np.ndarray] = []
    robs: list[np.ndarray] = []
    skipped: list[list[float]] = []
    bus.request("sim", "hand/led", {"on": True}, timeout=q_timeout)
    try:
        for i, pos in enumerate(cfg.poses()):
            moved = bus.request("force_control", "move_to",
                                {"position": pos, "orientation": orientation,
                                 "duration_s": cfg.move_duration_s},
                                timeout=cfg.move_timeout_s)
            seen = bus.request("perception", "marker", {}, timeout=q_timeout)
            n_px = int(seen.get("n_pixels", 0))
            if not seen.get("found") or n_px < cfg.min_pixels:
                skipped.append([float(v) for v in pos])
                say(f"pose {i + 1}: marker not seen at {np.round(pos, 3).tolist()}"
                    + (f" ({n_px} px)" if n_px else ""))
                continue
            fk = bus.request("force_control", "fk", {}, timeout=q_timeout)
            cams.append(np.asarray(seen["camera_xyz"], dtype=np.float64))
            robs.append(np.asarray(fk["marker"], dtype=np.float64))
            say(f"pose {i + 1}: marker at {np.round(robs[-1], 3).tolist()} (robot, FK), "
                f"{n_px} px, move error {float(moved.get('error_m', 0.0)) * 1000:.1f} mm")
    except BaseException:
        with contextlib.suppress(ScaffoldError):  # keep the original error
            _finish(bus, cfg)
        raise
    _finish(bus, cfg)
    if len(cams) < cfg.min_poses:
        raise CalibrationError(
            f"the marker was seen at {len(cams)} of {len(cfg.poses())} poses, need "
            f"{cfg.min_poses}; not seen at {skipped}"
        )
    camera, robot = np.stack(cams), np.stack(robs)
    fit = _fit(bus, camera, robot, q_timeout)
    res = residuals(fit["transform"], camera, robot)
    bad = (res > cfg.outlier_factor * np.median(res)) & (res > cfg.outlier_min_m)
    dropped: list[list[float]] = []
    if bad.any() and int((~bad).sum()) >= cfg.min_poses:
        dropped = robot[bad].tolist()
        say(f"dropping {int(bad.sum())} outlier(s) (residual "
            f"{', '.join(f'{r * 1000:.0f}' for r in res[bad])} mm) and fitting again")
        camera, robot = camera[~bad], robot[~bad]
        fit = _fit(bus, camera, robot, q_timeout)
    transform = fit["transform"]
    return CameraCalibration(
        transform=transform,
        rms_m=float(fit["rms_m"]),
        max_m=float(fit["max_m"]),
        camera=camera,
        robot=robot,
        residuals_m=residuals(transform, camera, robot),
        skipped=skipped,
        dropped=dropped,
    )


def _fit(bus: Requester, camera: np.ndarray, robot: np.ndarray, timeout: float) -> dict:
    """perception fits (and persists) the rigid transform of the pairs."""
    fit = dict(bus.request("perception", "calibrate", {"camera": camera, "robot": robot},
                           timeout=timeout))
    fit["transform"] = np.asarray(fit["transform"], dtype=np.float64)
    return fit
