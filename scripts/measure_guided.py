"""Measure guided grasps, the naive centre grasp, replay and retarget (tests/support/physics.py).

    python -m scripts.measure_guided [--objects mug,cup,...] [--yaws 30,60,...]

The default yaws are the six the guided stage should use at the default spot (yaw 0 = handle
pointing away from the robot, 90 = to its left): handle away-left (30, 60) and toward the
robot (150..195). With the mug at (0.60, 0) the hook pose was not reached for about 75..135
(the palm comes too close: elbow limit) nor 205..360 (wrist limit, the elbow stretches to
a singularity); 15 and 140 worked once each.

Per object and yaw: (1) the naive centre reach-grasp-lift without the caregiver, (2) the
same with the caregiver, (3) for a guided success, the recorded trajectory up to the first
touch replayed at the same pose with close_on_touch, (4) that trajectory retargeted by
+-20 deg (the sign the IK reaches better) about the object's vertical axis and replayed
with the object turned by as much.
Success = sim ground truth lifted (>= 5 cm, touching only the hand). Prints JSON lines
and a summary.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from services.force_control.kinematics import retarget
from services.sim.objects import catalog
from tests.support.physics import Harness, episode, replay

GUIDED_YAWS = (30, 60, 150, 165, 180, 195)


def main() -> None:
    training = [o["name"] for o in catalog() if o["set"] == "training"]
    ap = argparse.ArgumentParser()
    ap.add_argument("--objects", default=",".join(training))
    ap.add_argument("--yaws", default=",".join(str(y) for y in GUIDED_YAWS))
    ap.add_argument("--turn-deg", type=float, default=20.0)
    a = ap.parse_args()
    h = Harness()
    h.load_or_calibrate()
    tally = {"naive": [0, 0], "guided": [0, 0], "replay": [0, 0], "retarget": [0, 0]}
    for obj in a.objects.split(","):
        for yaw in (float(y) for y in a.yaws.split(",")):
            row: dict = {"object": obj, "yaw": yaw}
            naive = episode(h, obj, yaw, caregiver=False)
            row["naive"] = naive["lifted"]
            g = episode(h, obj, yaw, caregiver=True)
            row["guided"] = g["lifted"]
            row["guided_links"] = g["links"]
            for k in ("naive", "guided"):
                tally[k][0] += int(row[k])
                tally[k][1] += 1
            if g["lifted"]:
                n = int(g["_ft"]["row"]) + 1
                traj = g["_traj"][:n]
                rp = replay(h, obj, yaw, traj, g["_dt"])
                row["replay"] = rp["lifted"]
                pivot = np.array([*h.world.cfg.object_spot, 0.0])
                # +turn or -turn, whichever the arm's IK reaches better (an unseen yaw
                # either way; near the edge of the reachable range only one side is)
                best = None
                for turn in (a.turn_deg, -a.turn_deg):
                    rt, err, _ = retarget(h.ctl.ik, traj, math.radians(turn), pivot)
                    if best is None or err < best[1] - 1e-3:
                        best = (rt, err, turn)
                rt, err, turn = best
                row["retarget_deg"] = yaw + turn
                row["retarget_err_m"] = round(err, 4)
                rr = replay(h, obj, yaw + turn, rt, g["_dt"])
                row["retarget"] = rr["lifted"]
                for k in ("replay", "retarget"):
                    tally[k][0] += int(row[k])
                    tally[k][1] += 1
            print(json.dumps(row), flush=True)
    print("SUMMARY", json.dumps({k: f"{v[0]}/{v[1]}" for k, v in tally.items()}), flush=True)


if __name__ == "__main__":
    main()
