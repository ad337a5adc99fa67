"""Analytic forward kinematics and geometric Jacobian of the arm chain, in plain Python floats.

Why: the controller needs the palm pose and its Jacobian every control tick, and asking the
private pybullet client for them (reset the joints, ``getLinkState`` with forward kinematics,
``calculateJacobian`` over all 23 dofs) cost most of a tick. The arm is a serial chain of 7
revolute joints, so its FK is 7 small rotations.

The chain is read once from the pybullet client that loaded the URDF (joint frames, axes,
inertial frames, which pybullet keeps in double precision), so both describe the same robot.
pybullet returns a link's inertial frame and the Jacobian in double precision, and these
match to ~1e-15; the link (URDF) frame it rounds to single precision, which matches to ~3e-7
(tests/unit/test_force_control_fastkin.py; pinocchio on the URDF agrees to ~2e-16).

On a 4x4 a numpy call costs 1-3 us here, a float operation ~30 ns, and the URDF's axes and
joint frames are mostly 0 and 1: so the chain is unrolled once into straight-line Python with
those constants folded in (``_Emitter``), and the results are packed into one preallocated
buffer that fixed numpy views (position, rotation, Jacobian) read. No numpy allocation per
call.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

import numpy as np
import pybullet as pb

from services.common.physics import Physics

# a polynomial in the generated code's variables: {(var, ...): coefficient}
Poly = dict[tuple[str, ...], float]

# buffer layout: tip position (3), tip rotation (9, row-major), tip inertial-frame rotation
# (9), then the 6 x n Jacobian (row-major)
_P, _R, _RC, _J = 0, 3, 12, 21


def _pose(pos: tuple | list | np.ndarray, orn: tuple | list | np.ndarray) -> np.ndarray:
    """4x4 homogeneous transform from a position and an xyzw quaternion (double precision)."""
    x, y, z, w = (float(v) for v in orn)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    T = np.eye(4)
    T[:3, :3] = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]
    T[:3, 3] = [float(v) for v in pos]
    return T


def _inv(T: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _const(c: float) -> Poly:
    return {(): float(c)} if c != 0.0 else {}


def _var(name: str) -> Poly:
    return {(name,): 1.0}


def _add(*ps: Poly) -> Poly:
    out: Poly = {}
    for p in ps:
        for m, c in p.items():
            out[m] = out.get(m, 0.0) + float(c)
    return {m: c for m, c in out.items() if c != 0.0}


def _mul(a: Poly, b: Poly) -> Poly:
    out: Poly = {}
    for ma, ca in a.items():
        for mb, cb in b.items():
            m = tuple(sorted(ma + mb))
            out[m] = out.get(m, 0.0) + float(ca) * float(cb)
    return {m: c for m, c in out.items() if c != 0.0}


def _scale(a: Poly, k: float) -> Poly:
    k = float(k)
    return {m: c * k for m, c in a.items() if c * k != 0.0}


class _Emitter:
    """Straight-line code for a chain of small matrix products over symbolic entries: each
    entry is a polynomial, folded (zeros dropped, 1 and -1 not multiplied) and bound to a
    fresh local once it is more than a single variable."""

    def __init__(self) -> None:
        self.lines: list[str] = []
        self._k = 0

    def bind(self, p: Poly, hint: str = "t") -> Poly:
        if not p or (len(p) == 1 and next(iter(p.values())) == 1.0 and len(next(iter(p))) <= 1):
            return p
        self._k += 1
        name = f"{hint}{self._k}"
        self.lines.append(f"{name} = {self.expr(p)}")
        return _var(name)

    @staticmethod
    def expr(p: Poly) -> str:
        if not p:
            return "0.0"
        parts = []
        for m, c in p.items():
            term = "*".join(m)
            if not term:
                parts.append(repr(c))
            elif c == 1.0:
                parts.append(term)
            elif c == -1.0:
                parts.append(f"-{term}")
            else:
                parts.append(f"{c!r}*{term}")
        return " + ".join(parts).replace("+ -", "- ")

    def matmul(self, A: list[list[Poly]], B: list[list[Poly]], hint: str) -> list[list[Poly]]:
        return [[self.bind(_add(*(_mul(A[i][k], B[k][j]) for k in range(len(B)))), hint)
                 for j in range(len(B[0]))] for i in range(len(A))]

    def matvec_add(self, A: list[list[Poly]], v: np.ndarray, o: list[Poly], hint: str
                   ) -> list[Poly]:
        return [self.bind(_add(o[i], *(_scale(A[i][k], float(v[k])) for k in range(3))), hint)
                for i in range(3)]


def _const_mat(M: np.ndarray) -> list[list[Poly]]:
    return [[_const(M[i, j]) for j in range(M.shape[1])] for i in range(M.shape[0])]


class ArmChain:
    """FK and Jacobian of a serial chain of revolute joints ending in a tip link.

    ``fixed[i]`` is joint i's frame in the previous joint's link frame (for i = 0 in the
    world), ``axes[i]`` its unit axis in that frame, ``tip`` the tip link frame in the last
    joint's link frame and ``tip_com`` the tip's inertial frame in the tip link frame (the
    frame the wrist F/T sensor reads in). ``update(q)`` or ``update_jacobian(q)``, then read
    ``position``, ``rotation``, ``com_rotation`` and ``jacobian``: fixed views of one buffer,
    overwritten by the next update.
    """

    def __init__(self, fixed: np.ndarray, axes: np.ndarray, tip: np.ndarray,
                 tip_com: np.ndarray) -> None:
        fixed = np.asarray(fixed, dtype=np.float64)
        axes = np.asarray(axes, dtype=np.float64)
        n = len(fixed)
        if n < 1 or fixed.shape != (n, 4, 4) or axes.shape != (n, 3):
            raise ValueError("fixed must be (n, 4, 4) and axes (n, 3), n >= 1")
        norms = np.linalg.norm(axes, axis=1)
        if np.any(norms < 1e-12):
            raise ValueError("zero joint axis")
        self.n = n
        self.fixed = fixed.copy()
        self.axes = axes / norms[:, None]
        self.tip = np.asarray(tip, dtype=np.float64).copy()
        self.tip_com = np.asarray(tip_com, dtype=np.float64).copy()
        size = _J + 6 * n
        self._buf = bytearray(8 * size)
        view = np.frombuffer(self._buf, dtype=np.float64)
        self.position = view[_P:_R]
        self.rotation = view[_R:_RC].reshape(3, 3)
        self.com_rotation = view[_RC:_J].reshape(3, 3)
        self.jacobian = view[_J:].reshape(6, n)
        pack = struct.Struct(f"{size}d").pack_into
        pack_pose = struct.Struct(f"{_J}d").pack_into
        self.update = self._compile(False, pack_pose)
        self.update_jacobian = self._compile(True, pack)

    def _compile(self, with_jacobian: bool, pack: Callable) -> Callable[[np.ndarray], None]:
        """The generated function ``f(q)``: writes the pose (and Jacobian) into the buffer."""
        n = self.n
        em = _Emitter()
        qs = [f"q{i}" for i in range(n)]
        em.lines.append(f"{', '.join(qs)}{',' if n == 1 else ''} = q.tolist()")
        R: list[list[Poly]] = _const_mat(np.eye(3))
        o: list[Poly] = [{}, {}, {}]
        origins, axes_w = [], []
        for i in range(n):
            F = self.fixed[i]
            o = em.matvec_add(R, F[:3, 3], o, "o")  # joint i's origin, world
            M = em.matmul(R, _const_mat(F[:3, :3]), "m")  # joint frame at q_i = 0
            a = self.axes[i]
            origins.append(o)
            if with_jacobian:
                axes_w.append([em.bind(_add(*(_scale(M[r][k], float(a[k])) for k in range(3))),
                                       "w") for r in range(3)])
            # Rot(a, q) = (I + K^2) + sin q K - cos q K^2
            K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
            K2 = K @ K
            s, c = f"s{i}", f"c{i}"
            em.lines.append(f"{s} = sin(q{i}); {c} = cos(q{i})")
            rot = [[_add(_const((np.eye(3) + K2)[r, k]), _scale(_var(s), K[r, k]),
                         _scale(_var(c), -K2[r, k])) for k in range(3)] for r in range(3)]
            R = em.matmul(M, rot, "r")
        p = em.matvec_add(R, self.tip[:3, 3], o, "p")
        Rt = em.matmul(R, _const_mat(self.tip[:3, :3]), "rt")
        Rc = em.matmul(Rt, _const_mat(self.tip_com[:3, :3]), "rc")
        out = [*p, *(x for row in Rt for x in row), *(x for row in Rc for x in row)]
        if with_jacobian:
            lin = []
            for w, oi in zip(axes_w, origins, strict=True):
                d = [em.bind(_add(p[k], _scale(oi[k], -1.0)), "d") for k in range(3)]
                lin.append([em.bind(_add(_mul(w[1], d[2]), _scale(_mul(w[2], d[1]), -1.0)), "j"),
                            em.bind(_add(_mul(w[2], d[0]), _scale(_mul(w[0], d[2]), -1.0)), "j"),
                            em.bind(_add(_mul(w[0], d[1]), _scale(_mul(w[1], d[0]), -1.0)), "j")])
            out += [lin[i][r] for r in range(3) for i in range(n)]
            out += [axes_w[i][r] for r in range(3) for i in range(n)]
        args = ", ".join(em.expr(x) for x in out)
        body = "\n    ".join([*em.lines, f"pack(buf, 0, {args})"])
        src = f"def update(q):\n    {body}\n"
        ns: dict = {"sin": math.sin, "cos": math.cos, "pack": pack, "buf": self._buf}
        exec(compile(src, f"<ArmChain.update{'_jacobian' if with_jacobian else ''}>", "exec"),
             ns)
        fn = ns["update"]
        fn.__doc__ = ("Tip pose and Jacobian for joints q (n,) into the buffer." if with_jacobian
                      else "Tip pose for joints q (n,) into the buffer (Jacobian untouched).")
        fn.source = src  # type: ignore[attr-defined]
        return fn

    @classmethod
    def from_pybullet(cls, physics: Physics, body: int, joints: list[int], tip_link: int
                      ) -> ArmChain:
        """The chain pybullet loaded: joints (in order, each the next's ancestor through fixed
        joints only) and the tip link they carry, from getJointInfo and getDynamicsInfo.

        pybullet gives a joint's frame in its parent's inertial frame, with the orientation
        inverted (bullet3 #3253), and the axis in the child's inertial frame (bullet3 #4231);
        a link frame is its joint frame (URDF). The base pose comes from pybullet. ValueError
        if the chain is not serial revolute."""
        def info(j: int) -> tuple:
            return physics.getJointInfo(body, j)

        def inertial(link: int) -> np.ndarray:
            d = physics.getDynamicsInfo(body, link)
            return _pose(d[3], d[4])

        def joint_frame(j: int) -> np.ndarray:
            """Link j's frame in its parent link's frame."""
            i = info(j)
            x, y, z, w = i[15]
            return inertial(int(i[16])) @ _pose(i[14], (-x, -y, -z, w))

        def path(from_link: int, to_link: int) -> np.ndarray:
            """to_link's frame in from_link's, through fixed joints only (but to_link's own)."""
            chain = []
            link = to_link
            while link != from_link:
                if link < 0:
                    raise ValueError(f"link {to_link} does not descend from link {from_link}")
                chain.append(link)
                link = int(info(link)[16])
            T = np.eye(4)
            for k, lk in enumerate(reversed(chain)):
                if k < len(chain) - 1 and info(lk)[2] != pb.JOINT_FIXED:
                    raise ValueError(f"movable joint {lk} between links {from_link} and "
                                     f"{to_link}")
                T = T @ joint_frame(lk)
            return T

        pos, orn = physics.getBasePositionAndOrientation(body)
        world_base = _pose(pos, orn) @ _inv(inertial(-1))  # base inertial -> base link frame
        fixed, axes = [], []
        prev = -1
        for j in joints:
            if info(j)[2] != pb.JOINT_REVOLUTE:
                raise ValueError(f"joint {j} is not revolute")
            F = path(prev, j)
            fixed.append(world_base @ F if prev == -1 else F)
            axes.append(inertial(j)[:3, :3] @ np.array(info(j)[13], dtype=np.float64))
            prev = j
        tip = np.eye(4)
        if tip_link != prev:
            if info(tip_link)[2] != pb.JOINT_FIXED:
                raise ValueError("the tip link must be fixed to the last joint's link")
            tip = path(prev, tip_link)
        return cls(np.array(fixed), np.array(axes), tip, inertial(tip_link))
