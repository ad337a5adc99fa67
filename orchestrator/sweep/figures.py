"""Figures: what each stage's JSON measures, and their intervals over seeds.

Intervals come from orchestrator/stats.py so the sweep and the docs state the same
interval for the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from orchestrator.sweep.spec import TrialSpec


@dataclass(frozen=True)
class Measure:
    """One figure of one stage run: a rate (k of n), a value, or a curve of (x, rate)."""

    name: str
    kind: str  # "rate" | "value" | "curve"
    value: float | None = None
    k: int | None = None
    n: int | None = None
    points: tuple[tuple[float, float], ...] = ()

    def per_seed(self) -> Any:
        if self.kind == "rate":
            return (self.k or 0) / (self.n or 1)
        if self.kind == "curve":
            return [list(p) for p in self.points]
        return self.value


def _num(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    return float(x) if math.isfinite(float(x)) else None


def _count(x: Any) -> int | None:
    v = _num(x)
    return int(v) if v is not None and v == int(v) and v >= 0 else None


def rate(name: str, k: Any, n: Any) -> list[Measure]:
    kk, nn = _count(k), _count(n)
    if kk is None or not nn or kk > nn:
        return []
    return [Measure(name, "rate", k=kk, n=nn)]


def value(name: str, x: Any, scale: float = 1.0) -> list[Measure]:
    v = _num(x)
    return [] if v is None else [Measure(name, "value", value=v * scale)]


def curve(name: str, pts: Any) -> list[Measure]:
    out = []
    for p in pts if isinstance(pts, list) else []:
        if isinstance(p, dict) and _num(p.get("trials")) is not None \
                and _num(p.get("rate")) is not None:
            out.append((float(p["trials"]), float(p["rate"])))
    return [Measure(name, "curve", points=tuple(out))] if out else []


def _d(x: Any) -> dict:
    return x if isinstance(x, dict) else {}


def grasp_figures(doc: Mapping[str, Any]) -> list[Measure]:
    """guided-grasp, autonomous-grasp, self-explore: the robot's judgement, the truth, curve."""
    known = sum(1 for e in doc.get("episodes") or [] if isinstance(e, dict)
                and e.get("lifted") is not None)
    agree = doc.get("agreement")
    return (rate("judged", doc.get("successes"), doc.get("n"))
            + rate("lifted", doc.get("lifted"), doc.get("n"))
            + (rate("agreement", round(float(agree) * known), known)
               if _num(agree) is not None and known else [])
            + rate("unreachable", doc.get("unreachable"), doc.get("n"))
            + _reachable(doc) + _first_try(doc)
            + value("wall_s", doc.get("wall_s")) + curve("curve", doc.get("curve"))
            + _per_object(doc))


def _reachable(doc: Mapping[str, Any]) -> list[Measure]:
    """Lifted among the grasps not reported unreachable (counted apart, never dropped)."""
    n, u = _num(doc.get("n")), _num(doc.get("unreachable"))
    if n is None or not u:
        return []
    return rate("lifted_of_reachable", doc.get("lifted"), int(n - u))


def _per_object(doc: Mapping[str, Any]) -> list[Measure]:
    """An evaluation over several objects: each object's truth and unreachable count."""
    out: list[Measure] = []
    for o, r in sorted(_d(doc.get("by_object")).items()):
        r = _d(r)
        out += (rate(f"lifted[{o}]", r.get("lifted"), r.get("n"))
                + rate(f"first_try_lifted[{o}]", r.get("first_try_lifted"), r.get("n"))
                + rate(f"unreachable[{o}]", r.get("unreachable"), r.get("n")))
    return out


def _first_try(doc: Mapping[str, Any]) -> list[Measure]:
    """Autonomous grasps with retries: the first try's truth (a run that kept no tries, made
    before retries existed, had only a first try: its lifted count)."""
    if "first_try_lifted" in doc:
        return rate("first_try_lifted", doc.get("first_try_lifted"), doc.get("n"))
    eps = doc.get("episodes") or []
    if doc.get("mode") and eps and not any(isinstance(e, dict) and e.get("tries")
                                           for e in eps):
        return rate("first_try_lifted", doc.get("lifted"), doc.get("n"))
    return []


def calibrate_figures(doc: Mapping[str, Any]) -> list[Measure]:
    cal = _d(doc.get("calibration"))
    cam, wr = _d(cal.get("camera")), _d(cal.get("wrench"))
    return (value("camera_rms_mm", cam.get("rms_m"), 1000.0)
            + value("camera_max_mm", cam.get("max_m"), 1000.0)
            + value("wrench_rms_force_n", wr.get("rms_force_n"))
            + value("wrench_rms_torque_nm", wr.get("rms_torque_nm"))
            + value("wall_s", doc.get("wall_s")))


def train_figures(doc: Mapping[str, Any]) -> list[Measure]:
    out = value("tau", _d(doc.get("trained")).get("tau"))
    for name, s in sorted(_d(doc.get("sets")).items()):
        for k in ("f1", "precision", "recall"):
            out += value(f"{k}[{name}]", _d(s).get(k))
        cmp = _d(_d(s).get("compare"))  # the paper detector beside the default
        out += value(f"compare_f1[{name}]", cmp.get("f1"))
    return out + value("wall_s", doc.get("wall_s"))


def explore_figures(doc: Mapping[str, Any]) -> list[Measure]:
    out = value("n_samples", doc.get("n_samples"))
    for b, m in sorted(_d(doc.get("metrics")).items()):
        out += value(f"position_rmse_cm[{b}]", _d(m).get("position_rmse_m"), 100.0)
        out += value(f"visibility_accuracy[{b}]", _d(m).get("visibility_accuracy"))
    return out + value("wall_s", doc.get("wall_s"))


def observe_figures(doc: Mapping[str, Any]) -> list[Measure]:
    subgoals, pauses = doc.get("subgoals"), doc.get("pauses")
    return (value("pause_f1", _d(doc.get("pause_eval")).get("f1"))
            + (value("n_subgoals", len(subgoals)) if isinstance(subgoals, list) else [])
            + (value("n_pauses", len(pauses)) if isinstance(pauses, list) else [])
            + value("wall_s", doc.get("wall_s")))


def _errors(doc: Mapping[str, Any], prefix: str = "") -> list[Measure]:
    errs = [e for e in (doc.get("errors_cm") or []) if _num(e) is not None]
    if not errs:
        return []
    return (value(f"{prefix}error_mean_cm", sum(errs) / len(errs))
            + value(f"{prefix}error_max_cm", max(errs)))


def imitate_figures(doc: Mapping[str, Any]) -> list[Measure]:
    out = rate("success", int(doc["success"]), 1) if isinstance(doc.get("success"), bool) else []
    if isinstance(doc.get("plan"), list):
        out += value("plan_steps", len(doc["plan"]))
    return (out + _errors(doc) + value("pause_f1", _d(doc.get("pause_eval")).get("f1"))
            + value("wall_s", doc.get("wall_s")))


def imitation_eval_figures(doc: Mapping[str, Any]) -> list[Measure]:
    rows = [r for r in doc.get("rows") or [] if isinstance(r, dict)]
    out: list[Measure] = []
    for name, pauses in (("success_with_pauses", True), ("success_continuous", False)):
        sel = [r for r in rows if r.get("pauses") is pauses and isinstance(r.get("success"), bool)]
        out += rate(name, sum(r["success"] for r in sel), len(sel))
    return out + value("pause_f1_pooled", doc.get("pause_f1_pooled")) + value(
        "wall_s", doc.get("wall_s"))


def curriculum_figures(doc: Mapping[str, Any]) -> list[Measure]:
    out = value("wall_s", doc.get("wall_s"))
    for s in doc.get("stages") or []:
        if isinstance(s, dict) and s.get("ran"):
            out += value(f"wall_s[{s.get('stage')}]", s.get("wall_s"))
    for key, name in (("guided", "guided_judged"), ("autonomous", "autonomous_judged")):
        g = _d(doc.get(key))
        out += rate(name, g.get("successes"), g.get("n"))
    imit = _d(doc.get("imitate"))
    if isinstance(imit.get("success"), bool):
        out += rate("imitate_success", int(imit["success"]), 1)
    return out + _errors(imit, "imitate_")


@dataclass(frozen=True)
class FigureSpec:
    """A stage's known figures; ``consumed`` top-level keys the generic fallback skips."""

    extract: Callable[[Mapping[str, Any]], list[Measure]]
    consumed: frozenset[str] = frozenset()


_GRASP = FigureSpec(grasp_figures, frozenset({"n", "successes", "lifted", "wall_s", "curve",
                                              "by_object"}))
FIGURES: dict[str, FigureSpec] = {
    "calibrate": FigureSpec(calibrate_figures, frozenset({"wall_s"})),
    "guided-grasp": _GRASP,
    "autonomous-grasp": _GRASP,
    "self-explore": _GRASP,
    "train-handles": FigureSpec(train_figures, frozenset({"wall_s"})),
    "explore": FigureSpec(explore_figures, frozenset({"n_samples", "wall_s", "version"})),
    "observe-demo": FigureSpec(observe_figures, frozenset({"wall_s"})),
    "imitate": FigureSpec(imitate_figures, frozenset({"success", "wall_s"})),
    "imitation-eval": FigureSpec(imitation_eval_figures, frozenset(
        {"success_with_pauses", "success_continuous", "pause_f1_pooled", "wall_s"})),
    "curriculum": FigureSpec(curriculum_figures, frozenset({"wall_s"})),
}
SKIP_GENERIC = frozenset({"tree", "status", "run_dir"})


def generic_figures(doc: Mapping[str, Any], skip: Iterable[str] = ()) -> list[Measure]:
    """Top-level numbers as values and top-level booleans as 0/1 rates."""
    skip = set(skip) | SKIP_GENERIC
    out: list[Measure] = []
    for k, v in doc.items():
        if k in skip:
            continue
        if isinstance(v, bool):
            out += rate(k, int(v), 1)
        else:
            out += value(k, v)
    return out


def extract(stage: str, doc: Mapping[str, Any]) -> list[Measure]:
    """The stage's known figures, then any other top-level number (generic fallback)."""
    spec = FIGURES.get(stage)
    known = spec.extract(doc) if spec else []
    names = {m.name for m in known}
    skip = names | (spec.consumed if spec else set())
    return known + [m for m in generic_figures(doc, skip) if m.name not in names]


def _iv(values: Sequence[float]) -> dict[str, Any]:
    from orchestrator import stats  # scipy: only when summarising, not for every CLI call

    return stats.t_interval(values).to_dict()


def figure_stats(kind: str, per_seed: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Mean and 95 % intervals over seeds: t for values and per-seed rates (and each curve
    point); rates also pooled with Wilson's interval."""
    from orchestrator import stats

    if kind == "rate":
        ks = [int(e["k"]) for e in per_seed]
        ns = [int(e["n"]) for e in per_seed]
        iv = _iv([k / n for k, n in zip(ks, ns, strict=True)])
        return {"mean": iv["mean"], "interval": iv,
                "pooled": stats.pooled_rate(ks, ns).to_dict()}
    if kind == "curve":
        xs = sorted({float(x) for e in per_seed for x, _y in e["points"]})
        points = []
        for x in xs:
            ys = [float(y) for e in per_seed for px, y in e["points"] if float(px) == x]
            iv = _iv(ys)
            points.append({"x": x, "values": ys, "mean": iv["mean"], "interval": iv})
        return {"points": points}
    iv = _iv([float(e["value"]) for e in per_seed])
    return {"mean": iv["mean"], "interval": iv}


def _group(groups: dict[tuple[str, str, str], dict[str, Any]], t: TrialSpec, stage: str,
           name: str, kind: str) -> dict[str, Any]:
    return groups.setdefault((t.grid_label, stage, name), {
        "id": f"{stage}:{name}", "stage": stage, "name": name, "kind": kind,
        "grid": dict(t.grid), "grid_label": t.grid_label, "per_seed": []})


def completion_groups(trials: Sequence[TrialSpec], results: Mapping[str, Mapping[str, Any]]
                      ) -> dict[tuple[str, str, str], dict[str, Any]]:
    """Each stage's success over the finished trials that reached it (failures included);
    ``stack:started`` too when some trial's stack did not come up."""
    groups: dict[tuple[str, str, str], dict[str, Any]] = {}
    finished = [(t, results.get(t.trial_id) or {}) for t in trials]
    finished = [(t, r) for t, r in finished if r.get("status") in ("done", "failed")]
    stack_failed = any(r.get("failed_stage") == "stack" for _t, r in finished)
    for t, r in finished:
        rows = [("stack", "started", r.get("failed_stage") != "stack")] if stack_failed else []
        for stage in t.stages:
            st = (r.get("stages") or {}).get(stage)
            if isinstance(st, dict):
                rows.append((stage, "completed", st.get("status") == "done"))
        for stage, name, ok in rows:
            _group(groups, t, stage, name, "rate")["per_seed"].append(
                {"trial_id": t.trial_id, "seed": t.seed, "k": int(ok), "n": 1,
                 "rate": float(ok)})
    return groups


def summarise_figures(trials: Sequence[TrialSpec], results: Mapping[str, Mapping[str, Any]],
                      docs: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per grid point, stage and figure: the values over seeds, their mean and intervals.

    Stage completion counts every finished trial that reached the stage; a stage's own
    figures count every trial in which that stage completed, even if a later stage failed
    (dropping those would select the earlier stage's figures by the later stage's luck).
    """
    groups = completion_groups(trials, results)
    for t in trials:
        r = results.get(t.trial_id) or {}
        for stage in t.stages:
            doc = (docs.get(t.trial_id) or {}).get(stage)
            st = (r.get("stages") or {}).get(stage) or {}
            if not isinstance(doc, dict) or st.get("status") != "done":
                continue
            for m in extract(stage, doc):
                g = _group(groups, t, stage, m.name, m.kind)
                if g["kind"] != m.kind:
                    continue
                e: dict[str, Any] = {"trial_id": t.trial_id, "seed": t.seed}
                if m.kind == "rate":
                    e.update(k=m.k, n=m.n, rate=m.per_seed())
                elif m.kind == "curve":
                    e["points"] = m.per_seed()
                else:
                    e["value"] = m.value
                g["per_seed"].append(e)
    stage_at = {s: i for t in trials for i, s in enumerate(t.stages)}
    grid_at: dict[str, int] = {}
    name_at: dict[tuple[str, str], int] = {}
    for label, stage, name in groups:
        grid_at.setdefault(label, len(grid_at))
        name_at.setdefault((stage, name), len(name_at))
    out = []
    for _key, g in sorted(groups.items(), key=lambda kv: (
            stage_at.get(kv[0][1], -1), name_at[kv[0][1:]], grid_at[kv[0][0]])):
        g.update(figure_stats(g["kind"], g["per_seed"]))
        out.append(g)
    return out


def trial_figures(stages: Sequence[str], docs: Mapping[str, Any]) -> dict[str, Any]:
    """One trial's figure values by ``stage:name``."""
    out: dict[str, Any] = {}
    for stage in stages:
        doc = docs.get(stage)
        if isinstance(doc, dict):
            for m in extract(stage, doc):
                out[f"{stage}:{m.name}"] = (
                    {"k": m.k, "n": m.n, "rate": m.per_seed()} if m.kind == "rate"
                    else m.per_seed())
    return out
