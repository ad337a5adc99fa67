"""The pure control loop: one ``tick(state) -> q_command`` per sim tick, no bus.

The Controller owns the commanded joint vector and composes three things every tick:
the current activity (which sets either joint targets or a nominal Cartesian palm pose),
the admittance offset (added to the Cartesian pose while the activity allows it), and the
hand's own joint motion. A Cartesian pose becomes joints by one damped-least-squares step
from the previous command, skipped once converged so a still hand costs almost nothing.
"""

from __future__ import annotations

from collections.abc import Callable
from operator import itemgetter
from typing import Any

import numpy as np

from services.common.errors import Busy, Impossible, RequestError
from services.force_control.activity import Activity, ActivityKind, Status
from services.force_control.admittance import Admittance, AdmittanceParams
from services.force_control.compensation import CompensationModel, TareCompensation
from services.force_control.config import ForceControlConfig
from services.force_control.kinematics import (
    DlsIk,
    JointPath,
    Kinematics,
    LinkSurfaces,
    rotvec_to_matrix,
)

DoneCallback = Callable[[dict | None, RequestError | None], None]


class Idle(Activity):
    """Hold the pose the hand had when the last activity ended (admittance may move it).

    Not while the fingers hold something: the load's weight would read as a push and pull
    the hand down, so a global admittance setting pauses while two finger links touch.
    """

    kind = ActivityKind.IDLE

    @property
    def admittance(self) -> bool:  # type: ignore[override]
        return not self.ctl.holding()

    def start(self, t: float) -> None:
        super().start(t)
        self.phase = "hold"
        self.ctl.hold_here()

    def step(self, t: float, dt: float) -> Status:
        return Status.RUNNING


class Controller:
    """Tick-driven controller. Not thread-safe: call tick/start/cancel from one thread."""

    def __init__(self, kin: Kinematics, cfg: ForceControlConfig | None = None,
                 registry: dict[ActivityKind, type[Activity]] | None = None) -> None:
        from services.force_control.behaviors import ACTIVITIES

        self.kin = kin
        self.cfg = cfg or ForceControlConfig()
        self.registry: dict[ActivityKind, type[Activity]] = dict(registry or ACTIVITIES)
        self.registry[ActivityKind.IDLE] = Idle
        n_arm = kin.n_arm
        self.n_arm = n_arm
        home = kin.spec.home_q
        self.q_home = np.array(home, dtype=np.float64) if home is not None else None
        self.ik = DlsIk(kin, damping=self.cfg.ik_damping, rot_weight=self.cfg.ik_rot_weight,
                        nullspace_gain=self.cfg.ik_nullspace_gain, q_rest=self.q_home)
        c = self.cfg
        self.admittance = Admittance(AdmittanceParams(
            k_f=c.k_f, k_m=c.k_m, deadband_n=c.deadband_n, deadband_nm=c.deadband_nm,
            smoothing=c.smoothing, max_speed=c.max_speed), enabled=c.admittance)
        self.compensation: CompensationModel | None = None
        self.surfaces = LinkSurfaces(kin)
        self._tare: TareCompensation | None = None
        self._tare_acc = np.zeros(6)
        self._tare_n = 0
        # latest sensor state
        self.tick_no = -1
        self.t = 0.0
        self.dt = c.dt
        self.q = np.zeros(kin.n)
        self.dq = np.zeros(kin.n)
        self.wrench = np.zeros(6)
        self.touch = np.zeros(len(kin.spec.touch_links), dtype=np.uint8)
        slots = [i for i, n in enumerate(kin.spec.touch_links) if n != kin.spec.palm_link]
        self._finger_slots = np.array(slots, dtype=np.int64)
        # holding() runs a few times a tick: on a list, not a numpy fancy index (~4x cheaper)
        self._finger_pick = (itemgetter(*slots) if len(slots) > 1
                             else lambda t: [t[i] for i in slots])
        self.f_ext = np.zeros(3)
        self.m_ext = np.zeros(3)
        # command
        self.q_cmd = np.zeros(kin.n)
        self.cart = False
        self.p_nom = np.zeros(3)
        self.R_nom = np.eye(3)
        self._converged = False
        self.pos_err = 0.0
        self.rot_err = 0.0
        self.hand_path: JointPath | None = None
        self.activity: Activity | None = None
        self._on_done: DoneCallback | None = None
        self._pending: tuple[Activity, DoneCallback | None] | None = None
        self._started = False
        self._adm_was_active = False
        self.admittance_override: bool | None = None
        self.resyncs = 0
        self._R_q: list[float] | None = None  # the arm joints _R_sensor is for
        self._R_sensor = np.eye(3)

    # ------------------------------------------------------------------ commands
    @property
    def busy(self) -> bool:
        return self._pending is not None or (
            self.activity is not None and self.activity.kind is not ActivityKind.IDLE)

    def quiescent(self) -> bool:
        """Nothing to do: no activity, no admittance, the command no longer changes. The sim
        may then hold still (a lockstep run is a function of its seed, not of idle time)."""
        return (self._pending is None and self.hand_path is None
                and (self.activity is None or self.activity.kind is ActivityKind.IDLE)
                and (not self.cart or self._converged) and not self.admittance_active())

    def start(self, kind: ActivityKind, params: dict[str, Any] | None = None,
              on_done: DoneCallback | None = None) -> Activity:
        """Queue an activity for the next tick; Busy if one is running (cancel first)."""
        if self.busy:
            current = self._pending[0] if self._pending else self.activity
            raise Busy(f"activity {current.kind.value} is running; send cancel first")
        cls = self.registry.get(kind)
        if cls is None:
            raise ValueError(f"no activity registered for {kind}")
        act = cls(self, dict(params or {}))  # validates params (raises BadRequest)
        self._pending = (act, on_done)
        return act

    def cancel(self) -> bool:
        """Stop the running activity where the command is now; its caller gets an error."""
        from services.common.errors import Impossible

        stopped = False
        if self._pending is not None:
            _, cb = self._pending
            self._pending = None
            if cb is not None:
                cb(None, Impossible("cancelled by force_control/cancel"))
            stopped = True
        if self.activity is not None and self.activity.kind is not ActivityKind.IDLE:
            self._finish(None, Impossible("cancelled by force_control/cancel"))
            stopped = True
        return stopped

    # ------------------------------------------------------------------ helpers for activities
    def palm_command_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Palm pose of the current joint command (where the hand is told to be)."""
        return self.kin.palm(self.q_cmd)

    def palm_measured_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.kin.palm(self.q)

    def hold_here(self) -> None:
        """Switch to Cartesian hold at the commanded pose and fold in the admittance offset."""
        p, R = self.palm_command_pose()
        self.admittance.clear_offset()
        self.set_target(p, R)

    def set_target(self, p: np.ndarray, R: np.ndarray) -> None:
        """Nominal Cartesian palm pose for this tick (the admittance offset is added)."""
        self.cart = True
        self.p_nom[:] = p
        self.R_nom[:] = R
        self._converged = False

    def set_joint_mode(self) -> None:
        """The activity writes ``q_cmd[:n_arm]`` itself this tick."""
        self.cart = False

    def move_hand(self, q_hand: np.ndarray, duration: float) -> None:
        self.hand_path = JointPath(self.q_cmd[self.n_arm:], q_hand, self.t, duration)

    def holding(self) -> bool:
        """Two or more finger links (not the palm) in contact: something is in the hand."""
        return sum(self._finger_pick(self.touch.tolist())) >= 2

    def touching(self) -> list[str]:
        names = self.kin.spec.touch_links
        return [names[i] for i in np.flatnonzero(self.touch)]

    def desired_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Nominal pose plus the admittance offset."""
        off = self.admittance
        return self.p_nom + off.offset_p, rotvec_to_matrix(off.offset_rv) @ self.R_nom

    def set_compensation(self, model: CompensationModel | None) -> None:
        self.compensation = model
        self.admittance.reset_filter()

    def admittance_active(self) -> bool:
        act = self.activity
        if act is None or not act.admittance:
            return False
        if self.admittance_override is not None:
            return self.admittance_override
        return self.admittance.enabled

    # ------------------------------------------------------------------ the tick
    def tick(self, state: dict) -> np.ndarray:
        """One control step for one sim state; returns the (23,) command (reused array)."""
        q = state["q"]
        t = float(state["t"])
        if not self._started:
            self._started = True
            self.q_cmd[:] = q
            self.kin.clamp(self.q_cmd)
            self.t = t
            self._enter(Idle(self, {}), None)
        else:
            dt = t - self.t
            self.dt = dt if 0.0 < dt <= 0.1 else self.cfg.dt
            tick = int(state["tick"])
            # the sim restarts its tick count at every scene reset: that is the only jump signal;
            # a lagging arm (smoothed targets, velocity limits, contact) is not a reset
            if tick < self.tick_no:
                self._resync(q, t)
        self.t = t
        self.tick_no = int(state["tick"])
        self.q[:] = q
        self.wrench[:] = state["wrench"]
        touch = state.get("touch")
        if touch is not None and len(touch) == len(self.touch):
            self.touch[:] = touch
        if self._pending is not None:
            act, cb = self._pending
            self._pending = None
            if self.activity is not None and self.activity.kind is ActivityKind.IDLE:
                self.activity = None
            self._enter(act, cb)

        active = self.admittance_active()
        if active:
            self._admittance_step()
        elif self._adm_was_active:
            self.admittance.reset_filter()
        self._adm_was_active = active

        act = self.activity
        try:
            status = act.step(t, self.dt)
        except RequestError as exc:
            self._finish(None, exc)
            status = Status.RUNNING
        if status is Status.DONE:
            self._finish(act.result(), None)

        if self.cart and not self._converged:
            self._ik_step()
        hp = self.hand_path
        if hp is not None and hp.sample(t, self.q_cmd[self.n_arm:]):
            self.hand_path = None
        return self.q_cmd

    def _resync(self, q: np.ndarray, t: float) -> None:
        """The world was reset (the tick count restarted): adopt the measured joints."""
        self.resyncs += 1
        self.q_cmd[:] = q
        self.kin.clamp(self.q_cmd)
        self.hand_path = None
        self.admittance.clear_offset()
        self.admittance.reset_filter()
        self.retare()
        self.t = t
        if self.activity is not None and self.activity.kind is not ActivityKind.IDLE:
            self._finish(None, Impossible("the robot state jumped (scene reset?)"))
        else:
            self._enter(Idle(self, {}), None)

    def _sensor_rotation(self) -> np.ndarray:
        """F/T frame rotation from the measured joints; reused while the arm is still (the
        test on Python floats: with the fast chain, numpy's would cost about the FK)."""
        q = self.q[: self.n_arm].tolist()
        last = self._R_q
        if last is None or any(abs(a - b) > 1e-4 for a, b in zip(q, last, strict=True)):
            self._R_sensor = self.kin.sensor_rotation(self.q)
            self._R_q = q
        return self._R_sensor

    def _admittance_step(self) -> None:
        R = self._sensor_rotation()
        model = self.compensation
        if model is not None:
            f, m = model.compensate(self.wrench, R)
        else:
            if self._tare is None:
                self._tare_acc += self.wrench
                self._tare_n += 1
                if self._tare_n < self.cfg.tare_ticks:
                    return
                mean = self._tare_acc / self._tare_n
                self._tare = TareCompensation(mean[:3].copy(), mean[3:].copy())
            f, m = self._tare.compensate(self.wrench, R)
        self.f_ext[:] = f
        self.m_ext[:] = m
        adm = self.admittance
        p_prev, rv_prev = adm.offset_p.copy(), adm.offset_rv.copy()
        if adm.update(f, m, self.dt):
            self._converged = False
            # anti-windup: while the arm cannot follow (IK lagging), the offset stops growing
            # instead of running away from where the hand really is
            if self.pos_err > self.cfg.windup_m:
                adm.offset_p[:] = p_prev
            if self.rot_err > self.cfg.windup_rad:
                adm.offset_rv[:] = rv_prev

    def wrench_world_z(self) -> float:
        """Compensated vertical external force (world z, N) from the current reading.

        Used to feel a held load; computed on demand (not only while admittance runs)."""
        R = self._sensor_rotation()
        if self.compensation is not None:
            f, _ = self.compensation.compensate(self.wrench, R)
        elif self._tare is not None:
            f, _ = self._tare.compensate(self.wrench, R)
        else:
            f = -(R @ self.wrench[:3])
        return float(f[2])

    def retare(self) -> None:
        """Forget the tare (taken again over the next ticks): after the wrist reorients."""
        self._tare = None
        self._tare_acc[:] = 0.0
        self._tare_n = 0

    def _ik_step(self) -> None:
        p_des, R_des = self.desired_pose()
        ik = self.ik
        ik.max_step_rad = self.cfg.max_joint_speed * self.dt
        q_new, pe, re = ik.step(self.q_cmd[: self.n_arm], p_des, R_des)
        self.q_cmd[: self.n_arm] = q_new
        self.pos_err, self.rot_err = pe, re
        if pe < 1e-5 and re < 1e-4:
            self._converged = True

    def _enter(self, act: Activity, cb: DoneCallback | None) -> None:
        self.activity = act
        self._on_done = cb
        self.admittance_override = getattr(act, "admittance_request", None)
        try:
            act.start(self.t)
        except RequestError as exc:
            self._finish(None, exc)

    def _finish(self, result: dict | None, err: RequestError | None) -> None:
        cb = self._on_done
        self._on_done = None
        self.activity = None
        self.admittance_override = None
        self._enter(Idle(self, {}), None)
        if cb is not None:
            cb(result, err)

    # ------------------------------------------------------------------ reporting
    def status(self) -> dict:
        act = self.activity
        p, R = self.kin.palm(self.q) if self._started else (np.zeros(3), np.eye(3))
        from services.force_control.kinematics import matrix_to_quat

        adm = self.admittance
        P = adm.params
        return {
            "activity": act.describe() if act is not None else {"kind": "none"},
            "tick": self.tick_no,
            "t": self.t,
            "hand": {"position": p, "orientation": matrix_to_quat(R),
                     "touch": self.touching()},
            "ik": {"pos_err_m": self.pos_err, "rot_err_rad": self.rot_err,
                   "converged": self._converged},
            "admittance": {"enabled": adm.enabled, "active": self.admittance_active(),
                           "k_f": P.k_f, "k_m": P.k_m, "deadband_n": P.deadband_n,
                           "deadband_nm": P.deadband_nm, "smoothing": P.smoothing,
                           "offset_m": adm.offset_p.copy(), "f_ext": self.f_ext.copy(),
                           "m_ext": self.m_ext.copy(), "f_filt": adm.f_filt.copy(),
                           "compensation": "model" if self.compensation is not None
                           else ("tare" if self._tare is not None else "none")},
            "compensation": self.compensation.summary() if self.compensation else None,
        }
