"""In-process guided-grasp harness for tuning: World (sim) + Controller (force_control), no bus.

The same classes the services run, stepped in strict lockstep in one process; the target is
the object's ground-truth body centre (perception is not in the loop here), so use this only
to tune physics and the caregiver; tests/integration/test_guided_grasp.py runs the real stack.
"""

from __future__ import annotations

import argparse
import json
import pickle
import time
from pathlib import Path

import numpy as np

from services.force_control.activity import ActivityKind
from services.force_control.compensation import CompensationModel
from services.force_control.config import ForceControlConfig
from services.force_control.controller import Controller
from services.force_control.kinematics import Kinematics, RobotSpec
from services.sim.caregiver import CaregiverConfig
from services.sim.config import SimConfig
from services.sim.world import World

MODEL = Path("/tmp/scaffold_comp_model.pkl")


class Harness:
    def __init__(self, fc: ForceControlConfig | None = None) -> None:
        self.world = World(SimConfig(camera_rate_hz=0.0))
        self.kin = Kinematics(RobotSpec.from_robot_model())
        self.ctl = Controller(self.kin, fc or ForceControlConfig())
        self.state = self.world.state.to_msg()
        self.q = self.ctl.tick(self.state)
        if MODEL.exists():
            self.ctl.set_compensation(CompensationModel.from_dict(pickle.loads(MODEL.read_bytes())))
        else:
            self.run(ActivityKind.CALIBRATE, {})
            MODEL.write_bytes(pickle.dumps(self.ctl.compensation.to_dict()))

    def tick(self) -> None:
        s = self.world.step(self.q)
        self.q = self.ctl.tick(s.to_msg())

    def run(self, kind: ActivityKind, params: dict, max_s: float = 120.0,
            watch=None) -> dict:
        box: dict = {}
        self.ctl.start(kind, params, lambda r, e: box.update(r=r, e=e))
        t_end = self.world.t + max_s
        while not box and self.world.t < t_end:
            self.tick()
            if watch is not None:
                watch(self)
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


def centre_of(world: World) -> np.ndarray:
    """Approximate a perceived centre: the body link's AABB centre."""

    rec = next(iter(world.objects.values()))
    lo, hi = world.physics.getAABB(rec.uid, -1)
    return (np.array(lo) + np.array(hi)) / 2


def episode(h: Harness, obj: str, yaw: float, caregiver: bool, seed: int = 0,
            verbose: bool = False) -> dict:
    h.reset(seed)
    h.world.caregiver.configure(CaregiverConfig(enabled=caregiver, seed=seed))
    h.world.spawn(obj, (0.0, 0.0), yaw)
    h.settle(0.3)
    target = centre_of(h.world)
    log = []

    def watch(hh: Harness) -> None:
        if verbose and hh.world.tick % 120 == 0:
            cg = hh.world.caregiver
            p, _ = hh.world.palm_pose()
            act = hh.ctl.activity
            log.append((round(hh.world.t, 2), act.phase if act else "-", cg.stage.value,
                        np.round(p, 3).tolist(), np.round(cg.last_force, 1).tolist(),
                        np.round(cg.last_torque, 2).tolist()))
            print(*log[-1])

    t0 = time.perf_counter()
    r = h.run(ActivityKind.REACH_GRASP_LIFT, {"target": target, "admittance": True},
              watch=watch)
    lifted = h.world.lifted()
    out = {"object": obj, "yaw": yaw, "caregiver": caregiver, "touched": r["touched"],
           "links": r["first_touch"]["links"], "grasped": r["grasped"],
           "lifted_by_force": r["lifted_by_force"], "load_n": round(r["load_n"], 2),
           "lifted": lifted["lifted"], "height": round(lifted["lift_height_m"], 3),
           "touching": lifted["touching"], "stage": h.world.caregiver.stage.value,
           "wall_s": round(time.perf_counter() - t0, 1), "sim_s": round(h.world.t, 1)}
    out["_traj"] = r["trajectory"]
    out["_dt"] = r["dt"]
    out["_ft"] = r["first_touch"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--objects", default="mug")
    ap.add_argument("--yaws", default="0,60,120,180,240,300")
    ap.add_argument("--no-caregiver", action="store_true")
    ap.add_argument("-v", action="store_true")
    a = ap.parse_args()
    h = Harness()
    for obj in a.objects.split(","):
        for yaw in [float(y) for y in a.yaws.split(",")]:
            r = episode(h, obj, yaw, not a.no_caregiver, verbose=a.v)
            print(json.dumps({k: v for k, v in r.items() if not k.startswith("_")}), flush=True)


if __name__ == "__main__":
    main()
