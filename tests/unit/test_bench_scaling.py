"""The growth-law fit behind ``python -m bench scaling``: exponents and law comparison."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.growth import better_law, fit_power, law_rss

SIZES = np.array([1000, 2000, 5000, 10000, 20000], dtype=float)


def _noisy(values: np.ndarray, sigma: float = 0.03, seed: int = 0) -> np.ndarray:
    return values * np.exp(np.random.default_rng(seed).normal(0.0, sigma, values.shape))


def test_exponent_of_a_noisy_n_to_the_1_5_series() -> None:
    fit = fit_power(SIZES, _noisy(2e-6 * SIZES ** 1.5))
    assert abs(fit.b - 1.5) < 0.05
    assert fit.b_lo < 1.5 < fit.b_hi
    assert fit.b_hi - fit.b_lo < 0.3  # 3 % noise over a 20x range pins b down


def test_exact_power_law_has_no_residual_and_a_zero_width_interval() -> None:
    fit = fit_power(SIZES, 3.0 * SIZES ** 0.5)
    assert fit.b == pytest.approx(0.5, abs=1e-12)
    assert fit.a == pytest.approx(math.log(3.0), abs=1e-9)
    assert fit.rss == pytest.approx(0.0, abs=1e-20)
    assert fit.b_hi - fit.b_lo == pytest.approx(0.0, abs=1e-6)


def test_a_bent_curve_gets_a_wide_interval() -> None:
    bent = np.where(SIZES < 5000, SIZES, SIZES ** 2 / 5000)  # linear, then quadratic
    fit = fit_power(SIZES, bent)
    assert fit.b_hi - fit.b_lo > 0.5


def test_two_sizes_give_the_line_and_no_interval() -> None:
    fit = fit_power([10, 100], [1.0, 100.0])
    assert fit.b == pytest.approx(2.0)
    assert math.isnan(fit.b_lo) and math.isnan(fit.b_hi)
    assert "no interval" in fit.text()


def test_n_log_n_is_told_from_n() -> None:
    nlogn = 1e-6 * SIZES * np.log(SIZES)
    assert better_law(SIZES, _noisy(nlogn, 0.005)) == "N log N"
    assert better_law(SIZES, _noisy(1e-6 * SIZES, 0.005)) == "N"
    rss = law_rss(SIZES, nlogn)
    assert rss["N log N"] == pytest.approx(0.0, abs=1e-20) and rss["N"] > 1e-4


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(ValueError):
        fit_power([1.0, 1.0, 1.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError):
        fit_power([1.0, 2.0], [1.0])
    with pytest.raises(ValueError):
        law_rss([1.0, 2.0, 4.0], [1.0, 2.0, 4.0])
