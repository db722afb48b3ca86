"""The body-by-body terms of (2.38) through the body Jacobians, and the torque they make.

Each body ``i`` (vehicle, links 1-3) has a Jacobian ``J_i(q)`` (``kinematics.body_jacobians``,
(2.7)-(2.8)) that maps ``xi`` to its twist ``nu_i`` (body frame, at its centre) and the 6x6
inertia ``M_i = M_RB,i + M_A,i``. A wrench ``w_i`` on body ``i`` is the generalized force
``J_i^T w_i`` (2.27). ``generalized_torque`` applies the body Newton-Euler equations
(2.13)-(2.14) with the added-mass terms (2.19)-(2.21), damping (2.28)-(2.32) and restoring
(2.36) in matrix-vector form: the Jacobian path's inverse dynamics, without forming ``M`` or
``C``. ``dynamics`` builds its matrices (``mass_matrix``, ``coriolis_matrix``, ...) on these
terms, and the tests hold the generic dynamics (``chain``) on the seed model to them. Units
SI: m, rad, kg, N, N m.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuvms.dynamics import checks
from jaxuvms.dynamics import hydrodynamics as hydro
from jaxuvms.dynamics.kinematics import (
    body_jacobians,
    body_rotations,
    end_effector_jacobian,
)
from jaxuvms.dynamics.params import UVMSParams
from jaxuvms.dynamics.spatial import block_diag_inertia, coriolis_from_inertia


def jacobians_and_rates(params: UVMSParams, q, dq):
    """J_i(q) and J_i_dot = dJ_i/dq . dq, both (4, 6, 9), in one forward-mode pass."""
    return jax.jvp(lambda qq: body_jacobians(params, qq), (q,), (dq,))


def rigid_inertia(params: UVMSParams):
    """M_RB,i (4, 6, 6): every body's rigid-body inertia at its centre (kg, kg m^2)."""
    return block_diag_inertia(params.mass, params.inertia)


def body_state(params: UVMSParams, zeta, xi):
    """``(J, J_dot, R, nu, nu_c)``: the body Jacobians and their rates (4, 6, 9), the body
    rotations (4, 3, 3), the body twists ``J xi`` and the current's twists (4, 6) (m/s, rad/s)."""
    jac, jac_dot = jacobians_and_rates(params, zeta[6:9], xi[6:9])
    rotations = body_rotations(params, zeta)
    nu = jac @ xi
    nu_c = hydro.current_twists(params, rotations)
    return jac, jac_dot, rotations, nu, nu_c


def generalized(jac, wrenches):
    """sum_i J_i^T w_i (9,) of the body wrenches ``wrenches`` (4, 6), (2.27)."""
    return jnp.einsum("bki,bk->i", jac, wrenches)


def damping_wrenches(params: UVMSParams, nu_r):
    """The bodies' damping wrenches (4, 6) (N, N m) at the relative twists ``nu_r`` (4, 6):
    vehicle damping (2.28), link cross-flow drag (2.29)-(2.32) (a force only)."""
    vehicle = hydro.vehicle_damping(params, nu_r[0])
    links = hydro.link_drag(params, nu_r[1:, :3])
    links = jnp.concatenate([links, jnp.zeros_like(links)], axis=-1)
    return jnp.concatenate([vehicle[None], links], axis=0)


def generalized_torque(params: UVMSParams, zeta, xi, y, a):
    """``M a + C(zeta, xi) y + D + G + H_c`` (9,) without forming M or C: per body
    ``M_i (J_i a + J_i_dot y) + C_RB(nu_i) u_i + C_A(nu_r,i) (u_i - nu_c,i) + M_A,i (w_i x v_c,i,
    0) + d_i + g_i`` with ``u_i = J_i y``, mapped by ``J_i^T`` (the definitions of
    ``dynamics``' module docstring, matrix-vector products only). ``y = xi`` gives
    ``dynamics.inverse_dynamics``."""
    jac, jac_dot, rotations, nu, nu_c = body_state(params, zeta, xi)
    m_rb = rigid_inertia(params)
    m_a = params.added_mass
    u = jnp.einsum("bkj,j->bk", jac, y)
    alpha = jnp.einsum("bkj,j->bk", jac, a) + jnp.einsum("bkj,j->bk", jac_dot, y)
    w_cross_vc = jnp.concatenate(
        [jnp.cross(nu[:, 3:], nu_c[:, :3]), jnp.zeros_like(nu_c[:, 3:])], axis=-1
    )
    wrench = (
        jnp.einsum("bkl,bl->bk", m_rb + m_a, alpha)
        + jnp.einsum("bkl,bl->bk", coriolis_from_inertia(m_rb, nu), u)
        + jnp.einsum("bkl,bl->bk", coriolis_from_inertia(m_a, nu - nu_c), u - nu_c)
        + jnp.einsum("bkl,bl->bk", m_a, w_cross_vc)
        + damping_wrenches(params, nu - nu_c)
        + hydro.restoring_wrenches(params, rotations)
    )
    return generalized(jac, wrench)


def end_effector_force(params: UVMSParams, zeta, f_ee):
    """Generalized force ``J_e^T f_ee`` (9,) of an inertial-frame force ``f_ee`` (3,), N, on
    the end-effector (the ``f_e`` of (2.38))."""
    checks.vector("f_ee", f_ee, 3, checks.F_EE)
    return end_effector_jacobian(params, zeta).T @ f_ee
