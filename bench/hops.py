"""What a hop costs: a 200-byte message's round trip between two Python processes, through
the stack's router (both clients, as every service is) against a direct peer link.

Why: strict lockstep is one such round trip per tick (sim/robot/state out, the command
back), and it is most of a tick's wait. A direct sim <-> force_control link is the option
this measures before anyone builds it (it would need its own logins and access control:
the router's list does not see a peer link). Loopback only, scouting off, no shared memory;
the echo process runs in its own process group and is stopped by its pid.

    python -m bench.hops [--n 3000] [--repeat 3] [--record]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from typing import Any

import zenoh

from bench.record import command_line, record_if
from bench.stackrun import free_port

PING, PONG = "scaffold/bench/hops/ping", "scaffold/bench/hops/pong"
SIZE = 200  # about a lockstep command's size


def _config(mode: str, listen: list[str], connect: list[str]) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("listen/endpoints", json.dumps(listen))
    c.insert_json5("connect/endpoints", json.dumps(connect))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("adminspace/enabled", "false")
    c.insert_json5("transport/shared_memory/enabled", "false")
    return c


def _echo(link: str, endpoint: str, seconds: float) -> None:
    """The far end: answer every ping with its own bytes, until ``seconds`` have passed."""
    conf = (_config("peer", [endpoint], []) if link == "peer"
            else _config("client", [], [endpoint]))
    session = zenoh.open(conf)
    pub = session.declare_publisher(PONG, express=True)
    session.declare_subscriber(PING, lambda s: pub.put(s.payload.to_bytes()))
    print("ready", flush=True)
    time.sleep(seconds)
    session.close()


def round_trips(link: str, n: int) -> dict[str, Any]:
    """n ping-pongs over ``link`` ("router": both clients of a router; "peer": a direct link),
    one at a time; median and p90 in µs, and how many went unanswered (0.5 s each)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(_config("router", [endpoint], [])) if link == "router" else None
    echo = subprocess.Popen([sys.executable, "-m", "bench.hops", "--echo", link, "--endpoint",
                             endpoint, "--seconds", str(30 + n * 0.01)],
                            stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        assert echo.stdout is not None and echo.stdout.readline().strip() == "ready"
        mode = "peer" if link == "peer" else "client"
        session = zenoh.open(_config(mode, [], [endpoint]))
        got = threading.Event()
        mark = [0.0]

        def on_pong(_s: zenoh.Sample) -> None:
            mark[0] = time.perf_counter()
            got.set()

        session.declare_subscriber(PONG, on_pong)
        pub = session.declare_publisher(PING, express=True)
        payload = b"x" * SIZE
        time.sleep(1.0)  # both subscriptions known on both sides
        rtt: list[float] = []
        lost = 0
        for _ in range(n):
            got.clear()
            t0 = time.perf_counter()
            pub.put(payload)
            if got.wait(0.5):
                rtt.append((mark[0] - t0) * 1e6)
            else:
                lost += 1
        session.close()
    finally:
        os.killpg(echo.pid, 15)
        echo.wait(timeout=30)
        if router is not None:
            router.close()
    rtt.sort()
    return {"link": link, "n": n, "unanswered": lost,
            "median_us": statistics.median(rtt) if rtt else None,
            "p90_us": rtt[int(0.9 * (len(rtt) - 1))] if rtt else None}


def measure(n: int, repeat: int) -> dict[str, Any]:
    reps = [{link: round_trips(link, n) for link in ("router", "peer")} for _ in range(repeat)]
    return {"repeats": reps, "cpu_count": os.cpu_count(), "size_bytes": SIZE}


def result_doc(out: dict[str, Any], command: str) -> dict[str, Any]:
    def fig(link: str, key: str, name: str) -> dict[str, Any]:
        return {"name": name, "kind": "continuous", "unit": "µs",
                "per_seed": [{"seed": i, "value": round(r[link][key], 1)}
                             for i, r in enumerate(out["repeats"])]}

    return {"id": "hops", "section": "performance",
            "title": f"A {SIZE}-byte round trip between two Python processes: through the "
                     "router against a direct peer link", "paper": None, "goal": None,
            "command": command, "seeds": [],
            "figures": [fig("router", "median_us", "through the router (both clients), median"),
                        fig("router", "p90_us", "through the router, p90"),
                        fig("peer", "median_us", "direct peer link, median"),
                        fig("peer", "p90_us", "direct peer link, p90")],
            "notes": "each value is one repeat (one at a time, 0.5 s timeout each); strict "
                     "lockstep pays one such round trip per tick, on top of the work at "
                     "both ends"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.hops", description=__doc__)
    ap.add_argument("--n", type=int, default=3000, help="round trips per link and repeat")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true", help="(the output is always JSON)")
    ap.add_argument("--record", action="store_true", help="store docs/results/hops.json")
    ap.add_argument("--echo", choices=("router", "peer"), help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    ap.add_argument("--seconds", type=float, default=60.0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.echo:
        _echo(args.echo, args.endpoint, args.seconds)
        return 0
    out = measure(args.n, args.repeat)
    print(json.dumps(out, indent=2))
    record_if(args, lambda: result_doc(out, command_line("python -m bench.hops", argv)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
