"""Processes: the errors, placeholders, exits, liveness and process groups of a stack.

Processes are only ever signalled by the pids and process groups compose started itself.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import string
import sys
from collections.abc import Mapping
from pathlib import Path

from services.common.errors import ConfigError, ScaffoldError

PROJECT_ROOT = Path(__file__).resolve().parents[2]


class ComposeError(ScaffoldError):
    """A stack could not be started, reached or stopped."""


class StartupError(ComposeError):
    """A process did not become ready (timeout, crash, or gave up restarting)."""


class StackRunning(ComposeError):
    """Another supervisor already owns this state directory."""



def endpoint_address(endpoint: str) -> tuple[str, int]:
    """``tcp/127.0.0.1:7448`` -> ("127.0.0.1", 7448)."""
    proto, _, rest = endpoint.partition("/")
    host, _, port = rest.rpartition(":")
    if proto != "tcp" or not host or not port.isdigit():
        raise ConfigError("endpoint", f"{endpoint!r} is not tcp/HOST:PORT")
    return host.strip("[]"), int(port)


def port_accepts(endpoint: str, timeout: float = 0.3) -> bool:
    """Whether something listens at the endpoint (a TCP connect succeeds)."""
    host, port = endpoint_address(endpoint)
    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def render(template: str, subs: Mapping[str, str], where: str) -> str:
    """Fill ``{placeholder}``s; an unknown one is a ConfigError naming where it was."""
    for _lit, fname, spec, conv in string.Formatter().parse(template):
        if fname is not None and (fname not in subs or spec or conv):
            raise ConfigError(where, f"unknown placeholder {{{fname}}} (known: {sorted(subs)})")
    return template.format_map(subs)


# the exit code recorded for an adopted process that ended: it is not this supervisor's
# child, so its real status cannot be waited for (no real exit code is this large)
EXIT_UNKNOWN = 256


def describe_exit(returncode: int) -> str:
    if returncode == EXIT_UNKNOWN:
        return "exited (status unknown: started by an earlier supervisor)"
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exited with code {returncode}"


def tail_lines(path: Path, n: int = 15) -> list[str]:
    try:
        with path.open("rb") as fh:
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(0, size - 16384))
            data = fh.read()
    except OSError:
        return []
    return data.decode(errors="replace").splitlines()[-n:]


def pid_alive(pid: int | None) -> bool:
    if not pid:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie has exited; it only waits to be reaped
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[1].split()[0] != b"Z"
    except (OSError, IndexError):
        return True


def start_time(pid: int | None) -> int | None:
    """The process's start time in clock ticks since boot (/proc/<pid>/stat field 22): with
    the pid, it names one process for good, since a reused pid starts later."""
    if not pid:
        return None
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return int(fh.read().rsplit(b")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


def cmdline(pid: int) -> list[str] | None:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return None
    return [a.decode(errors="replace") for a in raw.split(b"\0")[:-1]]


def scaffold_environ(pid: int) -> dict[str, str] | None:
    """The SCAFFOLD_* part of the environment the process was started with."""
    try:
        raw = Path(f"/proc/{pid}/environ").read_bytes()
    except OSError:
        return None
    out = {}
    for item in raw.split(b"\0"):
        k, eq, v = item.decode(errors="replace").partition("=")
        if eq and k.startswith("SCAFFOLD_"):
            out[k] = v
    return out


def same_process(pid: int | None, started: int | None, argv: list[str] | None = None) -> bool:
    """Whether ``pid`` is still the very process recorded with that start time (and
    command line): alive, not a zombie, not a later process that reused the pid."""
    if not pid or started is None or not pid_alive(pid):
        return False
    if start_time(pid) != started:
        return False
    return argv is None or cmdline(pid) == list(argv)


def group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _signal_group(pgid: int, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


# run in the child, in place of the command, before it becomes the command: a fresh
# interpreter with one thread, so nothing can hold a lock it needs (a preexec_fn runs in a
# fork of a process whose zenoh, BLAS and logging threads may hold one: it once deadlocked
# a child before its exec, and the parent's Popen with it)
_DEATHSIG = """import ctypes, os, sys
ctypes.CDLL(None, use_errno=True).prctl(1, int(sys.argv[1]), 0, 0, 0)  # PR_SET_PDEATHSIG
if os.getppid() != int(sys.argv[2]):
    sys.exit(1)  # the parent died before the prctl: nothing would ever signal this process
try:
    os.execvp(sys.argv[3], sys.argv[3:])
except OSError as exc:
    sys.stderr.write(f"cannot start {sys.argv[3]}: {exc}\\n")
    sys.exit(127)
"""


def with_parent_death_signal(argv: list[str]) -> list[str]:
    """``argv`` started so that it gets SIGTERM when the thread that started it exits, so a
    killed supervisor leaves no orphans. Only an embedded stack (one a program holds for its
    own duration) and a sweep's children use it; the children of ``up`` and ``up --detach``
    outlive a killed supervisor, for the next one to adopt.

    PR_SET_PDEATHSIG fires when the *thread* that forked the child exits, which is why every
    child is started from the one supervisor thread. It is set by a small exec wrapper (the
    same pid becomes the command, and the setting survives the exec), not by a preexec_fn,
    which Python documents as unsafe in a process with threads. Off Linux: ``argv`` as is.
    """
    if not sys.platform.startswith("linux"):
        return list(argv)
    return [sys.executable, "-S", "-c", _DEATHSIG, str(int(signal.SIGTERM)), str(os.getpid()),
            *argv]
