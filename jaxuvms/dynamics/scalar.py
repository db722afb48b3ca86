"""Scalar kernels of the generic dynamics (``chain``) and the controllers' model terms.

Every quantity is a Python tuple of JAX scalars: a 3-vector ``(x, y, z)``, a 3x3 matrix as a
tuple of rows, a 6x6 inertia as ``((a, k), c)`` 3x3 blocks with ``k^T`` implied below the
diagonal. Under ``vmap`` each scalar is one array over the batch, so these kernels are
elementwise arithmetic that XLA fuses (SPEC section 9). Also the stage cut ``materialize``
that keeps XLA:CPU from recomputing a stage in every consumer, and the floating base's
kinematics on scalars: the vehicle's rotation (the transpose of ``R_I^B``, (2.3)), ``J_I^b``
of (2.12), its inverse (2.11) and its rate. Units are SI throughout (m, rad, kg, N, N m).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuvms.dynamics.kinematics import GIMBAL_LOCK_COS


def materialize(x, one, stage):
    """Divide every scalar of the pytree ``x`` by ``one`` (a runtime 1: ``runtime_one``).

    XLA:CPU fuses cheap elementwise producers into every consumer, duplicating them: written
    as plain scalars, one dynamics evaluation cost about 9x its arithmetic. A division is
    "expensive" to XLA's fusion pass and is never duplicated, so it is computed once and
    stored, and so is everything before it. Dividing a stage's results by a 1 that XLA cannot
    fold cuts the graph into stages computed once each (an ``optimization_barrier`` does not:
    XLA:CPU removes it before fusion). Exact: ``x / 1 == x``. ``stage`` names the stage's
    operations (``stage_<name>`` in the HLO metadata; ``benchmarks/closed_loop.py --profile``
    reports kernel time per stage).
    """
    with jax.named_scope(f"stage_{stage}"):  # names the stage in XLA profiles
        return jax.tree_util.tree_map(lambda a: a / one, x)


def runtime_one(zeta):
    """1, computed from the state so that XLA cannot fold it (``materialize``), and a constant
    to autodiff (``stop_gradient``, which lowers to nothing): its derivative, 0, would
    otherwise make reverse mode keep every stored scalar ``a`` and sum ``-a / one^2`` over
    all of them, for a result multiplied by 0 (benchmarks/compile_time.py)."""
    return 1.0 + 0.0 * jax.lax.stop_gradient(zeta[0])


# ---------------------------------------------------------------------------------------------
# 3-vectors and 3x3 matrices as tuples (rows) of scalars
# ---------------------------------------------------------------------------------------------


def add(a, b):
    """``a + b`` of 3-vectors."""
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def sub(a, b):
    """``a - b`` of 3-vectors."""
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def scale(s, a):
    """``s a``: a scalar times a 3-vector."""
    return (s * a[0], s * a[1], s * a[2])


def dot(a, b):
    """``a . b`` of 3-vectors."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    """``a x b`` of 3-vectors."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def mv(m, a):
    """m @ a."""
    return (dot(m[0], a), dot(m[1], a), dot(m[2], a))


def mtv(m, a):
    """m.T @ a."""
    return add(add(scale(a[0], m[0]), scale(a[1], m[1])), scale(a[2], m[2]))


def transpose(m):
    """``m.T`` of a 3x3 matrix."""
    return tuple(zip(*m))


def mm(a, b):
    """``a @ b`` of 3x3 matrices."""
    bt = transpose(b)
    return tuple(tuple(dot(r, c) for c in bt) for r in a)


def madd(a, b):
    """``a + b`` of 3x3 matrices."""
    return tuple(add(r, s) for r, s in zip(a, b))


def congruence(r, m):
    """r @ m @ r.T."""
    return mm(mm(r, m), transpose(r))


# ---------------------------------------------------------------------------------------------
# spatial inertias in block form
# ---------------------------------------------------------------------------------------------


def inertia_add(x, y):
    """``x + y`` of two 6x6 inertias in block form."""
    return ((madd(x[0][0], y[0][0]), madd(x[0][1], y[0][1])), madd(x[1], y[1]))


def symmetric(m):
    """``m`` read from its lower triangle (the upper entries are the same values)."""
    return tuple(tuple(m[max(i, j)][min(i, j)] for j in range(3)) for i in range(3))


def symmetric_congruence(r, m):
    """``r @ m @ r.T`` for a symmetric ``m``: ``(r m) r^T``, lower triangle only."""
    rm = mm(r, m)
    return symmetric(tuple(tuple(dot(rm[i], r[j]) for j in range(3)) for i in range(3)))


def inertia_to_vehicle(rot, com, a, b, c, one):
    """``X^T M X`` for the body inertia ``[[a, b], [b^T, c]]`` at ``com`` (axes ``rot``).

    With ``T = [[I, -S(p)], [0, I]]`` and the rotated blocks ``a' = R a R^T`` (etc.):
    ``[[a', k], [k^T, c' + S(p) k - b'^T S(p)]]`` with ``k = b' - a' S(p)``. Rows of
    ``m S(p)`` are ``row x p``, columns of ``S(p) m`` are ``p x column``. The rotated blocks
    are stored (``materialize``) before ``k`` and the last block use them: fused into those,
    every entry recomputed the rotations it reads.
    """
    a_r, b_r, c_r = materialize(
        (symmetric_congruence(rot, a), congruence(rot, b), symmetric_congruence(rot, c)), one,
        "rotated_inertia")
    k = madd(b_r, tuple(scale(-1.0, cross(row, com)) for row in a_r))
    s_k = transpose(tuple(cross(com, col) for col in transpose(k)))
    bt_s = tuple(cross(row, com) for row in transpose(b_r))
    c_new = madd(c_r, tuple(sub(x, y) for x, y in zip(s_k, bt_s)))
    return ((a_r, k), symmetric(c_new))


# ---------------------------------------------------------------------------------------------
# the floating base's kinematics
# ---------------------------------------------------------------------------------------------


def vehicle_rotation(sin, cos):
    """``Rz(psi) Ry(theta) Rx(phi)`` (vehicle to inertial, ``(R_I^B)^T`` of (2.3)) from the
    sines/cosines of ``[phi theta psi ...]``."""
    sf, st, sp = sin[0], sin[1], sin[2]
    cf, ct, cp = cos[0], cos[1], cos[2]
    return (
        (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
        (sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
        (-st, ct * sf, ct * cf),
    )


def base_rates(sin, cos, xi):
    """``(J_I^b)^-1`` of the floating base on scalars: ``(R_I^B^T v, J_ab^-1 w)`` (2.11)-(2.12),
    from the sines/cosines of ``[phi theta psi ...]`` and ``xi``'s first six entries, as
    ``kinematics.coordinate_rates`` (its gimbal-lock clamp of ``cos theta`` included); a list
    of 6."""
    r_v = vehicle_rotation(sin, cos)
    eta1 = mv(r_v, (xi[0], xi[1], xi[2]))
    sf, st, cf, ct = sin[0], sin[1], cos[0], cos[1]
    ct = jnp.where(jnp.abs(ct) < GIMBAL_LOCK_COS, jnp.copysign(GIMBAL_LOCK_COS, ct), ct)
    tt = st / ct
    p_, q_, r_ = xi[3], xi[4], xi[5]
    eta2 = (p_ + sf * tt * q_ + cf * tt * r_, cf * q_ - sf * r_, sf / ct * q_ + cf / ct * r_)
    return list(eta1) + list(eta2)


def base_velocity_transform_times(sin, cos, v):
    """The floating base's block of ``J_I^b(zeta) v`` (2.12), ``(R_I^B v_1, J_ab v_2)`` (a list
    of 6), from a list ``v`` of (at least) 6 and the sines/cosines of ``[phi theta psi ...]``
    (``J_I^b`` is the identity on the joints)."""
    r_v = vehicle_rotation(sin, cos)
    sf, st, cf, ct = sin[0], sin[1], cos[0], cos[1]
    lin = mtv(r_v, (v[0], v[1], v[2]))
    ang = (v[3] - st * v[5], cf * v[4] + ct * sf * v[5], -sf * v[4] + ct * cf * v[5])  # (2.5)
    return list(lin) + list(ang)


def base_velocity_transform_rate_times(sin, cos, zeta_dot, v):
    """The floating base's block of ``(d/dt J_I^b) v`` along ``zeta_dot`` (lists of at least 6;
    a list of 6), as ``jax.jvp`` of ``J_I^b`` gives it (zero on the joints).

    ``d(R_I^B)/dt = -S(omega) R_I^B`` with ``omega = J_ab eta2_dot``; ``J_ab`` differentiated in
    ``phi``, ``theta``; the joint block is constant.
    """
    r_v = vehicle_rotation(sin, cos)
    sf, st, cf, ct = sin[0], sin[1], cos[0], cos[1]
    dphi, dtheta, dpsi = zeta_dot[3], zeta_dot[4], zeta_dot[5]
    omega = (dphi - st * dpsi, cf * dtheta + ct * sf * dpsi, -sf * dtheta + ct * cf * dpsi)
    lin = cross(mtv(r_v, (v[0], v[1], v[2])), omega)
    ang = (-ct * dtheta * v[5],
           -sf * dphi * v[4] + (ct * cf * dphi - st * sf * dtheta) * v[5],
           -cf * dphi * v[4] - (ct * sf * dphi + st * cf * dtheta) * v[5])
    return list(lin) + list(ang)
