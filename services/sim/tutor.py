"""The simulated tutor: a human who demonstrates a task by moving an object (paper 3.4).

It holds the object through the physics engine with a fixed constraint of bounded force
(the tutor's grip; the constraint is on the object, never on the robot). It moves the
object's centre along the demo's waypoints with a minimum-jerk profile per segment (zero
speed and acceleration at both ends, as human point-to-point reaching), holds still where
the demo pauses ("motionese"), carries the object out of the camera's view in an
``out_of_view`` segment, and lets go at the end.

A human is not a metronome, so by default (``Style.natural``, the sim's tutor_* settings)
the tutor, all drawn from the play's seed:
- trembles: 4-9 Hz sum of sines, 3 mm amplitude per axis (2.1 mm RMS in 3-D at the
  grip; the held object follows it with about 1.7 mm);
- varies its pace: each move lasts the demo's duration x U(0.7, 1.3), still minimum-jerk;
- varies its sub-goal pauses: a demo pause of ordinary length (0.5-1.5 s) lasts
  U(nominal - 0.5, nominal + 0.5) s within 0.5-1.5 s; a pause the demo sets outside that
  range (a deliberate long or short one) or 0 (none) is kept as written. The initial and
  final pauses, which mark the start and goal states, are kept as written too;
- hesitates: 0-2 times per demo it stops for 0.1-0.28 s partway along a move (the move
  becomes two minimum-jerk legs through that point). A hesitation is not a sub-goal: the
  reply lists it under ``hesitations``, never under ``pauses`` (what pause F1 scores).
``Style()`` is the idealised tutor of the tests: constant pace, exact pauses, none of this.

With ``hand`` the tutor's hand is visible: a palm at the object's far (+x) side, four
fingers behind it, a thumb over its top front edge and a forearm up and away, one body
with no collision shape (it pushes nothing; the constraint holds) that follows the grip and
is removed when the demo ends, stops or the scene resets. As in the paper's setup ("the
demonstrator and the robot body parts are also covered with black material") it is black:
perception drops it with every other black surface from the range camera's amplitude,
without being told which pixels it covers. The thumb hides part of the object (about a
quarter of its pixels); a skin-coloured hand would join the object (it touches it) and move
its perceived centre by some 20 cm.

Everything runs on sim time (World.step calls step() before each physics step), so the
demo is the same however slowly the lockstep clock advances in wall time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import pybullet as pb

from services.common.errors import Busy, ConfigError, Impossible
from services.contracts import scene
from services.sim import config as C
from services.sim.config import SimConfig
from services.sim.objects import body_aabb

if TYPE_CHECKING:
    from services.common.physics import Physics
    from services.sim.world import SpawnedObject, World

#: perception's workspace box over the table (services/perception/config.py), robot frame
WORKSPACE_X = scene.TABLE_X
WORKSPACE_Y = scene.TABLE_Y
WORKSPACE_Z = (scene.TABLE_TOP_Z + 0.005, scene.TABLE_TOP_Z + 0.5)
MAX_FORCE_N = 20.0  # the tutor's grip: enough to carry and swing, not to lift the robot
CONSTRAINT_ERP = 0.8  # stiff tracking (pybullet's default 0.2 lags by centimetres)
OUT_STEP_M = 0.01  # how far an out-of-view target is pushed outwards per trial
OUT_MARGIN_M = 0.03  # beyond the table edge (plus the object's half size) when parked
HESITATE_AT = (0.3, 0.7)  # where along a move a hesitation stops (fraction of its length)
HESITATE_MIN_MOVE_S = 0.6  # only moves this long (after the pace) and
HESITATE_MIN_MOVE_M = 0.03  # this far hesitate: each leg stays a visible reach
HAND_RGBA = (0.02, 0.02, 0.02, 1.0)  # black cover: reads below perception's amplitude floor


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
    return (scene.TABLE_X[0] - margin <= p[0] <= scene.TABLE_X[1] + margin
            and scene.TABLE_Y[0] - margin <= p[1] <= scene.TABLE_Y[1] + margin)


@dataclass(frozen=True)
class Style:
    """How human the tutor moves; the default is the idealised tutor (see the module doc)."""

    tremor_m: float = 0.0  # amplitude per axis of the sum of sines; 0 = a steady hand
    pace_jitter: float = 0.0  # each move's duration x U(1 - j, 1 + j)
    pause_s: tuple[float, float] | None = None  # ordinary sub-goal pause lengths; None: exact
    max_hesitations: int = 0  # 0..n per demo
    hesitation_s: tuple[float, float] = (0.1, 0.28)
    hand: bool = False  # a visible (black) hand holds the object

    def __post_init__(self) -> None:
        if not (math.isfinite(self.tremor_m) and 0.0 <= self.tremor_m <= 0.01):
            raise ConfigError("tremor_m", f"must be in [0, 0.01] m, got {self.tremor_m}")
        if not 0.0 <= self.pace_jitter <= 0.5:
            raise ConfigError("pace_jitter", f"must be in [0, 0.5], got {self.pace_jitter}")
        if self.pause_s is not None and not 0.0 < self.pause_s[0] <= self.pause_s[1]:
            raise ConfigError("pause_s", f"must be 0 < lo <= hi, got {self.pause_s}")
        if not 0.0 < self.hesitation_s[0] <= self.hesitation_s[1] < 0.3:  # else a pause
            raise ConfigError("hesitation_s", f"must be 0 < lo <= hi < 0.3 s, got "
                              f"{self.hesitation_s}")
        if not 0 <= self.max_hesitations <= 10:
            raise ConfigError("max_hesitations", f"must be in [0, 10], got "
                              f"{self.max_hesitations}")

    @classmethod
    def natural(cls, cfg: SimConfig, **override: object) -> Style:
        """The realistic tutor of the sim's settings (tutor_*), fields overridable."""
        s = cls(tremor_m=cfg.tutor_tremor_m, pace_jitter=cfg.tutor_pace_jitter,
                pause_s=(float(cfg.tutor_pause_s[0]), float(cfg.tutor_pause_s[1])),
                max_hesitations=cfg.tutor_max_hesitations,
                hesitation_s=(float(cfg.tutor_hesitation_s[0]),
                              float(cfg.tutor_hesitation_s[1])))
        return replace(s, **override) if override else s

    @property
    def tremor_rms_m(self) -> float:
        """3-D RMS of the tremor: 3 axes x 3 sines of amplitude tremor_m / 3."""
        return self.tremor_m / math.sqrt(2.0)


def pause_length(nominal: float, u: float, pause_s: tuple[float, float] | None) -> float:
    """A sub-goal pause as held: nominal +- half the range, within it (u in [0, 1) drawn).

    A pause outside the ordinary range (or 0: none) is what the demo asks for: kept.
    """
    if pause_s is None or nominal <= 0.0:
        return nominal
    lo, hi = pause_s
    if not lo <= nominal <= hi:
        return nominal
    half = (hi - lo) / 2.0
    a, b = max(lo, nominal - half), min(hi, nominal + half)
    return a + u * (b - a)


@dataclass
class Phase:
    kind: str  # "pause" | "move" | "hesitation"
    t0: float
    t1: float
    p0: np.ndarray
    p1: np.ndarray
    index: int  # waypoint index (-1: the initial pause)
    pause_kind: str = ""  # initial | subgoal | final (pauses)
    nominal: float = 0.0  # pauses: the demo's length
    leg_end: bool = True  # moves: False for the leg before a hesitation (no waypoint there)


def hand_parts(half: np.ndarray) -> list[tuple[tuple[float, float, float],
                                               tuple[float, float, float],
                                               tuple[float, float, float, float]]]:
    """(half extents, centre, orientation) of each box of the hand, object-centre frame.

    World-aligned (the grip keeps the object's orientation): the tutor stands across the
    table from the robot, so the palm is on the far (+x) side, the fingers wrap the back
    (+y, away from the camera), the thumb lies over the top front edge (on a face's middle
    it cut the face in two and moved the perceived centre) and the forearm rises away.
    Sized to the object's bounding box, so the hand closes on it whatever its size; the
    palm is raised so that it stays above the table while the object rests on it.
    """
    hx, hy, hz = (float(v) for v in half)
    px = hx + 0.012 + 0.002
    pz = max(0.01, 0.047 - hz)
    ident = (0.0, 0.0, 0.0, 1.0)
    parts = [((0.012, 0.045, 0.045), (px, 0.0, pz), ident)]  # palm
    lf = min(2.0 * hx, 0.08) / 2.0
    for dz in np.linspace(-0.5, 0.5, 4) * min(hz, 0.03) + 0.3 * hz:
        parts.append(((lf, 0.009, 0.009), (hx - lf, hy + 0.011, float(dz)), ident))
    lt = min(hx + 0.01, 0.05) / 2.0
    parts.append(((lt, 0.010, 0.010), (hx - lt + 0.002, -(hy + 0.012), hz - 0.004), ident))
    la = 0.16  # forearm half length, 45 deg up towards +x from the palm's top
    d = np.array([1.0, 0.0, 1.0]) / math.sqrt(2.0)
    wrist = np.array([px + 0.012, 0.0, pz + 0.045])
    c = wrist + la * d
    parts.append(((la, 0.032, 0.028), (float(c[0]), float(c[1]), float(c[2])),
                  tuple(pb.getQuaternionFromEuler([0.0, -math.pi / 4, 0.0]))))
    return parts


class Tutor:
    """One demonstration at a time; the World drives it tick by tick."""

    def __init__(self) -> None:
        self.active = False
        self.result: dict | None = None  # set when a demonstration has ended
        self.hand = -1
        self._reset_state()

    def _reset_state(self) -> None:
        self.active = False
        self.rec: SpawnedObject | None = None
        self.constraint = -1
        self.hand = -1
        self.phases: list[Phase] = []
        self.k = 0
        self.n_segments = 0
        self.segment = -1
        self.records: list[dict] = []
        self.hesitations: list[dict] = []
        self.pace = np.ones(0)
        self.style = Style()
        self.t_start = self.t_end = 0.0
        self.error_m = 0.0
        self.robot_contact = False

    # ---- control --------------------------------------------------------------------------
    def play(self, world: World, demo: dict, object_id: int, seed: int = 0,
             tremor_m: float | None = None, max_force_n: float = MAX_FORCE_N,
             style: Style | None = None) -> None:
        """Take hold of the object where it is now and start the (validated) demo.

        ``style`` (default: the idealised ``Style()``) says how human the tutor moves;
        ``tremor_m``, when given, overrides its tremor. Every draw comes from ``seed``: the
        tremor from one stream (as it always has), pace, pauses and hesitations from
        another, so turning the tremor off leaves the timing as it was.
        """
        if self.active:
            raise Busy("a demonstration is playing (sim/tutor/stop ends it)", "object_id")
        rec = world.objects.get(object_id)
        if rec is None:
            raise Impossible(f"no object {object_id} (sim/state lists them)", "object_id")
        style = style or Style()
        if tremor_m is not None:
            style = replace(style, tremor_m=float(tremor_m))
        phys = world.physics
        self.result = None
        self._reset_state()
        self.style = style
        com, orn = phys.getBasePositionAndOrientation(rec.uid)
        lo, hi = body_aabb(phys, rec.uid)
        centre = (lo + hi) / 2
        self.half = (hi - lo) / 2
        rot = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        self.offset = rot.T @ (centre - np.array(com))  # the centre in the COM frame
        self.orn = orn
        self.physics: Physics = phys
        self.rec = rec
        self.dt = world.cfg.dt
        self.cam_pose = world.camera.pose()
        self.cfg = world.cfg
        self._plan(world.t, centre, demo, np.random.default_rng([int(seed), 1]))
        rng = np.random.default_rng(int(seed))
        self.tremor_m = style.tremor_m
        self._tr_f = rng.uniform(4.0, 9.0, size=(3, 3)) * 2 * math.pi  # 3 sines per axis
        self._tr_ph = rng.uniform(0, 2 * math.pi, size=(3, 3))
        # The tutor's grip: object to world (parent -1 = the world frame), bounded force.
        # It is never a grasp: the robot is not part of it, and the robot's grasps hold by
        # friction alone (nothing in services/force_control or the world creates one).
        # A demo ends (or a reset/stop comes) before the robot acts: it is removed then.
        # The visible hand (tutor_hand) is a visual body with no collision shape and no
        # constraint: it only shows where this grip is.
        self.constraint = phys.createConstraint(
            rec.uid, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], self.offset.tolist(),
            centre.tolist(), [0, 0, 0, 1], orn)
        phys.changeConstraint(self.constraint, centre.tolist(), orn, maxForce=float(max_force_n),
                              erp=CONSTRAINT_ERP)
        self.max_force = float(max_force_n)
        if style.hand:
            self.hand = self._make_hand(world, centre)
        self.records = [{"t": world.t, "position": centre.copy(),
                         "visible": bool(self.visible(centre))}]  # the start (not returned)
        self.active = True

    def _make_hand(self, world: World, centre: np.ndarray) -> int:
        """The visible hand: one visual-only body (no collision shape, so it moves nothing)."""
        parts = hand_parts(self.half)
        phys = world.physics
        vs = phys.createVisualShapeArray(
            [pb.GEOM_BOX] * len(parts), halfExtents=[list(h) for h, _, _ in parts],
            visualFramePositions=[list(c) for _, c, _ in parts],
            visualFrameOrientations=[list(q) for _, _, q in parts],
            rgbaColors=[list(HAND_RGBA)] * len(parts))
        uid = phys.createMultiBody(0, -1, vs, basePosition=centre.tolist())
        world._luts = None  # ground-truth labels: a new body id (never one of the objects)
        return uid

    def _plan(self, t: float, p: np.ndarray, demo: dict, rng: np.random.Generator) -> None:
        """Absolute sim-time phases from the demo; out-of-view targets made really so.

        The draws are made in full whatever the style (fixed-size arrays), so a seed gives
        the same pace with or without hesitations, and the same demo gives the same draws.
        """
        st = self.style
        self.t_start = t
        # the centre's height when resting (the AABB carries Bullet's collision margin, so
        # an object that starts on the table knows it better from where it is)
        self.z_rest = min(float(p[2]), scene.TABLE_TOP_Z + float(self.half[2]))
        wps = demo["waypoints"]
        n = len(wps)
        j = st.pace_jitter
        pace = rng.uniform(1.0 - j, 1.0 + j, size=n)
        u_pause = rng.uniform(size=n)
        n_hes = int(rng.integers(0, st.max_hesitations + 1))
        order = rng.permutation(n)
        at = rng.uniform(*HESITATE_AT, size=n)
        hold = rng.uniform(*st.hesitation_s, size=n)
        durations = np.array([wp["duration"] for wp in wps], dtype=float) * pace
        able = [int(i) for i in order if not wps[i]["out_of_view"]
                and durations[i] >= HESITATE_MIN_MOVE_S
                and float(np.linalg.norm(wps[i]["move"])) >= HESITATE_MIN_MOVE_M]
        hesitate = set(able[:n_hes])
        phases: list[Phase] = []
        if demo["initial_pause"] > 0:
            phases.append(Phase("pause", t, t + demo["initial_pause"], p, p, -1, "initial",
                                demo["initial_pause"]))
            t += demo["initial_pause"]
        for i, wp in enumerate(wps):
            move = np.asarray(wp["move"], dtype=float)
            q = p + move
            if wp["out_of_view"]:
                q = self._out_of_view(q, move)
            if over_table(q, self.half[0]) and q[2] < self.z_rest:
                q[2] = self.z_rest  # a put-down lands on the table, not in it
            dur = float(durations[i])
            if i in hesitate:
                f = float(at[i])
                m = p + f * (q - p)
                phases.append(Phase("move", t, t + f * dur, p, m, i, leg_end=False))
                t += f * dur
                phases.append(Phase("hesitation", t, t + float(hold[i]), m, m, i))
                self.hesitations.append({"t0": t, "t1": t + float(hold[i]), "segment": i})
                t += float(hold[i])
                phases.append(Phase("move", t, t + (1.0 - f) * dur, m, q, i))
                t += (1.0 - f) * dur
            else:
                phases.append(Phase("move", t, t + dur, p, q, i))
                t += dur
            last = i == n - 1
            if last:
                nominal = wp["pause"] + demo["final_pause"]
                hold_s = nominal
            else:
                nominal = wp["pause"]
                hold_s = pause_length(nominal, float(u_pause[i]), st.pause_s)
            if hold_s > 0:
                phases.append(Phase("pause", t, t + hold_s, q, q, i,
                                    "final" if last else "subgoal", nominal))
                t += hold_s
            p = q
        self.phases = phases
        self.pace = pace
        self.n_segments = n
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
        phys = world.physics
        if phys.connected:
            for remove, uid in ((phys.removeConstraint, self.constraint),
                                (phys.removeBody, self.hand)):
                if uid >= 0:
                    try:
                        remove(uid)
                    except pb.error:
                        pass
            if self.hand >= 0:
                world._luts = None
        self._reset_state()
        return was

    def forget(self) -> None:
        """The scene was rebuilt (reset): the constraint and the hand are gone with it."""
        self._reset_state()
        self.result = None

    # ---- per tick -------------------------------------------------------------------------
    def centre(self) -> np.ndarray:
        com, orn = self.physics.getBasePositionAndOrientation(self.rec.uid)
        rot = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return np.array(com) + rot @ self.offset

    def step(self, world: World) -> None:
        """Before physics step: bookkeeping of ended phases, then the hand's new target."""
        now = world.t
        phases = self.phases
        while self.k < len(phases) and phases[self.k].t1 <= now + 1e-9:
            ph = phases[self.k]
            if ph.kind == "move" and ph.leg_end:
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
            self.robot_contact = bool(self.physics.getContactPoints(
                bodyA=self.rec.uid, bodyB=world.robot))
        t = now + self.dt
        if ph.kind == "move":
            s = min_jerk((t - ph.t0) / (ph.t1 - ph.t0))
            tgt = ph.p0 + s * (ph.p1 - ph.p0)
        else:
            tgt = ph.p1
        if self.tremor_m > 0.0:
            tgt = tgt + self.tremor_m / 3.0 * np.sin(self._tr_f * t + self._tr_ph).sum(axis=1)
        pos = (float(tgt[0]), float(tgt[1]), float(tgt[2]))
        self.physics.changeConstraint(self.constraint, pos, self.orn, maxForce=self.max_force)
        if self.hand >= 0:  # the hand is where the grip aims; the object follows it
            self.physics.resetBasePositionAndOrientation(self.hand, pos, (0.0, 0.0, 0.0, 1.0))

    def _finish(self, world: World) -> None:
        pauses = [{"t0": p.t0, "t1": p.t1, "kind": p.pause_kind, "nominal_s": p.nominal}
                  for p in self.phases if p.kind == "pause"]
        st = self.style
        result = {"t_start": self.t_start, "t_end": world.t,
                  "duration_s": world.t - self.t_start, "pauses": pauses,
                  "waypoints": self.records[1:], "tracking_error_m": self.error_m,
                  "robot_contact": self.robot_contact,
                  "hesitations": [dict(h) for h in self.hesitations],
                  "pace": np.asarray(self.pace, dtype=np.float64),
                  "tremor_m": st.tremor_m, "tremor_rms_m": st.tremor_rms_m,
                  "tutor_hand": self.hand >= 0}
        n = self.n_segments
        self.stop(world)
        self.segment = n
        self.n_segments = n
        self.result = result

    def state(self, t: float) -> dict:
        return {"playing": self.active, "t": t, "segment": self.segment,
                "n_segments": self.n_segments}
