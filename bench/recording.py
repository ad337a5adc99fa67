"""What a recording costs and whether it replays: ``python -m bench.recording``.

Per seed, the same ``scaffold run guided-grasp`` (calibrating first, on a fresh data dir)
runs on a stack without and then with the recorder; the figures are the wall-time overhead
(goal <= 10 %) and the recording's size per minute of run. Then the recording's sensor
streams are replayed into perception alone (no sim; the recorded run's data dir, so its
calibration) and every perceived frame is compared with the one perceived live: the
largest difference of an object centre (goal <= 1 mm) over the frames both saw.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import uuid
from dataclasses import replace
from pathlib import Path
from typing import Any

from deploy.compose import Stack, load_topology
from services.common.bus import Bus
from services.recorder.replay import centre_differences, match_frames, read_streams, replay

STAGE = ["run", "guided-grasp", "--orientations", "1"]


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run_stage(seed: int, data_dir: Path, record: Path | None, camera_hz: float = 0.0
              ) -> dict[str, Any]:
    """One stack (with the recorder if ``record``), the stage once; its wall time."""
    ns = f"brec{uuid.uuid4().hex[:6]}"
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    saved = os.environ.get("SCAFFOLD_RECORDER_PATH")
    if record is not None:
        os.environ["SCAFFOLD_RECORDER_PATH"] = str(record)
        os.environ["SCAFFOLD_RECORDER_CAMERA_HZ"] = str(camera_hz)
    st = Stack(ns, endpoint, data_dir, extra=["recorder"] if record is not None else [])
    try:
        st.start(wait=True, timeout=180)
    finally:
        os.environ.pop("SCAFFOLD_RECORDER_CAMERA_HZ", None)
        if saved is None:
            os.environ.pop("SCAFFOLD_RECORDER_PATH", None)
        else:
            os.environ["SCAFFOLD_RECORDER_PATH"] = saved
    try:
        cmd = [sys.executable, "-m", "orchestrator.cli", *STAGE, "--seed", str(seed), "--json",
               "--no-launch", "--ns", ns, "--endpoint", endpoint, "--data-dir", str(data_dir),
               "--runs-dir", str(data_dir / "runs")]
        t0 = time.monotonic()
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
        wall = time.monotonic() - t0
        if res.returncode != 0:
            raise RuntimeError(f"{' '.join(STAGE)} failed: {res.stderr.strip()[-400:]}")
        doc = json.loads(res.stdout)
    finally:
        st.stop()
    return {"wall_s": wall, "doc": doc}


def compare_replay(path: Path, data_dir: Path) -> dict[str, Any]:
    live = [m for _t, _k, m in read_streams(path, ["perception/objects"])]
    ns = f"brep{uuid.uuid4().hex[:6]}"
    st = Stack(ns, f"tcp/127.0.0.1:{_free_port()}", data_dir,
               topology=load_topology().without(["sim"]), services=["perception"])
    st.start(wait=True, timeout=120)
    got: list[dict] = []
    try:
        with Bus(replace(st.bus_cfg, role="sim")) as bus:
            bus.subscribe("perception", "objects", lambda m, _k: got.append(m))
            out = replay(bus, path, rate=1.0)
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and len(got) < len(live):
                time.sleep(0.2)
    finally:
        st.stop()
    pairs = match_frames(live, got)
    worst, mismatched = centre_differences(pairs)
    return {"live_frames": len(live), "replayed_frames": len(got), "matched": len(pairs),
            "count_mismatch": mismatched, "max_centre_diff_m": worst,
            "published": out["published"], "replay_wall_s": out["wall_s"]}


def measure(seed: int, root: Path, camera_hz: float = 0.0) -> dict[str, Any]:
    plain = run_stage(seed, root / f"plain-{seed}", None)
    rec_path = root / f"rec-{seed}" / "recording.mcap"
    recorded = run_stage(seed, root / f"rec-{seed}", rec_path, camera_hz)
    size_mb = rec_path.stat().st_size / 1e6
    same = {k: plain["doc"].get(k) for k in ("n", "successes", "lifted")} == \
        {k: recorded["doc"].get(k) for k in ("n", "successes", "lifted")}
    return {"seed": seed, "camera_hz": camera_hz, "plain_s": plain["wall_s"],
            "recorded_s": recorded["wall_s"],
            "overhead": recorded["wall_s"] / plain["wall_s"] - 1.0, "size_mb": size_mb,
            "mb_per_min": size_mb / (recorded["wall_s"] / 60.0), "same_outcome": same,
            "replay": compare_replay(rec_path, root / f"rec-{seed}")}


def result_doc(rows: list[dict[str, Any]], command: str) -> dict[str, Any]:
    per = lambda key, scale=1.0: [{"seed": r["seed"], "value": round(r[key] * scale, 3)}  # noqa: E731
                                  for r in rows]
    worst = max(r["replay"]["max_centre_diff_m"] for r in rows) * 1000
    return {
        "id": "recording", "section": "performance", "paper": None, "command": command,
        "title": "Recording a guided grasp to MCAP: overhead, size, and a replay into "
                 "perception alone",
        "goal": "overhead <= 10 %; replayed centres within 1 mm",
        "seeds": [r["seed"] for r in rows],
        "figures": [
            {"name": "wall-time overhead of the recorder on `run guided-grasp`", "unit": "%",
             "kind": "continuous", "per_seed": per("overhead", 100.0), "goal": "<= 10",
             "met": all(r["overhead"] <= 0.10 for r in rows)},
            {"name": "recording size per minute of run", "unit": "MB/min",
             "kind": "continuous", "per_seed": per("mb_per_min")},
            {"name": "largest object-centre difference, replayed vs live", "unit": "mm",
             "kind": "continuous", "goal": "<= 1",
             "per_seed": [{"seed": r["seed"],
                           "value": round(r["replay"]["max_centre_diff_m"] * 1000, 4)}
                          for r in rows], "met": worst <= 1.0},
            {"name": "frames compared", "kind": "text", "text": "; ".join(
                f"seed {r['seed']}: {r['replay']['matched']} of {r['replay']['live_frames']} "
                f"live frames replayed and perceived again, {r['replay']['count_mismatch']} "
                f"with another object count; outcome with and without the recorder the "
                f"same: {r['same_outcome']}" for r in rows)},
        ],
        "notes": "Each pass is a fresh data dir (calibration included), 2 cores; the two "
                 "passes of a seed run one after the other.",
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.recording", description=__doc__)
    ap.add_argument("--seeds", default="101,102")
    ap.add_argument("--root", type=Path, default=Path("/tmp/bench-recording"))
    ap.add_argument("--camera-hz", type=float, default=0.0,
                    help="the recorder's camera_hz (0: every frame, the default)")
    ap.add_argument("--write", action="store_true", help="store docs/results/recording.json")
    args = ap.parse_args(argv)
    rows = [measure(int(s), args.root / uuid.uuid4().hex[:6], args.camera_hz)
            for s in args.seeds.split(",")]
    print(json.dumps(rows, indent=2, default=str))
    if args.write:
        from bench.record import write

        cmd = "python -m bench.recording --seeds " + args.seeds + " --write"
        print(write(result_doc(rows, cmd)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
