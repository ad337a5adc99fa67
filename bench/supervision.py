"""Supervision, measured: how long a hung service takes to be found and restarted, and what a
killed supervisor costs the stack.

- Hang: each service of a composed stack in turn is SIGSTOPped (its liveliness token stays,
  its health never answers). Timed: until compose has killed it, and until a new process is
  ready and answers health. ``--rounds`` rounds, each victim's trials more than compose's
  ``reset_after_s`` apart, so every trial is a first hang (later ones within that window wait
  out the crash backoff too).
- Supervisor: ``scaffold up --detach``, then SIGKILL of the supervisor. Timed: until a
  service answers health (does the stack keep serving?), and until a new ``scaffold up
  --detach`` has adopted every process (none started twice).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from typing import Any

from bench.record import record_if
from deploy import compose
from deploy.compose import Stack
from services.common.auth import credentials_path
from services.common.bus import Bus
from services.common.config import BusConfig
from services.common.errors import ScaffoldError
from services.contracts.keys.common import SERVICES

GOAL_HANG_S = 5.0
GOAL_SUPERVISOR_S = 10.0


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _hang(stack: Stack, bus: Bus, victim: str, limit_s: float = 30.0) -> dict[str, float]:
    old = stack.pid(victim)
    assert old is not None
    t0 = time.monotonic()
    os.kill(old, signal.SIGSTOP)
    killed = None
    try:
        while True:
            now = time.monotonic() - t0
            if killed is None and not compose.pid_alive(old):
                killed = now
            p = stack.process(victim)
            if p["pid"] not in (None, old) and p["ready"]:
                with contextlib.suppress(ScaffoldError):
                    if bus.request(victim, "health", timeout=2)["pid"] == p["pid"]:
                        return {"killed_s": killed if killed is not None else now,
                                "back_s": time.monotonic() - t0}
            if now > limit_s:
                return {"killed_s": killed if killed is not None else float("nan"),
                        "back_s": float("nan")}
            time.sleep(0.02)
    finally:
        if compose.pid_alive(old):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(old, signal.SIGKILL)


def hangs(rounds: int) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench-hang-") as tmp:
        ns = f"hang{uuid.uuid4().hex[:6]}"
        with Stack(ns, f"tcp/127.0.0.1:{_port()}", tmp) as st, Bus(st.bus_cfg) as bus:
            for r in range(rounds):
                t_round = time.monotonic()
                for victim in SERVICES:
                    st.wait_ready(timeout=60)
                    out.append({"round": r, "victim": victim, **_hang(st, bus, victim)})
                    print(f"hang: {out[-1]}", file=sys.stderr, flush=True)
                if r + 1 < rounds:  # every trial a first hang: past compose's reset_after_s
                    time.sleep(max(0.0, 31.0 - (time.monotonic() - t_round)))
    return out


def _cli(args: list[str], ns: str, ep: str, data: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *args, "--ns", ns,
                           "--endpoint", ep, "--data-dir", data], capture_output=True,
                          text=True, timeout=240, cwd=compose.PROJECT_ROOT)


def supervisor_kills(trials: int) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for _ in range(trials):
        with tempfile.TemporaryDirectory(prefix="bench-sup-") as data:
            ns, ep = f"sup{uuid.uuid4().hex[:6]}", f"tcp/127.0.0.1:{_port()}"
            up = _cli(["up", "--detach"], ns, ep, data)
            if up.returncode != 0:
                raise RuntimeError(f"scaffold up --detach failed: {up.stderr[-2000:]}")
            try:
                state = compose.read_state(data, ns)
                assert state is not None
                pids = sorted(p["pid"] for p in state["processes"])
                cfg = BusConfig(endpoint=ep, ns=ns, credentials=str(credentials_path(data)))
                with Bus(cfg) as bus:
                    t0 = time.monotonic()
                    os.kill(state["supervisor"]["pid"], signal.SIGKILL)
                    served = None
                    while served is None and time.monotonic() - t0 < 30:
                        with contextlib.suppress(ScaffoldError):
                            if all(bus.request(s, "health", timeout=2)["ok"] for s in SERVICES):
                                served = time.monotonic() - t0
                    time.sleep(2.0)  # the services on their own for a while
                    alone = all(bus.request(s, "health", timeout=5)["ok"] for s in SERVICES)
                    t1 = time.monotonic()
                    again = _cli(["up", "--detach"], ns, ep, data)
                    adopted_s = time.monotonic() - t1
                    st2 = compose.read_state(data, ns) or {"processes": []}
                    same = sorted(p["pid"] for p in st2["processes"]) == pids
                    out.append({"serving_s": served if served is not None else float("nan"),
                                "served_alone_2s": alone, "adopt_s": adopted_s,
                                "adopted_all": again.returncode == 0 and same and all(
                                    p.get("adopted") for p in st2["processes"])})
                    print(f"supervisor: {out[-1]}", file=sys.stderr, flush=True)
            finally:
                _cli(["down"], ns, ep, data)
    return out


def result_doc(h: list[dict[str, Any]], s: list[dict[str, Any]], command: str
               ) -> dict[str, Any]:
    ok = [t for t in h if math.isfinite(t["back_s"])]
    within = sum(t["back_s"] <= GOAL_HANG_S for t in ok)
    figs: list[dict[str, Any]] = [
        {"name": "a SIGSTOPped service: ready and answering again (detection + restart)",
         "kind": "continuous", "per_seed": [{"seed": i, "value": round(t["back_s"], 3)}
                                            for i, t in enumerate(ok)],
         "unit": "s", "goal": f"<= {GOAL_HANG_S:g} s",
         "met": bool(ok) and max(t["back_s"] for t in ok) <= GOAL_HANG_S,
         "note": f"max {max((t['back_s'] for t in ok), default=float('nan')):.2f} s; "
                 f"killed after {min((t['killed_s'] for t in ok), default=0):.2f}-"
                 f"{max((t['killed_s'] for t in ok), default=0):.2f} s"},
        {"name": "hung services back within the goal", "kind": "rate",
         "per_seed": [{"seed": 0, "k": within, "n": len(h)}], "goal": "all"},
        {"name": "supervisor SIGKILLed: every service answering health", "kind": "continuous",
         "per_seed": [{"seed": i, "value": round(t["serving_s"], 3)} for i, t in enumerate(s)],
         "unit": "s", "goal": f"<= {GOAL_SUPERVISOR_S:g} s",
         "met": all(t["serving_s"] <= GOAL_SUPERVISOR_S and t["served_alone_2s"] for t in s)},
        {"name": "the next `scaffold up --detach` adopted every process, none doubled",
         "kind": "rate", "per_seed": [{"seed": 0, "k": sum(t["adopted_all"] for t in s),
                                       "n": len(s)}], "goal": "all"},
        {"name": "adoption by the next `scaffold up --detach`", "kind": "continuous",
         "per_seed": [{"seed": i, "value": round(t["adopt_s"], 3)} for i, t in enumerate(s)],
         "unit": "s"},
    ]
    return {"id": "supervision", "title": "Supervision: a hung service restarted, a killed "
                                          "supervisor survived", "section": "performance",
            "paper": None, "goal": None, "command": command, "seeds": [], "figures": figs,
            "notes": "each hang trial a victim's first within compose's reset window (so no "
                     "crash backoff); the router is not hung here (a hung router is not a "
                     "reason to kill the services, and is not restarted)"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.supervision", description=__doc__)
    ap.add_argument("--rounds", type=int, default=2, help="hang rounds over the 5 services")
    ap.add_argument("--kills", type=int, default=3, help="supervisor kills")
    ap.add_argument("--json", action="store_true", help="(the output is always JSON)")
    ap.add_argument("--record", action="store_true", help="store docs/results/supervision.json")
    args = ap.parse_args(argv)
    h, s = hangs(args.rounds), supervisor_kills(args.kills)
    print(json.dumps({"hangs": h, "supervisor": s}, indent=2))
    doc = result_doc(h, s, f"python -m bench supervision --rounds {args.rounds} "
                           f"--kills {args.kills}")
    record_if(args, lambda: doc)
    return 0 if all(f.get("met", True) is not False for f in doc["figures"]) else 1


if __name__ == "__main__":
    sys.exit(main())
