"""The summary of a sweep: summary.json (every trial, every figure with its intervals, the
provenance), summary.md and the PNG plots beside it.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import shlex
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from orchestrator.sweep.figures import _num, summarise_figures, trial_figures
from orchestrator.sweep.files import _write_json
from orchestrator.sweep.resume import fmt_duration
from orchestrator.sweep.spec import PROJECT_ROOT, SweepPlan, TrialSpec


def _provenance(argv: list[str], seeds: list[int], started: float, ended: float
                ) -> dict[str, Any]:
    """orchestrator/provenance.py's block when it is there; never fails the sweep."""
    wall = ended - started
    try:
        from orchestrator import provenance

        block = dict(provenance.collect(argv=argv, seeds=seeds, wall_s=wall))
    except Exception:  # noqa: BLE001 - a missing or changed module: the small fallback
        block = _fallback_provenance(argv, seeds, wall)
    block.update(
        started_at=_dt.datetime.fromtimestamp(started).astimezone().isoformat(timespec="seconds"),
        ended_at=_dt.datetime.fromtimestamp(ended).astimezone().isoformat(timespec="seconds"),
        wall_s=round(wall, 3))
    return block


def _fallback_provenance(argv: list[str], seeds: list[int], wall: float) -> dict[str, Any]:
    import importlib.metadata as md
    import platform

    def git(*cmd: str) -> str | None:
        try:
            p = subprocess.run(["git", "-C", str(PROJECT_ROOT), *cmd], capture_output=True,
                               text=True, timeout=10, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return p.stdout if p.returncode == 0 else None

    head, status = git("rev-parse", "HEAD"), git("status", "--porcelain")
    packages = {"python": platform.python_version()}
    for name in ("numpy", "scipy", "pybullet", "eclipse-zenoh", "dask", "distributed",
                 "py_trees", "msgpack", "matplotlib"):
        try:
            packages[name] = md.version(name)
        except md.PackageNotFoundError:
            packages[name] = "absent"
    return {"git": {"commit": head.strip() if head else None,
                    "dirty": None if status is None else bool(status.strip())},
            "packages": packages, "seeds": seeds, "argv": argv, "command": shlex.join(argv),
            "cwd": os.getcwd(), "cpu_count": os.cpu_count(), "wall_s": round(wall, 3)}


def trial_entry(t: TrialSpec, r: Mapping[str, Any] | None, docs: Mapping[str, Any],
                resumed: bool) -> dict[str, Any]:
    r = r or {}
    return {"trial_id": t.trial_id, "seed": t.seed, "grid": dict(t.grid),
            "grid_label": t.grid_label, "status": r.get("status") or "not run",
            "wall_s": r.get("wall_s"), "error": r.get("error"), "exit_code": r.get("exit_code"),
            "failed_stage": r.get("failed_stage"), "log": r.get("log"),
            "dir": str(t.dir), "attempt": r.get("attempt"), "resumed": resumed,
            "stages": r.get("stages", {}), "figures": trial_figures(t.stages, docs)}


def build_summary(plan: SweepPlan, results: Mapping[str, Mapping[str, Any]],
                  docs: Mapping[str, Mapping[str, Any]], resumed: set[str],
                  started: float, ended: float, cluster: Mapping[str, Any] | None = None,
                  interrupted: bool = False) -> dict[str, Any]:
    trials = [trial_entry(t, results.get(t.trial_id), docs.get(t.trial_id, {}),
                          t.trial_id in resumed) for t in plan.trials]
    counts = {"total": len(trials),
              "done": sum(t["status"] == "done" for t in trials),
              "failed": sum(t["status"] == "failed" for t in trials),
              "not_run": sum(t["status"] in ("not run", "interrupted") for t in trials),
              "resumed": len(resumed),
              "trial_wall_s": round(sum(_num(t["wall_s"]) or 0.0 for t in trials), 1)}
    status = "interrupted" if interrupted else (
        "done" if counts["done"] == counts["total"] else "failed")
    return {"sweep": plan.out_dir.name, "out_dir": str(plan.out_dir), "status": status,
            "spec": plan.spec_doc(), "counts": counts, "cluster": dict(cluster or {}),
            "provenance": _provenance(plan.argv, plan.seeds, started, ended),
            "trials": trials, "figures": summarise_figures(plan.trials, results, docs),
            "plots": []}


def _fmt(x: Any, digits: int = 3) -> str:
    v = _num(x)
    return "-" if v is None else f"{v:.{digits}g}"


def _cell(text: Any, n: int = 120) -> str:
    s = " ".join(str(text).split()).replace("|", "\\|")
    return s if len(s) <= n else s[: n - 3] + "..."


def summary_md(summary: Mapping[str, Any]) -> str:
    from orchestrator import stats

    spec, counts = summary["spec"], summary["counts"]
    grid = " ".join(f"{k}={','.join(v)}" for k, v in spec["grid"].items()) or "-"
    prov = summary.get("provenance") or {}
    git, pk = prov.get("git") or {}, prov.get("packages") or {}
    cl = summary.get("cluster") or {}
    cluster = (f"{cl.get('kind')} {cl.get('scheduler')}, {cl.get('nthreads')} worker thread(s)"
               if cl else "none (no trial left to run)")
    lines = [f"# scaffold sweep: {','.join(spec['stages'])} ({summary['status']})", "",
             f"- command: `{prov.get('command', '')}`",
             f"- seeds: {spec['seeds_text']} ({len(spec['seeds'])})",
             f"- set: {' '.join(f'{k}={v}' for k, v in spec['set'].items()) or '-'}",
             f"- grid: {grid}",
             f"- trials: {counts['total']}: {counts['done']} done, {counts['failed']} failed, "
             f"{counts['not_run']} not run ({counts['resumed']} reused from an earlier run)",
             f"- wall: {fmt_duration(prov.get('wall_s'))} ({prov.get('started_at')} to "
             f"{prov.get('ended_at')}); trials' own wall time "
             f"{fmt_duration(counts.get('trial_wall_s'))}; cluster: {cluster}",
             f"- code: {git.get('commit') or '?'}{' (dirty)' if git.get('dirty') else ''}; "
             + ", ".join(f"{k} {v}" for k, v in pk.items()) + f"; {prov.get('cpu_count')} cores",
             "", "## Figures", "",
             "Each stage's figures over the trials in which it completed (`completed`: over "
             "those that reached it); 95 % intervals: Student t over the seeds, and for rates "
             "also Wilson's on the successes pooled over seeds.", "",
             "| grid | stage | figure | seeds | per seed | mean [t 95 %] | pooled [Wilson 95 %] |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for f in summary["figures"]:
        n = len(f["per_seed"])
        if f["kind"] == "curve":
            for p in f["points"]:
                iv = stats.Interval(**p["interval"])
                lines.append(f"| {f['grid_label']} | {f['stage']} | {f['name']} @ {p['x']:g} | "
                             f"{len(p['values'])} | {', '.join(_fmt(v) for v in p['values'])} | "
                             f"{stats.fmt_interval(iv)} | - |")
            continue
        iv = stats.Interval(**f["interval"])
        if f["kind"] == "rate":
            per = ", ".join(f"{e['k']}/{e['n']}" for e in f["per_seed"])
            pooled = stats.Interval(**f["pooled"])
            ks, ns = sum(e["k"] for e in f["per_seed"]), sum(e["n"] for e in f["per_seed"])
            lines.append(f"| {f['grid_label']} | {f['stage']} | {f['name']} | {n} | {per} | "
                         f"{stats.fmt_interval(iv)} | {ks}/{ns}: {stats.fmt_interval(pooled)} |")
        else:
            per = ", ".join(_fmt(e["value"]) for e in f["per_seed"])
            lines.append(f"| {f['grid_label']} | {f['stage']} | {f['name']} | {n} | {per} | "
                         f"{stats.fmt_interval(iv)} | - |")
    if not summary["figures"]:
        lines.append("| - | - | no completed trial | - | - | - | - |")
    lines += ["", "## Trials", "",
              "| trial | seed | grid | status | wall (s) | error | log |",
              "| --- | --- | --- | --- | --- | --- | --- |"]
    for t in summary["trials"]:
        status = t["status"] + (" (reused)" if t["resumed"] else "")
        lines.append(f"| {t['trial_id']} | {t['seed']} | {t['grid_label']} | {status} | "
                     f"{_fmt(t['wall_s'], 4)} | {_cell(t['error'] or '-')} | "
                     f"{t['log'] or '-'} |")
    if summary.get("plots"):
        lines += ["", "## Plots", ""]
        lines += [f"![{Path(p).stem}]({Path(p).name})" for p in summary["plots"]]
    return "\n".join(lines) + "\n"


def _yerr(iv: Mapping[str, Any]) -> list[list[float]]:
    """Error bar lengths below and above the mean (a zero-width interval may sit a rounding
    error past its mean; matplotlib refuses negative lengths)."""
    return [[max(0.0, iv["mean"] - iv["low"])], [max(0.0, iv["high"] - iv["mean"])]]


def write_plots(out_dir: Path, figures: Sequence[Mapping[str, Any]]) -> list[Path]:
    """success_rates.png (pooled Wilson, per-seed t), learning_curves.png, values.png."""
    from orchestrator.report import _plt

    plt = _plt()
    paths: list[Path] = []
    rates = [f for f in figures if f["kind"] == "rate"]
    if rates:
        fig, ax = plt.subplots(figsize=(max(5.0, 0.9 * len(rates) + 2), 4.0))
        for i, f in enumerate(rates):
            p, t = f["pooled"], f["interval"]
            ax.bar(i, p["mean"], color="tab:blue", alpha=0.55,
                   label="pooled, Wilson 95 %" if i == 0 else None)
            ax.errorbar(i - 0.12, p["mean"], yerr=_yerr(p),
                        fmt="none", ecolor="tab:blue", capsize=4)
            ax.errorbar(i + 0.12, t["mean"], yerr=_yerr(t),
                        fmt="D", color="black", ms=4, capsize=4,
                        label="per-seed mean, t 95 %" if i == 0 else None)
            ys = [e["rate"] for e in f["per_seed"]]
            ax.scatter([i + 0.3] * len(ys), ys, s=10, color="tab:orange", zorder=3,
                       label="seeds" if i == 0 else None)
        ax.set_xticks(range(len(rates)))
        ax.set_xticklabels([f"{f['stage']}\n{f['name']}" + (
            f"\n{f['grid_label']}" if f["grid_label"] != "-" else "") for f in rates],
            fontsize=7)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("success rate")
        ax.set_title("success rates over seeds (95 % intervals)")
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
        fig.tight_layout()
        paths.append(out_dir / "success_rates.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    curves = [f for f in figures if f["kind"] == "curve" and f["points"]]
    if curves:
        fig, ax = plt.subplots(figsize=(6.5, 4.0))
        for f in curves:
            label = f"{f['stage']}" + (f" {f['grid_label']}" if f["grid_label"] != "-" else "")
            for e in f["per_seed"]:
                ax.plot([x for x, _ in e["points"]], [y for _, y in e["points"]], lw=0.6,
                        alpha=0.3, color="grey")
            xs = [p["x"] for p in f["points"]]
            ms = [p["mean"] for p in f["points"]]
            lo = [max(0.0, p["mean"] - p["interval"]["low"]) for p in f["points"]]
            hi = [max(0.0, p["interval"]["high"] - p["mean"]) for p in f["points"]]
            ax.errorbar(xs, ms, yerr=[lo, hi], marker="o", capsize=3,
                        label=f"{label} (n={len(f['per_seed'])})")
        ax.set_xlabel("trials")
        ax.set_ylabel("autonomous success rate")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title("learning curves: mean over seeds, t 95 %")
        ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(out_dir / "learning_curves.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    panels: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for f in figures:
        if f["kind"] == "value":
            panels.setdefault((f["stage"], f["name"]), []).append(f)
    if panels:
        items = list(panels.items())[:16]
        cols = min(4, len(items))
        rows = math.ceil(len(items) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.8 * rows), squeeze=False)
        for ax, ((stage, name), fs) in zip(axes.ravel(), items, strict=False):
            for i, f in enumerate(fs):
                t = f["interval"]
                ys = [e["value"] for e in f["per_seed"]]
                ax.errorbar([i], [t["mean"]], yerr=_yerr(t),
                            fmt="D", color="black", capsize=5)
                ax.scatter([i + 0.15] * len(ys), ys, s=10, color="tab:orange", zorder=3)
            ax.set_xticks(range(len(fs)))
            ax.set_xticklabels([f["grid_label"] for f in fs], fontsize=6)
            ax.set_xlim(-0.5, len(fs) - 0.5)
            ax.set_title(f"{stage}: {name}", fontsize=8)
        for ax in axes.ravel()[len(items):]:
            ax.axis("off")
        fig.suptitle("values over seeds: mean with t 95 % (black), seeds (orange)", fontsize=9)
        fig.tight_layout()
        paths.append(out_dir / "values.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def write_summary(plan: SweepPlan, summary: dict[str, Any]) -> None:
    try:
        summary["plots"] = [str(p) for p in write_plots(plan.out_dir, summary["figures"])]
    except Exception as exc:  # noqa: BLE001 - a plot must not lose the summary
        summary["plots"] = []
        summary["plot_error"] = f"{type(exc).__name__}: {exc}"
    _write_json(plan.out_dir / "summary.json", summary)
    (plan.out_dir / "summary.md").write_text(summary_md(summary))
