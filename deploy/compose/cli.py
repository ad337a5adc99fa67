"""Start, supervise and stop the scaffold stack described by ``deploy/stack.toml``.

The command line (``python -m deploy.compose up|down|status|logs``, shared with the
``scaffold`` CLI through :func:`run_command`): ``up`` runs attached, printing every
child's output, or detached in its own session (``up --detach``, the hidden
``supervise`` command is the daemon's body); config reaches every child as environment.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from deploy.compose.stack import Stack
from deploy.compose.state import (
    LogFollower,
    down,
    format_status,
    log_files,
    read_state,
    start_detached,
    state_dir_for,
)
from deploy.compose.topology import DEFAULT_TOPOLOGY, load_topology
from services.common.config import (
    DEFAULT_ENDPOINT,
    DEFAULT_NS,
    bus_config_from_args,
    data_dir_from_args,
)
from services.common.errors import ConfigError, ScaffoldError


def _install_stop_signals(stack: Stack) -> None:
    def on_signal(_signo: int, _frame: Any) -> None:
        stack.request_stop()

    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, on_signal)


def run_attached(stack: Stack, out: TextIO = sys.stdout) -> int:
    """``up`` in the foreground: print every child's output as ``name | line`` until a signal."""
    files = [("compose", stack.log_dir / "compose.log")] + [
        (n, stack.log_dir / f"{n}.log") for n in stack.topology.names
    ]
    follower = LogFollower(files, out, from_start=True)
    stop_follow = threading.Event()
    printer = threading.Thread(target=follower.run, args=(stop_follow,), daemon=True)
    _install_stop_signals(stack)
    stack.start(wait=False)
    printer.start()
    try:
        while not stack.wait(0.2):
            pass
    finally:
        stop_follow.set()
        printer.join(2.0)
    return 1 if stack.error is not None else 0


def run_supervisor(stack: Stack) -> int:
    """The body of the detached daemon: supervise until SIGTERM."""
    _install_stop_signals(stack)
    stack.start(wait=False)
    while not stack.wait(0.5):
        pass
    return 1 if stack.error is not None else 0



# ---------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------


def forward_config(args: argparse.Namespace) -> None:
    """A ``--config`` file and ``--set SECTION.FIELD=VALUE`` reach every child the way
    services read them: SCAFFOLD_CONFIG and SCAFFOLD_<SECTION>_<FIELD> (checked here
    against the service's config dataclass, so a typo fails before anything starts)."""
    path = getattr(args, "config", None)
    if path:
        if not Path(path).is_file():
            raise ConfigError("--config", f"no such file {path}")
        os.environ["SCAFFOLD_CONFIG"] = str(Path(path).resolve())
    for name, value in scoped_overrides(getattr(args, "set", None) or []).items():
        os.environ[name] = value


def scoped_overrides(items: Sequence[str]) -> dict[str, str]:
    """``["sim.range_noise_m=0.02", ...]`` -> {SCAFFOLD_SIM_RANGE_NOISE_M: "0.02", ...}."""
    from services.common.config import normalise_key, service_override

    out: dict[str, str] = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or "." not in key:
            raise ConfigError(f"--set {item}", "want SECTION.FIELD=VALUE, e.g. "
                              "sim.range_noise_m=0.02 (a service's config field)")
        name, v = service_override(normalise_key(key), value.strip())
        out[name] = v
    return out


def only_names(items: Sequence[str] | None) -> list[str]:
    """``["sim,force_control", "perception"]`` -> ``["sim", "force_control", "perception"]``."""
    return [n.strip() for item in items or [] for n in item.split(",") if n.strip()]


def add_stack_args(parser: argparse.ArgumentParser, *, topology: bool = True) -> None:
    parser.add_argument("--endpoint", help=f"router endpoint (env SCAFFOLD_ENDPOINT, default "
                                           f"{DEFAULT_ENDPOINT})")
    parser.add_argument("--ns", help=f"namespace (env SCAFFOLD_NS, default {DEFAULT_NS})")
    parser.add_argument("--data-dir", help="data directory (env SCAFFOLD_DATA_DIR, default "
                                           "./.scaffold); compose state in <data-dir>/compose/<ns>")
    parser.add_argument("--config", help="TOML config file for the services (env SCAFFOLD_CONFIG)")
    if topology:
        parser.add_argument("--topology", default=str(DEFAULT_TOPOLOGY),
                            help="topology TOML (default deploy/stack.toml)")


def build_parser(prog: str = "compose") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("up", help="start the stack (attached unless --detach)")
    p.add_argument("--detach", "-d", action="store_true", help="run a supervisor daemon")
    p.add_argument("--only", action="append", metavar="NAMES",
                   help="start only these processes and the router (comma-separated or "
                   "repeatable); what they depend on runs elsewhere, e.g. on another host "
                   "whose router this one joins with --peer")
    p.add_argument("--peer", action="append", metavar="ENDPOINT",
                   help="join this router to another host's (repeatable)")
    p.add_argument("--allow-remote", action="store_true", default=None,
                   help="allow non-loopback endpoints (the stack's credentials are required)")
    _with(p)
    add_stack_args(p)
    p = sub.add_parser("down", help="stop a detached (or attached) stack")
    p.add_argument("--timeout", type=float, default=60.0)
    add_stack_args(p)
    p = sub.add_parser("status", help="per process: pid, up, ready, restarts")
    p.add_argument("--json", action="store_true")
    add_stack_args(p)
    p = sub.add_parser("logs", help="the processes' output as 'name | line'")
    p.add_argument("name", nargs="?", help="one process (default all, plus compose)")
    p.add_argument("--follow", "-f", action="store_true")
    add_stack_args(p)
    p = sub.add_parser("supervise", help=argparse.SUPPRESS)
    _with(p)
    add_stack_args(p)
    return parser


def _with(p: argparse.ArgumentParser) -> None:
    p.add_argument("--with", dest="extra", action="append", default=[], metavar="NAME",
                   help="also start this optional process, e.g. recorder (repeatable)")


def main(argv: list[str] | None = None, prog: str = "compose") -> int:
    args = build_parser(prog).parse_args(argv)
    return run_command(args)


def run_command(args: argparse.Namespace, out: TextIO | None = None) -> int:
    """Run a parsed compose command (shared with the ``scaffold`` CLI)."""
    out = out or sys.stdout
    try:
        cfg = bus_config_from_args(args)
        data_dir = data_dir_from_args(args)
        topology = getattr(args, "topology", None) or str(DEFAULT_TOPOLOGY)
        cmd = args.command
        forward_config(args)
        if cmd == "up" and args.detach:
            if getattr(args, "only", None):
                raise ConfigError("--only", "not supported with --detach")
            state = start_detached(cfg.ns, cfg.endpoint, data_dir, topology,
                                   extra=getattr(args, "extra", None) or [])
            out.write(format_status(state) + "\n")
            return 0
        if cmd in ("up", "supervise"):
            only = only_names(getattr(args, "only", None))
            topo: Any = topology
            if only:
                full = load_topology(topology)
                topo = full.without(p.name for p in full.processes
                                    if p.name not in only and p.name != "router")
            stack = Stack(cfg.ns, cfg.endpoint, data_dir, topology=topo,
                          services=[*only, "router"] if only else None,
                          extra=getattr(args, "extra", None) or [],
                          mode="attached" if cmd == "up" else "detached",
                          peers=cfg.peers, allow_remote=cfg.allow_remote)
            return run_attached(stack, out) if cmd == "up" else run_supervisor(stack)
        if cmd == "down":
            out.write(down(data_dir, cfg.ns, args.timeout) + "\n")
            return 0
        if cmd == "status":
            state = read_state(data_dir, cfg.ns)
            if args.json:
                out.write(json.dumps(state if state is not None else
                                     {"ns": cfg.ns, "running": False, "processes": []},
                                     indent=2) + "\n")
            else:
                out.write(format_status(state, cfg.ns, str(state_dir_for(data_dir, cfg.ns)))
                          + "\n")
            return 0 if state is not None and state["running"] else 1
        if cmd == "logs":
            files = log_files(data_dir, cfg.ns, load_topology(topology), args.name)
            follower = LogFollower(files, out, from_start=True)
            if not args.follow:
                follower.poll()
                return 0
            stop = threading.Event()
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, lambda *_: stop.set())
            follower.run(stop)
            return 0
    except ScaffoldError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    raise AssertionError(f"unhandled command {args.command}")
