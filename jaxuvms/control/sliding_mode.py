"""DL: adaptive dual integral sliding mode control with an RBF compensator, Sec. 3.3 (3.59)-(3.84).

Outer (position) loop, ``e = zeta_d - zeta`` (3.75):

    s_w = e + k_w int e                                                        (3.76)
    omega_dw = zeta_d_dot + k_w e + rho_w sat(s_w, c_w),  omega_d = J_I^b omega_dw  (3.79), (3.81)

Inner (velocity) loop, with the SPEC correction of (3.60): ``omega_e = omega_d - xi``:

    s_n = omega_e + k_n int omega_e                                            (3.61)
    tau = M (omega_d_dot + k_n omega_e) + C xi + D + G + C s_n + mu s_n        (3.65)
          + rho_n sign(s_n)                                                    (3.66)
          + W^T h([e; omega_e])                                                (3.67)
    W_dot = gamma h s_n^T                                                      (3.73)

``omega_d_dot`` is the exact time derivative of ``omega_d`` along the measured state (J_I^b and
its rate in closed form, forward mode through the saturation and the reference), not a finite
difference. The nominal-model terms of (3.65) are one RNEA pass (``model_terms.nominal_torque``:
a two-velocity RNEA of ``dynamics.chain``; ``J_I^b`` on a floating base's six coordinates
only). The
switching law is ``sign`` (``DL``, as printed) or ``tanh(s / eps)`` (``DL_SMOOTH``, for
gradients).
Default ``mu = 50``, not the printed 150, which limit-cycles at 1 kHz (SPEC section 5).
"""

from __future__ import annotations

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.control.interface import Controller
from jaxuvms.control.model_terms import (
    inertia_ratio,
    inner_loop_step,
    is_model,
    nominal_torque,
    seed_per_coordinate,
    velocity_transform_rate_times,
    velocity_transform_times,
    zeta_rate,
)
from jaxuvms.control.rbf import rbf_features, rbf_output
from jaxuvms.control.references import hold_and_sway, joint_task_initial_zeta
from jaxuvms.dynamics import DEFAULT_DT, seed_uvms

PRINTED_MU = 150.0
PERIOD_SAMPLES = 128  # poses per period of the reference that params_for's rule looks at
MU_STEP_BOUND = 0.9  # params_for keeps dt lambda_max(M^-1 diag(mu)) at most this


@chex.dataclass(frozen=True, mappable_dataclass=False)
class DLParams:
    """Gains of Sec. 3.4.3 C; every field a float leaf (tunable)."""

    k_n: jax.Array  # (n_dof,) diagonal of k_n, (3.61), 1/s
    mu: jax.Array  # () or (n_dof,) (3.65), N/(m/s) and N m/(rad/s)
    rho_n: jax.Array  # () or (n_dof,) (3.66), N and N m
    k_w: jax.Array  # (n_dof,) diagonal of k_w, (3.76), 1/s
    rho_w: jax.Array  # () (3.81)
    c_w: jax.Array  # () saturation width, (3.82)
    gamma: jax.Array  # () or (n_dof,) adaptation rate, (3.73)
    w0: jax.Array  # () initial value of every weight (the text gives none)
    rbf_centres: jax.Array  # (5,) c_j = level_j * 1_(2 n_dof), (3.92)
    rbf_widths: jax.Array  # (5,) b_j
    eps: jax.Array  # () width of the tanh surrogate of sign (DL_SMOOTH only)


@chex.dataclass(frozen=True, mappable_dataclass=False)
class DLState:
    int_e: jax.Array  # (n_dof,) integral of e, (3.76)
    int_omega_e: jax.Array  # (n_dof,) integral of omega_e, (3.61)
    weights: jax.Array  # (5, n_dof) W


def default_params(dtype=None, mu: float = 50.0) -> DLParams:
    """Sec. 3.4.3 C with ``mu = 50`` (SPEC section 5); pass ``mu=PRINTED_MU`` for the text's."""
    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return DLParams(
        k_n=f([1.0] * 9),
        mu=f(mu),
        rho_n=f(1.5),
        k_w=f([1.0] * 9),
        rho_w=f(1.0),
        c_w=f(0.003),
        gamma=f(2.0),
        w0=f(0.0),
        rbf_centres=f([-2.0, -1.0, 0.0, 1.0, 2.0]),
        rbf_widths=f([3.0] * 5),
        eps=f(0.01),
    )


def period_poses(reference, dtype, samples: int = PERIOD_SAMPLES) -> jax.Array:
    """``zeta_d`` (samples, n_dof) of ``reference`` (a ``references.HoldAndSway``) at
    ``samples`` evenly spaced steps of ``DEFAULT_DT`` over one period ``2 pi / frequency``
    (20 s), the start included."""
    period = round(2.0 * math.pi / reference.frequency / DEFAULT_DT)
    ks = np.round(np.linspace(0, period, samples, endpoint=False)).astype(int)
    dt = jnp.asarray(DEFAULT_DT, dtype)
    return jax.vmap(lambda k: reference(k, dt).pos)(jnp.asarray(ks))


def params_for(model, dtype=None, zeta0=None, mu: float = 50.0) -> DLParams:
    """Defaults of DL for any ``model`` (the seed's ``UVMSParams``: ``default_params``).

    Rule: the rates of the two sliding surfaces ``k_w``, ``k_n`` (1/s), the outer loop's
    ``rho_w``, ``c_w`` (velocities), ``w0`` (zero), the RBF sets and ``eps`` are the seed's
    (Sec. 3.4.3 C; the per-coordinate ones through ``model_terms.seed_per_coordinate``). The
    inner loop's force-like gains ``mu`` (N/(m/s), a damping on s_n), ``rho_n`` (N, the
    switching amplitude) and ``gamma`` (the rate of the RBF force W^T h, (3.73)) become per
    coordinate, the seed's value times the ratio of the model's smallest effective inertia
    ``1 / (M^-1)_kk`` along one period of ``references.hold_and_sway(model, zeta0)`` (``zeta0``
    concrete, default zeros) to the seed's smallest along one period of its joint task (3.85)
    (``model_terms.inertia_ratio``, which says why not ``M_kk`` and how the seed's joints are
    paired with the model's; ``PERIOD_SAMPLES`` poses each, ``period_poses``): so that each
    coordinate's own pole of ``M s_n_dot = -mu s_n - ...`` (3.65), ``mu_k (M^-1)_kk``, is at
    the task's worst pose the seed's at its worst (the effective inertia of a joint varies
    with the arm's pose, ~20-fold for the first joint of ``bluerov2-alpha5``), not only at
    the start. Then ``mu`` alone is scaled down by one common factor where needed so that
    ``dt lambda_max(M(zeta)^-1 diag(mu))`` (``model_terms.inner_loop_step``, dt =
    ``DEFAULT_DT``) is at most ``MU_STEP_BOUND`` = 0.9 at every sampled pose: the coupling of
    the coordinates can make the fastest pole faster than every coordinate's own; below 1 the
    explicit inner loop decays monotonically (``jaxuvms.studies.tuning``, "DL"), and the 10%
    margin covers the poses between the samples. The seed's scalar ``mu = 50`` along its own
    task reaches 0.68; on ``seed-uvms`` started at ``joint_task_initial_zeta`` the vehicle's
    six gains are the seed's (ratio 1 up to rounding).
    """
    if not is_model(model):
        return default_params(dtype, mu)
    dtype = dtype or model.params.mass.dtype
    seed = default_params(dtype, mu)
    poses = period_poses(hold_and_sway(model, None if zeta0 is None else np.asarray(zeta0)),
                         dtype)
    seed_start = np.asarray(joint_task_initial_zeta(np.float64))
    seed_poses = period_poses(hold_and_sway(seed_uvms(dtype), seed_start), dtype)
    ratio = inertia_ratio(model, poses, seed_poses)
    mu_k = seed.mu * ratio
    step = inner_loop_step(model, poses, mu_k, DEFAULT_DT)
    cast = lambda x: jnp.asarray(x, dtype)  # noqa: E731  (the model's numbers may be wider)
    return seed.replace(k_n=seed_per_coordinate(model, seed.k_n),
                        k_w=seed_per_coordinate(model, seed.k_w),
                        mu=cast(mu_k * jnp.minimum(1.0, MU_STEP_BOUND / step)),
                        rho_n=cast(seed.rho_n * ratio), gamma=cast(seed.gamma * ratio))


def init(params: DLParams) -> DLState:
    zeros = jnp.zeros_like(params.k_n)
    return DLState(int_e=zeros, int_omega_e=zeros,
                   weights=jnp.full((params.rbf_centres.shape[0], params.k_n.shape[-1]),
                                    params.w0))


def sat(s, c):
    """(3.82): ``s / c`` inside ``|s| <= c``, ``sign(s)`` outside."""
    return jnp.clip(s / c, -1.0, 1.0)


def outer_velocity(params: DLParams, zeta, int_e, zeta_d, zeta_d_dot):
    """``omega_dw = zeta_d_dot + k_w e + rho_w sat(s_w, c_w)``, (3.76), (3.79)."""
    e = zeta_d - zeta
    s_w = e + params.k_w * int_e
    return zeta_d_dot + params.k_w * e + params.rho_w * sat(s_w, params.c_w)


def desired_velocity(params: DLParams, zeta, int_e, zeta_d, zeta_d_dot, nominal=None):
    """``omega_d = J_I^b omega_dw`` (3.81); ``nominal`` gives the model's kind (None: the
    seed's)."""
    return velocity_transform_times(nominal, zeta,
                                    outer_velocity(params, zeta, int_e, zeta_d, zeta_d_dot))


def desired_velocity_and_rate(params: DLParams, zeta, zeta_dot, int_e, reference, nominal=None):
    """``omega_d`` and its exact time derivative (d(int e)/dt = e, d zeta_d/dt = zeta_d_dot):
    ``J omega_dw_dot + J_dot omega_dw``, with ``omega_dw_dot`` by forward mode and ``J``,
    ``J_dot`` in closed form."""
    e = reference.pos - zeta
    omega_dw, omega_dw_dot = jax.jvp(
        lambda z, i, p, v: outer_velocity(params, z, i, p, v),
        (zeta, int_e, reference.pos, reference.vel),
        (zeta_dot, e, reference.vel, reference.acc),
    )
    return (velocity_transform_times(nominal, zeta, omega_dw),
            velocity_transform_times(nominal, zeta, omega_dw_dot)
            + velocity_transform_rate_times(nominal, zeta, zeta_dot, omega_dw))


def sign_switch(s, eps):
    """``sign(s)`` (3.66) as printed; ``eps`` unused."""
    del eps
    return jnp.sign(s)


def tanh_switch(s, eps):
    """Smooth surrogate of ``sign(s)``: ``tanh(s / eps)``."""
    return jnp.tanh(s / eps)


def inner_control_law(params: DLParams, nominal, zeta, xi, omega_d_dot, omega_e, s_n, switch,
                      compensation):
    """tau = tau_1 + tau_2 + tau_3, (3.64)-(3.67)."""
    # (3.65): M (omega_d_dot + k_n omega_e) + C xi + D + G + C s_n + mu s_n, where
    # C xi + C s_n = C (xi + s_n): one RNEA pass (model_terms.nominal_torque), no M or C formed
    tau1 = nominal_torque(nominal, zeta, xi, xi + s_n,
                          omega_d_dot + params.k_n * omega_e) + params.mu * s_n
    tau2 = params.rho_n * switch(s_n, params.eps)  # (3.66)
    return tau1 + tau2 + compensation  # (3.67)


def weight_rate(params: DLParams, h, s_n):
    """(3.73): ``W_hat_dot = gamma h s_n^T``, (5, n_dof)."""
    return params.gamma * jnp.outer(h, s_n)


def make_update(switch):
    """The DL update with a given switching function (``sign_switch`` or ``tanh_switch``)."""

    def update(params: DLParams, state: DLState, nominal, zeta, xi, reference, dt):
        """One sample of DL: ``(next state, tau)``."""
        zeta_dot = zeta_rate(nominal, zeta, xi)
        e = reference.pos - zeta
        omega_d, omega_d_dot = desired_velocity_and_rate(params, zeta, zeta_dot, state.int_e,
                                                         reference, nominal)
        omega_e = omega_d - xi  # (3.60), corrected (SPEC section 5)
        s_n = omega_e + params.k_n * state.int_omega_e  # (3.61)
        h = rbf_features(jnp.concatenate([e, omega_e]), params.rbf_centres, params.rbf_widths)
        tau = inner_control_law(params, nominal, zeta, xi, omega_d_dot, omega_e, s_n, switch,
                                rbf_output(state.weights, h))
        next_state = DLState(
            int_e=state.int_e + dt * e,
            int_omega_e=state.int_omega_e + dt * omega_e,
            weights=state.weights + dt * weight_rate(params, h, s_n),
        )
        return next_state, tau

    return update


DL = Controller("DL", default_params, init, make_update(sign_switch), params_for)
DL_SMOOTH = Controller("DL_SMOOTH", default_params, init, make_update(tanh_switch), params_for)
