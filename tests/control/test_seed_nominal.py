"""The controllers on the seed's ``UVMSParams`` (``chain``'s RNEA in scalar form, closed-form
J_I^b and its rate, closed-form Lyapunov row) against the laws written on the Jacobian
reference path: M and the bias from ``mass_matrix_and_bias``, C from ``coriolis_matrix``, J
and J_dot from ``velocity_transform`` and ``jax.jvp``, P from the Kronecker-product Lyapunov
solve. 1e-12."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.control import neural, sliding_mode
from jaxuvms.control.lyapunov import pid_lyapunov_blocks, pid_lyapunov_last_row
from jaxuvms.control.rbf import rbf_features, rbf_output
from jaxuvms.control.references import Reference
from jaxuvms.dynamics import coriolis_matrix, mass_matrix_and_bias, velocity_transform
from jaxuvms.dynamics.kinematics import coordinate_rates
from tests.conftest import random_state
from tests.dynamics.test_seed_path import _general_params

TOL = 1e-12


def _reference(rng):
    return Reference(*(jnp.asarray(rng.normal(size=9) * 0.3) for _ in range(3)))


def _close(a, b, tol=TOL):
    scale = max(float(jnp.max(jnp.abs(b))), 1.0)
    np.testing.assert_allclose(a, b, rtol=0, atol=tol * scale)


def _nn_tau_reference(params, state, nominal, zeta, xi, ref):
    """(3.33) + (3.39) on the Jacobian path, as the law was first written."""
    zeta_dot = coordinate_rates(zeta, xi)
    e, e_dot = ref.pos - zeta, ref.vel - zeta_dot
    h = rbf_features(neural.error_state(state.int_e, e, e_dot), params.rbf_centres,
                     params.rbf_widths)
    accel = neural.commanded_acceleration(params, ref, state.int_e, e, e_dot,
                                          rbf_output(state.weights, h))
    jac, jac_dot = jax.jvp(velocity_transform, (zeta,), (zeta_dot,))
    mass, bias = mass_matrix_and_bias(nominal, zeta, xi)
    return mass @ (jac @ accel + jac_dot @ zeta_dot) + bias


def _dl_tau_reference(params, state, nominal, zeta, xi, ref, switch):
    """(3.65)-(3.67) on the Jacobian path, ``omega_d_dot`` by forward mode through J_I^b."""
    zeta_dot = coordinate_rates(zeta, xi)
    e = ref.pos - zeta

    def omega_d(z, i, p, v):
        return velocity_transform(z) @ sliding_mode.outer_velocity(params, z, i, p, v)

    od, od_dot = jax.jvp(omega_d, (zeta, state.int_e, ref.pos, ref.vel),
                         (zeta_dot, e, ref.vel, ref.acc))
    omega_e = od - xi
    s_n = omega_e + params.k_n * state.int_omega_e
    h = rbf_features(jnp.concatenate([e, omega_e]), params.rbf_centres, params.rbf_widths)
    mass, bias = mass_matrix_and_bias(nominal, zeta, xi)
    return (mass @ (od_dot + params.k_n * omega_e) + bias
            + coriolis_matrix(nominal, zeta, xi) @ s_n + params.mu * s_n
            + params.rho_n * switch(s_n, params.eps) + rbf_output(state.weights, h))


def test_nn_update_matches_jacobian_path(rng):
    params = neural.default_params()
    nominal = _general_params(rng)
    for _ in range(3):
        zeta, xi = map(jnp.asarray, random_state(rng, 0.3, 0.3))
        ref = _reference(rng)
        state = neural.NNState(int_e=jnp.asarray(rng.normal(size=9) * 0.1),
                               weights=jnp.asarray(rng.normal(size=(5, 9))))
        _, tau = neural.update(params, state, nominal, zeta, xi, ref, 1e-3)
        _close(tau, _nn_tau_reference(params, state, nominal, zeta, xi, ref))


@pytest.mark.parametrize("switch", [sliding_mode.sign_switch, sliding_mode.tanh_switch])
def test_dl_update_matches_jacobian_path(rng, switch):
    params = sliding_mode.default_params()
    nominal = _general_params(rng)
    update = sliding_mode.make_update(switch)
    for _ in range(3):
        zeta, xi = map(jnp.asarray, random_state(rng, 0.3, 0.3))
        ref = _reference(rng)
        state = sliding_mode.DLState(int_e=jnp.asarray(rng.normal(size=9) * 0.01),
                                     int_omega_e=jnp.asarray(rng.normal(size=9) * 0.01),
                                     weights=jnp.asarray(rng.normal(size=(5, 9))))
        _, tau = update(params, state, nominal, zeta, xi, ref, 1e-3)
        _close(tau, _dl_tau_reference(params, state, nominal, zeta, xi, ref, switch))


def test_dl_gradient_matches_jacobian_path(rng):
    """d tau / d (gains, state): the fast law's reverse mode against the reference law's."""
    params = sliding_mode.default_params()
    nominal = _general_params(rng)
    zeta, xi = map(jnp.asarray, random_state(rng, 0.3, 0.3))
    ref = _reference(rng)
    state = sliding_mode.DLState(int_e=jnp.asarray(rng.normal(size=9) * 0.01),
                                 int_omega_e=jnp.asarray(rng.normal(size=9) * 0.01),
                                 weights=jnp.asarray(rng.normal(size=(5, 9))))
    w = jnp.asarray(rng.normal(size=9))
    update = sliding_mode.make_update(sliding_mode.tanh_switch)

    def fast(pr, z, x):
        return w @ update(pr, state, nominal, z, x, ref, 1e-3)[1]

    def slow(pr, z, x):
        return w @ _dl_tau_reference(pr, state, nominal, z, x, ref, sliding_mode.tanh_switch)

    g_fast = jax.grad(fast, argnums=(0, 1, 2))(params, zeta, xi)
    g_ref = jax.grad(slow, argnums=(0, 1, 2))(params, zeta, xi)
    for f, r in zip(jax.tree_util.tree_leaves(g_fast), jax.tree_util.tree_leaves(g_ref)):
        _close(f, r, 1e-10)


def test_lyapunov_last_row_matches_block_solve(rng):
    params = neural.default_params()
    gains = [params.k_i, params.k_p, params.k_d]
    gains = [g * jnp.asarray(rng.uniform(0.5, 2.0, 9)) for g in gains]
    row = pid_lyapunov_last_row(*gains, params.q)
    _close(row, pid_lyapunov_blocks(*gains, params.q)[:, 2, :])
    jac = jax.jacfwd(pid_lyapunov_last_row, argnums=(0, 1, 2, 3))(*gains, params.q)
    ref = jax.jacfwd(lambda *a: pid_lyapunov_blocks(*a)[:, 2, :], argnums=(0, 1, 2, 3))(
        *gains, params.q)
    for f, r in zip(jac, ref):
        _close(f, r, 1e-10)
