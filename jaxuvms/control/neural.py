"""NN: computed torque + PID + RBF compensator, Sec. 3.2 (3.31)-(3.54).

With the transformed model (2.42)-(2.43), ``M_I = M J``, ``C_I = M J_dot + C J`` (J = J_I^b):

    tau_1 = M_I (zeta_dd_d + K_D e_dot + K_P e + K_I int e) + C_I zeta_dot + D + G   (3.33)
    tau_2 = M_I W^T h(x),   x = [int e; e; e_dot]  (27)                         (3.39), (3.46)
    W_dot = gamma h x^T P F,   P E + E^T P = -Q                                  (3.54), (3.50)

``e = zeta_d - zeta`` (3.34). ``C_I zeta_dot = M J_dot zeta_dot + C xi``, so tau is
``M (J a + J_dot zeta_dot) + h_bias(zeta, xi)`` with ``a`` the commanded acceleration and
``h_bias = C xi + D + G`` from the nominal model: one inverse-dynamics (RNEA) pass,
``model_terms.nominal_torque`` (the RNEA of ``dynamics.chain``), with ``J a``,
``J_dot zeta_dot`` in closed form (on a floating base's six coordinates; identity on the
joints and for a fixed base). P is
block-wise from the gains (one 3x3 block per coordinate, SPEC section 5); the law needs its
last rows only, in closed form (``lyapunov.pid_lyapunov_last_row``), differentiably.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from jaxuvms.control.interface import Controller
from jaxuvms.control.lyapunov import pid_lyapunov_last_row
from jaxuvms.control.model_terms import (
    is_model,
    nominal_torque,
    seed_per_coordinate,
    velocity_transform_rate_times,
    velocity_transform_times,
    zeta_rate,
)
from jaxuvms.control.rbf import rbf_features, rbf_output


@chex.dataclass(frozen=True, mappable_dataclass=False)
class NNParams:
    """Gains of (3.90)-(3.91); every field a float leaf (tunable)."""

    k_p: jax.Array  # (n_dof,) diagonal of K_P, 1/s^2
    k_d: jax.Array  # (n_dof,) diagonal of K_D, 1/s
    k_i: jax.Array  # (n_dof,) diagonal of K_I, 1/s^3
    q: jax.Array  # () Q = q I_(3 n_dof), (3.50)
    gamma: jax.Array  # () adaptation rate, (3.54)
    w0: jax.Array  # () initial value of every weight
    rbf_centres: jax.Array  # (5,) c_j = level_j * 1_(3 n_dof), (3.90)
    rbf_widths: jax.Array  # (5,) b_j


@chex.dataclass(frozen=True, mappable_dataclass=False)
class NNState:
    int_e: jax.Array  # (n_dof,) integral of e
    weights: jax.Array  # (5, n_dof) W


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


def params_for(model, dtype=None) -> NNParams:
    """Defaults of NN for any ``model`` (the seed's ``UVMSParams``: ``default_params``).

    Rule: NN is computed torque, the nominal model's ``M_I`` multiplies every gain (3.33),
    (3.39), so all its gains are rates of the error dynamics (``K_P`` 1/s^2, ``K_D`` 1/s,
    ``K_I`` 1/s^3; ``Q``, ``gamma`` and the RBF of an acceleration-like compensator) and are
    kept: a floating base's six coordinates take the seed vehicle's (3.90), every joint the
    median of the seed's three joint values (``model_terms.seed_per_coordinate``: K_P 250,
    K_D 100, K_I 100). The RBF network has 3 n_dof inputs and n_dof outputs.
    """
    if not is_model(model):
        return default_params(dtype)
    seed = default_params(dtype or model.params.mass.dtype)
    return seed.replace(**{name: seed_per_coordinate(model, getattr(seed, name))
                           for name in ("k_p", "k_d", "k_i")})


def init(params: NNParams) -> NNState:
    """Zero integral; W = w0 * 1_{5 x n_dof} (Sec. 3.4.3 B)."""
    return NNState(int_e=jnp.zeros_like(params.k_p),
                   weights=jnp.full((params.rbf_centres.shape[0], params.k_p.shape[-1]),
                                    params.w0))


def error_state(int_e, e, e_dot):
    """x = [int e; e; e_dot] (3.36), (3 n_dof,)."""
    return jnp.concatenate([int_e, e, e_dot])


def lyapunov_feedback(params: NNParams, int_e, e, e_dot):
    """``F^T P x`` (n_dof,): row 3 of each coordinate's P block times its (int e, e, e_dot)."""
    row = pid_lyapunov_last_row(params.k_i, params.k_p, params.k_d, params.q)
    return row[:, 0] * int_e + row[:, 1] * e + row[:, 2] * e_dot


def weight_rate(params: NNParams, h, ptf_x):
    """(3.54): ``W_dot = gamma h (x^T P F)``, (5, n_dof)."""
    return params.gamma * jnp.outer(h, ptf_x)


def commanded_acceleration(params: NNParams, reference, int_e, e, e_dot, f_hat):
    """``zeta_dd_d + K_D e_dot + K_P e + K_I int e + f_hat`` (3.33), (3.39)."""
    return reference.acc + params.k_d * e_dot + params.k_p * e + params.k_i * int_e + f_hat


def update(params: NNParams, state: NNState, nominal, zeta, xi, reference, dt):
    """One sample of NN: ``(next state, tau)``."""
    zeta_dot = zeta_rate(nominal, zeta, xi)
    e = reference.pos - zeta  # (3.34)
    e_dot = reference.vel - zeta_dot
    h = rbf_features(error_state(state.int_e, e, e_dot), params.rbf_centres, params.rbf_widths)
    accel = commanded_acceleration(params, reference, state.int_e, e, e_dot,
                                   rbf_output(state.weights, h))  # (3.46)
    # (3.33) + (3.39) with (2.42)-(2.43): M (J a + J_dot zeta_dot) + C xi + D + G, one RNEA pass
    xi_dot = (velocity_transform_times(nominal, zeta, accel)
              + velocity_transform_rate_times(nominal, zeta, zeta_dot, zeta_dot))
    tau = nominal_torque(nominal, zeta, xi, xi, xi_dot)
    weights = state.weights + dt * weight_rate(
        params, h, lyapunov_feedback(params, state.int_e, e, e_dot))
    return NNState(int_e=state.int_e + dt * e, weights=weights), tau


NN = Controller("NN", default_params, init, update, params_for)
