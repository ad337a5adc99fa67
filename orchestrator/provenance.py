"""Provenance of a run: what code, which packages, which configuration, which seeds.

A figure is only worth its number if it can be traced to the code and settings that made
it, so every report.json (stage runs, sweeps, benchmarks) carries a ``provenance`` block
from :func:`collect`. Collecting is cheap and local: two git calls, package metadata and,
when a bus is given, one ``<service>/state`` request per service (whose reply carries the
service's effective ``config``, see services/common/service.py). Nothing here may fail a
run: a service that does not answer, or a tree that is not a git checkout, is recorded as
such.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import shlex
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("numpy", "scipy", "pybullet", "eclipse-zenoh", "py_trees", "msgpack", "msgspec",
            "opencv-python-headless", "matplotlib", "dask", "distributed")
SERVICES = ("sim", "perception", "force_control", "affordance", "imitation")
STATE_TIMEOUT_S = 3.0
MAX_CHANGED = 50  # dirty paths listed in the report (the count is always exact)


def _git(root: Path, *cmd: str) -> str | None:
    try:
        proc = subprocess.run(["git", "-C", str(root), *cmd], capture_output=True, text=True,
                              timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return proc.stdout if proc.returncode == 0 else None


def git_state(root: Path = REPO_ROOT) -> dict[str, Any]:
    """The commit and whether the tree differs from it (untracked files count: they run too).

    Outside a git checkout (an installed copy, a tarball) commit and dirty are None.
    """
    head = _git(root, "rev-parse", "HEAD")
    if head is None:
        return {"commit": None, "dirty": None, "n_changed": None, "changed": []}
    status = _git(root, "status", "--porcelain")
    lines = [ln for ln in (status or "").splitlines() if ln.strip()]
    return {"commit": head.strip(), "dirty": None if status is None else bool(lines),
            "n_changed": len(lines), "changed": [ln[3:] for ln in lines[:MAX_CHANGED]]}


def package_versions(names: Sequence[str] = PACKAGES) -> dict[str, str]:
    """Installed versions by distribution name; "absent" when not installed."""
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


def _alive(bus: Any) -> set[str] | None:
    alive = getattr(bus, "alive", None)
    if alive is None:
        return None
    try:
        return set(alive())
    except Exception:  # only an optimisation: then every service is asked
        return None


def service_configs(bus: Any, services: Sequence[str] = SERVICES,
                    timeout: float = STATE_TIMEOUT_S) -> dict[str, Any]:
    """Each service's effective config from its state reply, or {"error": ...} per service.

    Services without a liveliness token are not asked (a missing one would cost a timeout).
    """
    alive = _alive(bus)
    out: dict[str, Any] = {}
    for name in services:
        if alive is not None and name not in alive:
            out[name] = {"error": "not running (no liveliness token)"}
            continue
        try:
            state = bus.request(name, "state", {}, timeout=timeout)
        except Exception as exc:  # provenance must never fail the run
            out[name] = {"error": f"{type(exc).__name__}: {exc}"}
            continue
        if not isinstance(state, dict) or "config" not in state:
            out[name] = {"error": "the state reply has no config"}
        else:
            out[name] = state["config"]
    return out


def collect(*, argv: list[str] | None, seeds: dict | list | int | None, wall_s: float | None,
            bus: Any | None = None, services: Sequence[str] = SERVICES) -> dict[str, Any]:
    """The provenance block of a report: git, packages, service configs, seeds, argv, cores.

    ``argv`` None means this process's own command line. ``services`` in the result is None
    when no bus was given (nothing ran as a service, e.g. an in-process benchmark).
    """
    args = list(sys.argv if argv is None else argv)
    try:
        affinity: int | None = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = None
    return {
        "git": git_state(),
        "packages": package_versions(),
        "services": None if bus is None else service_configs(bus, services),
        "seeds": seeds,
        "argv": args,
        "command": shlex.join(args),
        "cwd": os.getcwd(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": affinity,
        "wall_s": None if wall_s is None else round(float(wall_s), 3),
    }
