"""Who can reach a stack, measured: logins refused, an observer's actuation refused, a second
answerer on a service's key detected, and a query's latency across two joined routers.

A stack of the sim alone (compose, with its credentials and access-control list) is started
on 127.0.0.2 and a second router on 127.0.0.3 is joined to it, as two hosts would be. Then:

- sessions with no credentials and with another stack's credentials try to open (refused?);
- an observer asks for a scene reset (past the client's own check, straight to the router)
  and publishes on the sim's command key: does anything arrive?
- a rogue holding the sim's own credentials (the worst case: a stolen password) declares a
  queryable on ``sim/scene/catalog``: how many of ``n`` requests fail with AnswerConflict?
- ``sim/health`` (answered on zenoh's thread, so it times the bus, not the sim's loop) is
  asked ``n`` times from a client of the sim's router and from a client of the other one.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import tempfile
import time
import uuid
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from bench.record import record_if
from deploy.compose import Stack
from services.common.auth import ensure_credentials
from services.common.bus import Bus, open_session
from services.common.codec import encode
from services.common.config import BusConfig
from services.common.errors import AnswerConflict, BusTimeout, RemoteError


def _port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _refused(cfg: BusConfig) -> bool:
    try:
        Bus(cfg, connect_timeout=1.0).close()
    except BusTimeout:
        return True
    return False


def _latency_ms(bus: Bus, n: int) -> np.ndarray:
    for _ in range(20):  # warm the route
        bus.request("sim", "health", timeout=5)
    dt = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        bus.request("sim", "health", timeout=5)
        dt[i] = time.perf_counter() - t0
    return dt * 1e3


def measure(n: int = 30, n_latency: int = 500) -> dict[str, Any]:
    out: dict[str, Any] = {"n": n, "n_latency": n_latency}
    with tempfile.TemporaryDirectory(prefix="bench-access-") as tmp:
        ns = f"acc{uuid.uuid4().hex[:6]}"
        ep_a = f"tcp/127.0.0.2:{_port('127.0.0.2')}"
        with Stack(ns, ep_a, Path(tmp) / "a", services=["sim"]) as st:
            cfg = st.bus_cfg
            other = ensure_credentials(Path(tmp) / "other")
            out["no_credentials_refused"] = _refused(BusConfig(endpoint=ep_a, ns=ns))
            out["other_stack_credentials_refused"] = _refused(
                replace(cfg, credentials=str(other)))
            with Bus(cfg) as ops, Bus(replace(cfg, role="observer")) as obs, \
                    Bus(replace(cfg, role="sim")) as rogue:
                key = obs.key("sim", "scene/reset")
                out["observer_resets_answered"] = sum(
                    bool(list(obs.session.get(key, payload=encode({"seed": 1}), timeout=1.0)))
                    for _ in range(n))
                try:
                    obs.request("sim", "scene/reset", {"seed": 1}, timeout=2)
                    out["observer_client_refusal"] = None
                except RemoteError as exc:
                    out["observer_client_refusal"] = exc.message
                got: list[bytes] = []
                command = ops.key("sim", "robot/command")
                sub = ops.session.declare_subscriber(command, lambda s: got.append(b""))
                time.sleep(0.3)
                for _ in range(n):
                    obs.session.put(command, b"\x80")
                time.sleep(0.5)
                out["observer_commands_delivered"] = len(got)
                sub.undeclare()
                q = rogue.session.declare_queryable(
                    ops.key("sim", "scene/catalog"),
                    lambda qq: qq.reply(qq.key_expr, encode({"objects": []})))
                time.sleep(0.3)
                detected = 0
                for _ in range(n):
                    try:
                        ops.request("sim", "scene/catalog", timeout=5)
                    except AnswerConflict:
                        detected += 1
                q.undeclare()
                out["rogue_detected"] = detected
                lat_a = _latency_ms(ops, n_latency)
            ep_b = f"tcp/127.0.0.3:{_port('127.0.0.3')}"
            cfg_b = replace(cfg, endpoint=ep_b, peers=(ep_a,))
            router_b = open_session(cfg_b, "router")
            try:
                with Bus(replace(cfg_b, peers=())) as far:
                    far.wait_for(["sim"], timeout=30)
                    lat_b = _latency_ms(far, n_latency)
            finally:
                router_b.close()
    for name, lat in (("one_router", lat_a), ("two_routers", lat_b)):
        out[f"latency_ms_{name}"] = {"median": round(float(np.median(lat)), 3),
                                     "p95": round(float(np.percentile(lat, 95)), 3),
                                     "mean": round(float(lat.mean()), 3)}
    return out


def result_doc(out: dict[str, Any], command: str) -> dict[str, Any]:
    n = out["n"]

    def rate(name: str, k: int, goal: str, met: bool) -> dict[str, Any]:
        return {"name": name, "kind": "rate", "per_seed": [{"seed": 0, "k": int(k), "n": n}],
                "goal": goal, "met": met}

    figs = [
        {"name": "a session without credentials; with another stack's", "kind": "text",
         "text": ("refused" if out["no_credentials_refused"] else "ACCEPTED") + "; "
         + ("refused" if out["other_stack_credentials_refused"] else "ACCEPTED"),
         "goal": "refused", "met": bool(out["no_credentials_refused"]
                                        and out["other_stack_credentials_refused"])},
        rate("an observer's scene resets answered (sent past the client's check)",
             out["observer_resets_answered"], "0", out["observer_resets_answered"] == 0),
        rate("an observer's commands on sim/robot/command delivered",
             out["observer_commands_delivered"], "0", out["observer_commands_delivered"] == 0),
        rate("a rogue answerer with the sim's stolen credentials: requests that detect it",
             out["rogue_detected"], f"{n} of {n}", out["rogue_detected"] == n),
    ]
    for name, label in (("one_router", "one router"), ("two_routers", "across two routers")):
        m = out[f"latency_ms_{name}"]
        figs.append({"name": f"a query's round trip (sim/health), {label}", "kind": "continuous",
                     "per_seed": [{"seed": 0, "value": m["median"]}], "unit": "ms",
                     "note": f"median of {out['n_latency']}; p95 {m['p95']:g} ms"})
    return {"id": "access", "title": "Logins, roles and hijack detection; a query across two "
                                     "hosts' routers",
            "section": "performance", "paper": None, "goal": None, "command": command,
            "seeds": [], "figures": figs,
            "notes": "two hosts are two loopback addresses here (127.0.0.2, 127.0.0.3), so the "
                     "latency is the extra router hop, not a network's"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.access", description=__doc__)
    ap.add_argument("-n", type=int, default=30, help="attempts per check")
    ap.add_argument("--latency-n", type=int, default=500, help="queries per latency figure")
    ap.add_argument("--json", action="store_true", help="(the output is always JSON)")
    ap.add_argument("--record", action="store_true", help="store docs/results/access.json")
    args = ap.parse_args(argv)
    out = measure(args.n, args.latency_n)
    print(json.dumps(out, indent=2))
    record_if(args, lambda: result_doc(out, f"python -m bench access -n {args.n}"))
    ok = (out["no_credentials_refused"] and out["other_stack_credentials_refused"]
          and out["observer_resets_answered"] == 0 and out["observer_commands_delivered"] == 0
          and out["rogue_detected"] == args.n)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
