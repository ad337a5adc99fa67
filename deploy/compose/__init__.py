"""Start, supervise and stop the scaffold stack described by ``deploy/stack.toml``.

One supervisor owns the processes: it starts the router, then each service in dependency
order, waiting for each to be ready; restarts a crashed one with exponential backoff up to
a maximum; probes each bus service's ``<service>/health`` and restarts a hung one (SIGKILL
to its group after ``restart.health_failures`` failed probes); and stops them all (SIGTERM
to each process group, SIGKILL after a grace period). The children of ``up`` and ``up
--detach`` outlive a killed supervisor, and the next one on the same state directory adopts
them (same pid, /proc start time, command line and SCAFFOLD_* settings, and a health reply)
instead of starting duplicates; an embedded stack's children die with their program.
It runs attached (``up``), detached in its own session (``up --detach``), or
inside another program through :class:`Stack` (the CLI's embedded stack, the tests).

Everything about a running stack lives in its state directory ``<data_dir>/compose/<ns>/``:
``state.json`` (pids, up, ready, restarts), ``lock`` (held by the live supervisor, so a
dead one is never mistaken for a live one), and ``logs/<name>.log`` (each child's stdout
and stderr; ``compose.log`` holds the supervisor's own events). ``status``, ``logs`` and
``down`` work from that directory alone, so they need not be the process that ran ``up``.

Processes are only ever signalled by the pids and process groups compose started itself.

- topology.py: Restart, Ready, ProcessSpec, Topology; parse_topology, load_topology
- process.py: errors, placeholders, exits, pid, start-time and process-group checks,
  PDEATHSIG through an exec wrapper (embedded stacks and sweep trials only)
- supervisor.py: the supervisor thread (start order, adoption, readiness and health probes,
  restart backoff, stop)
- stack.py: :class:`Stack`, the supervisor a program holds
- state.py: the state directory and lock; status, down, logs, detached runs
- cli.py: ``up``/``down``/``status``/``logs`` and config forwarding (``python -m deploy.compose``)
"""

# ``X as X``: a name outside __all__ that callers use as ``compose.X``
from deploy.compose.cli import add_stack_args as add_stack_args
from deploy.compose.cli import build_parser, main, run_command
from deploy.compose.cli import forward_config as forward_config
from deploy.compose.cli import run_attached as run_attached
from deploy.compose.cli import run_supervisor as run_supervisor
from deploy.compose.cli import scoped_overrides as scoped_overrides
from deploy.compose.process import PROJECT_ROOT as PROJECT_ROOT
from deploy.compose.process import (
    ComposeError,
    StackRunning,
    StartupError,
    endpoint_address,
    port_accepts,
)
from deploy.compose.process import describe_exit as describe_exit
from deploy.compose.process import group_alive as group_alive
from deploy.compose.process import pid_alive as pid_alive
from deploy.compose.process import render as render
from deploy.compose.process import tail_lines as tail_lines
from deploy.compose.process import with_parent_death_signal as with_parent_death_signal
from deploy.compose.stack import Stack
from deploy.compose.state import (
    LogFollower,
    down,
    format_status,
    log_files,
    read_state,
    start_detached,
    state_dir_for,
)
from deploy.compose.topology import DEFAULT_TOPOLOGY as DEFAULT_TOPOLOGY
from deploy.compose.topology import PLACEHOLDERS as PLACEHOLDERS
from deploy.compose.topology import READY_KINDS as READY_KINDS
from deploy.compose.topology import RESTART_POLICIES as RESTART_POLICIES
from deploy.compose.topology import (
    ProcessSpec,
    Ready,
    Restart,
    Topology,
    load_topology,
    parse_topology,
)

__all__ = [
    "ComposeError", "StartupError", "StackRunning", "Restart", "Ready", "ProcessSpec",
    "Topology", "parse_topology", "load_topology", "Stack", "read_state", "format_status",
    "down", "start_detached", "LogFollower", "log_files", "state_dir_for", "port_accepts",
    "endpoint_address", "main", "run_command", "build_parser",
]
