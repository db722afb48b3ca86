"""The seed's ``UVMSParams`` entry points (``forward_dynamics``, ``step``: the generic dynamics
``chain`` on the seed model, ``model.as_model``) against the Jacobian reference path
(``M = sum J_i^T M_i J_i`` and ``h`` from the body Jacobians, ``dynamics``).

The reference is composed here from ``mass_matrix_and_bias``, ``end_effector_force``,
``cholesky_solve`` and ``kinematics.coordinate_rates``. Float64, tolerance 1e-12 relative to
the size of the compared quantity, on a parameter set with every hydrodynamic term switched
on and nothing symmetric by accident.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.dynamics import (
    State,
    end_effector_force,
    forward_dynamics,
    mass_matrix_and_bias,
    seed_uvms,
    step,
    updated,
)
from jaxuvms.dynamics import chain
from jaxuvms.dynamics.kinematics import coordinate_rates
from jaxuvms.dynamics.model import as_model
from jaxuvms.dynamics.spatial import cholesky_solve
from tests.conftest import random_state

TOL = 1e-12


def _general_params(rng):
    """Current, buoyancy offsets, full symmetric added-mass and rigid inertias, tilted base."""
    params = seed_uvms()
    added = np.asarray(params.added_mass).copy()
    inertia = np.asarray(params.inertia).copy()
    for i in range(4):
        a = rng.normal(size=(6, 6)) * 0.05 * (1.0 + added[i].max())
        added[i] += a @ a.T
        b = rng.normal(size=(3, 3)) * 0.005 * inertia[i].max()
        inertia[i] += 0.5 * (b + b.T)
    tilted = np.array([[0.0, 1.0, 0.0], [0.8, 0.0, -0.6], [-0.6, 0.0, -0.8]])
    return updated(params, added_mass=added, inertia=inertia, current=(0.2, -0.1, 0.05),
                   buoyancy_offset=rng.normal(size=(4, 3)) * 0.02, base_rotation=tilted,
                   base_position=(0.1, -0.05, -0.35))


def _reference_xi_dot(params, zeta, xi, tau, f_ee=None):
    mass, bias = mass_matrix_and_bias(params, zeta, xi)
    rhs = tau - bias
    if f_ee is not None:
        rhs = rhs + end_effector_force(params, zeta, f_ee)
    return cholesky_solve(mass, rhs)


@functools.partial(jax.jit, static_argnames=("method",))
def _reference_step(params, state, tau, dt, f_ee=None, method="rk4"):
    def f(s):
        return State(coordinate_rates(s.zeta, s.xi),
                     _reference_xi_dot(params, s.zeta, s.xi, tau, f_ee))

    if method == "semi_implicit_euler":
        xi = state.xi + dt * f(state).xi
        return State(state.zeta + dt * coordinate_rates(state.zeta, xi), xi)

    def axpy(a, d, s):
        return jax.tree_util.tree_map(lambda x, y: x + a * y, s, d)

    k1 = f(state)
    k2 = f(axpy(0.5 * dt, k1, state))
    k3 = f(axpy(0.5 * dt, k2, state))
    k4 = f(axpy(dt, k3, state))
    return jax.tree_util.tree_map(lambda x, a, b, c, d: x + dt / 6.0 * (a + 2 * b + 2 * c + d),
                                  state, k1, k2, k3, k4)


def _close(ours, ref, tol=TOL):
    ours, ref = np.asarray(ours), np.asarray(ref)
    np.testing.assert_allclose(ours, ref, rtol=0, atol=tol * max(1.0, np.abs(ref).max()))


@pytest.mark.parametrize("which", ["seed", "general"])
def test_mass_matrix_bias_and_forward_dynamics_match_reference(which, rng):
    params = updated(seed_uvms(), current=(0.2, 0.0, 0.0)) if which == "seed" \
        else _general_params(rng)
    for _ in range(8):
        zeta, xi = map(jnp.asarray, random_state(rng, 1.0, 1.0))
        tau = jnp.asarray(rng.normal(size=9) * 20)
        f_ee = jnp.asarray(rng.normal(size=3) * 10)
        m_ref, h_ref = mass_matrix_and_bias(params, zeta, xi)
        m_rec, h_rec = chain.mass_matrix_and_bias(as_model(params), zeta, xi)
        _close(m_rec, m_ref)
        _close(h_rec, h_ref)
        _close(forward_dynamics(params, zeta, xi, tau), _reference_xi_dot(params, zeta, xi, tau))
        _close(forward_dynamics(params, zeta, xi, tau, f_ee),
               _reference_xi_dot(params, zeta, xi, tau, f_ee))


@pytest.mark.parametrize("method", ["rk4", "semi_implicit_euler"])
def test_step_matches_reference_step(method, rng):
    params = _general_params(rng)
    for _ in range(4):
        zeta, xi = map(jnp.asarray, random_state(rng, 1.0, 1.0))
        state = State(zeta, xi)
        tau = jnp.asarray(rng.normal(size=9) * 20)
        f_ee = jnp.asarray(rng.normal(size=3) * 10)
        for force in (None, f_ee):
            ours = step(params, state, tau, 1e-3, force, method=method)
            ref = _reference_step(params, state, tau, 1e-3, force, method=method)
            _close(ours.zeta, ref.zeta)
            _close(ours.xi, ref.xi)


def test_step_gradient_matches_reference_for_every_parameter_field(rng):
    """d(scalar of one step)/d(every UVMSParams field) through both paths (semi-implicit
    Euler: one dynamics evaluation; RK4 gradients are checked on rollouts elsewhere).

    ``chain``'s derivative rule (``chain._xi_dot_jvp``: M^-1 (d tau - dID)) against
    autodiff through the reference's Cholesky solve. Inertias and added mass are symmetric
    (``validate``), so only the symmetric part of their gradients is defined: the reference
    solve reads M's lower triangle, the rule the full ``M a``, which split a gradient
    differently between the two triangles. ``base_rotation`` is a rotation: only derivatives
    along ``R S(w)`` are defined (off SO(3) the two paths are different functions of the
    matrix, ``R^T`` in one where the other has ``R^-1``), i.e. the skew part of ``R^T G``."""
    params = _general_params(rng)
    zeta, xi = map(jnp.asarray, random_state(rng, 1.0, 1.0))
    tau = jnp.asarray(rng.normal(size=9) * 20)
    weights = jnp.asarray(rng.normal(size=18))

    def loss(step_fn, p):
        s = step_fn(p, State(zeta, xi), tau, 1e-3, None, method="semi_implicit_euler")
        return jnp.concatenate([s.zeta, 1e3 * s.xi]) @ weights

    ours = jax.jit(jax.grad(lambda p: loss(step, p)))(params)
    ref = jax.jit(jax.grad(lambda p: loss(_reference_step, p)))(params)
    for name in ours.__dataclass_fields__:
        g, r = np.asarray(getattr(ours, name)), np.asarray(getattr(ref, name))
        assert np.all(np.isfinite(g)), name
        if name in ("inertia", "added_mass"):
            g, r = (0.5 * (x + np.swapaxes(x, -1, -2)) for x in (g, r))
        if name == "base_rotation":
            rot = np.asarray(params.base_rotation)
            g, r = (rot.T @ x - (rot.T @ x).T for x in (g, r))
        np.testing.assert_allclose(g, r, rtol=0, atol=1e-9 * max(1.0, np.abs(r).max()),
                                   err_msg=name)


def test_seed_model_of_the_params_gives_the_same_step_and_gradient(rng):
    """The seed ``Model`` of ``as_model`` (what rollouts pass to ``step``, converted once) is the
    same plant: one step equal bit for bit, and the gradient through the conversion equals the
    gradient with respect to the ``UVMSParams`` arrays."""
    params = _general_params(rng)
    model = as_model(params)
    assert as_model(model) is model
    state = State(*map(jnp.asarray, random_state(rng, 1.0, 1.0)))
    tau = jnp.asarray(rng.normal(size=9) * 20)
    a, b = step(params, state, tau), step(model, state, tau)
    np.testing.assert_array_equal(a.zeta, b.zeta)
    np.testing.assert_array_equal(a.xi, b.xi)

    def loss(p, convert):
        s = step(as_model(p) if convert else p, state, tau, method="semi_implicit_euler")
        return jnp.sum(s.xi ** 2)

    g_arrays = jax.grad(loss)(params, False)
    g_model = jax.grad(loss)(params, True)
    for name in params.__dataclass_fields__:
        np.testing.assert_allclose(getattr(g_model, name), getattr(g_arrays, name),
                                   rtol=1e-12, atol=1e-15, err_msg=name)


def test_step_runs_on_leading_batch_axes_and_under_vmap(rng):
    params = _general_params(rng)
    zeta = jnp.asarray(rng.uniform(-0.5, 0.5, (5, 9)))
    xi = jnp.asarray(rng.normal(size=(5, 9)))
    tau = jnp.asarray(rng.normal(size=(5, 9)))
    batched = step(params, State(zeta, xi), tau)
    mapped = jax.vmap(lambda z, x, t: step(params, State(z, x), t))(zeta, xi, tau)
    _close(batched.zeta, mapped.zeta)
    _close(batched.xi, mapped.xi)


def test_forward_dynamics_derivatives_match_reference(rng):
    """The rule ``d xi_dot = M^-1 (d tau - dID)`` against forward and reverse mode through the
    reference's ``cholesky_solve(M, tau + J_e^T f_ee - h)``, in the state, input and force
    (and with one argument unperturbed: the symbolic-zero branches)."""
    params = _general_params(rng)
    zeta, xi = map(jnp.asarray, random_state(rng, 1.0, 1.0))
    tau = jnp.asarray(rng.normal(size=9) * 20)
    f_ee = jnp.asarray(rng.normal(size=3) * 10)
    args = (zeta, xi, tau, f_ee)
    ours = lambda *a: forward_dynamics(params, *a)  # noqa: E731
    ref = lambda *a: _reference_xi_dot(params, *a)  # noqa: E731
    tangents = tuple(jnp.asarray(rng.normal(size=x.shape)) for x in args)
    _close(jax.jvp(ours, args, tangents)[1], jax.jvp(ref, args, tangents)[1], 1e-10)
    w = jnp.asarray(rng.normal(size=9))
    for argnums in ((0, 1, 2, 3), (1,), (2,)):
        g = jax.grad(lambda *a: w @ ours(*a), argnums)(*args)
        r = jax.grad(lambda *a: w @ ref(*a), argnums)(*args)
        for x, y in zip(g, r):
            _close(x, y, 1e-10)
