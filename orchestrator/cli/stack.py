"""The stack's own commands: ``up``, ``down``, ``status``, ``logs`` (deploy/compose/),
``state`` (a service's state) and ``config show``."""

from __future__ import annotations

import argparse
import json
import sys
from typing import TextIO

from deploy import compose
from orchestrator.cli.common import dumps, env_set, recording_path, want_gui
from orchestrator.cli.connect import Connector


def compose_command(args: argparse.Namespace, out: TextIO, _connect: Connector) -> int:
    """up, down, status, logs: compose runs them (they manage the stack, not use it)."""
    return compose.run_command(args, out)


def up(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    """``--gui`` and ``--record`` (the recorder process, writing where the stack's children
    are told by SCAFFOLD_RECORDER_PATH), then compose's up. The variable is set only while
    compose starts the processes, so nothing else this process runs later inherits it."""
    want_gui(args)
    path = recording_path(args, "up")
    if path is not None:
        args.extra = ["recorder"]
        print(f"scaffold: recording to {path}", file=sys.stderr, flush=True)
    with env_set("SCAFFOLD_RECORDER_PATH", None if path is None else str(path)):
        return compose_command(args, out, connect)


def sim_only(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    """The router and the sim, attached (``scaffold up --only sim``)."""
    want_gui(args)
    args.command, args.detach, args.only = "up", False, ["sim"]
    return compose_command(args, out, connect)


def state(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    with connect(args, [args.service]) as bus:
        reply = bus.request(args.service, "state", {}, timeout=args.timeout)
    out.write(dumps(reply, summarise=not args.json) + "\n")
    return 0


def config_show(args: argparse.Namespace, out: TextIO, _connect: Connector) -> int:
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
