"""``scaffold``: parse, resolve the command's handler, run it, map its errors to exit codes.

Expected failures print one ``error:`` line: a service's error reply exits 2, anything else
(timeouts, startup, a failed stage) exits 1, an interrupt 130. SIGTERM interrupts too, so an
embedded stack is stopped when the command is killed.
"""

from __future__ import annotations

import importlib
import signal
import sys
from collections.abc import Callable, Sequence
from typing import Any, TextIO

from orchestrator.cli.connect import Connector, stack_connector
from orchestrator.cli.parser import build_parser
from services.common.errors import RemoteError, ScaffoldError

COMPOSE = "orchestrator.cli.stack:compose_command"  # manages the stack; its own signals

Command = Callable[..., int]  # (args, out, connect) -> exit code


def resolve(handler: str) -> Command:
    """``"package.module:function"`` -> the function (imported only now)."""
    module, _, name = handler.partition(":")
    return getattr(importlib.import_module(module), name)


def _sigterm_to_interrupt(_signo: int, _frame: Any) -> None:
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None, out: TextIO | None = None,
         connect: Connector | None = None) -> int:
    """Run one scaffold command; ``connect`` is the Connector (default: the stack's)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    out = out or sys.stdout
    connect = connect or stack_connector
    if args.handler != COMPOSE:  # an embedded stack must be stopped on SIGTERM too
        signal.signal(signal.SIGTERM, _sigterm_to_interrupt)
    try:
        return resolve(args.handler)(args, out, connect)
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
