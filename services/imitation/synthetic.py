"""Synthetic effect samples and demonstration tracks for tests and benchmarks (no physics).

A toy world with the qualitative effects section 3.5 reports: a grasp carries the object to
the object centre + rho_f (never below its resting height), a release drops it to the table
under the hand (a rollable one rolls on a little), a push moves an object on the table by
part of the hand's travel, and a push far enough on a rollable object rolls it off the table
(out of view). The shape cues are the values measured on real perceived voxels
(services/common/effects.py). Nothing here is used by the services at run time.
"""

from __future__ import annotations

import numpy as np

from services.common.effects import CUES, EXT, POS, VIS, D

# perceived (extent, resting centre height, slant) per kind, measured from one view
KINDS: dict[str, tuple[tuple[float, float, float], float, float]] = {
    "sphere": ((0.055, 0.04, 0.046), 0.058, 0.87),
    "cylinder": ((0.057, 0.048, 0.126), 0.077, 0.22),
    "box": ((0.07, 0.06, 0.095), 0.06, 0.27),
    "lying": ((0.12, 0.07, 0.05), 0.05, 0.75),
}
ROLLABLE_SLANT = 0.5
PUSH_GAIN = 0.7
ROLL_OFF_M = 0.07  # a push whose hand travels further than this rolls a rollable object off


def features(kind: str, xy: tuple[float, float] = (0.6, 0.0), lift: float = 0.0,
             rng: np.random.Generator | None = None) -> np.ndarray:
    ext, z, slant = KINDS[kind]
    f = np.zeros(D)
    f[VIS] = 1.0
    f[POS] = (xy[0], xy[1], z + lift)
    f[EXT] = ext
    f[CUES.start] = slant
    if rng is not None:
        f[POS] += rng.normal(0, 0.003, 3)
        f[EXT] += rng.normal(0, 0.003, 3)
        f[CUES.start] += rng.normal(0, 0.04)
    return f


def rest_z(f: np.ndarray) -> float:
    """Resting centre height of the kind whose extent is closest (the toy world's table)."""
    kind = min(KINDS, key=lambda k: np.abs(np.array(KINDS[k][0]) - f[EXT]).sum())
    return KINDS[kind][1]


def effect(f0: np.ndarray, behavior: str, rho: np.ndarray,
           rng: np.random.Generator | None = None, noise_m: float = 0.005) -> np.ndarray:
    """The toy world's f1 for one (f0, behaviour, rho_f)."""
    f1 = f0.copy()
    rz = rest_z(f0)
    rollable = f0[CUES.start] >= ROLLABLE_SLANT
    held = f0[POS.start + 2] > rz + 0.03
    rho = np.asarray(rho, dtype=float)
    if behavior == "grasp":
        f1[POS] = f0[POS] + rho
        f1[POS.start + 2] = max(f1[POS.start + 2], rz)
    elif behavior == "release":
        f1[POS.start:POS.start + 2] = f0[POS.start:POS.start + 2] + rho[:2]
        f1[POS.start + 2] = rz
        if rollable:
            f1[POS.start + 1] -= 0.02  # rolls on a little (to the robot's right)
    elif behavior == "push":
        if held:  # the hand opens first: it drops
            f1[POS.start + 2] = rz
        else:
            f1[POS.start:POS.start + 2] = f0[POS.start:POS.start + 2] + PUSH_GAIN * rho[:2]
            if rollable and np.linalg.norm(rho[:2]) > ROLL_OFF_M:
                f1[VIS] = 0.0
    else:
        raise ValueError(behavior)
    if rng is not None:
        f1[POS] += rng.normal(0, noise_m, 3)
        f1[EXT] += rng.normal(0, 0.003, 3)
        f1[CUES.start] += rng.normal(0, 0.04)
    return f1


def samples(n_per_behavior: int, seed: int = 0, noise_m: float = 0.005
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(f0, behavior, rho_f, f1) as an exploration stage would collect them."""
    rng = np.random.default_rng(seed)
    f0s, bs, rhos, f1s = [], [], [], []
    kinds = list(KINDS)
    for b in ("grasp", "release", "push"):
        for i in range(n_per_behavior):
            kind = kinds[i % len(kinds)]
            xy = (0.6 + rng.uniform(-0.06, 0.06), rng.uniform(-0.08, 0.08))
            lifted = b == "release" or (b == "grasp" and i % 2 == 1)
            f0 = features(kind, xy, rng.uniform(0.1, 0.3) if lifted else 0.0, rng)
            if b == "push":
                rho = np.r_[rng.uniform(-0.12, 0.12, 2), rng.uniform(0.0, 0.05)]
            elif b == "release":
                rho = np.r_[rng.uniform(-0.06, 0.06, 2), rng.uniform(-0.02, 0.06)]
            else:
                rho = np.r_[rng.uniform(-0.25, 0.25, 2), rng.uniform(0.0, 0.3)]
            f0s.append(f0)
            bs.append(b)
            rhos.append(rho)
            f1s.append(effect(f0, b, rho, rng, noise_m))
    return np.array(f0s), np.array(bs, dtype=object), np.array(rhos), np.array(f1s)


# ---- demonstration tracks ----------------------------------------------------------------------

def min_jerk(p0: np.ndarray, p1: np.ndarray, n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    s = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    return p0 + (p1 - p0) * s[:, None]


def track(moves: list[tuple[float, float, float]], pauses: list[float], *, rate_hz: float = 30.0,
          initial: float = 2.0, final: float = 2.0, seg_s: float | list[float] = 1.5,
          noise_m: float = 0.01,
          start: tuple[float, float, float] = (0.6, 0.0, 0.058), out_of_view_end: bool = False,
          seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[float, float,
                                                                                   str]]]:
    """(t, position, visible, true pauses [(t0, t1, kind)]) of a tutor's demonstration.

    Each move is one minimum-jerk segment (the hand stops at every waypoint); pauses[i] > 0
    holds still after move i. out_of_view_end: the last move carries it out of view and
    the final pause happens there (unseen).
    """
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    pos = [np.tile(start, (int(round(initial / dt)), 1))]
    truth = [(0.0, initial, "initial")]
    t = initial
    cur = np.asarray(start, dtype=float)
    vis = [np.ones(len(pos[0]), bool)]
    for i, mv in enumerate(moves):
        nxt = cur + np.asarray(mv, dtype=float)
        n = int(round((seg_s[i] if isinstance(seg_s, list) else seg_s) / dt))
        seg = min_jerk(cur, nxt, n + 1)[1:]
        pos.append(seg)
        last = i == len(moves) - 1
        v = np.ones(n, bool)
        if last and out_of_view_end:
            v[n // 2:] = False
        vis.append(v)
        t += n * dt
        cur = nxt
        hold = final if last else pauses[i]
        if hold > 0:
            k = int(round(hold / dt))
            pos.append(np.tile(cur, (k, 1)))
            vis.append(np.full(k, not (last and out_of_view_end)))
            truth.append((t, t + k * dt, "final" if last else "subgoal"))
            t += k * dt
    p = np.concatenate(pos)
    visible = np.concatenate(vis)
    p = p + rng.normal(0.0, noise_m, p.shape)
    times = np.arange(len(p)) * dt
    return times, p, visible, truth
