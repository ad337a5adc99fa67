"""Stable object ids across frames: Hungarian matching on centre distance.

An object keeps its id while it is matched within max_dist of its last seen centre; an
unmatched detection gets a fresh id; a track that goes unseen for more than max_missing
frames is dropped (until then it is reported with visible=False, e.g. while the hand
occludes it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment


@dataclass
class Track:
    id: int
    center: np.ndarray  # last seen centre
    missing: int = 0  # consecutive frames without a match
    det: int = -1  # index into this frame's detections, -1 when not seen


class Tracker:
    """Assigns ids to per-frame detections (their centres)."""

    def __init__(self, max_dist: float, max_missing: int) -> None:
        if not max_dist > 0:
            raise ValueError("max_dist must be > 0")
        if max_missing < 0:
            raise ValueError("max_missing must be >= 0")
        self.max_dist = float(max_dist)
        self.max_missing = int(max_missing)
        self.tracks: list[Track] = []
        self._next_id = 1

    def reset(self) -> None:
        """Forget every track (ids keep increasing so an old id never comes back)."""
        self.tracks = []

    def update(self, centers: np.ndarray) -> list[Track]:
        """Match this frame's centres f64[N,3]; return every live track.

        Each returned track has det = the detection index it matched (or -1: not visible).
        """
        centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
        n_det = centers.shape[0]
        det_of = np.full(len(self.tracks), -1)
        matched = np.zeros(n_det, dtype=bool)
        if self.tracks and n_det:
            prev = np.stack([t.center for t in self.tracks])
            cost = np.linalg.norm(prev[:, None, :] - centers[None, :, :], axis=2)
            big = self.max_dist * 1e3 + 1.0
            rows, cols = linear_sum_assignment(np.where(cost <= self.max_dist, cost, big))
            ok = cost[rows, cols] <= self.max_dist
            det_of[rows[ok]] = cols[ok]
            matched[cols[ok]] = True
        live: list[Track] = []
        for t, d in zip(self.tracks, det_of, strict=True):  # per track
            if d >= 0:
                t.center, t.missing, t.det = centers[d].copy(), 0, int(d)
            else:
                t.missing += 1
                t.det = -1
            if t.missing <= self.max_missing:
                live.append(t)
        for d in np.flatnonzero(~matched):  # per new object
            live.append(Track(self._next_id, centers[d].copy(), 0, int(d)))
            self._next_id += 1
        self.tracks = live
        return live
