"""Names and files checked before any stack is started: a typo in ``--object`` or
``--demo`` is a usage error (exit 2) naming what is wrong, not a stack's startup and a
service's error reply a minute later."""

from __future__ import annotations

import argparse
from pathlib import Path

from orchestrator.cli.common import UsageError
from services.common.errors import RequestError

OBJECT_FLAGS = ("object", "objects", "teach", "eval_objects")


def _object(name: str, flag: str) -> None:
    from services.sim.objects import SET_NAMES, resolve

    if name in SET_NAMES and flag != "object":
        return
    try:
        resolve(name)
    except RequestError as exc:
        raise UsageError(f"--{flag.replace('_', '-')}: {exc.message}") from exc


def _demo(spec: str) -> None:
    from services.evaluation.random_demos import load_demo

    try:
        load_demo(spec)
    except RequestError as exc:
        where = f"{spec}: " if Path(spec).suffix == ".json" or "/" in spec else ""
        field = f" (field {exc.field})" if exc.field and exc.field != "demo" else ""
        raise UsageError(f"--demo {where}{exc.message}{field}") from exc


def check_args(args: argparse.Namespace) -> None:
    """Every object and demo a command names exists and parses (raises UsageError)."""
    for flag in OBJECT_FLAGS:
        value = getattr(args, flag, None)
        if not value:
            continue
        items = value if isinstance(value, list) else str(value).split(",")
        for item in (x.strip() for x in items):
            if item:
                _object(item, flag)
    demo = getattr(args, "demo", None)
    if demo:
        _demo(str(demo))
