"""The distance-histogram handle detector (paper section 2.4), pure numpy/scipy.

Every voxel is described by the histogram of its distances to the object's other voxels
within ``delta``: a voxel on a thin handle sees few close neighbours and the body only
across the gap, a voxel on the body sees a surface growing around it. Training pools
the histograms of the contacted (handle) and the other (body) voxels of all experiences
into p_H and p_B (eq. 1-2); a voxel is a handle voxel if sim_H - sim_B < tau (eq. 3),
where sim_X(v) = max_{s<1} of the integral from 0 to s of (p_X - p_v).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

TAU_RULES = ("loeo-youden", "loeo-f1")
_DENSE_LABEL_MAX_CELLS = 4_000_000


# ---------------------------------------------------------------------------------------
# Features
# ---------------------------------------------------------------------------------------


def neighbour_pairs(voxels: np.ndarray, delta_m: float) -> tuple[np.ndarray, np.ndarray,
                                                                   np.ndarray]:
    """(i, j, distance) for every unordered pair of voxels at most delta apart (one KD query)."""
    v = np.asarray(voxels, dtype=np.float64)
    if len(v) < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    tree = cKDTree(v, balanced_tree=False, compact_nodes=False)
    pairs = tree.query_pairs(delta_m, output_type="ndarray")
    i = np.ascontiguousarray(pairs[:, 0])
    j = np.ascontiguousarray(pairs[:, 1])
    v32 = v.astype(np.float32)  # 1e-7 relative: far below a bin; halves the gather traffic
    d2 = np.zeros(len(i), dtype=np.float32)
    for axis in range(3):  # three column passes, cheaper than one (P, 3) gather
        col = np.ascontiguousarray(v32[:, axis])
        diff = col[i] - col[j]
        d2 += diff * diff
    return i, j, np.sqrt(d2)


def distance_bins(d: np.ndarray, delta_m: float, bins: int) -> np.ndarray:
    """Bin index per distance, ``bins`` for d >= delta (dropped).

    On a voxel grid many distances sit exactly on a bin edge; the 1e-4 bin nudge puts them
    in the upper bin whatever the float precision, so the result does not depend on it.
    """
    return np.minimum((d * (bins / delta_m) + 1e-4).astype(np.int64), bins)


def histograms_from_pairs(n: int, i: np.ndarray, j: np.ndarray, d: np.ndarray,
                          delta_m: float, bins: int) -> np.ndarray:
    """Counts i64[n, bins]; a pair at exactly delta lands in a dropped overflow bin."""
    b = distance_bins(d, delta_m, bins)
    width = bins + 1
    counts = np.bincount(i * width + b, minlength=n * width)
    counts += np.bincount(j * width + b, minlength=n * width)
    return counts.reshape(n, width)[:, :bins]


def distance_histograms(voxels: np.ndarray, delta_m: float, bins: int) -> np.ndarray:
    """Counts i64[N, bins]: per voxel, its distances to the other voxels that are < delta.

    One KD-tree pair query; the pairs are binned and accumulated with bincount, so no
    Python loop touches a voxel (the paper's strict ``< delta``; the voxel itself is not
    its own neighbour).
    """
    i, j, d = neighbour_pairs(voxels, delta_m)
    return histograms_from_pairs(len(voxels), i, j, d, delta_m, bins)


def smooth_scores(score: np.ndarray, i: np.ndarray, j: np.ndarray, d: np.ndarray,
                  radius_m: float) -> np.ndarray:
    """Mean score over each voxel and its neighbours within radius (beyond the paper).

    One voxel's histogram is a noisy sample; a handle is a region, so averaging over a
    2-3 cm neighbourhood removes speckle. The pairs are a subset of the histogram pairs.
    Voxels with no histogram (+inf) neither contribute nor change.
    """
    if radius_m <= 0 or len(i) == 0:
        return score
    n = len(score)
    ok = np.isfinite(score)
    s0 = np.where(ok, score, 0.0)
    near = (d < radius_m) & ok[i] & ok[j]
    ii, jj = i[near], j[near]
    total = s0 + np.bincount(ii, weights=s0[jj], minlength=n) + np.bincount(
        jj, weights=s0[ii], minlength=n)
    count = 1.0 + np.bincount(ii, minlength=n) + np.bincount(jj, minlength=n)
    return np.where(ok, total / count, np.inf)


def normalise(counts: np.ndarray) -> np.ndarray:
    """Rows summing to 1 (a row of zeros, a voxel with no neighbour, stays zero)."""
    counts = np.asarray(counts, dtype=np.float64)
    total = counts.sum(axis=-1, keepdims=True)
    return np.divide(counts, total, out=np.zeros_like(counts), where=total > 0)


def similarity(p_ref: np.ndarray, p_v: np.ndarray) -> np.ndarray:
    """sim(v) = max over s < 1 of sum_{bins below s} (p_ref - p_v); s = 0 gives 0.

    The integral of a per-bin probability mass is its cumulative sum; the last bin edge
    (s = 1) is excluded as in the paper (there both cumulatives are 1).
    """
    p_v = np.atleast_2d(p_v)
    cum = np.cumsum(p_ref[None, :] - p_v, axis=1)[:, :-1]
    if cum.shape[1] == 0:
        return np.zeros(len(p_v))
    return np.maximum(cum.max(axis=1), 0.0)


def scores(p_h: np.ndarray, p_b: np.ndarray, p_v: np.ndarray) -> np.ndarray:
    """sim_H - sim_B per voxel; +inf for a voxel with no neighbour (never a handle)."""
    out = similarity(p_h, p_v) - similarity(p_b, p_v)
    out[np.atleast_2d(p_v).sum(axis=1) <= 0] = np.inf
    return out


# ---------------------------------------------------------------------------------------
# Threshold
# ---------------------------------------------------------------------------------------


def choose_tau(score: np.ndarray, positive: np.ndarray, rule: str) -> float:
    """The threshold (handle = score < tau) that maximises the rule's criterion.

    ``loeo-youden`` maximises TPR - FPR, ``loeo-f1`` the F1 against the labels. Youden's J is
    the default because the labels are first contacts: the untouched part of a handle is
    labelled body, and F1 punishes finding it much harder than J does.
    """
    if rule not in TAU_RULES:
        raise ValueError(f"tau rule {rule!r} not in {TAU_RULES}")
    ok = np.isfinite(score)
    s, y = score[ok], positive[ok].astype(bool)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if n_pos == 0 or n_neg == 0 or len(s) == 0:
        return 0.0
    order = np.argsort(s, kind="stable")
    s, y = s[order], y[order]
    last = np.r_[s[1:] != s[:-1], True]  # threshold just above each distinct score
    tp = np.cumsum(y)[last]
    fp = np.cumsum(~y)[last]
    cut = s[last]
    if rule == "loeo-youden":
        crit = tp / n_pos - fp / n_neg
    else:
        crit = 2.0 * tp / (tp + fp + n_pos)
    k = int(np.argmax(crit))
    upper = cut[k + 1] if k + 1 < len(cut) else cut[k] + 1e-3
    return float(0.5 * (cut[k] + upper))


def prf(predicted: np.ndarray, truth: np.ndarray) -> tuple[float, float, float]:
    """Precision, recall, F1 (0 where undefined)."""
    predicted, truth = predicted.astype(bool), truth.astype(bool)
    tp = float(np.sum(predicted & truth))
    p = tp / max(1.0, float(predicted.sum()))
    r = tp / max(1.0, float(truth.sum()))
    f = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return p, r, f


# ---------------------------------------------------------------------------------------
# Detector
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainingSample:
    """One experience as the detector sees it: the object's voxels, which were contacted."""

    voxels: np.ndarray
    contacted: np.ndarray  # bool[N]

    def __post_init__(self) -> None:
        if len(self.contacted) != len(self.voxels):
            raise ValueError("contacted must have one entry per voxel")


@dataclass(kw_only=True)
class Thresholded:
    """What every handle detector keeps beside its model: tau (handle = score < tau), how it
    was chosen, what it was trained on and how well it fits (fit_threshold)."""

    kind: ClassVar[str] = ""
    tau: float = 0.0
    tau_rule: str = ""
    n_experiences: int = 0
    n_handle_voxels: int = 0
    n_body_voxels: int = 0
    metrics: dict = field(default_factory=dict)

    def score(self, voxels: np.ndarray, center: np.ndarray | None = None) -> np.ndarray:
        raise NotImplementedError

    def classify(self, voxels: np.ndarray, tau: float | None = None,
                 center: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(handle bool[N], score f64[N]) at tau (default: the trained one)."""
        s = self.score(voxels, center)
        return s < (self.tau if tau is None else tau), s


@dataclass
class HandleDetector(Thresholded):
    """p_H, p_B and the decision threshold; everything needed to classify a new object."""

    kind: ClassVar[str] = "paper"
    delta_m: float
    bins: int
    p_h: np.ndarray
    p_b: np.ndarray
    smooth_m: float = 0.0

    def score(self, voxels: np.ndarray, center: np.ndarray | None = None) -> np.ndarray:
        """sim_H - sim_B per voxel (smoothed over smooth_m when that is > 0); the histogram
        needs no centre (the argument keeps one interface with the shape detector)."""
        i, j, d = neighbour_pairs(voxels, self.delta_m)
        counts = histograms_from_pairs(len(voxels), i, j, d, self.delta_m, self.bins)
        return smooth_scores(scores(self.p_h, self.p_b, normalise(counts)), i, j, d,
                             self.smooth_m)

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "delta_m": self.delta_m, "bins": self.bins, "p_h": self.p_h, "p_b": self.p_b,
            "tau": self.tau, "tau_rule": self.tau_rule, "smooth_m": self.smooth_m,
            "n_experiences": self.n_experiences,
            "n_handle_voxels": self.n_handle_voxels, "n_body_voxels": self.n_body_voxels,
            "metrics": self.metrics,
        }

    @classmethod
    def from_dict(cls, d: dict) -> HandleDetector:
        return cls(
            delta_m=float(d["delta_m"]), bins=int(d["bins"]),
            p_h=np.array(d["p_h"], dtype=np.float64), p_b=np.array(d["p_b"], dtype=np.float64),
            tau=float(d["tau"]), tau_rule=str(d["tau_rule"]),
            smooth_m=float(d.get("smooth_m", 0.0)),
            n_experiences=int(d.get("n_experiences", 0)),
            n_handle_voxels=int(d.get("n_handle_voxels", 0)),
            n_body_voxels=int(d.get("n_body_voxels", 0)), metrics=dict(d.get("metrics", {})),
        )


def train(
    samples: Sequence[TrainingSample],
    delta_m: float = 0.08,
    bins: int = 20,
    tau: float | None = None,
    tau_rule: str = "loeo-youden",
    smooth_m: float = 0.0,
) -> HandleDetector:
    """Pool the contacted / untouched histograms of all samples; choose tau unless given.

    The automatic tau is fitted on leave-one-experience-out scores: each experience is
    scored with p_H, p_B pooled from the others, so tau is set on objects as the detector
    will meet them (unseen), not on the voxels it was built from. With one experience the
    scores are in-sample and the rule says so.
    """
    if not samples:
        raise ValueError("no training samples")
    if tau_rule not in TAU_RULES:
        raise ValueError(f"tau rule {tau_rule!r} not in {TAU_RULES}")
    probs, pairs, h_counts, b_counts, labels = [], [], [], [], []
    for smp in samples:
        i, j, d = neighbour_pairs(smp.voxels, delta_m)
        counts = histograms_from_pairs(len(smp.voxels), i, j, d, delta_m, bins)
        c = smp.contacted.astype(bool)
        probs.append(normalise(counts))
        pairs.append((i, j, d))
        h_counts.append(counts[c].sum(axis=0))
        b_counts.append(counts[~c].sum(axis=0))
        labels.append(c)
    h_tot, b_tot = np.sum(h_counts, axis=0), np.sum(b_counts, axis=0)
    if h_tot.sum() == 0:
        raise ValueError("no contacted voxel has a neighbour within delta: p_H is empty")
    if b_tot.sum() == 0:
        raise ValueError("no untouched voxel has a neighbour within delta: p_B is empty")
    p_h, p_b = normalise(h_tot), normalise(b_tot)
    y = np.concatenate(labels)
    in_sample = np.concatenate([smooth_scores(scores(p_h, p_b, p), *pr, smooth_m)
                                for p, pr in zip(probs, pairs, strict=True)])

    loo_ok = len(samples) >= 2
    held = []
    for k, p in enumerate(probs):
        hk, bk = h_tot - h_counts[k], b_tot - b_counts[k]
        if not loo_ok or hk.sum() == 0 or bk.sum() == 0:
            loo_ok = False
            break
        held.append(smooth_scores(scores(normalise(hk), normalise(bk), p), *pairs[k], smooth_m))
    held_out = np.concatenate(held) if loo_ok else in_sample

    fitted = fit_threshold(in_sample, held_out, y, loo_ok, tau, tau_rule)
    return HandleDetector(
        delta_m=float(delta_m), bins=int(bins), p_h=p_h, p_b=p_b, smooth_m=float(smooth_m),
        n_experiences=len(samples), **fitted)


def fit_threshold(in_sample: np.ndarray, held_out: np.ndarray, y: np.ndarray, loo_ok: bool,
                  tau: float | None, tau_rule: str) -> dict:
    """tau (given, or the rule's on the held-out scores), how it was chosen, the voxel counts
    and the in-sample and held-out precision/recall/F1: what every detector reports."""
    if tau is None:
        tau_value = choose_tau(held_out, y, tau_rule)
        how = ("maximises Youden's J (TPR - FPR)" if tau_rule == "loeo-youden"
               else "maximises F1")
        basis = ("leave-one-experience-out scores" if loo_ok
                 else "in-sample scores (a single experience: no hold-out possible)")
        rule_text = f"{tau_rule}: the tau that {how} of contacted vs untouched voxels on {basis}"
    else:
        tau_value = float(tau)
        rule_text = "given"
    p, r, f = prf(in_sample < tau_value, y)
    lp, lr, lf = prf(held_out < tau_value, y)
    return {"tau": tau_value, "tau_rule": rule_text, "n_handle_voxels": int(y.sum()),
            "n_body_voxels": int((~y).sum()),
            "metrics": {"train_precision": p, "train_recall": r, "train_f1": f,
                        "loeo_precision": lp, "loeo_recall": lr, "loeo_f1": lf,
                        "loeo": bool(loo_ok)}}


# ---------------------------------------------------------------------------------------
# Regions and contacts
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Region:
    """A connected set of voxels: its size, centroid and centroid relative to the centre."""

    n: int
    centroid: np.ndarray
    offset: np.ndarray
    label: int

    def to_dict(self) -> dict:
        return {"n": self.n, "centroid": self.centroid, "offset": self.offset}


def _labels_dense(cells: np.ndarray) -> np.ndarray:
    lo = cells.min(axis=0)
    c = cells - lo
    grid = np.zeros(tuple(c.max(axis=0) + 1), dtype=bool)
    grid[c[:, 0], c[:, 1], c[:, 2]] = True
    lab, _ = ndimage.label(grid, structure=np.ones((3, 3, 3), dtype=bool))
    return lab[c[:, 0], c[:, 1], c[:, 2]] - 1


def _labels_graph(cells: np.ndarray) -> np.ndarray:
    tree = cKDTree(cells.astype(np.float64))
    pairs = tree.query_pairs(np.sqrt(3.0) + 1e-6, p=2.0, output_type="ndarray")
    n = len(cells)
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    return lab


def regions(
    voxels: np.ndarray, mask: np.ndarray, center: np.ndarray, voxel_m: float = 0.01,
    min_voxels: int = 1,
) -> tuple[np.ndarray, list[Region]]:
    """Connected components (26-connectivity on the voxel grid) of the masked voxels.

    Returns (label i32[N], -1 outside the mask or in a region smaller than min_voxels;
    regions largest first, labels renumbered 0.. in that order).
    """
    v = np.asarray(voxels, dtype=np.float64)
    mask = np.asarray(mask, dtype=bool)
    label = np.full(len(v), -1, dtype=np.int32)
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return label, []
    cells = np.floor(v[idx] / voxel_m).astype(np.int64)
    span = cells.max(axis=0) - cells.min(axis=0) + 1
    raw = _labels_dense(cells) if np.prod(span) <= _DENSE_LABEL_MAX_CELLS else \
        _labels_graph(cells)
    sizes = np.bincount(raw)
    order = np.argsort(-sizes, kind="stable")
    order = order[sizes[order] >= max(1, min_voxels)]
    rank = np.full(len(sizes), -1, dtype=np.int32)
    rank[order] = np.arange(len(order), dtype=np.int32)
    label[idx] = rank[raw]
    sums = np.stack([np.bincount(raw, weights=v[idx, a], minlength=len(sizes))
                     for a in range(3)], axis=1)
    center = np.asarray(center, dtype=np.float64)
    out = []
    for rk, lab in enumerate(order):  # one iteration per region, not per voxel
        c = sums[lab] / sizes[lab]
        out.append(Region(n=int(sizes[lab]), centroid=c, offset=c - center, label=rk))
    return label, out


def touched_region(label: np.ndarray, contacted: np.ndarray) -> int | None:
    """The detected region (a ``regions`` label) holding most contacted voxels, or None: how a
    taught view's handle is found again, for its lookup key and for fitting its pose."""
    hits = np.asarray(label)[np.asarray(contacted, dtype=np.int64)]
    hits = hits[hits >= 0]
    return int(np.bincount(hits).argmax()) if len(hits) else None


def contacted_voxels(
    voxels: np.ndarray,
    touch_points: np.ndarray,
    radius_m: float,
    viewpoint: np.ndarray | None = None,
    occlusion_m: float = 0.0,
    ray_m: float = 0.01,
) -> np.ndarray:
    """Indices i64[M] of the voxels a first touch marks as contacted.

    A voxel within ``radius_m`` of a touching-finger point is contacted (the paper's rule).
    Beyond the paper, with the camera's ``viewpoint``: the one view sees only the near side
    of what a finger touches (fingers hook a handle from inside its gap), so a voxel is also
    contacted when it lies on the camera's ray to a touch point (within ``ray_m``) and at
    most ``occlusion_m`` in front of it: the visible face of the part being touched.
    """
    v = np.asarray(voxels, dtype=np.float64)
    pts = np.asarray(touch_points, dtype=np.float64).reshape(-1, 3)
    if len(v) == 0 or len(pts) == 0:
        return np.zeros(0, dtype=np.int64)
    d, _ = cKDTree(pts).query(v, k=1, distance_upper_bound=radius_m)
    hit = d <= radius_m
    if viewpoint is not None and occlusion_m > 0.0:
        c = np.asarray(viewpoint, dtype=np.float64).reshape(3)
        rays = pts - c
        depth = np.linalg.norm(rays, axis=1)
        u = rays / np.maximum(depth, 1e-9)[:, None]  # (K, 3) unit rays to the touch points
        rel = v - c  # (N, 3)
        along = rel @ u.T  # (N, K) depth of each voxel along each ray
        lateral2 = np.einsum("ij,ij->i", rel, rel)[:, None] - along * along
        front = (along <= depth + radius_m) & (along >= depth - occlusion_m)
        hit |= (front & (lateral2 <= ray_m * ray_m)).any(axis=1)
    return np.flatnonzero(hit).astype(np.int64)


def touch_region(
    voxels: np.ndarray, contacted: np.ndarray, center: np.ndarray, voxel_m: float = 0.01
) -> Region | None:
    """The largest connected set of contacted voxels (the paper's largest touch region)."""
    mask = np.zeros(len(voxels), dtype=bool)
    mask[np.asarray(contacted, dtype=np.int64)] = True
    _, regs = regions(voxels, mask, center, voxel_m)
    return regs[0] if regs else None
