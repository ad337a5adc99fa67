"""One trial (runs inside a Dask worker process): its own stack, its stages, its record.

Each trial is a whole isolated stack (its own namespace, loopback port and data directory)
driven through the very CLI a person types, so nothing learned leaks between trials and a
trial's result means what ``scaffold run`` would have printed. A failed trial is recorded
(error, exit code, log) rather than lost: dropping failures would bias every rate.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from orchestrator.sweep.files import RESULT, _now, _write_json
from orchestrator.sweep.spec import PROJECT_ROOT, SEEDED_DEMOS, TrialSpec
from services.common.errors import ScaffoldError

PORT_ATTEMPTS = 4
STAGE_KILL_GRACE_S = 15.0


class StackStartError(ScaffoldError):
    """A trial's stack did not come up."""


def free_port() -> int:
    """A port the kernel just handed out on 127.0.0.1 (the router takes it right after)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def last_json(text: str) -> dict[str, Any] | None:
    """The last top-level JSON object on stdout (``--json`` prints one, indented)."""
    dec = json.JSONDecoder()
    for m in reversed(list(re.finditer(r"(?m)^\{", text))):
        try:
            obj, end = dec.raw_decode(text, m.start())
        except json.JSONDecodeError:
            continue
        if isinstance(obj, dict) and not text[end:].lstrip().startswith((",", "]", "}")):
            return obj
    return None



def listening_sockets(pids: Iterable[int]) -> list[dict[str, Any]]:
    """Every listening inet socket of these processes: {pid, ip, port}."""
    import psutil

    out = []
    for pid in pids:
        try:
            conns = psutil.Process(pid).net_connections(kind="inet")
        except (psutil.Error, OSError):
            continue
        for c in conns:
            if c.status == psutil.CONN_LISTEN and c.laddr:
                out.append({"pid": pid, "ip": c.laddr.ip, "port": c.laddr.port})
    return out



def _dying_with_worker(argv: list[str]) -> list[str]:
    """Children of a worker die with its thread (PR_SET_PDEATHSIG), as compose's do."""
    from deploy import compose

    return compose.with_parent_death_signal(argv)


def _kill_group(popen: subprocess.Popen, grace_s: float) -> int:
    """SIGTERM the child's own process group, SIGKILL after the grace period; its exit code."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(popen.pid, sig)
        try:
            return popen.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            continue
    return popen.wait()


def trial_env(spec: TrialSpec) -> dict[str, str]:
    """The worker's environment without its own SCAFFOLD_* settings, plus the trial's."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("SCAFFOLD_")}
    env.update(dict(spec.env))
    env["PYTHONUNBUFFERED"] = "1"
    if spec.config:
        env["SCAFFOLD_CONFIG"] = spec.config
    return env


@dataclass
class TrialStack:
    """The supervisor (``python -m deploy.compose up``) of one trial's stack."""

    popen: subprocess.Popen
    ns: str
    endpoint: str
    data_dir: Path
    log: Path
    grace_s: float = 40.0
    router_listening: list[dict[str, Any]] | None = None

    def stop(self) -> None:
        """SIGTERM the supervisor (it stops its processes in order); SIGKILL if it hangs."""
        from deploy import compose

        if self.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.popen.pid, signal.SIGTERM)
            try:
                self.popen.wait(timeout=self.grace_s)
            except subprocess.TimeoutExpired:
                _kill_group(self.popen, 5.0)
        # a supervisor that had to be killed leaves its children to PDEATHSIG; any that
        # survive are killed by the pids it recorded, if they are still this stack's
        state = compose.read_state(self.data_dir, self.ns) or {}
        for p in state.get("processes", []):
            pid = p.get("last_pid") or p.get("pid")
            if pid and compose.group_alive(pid) and self._ours(pid):
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(pid, signal.SIGKILL)

    def _ours(self, pid: int) -> bool:
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            return False
        return self.ns.encode() in cmd and self.endpoint.encode() in cmd


def _router_sockets(state: Mapping[str, Any]) -> list[dict[str, Any]] | None:
    """The listening sockets of the stack's own router process (None: no router, no psutil)."""
    router = next((p for p in state.get("processes", []) if p.get("name") == "router"), None)
    if router is None or not router.get("pid"):
        return None
    try:
        return listening_sockets([int(router["pid"])])
    except ImportError:
        return None


def _port_race(error: str) -> bool:
    e = error.lower()
    return "already listens" in e or "address already in use" in e or "addrinuse" in e


def start_stack(spec: TrialSpec, data_dir: Path, log_dir: Path, env: Mapping[str, str],
                attempts: int = PORT_ATTEMPTS) -> TrialStack:
    """Start the trial's stack on a fresh loopback port; another port if that one was taken."""
    from deploy import compose

    log = log_dir / "stack.log"
    last = ""
    for attempt in range(1, attempts + 1):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        argv = [sys.executable, "-m", "deploy.compose", "up", "--ns", spec.ns,
                "--endpoint", endpoint, "--data-dir", str(data_dir)]
        if spec.topology:
            argv += ["--topology", spec.topology]
        if spec.config:
            argv += ["--config", spec.config]
        with log.open("ab") as fh:
            fh.write(f"--- sweep: attempt {attempt}: {shlex.join(argv)}\n".encode())
            fh.flush()
            popen = subprocess.Popen(_dying_with_worker(argv), cwd=PROJECT_ROOT,
                                     env=dict(env), stdin=subprocess.DEVNULL, stdout=fh,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        stack = TrialStack(popen, spec.ns, endpoint, data_dir, log)
        deadline = time.monotonic() + spec.startup_timeout_s
        error, race = None, False
        try:
            while True:
                state = compose.read_state(data_dir, spec.ns)
                mine = bool(state) and state.get("supervisor", {}).get("pid") == popen.pid
                if mine and state["phase"] == "running":
                    port = compose.endpoint_address(endpoint)[1]
                    socks = stack.router_listening = _router_sockets(state)
                    if socks is not None and not any(
                            x["port"] == port and x["ip"] == "127.0.0.1" for x in socks):
                        error = f"port {port} was taken by another process"
                        race = True
                    break
                rc = popen.poll()
                if rc is not None:
                    error = (state or {}).get("error") if mine else None
                    error = error or "\n".join(compose.tail_lines(log, 12))
                    error = f"the stack's supervisor {compose.describe_exit(rc)}: {error}"
                    break
                if time.monotonic() >= deadline:
                    error = (f"stack not ready after {spec.startup_timeout_s:g} s: "
                             + "\n".join(compose.tail_lines(log, 12)))
                    break
                time.sleep(0.2)
        except BaseException:
            stack.stop()
            raise
        if error is None:
            return stack
        stack.stop()
        last = error
        if not (race or _port_race(error) or compose.port_accepts(endpoint)):
            raise StackStartError(error)
    raise StackStartError(f"no free port after {attempts} attempts; last: {last}")


@dataclass
class StageOutcome:
    stage: str
    status: str  # done | failed | timeout
    exit_code: int | None
    wall_s: float
    doc: dict[str, Any] | None
    error: str | None
    log: str
    stdout: str
    argv: list[str] = field(default_factory=list)

    def record(self, json_path: Path | None) -> dict[str, Any]:
        return {"status": self.status, "exit_code": self.exit_code, "wall_s": self.wall_s,
                "error": self.error, "log": self.log, "stdout": self.stdout,
                "json": None if json_path is None else str(json_path),
                "run_dir": (self.doc or {}).get("run_dir"), "argv": self.argv}


def stage_argv(spec: TrialSpec, stage: str, stack: TrialStack, data_dir: Path) -> list[str]:
    """``python -m orchestrator.cli run STAGE --seed S --json --no-launch ...`` for one stage."""
    return [sys.executable, "-m", "orchestrator.cli", "run", stage, "--seed", str(spec.seed),
            "--json", "--no-launch", "--ns", stack.ns, "--endpoint", stack.endpoint,
            "--data-dir", str(data_dir), "--runs-dir", str(spec.dir / "runs"),
            *(["--seeds", str(spec.seed)] if stage in SEEDED_DEMOS else []),
            *dict(spec.per_stage).get(stage, spec.flags)]


def _error_line(log: Path) -> str | None:
    from deploy import compose

    lines = [ln for ln in compose.tail_lines(log, 40) if ln.strip()]
    errs = [ln for ln in lines if ln.startswith("error:")] or [
        ln for ln in lines if "Error" in ln or "Exception" in ln] or lines
    return errs[-1] if errs else None


def run_stage(spec: TrialSpec, stage: str, stack: TrialStack, data_dir: Path, log_dir: Path,
              env: Mapping[str, str]) -> StageOutcome:
    argv = stage_argv(spec, stage, stack, data_dir)
    log, out = log_dir / f"{stage}.log", log_dir / f"{stage}.stdout"
    cwd = spec.cwd if spec.cwd and Path(spec.cwd).is_dir() else str(PROJECT_ROOT)
    t0 = time.monotonic()
    with log.open("ab") as err_fh, out.open("wb") as out_fh:
        err_fh.write(f"--- sweep: {shlex.join(argv)}\n".encode())
        err_fh.flush()
        popen = subprocess.Popen(_dying_with_worker(argv), cwd=cwd, env=dict(env),
                                 stdin=subprocess.DEVNULL, stdout=out_fh, stderr=err_fh,
                                 start_new_session=True)
        timed_out = False
        try:
            rc = popen.wait(timeout=spec.stage_timeout_s)
        except subprocess.TimeoutExpired:
            timed_out = True
            rc = _kill_group(popen, STAGE_KILL_GRACE_S)
        except BaseException:
            _kill_group(popen, STAGE_KILL_GRACE_S)
            raise
    wall = round(time.monotonic() - t0, 2)
    doc = last_json(out.read_text(errors="replace"))
    status, error = "done", None
    if timed_out:
        status, error = "timeout", (f"{stage}: timed out after {spec.stage_timeout_s:g} s; "
                                    "its process group was killed")
    elif rc != 0:
        status, error = "failed", f"{stage}: exit {rc}: {_error_line(log) or 'no message'}"
    elif doc is None:
        status, error = "failed", f"{stage}: no JSON document on stdout ({out})"
    elif doc.get("status", "SUCCESS") != "SUCCESS":
        status, error = "failed", f"{stage}: status {doc.get('status')}"
    return StageOutcome(stage, status, rc, wall, doc, error, str(log), str(out), argv)


def _base_result(spec: TrialSpec) -> dict[str, Any]:
    return {"trial_id": spec.trial_id, "index": spec.index, "seed": spec.seed,
            "grid": dict(spec.grid), "grid_label": spec.grid_label, "stages_run": list(spec.stages),
            "fingerprint": spec.fingerprint, "status": "running", "error": None,
            "exit_code": None, "failed_stage": None, "wall_s": None, "dir": str(spec.dir),
            "log": str(spec.dir / "logs" / "stack.log"), "logs": str(spec.dir / "logs"),
            "ns": spec.ns, "endpoint": None, "attempt": 1, "host": socket.gethostname(),
            "worker_pid": os.getpid(), "started_at": _now(), "ended_at": None, "stages": {}}


def failed_result(spec: TrialSpec, error: str, **extra: Any) -> dict[str, Any]:
    """The record of a trial that failed before or around its stages (e.g. a lost worker)."""
    r = _base_result(spec)
    r.update(status="failed", error=error, ended_at=_now(), **extra)
    return r


def _set_aside(spec: TrialSpec) -> int:
    """Move a previous attempt's directory to <out>/previous/; the new attempt's number."""
    prev = Path(spec.out_dir) / "previous"
    n = 1 + len(list(prev.glob(f"{spec.trial_id}.attempt-*"))) if prev.is_dir() else 1
    if spec.dir.exists():
        prev.mkdir(parents=True, exist_ok=True)
        shutil.move(str(spec.dir), str(prev / f"{spec.trial_id}.attempt-{n}"))
        return n + 1
    return n


def run_trial(spec: TrialSpec) -> dict[str, Any]:
    """One trial: its own stack, each stage in order, the stack stopped whatever happens.

    Returns the result record (also written to trials/<id>/result.json), with the stages'
    JSON documents under ``docs`` (they are in trials/<id>/<stage>.json too).
    """
    attempt = _set_aside(spec)
    tdir, logs, data = spec.dir, spec.dir / "logs", spec.dir / "data"
    for d in (logs, data, tdir / "runs"):
        d.mkdir(parents=True, exist_ok=True)
    result = _base_result(spec)
    result["attempt"] = attempt
    _write_json(tdir / RESULT, result)
    docs: dict[str, Any] = {}
    env = trial_env(spec)
    t0 = time.monotonic()
    try:
        stack = start_stack(spec, data, logs, env)
        result["endpoint"] = stack.endpoint
        result["router_listening"] = stack.router_listening
        try:
            for stage in spec.stages:
                o = run_stage(spec, stage, stack, data, logs, env)
                path = None
                if o.doc is not None:
                    path = tdir / f"{stage}.json"
                    _write_json(path, o.doc)
                    docs[stage] = o.doc
                result["stages"][stage] = o.record(path)
                if o.status != "done":
                    result.update(status="failed", error=o.error, exit_code=o.exit_code,
                                  failed_stage=stage, log=o.log)
                    break
            else:
                result["status"] = "done"
                last = spec.stages[-1]
                result["log"] = result["stages"][last]["log"]
        finally:
            stack.stop()
    except StackStartError as exc:
        result.update(status="failed", error=f"stack startup failed: {exc}"[:4000],
                      failed_stage="stack")
    except Exception as exc:  # noqa: BLE001 - recorded: a trial is never dropped
        result.update(status="failed", error=f"{type(exc).__name__}: {exc}"[:4000])
    result["wall_s"] = round(time.monotonic() - t0, 2)
    result["ended_at"] = _now()
    _write_json(tdir / RESULT, result)
    return {**result, "docs": docs}
