"""What every command shares: JSON output, argument types, errors, timeouts, the report's
provenance and the record of a failed run. One copy, so both halves of the CLI print and
record a run the same way."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shlex
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from services.common.errors import ScaffoldError

if TYPE_CHECKING:  # the trees and reports load with the commands, not with the parser
    from orchestrator.trees import RunResult, Timeouts

BIG_ARRAY = 64  # arrays with more elements are summarised in text output
SETTLE_S = 0.6  # the imitation half's default --settle-s (wall seconds)


EXIT_DONE, EXIT_FAILED, EXIT_USAGE, EXIT_STACK, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
EXIT_CODES = ("exit codes: 0 done; 1 the task failed (a stage ended in failure, a grasp the "
              "robot judged not lifted, an imitation that failed); 2 usage error (options, "
              "names, files); 3 a service's error reply or no reachable stack; "
              "130 interrupted")


class CliError(ScaffoldError):
    """An expected failure of a command: printed as one line (a JSON object under --json)."""

    exit_code = EXIT_FAILED


class UsageError(CliError):
    """What was asked cannot be done as written (a name, a file, a combination): exit 2."""

    exit_code = EXIT_USAGE


class StackUnreachable(CliError):
    """No stack answers where the command looked: exit 3."""

    exit_code = EXIT_STACK


class StageFailed(CliError):
    """A stage tree ended in FAILURE; the message names the step and what to run."""


class TaskFailed(CliError):
    """The command ran, and the robot's task did not succeed (its document still printed)."""


# --- output -------------------------------------------------------------------------------------


def to_json(obj: Any, *, summarise: bool = False) -> Any:
    """Decoded payload -> JSON-able: arrays become lists (or a short summary), NaN -> null."""
    if isinstance(obj, np.ndarray):
        if summarise and obj.size > BIG_ARRAY:
            return f"<{obj.dtype} array {'x'.join(map(str, obj.shape))}>"
        return to_json(obj.tolist())
    if isinstance(obj, np.generic):
        return to_json(obj.item())
    if isinstance(obj, dict):
        return {str(k): to_json(v, summarise=summarise) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_json(v, summarise=summarise) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, bytes):
        return f"<{len(obj)} bytes>"
    return obj


def dumps(obj: Any, *, summarise: bool = False) -> str:
    return json.dumps(to_json(obj, summarise=summarise), indent=2)


def fmt_vec(v: Any, digits: int = 3) -> str:
    return "[" + ", ".join(f"{float(x):.{digits}f}" for x in np.asarray(v).ravel()) + "]"


def display(args: argparse.Namespace, out: TextIO) -> TextIO:
    """Where progress goes: stderr under --json, so stdout holds the one JSON document."""
    return sys.stderr if getattr(args, "json", False) else out


def emit(args: argparse.Namespace, out: TextIO, tree: str, res: RunResult,
         results: dict[str, Any], run_dir: Path | None, text: str) -> None:
    """A stage run's last word: its JSON document under --json, else the text and report."""
    if getattr(args, "json", False):
        doc = {"tree": tree, "status": res.status.value, "wall_s": round(res.wall_s, 2),
               **results, "run_dir": None if run_dir is None else str(run_dir)}
        out.write(dumps(doc) + "\n")
    else:
        out.write(text + (f"\nreport: {run_dir / 'report.md'}" if run_dir else "") + "\n")


# --- argument types -----------------------------------------------------------------------------


def parse_xy(text: str) -> tuple[float, float]:
    try:
        dx, dy = (float(s) for s in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--xy wants DX,DY in metres, got {text!r}") from exc
    if not (math.isfinite(dx) and math.isfinite(dy)):
        raise argparse.ArgumentTypeError("--xy values must be finite")
    return dx, dy


def finite_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from exc
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"not finite: {text!r}")
    return v


def float_list(text: str) -> tuple[float, ...]:
    try:
        return tuple(finite_float(s) for s in text.split(",") if s.strip())
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"want comma-separated degrees: {exc}") from exc


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from exc
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def name_list(text: str) -> list[str]:
    """``a,b,,c`` -> ["a", "b", "c"]."""
    return [k for k in text.split(",") if k]


def object_arg(obj: str) -> str:
    """A local URDF path is sent absolute (the sim resolves it from its own cwd)."""
    p = Path(obj)
    return str(p.resolve()) if p.suffix == ".urdf" and p.is_file() else obj


# --- timeouts, the record of a run ---------------------------------------------------------------


def settle(args: argparse.Namespace) -> float:
    given = getattr(args, "settle_s", None)
    return float(given) if given is not None else SETTLE_S


def timeouts(args: argparse.Namespace, *, settle_s: bool = False) -> Timeouts:
    """The steps' timeouts from --timeout and --motion-timeout; ``settle_s``: and the
    imitation half's --settle-s (the grasp half keeps Timeouts' own settle time)."""
    from orchestrator.trees import Timeouts

    extra = {"settle_s": settle(args)} if settle_s else {}
    return Timeouts(query_s=max(float(args.timeout), 1.0),
                    motion_s=float(getattr(args, "motion_timeout", 180.0)), **extra)


def command(args: argparse.Namespace) -> str:
    """The command line as typed, for a report's header."""
    return "scaffold " + " ".join(shlex.quote(a) for a in (getattr(args, "argv", None) or []))


def run_dir_for(args: argparse.Namespace, tree: str) -> Path:
    """The run's runs/<timestamp>/: the one reserved when it started (``--record`` puts the
    recording there), else a new one."""
    reserved = getattr(args, "run_dir", None)
    if reserved is not None:
        path = Path(reserved)
        path.mkdir(parents=True, exist_ok=True)
        (path / "tree.txt").write_text(tree + "\n")
        return path
    from orchestrator import report

    return report.new_run_dir(args.runs_dir, tree)


def writes_report(args: argparse.Namespace) -> bool:
    """A stage run writes runs/<timestamp>/ unless --no-report; detect-handles, grasp never."""
    return hasattr(args, "runs_dir") and not getattr(args, "no_report", False)


def provenance(args: argparse.Namespace, bus: Any, wall_s: float, seeds: Any = None
               ) -> dict[str, Any] | None:
    """Collected only for a run that writes a report (it costs a state request per service)."""
    if not writes_report(args):
        return None
    from orchestrator import provenance as prov_mod

    return prov_mod.collect(argv=["scaffold", *(getattr(args, "argv", None) or [])],
                            seeds=getattr(args, "seed", None) if seeds is None else seeds,
                            wall_s=wall_s, bus=bus)


def failure_report(args: argparse.Namespace, tree: str, reason: str,
                   prov: dict[str, Any] | None, run_dir: Path | None = None) -> Path | None:
    """A failed run still leaves its report (headed FAILED, with the reason)."""
    if not writes_report(args):
        return None
    from orchestrator import report
    from orchestrator import report_imitation as rep

    run_dir = run_dir or run_dir_for(args, tree)
    rep.write(run_dir, tree, "FAILURE", {"reason": reason}, [], [], command(args))
    report.stamp(run_dir, provenance=prov, status="FAILURE", error=reason)
    return run_dir


# --- the GUI -------------------------------------------------------------------------------------


def want_gui(args: argparse.Namespace) -> None:
    """``--gui``: the sim opens pybullet's GUI (``sim.gui=true``), where a display exists."""
    if not getattr(args, "gui", False):
        return
    from services.common.physics import has_display

    if not has_display():
        raise UsageError("--gui: no display here (DISPLAY and WAYLAND_DISPLAY are unset); run "
                         "on a desktop session, or over `ssh -X`, or leave --gui out")
    args.set = [*(getattr(args, "set", None) or []), "sim.gui=true"]


@contextlib.contextmanager
def env_set(name: str, value: str | None) -> Iterator[None]:
    """``name=value`` in this process's environment for the block (children started in it
    inherit it), as it was afterwards; ``value`` None changes nothing."""
    if value is None:
        yield
        return
    saved = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = saved


def recording_path(args: argparse.Namespace, tree: str) -> Path | None:
    """``--record``: runs/<timestamp>/recording.mcap, the run's directory reserved now so
    that its report lands beside the recording."""
    if not getattr(args, "record", False):
        return None
    if getattr(args, "run_dir", None) is None:
        from orchestrator import report

        args.run_dir = report.new_run_dir(args.runs_dir, tree)
    return Path(args.run_dir).resolve() / "recording.mcap"
