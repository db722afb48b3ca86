"""NN: computed torque + PID + RBF compensator, Sec. 3.2 (3.31)-(3.54).

With the transformed model (2.42)-(2.43), ``M_I = M J``, ``C_I = M J_dot + C J`` (J = J_I^b):

    tau_1 = M_I (zeta_dd_d + K_D e_dot + K_P e + K_I int e) + C_I zeta_dot + D + G   (3.33)
    tau_2 = M_I W^T h(x),   x = [int e; e; e_dot]  (27)                         (3.39), (3.46)
    W_dot = gamma h x^T P F,   P E + E^T P = -Q                                  (3.54), (3.50)

``e = zeta_d - zeta`` (3.34). ``C_I zeta_dot = M J_dot zeta_dot + C xi``, so tau is
``M (J a + J_dot zeta_dot) + h_bias(zeta, xi)`` with ``a`` the commanded acceleration and
``h_bias = C xi + D + G`` from the nominal model: one inverse-dynamics (RNEA) pass,
``dynamics.nominal.nominal_torque``, with ``J a``, ``J_dot zeta_dot`` in closed form. P is
block-wise from the gains (one 3x3 block per coordinate, SPEC section 5); the law needs its
last rows only, in closed form (``lyapunov.pid_lyapunov_last_row``), differentiably.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from jaxuvms.control.interface import (
    Controller,
    velocity_transform_rate_times,
    velocity_transform_times,
    zeta_rate,
)
from jaxuvms.control.lyapunov import pid_lyapunov_last_row
from jaxuvms.control.rbf import rbf_features, rbf_output
from jaxuvms.dynamics.nominal import nominal_torque


@chex.dataclass(frozen=True, mappable_dataclass=False)
class NNParams:
    """Gains of (3.90)-(3.91); every field a float leaf (tunable)."""

    k_p: jax.Array  # (9,) diagonal of K_P
    k_d: jax.Array  # (9,) diagonal of K_D
    k_i: jax.Array  # (9,) diagonal of K_I
    q: jax.Array  # () Q = q I_27, (3.50)
    gamma: jax.Array  # () adaptation rate, (3.54)
    w0: jax.Array  # () initial value of every weight
    rbf_centres: jax.Array  # (5,) c_j = level_j * 1_27, (3.90)
    rbf_widths: jax.Array  # (5,) b_j


@chex.dataclass(frozen=True, mappable_dataclass=False)
class NNState:
    int_e: jax.Array  # (9,) integral of e
    weights: jax.Array  # (5, 9) W


def default_params(dtype=None) -> NNParams:
    """The dissertation's values (3.90)-(3.91)."""
    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return NNParams(
        k_p=f([250.0, 250.0, 250.0, 100.0, 100.0, 100.0, 250.0, 250.0, 250.0]),
        k_d=f([50.0] * 7 + [100.0, 100.0]),
        k_i=f([50.0] * 7 + [100.0, 100.0]),
        q=f(200.0),
        gamma=f(50.0),
        w0=f(0.1),
        rbf_centres=f([-2.0, -1.0, 0.0, 1.0, 2.0]),
        rbf_widths=f([1.0] * 5),
    )


def init(params: NNParams) -> NNState:
    """Zero integral; W = w0 * 1_{5x9} (Sec. 3.4.3 B)."""
    return NNState(int_e=jnp.zeros(9, params.k_p.dtype),
                   weights=jnp.full((params.rbf_centres.shape[0], 9), params.w0))


def error_state(int_e, e, e_dot):
    """x = [int e; e; e_dot] (3.36), (27,)."""
    return jnp.concatenate([int_e, e, e_dot])


def lyapunov_feedback(params: NNParams, int_e, e, e_dot):
    """``F^T P x`` (9,): row 3 of each coordinate's P block times its (int e, e, e_dot)."""
    row = pid_lyapunov_last_row(params.k_i, params.k_p, params.k_d, params.q)
    return row[:, 0] * int_e + row[:, 1] * e + row[:, 2] * e_dot


def weight_rate(params: NNParams, h, ptf_x):
    """(3.54): ``W_dot = gamma h (x^T P F)``, (5, 9)."""
    return params.gamma * jnp.outer(h, ptf_x)


def commanded_acceleration(params: NNParams, reference, int_e, e, e_dot, f_hat):
    """``zeta_dd_d + K_D e_dot + K_P e + K_I int e + f_hat`` (3.33), (3.39)."""
    return reference.acc + params.k_d * e_dot + params.k_p * e + params.k_i * int_e + f_hat


def update(params: NNParams, state: NNState, nominal, zeta, xi, reference, dt):
    """One sample of NN: ``(next state, tau)``."""
    zeta_dot = zeta_rate(zeta, xi)
    e = reference.pos - zeta  # (3.34)
    e_dot = reference.vel - zeta_dot
    h = rbf_features(error_state(state.int_e, e, e_dot), params.rbf_centres, params.rbf_widths)
    accel = commanded_acceleration(params, reference, state.int_e, e, e_dot,
                                   rbf_output(state.weights, h))  # (3.46)
    # (3.33) + (3.39) with (2.42)-(2.43): M (J a + J_dot zeta_dot) + C xi + D + G, one RNEA pass
    xi_dot = (velocity_transform_times(zeta, accel)
              + velocity_transform_rate_times(zeta, zeta_dot, zeta_dot))
    tau = nominal_torque(nominal, zeta, xi, xi, xi_dot)
    weights = state.weights + dt * weight_rate(
        params, h, lyapunov_feedback(params, state.int_e, e, e_dot))
    return NNState(int_e=state.int_e + dt * e, weights=weights), tau


NN = Controller("NN", default_params, init, update)
