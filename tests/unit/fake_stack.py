"""A fake stack at the bus seam: answers (service, path) like the real services would.

Used by the orchestrator's unit tests (and to try a tree without a stack); no zenoh. The
world is tiny: one object on the table that a reach lifts when ``lift_ok`` says so.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from services.common.errors import BusTimeout, RemoteError
from services.contracts.scene import OBJECT_SPOT

SERVICES = {"sim", "perception", "force_control", "affordance", "imitation"}


def mug_voxels(center: np.ndarray, yaw_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """A cylinder of voxels plus a handle bar at +x rotated by yaw; returns (voxels, is_handle)."""
    a = np.radians(yaw_deg)
    g = np.mgrid[-0.04:0.041:0.01, -0.04:0.041:0.01, 0.0:0.101:0.01].reshape(3, -1).T
    body = g[np.hypot(g[:, 0], g[:, 1]) <= 0.045]
    hz = np.arange(0.02, 0.09, 0.01)
    handle = np.stack([np.full_like(hz, 0.08), np.zeros_like(hz), hz], axis=1)
    pts = np.vstack([body, handle])
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    pts = pts @ rot.T + center
    flag = np.r_[np.zeros(len(body), np.uint8), np.ones(len(handle), np.uint8)]
    return pts.astype(np.float32), flag


class FakeStack:
    """Handlers per (service, path); every request is logged; ``delay_s`` slows motions."""

    def __init__(self, *, lift_ok: Callable[[dict], bool] | None = None, delay_s: float = 0.0,
                 calibrated: bool = True, learners: tuple[str, ...] = ("scaffold",)) -> None:
        self.calls: list[tuple[str, str, dict]] = []
        self.lock = threading.Lock()
        self.lift_ok = lift_ok or (lambda _p: True)
        self.delay_s = delay_s
        self.calibrated = calibrated
        self.learners = set(learners)
        self.cancelled = threading.Event()
        self.experiences: list[dict] = []
        self.yaw = 0.0
        self.lifted = False
        self.alive_set = set(SERVICES)
        self.overrides: dict[tuple[str, str], Callable[[dict], Any]] = {}
        self.center = np.array([0.6, 0.0, 0.05])

    # -- bus API --------------------------------------------------------------------------------
    def alive(self, timeout: float = 1.0) -> set[str]:
        return set(self.alive_set)

    def request(self, service: str, path: str, payload: Any = None, *,
                timeout: float = 5.0) -> Any:
        p = dict(payload or {})
        with self.lock:
            self.calls.append((service, path, p))
        fn = self.overrides.get((service, path)) or getattr(
            self, f"_{service}_{path.replace('/', '_')}", None)
        if fn is None:
            raise BusTimeout(f"no reply from {service}/{path}")
        return fn(p)

    def paths(self) -> list[str]:
        return [f"{s}/{p}" for s, p, _ in self.calls]

    # -- sim ------------
    def _sim_scene_reset(self, p: dict) -> dict:
        self.lifted = False
        return {"seed": p.get("seed", 0)}

    def _sim_scene_spawn(self, p: dict) -> dict:
        if p["object"] not in ("mug", "pan"):
            raise RemoteError("impossible", f"unknown object {p['object']!r}", "object")
        self.yaw = float(p.get("yaw_deg", 0.0))
        self.lifted = False
        return {"id": 7, "name": p["object"], "path": f"/x/{p['object']}.urdf"}

    def _sim_scene_catalog(self, _p: dict) -> dict:
        return {"objects": [{"name": n, "path": f"/x/{n}.urdf", "handled": n != "box"}
                            for n in ("box", "mug", "pan")]}

    def _sim_caregiver_config(self, p: dict) -> dict:
        return {"enabled": bool(p["enabled"])}

    def _sim_clock(self, p: dict) -> dict:
        self.sim_time = getattr(self, "sim_time", 0.0) + float(p.get("step_s") or 0.0)
        return {"mode": "lockstep", "stall_limit_s": 60.0, "tick": int(self.sim_time * 240),
                "t": self.sim_time, "held": True}

    def _sim_gt_lifted(self, p: dict) -> dict:
        return {"id": p.get("id", 7), "lifted": self.lifted,
                "lift_height_m": 0.1 if self.lifted else 0.0, "touching": []}

    def _sim_gt_objects(self, _p: dict) -> dict:
        return {"objects": [{"id": 7, "name": "mug", "position": self.center - [0, 0, 0.05],
                             "orientation": np.array([0, 0, 0, 1.0]), "yaw_deg": self.yaw}]}

    def _sim_camera_capture(self, _p: dict) -> dict:
        return {"tick": 1, "t": 0.0, "range": np.zeros((144, 176), np.float32),
                "amplitude": np.zeros((144, 176), np.uint16), "fx": 150.0, "fy": 150.0,
                "cx": 88.0, "cy": 72.0}

    def _camera(self) -> np.ndarray:
        """camera -> robot: camera 1 m above the object looking straight down."""
        t = np.eye(4)
        t[:3, :3] = np.diag([1.0, -1.0, -1.0])
        t[:3, 3] = [0.6, 0.0, 1.0]
        return t

    def _sim_gt_labels(self, _p: dict) -> dict:
        vox, flag = mug_voxels(self.center - [0, 0, 0.05], self.yaw)
        obj = np.full((144, 176), -1, np.int32)
        handle = np.zeros((144, 176), np.uint8)
        t = self._camera()
        cam = (vox.astype(np.float64) - t[:3, 3]) @ t[:3, :3]
        col = np.rint(150 * cam[:, 0] / cam[:, 2] + 88).astype(int)
        row = np.rint(150 * cam[:, 1] / cam[:, 2] + 72).astype(int)
        order = np.argsort(-vox[:, 2])[::-1]  # highest last: drawn on top
        for i in order:
            obj[row[i], col[i]] = 7
            handle[row[i], col[i]] = flag[i]
        return {"tick": 1, "object": obj, "handle": handle}

    # -- perception ------------
    def _perception_calibration(self, _p: dict) -> dict:
        if not self.calibrated:
            return {"calibrated": False}
        return {"calibrated": True, "transform": self._camera(), "rms_m": 0.002}

    def _perception_snapshot(self, _p: dict) -> dict:
        up = 0.1 if self.lifted else 0.0
        vox, _ = mug_voxels(self.center - [0, 0, 0.05 - up], self.yaw)
        obj = {"id": 1, "center": self.center + [0, 0, up], "centroid": self.center,
               "extent": np.array([0.1, 0.1, 0.1]), "min": vox.min(0).astype(np.float64),
               "max": vox.max(0).astype(np.float64), "n_points": len(vox),
               "n_voxels": len(vox), "visible": True, "missing": 0, "points": vox,
               "voxels": vox}
        return {"tick": 1, "t": 0.0, "frame": "robot", "objects": [obj]}

    # -- force_control ------------
    def _wait(self) -> None:
        end = time.monotonic() + self.delay_s
        while time.monotonic() < end:
            if self.cancelled.is_set():
                raise RemoteError("cancelled", "the activity was cancelled")
            time.sleep(0.005)

    def _force_control_reach_grasp_lift(self, p: dict) -> dict:
        self._wait()
        self.lifted = bool(self.lift_ok(p))
        target = np.asarray(p["target"])
        return {"touched": True, "grasped": self.lifted, "touch": ["index_2"],
                "first_touch": {"tick": 10, "q": np.zeros(23), "links": ["index_2"],
                                "points": np.array([target + [0.08, 0, 0]])},
                "trajectory": np.zeros((50, 23)), "dt": 0.01}

    def _force_control_replay(self, p: dict) -> dict:
        self._wait()
        assert p.get("close_on_touch") is True
        self.lifted = bool(self.lift_ok(p))
        return {"q": np.zeros(23), "clipped": False, "error_rad": 0.0}

    def _force_control_retarget(self, p: dict) -> dict:
        return {"trajectory": np.asarray(p["trajectory"]) + 0.0, "max_error_m": 0.002}

    def _force_control_fk(self, _p: dict) -> dict:
        return {"palm_position": np.zeros(3), "palm_orientation": np.array([0, 0, 0, 1.0]),
                "marker": np.zeros(3), "fingers": np.zeros((1, 3)), "touch_links": ["index_2"]}

    def _force_control_state(self, _p: dict) -> dict:
        return {"admittance": {"compensation": "model" if self.calibrated else "tare"}}

    def _force_control_cancel(self, _p: dict) -> dict:
        self.cancelled.set()
        return {"cancelled": True}

    # -- affordance ------------
    def _affordance_experience_add(self, p: dict) -> dict:
        assert p["voxels"].dtype == np.float32 and p["trajectory"].shape[1] == 23
        self.experiences.append(p)
        return {"id": len(self.experiences), "contacted": len(p["touch_points"]),
                "region_offset": np.array([0.08, 0.0, 0.0])}

    def _affordance_experiences(self, p: dict) -> dict:
        return {"experiences": [
            {"id": i + 1, "kind": e["kind"], "object": e["object"], "success": e["success"],
             "orientation_deg": e["orientation_deg"]} for i, e in enumerate(self.experiences)
            if p.get("kind") in (None, e["kind"])]}

    def _affordance_train(self, p: dict) -> dict:
        self.learners.add(p.get("learner", "scaffold"))
        return {"learner": p.get("learner", "scaffold"), "p_h": np.ones(20) / 20,
                "p_b": np.ones(20) / 20, "tau": 0.1, "tau_rule": "fake", "n_experiences":
                len(self.experiences), "n_handle_voxels": 3, "n_body_voxels": 30,
                "train_precision": 1.0, "train_recall": 1.0, "train_f1": 1.0}

    def _affordance_state(self, _p: dict) -> dict:
        return {"learners": {name: {"tau": 0.1} for name in self.learners}}

    def _affordance_classify(self, p: dict) -> dict:
        if p.get("learner", "scaffold") not in self.learners:
            raise RemoteError("not_ready", "no detector trained", "learner")
        vox = np.asarray(p["voxels"], dtype=np.float64)
        c = np.asarray(p["center"])
        handle = (np.hypot(*(vox[:, :2] - c[:2]).T) > 0.06).astype(np.uint8)
        regions = []
        if handle.any():
            cen = vox[handle == 1].mean(0)
            regions = [{"n": int(handle.sum()), "centroid": cen, "offset": cen - c}]
        return {"handle": handle, "score": np.zeros(len(vox)), "tau": p.get("tau", 0.1),
                "regions": regions, "region": np.where(handle == 1, 0, -1).astype(np.int32)}

    def _affordance_experience_get(self, p: dict) -> dict:
        """The taught view: a mug at yaw 0 with its handle bar contacted."""
        vox, flag = mug_voxels(np.array([0.6, 0.0, 0.0]), 0.0)
        return {"id": int(p["id"]), "kind": "guided", "object": "mug", "voxels": vox,
                "contacted": np.flatnonzero(flag).astype(np.int64),
                "center": vox.mean(axis=0).astype(np.float64), "orientation_deg": 0.0,
                "success": True, "trajectory": np.zeros((50, 23))}

    def _affordance_lookup(self, p: dict) -> dict:
        return {"experience_id": 1, "key": np.array([0.08, 0.0, 0.0]), "distance_m": 0.01,
                "trajectory": np.zeros((50, 23)), "object": "mug", "orientation_deg": 0.0}


# --- the imitation half: shapes that move, a tutor, an observer, a planner -------------------


SPOT = np.array(OBJECT_SPOT)


def cube_voxels(center: np.ndarray, half: np.ndarray, step: float = 0.01) -> np.ndarray:
    axes = [np.arange(-h, h + 1e-9, step) for h in half]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return (g + center).astype(np.float32)


class FakeImitationStack(FakeStack):
    """Objects that behaviours move, a tutor that carries one along a demo, an observer that
    finds its pauses, a planner that plans straight to each goal, an effect store.

    ``miss`` lists behaviour calls (0-based) that land 6 cm beside their aim (a re-plan
    must follow); ``infeasible`` names plan modes that find no plan; ``effects`` says
    whether an effect model is trained.
    """

    def __init__(self, *, miss: tuple[int, ...] = (), infeasible: tuple[str, ...] = (),
                 effects: bool = True, grasp_ok: bool = True, hide_held: bool = False,
                 **kw: Any) -> None:
        super().__init__(**kw)
        self.hide_held = hide_held  # like the real camera: the palm hides what it holds
        self.objs: dict[int, dict] = {}
        self.next_id = 1
        self.miss = set(miss)
        self.infeasible = set(infeasible)
        self.effects_trained = effects
        self.grasp_ok = grasp_ok
        self.behaviours = 0
        self.effect_samples: list[dict] = []
        self.last_demo: dict | None = None
        self.recording = False
        self.world: Any = None  # the real world-model library behind the fake's bus seam

    # sim
    def _sim_scene_reset(self, p: dict) -> dict:
        self.objs.clear()
        return {"seed": p.get("seed", 0)}

    def _sim_camera_config(self, p: dict) -> dict:
        self.camera_hz = float(p["rate_hz"])
        return {"rate_hz": self.camera_hz}

    def _sim_state(self, _p: dict) -> dict:
        return {"camera_rate_hz": getattr(self, "camera_hz", 30.0)}

    def _sim_scene_spawn(self, p: dict) -> dict:
        shape = p.get("shape")
        if shape is None:
            return super()._sim_scene_spawn(p)
        size = np.asarray(shape["size"], dtype=np.float64)
        if shape["shape"] == "sphere":
            half = np.full(3, size[0])
        elif shape["shape"] == "cylinder":
            half = (np.array([size[0], size[1] / 2, size[0]]) if shape.get("lying")
                    else np.array([size[0], size[0], size[1] / 2]))
        else:
            half = size / 2
        oid = self.next_id
        self.next_id += 1
        xy = SPOT + np.asarray(p.get("xy", (0.0, 0.0)), dtype=np.float64)
        self.objs[oid] = {"pos": np.array([xy[0], xy[1], half[2]]), "half": half,
                          "visible": True, "in_hand": False, "name": p["object"],
                          "rolls": shape["shape"] == "sphere" or bool(shape.get("lying"))}
        return {"id": oid, "name": p["object"], "path": f"/x/{p['object']}.urdf"}

    def _sim_gt_objects(self, _p: dict) -> dict:
        # like the sim: the URDF origin, the bottom point of a generated shape
        return {"objects": [{"id": i, "name": o["name"],
                             "position": o["pos"] - [0.0, 0.0, o["half"][2]],
                             "orientation": np.array([0, 0, 0, 1.0]), "yaw_deg": 0.0,
                             "visible": o["visible"]} for i, o in self.objs.items()]}

    def _sim_tutor_play(self, p: dict) -> dict:
        from services.contracts.demo import true_subgoals

        demo = p["demo"]
        o = self.objs[int(p["object_id"])]
        start = o["pos"].copy()
        nominal = true_subgoals(demo, tuple(SPOT))
        t = float(demo["initial_pause"])
        pauses = [{"t0": 0.0, "t1": t, "kind": "initial"}]
        wps = []
        n = len(demo["waypoints"])
        for k, (wp, sg) in enumerate(zip(demo["waypoints"], nominal[1:], strict=True)):
            t += float(wp["duration"])
            pos = sg["position"] + [0, 0, start[2] - nominal[0]["position"][2]]
            wps.append({"t": t, "position": pos, "visible": not wp["out_of_view"]})
            pause = float(wp["pause"])
            if k == n - 1:
                pauses.append({"t0": t, "t1": t + float(demo["final_pause"]), "kind": "final"})
            elif pause > 0:
                pauses.append({"t0": t, "t1": t + pause, "kind": "subgoal"})
                t += pause
        # what the robot's camera saw at the observation's start (perception's ids)
        scene = [{"object_id": 100 + i, "position": q["pos"].copy(), "extent": 2 * q["half"],
                  "moved": i == int(p["object_id"])} for i, q in self.objs.items()
                 if q["visible"]]
        o["pos"], o["visible"] = wps[-1]["position"].copy(), wps[-1]["visible"]
        self.last_demo = {"demo": demo, "pauses": pauses, "waypoints": wps, "start": start,
                          "scene": scene}
        return {"t_start": 0.0, "t_end": t + float(demo["final_pause"]),
                "duration_s": t + float(demo["final_pause"]), "pauses": pauses,
                "waypoints": wps}

    # perception
    def _perception_snapshot(self, _p: dict) -> dict:
        if not self.objs:
            return super()._perception_snapshot(_p)
        out = []
        for i, o in self.objs.items():
            if not o["visible"] or (self.hide_held and o["in_hand"]):
                continue
            vox = cube_voxels(o["pos"], o["half"])
            out.append({"id": 100 + i, "center": o["pos"].copy(), "centroid": o["pos"].copy(),
                        "extent": 2 * o["half"], "min": vox.min(0).astype(np.float64),
                        "max": vox.max(0).astype(np.float64), "n_points": len(vox),
                        "n_voxels": len(vox), "visible": True, "missing": 0, "points": vox,
                        "voxels": vox})
        return {"tick": 1, "t": 0.0, "frame": "robot", "viewpoint": np.array([0.6, -0.95, 0.8]),
                "objects": out}

    # imitation
    def _imitation_observe_start(self, p: dict) -> dict:
        self.recording = True
        return {"recording": True}

    def _imitation_observe_stop(self, _p: dict) -> dict:
        self.recording = False
        d = self.last_demo or {"pauses": [], "waypoints": [], "demo": {}}
        subs = [{"t": w["t"], "position": w["position"], "visible": w["visible"]}
                for w, pz in zip(d["waypoints"], self._wp_pauses(d), strict=True) if pz]
        fallback = None
        if len(subs) < len(d["waypoints"]):
            fallback = None if len(subs) > 1 else "no sub-goal pause: goal only"
        start = d.get("start")
        return {"demo_id": 1, "name": "fake", "n_frames": 300, "rate_hz": 30.0,
                "duration_s": 10.0, "pauses": d["pauses"], "subgoals": subs,
                "initial": {"t": 1.0, "position": start, "visible": True},
                "object_id": 100 + int(next(iter(self.objs), 0)),
                "scene": d.get("scene", []), "fallback": fallback, "candidates": []}

    @staticmethod
    def _wp_pauses(d: dict) -> list[bool]:
        wps = d["demo"].get("waypoints", [])
        return [float(w["pause"]) > 0 or k == len(wps) - 1 for k, w in enumerate(wps)]

    def _imitation_demo_get(self, _p: dict) -> dict:
        t = np.linspace(0.0, 10.0, 50)
        return {"demo_id": 1, "t": t, "object_id": 101, "tracks": [
            {"object_id": 101, "position": np.zeros((50, 3)), "extent": np.zeros((50, 3)),
             "visible": np.ones(50, bool)}]}

    def _imitation_world_reset(self, p: dict) -> dict:
        from services.contracts.keys import imitation as S
        from services.imitation.world_model import ASSOCIATE_M, World

        def reset(q: dict) -> dict:
            self.world = World.reset(q["objects"], q["moved_start"], q["subgoals"],
                                     q["others_start"], q["candidates"],
                                     q["max_m"] or ASSOCIATE_M)
            w = self.world
            return {"ids": list(w.rows.ids), "state": w.rows.state,
                    "association": w.association, "moved_row": w.moved_row}

        return self._serve(S.WORLD_RESET, p, reset)

    def _imitation_world_update(self, p: dict) -> dict:
        from services.contracts.keys import imitation as S

        return self._serve(S.WORLD_UPDATE, p, lambda q: self._need_world().update(
            q["objects"], q["act"], q["acted"], q["goal"], q["tol_m"], q["hand"],
            q["viewpoint"]))

    def _imitation_world_goals(self, p: dict) -> dict:
        from services.contracts.keys import imitation as S

        return self._serve(S.WORLD_GOALS, p,
                           lambda q: self._need_world().goals(int(q["retries"])))

    def _need_world(self) -> Any:
        from services.common.errors import NotReady

        if self.world is None:
            raise NotReady("no world model: call imitation/world/reset first", "world")
        return self.world

    @staticmethod
    def _serve(schema: Any, p: dict, fn: Callable[[dict], dict]) -> dict:
        """Like the service: the schema checks the payload, and a request error (of the
        check or of the world model) is the error reply, never a crash."""
        from services.common.errors import RequestError

        try:
            return fn(schema.validate(p))
        except RequestError as exc:
            raise RemoteError(exc.code, exc.message, exc.field) from exc

    def _imitation_plan(self, p: dict) -> dict:
        from services.contracts import state

        if p["mode"] in self.infeasible:
            return {"plan": [], "plan_time_s": 0.001, "feasible": False}
        names = list(state.FEATURES)
        vi, xi = names.index("visible"), names.index("x")
        state = np.asarray(p["state"], dtype=np.float64)
        cur = state[0].copy()
        in_hand = cur[xi + 2] > 0.08
        plan = []
        for gi, g in enumerate(p["goals"]):
            goal = np.asarray(g, dtype=np.float64)[0]
            if goal[vi] < 0.5:
                b, rho = "push", np.array([0.0, -0.12, 0.0])
            elif goal[xi + 2] < 0.06 and in_hand:
                b = "release"
                rho = goal[xi:xi + 3] - cur[xi:xi + 3]
            else:
                b = "grasp"
                rho = goal[xi:xi + 3] - cur[xi:xi + 3]
            in_hand = b == "grasp"
            nxt = cur.copy()
            nxt[xi:xi + 3] += rho
            nxt[vi] = goal[vi]
            plan.append({"behavior": b, "object": 0, "rho_f": rho,
                         "params_cm": [100 * rho[1], 100 * rho[2], 100 * rho[0]],
                         "predicted": np.asarray(state).copy(), "goal_index": gi, "cost": 0.0})
            cur = nxt
        return {"plan": plan, "plan_time_s": 0.002, "feasible": True}

    # force_control
    def _force_control_move_to(self, p: dict) -> dict:
        return {"position": np.asarray(p["position"]), "error_m": 0.0,
                "orientation_error_rad": 0.0, "reached": True}

    def _force_control_behavior(self, p: dict) -> dict:
        k = self.behaviours
        self.behaviours += 1
        c = np.asarray(p["center"], dtype=np.float64)
        oid = min(self.objs, key=lambda i: float(np.linalg.norm(self.objs[i]["pos"] - c)))
        o = self.objs[oid]
        before = o["in_hand"]
        rho = np.asarray(p["rho_f"], dtype=np.float64)
        aim = c + rho + (np.array([0.0, 0.06, 0.0]) if k in self.miss else 0.0)
        b = p["behavior"]
        if b == "grasp" and self.grasp_ok:
            o["pos"], o["in_hand"] = aim, True
        elif b == "release":
            o["pos"], o["in_hand"] = np.array([aim[0], aim[1], o["half"][2]]), False
        elif b == "push":
            o["in_hand"] = False
            if o["rolls"]:
                o["visible"] = False
                o["pos"] = np.array([aim[0], aim[1] - 0.5, -0.3])
            else:
                o["pos"] = np.array([aim[0], aim[1], o["half"][2]])
        return {"behavior": b, "in_hand_before": before, "in_hand_after": o["in_hand"],
                "skipped_initial": before, "touched": True, "hand_final": aim,
                "final_error_m": 0.0, "duration_s": 1.0}

    # affordance: effects
    def _affordance_effect_add(self, p: dict) -> dict:
        assert p["f0"].shape == p["f1"].shape and p["rho_f"].shape == (3,)
        self.effect_samples.append(p)
        return {"id": len(self.effect_samples)}

    def _affordance_effect_train(self, p: dict) -> dict:
        self.effects_trained = True
        by: dict[str, int] = {}
        for s in self.effect_samples:
            by[s["behavior"]] = by.get(s["behavior"], 0) + 1
        return {"n": len(self.effect_samples), "n_by_behavior": by, "version": 1,
                # a behaviour whose test objects all left the view has no position RMSE
                "metrics": {b: {"position_rmse_m": None if b == "push" else 0.02,
                                "baseline_rmse_m": None if b == "push" else 0.05,
                                "visibility_accuracy": 1.0, "n_test": 1} for b in by}}

    def _affordance_effect_model(self, _p: dict) -> dict:
        if not self.effects_trained:
            raise RemoteError("not_ready", "no effect model: run `scaffold run explore`",
                              "model")
        return {"version": 1, "features": [], "model": {"kind": "fake"}}
