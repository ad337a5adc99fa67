"""The simulated tutor: a human who demonstrates a task by moving an object (paper 3.4).

It holds the object through the physics engine with a fixed constraint of bounded force
(the tutor's hand; the constraint is on the object, never on the robot) and has no body,
so the camera never sees it. It moves the object's centre along the demo's waypoints with
a minimum-jerk profile per segment (zero speed and acceleration at both ends, as human
point-to-point reaching), holds still where the demo pauses ("motionese"), carries the
object out of the camera's view in an ``out_of_view`` segment, and lets go at the end.

Everything runs on sim time (World.step calls step() before each physics step), so the
demo is the same however slowly the lockstep clock advances in wall time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pybullet as pb

from services.common.errors import Busy, Impossible
from services.sim import config as C
from services.sim.config import SimConfig
from services.sim.objects import body_aabb

if TYPE_CHECKING:
    from services.sim.world import SpawnedObject, World

#: perception's workspace box over the table (services/perception/config.py), robot frame
WORKSPACE_X = C.TABLE_X
WORKSPACE_Y = C.TABLE_Y
WORKSPACE_Z = (C.TABLE_TOP_Z + 0.005, C.TABLE_TOP_Z + 0.5)
MAX_FORCE_N = 20.0  # the tutor's grip: enough to carry and swing, not to lift the robot
CONSTRAINT_ERP = 0.8  # stiff tracking (pybullet's default 0.2 lags by centimetres)
OUT_STEP_M = 0.01  # how far an out-of-view target is pushed outwards per trial
OUT_MARGIN_M = 0.03  # beyond the table edge (plus the object's half size) when parked


def visible_mask(points: np.ndarray, cfg: SimConfig, cam_pose: np.ndarray) -> np.ndarray:
    """Which points (N,3) are inside the camera frustum AND in the workspace box.

    The camera's view of an object = its centre is in the frustum of the sim's range
    camera (pose, fov, near/far of SimConfig) and in the volume perception watches (it
    crops everything else away).
    """
    p = np.atleast_2d(np.asarray(points, dtype=float))
    pc = (p - cam_pose[:3, 3]) @ cam_pose[:3, :3]  # R^T (p - t): optical frame
    z = pc[:, 2]
    th = math.tan(math.radians(cfg.camera_hfov_deg) / 2)
    tv = math.tan(math.radians(cfg.camera_vfov_deg) / 2)
    frustum = ((z > cfg.camera_near) & (z < cfg.camera_far)
               & (np.abs(pc[:, 0]) <= z * th) & (np.abs(pc[:, 1]) <= z * tv))
    box = ((p[:, 0] >= WORKSPACE_X[0]) & (p[:, 0] <= WORKSPACE_X[1])
           & (p[:, 1] >= WORKSPACE_Y[0]) & (p[:, 1] <= WORKSPACE_Y[1])
           & (p[:, 2] >= WORKSPACE_Z[0]) & (p[:, 2] <= WORKSPACE_Z[1]))
    return frustum & box


def min_jerk(s: float) -> float:
    """Minimum-jerk position profile on [0, 1]: zero speed and acceleration at both ends."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def over_table(p: np.ndarray, margin: float = 0.0) -> bool:
    return (C.TABLE_X[0] - margin <= p[0] <= C.TABLE_X[1] + margin
            and C.TABLE_Y[0] - margin <= p[1] <= C.TABLE_Y[1] + margin)


@dataclass
class Phase:
    kind: str  # "pause" | "move"
    t0: float
    t1: float
    p0: np.ndarray
    p1: np.ndarray
    index: int  # waypoint index (-1: the initial pause)
    pause_kind: str = ""  # initial | subgoal | final (pauses)


class Tutor:
    """One demonstration at a time; the World drives it tick by tick."""

    def __init__(self) -> None:
        self.active = False
        self.result: dict | None = None  # set when a demonstration has ended
        self._reset_state()

    def _reset_state(self) -> None:
        self.active = False
        self.rec: SpawnedObject | None = None
        self.constraint = -1
        self.phases: list[Phase] = []
        self.k = 0
        self.n_segments = 0
        self.segment = -1
        self.records: list[dict] = []
        self.t_start = self.t_end = 0.0
        self.error_m = 0.0
        self.robot_contact = False

    # ---- control --------------------------------------------------------------------------
    def play(self, world: World, demo: dict, object_id: int, seed: int = 0,
             tremor_m: float = 0.0, max_force_n: float = MAX_FORCE_N) -> None:
        """Take hold of the object where it is now and start the (validated) demo."""
        if self.active:
            raise Busy("a demonstration is playing (sim/tutor/stop ends it)", "object_id")
        rec = world.objects.get(object_id)
        if rec is None:
            raise Impossible(f"no object {object_id} (sim/state lists them)", "object_id")
        cid = world.client
        self.result = None
        self._reset_state()
        com, orn = pb.getBasePositionAndOrientation(rec.uid, physicsClientId=cid)
        lo, hi = body_aabb(cid, rec.uid)
        centre = (lo + hi) / 2
        self.half = (hi - lo) / 2
        rot = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        self.offset = rot.T @ (centre - np.array(com))  # the centre in the COM frame
        self.orn = orn
        self.cid = cid
        self.rec = rec
        self.dt = world.cfg.dt
        self.cam_pose = world.camera.pose()
        self.cfg = world.cfg
        self._plan(world.t, centre, demo)
        rng = np.random.default_rng(int(seed))
        self.tremor_m = float(tremor_m)
        self._tr_f = rng.uniform(4.0, 9.0, size=(3, 3)) * 2 * math.pi  # 3 sines per axis
        self._tr_ph = rng.uniform(0, 2 * math.pi, size=(3, 3))
        # The tutor's hand: object to world (parent -1 = the world frame), bounded force.
        # It is never a grasp: the robot is not part of it, and the robot's grasps hold by
        # friction alone (nothing in services/force_control or the world creates one).
        # A demo ends (or a reset/stop comes) before the robot acts: it is removed then.
        self.constraint = pb.createConstraint(
            rec.uid, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], self.offset.tolist(),
            centre.tolist(), [0, 0, 0, 1], orn, physicsClientId=cid)
        pb.changeConstraint(self.constraint, centre.tolist(), orn, maxForce=float(max_force_n),
                            erp=CONSTRAINT_ERP, physicsClientId=cid)
        self.max_force = float(max_force_n)
        self.records = [{"t": world.t, "position": centre.copy(),
                         "visible": bool(self.visible(centre))}]  # the start (not returned)
        self.active = True

    def _plan(self, t: float, p: np.ndarray, demo: dict) -> None:
        """Absolute sim-time phases from the demo; out-of-view targets made really so."""
        self.t_start = t
        # the centre's height when resting (the AABB carries Bullet's collision margin, so
        # an object that starts on the table knows it better from where it is)
        self.z_rest = min(float(p[2]), C.TABLE_TOP_Z + float(self.half[2]))
        phases: list[Phase] = []
        if demo["initial_pause"] > 0:
            phases.append(Phase("pause", t, t + demo["initial_pause"], p, p, -1, "initial"))
            t += demo["initial_pause"]
        wps = demo["waypoints"]
        for i, wp in enumerate(wps):
            move = np.asarray(wp["move"], dtype=float)
            q = p + move
            if wp["out_of_view"]:
                q = self._out_of_view(q, move)
            if over_table(q, self.half[0]) and q[2] < self.z_rest:
                q[2] = self.z_rest  # a put-down lands on the table, not in it
            phases.append(Phase("move", t, t + wp["duration"], p, q, i))
            t += wp["duration"]
            last = i == len(wps) - 1
            hold = wp["pause"] + (demo["final_pause"] if last else 0.0)
            if hold > 0:
                phases.append(Phase("pause", t, t + hold, q, q, i, "final" if last else "subgoal"))
                t += hold
            p = q
        self.phases = phases
        self.n_segments = len(wps)
        self.t_end = t

    def _out_of_view(self, q: np.ndarray, move: np.ndarray) -> np.ndarray:
        """Push the target outwards until the camera cannot see it and it is off the table.

        Off the table too, so that when the tutor lets go the object falls to the floor
        (below what perception watches) instead of back into view. Never towards the robot.
        """
        d = move[:2].copy()
        d[0] = max(d[0], 0.0)
        n = float(np.hypot(*d))
        d = d / n if n > 1e-6 else np.array([0.0, 1.0 if q[1] > 0 else -1.0])
        q = q.copy()
        margin = float(max(self.half[0], self.half[1])) + OUT_MARGIN_M
        for _ in range(300):
            if not self.visible(q) and not over_table(q, margin):
                break
            q[:2] += OUT_STEP_M * d
        q[2] = max(q[2], C.FLOOR_Z + 0.1)
        return q

    def visible(self, p: np.ndarray) -> bool:
        return bool(visible_mask(p, self.cfg, self.cam_pose)[0])

    def stop(self, world: World) -> bool:
        """Let go where the object is now (it falls if held up); True if one was playing."""
        was = self.active
        if self.constraint >= 0 and world.client >= 0:
            try:
                pb.removeConstraint(self.constraint, physicsClientId=world.client)
            except pb.error:
                pass
        self._reset_state()
        return was

    def forget(self) -> None:
        """The scene was rebuilt (reset): the constraint is gone with it."""
        self._reset_state()
        self.result = None

    # ---- per tick -------------------------------------------------------------------------
    def centre(self) -> np.ndarray:
        com, orn = pb.getBasePositionAndOrientation(self.rec.uid, physicsClientId=self.cid)
        rot = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return np.array(com) + rot @ self.offset

    def step(self, world: World) -> None:
        """Before physics step: bookkeeping of ended phases, then the hand's new target."""
        now = world.t
        phases = self.phases
        while self.k < len(phases) and phases[self.k].t1 <= now + 1e-9:
            ph = phases[self.k]
            if ph.kind == "move":
                c = self.centre()
                self.records.append({"t": now, "position": c, "visible": self.visible(c)})
                self.error_m = max(self.error_m, float(np.linalg.norm(c - ph.p1)))
            self.k += 1
        if self.k >= len(phases):
            self._finish(world)
            return
        ph = phases[self.k]
        self.segment = ph.index
        if not (world.tick & 7 or self.robot_contact):  # a robot in the way spoils the demo
            self.robot_contact = bool(pb.getContactPoints(
                bodyA=self.rec.uid, bodyB=world.robot, physicsClientId=self.cid))
        t = now + self.dt
        if ph.kind == "move":
            s = min_jerk((t - ph.t0) / (ph.t1 - ph.t0))
            tgt = ph.p0 + s * (ph.p1 - ph.p0)
        else:
            tgt = ph.p1
        if self.tremor_m > 0.0:
            tgt = tgt + self.tremor_m / 3.0 * np.sin(self._tr_f * t + self._tr_ph).sum(axis=1)
        pb.changeConstraint(self.constraint, (float(tgt[0]), float(tgt[1]), float(tgt[2])),
                            self.orn, maxForce=self.max_force, physicsClientId=self.cid)

    def _finish(self, world: World) -> None:
        pauses = [{"t0": p.t0, "t1": p.t1, "kind": p.pause_kind}
                  for p in self.phases if p.kind == "pause"]
        result = {"t_start": self.t_start, "t_end": world.t,
                  "duration_s": world.t - self.t_start, "pauses": pauses,
                  "waypoints": self.records[1:], "tracking_error_m": self.error_m,
                  "robot_contact": self.robot_contact}
        n = self.n_segments
        self.stop(world)
        self.segment = n
        self.n_segments = n
        self.result = result

    def state(self, t: float) -> dict:
        return {"playing": self.active, "t": t, "segment": self.segment,
                "n_segments": self.n_segments}
