"""Idle CPU of a whole stack: an idle stack must hold still, not burn the machine.

Starts a stack on its own namespace and port (compose, detached), waits until every
process is ready and the sim holds, then samples the CPU time of every process of the
stack (supervisor, router, services) over a window and stops it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil

from bench.record import record_if
from deploy import compose


def _pids(state: dict[str, Any]) -> dict[str, int]:
    out = {p["name"]: int(p["pid"]) for p in state.get("processes", []) if p.get("pid")}
    sup = (state.get("supervisor") or {}).get("pid")
    if sup:
        out["supervisor"] = int(sup)
    return out


def measure(window_s: float = 60.0, port: int = 7691, ns: str = "bench-idle",
            warmup_s: float = 5.0) -> dict[str, Any]:
    """CPU of each process of an idle stack, % of one core, averaged over ``window_s``."""
    from services.common.bus import Bus

    endpoint = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="scaffold_idle_") as tmp:
        data = Path(tmp)
        stack = compose.Stack(ns, endpoint, data, mode="embedded")
        stack.start(wait=True)
        try:
            with Bus(stack.bus_cfg) as bus:
                bus.wait_for(["sim", "force_control", "perception", "affordance", "imitation"],
                             timeout=60.0)
                time.sleep(warmup_s)
                sim0 = bus.request("sim", "state", {}, timeout=10.0)
                pids = {n: stack.pid(n) for n in stack.topology.names if stack.pid(n)}
                pids["compose (this process)"] = os.getpid()
                procs = {n: psutil.Process(p) for n, p in pids.items()}
                c0 = {n: sum(p.cpu_times()[:2]) for n, p in procs.items()}
                w0 = time.monotonic()
                time.sleep(window_s)
                wall = time.monotonic() - w0
                c1 = {n: sum(p.cpu_times()[:2]) for n, p in procs.items()}
                sim1 = bus.request("sim", "state", {}, timeout=10.0)
        finally:
            stack.stop()
    per = {n: 100.0 * (c1[n] - c0[n]) / wall for n in procs}
    services = {n: v for n, v in per.items() if n != "compose (this process)"}
    return {"window_s": round(wall, 1), "cpu_percent_of_one_core": {
        n: round(v, 2) for n, v in per.items()},
        "stack_total_percent": round(sum(services.values()), 2),
        "with_supervisor_percent": round(sum(per.values()), 2),
        "ticks_during_window": int(sim1["tick"]) - int(sim0["tick"]),
        "sim_held": bool(sim1.get("held")), "goal": "<= 2 % of one core",
        "met": sum(services.values()) <= 2.0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.idle", description=__doc__)
    ap.add_argument("--window-s", type=float, default=60.0)
    ap.add_argument("--port", type=int, default=7691)
    ap.add_argument("--json", action="store_true", help="(the output is always JSON)")
    ap.add_argument("--record", action="store_true", help="store docs/results/idle_cpu.json")
    args = ap.parse_args(argv)
    out = measure(args.window_s, args.port)
    print(json.dumps(out, indent=2))
    record_if(args, lambda: result_doc(out, f"python -m bench.idle --window-s {args.window_s:g}"))
    return 0


def result_doc(out: dict[str, Any], command: str) -> dict[str, Any]:
    per = out["cpu_percent_of_one_core"]
    return {
        "id": "idle_cpu", "title": f"An idle stack holds still: CPU over {out['window_s']:g} s",
        "section": "determinism", "paper": None, "goal": "<= 2 % of one core",
        "command": command, "seeds": [],
        "figures": [
            {"name": "CPU of the stack's processes (router + 5 services), % of one core",
             "kind": "continuous", "per_seed": [{"seed": 0,
                                                 "value": out["stack_total_percent"]}],
             "unit": "%", "goal": "<= 2", "met": out["stack_total_percent"] <= 2.0},
            {"name": "the same with the compose supervisor", "kind": "continuous",
             "per_seed": [{"seed": 0, "value": out["with_supervisor_percent"]}], "unit": "%"},
            {"name": "physics steps while idle", "kind": "continuous",
             "per_seed": [{"seed": 0, "value": float(out["ticks_during_window"])}]},
            {"name": "per process", "kind": "text",
             "text": ", ".join(f"{k} {v:.2f} %" for k, v in per.items())}],
        "notes": None}


if __name__ == "__main__":
    sys.exit(main())
