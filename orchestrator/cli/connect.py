"""Reaching the services: the connector a command is given.

A command that needs the bus calls ``connect(args, needs)`` and gets a context manager
yielding a bus with ``needs`` up. The default, :func:`stack_connector`, uses the stack
running at the endpoint or starts one for the command's duration (the embedded default);
``--no-launch`` turns that into an error pointing at ``scaffold up``. Tests pass a connector
yielding a fake bus, so no command reaches for a module global.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager
from typing import Any

from deploy import compose
from orchestrator.cli.common import CliError
from services.common.config import bus_config_from_args, data_dir_from_args
from services.common.errors import BusTimeout

Connector = Callable[[argparse.Namespace, Sequence[str]], AbstractContextManager[Any]]


@contextlib.contextmanager
def stack_connector(args: argparse.Namespace, needs: Sequence[str]) -> Iterator[Any]:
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
