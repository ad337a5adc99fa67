"""force_control settings: gains, speeds, timings of every activity, in one validated place."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from services.common.errors import ConfigError


@dataclass(frozen=True)
class ForceControlConfig:
    """Defaults follow SIM_NOTES (admittance 0.03 m/s per N, 0.5 N deadband, smoothing 0.2)."""

    dt: float = 1.0 / 240.0  # sim step assumed until two states give the real one
    # differential IK
    ik_damping: float = 0.04
    ik_rot_weight: float = 0.5
    ik_nullspace_gain: float = 0.0  # pull toward the home posture, per tick (0 = off)
    max_joint_speed: float = 1.5  # rad/s cap on commanded arm joints
    # move_to / move_joints
    move_speed: float = 0.2  # m/s, used when duration_s is not given
    move_rot_speed: float = 0.8  # rad/s
    joint_speed: float = 0.6  # rad/s, used when duration_s is not given
    min_duration_s: float = 0.3
    settle_s: float = 0.6  # longest wait after a motion for the arm to arrive
    tol_m: float = 0.004  # arrival tolerance (palm position)
    tol_rad: float = 0.01  # arrival tolerance (joints)
    reach_limit_m: float = 1.25  # farther than this from the shoulder is refused outright
    # hand
    hand_s: float = 0.8  # open/close duration
    hand_settle_s: float = 0.3
    # admittance defaults
    admittance: bool = False
    k_f: float = 0.03
    k_m: float = 0.4
    deadband_n: float = 0.5
    deadband_nm: float = 0.08
    smoothing: float = 0.2
    max_speed: float = 0.3
    windup_m: float = 0.03  # the admittance offset stops growing while IK lags this much
    windup_rad: float = 0.25
    tare_ticks: int = 24  # readings averaged for the tare used before calibration
    # reach-grasp-lift
    approach_m: float = 0.10
    lift_m: float = 0.15
    approach_speed: float = 0.06  # m/s to the approach point (slow enough to be guided)
    reach_speed: float = 0.08  # m/s
    touch_wait_s: float = 3.0  # hold at the target waiting for contact (or a push)
    touch_wait_max_s: float = 25.0  # longest wait while a push keeps moving the hand
    lift_load_min_n: float = 1.0  # extra downward wrist force that means "lifted something"
    release_up_m: float = 0.10
    lift_s: float = 1.5
    hold_s: float = 1.0
    min_grasp_links: int = 2  # finger links in contact after the hold for "grasped"
    record_every: int = 1  # trajectory recording decimation (ticks)
    # replay
    replay_lead_speed: float = 0.6  # rad/s for the move to the first row
    creep_m: float = 0.03  # replay with close_on_touch: go on this far seeking contact
    creep_speed: float = 0.02  # m/s
    # imitation behaviours (grasp / release / push; services/force_control/behaviors.py)
    bh_default_extent_m: float = 0.08  # object size assumed when none is perceived
    bh_max_rho_m: float = 0.6  # largest |rho_f| component accepted
    bh_palm_half_m: float = 0.015  # half the palm's thickness
    bh_finger_r_m: float = 0.008
    bh_grasp_back_m: float = 0.02  # palm centre this far behind the object's centre
    bh_push_back_m: float = 0.085  # push: the fingers' pads meet the object
    bh_grasp_dz_m: float = 0.01  # palm height above the object centre
    bh_palm_min_z: float = 0.045  # lowest palm height (the little finger clears the table)
    # an object whose perceived bottom is this near the table rests on it: its box is
    # completed down to the table top (the camera sees it from above)
    bh_table_z_m: float = 0.0
    bh_resting_m: float = 0.04
    bh_put_clear_m: float = 0.005  # a held object's bottom stays this far above the table
    bh_init_back_m: float = 0.04  # initial = target + (-back, -side, +up)
    bh_init_side_m: float = 0.08
    bh_init_up_m: float = 0.04
    bh_clear_m: float = 0.08  # travel to the initial point this far above the object's top
    bh_creep_m: float = 0.03  # no touch at the target: go on sideways this far
    bh_carry_speed: float = 0.12  # m/s with the object in the hand
    bh_push_speed: float = 0.5  # m/s mean speed of the push stroke
    bh_push_flip_m: float = 0.02  # a push this far to the right works from the object's left
    bh_retreat_up_m: float = 0.06  # release: back off to the right, then up, after opening
    bh_retreat_side_m: float = 0.03
    bh_retreat_speed: float = 0.06  # m/s of the sideways part (the palm leaves the object)
    # put-down (a release whose final point rests the object on the table): stop the carry
    # above the table, lower until the wrist feels support, open slowly
    bh_setdown_near_m: float = 0.03  # asked object bottom this near the table: a put-down
    bh_setdown_above_m: float = 0.04  # the carry stops this far above the contact estimate
    bh_setdown_below_m: float = 0.03  # the lowering may go this far below it
    # ... and below bh_palm_min_z: the wrist stops it when the hand meets the table (a small
    # object held low in the palm is otherwise dropped from the palm's lowest height)
    bh_setdown_min_z: float = 0.025
    bh_setdown_speed: float = 0.04  # m/s, constant (a steady wrist reading)
    bh_setdown_ramp_s: float = 0.15  # the lowering's speed ramps in over this long
    bh_setdown_max_s: float = 4.0  # longest lowering before opening anyway
    bh_feel_s: float = 0.25  # hold still this long to read the reference load
    bh_support_n: float = 0.6  # upward force rise over the reference that means support
    bh_support_filter: float = 0.1  # smoothing of the wrist reading while lowering (0, 1]
    bh_open_s: float = 1.5  # the put-down's opening time
    bh_settle_s: float = 0.4
    bh_close_s: float = 0.8  # finger closing time of grasp / release
    # where a grasped object ends up relative to where it was when the fingers began to
    # close (they pull it back toward the thumb): measured with scripts/behavior_harness.py
    # on 5 cm cubes and 7 cm spheres, -3.3 +- 0.7 cm along x; robot frame (fixed hand pose)
    bh_close_shift_m: tuple[float, ...] = (-0.033, -0.004, 0.0)
    bh_held_radius_m: float = 0.12  # a held object's centre lies this close to the palm
    bh_closed_frac: float = 0.4  # mean finger flexion (0 open, 1 closed) that counts as closed
    # compensation calibration
    calib_poses: int = 30
    calib_move_s: float = 1.2
    calib_settle_s: float = 0.8
    calib_avg_s: float = 0.4
    calib_min_z: float = 0.12  # lowest hand link height allowed while sampling (m)
    calib_seed: int = 0
    calib_ridge: float = 1e-6

    def __post_init__(self) -> None:
        positive = {"dt", "max_joint_speed", "move_speed", "move_rot_speed", "joint_speed",
                    "min_duration_s", "tol_m", "tol_rad", "reach_limit_m", "hand_s",
                    "reach_speed", "approach_speed", "lift_s", "calib_move_s", "calib_avg_s",
                    "replay_lead_speed", "ik_damping", "bh_carry_speed",
                    "bh_push_speed", "bh_default_extent_m", "bh_max_rho_m",
                    "bh_retreat_speed", "bh_setdown_speed", "bh_setdown_ramp_s",
                    "bh_setdown_max_s", "bh_support_n", "bh_open_s"}
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) and not math.isfinite(v):
                raise ConfigError(f.name, f"must be finite, got {v}")
            if f.name in positive and not v > 0:
                raise ConfigError(f.name, f"must be > 0, got {v}")
            if isinstance(v, (int, float)) and not isinstance(v, bool) and v < 0:
                raise ConfigError(f.name, f"must be >= 0, got {v}")
        if len(self.bh_close_shift_m) != 3 or not all(
                math.isfinite(v) and abs(v) < 0.1 for v in self.bh_close_shift_m):
            raise ConfigError("bh_close_shift_m", "expected 3 finite numbers within 0.1 m")
        if self.dt > 0.1:
            raise ConfigError("dt", f"must be <= 0.1 s, got {self.dt}")
        for name in ("smoothing", "bh_support_filter"):
            v = getattr(self, name)
            if not 0 < v <= 1:
                raise ConfigError(name, f"must be in (0, 1], got {v}")
        if self.calib_poses < 12:
            raise ConfigError("calib_poses", f"need >= 12 poses for the 10-term fit, got "
                              f"{self.calib_poses}")
        if self.record_every < 1:
            raise ConfigError("record_every", "must be >= 1")
        if self.tare_ticks < 1:
            raise ConfigError("tare_ticks", "must be >= 1")
