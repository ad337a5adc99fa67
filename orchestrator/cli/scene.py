"""The scene's commands: ``objects``, ``scene spawn|reset``, ``perceive``, ``calibrate`` and
``demo`` (calibrated perception of a spawned object)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from orchestrator.calibration import CameraCalibrationConfig, calibrate_camera, calibrate_wrench
from orchestrator.cli.common import TaskFailed, display, dumps, fmt_vec
from orchestrator.cli.connect import Connector


def objects(args: argparse.Namespace, out: TextIO, _connect: Connector) -> int:
    """The bundled objects, read from the package (the same list sim/scene/catalog serves)."""
    from services.sim.objects import catalog

    cat = {"objects": catalog()}
    if args.json:
        out.write(dumps(cat) + "\n")
        return 0
    objs = cat.get("objects", [])
    width = max([len(o["name"]) for o in objs] + [4])
    out.write(f"{'NAME':<{width}}  HANDLE  PATH\n")
    for o in objs:
        out.write(f"{o['name']:<{width}}  {'yes' if o.get('handled') else 'no':<6}  "
                  f"{o['path']}\n")
    return 0


def scene(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    with connect(args, ["sim"]) as bus:
        if args.scene_command == "spawn":
            obj = args.object
            if Path(obj).suffix == ".urdf" and Path(obj).is_file():  # relative to *our* cwd
                obj = str(Path(obj).resolve())
            reply = bus.request("sim", "scene/spawn",
                                {"object": obj, "xy": np.array(args.xy, dtype=np.float64),
                                 "yaw_deg": float(args.yaw)}, timeout=args.timeout)
            text = f"spawned {reply['name']} (id {reply['id']}) from {reply['path']}"
            if reply.get("warning"):
                text += f"\nwarning: {reply['warning']}"
        else:
            payload = {} if args.seed is None else {"seed": args.seed}
            reply = bus.request("sim", "scene/reset", payload, timeout=args.timeout)
            text = f"scene reset (seed {reply.get('seed')})"
    out.write((dumps(reply) if args.json else text) + "\n")
    return 0


def strip_points(snapshot: dict) -> dict:
    """The snapshot without per-object point and voxel arrays."""
    out = dict(snapshot)
    out["objects"] = [{k: v for k, v in o.items() if k not in ("points", "voxels")}
                      for o in snapshot.get("objects", [])]
    return out


def format_objects(snap: dict) -> str:
    objs = snap.get("objects", [])
    lines = [f"frame {snap.get('frame')}  tick {snap.get('tick')}  t {snap.get('t', 0):.3f} s  "
             f"{len(objs)} object(s)"]
    if objs:
        lines.append(f"{'ID':>3}  {'CENTRE (m)':<24} {'EXTENT (m)':<24} {'POINTS':>6} "
                     f"{'VOXELS':>6}  VISIBLE")
    for o in objs:
        lines.append(f"{o['id']:>3}  {fmt_vec(o['center']):<24} {fmt_vec(o['extent']):<24} "
                     f"{int(o['n_points']):>6} {int(o['n_voxels']):>6}  "
                     f"{'yes' if o.get('visible') else 'no'}")
    return "\n".join(lines)


def snapshot(bus: Any, timeout: float) -> dict:
    return bus.request("perception", "snapshot", {"fresh": True}, timeout=timeout)


def perceive(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    with connect(args, ["sim", "perception"]) as bus:
        snap = snapshot(bus, args.timeout)
    if args.json:
        out.write(dumps(snap if args.points else strip_points(snap)) + "\n")
    else:
        out.write(format_objects(snap) + "\n")
    return 0


def run_calibration(bus: Any, args: argparse.Namespace, out: TextIO) -> dict:
    """Clear the table, wrench compensation, then the camera; prints and returns residuals."""
    result: dict[str, Any] = {}
    # the calibration poses sweep the hand over the table: clear it first, as an experimenter
    # would, so no object is knocked off (and none is mistaken for the marker)
    bus.request("sim", "scene/reset", {}, timeout=30.0)
    out.write("calibration: table cleared (sim/scene/reset)\n")
    if not args.camera_only:
        out.write("wrench compensation: sampling static wrist orientations ...\n")
        out.flush()
        w = calibrate_wrench(bus, args.wrench_poses)
        result["wrench"] = w
        out.write(f"wrench compensation: n {w['n']}  rms force {w['rms_force_n']:.3f} N  "
                  f"rms torque {w['rms_torque_nm']:.4f} N·m\n")
    if not args.wrench_only:
        out.write("camera: showing the hand's LED marker at poses over the table ...\n")
        out.flush()
        cal = calibrate_camera(bus, CameraCalibrationConfig.grid(
                                   getattr(args, "camera_grid", None) or "fine"),
                               progress=lambda m: (out.write(f"  {m}\n"), out.flush()))
        result["camera"] = {"transform": cal.transform, "rms_m": cal.rms_m, "max_m": cal.max_m,
                            "residuals_m": cal.residuals_m, "n": len(cal.residuals_m),
                            "skipped": cal.skipped, "dropped": cal.dropped}
        out.write(f"camera: n {len(cal.residuals_m)}  rms {cal.rms_m * 1000:.2f} mm  "
                  f"max {cal.max_m * 1000:.2f} mm\n")
        out.write("  residuals (mm): " + ", ".join(f"{r * 1000:.2f}" for r in cal.residuals_m)
                  + "\n")
        with np.printoptions(precision=4, suppress=True):
            out.write(f"  camera -> robot transform:\n{cal.transform}\n")
    return result


def calibrate(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    """A new calibration; or ``--list`` the kept fits, or ``--restore N`` one of them."""
    if args.list or args.restore is not None:
        with connect(args, ["perception"]) as bus:
            if args.restore is not None:
                reply = bus.request("perception", "calibration/restore",
                                    {"index": int(args.restore)}, timeout=args.timeout)
                text = (f"restored kept calibration {args.restore}: rms "
                        f"{float(reply['rms_m']) * 1000:.2f} mm over {reply['n']} poses")
            else:
                reply = bus.request("perception", "calibration/history", {},
                                    timeout=args.timeout)
                text = "\n".join(["INDEX  RMS (mm)  MAX (mm)  POSES  FITTED (UTC)"] + [
                    f"{f['index']:>5}  {f['rms_m'] * 1000:>8.2f}  {f['max_m'] * 1000:>8.2f}  "
                    f"{f['n']:>5}  " + (time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(
                        f["at"])) if f["at"] else "-") for f in reply["fits"]])
        out.write((dumps(reply) if args.json else text) + "\n")
        return 0
    with connect(args, ["sim", "perception", "force_control"]) as bus:
        result = run_calibration(bus, args, sys.stderr if args.json else out)
    if args.json:
        out.write(dumps(result) + "\n")
    return 0


def demo(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    """Calibrated perception of a spawned object, scored against the sim's ground truth.
    Under --json the progress goes to stderr and stdout holds one document: the snapshot
    (without points) and the evaluation."""
    log = display(args, out)
    with connect(args, ["sim", "perception", "force_control"]) as bus:
        status = bus.request("perception", "calibration", {}, timeout=args.timeout)
        if not status.get("calibrated") or args.recalibrate:
            log.write("demo: the camera is not calibrated; calibrating it first\n")
            args.camera_only = True  # perception needs the extrinsic, not the wrench model
            run_calibration(bus, args, log)
        else:
            log.write(f"demo: camera calibrated (rms {float(status.get('rms_m', 0)) * 1000:.2f}"
                      " mm)\n")
        reset = bus.request("sim", "scene/reset", {"seed": args.seed}, timeout=args.timeout)
        spawned = bus.request("sim", "scene/spawn",
                              {"object": args.object, "xy": np.array(args.xy, dtype=np.float64),
                               "yaw_deg": float(args.yaw)}, timeout=args.timeout)
        log.write(f"demo: scene reset (seed {reset.get('seed')}), spawned {spawned['name']}\n")
        snap = snapshot(bus, args.timeout)
        log.write(format_objects(snap) + "\n")
        # ground truth for evaluation only: how far the perceived centre is from the object
        truth = bus.request("sim", "gt/objects", {}, timeout=args.timeout)
    gt = [o for o in truth.get("objects", []) if o.get("id") == spawned["id"]]
    objs = snap.get("objects", [])
    if not objs:
        raise TaskFailed("perception reported no object after spawning one")
    evaluation = None
    if gt:
        true_xy = np.asarray(gt[0]["position"], dtype=np.float64)[:2]
        centres = np.array([np.asarray(o["center"], dtype=np.float64)[:2] for o in objs])
        err = np.linalg.norm(centres - true_xy, axis=1)
        k = int(np.argmin(err))
        evaluation = {"object": int(objs[k]["id"]), "centre_error_m": float(err[k]),
                      "true_xy": true_xy}
        log.write(f"evaluation (sim ground truth): object {objs[k]['id']} centre is "
                  f"{err[k] * 100:.1f} cm from the {spawned['name']}'s true horizontal "
                  f"position {fmt_vec(true_xy)}\n")
    if args.json:
        out.write(dumps({**strip_points(snap), "spawned": spawned["name"],
                         "evaluation": evaluation}) + "\n")
    return 0
