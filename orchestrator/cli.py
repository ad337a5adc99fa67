"""``scaffold``: the command line over the stack (compose) and its key space (zenoh).

Commands that need services and find no router at the endpoint start the whole stack for
their own duration (the embedded default) and stop it afterwards; ``--no-launch`` turns
that into an error pointing at ``scaffold up``. Expected failures print one ``error:``
line: a service's error reply exits 2, anything else (timeouts, startup) exits 1.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import signal
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from deploy import compose
from orchestrator import commands, imitation_commands, sweep
from orchestrator.calibration import CameraCalibrationConfig, calibrate_camera, calibrate_wrench
from services.common.config import add_common_args, bus_config_from_args, data_dir_from_args
from services.common.errors import BusTimeout, RemoteError, ScaffoldError

SERVICES = ("sim", "perception", "force_control", "affordance", "imitation")
BIG_ARRAY = 64  # arrays with more elements are summarised in text output


class CliError(ScaffoldError):
    """An expected failure of a command: printed as one line, exit 1."""


# ---------------------------------------------------------------------------------------
# Output helpers
# ---------------------------------------------------------------------------------------


def to_json(obj: Any, *, summarise: bool = False) -> Any:
    """Decoded payload -> JSON-able: arrays become lists (or a short summary), NaN -> null."""
    if isinstance(obj, np.ndarray):
        if summarise and obj.size > BIG_ARRAY:
            return f"<{obj.dtype} array {'x'.join(map(str, obj.shape))}>"
        return to_json(obj.tolist())
    if isinstance(obj, np.generic):
        return to_json(obj.item())
    if isinstance(obj, dict):
        return {str(k): to_json(v, summarise=summarise) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_json(v, summarise=summarise) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, bytes):
        return f"<{len(obj)} bytes>"
    return obj


def dumps(obj: Any, *, summarise: bool = False) -> str:
    return json.dumps(to_json(obj, summarise=summarise), indent=2)


def fmt_vec(v: Any, digits: int = 3) -> str:
    return "[" + ", ".join(f"{float(x):.{digits}f}" for x in np.asarray(v).ravel()) + "]"


def parse_xy(text: str) -> tuple[float, float]:
    try:
        dx, dy = (float(s) for s in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--xy wants DX,DY in metres, got {text!r}") from exc
    if not (math.isfinite(dx) and math.isfinite(dy)):
        raise argparse.ArgumentTypeError("--xy values must be finite")
    return dx, dy


def finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from exc
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"not finite: {text!r}")
    return v


# ---------------------------------------------------------------------------------------
# Reaching the services (the embedded default)
# ---------------------------------------------------------------------------------------


@contextlib.contextmanager
def services(args: argparse.Namespace, needs: Sequence[str]) -> Iterator[Any]:
    """A Bus to a stack with ``needs`` up: the running one, or one started for this command."""
    cfg = bus_config_from_args(args)
    compose.forward_config(args)
    stack: compose.Stack | None = None
    running = compose.port_accepts(cfg.endpoint)
    if running and getattr(args, "set", None):
        raise CliError(
            f"--set {' '.join(args.set)}: a service's config is read when it starts, and the "
            f"stack at {cfg.endpoint} (ns {cfg.ns}) is running: stop it (`scaffold down`) "
            "and give --set to `scaffold up` or to this command")
    if not running:
        if args.no_launch:
            raise CliError(
                f"no scaffold stack at {cfg.endpoint} (ns {cfg.ns}): start one with "
                f"`scaffold up --detach --endpoint {cfg.endpoint} --ns {cfg.ns}`"
                " (or drop --no-launch to start one for this command)"
            )
        data_dir = data_dir_from_args(args)
        print(f"scaffold: no stack at {cfg.endpoint}; starting one (ns {cfg.ns}, data "
              f"{data_dir}) for this command ...", file=sys.stderr, flush=True)
        stack = compose.Stack(cfg.ns, cfg.endpoint, data_dir, topology=args.topology,
                              mode="embedded")
    try:
        if stack is not None:
            stack.start(wait=True)
        from services.common.bus import Bus  # zenoh only for the commands that use it

        with Bus(cfg) as bus:
            try:
                bus.wait_for(needs, timeout=args.wait if stack is None else 30.0)
            except BusTimeout as exc:
                missing = sorted(set(needs) - bus.alive())
                raise CliError(
                    f"a router answers at {cfg.endpoint} but not {missing} in ns {cfg.ns}: "
                    "is the stack running (`scaffold status`)? wrong --ns?"
                ) from exc
            yield bus
    finally:
        if stack is not None:
            stack.stop()


# ---------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------


def cmd_compose(args: argparse.Namespace, out: TextIO) -> int:
    return compose.run_command(args, out)


def cmd_state(args: argparse.Namespace, out: TextIO) -> int:
    with services(args, [args.service]) as bus:
        state = bus.request(args.service, "state", {}, timeout=args.timeout)
    out.write(dumps(state, summarise=not args.json) + "\n")
    return 0


def cmd_objects(args: argparse.Namespace, out: TextIO) -> int:
    with services(args, ["sim"]) as bus:
        cat = bus.request("sim", "scene/catalog", {}, timeout=args.timeout)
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


def cmd_config(args: argparse.Namespace, out: TextIO) -> int:
    """Each service's configuration as a stack started by this command would load it:
    defaults < --config file < SCAFFOLD_<SECTION>_<FIELD> < --set SECTION.FIELD=VALUE."""
    from services.common.config import effective_configs

    compose.forward_config(args)
    conf = effective_configs()
    if args.json:
        out.write(dumps(conf) + "\n")
        return 0
    for section, fields in conf.items():
        out.write(f"[{section}]\n")
        for k, v in fields.items():
            out.write(f"{k} = {json.dumps(v.tolist() if hasattr(v, 'tolist') else v)}\n")
        out.write("\n")
    return 0


def cmd_scene(args: argparse.Namespace, out: TextIO) -> int:
    with services(args, ["sim"]) as bus:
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


def perceive(bus: Any, timeout: float) -> dict:
    return bus.request("perception", "snapshot", {"fresh": True}, timeout=timeout)


def cmd_perceive(args: argparse.Namespace, out: TextIO) -> int:
    with services(args, ["sim", "perception"]) as bus:
        snap = perceive(bus, args.timeout)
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
        cal = calibrate_camera(bus, CameraCalibrationConfig(),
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


def cmd_calibrate(args: argparse.Namespace, out: TextIO) -> int:
    with services(args, ["sim", "perception", "force_control"]) as bus:
        result = run_calibration(bus, args, sys.stderr if args.json else out)
    if args.json:
        out.write(dumps(result) + "\n")
    return 0


def cmd_demo(args: argparse.Namespace, out: TextIO) -> int:
    """The main job until the stages exist: calibrated perception of a spawned object."""
    with services(args, ["sim", "perception", "force_control"]) as bus:
        status = bus.request("perception", "calibration", {}, timeout=args.timeout)
        if not status.get("calibrated") or args.recalibrate:
            out.write("demo: the camera is not calibrated; calibrating it first\n")
            args.camera_only = True  # perception needs the extrinsic, not the wrench model
            run_calibration(bus, args, out)
        else:
            out.write(f"demo: camera calibrated (rms {float(status.get('rms_m', 0)) * 1000:.2f}"
                      " mm)\n")
        reset = bus.request("sim", "scene/reset", {"seed": args.seed}, timeout=args.timeout)
        spawned = bus.request("sim", "scene/spawn",
                              {"object": args.object, "xy": np.array(args.xy, dtype=np.float64),
                               "yaw_deg": float(args.yaw)}, timeout=args.timeout)
        out.write(f"demo: scene reset (seed {reset.get('seed')}), spawned {spawned['name']}\n")
        snap = perceive(bus, args.timeout)
        out.write(format_objects(snap) + "\n")
        # ground truth for evaluation only: how far the perceived centre is from the object
        truth = bus.request("sim", "gt/objects", {}, timeout=args.timeout)
    gt = [o for o in truth.get("objects", []) if o.get("id") == spawned["id"]]
    objs = snap.get("objects", [])
    if not objs:
        raise CliError("perception reported no object after spawning one")
    if gt:
        true_xy = np.asarray(gt[0]["position"], dtype=np.float64)[:2]
        centres = np.array([np.asarray(o["center"], dtype=np.float64)[:2] for o in objs])
        err = np.linalg.norm(centres - true_xy, axis=1)
        k = int(np.argmin(err))
        out.write(f"evaluation (sim ground truth): object {objs[k]['id']} centre is "
                  f"{err[k] * 100:.1f} cm from the {spawned['name']}'s true horizontal "
                  f"position {fmt_vec(true_xy)}\n")
    if args.json:
        out.write(dumps(strip_points(snap)) + "\n")
    return 0


# ---------------------------------------------------------------------------------------
# Parser
# ---------------------------------------------------------------------------------------


def _common(p: argparse.ArgumentParser, *, bus: bool) -> argparse.ArgumentParser:
    add_common_args(p)
    p.add_argument("--topology", default=str(compose.DEFAULT_TOPOLOGY),
                   help="stack topology for up / the embedded stack (default deploy/stack.toml)")
    if bus:
        p.add_argument("--no-launch", action="store_true",
                       help="fail instead of starting a stack when none is running")
        p.add_argument("--timeout", type=float, default=30.0, help="per request, seconds")
        p.add_argument("--wait", type=float, default=5.0,
                       help="how long to wait for the services of a running stack, seconds")
    return p


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="scaffold", description="Parental scaffolding in simulation: stack and key space.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = _common(sub.add_parser("up", help="start the stack (attached unless --detach)"),
                bus=False)
    p.add_argument("--detach", "-d", action="store_true")
    p.set_defaults(func=cmd_compose, only=None)
    p = _common(sub.add_parser("down", help="stop the stack of this namespace"), bus=False)
    p.add_argument("--grace-timeout", dest="timeout", type=float, default=60.0)
    p.set_defaults(func=cmd_compose)
    p = _common(sub.add_parser("status", help="per process: pid, up, ready, restarts"),
                bus=False)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_compose)
    p = _common(sub.add_parser("logs", help="process output as 'name | line'"), bus=False)
    p.add_argument("name", nargs="?")
    p.add_argument("--follow", "-f", action="store_true")
    p.set_defaults(func=cmd_compose)

    p = _common(sub.add_parser("state", help="a service's <service>/state as JSON"), bus=True)
    p.add_argument("service", help=f"one of {', '.join(SERVICES)} (or any service on the bus)")
    p.add_argument("--json", action="store_true", help="full JSON (arrays as lists)")
    p.set_defaults(func=cmd_state)

    p = _common(sub.add_parser("objects", help="the bundled objects (sim/scene/catalog)"),
                bus=True)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_objects)

    conf = sub.add_parser("config", help="the services' effective configuration")
    csub = conf.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    p = _common(csub.add_parser("show", help="each service's config as a stack started here "
                                              "would load it (TOML; --json)"), bus=False)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_config)

    scene = sub.add_parser("scene", help="spawn objects, reset the scene")
    ssub = scene.add_subparsers(dest="scene_command", required=True, metavar="ACTION")
    p = _common(ssub.add_parser("spawn", help="put an object on the table"), bus=True)
    p.add_argument("--object", required=True, help="bundled name (scaffold objects) or URDF path")
    p.add_argument("--xy", type=parse_xy, default=(0.0, 0.0), metavar="DX,DY",
                   help="offset in metres from the default object spot")
    p.add_argument("--yaw", type=finite_float, default=0.0, metavar="DEG")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_scene)
    p = _common(ssub.add_parser("reset", help="remove objects, robot home"), bus=True)
    p.add_argument("--seed", type=int)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_scene)

    p = _common(sub.add_parser("perceive", help="the objects in the current frame"), bus=True)
    p.add_argument("--json", action="store_true")
    p.add_argument("--points", action="store_true", help="include points and voxels in --json")
    p.set_defaults(func=cmd_perceive)

    for name, helptext in (("calibrate", "wrench compensation and camera-to-robot transform"),
                           ("demo", "calibrate if needed, spawn an object, perceive it")):
        p = _common(sub.add_parser(name, help=helptext), bus=True)
        p.add_argument("--wrench-poses", type=int, help="orientations for the wrench fit")
        p.add_argument("--json", action="store_true")
        if name == "calibrate":
            g = p.add_mutually_exclusive_group()
            g.add_argument("--camera-only", action="store_true")
            g.add_argument("--wrench-only", action="store_true")
            p.set_defaults(func=cmd_calibrate)
        else:
            p.add_argument("--object", default="mug")
            p.add_argument("--xy", type=parse_xy, default=(0.0, 0.0), metavar="DX,DY")
            p.add_argument("--yaw", type=finite_float, default=0.0, metavar="DEG")
            p.add_argument("--seed", type=int, default=0)
            p.add_argument("--recalibrate", action="store_true")
            p.set_defaults(func=cmd_demo, camera_only=True, wrench_only=False)
    commands.add_parsers(sub, _common)  # run <tree>, detect-handles, grasp
    imitation_commands.add_parsers(sub, _common)  # run explore|..., imitate, demos
    sweep.add_parser(sub, _common)  # sweep: stages over seeds on Dask
    return parser


def _sigterm_to_interrupt(_signo: int, _frame: Any) -> None:
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None, out: TextIO | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    out = out or sys.stdout
    if args.func is not cmd_compose:  # an embedded stack must be stopped on SIGTERM too
        signal.signal(signal.SIGTERM, _sigterm_to_interrupt)
    try:
        return args.func(args, out)
    except RemoteError as exc:
        field = f" (field {exc.field})" if exc.field else ""
        print(f"error: {exc.code}: {exc.message}{field}", file=sys.stderr)
        return 2
    except ScaffoldError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
