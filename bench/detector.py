"""Handle-detector benchmark: classify every voxel of a 3,000-voxel object (the paper's and the
shape detector); KD-tree vs O(N^2).

The object is a synthetic mug-like shell (cylinder wall + bottom + C-shaped handle, the whole
surface, 1 cm grid) grown until it has the wanted voxel count. Timed: the whole classification
(distance histograms, similarity to p_H and p_B, score smoothing, handle regions), and the
distance-histogram step against a brute-force all-pairs version at N = 5,000.
Run: ``python -m bench.detector [--repeats R] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import numpy as np
from scipy.spatial.distance import cdist

from services.affordance import detector as det
from services.affordance import shape
from services.affordance import synthetic as sy
from services.affordance.config import AffordanceConfig

GOAL_MS = 30.0


def object_with(n: int, seed: int = 0) -> sy.SyntheticObject:
    """A mug-like full shell of exactly n voxels (the lowest n of a large enough one)."""
    rng = np.random.default_rng(seed)
    scale = 1.0
    while True:
        obj = sy.mug(rng, radius=0.055 * scale, height=0.13 * scale, view=None)
        if len(obj.voxels) >= n:
            keep = np.argsort(obj.voxels[:, 2], kind="stable")[:n]
            return sy.SyntheticObject(obj.voxels[keep], obj.handle[keep], obj.center,
                                      obj.handle_dir)
        scale *= 1.25


def brute_histograms(voxels: np.ndarray, delta_m: float, bins: int, block: int = 500
                     ) -> np.ndarray:
    """The same counts from every pairwise distance (blocks of rows bound the memory)."""
    v = np.asarray(voxels, dtype=np.float64)
    n = len(v)
    out = np.zeros((n, bins), dtype=np.int64)
    for start in range(0, n, block):  # rows in blocks; the work inside is all-pairs
        d = cdist(v[start:start + block], v)
        rows, cols = np.nonzero(d < delta_m)
        keep = cols != rows + start
        b = det.distance_bins(d[rows, cols][keep], delta_m, bins)
        r = rows[keep]
        w = bins + 1
        out[start:start + block] = np.bincount(
            r * w + b, minlength=len(d) * w).reshape(len(d), w)[:, :bins]
    return out


def timed(fn, repeats: int) -> tuple[float, float]:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3), float(np.percentile(times, 90) * 1e3)


def run(repeats: int = 20) -> dict:
    cfg = AffordanceConfig()
    rng = np.random.default_rng(1)
    train = []
    for yaw in (90, 150, 210):
        o = sy.mug(rng, yaw_deg=yaw)
        c = det.contacted_voxels(o.voxels, sy.finger_points(o, rng), cfg.touch_radius_m)
        m = np.zeros(len(o.voxels), dtype=bool)
        m[c] = True
        train.append(det.TrainingSample(o.voxels, m))
    results: dict = {"machine": platform.machine(), "python": platform.python_version(),
                     "delta_m": cfg.delta_m, "bins": cfg.bins, "rows": []}
    for smooth in (0.0, cfg.smooth_m):
        detector = det.train(train, cfg.delta_m, cfg.bins, smooth_m=smooth)
        obj = object_with(3000)

        def classify(d: det.HandleDetector = detector, o: sy.SyntheticObject = obj) -> None:
            handle, _ = d.classify(o.voxels)
            det.regions(o.voxels, handle, o.center, cfg.voxel_m, cfg.min_region_voxels)

        med, p90 = timed(classify, repeats)
        pairs = len(det.neighbour_pairs(obj.voxels, cfg.delta_m)[0])
        results["rows"].append({"what": f"classify 3,000 voxels (smooth_m={smooth:g})",
                                "n": 3000, "pairs": pairs, "median_ms": med, "p90_ms": p90,
                                "goal_ms": GOAL_MS, "met": p90 <= GOAL_MS})
    shape_det = shape.train_shape([shape.ShapeSample(t.voxels, t.contacted) for t in train],
                                  smooth_m=cfg.smooth_m)
    obj = object_with(3000)

    def classify_shape(o: sy.SyntheticObject = obj) -> None:
        handle, _ = shape_det.classify(o.voxels, center=o.center)
        det.regions(o.voxels, handle, o.center, cfg.voxel_m, cfg.min_region_voxels)

    med, p90 = timed(classify_shape, repeats)
    results["rows"].append({"what": "shape detector: classify 3,000 voxels (default)",
                            "n": 3000, "median_ms": med, "p90_ms": p90, "goal_ms": GOAL_MS,
                            "met": p90 <= GOAL_MS})
    big = object_with(5000)
    kd_med, _ = timed(lambda: det.distance_histograms(big.voxels, cfg.delta_m, cfg.bins),
                      repeats)
    bf_med, _ = timed(lambda: brute_histograms(big.voxels, cfg.delta_m, cfg.bins),
                      max(3, repeats // 5))
    same = bool(np.array_equal(det.distance_histograms(big.voxels, cfg.delta_m, cfg.bins),
                               brute_histograms(big.voxels, cfg.delta_m, cfg.bins)))
    results["rows"].append({"what": "distance histograms, KD-tree", "n": 5000,
                            "median_ms": kd_med})
    results["rows"].append({"what": "distance histograms, brute force O(N^2)", "n": 5000,
                            "median_ms": bf_med})
    results["speedup_5000"] = bf_med / kd_med
    results["brute_force_agrees"] = same
    return results


def table(res: dict) -> str:
    lines = [f"paper detector: delta {res['delta_m']} m, {res['bins']} bins",
             f"{'what':48s} {'N':>6s} {'median ms':>10s} {'p90 ms':>8s}  goal"]
    for r in res["rows"]:
        goal = (f"<= {r['goal_ms']:g} ms {'met' if r['met'] else 'MISSED'}"
                if "goal_ms" in r else "")
        p90 = f"{r['p90_ms']:8.2f}" if "p90_ms" in r else " " * 8
        lines.append(f"{r['what']:48s} {r['n']:6d} {r['median_ms']:10.2f} {p90}  {goal}")
    lines.append(f"KD-tree speed-up over brute force at N = 5,000: {res['speedup_5000']:.1f}x"
                 f" (identical counts: {res['brute_force_agrees']})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench.detector")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--json", action="store_true", help="only the JSON")
    args = ap.parse_args(argv)
    res = run(args.repeats)
    if not args.json:
        print(table(res))
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
