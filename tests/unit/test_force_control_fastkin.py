"""The fast arm chain (fastkin.ArmChain) against pybullet, the URDF and finite differences,
and DlsIk on it against the numpy DLS on pybullet's kinematics.

pybullet returns the palm's inertial frame and the Jacobian in double precision, the link
frame itself rounded to single precision: the first two are compared to 1e-9, the last to
float32 resolution. The palm's inertial frame is the sensor frame of the wrench compensation.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET

import numpy as np
import pybullet as pb
import pytest

from services.force_control import fastkin
from services.force_control.fastkin import ArmChain
from services.force_control.kinematics import (
    DlsIk,
    Kinematics,
    RobotSpec,
    quat_to_matrix,
    rotation_error,
    rotvec_to_matrix,
)

SPEC = RobotSpec.from_robot_model()
TOL = 1e-9


@pytest.fixture(scope="module")
def fast():
    k = Kinematics(SPEC)
    assert k.chain is not None, "the fast chain failed its start-up check"
    yield k
    k.close()


@pytest.fixture(scope="module")
def ref():
    k = Kinematics(SPEC, fast=False)
    assert k.chain is None
    yield k
    k.close()


def _random_arms(kin: Kinematics, n: int, seed: int = 0) -> np.ndarray:
    """n random arm vectors within the limits, the limits themselves among them."""
    rng = np.random.default_rng(seed)
    lo, hi = kin.lower[: kin.n_arm], kin.upper[: kin.n_arm]
    qs = rng.uniform(lo, hi, size=(n, kin.n_arm))
    qs[0], qs[1], qs[2] = lo, hi, 0.0
    return qs


def test_fk_and_sensor_frame_match_pybullet(fast, ref):
    worst = {"pos": 0.0, "rot": 0.0, "sensor": 0.0, "link_pos_f32": 0.0, "link_rot_f32": 0.0}
    for q in _random_arms(fast, 1000):
        p, R = fast.palm(q)
        Rs = fast.sensor_rotation(q)
        # pybullet's own answer, straight from the client: inertial frame (double)
        ref.set_arm(q)
        s = ref.physics.getLinkState(ref.body, ref.palm_index, computeForwardKinematics=True)
        R_com = quat_to_matrix(s[1])
        inertial = ref.physics.getDynamicsInfo(ref.body, ref.palm_index)
        p_com = p + R @ np.asarray(inertial[3])
        worst["pos"] = max(worst["pos"], np.abs(p_com - np.asarray(s[0])).max())
        worst["sensor"] = max(worst["sensor"], np.abs(Rs - R_com).max())
        worst["rot"] = max(worst["rot"], np.abs(R @ quat_to_matrix(inertial[4]) - R_com).max())
        # the link frame pybullet rounds to float32
        worst["link_pos_f32"] = max(worst["link_pos_f32"], np.abs(p - np.asarray(s[4])).max())
        worst["link_rot_f32"] = max(worst["link_rot_f32"],
                                    np.abs(R - quat_to_matrix(s[5])).max())
        rp, rR = ref.palm(q)
        assert np.abs(rp - p).max() < TOL and np.abs(rR - R).max() < TOL
    assert worst["pos"] < TOL and worst["rot"] < TOL and worst["sensor"] < TOL, worst
    assert worst["link_pos_f32"] < 1e-6 and worst["link_rot_f32"] < 1e-6, worst


def test_jacobian_matches_pybullet(fast, ref):
    worst = 0.0
    for q in _random_arms(fast, 1000, seed=1):
        _, _, J = fast.palm_pose_jacobian(q)
        fast.set_arm(q)
        assert np.array_equal(fast.palm_jacobian(), J)
        ref.set_arm(q)
        worst = max(worst, np.abs(J - ref.palm_jacobian()).max())
    assert worst < TOL, worst


def test_jacobian_matches_finite_differences(fast):
    """Central differences of the fast FK itself (double precision): good to ~1e-10."""
    eps = 1e-6
    for q in _random_arms(fast, 50, seed=2)[3:]:
        _, _, J = fast.palm_pose_jacobian(q)
        J = J.copy()
        Jn = np.zeros_like(J)
        for i in range(fast.n_arm):
            d = np.zeros(fast.n_arm)
            d[i] = eps
            pa, Ra = fast.palm(q + d)
            pb_, Rb = fast.palm(q - d)
            Jn[:3, i] = (pa - pb_) / (2 * eps)
            Jn[3:, i] = rotation_error(Rb, Ra) / (2 * eps)
        assert np.abs(J - Jn).max() < 1e-8


def _urdf_chain(path: str, joints: tuple[str, ...], tip: str) -> tuple[list, np.ndarray]:
    """(origin 4x4, axis) per arm joint and the tip's fixed transform, read from the URDF XML
    with the URDF's rpy convention (R = Rz(yaw) Ry(pitch) Rx(roll)): independent of pybullet."""
    root = ET.parse(path).getroot()
    by_child = {j.find("child").get("link"): j for j in root.findall("joint")}

    def origin(j: ET.Element) -> np.ndarray:
        o = j.find("origin")
        xyz = [float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()]
        r, p, y = [float(v) for v in (o.get("rpy", "0 0 0") if o is not None
                                      else "0 0 0").split()]
        cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), \
            math.cos(y), math.sin(y)
        Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
        Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
        Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
        T = np.eye(4)
        T[:3, :3] = Rz @ Ry @ Rx
        T[:3, 3] = xyz
        return T

    named = {j.get("name"): j for j in root.findall("joint")}
    chain = [(origin(named[n]), np.array([float(v) for v in named[n].find("axis").get("xyz")
                                          .split()])) for n in joints]
    T_tip = np.eye(4)
    link = tip
    last_child = named[joints[-1]].find("child").get("link")
    while link != last_child:
        j = by_child[link]
        T_tip = origin(j) @ T_tip
        link = j.find("parent").get("link")
    return chain, T_tip


def _naive_fk(chain: list, T_tip: np.ndarray, q: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    for (F, a), qi in zip(chain, q, strict=True):
        Rq = np.eye(4)
        Rq[:3, :3] = rotvec_to_matrix(a / np.linalg.norm(a) * qi)
        T = T @ F @ Rq
    return T @ T_tip


def test_fk_matches_the_urdf(fast):
    chain, T_tip = _urdf_chain(SPEC.urdf, SPEC.arm_joints, SPEC.palm_link)
    worst = 0.0
    for q in _random_arms(fast, 300, seed=3):
        T = _naive_fk(chain, T_tip, q)
        p, R = fast.palm(q)
        worst = max(worst, np.abs(T[:3, 3] - p).max(), np.abs(T[:3, :3] - R).max())
    assert worst < 1e-12, worst


def test_generated_code_on_a_generic_chain():
    """Random joint frames and oblique axes (nothing folds away): FK against a naive 4x4
    chain, the Jacobian against finite differences."""
    rng = np.random.default_rng(4)
    n = 5
    fixed = np.zeros((n, 4, 4))
    for i in range(n):
        fixed[i] = np.eye(4)
        fixed[i, :3, :3] = rotvec_to_matrix(rng.normal(size=3))
        fixed[i, :3, 3] = rng.normal(scale=0.2, size=3)
    axes = rng.normal(size=(n, 3))
    tip = np.eye(4)
    tip[:3, :3] = rotvec_to_matrix(rng.normal(size=3))
    tip[:3, 3] = rng.normal(scale=0.1, size=3)
    com = np.eye(4)
    com[:3, :3] = rotvec_to_matrix(rng.normal(size=3))
    ch = ArmChain(fixed, axes, tip, com)
    chain = list(zip(fixed, axes, strict=True))
    eps = 1e-6
    for _ in range(50):
        q = rng.uniform(-3, 3, size=n)
        ch.update_jacobian(q)
        T = _naive_fk(chain, tip, q)
        assert np.abs(ch.position - T[:3, 3]).max() < 1e-12
        assert np.abs(ch.rotation - T[:3, :3]).max() < 1e-12
        assert np.abs(ch.com_rotation - T[:3, :3] @ com[:3, :3]).max() < 1e-12
        J = ch.jacobian.copy()
        for i in range(n):
            d = np.zeros(n)
            d[i] = eps
            Ta, Tb = _naive_fk(chain, tip, q + d), _naive_fk(chain, tip, q - d)
            assert np.abs(J[:3, i] - (Ta[:3, 3] - Tb[:3, 3]) / (2 * eps)).max() < 1e-8
            assert np.abs(J[3:, i] - rotation_error(Tb[:3, :3], Ta[:3, :3])
                          / (2 * eps)).max() < 1e-8
        ch.update(q)  # the pose-only update leaves the Jacobian as it was
        assert np.array_equal(ch.jacobian, J)


def _reference_step(ik: DlsIk, kin: Kinematics, q_arm: np.ndarray, p_des: np.ndarray,
                    R_des: np.ndarray | None) -> tuple[np.ndarray, float, float]:
    """DlsIk.step as it was before the fast path: numpy throughout, on pybullet."""
    kin.set_arm(q_arm)
    p, R = kin.palm_frame()
    J = kin.palm_jacobian()
    e = np.empty(6)
    e[:3] = p_des - p
    e[3:] = 0.0 if R_des is None else rotation_error(R, R_des)
    pos_err = float(np.linalg.norm(e[:3]))
    rot_err = float(np.linalg.norm(e[3:]))
    w = ik.rot_weight if R_des is not None else 0.0
    W = np.array([1.0, 1.0, 1.0, w, w, w])
    Jw = J * W[:, None]
    lam2 = np.eye(6) * ik.damping**2
    A = Jw @ Jw.T + lam2
    ew = e * W
    dq = Jw.T @ np.linalg.solve(A, ew)
    hi, lo = kin.upper[:7], kin.lower[:7]
    blocked = ((q_arm >= hi - 1e-6) & (dq > 0.0)) | ((q_arm <= lo + 1e-6) & (dq < 0.0))
    if blocked.any():
        Jw = Jw * ~blocked
        A = Jw @ Jw.T + lam2
        dq = Jw.T @ np.linalg.solve(A, ew)
    if ik.nullspace_gain > 0.0 and ik.q_rest is not None:
        N = np.eye(7) - Jw.T @ np.linalg.solve(A, Jw)
        dq += N @ (ik.nullspace_gain * (ik.q_rest - q_arm))
    m = np.abs(dq).max()
    if m > ik.max_step_rad:
        dq *= ik.max_step_rad / m
    return np.clip(q_arm + dq, lo, hi), pos_err, rot_err


@pytest.mark.parametrize("nullspace", [0.0, 0.3])
def test_dls_steps_match_the_pybullet_path(fast, ref, nullspace):
    q_home = np.array(SPEC.home_q)
    ik_fast = DlsIk(fast, damping=0.04, nullspace_gain=nullspace, q_rest=q_home)
    ik_ref = DlsIk(ref, damping=0.04, nullspace_gain=nullspace, q_rest=q_home)
    rng = np.random.default_rng(5)
    starts = _random_arms(fast, 12, seed=6)
    worst = 0.0
    blocked_seen = 0
    for k, q0 in enumerate(starts):
        p0, R0 = ref.palm(q0)
        goal = p0 + rng.normal(scale=0.1, size=3)
        R_goal = None if k % 3 == 0 else rotvec_to_matrix(rng.normal(scale=0.5, size=3)) @ R0
        for ik in (ik_fast, ik_ref):
            ik.max_step_rad = 0.05 if k % 2 else 0.02
        q = q0.copy()
        for _ in range(40):
            a = ik_fast.step(q, goal, R_goal)
            b = _reference_step(ik_ref, ref, q, goal, R_goal)
            c = ik_ref.step(q, goal, R_goal)
            for other in (b, c):
                worst = max(worst, np.abs(a[0] - other[0]).max(), abs(a[1] - other[1]),
                            abs(a[2] - other[2]))
            blocked_seen += int(np.any((q >= fast.upper[:7] - 1e-6)
                                       | (q <= fast.lower[:7] + 1e-6)))
            q = b[0]
    assert blocked_seen > 0  # the limit branch ran
    assert worst < TOL, worst


def test_client_follows_set_arm_when_asked(fast):
    """set_arm leaves the client behind; a client query (link points, the fk query) sees it."""
    q = _random_arms(fast, 4, seed=7)[3]
    fast.set_arm(q)
    p, _ = fast.palm_frame()
    assert np.abs(fast.link_positions([fast.palm_index])[0] - p).max() < 1e-6
    full = np.array(SPEC.home_q)
    full[:7] = q
    assert np.abs(fast.fk(full)["palm_position"] - p).max() < TOL


def test_a_wrong_chain_is_refused_at_start(monkeypatch, caplog):
    """A chain that disagrees with pybullet (an axis sign flipped) is not used."""
    real = ArmChain.from_pybullet

    def broken(*args, **kwargs):
        ch = real(*args, **kwargs)
        axes = ch.axes.copy()
        axes[3] = -axes[3]
        return ArmChain(ch.fixed, axes, ch.tip, ch.tip_com)

    monkeypatch.setattr(fastkin.ArmChain, "from_pybullet", broken)
    with caplog.at_level(logging.WARNING), Kinematics(SPEC) as kin:
        assert kin.chain is None
        q = np.array(SPEC.home_q)
        p, _ = kin.palm(q)
        s = kin.physics.getLinkState(kin.body, kin.palm_index, computeForwardKinematics=True)
        assert np.abs(p - np.asarray(s[0])).max() < TOL
    assert "disagrees with pybullet" in caplog.text


def test_chain_from_pybullet_refuses_a_non_serial_chain(fast):
    thumb = fast.joint_index[SPEC.hand_joints[0]]
    with pytest.raises(ValueError):
        ArmChain.from_pybullet(fast.physics, fast.body, [*fast._arm_idx, thumb], fast.palm_index)
    with pytest.raises(ValueError):
        ArmChain.from_pybullet(fast.physics, fast.body, fast._arm_idx[::-1], fast.palm_index)
    assert pb.JOINT_REVOLUTE == fast.physics.getJointInfo(fast.body, fast._arm_idx[0])[2]
