"""least_squares against problems with a known answer: linear regression (the textbook OLS
estimate, covariance s^2 (X^T X)^-1 and exact t intervals), a noise-free exponential decay,
columns the data cannot determine, and the delete-one-block jackknife (exact refits of a
linear model; coverage under correlated noise)."""

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from jaxuvms.studies.identification.fit import compiled, least_squares, marginal


def _design(rng, m=30):
    t = np.linspace(0.0, 1.0, m)
    return np.stack([np.ones(m), t, np.sin(3.0 * t)], axis=1)


def _linear_fit(X, y, theta0=None, **kw):
    Xj, yj = jnp.asarray(X), jnp.asarray(y)
    theta0 = np.full(X.shape[1], 0.5) if theta0 is None else theta0
    names = [f"b{i}" for i in range(X.shape[1])]
    return least_squares(lambda th: Xj @ th - yj, theta0, names=names, **kw)


def test_linear_regression_equals_textbook_ols(rng):
    X = _design(rng)
    truth = np.array([1.0, -2.0, 0.7])
    y = X @ truth + 0.1 * rng.normal(size=X.shape[0])
    fit = _linear_fit(X, y)
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    m, p = X.shape
    s2 = np.sum((X @ beta - y) ** 2) / (m - p)
    cov = s2 * np.linalg.inv(X.T @ X)
    np.testing.assert_allclose(fit.theta, beta, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fit.covariance, cov, rtol=1e-9)
    np.testing.assert_allclose(fit.s2, s2, rtol=1e-9)
    t = scipy.stats.t.ppf(0.975, m - p)
    np.testing.assert_allclose(fit.interval[:, 1] - fit.theta, t * np.sqrt(np.diag(cov)), rtol=1e-9)
    np.testing.assert_allclose(np.diag(fit.correlation), 1.0, rtol=1e-12)
    assert fit.converged and fit.unidentifiable == () and fit.identifiable.all()
    assert fit.n_residuals == m


def _affine_residual(theta, X, y):
    return X @ theta - y


def test_intervals_cover_truth_at_nominal_rate(rng):
    """400 noise draws x 3 parameters: a 90% interval covers the truth 90% of the time
    (binomial: 1200 trials, std 0.87%; the band is +-4 std). The normal quantile instead of
    t_9 would cover 86.6%, outside the band. The identifiability rule is off here: at this
    noise a draw may determine a parameter to worse than half its size, and it still counts."""
    X = _design(rng, m=12)
    truth = np.array([1.0, -2.0, 0.7])
    Xj = jnp.asarray(X)
    hits = []
    for _ in range(400):
        y = jnp.asarray(X @ truth + 0.3 * rng.normal(size=X.shape[0]))
        fit = least_squares(_affine_residual, np.zeros(3), names="abc", args=(Xj, y), level=0.9,
                            max_relative_std=np.inf)
        hits.append((fit.interval[:, 0] <= truth) & (truth <= fit.interval[:, 1]))
    rate = np.mean(hits)
    assert abs(rate - 0.9) < 4 * np.sqrt(0.9 * 0.1 / 1200), rate


def test_nonlinear_decay_recovered_exactly_within_bounds():
    """y = a exp(-k t), noise-free: the solver reaches (a, k) from a far start, inside bounds."""
    t = jnp.linspace(0.0, 3.0, 40)
    y = 2.5 * jnp.exp(-1.3 * t)
    fit = least_squares(lambda th: th[0] * jnp.exp(-th[1] * t) - y, [1.0, 0.2], names=["a", "k"],
                        lower=[0.0, 0.0], upper=[10.0, 10.0])
    np.testing.assert_allclose(fit.theta, [2.5, 1.3], rtol=1e-8)
    assert fit.converged and fit.residual_rms < 1e-8


def test_residual_and_jacobian_are_one_program_traced_once():
    """``compiled`` gives the residual and the analytic Jacobian of ``a exp(-k t) - y``
    (columns ``exp(-k t)`` and ``-a t exp(-k t)``) from one program: the residual is traced
    once for both, and once only for two fits of the same shapes (other data), which both
    recover their truths."""
    traces = []

    def residual(theta, t, y):
        traces.append(1)  # runs once per trace (a new trace: a new compilation)
        return theta[0] * jnp.exp(-theta[1] * t) - y

    t = jnp.linspace(0.0, 3.0, 40)
    program = compiled(residual)
    assert program is compiled(residual, None)
    r, J = program(np.array([2.0, 0.5]), t, jnp.zeros(40))
    np.testing.assert_allclose(r, 2.0 * np.exp(-0.5 * t), rtol=1e-14)
    np.testing.assert_allclose(J, np.stack([np.exp(-0.5 * t), -2.0 * t * np.exp(-0.5 * t)], 1),
                               rtol=1e-14)
    for a, k in ((2.5, 1.3), (0.7, 0.4)):
        fit = least_squares(residual, [1.0, 0.2], names=["a", "k"], args=(t, a * jnp.exp(-k * t)),
                            lower=[0.0, 0.0], upper=[10.0, 10.0])
        np.testing.assert_allclose(fit.theta, [a, k], rtol=1e-8)
    assert len(traces) == 1


def test_zero_and_parallel_columns_are_unidentifiable(rng):
    """A parameter the residual ignores and two whose columns are parallel are reported with no
    interval; the rest get the OLS covariance of the reduced design."""
    X = _design(rng)
    m = X.shape[0]
    Xa = np.concatenate([X, np.zeros((m, 1)), 2.0 * X[:, 1:2]], axis=1)  # b3 ignored, b4 ~ b1
    y = X @ np.array([1.0, -2.0, 0.7]) + 0.1 * rng.normal(size=m)
    fit = _linear_fit(Xa, y)
    assert fit.unidentifiable == ("b1", "b3", "b4")
    assert list(fit.identifiable) == [True, False, True, False, False]
    assert np.all(np.isinf(fit.std[[1, 3, 4]])) and np.all(np.isinf(fit.interval[[1, 3, 4]]))
    assert np.isnan(fit.covariance[1]).all() and np.isnan(fit.correlation[:, 3]).all()
    keep = [0, 2]
    r = Xa @ fit.theta - y
    s2 = r @ r / (m - Xa.shape[1])
    cov = s2 * np.linalg.inv(Xa[:, keep].T @ Xa[:, keep])
    np.testing.assert_allclose(fit.covariance[np.ix_(keep, keep)], cov, rtol=1e-8)
    assert np.all(np.isfinite(fit.std[keep]))


def test_weakly_determined_parameter_flagged_by_relative_std(rng):
    """A column 1e-4 the size of the noise: its relative std is far above the threshold."""
    X = _design(rng)
    Xa = np.concatenate([X, 1e-5 * rng.normal(size=(X.shape[0], 1))], axis=1)
    y = X @ np.array([1.0, -2.0, 0.7]) + 0.1 * rng.normal(size=X.shape[0])
    fit = _linear_fit(Xa, y, scale=np.ones(4))
    assert fit.unidentifiable == ("b3",)
    assert fit.relative_std[3] > 100.0 and np.all(fit.relative_std[:3] < 0.5)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(lower=[1.0, 0.0, 0.0]), "theta0: must lie in \\[lower, upper\\]"),
        (dict(level=1.0), "level: must be in"),
        (dict(names=["a", "a", "b"]), "names: must be 3 distinct"),
        (dict(scale=[1.0, 0.0, 1.0]), "scale: must be finite and > 0"),
        (dict(max_evaluations=0), "max_evaluations: must be >= 1"),
    ],
)
def test_bad_arguments_name_the_argument(kw, match, rng):
    X = _design(rng)
    y = jnp.asarray(X @ np.ones(3))
    args = dict(names=["a", "b", "c"])
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        least_squares(lambda th: jnp.asarray(X) @ th - y, np.full(3, 0.5), **args)


def test_nonfinite_residual_at_start_refused():
    with pytest.raises(ValueError, match="residual: not finite at theta0"):
        least_squares(lambda th: jnp.log(th - 1.0) * jnp.ones(4), [0.5], names=["a"])


def test_marginal_is_the_covariance_sub_block(rng):
    X = _design(rng)
    y = X @ np.array([1.0, -2.0, 0.7]) + 0.1 * rng.normal(size=X.shape[0])
    fit = _linear_fit(X, y)
    sub = marginal(fit, ["b2", "b0"])
    assert sub.names == ("b2", "b0")
    np.testing.assert_array_equal(sub.theta, fit.theta[[2, 0]])
    np.testing.assert_array_equal(sub.covariance, fit.covariance[np.ix_([2, 0], [2, 0])])
    np.testing.assert_array_equal(sub.interval, fit.interval[[2, 0]])
    assert sub.s2 == fit.s2 and sub.n_residuals == fit.n_residuals


# -- the delete-one-block jackknife covariance ---------------------------------------------------

def _blocks(n_blocks=30, length=10):
    t = np.arange(n_blocks * length)
    X = np.stack([np.ones(t.size), np.sin(2 * np.pi * t / 37.0), np.cos(2 * np.pi * t / 53.0)], 1)
    return t // length, X


def test_jackknife_equals_refits_without_each_block(rng):
    """For a linear model each linearised deletion is exact: the covariance equals
    ``(G - 1) / G sum_g (b_(g) - mean)(b_(g) - mean)^T`` of the OLS refits without block g, and
    the intervals use t at G - 1 degrees of freedom."""
    block, X = _blocks(8, 6)
    y = X @ np.array([1.0, -2.0, 0.7]) + rng.normal(size=block.size)
    fit = _linear_fit(X, y, blocks=block, max_relative_std=np.inf)
    refits = np.array([np.linalg.lstsq(X[block != g], y[block != g], rcond=None)[0]
                       for g in range(8)])
    centred = refits - refits.mean(axis=0)
    np.testing.assert_allclose(fit.covariance, 7 / 8 * centred.T @ centred, rtol=1e-8)
    half = scipy.stats.t.ppf(0.975, 7) * np.sqrt(np.diag(fit.covariance))
    np.testing.assert_allclose(fit.interval[:, 1] - fit.theta, half, rtol=1e-9)
    assert fit.covariance_kind == "block-jackknife" and fit.n_blocks == 8


def test_jackknife_intervals_cover_under_correlated_noise_where_gauss_newton_does_not(rng):
    """AR(1) noise (rho 0.7) within 30 blocks of 10 samples, smooth regressors: 200 draws x 3
    parameters (600 trials, binomial std 1.2 % at 90 %). The Gauss-Newton 90 % intervals
    cover 59.7 % (correlated samples count less than once each), the jackknife's 91.2 %
    (this test, printed)."""
    block, X = _blocks()
    t = np.arange(block.size)
    lag = np.abs(t[:, None] - t[None, :])
    chol = np.linalg.cholesky(np.where(block[:, None] == block[None, :], 0.7 ** lag, 0.0))
    Xj = jnp.asarray(X)
    gn, jackknife = [], []
    for _ in range(200):
        y = jnp.asarray(chol @ rng.normal(size=t.size))
        for hits, kw in ((gn, {}), (jackknife, {"blocks": block})):
            fit = least_squares(_affine_residual, np.zeros(3), names="abc", args=(Xj, y),
                                level=0.9, max_relative_std=np.inf, **kw)
            hits.append((fit.interval[:, 0] <= 0.0) & (0.0 <= fit.interval[:, 1]))
    print(f"90 % intervals cover: Gauss-Newton {np.mean(gn):.3f}, jackknife "
          f"{np.mean(jackknife):.3f}")
    assert np.mean(gn) < 0.66 and 0.84 < np.mean(jackknife) < 0.96, (np.mean(gn),
                                                                      np.mean(jackknife))


def test_a_parameter_one_block_alone_determines_gets_no_jackknife_interval(rng):
    """A regressor that is non-zero in one block only: without that block nothing fixes it."""
    block, X = _blocks(5, 8)
    Xa = np.concatenate([X, np.where(block == 2, 1.0, 0.0)[:, None]], axis=1)
    fit = _linear_fit(Xa, Xa @ np.ones(4) + 0.1 * rng.normal(size=block.size), blocks=block,
                      theta0=np.full(4, 0.5))
    assert np.isinf(fit.std[3]) and np.all(np.isinf(fit.interval[3]))
    assert np.all(np.isfinite(fit.std[:3]))


@pytest.mark.parametrize("blocks, match", [
    (np.zeros(5, int), r"blocks: must be \(30,\) integers"),
    (np.zeros(30), r"blocks: must be \(30,\) integers"),
    (np.zeros(30, int), "blocks: needs at least 2 distinct blocks"),
])
def test_bad_blocks_named(blocks, match, rng):
    _, X = _blocks(3, 10)
    with pytest.raises(ValueError, match=match):
        least_squares(_affine_residual, np.zeros(3), names="abc",
                      args=(jnp.asarray(X), jnp.asarray(rng.normal(size=30))), blocks=blocks)
