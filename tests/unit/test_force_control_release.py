"""The put-down of force_control's release behaviour, against a hand-made arm.

The arm here is kinematic: the joints are where they were commanded, the wrist reads the
hand's weight plus a table that pushes back (a stiff spring) once the held object's bottom
reaches it, and the touch sensors say "held" while the fingers are flexed. So the sequence
can be checked exactly: carry to above the table, hold still, lower until the wrist feels
the table (not before, not far after), only then open, slowly, then away and up.
The bench's JSON shape is checked with a fake trial (no physics).
"""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from services.common import robot_model as rm
from services.common.errors import ConfigError
from services.force_control.activity import ActivityKind
from services.force_control.config import ForceControlConfig
from services.force_control.controller import Controller

HALF = 0.04  # the held object's half height (an 8 cm cube)
E = np.array([0.0, 0.05, -0.01])  # its centre relative to the palm (world frame)
TOUCH = ("thumb_distal", "index_middle", "palm")


class HandMadeArm:
    """Joints track the command exactly; wrist = hand weight + table spring under the object."""

    def __init__(self, kin, table: bool = True, k_table: float = 3000.0) -> None:
        self.kin = kin
        self.table = table
        self.k_table = k_table
        self.q = np.array(rm.HOME_Q, dtype=float)
        self.q[rm.N_ARM:] = rm.HAND_CLOSED_Q
        self.t = 0.0
        self.tick = 0
        self.touch = np.zeros(len(rm.TOUCH_LINKS), dtype=np.uint8)
        self.touch[[rm.TOUCH_LINKS.index(n) for n in TOUCH]] = 1
        self.support_n = 0.0

    def palm(self) -> np.ndarray:
        return self.kin.palm(self.q)[0]

    def state(self) -> dict:
        p = self.palm()
        bottom = p[2] + E[2] - HALF
        self.support_n = self.k_table * max(0.0, -bottom) if self.table else 0.0
        f_world = np.array([0.0, 0.0, -7.0 - 1.0 + self.support_n])  # hand + object weight
        R = self.kin.sensor_rotation(self.q)
        w = np.zeros(6)
        w[:3] = -R.T @ f_world  # the controller reads f = -R w
        flex = np.mean(np.abs(self.q[rm.N_ARM:] - rm.HAND_OPEN_Q)
                       / np.abs(rm.HAND_CLOSED_Q - rm.HAND_OPEN_Q).clip(1e-6))
        touch = self.touch if flex > 0.5 else np.zeros_like(self.touch)
        return {"tick": self.tick, "t": self.t, "q": self.q.copy(), "wrench": w,
                "touch": touch}

    def step(self, q_cmd: np.ndarray, dt: float) -> dict:
        self.q[:] = q_cmd
        self.t += dt
        self.tick += 1
        return self.state()


def _release(kin, cfg: ForceControlConfig, table: bool = True, drop_m: float = 0.30,
             max_s: float = 30.0) -> dict:
    """Run one release from the held pose; per-tick log of phase, palm z, hand, support."""
    arm = HandMadeArm(kin, table=table)
    ctl = Controller(kin, cfg)
    st = arm.state()
    q = ctl.tick(st)
    center = arm.palm() + E
    box: dict = {}
    act = ctl.start(ActivityKind.BEHAVIOR,
                    {"behavior": "release", "center": center, "extent": [0.08, 0.08, 0.08],
                     "rho_f": [0.0, 0.0, -(center[2] - HALF) if drop_m is None else -drop_m]},
                    lambda r, e: box.update(r=r, e=e))
    log = []
    dt = cfg.dt
    while not box and arm.t < max_s:
        st = arm.step(q, dt)
        q = ctl.tick(st)
        log.append((act.phase, arm.palm().copy(), q[rm.N_ARM:].copy(), arm.support_n,
                    arm.t))
    assert box and box["e"] is None, box
    return {"result": box["r"], "log": log, "act": act}


@pytest.fixture(scope="module")
def cfg() -> ForceControlConfig:
    return ForceControlConfig(dt=1 / 240)


@pytest.fixture(scope="module")
def put_down(kin, cfg):
    return _release(kin, cfg, drop_m=None)


def _first(log: list, phase: str) -> int:
    return next(i for i, row in enumerate(log) if row[0] == phase)


def test_put_down_lowers_until_the_wrist_feels_the_table_then_opens(put_down, cfg):
    log, r = put_down["log"], put_down["result"]
    phases = [row[0] for row in log]
    order = [p for i, p in enumerate(phases) if i == 0 or phases[i - 1] != p]
    assert order[:5] == ["carry", "feel", "lower", "open", "retreat"], order
    assert r["put_down"] and r["support_sensed"] and not r["in_hand_after"]
    i_lower, i_open = _first(log, "lower"), _first(log, "open")
    # the carry stopped above the table: nothing pressed on it before the lowering
    assert max(row[3] for row in log[:i_lower]) == 0.0
    # the hand stayed closed while lowering, and began opening only once supported
    closed = np.asarray(rm.HAND_CLOSED_Q)
    assert all(np.allclose(row[2], closed) for row in log[:i_open])
    assert 0.6 <= log[i_open][3] <= 12.0, log[i_open][3]  # felt, and soon (< 4 mm of spring)
    z_contact = HALF - E[2]  # palm height where the object's bottom meets the table
    assert log[i_open][1][2] <= z_contact
    assert log[i_open][1][2] >= z_contact - 0.005
    assert r["lowered_m"] >= cfg.bh_setdown_above_m - 0.01


def test_put_down_opens_slowly(put_down, cfg):
    log = put_down["log"]
    i_open, i_ret = _first(log, "open"), _first(log, "retreat")
    span = np.abs(np.asarray(rm.HAND_CLOSED_Q) - rm.HAND_OPEN_Q)
    steps = np.abs(np.diff([row[2] for row in log[i_open - 1:i_ret]], axis=0)).max(axis=0)
    # min-jerk over bh_open_s peaks at 1.875 x the mean speed
    assert (steps <= 1.875 * span / cfg.bh_open_s * cfg.dt + 1e-9).all()
    assert log[i_ret][4] - log[i_open][4] >= cfg.bh_open_s


def test_retreat_goes_away_from_the_object_before_rising(put_down, cfg):
    log = put_down["log"]
    i_ret = _first(log, "retreat")
    p0 = log[i_ret][1]
    away = next(i for i in range(i_ret, len(log))
                if p0[1] - log[i][1][1] >= cfg.bh_retreat_side_m - 0.002)
    assert log[away][1][2] - p0[2] < 0.003  # still low when it is clear of the object
    assert log[-1][1][2] - p0[2] >= cfg.bh_retreat_up_m - 0.005


def test_without_support_the_lowering_stops_at_its_floor(kin, cfg):
    out = _release(kin, cfg, table=False, drop_m=None)
    r, log = out["result"], out["log"]
    assert r["put_down"] and not r["support_sensed"]
    zs = [row[1][2] for row in log]
    assert min(zs) >= cfg.bh_setdown_min_z - 0.003
    assert r["lowered_m"] <= cfg.bh_setdown_above_m + cfg.bh_setdown_below_m + 1e-6


def test_a_release_in_the_air_opens_where_it_is_asked(kin, cfg):
    out = _release(kin, cfg, drop_m=0.10)
    r, log = out["result"], out["log"]
    assert not r["put_down"] and not r["support_sensed"] and r["lowered_m"] == 0.0
    assert "lower" not in {row[0] for row in log}
    i_open = _first(log, "open")
    z_open = log[i_open][1][2]
    assert z_open > HALF - E[2] + 0.05  # well above the table: it opened in the air
    assert min(row[1][2] for row in log[:i_open]) > z_open - 0.003  # no lowering first
    assert max(row[3] for row in log) == 0.0


@pytest.mark.parametrize("field,value", [("bh_support_filter", 0.0),
                                         ("bh_support_filter", 1.5), ("bh_open_s", 0.0),
                                         ("bh_support_n", 0.0), ("bh_setdown_speed", -0.1)])
def test_bad_put_down_settings_are_refused(field, value):
    with pytest.raises(ConfigError) as exc:
        ForceControlConfig(**{field: value})
    assert field in str(exc.value)


def test_bench_json_shape(monkeypatch):
    from bench import manipulation as M

    class NoWorld:
        def __init__(self, data_dir) -> None:
            pass

        def close(self) -> None:
            pass

    def fake_trial(b, kind: str, seed: int, place_how: str = "reach", shapes=None) -> dict:
        row = {"kind": kind, "seed": seed, "held_after_lift": True,
               "held_after_carry": seed % 2 == 0, "slip_m": 0.01 * seed}
        if row["held_after_carry"]:
            row.update(drift_m=0.02 * seed, drop_m=0.0, goal_error_m=0.01,
                       rolled_off=seed > 1, release_s=3.0)
        return row

    monkeypatch.setattr(M, "Bench", NoWorld)
    monkeypatch.setattr(M, "trial", fake_trial)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert M.main(["--trials", "4", "--kinds", "ball,cube", "--json"]) == 0
    out = json.loads(buf.getvalue())
    assert out["seeds"] == [0, 3] and set(out["kinds"]) == {"ball", "cube"}
    ball = out["kinds"]["ball"]
    assert ball["trials"] == 4 and ball["held_after_carry"] == 2 and ball["releases"] == 2
    assert ball["rolled_off_rate"] == 0.5  # seeds 0 and 2 released; 2 rolled off
    assert ball["release_drift_m"] == {"n": 2, "mean": 0.02, "median": 0.02, "max": 0.04}
    assert ball["slip_m"]["n"] == 4
    assert ball["wrist_after_lift"] == 0 and ball["raised_after_lift"] == 0
