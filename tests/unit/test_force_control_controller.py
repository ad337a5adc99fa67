"""The pure Controller in a small pybullet loop (robot URDF, position control, wrist F/T):
move_to accuracy, admittance following a push, holding still, primitives, cancel, calibration."""

import numpy as np
import pytest

from services.common.errors import Busy, Impossible
from services.force_control.activity import ActivityKind
from services.force_control.config import ForceControlConfig
from services.force_control.controller import Controller
from services.force_control.kinematics import Kinematics, RobotSpec
from tests.support.physics import PhysicsBed

SPEC = RobotSpec.from_robot_model()


@pytest.fixture(scope="module")
def kin():
    k = Kinematics(SPEC)
    yield k
    k.close()


def _cable(R):
    # an orientation-dependent pull the controller knows nothing about
    return np.array([0.6 * R[2, 0], 0.4 * R[2, 1] + 0.2, 0.3, 0.01 * R[2, 2], 0.0, 0.005])


class Loop:
    def __init__(self, kin, cfg=None, **bed_kw):
        self.bed = PhysicsBed(SPEC, **bed_kw)
        self.ctl = Controller(kin, cfg or ForceControlConfig())
        self.st = self.bed.state()

    def run(self, seconds):
        for _ in range(int(round(seconds / self.bed.dt))):
            self.st = self.bed.step(self.ctl.tick(self.st))

    def until_done(self, kind, params, limit_s=30.0):
        out = {}
        self.ctl.start(kind, params, lambda r, e: out.update(result=r, error=e))
        n = 0
        while not out:
            self.st = self.bed.step(self.ctl.tick(self.st))
            n += 1
            assert n * self.bed.dt < limit_s, f"{kind} did not finish"
        return out

    def palm(self):
        return self.bed.palm_pose()[0]


@pytest.fixture
def loop(kin):
    lp = Loop(kin, ForceControlConfig(admittance=True), noise_n=0.1, cable=_cable)
    lp.run(1.0)
    yield lp
    lp.bed.close()


def test_move_to_reaches_within_1cm(loop):
    p0 = loop.palm()
    goal = p0 + np.array([0.06, -0.12, -0.05])
    out = loop.until_done(ActivityKind.MOVE_TO, {"position": goal, "duration_s": 1.5})
    assert out["error"] is None
    assert np.linalg.norm(loop.palm() - goal) < 0.01  # physics' own palm pose
    assert out["result"]["reached"] and out["result"]["error_m"] < 0.01


def test_hold_still_drift_under_1cm_over_10s(loop):
    p0 = loop.palm()
    loop.run(10.0)
    assert np.linalg.norm(loop.palm() - p0) <= 0.01


def test_push_moves_hand_along_the_push(loop):
    p0 = loop.palm()
    push = np.array([0.0, 10.0, 0.0])
    loop.bed.push[:] = push
    loop.run(1.0)
    loop.bed.push[:] = 0
    d = loop.palm() - p0
    assert np.linalg.norm(d) > 0.05
    assert d @ push / (np.linalg.norm(d) * np.linalg.norm(push)) > 0.9
    # after the push (and the arm's catch-up with its command) the hand stays where it was left
    loop.run(0.5)
    p1 = loop.palm()
    loop.run(2.0)
    assert np.linalg.norm(loop.palm() - p1) < 0.01


def test_admittance_off_holds_against_push(kin):
    lp = Loop(kin, ForceControlConfig(admittance=False))
    lp.run(0.5)
    p0 = lp.palm()
    lp.bed.push[:] = [10.0, 0.0, 0.0]
    lp.run(1.0)
    assert np.linalg.norm(lp.palm() - p0) < 0.01
    lp.bed.close()


def test_move_joints_busy_cancel_and_replay(loop):
    ctl = loop.ctl
    goal = np.array(SPEC.home_q)[:7] + 0.15
    out = loop.until_done(ActivityKind.MOVE_JOINTS, {"q": goal, "duration_s": 1.0})
    assert out["error"] is None and out["result"]["error_rad"] < 0.02
    got = {}
    ctl.start(ActivityKind.MOVE_JOINTS, {"q": goal - 0.3, "duration_s": 3.0},
              lambda r, e: got.update(r=r, e=e))
    with pytest.raises(Busy):
        ctl.start(ActivityKind.HAND, {"action": "close"})
    loop.run(0.2)
    assert ctl.cancel() and isinstance(got["e"], Impossible)
    q_stop = loop.st["q"].copy()
    loop.run(0.5)
    assert np.abs(loop.st["q"][:7] - q_stop[:7]).max() < 0.05  # stopped where it was
    traj = np.linspace(loop.st["q"], np.array(SPEC.home_q), 200)
    out = loop.until_done(ActivityKind.REPLAY, {"trajectory": traj, "dt": 1 / 120})
    assert out["error"] is None and out["result"]["error_rad"] < 0.02


def test_reach_grasp_lift_touches_box_records_and_lifts(kin):
    cfg = ForceControlConfig(touch_wait_s=1.0, hold_s=0.3, lift_s=0.6, hand_s=0.5)
    lp = Loop(kin, cfg)
    lp.run(0.3)
    # a box just below and in front of the fingertips
    tips = kin.fk(lp.st["q"])["fingers"]
    target = tips.mean(axis=0) + np.array([0.0, 0.0, -0.04])
    lp.bed.add_box(target + np.array([0.0, 0.0, -0.03]), np.array([0.05, 0.05, 0.03]))
    out = lp.until_done(ActivityKind.REACH_GRASP_LIFT,
                        {"target": target, "approach_m": 0.05, "lift_m": 0.08})
    assert out["error"] is None
    r = out["result"]
    assert r["touched"] and r["first_touch"]["links"]
    assert r["trajectory"].shape[1] == 23 and len(r["trajectory"]) > 100
    assert lp.st["q"][7:].sum() > np.sum(SPEC.hand_open_q) + 2.0  # fingers flexed
    ft_tick = r["first_touch"]["tick"]
    assert 0 < ft_tick < lp.st["tick"]
    lp.bed.close()


def test_reach_without_contact_reports_untouched(kin):
    cfg = ForceControlConfig(touch_wait_s=0.3)
    lp = Loop(kin, cfg)
    lp.run(0.3)
    target = lp.palm() + np.array([0.05, 0.05, -0.05])
    out = lp.until_done(ActivityKind.REACH_GRASP_LIFT, {"target": target, "approach_m": 0.03})
    assert out["result"]["touched"] is False and out["result"]["grasped"] is False
    with pytest.raises(Impossible):
        lp.ctl.start(ActivityKind.REACH_GRASP_LIFT, {"target": np.array([3.0, 0.0, 0.0])})
    lp.bed.close()


def test_calibration_learns_model_that_compensates(kin):
    cfg = ForceControlConfig(calib_move_s=0.5, calib_settle_s=0.4, calib_avg_s=0.2,
                             admittance=True)
    lp = Loop(kin, cfg, noise_n=0.05, cable=_cable)
    lp.run(0.3)
    out = lp.until_done(ActivityKind.CALIBRATE, {"n_poses": 16}, limit_s=60)
    assert out["error"] is None, out["error"]
    res = out["result"]
    assert res["n"] == 16 and res["rms_force_n"] < 0.1 and res["rms_torque_nm"] < 0.01
    # at a new orientation the compensated force is near zero (no push), and a push reads back
    lp.until_done(ActivityKind.MOVE_JOINTS, {"q": np.array(SPEC.home_q)[:7] + [0, 0, 0, 0,
                                                                               0.5, -0.3, 0.8]})
    lp.run(0.5)
    assert np.linalg.norm(lp.ctl.f_ext) < 0.4
    p0 = lp.palm()
    lp.run(5.0)
    assert np.linalg.norm(lp.palm() - p0) < 0.01
    lp.bed.close()


def test_quiescent_only_when_nothing_is_left_to_do(kin):
    """The command's idle flag: the sim holds still only while the controller would send the
    same command again (no activity, no admittance, converged)."""
    lp = Loop(kin, ForceControlConfig(admittance=False))
    try:
        lp.run(0.05)
        assert lp.ctl.quiescent()
        p = lp.palm()
        done: dict = {}
        lp.ctl.start(ActivityKind.MOVE_TO, {"position": p + np.array([0.0, 0.05, 0.0]),
                                            "duration_s": 0.5},
                     lambda r, e: done.update(result=r, error=e))
        assert not lp.ctl.quiescent()  # pending: the sim must be woken
        while not done:
            lp.st = lp.bed.step(lp.ctl.tick(lp.st))
            assert done or not lp.ctl.quiescent()
        assert done["error"] is None
        lp.run(0.02)
        assert lp.ctl.quiescent()
        q0 = lp.ctl.tick(lp.st).copy()
        assert np.array_equal(lp.ctl.tick(lp.st), q0)  # idle: the same command again
        lp.ctl.admittance.enabled = True
        assert not lp.ctl.quiescent()  # a compliant robot must feel pushes: time passes
    finally:
        lp.bed.close()
