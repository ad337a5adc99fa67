"""The calibrate tree (wrench compensation, camera extrinsic) and its use as a prerequisite."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import py_trees

from orchestrator.calibration import CameraCalibrationConfig, calibrate_camera, calibrate_wrench
from orchestrator.nodes import BusLike, Procedure, StepFailed, View, request
from orchestrator.trees import Timeouts
from services.common.errors import ScaffoldError


def calibration_procedure(camera: bool = True, wrench: bool = True,
                          wrench_poses: int | None = None,
                          camera_cfg: CameraCalibrationConfig | None = None,
                          wrench_timeout_s: float = 900.0
                          ) -> Callable[[BusLike, View, Callable[[str], None]], dict]:
    """The procedure of orchestrator/calibration.py: clear the table, wrench, then camera.
    The wrench sampling gets the stage's whole budget: on a loaded machine sim time runs
    slowly in wall time, and a shorter bus timeout would fail a calibration still going."""

    def run(bus: BusLike, _v: View, say: Callable[[str], None]) -> dict:
        result: dict[str, Any] = {}
        bus.request("sim", "scene/reset", {}, timeout=30.0)  # nothing to knock off
        if wrench:
            say("wrench compensation: sampling static wrist orientations")
            with camera_off(bus):
                result["wrench"] = calibrate_wrench(bus, wrench_poses,
                                                    timeout=wrench_timeout_s)
        if camera:
            say("camera: LED marker at poses over the table")
            cal = calibrate_camera(bus, camera_cfg or CameraCalibrationConfig(), progress=say)
            result["camera"] = {"transform": cal.transform, "rms_m": cal.rms_m,
                                "max_m": cal.max_m, "residuals_m": cal.residuals_m,
                                "n": int(len(cal.residuals_m)), "skipped": cal.skipped,
                                "dropped": cal.dropped}
        return result

    return run


@contextlib.contextmanager
def camera_off(bus: BusLike) -> Iterator[None]:
    """No frames while the wrist alone is sampled: nobody looks at the empty table, and a
    render costs about 10 ms of the sim's loop (360 frames at 5 Hz over the 72 s of sim
    time of 30 wrench poses). The rate is restored afterwards, also on failure; a sim that
    does not say its rate keeps it (saving frames must never fail a calibration)."""
    try:
        rate = float(bus.request("sim", "state", {}, timeout=10.0)["camera_rate_hz"])
    except (ScaffoldError, KeyError, TypeError, ValueError):
        rate = 0.0
    if rate <= 0.0:
        yield
        return
    bus.request("sim", "camera/config", {"rate_hz": 0.0}, timeout=10.0)
    try:
        yield
    finally:
        with contextlib.suppress(ScaffoldError):  # keep the original error
            bus.request("sim", "camera/config", {"rate_hz": rate}, timeout=10.0)


def is_calibrated(ns: str, t: Timeouts) -> py_trees.behaviour.Behaviour:
    def check(_v: View, reply: dict) -> None:
        if not reply.get("calibrated"):
            raise StepFailed("the camera is not calibrated")

    return request("camera calibrated?", "perception", "calibration", {}, namespace=ns,
                   check=check, timeout_s=t.query_s)


def calibrate_node(ns: str, t: Timeouts, *, camera: bool = True, wrench: bool = True,
                   wrench_poses: int | None = None, camera_grid: str = "fine"
                   ) -> py_trees.behaviour.Behaviour:
    what = " + ".join(n for n, on in (("wrench", wrench), ("camera", camera)) if on)
    proc = Procedure(f"calibrate ({what})",
                     calibration_procedure(camera, wrench, wrench_poses,
                                           CameraCalibrationConfig.grid(camera_grid),
                                           wrench_timeout_s=t.calibrate_s),
                     namespace=ns, result_key="calibration", cancel=("force_control", "cancel"))
    return py_trees.decorators.Timeout(f"calibrate (<= {t.calibrate_s:g} s)", proc,
                                       duration=t.calibrate_s)


def has_wrench_model(ns: str, t: Timeouts) -> py_trees.behaviour.Behaviour:
    def check(_v: View, state: dict) -> None:
        if (state.get("admittance") or {}).get("compensation") != "model":
            raise StepFailed("no wrench-compensation model (admittance would run on a tare)")

    return request("wrench model?", "force_control", "state", {}, namespace=ns, check=check,
                   timeout_s=t.query_s)


def ensure_calibrated(ns: str, t: Timeouts, *, wrench: bool = False
                      ) -> py_trees.behaviour.Behaviour:
    """Calibrated already, or calibrate now: the camera (perception needs it) and, for
    stages that follow pushes with admittance, the wrench compensation."""
    camera = py_trees.composites.Selector("camera calibrated", memory=True, children=[
        is_calibrated(ns, t), calibrate_node(ns, t, camera=True, wrench=False)])
    if not wrench:
        return camera
    model = py_trees.composites.Selector("wrench calibrated", memory=True, children=[
        has_wrench_model(ns, t), calibrate_node(ns, t, camera=False, wrench=True)])
    return py_trees.composites.Sequence("calibrated", memory=True, children=[model, camera])


def build_calibrate(ns: str, t: Timeouts, *, camera: bool = True, wrench: bool = True,
                    wrench_poses: int | None = None, camera_grid: str = "fine"
                    ) -> py_trees.behaviour.Behaviour:
    return py_trees.composites.Sequence("calibrate", memory=True, children=[
        calibrate_node(ns, t, camera=camera, wrench=wrench, wrench_poses=wrench_poses,
                       camera_grid=camera_grid)])


def summary(cal: dict) -> str:
    lines = []
    if "wrench" in cal:
        w = cal["wrench"]
        lines.append(f"wrench compensation: n {w['n']}  rms force {w['rms_force_n']:.3f} N  "
                     f"rms torque {w['rms_torque_nm']:.4f} N·m")
    if "camera" in cal:
        c = cal["camera"]
        res = np.asarray(c["residuals_m"]) * 1000
        lines.append(f"camera: n {c['n']}  rms {c['rms_m'] * 1000:.2f} mm  "
                     f"max {c['max_m'] * 1000:.2f} mm; residuals (mm) "
                     + ", ".join(f"{r:.2f}" for r in res))
    return "\n".join(lines)
