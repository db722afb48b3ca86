"""Forward dynamics of (2.38) by the composite-rigid-body algorithm and recursive Newton-Euler.

The same model as ``jaxuvms.dynamics.dynamics`` (which builds ``M = sum_i J_i^T M_i J_i`` and
``h`` from the body Jacobians, and stays the reference), computed the way a rigid-body engine
does it, written as straight scalar arithmetic on Python tuples of JAX scalars:

  * every spatial vector is expressed in the vehicle frame, at the vehicle origin
    (Plucker coordinates: motion ``(v_origin, omega)``, force ``(f, n_origin)``);
  * joint ``j`` has the motion vector ``s_j = (o_j x a_j, a_j)``;
  * velocities ``V_i = V_p + s_i dq_i`` and velocity-product accelerations
    ``A_i = A_p + V_i x s_i dq_i`` (``A_0 = 0``: ``xi_dot = 0``), i.e. ``J_i xi`` and
    ``J_i_dot xi`` of the reference, mapped to each body frame at its centre by ``X_i``;
  * each body's wrench (rigid and added mass, damping, drag, restoring, current: the terms of
    ``dynamics.mass_matrix_and_bias``) mapped back by ``X_i^T`` and projected on the joints;
  * ``M`` from the composite inertias ``I^c_j = sum_{i >= j} X_i^T M_i X_i`` (CRBA).

Why scalars: under ``vmap`` every scalar becomes one array over the batch and the whole
step is elementwise arithmetic that XLA fuses into loops, instead of many small 6x6 and 9x9
contractions per member (SPEC section 9); eight stages are stored once each (``_materialize``)
so that XLA does not recompute them in every consumer, and the parameters are read as
``ParamEntries`` (converted once before a loop). Derivatives: ``_xi_dot`` is a
``custom_jvp`` with the analytical rule of forward dynamics, ``M^-1 (d tau - dID)``, where
``dID`` is forward mode through the reference path's inverse dynamics in matrix-vector form
(``dynamics.generalized_torque``). benchmarks/README.md has the measurements.
Structural zeros (joint axes along local z and y,
the drag's axial component, the irrotational current) are skipped, parameter values are not
assumed: every field stays batchable and differentiable. Inertias are used through their lower
triangle (``validate`` checks symmetry). ``tests/dynamics/test_recursive.py`` pins this path to
the reference to 1e-12 (float64).
"""

from __future__ import annotations

import dataclasses
from collections import namedtuple

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from jaxuvms.dynamics import checks
from jaxuvms.dynamics.kinematics import GIMBAL_LOCK_COS
from jaxuvms.dynamics.params import UVMSParams
from jaxuvms.dynamics.spatial import cholesky_factor_entries, cholesky_solve_factored

ParamEntries = namedtuple("ParamEntries", [f.name for f in dataclasses.fields(UVMSParams)])
ParamEntries.__doc__ = """``UVMSParams`` as nested tuples of scalars (``param_entries``).

Under ``vmap`` each scalar is then one contiguous array over the batch. Indexed inside a step
instead, a stacked field (``added_mass`` (4, 6, 6), ...) is sliced at every evaluation and
each of its entries read with a stride of the field's size, one cache line per member.
Every function of this module (and ``integrator.step``) takes either form."""


def _nested(a):
    return a if a.ndim == 0 else tuple(_nested(a[k]) for k in range(a.shape[0]))


def _stacked(x):
    return jnp.stack([_stacked(v) for v in x]) if isinstance(x, tuple) else x


def param_entries(p):
    """``p`` (``UVMSParams``) as ``ParamEntries``; unchanged if it already is. Convert once
    before a loop over steps: the conversion is a slice per entry."""
    if isinstance(p, ParamEntries):
        return p
    return ParamEntries(*(_nested(jnp.asarray(getattr(p, f))) for f in ParamEntries._fields))


def param_arrays(p):
    """The ``UVMSParams`` of ``p`` (``ParamEntries`` or ``UVMSParams``)."""
    if not isinstance(p, ParamEntries):
        return p
    return UVMSParams(**{f: _stacked(getattr(p, f)) for f in ParamEntries._fields})


def _materialize(x, one, stage):
    """Divide every scalar of the pytree ``x`` by ``one`` (a runtime 1, see ``derivative``).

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


# ---------------------------------------------------------------------------------------------
# 3-vectors and 3x3 matrices as tuples (rows) of scalars
# ---------------------------------------------------------------------------------------------


def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _mv(m, a):
    """m @ a."""
    return (_dot(m[0], a), _dot(m[1], a), _dot(m[2], a))


def _mtv(m, a):
    """m.T @ a."""
    return _add(_add(_scale(a[0], m[0]), _scale(a[1], m[1])), _scale(a[2], m[2]))


def _transpose(m):
    return tuple(zip(*m))


def _mm(a, b):
    bt = _transpose(b)
    return tuple(tuple(_dot(r, c) for c in bt) for r in a)


def _madd(a, b):
    return tuple(_add(r, s) for r, s in zip(a, b))


def _congruence(r, m):
    """r @ m @ r.T."""
    return _mm(_mm(r, m), _transpose(r))


def _matrix(arr):
    return tuple(tuple(arr[i][j] for j in range(3)) for i in range(3))


def _vector(arr):
    return (arr[0], arr[1], arr[2])


def _sym_block(arr6, r0, c0):
    """3x3 block of a 6x6 inertia from its lower triangle (the reference reads the same)."""
    return tuple(
        tuple(arr6[max(r0 + i, c0 + j)][min(r0 + i, c0 + j)] for j in range(3)) for i in range(3)
    )


# ---------------------------------------------------------------------------------------------
# spatial algebra at the vehicle origin
# ---------------------------------------------------------------------------------------------


def _motion_cross(a, b):
    """``a x b`` of two motion vectors ``(v, w)``: ``(w_a x v_b + v_a x w_b, w_a x w_b)``."""
    return (_add(_cross(a[1], b[0]), _cross(a[0], b[1])), _cross(a[1], b[1]))


def _to_body(rot, com, m):
    """``X_i m``: motion vector at the vehicle origin -> body frame at the centre ``com``."""
    v, w = m
    return (_mtv(rot, _add(v, _cross(w, com))), _mtv(rot, w))


def _from_body(rot, com, f):
    """``X_i^T f``: body-frame wrench at the centre -> vehicle frame at the origin."""
    force = _mv(rot, f[0])
    return (force, _add(_mv(rot, f[1]), _cross(com, force)))


def _spatial_dot(s, f):
    return _dot(s[0], f[0]) + _dot(s[1], f[1])


def _inertia_times(i6, m):
    """A 6x6 inertia ``((a, k), (k^T, c))`` (3x3 blocks) times a motion vector."""
    (a, k), c = i6[0], i6[1]
    v, w = m
    return (_add(_mv(a, v), _mv(k, w)), _add(_mtv(k, v), _mv(c, w)))


def _inertia_add(x, y):
    return ((_madd(x[0][0], y[0][0]), _madd(x[0][1], y[0][1])), _madd(x[1], y[1]))


def _symmetric(m):
    """``m`` read from its lower triangle (the upper entries are the same values)."""
    return tuple(tuple(m[max(i, j)][min(i, j)] for j in range(3)) for i in range(3))


def _symmetric_congruence(r, m):
    """``r @ m @ r.T`` for a symmetric ``m``: ``(r m) r^T``, lower triangle only."""
    rm = _mm(r, m)
    return _symmetric(tuple(tuple(_dot(rm[i], r[j]) for j in range(3)) for i in range(3)))


def _inertia_to_vehicle(rot, com, a, b, c, one):
    """``X^T M X`` for the body inertia ``[[a, b], [b^T, c]]`` at ``com`` (axes ``rot``).

    With ``T = [[I, -S(p)], [0, I]]`` and the rotated blocks ``a' = R a R^T`` (etc.):
    ``[[a', k], [k^T, c' + S(p) k - b'^T S(p)]]`` with ``k = b' - a' S(p)``. Rows of
    ``m S(p)`` are ``row x p``, columns of ``S(p) m`` are ``p x column``. The rotated blocks
    are stored (``_materialize``) before ``k`` and the last block use them: fused into those,
    every entry recomputed the rotations it reads.
    """
    a_r, b_r, c_r = _materialize(
        (_symmetric_congruence(rot, a), _congruence(rot, b), _symmetric_congruence(rot, c)), one,
        "rotated_inertia")
    k = _madd(b_r, tuple(_scale(-1.0, _cross(row, com)) for row in a_r))
    s_k = _transpose(tuple(_cross(com, col) for col in _transpose(k)))
    bt_s = tuple(_cross(row, com) for row in _transpose(b_r))
    c_new = _madd(c_r, tuple(_sub(x, y) for x, y in zip(s_k, bt_s)))
    return ((a_r, k), _symmetric(c_new))


def _body_wrench(p: UVMSParams, i, nu, acc, v_cur, down):
    """Left-hand-side wrench of body ``i`` at its centre, body frame (the terms of
    ``dynamics.mass_matrix_and_bias``): ``M_i a + M_A (w x v_c, 0) + nu x* M_RB nu +
    nu_r x* M_A nu_r + d_i(nu_r) + g_i``; ``acc`` is ``None`` for the vehicle (``a = 0``)."""
    v, w = nu
    v_r = _sub(v, v_cur)
    m = p.mass[i]
    inertia = _matrix(p.inertia[i])
    ma = p.added_mass[i]
    ma_ll, ma_la = _sym_block(ma, 0, 0), _sym_block(ma, 0, 3)
    ma_al, ma_aa = _sym_block(ma, 3, 0), _sym_block(ma, 3, 3)

    def ma_times(lin, ang):
        return (_add(_mv(ma_ll, lin), _mv(ma_la, ang)), _add(_mv(ma_al, lin), _mv(ma_aa, ang)))

    # nu x* (M_RB nu): (w x m v, w x I w); v x m v = 0
    h_rb_lin, h_rb_ang = _scale(m, v), _mv(inertia, w)
    force = _cross(w, h_rb_lin)
    moment = _cross(w, h_rb_ang)
    # nu_r x* (M_A nu_r)
    h_a_lin, h_a_ang = ma_times(v_r, w)
    force = _add(force, _cross(w, h_a_lin))
    moment = _add(moment, _add(_cross(w, h_a_ang), _cross(v_r, h_a_lin)))
    # M_A (a + (w x v_c, 0)) + M_RB a
    w_x_vc = _cross(w, v_cur)
    if acc is None:
        f_a, n_a = _mv(ma_ll, w_x_vc), _mv(ma_al, w_x_vc)
    else:
        f_a, n_a = ma_times(_add(acc[0], w_x_vc), acc[1])
        f_a = _add(f_a, _scale(m, acc[0]))
        n_a = _add(n_a, _mv(inertia, acc[1]))
    return _add_loads(p, i, (_add(force, f_a), _add(moment, n_a)), v_r, w, down)


def _add_loads(p: UVMSParams, i, wrench, v_r, w, down):
    """``wrench`` plus body ``i``'s damping or drag and restoring terms (body frame, centre)."""
    force, moment = wrench
    # damping (2.28) / cross-flow drag (2.29)-(2.32), on the relative velocity
    if i == 0:
        d1, d2 = p.linear_damping, p.quadratic_damping
        rel = v_r + w
        damp = tuple((d1[k] + d2[k] * jnp.abs(rel[k])) * rel[k] for k in range(6))
        force, moment = _add(force, damp[:3]), _add(moment, damp[3:])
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
    force = _sub(force, _scale(weight - buoy, down))
    moment = _add(moment, _cross(_vector(p.buoyancy_offset[i]), _scale(buoy, down)))
    return force, moment


# ---------------------------------------------------------------------------------------------
# the algorithm
# ---------------------------------------------------------------------------------------------


def trig(zeta):
    """Sines and cosines of ``[phi theta psi q1 q2 q3]`` (shared by dynamics and rates)."""
    angles = zeta[3:9]
    return [jnp.sin(a) for a in angles], [jnp.cos(a) for a in angles]


def _vehicle_rotation(sin, cos):
    """``Rz(psi) Ry(theta) Rx(phi)`` (vehicle to inertial) from the sines/cosines."""
    sf, st, sp = sin[0], sin[1], sin[2]
    cf, ct, cp = cos[0], cos[1], cos[2]
    return (
        (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
        (sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
        (-st, ct * sf, ct * cf),
    )


def _arm(p: UVMSParams, sin, cos):
    """Rotations (link frame -> vehicle frame), centres, joint motion vectors, tip.

    As ``kinematics.arm_chain``: ``R_1 = R_0 Rz(q1)``, ``R_2 = R_1 Ry(q2 - pi/2)``,
    ``R_3 = R_2 Ry(q3)``; with ``Ry(q2 - pi/2)`` columns ``(s2, 0, c2)``, ``(0, 1, 0)``,
    ``(-c2, 0, s2)``.
    """
    s1, s2, s3 = sin[3], sin[4], sin[5]
    c1, c2, c3 = cos[3], cos[4], cos[5]
    r0 = _transpose(_matrix(p.base_rotation))  # columns of R_0
    l1, l2, l3 = p.link_length[0], p.link_length[1], p.link_length[2]
    x1 = _add(_scale(c1, r0[0]), _scale(s1, r0[1]))
    y1 = _sub(_scale(c1, r0[1]), _scale(s1, r0[0]))
    z1 = r0[2]
    x2 = _add(_scale(s2, x1), _scale(c2, z1))
    z2 = _sub(_scale(s2, z1), _scale(c2, x1))
    x3 = _sub(_scale(c3, x2), _scale(s3, z2))
    z3 = _add(_scale(s3, x2), _scale(c3, z2))
    rot = [_transpose((x1, y1, z1)), _transpose((x2, y1, z2)), _transpose((x3, y1, z3))]
    o1 = _vector(p.base_position)
    o2 = _add(o1, _scale(l1, z1))
    o3 = _add(o2, _scale(l2, x2))
    com = [_add(o1, _scale(0.5 * l1, z1)), _add(o2, _scale(0.5 * l2, x2)),
           _add(o3, _scale(0.5 * l3, x3))]
    axes = [z1, y1, y1]
    joints = [(_cross(o, a), a) for o, a in zip((o1, o2, o3), axes)]
    return rot, com, joints, _add(o3, _scale(l3, x3))


def _mass_and_bias(p: UVMSParams, zeta, xi, sin, cos, one, f_ee=None):
    """M (lower triangle, nested lists) and ``h - J_e^T f_ee`` (list of 9) by CRBA + RNEA."""
    r_v = _vehicle_rotation(sin, cos)
    rot, com, joints, tip = _arm(p, sin, cos)
    r_v, rot, com, joints, tip = _materialize((r_v, rot, com, joints, tip), one, "kinematics")
    v_cur = _mtv(r_v, _vector(p.current))  # current, vehicle frame
    down = r_v[2]  # inertial z (down) in the vehicle frame
    dq = [xi[6], xi[7], xi[8]]

    # vehicle (body 0: frame at its centre, X_0 = I, a_0 = 0)
    nu = ((xi[0], xi[1], xi[2]), (xi[3], xi[4], xi[5]))
    wrench = [_body_wrench(p, 0, nu, None, v_cur, down)]
    vel, acc = nu, None
    bodies = []
    for i in range(3):
        s_dq = (_scale(dq[i], joints[i][0]), _scale(dq[i], joints[i][1]))
        vel = (_add(vel[0], s_dq[0]), _add(vel[1], s_dq[1]))
        a_i = _motion_cross(vel, s_dq)
        acc = a_i if acc is None else (_add(acc[0], a_i[0]), _add(acc[1], a_i[1]))
        r, c = rot[i], com[i]
        bodies.append((_to_body(r, c, vel), _to_body(r, c, acc), _mtv(r, v_cur), _mtv(r, down)))
    bodies = _materialize(bodies, one, "body_motion")
    local = _materialize([_body_wrench(p, i + 1, *bodies[i]) for i in range(3)], one,
                         "body_wrench")
    for i in range(3):
        wrench.append(_from_body(rot[i], com[i], local[i]))

    if f_ee is not None:
        f = _mtv(r_v, tuple(f_ee))
        ext = (_scale(-1.0, f), _scale(-1.0, _cross(tip, f)))
        wrench[3] = (_add(wrench[3][0], ext[0]), _add(wrench[3][1], ext[1]))

    wrench = _materialize(wrench, one, "wrench")
    # composite wrenches and inertias, from the tip inwards
    inertias = []
    for i in range(4):
        ma = p.added_mass[i]
        a = tuple(tuple(x + p.mass[i] if r == cc else x for cc, x in enumerate(row))
                  for r, row in enumerate(_sym_block(ma, 0, 0)))
        b = _sym_block(ma, 0, 3)
        c = _madd(_sym_block(ma, 3, 3), _matrix(p.inertia[i]))
        inertias.append(((a, b), c) if i == 0 else _inertia_to_vehicle(
            rot[i - 1], com[i - 1], a, b, c, one))
    inertias = _materialize(inertias, one, "inertia")
    comp_i, comp_f = inertias[3], wrench[3]
    cols, h_q = [None] * 3, [None] * 3
    for j in (2, 1, 0):
        if j < 2:
            comp_i = _inertia_add(comp_i, inertias[j + 1])
            comp_f = (_add(comp_f[0], wrench[j + 1][0]), _add(comp_f[1], wrench[j + 1][1]))
        cols[j] = _inertia_times(comp_i, joints[j])
        h_q[j] = _spatial_dot(joints[j], comp_f)
    comp_i = _inertia_add(comp_i, inertias[0])
    comp_f = (_add(comp_f[0], wrench[0][0]), _add(comp_f[1], wrench[0][1]))

    cols, h_q, comp_i, comp_f = _materialize((cols, h_q, comp_i, comp_f), one, "composite")
    (a, k), c = comp_i
    low = [[None] * 9 for _ in range(9)]
    for r in range(3):
        for cc in range(r + 1):
            low[r][cc] = a[r][cc]
            low[r + 3][cc + 3] = c[r][cc]
        for cc in range(3):
            low[r + 3][cc] = k[cc][r]
    for j in range(3):
        col = cols[j][0] + cols[j][1]
        for r in range(6):
            low[6 + j][r] = col[r]
        for kk in range(j + 1):
            low[6 + j][6 + kk] = _spatial_dot(joints[kk], cols[j])
    bias = list(comp_f[0] + comp_f[1]) + h_q
    return low, bias


def coordinate_rates(xi, sin, cos):
    """``(J_I^b)^-1 xi`` as ``kinematics.coordinate_rates`` (with its gimbal-lock clamp)."""
    r_v = _vehicle_rotation(sin, cos)
    eta1 = _mv(r_v, (xi[0], xi[1], xi[2]))
    sf, st, cf, ct = sin[0], sin[1], cos[0], cos[1]
    ct = jnp.where(jnp.abs(ct) < GIMBAL_LOCK_COS, jnp.copysign(GIMBAL_LOCK_COS, ct), ct)
    tt = st / ct
    p_, q_, r_ = xi[3], xi[4], xi[5]
    eta2 = (p_ + sf * tt * q_ + cf * tt * r_, cf * q_ - sf * r_, sf / ct * q_ + cf / ct * r_)
    return list(eta1) + list(eta2) + [xi[6], xi[7], xi[8]]


def entries(vector):
    """The scalars ``vector[..., k]`` of a (..., n) array, as a list (the form used here)."""
    return [vector[..., k] for k in range(vector.shape[-1])]


def _runtime_one(zeta):
    """1, computed from the state so that XLA cannot fold it (``_materialize``)."""
    return 1.0 + 0.0 * zeta[0]


def derivative(p: UVMSParams, zeta, xi, tau, f_ee=None):
    """``(zeta_dot, xi_dot)`` as two lists of 9 scalars from lists ``zeta``, ``xi``, ``tau``
    of 9 scalars (``entries``) and an optional inertial end-effector force list ``f_ee`` (3)."""
    sin, cos = trig(zeta)
    return coordinate_rates(xi, sin, cos), _xi_dot(p, zeta, xi, tau,
                                                   [] if f_ee is None else list(f_ee))


def _xi_dot_and_factor(p: UVMSParams, zeta, xi, tau, f_ee):
    """xi_dot (list of 9) by CRBA + RNEA, and the Cholesky factor of M it solved with."""
    one = _runtime_one(zeta)
    sin, cos = _materialize(trig(zeta), one, "trig")
    low, bias = _mass_and_bias(p, zeta, xi, sin, cos, one, f_ee or None)
    factor = cholesky_factor_entries(lambda r, c: low[r][c], 9)
    return cholesky_solve_factored(factor, [tau[k] - bias[k] for k in range(9)]), factor


@jax.custom_jvp
def _xi_dot(p: UVMSParams, zeta, xi, tau, f_ee):
    """xi_dot (list of 9) by CRBA + RNEA; ``f_ee`` a list of 3 scalars or ``[]``.

    Derivatives: ``_xi_dot_jvp``, the analytical rule of forward dynamics.
    """
    return _xi_dot_and_factor(p, zeta, xi, tau, f_ee)[0]


def jvp_of_perturbed(fn, primals, tangents):
    """``jax.jvp(fn, primals, tangents)[1]`` over only the arguments whose tangents are not
    all symbolic zeros (a ``custom_jvp`` rule registered with ``symbolic_zeros=True``); the
    others are held constant, so no work is spent on their zero tangents. Zero leaves of a
    perturbed argument are made dense. ``None`` when nothing is perturbed."""
    def is_zero(t):
        return isinstance(t, SymbolicZero)

    live = [i for i, t in enumerate(tangents)
            if not all(map(is_zero, jax.tree_util.tree_leaves(t, is_leaf=is_zero)))]
    if not live:
        return None

    def restricted(*args):
        full = list(primals)
        for i, a in zip(live, args):
            full[i] = a
        return fn(*full)

    dense = [jax.tree_util.tree_map(lambda t: jnp.zeros(t.shape, t.dtype) if is_zero(t) else t,
                                    tangents[i], is_leaf=is_zero) for i in live]
    return jax.jvp(restricted, tuple(primals[i] for i in live), tuple(dense))[1]


def _inverse_dynamics(p: UVMSParams, zeta, xi, acc, f_ee):
    """``M acc + h - J_e^T f_ee`` (2.38) by the Jacobian path (``dynamics``), on lists."""
    from jaxuvms.dynamics import dynamics  # the reference; it imports this module

    p = param_arrays(p)
    zeta, xi, acc = (jnp.stack(v, -1) for v in (zeta, xi, acc))
    tau = dynamics.generalized_torque(p, zeta, xi, xi, acc)
    if f_ee:
        tau = tau - dynamics.end_effector_force(p, zeta, jnp.stack(f_ee, -1))
    return entries(tau)


def _xi_dot_jvp(primals, tangents):
    """Analytical derivative of forward dynamics (as Carpentier and Mansard, RSS 2018, derive
    it for rigid bodies): differentiating ``ID(zeta, xi, xi_dot) = tau``, (2.38) with
    ``ID = M a + h - J_e^T f_ee``, gives

        d xi_dot = M^-1 (d tau - dID),   dID the derivative of ID at fixed ``a = xi_dot``,

    solved with the Cholesky factor of the primal solve. ``dID`` is forward mode through
    ``dynamics.generalized_torque`` (body Jacobians, matrix-vector products), never through
    M, its factorisation or the scalar form: against differentiating the Jacobian path's
    ``cholesky_solve(M, tau - h)`` that gradient ran 1.4x faster at 8 members, 11% slower at
    256, and the closed-loop gradient of the tuner 1.56x faster (benchmarks/README.md,
    "Derivative rules"). Tangents that are symbolic zeros (the plant's parameters while
    gains are tuned) cost nothing.
    """
    p, zeta, xi, tau, f_ee = primals
    dtau = tangents[3]
    acc, factor = _xi_dot_and_factor(p, zeta, xi, tau, f_ee)
    d_id = jvp_of_perturbed(lambda q, z, x, f: _inverse_dynamics(q, z, x, acc, f),
                            (p, zeta, xi, f_ee), tangents[:3] + tangents[4:])
    rhs = [jnp.zeros_like(a) if isinstance(t, SymbolicZero) else t for a, t in zip(acc, dtau)]
    if d_id is not None:
        rhs = [r - d for r, d in zip(rhs, d_id)]
    return acc, cholesky_solve_factored(factor, rhs)


_xi_dot.defjvp(_xi_dot_jvp, symbolic_zeros=True)


@jax.jit
def mass_matrix_and_bias(p: UVMSParams, zeta, xi):
    """M (9, 9) and h (9,) by CRBA + RNEA (equal to ``dynamics.mass_matrix_and_bias``)."""
    zeta, xi = entries(zeta), entries(xi)
    sin, cos = trig(zeta)
    low, bias = _mass_and_bias(p, zeta, xi, sin, cos, _runtime_one(zeta))
    mass = jnp.stack([jnp.stack([low[max(r, c)][min(r, c)] for c in range(9)], -1)
                      for r in range(9)], -2)
    return mass, jnp.stack(bias, -1)


@jax.jit
def forward_dynamics(p: UVMSParams, zeta, xi, tau, f_ee=None):
    """xi_dot (9,) of (2.38) by CRBA + RNEA: ``M^-1 (tau + J_e^T f_ee - h)``."""
    checks.inputs(p, zeta, xi, tau, f_ee)
    f_ee = None if f_ee is None else entries(f_ee)
    return jnp.stack(derivative(p, entries(zeta), entries(xi), entries(tau), f_ee)[1], -1)
