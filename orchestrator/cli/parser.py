"""The whole ``scaffold`` command tree in one place (the stages' option groups: options.py).

Every command names its handler by dotted path (``handler="orchestrator.cli.grasp:guided"``),
resolved by the app at dispatch, so building the parser imports no command module: ``--help``
stays fast and no command module can import the parser back.

``scaffold run STAGE`` has one parser per stage holding only the options that stage reads;
the sweep checks a stage option against these parsers (orchestrator/cli/sweep.py).
"""

from __future__ import annotations

import argparse
import json
from typing import Any, ClassVar, NoReturn

from deploy.compose import DEFAULT_TOPOLOGY
from orchestrator.cli.common import EXIT_CODES, finite_float, parse_xy, positive_int
from orchestrator.cli.options import (
    GRASP_MODES,
    RUN_STAGES,
    SERVICES,
    STAGES,
    _detector,
    _imitation_mode,
    _json,
    _learner,
    _motion,
    _run_base,
    _tutor,
    camera_grid,
)
from services.common.config import add_common_args


class Parser(argparse.ArgumentParser):
    """argparse, except that under ``--json`` a usage error is one JSON object on stderr."""

    json_errors: ClassVar[bool] = False

    def error(self, message: str) -> NoReturn:
        if Parser.json_errors:
            doc = {"error": {"kind": "usage", "message": f"{self.prog}: {message}",
                             "exit_code": 2}}
            self.exit(2, json.dumps(doc) + "\n")
        super().error(message)


def version() -> str:
    from importlib import metadata

    try:
        return f"scaffold {metadata.version('scaffold')}"
    except metadata.PackageNotFoundError:  # run from a checkout that is not installed
        return "scaffold (not installed)"



def common(p: argparse.ArgumentParser, *, bus: bool, set_help: str | None = None
           ) -> argparse.ArgumentParser:
    """The flags of every command; ``bus``: and those of a command that reaches the stack."""
    add_common_args(p, set_help=set_help)
    p.add_argument("--topology", default=str(DEFAULT_TOPOLOGY),
                   help="stack topology for up / the embedded stack (default deploy/stack.toml)")
    if bus:
        p.add_argument("--no-launch", action="store_true",
                       help="fail instead of starting a stack when none is running")
        p.add_argument("--timeout", type=float, default=30.0, help="per request, seconds")
        p.add_argument("--wait", type=float, default=5.0,
                       help="how long to wait for the services of a running stack, seconds")
    return p


# --- the tree ------------------------------------------------------------------------------------


def _stack_commands(sub: Any) -> None:
    p = common(sub.add_parser("up", help="start the stack (attached unless --detach)"),
               bus=False)
    p.add_argument("--detach", "-d", action="store_true", help="start it in the background")
    _gui(p)
    p.add_argument("--record", action="store_true",
                   help="start the recorder too: every bus message to "
                        "RUNS/<timestamp>/recording.mcap until the stack stops")
    p.add_argument("--runs-dir", default="runs", help="where --record's directory goes")
    p.add_argument("--only", action="append", metavar="NAMES",
                   help="start only these services and the router, e.g. sim,force_control on "
                   "one host and perception,affordance,imitation on another (with --peer)")
    p.set_defaults(handler="orchestrator.cli.stack:up", extra=[])
    p = common(sub.add_parser("sim", help="the sim alone (and its router), attached: "
                                          "`scaffold sim --gui` to watch the robot"), bus=False)
    _gui(p)
    p.set_defaults(handler="orchestrator.cli.stack:sim_only")
    p = common(sub.add_parser("down", help="stop the stack of this namespace"), bus=False)
    p.add_argument("--grace-timeout", dest="timeout", type=float, default=60.0,
                   help="seconds before a process that will not stop is killed")
    p.set_defaults(handler="orchestrator.cli.stack:compose_command")
    p = common(sub.add_parser("status", help="per process: pid, up, ready, restarts"),
               bus=False)
    _json(p, "the stack's state as JSON")
    p.set_defaults(handler="orchestrator.cli.stack:compose_command")
    p = common(sub.add_parser("logs", help="process output as 'name | line'"), bus=False)
    p.add_argument("name", nargs="?", help="one process's output only")
    p.add_argument("--follow", "-f", action="store_true", help="keep printing new lines")
    p.set_defaults(handler="orchestrator.cli.stack:compose_command")

    p = common(sub.add_parser("state", help="a service's <service>/state as JSON"), bus=True)
    p.add_argument("service", help=f"one of {', '.join(SERVICES)} (or any service on the bus)")
    _json(p, "full JSON (arrays as lists)")
    p.set_defaults(handler="orchestrator.cli.stack:state")

    conf = sub.add_parser("config", help="the services' effective configuration")
    csub = conf.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    p = common(csub.add_parser("show", help="each service's config as a stack started here "
                                             "would load it (TOML; --json)"), bus=False)
    _json(p, "as JSON instead of TOML")
    p.set_defaults(handler="orchestrator.cli.stack:config_show")


def _scene_commands(sub: Any) -> None:
    p = common(sub.add_parser("objects", help="the bundled objects (read locally, no stack)"),
               bus=False)
    _json(p, "the catalog as JSON")
    p.set_defaults(handler="orchestrator.cli.scene:objects")

    scene = sub.add_parser("scene", help="spawn objects, reset the scene")
    ssub = scene.add_subparsers(dest="scene_command", required=True, metavar="ACTION")
    p = common(ssub.add_parser("spawn", help="put an object on the table"), bus=True)
    p.add_argument("--object", required=True, help="bundled name (scaffold objects) or URDF path")
    p.add_argument("--xy", type=parse_xy, default=(0.0, 0.0), metavar="DX,DY",
                   help="offset in metres from the default object spot")
    p.add_argument("--yaw", type=finite_float, default=0.0, metavar="DEG", help="the object's yaw")
    _json(p, "the sim's reply as JSON")
    p.set_defaults(handler="orchestrator.cli.scene:scene")
    p = common(ssub.add_parser("reset", help="remove objects, robot home"), bus=True)
    p.add_argument("--seed", type=int, help="the scene's new seed")
    _json(p, "the sim's reply as JSON")
    p.set_defaults(handler="orchestrator.cli.scene:scene")

    p = common(sub.add_parser("perceive", help="the objects in the current frame"), bus=True)
    _json(p, "the snapshot as JSON")
    p.add_argument("--points", action="store_true", help="include points and voxels in --json")
    p.set_defaults(handler="orchestrator.cli.scene:perceive")

    for name, helptext in (("calibrate", "wrench compensation and camera-to-robot transform"),
                           ("demo", "calibrate if needed, spawn an object, perceive it")):
        p = common(sub.add_parser(name, help=helptext), bus=True)
        p.add_argument("--wrench-poses", type=int, help="orientations for the wrench fit")
        _json(p)
        if name == "calibrate":
            camera_grid(p)
            g = p.add_mutually_exclusive_group()
            g.add_argument("--camera-only", action="store_true", help="the camera extrinsic only")
            g.add_argument("--wrench-only", action="store_true", help="the wrench model only")
            g.add_argument("--list", action="store_true",
                           help="list the kept camera calibrations (newest first) instead")
            g.add_argument("--restore", type=int, metavar="N",
                           help="install kept camera calibration N again instead")
            p.set_defaults(handler="orchestrator.cli.scene:calibrate")
        else:
            p.add_argument("--object", default="mug", help="bundled name or URDF path")
            p.add_argument("--xy", type=parse_xy, default=(0.0, 0.0), metavar="DX,DY",
                           help="offset in metres from the default object spot")
            p.add_argument("--yaw", type=finite_float, default=0.0, metavar="DEG",
                           help="the object's yaw")
            p.add_argument("--seed", type=int, default=0, help="the scene's seed")
            p.add_argument("--recalibrate", action="store_true",
                           help="calibrate the camera even if it is calibrated")
            p.set_defaults(handler="orchestrator.cli.scene:demo", camera_only=True,
                           wrench_only=False)


def _run_command(sub: Any) -> dict[str, argparse.ArgumentParser]:
    run = sub.add_parser("run", help="run a stage tree: " + ", ".join(STAGES),
                         description="Run one stage tree against the stack (a stack is started "
                                     "for the run when none is up) and write its report.")
    rsub = run.add_subparsers(dest="tree", required=True, metavar="STAGE")
    parsers = {}
    for name, (helptext, handler, add) in RUN_STAGES.items():
        p = common(rsub.add_parser(name, help=helptext, description=helptext), bus=True)
        _run_base(p)
        _record(p)
        add(p)
        p.set_defaults(handler=handler)
        parsers[name] = p
    return parsers


def _contract_commands(sub: Any) -> None:
    for name, handler, helptext in (
            ("detect-handles", "orchestrator.cli.grasp:detect",
             "spawn, perceive, classify the voxels (JSON contract)"),
            ("grasp", "orchestrator.cli.grasp:grasp", "one autonomous grasp (JSON contract)")):
        p = common(sub.add_parser(name, help=helptext), bus=True)
        p.add_argument("--object", required=True, help="bundled name or URDF path")
        p.add_argument("--xy", type=parse_xy, default=(0.0, 0.0), metavar="DX,DY",
                       help="offset in metres from the default object spot")
        p.add_argument("--yaw", type=finite_float, default=0.0, metavar="DEG",
                       help="the object's yaw")
        _json(p, "the contract's JSON document")
        p.add_argument("--seed", type=int, default=0, help="the scene's seed")
        _learner(p)
        _detector(p)
        _motion(p)
        if name == "grasp":
            p.add_argument("--mode", choices=GRASP_MODES, default="retarget",
                           help="how the grasp places the hand")
        else:
            p.add_argument("--picture", metavar="PNG",
                           help="also draw the camera view with the classified voxels here")
        p.set_defaults(handler=handler)

    p = common(sub.add_parser("imitate", help="observe a demonstration and imitate it "
                                              "(JSON contract)"), bus=True)
    _tutor(p, demo_required=True)
    _imitation_mode(p)
    _json(p, "the contract's JSON document")
    p.add_argument("--seed", type=int, default=0, help="the scene's and the tutor's seed")
    _motion(p)
    p.add_argument("--runs-dir", default="runs", help="where runs/<timestamp>/ go")
    p.add_argument("--no-report", action="store_true", help="write no runs/<timestamp>/")
    p.set_defaults(handler="orchestrator.cli.imitation:imitate")
    p = sub.add_parser("demos", help="the bundled demonstrations")
    _json(p, "the demonstrations as JSON")
    p.set_defaults(handler="orchestrator.cli.imitation:demos")


def _sweep_command(sub: Any) -> None:
    p = common(sub.add_parser(
        "sweep", help="run stages over seeds (and a grid) on Dask, with 95 %% intervals",
        description="Each seed x grid point is one trial: a whole stack of its own (namespace,"
                    " loopback port, data directory) running STAGES in order with --seed S."),
        bus=False,
        set_help="SECTION.FIELD=V: a service config field for every trial (env "
                 "SCAFFOLD_SECTION_FIELD); KEY=V: `scaffold run` option --KEY V for every "
                 "stage of the trial that has it (flags: true/false). Repeatable")
    p.add_argument("stages", nargs="?", metavar="STAGES",
                   help="a stage of `scaffold run`, or several comma-separated (run in order "
                        "on one stack), e.g. guided-grasp,autonomous-grasp; or curriculum")
    p.add_argument("--seeds", metavar="SEEDS", help="e.g. 100-109, 100,105,107, 100-102,200")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2",
                   help="a setting to vary (as --set; values with commas: V1|V2); trials = "
                        "the cartesian product x seeds. Repeatable")
    p.add_argument("--workers", type=int, default=1,
                   help="local Dask worker processes (default 1: one trial uses ~2 cores)")
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="submit to this Dask scheduler instead of a local cluster (the output "
                        "directory must be reachable from its workers)")
    _json(p, "print summary.json on stdout")
    p.add_argument("--out", metavar="DIR",
                   help="the sweep directory (default runs/sweep-<timestamp>); an existing "
                        "one resumes")
    p.add_argument("--resume", metavar="DIR",
                   help="resume the sweep in DIR: done trials are kept, failed ones rerun")
    p.add_argument("--dashboard", action="store_true",
                   help="serve the Dask dashboard on 127.0.0.1 (a random port; needs bokeh)")
    p.add_argument("--trial-timeout", type=float, default=3600.0, metavar="S",
                   help="per stage of a trial, seconds, before its processes are killed")
    p.set_defaults(handler="orchestrator.cli.sweep:sweep")


def _gui(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gui", action="store_true",
                   help="open pybullet's GUI (needs a display: DISPLAY or WAYLAND_DISPLAY)")


def _record(p: argparse.ArgumentParser) -> None:
    p.add_argument("--record", action="store_true",
                   help="record every bus message to runs/<timestamp>/recording.mcap "
                        "(open it in Foxglove; replay it with `scaffold replay`)")


def _view_commands(sub: Any) -> None:
    p = common(sub.add_parser("view", help="a live Foxglove WebSocket view of the running "
                                           "stack on 127.0.0.1"), bus=True)
    p.add_argument("--host", default="127.0.0.1", help="a loopback address to bind to")
    p.add_argument("--port", type=int, default=8765, help="the WebSocket port (0: any free)")
    p.add_argument("--seconds", type=float, default=None,
                   help="stop after this long (default: until interrupted)")
    p.set_defaults(handler="orchestrator.cli.tools:view")
    p = common(sub.add_parser(
        "replay", help="publish a recording's sensor streams onto the bus again, no sim"),
        bus=True)
    p.add_argument("file", help="a recording (.mcap) written by the recorder")
    p.add_argument("--rate", type=float, default=1.0,
                   help="x recorded sim time (2: twice as fast; 0: as fast as it goes)")
    p.add_argument("--keys", default="sim/camera/range,sim/robot/state",
                   help="the recorded keys to publish (comma-separated)")
    p.add_argument("--serve", default="perception",
                   help="with no stack running: the services to start around the replay, "
                        "comma-separated (never the sim)")
    _json(p, "the replay's summary as JSON")
    p.set_defaults(handler="orchestrator.cli.tools:replay")


def _bus_tools(sub: Any) -> None:
    p = common(sub.add_parser("keys", help="every declared key: kind, owner, payloads"),
               bus=False)
    p.add_argument("--service", help="only this service's keys")
    _json(p, "the keys as JSON")
    p.set_defaults(handler="orchestrator.cli.tools:keys")
    p = common(sub.add_parser("echo", help="print a key's samples as JSON lines"), bus=True)
    p.add_argument("key", help="SERVICE/PATH, e.g. perception/objects (zenoh wildcards allowed)")
    p.add_argument("--n", type=positive_int, default=None, help="stop after N samples")
    p.add_argument("--seconds", type=float, default=None, help="stop after this long")
    p.add_argument("--full", action="store_true", help="print large arrays in full")
    p.set_defaults(handler="orchestrator.cli.tools:echo")
    p = common(sub.add_parser("hz", help="a key's sample rate"), bus=True)
    p.add_argument("key", help="SERVICE/PATH, e.g. sim/robot/state")
    p.add_argument("--seconds", type=float, default=5.0, help="how long to count")
    _json(p, "the rate as JSON")
    p.set_defaults(handler="orchestrator.cli.tools:hz")
    p = common(sub.add_parser("call", help="send one request and print the reply"), bus=True)
    p.add_argument("key", help="SERVICE/PATH of a query, e.g. sim/scene/catalog")
    p.add_argument("payload", nargs="?", default="{}", help="the request as JSON (default {})")
    _json(p, "the reply as JSON (always JSON; arrays as lists)")
    p.set_defaults(handler="orchestrator.cli.tools:call")
    p = common(sub.add_parser("graph", help="the processes and their keys, as Graphviz DOT"),
               bus=False)
    p.add_argument("--png", metavar="FILE", help="also render FILE.png (needs Graphviz `dot`)")
    p.set_defaults(handler="orchestrator.cli.tools:graph")


def build() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    """The scaffold parser, and the parser of each ``scaffold run`` stage."""
    parser = Parser(prog="scaffold", epilog=EXIT_CODES,
                    description="Parental scaffolding in simulation: stack and key space.")
    parser.add_argument("--version", action="version", version=version())
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _stack_commands(sub)
    _scene_commands(sub)
    stages = _run_command(sub)
    _contract_commands(sub)
    _sweep_command(sub)
    _view_commands(sub)
    _bus_tools(sub)
    return parser, stages


def build_parser() -> argparse.ArgumentParser:
    return build()[0]


def stage_parsers() -> dict[str, argparse.ArgumentParser]:
    """Each ``scaffold run STAGE`` parser: what a sweep's stage option must satisfy."""
    return build()[1]
