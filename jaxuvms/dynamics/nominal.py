"""The products of the model a controller needs, by recursive Newton-Euler in scalar form.

The joint-space laws of Chapter 3 evaluate their nominal model as ``M(zeta) a + C(zeta, xi) y
+ D + G + H_c`` (computed torque (3.33): ``y = xi``; the sliding-mode law (3.65):
``y = xi + s_n``, since ``C xi + C s_n = C (xi + s_n)``). This module computes that torque in one
RNEA pass (velocities and accelerations outwards, body wrenches, projections inwards), without
forming ``M`` or ``C`` and without the composite inertias of the CRBA. It uses the scalar
structure-of-arrays form of ``recursive`` (see there for why), with the kernels of ``scalar``,
and equals the Jacobian reference path of ``dynamics`` (``mass_matrix``, ``coriolis_matrix``,
``damping``, ``restoring``, ``current_forces``) to rounding (``tests/dynamics/test_nominal.py``,
1e-12).

The definition of C is the reference's (body by body, ``M_dot - 2C`` skew):
``C = sum_i J_i^T (M_i J_i_dot + C_RB(nu_i) J_i + C_A(nu_r,i) J_i)``, (2.21), (2.39). So body
``i`` contributes, with ``u_i = J_i y`` and ``alpha_i = J_i a + J_i_dot y``:

    M_i alpha_i + C_RB(nu_i) u_i + C_A(nu_r,i) (u_i - nu_c,i) + M_A,i (w_i x v_c,i, 0) + d_i + g_i

(``- C_A(nu_r) nu_c`` is the current's part of ``H_c``). In the vehicle frame, at the vehicle
origin, with the joint motion vectors ``s_j``, the arm's velocity relative to the vehicle
``V_rel,i = sum_{j<=i} s_j dq_j`` and ``U_i = y_0 + sum_{j<=i} s_j y_j``:
``J_i_dot y = X_i (sum_{j<=i} V_rel,j x s_j y_j + U_i x V_rel,i)`` (``ds_j/dt = V_rel,j x s_j``,
``dX_i/dt m = X_i (m x V_rel,i)``).

Also the velocity transform ``J_I^b`` of (2.12) and its rate, applied to vectors in closed form
(``R_I^B``, ``J_ab`` corrected as SPEC section 1, identity on the joints).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxuvms.dynamics import body_terms
from jaxuvms.dynamics import recursive as rc
from jaxuvms.dynamics import scalar as sc
from jaxuvms.dynamics.params import UVMSParams


def _body_wrench(p: UVMSParams, i, nu, u, alpha, v_cur, down):
    """Body ``i``'s wrench at its centre, body frame (module docstring): inertial, Coriolis
    (the reference's C applied to ``u``), current, damping/drag and restoring terms."""
    v, w = nu
    uv, uw = u
    v_r = sc.sub(v, v_cur)
    m = p.mass[i]
    inertia = sc.matrix(p.inertia[i])
    ma = p.added_mass[i]
    ma_ll, ma_la = sc.sym_block(ma, 0, 0), sc.sym_block(ma, 0, 3)
    ma_al, ma_aa = sc.sym_block(ma, 3, 0), sc.sym_block(ma, 3, 3)

    def ma_times(lin, ang):
        return (sc.add(sc.mv(ma_ll, lin), sc.mv(ma_la, ang)),
                sc.add(sc.mv(ma_al, lin), sc.mv(ma_aa, ang)))

    # C_RB(nu) u = (u_w x m v, u_v x m v + u_w x I w), (2.21)
    h_lin, h_ang = sc.scale(m, v), sc.mv(inertia, w)
    force = sc.cross(uw, h_lin)
    moment = sc.add(sc.cross(uv, h_lin), sc.cross(uw, h_ang))
    # C_A(nu_r) (u - nu_c), nu_c = (v_c, 0)
    a_lin, a_ang = ma_times(v_r, w)
    force = sc.add(force, sc.cross(uw, a_lin))
    moment = sc.add(moment, sc.add(sc.cross(sc.sub(uv, v_cur), a_lin), sc.cross(uw, a_ang)))
    # (M_RB + M_A) alpha + M_A (w x v_c, 0)
    f_a, n_a = ma_times(sc.add(alpha[0], sc.cross(w, v_cur)), alpha[1])
    force = sc.add(force, sc.add(f_a, sc.scale(m, alpha[0])))
    moment = sc.add(moment, sc.add(n_a, sc.mv(inertia, alpha[1])))
    return sc.add_loads(p, i, (force, moment), v_r, w, down)


def _torque(p: UVMSParams, zeta, xi, y, a):
    """``M a + C(xi) y + D + G + H_c`` as a list of 9 scalars from lists of 9 scalars."""
    one = sc.runtime_one(zeta)
    sin, cos = sc.materialize(rc.trig(zeta), one, "trig")
    r_v = sc.vehicle_rotation(sin, cos)
    rot, com, joints, _ = sc.arm(p, sin, cos)
    r_v, rot, com, joints = sc.materialize((r_v, rot, com, joints), one, "kinematics")
    v_cur = sc.mtv(r_v, sc.vector(p.current))
    down = r_v[2]

    def twist(x):
        return ((x[0], x[1], x[2]), (x[3], x[4], x[5]))

    def plus(m, n):
        return (sc.add(m[0], n[0]), sc.add(m[1], n[1]))

    def times(s, m):
        return (sc.scale(s, m[0]), sc.scale(s, m[1]))

    nu, u, acc = twist(xi), twist(y), twist(a)
    wrench = [_body_wrench(p, 0, nu, u, acc, v_cur, down)]
    v_rel = None
    bodies = []
    for i in range(3):
        s = joints[i]
        s_dq = times(xi[6 + i], s)
        v_rel = s_dq if v_rel is None else plus(v_rel, s_dq)
        nu, u = plus(nu, s_dq), plus(u, times(y[6 + i], s))
        acc = plus(plus(acc, times(a[6 + i], s)), sc.motion_cross(v_rel, times(y[6 + i], s)))
        alpha = plus(acc, sc.motion_cross(u, v_rel))
        r, c = rot[i], com[i]
        bodies.append((sc.to_body(r, c, nu), sc.to_body(r, c, u), sc.to_body(r, c, alpha),
                       sc.mtv(r, v_cur), sc.mtv(r, down)))
    bodies = sc.materialize(bodies, one, "body_motion")
    local = sc.materialize([_body_wrench(p, i + 1, *bodies[i]) for i in range(3)], one,
                            "body_wrench")
    for i in range(3):
        wrench.append(sc.from_body(rot[i], com[i], local[i]))
    wrench = sc.materialize(wrench, one, "wrench")
    total, h_q = wrench[3], [None] * 3
    for j in (2, 1, 0):
        if j < 2:
            total = plus(total, wrench[j + 1])
        h_q[j] = sc.spatial_dot(joints[j], total)
    total = plus(total, wrench[0])
    return list(total[0] + total[1]) + h_q


@jax.custom_jvp
def _nominal_torque(p: UVMSParams, zeta, xi, y, a):
    """``M(zeta) a + C(zeta, xi) y + D(zeta, xi) + G(zeta) + H_c(zeta, xi)`` (9,), (2.38).

    ``y = xi`` gives ``dynamics.inverse_dynamics(p, zeta, xi, a)``; the laws of Chapter 3 use
    it with their commanded acceleration ``a`` and ``y = xi`` (3.33) or ``xi + s_n`` (3.65).
    Derivatives come from the Jacobian path in matrix-vector form
    (``body_terms.generalized_torque``), as the plant's (``recursive``); tangents that are
    symbolic zeros (the nominal model's parameters while gains are tuned) cost nothing. That
    gradient ran 2.4x faster than through the Jacobian path forming M and C (8 and 256
    members); reverse mode through the scalar form was as fast at 8 members and 2.4x faster
    at 256, but compiled 4.5x longer (benchmarks/README.md, "Derivative rules").
    """
    e = rc.entries
    return jnp.stack(_torque(p, e(zeta), e(xi), e(y), e(a)), -1)


def _nominal_torque_jvp(primals, tangents):
    return _nominal_torque(*primals), rc.jvp_of_perturbed(body_terms.generalized_torque,
                                                          primals, tangents)


_nominal_torque.defjvp(_nominal_torque_jvp, symbolic_zeros=True)


nominal_torque = jax.jit(_nominal_torque)


def velocity_transform_times(sin, cos, v):
    """``J_I^b(zeta) v`` (2.12) for a list ``v`` of 9: ``(R_I^B v_1, J_ab v_2, v_3)``, with
    ``sin``/``cos`` of ``[phi theta psi q1 q2 q3]`` (``recursive.trig``)."""
    r_v = sc.vehicle_rotation(sin, cos)
    sf, st, cf, ct = sin[0], sin[1], cos[0], cos[1]
    lin = sc.mtv(r_v, (v[0], v[1], v[2]))
    ang = (v[3] - st * v[5], cf * v[4] + ct * sf * v[5], -sf * v[4] + ct * cf * v[5])  # (2.5)
    return list(lin) + list(ang) + list(v[6:9])


def velocity_transform_rate_times(sin, cos, zeta_dot, v):
    """``(d/dt J_I^b) v`` along ``zeta_dot`` (lists of 9), as ``jax.jvp`` of ``J_I^b`` gives it.

    ``d(R_I^B)/dt = -S(omega) R_I^B`` with ``omega = J_ab eta2_dot``; ``J_ab`` differentiated in
    ``phi``, ``theta``; the joint block is constant.
    """
    r_v = sc.vehicle_rotation(sin, cos)
    sf, st, cf, ct = sin[0], sin[1], cos[0], cos[1]
    dphi, dtheta, dpsi = zeta_dot[3], zeta_dot[4], zeta_dot[5]
    omega = (dphi - st * dpsi, cf * dtheta + ct * sf * dpsi, -sf * dtheta + ct * cf * dpsi)
    lin = sc.cross(sc.mtv(r_v, (v[0], v[1], v[2])), omega)
    ang = (-ct * dtheta * v[5],
           -sf * dphi * v[4] + (ct * cf * dphi - st * sf * dtheta) * v[5],
           -cf * dphi * v[4] - (ct * sf * dphi + st * cf * dtheta) * v[5])
    zero = 0.0 * v[6]
    return list(lin) + list(ang) + [zero, zero, zero]
