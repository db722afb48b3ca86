"""Equations of motion of the UVMS, (2.38):

    M(zeta) xi_dot + C(zeta, xi) xi + D(zeta, xi) + G(zeta) + H_c(zeta, xi) = tau + f_e

Each body ``i`` (vehicle, links 1-3) has the 6x6 generalized inertia ``M_i = M_RB,i + M_A,i``
at its centre, in its frame, and a Jacobian ``J_i(q)`` (``kinematics.body_jacobians``) that
maps ``xi`` to its twist ``nu_i``. Applying the body Newton-Euler equations (2.13)-(2.14)
with the added-mass terms (2.19)-(2.21) and mapping them with ``J_i^T`` (2.27):

    M   = sum_i J_i^T M_i J_i
    C   = sum_i J_i^T (M_i J_i_dot + C_RB(nu_i) J_i + C_A(nu_r,i) J_i)      (so M_dot - 2C is skew)
    D   = sum_i J_i^T d_i(nu_r,i)                                           (2.28)-(2.32)
    G   = sum_i J_i^T g_i(zeta)                                             (2.36)-(2.37)
    H_c = sum_i J_i^T (M_A,i [w_i x v_c,i; 0] - C_A(nu_r,i) nu_c,i)

with ``nu_r,i = nu_i - nu_c,i`` the twist relative to the current. Rigid-body terms use the
absolute twist, added-mass and damping terms the relative one (Fossen 2011, ch. 10: the exact
relative-velocity form; (2.35) of the text). ``H_c`` is zero without current. Added mass sits
inside each body's inertia, never as a force from a differenced acceleration. The per-body
terms (body Jacobians and twists, damping wrenches, ``J^T`` projection) and the torque
``M a + C y + D + G + H_c`` in matrix-vector form are ``body_terms``'.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxuvms.dynamics import checks
from jaxuvms.dynamics import hydrodynamics as hydro
from jaxuvms.dynamics.body_terms import (
    body_state,
    damping_wrenches,
    end_effector_force,
    generalized,
    rigid_inertia,
)
from jaxuvms.dynamics.integrator import State, state_derivative
from jaxuvms.dynamics.kinematics import body_jacobians, body_rotations
from jaxuvms.dynamics.params import UVMSParams
from jaxuvms.dynamics.spatial import coriolis_from_inertia, spatial_force_cross

__all__ = [
    "bias_forces",
    "coriolis_matrix",
    "current_forces",
    "damping",
    "end_effector_force",  # of body_terms, with the per-body terms these matrices are built on
    "forward_dynamics",
    "inverse_dynamics",
    "kinetic_energy",
    "mass_matrix",
    "mass_matrix_and_bias",
    "restoring",
]


def mass_matrix(params: UVMSParams, zeta):
    """M(zeta) (9, 9): rigid-body plus added inertia, symmetric positive definite."""
    checks.model(params, zeta)
    jac = body_jacobians(params, zeta[6:9])
    m_body = rigid_inertia(params) + params.added_mass
    return jnp.einsum("bki,bkl,blj->ij", jac, m_body, jac)


def coriolis_matrix(params: UVMSParams, zeta, xi):
    """C(zeta, xi) (9, 9) with ``M_dot - 2C`` skew-symmetric, (2.39).

    ``C xi`` is the velocity-product (Coriolis and centripetal) force, rigid and added mass;
    the added-mass part uses the velocity relative to the current.
    """
    checks.model(params, zeta, xi)
    jac, jac_dot, _, nu, nu_c = body_state(params, zeta, xi)
    m_rb = rigid_inertia(params)
    m_body = m_rb + params.added_mass
    c_body = coriolis_from_inertia(m_rb, nu) + coriolis_from_inertia(params.added_mass, nu - nu_c)
    per_body = jnp.einsum("bkl,blj->bkj", m_body, jac_dot) + jnp.einsum(
        "bkl,blj->bkj", c_body, jac
    )
    return jnp.einsum("bki,bkj->ij", jac, per_body)


def current_forces(params: UVMSParams, zeta, xi):
    """H_c (9,): the added-mass terms a constant current adds beyond ``C(zeta, xi) xi``."""
    checks.model(params, zeta, xi)
    jac, _, _, nu, nu_c = body_state(params, zeta, xi)
    nu_r = nu - nu_c
    w_cross_vc = jnp.concatenate(
        [jnp.cross(nu[:, 3:], nu_c[:, :3]), jnp.zeros_like(nu_c[:, 3:])], axis=-1
    )
    wrench = jnp.einsum("bkl,bl->bk", params.added_mass, w_cross_vc) - jnp.einsum(
        "bkl,bl->bk", coriolis_from_inertia(params.added_mass, nu_r), nu_c
    )
    return generalized(jac, wrench)


def damping(params: UVMSParams, zeta, xi):
    """D(zeta, xi) (9,): vehicle damping (2.28) and link cross-flow drag (2.29)-(2.32)."""
    checks.model(params, zeta, xi)
    jac, _, _, nu, nu_c = body_state(params, zeta, xi)
    return generalized(jac, damping_wrenches(params, nu - nu_c))


def restoring(params: UVMSParams, zeta):
    """G(zeta) (9,): weight and buoyancy of all bodies in generalized coordinates, (2.37)."""
    checks.model(params, zeta)
    jac = body_jacobians(params, zeta[6:9])
    return generalized(jac, hydro.restoring_wrenches(params, body_rotations(params, zeta)))


def mass_matrix_and_bias(params: UVMSParams, zeta, xi):
    """M and ``h = C xi + D + G + H_c`` in one pass (what forward dynamics needs).

    The bias is evaluated body by body (Kirchhoff form ``nu x* (M nu)``, i.e. recursive
    Newton-Euler with ``xi_dot = 0``) instead of through the C matrix.
    """
    checks.model(params, zeta, xi)
    jac, jac_dot, rotations, nu, nu_c = body_state(params, zeta, xi)
    m_rb = rigid_inertia(params)
    m_a = params.added_mass
    m_body = m_rb + m_a
    nu_r = nu - nu_c
    accel_bias = jnp.einsum("bkj,j->bk", jac_dot, xi)
    w_cross_vc = jnp.concatenate(
        [jnp.cross(nu[:, 3:], nu_c[:, :3]), jnp.zeros_like(nu_c[:, 3:])], axis=-1
    )
    wrench = (
        jnp.einsum("bkl,bl->bk", m_body, accel_bias)
        + jnp.einsum("bkl,bl->bk", m_a, w_cross_vc)
        + spatial_force_cross(nu, jnp.einsum("bkl,bl->bk", m_rb, nu))
        + spatial_force_cross(nu_r, jnp.einsum("bkl,bl->bk", m_a, nu_r))
        + damping_wrenches(params, nu_r)
        + hydro.restoring_wrenches(params, rotations)
    )
    mass = jnp.einsum("bki,bkl,blj->ij", jac, m_body, jac)
    return mass, generalized(jac, wrench)


def bias_forces(params: UVMSParams, zeta, xi):
    """``h(zeta, xi) = C xi + D + G + H_c`` (9,): everything but ``M xi_dot`` in (2.38)."""
    return mass_matrix_and_bias(params, zeta, xi)[1]


def forward_dynamics(params: UVMSParams, zeta, xi, tau, f_ee=None):
    """xi_dot (9,) from (2.38): ``M xi_dot = tau + J_e^T f_ee - h(zeta, xi)``.

    ``tau``: 6 vehicle forces/moments in the body frame and 3 joint torques. ``f_ee``: optional
    inertial-frame force (3,) applied at the end-effector (the ``f_e`` of (2.38)). ``zeta``,
    ``xi`` and ``tau`` may also be (..., 9) batches (``f_ee`` (..., 3)), evaluated elementwise
    with shared parameters; any other shape raises ``ValueError`` naming the argument (the
    other functions here take one (9,) state: vmap them for a batch).

    Evaluated by ``chain`` on the seed model (``integrator.state_derivative``: composite-rigid-
    body algorithm and recursive Newton-Euler in scalar form); it equals
    ``solve(M, tau + J_e^T f_ee - h)`` with ``M, h = mass_matrix_and_bias(...)`` of this
    module's Jacobian path to rounding (tests/dynamics/test_seed_path.py).
    """
    return state_derivative(params, State(zeta, xi), tau, f_ee).xi


def inverse_dynamics(params: UVMSParams, zeta, xi, xi_dot):
    """tau (9,) that produces ``xi_dot``: ``M xi_dot + h(zeta, xi)`` (no end-effector force)."""
    checks.vector("xi_dot", xi_dot, 9, checks.XI_DOT)
    mass, bias = mass_matrix_and_bias(params, zeta, xi)
    return mass @ xi_dot + bias


def kinetic_energy(params: UVMSParams, zeta, xi):
    """0.5 xi^T M xi, rigid plus added mass (the fluid's kinetic energy in still water)."""
    checks.vector("xi", xi, 9, checks.XI)
    return 0.5 * xi @ mass_matrix(params, zeta) @ xi
