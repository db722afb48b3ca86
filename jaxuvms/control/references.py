"""Reference trajectories with exact derivatives, evaluated at an integer step index.

Time is ``t = k * dt`` with ``k`` an integer step index (never an accumulated float), so a
20 000-step float32 run sees the same instants as a float64 one.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.control.model_terms import end_effector_position, n_base, n_dof

N_DOF = 9
JOINT_TASK_FREQUENCY = math.pi / 10.0  # rad/s, (3.85)
JOINT_TASK_OFFSET = (0.0, math.pi / 6.0, -math.pi / 6.0)  # rad, (3.85)
JOINT_TASK_SIGN = (-1.0, 1.0, 1.0)  # q1d = sin(-pi t / 10), q2d, q3d = sin(+pi t / 10) + ...


class Reference(NamedTuple):
    """Desired generalized coordinates ``zeta_d`` and their first two time derivatives (9,)."""

    pos: jax.Array
    vel: jax.Array
    acc: jax.Array


def step_time(k, dt):
    """``t = k * dt`` for an integer step index ``k``."""
    return jnp.asarray(k) * dt


def joint_task(k, dt) -> Reference:
    """The joint task of Sec. 3.4.2: vehicle at rest at zero pose, joints as (3.85).

    ``q1d = sin(-pi t/10)``, ``q2d = sin(pi t/10) + pi/6``, ``q3d = sin(pi t/10) - pi/6``.
    """
    t = step_time(k, dt)
    w = JOINT_TASK_FREQUENCY
    sign = jnp.asarray(JOINT_TASK_SIGN, t.dtype)
    offset = jnp.asarray(JOINT_TASK_OFFSET, t.dtype)
    arg = sign * w * t
    zeros = jnp.zeros(6, t.dtype)
    pos = jnp.concatenate([zeros, jnp.sin(arg) + offset])
    vel = jnp.concatenate([zeros, sign * w * jnp.cos(arg)])
    acc = jnp.concatenate([zeros, -(w**2) * jnp.sin(arg)])
    return Reference(pos, vel, acc)


def joint_task_initial_zeta(dtype=None):
    """Start of the joint task (SPEC section 6): vehicle at zero pose, joints at ``q_d(0)``."""
    return joint_task(0, jnp.asarray(1.0, dtype)).pos


@dataclasses.dataclass(frozen=True)
class HoldAndSway:
    """The joint task (3.85) for any model: ``reference(k, dt)`` (hashable, a static argument).

    The floating base holds ``start[:6]`` (zero velocity and acceleration); joint ``j`` sways
    ``q_jd = start_j + amplitude sin(s_j w t)`` with the joint task's ``w = pi/10`` rad/s,
    amplitude 1 (rad, or m for a prismatic joint) and signs ``s = (-1, +1, +1, ...)`` (the first
    joint as q1 of (3.85), every further joint as q2, q3), with the exact derivatives
    ``s_j w A cos(s_j w t)`` and ``-w^2 A sin(s_j w t)``. On the seed, started at
    ``joint_task_initial_zeta()``, it is ``joint_task``.
    """

    n_base: int  # 6 (floating base) or 0 (fixed)
    start: tuple  # (n_dof,) zeta_d(0): base pose (m, rad) and joint positions (rad or m)
    amplitude: float = 1.0
    frequency: float = JOINT_TASK_FREQUENCY  # rad/s

    def __call__(self, k, dt) -> Reference:
        t = step_time(k, dt)
        n_joints = len(self.start) - self.n_base
        sign = jnp.asarray([JOINT_TASK_SIGN[min(j, 1)] for j in range(n_joints)], t.dtype)
        start = jnp.asarray(self.start, t.dtype)
        w, amp = self.frequency, self.amplitude
        arg = sign * w * t
        hold = jnp.zeros(self.n_base, t.dtype)
        pos = jnp.concatenate([start[:self.n_base], start[self.n_base:] + amp * jnp.sin(arg)])
        vel = jnp.concatenate([hold, sign * w * amp * jnp.cos(arg)])
        acc = jnp.concatenate([hold, -(w**2) * amp * jnp.sin(arg)])
        return Reference(pos, vel, acc)


def hold_and_sway(model, start=None, amplitude: float = 1.0) -> HoldAndSway:
    """``HoldAndSway`` for ``model`` (a ``Model`` or the seed's ``UVMSParams``): ``start`` the
    concrete ``zeta_d(0)`` (n_dof,), default zeros (base at the zero pose, joints at zero).
    ``ValueError`` names a wrong size or a non-finite or non-positive amplitude."""
    n = n_dof(model)
    start = np.zeros(n) if start is None else np.asarray(start, dtype=np.float64)
    if start.shape != (n,):
        raise ValueError(f"start: expected shape ({n},) (the model's n_dof), got {start.shape}")
    if not np.all(np.isfinite(start)):
        raise ValueError("start: must be finite")
    if not (math.isfinite(amplitude) and amplitude > 0):
        raise ValueError(f"amplitude: must be finite and > 0 (rad or m), got {amplitude}")
    return HoldAndSway(n_base(model), tuple(float(v) for v in start), float(amplitude))


def quintic(t, duration, start, end) -> Reference:
    """Rest-to-rest quintic from ``start`` to ``end`` over ``duration`` seconds, held outside.

    ``p(t) = start + (end - start) s(tau)``, ``s = 10 tau^3 - 15 tau^4 + 6 tau^5``,
    ``tau = clip(t / duration, 0, 1)``; velocity and acceleration vanish at both ends, so the
    clipped curve is C2.
    """
    start, end = jnp.asarray(start), jnp.asarray(end)
    tau = jnp.clip(t / duration, 0.0, 1.0)
    inside = (t >= 0.0) & (t <= duration)
    s = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
    ds = 30.0 * tau**2 * (1.0 - tau) ** 2 / duration
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / duration**2
    delta = end - start
    return Reference(
        start + delta * s,
        delta * jnp.where(inside, ds, 0.0),
        delta * jnp.where(inside, dds, 0.0),
    )


def quintic_segments(k, dt, waypoints, segment_duration) -> Reference:
    """Piecewise quintic through ``waypoints`` (n, d), one segment of ``segment_duration`` each.

    Holds the last waypoint after the final segment (the triangle and bench tasks).
    """
    waypoints = jnp.asarray(waypoints)
    t = step_time(k, dt)
    n_segments = waypoints.shape[0] - 1
    index = jnp.clip(jnp.floor(t / segment_duration).astype(jnp.int32), 0, n_segments - 1)
    return quintic(t - index * segment_duration, segment_duration, waypoints[index],
                   waypoints[index + 1])


# --- Chapter 4: end-effector references (inertial frame, m) ---------------------------------
# The printed 0.7464 m is the start configuration's reach 0.4 + 0.4 cos 30 deg = 0.746410 m
# rounded to 0.1 mm (SPEC section 2); the exact value is used so both tasks start on the
# reference.
EE_REACH_Y = 0.4 + 0.4 * math.cos(math.pi / 6.0)
TRIANGLE_TASK_WAYPOINTS = (
    (0.0, EE_REACH_Y, -0.9),
    (0.0, EE_REACH_Y, -1.0),
    (0.0, EE_REACH_Y - 0.1, -1.0),
    (0.0, EE_REACH_Y, -0.9),
)  # Sec. 4.2.4: the triangle, back to the start
TRIANGLE_TASK_SEGMENT = 10.0  # s per side (Sec. 4.2.4)
TRIANGLE_TASK_INITIAL_Q = (0.0, math.pi / 2.0, -math.pi / 6.0)  # rad, [0, 90, -30] deg
FORCE_TASK_INITIAL_Q = (0.0, 2.0 * math.pi / 3.0, -math.pi / 6.0)  # rad, (4.40)
FORCE_TASK_START = (0.0, EE_REACH_Y, -0.5)  # end-effector at (4.40)
FORCE_TASK_PLANE_Z = -0.8  # m (Sec. 4.3.3)
FORCE_TASK_APPROACH = 10.0  # s, "moves towards the plane in 10 sec" (Sec. 4.3.3)
FORCE_TASK_FORCE = 200.0  # N, the desired normal force (Sec. 4.3.3)
# The approach aims 1 mm behind the plane, so that contact is reached (and detected) while the
# reference still moves (near 9.3 s at 4 mm/s) instead of being approached asymptotically.
FORCE_TASK_APPROACH_DEPTH = 1e-3  # m


def triangle_task(k, dt) -> Reference:
    """End-effector reference of the triangle task (Sec. 4.2.4): a rest-to-rest quintic per
    10 s side through ``TRIANGLE_TASK_WAYPOINTS`` (3,), holding the start after 30 s."""
    waypoints = jnp.asarray(TRIANGLE_TASK_WAYPOINTS, step_time(k, dt).dtype)  # dt's precision
    return quintic_segments(k, dt, waypoints, TRIANGLE_TASK_SEGMENT)


def force_task_approach(k, dt) -> Reference:
    """End-effector reference of the force task (Sec. 4.3.3): a quintic in 10 s from the start
    (4.40) straight up (NED: -z) to ``FORCE_TASK_APPROACH_DEPTH`` behind the plane z = -0.8 m,
    held afterwards. After contact the force controller uses only its tangential part."""
    t = step_time(k, dt)
    start = jnp.asarray(FORCE_TASK_START, t.dtype)
    end = start.at[2].set(FORCE_TASK_PLANE_Z - FORCE_TASK_APPROACH_DEPTH)
    return quintic(t, FORCE_TASK_APPROACH, start, end)


@dataclasses.dataclass(frozen=True)
class EndEffectorPath:
    """An end-effector reference (3,) for any model: ``reference(k, dt)`` (hashable, a static
    argument), the rest-to-rest quintics of ``quintic_segments`` through ``waypoints`` (inertial,
    m), ``segment`` seconds each, holding the last one (the triangle task's shape)."""

    waypoints: tuple  # ((x, y, z), ...) m, inertial frame, at least two
    segment: float  # s per segment

    def __call__(self, k, dt) -> Reference:
        waypoints = jnp.asarray(self.waypoints, step_time(k, dt).dtype)
        return quintic_segments(k, dt, waypoints, self.segment)


def end_effector_path(model, zeta0, offsets, segment: float) -> EndEffectorPath:
    """``EndEffectorPath`` from the end-effector of ``model`` (a ``Model`` or the seed's
    ``UVMSParams``) at the concrete start ``zeta0`` (n_dof,) through ``start + offsets[i]``
    (each (3,), m, inertial), ``segment`` seconds per leg: it starts on the end-effector.
    ``ValueError`` names a wrong size, a non-finite offset or a non-positive segment."""
    n = n_dof(model)
    zeta0 = np.asarray(zeta0, dtype=np.float64)
    if zeta0.shape != (n,) or not np.all(np.isfinite(zeta0)):
        raise ValueError(f"zeta0: expected {n} finite numbers (the model's n_dof), got shape "
                         f"{zeta0.shape}")
    offsets = np.asarray(offsets, dtype=np.float64)
    if offsets.ndim != 2 or offsets.shape[1] != 3 or offsets.shape[0] < 1 \
            or not np.all(np.isfinite(offsets)):
        raise ValueError(f"offsets: expected (k >= 1, 3) finite numbers (m), got shape "
                         f"{offsets.shape}")
    if not (math.isfinite(segment) and segment > 0):
        raise ValueError(f"segment: must be finite and > 0 (s), got {segment}")
    start = np.asarray(end_effector_position(model, jnp.asarray(zeta0)), dtype=np.float64)
    points = [start] + [start + o for o in offsets]
    return EndEffectorPath(tuple(tuple(float(v) for v in p) for p in points), float(segment))


def task_initial_zeta(q, dtype=None):
    """Vehicle at the zero pose, joints at ``q`` (rad): the start of the Chapter 4 tasks."""
    return jnp.concatenate([jnp.zeros(6, dtype), jnp.asarray(q, dtype)])
