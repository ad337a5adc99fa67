"""The report: figures like the paper's Fig. 3 and 4, the learning curve, report.md/json.

Every stage run writes its own ``runs/<timestamp>/`` with its figures and a report.json of
what it measured. report.md puts the newest measurement of every stage found under the
runs directory beside the paper's figure, so running the stages one after another builds
the whole table. report.json also carries the run's provenance (orchestrator/provenance.py);
a failed run writes its report too, status "failure" and headed FAILED, and never counts as
a stage's newest measurement.
"""

from __future__ import annotations

import datetime as _dt
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from orchestrator.stages.judge import contacted, trials_to_reach
from orchestrator.stats import wilson

TOUCH_RADIUS_M = 0.02  # for drawing the contacted voxels only (affordance computes its own)


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def jsonable(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return jsonable(obj.item())
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def new_run_dir(runs_dir: str | Path, tree: str) -> Path:
    """runs/<timestamp>/ (a suffix if two runs start within one second)."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path(runs_dir)
    for n in range(100):
        path = base / (stamp if n == 0 else f"{stamp}-{n}")
        try:
            path.mkdir(parents=True, exist_ok=False)
        except FileExistsError:
            continue
        (path / "tree.txt").write_text(tree + "\n")
        return path
    raise FileExistsError(f"cannot make a run directory under {base}")


# --- figures ---------------------------------------------------------------------------------


def _scatter3(ax: Any, pts: np.ndarray, **kw: Any) -> None:
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    if len(pts):
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], **kw)


def _box(ax: Any, pts: np.ndarray) -> None:
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return
    c, r = (pts.max(0) + pts.min(0)) / 2, max(float(np.ptp(pts, axis=0).max()) / 2, 0.02)
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_zticks([])


def _grid3d(n: int, most_cols: int, w: float, h: float) -> tuple[Any, Any, list[Any]]:
    """A figure with n 3D axes, at most ``most_cols`` to a row (w x h inches each)."""
    plt = _plt()
    n = max(n, 1)
    cols = min(n, most_cols)
    rows = (n + cols - 1) // cols
    fig = plt.figure(figsize=(w * cols, h * rows))
    return plt, fig, [fig.add_subplot(rows, cols, i + 1, projection="3d") for i in range(n)]


def fig_first_contacts(episodes: Sequence[dict], path: Path) -> Path:
    """Fig. 3 (left): the object's voxels and where the fingers first touched, per grasp."""
    plt, fig, axes = _grid3d(len(episodes), 3, 4.0, 3.6)
    for ep, ax in zip(episodes, axes, strict=False):
        vox = np.asarray(ep["voxels"], dtype=np.float64).reshape(-1, 3)
        pts = np.asarray(ep["touch_points"], dtype=np.float64).reshape(-1, 3)
        hit = contacted(vox, pts, TOUCH_RADIUS_M)
        rest = np.setdiff1d(np.arange(len(vox)), hit)
        _scatter3(ax, vox[rest], s=4, c="0.7", alpha=0.5)
        _scatter3(ax, vox[hit], s=14, c="tab:red", label="contacted voxels")
        _scatter3(ax, pts, s=30, c="k", marker="x", label="first-touch points")
        _box(ax, vox)
        verdict = "lifted" if ep.get("success") else "not lifted"
        ax.set_title(f"yaw {ep['yaw_deg']:g}: {verdict}, {len(hit)} contacted", fontsize=9)
    fig.suptitle("First contact points on the perceived object (guided grasps)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig_views(records: Sequence[dict], run_dir: Path, stem: str, *, most: int = 3,
              handles: bool = True) -> list[Path]:
    """The camera view of the first ``most`` records that kept one (orchestrator/pictures.py):
    the perceived box, the voxels as the robot labelled them (handle where it classified
    them, touched where its fingers first touched), drawn through its own calibration."""
    from orchestrator import pictures as pic

    out: list[Path] = []
    for k, rec in enumerate(r for r in records if r.get("view")):
        if k >= most:
            break
        view = rec["view"]
        vox = np.asarray(rec.get("voxels", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
        labels = np.zeros(len(vox), dtype=int)
        handle = rec.get("handle")
        if handles and handle is not None and len(handle) == len(vox):
            labels[np.asarray(handle, dtype=bool)] = pic.HANDLE
        pts = rec.get("touch_points")
        if pts is not None and len(pts):
            labels[contacted(vox, np.asarray(pts), TOUCH_RADIUS_M)] = pic.TOUCHED
        obj = [{"id": rec.get("object", ""), "center": rec["center"],
                "extent": rec.get("extent", np.ptp(vox, axis=0) if len(vox) else np.zeros(3))}]
        outcome = "" if "success" not in rec else (
            ": lifted" if rec.get("success") else ": not lifted") + " (robot's judgement)"
        out.append(pic.fig_camera_view(
            run_dir / f"{stem}_{k}.png", view, view.get("transform"), obj, vox, labels,
            title=f"{rec.get('object')} at yaw {float(rec.get('yaw_deg', 0.0)):g}{outcome}"))
    return out


def fig_wrench(trace: Any, path: Path) -> Path | None:
    """The guided grasp the caregiver pushed hardest in: wrench and pushes over sim time."""
    from orchestrator import pictures as pic

    ep = trace.most_guided() if trace is not None else None
    if ep is None:
        return None
    return pic.fig_wrench_pushes(path, np.asarray(ep.t), np.asarray(ep.wrench),
                                 np.asarray(ep.push_t), np.asarray(ep.push_force),
                                 title="a guided grasp: the wrist's wrench and the "
                                       "caregiver's pushes")


def fig_detector(trained: Mapping[str, Any], path: Path) -> Path:
    """What the detector learned: p_H against p_B (paper, Fig. 3 right), or the shape
    detector's weight per feature (positive = more handle-like)."""
    plt = _plt()
    title = (f"learner {trained.get('learner', '?')} ({trained.get('detector', 'paper')}): "
             f"tau {float(trained['tau']):.3f} ({trained.get('tau_rule', '')})")
    if "p_h" in trained:
        p_h = np.asarray(trained["p_h"], dtype=np.float64)
        p_b = np.asarray(trained["p_b"], dtype=np.float64)
        x = np.arange(len(p_h))
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.bar(x - 0.2, p_h, width=0.4, color="tab:red", label="p_H (contacted voxels)")
        ax.bar(x + 0.2, p_b, width=0.4, color="tab:blue", label="p_B (the others)")
        ax.set_xlabel("distance bin (0 .. delta)")
        ax.set_ylabel("normalised count")
        ax.legend()
    else:
        weights = dict(trained.get("weights") or {})
        names = list(weights)
        w = np.array([float(weights[k]) for k in names])
        fig, ax = plt.subplots(figsize=(7, 0.18 * len(names) + 1.2))
        ax.barh(np.arange(len(names)), w, color=np.where(w > 0, "tab:red", "tab:blue"))
        ax.set_yticks(np.arange(len(names)), names, fontsize=6)
        ax.invert_yaxis()
        ax.set_xlabel("logistic weight on the standardised feature (+ = handle)")
    ax.set_title(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def save_views(detections: Sequence[dict], path: Path) -> Path:
    """The scored views (perceived voxels, centre, ground-truth and detected handle voxels),
    so that another detector can be scored on exactly these views offline:
    ``np.load(path)``, arrays ``<k>_voxels``, ``<k>_center``, ``<k>_gt``, ``<k>_handle`` and
    ``index`` (one "object@yaw:set" string per view k)."""
    arrays: dict[str, np.ndarray] = {}
    index = []
    for k, d in enumerate(detections):
        arrays[f"{k}_voxels"] = np.asarray(d["voxels"], dtype=np.float32)
        arrays[f"{k}_center"] = np.asarray(d["center"], dtype=np.float64)
        arrays[f"{k}_gt"] = np.asarray(d["gt_handle"], dtype=bool)
        arrays[f"{k}_handle"] = np.asarray(d["handle"], dtype=bool)
        index.append(f"{d['object']}@{float(d['yaw_deg']):g}:{d.get('set', 'training')}")
    np.savez_compressed(path, index=np.array(index), **arrays)
    return path


def fig_classification(detections: Sequence[dict], path: Path) -> Path:
    """Fig. 4: every voxel classified handle (red) or not, with its F1 against the labels."""
    plt, fig, axes = _grid3d(len(detections), 4, 3.6, 3.4)
    for d, ax in zip(detections, axes, strict=False):
        vox = np.asarray(d["voxels"], dtype=np.float64).reshape(-1, 3)
        h = np.asarray(d["handle"], dtype=bool)
        g = np.asarray(d["gt_handle"], dtype=bool)
        _scatter3(ax, vox[~h], s=4, c="0.7", alpha=0.5)
        _scatter3(ax, vox[h & g], s=12, c="tab:red")
        _scatter3(ax, vox[h & ~g], s=12, c="tab:orange")
        _scatter3(ax, vox[~h & g], s=12, c="tab:purple")
        _box(ax, vox)
        score = "not scored" if d.get("f1") is None else f"F1 {d['f1']:.2f}"
        ax.set_title(f"{d.get('set', '')} {d['object']} @ {d['yaw_deg']:g}: {score}",
                     fontsize=8)
    fig.suptitle("Handle voxels (red: right, orange: false alarm, purple: missed)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig_learning_curve(curves: Mapping[str, Sequence[Mapping[str, Any]]], path: Path,
                       level: float = 0.8) -> Path:
    """Autonomous success on the fixed evaluation set against the number of trials."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for name, pts in curves.items():
        if not pts:
            continue
        x = np.array([p["trials"] for p in pts], dtype=float)
        y = np.array([p["rate"] for p in pts], dtype=float)
        n = np.array([max(int(p.get("n") or 0), 1) for p in pts])
        k = np.array([int(p.get("k", round(p["rate"] * nn))) for p, nn in zip(pts, n,
                                                                              strict=True)])
        ci = [wilson(int(min(a, b)), int(b)) for a, b in zip(k, n, strict=True)]
        lo, hi = np.array([c.low for c in ci]), np.array([c.high for c in ci])
        line = ax.errorbar(x, y, yerr=[y - lo, hi - y], marker="o", capsize=3,
                           label=f"{name}: lifted (ground truth), 95 % CI")
        if all("judged_rate" in p for p in pts):
            ax.plot(x, [p["judged_rate"] for p in pts], ls=":", marker=".",
                    color=line.lines[0].get_color(), label=f"{name}: robot's judgement")
    ax.axhline(level, color="0.5", ls="--", lw=1, label=f"{level:.0%}")
    if any(pts for pts in curves.values()):
        ax.set_xlim(left=0)
    ax.set_xlabel("trials (grasp attempts)")
    ax.set_ylabel("autonomous grasp success")
    ax.set_ylim(-0.05, 1.05)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --- the summary -------------------------------------------------------------------------------


def stage_key(tree: str, results: Mapping[str, Any]) -> str:
    mode = results.get("mode")
    return f"{tree}:{mode}" if tree == "autonomous-grasp" and mode else tree


def latest_results(runs_dir: Path) -> dict[str, dict]:
    """The newest report.json of every stage under the runs directory."""
    out: dict[str, dict] = {}
    for p in sorted(Path(runs_dir).glob("*/report.json")):
        try:
            doc = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if not is_success(str(doc.get("status"))) or "tree" not in doc:
            continue
        entry = {**doc, "dir": p.parent.name}
        out[stage_key(doc["tree"], doc.get("results", {}))] = entry
        if doc.get("results", {}).get("curve"):
            # a later run of the same tree without a curve must not hide the last curve
            out[f"{doc['tree']}:curve"] = entry
    return out


CURVE_TREES = {"guided-grasp": "scaffolded", "self-explore": "self-explored"}


def latest_curves(runs_dir: Path) -> dict[str, list[dict]]:
    """The newest learning curve of each kind under the runs directory, by label."""
    latest = latest_results(runs_dir)
    return {label: latest[f"{tree}:curve"]["results"]["curve"]
            for tree, label in CURVE_TREES.items() if f"{tree}:curve" in latest}


def _frac(ok: int | None, n: int | None) -> str:
    return "-" if ok is None or not n else f"{ok}/{n}"


def _num(x: Any, digits: int = 2) -> str:
    return "-" if x is None else f"{float(x):.{digits}f}"


def summary_rows(latest: Mapping[str, dict]) -> list[tuple[str, str, str, str]]:
    """(figure, paper / goal, measured, from run) rows."""
    rows: list[tuple[str, str, str, str]] = []
    g = latest.get("guided-grasp", {})
    gr = g.get("results", {})
    rows.append(("guided grasps lifted (robot's judgement)", "6/6",
                 _frac(gr.get("successes"), gr.get("n")), g.get("dir", "-")))
    rows.append(("guided grasps lifted (ground truth)", "6/6",
                 _frac(gr.get("lifted"), gr.get("n")), g.get("dir", "-")))
    t = latest.get("train-handles", {})
    sets = t.get("results", {}).get("sets", {})
    for name, goal in (("training", ">= 0.9"), ("novel", ">= 0.8")):
        s = sets.get(name, {})
        rows.append((f"handle-voxel F1, {name} objects, automatic tau {_num(s.get('tau'), 3)}",
                     goal, _num(s.get("f1")), t.get("dir", "-")))
        c = s.get("compare", {})
        rows.append((f"precision / recall, {name} objects, tau = 0.13", "(paper's tau)",
                     f"{_num(c.get('precision'))} / {_num(c.get('recall'))}",
                     t.get("dir", "-")))
    for mode, goal in (("lookup", "4/5 (paper); goal >= 4/5"), ("retarget", "goal 5/5")):
        a = latest.get(f"autonomous-grasp:{mode}", {})
        ar = a.get("results", {})
        rows.append((f"autonomous grasps, {ar.get('object', 'mug')} in "
                     f"{ar.get('n', 5)} orientations, {mode}", goal,
                     _frac(ar.get("successes"), ar.get("n")) + (
                         f" (ground truth {_frac(ar.get('lifted'), ar.get('n'))})"
                         if ar else ""), a.get("dir", "-")))
    s_run, e_run = latest.get("guided-grasp:curve", {}), latest.get("self-explore:curve", {})
    s_cur = s_run.get("results", {}).get("curve") or []
    e_cur = e_run.get("results", {}).get("curve") or []
    n_s = trials_to_reach([(p["trials"], p["rate"]) for p in s_cur])
    n_e = trials_to_reach([(p["trials"], p["rate"]) for p in e_cur])

    def reached(n: int | None, cur: list) -> str:
        if not cur:
            return "-"
        if n is not None:
            return str(n)
        best = max(cur, key=lambda p: p["rate"])
        return (f"not reached in {cur[-1]['trials']} (best {best['rate']:.0%}, "
                f"{best.get('k', '?')}/{best.get('n', '?')} after {best['trials']})")

    rows.append(("trials to 80 % autonomous success, scaffolded", "(not measured)",
                 reached(n_s, s_cur), s_run.get("dir", "-") if s_cur else "-"))
    rows.append(("trials to 80 % autonomous success, self-explored", "(not measured)",
                 reached(n_e, e_cur), e_run.get("dir", "-") if e_cur else "-"))
    if n_s and n_e:
        ratio = f"{n_e / n_s:.1f}x fewer with scaffolding"
    elif n_s and e_cur:
        ratio = (f">= {e_cur[-1]['trials'] / n_s:.1f}x fewer with scaffolding (self-exploration"
                 f" did not reach 80 % in {e_cur[-1]['trials']} trials)")
    else:
        ratio = "-"
    rows.append(("scaffolding against self-exploration", "goal >= 5x fewer trials", ratio, "-"))
    # a lower bar, beside (never instead of) the 80 % one: the first autonomous success
    f_s = trials_to_reach([(p["trials"], p["rate"]) for p in s_cur], level=1e-9)
    f_e = trials_to_reach([(p["trials"], p["rate"]) for p in e_cur], level=1e-9)
    if s_cur or e_cur:
        rows.append(("trials to the first autonomous success, scaffolded / self-explored",
                     "(not measured)", f"{reached(f_s, s_cur)} / {reached(f_e, e_cur)}", "-"))
    return rows


def is_success(status: str) -> bool:
    """A tree's "SUCCESS" and a report's "success" alike."""
    return status.lower() == "success"


def report_status(status: str) -> str:
    """report.json's status: "success" or "failure" (lower case; anything else as given)."""
    s = status.lower()
    return s if s in ("success", "failure") else status


def title(tree: str, status: str) -> str:
    """report.md's first line; a run that did not succeed says FAILED where it is seen."""
    if is_success(status):
        return f"# scaffold run: {tree}"
    return f"# scaffold run: {tree} — FAILED" + (
        "" if status.lower() == "failure" else f" ({status})")


def stamp(run_dir: Path, *, provenance: Mapping[str, Any] | None,
          status: str | None = None, error: str | None = None) -> None:
    """Add provenance (and a failure's heading) to a report another writer made.

    For the reports of orchestrator/report_imitation.py, which have their own layout.
    """
    path = run_dir / "report.json"
    doc = json.loads(path.read_text())
    status = str(status if status is not None else doc.get("status", ""))
    doc["status"] = report_status(status)
    if error is not None:
        doc["error"] = error
    doc["provenance"] = None if provenance is None else jsonable(provenance)
    path.write_text(json.dumps(doc, indent=2) + "\n")
    md = run_dir / "report.md"
    if md.is_file():
        lines = md.read_text().split("\n")
        if lines and lines[0].startswith("# scaffold run:"):
            lines[0] = title(str(doc.get("tree", "")), status)
            if error is not None and not is_success(status):
                lines[1:1] = ["", f"**FAILED**: {error}"]
            md.write_text("\n".join(lines))


def write_report(run_dir: Path, tree: str, status: str, results: Mapping[str, Any],
                 figures: Sequence[Path], runs_dir: Path, command: str = "",
                 provenance: Mapping[str, Any] | None = None,
                 error: str | None = None) -> Path:
    """report.json (this run) and report.md (this run's figures + the table so far).

    ``provenance`` is orchestrator.provenance.collect()'s block; ``error`` a failed run's
    reason (its report is written all the same, headed FAILED).
    """
    doc = {"tree": tree, "status": report_status(status), "command": command,
           "results": jsonable(results), "figures": [p.name for p in figures],
           "written": _dt.datetime.now().isoformat(timespec="seconds")}
    if error is not None:
        doc["error"] = error
    doc["provenance"] = None if provenance is None else jsonable(provenance)
    (run_dir / "report.json").write_text(json.dumps(doc, indent=2) + "\n")
    rows = summary_rows(latest_results(runs_dir))
    lines = [title(tree, status), ""]
    if not is_success(status):
        lines += [f"**FAILED**: {error or 'the run did not succeed'}", ""]
    lines += [f"`{command}`" if command else "", "",
             "## Measured beside the paper (newest successful run of each stage under "
             f"`{runs_dir}`)", "", "| figure | paper / goal | measured | run |",
             "| --- | --- | --- | --- |"]
    lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    lines += ["", "## This run", ""]
    for key, value in results.items():
        if isinstance(value, (str, int, float, bool)) or value is None:
            lines.append(f"- {key}: {value}")
    lines.append("")
    eps = results.get("episodes") or []
    if eps:
        lines += ["| yaw (deg) | robot: lifted | ground truth: lifted | lift height (m) | "
                  "perceived rise (m) | touched |", "| --- | --- | --- | --- | --- | --- |"]
        lines += [f"| {e.get('yaw_deg')} | {e.get('success')} | {e.get('lifted')} | "
                  f"{_num(e.get('lift_height_m'), 3)} | {_num(e.get('rise_m'), 3)} | "
                  f"{e.get('touched')} |" for e in eps]
        lines.append("")
    dets = results.get("detections") or []
    if dets:
        lines += ["| object | set | yaw | tau | precision | recall | F1 | P / R at tau 0.13 |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for d in dets:
            c = d.get("compare") or {}
            lines.append(f"| {d['object']} | {d.get('set')} | {d['yaw_deg']:g} | "
                         f"{_num(d['tau'], 3)} | {_num(d['precision'])} | {_num(d['recall'])} "
                         f"| {_num(d['f1'])} | {_num(c.get('precision'))} / "
                         f"{_num(c.get('recall'))} |")
        lines.append("")
    objs = results.get("by_object") or {}
    if any(len(o.get("yaws", [])) > 1 for o in objs.values()):
        lines += ["| object | set | yaws | pooled precision | pooled recall | pooled F1 | F1 per "
                  "yaw | true handle voxels per yaw |", "| --- | --- | --- | --- | --- | --- | "
                  "--- | --- |"]
        for name, o in objs.items():
            lines.append(f"| {name} | {o.get('set')} | {', '.join(f'{y:g}' for y in o['yaws'])}"
                         f" | {_num(o['precision'])} | {_num(o['recall'])} | {_num(o['f1'])} | "
                         f"{', '.join(f'{f:.2f}' for f in o['f1_per_yaw'])} | "
                         f"{', '.join(str(n) for n in o['gt_voxels_per_yaw'])} |")
        lines.append("")
    for p in figures:
        lines += [f"![{p.stem}]({p.name})", ""]
    (run_dir / "report.md").write_text("\n".join(lines))
    return run_dir / "report.md"
