"""The shape handle detector: local geometry at two radii + a learned linear classifier.

Beyond the paper. One view of a handle is a short strip whose distance histogram is close to
that of the body's rim (docs/studies/handle_detector_one_view.md), so the histogram alone does
not transfer. What does transfer from mugs to pans, kettles and buckets is local shape: a
handle is a thin bar (linear at 2 cm, not planar at 3.5 cm) whose neighbourhood leans over
the gap. Each voxel gets those cues at 2 and 3.5 cm; a class-balanced logistic regression,
fitted on the contacted (handle) and untouched (body) voxels of the robot's own experiences,
weighs them. Ground truth never labels a training voxel.

The detector keeps the paper's interface: a score per voxel, handle where score < tau, tau
fitted on leave-one-experience-out scores, the score smoothed over a few centimetres.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.optimize import minimize
from scipy.sparse import coo_matrix

from services.affordance import detector as det

RADII_M: tuple[float, ...] = (0.02, 0.035)
L2 = 1e-2
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_PER_RADIUS = ("linearity", "planarity", "scattering", "verticality", "offcentre")


def _feature_names() -> list[str]:
    return [f"{name}@{r * 100:g}cm" for r in RADII_M for name in _PER_RADIUS]


FEATURES: tuple[str, ...] = tuple(_feature_names())


def _eig3(c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eigenvalues l1 >= l2 >= l3 of symmetric 3x3 matrices given as (xx, xy, xz, yy, yz,
    zz) rows, and |z| of the l3 eigenvector (the surface normal): closed form (the
    trigonometric solution), several times faster than a batched eigh on many small ones."""
    xx, xy, xz, yy, yz, zz = c.T
    q = (xx + yy + zz) / 3.0
    p1 = xy * xy + xz * xz + yz * yz
    p2 = (xx - q) ** 2 + (yy - q) ** 2 + (zz - q) ** 2 + 2.0 * p1
    p = np.sqrt(np.maximum(p2, 0.0) / 6.0)
    ps = np.where(p > 1e-15, p, 1.0)
    a, b_, c_ = (xx - q) / ps, xy / ps, xz / ps
    d_, e_, f_ = (yy - q) / ps, yz / ps, (zz - q) / ps
    det_b = a * (d_ * f_ - e_ * e_) - b_ * (b_ * f_ - e_ * c_) + c_ * (b_ * e_ - d_ * c_)
    phi = np.arccos(np.clip(det_b / 2.0, -1.0, 1.0)) / 3.0
    l1 = q + 2.0 * p * np.cos(phi)
    l3 = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    l2 = 3.0 * q - l1 - l3
    # the l3 eigenvector is orthogonal to the rows of (C - l3 I): the largest cross product
    r0 = np.stack([xx - l3, xy, xz], axis=1)
    r1 = np.stack([xy, yy - l3, yz], axis=1)
    r2 = np.stack([xz, yz, zz - l3], axis=1)
    cands = np.stack([np.cross(r0, r1), np.cross(r0, r2), np.cross(r1, r2)], axis=1)
    norms = np.einsum("nkj,nkj->nk", cands, cands)
    best = cands[np.arange(len(c)), np.argmax(norms, axis=1)]
    size = np.sqrt(np.einsum("nj,nj->n", best, best))
    nz = np.where(size > 0, np.abs(best[:, 2]) / np.where(size > 0, size, 1.0), 0.0)
    return l1, l2, l3, nz


def features(voxels: np.ndarray, center: np.ndarray | None = None,
             pairs: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """f64[N, len(FEATURES)]: per voxel, the shape of its neighbourhood at each radius: how
    linear, planar or scattered it is, how vertical its normal, how far its centroid lies
    from the voxel (a bar beside a gap leans). One KD pair query at the largest radius.

    Only local geometry: where a voxel lies on the object (height, distance from the axis)
    and the 6 cm histogram were tried and left out, since they carry the training objects'
    layout (a mug's handle at mid height, at the side) to objects where it does not hold
    (docs/studies/handle_detector_shape.md). ``center`` is unused (the interface's).
    """
    v = np.asarray(voxels, dtype=np.float64).reshape(-1, 3)
    n = len(v)
    out = np.zeros((n, len(FEATURES)))
    if n == 0:
        return out
    i, j, d = pairs if pairs is not None else det.neighbour_pairs(v, RADII_M[-1])
    vc = v - v.mean(axis=0)  # centred: the second moments keep their precision
    mom = np.empty((n, 10))
    mom[:, 0] = 1.0
    mom[:, 1:4] = vc
    for k, (a, b) in enumerate(_PAIRS):
        mom[:, 4 + k] = vc[:, a] * vc[:, b]
    col = 0
    for r in RADII_M:
        # each voxel's neighbourhood sums, the voxel itself included: one sparse product per
        # direction of the pairs (COO: no conversion, no sort)
        near = d < r
        adj = coo_matrix((np.ones(int(near.sum())), (i[near], j[near])), shape=(n, n))
        sums = mom + adj @ mom + adj.T @ mom
        cnt = sums[:, 0]
        mean = sums[:, 1:4] / cnt[:, None]
        cov = sums[:, 4:] / cnt[:, None]
        for k, (a, b) in enumerate(_PAIRS):
            cov[:, k] -= mean[:, a] * mean[:, b]
        l1, l2, l3, nz = _eig3(cov)
        den = np.maximum(l1, 1e-12)
        has = cnt >= 4  # fewer points have no shape: leave zeros
        out[:, col] = np.where(has, (l1 - l2) / den, 0.0)
        out[:, col + 1] = np.where(has, (l2 - l3) / den, 0.0)
        out[:, col + 2] = np.where(has, l3 / den, 0.0)
        out[:, col + 3] = np.where(has, nz, 0.0)
        out[:, col + 4] = np.linalg.norm(mean - vc, axis=1) / r
        col += len(_PER_RADIUS)
    return out


# ---------------------------------------------------------------------------------------
# The classifier
# ---------------------------------------------------------------------------------------


def _fit_logistic(x: np.ndarray, y: np.ndarray, l2: float = L2) -> np.ndarray:
    """Weights (bias last) of a class-balanced, L2-regularised logistic regression."""
    xb = np.c_[x, np.ones(len(x))]
    n_pos, n_neg = max(int(y.sum()), 1), max(int((~y).sum()), 1)
    sw = np.where(y, 0.5 / n_pos, 0.5 / n_neg)
    t = y.astype(np.float64)
    reg = np.r_[np.full(x.shape[1], l2), 0.0]

    def loss(w: np.ndarray) -> tuple[float, np.ndarray]:
        z = xb @ w
        # log(1 + e^z) - t z, stably
        ll = np.logaddexp(0.0, z) - t * z
        p = 0.5 * (1.0 + np.tanh(0.5 * z))
        g = xb.T @ (sw * (p - t)) + reg * w
        return float(sw @ ll + 0.5 * (reg * w) @ w), g

    res = minimize(loss, np.zeros(xb.shape[1]), jac=True, method="L-BFGS-B",
                   options={"maxiter": 500})
    return res.x


@dataclass
class ShapeDetector(det.Thresholded):
    """Feature scaling, the logistic weights and the threshold: all a new object needs."""

    kind: ClassVar[str] = "shape"
    mean: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    smooth_m: float = 0.025

    def score(self, voxels: np.ndarray, center: np.ndarray | None = None) -> np.ndarray:
        """Minus the handle log-odds (low = handle-like), smoothed over smooth_m."""
        v = np.asarray(voxels, dtype=np.float64).reshape(-1, 3)
        pairs = det.neighbour_pairs(v, RADII_M[-1])
        return self._score(features(v, center, pairs), pairs)

    def _score(self, f: np.ndarray, pairs: tuple) -> np.ndarray:
        z = ((f - self.mean) / self.scale) @ self.weights[:-1] + self.weights[-1]
        return det.smooth_scores(-z, *pairs, self.smooth_m)

    def weights_by_feature(self) -> dict[str, float]:
        return {k: float(w) for k, w in zip(FEATURES, self.weights[:-1], strict=True)}

    def to_dict(self) -> dict:
        return {"kind": self.kind, "mean": self.mean, "scale": self.scale,
                "weights": self.weights, "features": list(FEATURES), "tau": self.tau,
                "tau_rule": self.tau_rule, "smooth_m": self.smooth_m,
                "n_experiences": self.n_experiences, "n_handle_voxels": self.n_handle_voxels,
                "n_body_voxels": self.n_body_voxels, "metrics": self.metrics}

    @classmethod
    def from_dict(cls, d: dict) -> ShapeDetector:
        if list(d.get("features", [])) != list(FEATURES):
            raise ValueError("the stored shape detector has other features than this version:"
                             " train it again")
        return cls(mean=np.asarray(d["mean"], dtype=np.float64),
                   scale=np.asarray(d["scale"], dtype=np.float64),
                   weights=np.asarray(d["weights"], dtype=np.float64), tau=float(d["tau"]),
                   tau_rule=str(d["tau_rule"]), smooth_m=float(d.get("smooth_m", 0.025)),
                   n_experiences=int(d.get("n_experiences", 0)),
                   n_handle_voxels=int(d.get("n_handle_voxels", 0)),
                   n_body_voxels=int(d.get("n_body_voxels", 0)),
                   metrics=dict(d.get("metrics", {})))


@dataclass(frozen=True)
class ShapeSample:
    """A training experience with its centre (positions are relative to the object)."""

    voxels: np.ndarray
    contacted: np.ndarray
    center: np.ndarray | None = None


def train_shape(samples: Sequence[ShapeSample | det.TrainingSample], tau: float | None = None,
                tau_rule: str = "loeo-youden", smooth_m: float = 0.025,
                l2: float = L2) -> ShapeDetector:
    """Fit on every sample's voxels; tau from leave-one-experience-out scores (as the paper
    detector's), so it is set on views as the detector meets them."""
    if not samples:
        raise ValueError("no training samples")
    if tau_rule not in det.TAU_RULES:
        raise ValueError(f"tau rule {tau_rule!r} not in {det.TAU_RULES}")
    feats, pairs, labels = [], [], []
    for s in samples:
        v = np.asarray(s.voxels, dtype=np.float64).reshape(-1, 3)
        pr = det.neighbour_pairs(v, RADII_M[-1])
        feats.append(features(v, getattr(s, "center", None), pr))
        pairs.append(pr)
        labels.append(np.asarray(s.contacted, dtype=bool))
    x, y = np.concatenate(feats), np.concatenate(labels)
    if not y.any():
        raise ValueError("no contacted voxel: nothing to learn a handle from")
    if y.all():
        raise ValueError("every voxel is contacted: nothing to learn the body from")
    mean = x.mean(axis=0)
    scale = np.where(x.std(axis=0) > 1e-9, x.std(axis=0), 1.0)
    w = _fit_logistic((x - mean) / scale, y, l2)
    model = ShapeDetector(mean, scale, w, smooth_m=smooth_m)
    in_sample = np.concatenate([model._score(f, pr) for f, pr in zip(feats, pairs,
                                                                       strict=True)])
    loo_ok = len(samples) >= 2
    held = []
    if loo_ok:
        bounds = np.cumsum([0, *[len(f) for f in feats]])
        for k in range(len(samples)):
            keep = np.ones(len(x), dtype=bool)
            keep[bounds[k]:bounds[k + 1]] = False
            yk = y[keep]
            if not yk.any() or yk.all():
                loo_ok = False
                break
            wk = _fit_logistic((x[keep] - mean) / scale, yk, l2)
            held.append(ShapeDetector(mean, scale, wk, smooth_m=smooth_m)._score(
                feats[k], pairs[k]))
    held_out = np.concatenate(held) if loo_ok else in_sample
    fitted = det.fit_threshold(in_sample, held_out, y, loo_ok, tau, tau_rule)
    return ShapeDetector(mean, scale, w, smooth_m=smooth_m, n_experiences=len(samples),
                         **fitted)


Detector = det.Thresholded


def load(d: dict) -> Detector:
    """A stored detector of either kind (a store written before kinds existed is paper)."""
    kind = d.get("kind", "paper")
    if kind == "paper":
        return det.HandleDetector.from_dict(d)
    if kind == "shape":
        return ShapeDetector.from_dict(d)
    raise ValueError(f"unknown detector kind {kind!r}")
