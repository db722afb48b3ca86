"""A UVMS of any shape: static structure (``Structure``) + traced numbers (``ModelParams``).

The rule is MJX's: what is plain hashable Python (``Structure``, ``Joint``) is static structure,
fixed at trace time (a jit static argument; it decides which operations exist); what is a
``jax.Array`` leaf (``ModelParams``) is a number, batchable with ``vmap`` and differentiable.
``Model(structure, params)`` pairs them and passes through ``jit``/``vmap`` as a pytree whose
only leaves are the parameters (``Structure`` is registered as a static pytree node).

Frames (URDF convention, marine NED inertial frame: z down, gravity along +z):
  * body 0 is the base. A ``"floating"`` base is the vehicle: its frame is the body frame of
    (2.2), ``zeta[:6] = [x y z phi theta psi]`` its inertial position and ZYX Euler angles,
    ``xi[:6] = [u v w p q r]`` its twist at the frame origin in body axes (``com[0]`` is
    Fossen's ``r_g``, not necessarily zero). A ``"fixed"`` base is the inertial frame itself
    (its body entries are unused and must be zero).
  * body ``i + 1`` is the child of joint ``i``; its frame is the joint frame. Its pose in the
    parent body ``parents[i]`` is ``X = Trans(joint_position[i]) Rot(joint_rotation[i])``
    followed by the joint motion: ``Rot(axis, q_i)`` (revolute, right-handed) or
    ``Trans(axis q_i)`` (prismatic), ``axis`` a unit vector of the joint (= child) frame.
  * ``com``, ``inertia`` (about the centre of mass, body axes), ``cob``, ``added_mass`` (about
    the body-frame origin, body axes), damping (body twist at the origin) and the cylinder's
    centre and axis are all in the body's own frame.

Deviation from the contract first written for this module (H2 -> H3): the joint placement is
NOT static. ``Joint`` has no ``origin_xyz``/``origin_rpy``; the placement is the traced pair
``ModelParams.joint_position`` (nj, 3) and ``ModelParams.joint_rotation`` (nj, 3, 3), with
``placement_rotation(rpy)`` for URDF's ``origin rpy`` (``Rz(yaw) Ry(pitch) Rx(roll)``). Reason:
today's uncertainty spec varies the seed's ``base_position`` and ``link_length`` (which move
the joints), and gradients with respect to geometry need them as leaves; a static placement
would make both impossible. Nothing is lost: the placements' rotations are general anyway,
and the structural zeros that matter come from the static joint axes. One field is added:
``cylinder_centre`` (nb, 3), the cylinder's centre in the body frame (URDF's collision
``origin`` of a ``cylinder``; the seed's links: their mid-length), where its cross-flow drag
acts.

Hydrodynamic description per body (static, ``Structure.hydro``):
  ``"none"``: no added mass, damping or drag (buoyancy still acts if ``volume > 0``);
  ``"coefficients"``: explicit 6x6 ``added_mass`` and Fossen's ``D1 + D2 |nu_r|`` (2.28) on
     the body twist relative to the current, at the body origin;
  ``"cylinder"``: a slender cylinder of ``cylinder_length``, ``cylinder_radius`` about
     ``cylinder_centre`` along ``cylinder_axis``: its strip-theory added mass (2.25) is derived
     at construction into ``added_mass`` (``strip_added_mass``), its cross-flow drag
     ``0.5 rho C_D w L |v_n| v_n`` (2.29)-(2.32) acts at the centre at run time.
Every body's ``added_mass`` enters its spatial inertia (2.20); fields a body's description does
not use must be zero (``validate_model`` refuses anything else, so nothing is silently ignored).

Over 500 lines as one module on purpose: the structure, the numbers, their validation and the
derived quantities (strip-theory added mass, placements, the seed as a model) are one
description that changes together, and most of the text is docstrings and the checks'
messages, which name each bad field and its range.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.dynamics.params import (
    LINK_AXIS,
    UVMSParams,
    float_dtype,
    concrete_fields,
    cylinder_added_mass,
    seed_uvms,
)
from jaxuvms.dynamics.spatial import rot_x, rot_y, rot_z, skew

BASES = ("floating", "fixed")
JOINT_KINDS = ("revolute", "prismatic")
HYDRO_KINDS = ("none", "coefficients", "cylinder")
_UNIT_TOL = 1e-9
# Largest distance (m) of the tool point from the last body's origin: a bound on typing errors
# (a point 100 m away is no tool), far above any manipulator's link.
TOOL_REACH_MAX = 100.0


def _vec3(name: str, value) -> tuple:
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected 3 real numbers, got {value!r}") from None
    if len(out) != 3 or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name}: expected 3 finite real numbers, got {value!r}")
    return out


def _unit(name: str, value) -> tuple:
    out = _vec3(name, value)
    norm = math.sqrt(sum(v * v for v in out))
    if abs(norm - 1.0) > _UNIT_TOL:
        raise ValueError(f"{name}: must be a unit vector (|a| = 1 within {_UNIT_TOL}), "
                         f"got |a| = {norm:.12g}")
    return out


@dataclasses.dataclass(frozen=True)
class Joint:
    """One joint (static): ``kind`` "revolute" or "prismatic", ``axis`` a unit 3-vector in the
    joint (= child body) frame. Its placement in the parent is traced
    (``ModelParams.joint_position``, ``joint_rotation``)."""

    name: str
    kind: str
    axis: tuple

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"joint name: must be a non-empty string, got {self.name!r}")
        if self.kind not in JOINT_KINDS:
            raise ValueError(f"joints[{self.name}].kind: must be one of {JOINT_KINDS}, "
                             f"got {self.kind!r}")
        object.__setattr__(self, "axis", _unit(f"joints[{self.name}].axis", self.axis))

    @property
    def coordinate_axis(self) -> int | None:
        """0, 1 or 2 when ``axis`` is +x, +y or +z exactly (structural zeros), else None."""
        for k in range(3):
            if self.axis[k] == 1.0 and self.axis[(k + 1) % 3] == 0.0 \
                    and self.axis[(k + 2) % 3] == 0.0:
                return k
        return None


@dataclasses.dataclass(frozen=True)
class Structure:
    """Static structure of a UVMS: hashable, a valid jit static argument.

    Attributes:
      name: model name.
      base: "floating" (a 6-DOF vehicle) or "fixed" (body 0 is the inertial frame).
      bodies: body names, base body first, then the child of each joint in joint order.
      joints: ``Joint`` per joint.
      parents: parent body index of each joint, ``0 <= parents[i] <= i`` (joint ``i``'s child
        is body ``i + 1``): ``parents[i] == i`` is a chain, anything else a tree.
      hydro: per body, "none", "coefficients" or "cylinder" (module docstring).
      cylinder_axis: per body, the cylinder's unit axis in the body frame for "cylinder"
        bodies, None for the others.
    """

    name: str
    base: str
    bodies: tuple
    joints: tuple
    parents: tuple
    hydro: tuple
    cylinder_axis: tuple

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)
        if self.base not in BASES:
            raise ValueError(f"base: must be one of {BASES}, got {self.base!r}")
        set_("bodies", tuple(self.bodies))
        set_("joints", tuple(self.joints))
        set_("parents", tuple(self.parents))
        set_("hydro", tuple(self.hydro))
        set_("cylinder_axis", tuple(None if a is None else a for a in self.cylinder_axis))
        nb, nj = len(self.bodies), len(self.joints)
        if nb != nj + 1:
            raise ValueError(f"bodies: expected {nj + 1} names (base + one per joint), got {nb}")
        for i, b in enumerate(self.bodies):
            if not isinstance(b, str) or not b:
                raise ValueError(f"bodies[{i}]: must be a non-empty string, got {b!r}")
        if len(set(self.bodies)) != nb:
            raise ValueError(f"bodies: names must be unique, got {self.bodies}")
        for i, j in enumerate(self.joints):
            if not isinstance(j, Joint):
                raise TypeError(f"joints[{i}]: must be a Joint, got {type(j).__name__}")
        names = [j.name for j in self.joints]
        if len(set(names)) != nj:
            raise ValueError(f"joints: names must be unique, got {names}")
        if len(self.parents) != nj:
            raise ValueError(f"parents: expected {nj} entries (one per joint), got "
                             f"{len(self.parents)}")
        for i, p in enumerate(self.parents):
            if isinstance(p, bool) or not isinstance(p, (int, np.integer)) or not 0 <= p <= i:
                raise ValueError(f"parents[{i}] (joint {names[i]}): must be an integer in "
                                 f"[0, {i}] (a body before the joint's child), got {p!r}")
        set_("parents", tuple(int(p) for p in self.parents))
        if len(self.hydro) != nb:
            raise ValueError(f"hydro: expected {nb} entries (one per body), got {len(self.hydro)}")
        if len(self.cylinder_axis) != nb:
            raise ValueError(f"cylinder_axis: expected {nb} entries (one per body), got "
                             f"{len(self.cylinder_axis)}")
        axes = []
        for i, (h, a) in enumerate(zip(self.hydro, self.cylinder_axis)):
            where = f"bodies[{i}] ({self.bodies[i]})"
            if h not in HYDRO_KINDS:
                raise ValueError(f"{where}.hydro: must be one of {HYDRO_KINDS}, got {h!r}")
            if self.base == "fixed" and i == 0 and h != "none":
                raise ValueError(f"{where}.hydro: a fixed base is the inertial frame, must be "
                                 f"'none', got {h!r}")
            if (h == "cylinder") != (a is not None):
                raise ValueError(f"{where}.cylinder_axis: a unit 3-vector for a 'cylinder' "
                                 f"body, None otherwise; got {a!r} for hydro {h!r}")
            axes.append(None if a is None else _unit(f"{where}.cylinder_axis", a))
        set_("cylinder_axis", tuple(axes))

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def n_bodies(self) -> int:
        return len(self.bodies)

    @property
    def n_dof(self) -> int:
        """6 + n_joints for a floating base, n_joints for a fixed one."""
        return self.n_joints + (6 if self.base == "floating" else 0)

    @property
    def moving_bodies(self) -> tuple:
        """Indices of the bodies whose parameters are used (all but a fixed base)."""
        return tuple(range(0 if self.base == "floating" else 1, self.n_bodies))

    def body_index(self, name: str) -> int:
        """Index of the body called ``name``; ``KeyError`` naming the known bodies."""
        try:
            return self.bodies.index(name)
        except ValueError:
            raise KeyError(f"no body {name!r}; bodies are {self.bodies}") from None


jax.tree_util.register_static(Structure)


@chex.dataclass(frozen=True, mappable_dataclass=False)
class ModelParams:
    """The numbers of a model (SI units, NED), every field a ``jax.Array`` leaf.

    Per body (nb = ``structure.n_bodies``), in the body's frame:
      mass: (nb,) kg.
      com: (nb, 3) m, centre of mass.
      inertia: (nb, 3, 3) kg m^2, rigid-body inertia about the centre of mass, body axes.
      volume: (nb,) m^3, displaced volume (buoyancy ``rho volume gravity``).
      cob: (nb, 3) m, centre of buoyancy.
      added_mass: (nb, 6, 6) positive added mass/inertia about the body-frame origin, twist
        order ``[u v w p q r]`` (``M_A`` of (2.20); N s^2/m, N s^2, N m s^2 blocks).
      linear_damping: (nb, 6) Fossen D1 magnitudes (2.28), N/(m/s) and N m/(rad/s)
        ("coefficients" bodies).
      quadratic_damping: (nb, 6) D2 magnitudes (2.28), N/(m/s)^2 and N m/(rad/s)^2.
      cylinder_length: (nb,) m; cylinder_radius: (nb,) m; cylinder_centre: (nb, 3) m;
      drag_coefficient: (nb,) C_D; drag_width: (nb,) m, the width ``w`` of
        ``0.5 rho C_D w L`` (2.29)-(2.30) ("cylinder" bodies).
    Per joint (nj = ``structure.n_joints``), in the parent body's frame:
      joint_position: (nj, 3) m, origin of the joint (= child) frame.
      joint_rotation: (nj, 3, 3), its axes at q = 0 (columns: child axes in parent axes).
    End-effector:
      tool_position: (3,) m, the tool point in the frame of the last body ``bodies[-1]`` (for
        a vehicle alone, n = 0: a point of the vehicle).
    Global:
      rho: () kg/m^3; gravity: () m/s^2 along inertial +z; current: (3,) m/s, inertial (2.33).
    """

    mass: jax.Array
    com: jax.Array
    inertia: jax.Array
    volume: jax.Array
    cob: jax.Array
    added_mass: jax.Array
    linear_damping: jax.Array
    quadratic_damping: jax.Array
    cylinder_length: jax.Array
    cylinder_radius: jax.Array
    cylinder_centre: jax.Array
    drag_coefficient: jax.Array
    drag_width: jax.Array
    joint_position: jax.Array
    joint_rotation: jax.Array
    tool_position: jax.Array
    rho: jax.Array
    gravity: jax.Array
    current: jax.Array


class Model(NamedTuple):
    """A model: static ``structure`` and traced ``params`` (a pytree; jit and vmap it)."""

    structure: Structure
    params: ModelParams


def field_shapes(structure: Structure) -> dict:
    """Trailing shape of every ``ModelParams`` field for ``structure``."""
    nb, nj = structure.n_bodies, structure.n_joints
    return {
        "mass": (nb,), "com": (nb, 3), "inertia": (nb, 3, 3), "volume": (nb,),
        "cob": (nb, 3), "added_mass": (nb, 6, 6), "linear_damping": (nb, 6),
        "quadratic_damping": (nb, 6), "cylinder_length": (nb,), "cylinder_radius": (nb,),
        "cylinder_centre": (nb, 3), "drag_coefficient": (nb,), "drag_width": (nb,),
        "joint_position": (nj, 3), "joint_rotation": (nj, 3, 3), "tool_position": (3,),
        "rho": (), "gravity": (), "current": (3,),
    }


_PER_BODY = ("mass", "com", "inertia", "volume", "cob", "added_mass", "linear_damping",
             "quadratic_damping", "cylinder_length", "cylinder_radius", "cylinder_centre",
             "drag_coefficient", "drag_width")
_CYLINDER_FIELDS = ("cylinder_length", "cylinder_radius", "cylinder_centre", "drag_coefficient",
                    "drag_width")
_DAMPING_FIELDS = ("linear_damping", "quadratic_damping")
_NON_NEGATIVE = ("volume", "linear_damping", "quadratic_damping", "cylinder_length",
                 "cylinder_radius", "drag_coefficient", "drag_width")
# Which per-body fields each hydrodynamic description leaves unused (they must be zero).
_UNUSED = {
    "none": ("added_mass",) + _DAMPING_FIELDS + _CYLINDER_FIELDS,
    "coefficients": _CYLINDER_FIELDS,
    "cylinder": _DAMPING_FIELDS,
}


def body_field_zeros(n_bodies: int) -> dict:
    """``{field: zeros}`` (NumPy float64) of every per-body ``ModelParams`` field for
    ``n_bodies`` bodies: what a model file or URDF reader fills in body by body."""
    trailing = {"com": (3,), "inertia": (3, 3), "cob": (3,), "added_mass": (6, 6),
                "linear_damping": (6,), "quadratic_damping": (6,), "cylinder_centre": (3,)}
    return {name: np.zeros((n_bodies,) + trailing.get(name, ())) for name in _PER_BODY}


def _body_slice(arr, shape, i):
    """Entries of body/joint ``i`` of a field (leading batch axes kept)."""
    return arr[(Ellipsis, i) + (slice(None),) * (len(shape) - 1)]


def validate_model(structure: Structure, params: ModelParams) -> ModelParams:
    """Check concrete parameters (optionally with common leading batch axes) against
    ``structure``; return them.

    ``ValueError`` names the field, the body (index and name) or joint, and the allowed range:
    real finite numbers of the shapes ``field_shapes(structure)``; for every moving body
    mass > 0 and an inertia that is symmetric, positive definite and obeys the triangle
    inequality (each principal moment <= the sum of the other two); volume, damping and
    cylinder entries >= 0, a "cylinder" body's length and radius > 0; ``added_mass``
    symmetric positive semidefinite; zeros in the fields a body's description does not use
    (and in every field of a fixed base); ``joint_rotation`` proper rotations; rho >= 0,
    gravity >= 0; ``tool_position`` finite, within ``TOOL_REACH_MAX`` m of the last body's
    origin.
    """
    if not isinstance(structure, Structure):
        raise TypeError(f"structure: expected a Structure, got {type(structure).__name__}")
    if not isinstance(params, ModelParams):
        raise TypeError(f"params: expected ModelParams, got {type(params).__name__}")
    shapes = field_shapes(structure)
    arrays = concrete_fields(params, shapes)
    dtypes = {str(np.asarray(a).dtype) for a in arrays.values()}
    if len(dtypes) > 1 or not dtypes <= {"float32", "float64"}:
        raise ValueError(f"params: every field must have one float dtype (float32 or "
                         f"float64), got {sorted(dtypes)}")
    for name, arr in arrays.items():
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: all values must be finite, got {arr.ravel()[:8]}")

    def body(name, i):
        return f"{name}[{i}] (body {structure.bodies[i]})"

    for name in _NON_NEGATIVE:
        for i in range(structure.n_bodies):
            sub = _body_slice(arrays[name], shapes[name], i)
            if np.any(sub < 0):
                raise ValueError(f"{body(name, i)}: must be >= 0, got min {sub.min():g}")
    for i in range(structure.n_bodies):
        unused = _PER_BODY if i not in structure.moving_bodies else \
            _UNUSED[structure.hydro[i]]
        why = ("a fixed base is the inertial frame" if i not in structure.moving_bodies
               else f"hydro {structure.hydro[i]!r} does not use it")
        for name in unused:
            sub = _body_slice(arrays[name], shapes[name], i)
            if np.any(sub != 0):
                raise ValueError(f"{body(name, i)}: must be 0 ({why}), got "
                                 f"{sub.ravel()[:6]}")
    for i in structure.moving_bodies:
        m = _body_slice(arrays["mass"], shapes["mass"], i)
        if np.any(m <= 0):
            raise ValueError(f"{body('mass', i)}: must be > 0 kg, got {m.min():g}")
        _check_inertia(body("inertia", i), _body_slice(arrays["inertia"], shapes["inertia"], i))
        _check_psd(body("added_mass", i),
                   _body_slice(arrays["added_mass"], shapes["added_mass"], i))
        if structure.hydro[i] == "cylinder":
            for name in ("cylinder_length", "cylinder_radius"):
                sub = _body_slice(arrays[name], shapes[name], i)
                if np.any(sub <= 0):
                    raise ValueError(f"{body(name, i)}: must be > 0 m for a 'cylinder' "
                                     f"body, got {sub.min():g}")
    for j, joint in enumerate(structure.joints):
        rot = _body_slice(arrays["joint_rotation"], shapes["joint_rotation"], j)
        ortho = np.abs(np.swapaxes(rot, -1, -2) @ rot - np.eye(3)).max()
        det = np.linalg.det(rot)
        if ortho > 1e-5 or np.any(np.abs(det - 1.0) > 1e-5):
            raise ValueError(f"joint_rotation[{j}] (joint {joint.name}): must be a proper "
                             f"rotation (R^T R = I, det R = +1); max |R^T R - I| = "
                             f"{ortho:.3g}, det = {np.ravel(det)[:4]}")
    reach = np.linalg.norm(arrays["tool_position"], axis=-1)
    if np.any(reach > TOOL_REACH_MAX):
        raise ValueError(f"tool_position: must lie within {TOOL_REACH_MAX:g} m of the origin of "
                         f"the last body ({structure.bodies[-1]}), got |p| = {reach.max():.6g} m")
    for name in ("rho", "gravity"):
        if np.any(arrays[name] < 0):
            raise ValueError(f"{name}: must be >= 0, got {arrays[name].min():g}")
    return params


def _check_symmetric(where, mats):
    sym_err = np.abs(mats - np.swapaxes(mats, -1, -2)).max()
    scale = max(np.abs(mats).max(), 1e-30)
    if sym_err > 1e-9 * scale:
        raise ValueError(f"{where}: must be symmetric, max |A - A^T| = {sym_err:.3g}")
    return np.linalg.eigvalsh(0.5 * (mats + np.swapaxes(mats, -1, -2))), scale


def _check_inertia(where, mats):
    eig, scale = _check_symmetric(where, mats)
    if eig.min() <= 0:
        raise ValueError(f"{where}: must be positive definite (kg m^2), smallest principal "
                         f"moment {eig.min():.3g}")
    excess = (eig[..., 2] - eig[..., 0] - eig[..., 1]).max()
    if excess > 1e-9 * scale:
        raise ValueError(f"{where}: principal moments must obey the triangle inequality "
                         f"(each <= the sum of the other two); largest exceeds by {excess:.3g}")


def _check_psd(where, mats):
    eig, scale = _check_symmetric(where, mats)
    if eig.min() < -1e-9 * scale:
        raise ValueError(f"{where}: must be positive semidefinite, smallest eigenvalue "
                         f"{eig.min():.3g}")


def model_params(structure: Structure, dtype=None, **fields) -> ModelParams:
    """Validated ``ModelParams`` for ``structure`` from the given fields (array-likes of the
    shapes ``field_shapes``); fields not given are zeros (``joint_rotation``: identities).
    ``dtype`` defaults to JAX's default float type. An unknown field raises ``ValueError``."""
    dt = float_dtype(dtype)
    shapes = field_shapes(structure)
    unknown = set(fields) - set(shapes)
    if unknown:
        raise ValueError(f"unknown ModelParams fields: {sorted(unknown)}; known: "
                         f"{sorted(shapes)}")
    values = {}
    for name, shape in shapes.items():
        if name in fields:
            values[name] = jnp.asarray(fields[name], dtype=dt)
        elif name == "joint_rotation":
            values[name] = jnp.broadcast_to(jnp.eye(3, dtype=dt), shape)
        else:
            values[name] = jnp.zeros(shape, dt)
    return validate_model(structure, ModelParams(**values))


def placement_rotation(rpy, dtype=None):
    """URDF ``origin rpy`` (roll, pitch, yaw; rad) as a rotation ``Rz(yaw) Ry(pitch) Rx(roll)``
    (3, 3): columns are the child axes in the parent frame."""
    r, p, y = (jnp.asarray(float(v), float_dtype(dtype)) for v in _vec3("rpy", rpy))
    return rot_z(y) @ rot_y(p) @ rot_x(r)


def shift_inertia(inertia6, point):
    """A 6x6 inertia about ``point`` (body axes, twist ``[v; w]``) expressed about the body
    origin: ``T^T M T`` with ``T = [[I, -S(c)], [0, I]]`` mapping the twist at the origin to
    the twist at ``c`` (``v_c = v + w x c``)."""
    dtype = inertia6.dtype
    eye, zero = jnp.eye(3, dtype=dtype), jnp.zeros((3, 3), dtype)
    t = jnp.block([[eye, -skew(jnp.asarray(point, dtype))], [zero, eye]])
    return t.T @ inertia6 @ t


def _frame_with_x(axis):
    """A rotation (3, 3) whose first column is the unit vector ``axis`` (host, float64)."""
    a = np.asarray(axis, dtype=np.float64)
    helper = np.eye(3)[int(np.argmin(np.abs(a)))]
    b = np.cross(a, helper)
    b /= np.linalg.norm(b)
    return np.stack([a, b, np.cross(a, b)], axis=1)


def strip_added_mass(mass, radius, length, rho, axis, centre):
    """Strip-theory added mass (2.25) of a slender cylinder, 6x6 about the body origin.

    ``params.cylinder_added_mass`` about the centre with the cylinder along x (axial
    ``0.1 mass``, transverse ``pi rho r^2 L``, pitch/yaw ``pi rho r^2 L^3 / 12``, none in roll),
    rotated onto ``axis`` (a static unit 3-vector of the body frame; the tensor is symmetric
    about it, so any completion of the frame gives the same) and shifted from ``centre`` to
    the origin (``shift_inertia``). ``mass``, ``radius``, ``length``, ``rho`` and ``centre``
    may be traced.
    """
    local = cylinder_added_mass(mass, radius, length, rho, axis=0)
    rot = jnp.asarray(_frame_with_x(axis), local.dtype)
    zero = jnp.zeros((3, 3), local.dtype)
    big = jnp.block([[rot, zero], [zero, rot]])
    return shift_inertia(big @ local @ big.T, centre)


# ---------------------------------------------------------------------------------------------
# the dissertation's UVMS (Chapter 2; Tables 3.1-3.2) as a Model
# ---------------------------------------------------------------------------------------------

SEED_STRUCTURE = Structure(
    name="seed-uvms",
    base="floating",
    bodies=("vehicle", "link1", "link2", "link3"),
    joints=(Joint("joint1", "revolute", (0.0, 0.0, 1.0)),
            Joint("joint2", "revolute", (0.0, 1.0, 0.0)),
            Joint("joint3", "revolute", (0.0, 1.0, 0.0))),
    parents=(0, 1, 2),
    hydro=("coefficients", "cylinder", "cylinder", "cylinder"),
    cylinder_axis=(None,) + tuple(tuple(float(v) for v in a) for a in LINK_AXIS),
)


def seed_model_params(p: UVMSParams) -> ModelParams:
    """The ``ModelParams`` of ``SEED_STRUCTURE`` equal to the seed parameters ``p`` (any
    ``UVMSParams``, traceable, not validated; ``seed_model`` validates).

    Frames (``kinematics``, SPEC section 2): joint 1 sits at ``(r_b0, R_0^B)`` on the vehicle,
    joint 2 at ``([0, 0, L1], Ry(-pi/2))`` on link 1, joint 3 at ``([L2, 0, 0], I)`` on link 2
    (so ``R_2 = R_1 Ry(q2 - pi/2)``); link frames are joint frames, the links' centres (their
    centres of mass, and the drag's point) at mid-length along ``LINK_AXIS``; the tool point is
    the far end of link 3, ``L3 LINK_AXIS[2]`` (``kinematics.arm_chain``'s ``tip``). The seed's
    added masses (about each centre) are shifted to the joint origins (``shift_inertia``);
    the centre of buoyancy is ``com + buoyancy_offset``.
    """
    dtype = p.mass.dtype
    half = 0.5 * p.link_length[:, None] * jnp.asarray(LINK_AXIS, dtype)  # (3, 3)
    com = jnp.concatenate([jnp.zeros((1, 3), dtype), half], axis=0)
    added = jnp.stack([p.added_mass[0]] + [shift_inertia(p.added_mass[i + 1], half[i])
                                           for i in range(3)])
    zero1 = jnp.zeros((1,), dtype)
    zero_l = jnp.zeros(3, dtype)
    damp = lambda d: jnp.concatenate([d[None], jnp.zeros((3, 6), dtype)])
    links = lambda x: jnp.concatenate([zero1, x])
    l1, l2 = p.link_length[0], p.link_length[1]
    return ModelParams(
        mass=p.mass,
        com=com,
        inertia=p.inertia,
        volume=p.volume,
        cob=com + p.buoyancy_offset,
        added_mass=added,
        linear_damping=damp(p.linear_damping),
        quadratic_damping=damp(p.quadratic_damping),
        cylinder_length=links(p.link_length),
        cylinder_radius=links(p.link_radius),
        cylinder_centre=com,
        drag_coefficient=links(p.drag_coefficient),
        drag_width=links(p.drag_width),
        joint_position=jnp.stack([p.base_position, zero_l.at[2].set(l1),
                                  zero_l.at[0].set(l2)]),
        joint_rotation=jnp.stack([p.base_rotation, rot_y(jnp.asarray(-jnp.pi / 2, dtype)),
                                  jnp.eye(3, dtype=dtype)]),
        tool_position=p.link_length[2] * jnp.asarray(LINK_AXIS[2], dtype),
        rho=p.rho,
        gravity=p.gravity,
        current=p.current,
    )


def as_model(params) -> Model:
    """The seed model with the parameters ``params`` (``UVMSParams``, traceable, not validated:
    ``seed_model_params``); a ``Model`` unchanged. The seed's ``UVMSParams`` entry points
    (``integrator.step``, ``dynamics.forward_dynamics``, the controllers' nominal model) run
    ``chain`` on it; convert once before a loop over steps."""
    if isinstance(params, Model):
        return params
    return Model(SEED_STRUCTURE, seed_model_params(params))


def seed_model(dtype=None) -> Model:
    """The dissertation's UVMS (``params.seed_uvms``: Tables 3.1-3.2) as a validated Model."""
    params = seed_model_params(seed_uvms(dtype))
    return Model(SEED_STRUCTURE, validate_model(SEED_STRUCTURE, params))
