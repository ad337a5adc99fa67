"""The paper's three imitation behaviours (3.5.1): grasp, release, push, as one Activity.

Each behaviour is a hand trajectory through via points given as offsets from the perceived
object centre c: *initial* (fixed: between the object and the torso, to the robot's right),
*target* (fixed per behaviour: the palm meets the object's right side in grasp/release, the
fingers in push) and *final* = c + rho_f. A push toward the robot's right (rho_f lateral
below -bh_push_flip_m) mirrors its initial and target points to the object's left side and
pushes with the backs of the fingers: a hand that only pushes leftwards cannot sweep an
object off the near edge of the table, which the Fig. 8 demonstration's last step needs.
Grasp and release close the hand on the first
touch near the target; release opens it fully at the final point and backs off; push keeps
the hand as it is (opening it first if something is held) and drives through the object
toward the final point.

A release whose final point rests the object on the table is a put-down, done the way a
hand sets a thing down: the carry stops a little above the table, the hand lowers at a
slow constant speed until the wrist feels the table take the load (the upward force rises
over what it read while holding still above), opens slowly, backs away from the object
sideways and only then rises. Opening in the air dropped the object from wherever the
hand's estimate of it had put it (the grip slips, so the estimate goes stale), and a
diagonal retreat dragged the palm over it: a ball rolled off.

The hand works sideways: palm facing +y (left), index side up, fingers pointing forward and
horizontal, so the fingers wrap the object's front and the mounting tilt keeps the wrist
above the table. The "hand point" is where the object's centre sits relative to the palm:
measured from the perceived centre when the hand closes (or, with the object already held,
when the behaviour starts). rho_f moves that point, so a held object moves by rho_f.

Whether the object is already in the hand is decided from the robot's own sensors only:
fingers flexed (measured joints) and two touch links in contact, one of them a finger (a
small object is often pinched between the thumb and the palm while the fingers close past),
with the perceived centre at the hand (so another object on the table is not taken for it).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.common.errors import BadRequest, Impossible
from services.force_control.activity import Activity, ActivityKind, Status
from services.force_control.kinematics import MinJerkPose, matrix_to_rotvec
from services.force_control.primitives import ACTIVITIES as _PRIMITIVES
from services.force_control.primitives import _vec

BEHAVIORS = ("grasp", "release", "push")
#: palm orientation of every behaviour (columns: palm front +y, index side +z, fingers +x)
R_SIDE = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
_UP = np.array([0.0, 0.0, 1.0])


def rest_on_table(center: np.ndarray, extent: np.ndarray, table_z: float,
                  resting_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Complete a perceived box that rests on the table down to the table top.

    One oblique view from above misses an object's lower part, so its box centre reads
    high (measured on the stack: a 3.5 cm ball's centre 1.6 cm high, a 5 cm cube's 0.8 cm,
    which lifts the palm above a ball's equator). A box whose bottom is within
    ``resting_m`` of the table is taken to stand on it.
    """
    top = center[2] + extent[2] / 2
    if center[2] - extent[2] / 2 - table_z > resting_m or top <= table_z:
        return center, extent
    c, e = center.copy(), extent.copy()
    c[2], e[2] = (table_z + top) / 2, top - table_z
    return c, e

class Behavior(Activity):
    """grasp | release | push on one object; see the module docstring for the via points."""

    kind = ActivityKind.BEHAVIOR
    admittance = False

    def __init__(self, ctl: Any, params: dict) -> None:
        super().__init__(ctl, params)
        cfg = ctl.cfg
        b = params.get("behavior")
        if b not in BEHAVIORS:
            raise BadRequest(f"must be one of {list(BEHAVIORS)}, got {b!r}", "behavior")
        self.behavior: str = b
        self.center = _vec(params, "center", 3)
        self.rho_f = _vec(params, "rho_f", 3)
        if params.get("extent") is None:
            self.extent = np.full(3, cfg.bh_default_extent_m)
        else:
            self.extent = _vec(params, "extent", 3)
            if (self.extent < 0.0).any() or (self.extent > 0.5).any():
                raise BadRequest("each size must be within [0, 0.5] m", "extent")
        self.center, self.extent = rest_on_table(self.center, self.extent, cfg.bh_table_z_m,
                                                 cfg.bh_resting_m)
        if np.abs(self.rho_f).max() > cfg.bh_max_rho_m:
            raise BadRequest(f"each component must be within +-{cfg.bh_max_rho_m} m", "rho_f")
        shoulder = ctl.kin.shoulder_position()
        if np.linalg.norm(self.center - shoulder) > cfg.reach_limit_m:
            raise Impossible(f"{np.round(self.center, 3).tolist()} is out of the arm's reach",
                             "center")
        if np.linalg.norm(self.center + self.rho_f - shoulder) > cfg.reach_limit_m:
            raise Impossible("center + rho_f is out of the arm's reach", "rho_f")
        # +1: the hand works from the object's right side (-y); -1: a rightward push
        self.side = -1.0 if (b == "push" and self.rho_f[1] < -cfg.bh_push_flip_m) else 1.0
        self.touched = False
        self.in_hand_before = False
        self.skipped_initial = False
        self.e = np.zeros(3)  # object centre relative to the palm (the hand point offset)
        self.final_goal = self.center + self.rho_f  # where the hand point is asked to go
        self.palm_final = np.zeros(3)
        self.path: MinJerkPose | None = None
        self.legs: list[tuple[np.ndarray, float, str]] = []
        # put-down (release onto the table): the lowering's state, preallocated
        self.put_down = self.behavior == "release" and bool(
            self.final_goal[2] - self.extent[2] / 2 - cfg.bh_table_z_m <= cfg.bh_setdown_near_m)
        self.z_floor = 0.0  # lowest palm height the lowering may reach
        self.p_low = np.zeros(3)
        self.up_row = np.zeros(3)  # world z in the sensor frame (fixed hand orientation)
        self.f_ref = 0.0
        self.f_filt = 0.0
        self.n_ref = 0
        self.lowered_m = 0.0
        self.support = False
        self.t_lower = 0.0
        self.t_phase = 0.0
        self.open_s = cfg.hand_s

    # ------------------------------------------------------------------ geometry
    def _target(self) -> np.ndarray:
        """Palm position touching the object's right side (palm or fingers, per behaviour)."""
        cfg = self.ctl.cfg
        c, half = self.center, self.extent / 2
        back = cfg.bh_push_back_m if self.behavior == "push" else cfg.bh_grasp_back_m
        y = c[1] - half[1] - cfg.bh_palm_half_m
        if self.behavior == "push":
            # the fingers' pads (or, mirrored, their backs) meet the object, not the palm
            y = c[1] - self.side * (half[1] + cfg.bh_finger_r_m)
        z = max(c[2] + cfg.bh_grasp_dz_m, cfg.bh_palm_min_z)
        return np.array([c[0] - back, y, z])

    def _initial(self, target: np.ndarray) -> np.ndarray:
        cfg = self.ctl.cfg
        return target + np.array([-cfg.bh_init_back_m, -self.side * cfg.bh_init_side_m,
                                  cfg.bh_init_up_m])

    def _palm_goal(self, holding: bool) -> np.ndarray:
        """Palm position that brings the hand point to c + rho_f, kept above the table."""
        cfg = self.ctl.cfg
        p = self.final_goal - self.e
        zmin = cfg.bh_palm_min_z
        if holding:  # the held object must not be driven into the table either
            zmin = max(zmin, self.extent[2] / 2 + cfg.bh_put_clear_m - self.e[2])
        p[2] = max(p[2], zmin)
        return p

    def _carry_goal(self) -> np.ndarray:
        """Where the carry with the object ends: a put-down stops above the table, and the
        lowering may go on below the estimated contact height (the estimate goes stale when
        the grip slips)."""
        cfg = self.ctl.cfg
        p = self._palm_goal(True)
        if self.put_down:
            self.z_floor = max(cfg.bh_setdown_min_z, p[2] - cfg.bh_setdown_below_m)
            p[2] += cfg.bh_setdown_above_m
        return p

    def _up_force(self) -> float:
        """Upward force on the hand along world z from the raw wrist reading (N). The hand
        keeps its orientation while it lowers, so the compensation's terms are constant and
        drop out of the rise over the reference; plain floats, no allocation."""
        w, u = self.ctl.wrench, self.up_row
        return -(u[0] * w[0] + u[1] * w[1] + u[2] * w[2])

    # ------------------------------------------------------------------ sensing
    def _in_hand(self) -> bool:
        ctl = self.ctl
        na = ctl.n_arm
        closed = np.asarray(ctl.kin.spec.hand_closed_q)
        opened = np.asarray(ctl.kin.spec.hand_open_q)
        span = np.maximum(np.abs(closed - opened), 1e-6)
        flex = float(np.mean(np.abs(ctl.q[na:] - opened) / span))
        if flex < ctl.cfg.bh_closed_frac:
            return False
        fingers = int(ctl.touch[ctl._finger_slots].sum())
        return fingers >= 1 and int(ctl.touch.sum()) >= 2  # e.g. thumb against palm

    # ------------------------------------------------------------------ path legs
    def _queue(self, p: np.ndarray, speed: float, phase: str) -> None:
        self.legs.append((np.asarray(p, dtype=np.float64).copy(), speed, phase))

    def _next_leg(self, t: float) -> bool:
        """Start the next queued leg from the commanded pose; False when none is left."""
        ctl, cfg = self.ctl, self.ctl.cfg
        while self.legs:
            p1, speed, phase = self.legs.pop(0)
            p0, R0 = ctl.palm_command_pose()
            dist = float(np.linalg.norm(p1 - p0))
            ang = float(np.linalg.norm(matrix_to_rotvec(R0.T @ R_SIDE)))
            if dist < 1e-3 and ang < 1e-3:
                continue
            T = max(cfg.min_duration_s, dist / speed, ang / cfg.move_rot_speed)
            self.path = MinJerkPose(p0, R0, p1, R_SIDE, T)
            self.t_path = t
            self.phase = phase
            ctl.set_target(p0, R0)
            return True
        self.path = None
        return False

    def _follow(self, t: float) -> bool:
        p, R = self.path.sample(t - self.t_path)
        self.ctl.set_target(p, R)
        return t - self.t_path >= self.path.duration

    # ------------------------------------------------------------------ phases
    def start(self, t: float) -> None:
        super().start(t)
        ctl, cfg = self.ctl, self.ctl.cfg
        ctl.admittance.clear_offset()
        ctl.hold_here()
        palm, _ = ctl.palm_command_pose()
        # held, and this is the held object (not another one elsewhere on the table)
        self.in_hand_before = self._in_hand() and bool(
            np.linalg.norm(self.center - palm) <= cfg.bh_held_radius_m)
        if self.in_hand_before:
            self.skipped_initial = True
            self.e = self.center - palm
            if self.behavior == "push":  # the fingers fully extend first, then the move
                ctl.move_hand(np.array(ctl.kin.spec.hand_open_q), cfg.hand_s)
                self._queue(self._palm_goal(False), cfg.bh_push_speed, "push")
            else:
                self._queue(self._carry_goal(), cfg.bh_carry_speed, "carry")
            self._next_leg(t)
            return
        # not held: open, go round to the initial point (over the top), approach the target
        ctl.move_hand(np.array(ctl.kin.spec.hand_open_q), cfg.hand_s)
        target = self._target()
        init = self._initial(target)
        p0, _ = ctl.palm_command_pose()
        top = self.center[2] + self.extent[2] / 2
        z_safe = max(init[2], top + cfg.bh_clear_m)
        if p0[2] < z_safe - 1e-3 or np.linalg.norm((init - p0)[:2]) > 0.02:
            self._queue(np.array([p0[0], p0[1], max(p0[2], z_safe)]), cfg.move_speed, "to_initial")
            self._queue(np.array([init[0], init[1], max(p0[2], z_safe)]), cfg.move_speed,
                        "to_initial")
        self._queue(init, cfg.move_speed, "to_initial")
        self._queue(target, cfg.reach_speed, "approach")
        self.target = target
        self._next_leg(t)
        if self.path is None:
            self.phase = "approach"

    def step(self, t: float, dt: float) -> Status:
        ctl, cfg = self.ctl, self.ctl.cfg
        ph = self.phase
        if ph in ("approach", "creep", "push") and not self.skipped_initial \
                and ctl.touch.any():
            self.touched = True
            if self.behavior != "push":
                return self._begin_close(t)
        if ph == "close":
            if t - self.t_phase >= cfg.bh_close_s + cfg.hand_settle_s:
                self._queue(self._carry_goal(), cfg.bh_carry_speed, "carry")
                if not self._next_leg(t):
                    return self._end_of_motion(t)
            return Status.RUNNING
        if ph == "feel":
            self.f_ref += self._up_force()
            self.n_ref += 1
            if t - self.t_phase >= cfg.bh_feel_s:
                self.f_ref /= self.n_ref
                self.f_filt = self.f_ref
                self.t_lower = t
                self.phase = "lower"
            return Status.RUNNING
        if ph == "lower":
            return self._lower(t, dt)
        if ph == "open":
            if t - self.t_phase >= self.open_s + cfg.hand_settle_s:
                p, _ = ctl.palm_command_pose()
                # away from the object first (the palm would drag it), then up
                p[1] -= self.side * cfg.bh_retreat_side_m
                self._queue(p, cfg.bh_retreat_speed, "retreat")
                p = p.copy()
                p[2] += cfg.bh_retreat_up_m
                self._queue(p, cfg.move_speed, "retreat")
                self._measure_final()
                if not self._next_leg(t):
                    return Status.DONE
            return Status.RUNNING
        if ph == "settle":
            if t - self.t_phase < cfg.bh_settle_s:
                return Status.RUNNING
            self._measure_final()
            return Status.DONE
        if self.path is not None:
            if not self._follow(t):
                return Status.RUNNING
            if self._next_leg(t):
                return Status.RUNNING
        # the queued legs are over
        if ph == "approach":
            if self.behavior == "push":
                self.e = self.center - self.target
                self._queue(self._palm_goal(False), cfg.bh_push_speed, "push")
                self._next_leg(t)
                return Status.RUNNING
            p, _ = ctl.palm_command_pose()
            self._queue(p + np.array([0.0, cfg.bh_creep_m, 0.0]), cfg.creep_speed, "creep")
            self._next_leg(t)
            return Status.RUNNING
        if ph == "creep":  # nothing touched: close anyway where the object should be
            return self._begin_close(t)
        if ph == "retreat":
            return Status.DONE
        return self._end_of_motion(t)

    def _begin_close(self, t: float) -> Status:
        ctl = self.ctl
        ctl.hold_here()
        self.legs.clear()
        self.path = None
        palm, _ = ctl.palm_command_pose()
        self.e = self.center - palm + np.asarray(ctl.cfg.bh_close_shift_m)
        ctl.move_hand(np.array(ctl.kin.spec.hand_closed_q), ctl.cfg.bh_close_s)
        self.t_phase = t
        self.phase = "close"
        return Status.RUNNING

    def _end_of_motion(self, t: float) -> Status:
        """At the final point: release opens the hand; the others settle and finish."""
        ctl = self.ctl
        if self.behavior == "release":
            ctl.hold_here()
            if self.put_down and self._in_hand():
                # hold still to read the load, then lower onto the table
                self.p_low[:], _ = ctl.palm_command_pose()
                self.up_row[:] = ctl.kin.sensor_rotation(ctl.q)[2]
                self.f_ref, self.n_ref = 0.0, 0
                self.t_phase = t
                self.phase = "feel"
                return Status.RUNNING
            return self._begin_open(t)
        self.t_phase = t
        self.phase = "settle"
        return Status.RUNNING

    def _lower(self, t: float, dt: float) -> Status:
        """Lower at constant speed (ramped in) until the wrist feels support, or the floor."""
        cfg = self.ctl.cfg
        f = self._up_force()
        self.f_filt += cfg.bh_support_filter * (f - self.f_filt)
        if self.f_filt - self.f_ref >= cfg.bh_support_n:
            self.support = True
            return self._begin_open(t)
        ramp = min(1.0, (t - self.t_lower) / cfg.bh_setdown_ramp_s)
        z = self.p_low[2] - ramp * cfg.bh_setdown_speed * dt
        if z <= self.z_floor:
            z = self.z_floor
            if self.ctl.pos_err < cfg.tol_m or t - self.t_lower > cfg.bh_setdown_max_s:
                return self._begin_open(t)
        self.lowered_m += self.p_low[2] - z
        self.p_low[2] = z
        self.ctl.set_target(self.p_low, R_SIDE)
        return Status.RUNNING

    def _begin_open(self, t: float) -> Status:
        """Open the hand (slowly when setting down: a sudden opening kicks the object)."""
        ctl = self.ctl
        ctl.hold_here()
        self.open_s = ctl.cfg.bh_open_s if self.put_down else ctl.cfg.hand_s
        ctl.move_hand(np.array(ctl.kin.spec.hand_open_q), self.open_s)
        self.t_phase = t
        self.phase = "open"
        return Status.RUNNING

    def _measure_final(self) -> None:
        pm, _ = self.ctl.palm_measured_pose()
        self.hand_final = pm + self.e

    def result(self) -> dict:
        hf = getattr(self, "hand_final", None)
        if hf is None:
            self._measure_final()
            hf = self.hand_final
        return {"behavior": self.behavior, "in_hand_before": self.in_hand_before,
                "in_hand_after": self._in_hand(), "skipped_initial": self.skipped_initial,
                "touched": self.touched, "hand_final": hf,
                "final_error_m": float(np.linalg.norm(hf - self.final_goal)),
                "put_down": self.put_down, "support_sensed": self.support,
                "lowered_m": self.lowered_m,
                "duration_s": max(0.0, self.ctl.t - self.t_start)}


ACTIVITIES = {**_PRIMITIVES, ActivityKind.BEHAVIOR: Behavior}
