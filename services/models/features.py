"""How a perceived object becomes a state row (paper section 3.1).

A feature vector f (services/contracts/state.FEATURES) is what perception gives of one
object: visibility, the bounding-box centre and extent, and a shape cue from the one oblique
range view (see ``shape_cues``). Rolling is what a round resting surface does; a round body
shows round flanks to the camera, whose normals point 20-70 deg up, while a box or an
upright cylinder shows only horizontal and vertical faces. Measured on real perceived voxels
(the sim's camera at (0.60, -0.95, 0.80) through the perception pipeline, 6 poses per kind,
yaw 0-150 deg): slant 0.78-0.97 for a 4 cm ball, 0.59-0.94 for a lying cylinder, 0.17-0.24
for an upright one, 0.21-0.33 for a box. The exception: a lying cylinder whose axis points
at the camera (within about 20 deg) shows its flat end disk and a curved top seen edge-on
that the range filter flattens into one voxel layer: 0.21-0.31, i.e. it looks like a box,
and its rollability is not predictable from this view. (The direction of the slanted normals
was tried as a roll-direction cue and dropped: from one view it mostly points at the camera,
for a ball as much as for a lying cylinder, and a few dozen samples cannot use a noisy
input.)
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from services.common.errors import BadRequest
from services.contracts.state import CUE_NAMES, CUES, EXT, HELD, POS, VIS, D

NORMAL_K = 20  # neighbours per normal: about a 2.5 cm patch of 1 cm voxels (12 saw staircases)
MIN_VOXELS = 8


def shape_cues(voxels: np.ndarray, k: int = NORMAL_K) -> np.ndarray:
    """(slant,) of the perceived surface; 0 when too few voxels.

    Normals by PCA over each voxel's k nearest neighbours (KD-tree, batched eigh). slant =
    mean of sin^2(2 elevation): 0 where the surface is horizontal or vertical (faces of a
    box, an upright cylinder's top and side), 1 at 45 deg (a ball's or a lying cylinder's
    round flank).
    """
    v = np.asarray(voxels, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(CUE_NAMES))
    if len(v) < MIN_VOXELS:
        return out
    _, idx = cKDTree(v).query(v, k=min(k, len(v)))
    nb = v[idx]
    nb -= nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vec = np.linalg.eigh(cov)
    nz2 = np.clip(vec[:, 2, 0] ** 2, 0.0, 1.0)  # smallest eigenvalue's vector: the normal
    out[0] = float(np.mean(4.0 * nz2 * (1.0 - nz2)))
    return out


def _vec(obj: dict, name: str) -> np.ndarray:
    try:
        v = np.asarray(obj[name], dtype=np.float64).reshape(3)
    except KeyError as exc:
        raise BadRequest("missing", name) from exc
    except (TypeError, ValueError) as exc:
        raise BadRequest(f"expected 3 numbers: {exc}", name) from exc
    if not np.isfinite(v).all():
        raise BadRequest("must be finite", name)
    return v


def object_features(obj: dict) -> np.ndarray:
    """f64[D] from a perception/snapshot object (center, extent, voxels, visible, held).

    An object perception reports as not visible (occluded, its last values kept) has
    visible 0 and keeps the reported geometry. ``held`` is not perception's: the caller
    sets it from the robot's finger sensors (0 when absent).
    """
    if not isinstance(obj, dict):
        raise BadRequest(f"expected a map, got {type(obj).__name__}", "object")
    f = np.zeros(D)
    f[VIS] = 1.0 if bool(obj.get("visible", True)) else 0.0
    f[HELD] = 1.0 if bool(obj.get("held", False)) else 0.0
    f[POS] = _vec(obj, "center")
    f[EXT] = _vec(obj, "extent")
    vox = obj.get("voxels")
    if vox is not None:
        vox = np.asarray(vox, dtype=np.float64)
        if vox.ndim != 2 or vox.shape[1] != 3:
            raise BadRequest(f"expected [N,3], got {vox.shape}", "voxels")
        f[CUES] = shape_cues(vox)
    return f
