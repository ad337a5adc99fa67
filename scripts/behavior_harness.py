"""In-process harness for the imitation behaviours: World (sim) + Controller, no bus.

Tunes and measures force_control's grasp / release / push (services/force_control/
behaviors.py) on simple convex objects. The "perceived" centre and extent are the object's
ground-truth bounding box plus optional noise (perception is not in the loop here); success
is judged on ground truth (sim.world.lifted, object poses). Objects are written as URDFs
under /tmp with the size, mass and friction asked for.

    .venv/bin/python scripts/behavior_harness.py grasp --shape sphere --trials 10 --noise 0.01
    .venv/bin/python scripts/behavior_harness.py fig8 --shape sphere
    .venv/bin/python scripts/behavior_harness.py push --shape sphere --rho 0,0.25,0
    .venv/bin/python scripts/behavior_harness.py reach --shape cube --size 0.05,0.05,0.05
    .venv/bin/python scripts/behavior_harness.py detour --shape cube --size 0.05,0.05,0.05
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from services.force_control.activity import ActivityKind
from services.force_control.config import ForceControlConfig
from services.force_control.controller import Controller
from services.force_control.kinematics import Kinematics, RobotSpec
from services.sim.config import SimConfig
from services.sim.objects import write_shape
from services.sim.world import World

OUT = Path(tempfile.gettempdir()) / "scaffold_behavior_objects"


def object_urdf(shape: str, size: list[float], mass: float = 0.1, friction: float = 0.6,
                lying: bool = False) -> Path:
    """The sim's own URDF for a shape spec (services.sim.objects.write_shape), under /tmp."""
    spec = {"shape": shape, "size": size, "mass": mass, "lying": lying, "friction": friction}
    return write_shape(spec, shape, OUT)[1]


SHAPES = {
    "sphere": ("sphere", [0.04]),
    "cylinder": ("cylinder", [0.035, 0.13]),
    "cylinder_lying": ("cylinder", [0.035, 0.13]),
    "box": ("box", [0.07, 0.07, 0.07]),
    "cube": ("box", [0.06, 0.06, 0.06]),
}


class Harness:
    def __init__(self, fc: ForceControlConfig | None = None) -> None:
        self.world = World(SimConfig(camera_rate_hz=0.0))
        self.kin = Kinematics(RobotSpec.from_robot_model())
        self.ctl = Controller(self.kin, fc or ForceControlConfig())
        self.q = self.ctl.tick(self.world.state.to_msg())

    def tick(self) -> None:
        s = self.world.step(self.q)
        self.q = self.ctl.tick(s.to_msg())

    def run(self, kind: ActivityKind, params: dict, max_s: float = 60.0) -> dict:
        box: dict = {}
        self.ctl.start(kind, params, lambda r, e: box.update(r=r, e=e))
        t_end = self.world.t + max_s
        while not box and self.world.t < t_end:
            self.tick()
        if not box:
            raise TimeoutError(kind)
        if box["e"] is not None:
            raise box["e"]
        return box["r"]

    def settle(self, s: float) -> None:
        for _ in range(int(s / self.world.cfg.dt)):
            self.tick()

    def reset(self, seed: int = 0) -> None:
        self.world.reset(seed)
        self.q = self.ctl.tick(self.world.state.to_msg())

    def spawn(self, name: str, xy: tuple[float, float] = (0.0, 0.0), yaw: float = 0.0,
              mass: float = 0.1, friction: float = 0.6, size: list[float] | None = None,
              ) -> int:
        shape, default = SHAPES[name]
        path = object_urdf(shape, size or default, mass, friction, lying=name.endswith("lying"))
        return self.world.spawn(str(path), xy, yaw)["id"]

    def box_of(self, oid: int) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth AABB centre and size (stands in for the perceived ones)."""
        uid = self.world.objects[oid].uid
        lo, hi = (np.array(v) for v in self.world.physics.getAABB(uid, -1))
        return (lo + hi) / 2, hi - lo

    def behave(self, behavior: str, oid: int, rho: np.ndarray, noise: float = 0.0,
               rng: np.random.Generator | None = None) -> dict:
        c, ext = self.box_of(oid)
        if noise > 0 and rng is not None:
            c = c + rng.uniform(-noise, noise, 3)
        r = self.run(ActivityKind.BEHAVIOR, {"behavior": behavior, "center": c, "extent": ext,
                                             "rho_f": np.asarray(rho, dtype=float)})
        c1, _ = self.box_of(oid)
        r["obj_before"], r["obj_after"] = c, c1
        r["obj_error_m"] = float(np.linalg.norm(c1 - (c + rho)))
        return r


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


def in_view(p: np.ndarray, cfg: SimConfig | None = None) -> bool:
    """What perception can see of a point (ground truth): the sim's own rule
    (services.sim.tutor.visible_mask: the camera's frustum and the watched volume over the
    table; an object on the floor is outside it)."""
    from services.common.geometry import look_at
    from services.sim.tutor import visible_mask

    cfg = cfg or SimConfig()
    pose = look_at(np.array(cfg.camera_eye), np.array(cfg.camera_target))
    return bool(visible_mask(np.asarray(p, dtype=float)[None, :], cfg, pose)[0])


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


def main() -> None:
    ap = argparse.ArgumentParser()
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
    a = ap.parse_args()
    over = {k: float(v) for k, v in (kv.split("=") for kv in a.set)}
    h = Harness(ForceControlConfig(**over))
    if a.size:
        SHAPES[a.shape] = (SHAPES[a.shape][0], [float(v) for v in a.size.split(",")])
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
