"""Equations of motion (2.38) of any ``Model`` by recursive Newton-Euler and CRBA.

    M(zeta) xi_dot + h(zeta, xi) = tau,    h = C(zeta, xi) xi + D(zeta, xi) + G(zeta) + H_c

for the bodies and joints of a static ``Structure`` (``jaxuvms.dynamics.model``), unrolled at
trace time (Python loops over the static joints, no Python control flow on traced values).
Vector sizes are ``n_dof`` = 6 + n for a floating base, n for a fixed one:
``zeta = [x y z phi theta psi, q]`` (inertial position, ZYX Euler angles, NED; joint
positions), ``xi = [u v w p q r, dq]`` (the base twist in its body frame, joint rates), as
(2.1); a fixed base drops the first six.

Featherstone's algorithms (Rigid Body Dynamics Algorithms, 2008) in body coordinates, twist
order ``[v; w]`` (linear first, as Fossen) at each body-frame origin:
  * ``X_i`` maps a parent twist to body ``i``: ``w_i = R^T w_p``, ``v_i = R^T (v_p + w_p x r)``
    with ``(r, R)`` the joint's placement composed with its motion; joint motion vectors are
    ``S = (0, a)`` (revolute) or ``(a, 0)`` (prismatic) in the child frame;
  * velocities ``nu_i = X_i nu_p + S_i dq_i``, accelerations
    ``a_i = X_i a_p + S_i ddq_i + nu_i x S_i dq_i`` (the base: ``xi_dot[:6]``; fixed: 0);
  * each body's left-hand-side wrench at its origin, (2.13)-(2.14) with (2.19)-(2.21):

        f_i = (M_RB,i + M_A,i) a_i + M_A,i (w_i x v_c,i, 0) + nu_i x* M_RB,i nu_i
              + nu_r,i x* M_A,i nu_r,i + d_i(nu_r,i) + g_i,      nu_r,i = nu_i - (v_c,i, 0)

    (the exact relative-velocity form of Fossen 2011, ch. 10, as ``dynamics`` writes it;
    ``v_c,i`` the inertial current (2.33) in body axes; ``d_i`` damping (2.28) or cross-flow
    drag (2.29)-(2.32), ``g_i`` weight at the centre of mass and buoyancy at the centre of
    buoyancy (2.36));
  * wrenches summed inwards, ``f_p += X_i^T f_i``; ``tau_j = S_j . f_(j+1)``, the base's six
    entries ``f_0`` (2.27);
  * ``M`` from composite inertias ``I^c_p += X_i^T I^c_i X_i`` (CRBA), added mass inside every
    body's inertia (never a force from a differenced acceleration).
Written as scalar arithmetic (with the kernels of ``scalar``): every 3-vector, 3x3 matrix,
twist, wrench and block spatial inertia is a Python tuple of JAX scalars, so that under
``vmap`` each scalar is one contiguous array over the batch and the algorithm is elementwise
arithmetic XLA fuses, not small strided 3x3 and 6x6 contractions (SPEC section 9; under
``vmap`` a 3x3 product is a batched dot kernel of its own). The
static structure is resolved at trace time: structural zeros and ones are Python floats that
cost nothing (``_prod``, ``_sum``): a joint about a coordinate axis (``Joint.coordinate_axis``)
rotates by ``Rx``/``Ry``/``Rz`` with their zeros, its ``S`` reads one component, a fixed base
has a zero twist and the inertial vertical ``(0, 0, 1)``, a cylinder along a coordinate axis
drops that component of its cross-flow; spatial transforms act as a rotation and a cross
product, never a 6x6 product; the composite inertias move to the parent as a rotation and a
translation of their 3x3 blocks (``scalar.inertia_to_vehicle``); M's entries go straight into
the Cholesky factorisation (``spatial.cholesky_factor_entries``); each stage (placements,
kinematics, twists, body wrenches, composite inertias, M) is stored once (``_cut``) so that
XLA:CPU does not recompute it inside every consumer. Every number stays a traced leaf of
``ModelParams``. ``mass_matrix_and_bias`` runs the CRBA and the RNEA on one forward kinematics
(``forward_dynamics``, ``step`` and the bench arm's servo substep use it). XLA's FLOP count and
the time per member-step against the seed's former fast path: ``benchmarks/README.md``,
"Generic dynamics".
Derivatives of the forward dynamics: the analytical rule ``d xi_dot = M^-1 (d tau - dID)``
(``_xi_dot_jvp``), ``dID`` forward mode through this module's
RNEA; everything else is differentiated as written (``tests/dynamics/test_chain_derivatives.py``
pins the rule to autodiff of ``M^-1 (tau - h)``).

End-effector (the tool point ``ModelParams.tool_position``, fixed in the last body): its
inertial position, the Jacobian ``J`` (3, n_dof) with ``x_e_dot = J xi`` (4.4) and
``J_dot xi``; an optional inertial force ``f_ee`` on it enters (2.38) as ``J^T f_ee``
(``forward_dynamics``, ``state_derivative``, ``step``), as the seed's ``dynamics``
does. ``tests/dynamics/test_chain*.py`` pin this to Pinocchio (rigid
part, random chains and trees), to ``jaxuvms.dynamics`` (the seed model, in water with a
current) and to Fossen's equations (n = 0).
"""

from __future__ import annotations

import functools

import chex
import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from jaxuvms.dynamics import checks
from jaxuvms.dynamics import scalar as sc
from jaxuvms.dynamics.kinematics import body_to_inertial_rotation
from jaxuvms.dynamics.model import Model, ModelParams, Structure
from jaxuvms.dynamics.spatial import (
    cholesky_factor_entries,
    cholesky_solve_factored,
    safe_norm,
    skew,
)
from jaxuvms.dynamics.stepping import (
    DEFAULT_DT,
    METHODS,
    Rollout,
    State,
    floating_state_is_valid,
    rk4,
    scan_rollout,
)

def _check(model, **vectors):
    if not isinstance(model, Model) or not isinstance(model.structure, Structure):
        raise TypeError(f"model: expected a Model(structure, params), got {type(model).__name__}")
    n = model.structure.n_dof
    meaning = (f"6 base + {model.structure.n_joints} joints"
               if model.structure.base == "floating" else f"{n} joints")
    for name, value in vectors.items():
        checks.vector(name, value, n, meaning)


def _n_base(structure: Structure) -> int:
    return 6 if structure.base == "floating" else 0


# Scalars with structural zeros. A structural zero (a coordinate axis's other components, a
# fixed base's twist, the inertial vertical of a fixed base) is the Python float 0.0 and a
# structural one is 1.0: ``_prod`` and ``_sum`` resolve them at trace time, so they cost
# nothing at run time; every other entry is a traced scalar.


def _is(x, value):
    return isinstance(x, float) and x == value


def _prod(x, y):
    if _is(x, 0.0) or _is(y, 0.0):
        return 0.0
    if _is(x, 1.0):
        return y
    return x if _is(y, 1.0) else x * y


def _sum(*terms):
    live = [t for t in terms if not _is(t, 0.0)]
    return functools.reduce(lambda a, b: a + b, live) if live else 0.0


def _diff(x, y):
    if _is(y, 0.0):
        return x
    return -y if _is(x, 0.0) else x - y


def _dot(a, b):
    return _sum(*(_prod(x, y) for x, y in zip(a, b)))


def _cross(a, b):
    return tuple(_diff(_prod(a[i], b[k]), _prod(a[k], b[i])) for i, k in ((1, 2), (2, 0), (0, 1)))


def _add(a, b):
    return tuple(_sum(x, y) for x, y in zip(a, b))


def _sub(a, b):
    return tuple(_diff(x, y) for x, y in zip(a, b))


def _scale(s, a):
    return tuple(_prod(s, x) for x in a)


def _mv(m, a):
    """``m @ a`` (3x3 rows of scalars, 3-vector)."""
    return tuple(_dot(row, a) for row in m)


def _mtv(m, a):
    """``m.T @ a``: ``sum_k a_k m[k]``."""
    return tuple(_dot(col, a) for col in zip(*m))


def _mm(a, b):
    cols = tuple(zip(*b))
    return tuple(tuple(_dot(row, col) for col in cols) for row in a)


def _entries(x):
    """An array (3,), (3, 3) or (6, 6) as nested tuples of its scalars (nested tuples, as
    ``entries`` leaves them, unchanged)."""
    if isinstance(x, tuple):
        return x
    return tuple(_entries(x[k]) for k in range(x.shape[0])) if x.ndim else x


@chex.dataclass(frozen=True, mappable_dataclass=False)
class _Split(ModelParams):
    """``ModelParams`` as nested tuples of scalars (``entries``) and, per moving body, what
    its parameters alone determine (``_body_constants``), computed once."""

    body: tuple = ()


def entries(model: Model) -> Model:
    """``model`` with every parameter as nested tuples of its scalars, which every function of
    this module reads as it reads the arrays, and each moving body's inertia ``M_RB + M_A``
    at its origin, net weight and drag gain computed once (``_body_constants``). Split once
    per step (``step``), not at every RK4 stage: with parameters batched over members (a
    sweep's plants) each stage sliced every stacked field again and read a body's 6x6 added
    mass with a 288-byte stride (the time of the seed's step: ``benchmarks/README.md``,
    "Generic dynamics: time"), and computed the body constants again."""
    if isinstance(model.params, _Split):
        return model
    p = model.params
    fields = {f: _entries(getattr(p, f)) for f in ModelParams.__dataclass_fields__}
    split = _Split(**fields)
    body = tuple(_body_constants(model.structure, split, i) if i in model.structure.moving_bodies
                 else None for i in range(model.structure.n_bodies))
    return Model(model.structure, split.replace(body=body))


def _array(x):
    """Nested tuples of scalars (Python floats allowed) as an array."""
    return jnp.stack([_array(v) for v in x]) if isinstance(x, tuple) else jnp.asarray(x)


def _cut(x, one, stage):
    """``scalar.materialize`` of the traced scalars of ``x`` (structural zeros stay Python
    floats): each stage is computed once and stored, not again inside every XLA:CPU kernel
    that reads it."""
    with jax.named_scope(f"stage_{stage}"):
        return jax.tree_util.tree_map(lambda a: a if isinstance(a, float) else a / one, x)


_ZERO3 = (0.0, 0.0, 0.0)
_ZERO_TWIST = (_ZERO3, _ZERO3)


def _axis(joint):
    return tuple(float(a) for a in joint.axis)


def _axis_rotation(joint, c, s):
    """Rotation (rows of scalars) by the angle of cosine ``c`` and sine ``s`` about the joint's
    unit axis: a coordinate axis
    ``k`` gives ``Rx``/``Ry``/``Rz`` with its structural zeros and one (the column ``k`` is
    ``e_k``, the columns ``i, j`` are ``(c e_i + s e_j, -s e_i + c e_j)``, ``(i, j, k)``
    cyclic); another axis ``a`` Rodrigues' ``I + sin S(a) + (1 - cos) S(a)^2``, ``S(a)``
    static."""
    k = joint.coordinate_axis
    if k is not None:
        i, j = (k + 1) % 3, (k + 2) % 3
        rot = [[0.0] * 3 for _ in range(3)]
        rot[k][k] = 1.0
        rot[i][i], rot[j][i], rot[i][j], rot[j][j] = c, s, -s, c
        return tuple(map(tuple, rot))
    a = _axis(joint)
    sk = ((0.0, -a[2], a[1]), (a[2], 0.0, -a[0]), (-a[1], a[0], 0.0))
    sk2 = _mm(sk, sk)  # static floats
    one_c = 1.0 - c
    return tuple(tuple(_sum(1.0 if r == cc else 0.0, _prod(s, sk[r][cc]),
                            _prod(one_c, sk2[r][cc])) for cc in range(3)) for r in range(3))


def _placement(model: Model, j: int, q, cos_sin=None):
    """``(R, r)`` of joint ``j``'s child frame in its parent at joint position ``q`` (rows of
    scalars, 3-vector); ``cos_sin`` a revolute joint's ``(cos q, sin q)`` where computed."""
    joint = model.structure.joints[j]
    rot0 = _entries(model.params.joint_rotation[j])
    pos = _entries(model.params.joint_position[j])
    if joint.kind == "revolute":
        c, s = (jnp.cos(q), jnp.sin(q)) if cos_sin is None else cos_sin
        return _mm(rot0, _axis_rotation(joint, c, s)), pos
    return rot0, _add(pos, _mv(rot0, _scale(q, _axis(joint))))


def _motion_to_child(rot, r, m):
    """``X m``: a parent-frame twist ``m = (v, w)`` in the child frame,
    ``(R^T (v + w x r), R^T w)``."""
    v, w = m
    return (_mtv(rot, _add(v, _cross(w, r))), _mtv(rot, w))


def _force_to_parent(rot, r, f):
    """``X^T f``: a child-frame wrench ``(f, n)`` (at the child origin) in the parent frame."""
    force = _mv(rot, f[0])
    return (force, _add(_mv(rot, f[1]), _cross(r, force)))


def _twist_add(*twists):
    return tuple(tuple(_sum(*xs) for xs in zip(*parts)) for parts in zip(*twists))


def _motion_cross(m, s):
    """``m x s`` of two twists ``(v, w)``: ``(w_m x v_s + v_m x w_s, w_m x w_s)``."""
    return (_add(_cross(m[1], s[0]), _cross(m[0], s[1])), _cross(m[1], s[1]))


def _force_cross(nu, h):
    """``nu x* h = (w x h_lin, w x h_ang + v x h_lin)``: the Kirchhoff bias ``C(nu) nu`` for
    ``h = M nu`` (2.21), as ``spatial.spatial_force_cross``."""
    v, w = nu
    return (_cross(w, h[0]), _add(_cross(w, h[1]), _cross(v, h[0])))


def _joint_motion(joint):
    """``S`` (static): ``(0, a)`` revolute, ``(a, 0)`` prismatic, in the child frame."""
    a = _axis(joint)
    return (_ZERO3, a) if joint.kind == "revolute" else (a, _ZERO3)


def _project(joint, f):
    """``S . f`` (a coordinate axis reads one component)."""
    s = _joint_motion(joint)
    return _sum(_dot(s[0], f[0]), _dot(s[1], f[1]))


def _rigid_times(mass, com, inertia, m):
    """``M_RB m`` of the rigid-body inertia about the body origin (Fossen's M_RB with r_g,
    (2.17)): ``lin = mass (v + w x c)`` (the centre of mass's velocity times the mass),
    ``ang = I_c w + c x lin``."""
    v, w = m
    lin = _scale(mass, _add(v, _cross(w, com)))
    return (lin, _add(_mv(inertia, w), _cross(com, lin)))


def _six_times(m6, m):
    """A 6x6 matrix (rows of scalars) times a twist."""
    x = m[0] + m[1]
    rows = tuple(_dot(row, x) for row in m6)
    return (rows[:3], rows[3:])


def _forward_kinematics(model: Model, zeta, one):
    """Per joint ``(R, r)`` and per body ``down`` (inertial z in body axes) and the current
    ``v_c`` in body axes, (2.33); for a fixed base the base frame is the inertial frame (its
    ``down`` the structural ``(0, 0, 1)``)."""
    st, p = model.structure, model.params
    nb0 = _n_base(st)
    current = _entries(p.current)
    # every angle's cosine and sine stored once: fused into each kernel that read them,
    # XLA:CPU computed them again there (the seed's RK4 step: 115 sines and cosines in its
    # program, 25 with this stage; benchmarks/README.md, "Generic dynamics")
    angles = (list(zeta[3:6]) if st.base == "floating" else []) + [
        zeta[nb0 + j] for j, joint in enumerate(st.joints) if joint.kind == "revolute"]
    cos_sin = iter(_cut([(jnp.cos(a), jnp.sin(a)) for a in angles], one, "trig"))
    if st.base == "floating":
        euler = [next(cos_sin) for _ in range(3)]
        r_v = sc.vehicle_rotation([e[1] for e in euler], [e[0] for e in euler])
        down, v_c = [r_v[2]], [_mtv(r_v, current)]
    else:
        down, v_c = [(0.0, 0.0, 1.0)], [current]
    placements = []
    for j, joint in enumerate(st.joints):
        trig = next(cos_sin) if joint.kind == "revolute" else None
        rot, r = _cut(_placement(model, j, zeta[nb0 + j], trig), one, "placement")
        parent = st.parents[j]
        placements.append((rot, r))
        d, c = _cut((_mtv(rot, down[parent]), _mtv(rot, v_c[parent])), one, "kinematics")
        down.append(d)
        v_c.append(c)
    return placements, down, v_c


def _hydro_wrench(model: Model, i: int, nu_r):
    """Damping (2.28) of a "coefficients" body, cross-flow drag (2.29)-(2.32) of a "cylinder"
    body at its centre, on the relative twist ``nu_r`` at the origin; zeros for "none"."""
    st, p = model.structure, model.params
    kind = st.hydro[i]
    if kind == "none":
        return _ZERO_TWIST
    if kind == "coefficients":
        lin, quad, x = p.linear_damping[i], p.quadratic_damping[i], nu_r[0] + nu_r[1]
        d = tuple((lin[k] + quad[k] * jnp.abs(x[k])) * x[k] for k in range(6))
        return (d[:3], d[3:])
    c = _entries(p.cylinder_centre[i])
    v = _add(nu_r[0], _cross(nu_r[1], c))  # relative velocity of the centre
    axis = tuple(float(a) for a in st.cylinder_axis[i])
    k = next((k for k in range(3) if axis[k] == 1.0), None)
    if k is not None:
        v_n = tuple(0.0 if kk == k else v[kk] for kk in range(3))
    else:
        v_n = _sub(v, _scale(_dot(v, axis), axis))
    gain = _constants(model, i)[3]
    speed = safe_norm(jnp.stack([x for x in v_n if not isinstance(x, float)]))
    force = _scale(gain * speed, v_n)
    return (force, _cross(c, force))


def _body_wrench(model: Model, i: int, nu, acc, down, v_c, u=None):
    """Left-hand-side wrench of body ``i`` at its origin, body axes (module docstring); with a
    second velocity ``u`` (``nominal_torque``) plus ``(u - nu) x* (M_RB nu + M_A nu_r)``."""
    p = model.params
    mass, com, inertia = p.mass[i], _entries(p.com[i]), _entries(p.inertia[i])
    m_a = _entries(p.added_mass[i])
    v, w = nu
    nu_r = (_sub(v, v_c), w)
    h_rb = _rigid_times(mass, com, inertia, nu)
    h_a = _six_times(m_a, nu_r)
    _, net, arm, _ = _constants(model, i)
    restoring = (_scale(net, down), _cross(arm, down))
    parts = [_rigid_times(mass, com, inertia, acc),                     # (2.19)
             _six_times(m_a, (_add(acc[0], _cross(w, v_c)), acc[1])),   # (2.20)
             _force_cross(nu, h_rb),                                     # C_RB(nu) nu, (2.21)
             _force_cross(nu_r, h_a),                                    # C_A(nu_r) nu_r
             _hydro_wrench(model, i, nu_r),                              # (2.28)-(2.32)
             restoring]                                                  # (2.36)
    if u is not None:  # C(nu) u = u x* (M nu), (2.21): the part of u that is not nu
        parts.append(_force_cross((_sub(u[0], v), _sub(u[1], w)), _twist_add(h_rb, h_a)))
    return _twist_add(*parts)


def _rnea(model: Model, kinematics, one, xi, xi_dot=None, y=None):
    """``M xi_dot + h(zeta, xi)`` (list of n_dof scalars): recursive Newton-Euler (module
    docstring) on the ``_forward_kinematics`` of ``zeta``, ``xi`` and ``xi_dot`` lists of
    scalars (``xi_dot`` ``None``: zero, structurally); with a second velocity ``y``,
    ``M xi_dot + C(zeta, xi) y + D + G + H_c`` (``nominal_torque``)."""
    st = model.structure
    nb0 = _n_base(st)
    placements, down, v_c = kinematics

    def base(x):
        return (tuple(x[:3]), tuple(x[3:6])) if nb0 and x is not None else _ZERO_TWIST

    def rate(x, j):
        return 0.0 if x is None else x[nb0 + j]

    nu, acc = [base(xi)], [base(xi_dot)]
    u = None if y is None else [base(y)]
    for j, joint in enumerate(st.joints):
        rot, r = placements[j]
        parent = st.parents[j]
        s = _joint_motion(joint)
        s_dq = (_scale(xi[nb0 + j], s[0]), _scale(xi[nb0 + j], s[1]))
        vel = _cut(_twist_add(_motion_to_child(rot, r, nu[parent]), s_dq), one, "body_motion")
        nu.append(vel)
        if y is None:  # nu x (S dq)
            bias = _motion_cross(vel, s_dq)
        else:  # (X u_p) x (S dq): d X / dt acting on u_p
            u_parent = _motion_to_child(rot, r, u[parent])
            u.append(_cut(_twist_add(u_parent, (_scale(y[nb0 + j], s[0]),
                                                _scale(y[nb0 + j], s[1]))), one, "body_motion"))
            bias = _motion_cross(u_parent, s_dq)
        s_a = (_scale(rate(xi_dot, j), s[0]), _scale(rate(xi_dot, j), s[1]))
        acc.append(_cut(_twist_add(_motion_to_child(rot, r, acc[parent]), s_a, bias), one,
                        "body_motion"))
    wrench = [_body_wrench(model, i, nu[i], acc[i], down[i], v_c[i],
                           None if u is None else u[i])
              if i in st.moving_bodies else _ZERO_TWIST for i in range(st.n_bodies)]
    wrench = _cut(wrench, one, "body_wrench")
    tau = [None] * st.n_joints
    for j in reversed(range(st.n_joints)):  # body j + 1's wrench is complete
        child, parent = j + 1, st.parents[j]
        wrench[child] = _cut(wrench[child], one, "composite_wrench")
        tau[j] = _project(st.joints[j], wrench[child])
        rot, r = placements[j]
        wrench[parent] = _twist_add(wrench[parent], _force_to_parent(rot, r, wrench[child]))
    return (list(wrench[0][0] + wrench[0][1]) if nb0 else []) + tau


def _body_constants(st: Structure, p, i):
    """What body ``i``'s parameters alone give: ``(inertia, net, arm, gain)``, its
    ``M_RB + M_A`` at the origin (``_rigid_and_added``), buoyancy minus weight ``net = (rho V
    - m) g`` and ``arm = rho V g c_b - m g c_g`` (the restoring wrench (2.36) is ``(net down,
    arm x down)``), and the cross-flow drag gain ``0.5 rho C_D w L`` (2.29)-(2.30) of a
    "cylinder" body (else ``None``)."""
    weight, buoyancy = p.mass[i] * p.gravity, p.rho * p.volume[i] * p.gravity
    arm = _sub(_scale(buoyancy, _entries(p.cob[i])), _scale(weight, _entries(p.com[i])))
    gain = (0.5 * p.rho * p.drag_coefficient[i] * p.drag_width[i] * p.cylinder_length[i]
            if st.hydro[i] == "cylinder" else None)
    return _rigid_and_added(p, i), buoyancy - weight, arm, gain


def _constants(model: Model, i):
    """Body ``i``'s ``_body_constants``: stored by ``entries``, else computed here."""
    p = model.params
    if isinstance(p, _Split):
        return p.body[i]
    return _body_constants(model.structure, p, i)


def _rigid_and_added(p, i):
    """``M_RB,i + M_A,i`` about body ``i``'s origin in block form ``((a, k), c)``:
    ``a = m I + M_A,ll``, ``k = -m S(c) + M_A,la``, ``c = I_c - m S(c)^2 + M_A,aa`` (2.17)."""
    mass, com = p.mass[i], _entries(p.com[i])
    m_a, inertia = _entries(p.added_mass[i]), _entries(p.inertia[i])
    sk = ((0.0, -com[2], com[1]), (com[2], 0.0, -com[0]), (-com[1], com[0], 0.0))
    sk2 = _mm(sk, sk)
    a = tuple(tuple(_sum(mass if r == cc else 0.0, m_a[r][cc]) for cc in range(3))
              for r in range(3))
    k = tuple(tuple(_diff(m_a[r][3 + cc], _prod(mass, sk[r][cc])) for cc in range(3))
              for r in range(3))
    c = tuple(tuple(_sum(_diff(inertia[r][cc], _prod(mass, sk2[r][cc])), m_a[3 + r][3 + cc])
                    for cc in range(3)) for r in range(3))
    return (a, k), c


def _inertia_times(comp, m):
    """``((a, k), c)`` (the 6x6 ``[[a, k], [k^T, c]]``) times a twist."""
    (a, k), c = comp
    v, w = m
    return (_add(_mv(a, v), _mv(k, w)), _add(_mtv(k, v), _mv(c, w)))


def _crba(model: Model, placements, one):
    """M's lower triangle ``low[r][c]`` (r >= c, scalars) by the composite-rigid-body
    algorithm, rigid + added inertia, on the joint placements of ``_forward_kinematics``.

    Composite inertias in block form, carried to the parent as a rotation and a translation
    (``scalar.inertia_to_vehicle``: ``X^T I X`` without 6x6 products), each stored once
    (``_cut``); then per joint ``F = I^c_j S_j`` (a coordinate axis: one column) carried to the
    base by ``X^T``, projected on every joint it passes (the joint block) and, for a floating
    base, the base-joint coupling column."""
    st = model.structure
    nb0 = _n_base(st)
    comp = [_constants(model, i)[0] if i in st.moving_bodies else None
            for i in range(st.n_bodies)]
    for j in reversed(range(st.n_joints)):  # body j + 1 is complete: its descendants come after
        comp[j + 1] = _cut(comp[j + 1], one, "composite")
        parent = st.parents[j]
        if comp[parent] is not None:
            rot, r = placements[j]
            (a, k), c = comp[j + 1]
            comp[parent] = sc.inertia_add(comp[parent],
                                          sc.inertia_to_vehicle(rot, r, a, k, c, one))
    n = st.n_dof
    low = [[0.0] * (row + 1) for row in range(n)]  # zero between other branches
    if nb0:
        (a, k), c = comp[0] = _cut(comp[0], one, "composite")
        six = [list(a[r]) + list(k[r]) for r in range(3)] + [
            [k[cc][r] for cc in range(3)] + list(c[r]) for r in range(3)]
        for r in range(6):
            low[r][:r + 1] = six[r][:r + 1]
    for j, joint in enumerate(st.joints):
        f = _inertia_times(comp[j + 1], _joint_motion(joint))
        low[nb0 + j][nb0 + j] = _project(joint, f)
        body = j + 1
        while st.parents[body - 1] != 0 or nb0:
            rot, r = placements[body - 1]
            f = _cut(_force_to_parent(rot, r, f), one, "mass_matrix")
            body = st.parents[body - 1]
            if body == 0:
                low[nb0 + j][:6] = list(f[0] + f[1])
                break
            low[nb0 + j][nb0 + body - 1] = _project(st.joints[body - 1], f)
    return _cut(low, one, "mass_matrix")


def _full(low, dtype):
    """The symmetric matrix (array) of a lower triangle ``low``."""
    n = len(low)
    if not n:
        return jnp.zeros((0, 0), dtype)
    return _array(tuple(tuple(low[max(r, c)][min(r, c)] for c in range(n)) for r in range(n)))


def _vector(entries, like):
    return jnp.stack([jnp.asarray(e, like.dtype) for e in entries]) if entries else \
        jnp.zeros(0, like.dtype)


def _split(*vectors):
    """Arrays (n,) as lists of their n scalars (``None`` stays ``None``)."""
    return [None if v is None else [v[k] for k in range(v.shape[0])] for v in vectors]


def _shared(model: Model, zeta):
    """``(kinematics, one)``: the ``_forward_kinematics`` of ``zeta`` (list of scalars),
    computed once for the CRBA and the RNEA of one call, and the runtime 1 of the stage cuts
    (``_cut``). Every recursion stores each body's result before the next body reads it:
    without the cuts XLA:CPU fused a body's placement, twist, wrench or composite inertia
    into every kernel that read it, down the chain, and computed it again in each
    (``benchmarks/README.md``, "Generic dynamics")."""
    one = sc.runtime_one(zeta) if zeta else 1.0
    return _forward_kinematics(model, zeta, one), one


def _mass(model: Model, zeta):
    (zeta,) = _split(zeta)
    kinematics, one = _shared(model, zeta)
    return _full(_crba(model, kinematics[0], one), model.params.mass.dtype)


def _torque(model: Model, zeta, xi, xi_dot, y=None):
    z, x, a, yy = _split(zeta, xi, xi_dot, y)
    kinematics, one = _shared(model, z)
    return _vector(_rnea(model, kinematics, one, x, a, yy), xi)


def _mass_and_bias(model: Model, zeta, xi):
    """``(low, h)``: M's lower triangle (``_crba``) and the RNEA at ``xi_dot = 0`` (lists of
    scalars) on one forward kinematics, from lists ``zeta``, ``xi``."""
    kinematics, one = _shared(model, zeta)
    return _crba(model, kinematics[0], one), _rnea(model, kinematics, one, xi)


@jax.jit
def mass_matrix(model: Model, zeta):
    """M(zeta) (n_dof, n_dof): rigid-body plus added inertia, symmetric positive definite."""
    _check(model, zeta=zeta)
    return _mass(model, zeta)


@jax.jit
def bias_forces(model: Model, zeta, xi):
    """``h(zeta, xi) = C xi + D + G + H_c`` (n_dof,): everything but ``M xi_dot`` in (2.38)."""
    _check(model, zeta=zeta, xi=xi)
    return _torque(model, zeta, xi, None)


@jax.jit
def mass_matrix_and_bias(model: Model, zeta, xi):
    """``(M(zeta), h(zeta, xi))`` of (2.38), equal to ``mass_matrix`` and ``bias_forces`` but in
    one pass: the forward kinematics (joint placements, gravity and current in body axes) and
    the body inertias computed once and shared by the CRBA and the RNEA."""
    _check(model, zeta=zeta, xi=xi)
    low, bias = _mass_and_bias(model, *_split(zeta, xi))
    return _full(low, xi.dtype), _vector(bias, xi)


@jax.jit
def inverse_dynamics(model: Model, zeta, xi, xi_dot):
    """tau (n_dof,) that produces ``xi_dot``: ``M xi_dot + h(zeta, xi)`` (2.38), by RNEA."""
    _check(model, zeta=zeta, xi=xi, xi_dot=xi_dot)
    return _torque(model, zeta, xi, xi_dot)


def nominal_torque(model: Model, zeta, xi, y, a):
    """``M(zeta) a + C(zeta, xi) y + D + G + H_c`` (n_dof,), one RNEA pass with two velocities
    (what the computed-torque (3.33) and sliding-mode (3.65) laws need, ``y = xi + s_n``).

    ``C`` is the definition of ``jaxuvms.dynamics`` body by body (``dynamics.coriolis_matrix``,
    so that ``M_dot - 2C`` is skew): with ``u_i = J_i y`` and
    ``alpha_i = J_i a + J_i_dot y`` body ``i`` contributes ``M_i alpha_i + C_RB(nu_i) u_i +
    C_A(nu_r,i) (u_i - nu_c,i) + M_A,i (w_i x v_c,i, 0) + d_i + g_i``: the body wrench at
    ``(nu_i, alpha_i)`` plus ``(u_i - nu_i) x* (M_RB,i nu_i + M_A,i nu_r,i)`` (Fossen's
    ``C(nu) u = u x* (M nu)``, (2.21)); the recursion carries ``u_i = X_i u_p + S_i y_i`` and
    ``alpha_i = X_i alpha_p + S_i a_i + (X_i u_p) x (S_i dq_i)``. At ``y = xi`` it is
    ``inverse_dynamics``."""
    _check(model, zeta=zeta, xi=xi, y=y, a=a)
    return _torque(model, zeta, xi, a, y)


def _body_poses(model: Model, zeta):
    """Inertial ``(R_i, p_i)`` of every body frame: rotation (body axes to inertial) and
    origin. The floating base at ``(zeta[:3], Rz Ry Rx)`` (2.2)-(2.3), a fixed base the
    inertial frame; each child ``R_c = R_p R_j``, ``p_c = p_p + R_p r_j`` (``_placement``)."""
    st = model.structure
    dtype = zeta.dtype
    if st.base == "floating":
        poses = [(body_to_inertial_rotation(zeta[3:6]), zeta[:3])]
    else:
        poses = [(jnp.eye(3, dtype=dtype), jnp.zeros(3, dtype))]
    nb0 = _n_base(st)
    for j in range(st.n_joints):
        rot, r = map(_array, _placement(model, j, zeta[nb0 + j]))
        rot_p, pos_p = poses[st.parents[j]]
        poses.append((rot_p @ rot, pos_p + rot_p @ r))
    return poses


def tip_path(structure: Structure) -> tuple:
    """Indices of the joints between the base and the last body (the tool's), base first:
    the joints that move the end-effector (static)."""
    path, body = [], structure.n_bodies - 1
    while body != 0:
        path.append(body - 1)
        body = structure.parents[body - 1]
    return tuple(reversed(path))


def _tool_point(model: Model, poses):
    rot, pos = poses[-1]
    return pos + rot @ _array(model.params.tool_position)


def _tool_jacobian(model: Model, zeta):
    """``(x_e, J)``: the tool point (3,) and ``J`` (3, n_dof), inertial frame. Columns: the
    floating base ``R_0`` (u, v, w) and ``-S(x_e - p_0) R_0`` (p, q, r); a joint on the tip
    path ``a_j x (x_e - o_j)`` (revolute) or ``a_j`` (prismatic) with ``a_j = R_(j+1) axis``,
    ``o_j = p_(j+1)`` (its child's frame, inertial); zero for a joint off the path."""
    st = model.structure
    dtype = zeta.dtype
    poses = _body_poses(model, zeta)
    x = _tool_point(model, poses)
    cols = []
    if st.base == "floating":
        rot0, pos0 = poses[0]
        cols = [rot0, -skew(x - pos0) @ rot0]
    on_path = set(tip_path(st))
    for j, joint in enumerate(st.joints):
        if j not in on_path:
            cols.append(jnp.zeros((3, 1), dtype))
            continue
        rot, pos = poses[j + 1]
        a = rot @ jnp.asarray(joint.axis, dtype)
        col = jnp.cross(a, x - pos) if joint.kind == "revolute" else a
        cols.append(col[:, None])
    return x, (jnp.concatenate(cols, axis=1) if cols else jnp.zeros((3, 0), dtype))


@jax.jit
def end_effector_position(model: Model, zeta):
    """Inertial position (3,) m of the tool point ``ModelParams.tool_position`` of the last
    body (on the seed model: the tip of link 3, ``dynamics.end_effector_position``)."""
    _check(model, zeta=zeta)
    return _tool_point(model, _body_poses(model, zeta))


@jax.jit
def end_effector_jacobian(model: Model, zeta):
    """``J`` (3, n_dof): ``x_e_dot = J(zeta) xi`` (4.4), the tool point's inertial velocity
    (m/s) from ``xi`` (the base twist in body axes, joint rates)."""
    _check(model, zeta=zeta)
    return _tool_jacobian(model, zeta)[1]


@jax.jit
def end_effector_jacobian_dot_xi(model: Model, zeta, xi):
    """``J_dot(zeta, zeta_dot) xi`` (3,) m/s^2, ``zeta_dot`` by (2.11): the tool point's
    inertial acceleration at ``xi_dot = 0`` (forward-mode derivative of ``J`` along
    ``zeta_dot``, exact)."""
    _check(model, zeta=zeta, xi=xi)
    _, jdot = jax.jvp(lambda z: _tool_jacobian(model, z)[1], (zeta,),
                      (coordinate_rates(model, zeta, xi),))
    return jdot @ xi


def _tool_force(model: Model, zeta, f_ee):
    """``J^T f_ee`` (array (n_dof,)) of the inertial tool force, (2.38), from a list ``zeta``."""
    return _tool_jacobian(model, jnp.stack(zeta))[1].T @ f_ee


def _xi_dot_and_factor(model: Model, zeta, xi, tau, f_ee):
    """``xi_dot`` of (2.38) (list of scalars) from lists ``zeta``, ``xi``, ``tau`` (n_dof >= 1)
    by CRBA, RNEA and the Cholesky factorisation of M on its scalars, and that factor."""
    low, bias = _mass_and_bias(model, zeta, xi)
    if f_ee is not None:
        j_f = _tool_force(model, zeta, f_ee)
        tau = [t + j_f[k] for k, t in enumerate(tau)]
    factor = cholesky_factor_entries(lambda r, c: low[r][c], len(tau))
    return cholesky_solve_factored(factor, [t - b for t, b in zip(tau, bias)]), factor


@jax.custom_jvp
def _xi_dot(model: Model, zeta, xi, tau, f_ee):
    """``xi_dot`` of (2.38) (list of scalars), ``f_ee`` (3,) or ``None``; derivatives by the
    analytical rule of forward dynamics (``_xi_dot_jvp``)."""
    return _xi_dot_and_factor(model, zeta, xi, tau, f_ee)[0]


def _inverse(model: Model, zeta, xi, acc, f_ee):
    """``ID = M acc + h - J^T f_ee`` (list of scalars) by the RNEA, from lists (2.38)."""
    kinematics, one = _shared(model, zeta)
    tau = _rnea(model, kinematics, one, xi, acc)
    if f_ee is not None:
        j_f = _tool_force(model, zeta, f_ee)
        tau = [t - j_f[k] for k, t in enumerate(tau)]
    return tau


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


def _xi_dot_jvp(primals, tangents):
    """The analytical rule of forward dynamics (Carpentier and Mansard, RSS 2018): from
    ``ID(zeta, xi, xi_dot) = tau``, ``d xi_dot = M^-1 (d tau - dID)`` with ``dID`` the
    derivative of ``ID`` at fixed ``acc = xi_dot``, here forward mode through this module's
    RNEA (``_inverse``), solved with the Cholesky factor of the primal solve: reverse mode then
    runs through one RNEA instead of the CRBA, the RNEA and the factorisation. Tangents that
    are symbolic zeros (the plant's parameters while gains are tuned) cost nothing."""
    model, zeta, xi, tau, f_ee = primals
    acc, factor = _xi_dot_and_factor(model, zeta, xi, tau, f_ee)
    d_id = jvp_of_perturbed(lambda m, z, x, f: _inverse(m, z, x, acc, f),
                            (model, zeta, xi, f_ee), tangents[:3] + tangents[4:])
    rhs = [jnp.zeros_like(a) if isinstance(t, SymbolicZero) else t
           for a, t in zip(acc, tangents[3])]
    if d_id is not None:
        rhs = [r - d for r, d in zip(rhs, d_id)]
    return acc, cholesky_solve_factored(factor, rhs)


_xi_dot.defjvp(_xi_dot_jvp, symbolic_zeros=True)


def _forward(model: Model, zeta, xi, tau, f_ee=None):
    if not model.structure.n_dof:
        return tau
    return jnp.stack(_xi_dot(model, *_split(zeta, xi, tau), f_ee))


def _check_force(f_ee):
    if f_ee is not None:
        checks.vector("f_ee", f_ee, 3, checks.F_EE)


@jax.jit
def forward_dynamics(model: Model, zeta, xi, tau, f_ee=None):
    """xi_dot (n_dof,) of (2.38): ``M^-1 (tau + J^T f_ee - h)`` (CRBA, RNEA, Cholesky).
    ``tau``: the base's six body-frame forces/moments (floating base), then one force/torque
    per joint; ``f_ee`` (optional, 3,) N: an inertial force on the tool point."""
    _check(model, zeta=zeta, xi=xi, tau=tau)
    _check_force(f_ee)
    return _forward(model, zeta, xi, tau, f_ee)


@jax.jit
def kinetic_energy(model: Model, zeta, xi):
    """``0.5 xi^T M xi``, rigid plus added mass (J)."""
    _check(model, zeta=zeta, xi=xi)
    return 0.5 * xi @ _mass(model, zeta) @ xi


def _rate_entries(model: Model, zeta, xi):
    """``zeta_dot`` (2.11) on lists of scalars: ``scalar.base_rates`` for a floating base (as
    ``kinematics.coordinate_rates``; under ``vmap`` that array form's 3x3 products are batched
    dot kernels, which made the seed's RK4 step at 64 members 1.1-1.2x slower than the fast
    path's), ``xi`` for a fixed one."""
    if model.structure.base != "floating":
        return list(xi)
    angles = zeta[3:6]
    return sc.base_rates([jnp.sin(a) for a in angles], [jnp.cos(a) for a in angles],
                         xi) + list(xi[6:])


def coordinate_rates(model: Model, zeta, xi):
    """``zeta_dot = (J_I^b)^-1 xi`` (n_dof,), (2.11) for a floating base without forming the
    inverse; ``xi`` for a fixed one."""
    if model.structure.base != "floating":
        return xi
    return jnp.stack(_rate_entries(model, *_split(zeta, xi)))


@jax.jit
def state_derivative(model: Model, state: State, tau, f_ee=None) -> State:
    """``(zeta_dot, xi_dot)`` of the plant state (``f_ee`` as in ``forward_dynamics``)."""
    _check(model, zeta=state.zeta, xi=state.xi, tau=tau)
    _check_force(f_ee)
    return State(coordinate_rates(model, state.zeta, state.xi),
                 _forward(model, state.zeta, state.xi, tau, f_ee))


def step(model: Model, state: State, tau, dt=DEFAULT_DT, f_ee=None,
         method: str = "rk4") -> State:
    """Advance ``state`` by ``dt`` seconds with ``tau`` (and the inertial tool force ``f_ee``,
    optional (3,) N) held constant (zero-order hold) (``integrator.step`` calls it for the
    seed's ``UVMSParams``): ``"rk4"`` (classical Runge-Kutta, the four stages as
    a ``lax.scan``) or ``"semi_implicit_euler"`` (``xi`` first, then ``zeta`` with the new
    ``xi``). Jitted; one member (vmap for a batch). ``dt`` must be finite and > 0 when it is a
    Python or NumPy number."""
    if method not in METHODS:
        raise ValueError(f"method: must be one of {METHODS}, got {method!r}")
    checks.step_size(dt)
    return _step(model, state, tau, dt, method, f_ee)


@functools.partial(jax.jit, static_argnames=("method",))
def _step(model: Model, state: State, tau, dt, method, f_ee=None):
    _check(model, zeta=state.zeta, xi=state.xi, tau=tau)
    _check_force(f_ee)
    n = model.structure.n_dof
    if method == "semi_implicit_euler":
        xi = state.xi + dt * _forward(model, state.zeta, state.xi, tau, f_ee)
        return State(state.zeta + dt * coordinate_rates(model, state.zeta, xi), xi)
    if not n:
        return state
    zeta, xi, tau = _split(state.zeta, state.xi, tau)
    model = entries(model)  # split once, not at every stage

    def f(y_s):  # on the state's scalars: under vmap each is one contiguous array
        z, x = y_s[:n], y_s[n:]
        return _rate_entries(model, z, x) + _xi_dot(model, z, x, tau, f_ee)

    new = rk4(f, zeta + xi, dt, state.xi.dtype)
    return State(jnp.stack(new[:n]), jnp.stack(new[n:]))


def state_is_valid(model: Model, state: State, max_abs: float = 1e6, dt=None):
    """False for a diverged state: non-finite or beyond ``max_abs``; for a floating base also at
    gimbal lock or in the band near it that a step ``dt`` cannot resolve
    (``stepping.floating_state_is_valid``; a fixed base has no Euler angles)."""
    if model.structure.base == "floating":
        return floating_state_is_valid(state, max_abs, dt)
    finite = jnp.all(jnp.isfinite(state.zeta)) & jnp.all(jnp.isfinite(state.xi))
    return finite & (jnp.max(jnp.abs(state.zeta), initial=0.0) < max_abs) & (
        jnp.max(jnp.abs(state.xi), initial=0.0) < max_abs)


def rollout(model: Model, state0: State, tau, n_steps: int, dt=DEFAULT_DT,
            decimation: int = 1, method: str = "rk4") -> Rollout:
    """Open-loop simulation of any model with a constant input ``tau`` (n_dof,), as
    ``integrator.rollout`` for the seed: sample ``k`` is the state after ``(k + 1) *
    decimation`` steps; a member whose state becomes invalid (``state_is_valid``) is flagged and
    keeps its last valid state (the start is checked too). Jitted, ``n_steps``, ``decimation``
    and ``method`` static; bad arguments raise ``ValueError`` naming them."""
    if method not in METHODS:
        raise ValueError(f"method: must be one of {METHODS}, got {method!r}")
    checks.step_size(dt)
    return _rollout(model, state0, tau, n_steps=n_steps, dt=dt, decimation=decimation,
                    method=method)


@functools.partial(jax.jit, static_argnames=("n_steps", "decimation", "method"))
def _rollout(model, state0, tau, n_steps, dt, decimation, method):
    checks.sampling(n_steps, decimation)
    _check(model, zeta=state0.zeta, xi=state0.xi, tau=tau)
    return scan_rollout(lambda state: _step(model, state, tau, dt, method),
                        lambda state: state_is_valid(model, state, dt=dt), state0, n_steps,
                        decimation)
