"""Configuration of the simulated world: scene geometry, physics, sensors, clock.

Scene geometry (world frame = robot base frame: x forward, y left, z up, metres; the
shared values live in services/contracts/scene.py):
- The robot base sits on a vertical black column (0.75 m, floor at z = -0.75) at the
  origin; its base frame is at the table-top height.
- Table: a black box whose top is the plane z = 0, x in [0.25, 1.05], y in [-0.5, 0.5]
  (front edge 25 cm in front of the column axis).
- Default object spot: (0.60, 0.0) on the table top. Checked reach (tests/unit/
  test_robot_model.py): the palm reaches hook poses (fingers horizontal, index side up)
  at handle height (6 cm) around a mug there for all 8 yaws, with the arm links >= 5 mm
  above the table thanks to the 30 deg hand mount; a handle facing away (0.70 m) and a
  mug at 0.65 m still work. Closer than ~0.5 m the elbow limit (120 deg) bites.
- Camera: the SR-4000-like range camera stands to the robot's right, up and looking down
  across the object spot (eye (0.60, -0.95, 0.80), looking at (0.60, 0.0, 0.05)). From
  across the table (1.30, -0.45, 0.75: the paper's Fig. 2 view) the mug's body hid its
  handle at exactly the yaws this arm can hook (150-180 deg: 18-45 handle pixels); from the
  side the handle shows at every reachable yaw but 60 deg (115-141 pixels), so the first
  contacts the detector learns from are visible. The pose is private to sim: perception
  must calibrate it with the hand's LED marker.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.common.errors import ConfigError
from services.contracts.scene import CAMERA_EYE, CAMERA_TARGET, OBJECT_SPOT

FLOOR_Z = -0.75
MODES = ("lockstep", "realtime")


def _vec(name: str, v: tuple[float, ...], n: int) -> None:
    if len(v) != n or not all(math.isfinite(float(x)) for x in v):
        raise ConfigError(name, f"expected {n} finite numbers, got {v!r}")


@dataclass(frozen=True)
class SimConfig:
    """Every tunable of the sim; defaults are the measured-good values of SIM_NOTES."""

    # physics
    dt: float = 1.0 / 240.0
    solver_iterations: int = 50
    gui: bool = False
    seed: int = 0
    # clock
    mode: str = "lockstep"
    # lockstep never steps without force_control's command for the tick: a wait longer than
    # stall_warn_s is logged and counted (sim/state long_waits), one longer than
    # stall_limit_s stalls the sim: time-bound requests fail naming force_control
    stall_warn_s: float = 2.0
    stall_limit_s: float = 60.0
    # an idle stack holds still: lockstep steps only while something acts (a force_control
    # activity or admittance, the caregiver, the tutor, a push, a sim/clock step request)
    hold_when_idle: bool = True
    heartbeat_s: float = 1.0  # while held or waiting, the current state is republished
    # lockstep latency: 0 = the command answering state t drives step t (strict lockstep);
    # 1 = it drives step t+1, so the controller computes while the sim steps (as KUKA FRI
    # and Franka FCI apply a command in the next cycle). Deterministic either way.
    lockstep_latency: int = 0
    # lockstep: spin this long for the command, then sleep until it comes. A long spin
    # (3 ms) ran pipelined lockstep ~5 % faster on an idle machine, but took a core from the
    # router and force_control: on a loaded one strict lockstep fell to 322 ticks/s against
    # 709 without it, and force_control's publish took 135 µs against 53
    spin_us: float = 250.0
    poll_us: float = 200.0  # the longest sleep between looks at the inbox while waiting
    # robot control
    arm_smoothing: float = 0.2  # first-order filter on arm targets per tick (1 = none)
    arm_position_gain: float = 0.3
    hand_max_force: float = 3.0  # N·m per finger joint
    hand_position_gain: float = 0.3
    hand_max_velocity: float = 2.0  # rad/s
    friction_hand: float = 1.0
    spinning_friction: float = 0.001
    # camera
    camera_rate_hz: float = 30.0
    camera_width: int = 176
    camera_height: int = 144
    camera_hfov_deg: float = 43.6
    camera_vfov_deg: float = 34.6  # SR-4000: 0.23 deg pixels, not quite square
    camera_eye: tuple[float, ...] = CAMERA_EYE
    camera_target: tuple[float, ...] = CAMERA_TARGET
    camera_near: float = 0.1
    camera_far: float = 5.0
    range_noise_m: float = 0.01
    amplitude_gain: float = 30000.0  # amplitude = gain * brightness / range^2 (SR-4000-like)
    amplitude_noise: float = 30.0
    amplitude_ref: float = 8000.0  # range noise grows as sqrt(amplitude_ref / amplitude), <= 5x
    # wrist F/T sensor
    ft_noise_force: float = 0.05  # N (1 sigma)
    ft_noise_torque: float = 0.005  # N·m
    cable_force: tuple[float, ...] = (0.35, -0.20, 0.25)  # see sensors.CableModel
    cable_torque: tuple[float, ...] = (0.020, 0.015, -0.010)
    cable_quad: float = 0.15  # N, the part of the cable load quadratic in gravity direction
    ft_bias: tuple[float, ...] = (0.30, -0.20, 0.10, 0.010, -0.020, 0.005)
    # caregiver
    push_max_force: float = 30.0
    push_max_torque: float = 3.0
    push_max_duration_s: float = 30.0
    # objects
    object_spot: tuple[float, ...] = OBJECT_SPOT
    # the simulated tutor's defaults for sim/tutor/play (services/sim/tutor.py, Style):
    # a human hand trembles, varies its pace and pause lengths and hesitates now and then
    tutor_tremor_m: float = 0.003  # per-axis amplitude of the 4-9 Hz tremor (2.1 mm RMS 3-D)
    tutor_pace_jitter: float = 0.3  # each move's duration x U(0.7, 1.3)
    tutor_pause_s: tuple[float, ...] = (0.5, 1.5)  # ordinary sub-goal pause lengths, s
    tutor_max_hesitations: int = 2  # brief stops inside moves per demo: 0..n
    tutor_hesitation_s: tuple[float, ...] = (0.1, 0.28)  # a hesitation's length, s

    def __post_init__(self) -> None:
        if not 1e-4 <= self.dt <= 0.05:
            raise ConfigError("dt", f"must be in [1e-4, 0.05] s, got {self.dt}")
        if not 1 <= self.solver_iterations <= 1000:
            raise ConfigError("solver_iterations", "must be in [1, 1000]")
        if self.mode not in MODES:
            raise ConfigError("mode", f"must be one of {MODES}, got {self.mode!r}")
        if not 0.0 < self.stall_warn_s <= self.stall_limit_s <= 86_400:
            raise ConfigError("stall_limit_s", "need 0 < stall_warn_s <= stall_limit_s <= 86400")
        if not 0.01 <= self.heartbeat_s <= 60.0:
            raise ConfigError("heartbeat_s", "must be in [0.01, 60] s")
        if self.lockstep_latency not in (0, 1):
            raise ConfigError("lockstep_latency", "must be 0 or 1 ticks")
        if not (0.0 <= self.spin_us <= 1e6 and 10.0 <= self.poll_us <= 1e5):
            raise ConfigError("spin_us", "spin_us in [0, 1e6], poll_us in [10, 1e5]")
        if not 0.0 < self.arm_smoothing <= 1.0:
            raise ConfigError("arm_smoothing", "must be in (0, 1]")
        for name in ("arm_position_gain", "hand_position_gain"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ConfigError(name, "must be in (0, 1]")
        for name in ("hand_max_force", "hand_max_velocity", "push_max_force",
                     "push_max_torque", "push_max_duration_s", "camera_far"):
            if not getattr(self, name) > 0:
                raise ConfigError(name, "must be > 0")
        for name in ("range_noise_m", "amplitude_noise", "ft_noise_force", "ft_noise_torque",
                     "camera_rate_hz", "friction_hand", "spinning_friction", "amplitude_ref",
                     "cable_quad"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(name, "must be finite and >= 0")
        if not 8 <= self.camera_width <= 2048 or not 8 <= self.camera_height <= 2048:
            raise ConfigError("camera_width", "image size must be in [8, 2048]")
        for name in ("camera_hfov_deg", "camera_vfov_deg"):
            if not 5.0 <= getattr(self, name) <= 120.0:
                raise ConfigError(name, "must be in [5, 120]")
        if not 0 < self.camera_near < self.camera_far:
            raise ConfigError("camera_near", "must be in (0, camera_far)")
        for name, n in (("camera_eye", 3), ("camera_target", 3), ("cable_force", 3),
                        ("cable_torque", 3), ("object_spot", 2), ("ft_bias", 6)):
            _vec(name, getattr(self, name), n)
        if math.dist(self.camera_eye, self.camera_target) < 1e-3:
            raise ConfigError("camera_target", "must differ from camera_eye")
        if not 0.0 <= self.tutor_tremor_m <= 0.01:
            raise ConfigError("tutor_tremor_m", "must be in [0, 0.01] m")
        if not 0.0 <= self.tutor_pace_jitter <= 0.5:
            raise ConfigError("tutor_pace_jitter", "must be in [0, 0.5]")
        if not 0 <= self.tutor_max_hesitations <= 10:
            raise ConfigError("tutor_max_hesitations", "must be in [0, 10]")
        pa, he = self.tutor_pause_s, self.tutor_hesitation_s
        if len(pa) != 2 or not 0.0 < pa[0] <= pa[1] <= 30.0:
            raise ConfigError("tutor_pause_s",
                              f"expected (lo, hi), 0 < lo <= hi <= 30 s, got {pa!r}")
        if len(he) != 2 or not 0.0 < he[0] <= he[1] < 0.3:  # longer would be a pause
            raise ConfigError("tutor_hesitation_s",
                              f"expected (lo, hi), 0 < lo <= hi < 0.3 s, got {he!r}")
