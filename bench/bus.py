"""Bus benchmark: 176 x 144 range frames (float32 range + uint16 amplitude) between processes.

A publisher process sends frames through the router to a subscriber in this process,
once through the scaffold codec and once as raw bytes, so the codec's cost is a ratio.
Throughput: back to back with congestion control BLOCK (nothing dropped). Latency: paced
at a fixed rate, measured with CLOCK_MONOTONIC, which all processes on a host share. Each
case also reports the CPU time per frame of the subscriber and of the publisher, which
other load on the machine disturbs less than frames/s.

In process, without the bus (``codec_us``, or alone with ``--micro``): encode and decode of
one such frame and of a robot state (tick, t, 23 joint angles and velocities, the wrench,
six touch flags), median microseconds per call over repetitions, and the raw case's own
write and ``np.frombuffer`` read of the frame, so the codec's own share shows apart from
the bus's.

    python -m bench.bus [--frames 3000] [--rate 500] [--micro]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from bench.record import BEFORE_NOTE, command_line, record_if
from services.common.bus import open_session, zenoh_config
from services.common.codec import decode, encode
from services.common.config import BusConfig

H, W = 144, 176
KEY = "scaffold/bench/bus/frame"


def _frame(i: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(i)
    return (rng.random((H, W), dtype=np.float32) * 2.0, rng.integers(0, 4000, (H, W), np.uint16))


def _publish(endpoint: str, mode: str, n: int, rate: float) -> None:
    session = zenoh.open(zenoh_config(BusConfig(endpoint=endpoint, ns="bench"), "client"))
    pub = session.declare_publisher(
        KEY, express=True, congestion_control=zenoh.CongestionControl.BLOCK
    )
    rng_img, amp = _frame(0)
    time.sleep(0.5)  # let the subscriber's interest reach us
    period = 1.0 / rate if rate > 0 else 0.0
    t_next = time.monotonic()
    cpu0 = time.process_time()
    for i in range(n):
        if period:
            t_next += period
            while time.monotonic() < t_next:
                pass
        ts = time.monotonic_ns()
        if mode == "codec":
            pub.put(encode({"tick": i, "t_ns": ts, "range": rng_img, "amplitude": amp}))
        else:
            pub.put(struct.pack("<qq", i, ts) + rng_img.tobytes() + amp.tobytes())
    cpu = time.process_time() - cpu0
    print(json.dumps({"pub_cpu_us_per_frame": cpu / max(n, 1) * 1e6}), flush=True)
    time.sleep(0.5)
    session.close()


def run_case(endpoint: str, mode: str, n: int, rate: float) -> dict:
    lat = np.zeros(n)
    got = 0
    first = last = 0.0
    cpu_first = cpu_last = 0.0
    done = threading.Event()
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        nonlocal got, first, last, cpu_first, cpu_last
        data = sample.payload.to_bytes()
        if mode == "codec":
            msg = decode(data)
            ts = msg["t_ns"]
            r, a = msg["range"], msg["amplitude"]
        else:
            _, ts = struct.unpack_from("<qq", data)
            r = np.frombuffer(data, np.float32, H * W, 16).reshape(H, W)
            a = np.frombuffer(data, np.uint16, H * W, 16 + 4 * H * W).reshape(H, W)
        now = time.monotonic_ns()
        assert r.shape == (H, W) and a.shape == (H, W)
        with lock:
            if got < n:
                lat[got] = (now - ts) / 1e3
            if got == 0:
                first, cpu_first = time.monotonic(), time.process_time()
            got += 1
            last, cpu_last = time.monotonic(), time.process_time()
            if got >= n:
                done.set()

    session = zenoh.open(zenoh_config(BusConfig(endpoint=endpoint, ns="bench"), "client"))
    sub = session.declare_subscriber(KEY, on_sample)
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench.bus", "--role", "pub", "--endpoint", endpoint,
         "--mode", mode, "--frames", str(n), "--rate", str(rate)],
        start_new_session=True, stdout=subprocess.PIPE, text=True,
    )
    done.wait(timeout=120)
    out, _ = proc.communicate(timeout=30)
    pub_cpu = next((json.loads(line)["pub_cpu_us_per_frame"] for line in out.splitlines()
                    if line.startswith("{")), None)
    sub.undeclare()
    session.close()
    k = min(got, n)
    span = max(last - first, 1e-9)
    return {
        "mode": mode,
        "paced_hz": rate,
        "frames_sent": n,
        "frames_received": got,
        "frames_per_s": (k - 1) / span if k > 1 else 0.0,
        "p50_us": float(np.percentile(lat[:k], 50)) if k else None,
        "p99_us": float(np.percentile(lat[:k], 99)) if k else None,
        # CPU time per frame (all threads of the process): less sensitive to other load
        # than frames/s; the subscriber's from its first frame to its last
        "sub_cpu_us_per_frame": (cpu_last - cpu_first) / (k - 1) * 1e6 if k > 1 else None,
        "pub_cpu_us_per_frame": pub_cpu,
    }


def _robot_state() -> dict:
    rng = np.random.default_rng(1)
    return {"tick": 123456, "t": 514.4, "q": rng.uniform(-2, 2, 23), "dq": rng.normal(0, 0.1, 23),
            "wrench": rng.normal(0, 1, 6), "touch": np.zeros(6, np.uint8)}


def _per_call_us(fn: Callable[[], Any], n: int, reps: int) -> float:
    """Median over reps of the mean time of n calls, in microseconds."""
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        times.append((time.perf_counter() - t0) / n * 1e6)
    return float(np.median(times))


def micro(reps: int = 9) -> dict:
    """Codec cost per message in this process: no bus, no other process."""
    rng_img, amp = _frame(0)
    frame = {"tick": 1, "t_ns": time.monotonic_ns(), "range": rng_img, "amplitude": amp}
    state = _robot_state()
    f_data, s_data = encode(frame), encode(state)
    raw = struct.pack("<qq", 1, 2) + rng_img.tobytes() + amp.tobytes()

    def raw_read() -> None:
        np.frombuffer(raw, np.float32, H * W, 16).reshape(H, W)
        np.frombuffer(raw, np.uint16, H * W, 16 + 4 * H * W).reshape(H, W)

    out = {
        "frame_decode": _per_call_us(lambda: decode(f_data), 2000, reps),
        "frame_raw_read": _per_call_us(raw_read, 2000, reps),
        "frame_encode": _per_call_us(lambda: encode(frame), 2000, reps),
        "frame_raw_write": _per_call_us(  # what the raw publisher sends
            lambda: struct.pack("<qq", 1, 2) + rng_img.tobytes() + amp.tobytes(), 2000, reps),
        "state_decode": _per_call_us(lambda: decode(s_data), 10000, reps),
        "state_encode": _per_call_us(lambda: encode(state), 10000, reps),
    }
    # whether the decoded arrays view the payload (no copy) or hold copies of it
    out["frame_decode_views_payload"] = bool(
        np.shares_memory(decode(f_data)["range"], np.frombuffer(f_data, np.uint8)))
    return {k: round(v, 2) if isinstance(v, float) else v for k, v in out.items()}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench.bus")
    ap.add_argument("--role", default="main", choices=("main", "pub"))
    ap.add_argument("--endpoint")
    ap.add_argument("--mode", default="codec", choices=("codec", "raw"))
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--rate", type=float, default=500.0, help="pace of the latency runs (Hz)")
    ap.add_argument("--micro", action="store_true",
                    help="only the in-process encode/decode figures (no router, no processes)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--repeat", type=int, default=1, help="whole measurements to take")
    ap.add_argument("--before", type=Path, help="--json output of this bench at an earlier "
                    "commit on this machine, shown beside each figure")
    ap.add_argument("--before-commit", default=None)
    ap.add_argument("--record", action="store_true", help="store docs/results/codec.json")
    args = ap.parse_args(argv)
    if args.role == "pub":
        _publish(args.endpoint, args.mode, args.frames, args.rate)
        return 0
    if args.micro:
        codec_us = micro()
        if args.json:
            print(json.dumps({"codec_us": codec_us, "cpu_count": os.cpu_count()}, indent=2))
        else:
            for k, v in codec_us.items():
                print(f"{k:28} {v}")
        return 0
    reps = [measure(args.endpoint, args.frames, args.rate) for _ in range(args.repeat)]
    summary = reps[-1]
    if args.repeat > 1:
        summary = {**summary, "repeats": reps}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"{'mode':6} {'paced Hz':>8} {'recv':>6} {'frames/s':>9} {'p50 µs':>8} {'p99 µs':>8}"
              f" {'sub cpu µs':>10} {'pub cpu µs':>10}")
        for r in summary["results"]:
            print(f"{r['mode']:6} {r['paced_hz']:8.0f} {r['frames_received']:6d} "
                  f"{r['frames_per_s']:9.0f} {r['p50_us']:8.0f} {r['p99_us']:8.0f}"
                  f" {r['sub_cpu_us_per_frame'] or 0:10.1f} {r['pub_cpu_us_per_frame'] or 0:10.1f}")
        ratios = [r["codec_over_raw_throughput"] for r in reps]
        print(f"codec / raw throughput: {summary['codec_over_raw_throughput']:.2f}"
              + (f" (median of {len(reps)}: {float(np.median(ratios)):.2f})" if len(reps) > 1
                 else "") + f"; goal >= {CODEC_GOAL:.2f}: "
              + ("met" if float(np.median(ratios)) >= CODEC_GOAL else "MISSED"))
        print("in process, µs per call: " + ", ".join(
            f"{k} {v}" for k, v in summary["codec_us"].items()))
    before = json.loads(args.before.read_text()) if args.before else None
    record_if(args, lambda: result_doc(reps, command_line("python -m bench.bus", argv), before,
                                       args.before_commit))
    return 0


CODEC_GOAL = 0.95  # the codec's frame throughput against raw bytes


def measure(endpoint: str | None, frames: int, rate: float) -> dict:
    """One whole measurement: raw and codec, back to back and paced, through a router."""
    endpoint = endpoint or f"tcp/127.0.0.1:{_free_port()}"
    router = open_session(BusConfig(endpoint=endpoint, ns="bench"), "router")
    try:
        results = [run_case(endpoint, m, frames, r) for r in (0.0, rate)
                   for m in ("raw", "codec")]
    finally:
        router.close()
    by = {(r["mode"], r["paced_hz"]): r for r in results}
    return {
        "results": results,
        "codec_over_raw_throughput": by[("codec", 0.0)]["frames_per_s"]
        / max(by[("raw", 0.0)]["frames_per_s"], 1e-9),
        "codec_over_raw_sub_cpu": by[("codec", 0.0)]["sub_cpu_us_per_frame"]
        / max(by[("raw", 0.0)]["sub_cpu_us_per_frame"] or 0.0, 1e-9),
        "codec_us": micro(),
        "cpu_count": os.cpu_count(),
    }


def _reps(doc: dict) -> list[dict]:
    return list(doc.get("repeats") or [doc])


def result_doc(reps: list[dict], command: str, before: dict | None,
               before_commit: str | None) -> dict:
    """docs/results/codec.json: the codec against raw bytes, each repeat one value."""
    def series(rs: list[dict]) -> dict[str, list[float]]:
        """Each figure's values over the repeats (an older output lacks some of them)."""
        us = {"decode": "frame_decode", "raw_read": "frame_raw_read",
              "encode": "frame_encode", "raw_write": "frame_raw_write"}
        out = {"throughput": [r["codec_over_raw_throughput"] for r in rs],
               "sub_cpu": [r["codec_over_raw_sub_cpu"] for r in rs
                           if "codec_over_raw_sub_cpu" in r]}
        for key, field in us.items():
            out[key] = [r["codec_us"][field] for r in rs if field in r.get("codec_us", {})]
        return {k: v for k, v in out.items() if v}

    now = series(reps)
    old = series(_reps(before)) if before else None
    names = {"throughput": ("codec frames/s against raw bytes (176x144 range + amplitude, "
                            "publisher process -> router -> subscriber, back to back)", "ratio"),
             "sub_cpu": ("subscriber CPU per frame, the codec against raw bytes "
                         "(codec / raw)", "ratio"),
             "decode": ("decode one frame in process", "µs"),
             "raw_read": ("read one frame as raw bytes in process", "µs"),
             "encode": ("encode one frame in process", "µs"),
             "raw_write": ("write one frame as raw bytes in process", "µs")}
    figs = []
    for key, (name, unit) in names.items():
        f: dict = {"name": name, "kind": "continuous", "unit": unit,
                   "per_seed": [{"seed": i, "value": round(float(v), 4)}
                                for i, v in enumerate(now[key])]}
        if key == "throughput":
            f.update(goal=f">= {CODEC_GOAL:.2f}",
                     met=bool(float(np.median(now[key])) >= CODEC_GOAL))
        if old and key in old:
            f["note"] = (f"before ({before_commit}, same machine, same day): median "
                         f"{float(np.median(old[key])):.3g} over {len(old[key])}")
        figs.append(f)
    return {"id": "codec", "section": "performance", "title": "The bus codec against raw "
            "bytes", "paper": None, "goal": None, "command": command, "seeds": [],
            "figures": figs,
            "notes": "each value is one repeat of the whole measurement; frames/s through a "
                     "router on 2 shared cores swings by 10-20 % between repeats"
                     + ("; " + BEFORE_NOTE.replace("BENCH", "bench.bus") if before else "")}


if __name__ == "__main__":
    sys.exit(main())
