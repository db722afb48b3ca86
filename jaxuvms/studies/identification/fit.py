"""Weighted nonlinear least squares with Gauss-Newton uncertainty: ``least_squares`` -> ``Fit``.

The problem is ``min_theta |r(theta)|^2`` for a JAX residual ``r: (p,) -> (m,)`` whose entries
are already weighted (each divided by its measurement's standard deviation, or by one common
scale: the covariance below rescales by the residual's own variance either way).

- Solve: ``scipy.optimize.least_squares``, trust-region reflective (``"trf"``) so that box
  bounds hold at every iterate, with the Jacobian ``dr/dtheta`` by forward-mode AD
  (``jax.jacfwd``); residual and Jacobian are one jitted program (``compiled``: the residual
  is ``jacfwd``'s primal pass), compiled once, evaluated once per point (SciPy asks for the
  residual and the Jacobian of an accepted point separately: the pair is kept); the
  variables scaled by the Jacobian's column norms (``x_scale="jac"``), so parameters of
  different units (kg, N s/m, m/s) are treated alike.
- Covariance (Gauss-Newton, e.g. Seber & Wild (1989), *Nonlinear Regression*, Sec. 2.1):
  ``cov = s^2 (J^T J)^-1`` at the solution, ``s^2 = |r|^2 / (m - p)``; standard deviations its
  diagonal's square roots; intervals ``theta +- t_{(1 + level)/2, m - p} std`` with the
  Student t quantile (``scipy.stats.t``). For a linear model ``r = (X theta - y) / sigma`` this
  is the textbook OLS covariance ``s^2 (X^T X)^-1`` and the intervals are exact.
- Identifiability (the rule): with ``J_s = J diag(scale)`` (the Jacobian per relative change of
  each parameter; ``scale`` its typical magnitude) and its singular value decomposition
  ``J_s = U diag(sigma) V^T``, the relative standard deviation of parameter ``j`` is
  ``rel_j = s sqrt(sum_k V_jk^2 / max(sigma_k, rcond sigma_1)^2)``. Parameter ``j`` is
  *unidentifiable* when ``rel_j > max_relative_std``: the data do not fix it to better than that
  fraction of its scale. A column of zeros (the data do not depend on ``j``) or two parallel
  columns (only a combination is determined) lie on singular values below ``rcond sigma_1``,
  floored there, and give ``rel_j ~ s / (rcond sigma_1)``: flagged. Unidentifiable parameters
  get no interval: their ``std`` is ``inf``, their ``interval`` ``(-inf, inf)``, their rows and
  columns of ``covariance`` and ``correlation`` NaN (marked by ``identifiable``); the others'
  covariance is ``s^2 (J_I^T J_I)^-1`` over the identifiable columns ``I`` (the others held at
  their fitted values). A caller that wants a model should hold the unidentifiable ones at
  prior values and fit again (``jaxuvms.studies.identification.vehicle`` does).
- Correlated residuals (``blocks``): where the residuals are not white (model error, errors
  in the variables such as a replay started from rounded measurements), ``s^2 (J^T J)^-1`` is
  too small. Given each residual's block (e.g. a replayed segment, blocks taken as
  independent of each other, their residuals correlated in any way), the covariance is the
  delete-one-block jackknife (e.g. Shao & Tu (1995), *The Jackknife and Bootstrap*, Sec. 2.1
  and 7.2), each deletion linearised as one Gauss-Newton step from the solution:
  ``d_g = (A - A_g)^-1 J_g^T r_g`` (``A = J^T J``, ``A_g`` block ``g``'s part; exact for a
  linear model), ``cov = (G - 1) / G sum_g (d_g - mean d)(d_g - mean d)^T``, intervals with
  the Student t quantile at ``G - 1`` degrees of freedom. A parameter that the other blocks
  cannot determine without one of them (``A - A_g`` singular on it, ``rcond``) gets no
  interval (``std`` inf). ``rel_j`` and the rule above stay Gauss-Newton (they detect zero and
  parallel columns); ``robust_relative_std`` is the jackknife ``std / scale``.
"""

from __future__ import annotations

import functools
from typing import Callable, NamedTuple

import jax
import numpy as np
import scipy.optimize
import scipy.stats

RCOND = 1e-8  # singular values below RCOND * sigma_1 of the scaled Jacobian count as zero
MAX_RELATIVE_STD = 0.5  # the identifiability threshold on std / scale


class Fit(NamedTuple):
    """The result of ``least_squares``; arrays are NumPy float64, ``p`` parameters, ``m``
    residuals.

    ``names`` (p,) the parameter names; ``theta`` (p,) the solution; ``std`` (p,) standard
    deviations (``inf`` where unidentifiable); ``interval`` (p, 2) the ``level`` confidence
    intervals (``(-inf, inf)`` where unidentifiable); ``covariance`` (p, p) ``s^2 (J^T J)^-1``
    and ``correlation`` (p, p), NaN in unidentifiable rows and columns; ``identifiable`` (p,)
    bool; ``unidentifiable`` the names of the others; ``relative_std`` (p,) the rule's
    ``rel_j``; ``singular_values`` (p,) of the scaled Jacobian, descending; ``residual_rms``
    ``sqrt(|r|^2 / m)`` at the solution (in the residual's weighted units); ``s2`` the residual
    variance ``|r|^2 / (m - p)``; ``n_residuals`` m; ``evaluations`` residual evaluations by the
    solver; ``converged`` whether SciPy met a tolerance (status > 0) within
    ``max_evaluations``; ``message`` SciPy's; ``level`` the intervals' confidence level;
    ``covariance_kind`` ``"gauss-newton"`` or ``"block-jackknife"`` (``blocks`` given: module
    doc), ``n_blocks`` G (0 without blocks); ``robust_relative_std`` (p,) ``std / scale``
    (``inf`` where unidentifiable or not determined without one block).
    """

    names: tuple
    theta: np.ndarray
    std: np.ndarray
    interval: np.ndarray
    covariance: np.ndarray
    correlation: np.ndarray
    identifiable: np.ndarray
    unidentifiable: tuple
    relative_std: np.ndarray
    singular_values: np.ndarray
    residual_rms: float
    s2: float
    n_residuals: int
    evaluations: int
    converged: bool
    message: str
    level: float
    covariance_kind: str
    n_blocks: int
    robust_relative_std: np.ndarray


def _bounds(name, value, p, default):
    if value is None:
        return np.full(p, default)
    arr = np.broadcast_to(np.asarray(value, dtype=float), (p,)).copy()
    if np.isnan(arr).any():
        raise ValueError(f"{name}: must not be NaN")
    return arr


def least_squares(
    residual: Callable,
    theta0,
    *,
    names,
    args: tuple = (),
    jacobian: Callable | None = None,
    lower=None,
    upper=None,
    scale=None,
    max_evaluations: int = 100,
    level: float = 0.95,
    max_relative_std: float = MAX_RELATIVE_STD,
    rcond: float = RCOND,
    callback: Callable | None = None,
    blocks=None,
) -> Fit:
    """Minimise ``|residual(theta)|^2`` from ``theta0`` within ``[lower, upper]``; see the module.

    ``residual``: a JAX function ``(p,) -> (m,)`` of weighted residuals (traceable: it is jitted
    and differentiated with ``jax.jacfwd``), called as ``residual(theta, *args)``: pass the data
    as ``args`` (arrays, pytrees) rather than closing over them, and one compiled program
    (``compiled``) serves every fit of the same function and shapes. ``jacobian``: optionally a
    JAX function ``(theta, *args) -> (m, p)`` equal to ``jax.jacfwd(residual)`` but cheaper (one
    that differentiates independent blocks separately); the default is ``jax.jacfwd``. Every
    residual evaluation computes the Jacobian too (one program: the solver's rejected trial
    points cost a Jacobian each, an accepted one none more).
    ``names``: p distinct parameter names. ``lower``,
    ``upper``: scalars or (p,) (default unbounded), ``lower < upper``; ``theta0`` must lie within
    (on a bound is allowed: the solver starts just inside).
    ``scale``: (p,) positive typical magnitudes for the identifiability rule (default
    ``|theta0|``, 1 where ``theta0`` is 0). ``max_evaluations``: the solver's limit on residual
    evaluations (``converged`` is False when it is reached). ``level``: the intervals'
    confidence level in (0, 1). ``callback(evaluations, cost)``, if given, is called after each
    residual evaluation with the count so far and ``0.5 |r|^2`` (for progress).
    ``blocks``: optionally (m,) int, each residual's block (residuals of different blocks
    independent); given, the covariance is the delete-one-block jackknife (module doc).
    Raises ``ValueError`` naming the argument when shapes, bounds or levels are wrong, or when
    the residual is not finite at ``theta0``.
    """
    theta0 = np.asarray(theta0, dtype=float)
    if theta0.ndim != 1 or theta0.size == 0:
        raise ValueError(f"theta0: must be a non-empty vector, got shape {theta0.shape}")
    p = theta0.size
    names = tuple(str(n) for n in names)
    if len(names) != p or len(set(names)) != p:
        raise ValueError(f"names: must be {p} distinct names, got {names}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level: must be in (0, 1), got {level}")
    if max_evaluations < 1:
        raise ValueError(f"max_evaluations: must be >= 1, got {max_evaluations}")
    lo = _bounds("lower", lower, p, -np.inf)
    hi = _bounds("upper", upper, p, np.inf)
    inside = (lo <= theta0) & (theta0 <= hi) & (lo < hi)
    if not np.all(inside):
        bad = [names[i] for i in np.flatnonzero(~inside)]
        raise ValueError(f"theta0: must lie in [lower, upper] with lower < upper; not so: {bad}")
    if scale is None:
        scale = np.where(theta0 != 0.0, np.abs(theta0), 1.0)
    scale = np.broadcast_to(np.asarray(scale, dtype=float), (p,)).copy()
    if not np.all(np.isfinite(scale) & (scale > 0)):
        raise ValueError("scale: must be finite and > 0 for every parameter")

    program = compiled(residual, jacobian)
    count = [0]
    last = {}  # the last point's (theta bytes, r, J)

    def evaluate(theta):
        theta = np.asarray(theta, dtype=float)
        if last.get("theta") != theta.tobytes():
            r, J = program(theta, *args)
            last.update(theta=theta.tobytes(), r=np.asarray(r, dtype=float),
                        J=np.asarray(J, dtype=float))
        return last["r"].copy(), last["J"].copy()  # SciPy's own to modify

    def fun(theta):
        r = evaluate(theta)[0]
        count[0] += 1
        if callback is not None:
            callback(count[0], 0.5 * float(r @ r) if np.all(np.isfinite(r)) else np.inf)
        return r

    def jac(theta, *_):
        return evaluate(theta)[1]

    r0 = fun(theta0)
    if r0.ndim != 1:
        raise ValueError(f"residual: must return a vector, got shape {r0.shape}")
    m = r0.size
    if m <= p:
        raise ValueError(f"residual: needs more residuals than parameters, got m = {m}, p = {p}")
    if blocks is not None:
        blocks = np.asarray(blocks)
        if blocks.shape != (m,) or not np.issubdtype(blocks.dtype, np.integer):
            raise ValueError(f"blocks: must be ({m},) integers (one per residual), got "
                             f"{blocks.dtype} {blocks.shape}")
        if np.unique(blocks).size < 2:
            raise ValueError("blocks: needs at least 2 distinct blocks")
    if not np.all(np.isfinite(r0)):
        raise ValueError("residual: not finite at theta0")
    sol = scipy.optimize.least_squares(
        fun, theta0, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac",
        max_nfev=max_evaluations,
    )
    theta = np.asarray(sol.x, dtype=float)
    r = np.asarray(sol.fun, dtype=float)
    J = jac(theta)
    return _uncertainty(
        names, theta, r, J, scale, level, max_relative_std, rcond, blocks,
        evaluations=count[0], converged=bool(sol.status > 0), message=str(sol.message),
    )


def compiled(residual: Callable, jacobian: Callable | None = None) -> Callable:
    """One jitted program ``(theta, *args) -> (r, J)`` per function: the residual and its
    Jacobian, by ``jax.jacfwd`` with the residual as its auxiliary output (the primal pass of
    the pushforward is the residual itself: one compilation, one pass), or, with
    ``jacobian``, the two side by side in one program. The same object for the same
    functions, so a second caller compiles nothing."""
    return _program(residual, jacobian)


@functools.lru_cache(maxsize=32)
def _program(residual, jacobian):
    """``compiled``'s program, cached on both arguments (given by position or not)."""
    if jacobian is not None:
        return jax.jit(lambda theta, *args: (residual(theta, *args), jacobian(theta, *args)))

    def twice(theta, *args):
        r = residual(theta, *args)
        return r, r

    pushforward = jax.jacfwd(twice, has_aux=True)
    return jax.jit(lambda theta, *args: pushforward(theta, *args)[::-1])


def marginal(fit: Fit, names) -> Fit:
    """The ``Fit`` of the parameters ``names`` alone (in that order), the others (nuisance
    parameters, e.g. initial states) marginalised: the sub-vectors and the covariance's
    sub-block (a Gaussian's marginal); ``residual_rms``, ``s2``, counts and status kept,
    ``singular_values`` those of the whole problem."""
    idx = [fit.names.index(n) for n in names]
    sub = np.ix_(idx, idx)
    return fit._replace(
        names=tuple(names), theta=fit.theta[idx], std=fit.std[idx], interval=fit.interval[idx],
        covariance=fit.covariance[sub], correlation=fit.correlation[sub],
        identifiable=fit.identifiable[idx],
        unidentifiable=tuple(n for n in names if n in fit.unidentifiable),
        relative_std=fit.relative_std[idx], robust_relative_std=fit.robust_relative_std[idx])


def block_jackknife(J, r, blocks, rcond: float = RCOND) -> np.ndarray:
    """(p, p) the delete-one-block jackknife covariance of the least-squares solution with
    Jacobian ``J`` (m, p) and residual ``r`` (m,) (module doc); its rows and columns inf for
    parameters the other blocks cannot determine without one of them."""
    A = J.T @ J
    floor = rcond * max(np.linalg.svd(J, compute_uv=False)[0], np.finfo(float).tiny)
    deltas, lost = [], np.zeros(J.shape[1], bool)
    for g in np.unique(blocks):
        rows = blocks == g
        _, sigma, vt = np.linalg.svd(J[~rows], full_matrices=False)
        good = sigma > floor
        lost |= np.any(np.abs(vt[~good]) > np.sqrt(rcond), axis=0)
        deltas.append(np.linalg.lstsq(A - J[rows].T @ J[rows], J[rows].T @ r[rows],
                                      rcond=None)[0])
    deltas = np.array(deltas)
    centred = deltas - deltas.mean(axis=0)
    cov = (len(deltas) - 1) / len(deltas) * centred.T @ centred
    cov[lost, :] = np.inf
    cov[:, lost] = np.inf
    return cov


def _uncertainty(names, theta, r, J, scale, level, max_relative_std, rcond, blocks=None, *,
                 evaluations, converged, message) -> Fit:
    """The Gauss-Newton (or, with ``blocks``, the jackknife) covariance, the identifiability
    rule and the intervals (module)."""
    m, p = J.shape
    s2 = float(r @ r) / (m - p)
    Js = J * scale[None, :]
    _, sigma, vt = np.linalg.svd(Js, full_matrices=False)
    floor = max(sigma[0], np.finfo(float).tiny) * rcond
    rel = np.sqrt(s2 * np.sum((vt.T / np.maximum(sigma, floor)[None, :]) ** 2, axis=1))
    ok = rel <= max_relative_std
    cov = np.full((p, p), np.nan)
    if ok.any():
        idx = np.flatnonzero(ok)
        _, sig_i, vt_i = np.linalg.svd(Js[:, idx], full_matrices=False)
        inverse = (vt_i.T / sig_i**2) @ vt_i  # (J_s^T J_s)^-1 on the identifiable set
        cov_s = inverse * s2 if blocks is None else block_jackknife(Js[:, idx], r, blocks, rcond)
        cov[np.ix_(idx, idx)] = cov_s * np.outer(scale[idx], scale[idx])
    std = np.where(ok, np.sqrt(np.where(ok, np.diag(cov), 1.0)), np.inf)
    with np.errstate(invalid="ignore"):
        corr = cov / np.outer(std, std)
    corr[~ok, :] = np.nan
    corr[:, ~ok] = np.nan
    dof = m - p if blocks is None else np.unique(blocks).size - 1
    t = float(scipy.stats.t.ppf(0.5 * (1.0 + level), dof))
    half = np.where(ok, t * np.where(ok, std, 0.0), np.inf)
    interval = np.stack([theta - half, theta + half], axis=1)
    return Fit(
        names=tuple(names), theta=theta, std=std, interval=interval, covariance=cov,
        correlation=corr, identifiable=ok,
        unidentifiable=tuple(n for n, good in zip(names, ok) if not good),
        relative_std=rel, singular_values=sigma, residual_rms=float(np.sqrt(r @ r / m)),
        s2=s2, n_residuals=int(m), evaluations=int(evaluations), converged=converged,
        message=message, level=float(level),
        covariance_kind="gauss-newton" if blocks is None else "block-jackknife",
        n_blocks=0 if blocks is None else int(np.unique(blocks).size),
        robust_relative_std=std / scale,
    )
