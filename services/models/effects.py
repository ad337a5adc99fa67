"""The learned effect predictor (paper section 3.2, Eq. 4-5).

``EffectModel`` maps (f0, behaviour, rho_f) to the change delta f (Eq. 4). Per behaviour it
is a kernel ridge regression on normalised inputs [f0 without visibility, rho_f, |rho_f xy|,
|rho_f|] (the last two: how far the hand travels, which decides a roll-off) whose kernel
is an explicit basis (bias, linear terms, and every rho_f x feature interaction, so a grasp's
"object follows the hand" extrapolates linearly in rho_f) plus an RBF term for the
non-linear rest (a push that rolls a ball off the table). Its hyper-parameters (RBF length,
ridge, basis weight) are picked by the closed-form leave-one-out error, which is what makes a
few dozen samples per behaviour enough without a held-out split. Visibility after the
behaviour is a second kernel ridge on the 0/1 outcome (a least-squares classifier, 0.5
threshold) with its own leave-one-out choice. Predictions are vectorised: one call scores K
candidate rho_f.

Whether the hand holds the object afterwards (the robot's finger sensors, recorded with each
sample) splits an effect in two: with this hand a grasp either carries the object to
c + rho_f or leaves it where it was, and one regression over both predicts their mean (on
the stack it asked for a 29 cm lift to get 22 cm). A behaviour whose samples show both
outcomes (f1's ``held``) gets a hold classifier (kernel ridge on 0/1, like visibility) and one
effect regression per outcome; the prediction is the regression of the likelier outcome,
and the planner is told how sure that is.

Shared by affordance (which fits it) and imitation (which predicts with it locally); the
state rows it reads are services/contracts/state.py's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.common.errors import BadRequest
from services.contracts.state import BEHAVIORS, FEATURES, HELD, POS, VIS, D

# input floors for normalisation: a feature that hardly varied in training must not turn a
# small difference at prediction time into a huge normalised one
_IN_FLOOR = np.array([0.02, 0.02, 0.02, 0.01, 0.01, 0.01, 0.05, 0.5,
                      0.02, 0.02, 0.02, 0.02, 0.02])
_LENGTHS = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0)
_RIDGES = (1e-3, 1e-2, 1e-1, 1.0)
_BASIS_W = (0.0, 0.1, 1.0)


#: samples each outcome (held afterwards or not) needs for its own regression and a hold
#: classifier; an outcome seen less often is a constant effect at its frequency
SPLIT_MIN = 3
N_RHO_IN = 5  # rho_f (3), its horizontal length, its length: how far the hand travels


def _inputs(f0: np.ndarray, rho: np.ndarray) -> np.ndarray:
    return np.concatenate([f0[:, 1:], rho, np.linalg.norm(rho[:, :2], axis=1)[:, None],
                           np.linalg.norm(rho, axis=1)[:, None]], axis=1)


BASES = ("full", "linear")


def _basis(u: np.ndarray, kind: str = "full") -> np.ndarray:
    """[1, u, rho_n x f_n]: bias, linear and every parameter-by-feature interaction; or
    only [1, u] ("linear": what a handful of samples can pin down, e.g. a release's drop to
    the table, linear in the start height)."""
    if kind == "linear":
        return np.concatenate([np.ones((len(u), 1)), u], axis=1)
    f, r = u[:, :-N_RHO_IN], u[:, -N_RHO_IN:]
    inter = (r[:, :, None] * f[:, None, :]).reshape(len(u), -1)
    return np.concatenate([np.ones((len(u), 1)), u, inter], axis=1)


def _sqdist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
    return np.maximum(d, 0.0)


@dataclass
class _KRR:
    """Kernel ridge with kernel w * basis.basis' + exp(-d^2 / 2 l^2) on normalised inputs."""

    u: np.ndarray  # training inputs, normalised [N, P]
    alpha: np.ndarray  # [N, T]
    y_mean: np.ndarray  # [T]
    length: float
    ridge: float
    basis_w: float
    loo: float
    hand_frame: bool = False  # targets were delta - rho_f: where the object ends up relative
    # to the hand's final point, not to where it started (see fit_effect)
    basis: str = "full"  # which explicit basis (BASES)

    def __post_init__(self) -> None:
        # training-side terms of the kernel, computed once (predict runs in the planner's loop)
        self._u_sq = (self.u * self.u).sum(1)
        self._u_basis_t = (_basis(self.u, self.basis).T.copy() if self.basis_w > 0
                           else None)

    def kernel(self, a: np.ndarray) -> np.ndarray:
        d2 = np.maximum((a * a).sum(1)[:, None] + self._u_sq[None, :] - 2.0 * a @ self.u.T,
                        0.0)
        k = np.exp(d2 * (-0.5 / self.length ** 2))
        if self._u_basis_t is not None:
            k += self.basis_w * (_basis(a, self.basis) @ self._u_basis_t)
        return k

    def predict(self, a: np.ndarray, rho: np.ndarray | None = None) -> np.ndarray:
        y = self.y_mean + self.kernel(a) @ self.alpha
        if self.hand_frame:
            if rho is None:
                raise ValueError("a hand-frame effect needs rho_f")
            y[:, :3] += rho
        return y

    @classmethod
    def fit_effect(cls, u: np.ndarray, delta: np.ndarray, rho: np.ndarray) -> _KRR:
        """The effect regression in whichever frame leave-one-out prefers.

        An object can stay where it was (delta small: a push that missed, a failed grasp)
        or go where the hand went (a held object, a release: delta - rho_f small). Both
        are tried and the lower leave-one-out error is kept: with a handful of samples,
        "it follows the hand" learnt as a constant beats relearning the identity in rho_f.
        """
        obj = cls.fit(u, delta, "position")
        rel = delta.copy()
        rel[:, :3] -= rho
        hand = cls.fit(u, rel, "position")
        if hand.loo < obj.loo:
            hand.hand_frame = True
            return hand
        return obj

    @classmethod
    def fit(cls, u: np.ndarray, y: np.ndarray, score: str) -> _KRR:
        """Pick (length, ridge, basis weight) by closed-form leave-one-out, then solve."""
        y_mean = y.mean(axis=0)
        yc = y - y_mean
        d2 = _sqdist(u, u)
        grams = {kind: _basis(u, kind) @ _basis(u, kind).T for kind in BASES}
        n = len(u)
        best: tuple[float, float, float, float, str, np.ndarray] | None = None
        for length in _LENGTHS:
            rbf = np.exp(-d2 / (2.0 * length ** 2))
            for kind, bw in [("full", 0.0)] + [(k, w) for k in BASES for w in _BASIS_W if w]:
                k = rbf + bw * grams[kind]
                for lam in _RIDGES:
                    try:
                        h = np.linalg.inv(k + lam * np.eye(n))
                    except np.linalg.LinAlgError:
                        continue
                    alpha = h @ yc
                    res = alpha / np.diag(h)[:, None]  # y_i - prediction without sample i
                    if score == "position":
                        s = float(np.mean(np.sum(res[:, :3] ** 2, axis=1)))
                    else:  # visibility: misclassifications, then Brier score
                        pred = y[:, 0] - res[:, 0]
                        s = float(np.mean((pred >= 0.5) != (y[:, 0] >= 0.5))
                                  + 0.1 * np.mean(res[:, 0] ** 2))
                    if best is None or s < best[0] - 1e-12:
                        best = (s, length, lam, bw, kind, alpha)
        if best is None:
            raise ValueError("no hyper-parameter gave a solvable system")
        s, length, lam, bw, kind, alpha = best
        return cls(u, alpha, y_mean, length, lam, bw, s, basis=kind)

    def to_dict(self) -> dict:
        return {"u": self.u, "alpha": self.alpha, "y_mean": self.y_mean,
                "length": self.length, "ridge": self.ridge, "basis_w": self.basis_w,
                "loo": self.loo, "hand_frame": self.hand_frame, "basis": self.basis}

    @classmethod
    def from_dict(cls, d: dict) -> _KRR:
        return cls(np.asarray(d["u"], dtype=np.float64), np.asarray(d["alpha"], np.float64),
                   np.asarray(d["y_mean"], dtype=np.float64), float(d["length"]),
                   float(d["ridge"]), float(d["basis_w"]), float(d["loo"]),
                   bool(d.get("hand_frame", False)), str(d.get("basis", "full")))


@dataclass
class _BehaviorModel:
    mu: np.ndarray
    sd: np.ndarray
    effect: _KRR | None  # delta f[1:] on samples whose object stayed visible
    vis: _KRR | None  # visible after (None: constant)
    vis_const: float
    rho_lo: np.ndarray
    rho_hi: np.ndarray
    n: int
    mean_delta: np.ndarray  # [D-1] mean visible-outcome effect (the baseline)
    # the hold split (None: one regression for every outcome)
    effect_held: _KRR | None = None  # delta f[1:] on samples held afterwards
    hold: _KRR | None = None  # held afterwards (None: constant hold_const)
    hold_const: float = 0.0
    # how far the hand travelled (|rho_f|) in the samples: the box alone lets the planner
    # pick a 1 cm push, shorter than any explored, whose outcome the model only guesses
    rho_norm_lo: float = 0.0
    rho_norm_hi: float = float("inf")
    # the explored rho_f: a visibility change is believed only near them (support)
    rho_seen: np.ndarray | None = None

    def support(self, rho: np.ndarray) -> np.ndarray:
        """How near each rho_f [K, 3] lies to an explored one: exp(-d^2 / 2), d the
        distance to the nearest in units of the explored spread (1 at a sample)."""
        if self.rho_seen is None or not len(self.rho_seen):
            return np.ones(len(rho))
        sd = self.sd[D - 1:D + 2]
        a, b = rho / sd, self.rho_seen / sd
        return np.exp(-0.5 * _sqdist(a, b).min(axis=1))

    def vis_score(self, u: np.ndarray) -> np.ndarray:
        if self.vis is None:
            return np.full(len(u), self.vis_const)
        return np.clip(self.vis.predict(u)[:, 0], 0.0, 1.0)

    def hold_score(self, u: np.ndarray) -> np.ndarray:
        if self.hold is None:
            return np.full(len(u), self.hold_const)
        return np.clip(self.hold.predict(u)[:, 0], 0.0, 1.0)

    def delta(self, u: np.ndarray, rho: np.ndarray, hold: np.ndarray) -> np.ndarray:
        free = (np.broadcast_to(self.mean_delta, (len(u), D - 1)) if self.effect is None
                else self.effect.predict(u, rho))
        if self.effect_held is None:
            return free
        return np.where((hold >= 0.5)[:, None], self.effect_held.predict(u, rho), free)

    def norm(self, f0: np.ndarray, rho: np.ndarray) -> np.ndarray:
        return (_inputs(f0, rho) - self.mu) / self.sd

    def to_dict(self) -> dict:
        return {"mu": self.mu, "sd": self.sd, "effect": None if self.effect is None
                else self.effect.to_dict(), "vis": None if self.vis is None
                else self.vis.to_dict(), "vis_const": self.vis_const, "rho_lo": self.rho_lo,
                "rho_hi": self.rho_hi, "n": self.n, "mean_delta": self.mean_delta,
                "effect_held": None if self.effect_held is None
                else self.effect_held.to_dict(), "hold": None if self.hold is None
                else self.hold.to_dict(), "hold_const": self.hold_const,
                "rho_norm_lo": self.rho_norm_lo, "rho_norm_hi": self.rho_norm_hi,
                "rho_seen": self.rho_seen}

    @classmethod
    def from_dict(cls, d: dict) -> _BehaviorModel:
        arr = lambda k: np.asarray(d[k], dtype=np.float64)  # noqa: E731
        return cls(arr("mu"), arr("sd"),
                   None if d.get("effect") is None else _KRR.from_dict(d["effect"]),
                   None if d.get("vis") is None else _KRR.from_dict(d["vis"]),
                   float(d["vis_const"]), arr("rho_lo"), arr("rho_hi"), int(d["n"]),
                   arr("mean_delta"),
                   None if d.get("effect_held") is None else _KRR.from_dict(d["effect_held"]),
                   None if d.get("hold") is None else _KRR.from_dict(d["hold"]),
                   float(d.get("hold_const", 0.0)), float(d.get("rho_norm_lo", 0.0)),
                   float(d.get("rho_norm_hi", float("inf"))),
                   None if d.get("rho_seen") is None else arr("rho_seen").reshape(-1, 3))


def _as2d(a: np.ndarray, cols: int, field: str) -> np.ndarray:
    try:
        x = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise BadRequest(f"not numeric: {exc}", field) from exc
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.shape[1] != cols:
        raise BadRequest(f"expected [N, {cols}], got {np.shape(a)}", field)
    if not np.isfinite(x).all():
        raise BadRequest("contains NaN or infinity", field)
    return x


def _fit_behavior(x0: np.ndarray, r: np.ndarray, x1: np.ndarray, hb: np.ndarray
                  ) -> _BehaviorModel:
    """One behaviour (in one context): normalisation, visibility, the hold split."""
    raw = _inputs(x0, r)
    mu = raw.mean(axis=0)
    sd = np.maximum(raw.std(axis=0), _IN_FLOOR)
    u = (raw - mu) / sd
    vis1 = (x1[:, VIS] >= 0.5).astype(np.float64)
    keep = vis1 > 0
    delta = x1[:, 1:] - x0[:, 1:]
    mean_delta = delta[keep].mean(axis=0) if keep.any() else np.zeros(D - 1)
    vis = None
    if 0 < vis1.sum() < len(vis1):
        vis = _KRR.fit(u, vis1[:, None], "visibility")
    effect_held = hold = None
    free, with_hand = keep & ~hb, keep & hb
    n_free, n_held = int(free.sum()), int(with_hand.sum())
    if n_held >= SPLIT_MIN and n_free >= SPLIT_MIN:
        effect = _KRR.fit_effect(u[free], delta[free], r[free])
        effect_held = _KRR.fit_effect(u[with_hand], delta[with_hand], r[with_hand])
        hold = _KRR.fit(u, hb.astype(np.float64)[:, None], "visibility")
    elif min(n_free, n_held) >= 1 and max(n_free, n_held) >= SPLIT_MIN:
        # a rare outcome (a carried object that slipped out once): its few samples are
        # kept as their own mean effect at their observed frequency, not averaged into the
        # common outcome's regression, where one 28 cm drop among five exact carries made
        # a linear basis predict that every carry rises 13 cm
        if n_held > n_free:
            effect_held = _KRR.fit_effect(u[with_hand], delta[with_hand], r[with_hand])
            effect, mean_delta = None, delta[free].mean(axis=0)
        else:
            effect = _KRR.fit_effect(u[free], delta[free], r[free])
    else:
        effect = _KRR.fit_effect(u[keep], delta[keep], r[keep]) if keep.sum() >= 3 else None
    norms = np.linalg.norm(r, axis=1)
    return _BehaviorModel(mu, sd, effect, vis, float(vis1.mean()), r.min(axis=0),
                          r.max(axis=0), len(x0), mean_delta, effect_held, hold,
                          float(hb.mean()), float(norms.min()), float(norms.max()),
                          np.array(r, dtype=np.float64))


class EffectModel:
    """Learned (f0, behaviour, rho_f) -> delta f, one kernel ridge pair per behaviour."""

    MIN_SAMPLES = 4

    def __init__(self) -> None:
        self.models: dict[str, _BehaviorModel] = {}  # explored from the table
        self.models_in_hand: dict[str, _BehaviorModel] = {}  # explored from the hand
        self.features: tuple[str, ...] = FEATURES

    @property
    def behaviors(self) -> list[str]:
        return sorted(set(self.models) | set(self.models_in_hand))

    def knows(self, behavior: str, f0: np.ndarray) -> bool:
        """Was the behaviour explored from this object's context (on the table / held)?"""
        held = float(np.asarray(f0, dtype=np.float64).reshape(-1)[HELD]) >= 0.5
        return behavior in (self.models_in_hand if held else self.models)

    def _check(self, f0: np.ndarray, behavior: np.ndarray | list[str], rho: np.ndarray,
               f1: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                               np.ndarray | None]:
        """Validated (f0, behaviour, rho_f, f1), or BadRequest naming the field."""
        f0 = _as2d(f0, D, "f0")
        rho = _as2d(rho, 3, "rho_f")
        b = np.asarray(behavior, dtype=object).reshape(-1)
        if len(b) != len(f0) or len(rho) != len(f0):
            raise BadRequest(f"f0 has {len(f0)} rows, behavior {len(b)}, rho_f {len(rho)}",
                             "behavior" if len(b) != len(f0) else "rho_f")
        for i, v in enumerate(b):
            if v not in BEHAVIORS:
                raise BadRequest(f"must be one of {list(BEHAVIORS)}, got {v!r}",
                                 f"behavior[{i}]")
        if f1 is not None:
            f1 = _as2d(f1, D, "f1")
            if len(f1) != len(f0):
                raise BadRequest(f"{len(f1)} rows, f0 has {len(f0)}", "f1")
        return f0, b, rho, f1

    def fit(self, f0: np.ndarray, behavior: np.ndarray | list[str], rho_f: np.ndarray,
            f1: np.ndarray) -> EffectModel:
        """Fit every behaviour with >= MIN_SAMPLES samples (the others stay unknown).

        f1's ``held`` says whether the hand held the object afterwards (the robot's own
        finger sensors). Each behaviour gets one model per
        context it was tried in >= MIN_SAMPLES times, from the table and from the hand (f0's
        ``held``): a push from the hand drops the object, a push on the table slides it, and
        a few samples cannot untangle that inside one regression. In a context with fewer
        tries the behaviour is unknown (``knows``), not extrapolated.
        """
        f0, b, rho, f1 = self._check(f0, behavior, rho_f, f1)
        assert f1 is not None
        h = f1[:, HELD] >= 0.5
        ctx = f0[:, HELD] >= 0.5
        models: dict[str, _BehaviorModel] = {}
        in_hand: dict[str, _BehaviorModel] = {}
        for name in BEHAVIORS:
            for dst, part in ((models, (b == name) & ~ctx), (in_hand, (b == name) & ctx)):
                if part.sum() >= self.MIN_SAMPLES:
                    dst[name] = _fit_behavior(f0[part], rho[part], f1[part], h[part])
        if not models and not in_hand:
            raise BadRequest(f"need >= {self.MIN_SAMPLES} samples of some behaviour from the"
                             " table or from the hand", "behavior")
        self.models, self.models_in_hand = models, in_hand
        return self

    def _model(self, behavior: str, held: bool = False) -> _BehaviorModel:
        m = (self.models_in_hand if held else self.models).get(behavior)
        if m is None:
            where = "from the hand" if held else "from the table"
            raise BadRequest(f"no model for {behavior!r} {where} (have {self.behaviors})",
                             "behavior")
        return m

    def _pair(self, f0: np.ndarray, rho_f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f0 = _as2d(f0, D, "f0")
        rho = _as2d(rho_f, 3, "rho_f")
        if len(f0) == 1 and len(rho) > 1:
            f0 = np.broadcast_to(f0, (len(rho), D))
        elif len(f0) != len(rho):
            raise BadRequest(f"{len(rho)} rows, f0 has {len(f0)}", "rho_f")
        return f0, rho

    def predict(self, f0: np.ndarray, behavior: str, rho_f: np.ndarray) -> np.ndarray:
        """delta f64[K, D] for one f0 [D] and K candidate rho_f [K, 3] (or paired rows)."""
        return self.predict_outcome(f0, behavior, rho_f)[0]

    def predict_outcome(self, f0: np.ndarray, behavior: str, rho_f: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(delta f64[K, D], visibility score, hold score f64[K]): the planner's one call.

        Scores are in [0, 1], >= 0.5 meaning visible / held afterwards; a behaviour fitted
        without the hold split reports the fraction of its samples that were held.
        """
        f0, rho = self._pair(f0, rho_f)
        out = np.empty((len(rho), D))
        vis = np.empty(len(rho))
        hold = np.empty(len(rho))
        ctx = f0[:, HELD] >= 0.5
        for held, rows in ((False, ~ctx), (True, ctx)):
            if not rows.any():
                continue
            model = self._model(behavior, held)
            u = model.norm(f0[rows], rho[rows])
            hold[rows] = model.hold_score(u)
            out[rows, 1:] = model.delta(u, rho[rows], hold[rows])
            # far from every explored rho_f the object is believed to stay as it is seen:
            # a model whose pushes all swept a ball off the table otherwise said that any
            # push, even a nudge forward, makes it vanish (on the stack it then nudged four
            # times); the position effect is left as the regression says
            sup = model.support(rho[rows])
            vis[rows] = sup * model.vis_score(u) + (1.0 - sup) * f0[rows, VIS]
        out[:, VIS] = (vis >= 0.5).astype(np.float64) - f0[:, VIS]
        out[:, HELD] = (hold >= 0.5).astype(np.float64) - f0[:, HELD]
        return out, vis, hold

    def rho_bounds(self, behavior: str, f0: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
        """The rho_f box the behaviour was explored in (the planner searches inside it):
        from f0's context when given (a lift from the table and a carry in the hand were
        tried over different ranges), else over every context."""
        if f0 is not None:
            m = self._model(behavior, float(np.asarray(f0).reshape(-1)[HELD]) >= 0.5)
            return m.rho_lo.copy(), m.rho_hi.copy()
        ms = [m for m in (self.models.get(behavior), self.models_in_hand.get(behavior)) if m]
        if not ms:
            self._model(behavior)  # raises, naming what is known
        return (np.min([m.rho_lo for m in ms], axis=0), np.max([m.rho_hi for m in ms], axis=0))

    def rho_norm_bounds(self, behavior: str, f0: np.ndarray) -> tuple[float, float]:
        """The shortest and longest hand travel |rho_f| explored from f0's context."""
        m = self._model(behavior, float(np.asarray(f0).reshape(-1)[HELD]) >= 0.5)
        return m.rho_norm_lo, m.rho_norm_hi

    def evaluate(self, f0: np.ndarray, behavior: np.ndarray | list[str], rho_f: np.ndarray,
                 f1: np.ndarray) -> dict:
        """Per behaviour: position-effect RMSE (m, on samples that stayed visible),
        visibility and hold accuracy, and the mean-effect baseline RMSE for scale."""
        f0, b, rho, f1 = self._check(f0, behavior, rho_f, f1)
        assert f1 is not None
        h = f1[:, HELD] >= 0.5
        out: dict = {}
        known = np.array([self.knows(str(bb), row) for bb, row in zip(b, f0, strict=True)],
                         dtype=bool)
        for name in sorted(set(b[known].tolist())):
            sel = (b == name) & known
            x0, r, x1 = f0[sel], rho[sel], f1[sel]
            pred, _, hold = self.predict_outcome(x0, name, r)
            vis_true = x1[:, VIS] >= 0.5
            vis_pred = (x0[:, VIS] + pred[:, VIS]) >= 0.5
            err = (x0[:, POS] + pred[:, POS]) - x1[:, POS]
            means = {False: self.models.get(name), True: self.models_in_hand.get(name)}
            md = np.array([means[bool(row[HELD] >= 0.5)].mean_delta[:3] for row in x0])
            base = (x0[:, POS] + md) - x1[:, POS]
            k = vis_true
            out[name] = {
                "n_test": int(sel.sum()),
                "position_rmse_m": float(np.sqrt(np.mean(np.sum(err[k] ** 2, 1))))
                if k.any() else None,
                "baseline_rmse_m": float(np.sqrt(np.mean(np.sum(base[k] ** 2, 1))))
                if k.any() else None,
                "visibility_accuracy": float(np.mean(vis_pred == vis_true)),
            }
            out[name]["hold_accuracy"] = float(np.mean((hold >= 0.5) == h[sel]))
        return out

    def to_dict(self) -> dict:
        return {"kind": "krr-basis-rbf", "features": list(self.features),
                "behaviors": {k: m.to_dict() for k, m in self.models.items()},
                "behaviors_in_hand": {k: m.to_dict() for k, m in self.models_in_hand.items()}}

    @classmethod
    def from_dict(cls, d: dict) -> EffectModel:
        if not isinstance(d, dict) or "behaviors" not in d:
            raise BadRequest("expected an EffectModel.to_dict() map", "model")
        feats = tuple(d.get("features", FEATURES))
        if feats != FEATURES:
            raise BadRequest(f"features {list(feats)} != {list(FEATURES)}", "model.features")
        m = cls()
        try:
            m.models = {k: _BehaviorModel.from_dict(v) for k, v in d["behaviors"].items()}
            m.models_in_hand = {k: _BehaviorModel.from_dict(v)
                                for k, v in (d.get("behaviors_in_hand") or {}).items()}
        except (KeyError, TypeError, ValueError) as exc:
            raise BadRequest(f"damaged model: {exc}", "model") from exc
        return m
