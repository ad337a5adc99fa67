"""Pause detection in a demonstrated object track (paper 3.4: motionese marks sub-goals).

The track's velocity is the slope of a local linear fit over a sliding time window (sums
by cumulative sums, so uneven frame times and dropped frames are fine and nothing loops over
frames); a pause is a stretch of at least ``pause_min_s`` where that speed stays below
``exit_speed_mps`` and somewhere drops below ``pause_speed_mps`` (hysteresis), with still
stretches at most ``merge_gap_s`` apart and within ``merge_m`` of each other merged (an
occlusion that shifts the perceived centre for a moment does not split a pause). The
defaults (0.6 s fit, 0.03 / 0.045 m/s, 0.5 s, merge 0.4 s and 2 cm) were chosen on
synthetic tracks of the realistic tutor (services/imitation/synthetic.py tutor_track:
3 mm tremor, pace x0.7-1.3, pauses 0.5-1.5 s, hesitations 0.1-0.28 s, 3 mm camera noise at
30 Hz, 3 % dropped frames, occlusions of ~1 cm, with and without the tutor's hand), fig8 and
random demos, development seeds 0-59; on held-out seeds 100-299 pause F1 0.997 (95 %
interval 0.996-0.999; with the hand 0.997, 0.994-0.998), no hesitation of 770 taken for a
pause, 6 false sub-goals over 400 continuous demos. The shortest pause (0.5 s) lasts
longer than the longest hesitation (0.28 s) but the fit erodes it: pause_min_s 0.45 s
finds a few more short pauses (F1 0.999) and takes 3 hesitations; 0.6 s (the rule before,
over 0.8 s at 0.04 m/s) misses them (F1 0.970). A limit: on much slower moves than the
tutor's (8-25 cm in 1.2-2 s) an instant stop at a waypoint can last as long as a short
pause (17 false sub-goals over 25 continuous tracks, against 3 with the rule before). The
first pause is the initial state, the last the goal, the ones between sub-goals. A track
that ends out of view (for at least ``pause_min_s``) has a hidden goal. With no sub-goal
pause the paper picks an intermediate state at random; here the candidates are returned
too, so a planner can pick the one the robot can best reach.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.common.errors import BadRequest


@dataclass(frozen=True)
class PauseParams:
    pause_speed_mps: float = 0.03
    pause_min_s: float = 0.5
    smooth_s: float = 0.6
    n_candidates: int = 5
    seed: int = 0
    exit_speed_mps: float = 0.045  # hysteresis: a pause ends when the speed rises above this
    merge_gap_s: float = 0.4  # two still stretches this close in time, and
    merge_m: float = 0.02  # this close in place, are one pause split by a jolt


def check_track(t: np.ndarray, position: np.ndarray, visible: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Validated (t f64[N] increasing, position f64[N,3], visible bool[N])."""
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    p = np.asarray(position, dtype=np.float64)
    v = np.asarray(visible).astype(bool).reshape(-1)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) != len(t):
        raise BadRequest(f"expected [{len(t)}, 3], got {p.shape}", "position")
    if len(v) != len(t):
        raise BadRequest(f"expected {len(t)} flags, got {len(v)}", "visible")
    if len(t) < 2:
        raise BadRequest("need at least 2 frames", "t")
    if not (np.isfinite(t).all() and np.isfinite(p).all()):
        raise BadRequest("contains NaN or infinity", "t" if not np.isfinite(t).all()
                         else "position")
    if np.any(np.diff(t) <= 0):
        raise BadRequest("times must increase", "t")
    return t, p, v


def smoothed(t: np.ndarray, p: np.ndarray, visible: np.ndarray, window_s: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """(velocity f64[N,3], fitted position f64[N,3]) by a local linear fit over visible frames.

    Frames with fewer than 3 visible frames in their window get NaN.
    """
    tt = t - t[0]
    w = visible.astype(np.float64)
    half = window_s / 2.0
    lo = np.searchsorted(tt, tt - half, side="left")
    hi = np.searchsorted(tt, tt + half, side="right")

    def csum(x: np.ndarray) -> np.ndarray:
        c = np.cumsum(x, axis=0)
        return np.concatenate([np.zeros((1,) + x.shape[1:]), c])

    def win(c: np.ndarray) -> np.ndarray:
        return c[hi] - c[lo]

    tc = tt - tt[:, None].mean()  # conditioning only
    n = win(csum(w))
    st = win(csum(w * tc))
    stt = win(csum(w * tc * tc))
    wp = p * w[:, None]
    sp = win(csum(wp))
    stp = win(csum(wp * tc[:, None]))
    den = n * stt - st * st
    ok = (n >= 3) & (den > 1e-12)
    den_safe = np.where(ok, den, 1.0)
    slope = (n[:, None] * stp - st[:, None] * sp) / den_safe[:, None]
    n_safe = np.where(ok, n, 1.0)
    fit = (sp - slope * st[:, None]) / n_safe[:, None] + slope * tc[:, None]
    slope[~ok] = np.nan
    fit[~ok] = np.nan
    return slope, fit


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(i0, i1)] inclusive index runs where mask is true."""
    m = np.r_[False, mask, False].astype(np.int8)
    d = np.diff(m)
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return list(zip(starts.tolist(), ends.tolist(), strict=True))


def find_pauses(t: np.ndarray, p: np.ndarray, visible: np.ndarray, params: PauseParams
                ) -> list[tuple[int, int]]:
    """Index runs (inclusive) of visible frames held still for at least ``pause_min_s``.

    Still: the speed stays below ``exit_speed_mps`` and somewhere drops below
    ``pause_speed_mps`` (hysteresis: tremor and noise near one threshold do not cut a pause
    in two); still stretches at most ``merge_gap_s`` apart whose fitted positions are within
    ``merge_m`` are one pause broken by a jolt (an occlusion moving the perceived centre).
    """
    vel, fit = smoothed(t, p, visible, params.smooth_s)
    speed = np.linalg.norm(vel, axis=1)
    ok = visible & np.isfinite(speed)
    low = ok & (speed < params.pause_speed_mps)
    calm = ok & (speed < max(params.exit_speed_mps, params.pause_speed_mps))
    cs = np.r_[0, np.cumsum(low)]
    runs = [(a, b) for a, b in _runs(calm) if cs[b + 1] > cs[a]]
    merged: list[tuple[int, int]] = []
    for a, b in runs:
        if merged:
            a0, b0 = merged[-1]
            if (t[a] - t[b0] <= params.merge_gap_s
                    and np.linalg.norm(fit[b0] - fit[a]) <= params.merge_m):
                merged[-1] = (a0, b)
                continue
        merged.append((a, b))
    return [(a, b) for a, b in merged if t[b] - t[a] >= params.pause_min_s]


def segment(t: np.ndarray, position: np.ndarray, visible: np.ndarray,
            params: PauseParams | None = None) -> dict:
    """{pauses, initial, subgoals, fallback, candidates} of one object's track.

    pauses: [{t0, t1, kind}] (kind initial | subgoal | final; an unseen final pause has
    visible false); subgoals: [{t, position, visible}] in order, the last one the goal;
    candidates: intermediate states (only when no sub-goal pause was found).
    """
    params = params or PauseParams()
    t, p, v = check_track(t, position, visible)
    _, fit = smoothed(t, p, v, params.smooth_s)
    runs = find_pauses(t, p, v, params)
    # an out-of-view stretch at the end: the goal is to make the object disappear
    trailing = 0
    if not v[-1]:
        seen = np.flatnonzero(v)
        first_hidden = int(seen[-1]) + 1 if len(seen) else 0
        if t[-1] - t[first_hidden] >= params.pause_min_s or not len(seen):
            trailing = len(t) - first_hidden

    def state(a: int, b: int) -> dict:
        sel = np.arange(a, b + 1)
        sel = sel[v[sel]]
        pos = np.median(p[sel], axis=0) if len(sel) else p[a]
        return {"t": float((t[a] + t[b]) / 2), "position": pos, "visible": True}

    def last_seen(before: int) -> np.ndarray:
        seen = np.flatnonzero(v[:before])
        if not len(seen):
            return p[0]
        f = fit[seen[-1]]
        return f if np.isfinite(f).all() else p[seen[-1]]

    pauses: list[dict] = []
    kinds: list[str] = []
    if runs:
        kinds = ["subgoal"] * len(runs)
        kinds[0] = "initial"
        if not trailing and len(runs) > 1:
            kinds[-1] = "final"
        pauses = [{"t0": float(t[a]), "t1": float(t[b]), "kind": k, "visible": True}
                  for (a, b), k in zip(runs, kinds, strict=True)]
    initial = state(*runs[0]) if runs else {"t": float(t[0]), "position": p[0],
                                           "visible": bool(v[0])}
    sub = [state(a, b) for (a, b), k in zip(runs, kinds, strict=True) if k == "subgoal"]
    if trailing:
        i0 = len(t) - trailing
        pauses.append({"t0": float(t[i0]), "t1": float(t[-1]), "kind": "final",
                       "visible": False})
        goal = {"t": float((t[i0] + t[-1]) / 2), "position": last_seen(i0), "visible": False}
    elif len(runs) > 1:
        goal = state(*runs[-1])
    else:
        goal = {"t": float(t[-1]), "position": last_seen(len(t)), "visible": bool(v[-1])}
    fallback = None
    candidates: list[dict] = []
    if not sub:
        # the paper: "a random intermediate state will be picked up as the sub-goal"
        t_a = t[runs[0][1]] if runs else t[0]
        t_b = goal["t"] if not trailing else t[len(t) - trailing]
        if len(runs) > 1 and not trailing:
            t_b = t[runs[-1][0]]
        times = np.linspace(t_a, t_b, params.n_candidates + 2)[1:-1]
        idx = np.clip(np.searchsorted(t, times), 0, len(t) - 1)
        for i in idx.tolist():
            ok = bool(v[i]) and np.isfinite(fit[i]).all()
            candidates.append({"t": float(t[i]), "position": fit[i] if ok else p[i],
                               "visible": bool(v[i])})
        if candidates:
            pick = int(np.random.default_rng(params.seed).integers(len(candidates)))
            sub = [candidates[pick]]
            fallback = (f"no sub-goal pause found: intermediate state {pick} of"
                        f" {len(candidates)} (t = {candidates[pick]['t']:.2f} s) picked at"
                        " random, as the paper does; a planner given the candidates picks"
                        " the one the robot can best reach")
    return {"pauses": pauses, "initial": initial, "subgoals": sub + [goal],
            "fallback": fallback, "candidates": candidates}


def match_pauses(detected: list[tuple[float, float]], truth: list[tuple[float, float]]
                 ) -> dict:
    """Precision, recall and F1 of detected pause intervals against true ones.

    A detected pause matches an unmatched true pause it overlaps (one to one, largest
    overlap first).
    """
    det = np.asarray(detected, dtype=np.float64).reshape(-1, 2)
    tru = np.asarray(truth, dtype=np.float64).reshape(-1, 2)
    ov = (np.minimum(det[:, None, 1], tru[None, :, 1])
          - np.maximum(det[:, None, 0], tru[None, :, 0]))
    tp = 0
    if ov.size:
        ov = np.where(ov > 0, ov, -np.inf)
        for _ in range(min(ov.shape)):  # at most a handful of pauses
            i, j = np.unravel_index(int(np.argmax(ov)), ov.shape)
            if not np.isfinite(ov[i, j]):
                break
            tp += 1
            ov[i, :] = -np.inf
            ov[:, j] = -np.inf
    prec = tp / len(det) if len(det) else 1.0
    rec = tp / len(tru) if len(tru) else 1.0
    f1 = 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0
    return {"tp": tp, "n_detected": int(len(det)), "n_true": int(len(tru)),
            "precision": prec, "recall": rec, "f1": f1}
