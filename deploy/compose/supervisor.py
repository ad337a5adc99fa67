"""The supervisor thread: one supervisor owns the processes.

It adopts what a killed predecessor left running (``_adopt``), starts the router, then each
service in dependency order, waiting for each to be ready; restarts a crashed one with
exponential backoff up to a maximum, and a hung one (the watchdog: ``_watch``, health
probes that never block this thread) the same way after SIGKILL; and stops them all
(SIGTERM to each process group, SIGKILL after a grace period).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from deploy.compose.process import (
    EXIT_UNKNOWN,
    PROJECT_ROOT,
    StartupError,
    _signal_group,
    describe_exit,
    group_alive,
    port_accepts,
    same_process,
    scaffold_environ,
    start_time,
    tail_lines,
    with_parent_death_signal,
)
from deploy.compose.topology import ProcessSpec
from services.common.errors import ScaffoldError
from services.common.stackdump import STACK_DUMP_SIGNAL

STACK_DUMP_WAIT_S = 0.3  # for the stacks to reach the log before the kill


class _Adopted:
    """A child an earlier (killed) supervisor started, adopted by this one: not its child,
    so it cannot be waited for; it is watched by pid and start time instead, the same way
    ``subprocess.Popen`` is polled."""

    def __init__(self, pid: int, started: int) -> None:
        self.pid = pid
        self.started = started
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None and not same_process(self.pid, self.started):
            self.returncode = EXIT_UNKNOWN
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while (rc := self.poll()) is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(str(self.pid), timeout or 0.0)
            time.sleep(0.02)
        return rc


@dataclass
class _Proc:
    """Runtime record of one supervised process (touched only by the supervisor thread)."""

    spec: ProcessSpec
    argv: list[str]
    env: dict[str, str]
    log_path: Path
    popen: subprocess.Popen[bytes] | _Adopted | None = None
    start_ticks: int | None = None  # /proc start time: with the pid, names the process
    adopted: bool = False
    pid: int | None = None
    status: str = "pending"  # pending running backoff failed exited stopped
    up: bool = False
    ready: bool = False
    restarts: int = 0
    streak: int = 0
    exit_code: int | None = None
    spawned_at: float = 0.0
    started_wall: float | None = None
    ready_at: float | None = None
    next_start: float = 0.0
    next_probe: float = 0.0
    log_offset: int = 0
    pids: list[int] = field(default_factory=list)
    probes: list[Future[str | None]] = field(default_factory=list)  # health, oldest first
    next_health: float = 0.0
    health_fails: int = 0
    hangs: int = 0

    def snapshot(self) -> dict[str, Any]:
        return {
            "name": self.spec.name,
            "pid": self.pid if self.up else None,
            "last_pid": self.pid,
            "up": self.up,
            "ready": self.ready,
            "restarts": self.restarts,
            "hangs": self.hangs,
            "status": self.status,
            "exit_code": self.exit_code,
            "started_at": self.started_wall,
            "start_ticks": self.start_ticks if self.up else None,
            "argv": self.argv,
            "adopted": self.adopted,
            "log": str(self.log_path),
            "log_offset": self.log_offset,  # where this run's output starts (log readiness)
        }


def _health_probe(bus: Any, service: str, pid: int | None, timeout: float) -> str | None:
    """One ``<service>/health`` query: None when healthy, else why not (for the log)."""
    try:
        reply = bus.request(service, "health", timeout=timeout)
    except ScaffoldError as exc:
        return f"no health reply: {exc}"
    except Exception as exc:  # noqa: BLE001 - a closing session; a probe only fails
        return f"health probe failed: {type(exc).__name__}: {exc}"
    if not isinstance(reply, dict):
        return "health reply is not a map"
    if reply.get("pid") not in (None, pid):
        return f"health answered by pid {reply.get('pid')}, not {pid}"
    if not reply.get("ok"):
        return str(reply.get("reason") or
                   f"health not ok (loop age {float(reply.get('loop_age_s') or 0):.1f} s)")
    return None


def _scaffold_env(env: dict[str, str]) -> dict[str, str]:
    return {k: v for k, v in env.items() if k.startswith("SCAFFOLD_")}


class _Aborted(Exception):
    """Startup interrupted by a stop request."""



class _Supervisor:
    """The supervisor thread's half of :class:`Stack`: start in dependency order, probe
    readiness, restart with backoff, stop, publish the state. It works on the attributes
    ``Stack.__init__`` sets."""

    def _main(self) -> None:
        try:
            self._prepare()
            adopted = self._adopt(time.monotonic())
            for proc in self._procs.values():
                if proc.spec.name in adopted:
                    self._await_ready(proc)
                    self._verify_adopted(proc)
                    if proc.ready:
                        continue
                self._spawn(proc, time.monotonic())
                self._await_ready(proc)
            self._phase = "running"
            self._event(f"stack ready: {', '.join(self.topology.names)} (ns {self.ns})")
            self._publish()
            self._started.set()
            while not self._stop_evt.is_set():
                self._tick()
                self._stop_evt.wait(self.poll_s)
        except _Aborted:
            self._event("startup interrupted by a stop request")
        except BaseException as exc:  # noqa: BLE001 - reported to start() and state.json
            self._error = exc if isinstance(exc, ScaffoldError) else StartupError(
                f"supervisor failed: {type(exc).__name__}: {exc}"
            )
            self._phase = "failed"
            self._event(f"error: {self._error}")
        finally:
            try:
                self._shutdown()
            finally:
                self._close_bus()
                if self._phase != "failed":
                    self._phase = "stopped"
                self._publish()
                self._lock.release()
                self._started.set()
                self._done.set()

    def _rotate_logs(self) -> None:
        """Keep one previous run's logs as ``<name>.log.1`` (not of a process still running
        to be adopted: it keeps writing where it was started)."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        keep = set(self._survivors())
        paths = [p.log_path for p in self._procs.values() if p.spec.name not in keep]
        for path in paths + [self.log_dir / "compose.log"]:
            if path.exists():
                path.replace(path.with_suffix(".log.1"))

    def _prepare(self) -> None:
        self._event(f"supervisor pid {os.getpid()} ({self.mode}) ns {self.ns} "
                    f"endpoint {self.endpoint} topology {self.topology.source}")
        self._publish()
        tcp = {p.name for p in self.topology.processes if p.ready.kind == "tcp"}
        router_left = bool(tcp & set(self._survivors()))
        if not router_left and any(p.ready.kind == "tcp" for p in self.topology.processes) \
                and port_accepts(self.endpoint):
            raise StartupError(
                f"something already listens on {self.endpoint}: another stack? "
                "pick a free port with --endpoint tcp/127.0.0.1:PORT"
            )

    # ---- adoption -----------------------------------------------------------------------
    def _survivors(self) -> dict[str, dict[str, Any]]:
        """The previous supervisor's processes still alive as the very processes it
        recorded (pid, start time, command line), by name."""
        prev = self._previous or {}
        if prev.get("ns") != self.ns:
            return {}
        return {p["name"]: p for p in prev.get("processes", [])
                if same_process(p.get("pid"), p.get("start_ticks"), p.get("argv"))}

    def _adopt(self, now: float) -> set[str]:
        """Take over the children a killed supervisor left running, instead of starting
        duplicates: one is adopted when it is the recorded process, runs this topology's
        command with the same SCAFFOLD_* settings, and everything it depends on was
        adopted too. The other survivors are stopped (they would be duplicates)."""
        survivors = self._survivors()
        if not survivors:
            return set()
        same_endpoint = (self._previous or {}).get("endpoint") == self.endpoint
        adopted: set[str] = set()
        for name, rec in survivors.items():
            proc = self._procs.get(name)
            why = None
            if proc is None:
                why = "not in this topology"
            elif not same_endpoint:
                why = f"on endpoint {(self._previous or {}).get('endpoint')}"
            elif rec["argv"] != proc.argv:
                why = "another command line"
            elif scaffold_environ(rec["pid"]) != _scaffold_env(proc.env):
                why = "other SCAFFOLD_* settings"
            elif not all(d in adopted for d in proc.spec.depends_on):
                why = "a dependency was not adopted"
            if why is None and proc is not None:
                proc.popen = _Adopted(rec["pid"], rec["start_ticks"])
                proc.pid, proc.start_ticks, proc.adopted = rec["pid"], rec["start_ticks"], True
                proc.status, proc.up, proc.ready, proc.exit_code = "running", True, False, None
                proc.spawned_at, proc.next_probe = now, now
                proc.started_wall = rec.get("started_at")
                proc.restarts = int(rec.get("restarts") or 0)
                proc.hangs = int(rec.get("hangs") or 0)
                proc.log_offset = int(rec.get("log_offset") or 0)
                with self._mutex:
                    proc.pids.append(rec["pid"])
                adopted.add(name)
                self._event(f"{name}: adopted pid {rec['pid']} (left by supervisor pid "
                            f"{(self._previous or {}).get('supervisor', {}).get('pid')})")
            else:
                self._event(f"{name}: pid {rec['pid']} left running ({why}): stopping it")
                self._stop_survivor(rec)
        self._publish()
        return adopted

    def _stop_survivor(self, rec: dict[str, Any]) -> None:
        pid, grace = rec["pid"], 5.0
        if rec["name"] in self._procs:
            grace = self._procs[rec["name"]].spec.grace_s
        _signal_group(pid, signal.SIGTERM)
        deadline = time.monotonic() + grace
        while same_process(pid, rec["start_ticks"]) and time.monotonic() < deadline:
            time.sleep(0.02)
        if group_alive(pid):
            _signal_group(pid, signal.SIGKILL)

    def _verify_adopted(self, proc: _Proc) -> None:
        """An adopted bus service must answer health as itself before it counts as ready;
        one that does not is treated as hung (killed and started afresh)."""
        if not proc.adopted or not proc.ready or not self._watched(proc):
            return
        bus = self._get_bus(time.monotonic())
        reason = "no probe session" if bus is None else _health_probe(
            bus, proc.spec.ready_service, proc.pid, max(2.0, proc.spec.restart.health_timeout_s))
        if reason is None:
            return
        self._event(f"{proc.spec.name}: adopted pid {proc.pid} does not answer health "
                    f"({reason}): SIGKILL, starting it afresh")
        _signal_group(proc.pid or 0, signal.SIGKILL)
        assert proc.popen is not None
        proc.popen.wait(timeout=5.0)
        proc.popen, proc.up, proc.ready, proc.adopted = None, False, False, False

    def _await_ready(self, proc: _Proc) -> None:
        while True:
            if self._stop_evt.is_set():
                raise _Aborted()
            self._tick()
            if proc.ready:
                return
            if proc.status in ("failed", "exited"):
                last = "\n    ".join(tail_lines(proc.log_path, 12))
                raise StartupError(
                    f"{proc.spec.name} {describe_exit(proc.exit_code or 0)} before it was ready "
                    f"(after {proc.restarts} restarts); last lines of {proc.log_path}:\n    {last}"
                )
            if proc.up and time.monotonic() - proc.spawned_at > proc.spec.ready.timeout_s:
                self._ask_stacks(proc, "not ready")
                last = "\n    ".join(tail_lines(proc.log_path, 12))
                raise StartupError(
                    f"{proc.spec.name} (pid {proc.pid}) not ready after "
                    f"{proc.spec.ready.timeout_s:g} s ({self._ready_text(proc)}); "
                    f"last lines of {proc.log_path}:\n    {last}"
                )
            self._stop_evt.wait(self.poll_s)

    def _ready_text(self, proc: _Proc) -> str:
        r = proc.spec.ready
        return {
            "tcp": f"waiting for {self.endpoint} to accept",
            "alive": "waiting for liveliness token "
                     f"scaffold/{self.ns}/alive/{proc.spec.ready_service}",
            "health": f"waiting for {proc.spec.ready_service}/health to answer",
            "log": f"waiting for a log line matching {r.pattern!r}",
            "none": "ready when started",
        }[r.kind]

    def _tick(self) -> None:
        now = time.monotonic()
        changed = False
        for proc in self._procs.values():
            if proc.popen is not None:
                rc = proc.popen.poll()
                if rc is not None:
                    self._on_exit(proc, rc, now)
                    changed = True
            elif proc.status == "backoff" and now >= proc.next_start:
                self._spawn(proc, now)
                changed = True
        changed |= self._probe(now)
        changed |= self._watch(now)
        if changed:
            self._publish()

    def _spawn(self, proc: _Proc, now: float) -> None:
        proc.log_path.parent.mkdir(parents=True, exist_ok=True)
        with proc.log_path.open("ab") as log:
            what = f"restart {proc.restarts}" if proc.restarts else "start"
            log.write(f"--- compose: {what} {time.strftime('%H:%M:%S')}: "
                      f"{' '.join(proc.argv)}\n".encode())
            log.flush()
            proc.log_offset = log.tell()
            try:
                proc.popen = subprocess.Popen(
                    with_parent_death_signal(proc.argv) if self._die_with_parent else proc.argv,
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    env=proc.env,
                    cwd=proc.spec.cwd or PROJECT_ROOT,
                    start_new_session=True,
                    close_fds=True,
                )
            except OSError as exc:
                proc.popen = None
                proc.status, proc.up, proc.exit_code = "failed", False, 127
                self._event(f"{proc.spec.name}: cannot start {proc.argv[0]}: {exc}")
                return
        with self._mutex:
            proc.pids.append(proc.popen.pid)
        proc.pid = proc.popen.pid
        proc.start_ticks, proc.adopted = start_time(proc.pid), False
        proc.status, proc.up, proc.ready, proc.exit_code = "running", True, False, None
        proc.spawned_at, proc.started_wall, proc.ready_at = now, time.time(), None
        proc.next_probe = now
        proc.probes, proc.health_fails = [], 0
        self._event(f"{proc.spec.name}: started pid {proc.pid}")
        if proc.spec.ready.kind == "none":
            self._mark_ready(proc, now)

    def _on_exit(self, proc: _Proc, rc: int, now: float) -> None:
        pgid = proc.pid
        proc.popen, proc.up, proc.ready, proc.exit_code = None, False, False, rc
        if pgid and group_alive(pgid):  # the leader died; its group must not linger
            _signal_group(pgid, signal.SIGKILL)
        if self._stop_evt.is_set():
            proc.status = "stopped"
            return
        policy = proc.spec.restart
        if proc.ready_at is not None and now - proc.ready_at >= policy.reset_after_s:
            proc.streak = 0
        if policy.wants_restart(rc) and proc.streak < policy.max_restarts:
            proc.streak += 1
            proc.restarts += 1
            delay = policy.delay(proc.streak)
            proc.status, proc.next_start = "backoff", now + delay
            self._event(f"{proc.spec.name}: pid {proc.pid} {describe_exit(rc)}; "
                        f"restart {proc.restarts} in {delay:g} s")
        else:
            proc.status = "exited" if rc == 0 else "failed"
            why = "" if not policy.wants_restart(rc) else \
                f" (gave up after {policy.max_restarts} restarts)"
            self._event(f"{proc.spec.name}: pid {proc.pid} {describe_exit(rc)}{why}")

    def _mark_ready(self, proc: _Proc, now: float) -> None:
        proc.ready, proc.ready_at = True, now
        self._event(f"{proc.spec.name}: ready after {now - proc.spawned_at:.2f} s")

    def _probe(self, now: float) -> bool:
        changed = False
        for proc in self._procs.values():
            if not proc.up or proc.spec.ready.kind == "none" or now < proc.next_probe:
                continue
            ok = self._check(proc, now)
            proc.next_probe = now + (self.probe_interval_s if proc.ready else 0.1)
            if ok and not proc.ready:
                self._mark_ready(proc, now)
                changed = True
            elif not ok and proc.ready:
                proc.ready = False
                self._event(f"{proc.spec.name}: no longer ready ({self._ready_text(proc)})")
                changed = True
        return changed

    # ---- the watchdog -----------------------------------------------------------------------
    def _watched(self, proc: _Proc) -> bool:
        return (proc.spec.restart.health_failures > 0
                and proc.spec.ready.kind in ("alive", "health"))

    def _watch(self, now: float) -> bool:
        """Health-probe each ready bus service without blocking this thread (the queries run
        on a small pool and overlap); restart one after its run of failed probes."""
        changed = False
        for proc in self._procs.values():
            if not (proc.up and proc.ready and proc.popen is not None and self._watched(proc)):
                continue
            r = proc.spec.restart
            reason = None
            while proc.probes and proc.probes[0].done():
                result = proc.probes.pop(0).result()
                if result is None:
                    proc.health_fails = 0
                else:
                    proc.health_fails += 1
                    reason = result
            if reason is not None and proc.health_fails >= r.health_failures:
                self._on_hung(proc, reason, now)
                changed = True
                continue
            if now >= proc.next_health:
                bus = self._get_bus(now)
                if bus is not None:
                    proc.probes.append(self._probe_pool().submit(
                        _health_probe, bus, proc.spec.ready_service, proc.pid,
                        r.health_timeout_s))
                proc.next_health = now + r.health_period_s
        return changed

    def _router_answers(self, now: float) -> bool:
        """Whether the bus itself works: every probe goes through the router, so when it is
        hung every service fails its probes, and killing them would not help. A ready
        stack's services hold liveliness tokens (a SIGSTOPped one's too, until its lease
        ends), so a working router lists at least one."""
        bus = self._get_bus(now)
        if bus is None:
            return False
        try:
            return bool(bus.alive(timeout=1.0))
        except Exception:  # noqa: BLE001 - a failing query is the answer
            return False

    def _probe_pool(self) -> ThreadPoolExecutor:
        if self._pool is None:  # enough workers for every process's overlapping probes
            self._pool = ThreadPoolExecutor(max_workers=2 * len(self._procs) + 2,
                                            thread_name_prefix=f"compose-health-{self.ns}")
        return self._pool

    def _ask_stacks(self, proc: _Proc, why: str) -> None:
        """Ask one of scaffold's own services (``python -m services....``) for every thread's
        stack before it is killed or given up on: it writes them to its log and runs on
        (services.common.stackdump). Another program is not signalled: the
        signal's default action would end it."""
        argv = proc.argv
        if not proc.pid or len(argv) < 3 or argv[1] != "-m" or not argv[2].startswith(
                "services.") or not Path(argv[0]).name.startswith("python"):
            return
        try:
            os.kill(proc.pid, STACK_DUMP_SIGNAL)
        except OSError:
            return
        self._event(f"{proc.spec.name}: pid {proc.pid} {why}; its threads' stacks go to "
                    f"{proc.log_path}")
        time.sleep(STACK_DUMP_WAIT_S)

    def _on_hung(self, proc: _Proc, reason: str, now: float) -> None:
        """A process that fails its health probes is killed (SIGKILL: a SIGSTOPped one
        cannot handle SIGTERM) and goes down the crash path, restart policy and all."""
        n = proc.health_fails
        proc.probes, proc.health_fails = [], 0
        if not self._router_answers(now):
            self._event(f"{proc.spec.name}: {n} failed health probes ({reason}), but the router "
                        "answers no liveliness query either: not blaming the service")
            return
        proc.hangs += 1
        if not proc.spec.restart.wants_restart(-int(signal.SIGKILL)):
            if proc.hangs == 1:  # its policy never restarts it: report (once), do not kill
                self._event(f"{proc.spec.name}: pid {proc.pid} failed {n} health probes "
                            f"({reason}); restart policy {proc.spec.restart.policy!r}, "
                            "left running")
            return
        self._ask_stacks(proc, "hung")
        self._event(f"{proc.spec.name}: pid {proc.pid} hung ({n} failed health probes, last: "
                    f"{reason}); SIGKILL to its process group")
        _signal_group(proc.pid or 0, signal.SIGKILL)
        assert proc.popen is not None
        try:
            rc = proc.popen.wait(timeout=5.0)
        except subprocess.TimeoutExpired:  # cannot happen to a SIGKILLed process; be sure
            rc = -int(signal.SIGKILL)
        self._on_exit(proc, rc, now)

    def _check(self, proc: _Proc, now: float) -> bool:
        kind = proc.spec.ready.kind
        if kind == "tcp":
            return port_accepts(self.endpoint, timeout=0.2)
        if kind == "log":
            try:
                with proc.log_path.open("rb") as fh:
                    fh.seek(proc.log_offset)
                    text = fh.read().decode(errors="replace")
            except OSError:
                return False
            return re.search(proc.spec.ready.pattern or "", text, re.MULTILINE) is not None
        bus = self._get_bus(now)
        if bus is None:
            return False
        if kind == "alive":
            stamp, names = self._alive_cache
            if now - stamp > 0.05:
                try:
                    names = bus.alive(timeout=1.0)
                except Exception:  # noqa: BLE001 - a probe failure only means "not ready yet"
                    names = set()
                self._alive_cache = (now, names)
            return proc.spec.ready_service in names
        try:  # health
            reply = bus.request(proc.spec.ready_service, "health", timeout=1.0)
        except ScaffoldError:
            return False
        return isinstance(reply, dict) and bool(reply.get("ok"))

    def _get_bus(self, now: float) -> Any:
        """The supervisor's own client session, opened once a router accepts."""
        if self._bus is not None:
            return self._bus
        if now < self._bus_retry or not port_accepts(self.endpoint, timeout=0.2):
            return None
        from services.common.bus import Bus  # zenoh only where a probe needs it

        try:
            self._bus = Bus(self.bus_cfg, connect_timeout=2.0)
        except ScaffoldError as exc:
            self._bus_retry = now + 1.0
            self._event(f"cannot open a probe session yet: {exc}")
            return None
        return self._bus

    def _close_bus(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
        if self._bus is not None:
            with contextlib.suppress(Exception):
                self._bus.close()
            self._bus = None

    def _shutdown(self) -> None:
        """Stop deepest dependents first, each level in parallel: SIGTERM, grace, SIGKILL."""
        self._phase = "stopping" if self._phase != "failed" else "failed"
        for proc in self._procs.values():
            if proc.status in ("backoff", "pending"):
                proc.status = "stopped"
        by_level: dict[int, list[_Proc]] = {}
        for proc in self._procs.values():
            by_level.setdefault(self._levels[proc.spec.name], []).append(proc)
        for level in sorted(by_level, reverse=True):
            group = [p for p in by_level[level] if p.popen is not None]
            if not group:
                continue
            if level == 0:  # the router goes last: close the probe session first
                self._close_bus()
            for p in group:
                _signal_group(p.pid or 0, signal.SIGTERM)
            deadline = time.monotonic() + max(p.spec.grace_s for p in group)
            while time.monotonic() < deadline and any(
                p.popen.poll() is None or group_alive(p.pid or 0) for p in group if p.popen
            ):
                time.sleep(0.02)
            for p in group:
                assert p.popen is not None
                if p.popen.poll() is None or group_alive(p.pid or 0):
                    self._event(f"{p.spec.name}: still running after {p.spec.grace_s:g} s, "
                                "SIGKILL")
                    _signal_group(p.pid or 0, signal.SIGKILL)
                rc = p.popen.wait()
                p.popen, p.up, p.ready, p.exit_code, p.status = None, False, False, rc, "stopped"
                self._event(f"{p.spec.name}: stopped ({describe_exit(rc)})")
            self._publish()

    # ---- state --------------------------------------------------------------------------
    def _event(self, msg: str) -> None:
        line = f"{time.strftime('%H:%M:%S')} {msg}"
        try:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            with (self.log_dir / "compose.log").open("a") as fh:
                fh.write(line + "\n")
        except OSError:
            pass
        if self._on_event is not None:
            self._on_event(msg)

    def _refresh_snapshot(self) -> None:
        snap = {
            "ns": self.ns,
            "endpoint": self.endpoint,
            "data_dir": str(self.data_dir),
            "state_dir": str(self.state_dir),
            "topology": self.topology.source,
            "phase": self._phase,
            "error": str(self._error) if self._error else None,
            "supervisor": {"pid": os.getpid(), "mode": self.mode},
            "updated_at": time.time(),
            "processes": [p.snapshot() for p in self._procs.values()],
        }
        with self._mutex:
            self._snap = snap

    def _publish(self) -> None:
        self._refresh_snapshot()
        try:
            self.state_dir.mkdir(parents=True, exist_ok=True)
            tmp = self.state_dir / f"state.json.{os.getpid()}.tmp"
            tmp.write_text(json.dumps(self._snap, indent=1))
            tmp.replace(self.state_dir / "state.json")
        except OSError as exc:
            self._event(f"cannot write state: {exc}")
