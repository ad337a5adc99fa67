"""``scaffold``: parse, resolve the command's handler, run it, map its errors to exit codes.

Exit codes (``common.EXIT_CODES``, also in ``--help``): 0 done, 1 the task failed, 2 a usage
error, 3 a service's error reply or no reachable stack, 130 interrupted. An expected failure
prints one ``error:`` line, or under ``--json`` one JSON object on stderr, so that stdout
holds only the command's own JSON document. SIGTERM interrupts too, so an embedded stack is
stopped when the command is killed.
"""

from __future__ import annotations

import importlib
import json
import signal
import sys
from collections.abc import Callable, Sequence
from typing import Any, TextIO

from orchestrator.cli import parser as cli_parser
from orchestrator.cli.common import (
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_STACK,
    EXIT_USAGE,
    CliError,
)
from orchestrator.cli.connect import Connector, stack_connector
from services.common.errors import (
    BusTimeout,
    ConfigError,
    RemoteError,
    RequestError,
    ScaffoldError,
)
from services.common.stackdump import dump_stacks_on_signal

COMPOSE = "orchestrator.cli.stack:compose_command"  # manages the stack; its own signals

Command = Callable[..., int]  # (args, out, connect) -> exit code


def resolve(handler: str) -> Command:
    """``"package.module:function"`` -> the function (imported only now)."""
    module, _, name = handler.partition(":")
    return getattr(importlib.import_module(module), name)


def _sigterm_to_interrupt(_signo: int, _frame: Any) -> None:
    raise KeyboardInterrupt


def classify(exc: BaseException) -> tuple[int, dict[str, Any]]:
    """An expected failure's exit code and its JSON form ``{kind, message, code?, field?}``."""
    if isinstance(exc, RemoteError):
        return EXIT_STACK, {"kind": "service", "code": exc.code, "message": exc.message,
                            "field": exc.field, "key": getattr(exc, "key", None)}
    if isinstance(exc, BusTimeout):
        return EXIT_STACK, {"kind": "timeout", "message": str(exc)}
    if isinstance(exc, CliError):
        kind = {EXIT_USAGE: "usage", EXIT_STACK: "stack"}.get(exc.exit_code, "failed")
        return exc.exit_code, {"kind": kind, "message": str(exc)}
    if isinstance(exc, (ConfigError, RequestError)):  # checked here, before any stack
        return EXIT_USAGE, {"kind": "usage", "message": str(exc),
                            "field": getattr(exc, "field", None)}
    from deploy.compose import ComposeError

    if isinstance(exc, ComposeError):
        return EXIT_STACK, {"kind": "stack", "message": str(exc)}
    return EXIT_FAILED, {"kind": "failed", "message": str(exc)}


def report_error(exc: BaseException, *, as_json: bool) -> int:
    code, doc = classify(exc)
    if as_json:
        print(json.dumps({"error": {**doc, "exit_code": code}}), file=sys.stderr)
    elif doc["kind"] == "service":
        field = f" (field {doc['field']})" if doc.get("field") else ""
        print(f"error: {doc['code']}: {doc['message']}{field}", file=sys.stderr)
    else:
        print(f"error: {doc['message']}", file=sys.stderr)
    return code


def main(argv: Sequence[str] | None = None, out: TextIO | None = None,
         connect: Connector | None = None) -> int:
    """Run one scaffold command; ``connect`` is the Connector (default: the stack's)."""
    if argv is None:  # run as a program: `kill -USR1 PID` writes where each thread is to stderr
        dump_stacks_on_signal()
    argv = list(sys.argv[1:] if argv is None else argv)
    as_json = "--json" in argv
    cli_parser.Parser.json_errors = as_json
    try:
        args = cli_parser.build_parser().parse_args(argv)
    except SystemExit as exc:  # argparse: --help / --version (0) or a usage error (2)
        return int(exc.code or 0)
    args.argv = argv
    out = out or sys.stdout
    connect = connect or stack_connector
    if args.handler != COMPOSE:  # an embedded stack must be stopped on SIGTERM too
        signal.signal(signal.SIGTERM, _sigterm_to_interrupt)
    try:
        from orchestrator.cli.validate import check_args

        check_args(args)
        return resolve(args.handler)(args, out, connect)
    except ScaffoldError as exc:
        return report_error(exc, as_json=as_json)
    except KeyboardInterrupt:
        if as_json:
            print(json.dumps({"error": {"kind": "interrupted", "message": "interrupted",
                                        "exit_code": EXIT_INTERRUPTED}}), file=sys.stderr)
        else:
            print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
