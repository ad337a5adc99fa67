"""The robot URDF: joint order, wrist sensor joint, links, limits and reach."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest
from scipy.spatial.transform import Rotation

from services.common import robot_model as rm
from services.common.assets import make_robot
from services.common.physics import Physics
from services.contracts.scene import OBJECT_SPOT


@pytest.fixture(scope="module")
def robot():
    phys = Physics(pb.DIRECT)
    body = phys.loadURDF(str(rm.urdf_path()), useFixedBase=True,
                         flags=pb.URDF_USE_INERTIA_FROM_FILE)
    table = phys.createMultiBody(
        0, phys.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.4, 0.5, 0.02]),
        basePosition=[0.65, 0.0, -0.02])
    yield phys, body, table
    phys.disconnect()


def test_committed_urdf_matches_generator():
    assert rm.urdf_path().read_text() == make_robot.build()


def test_names_and_sizes():
    assert (rm.N_ARM, rm.N_HAND, rm.N_JOINTS) == (7, 16, 23)
    assert rm.JOINTS == rm.ARM_JOINTS + rm.HAND_JOINTS
    assert [j[:5] for j in rm.HAND_JOINTS[:4]] == ["thumb"] * 4
    assert len(rm.TOUCH_LINKS) == 16 and rm.TOUCH_LINKS[-1] == rm.PALM_LINK
    for a in (rm.HOME_Q, rm.LOWER, rm.UPPER):
        assert a.shape == (23,)
    assert rm.HAND_OPEN_Q.shape == rm.HAND_CLOSED_Q.shape == (16,)
    assert np.all(rm.LOWER <= rm.HOME_Q) and np.all(rm.HOME_Q <= rm.UPPER)
    hand_lo, hand_hi = rm.LOWER[7:], rm.UPPER[7:]
    assert np.all((hand_lo <= rm.HAND_CLOSED_Q) & (rm.HAND_CLOSED_Q <= hand_hi))


def test_joints_in_order_and_fixed_wrist(robot):
    phys, body, _ = robot
    revolute = []
    for i in range(phys.getNumJoints(body)):
        info = phys.getJointInfo(body, i)
        if info[2] == pb.JOINT_REVOLUTE:
            revolute.append(info[1].decode())
            k = rm.JOINTS.index(info[1].decode())
            assert info[8] == pytest.approx(rm.LOWER[k]) and info[9] == pytest.approx(rm.UPPER[k])
    assert tuple(revolute) == rm.JOINTS
    joints = rm.joint_indices(phys, body)
    links = rm.link_indices(phys, body)
    ft = phys.getJointInfo(body, joints[rm.FT_JOINT])
    assert ft[2] == pb.JOINT_FIXED
    assert ft[12].decode() == rm.PALM_LINK and ft[16] == links[rm.FLANGE_LINK]
    for name in rm.TOUCH_LINKS + (rm.MARKER_LINK,):
        assert name in links
    assert np.array_equal(rm.q_indices(phys, body), [joints[j] for j in rm.JOINTS])


def test_hand_mass_and_marker_on_back(robot):
    phys, body, _ = robot
    links = rm.link_indices(phys, body)
    palm_down = [i for n, i in links.items() if n not in ("base",) and not n.startswith("arm")]
    mass = sum(phys.getDynamicsInfo(body, i)[0] for i in palm_down)
    assert 0.5 < mass < 0.9  # SIM_NOTES' hand weighed 0.686 kg
    # the marker sits on the back (-x) of the palm
    assert rm.MARKER_OFFSET[0] < -rm.PALM_SIZE[0] / 2


def _set(phys, body, q):
    for j, v in zip(rm.q_indices(phys, body), q, strict=True):
        phys.resetJointState(body, int(j), float(v))


def _ik(phys, body, pos, orn, tries=40):
    """Best of several pybullet IK runs from seeded starts (reachability, not IK quality)."""
    palm = rm.link_indices(phys, body)[rm.PALM_LINK]
    lo, hi = list(rm.LOWER), list(rm.UPPER)
    rng = np.random.default_rng(0)
    best = (np.inf, np.inf)
    for k in range(tries):
        start = np.array(rm.HOME_Q)
        if k:
            start[:7] = rng.uniform(rm.LOWER[:7], rm.UPPER[:7]) * 0.7
        _set(phys, body, start)
        for _ in range(4):
            q = phys.calculateInverseKinematics(
                body, palm, pos, orn, lowerLimits=lo, upperLimits=hi,
                jointRanges=[h - a for a, h in zip(lo, hi, strict=True)], restPoses=list(start),
                maxNumIterations=200, residualThreshold=1e-6)
            _set(phys, body, q)
        s = phys.getLinkState(body, palm, computeForwardKinematics=True)
        err = float(np.linalg.norm(np.subtract(s[4], pos)))
        rel = Rotation.from_quat(s[5]) * Rotation.from_quat(orn).inv()
        ang = float(np.degrees(rel.magnitude()))
        if err + 0.01 * ang < best[0] + 0.01 * best[1]:
            best = (err, ang)
            best_q = np.array(q)
        if err < 0.002 and ang < 1.0:
            break
    _set(phys, body, best_q)
    if best[0] > 0.002:  # pybullet's IK stalls in local minima: refine by damped least squares
        best = _dls(phys, body, palm, best_q, np.asarray(pos), np.asarray(orn))
    return best


def _dls(phys, body, palm, q, pos, orn, iters=200, lam=0.05):
    movable = rm.q_indices(phys, body)
    q = np.array(q, dtype=float)
    target = Rotation.from_quat(orn)
    for _ in range(iters):
        _set(phys, body, q)
        s = phys.getLinkState(body, palm, computeForwardKinematics=True)
        e = np.concatenate([pos - np.array(s[4]),
                            (target * Rotation.from_quat(s[5]).inv()).as_rotvec()])
        jl, ja = phys.calculateJacobian(body, palm, [0, 0, 0], list(q), [0.0] * 23, [0.0] * 23)
        jac = np.vstack([np.array(jl), np.array(ja)])[:, :7]
        dq = jac.T @ np.linalg.solve(jac @ jac.T + lam**2 * np.eye(6), e)
        q[:7] = np.clip(q[:7] + dq, rm.LOWER[:7], rm.UPPER[:7])
    _set(phys, body, q)
    s = phys.getLinkState(body, palm, computeForwardKinematics=True)
    err = float(np.linalg.norm(pos - np.array(s[4])))
    ang = float(np.degrees((target * Rotation.from_quat(s[5]).inv()).magnitude()))
    del movable
    return err, ang


def _hook_pose(yaw_deg: float, facing: int) -> tuple[np.ndarray, np.ndarray]:
    """Palm beside a handle at 6 cm height, fingers horizontal and tangent, index up.

    facing=-1: palm faces the mug (fingers wrap the bar from outside); +1: palm faces away
    (fingers pass through the gap and curl around the bar). Which one has the fingers
    pointing away from the robot depends on the handle direction.
    """
    d = np.array([np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg)), 0.0])
    x, y = facing * d, np.array([0.0, 0.0, 1.0])
    z = np.cross(x, y)
    bar = np.array([*OBJECT_SPOT, 0.06]) + d * 0.095
    pos = bar - z * 0.06 + x * 0.01
    return pos, Rotation.from_matrix(np.stack([x, y, z], 1)).as_quat()


@pytest.mark.parametrize("yaw_deg", [0, 45, 90, 135, 180, 225, 270, 315])
def test_reach_handle_hook_pose_at_default_spot(robot, yaw_deg):
    phys, body, table = robot
    results = []
    for facing in (-1, 1):
        err, ang = _ik(phys, body, *_hook_pose(yaw_deg, facing))
        gaps = [c[8] for c in phys.getClosestPoints(body, table, 0.3)
                if c[3] in range(7)]
        results.append((err, ang, min(gaps, default=0.3)))
    ok = [r for r in results if r[0] < 0.01 and r[1] < 3.0 and r[2] > 0.005]
    assert ok, results  # the palm gets there and the arm clears the table


def test_reach_above_default_spot_pointing_down(robot):
    phys, body, _ = robot
    pos = [*OBJECT_SPOT, 0.20]
    # fingers down, palm facing the robot
    m = np.stack([[-1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]], 1)
    err, ang = _ik(phys, body, pos, Rotation.from_matrix(m).as_quat())
    assert err < 0.01 and ang < 3.0
