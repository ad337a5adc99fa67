"""Range image -> objects (paper section 2.2), one plain numpy/cv2 function per step.

Steps, in order: drop black (low-amplitude) pixels -> image/range region of interest ->
connected components on depth with a 2 cm jump threshold (pixels at a jump are boundary
pixels and are removed) -> 5 x 5 median and Gaussian filters on range inside each object ->
point cloud from the intrinsics -> robot frame -> the workspace box over the table ->
merge parts closer than 2 cm in 3-D (a handle split off in the image) -> per-object features.

Camera frame: OpenCV convention (x right, y down, z along the optical axis), pixel (v, u)
at row v, column u, looking along ((u - cx) / fx, (v - cy) / fy, 1); ranges are radial.
Nothing here loops over pixels or points: per-object work goes through label arrays.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from services.perception.config import PerceptionConfig

STEPS = ("black", "roi", "label", "filter", "cloud", "transform", "box", "merge", "features")


@dataclass
class ObjectObs:
    """One segmented object in one frame (before tracking gives it an id)."""

    points: np.ndarray  # f32[N,3]
    voxels: np.ndarray  # f32[M,3] voxel centres
    center: np.ndarray  # f64[3] bounding-box centre
    centroid: np.ndarray  # f64[3] mean of the voxel centres (area-weighted, not pixel-weighted)
    extent: np.ndarray  # f64[3] bounding-box size
    min: np.ndarray  # f64[3]
    max: np.ndarray  # f64[3]
    n_points: int
    n_voxels: int
    pixels: np.ndarray  # i64[N] flat pixel indices of the points (row * width + col)


@dataclass
class FrameResult:
    objects: list[ObjectObs]
    frame: str  # "robot" | "camera"
    labels: np.ndarray  # i32[H,W] object index + 1 per pixel kept, 0 elsewhere
    timings_ms: dict[str, float] = field(default_factory=dict)


# --- geometry -------------------------------------------------------------------------------

def unit_rays(fx: float, fy: float, cx: float, cy: float, shape: tuple[int, int]) -> np.ndarray:
    """Unit viewing directions f32[H*W,3] for every pixel, row-major."""
    h, w = shape
    u = (np.arange(w, dtype=np.float64) - cx) / fx
    v = (np.arange(h, dtype=np.float64) - cy) / fy
    d = np.empty((h, w, 3), dtype=np.float64)
    d[..., 0] = u[None, :]
    d[..., 1] = v[:, None]
    d[..., 2] = 1.0
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    return d.reshape(-1, 3).astype(np.float32)


class RayCache:
    """Rays recomputed only when the intrinsics or the image size change."""

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._rays: np.ndarray | None = None

    def get(self, fx: float, fy: float, cx: float, cy: float, shape: tuple[int, int]) -> np.ndarray:
        key = (float(fx), float(fy), float(cx), float(cy), tuple(shape))
        if key != self._key or self._rays is None:
            self._rays = unit_rays(fx, fy, cx, cy, shape)
            self._key = key
        return self._rays


# --- steps ------------------------------------------------------------------------------------

def remove_black(range_m: np.ndarray, amplitude: np.ndarray, min_amplitude: int) -> np.ndarray:
    """Valid mask: a return was measured and the surface is not black (noisy in the paper)."""
    return (range_m > 0) & np.isfinite(range_m) & (amplitude >= min_amplitude)


def region_of_interest(valid: np.ndarray, range_m: np.ndarray, cfg: PerceptionConfig) -> np.ndarray:
    """Keep pixels inside the image window and the range window."""
    out = np.zeros_like(valid)
    r0, r1, c0, c1 = cfg.roi_row_min, cfg.roi_row_max, cfg.roi_col_min, cfg.roi_col_max
    win = range_m[r0:r1, c0:c1]
    out[r0:r1, c0:c1] = valid[r0:r1, c0:c1] & (win >= cfg.min_range_m) & (win <= cfg.max_range_m)
    return out


def boundary_mask(
    depth: np.ndarray, valid: np.ndarray, jump: float, at_invalid: bool = True
) -> np.ndarray:
    """Valid pixels whose depth differs by more than jump from a 4-neighbour.

    With at_invalid, a valid pixel next to a removed pixel is boundary as well: these are
    the mixed, noisy pixels on an object's outline that the paper removes. The image border
    itself is not a jump.
    """
    d = depth.astype(np.float32, copy=False)
    b = np.zeros(valid.shape, dtype=bool)
    for dv, vv in (
        (np.abs(d[1:] - d[:-1]) > jump, valid[1:] & valid[:-1]),
        (np.abs(d[:, 1:] - d[:, :-1]) > jump, valid[:, 1:] & valid[:, :-1]),
    ):  # vertical then horizontal neighbour pairs, as whole arrays
        edge = (dv | ~vv) if at_invalid else (dv & vv)
        if dv.shape[0] < d.shape[0]:
            b[1:] |= edge
            b[:-1] |= edge
        else:
            b[:, 1:] |= edge
            b[:, :-1] |= edge
    return b & valid


def label_components(
    range_m: np.ndarray, valid: np.ndarray, cfg: PerceptionConfig
) -> tuple[np.ndarray, int, np.ndarray]:
    """Connected components of valid non-boundary pixels (4-connected).

    The jump test runs on a median-prefiltered range (in whole millimetres, where cv2's
    median is fast) so that per-pixel noise of about 1 cm does not read as a 2 cm jump; a
    median keeps real steps sharp. Returns (labels i32[H,W] with 0 = none and 1..n objects,
    n, removed mask: boundary pixels and pixels the prefilter emptied).
    Components smaller than min_component_px are dropped and the rest renumbered.
    """
    mm = (np.minimum(range_m, 65.0) * 1000.0).astype(np.uint16) * valid
    if cfg.label_prefilter >= 3:
        mm = cv2.medianBlur(mm, cfg.label_prefilter)
        lab_valid = valid & (mm > 0)
    else:
        lab_valid = valid
    bound = boundary_mask(mm, lab_valid, cfg.jump_m * 1000.0, cfg.boundary_at_invalid)
    inner = (lab_valid & ~bound).view(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(inner, connectivity=4, ltype=cv2.CV_32S)
    keep = stats[:, cv2.CC_STAT_AREA] >= cfg.min_component_px
    keep[0] = False
    remap = np.zeros(n, dtype=np.int32)
    remap[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
    return remap[lab], int(keep.sum()), bound | (valid & ~lab_valid)


def _window_index(
    shape: tuple[int, int], flat: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """(centre i64[N], window i64[N,k*k]) flat indices into the image padded by k // 2."""
    w = shape[1]
    p = k // 2
    wp = w + 2 * p
    rows, cols = np.divmod(flat, w)
    centre = (rows + p) * wp + (cols + p)
    dy, dx = np.mgrid[-p:p + 1, -p:p + 1]
    return centre, centre[:, None] + (dy * wp + dx).ravel()[None, :]


def filter_objects(
    range_m: np.ndarray, labels: np.ndarray, median_k: int, gauss_k: int, sigma_px: float
) -> tuple[np.ndarray, np.ndarray]:
    """k x k median then Gaussian on range, each using only pixels of the same object.

    Returns (flat pixel indices i64[N], filtered range f32[N]) for every labelled pixel.
    Windows are gathered as an [N, k*k] array, so an object's filter never mixes in the
    table, the background or a neighbouring object.
    """
    lab_flat = labels.ravel()
    flat = np.flatnonzero(lab_flat)
    out = range_m.ravel()[flat].astype(np.float32)
    if flat.size == 0:
        return flat, out
    own = lab_flat[flat][:, None]
    windows: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def window(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if k not in windows:  # once per window size (median and Gaussian usually share it)
            centre, win = _window_index(labels.shape, flat, k)
            same = np.pad(labels, k // 2).ravel().take(win) == own
            windows[k] = (centre, win, same)
        return windows[k]

    if median_k > 1:
        _, win, same = window(median_k)
        r_p = np.pad(range_m.astype(np.float32, copy=False), median_k // 2).ravel()
        vals = np.where(same, r_p.take(win), np.float32(np.inf))
        vals.sort(axis=1)
        mid = (same.sum(axis=1) - 1) // 2
        out = vals[np.arange(flat.size), mid]
    if gauss_k > 1:
        centre, win, same = window(gauss_k)
        p = gauss_k // 2
        h, w = labels.shape
        img = np.zeros((h + 2 * p) * (w + 2 * p), np.float32)
        img[centre] = out
        g1 = cv2.getGaussianKernel(gauss_k, sigma_px).ravel()
        g = np.outer(g1, g1).ravel().astype(np.float32)
        samef = same.astype(np.float32)
        out = ((img.take(win) * samef) @ g) / (samef @ g)
    return flat, out.astype(np.float32, copy=False)


def point_cloud(flat: np.ndarray, range_f: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """Camera-frame points f32[N,3] = range x unit ray of each pixel."""
    return rays[flat] * range_f[:, None]


def to_frame(points: np.ndarray, transform: np.ndarray | None) -> np.ndarray:
    """Apply a 4x4 rigid transform (camera -> robot); None keeps the camera frame."""
    if transform is None:
        return points
    rot = transform[:3, :3].astype(np.float32)
    t = transform[:3, 3].astype(np.float32)
    return points @ rot.T + t


def workspace_box(points: np.ndarray, cfg: PerceptionConfig) -> np.ndarray:
    """Mask of robot-frame points inside the volume over the table."""
    z0 = cfg.table_z_m
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    return (
        (x >= cfg.table_x_min_m) & (x <= cfg.table_x_max_m)
        & (y >= cfg.table_y_min_m) & (y <= cfg.table_y_max_m)
        & (z >= z0 + cfg.roi_min_height_m) & (z <= z0 + cfg.roi_max_height_m)
    )


def _by_component(points: np.ndarray, obj: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                  np.ndarray, np.ndarray]:
    """(component index per point, counts, start of each in the sorted points, sorted points)."""
    _, inv = np.unique(obj, return_inverse=True)
    order = np.argsort(inv, kind="stable")
    counts = np.bincount(inv)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return inv, counts, starts, points[order]


def attach_parts(points: np.ndarray, obj: np.ndarray, attach_m: float,
                 max_share: float) -> np.ndarray:
    """Give a small part to the much larger object next to it.

    A handle's visible piece can be further than the merge gap from the visible body (its
    attachments hidden behind the body); a component with at most max_share of the points
    of a component within attach_m is taken as a part of it, smallest parts first.
    """
    inv, counts, starts, ps = _by_component(points, obj)
    k = counts.size
    if k < 2:
        return inv
    trees: dict[int, cKDTree] = {}
    out = np.arange(k)
    for c in np.argsort(counts).tolist():  # per component, smallest first (a handful)
        hosts = np.flatnonzero(counts >= counts[c] / max_share)
        best, host = attach_m, -1
        for h in hosts.tolist():
            if h not in trees:
                trees[h] = cKDTree(ps[starts[h]:starts[h] + counts[h]])
            d, _ = trees[h].query(ps[starts[c]:starts[c] + counts[c]], k=1,
                                  distance_upper_bound=attach_m)
            if np.isfinite(d).any() and d.min() < best:
                best, host = float(d.min()), h
        if host >= 0:
            out[c] = host
    # follow chains (a part given to a part that was itself given away)
    for _ in range(k):
        nxt = out[out]
        if np.array_equal(nxt, out):
            break
        out = nxt
    return out[inv]


def merge_close(points: np.ndarray, obj: np.ndarray, gap_m: float) -> np.ndarray:
    """Merge image components that are closer than gap_m in 3-D; returns new object indices.

    The paper separates objects that are *spatially* separated by 2 cm. A mug's handle can
    be its own image component (its attachments hidden or cut by boundary removal) while
    touching the body in space; such parts join here. KD-tree per component pair whose
    boxes come within gap_m; components are few, points are never looped over.
    """
    if points.shape[0] == 0:
        return obj
    inv, counts, starts, ps = _by_component(points, obj)
    k = counts.size
    if k < 2:
        return inv
    lo = np.minimum.reduceat(ps, starts, axis=0)
    hi = np.maximum.reduceat(ps, starts, axis=0)
    near = np.all((lo[:, None, :] - gap_m <= hi[None, :, :])
                  & (lo[None, :, :] - gap_m <= hi[:, None, :]), axis=2)
    ii, jj = np.nonzero(np.triu(near, 1))
    if ii.size == 0:
        return inv
    trees: dict[int, cKDTree] = {}
    edges = []
    for i, j in zip(ii.tolist(), jj.tolist(), strict=True):  # per candidate pair of parts
        if i not in trees:
            trees[i] = cKDTree(ps[starts[i]:starts[i] + counts[i]])
        d, _ = trees[i].query(ps[starts[j]:starts[j] + counts[j]], k=1,
                              distance_upper_bound=gap_m)
        if np.isfinite(d).any():
            edges.append((i, j))
    if not edges:
        return inv
    e = np.array(edges)
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(k, k))
    _, comp = connected_components(graph, directed=False)
    return comp[inv]


def object_features(
    points: np.ndarray, obj: np.ndarray, flat: np.ndarray, voxel_m: float, min_points: int
) -> list[ObjectObs]:
    """Per-object points, voxel set and box features from a per-point object index.

    obj is an integer object index per point (any non-negative values); objects with fewer
    than min_points points are dropped. Order of the result: by object index.
    """
    if points.shape[0] == 0:
        return []
    counts_all = np.bincount(obj)
    good = counts_all >= min_points
    keep = good[obj]
    points, obj, flat = points[keep], obj[keep], flat[keep]
    if points.shape[0] == 0:
        return []
    order = np.argsort(obj, kind="stable")
    pts = points[order]
    ob = obj[order]
    fl = flat[order]
    ids, starts, counts = np.unique(ob, return_index=True, return_counts=True)
    pts64 = pts.astype(np.float64)
    mins = np.minimum.reduceat(pts64, starts, axis=0)
    maxs = np.maximum.reduceat(pts64, starts, axis=0)

    # voxels: one int64 key per (object, ix, iy, iz); unique keys sort by object first
    cells = np.floor(pts64 / voxel_m).astype(np.int64)
    base = cells.min(axis=0)
    cells -= base
    span = int(cells.max()) + 1 if cells.size else 1
    if span >= 1 << 16:
        raise ValueError(f"point cloud spans {span} voxels; too wide for voxel_m={voxel_m}")
    rank = np.searchsorted(ids, ob)
    keys = (((rank << 16) | cells[:, 0]) << 16 | cells[:, 1]) << 16 | cells[:, 2]
    ukeys = np.unique(keys)
    vrank = ukeys >> 48
    vcell = np.stack([(ukeys >> 32) & 0xFFFF, (ukeys >> 16) & 0xFFFF, ukeys & 0xFFFF], axis=1)
    vcent = ((vcell + base) + 0.5) * voxel_m
    vcount = np.bincount(vrank, minlength=ids.size)
    vstarts = np.concatenate([[0], np.cumsum(vcount)[:-1]])
    vsum = np.add.reduceat(vcent, vstarts, axis=0)
    centroids = vsum / vcount[:, None]
    vcent32 = vcent.astype(np.float32)

    out = []
    ends = starts + counts
    vends = vstarts + vcount
    for i in range(ids.size):  # per object, not per point
        lo, hi = mins[i], maxs[i]
        out.append(ObjectObs(
            points=pts[starts[i]:ends[i]],
            voxels=vcent32[vstarts[i]:vends[i]],
            center=(lo + hi) / 2.0,
            centroid=centroids[i],
            extent=hi - lo,
            min=lo,
            max=hi,
            n_points=int(counts[i]),
            n_voxels=int(vcount[i]),
            pixels=fl[starts[i]:ends[i]],
        ))
    return out


# --- the whole frame ---------------------------------------------------------------------------

def check_frame(range_m: np.ndarray, amplitude: np.ndarray, fx: float, fy: float) -> None:
    """Raise ValueError naming the field when a frame cannot be processed."""
    if range_m.ndim != 2 or range_m.dtype.kind != "f":
        raise ValueError(f"range: expected a 2-D float image, got {range_m.dtype}{range_m.shape}")
    if amplitude.shape != range_m.shape:
        raise ValueError(f"amplitude: shape {amplitude.shape} != range {range_m.shape}")
    if not (np.isfinite(fx) and np.isfinite(fy) and fx > 0 and fy > 0):
        raise ValueError(f"fx/fy: focal lengths must be positive, got {fx}, {fy}")


def process_frame(
    range_m: np.ndarray,
    amplitude: np.ndarray,
    intrinsics: tuple[float, float, float, float],
    cfg: PerceptionConfig,
    transform: np.ndarray | None = None,
    rays: RayCache | None = None,
) -> FrameResult:
    """Run every step on one frame; timings_ms holds each step's wall time."""
    fx, fy, cx, cy = intrinsics
    check_frame(range_m, amplitude, fx, fy)
    clock = time.perf_counter
    tm: dict[str, float] = {}
    t0 = clock()
    valid = remove_black(range_m, amplitude, cfg.min_amplitude)
    t1 = clock()
    tm["black"] = (t1 - t0) * 1e3
    valid = region_of_interest(valid, range_m, cfg)
    t2 = clock()
    tm["roi"] = (t2 - t1) * 1e3
    labels, _, _ = label_components(range_m, valid, cfg)
    t3 = clock()
    tm["label"] = (t3 - t2) * 1e3
    flat, rng = filter_objects(
        range_m, labels, cfg.median_ksize, cfg.gaussian_ksize, cfg.gaussian_sigma_px
    )
    t4 = clock()
    tm["filter"] = (t4 - t3) * 1e3
    ray_arr = (rays or RayCache()).get(fx, fy, cx, cy, range_m.shape)
    pts = point_cloud(flat, rng, ray_arr)
    t5 = clock()
    tm["cloud"] = (t5 - t4) * 1e3
    pts = to_frame(pts, transform)
    t6 = clock()
    tm["transform"] = (t6 - t5) * 1e3
    obj = labels.ravel()[flat]
    if transform is not None:
        inside = workspace_box(pts, cfg)
        pts, obj, flat = pts[inside], obj[inside], flat[inside]
    t7 = clock()
    tm["box"] = (t7 - t6) * 1e3
    if cfg.merge_gap_m > 0:
        obj = merge_close(pts, obj, cfg.merge_gap_m)
    if cfg.attach_m > 0 and obj.size:
        obj = attach_parts(pts, obj, cfg.attach_m, cfg.attach_share)
    t8 = clock()
    tm["merge"] = (t8 - t7) * 1e3
    objects = object_features(pts, obj, flat, cfg.voxel_m, cfg.min_object_points)
    kept = np.zeros(labels.size, np.int32)
    for i, o in enumerate(objects):  # per object
        kept[o.pixels] = i + 1
    t9 = clock()
    tm["features"] = (t9 - t8) * 1e3
    tm["total"] = (t9 - t0) * 1e3
    return FrameResult(
        objects=objects,
        frame="robot" if transform is not None else "camera",
        labels=kept.reshape(labels.shape),
        timings_ms=tm,
    )
