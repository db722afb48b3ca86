"""Task-space trajectory tracking of the end-effector, Sec. 4.2 (4.1)-(4.34).

With the controller's nominal model ``M xi_dot + H = tau`` (4.1), ``H = C xi + D + G``, the
end-effector position ``x_e`` (3, inertial) and ``x_e_dot = J xi`` (4.4), ``J`` (3x9):

    Lambda = (J M^-1 J^T)^-1                                              (4.6)
    e = x_d - x_e,  s = [int e; e; e_dot]                                 (4.7), (4.19)
    a = x_dd_d + K_v e_dot + K_p e + K_i int e + f_n,  f_n = W^T h(s)     (4.15), (4.17)
    W_dot = gamma h s^T P F,  P A + A^T P = -Q                            (4.27), (4.23)

and three ways of mapping the task-space command to ``tau`` (a static choice, one
``Controller`` each):

- ``TS`` (adopted, SPEC section 5): ``tau = H + J^T Lambda (a - J_dot xi) - N^T k_xi M xi``
  with ``N^T = I - J^T Lambda J M^-1``, i.e. (4.10)-(4.11) with ``tau_0 = H - k_xi M xi``: the
  whole of ``H`` (gravity included) is compensated, only the null-space motion is damped.
- ``TS_PRINTED`` (4.14), (4.17): ``tau = J^T F_E + k_xi J^T Lambda x_e_dot - k_xi M xi`` with
  ``F_E = Lambda a + Lambda (J M^-1 H - J_dot xi)``: ``tau_0 = -k_xi M xi`` (4.12) leaves the
  null-space part ``N^T H`` of gravity and buoyancy uncompensated.
- ``TS_JT`` (4.3), (4.17): ``tau = J^T F_E``, no null-space term (the unstable case, Fig. 4.2).

On the nominal model, ``J M^-1 N^T v = 0`` for every ``v``, so in every variant the task-space
error obeys (4.8)/(4.18) and only the null-space motion differs.

Null-space posture (not in the text; ``k_0``, zero in ``default_params``): ``tau_0`` may also
hold the posture of the first sample, ``tau_0 = H - M (k_xi xi + K_0 e_xi)`` in ``TS`` (and
``-M (k_xi xi + K_0 e_xi)`` in ``TS_PRINTED``) with ``e_xi`` the displacement from it in velocity
coordinates (``posture_acceleration``). The text's ``tau_0`` only damps the null space, so an
unmodelled constant force there (buoyancy, weight, the current) drives the vehicle at a
constant speed; ``params_for`` of a ``Model`` sets ``K_0`` by a stated rule. (4.31)-(4.32) are not used:
they count ``K_v`` twice (SPEC section 5). In (4.8)/(4.18) the uncertainty is ``J M^-1 delta``
(the text prints ``M^T``). The RBF network is the one of Sec. 3.2.2 ("a same neural network",
Sec. 4.2.2): centres ``-2..2`` on every input, widths 1; with Fig. 4.3's sizes only the centre
unit is active near zero error.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from jaxuvms.control.interface import Controller
from jaxuvms.control.lyapunov import pid_lyapunov_blocks
from jaxuvms.control.model_terms import (
    SEED_N_DOF,
    check_reaches,
    end_effector_jacobian,
    end_effector_jacobian_dot_xi,
    end_effector_position,
    is_model,
    mass_matrix_and_bias,
    n_base,
    n_dof,
    velocity_transform_times,
)
from jaxuvms.control.rbf import rbf_features, rbf_output

MAPPINGS = ("adopted", "printed", "plain")


@chex.dataclass(frozen=True, mappable_dataclass=False)
class TaskSpaceParams:
    """Gains of (4.35) and Sec. 4.2.4; every field a float leaf (tunable)."""

    k_p: jax.Array  # (3,) diagonal of K_p, 1/s^2
    k_v: jax.Array  # (3,) diagonal of K_v, 1/s
    k_i: jax.Array  # (3,) diagonal of K_i, 1/s^3
    k_xi: jax.Array  # () null-space damping k_xi of (4.12), 1/s
    k_0: jax.Array  # (n_dof,) null-space posture stiffness K_0 (diagonal), 1/s^2; 0: the text's
    q: jax.Array  # () Q = q I_9 of (4.23)
    gamma: jax.Array  # () adaptation rate of (4.27)
    w0: jax.Array  # () W(0) = w0 * eye(5, 3)
    rbf_centres: jax.Array  # (5,) scalar levels c_j (c_j = level_j * 1_9)
    rbf_widths: jax.Array  # (5,) b_j


@chex.dataclass(frozen=True, mappable_dataclass=False)
class TaskSpaceState:
    int_e: jax.Array  # (3,) integral of the end-effector error, m s
    weights: jax.Array  # (5, 3) W
    posture: jax.Array  # (n_dof,) zeta_0, the posture K_0 holds: zeta at the first sample
    posture_set: jax.Array  # () 1.0 once ``posture`` holds the first sample's zeta, else 0.0


def default_params(dtype=None) -> TaskSpaceParams:
    """The dissertation's values (4.35) and Sec. 4.2.4 (no posture term: ``K_0 = 0``)."""
    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return TaskSpaceParams(
        k_p=f([10.0, 10.0, 10.0]), k_v=f([5.0, 5.0, 5.0]), k_i=f([5.0, 5.0, 5.0]),
        k_xi=f(20.0), k_0=f([0.0] * SEED_N_DOF), q=f(100.0), gamma=f(20.0), w0=f(0.001),
        rbf_centres=f([-2.0, -1.0, 0.0, 1.0, 2.0]), rbf_widths=f([1.0] * 5),
    )


def params_for(model, dtype=None) -> TaskSpaceParams:
    """Defaults of TS, TS_PRINTED and TS_JT for any ``model`` (the seed's ``UVMSParams``:
    ``default_params``).

    Rule: every gain is a rate of the task-space error dynamics (4.18) (``K_p`` 1/s^2, ``K_v``
    1/s, ``K_i`` 1/s^3; ``k_xi`` 1/s, multiplying ``M xi``; ``Q``, ``gamma`` and the RBF of an
    acceleration-like compensator): ``Lambda`` and ``M`` carry the model's inertia, so the
    gains are kept, and the network's sizes (9 inputs, 3 outputs) are the task space's, not
    the model's. A ``Model`` without an arm is refused (``model_terms.check_reaches``).

    Posture (not in the text): on a ``Model`` the null space also holds the first sample's
    posture, ``K_0 = (k_xi^2 / 4) I`` (1/s^2, one entry per coordinate): with ``k_xi`` the
    null-space motion obeys ``e'' + k_xi e' + K_0 e = 0``, critically damped, both poles at
    ``-k_xi / 2``. With the text's damping alone an unmodelled constant force in the null
    space (a buoyancy error, the current) moves the vehicle at a constant speed ``a / k_xi``
    for the whole task, whatever the vehicle's size; with ``K_0`` it is held ``a / K_0`` off its
    start (``jaxuvms sweep --model bluerov2-alpha5 --task force``: README, "Your own UVMS"). The
    seed's ``UVMSParams`` keep the dissertation's law, ``K_0 = 0``."""
    check_reaches("model", model)
    if not is_model(model):
        return default_params(dtype)
    params = default_params(dtype or model.params.mass.dtype)
    k_0 = jnp.full(n_dof(model), 0.25 * params.k_xi ** 2, params.k_xi.dtype)
    return params.replace(k_0=k_0)


def init(params: TaskSpaceParams) -> TaskSpaceState:
    """Zero integral; ``W = w0 * eye(5, 3)`` (Sec. 4.2.4); the posture not yet set."""
    m, dtype = params.rbf_centres.shape[0], params.k_p.dtype
    return TaskSpaceState(int_e=jnp.zeros(3, dtype),
                          weights=params.w0 * jnp.eye(m, 3, dtype=dtype),
                          posture=jnp.zeros(params.k_0.shape, dtype),
                          posture_set=jnp.zeros((), dtype))


def posture_acceleration(params: TaskSpaceParams, state: TaskSpaceState, nominal, zeta):
    """``K_0 e_xi`` (n_dof,) and the posture held: ``e_xi = J_I^b(zeta) (zeta - zeta_0)``
    (2.12; the base's Euler-angle differences wrapped to [-pi, pi)), the displacement from the
    posture ``zeta_0`` in the velocity coordinates ``M`` acts on; ``zeta_0`` is ``zeta`` at the
    first sample (``state.posture_set``). Its sizes must be the model's (``k_0``: n_dof)."""
    if params.k_0.shape != (n_dof(nominal),):
        raise ValueError(f"k_0: must have one entry per coordinate of the nominal model "
                         f"({n_dof(nominal)}), got shape {params.k_0.shape} (params_for(model) "
                         "sizes it)")
    posture = jnp.where(state.posture_set > 0, state.posture, zeta)
    error = zeta - posture
    base = n_base(nominal)
    if base:
        angles = error[3:6]
        error = error.at[3:6].set(angles - 2.0 * jnp.pi * jnp.round(angles / (2.0 * jnp.pi)))
    return params.k_0 * velocity_transform_times(nominal, zeta, error), posture


class TaskSpaceTerms(NamedTuple):
    """The nominal model's task-space quantities at ``(zeta, xi)`` (n = n_dof, 9 for the
    seed)."""

    xi: jax.Array  # (n,) the measured velocities
    x: jax.Array  # (3,) end-effector position
    x_dot: jax.Array  # (3,) J xi
    jac: jax.Array  # (3, n) J
    jdot_xi: jax.Array  # (3,) J_dot xi
    mass: jax.Array  # (n, n) M
    bias: jax.Array  # (n,) H = C xi + D + G
    minv_jt: jax.Array  # (n, 3) M^-1 J^T
    lam: jax.Array  # (3, 3) Lambda


def operational_space_inertia(mass, jac):
    """``Lambda = (J M^-1 J^T)^-1`` (4.6) and ``M^-1 J^T``, by Cholesky solves (M is SPD)."""
    factor = jsl.cho_factor(mass)
    minv_jt = jsl.cho_solve(factor, jac.T)
    a = jac @ minv_jt
    a = 0.5 * (a + a.T)
    lam = jsl.cho_solve(jsl.cho_factor(a), jnp.eye(a.shape[0], dtype=a.dtype))
    return 0.5 * (lam + lam.T), minv_jt


def null_space_projector_transpose(jac, lam, minv_jt):
    """``N^T = I - J^T Lambda J M^-1`` (4.11) with ``J~ = M^-1 J^T Lambda`` (4.9).

    ``J M^-1 N^T = 0``: a torque ``N^T v`` never accelerates the end-effector (nominal model).
    """
    n = jac.shape[1]
    return jnp.eye(n, dtype=jac.dtype) - jac.T @ lam @ minv_jt.T


def task_space_terms(nominal, zeta, xi) -> TaskSpaceTerms:
    """Evaluate ``TaskSpaceTerms`` on the controller's ``nominal`` model (``UVMSParams`` or a
    ``Model``; one without an arm raises ``ValueError`` naming it, ``check_reaches``)."""
    check_reaches("nominal", nominal)
    jac = end_effector_jacobian(nominal, zeta)
    mass, bias = mass_matrix_and_bias(nominal, zeta, xi)
    lam, minv_jt = operational_space_inertia(mass, jac)
    return TaskSpaceTerms(xi=xi, x=end_effector_position(nominal, zeta), x_dot=jac @ xi, jac=jac,
                          jdot_xi=end_effector_jacobian_dot_xi(nominal, zeta, xi), mass=mass,
                          bias=bias, minv_jt=minv_jt, lam=lam)


def map_to_joint_space(mapping: str, k_xi, terms: TaskSpaceTerms, accel, posture=None):
    """``tau`` (n_dof,) for the commanded task-space acceleration ``accel`` (3,) of (4.17)'s
    bracket.

    ``mapping`` (static): ``"adopted"``, ``"printed"`` or ``"plain"``; see the module docstring.
    ``posture`` (n_dof,): ``K_0 e_xi`` (``posture_acceleration``), added to ``k_xi xi`` in
    ``tau_0`` (adopted and printed; ``plain`` has no null-space term); None: the text's
    ``tau_0``, unchanged to the bit.
    """
    jt, lam = terms.jac.T, terms.lam
    damping = k_xi * (terms.mass @ terms.xi)  # -tau_0 of (4.12)
    if posture is not None:
        damping = damping + terms.mass @ posture
    if mapping == "adopted":  # tau = H + J^T Lambda (a - J_dot xi) - N^T k_xi M xi
        n_t = null_space_projector_transpose(terms.jac, lam, terms.minv_jt)
        return terms.bias + jt @ (lam @ (accel - terms.jdot_xi)) - n_t @ damping
    # (4.17): F_E = Lambda a + Lambda (J M^-1 H - J_dot xi)
    f_e = lam @ (accel + terms.minv_jt.T @ terms.bias - terms.jdot_xi)
    if mapping == "printed":  # (4.14) = (4.10)-(4.13): J^T F_E + N^T tau_0
        tau = jt @ f_e + k_xi * (jt @ (lam @ terms.x_dot)) - damping
        if posture is not None:  # N^T M p = M p - J^T Lambda J p
            tau = tau + jt @ (lam @ (terms.jac @ posture))
        return tau
    if mapping == "plain":  # (4.3)
        return jt @ f_e
    raise ValueError(f"mapping: must be one of {MAPPINGS}, got {mapping!r}")


def rbf_input(int_e, e, e_dot):
    """``s = [int e; e; e_dot]`` (4.19), (9,)."""
    return jnp.concatenate([int_e, e, e_dot])


def lyapunov_feedback(params: TaskSpaceParams, int_e, e, e_dot):
    """``F^T P s`` (3,) of (4.27): with diagonal gains ``A`` (4.21) is three decoupled 3x3
    blocks, so row 3 of each coordinate's ``P`` block times its ``(int e, e, e_dot)``."""
    p = pid_lyapunov_blocks(params.k_i, params.k_p, params.k_v, params.q)
    return jnp.einsum("ij,ij->i", p[:, 2, :], jnp.stack([int_e, e, e_dot], axis=-1))


def weight_rate(params: TaskSpaceParams, h, ptf_s):
    """(4.27): ``W_dot = gamma h (s^T P F)``, (5, 3)."""
    return params.gamma * jnp.outer(h, ptf_s)


def commanded_acceleration(params: TaskSpaceParams, reference, int_e, e, e_dot, f_n):
    """``x_dd_d + K_v e_dot + K_p e + K_i int e + f_n`` (4.17)."""
    return reference.acc + params.k_v * e_dot + params.k_p * e + params.k_i * int_e + f_n


def update(params: TaskSpaceParams, state: TaskSpaceState, nominal, zeta, xi, reference, dt,
           mapping: str = "adopted"):
    """One sample of the task-space controller: ``(next state, tau)``.

    ``reference`` is the end-effector's (3,) ``Reference`` (e.g. ``references.triangle_task``).
    """
    terms = task_space_terms(nominal, zeta, xi)
    e = reference.pos - terms.x  # (4.7)
    e_dot = reference.vel - terms.x_dot
    h = rbf_features(rbf_input(state.int_e, e, e_dot), params.rbf_centres, params.rbf_widths)
    accel = commanded_acceleration(params, reference, state.int_e, e, e_dot,
                                   rbf_output(state.weights, h))  # (4.15), (4.17)
    k0_e, posture = posture_acceleration(params, state, nominal, zeta)
    tau = map_to_joint_space(mapping, params.k_xi, terms, accel, k0_e)
    weights = state.weights + dt * weight_rate(
        params, h, lyapunov_feedback(params, state.int_e, e, e_dot))
    return TaskSpaceState(int_e=state.int_e + dt * e, weights=weights, posture=posture,
                          posture_set=jnp.ones_like(state.posture_set)), tau


def end_effector_output(plant, zeta, xi):
    """The tracked output of the task-space loop: the true end-effector position (3,).

    Pass it as ``closed_loop(..., output=end_effector_output)``.
    """
    del xi
    return end_effector_position(plant, zeta)


TS = Controller("TS", default_params, init, functools.partial(update, mapping="adopted"),
                params_for)
TS_PRINTED = Controller("TS_PRINTED", default_params, init,
                        functools.partial(update, mapping="printed"), params_for)
TS_JT = Controller("TS_JT", default_params, init, functools.partial(update, mapping="plain"),
                   params_for)
