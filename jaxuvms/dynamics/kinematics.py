"""Kinematics of the UVMS (Section 2.1, SPEC sections 1-2).

``zeta = [x y z phi theta psi q1 q2 q3]`` (2.1); ``xi = [u v w p q r dq1 dq2 dq3]``
(body-frame vehicle velocity and joint rates), ``xi = J_I^b(zeta) zeta_dot`` (2.11).

Arm geometry (reconstructed, SPEC section 2): frame 0 sits at ``r_b0`` in the vehicle frame
with axes ``R_0^B``; joint 1 rotates about z0 and link 1 lies along z1; joints 2 and 3 rotate
about the local y axes, q2 measured from z0 towards x0, link 3 at ``q2 + q3`` from z0.
Frame 2 is frame 1 turned by ``Ry(q2 - pi/2)`` so that links 2 and 3 lie along their local x.
Every body frame has its origin at the body's centre of mass (links: mid-length).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.dynamics import checks
from jaxuvms.dynamics.params import UVMSParams
from jaxuvms.dynamics.spatial import rot_x, rot_y, rot_z, skew

# |cos(theta)| below this is treated as the Euler-angle singularity (theta = +-90 deg): the
# Euler-rate matrix divides by |cos theta| clamped to it (body_rate_to_euler_rate).
GIMBAL_LOCK_COS = 1e-6
# Largest turn of phi or psi (rad) that one integrator step may take: a state closer to
# theta = +-90 deg than that for its rates and step is flagged (gimbal_lock with xi and dt).
EULER_STEP_MAX = 0.1

_BODY_JOINT_MASK = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1]], dtype=np.float64)


def rotation_inertial_to_body(eta2):
    """R_I^B (2.3): maps inertial-frame vectors to the vehicle frame, ``(Rz Ry Rx)^T``."""
    return jnp.swapaxes(body_to_inertial_rotation(eta2), -1, -2)


def body_to_inertial_rotation(eta2):
    """``Rz(psi) Ry(theta) Rx(phi)``: vehicle-frame vectors to the inertial frame."""
    phi, theta, psi = eta2[..., 0], eta2[..., 1], eta2[..., 2]
    return rot_z(psi) @ rot_y(theta) @ rot_x(phi)


def euler_rate_to_body_rate(eta2):
    """J_ab of (2.4)-(2.5), corrected (SPEC section 1): body rates = J_ab @ Euler-angle rates.

    The text prints psi in the lower block; the correct angle is phi (roll):
    ``[[1, 0, -s_theta], [0, c_phi, c_theta s_phi], [0, -s_phi, c_theta c_phi]]``.
    """
    phi, theta = eta2[..., 0], eta2[..., 1]
    sf, cf, st, ct = jnp.sin(phi), jnp.cos(phi), jnp.sin(theta), jnp.cos(theta)
    o, z = jnp.ones_like(sf), jnp.zeros_like(sf)
    return jnp.stack(
        [
            jnp.stack([o, z, -st], -1),
            jnp.stack([z, cf, ct * sf], -1),
            jnp.stack([z, -sf, ct * cf], -1),
        ],
        -2,
    )


def body_rate_to_euler_rate(eta2):
    """``J_ab^-1``: Euler-angle rates from body rates (Fossen's T(Theta)).

    Singular at theta = +-90 deg. There the division uses ``|cos theta| = GIMBAL_LOCK_COS`` so
    no Inf/NaN appears; check ``gimbal_lock(zeta)`` (rollouts flag and freeze such members).
    """
    phi, theta = eta2[..., 0], eta2[..., 1]
    sf, cf, st, ct = jnp.sin(phi), jnp.cos(phi), jnp.sin(theta), jnp.cos(theta)
    ct = jnp.where(jnp.abs(ct) < GIMBAL_LOCK_COS, jnp.copysign(GIMBAL_LOCK_COS, ct), ct)
    o, z = jnp.ones_like(sf), jnp.zeros_like(sf)
    tt = st / ct
    return jnp.stack(
        [
            jnp.stack([o, sf * tt, cf * tt], -1),
            jnp.stack([z, cf, -sf], -1),
            jnp.stack([z, sf / ct, cf / ct], -1),
        ],
        -2,
    )


def gimbal_lock(zeta, xi=None, dt=None, cos_margin: float = GIMBAL_LOCK_COS,
                max_step: float = EULER_STEP_MAX):
    """True where the Euler angles are singular, or too close to it for a step of ``dt``.

    Always where ``|cos theta| <= cos_margin`` (there the Euler-rate matrix's division is
    clamped, so the rates are wrong). Given ``xi`` and ``dt``, also where one step would turn
    phi or psi by more than ``max_step`` rad. ``J_ab^-1`` has ``1 / cos theta``:
    ``psi_dot = w / cos theta`` and ``phi_dot = p + sin theta psi_dot`` with
    ``w = q sin phi + r cos phi``, so the band is

        |cos theta| * max_step <= dt |w|        (e.g. |cos theta| <= 1e-3 at 1 ms, w = 0.1 rad/s)

    in which the Euler angles outrun the step while the body itself turns by only ``dt |w|``.
    On the rigid seed model without gravity, p = r = 0.1 rad/s (the body turning 1.4e-4 rad
    per 1 ms step), one RK4 step just outside the band (at 0.9 of ``max_step``) agrees with a
    1000x finer integration to 1e-8 rad, while a start at theta = 90 deg itself (the clamp)
    makes phi and psi jump by 50 rad in one step; tests/dynamics/test_gimbal_band.py checks
    both and the flags.
    """
    cos_theta = jnp.abs(jnp.cos(zeta[..., 4]))
    singular = cos_theta <= cos_margin
    if xi is None or dt is None:
        return singular
    phi = zeta[..., 3]
    w = xi[..., 4] * jnp.sin(phi) + xi[..., 5] * jnp.cos(phi)
    return singular | (cos_theta * max_step <= jnp.abs(dt) * jnp.abs(w))


def velocity_transform(zeta):
    """J_I^b (2.12): ``xi = J_I^b(zeta) zeta_dot``, blockdiag(R_I^B, J_ab, I3)."""
    dtype = zeta.dtype
    out = jnp.zeros(zeta.shape[:-1] + (9, 9), dtype)
    out = out.at[..., :3, :3].set(rotation_inertial_to_body(zeta[..., 3:6]))
    out = out.at[..., 3:6, 3:6].set(euler_rate_to_body_rate(zeta[..., 3:6]))
    return out.at[..., 6:, 6:].set(jnp.eye(3, dtype=dtype))


def coordinate_rates(zeta, xi):
    """``zeta_dot = (J_I^b)^-1 xi`` without forming the inverse."""
    eta1_dot = body_to_inertial_rotation(zeta[3:6]) @ xi[:3]
    eta2_dot = body_rate_to_euler_rate(zeta[3:6]) @ xi[3:6]
    return jnp.concatenate([eta1_dot, eta2_dot, xi[6:]])


def arm_chain(params: UVMSParams, q):
    """Poses of every body and joint in the vehicle frame, for joint angles ``q`` (3,).

    Returns a dict with
      ``rotation`` (4, 3, 3): body frame -> vehicle frame (vehicle: identity),
      ``com`` (4, 3): centres of mass in the vehicle frame (vehicle: origin),
      ``joint_axis`` (3, 3) and ``joint_origin`` (3, 3) in the vehicle frame,
      ``tip`` (3,): the end-effector (far end of link 3) in the vehicle frame.
    """
    dtype = params.link_length.dtype
    l1, l2, l3 = params.link_length[0], params.link_length[1], params.link_length[2]
    zero = jnp.zeros((), dtype)
    r_b0 = params.base_position
    r_0 = params.base_rotation
    r_1 = r_0 @ rot_z(q[0])
    r_2 = r_1 @ rot_y(q[1] - jnp.pi / 2)
    r_3 = r_2 @ rot_y(q[2])
    o_1 = r_b0
    o_2 = o_1 + r_1 @ jnp.stack([zero, zero, l1])
    o_3 = o_2 + r_2 @ jnp.stack([l2, zero, zero])
    com = jnp.stack(
        [
            jnp.zeros(3, dtype),
            o_1 + r_1 @ jnp.stack([zero, zero, 0.5 * l1]),
            o_2 + r_2 @ jnp.stack([0.5 * l2, zero, zero]),
            o_3 + r_3 @ jnp.stack([0.5 * l3, zero, zero]),
        ]
    )
    return {
        "rotation": jnp.stack([jnp.eye(3, dtype=dtype), r_1, r_2, r_3]),
        "com": com,
        "joint_axis": jnp.stack([r_0[:, 2], r_1[:, 1], r_2[:, 1]]),
        "joint_origin": jnp.stack([o_1, o_2, o_3]),
        "tip": o_3 + r_3 @ jnp.stack([l3, zero, zero]),
    }


def _point_jacobian(point, chain, mask):
    """6x9 geometric Jacobian (vehicle frame) of a point attached after the joints in ``mask``.

    Linear rows: ``v + w x point + sum_j a_j x (point - o_j) dq_j``; angular rows:
    ``w + sum_j a_j dq_j``.
    """
    dtype = point.dtype
    axes = chain["joint_axis"]
    lin_joint = jnp.cross(axes, point[None, :] - chain["joint_origin"]) * mask[:, None]
    ang_joint = axes * mask[:, None]
    eye = jnp.eye(3, dtype=dtype)
    top = jnp.concatenate([eye, -skew(point), lin_joint.T], axis=1)
    bottom = jnp.concatenate([jnp.zeros((3, 3), dtype), eye, ang_joint.T], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def body_jacobians(params: UVMSParams, q):
    """J_i (4, 6, 9): maps xi to each body's twist ``[v; w]`` at its centre, in its own frame.

    These are the (2.7)-(2.8) Jacobians ``[J_Lc,i; J_A,i]`` stacked; they depend on q only.
    """
    checks.params("params", params)
    checks.vector("q", q, 3, checks.Q)
    chain = arm_chain(params, q)
    mask = jnp.asarray(_BODY_JOINT_MASK, q.dtype)
    jac_vehicle_frame = jax.vmap(_point_jacobian, in_axes=(0, None, 0))(
        chain["com"], chain, mask
    )
    rot_t = jnp.swapaxes(chain["rotation"], -1, -2)
    lin = jnp.einsum("bij,bjk->bik", rot_t, jac_vehicle_frame[:, :3])
    ang = jnp.einsum("bij,bjk->bik", rot_t, jac_vehicle_frame[:, 3:])
    return jnp.concatenate([lin, ang], axis=1)


def body_rotations(params: UVMSParams, zeta):
    """(4, 3, 3) rotation of each body frame to the inertial frame."""
    chain = arm_chain(params, zeta[6:9])
    return body_to_inertial_rotation(zeta[3:6]) @ chain["rotation"]


def end_effector_position(params: UVMSParams, zeta):
    """Inertial position (3,) of the end-effector (tip of link 3)."""
    checks.model(params, zeta)
    chain = arm_chain(params, zeta[6:9])
    return zeta[:3] + body_to_inertial_rotation(zeta[3:6]) @ chain["tip"]


def end_effector_jacobian(params: UVMSParams, zeta):
    """(3, 9) Jacobian mapping xi to the end-effector's inertial velocity."""
    checks.model(params, zeta)
    chain = arm_chain(params, zeta[6:9])
    jac = _point_jacobian(chain["tip"], chain, jnp.ones(3, zeta.dtype))
    return body_to_inertial_rotation(zeta[3:6]) @ jac[:3]


def end_effector_jacobian_dot_xi(params: UVMSParams, zeta, xi):
    """``J_dot(zeta, zeta_dot) xi`` (3,): the end-effector acceleration at ``xi_dot = 0``."""
    checks.model(params, zeta, xi)
    zeta_dot = coordinate_rates(zeta, xi)
    _, jdot = jax.jvp(lambda z: end_effector_jacobian(params, z), (zeta,), (zeta_dot,))
    return jdot @ xi
