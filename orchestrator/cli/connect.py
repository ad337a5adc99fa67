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
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

from deploy import compose
from orchestrator.cli.common import (
    StackUnreachable,
    UsageError,
    env_set,
    recording_path,
    want_gui,
)
from services.common.config import bus_config_from_args, data_dir_from_args
from services.common.errors import BusTimeout

Connector = Callable[[argparse.Namespace, Sequence[str]], AbstractContextManager[Any]]


@contextlib.contextmanager
def stack_connector(args: argparse.Namespace, needs: Sequence[str]) -> Iterator[Any]:
    """A Bus to a stack with ``needs`` up: the running one, or one started for this command."""
    cfg = bus_config_from_args(args)
    want_gui(args)
    compose.forward_config(args)
    stack: compose.Stack | None = None
    running = compose.port_accepts(cfg.endpoint)
    if running and getattr(args, "set", None):
        raise UsageError(
            f"--set {' '.join(args.set)}: a service's config is read when it starts, and the "
            f"stack at {cfg.endpoint} (ns {cfg.ns}) is running: stop it (`scaffold down`) "
            "and give --set to `scaffold up` or to this command")
    if not running:
        if args.no_launch:
            raise StackUnreachable(
                f"no scaffold stack at {cfg.endpoint} (ns {cfg.ns}): start one with "
                f"`scaffold up --detach --endpoint {cfg.endpoint} --ns {cfg.ns}`"
                " (or drop --no-launch to start one for this command)"
            )
        data_dir = data_dir_from_args(args)
        print(f"scaffold: no stack at {cfg.endpoint}; starting one (ns {cfg.ns}, data "
              f"{data_dir}) for this command ...", file=sys.stderr, flush=True)
        recording = recording_path(args, _tree(args))
        # the children's environment is taken when the stack is built
        with env_set("SCAFFOLD_RECORDER_PATH", None if recording is None else str(recording)):
            stack = compose.Stack(cfg.ns, cfg.endpoint, data_dir, topology=args.topology,
                                  mode="embedded", extra=["recorder"] if recording else [])
    recorder: subprocess.Popen | None = None
    try:
        if stack is not None:
            stack.start(wait=True)
        elif recording_path(args, _tree(args)) is not None:
            recorder = start_recorder(args, cfg.endpoint, cfg.ns)
        from services.common.bus import Bus  # zenoh only for the commands that use it

        with Bus(cfg) as bus:
            if recorder is not None:
                bus.wait_for(["recorder"], timeout=30.0)
            try:
                bus.wait_for(needs, timeout=args.wait if stack is None else 30.0)
            except BusTimeout as exc:
                missing = sorted(set(needs) - bus.alive())
                raise StackUnreachable(
                    f"a router answers at {cfg.endpoint} but not {missing} in ns {cfg.ns}: "
                    "is the stack running (`scaffold status`)? wrong --ns?"
                ) from exc
            yield bus
    finally:
        if recorder is not None:
            stop_recorder(recorder)
        if stack is not None:
            stack.stop()
        if getattr(args, "record", False) and getattr(args, "run_dir", None) is not None:
            print(f"scaffold: recording {Path(args.run_dir) / 'recording.mcap'}",
                  file=sys.stderr, flush=True)


def _tree(args: argparse.Namespace) -> str:
    return getattr(args, "tree", None) or str(getattr(args, "command", "run"))


def start_recorder(args: argparse.Namespace, endpoint: str, ns: str) -> subprocess.Popen:
    """A recorder beside a running stack, for this command only (its own process group)."""
    path = recording_path(args, _tree(args))
    cmd = [sys.executable, "-m", "services.recorder", "--endpoint", endpoint, "--ns", ns,
           "--data-dir", str(data_dir_from_args(args)), "--set", f"path={path}"]
    return subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def stop_recorder(proc: subprocess.Popen, grace_s: float = 20.0) -> None:
    """SIGTERM: the recorder writes what it holds and closes the file (its footer)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
