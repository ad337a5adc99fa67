"""Manipulation quality of the behaviours: release drift, in-palm slip, roll-off after release.

The sim world (services/sim/world.py, pybullet DIRECT) and the force_control Controller in
one process, no bus: the controller is ticked against the world as the unit tests do. Per
object kind (ball, cube, upright and lying cylinder; size, mass and friction drawn from
services/evaluation/random_demos.py's ranges, seeded per trial) one trial is: grasp from the table
and lift, carry while held, release onto the table (the demonstrations' put-down). The
behaviours get the object's true box (plus seeded noise) as its perceived one; every figure
is judged on ground truth.

- release drift: the object's true centre when the hand begins to open (where the hand set
  it) against its true centre 1 s after the release has ended (the hand has left);
- in-palm slip: the object's true position in the palm frame at the end of the grasp's
  closing against the end of the carry;
- rolled off: the share of releases after which the object leaves the table top or moves
  more than 3 cm from where it was set.

Held means the world's ground truth (World.lifted): raised >= 5 cm and touching the hand
only. An object carried pinched against the wrist (the flange is an arm link, with no touch
sensing) is not held, but is counted apart (``wrist_after_lift``), as is any object raised
off the table whatever holds it (``raised_after_lift``), so a drop and a wrist pinch read
differently.

Placement: ``--place reach`` (default) draws the object's centre uniformly from
services/contracts/scene.REACH_POLYGON, as the random demos draw a demonstration's start
(the table area the arm was measured to reach with the behaviours' hand pose); ``--place
spot`` is the earlier draw, spot + U(-4, 8) cm x U(-10, 10) cm, more than half of whose
centres lie outside that polygon (near and to the left, where the elbow limit bites).
``--shapes explore`` runs the exploration stage's objects (orchestrator/stages/explore.py
SHAPES: a 3.5 cm ball, 3 x 10 cm cylinders, a 5 cm cube) placed as that stage does (spot
+- 5 cm, yaw U(0, 180) deg) instead of the random demos' draws.

    python -m bench.manipulation [--trials 10] [--seed0 0] [--kinds ball,cube] [--json]
        [--place reach|spot] [--shapes demo|explore]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb

from services.contracts import scene
from services.evaluation import random_demos
from services.force_control.activity import ActivityKind
from services.force_control.controller import Controller
from services.force_control.kinematics import Kinematics, RobotSpec
from services.sim.config import SimConfig
from services.sim.world import World

ROLL_OFF_M = 0.03  # a release that leaves the object farther than this from where it was set
AFTER_S = 1.0  # drift is read this long after the hand has left
NOISE_M = 0.005  # perceived-centre noise (uniform, per axis)
LIFT_M = 0.15
RAISED_M = 0.05  # raised this far above its rest (World.lifted's height)
EXPLORE_JITTER_M = 0.05  # orchestrator/stages/explore.py ExploreConfig.xy_jitter_m


def explore_shapes() -> dict[str, dict[str, Any]]:
    """The exploration stage's objects by name (imported: that stage owns them)."""
    from orchestrator.stages.explore import SHAPES, shape_name

    return {shape_name(s): dict(s) for s in SHAPES}


def place(rng: np.random.Generator, how: str) -> tuple[float, float]:
    """An object's xy offset from the sim's spot (see the module docstring)."""
    if how == "spot":
        return float(rng.uniform(-0.04, 0.08)), float(rng.uniform(-0.10, 0.10))
    poly = scene.REACH_POLYGON
    cand = rng.uniform(poly.min(axis=0), poly.max(axis=0), size=(random_demos.TRIES, 2))
    xy = cand[int(np.argmax(scene.reachable(cand)))] - np.asarray(scene.OBJECT_SPOT)
    return float(xy[0]), float(xy[1])


class Bench:
    """World + Controller ticked together; phase changes of the running behaviour recorded."""

    def __init__(self, data_dir: Path) -> None:
        self.world = World(SimConfig(camera_rate_hz=0.0), data_dir=data_dir)
        self.kin = Kinematics(RobotSpec.from_robot_model())
        self.ctl = Controller(self.kin)
        self.q = self.ctl.tick(self.world.state.to_msg())
        self.uid = -1
        self.marks: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def close(self) -> None:
        self.world.close()
        self.kin.close()

    def tick(self) -> None:
        s = self.world.step(self.q)
        self.q = self.ctl.tick(s.to_msg())

    def settle(self, s: float) -> None:
        for _ in range(int(round(s / self.world.cfg.dt))):
            self.tick()

    def reset(self, seed: int) -> None:
        self.world.reset(seed)
        self.q = self.ctl.tick(self.world.state.to_msg())

    def centre(self) -> np.ndarray:
        lo, hi = self.world.physics.getAABB(self.uid, -1)
        return (np.array(lo) + np.array(hi)) / 2

    def in_palm(self) -> np.ndarray:
        """The object's true centre in the palm frame."""
        p, q = self.world.palm_pose()
        R = np.array(pb.getMatrixFromQuaternion(q)).reshape(3, 3)
        return R.T @ (self.centre() - p)

    def behave(self, behavior: str, rho: np.ndarray, rng: np.random.Generator,
               max_s: float = 40.0) -> dict:
        """Run one behaviour; ``marks[phase]`` = (true centre, in-palm) when a phase begins
        and ``marks["end:" + phase]`` when it ends."""
        lo, hi = (np.array(v) for v in self.world.physics.getAABB(self.uid, -1))
        c = (lo + hi) / 2 + rng.uniform(-NOISE_M, NOISE_M, 3)
        box: dict = {}
        act = self.ctl.start(ActivityKind.BEHAVIOR,
                             {"behavior": behavior, "center": c, "extent": hi - lo,
                              "rho_f": np.asarray(rho, dtype=float)},
                             lambda r, e: box.update(r=r, e=e))
        self.marks = {}
        phase = None
        t_end = self.world.t + max_s
        while not box and self.world.t < t_end:
            self.tick()
            ph = getattr(act, "phase", None)
            if ph != phase:
                now = (self.centre(), self.in_palm())
                if phase is not None:
                    self.marks[f"end:{phase}"] = now
                self.marks.setdefault(ph, now)
                phase = ph
        if not box:
            raise TimeoutError(behavior)
        if box["e"] is not None:
            raise box["e"]
        return box["r"]

    def touching(self) -> set[str]:
        return set(self.world.lifted(next(iter(self.world.objects)))["touching"])

    def hold_state(self) -> tuple[bool, bool, bool]:
        """(held by the hand alone, raised off the table by anything, wrist touching)."""
        st = self.world.lifted(next(iter(self.world.objects)))
        touching = set(st["touching"])
        raised = st["lift_height_m"] >= RAISED_M and not touching & {"table", "floor"}
        wrist = any(t.startswith("robot:") for t in touching)
        return bool(st["lifted"]), bool(raised), wrist


def trial(b: Bench, kind: str, seed: int, place_how: str = "reach",
          shapes: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """Grasp-lift, carry, release one seeded object; the figures of this trial."""
    if shapes is None:
        rng = np.random.default_rng([seed, random_demos.KINDS.index(kind)])
        spec = random_demos.random_object(rng, kind)
        b.reset(seed)
        xy = place(rng, place_how)
        yaw = 0.0  # unrotated, as the random demos place their objects
    else:
        rng = np.random.default_rng([seed, list(shapes).index(kind), 0xE4])
        spec = shapes[kind]
        b.reset(seed)
        xy = tuple(float(v) for v in rng.uniform(-EXPLORE_JITTER_M, EXPLORE_JITTER_M, 2))
        yaw = float(rng.uniform(0.0, 180.0))
    b.uid = b.world.objects[b.world.spawn(kind, xy, yaw, shape=spec)["id"]].uid
    b.settle(0.3)
    rest = b.centre()
    out: dict[str, Any] = {"kind": kind, "seed": seed, "size": spec["size"],
                           "mass": spec["mass"], "friction": spec.get("friction"),
                           "xy": [round(v, 3) for v in xy]}
    b.behave("grasp", np.array([0.0, 0.0, LIFT_M]), rng)
    start = b.marks.get("carry")  # the closing has ended, the lift begins
    carry = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.12, 0.12),
                      rng.uniform(-0.03, 0.05)])
    if "close" in b.marks and "end:close" in b.marks:
        # how far the closing fingers moved the object (config bh_close_shift_m estimates it)
        out["close_shift"] = np.round(b.marks["end:close"][0] - b.marks["close"][0],
                                      4).tolist()
    held, raised, wrist = b.hold_state()
    out.update(held_after_lift=held, raised_after_lift=raised, wrist_after_lift=wrist)
    if held:
        b.behave("grasp", carry, rng)
        held = b.world.lifted(next(iter(b.world.objects)))["lifted"]
    out["held_after_carry"] = bool(held)
    if start is not None and held:
        out["slip_m"] = float(np.linalg.norm(b.in_palm() - start[1]))
    if not held:
        return out
    c = b.centre()
    down = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rest[2] - c[2]])
    goal = c + down
    t0 = b.world.t
    r = b.behave("release", down, rng)
    release_s = b.world.t - t0
    set_at = b.marks.get("open", (b.centre(), None))[0]
    b.settle(AFTER_S)
    end = b.centre()
    on_table = bool(end[2] > scene.TABLE_TOP_Z and "table" in b.touching())
    drift = float(np.linalg.norm(end - set_at))
    out.update({"in_hand_after_release": bool(r["in_hand_after"]),
                "hand_left": "hand" not in b.touching(), "drift_m": drift,
                "drift_xy_m": float(np.linalg.norm((end - set_at)[:2])),
                "drop_m": float(set_at[2] - end[2]),
                "goal_error_m": float(np.linalg.norm(end - goal)),
                "on_table": on_table, "rolled_off": bool(not on_table or drift > ROLL_OFF_M),
                "release_s": float(release_s)})
    return out


def _stats(v: list[float]) -> dict[str, float | int]:
    a = np.asarray(v, dtype=float)
    if not len(a):
        return {"n": 0}
    return {"n": int(len(a)), "mean": round(float(a.mean()), 4),
            "median": round(float(np.median(a)), 4), "max": round(float(a.max()), 4)}


def _cm(st: dict[str, float | int]) -> str:
    return f"{100 * st['mean']:.1f}/{100 * st['max']:.1f}" if st["n"] else "-"


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per-kind figures over the trials (releases only where the carry still held)."""
    rel = [r for r in rows if "drift_m" in r]
    return {"trials": len(rows),
            "held_after_lift": sum(r["held_after_lift"] for r in rows),
            "held_after_carry": sum(r["held_after_carry"] for r in rows),
            "raised_after_lift": sum(r.get("raised_after_lift", False) for r in rows),
            "wrist_after_lift": sum(r.get("wrist_after_lift", False) for r in rows),
            "releases": len(rel),
            "release_drift_m": _stats([r["drift_m"] for r in rel]),
            "release_drop_m": _stats([r["drop_m"] for r in rel]),
            "goal_error_m": _stats([r["goal_error_m"] for r in rel]),
            "slip_m": _stats([r["slip_m"] for r in rows if "slip_m" in r]),
            "rolled_off_rate": round(sum(r["rolled_off"] for r in rel) / len(rel), 3)
            if rel else None,
            "release_s": _stats([r["release_s"] for r in rel])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench.manipulation")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed0", type=int, default=0, help="first seed (development: < 100)")
    ap.add_argument("--kinds", default=None, help="comma-separated (default: all of --shapes)")
    ap.add_argument("--place", choices=("reach", "spot"), default="reach")
    ap.add_argument("--shapes", choices=("demo", "explore"), default="demo",
                    help="the random demos' seeded draws, or the exploration stage's objects")
    ap.add_argument("--rows", action="store_true", help="include every trial's figures")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    shapes = explore_shapes() if args.shapes == "explore" else None
    names = list(shapes) if shapes is not None else list(random_demos.KINDS)
    kinds = [k for k in (args.kinds or ",".join(names)).split(",") if k]
    bad = [k for k in kinds if k not in names]
    if bad:
        ap.error(f"unknown kinds {bad}; choose from {names}")
    seeds = list(range(args.seed0, args.seed0 + args.trials))
    t0 = time.monotonic()
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="bench_manip_") as tmp:
        b = Bench(Path(tmp))
        try:
            for kind in kinds:
                for s in seeds:
                    rows.append(trial(b, kind, s, args.place, shapes))
                    if not args.json:
                        print(json.dumps(rows[-1]), flush=True)
        finally:
            b.close()
    out: dict[str, Any] = {"seeds": [seeds[0], seeds[-1]], "place": args.place,
                           "shapes": args.shapes, "roll_off_m": ROLL_OFF_M,
                           "after_s": AFTER_S, "noise_m": NOISE_M,
                           "kinds": {k: summarise([r for r in rows if r["kind"] == k])
                                     for k in kinds},
                           "wall_s": round(time.monotonic() - t0, 1)}
    if args.rows:
        out["rows"] = rows
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{'kind':>17} {'lift':>5} {'carry':>5} {'wrist':>5} {'drift mean/max cm':>18} "
              f"{'slip mean/max cm':>17} {'rolled off':>10}")
        for k, s in out["kinds"].items():
            d, sl = _cm(s["release_drift_m"]), _cm(s["slip_m"])
            print(f"{k:>17} {s['held_after_lift']:>2}/{s['trials']:<2} "
                  f"{s['held_after_carry']:>2}/{s['trials']:<2} {s['wrist_after_lift']:>5} "
                  f"{d:>18} {sl:>17} {s['rolled_off_rate']!s:>10}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
