"""Perception benchmark: ms per 176 x 144 frame, per pipeline step and whole.

A realistic frame: the sim's camera pose and intrinsics, a black table, a mug-sized
cylinder and a box on it, 1 cm range noise growing on dark surfaces, amplitude falling with
range squared. Also times the service's per-frame work on top of the pipeline (tracking and
building the published message). Run: ``python -m bench.perception [--frames N] [--json]``.
"""

from __future__ import annotations

import platform
import time

import numpy as np

from bench.cli import bench_main
from services.common.codec import encode
from services.perception import synthetic as S
from services.perception.config import PerceptionConfig
from services.perception.core import PerceptionCore
from services.perception.pipeline import STEPS, RayCache, process_frame

GOAL_MS = 5.0


def scene(n_frames: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    cam = S.Camera()
    shapes = [S.Cylinder(0.55, 0.0, 0.05, 0.0, 0.11, 25000),
              S.Box((0.65, 0.12, 0.0), (0.75, 0.22, 0.08), 18000)]
    return [
        S.render(cam, shapes, table=S.table_box(), noise_m=0.01, seed=seed + i,
                 falloff=True, amplitude_ref=8000.0)
        for i in range(n_frames)
    ]


def run(n: int = 300, warmup: int = 20) -> dict:
    cam = S.Camera()
    cfg = PerceptionConfig()
    frames = scene(16)
    rays = RayCache()
    steps = {k: np.empty(n) for k in STEPS + ("total",)}
    for i in range(warmup):
        process_frame(*frames[i % len(frames)], cam.intrinsics, cfg, cam.pose, rays)
    n_obj = []
    for i in range(n):
        res = process_frame(*frames[i % len(frames)], cam.intrinsics, cfg, cam.pose, rays)
        for k in steps:
            steps[k][i] = res.timings_ms[k]
        n_obj.append(len(res.objects))
    core = PerceptionCore(cfg)
    core.set_calibration({"transform": cam.pose, "rms_m": 0.0})
    fx, fy, cx, cy = cam.intrinsics
    service = np.empty(n)
    for i in range(n + warmup):
        r, a = frames[i % len(frames)]
        msg = {"tick": i, "t": i / 30, "range": r, "amplitude": a,
               "fx": fx, "fy": fy, "cx": cx, "cy": cy}
        t0 = time.perf_counter()
        core.process(msg)
        encode(core.message())
        if i >= warmup:
            service[i - warmup] = (time.perf_counter() - t0) * 1e3
    res = process_frame(*frames[0], cam.intrinsics, cfg, cam.pose, rays)
    table = {
        k: {"mean_ms": float(v.mean()), "p50_ms": float(np.median(v)),
            "p99_ms": float(np.percentile(v, 99))}
        for k, v in steps.items()
    }
    table["service_frame"] = {"mean_ms": float(service.mean()),
                              "p50_ms": float(np.median(service)),
                              "p99_ms": float(np.percentile(service, 99))}
    return {
        "bench": "perception",
        "frames": n,
        "image": [144, 176],
        "objects_per_frame": float(np.mean(n_obj)),
        "object_pixels": int(sum(o.n_points for o in res.objects)),
        "steps": table,
        "goal_ms": GOAL_MS,
        "meets_goal": table["total"]["p99_ms"] <= GOAL_MS,
        "machine": {"python": platform.python_version(), "cpu": platform.processor() or "?"},
    }


def describe(out: dict) -> list[str]:
    lines = [f"perception: {out['frames']} frames 176x144, {out['objects_per_frame']:.1f} "
             f"objects, {out['object_pixels']} object pixels",
             f"{'step':<15}{'mean ms':>10}{'p50 ms':>10}{'p99 ms':>10}"]
    for k, v in out["steps"].items():
        lines.append(f"{k:<15}{v['mean_ms']:>10.3f}{v['p50_ms']:>10.3f}{v['p99_ms']:>10.3f}")
    lines.append(f"goal <= {GOAL_MS} ms per frame (p99 total): "
                 f"{'met' if out['meets_goal'] else 'NOT met'}")
    return lines


def main(argv: list[str] | None = None) -> int:
    return bench_main("bench.perception", __doc__, argv,
                      lambda ap: ap.add_argument("--frames", type=int, default=300),
                      lambda a: run(a.frames), describe)


if __name__ == "__main__":
    raise SystemExit(main())
