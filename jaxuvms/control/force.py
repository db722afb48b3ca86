"""Hybrid task-space force control on the compliant plane, Sec. 4.3 (4.36)-(4.39), SPEC section 5.

(4.38)-(4.39) add ``f_fc = -f_te + K_fp f~ + K_fv f~_dot + K_fi int f~`` (``f~ = f_d - f_e``) to
the task-space law, mixing a force with the accelerations inside ``Lambda(...)`` and adding a
``J^T f`` inside a task-space bracket; SPEC section 5 adopts this consistent reading instead:

- before contact the controller is the task-space law ``TS`` (adopted mapping) tracking the
  approach reference;
- contact is detected when the measured normal force ``f = n . f_contact`` is positive, and
  latched; from then on, with ``P_t = I - n n^T`` (the plane's tangent directions, Sec. 4.3.1),
  the motion loop (PID, reference acceleration, RBF compensator, position integral) acts on
  ``P_t`` only, the normal position integral is frozen, and along the normal a force PID gives
  an acceleration (K_f read as m/s^2 per N):

      a = P_t (x_dd_d + K_v e_dot + K_p e + K_i int e + f_n)
          - n (K_fp f~ + K_fv f~_dot + K_fi int f~)

  with ``f~ = n . f_d - f`` and ``f~_dot = -f_dot = k_hat n . x_e_dot`` while touching (the
  force of the plane ``f = k d`` changes at ``-k n . x_e_dot``; ``k_hat`` is the controller's
  stiffness estimate);
- the measured contact force is compensated, ``tau = tau_TS(a) - J^T f_contact`` (the
  ``-f_te`` of (4.38)).

**Sign** (SPEC section 5): pressing harder means moving against ``n`` (in NED the plane z = -0.8
lies above the end-effector and ``n = +z``), hence ``-n`` in front of the PID: ``f < f_d``
accelerates the end-effector into the plane. With the text's ``+n`` the loop has positive
feedback. On a rigid-body model with exact compensation, the normal force error obeys
``f~''' + k K_fv f~'' + k K_fp f~' + k K_fi f~ = 0``, i.e. ``s^3 + 50 s^2 + 100 s + 50`` with the
printed gains and k = 1e4 N/m.

Any model: the nominal and the plant may be the seed's ``UVMSParams`` or a
``dynamics.model.Model`` (``task_space.task_space_terms``: the tool point of its last body);
``closed_loop(..., contact=dynamics.contact.end_effector_contact_force)`` then presses the
model's tool point on the plane. ``params_for`` states the defaults' rule.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from jaxuvms.control import task_space
from jaxuvms.control.interface import Controller
from jaxuvms.control.model_terms import is_model
from jaxuvms.control.rbf import rbf_features, rbf_output
from jaxuvms.control.references import FORCE_TASK_FORCE
from jaxuvms.dynamics import seed_uvms
from jaxuvms.dynamics.contact import FORCE_TASK_NORMAL, FORCE_TASK_STIFFNESS


@chex.dataclass(frozen=True, mappable_dataclass=False)
class ForceParams:
    """Gains of Sec. 4.3.3 on top of the task-space gains; every field a float leaf."""

    motion: task_space.TaskSpaceParams  # the motion loop (Sec. 4.2.4 gains)
    k_fp: jax.Array  # () m/s^2 per N
    k_fv: jax.Array  # () m/s^2 per N/s
    k_fi: jax.Array  # () m/s^2 per N s
    f_d: jax.Array  # (3,) desired force on the end-effector, inertial frame, N
    normal: jax.Array  # (3,) the plane's unit normal n (out of the environment)
    stiffness: jax.Array  # () the controller's estimate k_hat of the plane's k, N/m


@chex.dataclass(frozen=True, mappable_dataclass=False)
class ForceState:
    motion: task_space.TaskSpaceState
    int_f: jax.Array  # () integral of the normal force error, N s
    in_contact: jax.Array  # () 1.0 once contact has been detected (latched), else 0.0


def default_params(dtype=None) -> ForceParams:
    """The dissertation's values (Sec. 4.3.3): K_fp = 0.01, K_fv = K_fi = 0.005, f_d = 200 N."""
    f = lambda x: jnp.asarray(x, dtype)  # noqa: E731
    return ForceParams(motion=task_space.default_params(dtype), k_fp=f(0.01), k_fv=f(0.005),
                       k_fi=f(0.005), f_d=f([0.0, 0.0, FORCE_TASK_FORCE]), normal=f(FORCE_TASK_NORMAL),
                       stiffness=f(FORCE_TASK_STIFFNESS))


def params_for(model, dtype=None) -> ForceParams:
    """Defaults of FC for any ``model`` (the seed's ``UVMSParams``: ``default_params``).

    Rule: the motion loop takes ``task_space.params_for`` (rates, kept, and the null-space
    posture stiffness ``K_0``; a model without an arm is refused). The desired force ``f_d``
    scales with the model's total mass (``sum(mass)``, kg) over the seed's 225 kg, ``r = m /
    225 kg``: the seed's 200 N is 0.091 of its weight, and a 15 kg vehicle pressing 200 N would
    push with more than its own weight; the same fraction presses every model alike. The force
    gains ``K_fp``, ``K_fv``, ``K_fi`` (m/s^2 per N, an acceleration that ``Lambda`` turns into
    force) scale by ``1 / r``, so that a force error of a given fraction of ``f_d`` commands the
    seed's acceleration: an unmodelled acceleration along the normal (a weight or buoyancy
    error, the same fraction of g on any model) needs that authority once contact freezes the
    normal position loop. Kept as printed, they gave bluerov2-alpha5 (r = 0.066) 1/15 of it:
    0.13 m/s^2 at a 13 N error, against ~0.7 m/s^2 of mismatch in a sampled plant, and the
    tool fell off the plane (README, "Your own UVMS"). With an exact model the normal force
    error obeys ``f~^(3) + k K_fv f~^(2) + k K_fp f~^(1) + k K_fi f~ = 0`` (k the plane's
    stiffness): the seed's ``s^3 + 50 s^2 + 100 s + 50`` has its slow pair near ``-1`` 1/s and
    a fast pole near ``-48``; scaling the three gains by ``1 / r`` keeps the slow pair and
    moves the fast pole to about ``-50 / r`` (-760 1/s on bluerov2-alpha5, 0.76 per 1 ms step).
    The plane's normal and the stiffness estimate ``k_hat`` are the environment's, kept.
    """
    if not is_model(model):
        return default_params(dtype)
    dtype = dtype or model.params.mass.dtype
    seed = default_params(dtype)
    ratio = jnp.sum(model.params.mass) / jnp.sum(seed_uvms(dtype).mass)
    return seed.replace(motion=task_space.params_for(model, dtype), f_d=seed.f_d * ratio,
                        k_fp=seed.k_fp / ratio, k_fv=seed.k_fv / ratio, k_fi=seed.k_fi / ratio)


def init(params: ForceParams) -> ForceState:
    dtype = params.k_fp.dtype
    return ForceState(motion=task_space.init(params.motion), int_f=jnp.zeros((), dtype),
                      in_contact=jnp.zeros((), dtype))


def normal_force_error(params: ForceParams, f_contact):
    """``f~ = n . (f_d - f_contact)`` (N), the normal component of (4.38)'s ``f_d - f_e``."""
    return jnp.dot(params.normal, params.f_d - f_contact)


def force_acceleration(params: ForceParams, f_err, f_err_dot, int_f):
    """The normal acceleration command ``-n (K_fp f~ + K_fv f~_dot + K_fi int f~)`` (3,)."""
    return -params.normal * (params.k_fp * f_err + params.k_fv * f_err_dot + params.k_fi * int_f)


def update(params: ForceParams, state: ForceState, nominal, zeta, xi, reference, dt,
           f_contact=None):
    """One sample of the hybrid force law: ``(next state, tau)``.

    ``f_contact`` (3,) is the measured force on the end-effector (inertial frame); the rollout
    passes it when it runs with a ``contact`` model.
    """
    if f_contact is None:
        raise ValueError("f_contact: the force controller needs the measured contact force; "
                         "run closed_loop with a contact model (contact=...)")
    mp = params.motion
    n = params.normal
    terms = task_space.task_space_terms(nominal, zeta, xi)
    f_normal = jnp.dot(n, f_contact)
    touching = (f_normal > 0.0).astype(f_normal.dtype)
    contact = jnp.maximum(state.in_contact, touching)  # latched detection
    # the motion loop's directions: all of them before contact, the tangent plane after
    sel = jnp.eye(3, dtype=n.dtype) - contact * jnp.outer(n, n)
    e = sel @ (reference.pos - terms.x)
    e_dot = sel @ (reference.vel - terms.x_dot)
    int_e = sel @ state.motion.int_e
    h = rbf_features(task_space.rbf_input(int_e, e, e_dot), mp.rbf_centres, mp.rbf_widths)
    f_n = sel @ rbf_output(state.motion.weights, h)
    accel_motion = sel @ task_space.commanded_acceleration(mp, reference, int_e, e, e_dot, f_n)
    f_err = normal_force_error(params, f_contact)
    f_err_dot = touching * params.stiffness * jnp.dot(n, terms.x_dot)
    accel = accel_motion + contact * force_acceleration(params, f_err, f_err_dot, state.int_f)
    k0_e, posture = task_space.posture_acceleration(mp, state.motion, nominal, zeta)
    tau = task_space.map_to_joint_space("adopted", mp.k_xi, terms, accel, k0_e) \
        - terms.jac.T @ f_contact
    ptf_s = sel @ task_space.lyapunov_feedback(mp, int_e, e, e_dot)
    motion = task_space.TaskSpaceState(
        int_e=state.motion.int_e + dt * e,  # e = P_t e after contact: the normal part is frozen
        weights=state.motion.weights + dt * task_space.weight_rate(mp, h, ptf_s),
        posture=posture, posture_set=jnp.ones_like(state.motion.posture_set))
    return ForceState(motion=motion, int_f=state.int_f + dt * contact * f_err,
                      in_contact=contact), tau


FC = Controller("FC", default_params, init, update, params_for)
