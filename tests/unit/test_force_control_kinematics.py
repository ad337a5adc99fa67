"""Self-model kinematics: FK agrees with pybullet, the Jacobian with finite differences, DLS
converges, min-jerk paths have the right ends (the IK step's cost is in bench.control_loop)."""

import numpy as np
import pytest

from services.force_control.kinematics import (
    DlsIk,
    MinJerkPose,
    matrix_to_quat,
    matrix_to_rotvec,
    min_jerk,
    quat_to_matrix,
    rotation_error,
    rotvec_to_matrix,
    solve_ik,
)


def test_rotation_helpers_roundtrip():
    rng = np.random.default_rng(1)
    for _ in range(200):
        v = rng.normal(size=3)
        v *= rng.uniform(0, 3.1) / np.linalg.norm(v)
        R = rotvec_to_matrix(v)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.allclose(matrix_to_rotvec(R), v, atol=1e-6)
        assert np.allclose(quat_to_matrix(matrix_to_quat(R)), R, atol=1e-9)
    R = rotvec_to_matrix(np.array([0.0, 0.0, np.pi]))
    assert np.isclose(np.linalg.norm(matrix_to_rotvec(R)), np.pi, atol=1e-6)


def test_min_jerk_ends_and_monotone():
    s = [min_jerk(t) for t in np.linspace(0, 1, 101)]
    assert s[0] == 0.0 and s[-1] == 1.0 and np.all(np.diff(s) >= 0)
    assert min_jerk(-1) == 0.0 and min_jerk(2) == 1.0
    R1 = rotvec_to_matrix(np.array([0.4, -0.2, 0.9]))
    path = MinJerkPose(np.zeros(3), np.eye(3), np.ones(3), R1, 2.0)
    p, R = path.sample(0.0)
    assert np.allclose(p, 0) and np.allclose(R, np.eye(3))
    p, R = path.sample(2.0)
    assert np.allclose(p, 1) and np.allclose(R, R1)
    p, _ = path.sample(1.0)
    assert np.allclose(p, 0.5)


def test_names_and_limits(kin):
    assert kin.n == 23 and kin.n_arm == 7
    assert np.all(kin.lower < kin.upper)
    assert kin.fk(np.array(kin.spec.home_q))["fingers"].shape == (len(kin.spec.touch_links), 3)
    with pytest.raises(ValueError):
        kin.fk(np.zeros(7))


def test_jacobian_matches_finite_differences(kin):
    q = np.array(kin.spec.home_q)[:7] + np.array([0.1, -0.2, 0.3, 0.2, -0.1, 0.2, 0.4])
    kin.set_arm(q)
    J = kin.palm_jacobian()
    eps = 1e-3
    Jn = np.zeros((6, 7))
    for i in range(7):
        d = np.zeros(7)
        d[i] = eps
        pa, Ra = kin.palm(q + d)
        pb, Rb = kin.palm(q - d)
        Jn[:3, i] = (pa - pb) / (2 * eps)
        Jn[3:, i] = matrix_to_rotvec(Ra @ Rb.T) / (2 * eps)
    # a loose bound: it held when pybullet gave the palm frame in float32; the palm now comes
    # from the arm chain in double (tests/unit/test_force_control_fastkin.py is the tight one)
    assert np.abs(J - Jn).max() < 5e-3


def test_dls_reaches_pose_and_clamps(kin):
    ik = DlsIk(kin, damping=0.04)
    q0 = np.array(kin.spec.home_q)[:7]
    p0, R0 = kin.palm(q0)
    goal = p0 + np.array([0.08, -0.12, -0.06])
    Rg = rotvec_to_matrix(np.array([0.0, 0.3, 0.2])) @ R0
    q, pe, re = solve_ik(ik, q0, goal, Rg, iters=400)
    assert pe < 1e-3 and re < 1e-2
    assert np.all(q >= kin.lower[:7]) and np.all(q <= kin.upper[:7])
    p, R = kin.palm(q)
    assert np.linalg.norm(p - goal) < 1e-3
    assert np.linalg.norm(rotation_error(R, Rg)) < 1e-2
    # a per-step cap holds
    ik.max_step_rad = 0.01
    q1, _, _ = ik.step(q0, goal + 0.3, Rg)
    assert np.abs(q1 - q0).max() <= 0.01 + 1e-12


def test_dls_moves_on_with_a_joint_held_at_its_limit(kin):
    """The elbow at its limit must not stall the other joints (a caregiver pushing the hand
    toward the robot drives it there)."""
    ik = DlsIk(kin, damping=0.04)
    lo = kin.lower[:7]
    q0 = np.array(kin.spec.home_q)[:7]
    q0[3] = lo[3]
    goal_q = q0 + np.array([0.15, -0.1, 0.1, 0.0, -0.15, 0.1, 0.1])
    p_goal, R_goal = kin.palm(goal_q)
    q, pe, re = solve_ik(ik, q0, p_goal, R_goal, iters=400)
    assert pe < 2e-3 and re < 2e-2
    assert q[3] >= lo[3] - 1e-12
