"""The simulated caregiver: watches a reach and pushes the hand toward a handle hook grasp.

A simulated human, so it sees ground truth (the palm's pose and velocity, the object's
handle bar); it acts only by an external force and torque on the palm link through the
physics engine (bounded), which the robot's wrist F/T sensor measures and its admittance
loop obeys. It never sets joints or poses.

What it aims for: the hook that SIM_NOTES found to lift a handle by friction - palm beside
the handle, the finger stack along the bar, each finger across it, so that closing them
curls them around it. From the bar's frame (axis a along the bar, n from the bar toward the
body) the hook pose is palm x = side * n, y = +-a (index side, where the thumb is, up), fingers
z = x * y, the bar on the middle phalanges. side -1: palm facing away from the body, fingers
through the gap (the reachable choice for handles facing the robot's front and sides); +1:
palm facing the body, fingers along the bar's outer face. It guides in stages, like a parent
placing a child's hand: above the pre-grasp (first straight up until the whole hand is clear
of the object's top, and only then turned and carried over, so that no fingertip brushes the
object while the hand turns), down beside the handle with the fingers held out from the body
(a turn left over then swings them past the body's rim, not onto it), aligned with the gap,
fingers in, then a light press of the finger pads on the bar so that they touch.

Minimal correction: each tick it predicts where the hand is heading (pose + velocity x
horizon); no force while that prediction is within tolerance of its current aim or of a
grasp pose, none before its reaction delay has passed, none after any touch. A PD-like
law (the velocity term comes from the prediction) keeps the pushes smooth. Seeded
variability per episode: gain, reaction delay and an aim offset.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
import pybullet as pb

from services.common import robot_model as rm
from services.common.errors import ConfigError
from services.common.geometry import matrix_to_rotvec
from services.sim.objects import body_aabb

if TYPE_CHECKING:
    from services.common.physics import Physics
    from services.sim.world import SpawnedObject, World

FINGER_CLEAR_M = 0.006  # finger surface to the bar's inner face, hooking pose
BAR_ALONG_M = 0.06  # bar centre this far along the fingers from the palm's end (on the
# middle phalanges: nearer the palm, the held mug body leans on the wrist)
RETRACT_M = 0.08  # pre-grasp: fingers drawn back along their axis, clear of the handle
# (not more: for handles facing sideways the palm would come too close to the robot)
ABOVE_M = 0.18  # first aim: above the pre-grasp, clear of the object while turning
PRESS_M = 0.02  # last aim: finger pads pressed this far into the bar
GAP_BONUS = 0.8  # the through-the-gap hook is the easier reach up to ~25 deg past sideways
OUT_M = 0.015  # while descending beside the handle, fingers this far out from the body
ACROSS_GAP_NOISE = 0.3  # share of the aim offset left across the gap
CLEAR_M = 0.05  # the hand's lowest point this far above the object's top before it turns


@dataclass(frozen=True)
class CaregiverConfig:
    """The caregiver's temperament; validated so a request cannot make it push too hard."""

    enabled: bool = False
    gain: float = 150.0  # N per m of predicted position error
    rot_gain: float = 6.0  # N·m per rad of predicted orientation error
    delay_s: float = 0.25  # reaction delay after the reach starts
    aim_noise_m: float = 0.003  # 1 sigma of the per-episode aim offset
    max_force_n: float = 30.0
    max_torque_nm: float = 2.5
    seed: int = 0
    gain_jitter: float = 0.15  # per-episode gain factor in 1 +- this
    delay_jitter: float = 0.5  # per-episode delay factor in 1 +- this
    horizon_s: float = 0.3  # how far ahead it predicts the hand
    tol_m: float = 0.006  # placed beside / in the handle: move on (no push within 40 %)
    tol_rad: float = 0.035
    stage_tol_m: float = 0.02  # close enough to an intermediate aim to move on
    stage_tol_rad: float = 0.1  # turned this close before descending (little turning below)
    clear_m: float = CLEAR_M
    start_speed: float = 0.03  # palm speed (m/s) that marks the start of a reach
    give_up_s: float = 20.0
    hook: str = "auto"  # gap | outside | auto (see _choose)

    def __post_init__(self) -> None:
        for name in ("gain", "rot_gain", "delay_s", "aim_noise_m", "max_force_n",
                     "max_torque_nm", "gain_jitter", "delay_jitter", "horizon_s", "tol_m",
                     "tol_rad", "stage_tol_m", "stage_tol_rad", "clear_m", "start_speed",
                     "give_up_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < 0:
                raise ConfigError(name, f"must be a finite number >= 0, got {v!r}")
        if self.max_force_n > 30.0:
            raise ConfigError("max_force_n", "a caregiver pushes with at most 30 N")
        if self.max_torque_nm > 3.0:
            raise ConfigError("max_torque_nm", "at most 3 N·m")
        if not 0.0 <= self.gain_jitter < 1.0 or not 0.0 <= self.delay_jitter < 1.0:
            raise ConfigError("gain_jitter", "jitter factors must be in [0, 1)")
        if self.hook not in ("auto", "gap", "outside"):
            raise ConfigError("hook", f"must be auto, gap or outside, got {self.hook!r}")
        if not 0 <= int(self.seed) < 2**32:
            raise ConfigError("seed", "must be in [0, 2**32)")

    def with_(self, **kw: object) -> CaregiverConfig:
        return replace(self, **{k: v for k, v in kw.items() if v is not None})


class Stage(enum.Enum):
    IDLE = "idle"  # no reach under way (or nothing to guide toward)
    REACTING = "reacting"  # a reach started; the reaction delay runs
    ABOVE = "above"
    BESIDE = "beside"  # down beside the handle, fingers held a little out from the body
    ALIGN = "align"  # at the handle's height: fingers in line with the gap
    IN = "in"
    PRESS = "press"
    DONE = "done"  # the hand touched something (or it gave up): hands off


GUIDING = (Stage.ABOVE, Stage.BESIDE, Stage.ALIGN, Stage.IN, Stage.PRESS)


@dataclass(frozen=True)
class Bar:
    """A handle bar in its link's inertial frame: the part a hand wraps."""

    uid: int
    link: int
    local_pos: tuple[float, float, float]
    local_orn: tuple[float, float, float, float]
    size: tuple[float, float, float]  # full extents, local axes


def find_bar(phys: Physics, uid: int, handle_links: tuple[int, ...]) -> Bar | None:
    """The largest collision box of the handle links (None if the handle has no box)."""
    best: tuple[float, Bar] | None = None
    for link in handle_links:
        for s in phys.getCollisionShapeData(uid, link):
            if s[2] != pb.GEOM_BOX:
                continue
            size = tuple(float(v) for v in s[3])
            vol = size[0] * size[1] * size[2]
            if best is None or vol > best[0]:
                best = (vol, Bar(uid, link, tuple(s[5]), tuple(s[6]), size))
    return None if best is None else best[1]


def _rot(q: tuple | np.ndarray) -> np.ndarray:
    return np.array(pb.getMatrixFromQuaternion(q)).reshape(3, 3)


def _norm(v: np.ndarray) -> float:
    """np.linalg.norm of a contiguous float vector (its own sqrt(v.dot(v))) without its
    wrapper: the caregiver takes about ten a tick."""
    return math.sqrt(v.dot(v))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross of two 3-vectors: the same products and differences, as floats."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _clip(v: np.ndarray, cap: float) -> np.ndarray:
    n = _norm(v)
    return v * (cap / n) if n > cap else v


class Caregiver:
    """One per World; ``step(world)`` each physics tick before stepSimulation."""

    def __init__(self, cfg: CaregiverConfig | None = None) -> None:
        self.cfg = cfg or CaregiverConfig()
        self.pushes = 0
        self.impulse_ns = 0.0
        self.last_force = np.zeros(3)
        self.last_torque = np.zeros(3)
        self.episodes = 0
        self._episode_seed = 0
        self._hand_links: list[int] | None = None
        self.new_episode()

    # ---- configuration and episodes ------------------------------------------------------
    def configure(self, cfg: CaregiverConfig) -> None:
        """A new configuration starts its own episode count: the draws depend on its seed and
        on the episodes since, never on how many resets this process did before."""
        self.cfg = cfg
        self.restart()

    def restart(self) -> None:
        """Episode 0 of the current seed (a scene reset or a new configuration)."""
        self._episode_seed = 0
        self.new_episode()

    @property
    def acting(self) -> bool:
        """Reacting to a reach or guiding the hand (not waiting for one, not done)."""
        return self.cfg.enabled and self.stage is not Stage.IDLE and self.stage is not Stage.DONE

    def new_episode(self) -> None:
        """Forget the current reach (scene reset, new object); draw this episode's temperament."""
        cfg = self.cfg
        rng = np.random.default_rng([int(cfg.seed), self._episode_seed])
        self._episode_seed += 1
        self.gain_k = 1.0 + cfg.gain_jitter * rng.uniform(-1.0, 1.0)
        self.delay = cfg.delay_s * (1.0 + cfg.delay_jitter * rng.uniform(-1.0, 1.0))
        self.aim_offset = rng.normal(0.0, cfg.aim_noise_m, 3)
        self.aim_offset = _clip(self.aim_offset, 2.0 * cfg.aim_noise_m)  # no wild misses
        self.stage = Stage.IDLE
        self.t_start = 0.0
        self.pushed_this_episode = False
        self.target_p: np.ndarray | None = None
        self.target_R: np.ndarray | None = None
        self._sign = 0
        self._side = -1
        self._cleared = False
        self.last_force = np.zeros(3)
        self.last_torque = np.zeros(3)
        self._pushed_last = False  # last_force/last_torque hold this tick's push

    @property
    def pushing(self) -> bool:
        return bool(np.any(self.last_force) or np.any(self.last_torque))

    def state(self) -> dict:
        out = {"enabled": self.cfg.enabled, "pushing": self.pushing, "pushes": self.pushes,
               "impulse_ns": self.impulse_ns, "last_force": self.last_force.copy(),
               "last_torque": self.last_torque.copy(), "stage": self.stage.value,
               "gain": self.cfg.gain * self.gain_k, "delay_s": self.delay,
               "aim_offset_m": self.aim_offset.copy()}
        if self.target_p is not None:
            out["target"] = self.target_p.copy()
        return out

    # ---- the hook pose ---------------------------------------------------------------------
    def hook_frames(self, world: World, bar: Bar, R_hand: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(bar centre, grasp position P1, palm rotation R) for the bar's current pose."""
        phys = world.physics
        ls = phys.getLinkState(bar.uid, bar.link, computeForwardKinematics=True)
        c, orn = pb.multiplyTransforms(ls[0], ls[1], bar.local_pos, bar.local_orn)
        c = np.array(c)
        Rb = _rot(orn)
        k = max(range(3), key=bar.size.__getitem__)  # np.argmax: the first largest
        a = Rb[:, k]
        body = np.array(phys.getBasePositionAndOrientation(bar.uid)[0])
        to_body = body - c
        n = to_body - (to_body @ a) * a
        if _norm(n) < 1e-6:
            n = np.array([0.0, 0.0, -1.0]) - a[2] * a
        n /= _norm(n)
        # thickness of the bar across n (the gap side)
        half_n = 0.5 * float(np.abs(Rb.T @ n) @ np.asarray(bar.size))
        if self._sign == 0:
            self._side, self._sign = self._choose(n, a, c, R_hand, self.cfg.hook)
        side = self._side
        x = side * n
        y = self._sign * a
        z = _cross(x, y)
        R = np.stack([x, y, z], axis=1)
        # through the gap (side -1) the fingers lie on the bar's body side; outside (+1) on
        # its outer face; either way closing curls them around the bar
        finger_axis = c - side * n * (half_n + rm.FINGER_RADIUS + FINGER_CLEAR_M)
        p1 = finger_axis - z * (rm.PALM_SIZE[2] / 2 + BAR_ALONG_M)
        # it watches the fingers against the gap (7 mm to spare each side): its imprecision
        # is mostly along the bar and the fingers, little across the gap
        off = self.aim_offset - (1.0 - ACROSS_GAP_NOISE) * (self.aim_offset @ n) * n
        return c, p1 + off, R

    @staticmethod
    def _choose(n: np.ndarray, a: np.ndarray, c: np.ndarray, R_hand: np.ndarray,
                hook: str) -> tuple[int, int]:
        """Which hook: the palm facing away from the body with the fingers through the gap
        (side -1) or facing the body with the fingers along the bar's outer face (+1); and
        which way along the bar the index side points. Index side up first (the thumb is on
        that side: below a vertical bar it would hang 13 cm under the palm, into the table),
        then the fingers pointing away from the robot (palm and wrist within the arm's
        reach), then the smaller turn."""
        radial = np.array([c[0], c[1], 0.0])
        radial /= max(_norm(radial), 1e-9)
        sides = {"auto": (-1, 1), "gap": (-1,), "outside": (1,)}[hook]
        best, best_sel = -np.inf, (-1, 1)
        for side in sides:
            for s in (1, -1):
                x, y = side * n, s * a
                z = np.cross(x, y)
                R = np.stack([x, y, z], axis=1)
                turn = _norm(matrix_to_rotvec(R @ R_hand.T))
                score = (2.0 * float(y[2]) + float(z @ radial) + GAP_BONUS * (side < 0)
                         - 0.1 * turn)
                if score > best:
                    best, best_sel = score, (side, s)
        return best_sel

    def _aims(self, p1: np.ndarray, R: np.ndarray) -> dict[Stage, np.ndarray]:
        x, z = R[:, 0], R[:, 2]
        beside = p1 - z * RETRACT_M
        # away from the body (-n): a small turn left over from above then swings the
        # fingertips past the body's rim instead of onto it
        out = beside - self._side * x * OUT_M
        return {Stage.ABOVE: out + np.array([0.0, 0.0, ABOVE_M]), Stage.BESIDE: out,
                Stage.ALIGN: beside, Stage.IN: p1, Stage.PRESS: p1 + x * PRESS_M}

    # ---- the tick --------------------------------------------------------------------------
    def step(self, world: World) -> None:
        """Before the physics step. Idle it reads only the touch array and the palm's speed,
        reacting (the delay running) only the touch array, done nothing."""
        cfg = self.cfg
        if self._pushed_last:
            self.last_force = np.zeros(3)
            self.last_torque = np.zeros(3)
            self._pushed_last = False
        if not cfg.enabled or self.stage is Stage.DONE:
            return
        obj = next((o for o in world.objects.values() if o.bar is not None), None)
        if obj is None:
            return
        if any(world.state.touch.tolist()):  # touch.any() without its wrapper
            if self.stage is not Stage.IDLE:
                self.stage = Stage.DONE
            return
        t = world.t
        if self.stage is Stage.REACTING:
            if t - self.t_start < self.delay:
                return
            self.stage = Stage.ABOVE
        s = world.palm_link_state()
        if self.stage is Stage.IDLE:
            if _norm(np.array(s[6])) > cfg.start_speed:
                self.stage = Stage.REACTING
                self.t_start = t
            return
        p, R = np.array(s[4]), _rot(s[5])
        v, w = np.array(s[6]), np.array(s[7])
        if t - self.t_start > cfg.give_up_s:
            self.stage = Stage.DONE
            return
        _, p1, R1 = self.hook_frames(world, obj.bar, R)
        aims = self._aims(p1, R1)
        no_turn = False
        if self.stage is Stage.ABOVE:
            # lift clear before turning: until the whole hand is clear_m above the object's
            # top, straight up with no torque (hysteresis: it re-lifts if the hand sinks)
            top = self._object_top(world, obj)
            clear = self._hand_bottom(world) - top
            if clear >= cfg.clear_m:
                self._cleared = True
            elif clear < 0.5 * cfg.clear_m:
                self._cleared = False
            above = aims[Stage.ABOVE]
            # high enough that the hand in the hook pose (half a palm width below its
            # centre) clears the object's top
            above[2] = max(above[2], top + cfg.clear_m + rm.PALM_SIZE[1] / 2 + 0.01)
            if not self._cleared:
                above[:] = p[0], p[1], p[2] + cfg.clear_m - clear + 0.03
                no_turn = True
        p_pred = p + v * cfg.horizon_s
        rv = matrix_to_rotvec(R1 @ R.T)
        rv_pred = rv - w * cfg.horizon_s
        ang = _norm(rv)
        # advance through the stages as each aim is reached
        while not no_turn and self.stage in (Stage.ABOVE, Stage.BESIDE, Stage.ALIGN, Stage.IN):
            err = _norm(aims[self.stage] - p)
            # before sliding the fingers into the handle the hand must be placed precisely
            precise = self.stage is not Stage.ABOVE
            tol = cfg.tol_m if precise else cfg.stage_tol_m
            tol_r = cfg.tol_rad if precise else cfg.stage_tol_rad
            if err < tol and ang < tol_r and _norm(v) < 0.03:
                self.stage = GUIDING[GUIDING.index(self.stage) + 1]
            else:
                break
        aim = aims[self.stage]
        self.target_p, self.target_R = aim, R1
        e = aim - p_pred
        good_pos = _norm(e) < cfg.tol_m * 0.4
        good_rot = _norm(rv_pred) < cfg.tol_rad * 0.4
        if self.stage is Stage.ABOVE:  # coarse placement: looser
            good_pos = _norm(e) < cfg.stage_tol_m * 0.4
            good_rot = _norm(rv_pred) < cfg.stage_tol_rad * 0.4
        if good_pos and good_rot and self.stage is not Stage.PRESS:
            return  # heading where it should: hands off
        k = cfg.gain * self.gain_k
        f = np.zeros(3) if good_pos else _clip(k * e, cfg.max_force_n)
        if no_turn:  # only damp the turning while the hand is low
            m = _clip(-cfg.rot_gain * self.gain_k * cfg.horizon_s * w, cfg.max_torque_nm)
        else:
            m = np.zeros(3) if good_rot else _clip(cfg.rot_gain * self.gain_k * rv_pred,
                                                   cfg.max_torque_nm)
        if self.stage is Stage.PRESS:  # a light, steady press on the bar: no more than 8 N
            f = _clip(f, 8.0)
        self._apply(world, f, m, s[0])

    def _hand_bottom(self, world: World) -> float:
        """Lowest point of the hand's links (their bounding boxes; ground truth)."""
        phys, robot = world.physics, world.robot
        if self._hand_links is None:
            links = rm.link_indices(phys, robot)
            self._hand_links = [links[n] for n in rm.TOUCH_LINKS]
        return min(phys.getAABB(robot, i)[0][2] for i in self._hand_links)

    @staticmethod
    def _object_top(world: World, obj: SpawnedObject) -> float:
        return float(body_aabb(world.physics, obj.uid)[1][2])

    def _apply(self, world: World, f: np.ndarray, m: np.ndarray, com: tuple) -> None:
        phys = world.physics
        if any(f.tolist()):  # np.any, as floats
            phys.applyExternalForce(world.robot, world.palm, f.tolist(), com, pb.WORLD_FRAME)
        if any(m.tolist()):
            phys.applyExternalTorque(world.robot, world.palm, m.tolist(), pb.WORLD_FRAME)
        if not self.pushed_this_episode:
            self.pushed_this_episode = True
            self.pushes += 1
        self.impulse_ns += _norm(f) * world.cfg.dt
        self.last_force, self.last_torque = f, m
        self._pushed_last = True
