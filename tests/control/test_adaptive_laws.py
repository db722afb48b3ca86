"""The NN and DL adaptive laws against their Lyapunov arguments, on the real plant model.

Each test builds a plant that differs from the controller's nominal model by an unknown term of
exactly the form the RBF network can represent (``W*^T h``), evaluates the closed loop's
derivative through ``forward_dynamics`` and the controller's own ``update``, and checks that
the Lyapunov function's time derivative is what the dissertation's proof says once the adaptive
law cancels the cross term: (3.49)-(3.54) for NN, (3.69)-(3.74) for DL. A sign or transposition
error anywhere in the control law, the error state, P, or the weight update breaks the equality.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.control import neural, sliding_mode
from jaxuvms.control.lyapunov import pid_error_matrix, pid_lyapunov_blocks
from jaxuvms.control.rbf import rbf_features, rbf_output
from jaxuvms.control.references import Reference
from jaxuvms.dynamics import (
    coriolis_matrix,
    forward_dynamics,
    mass_matrix,
    seed_uvms,
    updated,
    velocity_transform,
)
from jaxuvms.dynamics.kinematics import coordinate_rates

from ..conftest import random_state


def _still_water():
    return updated(seed_uvms(), current=jnp.zeros(3))


def _random_reference(rng):
    return Reference(*(jnp.asarray(rng.normal(size=9) * s) for s in (0.3, 0.3, 0.3)))


def _full_from_blocks(blocks):
    """27x27 matrix in [int e; e; e_dot] order from nine 3x3 per-coordinate blocks."""
    full = np.zeros((27, 27))
    for i, b in enumerate(np.asarray(blocks)):
        idx = [i, 9 + i, 18 + i]
        full[np.ix_(idx, idx)] = b
    return full


def test_nn_lyapunov_derivative_is_minus_half_xqx(rng):
    """NN on a plant with an extra force ``d = -M J W*^T h``: ``V_dot = -x^T Q x / 2`` (3.53)-(3.54).

    With that plant the error state obeys (3.47), ``x_dot = E x - F W_tilde^T h``,
    ``W_tilde = W_hat - W*`` (3.48), and (3.54) cancels the cross term of (3.51).
    """
    params = neural.default_params()
    plant = _still_water()
    zeta, xi = map(jnp.asarray, random_state(rng, 0.3, 0.3))
    reference = _random_reference(rng)
    w_hat = jnp.asarray(rng.normal(size=(5, 9)))
    w_star = jnp.asarray(rng.normal(size=(5, 9)))
    state = neural.NNState(int_e=jnp.asarray(rng.normal(size=9) * 0.1), weights=w_hat)

    zeta_dot = coordinate_rates(zeta, xi)
    e, e_dot = reference.pos - zeta, reference.vel - zeta_dot
    x = neural.error_state(state.int_e, e, e_dot)
    h = rbf_features(x, params.rbf_centres, params.rbf_widths)

    next_state, tau = neural.update(params, state, plant, zeta, xi, reference, 1.0)
    jac = velocity_transform(zeta)
    d = -mass_matrix(plant, zeta) @ jac @ rbf_output(w_star, h)
    xi_dot = forward_dynamics(plant, zeta, xi, tau + d)
    # zeta_dd from xi = J zeta_dot: xi_dot = J zeta_dd + J_dot zeta_dot.
    _, jac_dot = jax.jvp(velocity_transform, (zeta,), (zeta_dot,))
    zeta_dd = jnp.linalg.solve(jac, xi_dot - jac_dot @ zeta_dot)
    x_dot = jnp.concatenate([e, e_dot, reference.acc - zeta_dd])

    p = _full_from_blocks(pid_lyapunov_blocks(params.k_i, params.k_p, params.k_d, params.q))
    w_hat_dot = next_state.weights - state.weights  # dt = 1: the rate of (3.54)
    w_tilde = w_hat - w_star
    v_dot = x @ p @ x_dot + jnp.sum(w_tilde * w_hat_dot) / params.gamma
    np.testing.assert_allclose(v_dot, -0.5 * params.q * x @ x, rtol=1e-8)
    # The cross term is there without adaptation: the law is what cancels it.
    residual = v_dot + 0.5 * params.q * x @ x
    assert abs(x @ p @ x_dot + 0.5 * params.q * x @ x) > 1e3 * abs(residual) + 1e-6


def test_nn_error_matrix_is_hurwitz_and_p_positive_definite():
    params = neural.default_params()
    e_blocks = jax.vmap(pid_error_matrix)(params.k_i, params.k_p, params.k_d)
    assert np.all(np.linalg.eigvals(np.asarray(e_blocks)).real < 0)
    p = pid_lyapunov_blocks(params.k_i, params.k_p, params.k_d, params.q)
    assert np.all(np.linalg.eigvalsh(np.asarray(p)) > 0)


@pytest.mark.parametrize("controller", ["DL", "DL_SMOOTH"])
def test_dl_lyapunov_derivative_matches_3_74(rng, controller):
    """DL on a plant with an extra force ``-W*^T h``: ``V_dot = -mu s^T s - rho_n s^T sign(s)``.

    (3.68)-(3.74) with ``W_tilde = W* - W_hat`` (3.73), ``V = s^T M s / 2 + |W_tilde|^2 / 2 gamma``
    (3.69) and ``M_dot - 2 C`` skew-symmetric. ``omega_d_dot`` is the exact derivative along the
    state, so the equality holds to rounding.
    """
    params = sliding_mode.default_params()
    switch = sliding_mode.sign_switch if controller == "DL" else sliding_mode.tanh_switch
    update = sliding_mode.make_update(switch)
    plant = _still_water()
    zeta, xi = map(jnp.asarray, random_state(rng, 0.3, 0.3))
    reference = _random_reference(rng)
    w_hat = jnp.asarray(rng.normal(size=(5, 9)))
    w_star = jnp.asarray(rng.normal(size=(5, 9)))
    state = sliding_mode.DLState(int_e=jnp.asarray(rng.normal(size=9) * 0.01),
                                 int_omega_e=jnp.asarray(rng.normal(size=9) * 0.01),
                                 weights=w_hat)

    zeta_dot = coordinate_rates(zeta, xi)
    e = reference.pos - zeta
    omega_d, omega_d_dot = sliding_mode.desired_velocity_and_rate(params, zeta, zeta_dot,
                                                                  state.int_e, reference)
    omega_e = omega_d - xi
    s = omega_e + params.k_n * state.int_omega_e
    h = rbf_features(jnp.concatenate([e, omega_e]), params.rbf_centres, params.rbf_widths)

    next_state, tau = update(params, state, plant, zeta, xi, reference, 1.0)
    xi_dot = forward_dynamics(plant, zeta, xi, tau - rbf_output(w_star, h))
    s_dot = omega_d_dot - xi_dot + params.k_n * omega_e  # (3.62)

    mass = mass_matrix(plant, zeta)
    _, mass_dot = jax.jvp(lambda z: mass_matrix(plant, z), (zeta,), (zeta_dot,))
    w_tilde_dot = -(next_state.weights - state.weights)  # (3.73), dt = 1
    v_dot = (0.5 * s @ mass_dot @ s + s @ mass @ s_dot
             + jnp.sum((w_star - w_hat) * w_tilde_dot) / params.gamma)
    expected = -params.mu * s @ s - params.rho_n * s @ switch(s, params.eps)
    np.testing.assert_allclose(v_dot, expected, rtol=1e-8)
    assert expected < 0
    cross = s @ rbf_output(w_star - w_hat, h)  # what (3.73) cancels
    assert abs(cross) > 1e3 * abs(v_dot - expected) + 1e-6


def test_dl_uses_the_nominal_coriolis_matrix_on_s():
    """The ``C s_n`` term of (3.65) is what makes the skew-symmetry argument work: check it is
    the C of ``coriolis_matrix`` (with C_A at the relative velocity) by toggling ``s_n``."""
    params = sliding_mode.default_params()
    plant = _still_water()
    zeta = jnp.asarray([0.1, -0.2, 0.3, 0.05, -0.04, 0.3, 0.2, 0.6, -0.4])
    xi = jnp.asarray([0.2, -0.1, 0.05, 0.1, -0.2, 0.05, 0.3, -0.2, 0.1])
    s_a, s_b = jnp.full(9, 0.1), jnp.zeros(9)
    kw = dict(params=params, nominal=plant, zeta=zeta, xi=xi, omega_d_dot=jnp.zeros(9),
              omega_e=jnp.zeros(9), switch=sliding_mode.tanh_switch, compensation=jnp.zeros(9))
    diff = (sliding_mode.inner_control_law(s_n=s_a, **kw)
            - sliding_mode.inner_control_law(s_n=s_b, **kw))
    expected = (coriolis_matrix(plant, zeta, xi) @ s_a + params.mu * s_a
                + params.rho_n * jnp.tanh(s_a / params.eps))
    np.testing.assert_allclose(diff, expected, rtol=1e-12, atol=1e-12)
