"""Issue 17 item 1: a state at or near the Euler-angle singularity is flagged, never stepped.

The band (``kinematics.gimbal_lock`` with ``xi`` and ``dt``): a step would turn phi or psi by
more than ``EULER_STEP_MAX`` rad, i.e. ``|cos theta| * EULER_STEP_MAX <= dt |q sin phi + r cos
phi|``. Checked on the start and after every step, in ``rollout`` and in ``closed_loop``.
"""

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.control import Controller, closed_loop
from jaxuvms.dynamics import State, gimbal_lock, rollout, seed_uvms
from jaxuvms.dynamics.kinematics import EULER_STEP_MAX, body_to_inertial_rotation

DT = 1e-3
N = 40  # one horizon for every rollout here: one compilation
W = 0.1  # rad/s, the singular body rate w = q sin(phi) + r cos(phi) at phi = 0


def _state(theta, p=0.1, q=0.0, r=W):
    zeta = jnp.zeros(9).at[4].set(theta)
    return State(zeta, jnp.zeros(9).at[3].set(p).at[4].set(q).at[5].set(r))


def _theta_at_step_angle(angle):
    """theta below 90 deg at which one step of DT turns psi by ``angle`` rad."""
    return np.pi / 2 - np.arcsin(DT * W / angle)


# A controller that applies no input: the closed loop then compiles only the plant.
ZERO = Controller("zero", default_params=lambda: {}, init=lambda params: jnp.zeros(()),
                  update=lambda params, cstate, nominal, zeta, xi, ref, dt: (cstate,
                                                                              jnp.zeros(9)))


def _closed(state0):
    p = seed_uvms()
    return closed_loop(ZERO, {}, p, p, state0, N)


def test_the_band_is_where_one_step_turns_phi_or_psi_by_more_than_the_limit():
    inside = _state(_theta_at_step_angle(1.1 * EULER_STEP_MAX))
    outside = _state(_theta_at_step_angle(0.9 * EULER_STEP_MAX))
    assert bool(gimbal_lock(inside.zeta, inside.xi, DT))
    assert not bool(gimbal_lock(outside.zeta, outside.xi, DT))
    # no rates: only theta = 90 deg itself; a smaller step narrows the band
    assert not bool(gimbal_lock(inside.zeta, jnp.zeros(9), DT))
    assert bool(gimbal_lock(_state(np.pi / 2).zeta, jnp.zeros(9), DT))
    assert not bool(gimbal_lock(inside.zeta, inside.xi, DT / 2))


def test_a_start_at_90_degrees_is_flagged_at_step_0_and_kept():
    """The issue's case: phi = psi = 50.23 rad after one step and diverged=False before."""
    p = seed_uvms()
    start = _state(np.pi / 2)
    res = rollout(p, start, jnp.zeros(9), N)
    assert bool(res.diverged)
    np.testing.assert_array_equal(res.zeta, np.broadcast_to(start.zeta, (N, 9)))
    np.testing.assert_array_equal(res.final.xi, start.xi)
    loop = _closed(start)
    assert bool(loop.diverged) and int(loop.diverged_step) == 0
    np.testing.assert_array_equal(loop.final.zeta, start.zeta)
    np.testing.assert_array_equal(loop.metrics.ise, np.zeros(9))


def test_a_start_just_inside_the_band_is_flagged_and_just_outside_it_is_accurate():
    p = seed_uvms()
    inside = rollout(p, _state(_theta_at_step_angle(1.1 * EULER_STEP_MAX)), jnp.zeros(9), N)
    assert bool(inside.diverged)
    start = _state(_theta_at_step_angle(0.9 * EULER_STEP_MAX))
    coarse = rollout(p, start, jnp.zeros(9), N)  # sample 0: after one 1 ms step
    fine = rollout(p, start, jnp.zeros(9), N, dt=DT / N)  # final: after 1 ms in 40 steps
    assert not bool(fine.diverged)
    assert float(jnp.abs(coarse.zeta[0, 3] - start.zeta[3])) > 0.05  # psi turned ~0.09 rad
    r_coarse = body_to_inertial_rotation(coarse.zeta[0, 3:6])
    r_fine = body_to_inertial_rotation(fine.final.zeta[3:6])
    assert float(jnp.max(jnp.abs(r_coarse - r_fine))) < 1e-8


def test_a_trajectory_pitching_through_90_degrees_is_stopped_before_phi_and_psi_jump():
    """Pitching up at 1 rad/s from 0.6 deg below 90 deg with a small roll/yaw rate: the band
    (|cos theta| <= 1e-3 here) is 2 steps wide, so a step lands in it."""
    p = seed_uvms()
    start = _state(np.pi / 2 - 0.01, p=0.0, q=1.0, r=W)
    res = rollout(p, start, jnp.zeros(9), N)
    assert bool(res.diverged)
    euler = np.asarray(res.zeta[:, 3:6])
    assert np.all(np.abs(euler[:, [0, 2]]) < 0.5), euler  # no jump of phi or psi
    assert np.all(np.cos(euler[:, 1]) * EULER_STEP_MAX > DT * W * 0.9)  # all kept outside
    loop = _closed(start)
    assert bool(loop.diverged) and 0 < int(loop.diverged_step) < 15
    assert np.all(np.abs(np.asarray(loop.zeta[:, [3, 5]])) < 0.5)


def test_a_flagged_member_leaves_the_others_of_a_vmapped_batch_unchanged():
    p = seed_uvms()
    level = _state(0.2)
    batch = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), _state(np.pi / 2), level)
    res = jax.vmap(lambda s: rollout(p, s, jnp.zeros(9), N))(batch)
    np.testing.assert_array_equal(res.diverged, [True, False])
    alone = rollout(p, level, jnp.zeros(9), N)
    np.testing.assert_allclose(res.zeta[1], alone.zeta, rtol=0, atol=1e-13)
