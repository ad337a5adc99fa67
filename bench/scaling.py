"""Scaling benchmark: how each cost grows with its size, and the exponent of the growth.

One figure per single-size benchmark is not enough to say what a bigger object, a longer
demonstration, a larger camera or a second stack will cost; this measures each at several
sizes and fits log(t) = a + b log(N) (bench/growth.py: b with its 95 % interval from the fit's
residuals, fitted to the per-size medians; and N against N log N where that is the law):

1. handle detectors (paper, with score smoothing, and shape): classify + handle regions of a
   synthetic mug shell of 1k-20k voxels (bench/detector.py's object and training);
2. imitation planner: plan time against sub-goals (1-8; 5 is Fig. 8) and objects (1-4), the
   effect model of bench/planner.py;
3. perception: the whole pipeline per frame on the same synthetic scene rendered at
   88x72 ... 704x576 (bench/perception.py's scene; the camera's field of view fixed);
4. stacks on one machine: 1-3 sim + force_control stacks (own namespace, router and port),
   lockstep ticks per second each, measured over the same windows; and a short sweep with
   1 and 2 local workers (wall-time ratio).

Run: ``python -m bench scaling [--record] [--quick] [--skip-stacks] [--skip-sweep]``;
``--record`` writes docs/results/scaling.json and the figure docs/figures/scaling.png.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench.growth import better_law, fit_power, law_rss

ROOT = Path(__file__).resolve().parents[1]
FIGURE = ROOT / "docs" / "figures" / "scaling.png"
COMMAND = "python -m bench scaling --record"

DETECTOR_SIZES = (1000, 2000, 5000, 10000, 20000)
SUBGOALS = tuple(range(1, 9))
OBJECTS = (1, 2, 3, 4)
FRAMES = ((88, 72), (176, 144), (352, 288), (704, 576))
STACKS = (1, 2, 3)
EXPONENT_GOAL = 1.2  # "near-linear": a linear or N log N cost fits with b below this
SWEEP_GOAL = 1.8
# moves of the held object after the lift: Fig. 8's three, then three of about the same size
# back towards the start (all feasible for the effect model; further out they are not)
MOVES = [(0.0, -0.03, 0.21), (0.0, 0.09, 0.13), (0.0, -0.21, 0.05), (0.0, 0.10, -0.10),
         (0.0, 0.08, 0.0), (0.0, -0.06, -0.08)]
EXTRA_OBJECTS = [("box", (0.60, 0.20)), ("cylinder", (0.60, -0.20)), ("lying", (0.45, 0.18))]


def _timed(fn: Callable[[int], Any], repeats: int) -> list[float]:
    """Wall seconds of fn(i) for i in range(repeats), after one untimed warm-up call."""
    fn(0)
    out = []
    for i in range(repeats):
        t0 = time.perf_counter()
        fn(i)
        out.append(time.perf_counter() - t0)
    return out


# --- 1. handle detectors -----------------------------------------------------------------


def detector_curves(sizes: Sequence[int], repeats: int) -> dict[str, list[dict[str, Any]]]:
    """ms per classification (+ regions) at each voxel count, for both detectors."""
    from bench.detector import object_with
    from services.affordance import detector as det
    from services.affordance import shape
    from services.affordance import synthetic as sy
    from services.affordance.config import AffordanceConfig

    cfg = AffordanceConfig()
    rng = np.random.default_rng(1)
    train = []
    for yaw in (90, 150, 210):  # as bench/detector.py trains
        o = sy.mug(rng, yaw_deg=yaw)
        c = det.contacted_voxels(o.voxels, sy.finger_points(o, rng), cfg.touch_radius_m)
        m = np.zeros(len(o.voxels), dtype=bool)
        m[c] = True
        train.append(det.TrainingSample(o.voxels, m))
    paper = det.train(train, cfg.delta_m, cfg.bins, smooth_m=cfg.smooth_m)
    shaped = shape.train_shape([shape.ShapeSample(t.voxels, t.contacted) for t in train],
                               smooth_m=cfg.smooth_m)
    out: dict[str, list[dict[str, Any]]] = {"paper": [], "shape": []}
    for n in sizes:
        obj = object_with(n)
        for name, d in (("paper", paper), ("shape", shaped)):
            def once(_i: int, d: Any = d, obj: Any = obj) -> None:
                handle, _ = d.classify(obj.voxels, center=obj.center)
                det.regions(obj.voxels, handle, obj.center, cfg.voxel_m, cfg.min_region_voxels)

            ts = _timed(once, repeats)
            out[name].append({"n": int(n), "ms": [t * 1e3 for t in ts]})
    return out


# --- 2. imitation planner -----------------------------------------------------------------


def subgoals(s0: np.ndarray, k: int) -> list[np.ndarray]:
    """k sub-goals on object 0: held moves, then put down and release (k = 5 is Fig. 8)."""
    from services.contracts.state import POS, goal_state

    p = s0[0, POS].copy()
    held = k if k <= 2 else k - 2
    pts = [p + np.sum(MOVES[: i + 1], axis=0) for i in range(held)]
    goals = [goal_state(s0, 0, q, True) for q in pts]
    if k > 2:
        down = np.r_[pts[-1][:2], p[2]]
        goals += [goal_state(s0, 0, down, True), goal_state(s0, 0, down, False)]
    return goals


def planner_curves(repeats: int, ks: Sequence[int] = SUBGOALS,
                   objects: Sequence[int] = OBJECTS) -> dict[str, list[dict[str, Any]]]:
    """Plan seconds against sub-goals (one object) and against objects (5 sub-goals)."""
    from services.imitation import synthetic as sy
    from services.imitation.planner import PlannerParams, plan
    from services.models.effects import EffectModel

    model = EffectModel().fit(*sy.samples(40, seed=1))  # as bench/planner.py
    s1 = sy.features("sphere")[None, :]
    out: dict[str, list[dict[str, Any]]] = {"subgoals": [], "objects": []}
    for k in ks:
        goals = subgoals(s1, k)
        last: dict[str, Any] = {}

        def once(i: int, goals: list = goals, last: dict = last) -> None:
            last.update(plan(model, s1, goals, "imitation", params=PlannerParams(seed=i)))

        ts = _timed(once, repeats)
        out["subgoals"].append({"n": int(k), "ms": [t * 1e3 for t in ts],
                                "feasible": bool(last["feasible"]), "steps": len(last["plan"])})
    for m in objects:
        s = np.vstack([s1] + [sy.features(kind, xy)[None, :]
                              for kind, xy in EXTRA_OBJECTS[: m - 1]])
        goals = subgoals(s, 5)
        last = {}

        def once_m(i: int, s: np.ndarray = s, goals: list = goals, last: dict = last) -> None:
            last.update(plan(model, s, goals, "imitation", params=PlannerParams(seed=i)))

        ts = _timed(once_m, repeats)
        out["objects"].append({"n": int(m), "ms": [t * 1e3 for t in ts],
                               "feasible": bool(last["feasible"]), "steps": len(last["plan"])})
    return out


# --- 3. perception ------------------------------------------------------------------------


def perception_curve(sizes: Sequence[tuple[int, int]], repeats: int, frames: int = 10
                     ) -> list[dict[str, Any]]:
    """ms per frame (mean over `frames` frames, per repetition) of the whole pipeline."""
    from services.perception import synthetic as S
    from services.perception.config import PerceptionConfig
    from services.perception.pipeline import RayCache, process_frame

    out = []
    for w, h in sizes:
        # the same segmentation at every size: the region of interest is the whole frame
        # (its default is the 176x144 frame's) and the pixel-count thresholds scale with area
        area = w * h / (176 * 144)
        base = PerceptionConfig()
        cfg = PerceptionConfig(roi_row_max=h, roi_col_max=w,
                               min_component_px=max(1, round(base.min_component_px * area)),
                               min_object_points=max(1, round(base.min_object_points * area)))
        cam = S.Camera(width=w, height=h)
        shapes = [S.Cylinder(0.55, 0.0, 0.05, 0.0, 0.11, 25000),
                  S.Box((0.65, 0.12, 0.0), (0.75, 0.22, 0.08), 18000)]
        imgs = [S.render(cam, shapes, table=S.table_box(), noise_m=0.01, seed=i, falloff=True,
                         amplitude_ref=8000.0) for i in range(4)]
        rays = RayCache()
        n_obj: list[int] = []

        def block(_i: int, cam: Any = cam, imgs: list = imgs, rays: Any = rays,
                  n_obj: list = n_obj, cfg: PerceptionConfig = cfg) -> None:
            for j in range(frames):
                res = process_frame(*imgs[j % len(imgs)], cam.intrinsics, cfg, cam.pose, rays)
                n_obj.append(len(res.objects))

        ts = _timed(block, repeats)
        out.append({"n": int(w * h), "size": f"{w}x{h}", "ms": [t * 1e3 / frames for t in ts],
                    "objects_per_frame": float(np.mean(n_obj))})
    return out


# --- 4. stacks and sweep workers ----------------------------------------------------------


def stack_curve(counts: Sequence[int], seconds: float, windows: int) -> list[dict[str, Any]]:
    """Lockstep ticks/s of each of k sim + force_control stacks running side by side.

    Every stack has its own namespace, router port and data dir, the camera off and
    admittance on (as bench/control_loop.py); all are measured over the same windows.
    """
    from bench.stackrun import environ, free_port
    from deploy.compose import Stack
    from services.common.bus import Bus

    out = []
    with environ({"SCAFFOLD_SIM_CAMERA_RATE_HZ": "0"}):
        for k in counts:
            with contextlib.ExitStack() as es:
                buses = []
                for _ in range(k):
                    d = es.enter_context(tempfile.TemporaryDirectory(prefix="scaling-"))
                    st = es.enter_context(Stack(f"scale{uuid.uuid4().hex[:6]}",
                                                f"tcp/127.0.0.1:{free_port()}", d,
                                                services=["sim", "force_control"]))
                    buses.append(es.enter_context(Bus(st.bus_cfg)))
                for bus in buses:
                    bus.request("force_control", "admittance", {"enabled": True}, timeout=10)
                time.sleep(1.0)  # warm up
                per: list[list[float]] = [[] for _ in buses]
                for _w in range(windows):
                    s0 = [(bus.request("sim", "state", timeout=10)["tick"], time.perf_counter())
                          for bus in buses]
                    time.sleep(seconds)
                    for i, bus in enumerate(buses):
                        tick = bus.request("sim", "state", timeout=10)["tick"]
                        per[i].append((tick - s0[i][0]) / (time.perf_counter() - s0[i][1]))
            agg = [float(sum(p[w] for p in per)) for w in range(windows)]
            out.append({"n": int(k), "aggregate_ticks_s": agg,
                        "per_stack_ticks_s": [float(np.mean([p[w] for p in per]))
                                              for w in range(windows)],
                        "each_stack_mean": [float(np.mean(p)) for p in per]})
    return out


def sweep_wall(workers: int, stage: str, seeds: str, flags: Sequence[str], timeout_s: float
               ) -> dict[str, Any]:
    """Wall seconds of ``scaffold sweep STAGE --seeds S --workers W`` (in its own group)."""
    with tempfile.TemporaryDirectory(prefix="scaling-sweep-") as tmp:
        out = Path(tmp) / "sweep"
        argv = [sys.executable, "-m", "orchestrator.cli", "sweep", stage, "--seeds", seeds,
                "--workers", str(workers), "--out", str(out), "--json"]
        for f in flags:
            argv += ["--set", f]
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH",
                                                                                 ""))
        t0 = time.monotonic()
        proc = subprocess.Popen(argv, cwd=tmp, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                                start_new_session=True)
        try:
            _stdout, stderr = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)  # its own group: the sweep and its stacks
            proc.communicate()
            raise RuntimeError(f"sweep with {workers} worker(s) ran past {timeout_s:g} s"
                               ) from None
        wall = time.monotonic() - t0
        summary = json.loads((out / "summary.json").read_text()) \
            if (out / "summary.json").exists() else {}
    trials = summary.get("trials", [])
    ok = sum(1 for t in trials if t.get("status") == "done")
    return {"workers": workers, "wall_s": wall, "rc": proc.returncode, "trials": len(trials),
            "ok": ok, "trial_wall_s": [t.get("wall_s") for t in trials],
            "summary_wall_s": (summary.get("provenance") or {}).get("wall_s"),
            "stderr_tail": stderr.decode(errors="replace")[-400:] if proc.returncode else ""}


# --- fits, figures, result document -------------------------------------------------------


def _fit(points: Sequence[dict[str, Any]], key: str = "ms", nlogn: bool = False
         ) -> dict[str, Any]:
    sizes = [p["n"] for p in points]
    med = [float(np.median(p[key])) for p in points]
    f = fit_power(sizes, med)
    def num(x: float) -> float | None:  # JSON has no NaN
        return x if np.isfinite(x) else None

    out: dict[str, Any] = {"a": f.a, "b": f.b, "b_lo": num(f.b_lo), "b_hi": num(f.b_hi),
                           "rss": f.rss, "n": f.n, "text": f.text()}
    if nlogn:
        out["law_rss"] = law_rss(sizes, med)
        out["better_law"] = better_law(sizes, med)
    return out


def analyse(res: dict[str, Any]) -> dict[str, Any]:
    """Each curve's fitted growth law (medians per size)."""
    fits: dict[str, Any] = {}
    for name, pts in res.get("detector", {}).items():
        fits[f"detector_{name}"] = _fit(pts, nlogn=True)
    for name, pts in res.get("planner", {}).items():
        fits[f"planner_{name}"] = _fit(pts)
    if res.get("perception"):
        fits["perception"] = _fit(res["perception"])
    if res.get("stacks") and len(res["stacks"]) >= 2:
        fits["stacks_aggregate"] = _fit(res["stacks"], key="aggregate_ticks_s")
    sw = res.get("sweep")
    if sw and sw[0]["wall_s"] and len(sw) == 2:
        fits["sweep_ratio"] = sw[0]["wall_s"] / sw[1]["wall_s"]
    return fits


def _panels(res: dict[str, Any]) -> list[tuple[str, str, str, list[tuple[str, list, str, str]]]]:
    """(title, x label, y label, [(label, points, field, fit key), ...]) per log-log panel."""
    det = [(n, p, "ms", f"detector_{n}") for n, p in res.get("detector", {}).items()]
    pl = res.get("planner", {})
    out = [("handle detector: classify + regions", "voxels", "ms", det),
           ("planner: 1 object", "sub-goals", "ms",
            [("plan", pl["subgoals"], "ms", "planner_subgoals")] if pl.get("subgoals") else []),
           ("planner: 5 sub-goals", "objects", "ms",
            [("plan", pl["objects"], "ms", "planner_objects")] if pl.get("objects") else []),
           ("perception pipeline per frame", "frame size (pixels, log)", "ms",
            [("pipeline", res["perception"], "ms", "perception")] if res.get("perception")
            else [])]
    st = res.get("stacks") or []
    out.append(("stacks side by side (strict lockstep)", "stacks", "ticks/s",
                [("aggregate", st, "aggregate_ticks_s", "stacks_aggregate"),
                 ("per stack", st, "per_stack_ticks_s", "")] if st else []))
    return out


def plot(res: dict[str, Any], fits: dict[str, Any], path: Path) -> Path:
    """A log-log panel per curve with its fitted line and exponent, and the sweep's bars."""
    import matplotlib

    matplotlib.use("Agg")  # headless, as the reports' figures
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    fig, axes = plt.subplots(2, 3, figsize=(14, 8))
    for ax, (title, xlabel, ylabel, series) in zip(axes.flat, _panels(res), strict=False):
        for label, pts, field, fit_key in series:
            x = np.array([p["n"] for p in pts], dtype=float)
            vals = [np.asarray(p[field], dtype=float) for p in pts]
            med = np.array([np.median(v) for v in vals])
            err = [med - np.array([v.min() for v in vals]),
                   np.array([v.max() for v in vals]) - med]
            f = fits.get(fit_key)
            lab = label + (f": {f['text'].split(' (')[0]}" if f else "")
            line = ax.errorbar(x, med, yerr=err, fmt="o", capsize=3, label=lab)
            if f:
                xs = np.geomspace(x.min(), x.max(), 50)
                ax.plot(xs, np.exp(f["a"]) * xs ** f["b"], "-", color=line[0].get_color(),
                        alpha=0.6)
        ax.set_xscale("log")
        ax.set_yscale("log")
        plain = FuncFormatter(lambda v, _pos: f"{v:g}")
        ax.yaxis.set_major_formatter(plain)  # plain numbers on the minor ticks too
        ax.yaxis.set_minor_formatter(plain)
        ax.tick_params(which="minor", labelsize=7)
        if series:  # the measured sizes as the x ticks
            pts = series[0][1]
            ax.set_xticks([p["n"] for p in pts], [p.get("size", f"{p['n']:g}") for p in pts],
                          fontsize=8)
            ax.set_xticks([], minor=True)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
        if series:
            ax.legend(fontsize=8)
    ax = axes.flat[5]
    sw = res.get("sweep") or []
    if sw:
        ax.bar([f"{s['workers']} worker{'s' if s['workers'] > 1 else ''}" for s in sw],
               [s["wall_s"] for s in sw], color=["tab:blue", "tab:orange"][: len(sw)])
        ratio = fits.get("sweep_ratio")
        ax.set_title(f"sweep {res.get('sweep_spec', '')}: "
                     + (f"{ratio:.2f}x (goal >= {SWEEP_GOAL:g}x)" if ratio else ""), fontsize=9)
        ax.set_ylabel("wall s")
    else:
        ax.set_axis_off()
    fig.suptitle("How cost grows (medians; bars: min-max over repetitions; lines: fitted "
                 "power laws, b with its 95 % interval)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _mean(values: Sequence[float | None]) -> float:
    xs = [float(v) for v in values if v is not None]
    return float(np.mean(xs)) if xs else float("nan")


def _continuous(name: str, values: Sequence[float], unit: str, note: str | None = None
                ) -> dict[str, Any]:
    fig: dict[str, Any] = {"name": name, "kind": "continuous", "unit": unit,
                           "per_seed": [{"seed": i, "value": round(float(v), 4)}
                                        for i, v in enumerate(values)]}
    if note:
        fig["note"] = note
    return fig


def _fit_figure(name: str, f: dict[str, Any], expected: str) -> dict[str, Any]:
    text = f["text"]
    if "better_law" in f:
        rss = f["law_rss"]
        text += (f"; of t = cN and t = cN log N, {f['better_law']} fits better (log-space "
                 f"residual sums {rss['N']:.3g} and {rss['N log N']:.3g})")
    return {"name": name, "kind": "text", "text": text,
            "goal": f"b <= {EXPONENT_GOAL:g} ({expected})", "met": bool(f["b"] <= EXPONENT_GOAL)}


def document(res: dict[str, Any], fits: dict[str, Any], figure: Path) -> dict[str, Any]:
    """The result group (bench/results.py's schema)."""
    figs: list[dict[str, Any]] = []
    det_expected = "N log N expected: KD-tree neighbour pairs within a fixed radius"
    for name, pts in res.get("detector", {}).items():
        for p in pts:
            figs.append(_continuous(f"{name} detector: classify {p['n']:,} voxels", p["ms"],
                                    "ms"))
        figs.append(_fit_figure(f"{name} detector: exponent of classify time in voxels",
                                fits[f"detector_{name}"], det_expected))
    pl = res.get("planner", {})
    for key, label, expected in (
            ("subgoals", "{n} sub-goals, 1 object", "linear expected: one search a sub-goal"),
            ("objects", "5 sub-goals, {n} object(s)",
             "linear expected: every behaviour on every object")):
        for p in pl.get(key, []):
            figs.append(_continuous(f"planner: {label.format(n=p['n'])}", p["ms"], "ms",
                                    f"{p['steps']} steps" + ("" if p["feasible"]
                                                             else ", plan infeasible")))
        if pl.get(key):
            figs.append(_fit_figure(f"planner: exponent of plan time in "
                                    f"{'sub-goals' if key == 'subgoals' else 'objects'}",
                                    fits[f"planner_{key}"], expected))
    for p in res.get("perception", []):
        figs.append(_continuous(f"perception: per frame at {p['size']}", p["ms"], "ms",
                                f"{p['objects_per_frame']:.1f} objects a frame"))
    if res.get("perception"):
        figs.append(_fit_figure("perception: exponent of frame time in pixels",
                                fits["perception"], "linear expected in pixels"))
    for p in res.get("stacks", []):
        figs.append(_continuous(f"{p['n']} stack(s): aggregate lockstep ticks/s",
                                p["aggregate_ticks_s"], "ticks/s"))
        figs.append(_continuous(f"{p['n']} stack(s): ticks/s per stack",
                                p["per_stack_ticks_s"], "ticks/s"))
    if "stacks_aggregate" in fits:
        f = fits["stacks_aggregate"]
        figs.append({"name": "stacks: exponent of aggregate throughput in stacks",
                     "kind": "text", "text": f["text"] + " (1 = each stack as fast as alone)"})
    sw = res.get("sweep")
    if sw:
        for s in sw:
            figs.append({"name": f"sweep {res['sweep_spec']}: {s['workers']} local worker(s)",
                         "kind": "text",
                         "text": f"{s['wall_s']:.0f} s wall, {s['ok']}/{s['trials']} trials ok, "
                                 f"a trial {_mean(s['trial_wall_s']):.0f} s"})
        if "sweep_ratio" in fits:
            r = fits["sweep_ratio"]
            figs.append({"name": "sweep: 1-worker wall time / 2-worker wall time",
                         "kind": "text", "text": f"{r:.2f}x", "goal": f">= {SWEEP_GOAL:g}x",
                         "met": bool(r >= SWEEP_GOAL)})
    load = res.get("loadavg", {})
    notes = (f"Command: {COMMAND}. Figure: {figure.relative_to(ROOT)}. Each size's figure is "
             f"over its repetitions (detector, planner: one call each; perception: the mean of "
             f"{res.get('perception_frames', 10)} frames each; stacks: one window of "
             f"{res.get('stack_seconds', 0):g} s each); an exponent is the least-squares slope "
             f"of log(median) on log(size) with the 95 % Student-t interval from the fit's "
             f"residuals (bench/growth.py). Perception: the same synthetic scene (a cylinder and "
             f"a box on the black table, 1 cm noise) rendered at each size with the camera's "
             f"field of view fixed. Stacks: sim + force_control + router each, camera off, "
             f"admittance on, strict lockstep. Load average (1 min) at the start "
             f"{load.get('start', '?')}, at the end {load.get('end', '?')}, on "
             f"{os.cpu_count()} cores" + (
                 f"; {' and '.join(res['kept']['curves'])} from an earlier run of the same "
                 f"code for those curves (--keep; load average then "
                 f"{res['kept']['loadavg']})" if res.get("kept") else "") + "."
             + (f" {res['note']}" if res.get("note") else ""))
    return {"id": "scaling", "section": "performance",
            "title": "Scaling",
            "command": COMMAND, "seeds": [], "figures": figs, "notes": notes}


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Every curve the options ask for, their fits, and (with --record) the stored result."""
    quick = args.quick
    res: dict[str, Any] = {"bench": "scaling", "loadavg": {"start": round(os.getloadavg()[0], 2)},
                           "perception_frames": 2 if quick else args.frames,
                           "stack_seconds": args.stack_seconds, "note": args.note}
    reps = 2 if quick else args.repeats
    res["detector"] = detector_curves((300, 600, 1000) if quick else DETECTOR_SIZES, reps)
    res["planner"] = planner_curves(reps, (1, 2, 5) if quick else SUBGOALS,
                                    (1, 2) if quick else OBJECTS)
    res["perception"] = perception_curve(FRAMES[:2] if quick else FRAMES, reps,
                                         res["perception_frames"])
    if not args.skip_stacks:
        res["stacks"] = stack_curve((1, 2) if quick else STACKS, args.stack_seconds,
                                    2 if quick else args.windows)
    if not args.skip_sweep:
        flags = [f for f in args.sweep_set.split(",") if f]
        res["sweep_spec"] = f"{args.sweep_stage} --seeds {args.sweep_seeds}"
        res["sweep"] = [sweep_wall(w, args.sweep_stage, args.sweep_seeds, flags,
                                   args.sweep_timeout) for w in (1, 2)]
    res["loadavg"]["end"] = round(os.getloadavg()[0], 2)
    if args.keep:  # skipped curves from an earlier run's JSON (its last line)
        earlier = json.loads(Path(args.keep).read_text().strip().splitlines()[-1])
        kept = [k for k, skipped in (("stacks", args.skip_stacks), ("sweep", args.skip_sweep))
                if skipped and earlier.get(k)]
        for k in kept:
            res[k] = earlier[k]
        if "sweep" in kept:
            res["sweep_spec"] = earlier["sweep_spec"]
        if "stacks" in kept:
            res["stack_seconds"] = earlier["stack_seconds"]
        res["kept"] = {"curves": kept, "loadavg": earlier.get("loadavg")}
    res["fits"] = analyse(res)
    if args.record:
        from bench.record import write

        plot(res, res["fits"], FIGURE)
        res["figure"] = str(FIGURE.relative_to(ROOT))
        res["recorded"] = str(write(document(res, res["fits"], FIGURE)))
    elif args.fig:
        res["figure"] = str(plot(res, res["fits"], Path(args.fig)))
    return res


def describe(res: dict[str, Any]) -> list[str]:
    """Each figure beside its goal."""
    fits = res["fits"]
    lines = [f"{'curve':<40}{'size':>10}{'median':>11}  unit"]
    for name, pts in res.get("detector", {}).items():
        lines += [f"{name + ' detector':<40}{p['n']:>10}{np.median(p['ms']):>11.2f}  ms"
                  for p in pts]
    for name, pts in res.get("planner", {}).items():
        lines += [f"{'planner, ' + name:<40}{p['n']:>10}{np.median(p['ms']):>11.2f}  ms"
                  f"  ({p['steps']} steps{'' if p['feasible'] else ', infeasible'})"
                  for p in pts]
    lines += [f"{'perception per frame':<40}{p['size']:>10}{np.median(p['ms']):>11.2f}  ms"
              f"  ({p['objects_per_frame']:.1f} objects)" for p in res.get("perception", [])]
    for p in res.get("stacks", []):
        lines.append(f"{'stacks: aggregate / per stack':<40}{p['n']:>10}"
                     f"{np.median(p['aggregate_ticks_s']):>11.0f}  ticks/s "
                     f"(per stack {np.median(p['per_stack_ticks_s']):.0f})")
    for s in res.get("sweep", []):
        lines.append(f"{'sweep ' + res['sweep_spec']:<40}{s['workers']:>9}w"
                     f"{s['wall_s']:>11.1f}  s ({s['ok']}/{s['trials']} ok)")
    lines.append("")
    lines.append(f"{'fit':<20}{'exponent b [95 %]':<84}goal")
    for key, f in fits.items():
        if key == "sweep_ratio":
            lines.append(f"{'sweep 1 / 2 workers':<20}{f'{f:.2f}x':<84}>= {SWEEP_GOAL:g}x "
                         f"{'met' if f >= SWEEP_GOAL else 'MISSED'}")
            continue
        extra = (f"; of cN and cN log N: {f['better_law']} (log residuals "
                 f"{f['law_rss']['N']:.3g} / {f['law_rss']['N log N']:.3g})"
                 if "better_law" in f else "")
        goal = ("-" if key.startswith("stacks") else
                f"<= {EXPONENT_GOAL:g} {'met' if f['b'] <= EXPONENT_GOAL else 'MISSED'}")
        lines.append(f"{key:<20}{f['text'] + extra:<84}{goal}")
    if res.get("figure"):
        lines.append(f"figure: {res['figure']}")
    return lines


def main(argv: list[str] | None = None) -> int:
    from bench.cli import bench_main

    def options(ap: argparse.ArgumentParser) -> None:
        ap.add_argument("--repeats", type=int, default=5)
        ap.add_argument("--frames", type=int, default=10, help="perception frames a repeat")
        ap.add_argument("--stack-seconds", type=float, default=4.0)
        ap.add_argument("--windows", type=int, default=3, help="stack measurement windows")
        ap.add_argument("--skip-stacks", action="store_true")
        ap.add_argument("--skip-sweep", action="store_true")
        ap.add_argument("--sweep-stage", default="calibrate")
        ap.add_argument("--sweep-seeds", default="100-103")
        ap.add_argument("--sweep-set", default="wrench-poses=12,camera-grid=coarse",
                        help="comma-separated --set KEY=V for the sweep")
        ap.add_argument("--sweep-timeout", type=float, default=1800.0)
        ap.add_argument("--quick", action="store_true", help="tiny sizes, to try it")
        ap.add_argument("--record", action="store_true",
                        help="write docs/results/scaling.json and docs/figures/scaling.png")
        ap.add_argument("--fig", help="write the figure here (without --record)")
        ap.add_argument("--note", help="a sentence for the stored notes (e.g. the machine's "
                                       "other load)")
        ap.add_argument("--keep", metavar="JSON",
                        help="an earlier run's output: the curves skipped here come from it")

    return bench_main("bench.scaling", __doc__, argv, options, run, describe)


if __name__ == "__main__":
    raise SystemExit(main())
