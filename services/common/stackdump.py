"""Where is a process stuck? Each of the stack's processes, and the ``scaffold`` command,
writes every thread's Python stack to stderr (a service's log) on STACK_DUMP_SIGNAL and runs
on; compose sends it before it kills a hung service or gives up on one that never got
ready. Kept apart from the service base so compose and the CLI load no zenoh for it."""

from __future__ import annotations

import faulthandler
import signal
import sys

STACK_DUMP_SIGNAL = signal.SIGUSR1


def dump_stacks_on_signal() -> None:
    """``kill -USR1 PID`` answers in the process's stderr, without a debugger."""
    faulthandler.register(STACK_DUMP_SIGNAL, file=sys.stderr, all_threads=True)
