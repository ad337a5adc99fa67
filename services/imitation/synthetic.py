"""Synthetic effect samples and demonstration tracks for tests and benchmarks (no physics).

A toy world with the qualitative effects section 3.5 reports: a grasp carries the object to
the object centre + rho_f (never below its resting height), a release drops it to the table
under the hand (a rollable one rolls on a little), a push moves an object on the table by
part of the hand's travel, and a push far enough on a rollable object rolls it off the table
(out of view). The shape cues are the values measured on real perceived voxels
(services/models/features.py). Nothing here is used by the services at run time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from services.contracts.demo import rest_height
from services.contracts.scene import OBJECT_SPOT
from services.contracts.state import CUES, EXT, POS, VIS, D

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


def features(kind: str, xy: tuple[float, float] = OBJECT_SPOT, lift: float = 0.0,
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
            xy = (OBJECT_SPOT[0] + rng.uniform(-0.06, 0.06), rng.uniform(-0.08, 0.08))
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
          start: tuple[float, float, float] = (*OBJECT_SPOT, 0.058), out_of_view_end: bool = False,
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


# ---- the realistic tutor, as the robot's camera sees it ---------------------------------------

@dataclass(frozen=True)
class TutorModel:
    """How a human tutor moves (as services/sim/tutor.py's ``Style.natural``) and how the
    perceived centre of the held object wanders (perception's noise, rate and occlusions).

    The tutor: a 4-9 Hz tremor (3 sines per axis of amplitude tremor_m / 3), each move's
    duration x U(1 - pace_jitter, 1 + pace_jitter), an ordinary sub-goal pause (within
    pause_s) redrawn within nominal +- half that range, and 0..max_hesitations stops of
    hesitation_s inside moves of at least 0.6 s and 3 cm (the move becomes two minimum-jerk
    legs). The camera: frames at rate_hz with timing jitter, each dropped with drop_p,
    noise_m of white noise per axis on the centre, and occlusion episodes (the arm, the
    tutor's thumb) that move the perceived centre by about occlusion_m while they last.
    ``hand``: the tutor's hand hides part of the object all along (a steady offset of the
    centre) and its occlusions come more often.
    """

    tremor_m: float = 0.003
    pace_jitter: float = 0.3
    pause_s: tuple[float, float] | None = (0.5, 1.5)
    max_hesitations: int = 2
    hesitation_s: tuple[float, float] = (0.1, 0.28)
    rate_hz: float = 30.0
    frame_jitter_s: float = 0.004
    drop_p: float = 0.03
    noise_m: float = 0.003
    occlusion_per_s: float = 0.15
    occlusion_m: float = 0.01
    occlusion_s: tuple[float, float] = (0.2, 1.2)
    hand: bool = False

    def __post_init__(self) -> None:
        if not 0.0 <= self.drop_p < 0.5:
            raise ValueError(f"drop_p: must be in [0, 0.5), got {self.drop_p}")
        if not 0.0 < self.hesitation_s[0] <= self.hesitation_s[1]:
            raise ValueError(f"hesitation_s: must be 0 < lo <= hi, got {self.hesitation_s}")
        if self.rate_hz <= 0 or self.frame_jitter_s * self.rate_hz >= 0.5:
            raise ValueError("rate_hz / frame_jitter_s: frames must stay in order")


IDEAL = TutorModel(tremor_m=0.0, pace_jitter=0.0, pause_s=None, max_hesitations=0,
                   frame_jitter_s=0.0, drop_p=0.0, occlusion_per_s=0.0)
HESITATE_AT = (0.3, 0.7)  # where along a move the tutor hesitates (services/sim/tutor.py)
HESITATE_MIN_MOVE_S = 0.6
HESITATE_MIN_MOVE_M = 0.03


class Track(NamedTuple):
    """A perceived demonstration and its ground truth (the truth is for scoring only)."""

    t: np.ndarray  # f64[N] frame times, s
    position: np.ndarray  # f64[N, 3] perceived centre (the last seen one while unseen)
    visible: np.ndarray  # bool[N]
    pauses: list[tuple[float, float, str]]  # true (t0, t1, initial | subgoal | final)
    hesitations: list[tuple[float, float]]  # true brief stops inside moves (not pauses)
    waypoints: np.ndarray  # f64[n, 3] true centre at the end of each move


def _held(nominal: float, u: float, pause_s: tuple[float, float] | None) -> float:
    """A sub-goal pause as the tutor holds it (services/sim/tutor.pause_length's rule)."""
    if pause_s is None or nominal <= 0.0 or not pause_s[0] <= nominal <= pause_s[1]:
        return nominal
    half = (pause_s[1] - pause_s[0]) / 2.0
    a, b = max(pause_s[0], nominal - half), min(pause_s[1], nominal + half)
    return a + u * (b - a)


def _timeline(moves: np.ndarray, pauses: list[float], durations: np.ndarray, start: np.ndarray,
              initial: float, final: float, out_of_view_end: bool, model: TutorModel,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                 list[tuple[float, float, str]],
                                                 list[tuple[float, float]], float]:
    """The tutor's phases as arrays (t0 f64[k], p0 f64[k, 3], p1 f64[k, 3]; a still phase has
    p0 == p1), the true pauses, the hesitations and the end time. Each phase ends where the
    next begins."""
    n = len(moves)
    j = model.pace_jitter
    dur = durations * rng.uniform(1.0 - j, 1.0 + j, n)
    u = rng.uniform(size=n)
    n_hes = int(rng.integers(0, model.max_hesitations + 1))
    at = rng.uniform(*HESITATE_AT, n)
    hold = rng.uniform(*model.hesitation_s, n)
    able = [int(i) for i in rng.permutation(n)
            if not (out_of_view_end and i == n - 1) and dur[i] >= HESITATE_MIN_MOVE_S
            and np.linalg.norm(moves[i]) >= HESITATE_MIN_MOVE_M]
    hes = set(able[:n_hes])
    t0: list[float] = [0.0]
    ends: list[tuple[np.ndarray, np.ndarray]] = [(start, start)]
    truth = [(0.0, initial, "initial")]
    hesitations: list[tuple[float, float]] = []
    t, p = initial, start
    for i in range(n):
        q = p + moves[i]
        legs = [(0.0, 1.0)] if i not in hes else [(0.0, float(at[i])), (float(at[i]), 1.0)]
        for k, (a, b) in enumerate(legs):
            t0.append(t)
            ends.append((p + a * moves[i], p + b * moves[i]))
            t += (b - a) * dur[i]
            if k == 0 and len(legs) == 2:
                m = p + b * moves[i]
                t0.append(t)
                ends.append((m, m))
                hesitations.append((float(t), float(t + hold[i])))
                t += float(hold[i])
        last = i == n - 1
        h = final if last else _held(float(pauses[i]), float(u[i]), model.pause_s)
        t0.append(t)
        ends.append((q, q))
        if h > 0:
            truth.append((float(t), float(t + h), "final" if last else "subgoal"))
            t += h
        p = q
    p0 = np.array([e[0] for e in ends])
    p1 = np.array([e[1] for e in ends])
    return np.array(t0), p0, p1, truth, hesitations, t


def tutor_track(moves: list[tuple[float, float, float]] | np.ndarray, pauses: list[float], *,
                durations: list[float] | float = 1.5, initial: float = 2.0, final: float = 2.0,
                start: tuple[float, float, float] = (*OBJECT_SPOT, 0.058),
                out_of_view_end: bool = False, model: TutorModel = TutorModel(),
                seed: int = 0) -> Track:
    """A demonstration as the robot perceives it, from the realistic tutor ``model``.

    The hand moves along each move with a minimum-jerk profile (zero speed at both ends and
    at a hesitation), trembles, and holds still for the pauses; an ``out_of_view_end`` last
    move leaves the view partway, and the goal's pause happens unseen. Everything is drawn
    from ``seed``; nothing loops over frames.
    """
    rng = np.random.default_rng([int(seed), 0x7A7])
    mv = np.asarray(moves, dtype=np.float64).reshape(-1, 3)
    n = len(mv)
    dur = np.broadcast_to(np.asarray(durations, dtype=np.float64), (n,)).copy()
    start_p = np.asarray(start, dtype=np.float64)
    t0, p0, p1, truth, hesitations, t_end = _timeline(mv, pauses, dur, start_p, initial, final,
                                                      out_of_view_end, model, rng)
    dt = 1.0 / model.rate_hz
    t = np.arange(int(np.floor(t_end / dt)) + 1) * dt
    t[1:] += rng.uniform(-model.frame_jitter_s, model.frame_jitter_s, len(t) - 1)
    # the true (trembling) centre: each frame in its phase, minimum-jerk along it
    k = np.clip(np.searchsorted(t0, t, side="right") - 1, 0, len(t0) - 1)
    t1 = np.r_[t0[1:], t_end]
    s = np.clip((t - t0[k]) / np.maximum(t1[k] - t0[k], 1e-9), 0.0, 1.0)
    s = 10 * s**3 - 15 * s**4 + 6 * s**5
    base = p0[k] + s[:, None] * (p1[k] - p0[k])
    w = rng.uniform(4.0, 9.0, (3, 3)) * 2 * np.pi
    ph = rng.uniform(0.0, 2 * np.pi, (3, 3))
    tremor = model.tremor_m / 3.0 * np.sin(w[None] * t[:, None, None] + ph[None]).sum(axis=2)
    # what the camera makes of it
    vis = np.ones(len(t), bool)
    if out_of_view_end:
        legs = np.flatnonzero(np.linalg.norm(p1 - p0, axis=1) > 0)
        a, b = t0[legs[-1]], t1[legs[-1]]
        vis &= t < a + rng.uniform(0.4, 0.7) * (b - a)
    shift = np.zeros((len(t), 3))
    n_occ = int(rng.poisson(model.occlusion_per_s * (2.0 if model.hand else 1.0) * t[-1]))
    c = rng.uniform(0.0, t[-1], n_occ)
    d = rng.uniform(*model.occlusion_s, n_occ)
    v = rng.normal(size=(n_occ, 3))
    v *= (model.occlusion_m * rng.uniform(0.5, 1.5, n_occ) / np.linalg.norm(v, axis=1))[:, None]
    on = (t[:, None] >= c[None]) & (t[:, None] < (c + d)[None])  # [N, n_occ]
    shift += on.astype(np.float64) @ v
    if model.hand:  # the thumb over the top front edge: the centre sits lower and back
        shift += np.array([0.004, 0.003, -0.006])
    seen = base + tremor + shift + rng.normal(0.0, model.noise_m, (len(t), 3))
    keep = rng.uniform(size=len(t)) >= model.drop_p
    keep[[0, -1]] = True
    t, seen, vis = t[keep], seen[keep], vis[keep]
    last = np.maximum.accumulate(np.where(vis, np.arange(len(t)), 0))
    seen = seen[last]  # unseen frames repeat the last seen centre
    return Track(t, seen, vis, truth, hesitations, start_p + np.cumsum(mv, axis=0))


def demo_track(demo: dict, model: TutorModel = TutorModel(), seed: int = 0) -> Track:
    """tutor_track of a demo map (services.contracts.demo.load_demo / random_demo), from the
    demo's start on the table."""
    wps = demo["waypoints"]
    start = np.asarray(demo.get("start", (0.0, 0.0)), dtype=np.float64)
    obj = demo.get("object", {})
    z = rest_height(obj) if obj.get("shape") in ("sphere", "cylinder", "box") else None
    p0 = (OBJECT_SPOT[0] + start[0], OBJECT_SPOT[1] + start[1], 0.058 if z is None else z)
    return tutor_track([w["move"] for w in wps], [w["pause"] for w in wps],
                       durations=[w["duration"] for w in wps], initial=demo["initial_pause"],
                       final=demo["final_pause"] + wps[-1]["pause"], start=p0,
                       out_of_view_end=bool(wps[-1].get("out_of_view")), model=model,
                       seed=seed)
