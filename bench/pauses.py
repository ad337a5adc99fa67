"""Pause F1 of the segmenter on synthetic tracks of the realistic tutor, per seed.

``python -m bench.pauses --seeds 100-299 [--hand] --json``: for each seed, the tutor model of
services/imitation/synthetic.py (tremor, pace x0.7-1.3, pauses 0.5-1.5 s, hesitations that
are not pauses, 30 Hz camera with noise, dropped frames and occlusion shifts; ``--hand`` its
hand's offset) plays fig8 and that seed's random demo; the segmenter's pauses are matched to
the true ones (F1). Also: hesitations taken for pauses, and sub-goals found in the same random
demos shown continuously (there should be none). No sim: the tracks are synthetic.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from orchestrator.sweep import parse_seeds
from services.contracts.demo import load_demo
from services.evaluation.random_demos import random_demo
from services.imitation import synthetic as sy
from services.imitation.pauses import PauseParams, match_pauses, segment


def _overlap(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return min(a[1], b[1]) > max(a[0], b[0])


def score(track: sy.Track, params: PauseParams) -> tuple[float, int]:
    """(F1 against the true pauses, detected pauses that overlap only a hesitation)."""
    out = segment(track.t, track.position, track.visible, params)
    det = [(q["t0"], q["t1"]) for q in out["pauses"]]
    true = [(a, b) for a, b, _ in track.pauses]
    taken = sum(1 for d in det if any(_overlap(d, h) for h in track.hesitations)
                and not any(_overlap(d, t) for t in true))
    return float(match_pauses(det, true)["f1"]), taken


def run(seeds: list[int], hand: bool, params: PauseParams | None = None) -> dict[str, Any]:
    p = params or PauseParams()
    model = sy.TutorModel(hand=hand)
    fig8 = load_demo("fig8")
    per_seed, taken, n_hes, false_sub = [], 0, 0, 0
    for s in seeds:
        f1s = []
        for demo in (fig8, random_demo(s, True)):
            tr = sy.demo_track(demo, model, s)
            f1, h = score(tr, p)
            f1s.append(f1)
            taken += h
            n_hes += len(tr.hesitations)
        per_seed.append({"seed": s, "value": float(np.mean(f1s))})
        cont = sy.demo_track(random_demo(s, False), model, s)
        out = segment(cont.t, cont.position, cont.visible, p)
        false_sub += sum(q["kind"] == "subgoal" for q in out["pauses"])
    vals = np.array([r["value"] for r in per_seed])
    return {"hand": hand, "n_seeds": len(seeds), "f1_mean": float(vals.mean()),
            "seeds_below_1": int((vals < 1).sum()), "hesitations_taken": taken,
            "hesitations": n_hes, "false_subgoals_continuous": int(false_sub),
            "per_seed": per_seed}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.pauses", description=__doc__)
    ap.add_argument("--seeds", type=parse_seeds, default=parse_seeds("100-299"))
    ap.add_argument("--hand", action="store_true", help="with the tutor's hand")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    res = run(args.seeds, args.hand)
    if args.json:
        sys.stdout.write(json.dumps(res) + "\n")
    else:
        print(f"pause F1 {res['f1_mean']:.4f} over {res['n_seeds']} seeds (hand {args.hand}); "
              f"{res['seeds_below_1']} below 1; hesitations taken {res['hesitations_taken']}/"
              f"{res['hesitations']}; false sub-goals when continuous "
              f"{res['false_subgoals_continuous']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
