"""Learned wrist-wrench compensation (paper 2.3): what the F/T sensor reads with no one touching.

The reading holds the hand's weight, a cable load that depends on the wrist orientation in
ways the robot has no model of, and noise. As in the paper the robot samples static
orientations and regresses the reading on the palm rotation: wrench = W . phi(R). Candidate
feature sets (linear in R's entries; plus their products) are compared by leave-one-out
error, so the extra terms are used only when the data say they help.

Sign convention (SIM_NOTES): the reading is the wrench the arm applies to the hand in the
palm frame, so an external force on the hand in the world frame is -R_palm (f - f_pred).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

_IU = np.triu_indices(9)


def phi_linear(R: np.ndarray) -> np.ndarray:
    """[1, R entries] (10): exact for the hand's weight plus any constant world/sensor force."""
    out = np.empty(10)
    out[0] = 1.0
    out[1:] = R.reshape(9)
    return out


def phi_quadratic(R: np.ndarray) -> np.ndarray:
    """Linear features plus the products of R's entries (55): orientation-dependent loads."""
    r = R.reshape(9)
    out = np.empty(55)
    out[0] = 1.0
    out[1:10] = r
    out[10:] = np.outer(r, r)[_IU]
    return out


FEATURES: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "linear": phi_linear,
    "quadratic": phi_quadratic,
}


def _design(Rs: np.ndarray, name: str) -> np.ndarray:
    Rs = np.asarray(Rs, dtype=np.float64).reshape(-1, 9)
    ones = np.ones((len(Rs), 1))
    if name == "linear":
        return np.hstack([ones, Rs])
    if name == "quadratic":
        prod = (Rs[:, :, None] * Rs[:, None, :])[:, _IU[0], _IU[1]]
        return np.hstack([ones, Rs, prod])
    raise ValueError(f"unknown feature set {name!r}")


@dataclass
class CompensationModel:
    """wrench_pred = W @ phi(R); W is 6 x k. Residuals are the in-sample rms per part."""

    W: np.ndarray
    features: str
    rms_force_n: float
    rms_torque_nm: float
    loo_force_n: float
    loo_torque_nm: float
    n: int

    def __post_init__(self) -> None:
        if self.features not in FEATURES:
            raise ValueError(f"unknown feature set {self.features!r}")
        self.W = np.asarray(self.W, dtype=np.float64)
        self._phi = FEATURES[self.features]
        k = len(self._phi(np.eye(3)))
        if self.W.shape != (6, k):
            raise ValueError(f"W must be (6, {k}) for {self.features}, got {self.W.shape}")

    def predict(self, R: np.ndarray) -> np.ndarray:
        """The reading expected with no external wrench, sensor frame (fx fy fz mx my mz)."""
        return self.W @ self._phi(R)

    def compensate(self, raw: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """External force and moment on the hand, world frame."""
        d = raw - self.W @ self._phi(R)
        return -(R @ d[:3]), -(R @ d[3:])

    def to_dict(self) -> dict:
        return {
            "W": self.W, "features": self.features, "rms_force_n": self.rms_force_n,
            "rms_torque_nm": self.rms_torque_nm, "loo_force_n": self.loo_force_n,
            "loo_torque_nm": self.loo_torque_nm, "n": self.n,
        }

    @classmethod
    def from_dict(cls, d: dict) -> CompensationModel:
        return cls(
            W=np.array(d["W"], dtype=np.float64), features=str(d["features"]),
            rms_force_n=float(d["rms_force_n"]), rms_torque_nm=float(d["rms_torque_nm"]),
            loo_force_n=float(d["loo_force_n"]), loo_torque_nm=float(d["loo_torque_nm"]),
            n=int(d["n"]),
        )

    def summary(self) -> dict:
        out = self.to_dict()
        out.pop("W")
        return out


@dataclass
class TareCompensation:
    """Fallback before calibration: subtract the reading taken at one orientation.

    Valid only while the wrist keeps that orientation (enough to hold still or be pushed).
    """

    f0: np.ndarray
    m0: np.ndarray

    def compensate(self, raw: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return -(R @ (raw[:3] - self.f0)), -(R @ (raw[3:] - self.m0))


def _ridge_fit(X: np.ndarray, Y: np.ndarray, ridge: float) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients (k x 6) and leave-one-out residuals (n x 6) of a ridge fit."""
    k = X.shape[1]
    reg = ridge * np.eye(k)
    reg[0, 0] = 0.0  # the bias is not shrunk
    G = X.T @ X + reg
    Ginv = np.linalg.pinv(G)
    B = Ginv @ X.T @ Y
    h = np.einsum("ij,jk,ik->i", X, Ginv, X)
    res = Y - X @ B
    loo = res / np.maximum(1.0 - h, 1e-6)[:, None]
    return B, loo


def _rms(a: np.ndarray) -> float:
    """rms of the per-sample vector norm."""
    return float(np.sqrt(np.mean(np.sum(a * a, axis=1)))) if len(a) else 0.0


def fit(
    Rs: np.ndarray, wrenches: np.ndarray, *, ridge: float = 1e-6,
    candidates: tuple[str, ...] = ("linear", "quadratic"), torque_scale: float = 10.0,
) -> CompensationModel:
    """Least-squares fit of the static reading on the palm orientation.

    The candidate with the lowest leave-one-out error (torques weighted by ``torque_scale``
    so N and N.m compare) wins; a set with more features than samples is not tried.
    """
    Rs = np.asarray(Rs, dtype=np.float64)
    Y = np.asarray(wrenches, dtype=np.float64)
    if Rs.ndim != 3 or Rs.shape[1:] != (3, 3):
        raise ValueError(f"rotations must be (n, 3, 3), got {Rs.shape}")
    if Y.shape != (len(Rs), 6):
        raise ValueError(f"wrenches must be ({len(Rs)}, 6), got {Y.shape}")
    if not np.isfinite(Rs).all() or not np.isfinite(Y).all():
        raise ValueError("samples contain NaN or infinity")
    n = len(Rs)
    best = None
    for name in candidates:
        X = _design(Rs, name)
        if X.shape[1] >= n and name != candidates[0]:
            continue
        B, loo = _ridge_fit(X, Y, ridge)
        score = _rms(loo[:, :3]) ** 2 + (torque_scale * _rms(loo[:, 3:])) ** 2
        if best is None or score < best[0] * 0.9:  # a bigger model must clearly help
            best = (score, name, B, loo, X)
    if best is None:
        raise ValueError(f"need more samples than features, got {n}")
    _, name, B, loo, X = best
    res = Y - X @ B
    return CompensationModel(
        W=B.T.copy(), features=name, rms_force_n=_rms(res[:, :3]),
        rms_torque_nm=_rms(res[:, 3:]), loo_force_n=_rms(loo[:, :3]),
        loo_torque_nm=_rms(loo[:, 3:]), n=n,
    )


def sample_wrist_poses(
    base_q_arm: np.ndarray, n: int, lower: np.ndarray, upper: np.ndarray, *,
    height_ok: Callable[[np.ndarray], bool] | None = None, seed: int = 0,
    spans: tuple[float, ...] = (0.0, 0.0, 0.0, 0.35, 1.4, 0.9, 2.6),
    max_tries: int = 5000,
) -> np.ndarray:
    """n arm configurations around ``base_q_arm`` whose wrist orientations spread widely.

    The wrist joints vary most (orientation is what the model depends on); ``height_ok``
    rejects poses that would bring the hand near the table. Deterministic for a seed.
    """
    rng = np.random.default_rng(seed)
    base = np.asarray(base_q_arm, dtype=np.float64)
    span = np.asarray(spans, dtype=np.float64)[: len(base)]
    out: list[np.ndarray] = []
    for _ in range(max_tries):
        q = np.clip(base + rng.uniform(-1.0, 1.0, len(base)) * span, lower, upper)
        if height_ok is None or height_ok(q):
            out.append(q)
            if len(out) == n:
                return np.array(out)
    raise ValueError(f"found only {len(out)} of {n} admissible wrist poses")
