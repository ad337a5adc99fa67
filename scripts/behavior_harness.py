"""Tune and measure force_control's grasp / release / push in process (tests/support/physics.py).

The behaviours (services/force_control/behaviors.py) on simple convex objects, written as
URDFs under /tmp with the size, mass and friction asked for. The "perceived" centre and
extent are the object's ground-truth box plus optional noise; success is judged on ground
truth (sim.world.lifted, object poses).

    python -m scripts.behavior_harness grasp --shape sphere --trials 10 --noise 0.01
    python -m scripts.behavior_harness fig8 --shape sphere
    python -m scripts.behavior_harness push --shape sphere --rho 0,0.25,0
    python -m scripts.behavior_harness reach --shape cube --size 0.05,0.05,0.05
    python -m scripts.behavior_harness detour --shape cube --size 0.05,0.05,0.05
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from services.force_control.config import ForceControlConfig
from tests.support.physics import SHAPES, Harness, in_view, object_urdf

__all__ = ["Harness", "in_view"]  # tests/unit/test_force_control_behaviors.py imports them here


def _fmt(r: dict) -> dict:
    out = {}
    for k, v in r.items():
        if isinstance(v, np.ndarray):
            out[k] = np.round(v, 3).tolist()
        elif isinstance(v, float):
            out[k] = round(v, 3)
        else:
            out[k] = v
    return out


def grasp_trials(h: Harness, shape: str, trials: int, noise: float, mass: float,
                 friction: float, lift: float = 0.21, verbose: bool = True,
                 yaw: float = 0.0) -> dict:
    rng = np.random.default_rng(0)
    ok, errs, heights = 0, [], []
    for i in range(trials):
        h.reset(i)
        oid = h.spawn(shape, mass=mass, friction=friction, yaw=yaw)
        h.settle(0.3)
        r = h.behave("grasp", oid, np.array([0.0, 0.0, lift]), noise, rng)
        h.settle(1.0)
        lifted = h.world.lifted(oid)
        good = lifted["lifted"] and lifted["lift_height_m"] >= lift - 0.05
        ok += good
        errs.append(r["obj_error_m"])
        heights.append(lifted["lift_height_m"])
        if verbose:
            print(json.dumps(_fmt({"trial": i, "ok": good, "height": lifted["lift_height_m"],
                                   "touching": lifted["touching"], **{
                                       k: r[k] for k in ("touched", "in_hand_after",
                                                         "final_error_m", "obj_error_m",
                                                         "duration_s")}})), flush=True)
    return {"shape": shape, "mass": mass, "friction": friction, "noise": noise,
            "success": f"{ok}/{trials}", "obj_error_mean_m": round(float(np.mean(errs)), 3),
            "obj_error_max_m": round(float(np.max(errs)), 3),
            "height_min_m": round(float(np.min(heights)), 3)}


def fig8(h: Harness, shape: str, mass: float, friction: float, seed: int = 0,
         noise: float = 0.0) -> list[dict]:
    """The Fig. 8 sequence: lift 21, up 13 + left 9, right 21, put down, push off."""
    rng = np.random.default_rng(seed)
    h.reset(seed)
    oid = h.spawn(shape, mass=mass, friction=friction)
    h.settle(0.3)
    rows = []
    steps = [("grasp", [0.0, 0.0, 0.21]), ("grasp", [0.0, 0.09, 0.13]),
             ("grasp", [0.0, -0.21, 0.0]), ("release", None), ("push", [0.0, 0.30, 0.0])]
    for b, rho in steps:
        c, ext = h.box_of(oid)
        if rho is None:  # put down: come down to the table below the current centre
            rho = [0.0, 0.0, -(c[2] - ext[2] / 2)]
        r = h.behave(b, oid, np.array(rho), noise, rng)
        h.settle(1.5)
        c1, _ = h.box_of(oid)
        rows.append(_fmt({"seed": seed, "behavior": b, "rho_f": rho,
                          "skipped_initial": r["skipped_initial"],
                          "in_hand_after": r["in_hand_after"], "final_error_m":
                          r["final_error_m"], "obj_before": r["obj_before"], "obj_after": c1,
                          "obj_error_m": r["obj_error_m"]}))
        print(json.dumps(rows[-1]), flush=True)
    return rows


def push_trials(h: Harness, shape: str, rho: np.ndarray, mass: float, friction: float,
                trials: int = 1, noise: float = 0.0, wait_s: float = 4.0) -> list[dict]:
    rng = np.random.default_rng(0)
    rows = []
    for i in range(trials):
        h.reset(i)
        oid = h.spawn(shape, mass=mass, friction=friction)
        h.settle(0.3)
        r = h.behave("push", oid, rho, noise, rng)
        h.settle(wait_s)
        c1, _ = h.box_of(oid)
        rows.append(_fmt({"trial": i, "rho_f": rho, "touched": r["touched"],
                          "obj_before": r["obj_before"], "obj_after": c1,
                          "on_table": bool(c1[2] > 0), "in_view": in_view(c1),
                          "final_error_m": r["final_error_m"],
                          "duration_s": r["duration_s"]}))
        print(json.dumps(rows[-1]), flush=True)
    return rows


def detour(h: Harness, shape: str, mass: float, friction: float, seed: int = 0) -> list[dict]:
    """Carry an object over a 12 cm upright obstacle 14 cm to its left: lift, across, put down."""
    h.reset(seed)
    oid = h.spawn(shape, mass=mass, friction=friction)
    obstacle = object_urdf("box", [0.04, 0.10, 0.12], 0.5, 0.6)
    ob = h.world.spawn(str(obstacle), (0.0, 0.14))["id"]
    h.settle(0.3)
    rows = []
    for b, rho in [("grasp", [0.0, 0.0, 0.20]), ("grasp", [0.0, 0.28, 0.0]), ("release", None)]:
        c, ext = h.box_of(oid)
        if rho is None:
            rho = [0.0, 0.0, -(c[2] - ext[2] / 2)]
        r = h.behave(b, oid, np.array(rho))
        h.settle(1.0)
        c1, _ = h.box_of(oid)
        oc, _ = h.box_of(ob)
        rows.append(_fmt({"behavior": b, "rho_f": rho, "skipped_initial": r["skipped_initial"],
                          "in_hand_after": r["in_hand_after"], "obj_after": c1,
                          "obj_error_m": r["obj_error_m"], "obstacle": oc}))
        print(json.dumps(rows[-1]), flush=True)
    return rows


def reach(h: Harness, shape: str, mass: float, friction: float) -> None:
    """Carry the object (grasped at the default spot, lifted 15 cm) to lateral/vertical offsets."""
    for dy, dz in [(0.3, 0.0), (0.4, 0.0), (-0.3, 0.0), (-0.4, 0.0), (0.0, 0.2), (0.0, 0.3),
                   (0.0, -0.1), (0.2, 0.2), (-0.2, 0.2)]:
        h.reset(0)
        oid = h.spawn(shape, mass=mass, friction=friction)
        h.settle(0.3)
        h.behave("grasp", oid, np.array([0.0, 0.0, 0.15]))
        r = h.behave("grasp", oid, np.array([0.0, dy, dz]))
        h.settle(0.5)
        print(json.dumps(_fmt({"dy": dy, "dz": dz, "in_hand_after": r["in_hand_after"],
                               "final_error_m": r["final_error_m"],
                               "obj_error_m": r["obj_error_m"], "obj_after": r["obj_after"],
                               "lifted": h.world.lifted(oid)["lifted"]})), flush=True)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m scripts.behavior_harness")
    ap.add_argument("mode", choices=("grasp", "fig8", "push", "reach", "detour"))
    ap.add_argument("--shape", default="sphere", choices=sorted(SHAPES))
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--mass", type=float, default=0.1)
    ap.add_argument("--friction", type=float, default=0.6)
    ap.add_argument("--rho", default="0,0.3,0")
    ap.add_argument("--yaw", type=float, default=0.0)
    ap.add_argument("--size", default="", help="comma-separated sizes (m), else the default")
    ap.add_argument("--set", action="append", default=[], help="ForceControlConfig key=value")
    a = ap.parse_args(argv)
    over = {k: float(v) for k, v in (kv.split("=") for kv in a.set)}
    h = Harness(ForceControlConfig(**over))
    if a.size:
        h.shapes[a.shape] = (h.shapes[a.shape][0], [float(v) for v in a.size.split(",")])
    if a.mode == "grasp":
        print(json.dumps(grasp_trials(h, a.shape, a.trials, a.noise, a.mass, a.friction,
                                      yaw=a.yaw)))
    elif a.mode == "fig8":
        for seed in range(a.trials):
            fig8(h, a.shape, a.mass, a.friction, seed, a.noise)
    elif a.mode == "push":
        rho = np.array([float(v) for v in a.rho.split(",")])
        push_trials(h, a.shape, rho, a.mass, a.friction, a.trials, a.noise)
    elif a.mode == "detour":
        detour(h, a.shape, a.mass, a.friction)
    else:
        reach(h, a.shape, a.mass, a.friction)


if __name__ == "__main__":
    main()
