"""Planner benchmark: seconds to plan the paper's 5-sub-goal imitation (Fig. 8, Table I).

The effect model is an EffectModel learned from 40 synthetic samples per behaviour
(services/imitation/synthetic.py: grasp carries, release drops, a hard push rolls a ball off);
the state is one ball, the goals the Fig. 8 sub-goals (lift 21 cm; up 13 and left 9; right 21;
put down; out of view). Timed: imitation through all five sub-goals, emulation of the last,
and imitation with a two-object state (the planner tries every behaviour on every object).
Run: ``python -m bench.planner [--repeats R] [--json]``.
"""

from __future__ import annotations

import platform
import time

import numpy as np

from bench.cli import bench_main
from services.contracts.state import POS, goal_state
from services.imitation import synthetic as sy
from services.imitation.planner import PlannerParams, plan
from services.models.effects import EffectModel

GOAL_S = 0.5
FIG8 = [(0.0, -0.03, 0.21), (0.0, 0.09, 0.13), (0.0, -0.21, 0.05)]


def fig8_goals(s0: np.ndarray, obj: int = 0) -> list[np.ndarray]:
    p = s0[obj, POS].copy()
    pts = [p + np.cumsum(FIG8[: i + 1], axis=0)[-1] for i in range(3)]
    down = np.r_[pts[-1][:2], p[2]]
    return ([goal_state(s0, obj, q, True) for q in pts] + [goal_state(s0, obj, down, True),
                                                            goal_state(s0, obj, down, False)])


def _time(fn, repeats: int) -> tuple[np.ndarray, dict]:  # noqa: ANN001
    out: dict = {}
    ts = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        out = fn(i)
        ts[i] = time.perf_counter() - t0
    return ts, out


def run(repeats: int = 10) -> dict:
    t0 = time.perf_counter()
    model = EffectModel().fit(*sy.samples(40, seed=1))
    fit_s = time.perf_counter() - t0
    s1 = sy.features("sphere")[None, :]
    s2 = np.vstack([s1, sy.features("box", (0.6, 0.2))])
    cases = {
        "imitation_5_subgoals": lambda i: plan(model, s1, fig8_goals(s1), "imitation",
                                               params=PlannerParams(seed=i)),
        "emulation": lambda i: plan(model, s1, fig8_goals(s1)[-1:], "emulation",
                                    params=PlannerParams(seed=i)),
        "imitation_5_subgoals_2_objects": lambda i: plan(model, s2, fig8_goals(s2), "imitation",
                                                         params=PlannerParams(seed=i)),
    }
    table = {}
    for name, fn in cases.items():
        fn(0)  # warm-up
        ts, out = _time(fn, repeats)
        table[name] = {"mean_s": float(ts.mean()), "max_s": float(ts.max()),
                       "feasible": out["feasible"],
                       "behaviors": [s["behavior"] for s in out["plan"]],
                       "params_cm": [s["params_cm"] for s in out["plan"]]}
    worst = table["imitation_5_subgoals"]["max_s"]
    return {
        "bench": "planner", "repeats": repeats, "model_fit_s": fit_s,
        "n_train_per_behavior": 40, "cases": table, "goal_s": GOAL_S,
        "meets_goal": worst <= GOAL_S and table["imitation_5_subgoals"]["feasible"],
        "machine": {"python": platform.python_version(), "cpu": platform.processor() or "?"},
    }


def describe(out: dict) -> list[str]:
    lines = [f"planner: effect model fit on {out['n_train_per_behavior']} samples per"
             f" behaviour in {out['model_fit_s']:.2f} s",
             f"{'case':<34}{'mean s':>9}{'max s':>9}  plan"]
    for k, v in out["cases"].items():
        steps = ", ".join(f"{b} {tuple(p)}" for b, p in zip(v["behaviors"], v["params_cm"],
                                                            strict=True))
        lines.append(f"{k:<34}{v['mean_s']:>9.3f}{v['max_s']:>9.3f}  "
                     f"{'' if v['feasible'] else '(infeasible) '}{steps}")
    lines.append(f"goal <= {GOAL_S} s for the 5-sub-goal imitation: "
                 f"{'met' if out['meets_goal'] else 'NOT met'}")
    return lines


def main(argv: list[str] | None = None) -> int:
    return bench_main("bench.planner", __doc__, argv,
                      lambda ap: ap.add_argument("--repeats", type=int, default=10),
                      lambda a: run(a.repeats), describe)


if __name__ == "__main__":
    raise SystemExit(main())
