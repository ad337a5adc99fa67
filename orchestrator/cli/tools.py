"""Bus tools, in the way ``ros2 topic list/echo/hz`` and ``ros2 service call`` work: ``keys``,
``echo``, ``hz``, ``call``, ``graph``; and the viewers: ``view`` (a live Foxglove WebSocket
server) and ``replay`` (a recording's sensor streams back onto the bus).

``keys`` and ``graph`` read the declarations and need no stack. The others reach the stack
that is running; they never start one for themselves (there would be nothing to see), except
``replay``, which starts the services it feeds (perception by default) without a sim.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, TextIO

from orchestrator.cli.common import StackUnreachable, UsageError, dumps, to_json
from orchestrator.cli.connect import Connector
from services.common.config import bus_config_from_args, data_dir_from_args

KINDS = {"pub": "publishes", "sub": "subscribes", "query": "answers"}


def _declared(service: str | None = None) -> list[Any]:
    from services.contracts.keys import all_keys

    keys = [k for k in all_keys() if service is None or k.service == service
            or k.extra.get("owner") == service]
    return sorted(keys, key=lambda k: (k.service, k.path, k.kind))


def _key_doc(k: Any) -> dict[str, Any]:
    return {"key": f"{k.service}/{k.path}", "kind": KINDS.get(k.kind, k.kind),
            "who": k.extra.get("owner", k.service) if k.kind == "pub" else k.service,
            "in": k.schema_in.describe() if k.schema_in is not None else None,
            "out": k.schema_out.describe() if k.schema_out is not None else None,
            "doc": k.doc}


def keys(args: argparse.Namespace, out: TextIO, _connect: Connector) -> int:
    docs = [_key_doc(k) for k in _declared(args.service)]
    if not docs:
        raise UsageError(f"no declared keys for service {args.service!r}")
    if args.json:
        out.write(json.dumps(docs, indent=2) + "\n")
        return 0
    width = max(len(d["key"]) for d in docs)
    for d in docs:
        payload = d["out"] if d["kind"] == "publishes" else d["in"]
        out.write(f"{d['key']:<{width}}  {d['kind']:<10}  {d['who']:<13}  {payload or ''}\n")
    return 0


def _split_key(key: str) -> tuple[str, str]:
    service, _, path = key.strip("/").partition("/")
    if not service or not path:
        raise UsageError(f"{key!r}: want SERVICE/PATH, e.g. perception/objects")
    return service, path


def _bus(args: argparse.Namespace, connect: Connector) -> Any:
    """The running stack's bus (these tools never start a stack of their own)."""
    args.no_launch = True
    return connect(args, [])


def echo(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    """One JSON line per sample: {"key", "t_wall", "sample"}; until --n, --seconds or ^C."""
    service, path = _split_key(args.key)
    lock = threading.Lock()
    done = threading.Event()
    seen = 0

    def on_sample(obj: Any, key: str) -> None:
        nonlocal seen
        with lock:
            if done.is_set():
                return
            line = {"key": key.split("/", 2)[-1], "t_wall": round(time.time(), 6),
                    "sample": to_json(obj, summarise=not args.full)}
            out.write(json.dumps(line) + "\n")
            out.flush()
            seen += 1
            if args.n is not None and seen >= args.n:
                done.set()

    with _bus(args, connect) as bus:
        bus.subscribe(service, path, on_sample)
        done.wait(args.seconds)
        done.set()
    return 0


def hz(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    """Samples per second of wall time over --seconds, and per second of sim time where the
    samples carry a ``t``."""
    service, path = _split_key(args.key)
    stamps: list[float] = []
    sim_t: list[float] = []
    lock = threading.Lock()

    def on_sample(obj: Any, _key: str) -> None:
        with lock:
            stamps.append(time.monotonic())
            if isinstance(obj, dict) and isinstance(obj.get("t"), (int, float)):
                sim_t.append(float(obj["t"]))

    with _bus(args, connect) as bus:
        bus.subscribe(service, path, on_sample)
        time.sleep(args.seconds)
    with lock:
        n = len(stamps)
        wall = stamps[-1] - stamps[0] if n > 1 else 0.0
        span = sim_t[-1] - sim_t[0] if len(sim_t) > 1 else 0.0
    doc = {"key": f"{service}/{path}", "samples": n, "window_s": args.seconds,
           "hz_wall": (n - 1) / wall if wall > 0 else None,
           "hz_sim": (len(sim_t) - 1) / span if span > 0 else None}
    if args.json:
        out.write(json.dumps(doc) + "\n")
    else:
        rate = "-" if doc["hz_wall"] is None else f"{doc['hz_wall']:.1f}"
        sim = "" if doc["hz_sim"] is None else f", {doc['hz_sim']:.1f} per sim second"
        out.write(f"{doc['key']}: {n} samples in {args.seconds:g} s: {rate} Hz{sim}\n")
    return 0


def call(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    service, path = _split_key(args.key)
    try:
        payload = json.loads(args.payload)
    except json.JSONDecodeError as exc:
        raise UsageError(f"payload: not JSON ({exc.msg} at column {exc.colno})") from exc
    if not isinstance(payload, dict):
        raise UsageError("payload: want a JSON object, e.g. '{\"fresh\": true}'")
    payload = _arrays(payload)
    with _bus(args, connect) as bus:
        reply = bus.request(service, path, payload, timeout=args.timeout)
    out.write(dumps(reply) + "\n")
    return 0


def _arrays(obj: Any) -> Any:
    """JSON lists of numbers become numpy arrays, as the schemas want them."""
    import numpy as np

    if isinstance(obj, dict):
        return {k: _arrays(v) for k, v in obj.items()}
    if isinstance(obj, list) and obj and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in _flat(obj)):
        try:
            arr = np.asarray(obj, dtype=np.float64)
        except ValueError:
            return obj
        return arr
    if isinstance(obj, list):
        return [_arrays(v) for v in obj]
    return obj


def _flat(v: list) -> list:
    out: list = []
    for x in v:
        out.extend(_flat(x) if isinstance(x, list) else [x])
    return out


def graph_dot() -> str:
    """The processes and their keys: a publisher points at its key, a key at its
    subscribers; a query key hangs off the service that answers it (dashed)."""
    lines = ["digraph scaffold {", "  rankdir=LR;", "  node [fontname=Helvetica];"]
    services: set[str] = set()
    edges = []
    for k in _declared():
        if k.path in ("health", "state"):
            continue
        key = f"{k.service}/{k.path}"
        if k.kind == "pub":
            who = k.extra.get("owner", k.service)
            services.add(who)
            edges.append(f'  "{who}" -> "{key}";')
        elif k.kind == "sub":
            services.add(k.service)
            edges.append(f'  "{key}" -> "{k.service}";')
        else:
            services.add(k.service)
            edges.append(f'  "{k.service}" -> "{key}" [style=dashed, arrowhead=none];')
        shape = "ellipse" if k.kind in ("pub", "sub") else "note"
        lines.append(f'  "{key}" [shape={shape}, fontsize=10];')
    for s in sorted(services):
        lines.append(f'  "{s}" [shape=box, style=filled, fillcolor="#dbe9ff"];')
    return "\n".join(lines + sorted(set(edges)) + ["}"]) + "\n"


def graph(args: argparse.Namespace, out: TextIO, _connect: Connector) -> int:
    dot = graph_dot()
    out.write(dot)
    if args.png:
        exe = shutil.which("dot")
        if exe is None:
            raise UsageError("--png needs Graphviz's `dot` on PATH (the DOT text is above)")
        png = Path(args.png)
        png = png if png.suffix == ".png" else png.with_suffix(".png")
        subprocess.run([exe, "-Tpng", "-o", str(png)], input=dot, text=True, check=True)
        print(f"graph: {png}", file=sys.stderr)
    return 0


def view(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    """A Foxglove WebSocket server on the running stack until interrupted (or --seconds)."""
    from services.recorder.view import LiveView, check_loopback

    check_loopback(args.host)
    with _bus(args, connect) as bus:
        lv = LiveView(bus, host=args.host, port=args.port)
        try:
            print(f"view: ws://{args.host}:{lv.port} (Foxglove: Open connection -> Foxglove "
                  "WebSocket; layout deploy/foxglove/scaffold-layout.json); ^C stops",
                  file=sys.stderr, flush=True)
            t_end = None if args.seconds is None else time.monotonic() + args.seconds
            while t_end is None or time.monotonic() < t_end:
                time.sleep(0.2)
        finally:
            lv.close()
    out.write(json.dumps({"messages": lv.messages, "dropped": lv.queue.dropped}) + "\n")
    return 0


def replay(args: argparse.Namespace, out: TextIO, connect: Connector) -> int:
    """The recording's sensor streams onto the bus: the running stack's, or one started here
    with ``--serve`` (and no sim)."""
    from deploy import compose
    from services.recorder.replay import replay as play

    path = Path(args.file)
    if not path.is_file():
        raise UsageError(f"{path}: no such recording")
    keys_ = [k for k in args.keys.split(",") if k]
    for k in keys_:
        _split_key(k)
    if args.rate < 0:
        raise UsageError("--rate must be >= 0")
    # the replay stands in for the sim: it logs in as the sim, which may publish sim keys
    cfg = bus_config_from_args(args, role="sim")
    stack = None
    if not compose.port_accepts(cfg.endpoint):
        if args.no_launch:
            raise StackUnreachable(f"no stack at {cfg.endpoint} (and --no-launch)")
        serve = [s for s in args.serve.split(",") if s]
        if "sim" in serve:
            raise UsageError("--serve: a replay stands in for the sim; leave it out")
        topo = compose.load_topology(args.topology).without(["sim"])
        stack = compose.Stack(cfg.ns, cfg.endpoint, data_dir_from_args(args), topology=topo,
                              services=serve, mode="embedded")
        print(f"replay: starting {', '.join(serve)} (no sim) at {cfg.endpoint}",
              file=sys.stderr, flush=True)
        stack.start(wait=True)
    try:
        from services.common.bus import Bus

        with Bus(cfg) as bus:
            status: dict = {}
            summary = play(bus, path, rate=args.rate, keys=keys_, status=status)
            time.sleep(0.5)  # let the last samples reach their subscribers
    finally:
        if stack is not None:
            stack.stop()
    summary["truncated"] = status.get("truncated", False)
    if args.json:
        out.write(json.dumps(summary) + "\n")
    else:
        counts = ", ".join(f"{k} {n}" for k, n in summary["published"].items()) or "nothing"
        out.write(f"replayed {counts} over {summary['sim_s']:.1f} s of sim time in "
                  f"{summary['wall_s']:.1f} s"
                  + (" (the recording ends early: its recorder was killed)"
                     if summary["truncated"] else "") + "\n")
    return 0
