"""Sweep statistics against hand-computed values and scipy, and the sensitivity estimator on a
synthetic function with known first-order indices."""

import math

import numpy as np
import pytest
from scipy import stats
from scipy.stats import qmc

from jaxuvms.sweep_report import (
    cvar,
    describe,
    exact_interval,
    first_order_sensitivity,
    rank_correlation,
    wilson_interval,
)


def test_wilson_interval_hand_values_and_scipy():
    # 0 of 10: centre = (z^2/20)/(1 + z^2/10), half-width the same: [0, 0.2775]
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.27753, abs=1e-5)
    for k, n in [(5, 50), (3, 64), (64, 64), (1, 1)]:
        ci = stats.binomtest(k, n).proportion_ci(0.95, method="wilson")
        np.testing.assert_allclose(wilson_interval(k, n), (ci.low, ci.high), rtol=1e-10)
    with pytest.raises(ValueError, match="k, n"):
        wilson_interval(3, 2)


def test_exact_interval_rule_of_three_and_scipy():
    # 0 of n: upper bound 1 - (alpha/2)^(1/n)
    assert exact_interval(0, 10) == (0.0, pytest.approx(1 - 0.025 ** 0.1, rel=1e-12))
    for k, n in [(5, 50), (3, 64), (64, 64)]:
        ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
        np.testing.assert_allclose(exact_interval(k, n), (ci.low, ci.high), rtol=1e-9)


def test_percentiles_and_cvar_hand_values():
    x = np.arange(1.0, 11.0)[::-1]  # order must not matter
    d = describe(x)
    assert (d["p50"], d["p90"], d["p95"], d["p99"]) == pytest.approx((5.5, 9.1, 9.55, 9.91))
    assert d["mean"] == 5.5 and d["max"] == 10.0
    assert d["std"] == pytest.approx(math.sqrt(110 / 12))  # ddof 1: sum (x - 5.5)^2 / 9
    assert cvar(x, 0.9) == pytest.approx(10.0)  # worst 10% = the worst member
    assert cvar(np.arange(1.0, 21.0), 0.9) == pytest.approx(19.5)  # mean of the worst two
    # 15 members: the worst 1.5 are 15 (weight 1) and 14 (weight 0.5)
    assert cvar(np.arange(1.0, 16.0), 0.9) == pytest.approx((15 + 0.5 * 14) / 1.5)


def test_sensitivity_recovers_planted_first_order_indices():
    # Y = 4 X1 + 2 cos(2 pi X2), X3 unused: Var = 16/12 + 2, S = (0.4, 0.6, 0)
    u = qmc.Sobol(3, rng=np.random.default_rng(1)).random_base2(10)
    y = 4 * u[:, 0] + 2 * np.cos(2 * np.pi * u[:, 1])
    s = first_order_sensitivity(u, y, bias_correction=False)
    np.testing.assert_allclose(s, [0.4, 0.6, 0.0], atol=0.01)
    # independent draws: the bias-corrected ratio, noisier
    r = np.random.default_rng(2).random((1024, 3))
    yr = 4 * r[:, 0] + 2 * np.cos(2 * np.pi * r[:, 1])
    np.testing.assert_allclose(first_order_sensitivity(r, yr), [0.4, 0.6, 0.0], atol=0.04)
    # the non-monotonic effect is invisible to the rank correlation, not to the estimator
    rho = rank_correlation(u, y)
    assert abs(rho[1]) < 0.1 and rho[0] > 0.5


def test_sensitivity_bias_correction_on_noise():
    rng = np.random.default_rng(4)
    u, y = rng.random((256, 4)), rng.normal(size=256)
    s = first_order_sensitivity(u, y)
    plain_bias = (16 - 1) / (256 - 1)  # expected SS_between / SS_total with 16 bins
    assert np.all(np.abs(s) < plain_bias)
    assert abs(s.mean()) < 0.02
