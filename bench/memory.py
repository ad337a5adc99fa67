"""Memory after a large payload: the router and a service return to their level before.

Starts a router and the affordance service alone (their own namespace and loopback port),
then sends ``experience/add`` one payload of each size (a valid msgpack map whose
trajectory array is that large) and reads VmRSS of both processes from /proc before, right
after the reply (or the request's timeout, when the transport drops the message) and
``settle_s`` later. A payload over the service's limit is answered with a size error; one
over the transport's message limit is dropped by the router before it is reassembled, and
the sender sees no reply.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import socket
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from bench.record import record_if

SIZES_MB = (30.0, 80.0)


def rss_mb(pid: int) -> float:
    """Resident set size of a process (VmRSS), MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for pid {pid}")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _payload(size_mb: float) -> dict[str, Any]:
    rows = max(1, int(size_mb * 1e6 / (23 * 8)))
    return {"kind": "guided", "object": "mug", "voxels": np.zeros((10, 3), np.float32),
            "center": np.zeros(3), "touch_points": np.zeros((1, 3)),
            "trajectory": np.zeros((rows, 23)), "success": True}


def _topology() -> Any:
    from deploy.compose import Topology, load_topology

    full = load_topology()
    aff = dataclasses.replace(full.get("affordance"), depends_on=("router",))
    return Topology((full.get("router"), aff), full.source)


def measure_one(size_mb: float, settle_s: float = 5.0) -> dict[str, Any]:
    """RSS of a fresh router and affordance before, right after and ``settle_s`` after one
    payload of ``size_mb`` MB; whether the service still answers."""
    from deploy.compose import Stack
    from services.common.bus import Bus
    from services.common.config import BusConfig
    from services.common.errors import BusTimeout, RemoteError

    cfg = BusConfig(endpoint=f"tcp/127.0.0.1:{_free_port()}",
                    ns=f"bench-mem-{uuid.uuid4().hex[:6]}")
    with tempfile.TemporaryDirectory(prefix="scaffold_mem_") as tmp, \
            Stack(cfg.ns, cfg.endpoint, Path(tmp), topology=_topology()) as stack, \
            Bus(stack.bus_cfg) as bus:
        pids = {"router": stack.pid("router"), "affordance": stack.pid("affordance")}
        for _ in range(3):  # warm: the first requests allocate the service's working set
            bus.request("affordance", "state", timeout=10)
        time.sleep(1.0)
        payload = _payload(size_mb)
        before = {n: rss_mb(p) for n, p in pids.items()}
        t0 = time.monotonic()
        try:
            bus.request("affordance", "experience/add", payload, timeout=15)
            outcome = "stored"
        except RemoteError as exc:
            outcome = f"{exc.code}: {exc.message}"
        except BusTimeout:
            outcome = "no reply"
        wait = time.monotonic() - t0
        after = {n: rss_mb(p) for n, p in pids.items()}
        time.sleep(settle_s)
        settled = {n: rss_mb(p) for n, p in pids.items()}
        alive = bus.request("affordance", "health", timeout=10)["ok"]
    return {"size_mb": size_mb, "outcome": outcome, "reply_s": round(wait, 2),
            "service_answers_after": bool(alive), **{
                n: {"before": round(before[n], 1), "after": round(after[n], 1),
                    "settled": round(settled[n], 1),
                    "settled_ratio": round(settled[n] / before[n], 3)} for n in pids}}


def measure(sizes_mb: tuple[float, ...] = SIZES_MB, settle_s: float = 5.0) -> dict[str, Any]:
    """One fresh stack per payload size, so each size starts from the same level."""
    rows = [measure_one(size, settle_s) for size in sizes_mb]
    worst = max(r[n]["settled_ratio"] for r in rows for n in ("router", "affordance"))
    return {"settle_s": settle_s, "payloads": rows, "worst_settled_ratio": worst,
            "goal": "settled RSS within 20 % of before", "met": worst <= 1.2}


def result_doc(out: dict[str, Any], command: str) -> dict[str, Any]:
    figs: list[dict[str, Any]] = []
    for r in out["payloads"]:
        for n in ("router", "affordance"):
            m = r[n]
            figs.append({"name": f"{n} RSS {out['settle_s']:g} s after a {r['size_mb']:g} MB "
                                 f"payload / before", "kind": "continuous",
                         "per_seed": [{"seed": 0, "value": m["settled_ratio"]}], "unit": "x",
                         "goal": "<= 1.2", "met": m["settled_ratio"] <= 1.2,
                         "note": f"{m['before']:.0f} -> {m['after']:.0f} -> "
                                 f"{m['settled']:.0f} MB"})
        figs.append({"name": f"{r['size_mb']:g} MB payload: what the sender saw",
                     "kind": "text", "text": r["outcome"]})
    return {"id": "memory_large_payload",
            "title": "Memory after a large payload (router and affordance, VmRSS)",
            "section": "performance", "paper": None,
            "goal": "within 20 % of the level before", "command": command, "seeds": [],
            "figures": figs, "notes": None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.memory", description=__doc__)
    ap.add_argument("--sizes-mb", default=",".join(f"{s:g}" for s in SIZES_MB))
    ap.add_argument("--settle-s", type=float, default=5.0)
    ap.add_argument("--json", action="store_true", help="(the output is always JSON)")
    ap.add_argument("--record", action="store_true",
                    help="store docs/results/memory_large_payload.json")
    args = ap.parse_args(argv)
    sizes = tuple(float(s) for s in args.sizes_mb.split(",") if s)
    out = measure(sizes, args.settle_s)
    print(json.dumps(out, indent=2))
    record_if(args, lambda: result_doc(out, "python -m bench memory"))
    return 0 if out["met"] else 1


if __name__ == "__main__":
    sys.exit(main())
