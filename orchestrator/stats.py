"""Intervals for figures measured over seeds: Wilson for rates, Student t for continuous.

One place for them, so a sweep's summary and docs/results.md state the same interval for
the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as _st

Z95 = 1.959963984540054


@dataclass(frozen=True)
class Interval:
    """A point estimate with its 95 % interval (``n`` observations behind it)."""

    mean: float
    low: float
    high: float
    n: int
    method: str

    def to_dict(self) -> dict:
        return {"mean": self.mean, "low": self.low, "high": self.high, "n": self.n,
                "method": self.method}


def wilson(k: int, n: int, z: float = Z95) -> Interval:
    """Wilson score interval of k successes in n trials (sound at 0/n and n/n)."""
    if n <= 0:
        raise ValueError("wilson: n must be > 0")
    if not 0 <= k <= n:
        raise ValueError(f"wilson: k must be in [0, n], got {k}/{n}")
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return Interval(p, max(0.0, centre - half), min(1.0, centre + half), n, "wilson")


def t_interval(values: Sequence[float], level: float = 0.95) -> Interval:
    """Mean and Student-t interval; one value gives a zero-width interval, said as 'n=1'."""
    x = np.asarray([float(v) for v in values], dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        raise ValueError("t_interval: no finite values")
    m = float(x.mean())
    if x.size == 1:
        return Interval(m, m, m, 1, "n=1")
    half = float(_st.t.ppf(0.5 + level / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return Interval(m, m - half, m + half, int(x.size), "t")


def bootstrap_interval(values: Sequence[float], level: float = 0.95, n_boot: int = 2000,
                       seed: int = 0) -> Interval:
    """Percentile bootstrap of the mean (seeded, so a summary is reproducible)."""
    x = np.asarray([float(v) for v in values], dtype=np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        raise ValueError("bootstrap_interval: no finite values")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(n_boot, x.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return Interval(float(x.mean()), float(lo), float(hi), int(x.size), "bootstrap")


def pooled_rate(ks: Sequence[int], ns: Sequence[int]) -> Interval:
    """Successes pooled over seeds (each seed k_i of n_i), Wilson interval on the total."""
    k, n = int(sum(ks)), int(sum(ns))
    return wilson(k, n)


def fmt_interval(iv: Interval, digits: int = 2, percent: bool = False) -> str:
    """'0.80 [0.49, 0.94]' (or '80 % [49, 94]')."""
    if percent:
        return f"{iv.mean * 100:.0f} % [{iv.low * 100:.0f}, {iv.high * 100:.0f}]"
    return f"{iv.mean:.{digits}f} [{iv.low:.{digits}f}, {iv.high:.{digits}f}]"
