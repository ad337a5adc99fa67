"""What a synced commit costs: µs per experience write with synchronous=FULL against NORMAL.

The experience, effect and demo stores sync every commit (synchronous=FULL), so an
acknowledged write survives a power cut as well as a killed process. This writes ``n``
realistic grasp experiences (a synthetic mug's voxels and touch points, a 5 s trajectory at
120 Hz) and ``n`` effect samples into fresh stores in a directory on the data disk, once per
mode, and reports the mean and median wall time per write.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.record import record_if
from services.affordance import synthetic as sy
from services.affordance.effects_store import EffectStore
from services.affordance.store import Experience, ExperienceStore
from services.common import store as common_store
from services.contracts.state import FEATURES

TRAJECTORY_ROWS = 600  # a guided grasp: 5 s of joints at 120 Hz


def _experiences(n: int, seed: int = 0) -> list[Experience]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        o = sy.mug(rng, yaw_deg=float(k * 37 % 360), view=None)
        out.append(Experience(
            kind="guided", object="mug", voxels=o.voxels, center=o.center,
            touch_points=sy.finger_points(o, rng),
            trajectory=rng.normal(0.0, 0.3, (TRAJECTORY_ROWS, 23)), success=True,
            contacted=np.arange(40), region_offset=np.zeros(3), orientation_deg=float(k)))
    return out


def _timed(fn: Any, items: list[Any]) -> np.ndarray:
    dt = np.empty(len(items))
    for i, item in enumerate(items):
        t0 = time.perf_counter()
        fn(item)
        dt[i] = time.perf_counter() - t0
    return dt * 1e6


def measure(n: int = 200, where: Path | None = None) -> dict[str, Any]:
    """µs per write (mean, median, p95) for both stores, FULL and NORMAL."""
    exps = _experiences(n)
    rng = np.random.default_rng(1)
    d = len(FEATURES)
    effects = [(rng.random(d), rng.normal(0, 0.05, 3), rng.random(d)) for _ in range(n)]
    out: dict[str, Any] = {"n": n, "trajectory_rows": TRAJECTORY_ROWS,
                           "voxels": int(len(exps[0].voxels)), "modes": {}}
    base = where or Path(".scaffold")
    base.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="bench-store-", dir=base) as tmp:
        out["dir"] = str(Path(tmp).resolve().parent)
        for mode, durable in (("NORMAL", False), ("FULL", True)):
            with ExperienceStore(Path(tmp) / f"x-{mode}.sqlite", durable=durable) as xstore, \
                    EffectStore(Path(tmp) / f"e-{mode}.sqlite", durable=durable) as estore:
                sync = common_store.synchronous(xstore._db)
                tx = _timed(xstore.add, [dataclasses.replace(e) for e in exps])
                te = _timed(lambda a, st=estore: st.add("push", "box", *a), effects)
                db_bytes = (Path(tmp) / f"x-{mode}.sqlite").stat().st_size
            out["modes"][mode] = {
                "synchronous": sync,
                "experience_us": {"mean": round(float(tx.mean()), 1),
                                  "median": round(float(np.median(tx)), 1),
                                  "p95": round(float(np.percentile(tx, 95)), 1)},
                "effect_us": {"mean": round(float(te.mean()), 1),
                              "median": round(float(np.median(te)), 1),
                              "p95": round(float(np.percentile(te, 95)), 1)},
                "experience_kb": round(db_bytes / n / 1024, 1)}
    full, normal = out["modes"]["FULL"], out["modes"]["NORMAL"]
    out["full_over_normal_us"] = {
        k: round(full[k]["mean"] - normal[k]["mean"], 1) for k in ("experience_us", "effect_us")}
    return out


def result_doc(out: dict[str, Any], command: str) -> dict[str, Any]:
    figs: list[dict[str, Any]] = []
    for what, key in (("experience", "experience_us"), ("effect sample", "effect_us")):
        for mode in ("FULL", "NORMAL"):
            m = out["modes"][mode][key]
            figs.append({"name": f"{what} write, synchronous={mode} (mean of {out['n']})",
                         "kind": "continuous", "per_seed": [{"seed": 0, "value": m["mean"]}],
                         "unit": "µs", "note": f"median {m['median']:g}, p95 {m['p95']:g}"})
    figs.append({"name": "an experience", "kind": "text",
                 "text": f"{out['voxels']} voxels, a {out['trajectory_rows']}x23 trajectory, "
                         f"{out['modes']['FULL']['experience_kb']:g} kB on disk"})
    return {"id": "store_sync_cost", "title": "What a synced commit costs (SQLite WAL, "
                                              "synchronous=FULL against NORMAL)",
            "section": "performance", "paper": None, "goal": None, "command": command,
            "seeds": [], "figures": figs,
            "notes": "fresh stores in a directory on the data disk (--dir, default .scaffold)"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.store", description=__doc__)
    ap.add_argument("-n", type=int, default=200, help="writes per store and mode")
    ap.add_argument("--dir", type=Path, default=Path(".scaffold"),
                    help="where the stores are written (the data disk; default .scaffold)")
    ap.add_argument("--json", action="store_true", help="(the output is always JSON)")
    ap.add_argument("--record", action="store_true", help="store docs/results/"
                                                          "store_sync_cost.json")
    args = ap.parse_args(argv)
    out = measure(args.n, args.dir)
    print(json.dumps(out, indent=2))
    record_if(args, lambda: result_doc(out, f"python -m bench store -n {args.n}"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
