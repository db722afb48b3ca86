"""Scalar kernels of the seed's fast paths (``recursive``: CRBA + RNEA; ``nominal``: RNEA of
the controllers' nominal model), shared by both.

Every quantity is a Python tuple of JAX scalars: a 3-vector ``(x, y, z)``, a 3x3 matrix as a
tuple of rows, a spatial motion vector ``(v, w)`` or force ``(f, n)`` (Plucker coordinates in
the vehicle frame at the vehicle origin, ``recursive``'s module docstring), a 6x6 inertia as
``((a, k), c)`` 3x3 blocks with ``k^T`` implied below the diagonal. Under ``vmap`` each scalar
is one array over the batch, so these kernels are elementwise arithmetic that XLA fuses
(SPEC section 9). Also the stage cut ``materialize`` that keeps XLA:CPU from recomputing a
stage in every consumer, the body loads of Chapter 2 (damping (2.28), cross-flow drag
(2.29)-(2.32), restoring (2.36)) on one body, and the vehicle's rotation (the transpose of
``R_I^B``, (2.3)) and the arm's frames as ``kinematics`` defines them. Units are SI
throughout (m, rad, kg, N, N m).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuvms.dynamics.kinematics import GIMBAL_LOCK_COS
from jaxuvms.dynamics.params import UVMSParams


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


def matrix(arr):
    """A (3, 3) array (or nested tuples) as a 3x3 matrix of scalars."""
    return tuple(tuple(arr[i][j] for j in range(3)) for i in range(3))


def vector(arr):
    """A (3,) array (or tuple) as a 3-vector of scalars."""
    return (arr[0], arr[1], arr[2])


def sym_block(arr6, r0, c0):
    """3x3 block of a 6x6 inertia from its lower triangle (the reference reads the same)."""
    return tuple(
        tuple(arr6[max(r0 + i, c0 + j)][min(r0 + i, c0 + j)] for j in range(3)) for i in range(3)
    )


# ---------------------------------------------------------------------------------------------
# spatial algebra at the vehicle origin
# ---------------------------------------------------------------------------------------------


def motion_cross(a, b):
    """``a x b`` of two motion vectors ``(v, w)``: ``(w_a x v_b + v_a x w_b, w_a x w_b)``."""
    return (add(cross(a[1], b[0]), cross(a[0], b[1])), cross(a[1], b[1]))


def to_body(rot, com, m):
    """``X_i m``: motion vector at the vehicle origin -> body frame at the centre ``com``."""
    v, w = m
    return (mtv(rot, add(v, cross(w, com))), mtv(rot, w))


def from_body(rot, com, f):
    """``X_i^T f``: body-frame wrench at the centre -> vehicle frame at the origin."""
    force = mv(rot, f[0])
    return (force, add(mv(rot, f[1]), cross(com, force)))


def spatial_dot(s, f):
    """``s . f``: a motion vector times a force (the power, W, of ``f`` along ``s``)."""
    return dot(s[0], f[0]) + dot(s[1], f[1])


def inertia_times(i6, m):
    """A 6x6 inertia ``((a, k), (k^T, c))`` (3x3 blocks) times a motion vector."""
    (a, k), c = i6[0], i6[1]
    v, w = m
    return (add(mv(a, v), mv(k, w)), add(mtv(k, v), mv(c, w)))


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
# one body's loads, and the kinematics
# ---------------------------------------------------------------------------------------------


def add_loads(p: UVMSParams, i, wrench, v_r, w, down):
    """``wrench`` plus body ``i``'s damping (vehicle, ``i = 0``) or drag (link ``i``) and
    restoring terms, body frame at the centre; ``v_r`` the linear velocity relative to the
    current and ``w`` the angular velocity (body frame), ``down`` the inertial z axis in the
    body frame."""
    force, moment = wrench
    # damping (2.28) / cross-flow drag (2.29)-(2.32), on the relative velocity
    if i == 0:
        d1, d2 = p.linear_damping, p.quadratic_damping
        rel = v_r + w
        damp = tuple((d1[k] + d2[k] * jnp.abs(rel[k])) * rel[k] for k in range(6))
        force, moment = add(force, damp[:3]), add(moment, damp[3:])
    else:
        link = i - 1
        # normal velocity: the axial component (link 1: z, links 2-3: x) removed, LINK_AXIS
        normal = (0, 1) if link == 0 else (1, 2)
        k = 0.5 * p.rho * p.drag_coefficient[link] * p.drag_width[link] * p.link_length[link]
        sq = v_r[normal[0]] ** 2 + v_r[normal[1]] ** 2
        positive = sq > 0  # safe_norm: zero gradient, not NaN, at rest
        ks = k * jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)
        force = tuple(force[n] + ks * v_r[n] if n in normal else force[n] for n in range(3))
    # restoring (2.36): weight at the centre of mass, buoyancy at the centre of buoyancy
    weight = p.mass[i] * p.gravity
    buoy = p.rho * p.volume[i] * p.gravity
    force = sub(force, scale(weight - buoy, down))
    moment = add(moment, cross(vector(p.buoyancy_offset[i]), scale(buoy, down)))
    return force, moment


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


def arm(p: UVMSParams, sin, cos):
    """Rotations (link frame -> vehicle frame), centres, joint motion vectors, tip.

    As ``kinematics.arm_chain``: ``R_1 = R_0 Rz(q1)``, ``R_2 = R_1 Ry(q2 - pi/2)``,
    ``R_3 = R_2 Ry(q3)``; with ``Ry(q2 - pi/2)`` columns ``(s2, 0, c2)``, ``(0, 1, 0)``,
    ``(-c2, 0, s2)``.
    """
    s1, s2, s3 = sin[3], sin[4], sin[5]
    c1, c2, c3 = cos[3], cos[4], cos[5]
    r0 = transpose(matrix(p.base_rotation))  # columns of R_0
    l1, l2, l3 = p.link_length[0], p.link_length[1], p.link_length[2]
    x1 = add(scale(c1, r0[0]), scale(s1, r0[1]))
    y1 = sub(scale(c1, r0[1]), scale(s1, r0[0]))
    z1 = r0[2]
    x2 = add(scale(s2, x1), scale(c2, z1))
    z2 = sub(scale(s2, z1), scale(c2, x1))
    x3 = sub(scale(c3, x2), scale(s3, z2))
    z3 = add(scale(s3, x2), scale(c3, z2))
    rot = [transpose((x1, y1, z1)), transpose((x2, y1, z2)), transpose((x3, y1, z3))]
    o1 = vector(p.base_position)
    o2 = add(o1, scale(l1, z1))
    o3 = add(o2, scale(l2, x2))
    com = [add(o1, scale(0.5 * l1, z1)), add(o2, scale(0.5 * l2, x2)),
           add(o3, scale(0.5 * l3, x3))]
    axes = [z1, y1, y1]
    joints = [(cross(o, a), a) for o, a in zip((o1, o2, o3), axes)]
    return rot, com, joints, add(o3, scale(l3, x3))
