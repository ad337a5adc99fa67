"""The imitation half's report: Fig. 8 paths, Table I, pause plots, motionese vs continuous.

Everything goes under one ``runs/<timestamp>/`` (PNG figures, report.md, report.json).
Demonstration paths are the tutor's ground truth (the waypoints it reached) beside what the
robot perceived (its sub-goals); the imitation path is the object's ground truth after each
executed step. The robot never saw the ground truth; the report is evaluation.
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.report import jsonable, new_run_dir

LABELS = {0: "grasp", 1: "push", 2: "release"}
BIG_CM = 5.0  # Table I explains only the parameters with large effects


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def explain(step: Mapping[str, Any]) -> str:
    """Table I's last column, from the parameters (lateral +left, vertical +up, frontal
    +away from the robot) and whether the object ended in view."""
    lat, vert, front = (float(x) for x in step["params_cm"])
    b = step["behavior"]
    moves = []
    if vert >= BIG_CM:
        moves.append(f"up {vert:.0f} cm")
    elif vert <= -BIG_CM:
        moves.append(f"down {-vert:.0f} cm")
    if lat >= BIG_CM:
        moves.append(f"{lat:.0f} cm to the left")
    elif lat <= -BIG_CM:
        moves.append(f"{-lat:.0f} cm to the right")
    if front >= BIG_CM:
        moves.append(f"{front:.0f} cm away")
    elif front <= -BIG_CM:
        moves.append(f"{-front:.0f} cm closer")
    where = " and ".join(moves)
    gone = not (step.get("achieved") or {}).get("visible", True)
    if b == "grasp":
        first = not (step.get("act") or {}).get("in_hand_before", False)
        text = ("Grasped the object" + (f" and moved it {where}" if where else "")) if first \
            else (f"Moved it {where}" if where else "Held it")
    elif b == "release":
        text = "Released the object" + (f" ({where})" if where else "")
    else:
        text = "Pushed the object" + (f" {where}" if where else "")
    return text + ("; it left the view." if gone else ".")


def plan_table(steps: Sequence[Mapping[str, Any]]) -> list[str]:
    """Markdown rows in Table I's columns."""
    lines = ["| Step | Beh. Id | Beh. Label | Beh. Param. | Explanation |",
             "| --- | --- | --- | --- | --- |"]
    for k, s in enumerate(steps):
        p = ", ".join(f"{x:+.0f}" for x in s["params_cm"])
        lines.append(f"| {k + 1} | {s['id']} | {s['behavior']} | ({p}) | {explain(s)} |")
    return lines


def fig_paths(tutor: Mapping[str, Any] | None, subgoals: Sequence[Mapping[str, Any]],
              start: np.ndarray | None, achieved: Sequence[Mapping[str, Any]],
              path: Path, title: str = "") -> Path:
    """Fig. 8: the demonstration (tutor's ground truth, perceived sub-goals) against the
    imitation (ground truth after each step), front view (lateral-vertical) and top view."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6))
    demo = [np.asarray(w["position"], dtype=np.float64) for w in (tutor or {}).get(
        "waypoints", [])]
    demo_vis = [bool(w.get("visible", True)) for w in (tutor or {}).get("waypoints", [])]
    imi = [np.asarray(a["position"], dtype=np.float64) for a in achieved]
    imi_vis = [bool(a["visible"]) for a in achieved]
    if start is not None:
        demo, demo_vis = [np.asarray(start, np.float64), *demo], [True, *demo_vis]
        imi, imi_vis = [np.asarray(start, np.float64), *imi], [True, *imi_vis]
    sg = np.array([np.asarray(s["position"], np.float64) for s in subgoals]).reshape(-1, 3)
    for ax, (i, j, xl, yl) in zip(axes, ((1, 2, "lateral y (m, + left)", "vertical z (m)"),
                                         (1, 0, "lateral y (m, + left)", "frontal x (m)")),
                                  strict=True):
        for pts, vis, style, lab in ((demo, demo_vis, "tab:blue", "demonstration (tutor)"),
                                     (imi, imi_vis, "tab:red", "imitation (robot)")):
            if not pts:
                continue
            a = np.array(pts)
            ax.plot(a[:, i], a[:, j], "-", color=style, alpha=0.8, label=lab)
            for k in range(len(a) - 1):
                ax.annotate("", xy=(a[k + 1, i], a[k + 1, j]), xytext=(a[k, i], a[k, j]),
                            arrowprops={"arrowstyle": "->", "color": style})
            v = np.array(vis)
            ax.scatter(a[v, i], a[v, j], color=style, s=18)
            if (~v).any():
                ax.scatter(a[~v, i], a[~v, j], color=style, marker="x", s=60,
                           label=f"{lab.split()[0]}: out of view")
        if len(sg):
            ax.scatter(sg[:, i], sg[:, j], facecolors="none", edgecolors="k", s=80,
                       label="sub-goals (perceived)")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.invert_xaxis()  # seen from behind the robot: its left (+y) on the left of the page
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    fig.suptitle(title or "Demonstration against imitation (paper Fig. 8)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def speed_of(t: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Speed from a track (central differences; NaN where the object was out of view)."""
    if len(t) < 2:
        return np.zeros(len(t))
    return np.linalg.norm(np.gradient(pos, t, axis=0), axis=1)


def fig_pauses(runs: Sequence[Mapping[str, Any]], path: Path) -> Path:
    """Speed against time with detected (above) and true (below) pauses, one row per demo.

    Each run: {name, t, speed, detected:[{t0,t1,kind}], true:[...], threshold?}."""
    plt = _plt()
    n = max(len(runs), 1)
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.2 * n), squeeze=False)
    colours = {"initial": "tab:green", "subgoal": "tab:orange", "final": "tab:purple"}
    for ax, r in zip(axes[:, 0], runs, strict=False):
        t = np.asarray(r.get("t", []), dtype=np.float64)
        sp = np.asarray(r.get("speed", []), dtype=np.float64)
        if len(t):
            ax.plot(t, sp, "k-", lw=0.8, label="speed (perceived, m/s)")
        top = float(np.nanmax(sp)) if len(sp) and np.isfinite(sp).any() else 0.3
        for p in r.get("detected", []):
            ax.axvspan(float(p["t0"]), float(p["t1"]), ymin=0.55, ymax=1.0, alpha=0.35,
                       color=colours.get(str(p.get("kind")), "tab:gray"))
        for p in r.get("true", []):
            ax.axvspan(float(p["t0"]), float(p["t1"]), ymin=0.0, ymax=0.45, alpha=0.35,
                       color=colours.get(str(p.get("kind")), "tab:gray"), hatch="//")
        if r.get("threshold") is not None:
            ax.axhline(float(r["threshold"]), color="tab:red", lw=0.7, ls="--")
        ax.set_ylim(0, max(top * 1.1, 0.05))
        ax.set_ylabel("m/s")
        ax.set_title(f"{r.get('name', '')}: detected pauses (top band) vs true (bottom, "
                     f"hatched); F1 {r.get('f1', float('nan')):.2f}", fontsize=8)
    axes[-1, 0].set_xlabel("sim time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def fig_comparison(rows: Sequence[Mapping[str, Any]], path: Path) -> Path:
    """Motionese against continuous: success per demo seed and the rates."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.2))
    seeds = sorted({int(r["seed"]) for r in rows})
    for off, pauses, colour in ((-0.2, True, "tab:green"), (0.2, False, "tab:gray")):
        ys = [next((float(bool(r["success"])) for r in rows if int(r["seed"]) == s
                    and bool(r["pauses"]) == pauses and r.get("success") is not None), np.nan)
              for s in seeds]
        done = [y for y in ys if np.isfinite(y)]
        rate = float(np.mean(done)) if done else float("nan")
        ax.bar(np.arange(len(seeds)) + off, ys, width=0.4, color=colour,
               label=f"{'with pauses' if pauses else 'continuous'}: {rate:.0%}")
    ax.set_xticks(np.arange(len(seeds)), [str(s) for s in seeds])
    ax.set_xlabel("random demonstration (seed)")
    ax.set_ylabel("imitation success")
    ax.set_ylim(0, 1.2)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# --- documents ------------------------------------------------------------------------------------


def write(run_dir: Path, tree: str, status: str, results: Mapping[str, Any],
          figures: Sequence[Path], lines: Sequence[str], command: str = "") -> Path:
    doc = {"tree": tree, "status": status, "command": command, "results": jsonable(results),
           "figures": [p.name for p in figures],
           "written": _dt.datetime.now().isoformat(timespec="seconds")}
    (run_dir / "report.json").write_text(json.dumps(doc, indent=2) + "\n")
    md = [f"# scaffold run: {tree} ({status})", "", f"`{command}`" if command else "", "",
          *lines, ""]
    for p in figures:
        md += [f"![{p.stem}]({p.name})", ""]
    (run_dir / "report.md").write_text("\n".join(md))
    return run_dir / "report.md"


def imitation_lines(result: Mapping[str, Any], evaluation: Mapping[str, Any],
                    steps: Sequence[Mapping[str, Any]], observed: Mapping[str, Any],
                    pause_eval: Mapping[str, Any] | None, log: Sequence[str]) -> list[str]:
    subgoals = result["subgoals"]
    out = ["## Demonstration", "",
           f"- sub-goals found: {len(subgoals)} ({sum(s['visible'] for s in subgoals)} "
           "visible)",
           f"- frames recorded: {observed.get('n_frames')} at "
           f"{float(observed.get('rate_hz') or 0):.1f} Hz over "
           f"{float(observed.get('duration_s') or 0):.1f} s"]
    if observed.get("fallback"):
        out.append(f"- no pause found: fallback {observed['fallback']}")
    if pause_eval:
        out.append(f"- pause detection against the tutor's true pauses: F1 "
                   f"{pause_eval['f1']:.2f} (P {pause_eval['precision']:.2f}, R "
                   f"{pause_eval['recall']:.2f}; {pause_eval['rule']})")
    out += ["", "| sub-goal | perceived position (m) | visible | reference (ground truth) | "
            "error (cm) |", "| --- | --- | --- | --- | --- |"]
    errs = iter(result["errors_cm"])
    for k, (s, ref) in enumerate(zip(subgoals, evaluation.get("references", []),
                                     strict=False)):
        e = next(errs, None) if s["visible"] else None
        p = ", ".join(f"{x:.3f}" for x in np.asarray(s["position"]).ravel())
        r = ", ".join(f"{x:.3f}" for x in np.asarray(ref["position"]).ravel())
        out.append(f"| {k + 1} | [{p}] | {s['visible']} | [{r}] ({ref['source']}) | "
                   f"{'-' if e is None else f'{e:.1f}'} |")
    out += ["", f"## Plan as executed (mode {result['mode']}; used "
            f"{evaluation.get('used')}) — Table I's columns", "", *plan_table(steps), "",
            f"- success: **{result['success']}** (every visible sub-goal within 3 cm, in "
            "order, and the goal state at the end)"]
    if log:
        out += ["", "## What happened", "", *[f"- {m}" for m in log]]
    return out


def imitation_report(runs_dir: str | Path, tree: str, status: str, values: Mapping[str, Any],
                     command: str = "", run_dir: Path | None = None) -> Path:
    """One imitation run: Fig. 8 paths, the pause plot, Table I (into ``run_dir`` if one is
    reserved for the run already, e.g. holding its recording)."""
    run_dir = run_dir if run_dir is not None else new_run_dir(runs_dir, tree)
    result, ev = values["result"], values["evaluation"]
    steps, observed = values["steps"], values["observed"]
    tutor = values.get("tutor")
    start = values.get("start_gt")
    figs = [fig_paths(tutor, result["subgoals"], start, result["achieved"],
                      run_dir / "fig8_paths.png",
                      f"{values.get('demo_name', 'demo')}: demonstration vs imitation "
                      f"({result['mode']})")]
    track = values.get("track")
    if track is not None:
        figs.append(fig_pauses([pause_run(values.get("demo_name", "demo"), track, observed,
                                          tutor, values.get("pause_eval"))],
                               run_dir / "pauses.png"))
    lines = imitation_lines(result, ev, steps, observed, values.get("pause_eval"),
                            values.get("log", []))
    write(run_dir, tree, status, {"result": result, "evaluation": ev, "steps": steps,
                                  "observed": {k: v for k, v in observed.items()
                                               if k not in ("track",)},
                                  "pause_eval": values.get("pause_eval"), "tutor": tutor},
          figs, lines, command)
    return run_dir


def pause_run(name: str, track: Mapping[str, Any], observed: Mapping[str, Any],
              tutor: Mapping[str, Any] | None, pause_eval: Mapping[str, Any] | None,
              threshold: float | None = None) -> dict[str, Any]:
    t = np.asarray(track.get("t", []), dtype=np.float64)
    pos = np.asarray(track.get("position", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    vis = np.asarray(track.get("visible", np.ones(len(t), bool)), dtype=bool)
    sp = speed_of(t, pos) if len(t) == len(pos) else np.zeros(len(t))
    if len(sp) == len(vis):
        sp = np.where(vis, sp, np.nan)
    return {"name": name, "t": t, "speed": sp, "detected": observed.get("pauses", []),
            "true": (tutor or {}).get("pauses", []), "threshold": threshold,
            "f1": (pause_eval or {}).get("f1", float("nan"))}
