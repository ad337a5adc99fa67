"""Diagnose autonomous grasps against a running stack: what the robot saw, chose and did.

    scaffold up --detach --ns diag --endpoint tcp/127.0.0.1:7711 --data-dir DIR
    python scripts/diagnose_autonomous.py --ns diag --endpoint tcp/127.0.0.1:7711 --data-dir DIR \
        [--yaws 40,170,185,200,215] [--modes lookup,retarget] [--save /tmp/diag.npz]

Per yaw: perceive, classify (regions, the score range against tau, how many of the
ground-truth handle voxels were found), the looked-up entry (its training yaw, key and
distance), the retarget angle and IK error, then the replay and both judgements (the
robot's, by perception, and the sim's ground truth). Ground truth is read for the
diagnosis only; nothing here feeds the robot.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from orchestrator.stages.judge import (
    JudgeConfig,
    gt_handle_voxels,
    handle_yaw,
    judge_lift,
    pick_object,
    touch_points,
    wrap_angle,
)
from services.common.auth import credentials_path
from services.common.bus import Bus
from services.common.config import BusConfig


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ns", required=True)
    ap.add_argument("--endpoint", required=True)
    ap.add_argument("--data-dir", required=True, help="the stack's data dir (its credentials)")
    ap.add_argument("--object", default="mug")
    ap.add_argument("--yaws", default="40,170,185,200,215")
    ap.add_argument("--modes", default="lookup,retarget")
    ap.add_argument("--learner", default="scaffold")
    ap.add_argument("--no-act", action="store_true", help="perceive and classify only")
    ap.add_argument("--save", help="npz of the voxels, scores and ground truth per yaw")
    ap.add_argument("--entry", type=int, help="use this lookup entry (experience id) instead "
                                              "of the nearest one")
    a = ap.parse_args()
    saved: dict[str, np.ndarray] = {}
    creds = credentials_path(a.data_dir)
    with Bus(BusConfig(endpoint=a.endpoint, ns=a.ns, credentials=str(creds))) as bus:
        cal = bus.request("perception", "calibration", {}, timeout=5)
        for mode in a.modes.split(","):
            for yaw in (float(y) for y in a.yaws.split(",")):
                bus.request("sim", "scene/reset", {"seed": 1000}, timeout=10)
                sp = bus.request("sim", "scene/spawn", {"object": a.object, "xy": [0.0, 0.0],
                                                        "yaw_deg": yaw}, timeout=10)
                bus.request("sim", "caregiver/config", {"enabled": False}, timeout=5)
                time.sleep(0.5)
                before = bus.request("perception", "snapshot", {"fresh": True}, timeout=10)
                obj = pick_object(before)
                frame = bus.request("sim", "camera/capture", {}, timeout=10)
                labels = bus.request("sim", "gt/labels", {}, timeout=10)
                gt = gt_handle_voxels(np.asarray(obj["points"]), np.asarray(obj["voxels"]),
                                      np.asarray(labels["handle"]), np.asarray(labels["object"]),
                                      int(sp["id"]), np.asarray(cal["transform"]), frame)
                cls = bus.request("affordance", "classify", {
                    "voxels": np.asarray(obj["voxels"], dtype=np.float32),
                    "center": np.asarray(obj["center"], dtype=np.float64),
                    "learner": a.learner}, timeout=10)
                score = np.asarray(cls["score"])
                h = np.asarray(cls["handle"], bool)
                g = gt.astype(bool)
                row: dict = {"mode": mode, "yaw": yaw, "n_vox": len(h), "n_gt": int(g.sum()),
                             "n_handle": int(h.sum()), "tp": int((h & g).sum()),
                             "tau": round(float(cls["tau"]), 4),
                             "score_min": round(float(score[np.isfinite(score)].min()), 4),
                             "gt_score_min": round(float(score[g].min()), 4) if g.any()
                             else None,
                             "regions": [(int(r["n"]), np.round(r["offset"], 3).tolist())
                                         for r in cls["regions"][:4]]}
                key = f"{mode}_{yaw:g}"
                saved |= {f"{key}_vox": np.asarray(obj["voxels"]), f"{key}_score": score,
                          f"{key}_gt": gt, f"{key}_center": np.asarray(obj["center"])}
                if a.no_act or not cls["regions"]:
                    print(json.dumps(row), flush=True)
                    continue
                region = cls["regions"][0]
                lk = bus.request("affordance", "lookup", {
                    "offset": np.asarray(region["offset"]), "learner": a.learner}, timeout=10)
                if a.entry is not None:
                    st = bus.request("affordance", "state", {}, timeout=10)
                    ent = next(e for e in st["learners"][a.learner]["lookup"]
                               if e["experience_id"] == a.entry)
                    exp = bus.request("affordance", "experience/get", {"id": a.entry},
                                      timeout=10)
                    lk = {"experience_id": a.entry, "orientation_deg": ent["orientation_deg"],
                          "key": np.asarray(ent["key"]), "trajectory": exp["trajectory"],
                          "distance_m": float(np.linalg.norm(np.asarray(ent["key"])
                                                             - region["offset"]))}
                row["lookup"] = {"exp": lk["experience_id"], "yaw": lk.get("orientation_deg"),
                                 "key": np.round(lk["key"], 3).tolist(),
                                 "dist": round(float(lk["distance_m"]), 3)}
                traj = np.asarray(lk["trajectory"])
                if mode == "retarget":
                    turn = wrap_angle(handle_yaw(region["offset"]) - handle_yaw(lk["key"]))
                    rt = bus.request("force_control", "retarget", {
                        "trajectory": traj, "yaw_rad": turn,
                        "pivot": np.asarray(obj["center"])}, timeout=300)
                    row["turn_deg"] = round(math.degrees(turn), 1)
                    row["ik_err_m"] = round(float(rt["max_error_m"]), 4)
                    traj = np.asarray(rt["trajectory"])
                act = bus.request("force_control", "replay", {"trajectory": traj,
                                                              "close_on_touch": True},
                                  timeout=180)
                after = bus.request("perception", "snapshot", {"fresh": True}, timeout=10)
                fk = None
                ft = act.get("first_touch") or {}
                if ft.get("q") is not None and len(ft["q"]) == 23:
                    fk = bus.request("force_control", "fk", {"q": np.asarray(ft["q"])},
                                     timeout=5)
                verdict = judge_lift(obj, after, JudgeConfig())
                pts = touch_points(ft if act.get("touched") else None, fk)
                lifted = bus.request("sim", "gt/lifted", {"id": int(sp["id"])}, timeout=5)
                row |= {"touched": act.get("touched"), "links": ft.get("links"),
                        "grasped": act.get("grasped"), "judged": verdict["success"],
                        "rise": verdict["rise_m"], "n_touch": len(pts),
                        "gt_lifted": lifted["lifted"],
                        "gt_h": round(float(lifted["lift_height_m"]), 3),
                        "touching": lifted["touching"]}
                print(json.dumps(row), flush=True)
                bus.request("force_control", "release", {}, timeout=60)
    if a.save:
        np.savez(a.save, **saved)


if __name__ == "__main__":
    main()
