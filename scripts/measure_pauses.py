"""Pause detection on real perceived tracks: the sim's tutor, its range camera, perception.

In-process (no bus): a World plays a demonstration with its tutor; every 1/30 s of sim time
a range frame goes through the perception pipeline (calibrated with the sim camera's true
pose: this measures segmentation, not calibration); the moved object's perceived track is
segmented by services/imitation/pauses.py and compared with the tutor's true pauses. The
arm first moves to scene.WATCH_ARM_Q: at its home pose it hides objects lifted on the far
side of the table from the camera.
Run: ``python scripts/measure_pauses.py [--seeds N] [--json]``.
"""

from __future__ import annotations

import numpy as np

from bench.cli import bench_main
from services.common import robot_model as rm
from services.common.geometry import look_at
from services.contracts.demo import load_demo, spawn_requests
from services.contracts.scene import WATCH_ARM_Q
from services.evaluation.random_demos import random_demo
from services.imitation.pauses import match_pauses, segment
from services.perception.config import PerceptionConfig
from services.perception.core import PerceptionCore
from services.sim.config import SimConfig
from services.sim.world import World

RATE_HZ = 30.0


def perceived_track(world: World, core: PerceptionCore, demo: dict, seed: int) -> dict:
    world.reset(seed)
    ids = [world.spawn(r["object"], r["xy"], 0.0, r.get("shape"))["id"]
           for r in spawn_requests(demo)]
    watch = np.concatenate([WATCH_ARM_Q, rm.HOME_Q[rm.N_ARM:]])
    for _ in range(600):  # the arm swings out of the tutor's and the camera's way (2.5 s)
        world.step(watch)
    core.set_calibration(core.fit)
    world.tutor.play(world, demo, ids[0], seed=seed)
    every = int(round(1.0 / (RATE_HZ * world.cfg.dt)))
    t, pos, vis = [], [], []
    first: np.ndarray | None = None
    track_id: int | None = None
    while world.tutor.active:
        for _ in range(every):
            world.step()
            if not world.tutor.active:
                break
        core.process(world.render())
        objs = core.message()["objects"]
        if track_id is None and objs:  # the demo's object: nearest the tutor's start
            start = world.tutor.records[0]["position"] if first is None else first
            first = start
            track_id = min(objs, key=lambda o: np.linalg.norm(o["center"] - start))["id"]
        o = next((o for o in objs if o["id"] == track_id), None)
        t.append(world.t)
        if o is None:
            pos.append(pos[-1] if pos else np.zeros(3))
            vis.append(False)
        else:
            pos.append(np.asarray(o["center"], dtype=float))
            vis.append(bool(o["visible"]))
    return {"t": np.array(t), "position": np.array(pos), "visible": np.array(vis),
            "truth": world.tutor.result["pauses"]}


def run(n_seeds: int = 6) -> dict:
    cfg = SimConfig(camera_rate_hz=0.0)
    core = PerceptionCore(PerceptionConfig())
    core.set_calibration({"transform": look_at(cfg.camera_eye, cfg.camera_target),
                          "rms_m": 0.0})
    cases = [("fig8", load_demo("fig8"), 0)]
    for s in range(n_seeds):
        cases += [(f"random_{s}_pauses", random_demo(s, True), s),
                  (f"random_{s}_continuous", random_demo(s, False), s)]
    out = []
    with World(cfg) as world:
        for name, demo, seed in cases:
            tr = perceived_track(world, core, demo, seed)
            seg = segment(tr["t"], tr["position"], tr["visible"])
            m = match_pauses([(p["t0"], p["t1"]) for p in seg["pauses"]],
                             [(p["t0"], p["t1"]) for p in tr["truth"]])
            out.append({"demo": name, "f1": m["f1"], "n_true": m["n_true"],
                        "n_detected": m["n_detected"],
                        "n_subgoals": len(seg["subgoals"]),
                        "goal_visible": bool(seg["subgoals"][-1]["visible"]),
                        "fallback": seg["fallback"] is not None})
    withp = [r["f1"] for r in out if not r["demo"].endswith("continuous")]
    return {"cases": out, "mean_f1_with_pauses": float(np.mean(withp)),
            "false_subgoals_continuous": int(sum(
                r["n_subgoals"] - 1 for r in out if r["demo"].endswith("continuous")
                and not r["fallback"]))}


def describe(res: dict) -> list[str]:
    lines = [f"{r['demo']:<24} F1 {r['f1']:.2f}  detected {r['n_detected']} of"
             f" {r['n_true']} true pauses, {r['n_subgoals']} sub-goals"
             f"{' (fallback)' if r['fallback'] else ''},"
             f" goal {'visible' if r['goal_visible'] else 'hidden'}" for r in res["cases"]]
    return lines + [f"mean F1 with pauses {res['mean_f1_with_pauses']:.3f}; false sub-goals "
                    f"in continuous demos {res['false_subgoals_continuous']}"]


def main(argv: list[str] | None = None) -> int:
    return bench_main("scripts.measure_pauses", __doc__, argv,
                      lambda ap: ap.add_argument("--seeds", type=int, default=6),
                      lambda a: run(a.seeds), describe)


if __name__ == "__main__":
    raise SystemExit(main())
