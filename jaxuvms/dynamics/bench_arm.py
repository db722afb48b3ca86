"""The four-joint AX-12A bench arm of Chapter 5: its geometry, the servo model, and (5.1) on it.

Geometry (Fig. 5.4 is missing from the text; this is the reading adopted here). A z-up frame
(unlike the marine NED of the UVMS) with gravity along -z. Joint 1 rotates about the vertical
z axis at the base; link 1 stands vertically on it. Joints 2-4 are parallel pitch joints at the
distal ends of links 1-3, their common axis is ``Rz(q1) e_y``. Link i's frame is
``R_1 = Rz(q1)``, ``R_i = R_{i-1} Ry(q_i + zero_offset_i)`` (i = 2..4), link i lies along its
local z axis, from its proximal joint to the next joint (``link_length``); its centre of mass
is on that axis at ``link_com`` from the proximal joint (Table 5.1's "Center"). Table 5.1's
Ixx, Iyy, Izz are about the centre of mass in the link frame (y = pitch axis). With every
angle zero the arm points straight up; a positive q2..q4 tilts the distal links towards
``Rz(q1) e_x``, so gravity pulls a positive angle further positive (``G_i < 0`` for small
positive q_i, as ``G = dV/dq``). Joint 1 carries no gravity load.

Dynamics (5.1) without external force: ``M(q) ddq + C(q, dq) dq + G(q) + f_fric = tau``, with
M, C dq and G of the bodies above computed by the generic rigid-body dynamics
``dynamics.chain`` on ``arm_model(params)`` (the built-in model ``ax12-bench`` with these
parameters' numbers: one rigid-body implementation for every model) plus the motors'
reflected inertia ``diag(rotor_inertia)`` on M (not part of the ``Model``, which has no
armature), and ``f_fric = f_s Sign(dq) + b dq``: Coulomb friction at the static level ``f_s``
(set-valued at rest: any torque in ``[-f_s, f_s]`` that holds the joint) plus viscous. The
servo model below drives it.

AX-12A servo (Sec. 5.1, SPEC section 7, ``shared/reference/dynamixel.md``). Positions are 10
bit over 300 deg (``RAD_PER_COUNT``), 0 rad at 512 counts, counts grow counter-clockwise = +q.
The internal position controller is a P law on the position error in counts with the
compliance margin (dead band), slope (counts from the margin to full output) and punch
(minimum output outside the margin), Fig. 5.2. Its output is a PWM duty ``u`` in -1..1; the
torque limit (0..1023 = 0..1.5 N m stall) caps ``|u|`` because the AX has no current sensor and
limits its output drive. The motor torque is the DC-motor law
``tau = stall_torque (u - dq / no_load_speed)`` (back EMF), so at stall the output is
``u * 1.5 N m`` and unloaded it runs at ``u * 59 rpm``. The moving speed (joint mode, 0 = no
limit) is a proportional speed loop that caps the drive (``_drive``); the firmware's speed loop
is not documented, so its gain is a parameter.
The goal, torque limit and moving speed are rounded to their integer registers. The internal
controller acts on the continuous angle (the servo's potentiometer reading is finer than
what it reports); ``measure`` quantises as the servo reports.

Integration: substeps of at most ``MAX_SUBSTEP`` = 1 ms, semi-implicit Euler
(``q+ = q + h dq+``) with every velocity-dependent torque taken at the new velocity ``dq+``:
the back-EMF and viscous damping (linear, so the 0.25 N m s/rad back-EMF damping on the
1e-4 kg m^2 wrist is stable at 1 ms) and the Coulomb friction, fully implicit as a
velocity-level complementarity problem (the "stiction as a constraint" step; e.g. Stewart
(2000), *Rigid-body dynamics with friction and impact*, SIAM Review 42(1)): ``(M + h B) dq+ =
M dq + h (tau - C dq - G) - p``, the friction impulse ``p_i = h f_i`` with ``|f_i| <= f_s``
where ``dq+_i = 0`` and ``f_i = f_s sign(dq+_i)`` where it slides (``stick_slip_velocity``).
So a joint whose other torques stay within the static level stays exactly at rest, one that
breaks away slides against exactly ``f_s``, and friction never adds energy (``p . dq+ >= 0``).
Differentiable: the derivative is the implicit step's own, that of the linear solve on the
step's stick-slip pattern (exact wherever the pattern does not change, i.e. almost
everywhere; the solution is a continuous, piecewise smooth function of the parameters).

Rounding uses a straight-through estimator (``x + stop_gradient(round(x) - x)``): forward
values are exact integers, gradients pass as if the rounding were the identity.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.dynamics import chain, model_io
from jaxuvms.dynamics.model import Model
from jaxuvms.dynamics.params import concrete_fields, float_dtype
from jaxuvms.dynamics.spatial import rot_y

N_JOINTS = 4
POSITION_MAX_COUNTS = 1023
ZERO_COUNTS = 512
RAD_PER_COUNT = math.radians(300.0 / POSITION_MAX_COUNTS)  # 0.2933 deg/count (Sec. 5.1)
RAD_S_PER_SPEED_UNIT = 0.111 * 2.0 * math.pi / 60.0  # 0.111 rpm per count (Sec. 5.1)
MAGNITUDE_MAX = 1023  # torque limit, moving speed, present speed/load magnitudes
MAX_SUBSTEP = 1e-3  # s
STICK_SLIP_SWEEPS = 8  # Gauss-Seidel sweeps that find the Coulomb step's stick-slip pattern


class BenchState(NamedTuple):
    """Arm state: joint angles ``q`` (4,) rad (0 rad = 512 counts) and rates ``dq`` (4,) rad/s."""

    q: jax.Array
    dq: jax.Array


class ServoInput(NamedTuple):
    """What is written to the four servos.

    goal: (4,) rad goal position; torque_limit: (4,) fraction 0..1 of the maximum torque;
    moving_speed: (4,) rad/s, 0 = no speed limit (joint mode).
    """

    goal: jax.Array
    torque_limit: jax.Array
    moving_speed: jax.Array


class BenchMeasurement(NamedTuple):
    """What a servo reports: position (4,) rad (quantised, 0 rad = 512 counts), speed (4,) rad/s."""

    position: jax.Array
    velocity: jax.Array


@chex.dataclass(frozen=True, mappable_dataclass=False)
class BenchParams:
    """Bench arm and servo parameters (SI units; counts where stated), all batchable leaves.

    Attributes:
      link_mass: (4,) kg (Table 5.1).
      link_length: (4,) m, proximal joint to next joint (Table 5.1).
      link_com: (4,) m, centre of mass from the proximal joint along the link (Table 5.1).
      link_inertia: (4, 3) kg m^2, diagonal Ixx, Iyy, Izz about the centre (Table 5.1).
      rotor_inertia: (4,) kg m^2, the motor's reflected inertia at the joint (armature: the
        rotor and gear train seen through the gear ratio squared), added to the diagonal of
        ``M(q)``. Default 0, the text's (Chapter 5 gives none); no published value for the
        geared AX-12A (254:1) was found, so it is left to identification from a log.
      gravity: () m/s^2.
      zero_offset: (4,) rad, link angle from the kinematic zero (upright) at 512 counts.
      static_friction: (4,) N m, Coulomb level (Sec. 5.5.3: 80, 80, 100, 100 counts).
      friction_velocity: (4,) rad/s, the tanh width of the controllers' smoothed model of it
        (``control.bench``'s friction feedforward ``f tanh(dq_d / v_s)``); the plant's own
        Coulomb friction (the step) is exact, without a width.
      viscous_friction: (4,) N m s/rad, beyond the motor's back EMF.
      stall_torque: (4,) N m at 12 V (Sec. 5.1).
      no_load_speed: (4,) rad/s at 12 V (59 rpm, AX-12A datasheet).
      compliance_margin: (4,) counts, dead band of the internal controller (default 1).
      compliance_slope: (4,) counts from the margin to full output (default 32).
      punch: (4,) counts 0..1023, minimum output outside the margin (default 32).
      speed_loop_gain: (4,) dimensionless gain of the moving-speed loop (assumed 30; the AX
        firmware's speed loop is not documented): a load L slows a speed-limited joint by
        ``L / (back_emf_damping (1 + gain))``.
    """

    link_mass: jax.Array
    link_length: jax.Array
    link_com: jax.Array
    link_inertia: jax.Array
    rotor_inertia: jax.Array
    gravity: jax.Array
    zero_offset: jax.Array
    static_friction: jax.Array
    friction_velocity: jax.Array
    viscous_friction: jax.Array
    stall_torque: jax.Array
    no_load_speed: jax.Array
    compliance_margin: jax.Array
    compliance_slope: jax.Array
    punch: jax.Array
    speed_loop_gain: jax.Array


# Trailing shape of each field, and its allowed range (lo, hi, lo_open).
FIELD_SHAPES = {
    "link_mass": (N_JOINTS,),
    "link_length": (N_JOINTS,),
    "link_com": (N_JOINTS,),
    "link_inertia": (N_JOINTS, 3),
    "rotor_inertia": (N_JOINTS,),
    "gravity": (),
    "zero_offset": (N_JOINTS,),
    "static_friction": (N_JOINTS,),
    "friction_velocity": (N_JOINTS,),
    "viscous_friction": (N_JOINTS,),
    "stall_torque": (N_JOINTS,),
    "no_load_speed": (N_JOINTS,),
    "compliance_margin": (N_JOINTS,),
    "compliance_slope": (N_JOINTS,),
    "punch": (N_JOINTS,),
    "speed_loop_gain": (N_JOINTS,),
}
_RANGES = {
    "link_mass": (0.0, np.inf, True),
    "link_length": (0.0, np.inf, True),
    "link_com": (0.0, np.inf, False),
    "link_inertia": (0.0, np.inf, False),
    "rotor_inertia": (0.0, np.inf, False),
    "gravity": (0.0, np.inf, False),
    "zero_offset": (-np.pi, np.pi, False),
    "static_friction": (0.0, np.inf, False),
    "friction_velocity": (0.0, np.inf, True),
    "viscous_friction": (0.0, np.inf, False),
    "stall_torque": (0.0, np.inf, True),
    "no_load_speed": (0.0, np.inf, True),
    "compliance_margin": (0.0, 255.0, False),
    "compliance_slope": (0.0, 254.0, True),
    "punch": (0.0, 1023.0, False),
    "speed_loop_gain": (0.0, np.inf, False),
}


def validate(params: BenchParams) -> BenchParams:
    """Check concrete parameters (optionally with leading batch axes); return them.

    Raises ``ValueError`` naming the bad field and its allowed range.
    """
    for name, arr in concrete_fields(params, FIELD_SHAPES).items():
        lo, hi, lo_open = _RANGES[name]
        bad_lo = np.any(arr <= lo) if lo_open else np.any(arr < lo)
        if not np.all(np.isfinite(arr)) or bad_lo or np.any(arr > hi):
            bracket = "(" if lo_open else "["
            raise ValueError(f"{name}: must be finite and in {bracket}{lo:g}, {hi:g}], "
                             f"got {arr.ravel()[:8]}")
    com, length = np.asarray(params.link_com), np.asarray(params.link_length)
    if np.any(com > length):
        raise ValueError(f"link_com: must be in [0, link_length], got {com} > {length}")
    return params


def bench_params(
    *,
    link_mass=(0.06, 0.06, 0.06, 0.03),
    link_length=(0.095, 0.095, 0.095, 0.08),
    link_com=(0.08, 0.08, 0.08, 0.06),
    link_inertia=((1.25e-5, 2.05e-5, 1.7e-5),) * 3 + ((6.25e-6, 1.025e-5, 8.5e-6),),
    rotor_inertia=(0.0,) * 4,
    gravity=9.81,
    zero_offset=(0.0, 0.0, 0.0, 0.0),
    static_friction=tuple(c * 1.5 / MAGNITUDE_MAX for c in (80, 80, 100, 100)),
    friction_velocity=(0.01,) * 4,
    viscous_friction=(0.0,) * 4,
    stall_torque=(1.5,) * 4,
    no_load_speed=(59.0 * 2.0 * math.pi / 60.0,) * 4,
    compliance_margin=(1.0,) * 4,
    compliance_slope=(32.0,) * 4,
    punch=(32.0,) * 4,
    speed_loop_gain=(30.0,) * 4,
    dtype=None,
) -> BenchParams:
    """A validated parameter set; defaults are Table 5.1, Sec. 5.1 and the AX-12A defaults.

    The static friction default is the text's estimate (80, 80, 100, 100 counts = 0.117, 0.117,
    0.147, 0.147 N m, Sec. 5.5.3) taken as the plant's. ``friction_velocity`` 0.01 rad/s (the
    controllers' smoothing width) is about one speed unit. No viscous friction beyond the back
    EMF and no rotor inertia are given in the text (both 0).
    """
    dt = float_dtype(dtype)
    f = lambda x: jnp.asarray(np.asarray(x, dtype=np.float64), dtype=dt)  # noqa: E731
    return validate(BenchParams(
        link_mass=f(link_mass), link_length=f(link_length), link_com=f(link_com),
        link_inertia=f(link_inertia), rotor_inertia=f(rotor_inertia), gravity=f(gravity),
        zero_offset=f(zero_offset),
        static_friction=f(static_friction), friction_velocity=f(friction_velocity),
        viscous_friction=f(viscous_friction), stall_torque=f(stall_torque),
        no_load_speed=f(no_load_speed), compliance_margin=f(compliance_margin),
        compliance_slope=f(compliance_slope), punch=f(punch),
        speed_loop_gain=f(speed_loop_gain),
    ))


def updated(params: BenchParams, **changes) -> BenchParams:
    """``params`` with fields replaced, cast to the parameters' dtype (no weak types, so jitted
    functions do not retrace) and validated."""
    unknown = set(changes) - set(FIELD_SHAPES)
    if unknown:
        raise ValueError(f"unknown BenchParams fields: {sorted(unknown)}")
    dtype = params.link_mass.dtype
    cast = {k: jnp.asarray(np.asarray(v, dtype=np.float64), dtype) for k, v in changes.items()}
    return validate(params.replace(**cast))


def seed_bench(dtype=None) -> BenchParams:
    """The bench of Chapter 5 with the servo factory defaults (margin 1, slope 32, punch 32)."""
    return bench_params(dtype=dtype)


# --- units -----------------------------------------------------------------------------------

def _round_ste(x):
    """``round(x)`` forward, identity gradient (straight-through)."""
    return x + jax.lax.stop_gradient(jnp.round(x) - x)


def rad_to_counts(angle):
    """Joint angle rad -> (fractional) counts, 0 rad = 512 counts."""
    return ZERO_COUNTS + angle / RAD_PER_COUNT


def counts_to_rad(counts):
    """Counts -> joint angle rad, 0 rad = 512 counts."""
    return (counts - ZERO_COUNTS) * RAD_PER_COUNT


def quantise_position(angle):
    """The angle a servo register holds: nearest count, clipped to 0..1023, back in rad."""
    counts = jnp.clip(_round_ste(rad_to_counts(angle)), 0.0, POSITION_MAX_COUNTS)
    return counts_to_rad(counts)


def quantise_speed(speed):
    """Speed rounded to 0.111 rpm units, magnitude clipped to 1023 units, in rad/s."""
    units = jnp.clip(_round_ste(speed / RAD_S_PER_SPEED_UNIT), -MAGNITUDE_MAX, MAGNITUDE_MAX)
    return units * RAD_S_PER_SPEED_UNIT


def quantise_fraction(fraction):
    """A 0..1 fraction as a 0..1023 register holds it."""
    return jnp.clip(_round_ste(fraction * MAGNITUDE_MAX), 0.0, MAGNITUDE_MAX) / MAGNITUDE_MAX


# --- rigid-body model (5.1) ------------------------------------------------------------------

@functools.lru_cache(maxsize=None)
def _bench_file(dtype_name: str) -> Model:
    """The built-in model ``ax12-bench`` in ``dtype_name``, read once per dtype (concrete also
    when first asked for inside a trace)."""
    with jax.ensure_compile_time_eval():
        return model_io.load("ax12-bench", dtype=jnp.dtype(dtype_name))


def arm_model(params: BenchParams) -> Model:
    """The arm as a ``Model`` of ``dynamics.chain``: the structure of the built-in
    ``ax12-bench`` (fixed NED base, joint 1's frame turned by ``Rx(pi)`` so that the links are
    z up) with the rigid-body numbers of ``params``: link masses, centres ``link_com`` and
    inertias ``diag(link_inertia)`` (link frames), joints 2-4 at ``link_length`` along the
    previous link's z, turned by ``Ry(zero_offset)``, the tool point at the end of link 4 and
    ``gravity``. Traceable: ``params`` may be traced (jit, vmap, grad through it).
    ``zero_offset[0]``, a yaw about the vertical, changes nothing (as in ``pitch_angles``)."""
    base = _bench_file(jnp.dtype(params.link_mass.dtype).name)
    p = base.params
    zero = jnp.zeros_like(params.link_mass)

    def along_z(length):
        return jnp.stack([zero, zero, length], -1)

    return Model(base.structure, p.replace(
        mass=p.mass.at[1:].set(params.link_mass),
        com=p.com.at[1:].set(along_z(params.link_com)),
        inertia=p.inertia.at[1:].set(jax.vmap(jnp.diag)(params.link_inertia)),
        joint_position=p.joint_position.at[1:].set(along_z(params.link_length)[:-1]),
        joint_rotation=p.joint_rotation.at[1:].set(rot_y(params.zero_offset[1:])),
        tool_position=along_z(params.link_length)[-1],
        gravity=params.gravity,
    ))


def _rz(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def _ry_stack(a):
    """``Ry(a_i)`` for a vector of angles: (n, 3, 3)."""
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([c, z, s], -1), jnp.stack([z, o, z], -1),
                      jnp.stack([-s, z, c], -1)], -2)


def pitch_angles(params: BenchParams, q):
    """Absolute pitch of each link from the vertical (4,): 0, q2, q2 + q3, q2 + q3 + q4 (+ offsets).

    ``zero_offset[0]`` would be a yaw offset about the vertical and changes nothing here.
    """
    rel = q[1:] + params.zero_offset[1:]
    return jnp.concatenate([jnp.zeros(1, q.dtype), jnp.cumsum(rel)])


def link_frames(params: BenchParams, q):
    """Rotations ``R_i = Rz(q1) Ry(pitch_i)`` (4, 3, 3), centres of mass (4, 3), proximal joints
    (4, 3), base frame (z up)."""
    rots = jnp.einsum("ab,ibc->iac", _rz(q[0]), _ry_stack(pitch_angles(params, q)))
    axis = rots[:, :, 2]  # link directions
    ends = jnp.cumsum(params.link_length[:, None] * axis, axis=0)
    joints = jnp.concatenate([jnp.zeros((1, 3), q.dtype), ends[:-1]])
    return rots, joints + params.link_com[:, None] * axis, joints


def tip_position(params: BenchParams, q):
    """End of link 4 (3,), m, base frame (z up)."""
    rots, _, joints = link_frames(params, q)
    return joints[-1] + rots[-1][:, 2] * params.link_length[-1]


def _joint_axes(q):
    """(4, 3): joint axes in the base frame, ``e_z`` for joint 1 and ``Rz(q1) e_y`` for 2-4."""
    pitch = _rz(q[0])[:, 1]
    return jnp.stack([jnp.array([0.0, 0.0, 1.0], q.dtype), pitch, pitch, pitch])


def jacobians(params: BenchParams, q):
    """Centre-of-mass linear ``Jv`` and angular ``Jw`` Jacobians, each (4 bodies, 3, 4 joints).

    Column j of body i is ``a_j x (c_i - o_j)`` and ``a_j`` for j <= i, zero otherwise.
    """
    _, coms, joints = link_frames(params, q)
    axes = _joint_axes(q)
    mask = jnp.tril(jnp.ones((N_JOINTS, N_JOINTS), q.dtype))  # [body i, joint j]
    lever = coms[:, None, :] - joints[None, :, :]  # [i, j, 3]
    jv = jnp.cross(jnp.broadcast_to(axes[None], lever.shape), lever) * mask[:, :, None]
    jw = jnp.broadcast_to(axes[None], lever.shape) * mask[:, :, None]
    return jnp.swapaxes(jv, 1, 2), jnp.swapaxes(jw, 1, 2)


def mass_matrix(params: BenchParams, q):
    """``M(q)`` (4, 4) of (5.1), kg m^2: ``dynamics.chain.mass_matrix`` (CRBA) of
    ``arm_model(params)``, equal to ``sum_i m_i Jv_i^T Jv_i + Jw_i^T R_i I_i R_i^T Jw_i`` of the
    Jacobians above (tests/dynamics/test_bench_arm_chain.py), plus ``diag(rotor_inertia)``."""
    return chain.mass_matrix(arm_model(params), q) + jnp.diag(params.rotor_inertia)


def potential_energy(params: BenchParams, q):
    """``V(q) = g sum_i m_i z_i`` (z up)."""
    return params.gravity * jnp.sum(params.link_mass * link_frames(params, q)[1][:, 2])


def _bias(params: BenchParams, q, dq):
    """``C(q, dq) dq + G(q)`` (4,) of (5.1): ``dynamics.chain.bias_forces`` (RNEA at zero
    acceleration; in air the chain's damping, buoyancy and current terms are zero)."""
    return chain.bias_forces(arm_model(params), q, dq)


def gravity_torque(params: BenchParams, q):
    """``G(q) = dV/dq`` (4,) N m of (5.1): the bias forces at rest."""
    return _bias(params, q, jnp.zeros_like(q))


def dynamics_terms(params: BenchParams, q, dq):
    """``M(q)``, ``C(q, dq) dq`` and ``G(q)`` of (5.1) on ``dynamics.chain``: ``C dq`` is the
    bias forces at ``dq`` less those at rest."""
    gravity = gravity_torque(params, q)
    return mass_matrix(params, q), _bias(params, q, dq) - gravity, gravity


def coriolis_torque(params: BenchParams, q, dq):
    """``C(q, dq) dq`` (4,) of (5.1); see ``dynamics_terms``."""
    return dynamics_terms(params, q, dq)[1]


def inverse_dynamics(params: BenchParams, q, dq, ddq):
    """``M(q) ddq + C(q, dq) dq + G(q)`` (4,) N m of (5.1): ``dynamics.chain.inverse_dynamics``
    (one RNEA pass) of ``arm_model(params)`` plus the rotors' ``rotor_inertia * ddq``."""
    return chain.inverse_dynamics(arm_model(params), q, dq, ddq) + params.rotor_inertia * ddq


def energy(params: BenchParams, state: BenchState):
    """Kinetic plus potential energy, J."""
    m = mass_matrix(params, state.q)
    return 0.5 * state.dq @ m @ state.dq + potential_energy(params, state.q)


# --- AX-12A servo ----------------------------------------------------------------------------

def servo_registers(servo_input: ServoInput) -> ServoInput:
    """The input as the integer registers hold it (goal 0..1023 counts, limits 0..1023 units)."""
    speed_units = jnp.clip(_round_ste(servo_input.moving_speed / RAD_S_PER_SPEED_UNIT),
                           0.0, MAGNITUDE_MAX)
    return ServoInput(
        goal=quantise_position(servo_input.goal),
        torque_limit=quantise_fraction(servo_input.torque_limit),
        moving_speed=speed_units * RAD_S_PER_SPEED_UNIT,
    )


def compliance_duty(params: BenchParams, error_counts):
    """Internal position controller (Fig. 5.2): duty in -1..1 before the limits.

    0 inside the margin; outside it ``max(punch, (|e| - margin) / slope)`` (counts), capped at 1.
    """
    beyond = jnp.abs(error_counts) - params.compliance_margin
    ramp = jnp.clip(beyond / params.compliance_slope, 0.0, 1.0)
    magnitude = jnp.where(beyond > 0.0,
                          jnp.maximum(ramp, params.punch / MAGNITUDE_MAX), 0.0)
    return jnp.sign(error_counts) * magnitude


def _drive(params: BenchParams, q, dq, servo_input: ServoInput):
    """Motor torque at the output as ``explicit - damping * dq`` (both (4,)).

    The compliance duty (Fig. 5.2) capped at the torque limit drives the DC motor
    ``stall (u - dq / no_load_speed)``. With a moving speed ``w > 0`` a proportional speed loop
    caps the drive in the direction of motion at ``u_v = (w (1 + k) - k s dq) / no_load_speed``
    (``s`` the drive's sign, ``k = speed_loop_gain``); where it binds its ``dq`` term joins the
    damping, so the step treats it implicitly.
    """
    error_counts = (servo_input.goal - q) / RAD_PER_COUNT
    duty = jnp.clip(compliance_duty(params, error_counts), -servo_input.torque_limit,
                    servo_input.torque_limit)
    direction = jnp.where(duty < 0.0, -1.0, 1.0)
    k, w, w0 = params.speed_loop_gain, servo_input.moving_speed, params.no_load_speed
    speed_cap = (w * (1.0 + k) - k * direction * dq) / w0
    limited = (w > 0.0) & (speed_cap < jnp.abs(duty))
    back_emf = back_emf_damping(params)
    explicit = params.stall_torque * jnp.where(limited, direction * w * (1.0 + k) / w0, duty)
    damping = back_emf * jnp.where(limited, 1.0 + k, 1.0)
    return explicit, damping


def servo_duty(params: BenchParams, state: BenchState, servo_input: ServoInput):
    """PWM duty (4,) -1..1 for registers ``servo_input``: compliance law, torque and speed caps."""
    explicit, damping = _drive(params, state.q, state.dq, servo_input)
    return (explicit - (damping - back_emf_damping(params)) * state.dq) / params.stall_torque


def back_emf_damping(params: BenchParams):
    """``stall_torque / no_load_speed`` (4,) N m s/rad: the DC motor's speed-torque slope."""
    return params.stall_torque / params.no_load_speed


def _matvec(a, v):
    """``a @ v`` for a small matrix as a sum of elementwise products (fused by XLA:CPU; a dot
    kernel each costs more than the product)."""
    return jnp.sum(a * v[..., None, :], axis=-1)


def _soft_threshold(r, bound):
    """``sign(r) max(|r| - bound, 0)``: the velocity-level Coulomb law of one joint."""
    return jnp.sign(r) * jnp.maximum(jnp.abs(r) - bound, 0.0)


def _gauss_seidel(a, b, bound, sweeps):
    """``sweeps`` projected Gauss-Seidel sweeps for ``stick_slip_velocity``'s problem from
    rest: each joint's velocity in turn solved exactly with the others held (coordinate
    descent on the convex ``0.5 v a v - b v + sum bound |v|``; converges for SPD ``a``)."""
    n = b.shape[-1]

    def sweep(_, v):
        for i in range(n):
            r = b[i] - jnp.sum(a[i] * v) + a[i, i] * v[i]
            v = v.at[i].set(_soft_threshold(r, bound[i]) / a[i, i])
        return v

    return jax.lax.fori_loop(0, sweeps, sweep, jnp.zeros_like(b))


def stick_slip_velocity(a, b, bound, sweeps=STICK_SLIP_SWEEPS):
    """The velocity of an implicit step with Coulomb friction: ``(v, p)``, each (n,).

    ``v`` solves ``a v = b - p`` with the friction impulse ``p_i`` in ``bound_i Sign(v_i)``:
    ``|p_i| <= bound_i`` where ``v_i = 0`` (stuck), ``p_i = bound_i sign(v_i)`` where it slides
    (a velocity-level complementarity problem; the unique minimiser of the strictly convex
    ``0.5 v^T a v - b^T v + sum_i bound_i |v_i|``). ``a`` (n, n) symmetric positive definite
    (here ``M + h B``), ``b`` (n,) the momentum the step reaches without friction (``a``'s
    units times rad/s), ``bound`` (n,) >= 0 (``h f_s``).

    Solved as: ``sweeps`` projected Gauss-Seidel sweeps (``_gauss_seidel``) give the
    stick-slip pattern (which joints stick, which way the others slide), then the linear
    system of that pattern is solved exactly (stuck ``v_i = 0``, sliding ``p_i`` known). If the
    pattern's solution is not consistent (a sliding joint reversing or a stuck one needing more
    than ``bound``: the sweeps had not settled it), the sweeps' own iterate is returned (each
    of its joints obeys the law given the others'). Differentiable: the pattern is held (no
    derivative), the derivative is that of the pattern's linear solve (the implicit step's own,
    exact where the pattern does not change).
    """
    settled = jax.lax.stop_gradient(_gauss_seidel(*jax.lax.stop_gradient((a, b, bound)),
                                                  sweeps))
    free = settled != 0.0
    direction = jnp.sign(settled)
    both = free[:, None] & free[None, :]
    exact = jnp.linalg.solve(jnp.where(both, a, jnp.eye(b.shape[-1], dtype=a.dtype)),
                             jnp.where(free, b - bound * direction, 0.0))
    impulse = b - _matvec(a, exact)
    slack = 1e-9 * jax.lax.stop_gradient(bound + jnp.abs(b))
    consistent = jnp.all(jnp.where(free, direction * exact > 0.0,
                                   jnp.abs(impulse) <= bound + slack))
    v = jnp.where(consistent, exact, exact + jax.lax.stop_gradient(settled - exact))
    return v, b - _matvec(a, v)


def _substep(params: BenchParams, model: Model, state: BenchState, servo_input: ServoInput, h):
    """One semi-implicit Euler step of the arm ``model = arm_model(params)``: the damping and
    the Coulomb friction at the new velocity (module doc)."""
    q, dq = state
    drive, drive_damping = _drive(params, q, dq, servo_input)
    damping = drive_damping + params.viscous_friction
    m, bias = chain.mass_matrix_and_bias(model, q, dq)  # M, C dq + G of (5.1), one pass
    m = m + jnp.diag(params.rotor_inertia)  # the rotors' reflected inertia on M's diagonal
    # (5.1) at dq+: (M + h B) dq+ = M dq + h (tau_drive - C dq - G) - h f_coulomb.
    dq_next, _ = stick_slip_velocity(m + h * jnp.diag(damping),
                                     _matvec(m, dq) + h * (drive - bias),
                                     h * params.static_friction)
    return BenchState(q + h * dq_next, dq_next)


def bench_step(params: BenchParams, state: BenchState, servo_input: ServoInput, dt) -> BenchState:
    """Advance arm and servo controllers by ``dt`` s with the input held, in substeps <= 1 ms.

    ``dt`` a Python/NumPy number gives a fixed substep count (a ``scan``, reverse-differentiable);
    a traced ``dt`` gives a ``fori_loop`` with a traced count (forward use only). Call it under
    ``jax.jit`` (``dt`` static or traced): called eagerly it retraces the substep loop each time.
    """
    registers = servo_registers(servo_input)
    model = arm_model(params)  # once per step, outside the substep loop
    body = lambda s: _substep(params, model, s, registers, h)  # noqa: E731
    if isinstance(dt, jax.core.Tracer):
        n = jnp.maximum(jnp.ceil(dt / MAX_SUBSTEP - 1e-9), 1.0)
        h = dt / n
        return jax.lax.fori_loop(0, n.astype(jnp.int32), lambda _, s: body(s), state)
    n = max(1, math.ceil(float(dt) / MAX_SUBSTEP - 1e-9))
    h = float(dt) / n
    final, _ = jax.lax.scan(lambda s, _: (body(s), None), state, None, length=n)
    return final


def measure(params: BenchParams, state: BenchState) -> BenchMeasurement:
    """Present position (nearest count, 0..1023) and present speed (0.111 rpm units), in SI."""
    del params
    return BenchMeasurement(quantise_position(state.q), quantise_speed(state.dq))


def present_load(params: BenchParams, state: BenchState, servo_input: ServoInput):
    """Present load (4,) fraction -1..1: the drive output (the AX infers load from it), 1/1023."""
    duty = servo_duty(params, state, servo_registers(servo_input))
    return jnp.clip(_round_ste(duty * MAGNITUDE_MAX), -MAGNITUDE_MAX, MAGNITUDE_MAX) / MAGNITUDE_MAX


def initial_state(q0) -> BenchState:
    """At rest at ``q0`` (4,) rad."""
    q0 = jnp.asarray(q0)
    return BenchState(q0, jnp.zeros_like(q0))
