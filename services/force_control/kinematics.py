"""The robot's kinematic self-model: FK, Jacobian, damped-least-squares IK, min-jerk paths.

The robot knows itself only through its URDF: this module loads it into a private pybullet
DIRECT client (never the sim's world). What runs every control tick (the palm pose, its
Jacobian, the wrist sensor's frame: ``Kinematics.palm``, ``sensor_rotation``, ``DlsIk.step``)
comes from the arm chain pybullet loaded, unrolled into plain Python (fastkin.ArmChain, ~10x
cheaper than asking the client); the rest (the fk query, link surfaces) asks the client.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from services.common.geometry import matrix_to_rotvec
from services.common.physics import Physics
from services.force_control.fastkin import ArmChain

log = logging.getLogger(__name__)

try:  # numpy's gufunc behind linalg.solve, without its ~10 us of Python-side checks
    from numpy.linalg import _umath_linalg

    _solve = _umath_linalg.solve1
    _solve(np.eye(2), np.ones(2))
except (ImportError, AttributeError, TypeError):  # pragma: no cover - other numpy builds
    _solve = np.linalg.solve

# ----------------------------------------------------------------------------- rotations


def quat_to_matrix(q: np.ndarray | list | tuple) -> np.ndarray:
    """xyzw quaternion -> 3x3 rotation matrix (normalises the input)."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n < 1e-12:
        raise ValueError("zero-length quaternion")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix -> xyzw quaternion with w >= 0."""
    m = R
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    out = np.array(q)
    out /= np.linalg.norm(out)
    return -out if out[3] < 0 else out


def rotvec_to_matrix(v: np.ndarray) -> np.ndarray:
    """Axis-angle vector -> rotation matrix (Rodrigues). On Python floats: it runs a few
    times a tick (admittance offset, paths), and numpy scalars are ~10x slower."""
    x, y, z = v.tolist() if isinstance(v, np.ndarray) else (float(u) for u in v)
    th = math.sqrt(x * x + y * y + z * z)
    if th < 1e-12:
        return np.eye(3)
    kx, ky, kz = x / th, y / th, z / th
    c, s = math.cos(th), math.sin(th)
    C = 1.0 - c
    return np.array(
        [
            [c + kx * kx * C, kx * ky * C - kz * s, kx * kz * C + ky * s],
            [ky * kx * C + kz * s, c + ky * ky * C, ky * kz * C - kx * s],
            [kz * kx * C - ky * s, kz * ky * C + kx * s, c + kz * kz * C],
        ]
    )



def rotation_error(R: np.ndarray, R_des: np.ndarray) -> np.ndarray:
    """World-frame rotation vector taking R to R_des (the IK's orientation error)."""
    return matrix_to_rotvec(R_des @ R.T)


# ----------------------------------------------------------------------------- min-jerk


def min_jerk(tau: float) -> float:
    """Min-jerk phase s(tau) for tau in [0, 1]: zero velocity and acceleration at both ends."""
    if tau <= 0.0:
        return 0.0
    if tau >= 1.0:
        return 1.0
    t3 = tau * tau * tau
    return t3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)


@dataclass
class MinJerkPose:
    """Straight-line min-jerk path of a position and a geodesic (slerp) path of an orientation."""

    p0: np.ndarray
    R0: np.ndarray
    p1: np.ndarray
    R1: np.ndarray
    duration: float
    _dp: np.ndarray = field(init=False, repr=False)
    _rv: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.p0 = np.asarray(self.p0, dtype=np.float64).copy()
        self.p1 = np.asarray(self.p1, dtype=np.float64).copy()
        self.R0 = np.asarray(self.R0, dtype=np.float64).copy()
        self.R1 = np.asarray(self.R1, dtype=np.float64).copy()
        self.duration = max(float(self.duration), 1e-9)
        self._dp = self.p1 - self.p0
        self._rv = matrix_to_rotvec(self.R0.T @ self.R1)  # in the start frame

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        s = min_jerk(t / self.duration)
        return self.p0 + s * self._dp, self.R0 @ rotvec_to_matrix(s * self._rv)


# ----------------------------------------------------------------------------- robot model


@dataclass(frozen=True)
class RobotSpec:
    """What the controller needs to know about the robot: its URDF and the names in it."""

    urdf: str
    arm_joints: tuple[str, ...]
    hand_joints: tuple[str, ...]
    palm_link: str
    marker_link: str | None = None
    touch_links: tuple[str, ...] = ()
    ft_joint: str | None = None
    home_q: tuple[float, ...] | None = None
    hand_open_q: tuple[float, ...] | None = None
    hand_closed_q: tuple[float, ...] | None = None

    @property
    def n_joints(self) -> int:
        return len(self.arm_joints) + len(self.hand_joints)

    @classmethod
    def from_robot_model(cls) -> RobotSpec:
        """The project's robot (services.common.robot_model)."""
        from services.common import robot_model as rm

        def tup(name: str) -> tuple[float, ...] | None:
            v = getattr(rm, name, None)
            return None if v is None else tuple(float(x) for x in np.asarray(v).ravel())

        return cls(
            urdf=str(rm.urdf_path()),
            arm_joints=tuple(rm.ARM_JOINTS),
            hand_joints=tuple(rm.HAND_JOINTS),
            palm_link=rm.PALM_LINK,
            marker_link=getattr(rm, "MARKER_LINK", None),
            touch_links=tuple(getattr(rm, "TOUCH_LINKS", ())),
            ft_joint=getattr(rm, "FT_JOINT", None),
            home_q=tup("HOME_Q"),
            hand_open_q=tup("HAND_OPEN_Q"),
            hand_closed_q=tup("HAND_CLOSED_Q"),
        )


class Kinematics:
    """Forward kinematics and Jacobians of the robot from its URDF, in a private DIRECT client.

    Joint vectors are in the robot's order (arm joints then hand joints), world frame = the
    robot base frame. Not thread-safe: one controller owns one instance.

    With ``fast`` (the default) the palm's pose, Jacobian and inertial frame come from
    ``fastkin.ArmChain``, checked against the client at start (else it warns and asks the
    client); the client's joints then follow ``set_arm`` only when a client query needs them.
    """

    def __init__(self, spec: RobotSpec, physics: Physics | None = None, fast: bool = True
                 ) -> None:
        self.spec = spec
        self._own = physics is None
        try:
            self.physics = Physics(pb.DIRECT) if physics is None else physics
        except RuntimeError as exc:
            raise RuntimeError("could not open a pybullet DIRECT client") from exc
        try:
            self.body = self.physics.loadURDF(spec.urdf, [0, 0, 0], [0, 0, 0, 1], useFixedBase=True,
                                              flags=pb.URDF_USE_INERTIA_FROM_FILE)
        except pb.error as exc:
            self.close()
            raise ValueError(f"cannot load URDF {spec.urdf}: {exc}") from exc
        phys = self.physics
        names: dict[str, int] = {}
        links: dict[str, int] = {}
        movable: list[int] = []
        lower, upper, vmax = {}, {}, {}
        for j in range(phys.getNumJoints(self.body)):
            info = phys.getJointInfo(self.body, j)
            jname, jtype, link = info[1].decode(), info[2], info[12].decode()
            names[jname] = j
            links[link] = j
            if jtype != pb.JOINT_FIXED:
                movable.append(j)
                lo, hi = float(info[8]), float(info[9])
                if hi < lo:  # continuous joint
                    lo, hi = -math.pi * 2, math.pi * 2
                lower[j], upper[j] = lo, hi
                vmax[j] = float(info[11]) if info[11] > 0 else 2.0
        self.joint_index = names
        self.link_index = links
        order = list(spec.arm_joints) + list(spec.hand_joints)
        missing = [n for n in order if n not in names]
        if missing:
            self.close()
            raise ValueError(f"joints not in {spec.urdf}: {missing}")
        self.joints = np.array([names[n] for n in order], dtype=np.int64)
        for n in [spec.palm_link, *spec.touch_links] + ([spec.marker_link] if spec.marker_link
                                                       else []):
            if n not in links:
                self.close()
                raise ValueError(f"link {n!r} not in {spec.urdf}")
        self.n_arm = len(spec.arm_joints)
        self.n = len(order)
        self.lower = np.array([lower[j] for j in self.joints])
        self.upper = np.array([upper[j] for j in self.joints])
        self.max_velocity = np.array([vmax[j] for j in self.joints])
        # pybullet's Jacobian wants every movable dof, in its own index order
        self._movable = movable
        self._dof_of = {j: k for k, j in enumerate(movable)}
        self._dof_arm = [self._dof_of[j] for j in self.joints[: self.n_arm]]
        self._dof_all = [self._dof_of[j] for j in self.joints]
        self._arm_idx = [int(j) for j in self.joints[: self.n_arm]]
        self._all_idx = [int(j) for j in self.joints]
        self._zeros = [0.0] * len(movable)
        self._full = [0.0] * len(movable)
        self.palm_index = links[spec.palm_link]
        self.touch_index = [links[n] for n in spec.touch_links]
        self.marker_index = links[spec.marker_link] if spec.marker_link else None
        self._arm_cols = np.array(self._dof_arm, dtype=np.int64)
        d = phys.getDynamicsInfo(self.body, self.palm_index)
        self._palm_inertial_pos = np.array(d[3], dtype=np.float64)
        self._palm_inertial_rot = quat_to_matrix(d[4])
        self._q_arm = np.zeros(self.n_arm)  # the arm joints last set
        self._client_stale = False  # the client's arm joints lag _q_arm
        self._chain_stale = True  # the chain's buffer lags _q_arm
        self.chain: ArmChain | None = None
        if fast:
            self.chain = self._checked_chain()
        # the second arm joint's origin does not move with q: the centre of the reach sphere
        self.set_q(np.zeros(self.n))
        second = int(self.joints[min(1, self.n_arm - 1)])
        self._shoulder = self._frame(second)[0].copy()

    def _checked_chain(self, n: int = 16, tol: float = 1e-9) -> ArmChain | None:
        """The fast chain, if it agrees with the client (palm inertial frame and Jacobian,
        both double precision in pybullet) on n random joint vectors; else None."""
        try:
            chain = ArmChain.from_pybullet(self.physics, self.body, self._arm_idx,
                                           self.palm_index)
        except ValueError as exc:
            log.warning("fast kinematics unavailable (%s): using pybullet", exc)
            return None
        rng = np.random.default_rng(0)
        worst = 0.0
        for _ in range(n):
            q = rng.uniform(self.lower[: self.n_arm], self.upper[: self.n_arm])
            self._client_set_arm(q)
            s = self.physics.getLinkState(self.body, self.palm_index,
                                          computeForwardKinematics=True)
            chain.update_jacobian(q)
            com = chain.position + chain.rotation @ self._palm_inertial_pos
            worst = max(worst, float(np.abs(com - np.asarray(s[0])).max()),
                        float(np.abs(chain.com_rotation - quat_to_matrix(s[1])).max()),
                        float(np.abs(chain.jacobian - self._client_jacobian()).max()))
        if worst > tol:
            log.warning("fast kinematics disagrees with pybullet by %.3g: using pybullet", worst)
            return None
        return chain

    def shoulder_position(self) -> np.ndarray:
        return self._shoulder.copy()

    # -- lifecycle
    def close(self) -> None:
        if self._own and self.physics.connected:
            try:
                self.physics.disconnect()
            except pb.error:
                pass

    def __enter__(self) -> Kinematics:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- state
    def clamp(self, q: np.ndarray) -> np.ndarray:
        """Clamp a full joint vector to the URDF limits (in place; returns it)."""
        np.clip(q, self.lower, self.upper, out=q)
        return q

    def set_arm(self, q_arm: np.ndarray) -> None:
        """Set the arm joints for the queries that follow (the hand's stay)."""
        self._q_arm[:] = q_arm
        self._chain_stale = True
        if self.chain is None:
            self._client_set_arm(self._q_arm)
        else:
            self._client_stale = True

    def set_q(self, q: np.ndarray) -> None:
        self.physics.resetJointStatesMultiDof(self.body, self._all_idx, [[float(x)] for x in q])
        for k, d in enumerate(self._dof_all):
            self._full[d] = float(q[k])
        self._q_arm[:] = q[: self.n_arm]
        self._client_stale = False
        self._chain_stale = True

    def _client_set_arm(self, q_arm: np.ndarray) -> None:
        self.physics.resetJointStatesMultiDof(self.body, self._arm_idx, [[float(x)] for x in q_arm])
        for k, d in enumerate(self._dof_arm):
            self._full[d] = float(q_arm[k])
        self._client_stale = False

    def _client(self) -> Physics:
        """The client, its arm joints brought up to the last set_arm."""
        if self._client_stale:
            self._client_set_arm(self._q_arm)
        return self.physics

    def _chain(self) -> ArmChain:
        chain = self.chain
        if self._chain_stale:
            chain.update(self._q_arm)
            self._chain_stale = False
        return chain

    # -- queries (after set_arm / set_q)
    def _frame(self, link: int) -> tuple[np.ndarray, np.ndarray]:
        s = self._client().getLinkState(self.body, link, computeForwardKinematics=True)
        return np.array(s[4]), np.array(pb.getMatrixFromQuaternion(s[5])).reshape(3, 3)

    def _client_palm_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """Palm link frame from the client's palm inertial frame: pybullet returns the link
        frame itself rounded to single precision, the inertial frame in double."""
        s = self._client().getLinkState(self.body, self.palm_index,
                                        computeForwardKinematics=True)
        R = quat_to_matrix(s[1]) @ self._palm_inertial_rot.T
        return np.asarray(s[0]) - R @ self._palm_inertial_pos, R

    def _client_jacobian(self) -> np.ndarray:
        # pybullet's Jacobian point is given in the link's inertial frame: ask for the link
        # frame's origin (the same point here, where the palm's inertial origin is zero)
        lin, ang = self._client().calculateJacobian(
            self.body, self.palm_index, list(-(self._palm_inertial_rot.T
                                               @ self._palm_inertial_pos)),
            self._full, self._zeros, self._zeros)
        J = np.empty((6, self.n_arm))
        J[:3] = np.asarray(lin)[:, self._arm_cols]
        J[3:] = np.asarray(ang)[:, self._arm_cols]
        return J

    def palm_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """Palm link frame (URDF origin) position and rotation for the joints last set."""
        if self.chain is None:
            return self._client_palm_frame()
        chain = self._chain()
        return chain.position.copy(), chain.rotation.copy()

    def palm_com_rotation(self) -> np.ndarray:
        """Rotation of the palm's inertial frame: the frame the wrist F/T reading is in."""
        if self.chain is None:
            s = self._client().getLinkState(self.body, self.palm_index,
                                            computeForwardKinematics=True)
            return quat_to_matrix(s[1])
        return self._chain().com_rotation.copy()

    def palm_jacobian(self) -> np.ndarray:
        """6 x n_arm Jacobian (linear; angular) of the palm frame origin, world frame."""
        if self.chain is None:
            return self._client_jacobian()
        chain = self.chain
        chain.update_jacobian(self._q_arm)
        self._chain_stale = False
        return chain.jacobian.copy()

    def palm_pose_jacobian(self, q_arm: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Palm position, rotation and Jacobian for arm joints q_arm, in one pass: the IK's
        per-tick call. With the fast chain these are views, valid until the next query."""
        if self.chain is None:
            self.set_arm(q_arm)
            p, R = self._client_palm_frame()
            return p, R, self._client_jacobian()
        self._q_arm[:] = q_arm
        self._client_stale = True
        chain = self.chain
        chain.update_jacobian(self._q_arm)
        self._chain_stale = False
        return chain.position, chain.rotation, chain.jacobian

    def link_positions(self, links: list[int]) -> np.ndarray:
        if not links:
            return np.zeros((0, 3))
        states = self._client().getLinkStates(self.body, links, computeForwardKinematics=True)
        return np.array([s[4] for s in states], dtype=np.float64)

    # -- convenience
    def palm(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Palm frame pose for a joint vector (arm part used)."""
        self.set_arm(np.asarray(q)[: self.n_arm])
        return self.palm_frame()

    def sensor_rotation(self, q: np.ndarray) -> np.ndarray:
        """Rotation of the F/T sensor frame (palm inertial frame) for a joint vector."""
        self.set_arm(np.asarray(q)[: self.n_arm])
        return self.palm_com_rotation()

    def fk(self, q: np.ndarray) -> dict:
        """Full FK: palm pose, marker and touch-link positions (for the fk query)."""
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.n,):
            raise ValueError(f"q must have shape ({self.n},), got {q.shape}")
        self.set_q(q)
        p, R = self.palm_frame()
        marker = (self.link_positions([self.marker_index])[0] if self.marker_index is not None
                  else p.copy())
        return {
            "palm_position": p,
            "palm_orientation": matrix_to_quat(R),
            "palm_rotation": R,
            "marker": marker,
            "fingers": self.link_positions(self.touch_index),
            "touch_links": list(self.spec.touch_links),
        }


@dataclass
class DlsIk:
    """One damped-least-squares step per call, pulling the arm toward a palm pose.

    dq = J^T (J J^T + lambda^2 I)^-1 W e, plus an optional null-space pull toward a rest
    posture, capped per step and clamped to the joint limits. Called every control tick
    from the commanded joints, it tracks a smoothly moving target.
    """

    kin: Kinematics
    damping: float = 0.05
    rot_weight: float = 0.5
    max_step_rad: float = 0.02
    nullspace_gain: float = 0.0
    q_rest: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = self.kin.n_arm
        self._W = np.array([1.0, 1.0, 1.0, self.rot_weight, self.rot_weight, self.rot_weight])
        self._Wc = self._W[:, None].copy()
        self._Wc_pos = _POS_ONLY[:, None].copy()
        self._w = float(self.rot_weight)
        self._lam2 = np.eye(6) * self.damping**2
        self._lo = self.kin.lower[:n]
        self._hi = self.kin.upper[:n]
        # the limit tests and the clamp run on Python floats (a numpy call on 7 numbers costs
        # more than the arithmetic)
        self._lo_l = self._lo.tolist()
        self._hi_l = self._hi.tolist()
        self._lo_in = (self._lo + 1e-6).tolist()
        self._hi_in = (self._hi - 1e-6).tolist()
        self._Jw = np.empty((6, n))
        self._A = np.empty((6, 6))
        self._ew = np.empty(6)
        if self.q_rest is not None:
            self.q_rest = np.asarray(self.q_rest, dtype=np.float64)[:n].copy()

    def step(
        self, q_arm: np.ndarray, p_des: np.ndarray, R_des: np.ndarray | None
    ) -> tuple[np.ndarray, float, float]:
        """New arm joints, and the position (m) / rotation (rad) errors before the step."""
        p, R, J = self.kin.palm_pose_jacobian(q_arm)
        px, py, pz = p.tolist()
        gx, gy, gz = p_des.tolist() if isinstance(p_des, np.ndarray) else p_des
        ex, ey, ez = gx - px, gy - py, gz - pz
        pos_err = math.sqrt(ex * ex + ey * ey + ez * ez)
        ew = self._ew
        if R_des is None:
            rot_err = 0.0
            ew[:] = (ex, ey, ez, 0.0, 0.0, 0.0)
            Jw = np.multiply(J, self._Wc_pos, out=self._Jw)
        else:
            rx, ry, rz = _rotation_error_f(R.ravel().tolist(), R_des)
            rot_err = math.sqrt(rx * rx + ry * ry + rz * rz)
            w = self._w
            ew[:] = (ex, ey, ez, w * rx, w * ry, w * rz)
            Jw = np.multiply(J, self._Wc, out=self._Jw)
        A = np.matmul(Jw, Jw.T, out=self._A)
        A += self._lam2
        dq = _solve(A, ew) @ Jw
        ql = q_arm.tolist()
        dql = dq.tolist()
        # a joint held at its limit that the step pushes further contributes nothing but
        # would absorb part of the motion: drop it and solve with the others (else the arm
        # stalls against the limit, e.g. the elbow, while a caregiver pushes it)
        blocked = [(q >= hi and d > 0.0) or (q <= lo and d < 0.0)
                   for q, d, lo, hi in zip(ql, dql, self._lo_in, self._hi_in, strict=True)]
        if any(blocked):
            Jw *= ~np.array(blocked)
            A = np.matmul(Jw, Jw.T, out=self._A)
            A += self._lam2
            dq = _solve(A, ew) @ Jw
            dql = dq.tolist()
        if self.nullspace_gain > 0.0 and self.q_rest is not None:
            # (I - Jw^T A^-1 Jw) v with one solve for a vector, not one for Jw
            v = self.nullspace_gain * (self.q_rest - q_arm)
            dq = dq + v - _solve(A, Jw @ v) @ Jw
            dql = dq.tolist()
        m = max(max(dql), -min(dql))
        if m > self.max_step_rad:
            k = self.max_step_rad / m
            dql = [d * k for d in dql]
        out = [q + d for q, d in zip(ql, dql, strict=True)]
        out = [lo if x < lo else x for x, lo in zip(
            [hi if x > hi else x for x, hi in zip(out, self._hi_l, strict=True)],
            self._lo_l, strict=True)]
        return np.array(out), pos_err, rot_err


def _rotation_error_f(R: list[float], R_des: np.ndarray) -> tuple[float, float, float]:
    """rotation_error on Python floats: R row-major (9,), R_des (3, 3). Same branches as
    matrix_to_rotvec (which it defers to near pi)."""
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = R_des.tolist()
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = R
    # M = R_des @ R.T
    m00 = a0 * r0 + a1 * r1 + a2 * r2
    m11 = b0 * r3 + b1 * r4 + b2 * r5
    m22 = c0 * r6 + c1 * r7 + c2 * r8
    c = (m00 + m11 + m22 - 1.0) * 0.5
    c = min(1.0, max(-1.0, c))
    th = math.acos(c)
    wx = (c0 * r3 + c1 * r4 + c2 * r5) - (b0 * r6 + b1 * r7 + b2 * r8)  # m21 - m12
    wy = (a0 * r6 + a1 * r7 + a2 * r8) - (c0 * r0 + c1 * r1 + c2 * r2)  # m02 - m20
    wz = (b0 * r0 + b1 * r1 + b2 * r2) - (a0 * r3 + a1 * r4 + a2 * r5)  # m10 - m01
    if th < 1e-6:
        return 0.5 * wx, 0.5 * wy, 0.5 * wz
    if math.pi - th < 1e-4:
        v = matrix_to_rotvec(np.asarray(R_des) @ np.array(R).reshape(3, 3).T)
        return float(v[0]), float(v[1]), float(v[2])
    k = th / (2.0 * math.sin(th))
    return wx * k, wy * k, wz * k


_POS_ONLY = np.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0])


def solve_ik(
    ik: DlsIk, q_arm: np.ndarray, p_des: np.ndarray, R_des: np.ndarray | None,
    iters: int = 200, tol_m: float = 1e-4, tol_rad: float = 1e-3,
) -> tuple[np.ndarray, float, float]:
    """Iterate DLS steps to convergence (off the hot path: planning and reachability checks)."""
    q = np.asarray(q_arm, dtype=np.float64).copy()
    pe = re = float("inf")
    for _ in range(iters):
        q, pe, re = ik.step(q, p_des, R_des)
        if pe < tol_m and (R_des is None or re < tol_rad):
            break
    ik.kin.set_arm(q)
    p, R = ik.kin.palm_frame()
    pe = float(np.linalg.norm(p_des - p))
    re = float(np.linalg.norm(rotation_error(R, R_des))) if R_des is not None else 0.0
    return q, pe, re


# ----------------------------------------------------------------------------- link surfaces


def _shape_points(geom: int, dims: tuple, n_ring: int = 8, step: float = 0.006) -> np.ndarray:
    """Points on a collision primitive's surface, in its own frame (capsule/cylinder along z)."""
    if geom in (pb.GEOM_CAPSULE, pb.GEOM_CYLINDER):
        length, r = float(dims[0]), float(dims[1])
        ang = np.linspace(0.0, 2 * np.pi, n_ring, endpoint=False)
        zs = np.linspace(-length / 2, length / 2, max(2, int(round(length / step)) + 1))
        ring = np.stack([r * np.cos(ang), r * np.sin(ang), np.zeros_like(ang)], 1)
        pts = (ring[None, :, :] + zs[:, None, None] * np.array([0.0, 0.0, 1.0])).reshape(-1, 3)
        if geom == pb.GEOM_CAPSULE:
            caps = np.array([[0.0, 0.0, length / 2 + r], [0.0, 0.0, -length / 2 - r]])
            pts = np.vstack([pts, caps])
        return pts
    if geom == pb.GEOM_BOX:
        h = np.asarray(dims[:3], dtype=np.float64) / 2
        out = []
        for ax in range(3):
            u, v = [k for k in range(3) if k != ax]
            gu = np.linspace(-h[u], h[u], max(2, int(round(2 * h[u] / step)) + 1))
            gv = np.linspace(-h[v], h[v], max(2, int(round(2 * h[v] / step)) + 1))
            U, V = np.meshgrid(gu, gv)
            for sgn in (-1.0, 1.0):
                face = np.zeros((U.size, 3))
                face[:, u], face[:, v], face[:, ax] = U.ravel(), V.ravel(), sgn * h[ax]
                out.append(face)
        return np.vstack(out)
    if geom == pb.GEOM_SPHERE:
        r = float(dims[0])
        g = np.random.default_rng(0).normal(size=(40, 3))
        return r * g / np.linalg.norm(g, axis=1, keepdims=True)
    return np.zeros((1, 3))


class LinkSurfaces:
    """Surface point sets of the robot's links (from its URDF collision shapes), posed by FK.

    First-contact points are these, for the links that touch, at the joints of the first
    touch: the robot knows where its own skin is, not where the object is.
    """

    def __init__(self, kin: Kinematics) -> None:
        self.kin = kin
        phys, body = kin.physics, kin.body
        self.local: dict[int, np.ndarray] = {}
        for name in kin.spec.touch_links:
            link = kin.link_index[name]
            parts = []
            for s in phys.getCollisionShapeData(body, link):
                pts = _shape_points(int(s[2]), s[3])
                R = np.array(pb.getMatrixFromQuaternion(s[6])).reshape(3, 3)
                parts.append(pts @ R.T + np.asarray(s[5]))  # in the link's inertial frame
            self.local[link] = np.vstack(parts) if parts else np.zeros((1, 3))

    def points(self, q: np.ndarray, link_names: list[str]) -> np.ndarray:
        """(K, 3) robot-frame surface points of the named links for joints q."""
        kin = self.kin
        kin.set_q(np.asarray(q, dtype=np.float64))
        out = []
        for name in link_names:
            link = kin.link_index[name]
            s = kin._client().getLinkState(kin.body, link, computeForwardKinematics=True)
            R = np.array(pb.getMatrixFromQuaternion(s[1])).reshape(3, 3)
            out.append(self.local[link] @ R.T + np.asarray(s[0]))
        return np.vstack(out) if out else np.zeros((0, 3))


def first_row_near(kin: Kinematics, traj: np.ndarray, point: np.ndarray, within_m: float
                   ) -> int:
    """The first row whose palm is within within_m of point (the last row if none is)."""
    for i, row in enumerate(traj):
        if float(np.linalg.norm(kin.palm(row)[0] - point.reshape(3))) <= within_m:
            return i
    return len(traj) - 1


def retarget(ik: DlsIk, traj: np.ndarray, yaw_rad: float, pivot: np.ndarray,
             iters: int = 60, rotation: np.ndarray | None = None,
             translation: np.ndarray | None = None, start_near: np.ndarray | None = None,
             start_within_m: float = 0.12) -> tuple[np.ndarray, float, float]:
    """Move every palm pose of a joint trajectory rigidly, p -> R (p - pivot) + pivot + t,
    and re-solve the arm's IK row by row (warm-started from the previous row); the hand
    joints are kept. R is the turn about the vertical through pivot by yaw_rad unless a
    ``rotation`` is given (a handle seen tilted or along another axis than the taught one).
    With ``start_near``, the rows before the first whose palm is within start_within_m of
    that point are left out: a move that tilts the taught grasp (a bar over the body, not
    beside it) would carry the far part of the reach under the table; the replay's lead-in
    goes to the first kept row instead.
    Returns (trajectory, max position error m, max rotation error rad)."""
    kin = ik.kin
    traj = np.asarray(traj, dtype=np.float64)
    if traj.ndim != 2 or traj.shape[1] != kin.n or len(traj) < 1:
        raise ValueError(f"trajectory must have shape (T, {kin.n})")
    if start_near is not None:
        traj = traj[first_row_near(kin, traj, np.asarray(start_near, dtype=np.float64),
                                   start_within_m):]
    if rotation is None:
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    else:
        Rz = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
        if not np.allclose(Rz.T @ Rz, np.eye(3), atol=1e-6) or np.linalg.det(Rz) < 0:
            raise ValueError("rotation must be a proper rotation matrix")
        yaw_rad = math.atan2(Rz[1, 0], Rz[0, 0])  # the first row's joint-1 seed
    shift = np.zeros(3) if translation is None else np.asarray(translation,
                                                               dtype=np.float64).reshape(3)
    pivot = np.asarray(pivot, dtype=np.float64).reshape(3)
    out = traj.copy()
    na = kin.n_arm
    # rows that barely differ from the previous one share its solution (recorded at 240 Hz)
    q_prev = None
    err_m = err_r = 0.0
    last_src = None
    saved = ik.max_step_rad
    ik.max_step_rad = 0.2
    try:
        for i, row in enumerate(traj):
            if last_src is not None and float(np.max(np.abs(row[:na] - last_src))) < 2e-3:
                out[i, :na] = q_prev
                continue
            p, R = kin.palm(row)
            p_new = Rz @ (p - pivot) + pivot + shift
            R_new = Rz @ R
            seed = row[:na] if q_prev is None else q_prev
            if q_prev is None:  # first row: the rotated joint-1 angle is a good start
                seed = seed.copy()
                seed[0] += yaw_rad
            q, pe, re = solve_ik(ik, seed, p_new, R_new, iters=iters if q_prev is not None
                                 else 300)
            out[i, :na] = q
            q_prev, last_src = q, row[:na].copy()
            err_m, err_r = max(err_m, pe), max(err_r, re)
    finally:
        ik.max_step_rad = saved
    return out, err_m, err_r


class JointPath:
    """Min-jerk interpolation between two joint vectors (any slice of q)."""

    __slots__ = ("q0", "dq", "t0", "T")

    def __init__(self, q0: np.ndarray, q1: np.ndarray, t0: float, duration: float) -> None:
        self.q0 = np.array(q0, dtype=np.float64)
        self.dq = np.asarray(q1, dtype=np.float64) - self.q0
        self.t0 = t0
        self.T = max(duration, 1e-9)

    def sample(self, t: float, out: np.ndarray) -> bool:
        """Write the point at time t into ``out``; True once the path has ended."""
        tau = (t - self.t0) / self.T
        np.multiply(self.dq, min_jerk(tau), out=out)
        out += self.q0
        return tau >= 1.0
