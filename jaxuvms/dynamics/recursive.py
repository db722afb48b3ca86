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
contractions per member (SPEC section 9); eight stages are stored once each
(``scalar.materialize``) so that XLA does not recompute them in every consumer, and the
parameters are read as ``ParamEntries`` (converted once before a loop). The vector, spatial
and per-body kernels are ``scalar``'s (shared with ``nominal``). Derivatives: ``_xi_dot`` is a
``custom_jvp`` with the analytical rule of forward dynamics, ``M^-1 (d tau - dID)``, where
``dID`` is forward mode through the reference path's inverse dynamics in matrix-vector form
(``body_terms.generalized_torque``). benchmarks/README.md has the measurements.
Structural zeros (joint axes along local z and y, the drag's axial component, the
irrotational current) are skipped, parameter values are not assumed: every field stays
batchable and differentiable. Inertias are used through their lower triangle (``validate``
checks symmetry). ``tests/dynamics/test_recursive.py`` pins this path to the reference to
1e-12 (float64).
"""

from __future__ import annotations

import dataclasses
from collections import namedtuple

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from jaxuvms.dynamics import body_terms, checks
from jaxuvms.dynamics import scalar as sc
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


def _body_wrench(p: UVMSParams, i, nu, acc, v_cur, down):
    """Left-hand-side wrench of body ``i`` at its centre, body frame (the terms of
    ``dynamics.mass_matrix_and_bias``): ``M_i a + M_A (w x v_c, 0) + nu x* M_RB nu +
    nu_r x* M_A nu_r + d_i(nu_r) + g_i``; ``acc`` is ``None`` for the vehicle (``a = 0``)."""
    v, w = nu
    v_r = sc.sub(v, v_cur)
    m = p.mass[i]
    inertia = sc.matrix(p.inertia[i])
    ma = p.added_mass[i]
    ma_ll, ma_la = sc.sym_block(ma, 0, 0), sc.sym_block(ma, 0, 3)
    ma_al, ma_aa = sc.sym_block(ma, 3, 0), sc.sym_block(ma, 3, 3)

    def ma_times(lin, ang):
        return (sc.add(sc.mv(ma_ll, lin), sc.mv(ma_la, ang)),
                sc.add(sc.mv(ma_al, lin), sc.mv(ma_aa, ang)))

    # nu x* (M_RB nu): (w x m v, w x I w); v x m v = 0
    h_rb_lin, h_rb_ang = sc.scale(m, v), sc.mv(inertia, w)
    force = sc.cross(w, h_rb_lin)
    moment = sc.cross(w, h_rb_ang)
    # nu_r x* (M_A nu_r)
    h_a_lin, h_a_ang = ma_times(v_r, w)
    force = sc.add(force, sc.cross(w, h_a_lin))
    moment = sc.add(moment, sc.add(sc.cross(w, h_a_ang), sc.cross(v_r, h_a_lin)))
    # M_A (a + (w x v_c, 0)) + M_RB a
    w_x_vc = sc.cross(w, v_cur)
    if acc is None:
        f_a, n_a = sc.mv(ma_ll, w_x_vc), sc.mv(ma_al, w_x_vc)
    else:
        f_a, n_a = ma_times(sc.add(acc[0], w_x_vc), acc[1])
        f_a = sc.add(f_a, sc.scale(m, acc[0]))
        n_a = sc.add(n_a, sc.mv(inertia, acc[1]))
    return sc.add_loads(p, i, (sc.add(force, f_a), sc.add(moment, n_a)), v_r, w, down)


# ---------------------------------------------------------------------------------------------
# the algorithm
# ---------------------------------------------------------------------------------------------


def trig(zeta):
    """Sines and cosines of ``[phi theta psi q1 q2 q3]`` (shared by dynamics and rates)."""
    angles = zeta[3:9]
    return [jnp.sin(a) for a in angles], [jnp.cos(a) for a in angles]


def _mass_and_bias(p: UVMSParams, zeta, xi, sin, cos, one, f_ee=None):
    """M (lower triangle, nested lists) and ``h - J_e^T f_ee`` (list of 9) by CRBA + RNEA."""
    r_v = sc.vehicle_rotation(sin, cos)
    rot, com, joints, tip = sc.arm(p, sin, cos)
    r_v, rot, com, joints, tip = sc.materialize((r_v, rot, com, joints, tip), one, "kinematics")
    v_cur = sc.mtv(r_v, sc.vector(p.current))  # current, vehicle frame
    down = r_v[2]  # inertial z (down) in the vehicle frame
    dq = [xi[6], xi[7], xi[8]]

    # vehicle (body 0: frame at its centre, X_0 = I, a_0 = 0)
    nu = ((xi[0], xi[1], xi[2]), (xi[3], xi[4], xi[5]))
    wrench = [_body_wrench(p, 0, nu, None, v_cur, down)]
    vel, acc = nu, None
    bodies = []
    for i in range(3):
        s_dq = (sc.scale(dq[i], joints[i][0]), sc.scale(dq[i], joints[i][1]))
        vel = (sc.add(vel[0], s_dq[0]), sc.add(vel[1], s_dq[1]))
        a_i = sc.motion_cross(vel, s_dq)
        acc = a_i if acc is None else (sc.add(acc[0], a_i[0]), sc.add(acc[1], a_i[1]))
        r, c = rot[i], com[i]
        bodies.append((sc.to_body(r, c, vel), sc.to_body(r, c, acc), sc.mtv(r, v_cur),
                       sc.mtv(r, down)))
    bodies = sc.materialize(bodies, one, "body_motion")
    local = sc.materialize([_body_wrench(p, i + 1, *bodies[i]) for i in range(3)], one,
                           "body_wrench")
    for i in range(3):
        wrench.append(sc.from_body(rot[i], com[i], local[i]))

    if f_ee is not None:
        f = sc.mtv(r_v, tuple(f_ee))
        ext = (sc.scale(-1.0, f), sc.scale(-1.0, sc.cross(tip, f)))
        wrench[3] = (sc.add(wrench[3][0], ext[0]), sc.add(wrench[3][1], ext[1]))

    wrench = sc.materialize(wrench, one, "wrench")
    # composite wrenches and inertias, from the tip inwards
    inertias = []
    for i in range(4):
        ma = p.added_mass[i]
        a = tuple(tuple(x + p.mass[i] if r == cc else x for cc, x in enumerate(row))
                  for r, row in enumerate(sc.sym_block(ma, 0, 0)))
        b = sc.sym_block(ma, 0, 3)
        c = sc.madd(sc.sym_block(ma, 3, 3), sc.matrix(p.inertia[i]))
        inertias.append(((a, b), c) if i == 0 else sc.inertia_to_vehicle(
            rot[i - 1], com[i - 1], a, b, c, one))
    inertias = sc.materialize(inertias, one, "inertia")
    comp_i, comp_f = inertias[3], wrench[3]
    cols, h_q = [None] * 3, [None] * 3
    for j in (2, 1, 0):
        if j < 2:
            comp_i = sc.inertia_add(comp_i, inertias[j + 1])
            comp_f = (sc.add(comp_f[0], wrench[j + 1][0]), sc.add(comp_f[1], wrench[j + 1][1]))
        cols[j] = sc.inertia_times(comp_i, joints[j])
        h_q[j] = sc.spatial_dot(joints[j], comp_f)
    comp_i = sc.inertia_add(comp_i, inertias[0])
    comp_f = (sc.add(comp_f[0], wrench[0][0]), sc.add(comp_f[1], wrench[0][1]))

    cols, h_q, comp_i, comp_f = sc.materialize((cols, h_q, comp_i, comp_f), one, "composite")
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
            low[6 + j][6 + kk] = sc.spatial_dot(joints[kk], cols[j])
    bias = list(comp_f[0] + comp_f[1]) + h_q
    return low, bias


def coordinate_rates(xi, sin, cos):
    """``(J_I^b)^-1 xi`` as ``kinematics.coordinate_rates`` (with its gimbal-lock clamp)."""
    return sc.base_rates(sin, cos, xi) + [xi[6], xi[7], xi[8]]


def entries(vector):
    """The scalars ``vector[..., k]`` of a (..., n) array, as a list (the form used here)."""
    return [vector[..., k] for k in range(vector.shape[-1])]


def derivative(p: UVMSParams, zeta, xi, tau, f_ee=None):
    """``(zeta_dot, xi_dot)`` as two lists of 9 scalars from lists ``zeta``, ``xi``, ``tau``
    of 9 scalars (``entries``) and an optional inertial end-effector force list ``f_ee`` (3)."""
    sin, cos = trig(zeta)
    return coordinate_rates(xi, sin, cos), _xi_dot(p, zeta, xi, tau,
                                                   [] if f_ee is None else list(f_ee))


def _xi_dot_and_factor(p: UVMSParams, zeta, xi, tau, f_ee):
    """xi_dot (list of 9) by CRBA + RNEA, and the Cholesky factor of M it solved with."""
    one = sc.runtime_one(zeta)
    sin, cos = sc.materialize(trig(zeta), one, "trig")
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
    """``M acc + h - J_e^T f_ee`` (2.38) by the Jacobian path (``body_terms``), on lists."""
    p = param_arrays(p)
    zeta, xi, acc = (jnp.stack(v, -1) for v in (zeta, xi, acc))
    tau = body_terms.generalized_torque(p, zeta, xi, xi, acc)
    if f_ee:
        tau = tau - body_terms.end_effector_force(p, zeta, jnp.stack(f_ee, -1))
    return entries(tau)


def _xi_dot_jvp(primals, tangents):
    """Analytical derivative of forward dynamics (as Carpentier and Mansard, RSS 2018, derive
    it for rigid bodies): differentiating ``ID(zeta, xi, xi_dot) = tau``, (2.38) with
    ``ID = M a + h - J_e^T f_ee``, gives

        d xi_dot = M^-1 (d tau - dID),   dID the derivative of ID at fixed ``a = xi_dot``,

    solved with the Cholesky factor of the primal solve. ``dID`` is forward mode through
    ``body_terms.generalized_torque`` (body Jacobians, matrix-vector products), never through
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
    low, bias = _mass_and_bias(p, zeta, xi, sin, cos, sc.runtime_one(zeta))
    mass = jnp.stack([jnp.stack([low[max(r, c)][min(r, c)] for c in range(9)], -1)
                      for r in range(9)], -2)
    return mass, jnp.stack(bias, -1)


@jax.jit
def forward_dynamics(p: UVMSParams, zeta, xi, tau, f_ee=None):
    """xi_dot (9,) of (2.38) by CRBA + RNEA: ``M^-1 (tau + J_e^T f_ee - h)``."""
    checks.inputs(p, zeta, xi, tau, f_ee)
    f_ee = None if f_ee is None else entries(f_ee)
    return jnp.stack(derivative(p, entries(zeta), entries(xi), entries(tau), f_ee)[1], -1)
