"""Every command's help renders (a stray % in a help string breaks argparse's help)."""

from __future__ import annotations

import argparse

from orchestrator.cli import build_parser


def _parsers(p: argparse.ArgumentParser):
    yield p
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _parsers(sub)


def test_every_help_renders() -> None:
    seen = 0
    for p in _parsers(build_parser()):
        assert p.format_help()
        seen += 1
    assert seen > 10
