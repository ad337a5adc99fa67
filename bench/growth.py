"""Growth laws fitted to cost-against-size curves (bench/scaling.py).

A power law t = e^a N^b is a straight line in log-log space, so b is fitted by least squares
on (log N, log t) and its 95 % interval comes from the fit's own residuals (Student t with
n - 2 degrees of freedom): a curve whose points bend away from a line gets a wide interval
rather than a confident wrong exponent. Where the expected law is N log N, a fitted b a
little above 1 cannot tell it from a power law, so the two one-constant laws t = c N and
t = c N log N are also fitted and compared by their residuals in log space.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats as _st


@dataclass(frozen=True)
class PowerFit:
    """log t = a + b log N: the exponent b, its 95 % interval, and the residual sum."""

    a: float
    b: float
    b_lo: float
    b_hi: float
    rss: float
    n: int

    def text(self) -> str:
        """The exponent as reported, e.g. 'b = 1.02 [0.97, 1.07] (5 sizes)'."""
        ci = (f"[{self.b_lo:.2f}, {self.b_hi:.2f}]" if math.isfinite(self.b_lo)
              else "[no interval: 2 sizes]")
        return f"b = {self.b:.2f} {ci} ({self.n} sizes)"


def _logs(sizes: Sequence[float], times: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    x = np.log(np.asarray(sizes, dtype=np.float64))
    y = np.log(np.asarray(times, dtype=np.float64))
    if x.shape != y.shape or x.size < 2:
        raise ValueError("fit_power: want as many times as sizes, and at least two")
    if np.ptp(x) == 0:
        raise ValueError("fit_power: the sizes must differ")
    return x, y


def fit_power(sizes: Sequence[float], times: Sequence[float], level: float = 0.95) -> PowerFit:
    """The least-squares exponent of times against sizes (both > 0), with its interval.

    Two points give the exact line and no interval (nan bounds); three or more give the
    Student-t interval on the slope from the residual variance.
    """
    x, y = _logs(sizes, times)
    xm = x.mean()
    sxx = float(((x - xm) ** 2).sum())
    b = float(((x - xm) * (y - y.mean())).sum() / sxx)
    a = float(y.mean() - b * xm)
    rss = float(((y - a - b * x) ** 2).sum())
    n = int(x.size)
    if n < 3:
        return PowerFit(a, b, math.nan, math.nan, rss, n)
    se = math.sqrt(rss / (n - 2) / sxx)
    half = float(_st.t.ppf(0.5 + level / 2, n - 2)) * se
    return PowerFit(a, b, b - half, b + half, rss, n)


def law_rss(sizes: Sequence[float], times: Sequence[float]) -> dict[str, float]:
    """Residual sums in log space of t = c N and t = c N log N (c fitted, nothing else).

    The smaller one is the better of the two laws; N log N needs N > 1.
    """
    x, y = _logs(sizes, times)
    if np.any(x <= 0):
        raise ValueError("law_rss: N log N needs every size > 1")
    out = {}
    for name, g in (("N", x), ("N log N", x + np.log(x))):  # log(N log N) = log N + log log N
        r = y - g
        out[name] = float(((r - r.mean()) ** 2).sum())
    return out


def better_law(sizes: Sequence[float], times: Sequence[float]) -> str:
    """'N' or 'N log N', whichever leaves the smaller residuals."""
    rss = law_rss(sizes, times)
    return min(rss, key=rss.__getitem__)
