"""The ``scaffold`` command line: parser.py (every command and option), app.py (dispatch and
exit codes), connect.py (reaching the stack), common.py (what the commands share), and one
module of commands per area (stack, scene, grasp, imitation, imitation_eval, curriculum,
sweep). Nothing is imported here, so importing one part loads only what it needs; ``main``
imports the app when called (a console script installed as ``orchestrator.cli:main`` keeps
working)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    from orchestrator.cli.connect import Connector


def main(argv: Sequence[str] | None = None, out: TextIO | None = None,
         connect: Connector | None = None) -> int:
    """``orchestrator.cli.app.main``, imported only now."""
    from orchestrator.cli.app import main as app_main

    return app_main(argv, out, connect)
