"""The controllers' model terms for either kind of model: the seed's ``UVMSParams`` or a ``Model``.

The joint-space laws of Chapter 3 need three things of their nominal model: its sizes, the
velocity transform ``J_I^b`` (2.12) on the floating base, and the torque

    M(zeta) a + C(zeta, xi) y + D + G + H_c                                      (2.38)

(computed torque (3.33): ``y = xi``; the sliding-mode law (3.65): ``y = xi + s_n``). Both
come from ``dynamics.chain`` (``n_dof`` = 6 + n floating, n fixed), the seed's ``UVMSParams``
as the seed model (``model.as_model``); the velocity transform is the floating base's closed
form (``scalar``), so it needs only whether the base floats.

C is the definition of ``jaxuvms.dynamics``, body by body (``dynamics.chain.nominal_torque``,
one RNEA pass with the second velocity ``y``; at ``y = xi`` it is ``chain.inverse_dynamics``).
Tested against the Jacobian path's matrix form on the seed (``tests/dynamics/test_nominal.py``)
and against ``chain.inverse_dynamics`` (``tests/control/test_any_model.py``).

The task-space and force laws of Chapter 4 need the end-effector: its position ``x_e``, the
Jacobian ``J`` of (4.4) and ``J_dot xi``, and ``M``, ``H`` of (4.1): the seed's
``dynamics.kinematics`` for ``UVMSParams`` (the far end of link 3), ``dynamics.chain`` (the tool
point ``ModelParams.tool_position`` of the last body) for a ``Model``; ``check_reaches``
refuses a model whose tool cannot move in three directions.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuvms.dynamics import chain, seed_uvms
from jaxuvms.dynamics import scalar as sc
from jaxuvms.dynamics import end_effector_jacobian as seed_jacobian
from jaxuvms.dynamics import end_effector_jacobian_dot_xi as seed_jacobian_dot_xi
from jaxuvms.dynamics import end_effector_position as seed_position
from jaxuvms.dynamics import mass_matrix as seed_mass_matrix
from jaxuvms.dynamics import mass_matrix_and_bias as seed_mass_matrix_and_bias
from jaxuvms.dynamics.model import Model, as_model, field_shapes

SEED_N_DOF = 9


def is_model(nominal) -> bool:
    """True for a ``Model`` (any structure), False for the seed's ``UVMSParams``."""
    return isinstance(nominal, Model)


def n_dof(nominal) -> int:
    """Size of ``zeta``, ``xi`` and ``tau``: 9 for ``UVMSParams``, ``structure.n_dof`` else."""
    return nominal.structure.n_dof if is_model(nominal) else SEED_N_DOF


def n_base(nominal) -> int:
    """Coordinates of the floating base (6) or none (0, a fixed base)."""
    return 0 if is_model(nominal) and nominal.structure.base == "fixed" else 6


def coordinate_meaning(nominal, what: str = "zeta") -> str:
    """Words for the expected vector, e.g. ``"6 base + 4 joints"`` or ``"4 joints"``."""
    n_joints = n_dof(nominal) - n_base(nominal)
    return f"6 base + {n_joints} joints" if n_base(nominal) else f"{n_joints} joints"


def check_model(name: str, model) -> None:
    """A ``Model``'s every parameter field of its own shape (``model.field_shapes``): a batch
    of models is run by ``vmap`` over a leading axis, never passed whole. ``ValueError`` names
    the field and the shape."""
    for field, shape in field_shapes(model.structure).items():
        got = tuple(getattr(model.params, field).shape)
        if got != shape:
            raise ValueError(
                f"{name}.params.{field}: expected shape {shape}, got {got} (to run an ensemble, "
                "give the fields a leading axis and jax.vmap over it)")


def _base_trig(zeta):
    """Sines and cosines of the floating base's Euler angles ``zeta[3:6]`` (lists of 3)."""
    angles = [zeta[..., k] for k in range(3, 6)]
    return [jnp.sin(a) for a in angles], [jnp.cos(a) for a in angles]


def _entries(v):
    return [v[..., k] for k in range(v.shape[-1])]


def zeta_rate(nominal, zeta, xi):
    """``zeta_dot = (J_I^b)^-1 xi`` (2.11) on the floating base, ``xi`` on the joints (and for a
    fixed base); without forming the inverse (``chain.coordinate_rates``)."""
    return chain.coordinate_rates(as_model(nominal), zeta, xi)


def velocity_transform_times(nominal, zeta, v):
    """``J_I^b(zeta) v`` (2.12), closed form (``scalar.base_velocity_transform_times``):
    ``(R_I^B v_1, J_ab v_2)`` on the floating base's six, identity on the joints and for a
    fixed base."""
    if not n_base(nominal):
        return v
    sin, cos = _base_trig(zeta)
    base = sc.base_velocity_transform_times(sin, cos, _entries(v[..., :6]))
    return jnp.concatenate([jnp.stack(base, -1), v[..., 6:]], -1)


def velocity_transform_rate_times(nominal, zeta, zeta_dot, v):
    """``(d/dt J_I^b) v`` along ``zeta_dot``, exactly (closed form,
    ``scalar.base_velocity_transform_rate_times``); zero on the joints and for a fixed base."""
    if not n_base(nominal):
        return jnp.zeros_like(v)
    sin, cos = _base_trig(zeta)
    base = sc.base_velocity_transform_rate_times(sin, cos, _entries(zeta_dot[..., :6]),
                                                 _entries(v[..., :6]))
    return jnp.concatenate([jnp.stack(base, -1), jnp.zeros_like(v[..., 6:])], -1)


def nominal_torque(nominal, zeta, xi, y, a):
    """``M(zeta) a + C(zeta, xi) y + D + G + H_c`` (n_dof,) of the nominal model, one RNEA pass
    with two velocities (``dynamics.chain.nominal_torque``; the seed's ``UVMSParams`` as the
    seed model, ``as_model``)."""
    return chain.nominal_torque(as_model(nominal), zeta, xi, y, a)


def mass_matrix(nominal, zeta) -> jax.Array:
    """``M(zeta)`` (n_dof, n_dof) of (2.38), rigid plus added inertia: ``chain.mass_matrix``
    (CRBA) of a ``Model``, ``dynamics.mass_matrix`` of ``UVMSParams``."""
    return chain.mass_matrix(nominal, zeta) if is_model(nominal) else seed_mass_matrix(nominal,
                                                                                        zeta)


def effective_inertia(nominal, zeta) -> jax.Array:
    """``1 / (M(zeta)^-1)_kk`` (n_dof,): the inertia coordinate k shows to its own force when
    the other coordinates are free (rigid plus added inertia; ``chain.mass_matrix`` for a
    ``Model``, ``dynamics.mass_matrix`` for ``UVMSParams``). Not the diagonal ``M_kk``: that is
    the inertia with the others locked, and on a strongly coupled arm (``ax12-bench`` at zero,
    ``M_kk`` up to 14x the effective value) gains scaled by it drive the coupled modes far
    faster than the seed's, beyond what a 1 ms step resolves."""
    return 1.0 / jnp.diagonal(jnp.linalg.inv(mass_matrix(nominal, zeta)))


def seed_per_coordinate(model, seed_values) -> jax.Array:
    """A per-coordinate quantity of the seed (9,) carried to ``model`` (n_dof,): the floating
    base's six coordinates take the seed vehicle's six values, every joint the median of the
    seed's three joint values (the seed's joints are the only joints it has; the median keeps
    the value two of them share, e.g. K_D's 100 of (3.90))."""
    seed_values = jnp.asarray(seed_values)
    n_joints = n_dof(model) - n_base(model)
    joints = jnp.full((n_joints,), jnp.median(seed_values[6:]), seed_values.dtype)
    return jnp.concatenate([seed_values[:6], joints]) if n_base(model) else joints


def smallest_effective_inertia(nominal, zetas) -> jax.Array:
    """``effective_inertia`` (n_dof,) at one pose ``zetas`` (n_dof,), or per coordinate its
    smallest over the poses ``zetas`` (P, n_dof) (vmapped)."""
    zetas = jnp.asarray(zetas)
    if zetas.ndim == 1:
        return effective_inertia(nominal, zetas)
    return jnp.min(jax.vmap(lambda z: effective_inertia(nominal, z))(zetas), axis=0)


def inertia_ratio(model, zeta0, seed_zeta0) -> jax.Array:
    """``smallest_effective_inertia`` of ``model`` at ``zeta0`` over the seed's at
    ``seed_zeta0`` (n_dof,), per coordinate as ``seed_per_coordinate`` pairs them: how much
    heavier each coordinate of the model is. Each of ``zeta0``, ``seed_zeta0`` is one pose
    (n_dof,) or poses (P, n_dof), whose per-coordinate smallest value is taken."""
    dtype = jnp.asarray(zeta0).dtype
    seed = smallest_effective_inertia(seed_uvms(dtype), jnp.asarray(seed_zeta0, dtype))
    own = smallest_effective_inertia(model, jnp.asarray(zeta0, dtype))
    return own / seed_per_coordinate(model, seed)


def inner_loop_step(nominal, zetas, gain, dt) -> jax.Array:
    """``dt lambda_max(M(zeta)^-1 diag(gain))`` (), the largest over the poses ``zetas``
    (P, n_dof): the fastest pole of ``M s_dot = -diag(gain) s`` per step of ``dt`` s, ``gain``
    (n_dof,) positive (N/(m/s), N m/(rad/s)). ``M^-1 D`` is similar to the symmetric
    ``D^1/2 M^-1 D^1/2``, whose ``eigvalsh`` is taken. An explicit step with the force held
    over it is stable below 2 and decays monotonically below 1."""
    root = jnp.sqrt(jnp.asarray(gain))

    def step(zeta):
        a = root[:, None] * jnp.linalg.inv(mass_matrix(nominal, zeta)) * root[None, :]
        return jnp.max(jnp.linalg.eigvalsh(0.5 * (a + a.T)))
    return dt * jnp.max(jax.vmap(step)(jnp.asarray(zetas)))


def check_reaches(name: str, model) -> None:
    """Refuse (``ValueError`` naming ``name`` and the model) a ``Model`` on which the
    task-space laws cannot act: one without joints (n = 0: no arm, no end-effector to control
    apart from the vehicle), or a fixed base whose tool is moved by fewer than three joints
    (``J`` (3, n) could not have rank 3, so ``Lambda`` of (4.6) would not exist). The seed's
    ``UVMSParams`` always passes."""
    if not is_model(model):
        return
    st = model.structure
    moving = len(chain.tip_path(st))
    if st.n_joints == 0:
        raise ValueError(f"{name}: model {st.name!r} has no joints (n = 0, no arm): the "
                         f"task-space and force controllers move an end-effector on an arm")
    if st.base == "fixed" and moving < 3:
        raise ValueError(f"{name}: model {st.name!r} has a fixed base and {moving} joint(s) "
                         f"between it and the tool (body {st.bodies[-1]!r}); the task-space "
                         f"controllers need at least 3 to move the tool in 3 directions")


def end_effector_position(nominal, zeta):
    """Inertial end-effector position (3,) m: the seed's tip of link 3 (``UVMSParams``), the
    tool point of the last body (``Model``)."""
    return chain.end_effector_position(nominal, zeta) if is_model(nominal) \
        else seed_position(nominal, zeta)


def end_effector_jacobian(nominal, zeta):
    """``J`` (3, n_dof) of (4.4): ``x_e_dot = J xi``, inertial frame."""
    return chain.end_effector_jacobian(nominal, zeta) if is_model(nominal) \
        else seed_jacobian(nominal, zeta)


def end_effector_jacobian_dot_xi(nominal, zeta, xi):
    """``J_dot xi`` (3,) m/s^2: the end-effector acceleration at ``xi_dot = 0``."""
    return chain.end_effector_jacobian_dot_xi(nominal, zeta, xi) if is_model(nominal) \
        else seed_jacobian_dot_xi(nominal, zeta, xi)


def mass_matrix_and_bias(nominal, zeta, xi):
    """``(M, H)`` of (4.1), ``H = C xi + D + G (+ H_c)``: the seed's one-pass
    ``dynamics.mass_matrix_and_bias``, or ``chain.mass_matrix_and_bias`` of a ``Model`` (the
    CRBA and the RNEA on one forward kinematics)."""
    if not is_model(nominal):
        return seed_mass_matrix_and_bias(nominal, zeta, xi)
    return chain.mass_matrix_and_bias(nominal, zeta, xi)
