"""The motor primitives, each an Activity the Controller steps once per tick.

move_joints / move_to (min-jerk in joint or Cartesian space), hand open/close,
reach-grasp-lift (the paper's default action: reach for a point, flex the fingers on first
contact, lift, hold; admittance during the reach lets the caregiver reshape it), trajectory
replay, and the static-pose sampling that fits the wrench compensation model.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from services.common.errors import BadRequest, Impossible
from services.force_control.activity import Activity, ActivityKind, Status
from services.force_control.compensation import fit, sample_wrist_poses
from services.force_control.kinematics import (
    JointPath,
    MinJerkPose,
    matrix_to_rotvec,
    quat_to_matrix,
    rotation_error,
)


def _vec(params: dict, name: str, n: int | tuple[int, ...]) -> np.ndarray:
    v = np.asarray(params[name], dtype=np.float64)
    ok = (n,) if isinstance(n, int) else n
    if v.ndim != 1 or v.shape[0] not in ok:
        raise BadRequest(f"expected length {' or '.join(map(str, ok))}, got shape {v.shape}",
                         name)
    if not np.isfinite(v).all():
        raise BadRequest("contains NaN or infinity", name)
    return v


def _opt_float(params: dict, name: str, lo: float, hi: float) -> float | None:
    v = params.get(name)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise BadRequest(f"expected a finite number, got {v!r}", name)
    if not lo <= v <= hi:
        raise BadRequest(f"must be within [{lo}, {hi}], got {v}", name)
    return float(v)


def _orientation(params: dict, name: str = "orientation") -> np.ndarray | None:
    if params.get(name) is None:
        return None
    qv = _vec(params, name, 4)
    if np.linalg.norm(qv) < 1e-6:
        raise BadRequest("quaternion has zero length", name)
    return quat_to_matrix(qv)


class TrajectoryRecorder:
    """Hand-arm joint angles per tick into a growing preallocated buffer."""

    def __init__(self, n: int, capacity: int = 2048, every: int = 1) -> None:
        self.buf = np.empty((capacity, n))
        self.n = 0
        self.every = every
        self._k = 0

    def add(self, q: np.ndarray) -> None:
        self._k += 1
        if (self._k - 1) % self.every:
            return
        if self.n == len(self.buf):
            self.buf = np.concatenate([self.buf, np.empty_like(self.buf)])
        self.buf[self.n] = q
        self.n += 1

    def array(self) -> np.ndarray:
        return self.buf[: self.n].copy()


class _Arrive:
    """After a path ends: wait until ``arrived()`` or the settle time runs out."""

    def __init__(self, t_end: float, settle_s: float) -> None:
        self.t_end = t_end
        self.deadline = t_end + settle_s

    def done(self, t: float, arrived: bool) -> bool:
        return t >= self.t_end and (arrived or t >= self.deadline)


class MoveJoints(Activity):
    """Min-jerk joint motion to q (7 arm joints, or all 23)."""

    kind = ActivityKind.MOVE_JOINTS
    admittance = False

    def __init__(self, ctl: Any, params: dict) -> None:
        super().__init__(ctl, params)
        n = ctl.kin.n
        goal = _vec(params, "q", (ctl.n_arm, n))
        self.full = len(goal) == n
        lo, hi = ctl.kin.lower[: len(goal)], ctl.kin.upper[: len(goal)]
        self.goal = np.clip(goal, lo, hi)
        self.clipped = bool(np.any(self.goal != goal))
        self.duration = _opt_float(params, "duration_s", 0.0, 120.0)

    def start(self, t: float) -> None:
        super().start(t)
        ctl, cfg = self.ctl, self.ctl.cfg
        na = ctl.n_arm
        dist = float(np.max(np.abs(self.goal[:na] - ctl.q_cmd[:na])))
        T = self.duration if self.duration else max(cfg.min_duration_s, dist / cfg.joint_speed)
        self.path = JointPath(ctl.q_cmd[:na], self.goal[:na], t, T)
        if self.full:
            ctl.move_hand(self.goal[na:], T)
        self.arrive = _Arrive(t + T, ctl.cfg.settle_s)
        ctl.set_joint_mode()
        self.phase = "moving"

    def step(self, t: float, dt: float) -> Status:
        ctl = self.ctl
        na = ctl.n_arm
        if self.path.sample(t, ctl.q_cmd[:na]):
            self.phase = "settling"
        err = float(np.max(np.abs(ctl.q[:na] - self.goal[:na])))
        return Status.DONE if self.arrive.done(t, err < ctl.cfg.tol_rad) else Status.RUNNING

    def result(self) -> dict:
        ctl = self.ctl
        k = len(self.goal)
        return {"q": ctl.q.copy(), "error_rad": float(np.max(np.abs(ctl.q[:k] - self.goal))),
                "clipped": self.clipped}


class MoveTo(Activity):
    """Min-jerk Cartesian motion of the palm to a position (and orientation)."""

    kind = ActivityKind.MOVE_TO

    def __init__(self, ctl: Any, params: dict) -> None:
        super().__init__(ctl, params)
        self.goal = _vec(params, "position", 3)
        self.R_goal = _orientation(params)
        self.duration = _opt_float(params, "duration_s", 0.0, 120.0)
        shoulder = ctl.kin.shoulder_position()
        if np.linalg.norm(self.goal - shoulder) > ctl.cfg.reach_limit_m:
            raise Impossible(f"{np.round(self.goal, 3).tolist()} is out of the arm's reach",
                             "position")

    def start(self, t: float) -> None:
        super().start(t)
        ctl, cfg = self.ctl, self.ctl.cfg
        p0, R0 = ctl.palm_command_pose()
        ctl.admittance.clear_offset()
        R1 = R0 if self.R_goal is None else self.R_goal
        T = self.duration
        if not T:
            ang = float(np.linalg.norm(matrix_to_rotvec(R0.T @ R1)))
            T = max(cfg.min_duration_s, float(np.linalg.norm(self.goal - p0)) / cfg.move_speed,
                    ang / cfg.move_rot_speed)
        self.path = MinJerkPose(p0, R0, self.goal, R1, T)
        self.R1 = R1
        self.arrive = _Arrive(t + T, cfg.settle_s)
        self.phase = "moving"
        ctl.set_target(p0, R0)

    def step(self, t: float, dt: float) -> Status:
        ctl = self.ctl
        p, R = self.path.sample(t - self.t_start)
        ctl.set_target(p, R)
        if t < self.arrive.t_end:
            return Status.RUNNING
        self.phase = "settling"
        pm, _ = ctl.palm_measured_pose()
        err = float(np.linalg.norm(pm - (self.goal + ctl.admittance.offset_p)))
        return Status.DONE if self.arrive.done(t, err < ctl.cfg.tol_m) else Status.RUNNING

    def result(self) -> dict:
        pm, Rm = self.ctl.palm_measured_pose()
        err = float(np.linalg.norm(pm - self.goal))
        return {"position": pm, "error_m": err,
                "orientation_error_rad": float(np.linalg.norm(rotation_error(Rm, self.R1))),
                "reached": err <= max(self.ctl.cfg.tol_m * 2.5, 0.01)}


class Hand(Activity):
    """Open or close the fingers (position targets; the sim's force cap stops them on contact)."""

    kind = ActivityKind.HAND

    def __init__(self, ctl: Any, params: dict) -> None:
        super().__init__(ctl, params)
        action = params.get("action")
        spec = ctl.kin.spec
        targets = {"open": spec.hand_open_q, "close": spec.hand_closed_q}
        if action not in targets:
            raise BadRequest(f"must be one of {sorted(targets)}, got {action!r}", "action")
        if targets[action] is None:
            raise Impossible(f"the robot model has no {action} posture", "action")
        self.target = np.array(targets[action])

    def start(self, t: float) -> None:
        super().start(t)
        ctl = self.ctl
        ctl.hold_here()
        ctl.move_hand(self.target, ctl.cfg.hand_s)
        self.t_end = t + ctl.cfg.hand_s + ctl.cfg.hand_settle_s
        self.phase = self.params["action"]

    def step(self, t: float, dt: float) -> Status:
        return Status.DONE if t >= self.t_end else Status.RUNNING

    def result(self) -> dict:
        return {"touch": self.ctl.touching(), "q_hand": self.ctl.q[self.ctl.n_arm:].copy()}


class _GraspTail:
    """What reach-grasp-lift and replay share after the first touch: close, lift, hold.

    The lift is Cartesian (straight up from where the hand closed), with admittance off:
    after contact the load is the object. Whether the robot lifted something is judged from
    its own wrist: the compensated downward force grows by the object's weight.
    """

    def _begin_close(self, t: float) -> None:
        ctl = self.ctl
        ctl.hold_here()
        ctl.move_hand(np.array(ctl.kin.spec.hand_closed_q), ctl.cfg.hand_s)
        self.t_phase = t
        self.phase = "close"

    def _close(self, t: float) -> Status:
        cfg = self.ctl.cfg
        if t - self.t_phase >= cfg.hand_s + cfg.hand_settle_s:
            p0, R0 = self.ctl.palm_command_pose()
            self.R = R0
            self._go(p0, R0, p0 + np.array([0.0, 0.0, self.lift_m]), t, duration=cfg.lift_s)
            self.phase = "lift"
        return Status.RUNNING

    def _lift(self, t: float) -> Status:
        if self._follow(t):
            self.phase = "hold"
            self.t_phase = t
            self._fz_acc, self._fz_n = 0.0, 0
        return Status.RUNNING

    def _hold(self, t: float) -> Status:
        ctl = self.ctl
        self._fz_acc += ctl.wrench_world_z()
        self._fz_n += 1
        if t - self.t_phase < ctl.cfg.hold_s:
            return Status.RUNNING
        fingers = [n for n in ctl.touching() if n != ctl.kin.spec.palm_link]
        self.grasped = len(fingers) >= ctl.cfg.min_grasp_links
        load = -(self._fz_acc / max(self._fz_n, 1) - self._fz_ref)
        self.load_n = float(load)
        self.lifted_by_force = bool(self.grasped and load >= ctl.cfg.lift_load_min_n)
        return Status.DONE

    def _go(self, p0: np.ndarray, R0: np.ndarray, p1: np.ndarray, t: float,
            speed: float | None = None, duration: float | None = None) -> None:
        cfg = self.ctl.cfg
        if duration is None:
            ang = float(np.linalg.norm(matrix_to_rotvec(R0.T @ self.R)))
            duration = max(cfg.min_duration_s,
                           float(np.linalg.norm(p1 - p0)) / (speed or cfg.move_speed),
                           ang / cfg.move_rot_speed)
        self.path = MinJerkPose(p0, R0, p1, self.R, duration)
        self.t_path = t

    def _follow(self, t: float) -> bool:
        p, R = self.path.sample(t - self.t_path)
        self.ctl.set_target(p, R)
        return t - self.t_path >= self.path.duration

    def _touch_record(self, t: float) -> dict:
        ctl = self.ctl
        links = ctl.touching()
        pts = ctl.surfaces.points(ctl.q, links) if links else np.zeros((0, 3))
        rec = getattr(self, "rec", None)
        row = rec.n - 1 if rec is not None else -1
        return {"tick": ctl.tick_no, "t": t, "q": ctl.q.copy(), "links": links, "points": pts,
                "row": row}

    def _tail_result(self) -> dict:
        return {"grasped": self.grasped, "lifted_by_force": self.lifted_by_force,
                "load_n": self.load_n}


class ReachGraspLift(_GraspTail, Activity):
    """The paper's default action: reach for a point, close on first touch, lift, hold.

    Phases: approach (to target + approach_m along the approach direction), reach (straight
    in), wait (hold at the target for contact), close, lift, hold. Admittance, when asked
    for, acts during approach/reach/wait only, and its offset persists across those phases,
    so a caregiver's correction is kept rather than undone by the next segment. While the
    hand is being moved (the admittance offset changing) the wait is extended: the robot
    holds still for the caregiver, up to touch_wait_max_s.
    """

    kind = ActivityKind.REACH_GRASP_LIFT

    def __init__(self, ctl: Any, params: dict) -> None:
        super().__init__(ctl, params)
        cfg = ctl.cfg
        self.target = _vec(params, "target", 3)
        self.approach_m = _opt_float(params, "approach_m", 0.0, 0.5)
        self.approach_m = cfg.approach_m if self.approach_m is None else self.approach_m
        self.lift_m = _opt_float(params, "lift_m", 0.0, 0.5)
        self.lift_m = cfg.lift_m if self.lift_m is None else self.lift_m
        adm = params.get("admittance")
        if adm is not None and not isinstance(adm, bool):
            raise BadRequest("expected true/false", "admittance")
        self.admittance_request = adm
        self.R_goal = _orientation(params)
        d = params.get("approach_dir")
        self.approach_dir = np.array([0.0, 0.0, 1.0]) if d is None else _vec(params,
                                                                            "approach_dir", 3)
        n = float(np.linalg.norm(self.approach_dir))
        if n < 1e-6:
            raise BadRequest("must be a non-zero vector", "approach_dir")
        self.approach_dir = self.approach_dir / n
        if np.linalg.norm(self.target - ctl.kin.shoulder_position()) > cfg.reach_limit_m:
            raise Impossible(f"{np.round(self.target, 3).tolist()} is out of the arm's reach",
                             "target")
        self.rec = TrajectoryRecorder(ctl.kin.n, every=cfg.record_every)
        self.first_touch: dict | None = None
        self.grasped = False
        self.lifted_by_force = False
        self.load_n = 0.0
        self._fz_ref = 0.0
        self._phases = {
            "approach": self._approach, "reach": self._reach, "wait": self._wait,
            "close": self._close, "lift": self._lift, "hold": self._hold,
        }

    @property
    def admittance(self) -> bool:  # type: ignore[override]
        return self.phase in ("approach", "reach", "wait")

    def start(self, t: float) -> None:
        super().start(t)
        ctl = self.ctl
        p0, R0 = ctl.palm_command_pose()
        ctl.admittance.clear_offset()
        self.R = R0 if self.R_goal is None else self.R_goal
        pre = self.target + self.approach_dir * self.approach_m
        self._go(p0, R0, pre, t, speed=ctl.cfg.approach_speed)
        self.phase = "approach"
        self._fz_ref = ctl.wrench_world_z()

    def step(self, t: float, dt: float) -> Status:
        ctl = self.ctl
        self.rec.add(ctl.q)
        if self.first_touch is None and self.phase in ("approach", "reach", "wait") \
                and ctl.touch.any():
            self.first_touch = self._touch_record(t)
            self._begin_close(t)
            return Status.RUNNING
        return self._phases[self.phase](t)

    def _approach(self, t: float) -> Status:
        if self._follow(t):
            p0, R0 = self.path.p1, self.path.R1
            self._go(p0, R0, self.target, t, speed=self.ctl.cfg.reach_speed)
            self.phase = "reach"
        return Status.RUNNING

    def _reach(self, t: float) -> Status:
        if self._follow(t):
            self.phase = "wait"
            self.t_phase = t
            self.t_wait0 = t
        return Status.RUNNING

    def _wait(self, t: float) -> Status:
        cfg = self.ctl.cfg
        if self.ctl.admittance_active() and self.ctl.admittance.moving:
            self.t_phase = t  # being guided: keep still and let the hand be moved
        if t - self.t_wait0 >= cfg.touch_wait_max_s:
            return Status.DONE
        return Status.DONE if t - self.t_phase >= cfg.touch_wait_s else Status.RUNNING

    def result(self) -> dict:
        ft = self.first_touch
        empty = {"tick": -1, "q": np.zeros(0), "links": [], "points": np.zeros((0, 3))}
        return {
            "touched": ft is not None,
            "first_touch": ft if ft is not None else empty,
            "touch": self.ctl.touching(),
            "trajectory": self.rec.array(),
            "dt": self.ctl.dt * self.rec.every,
            **self._tail_result(),
        }


class Replay(_GraspTail, Activity):
    """Move to a recorded trajectory's first row, then play it back at its own rate.

    With close_on_touch (a learned grasp): at the first touch the playback stops where the
    hand is, the fingers close, the hand lifts and holds, as in reach-grasp-lift.
    """

    kind = ActivityKind.REPLAY
    admittance = False

    def __init__(self, ctl: Any, params: dict) -> None:
        super().__init__(ctl, params)
        traj = np.asarray(params["trajectory"], dtype=np.float64)
        if traj.ndim != 2 or traj.shape[1] != ctl.kin.n or len(traj) < 1:
            raise BadRequest(f"expected shape (T, {ctl.kin.n}) with T >= 1, got {traj.shape}",
                             "trajectory")
        if not np.isfinite(traj).all():
            raise BadRequest("contains NaN or infinity", "trajectory")
        self.traj = np.clip(traj, ctl.kin.lower, ctl.kin.upper)
        self.clipped = bool(np.any(self.traj != traj))
        dt = _opt_float(params, "dt", 1e-4, 1.0)
        self.row_dt = dt if dt is not None else ctl.cfg.dt
        cot = params.get("close_on_touch", False)
        if not isinstance(cot, bool):
            raise BadRequest("expected true/false", "close_on_touch")
        self.close_on_touch = cot
        self.lift_m = _opt_float(params, "lift_m", 0.0, 0.5)
        self.lift_m = ctl.cfg.lift_m if self.lift_m is None else self.lift_m
        self.first_touch: dict | None = None
        self.grasped = False
        self.lifted_by_force = False
        self.load_n = 0.0
        self._fz_ref = 0.0
        self.R = np.eye(3)
        self._tail = {"close": self._close, "lift": self._lift, "hold": self._hold}

    def start(self, t: float) -> None:
        super().start(t)
        ctl, cfg = self.ctl, self.ctl.cfg
        first = self.traj[0]
        dist = float(np.max(np.abs(first - ctl.q_cmd)))
        T = max(cfg.min_duration_s, dist / cfg.replay_lead_speed)
        self.lead = JointPath(ctl.q_cmd, first, t, T)
        ctl.hand_path = None
        ctl.set_joint_mode()
        self.t_play = t + T
        self.T_play = (len(self.traj) - 1) * self.row_dt
        self.arrive = _Arrive(self.t_play + self.T_play, cfg.settle_s)
        self.phase = "lead"
        self._fz_ref = ctl.wrench_world_z()

    def step(self, t: float, dt: float) -> Status:
        ctl = self.ctl
        if self.phase in self._tail:
            return self._tail[self.phase](t)
        if self.close_on_touch and self.first_touch is None and ctl.touch.any():
            self.first_touch = self._touch_record(t)
            ctl.q_cmd[: ctl.n_arm] = ctl.q[: ctl.n_arm]  # stop where the hand is
            self._begin_close(t)
            return Status.RUNNING
        if self.phase == "lead":
            if self.lead.sample(t, ctl.q_cmd):
                self.phase = "play"
                if self.close_on_touch:
                    self._fz_ref = ctl.wrench_world_z()
            return Status.RUNNING
        if self.phase == "creep":
            if self._follow(t):
                return Status.DONE  # crept on and found nothing to grasp
            return Status.RUNNING
        x = min((t - self.t_play) / self.row_dt, len(self.traj) - 1.0)
        i = int(x)
        if i >= len(self.traj) - 1:
            ctl.q_cmd[:] = self.traj[-1]
            self.phase = "settling"
            if self.close_on_touch and self._start_creep(t):
                return Status.RUNNING
        else:
            a = x - i
            np.multiply(self.traj[i], 1.0 - a, out=ctl.q_cmd)
            ctl.q_cmd += a * self.traj[i + 1]
        na = ctl.n_arm
        err = float(np.max(np.abs(ctl.q[:na] - self.traj[-1, :na])))
        return Status.DONE if self.arrive.done(t, err < ctl.cfg.tol_rad) else Status.RUNNING

    def _start_creep(self, t: float) -> bool:
        """Trajectory over and no touch yet: carry on slowly the way the hand was moving
        (the last 0.3 s of the trajectory) for up to creep_m, as a reach does until contact."""
        ctl, cfg = self.ctl, self.ctl.cfg
        k = max(1, min(len(self.traj) - 1, int(round(0.3 / self.row_dt))))
        p1, R1 = ctl.kin.palm(self.traj[-1])
        p0, _ = ctl.kin.palm(self.traj[-1 - k])
        d = p1 - p0
        n = float(np.linalg.norm(d))
        if n < 1e-3 or cfg.creep_m <= 0.0:
            return False
        self.R = R1
        self._go(p1, R1, p1 + d / n * cfg.creep_m, t, speed=cfg.creep_speed)
        self.phase = "creep"
        return True

    def result(self) -> dict:
        na = self.ctl.n_arm
        out = {"q": self.ctl.q.copy(), "clipped": self.clipped,
               "error_rad": float(np.max(np.abs(self.ctl.q[:na] - self.traj[-1, :na])))}
        if self.close_on_touch:
            ft = self.first_touch
            out["touched"] = ft is not None
            out["first_touch"] = ft if ft is not None else {
                "tick": -1, "q": np.zeros(0), "links": [], "points": np.zeros((0, 3))}
            out["touch"] = self.ctl.touching()
            out.update(self._tail_result())
        return out


class Release(Activity):
    """Open the hand, then retreat straight up (letting go of a held object)."""

    kind = ActivityKind.RELEASE
    admittance = False

    def start(self, t: float) -> None:
        super().start(t)
        ctl = self.ctl
        ctl.hold_here()
        ctl.move_hand(np.array(ctl.kin.spec.hand_open_q), ctl.cfg.hand_s)
        self.t_open = t + ctl.cfg.hand_s + ctl.cfg.hand_settle_s
        self.phase = "open"

    def step(self, t: float, dt: float) -> Status:
        ctl, cfg = self.ctl, self.ctl.cfg
        if self.phase == "open":
            if t >= self.t_open:
                p0, R0 = ctl.palm_command_pose()
                self.path = MinJerkPose(p0, R0, p0 + np.array([0.0, 0.0, cfg.release_up_m]),
                                        R0, max(cfg.min_duration_s, cfg.release_up_m /
                                                cfg.move_speed))
                self.t_path = t
                self.phase = "retreat"
            return Status.RUNNING
        p, R = self.path.sample(t - self.t_path)
        ctl.set_target(p, R)
        return Status.DONE if t - self.t_path >= self.path.duration else Status.RUNNING

    def result(self) -> dict:
        p, _ = self.ctl.palm_measured_pose()
        return {"touch": self.ctl.touching(), "position": p}


class Calibrate(Activity):
    """Sample static wrist orientations, average the F/T reading at each, fit the model."""

    kind = ActivityKind.CALIBRATE
    admittance = False

    def __init__(self, ctl: Any, params: dict) -> None:
        super().__init__(ctl, params)
        cfg = ctl.cfg
        n = params.get("n_poses")
        if n is None:
            n = cfg.calib_poses
        if isinstance(n, bool) or not isinstance(n, int) or not 12 <= n <= 500:
            raise BadRequest(f"must be an integer in [12, 500], got {n!r}", "n_poses")
        self.n = n
        self.model = None

    def start(self, t: float) -> None:
        super().start(t)
        ctl, cfg = self.ctl, self.ctl.cfg
        kin = ctl.kin
        na = ctl.n_arm
        base = (ctl.q_home[:na] if ctl.q_home is not None else ctl.q_cmd[:na]).copy()
        q_hand = ctl.q_cmd[na:].copy()
        links = [kin.palm_index, *kin.touch_index]

        def high_enough(qa: np.ndarray) -> bool:
            kin.set_q(np.concatenate([qa, q_hand]))
            return bool(kin.link_positions(links)[:, 2].min() >= cfg.calib_min_z)

        self.poses = sample_wrist_poses(base, self.n, kin.lower[:na], kin.upper[:na],
                                        height_ok=high_enough, seed=cfg.calib_seed)
        self.back = ctl.q_cmd[:na].copy()
        self.Rs = np.empty((self.n, 3, 3))
        self.W = np.empty((self.n, 6))
        self.i = 0
        self._acc = np.zeros(6)
        self._k = 0
        ctl.set_joint_mode()
        self._next(t)

    def _next(self, t: float) -> None:
        ctl, cfg = self.ctl, self.ctl.cfg
        na = ctl.n_arm
        goal = self.poses[self.i] if self.i < self.n else self.back
        self.path = JointPath(ctl.q_cmd[:na], goal, t, cfg.calib_move_s)
        self.t_avg = t + cfg.calib_move_s + cfg.calib_settle_s
        self.t_end = self.t_avg + cfg.calib_avg_s
        self._acc[:] = 0.0
        self._k = 0
        self.phase = f"pose {self.i + 1}/{self.n}" if self.i < self.n else "returning"

    def step(self, t: float, dt: float) -> Status:
        ctl = self.ctl
        self.path.sample(t, ctl.q_cmd[: ctl.n_arm])
        if self.i >= self.n:
            if t >= self.path.t0 + self.path.T:
                return Status.DONE
            return Status.RUNNING
        if t >= self.t_avg:
            self._acc += ctl.wrench
            self._k += 1
        if t >= self.t_end and self._k > 0:
            self.Rs[self.i] = ctl.kin.sensor_rotation(ctl.q)
            self.W[self.i] = self._acc / self._k
            self.i += 1
            if self.i == self.n:
                self.model = fit(self.Rs, self.W, ridge=ctl.cfg.calib_ridge)
                ctl.set_compensation(self.model)
            self._next(t)
        return Status.RUNNING

    def result(self) -> dict:
        m = self.model
        return {"rms_force_n": m.rms_force_n, "rms_torque_nm": m.rms_torque_nm, "n": m.n,
                "features": m.features, "loo_force_n": m.loo_force_n,
                "loo_torque_nm": m.loo_torque_nm}


ACTIVITIES: dict[ActivityKind, type[Activity]] = {
    cls.kind: cls for cls in (MoveJoints, MoveTo, Hand, ReachGraspLift, Replay, Release,
                               Calibrate)
}
