"""Hybrid force law (SPEC section 5): signs, the switch, compensation, and a short contact loop."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.control import closed_loop
from jaxuvms.control.force import FC, ForceState, default_params, init, update
from jaxuvms.control.references import (
    FORCE_TASK_INITIAL_Q,
    Reference,
    force_task_approach,
    task_initial_zeta,
)
from jaxuvms.control.task_space import TS, end_effector_output
from jaxuvms.dynamics import (
    State,
    end_effector_jacobian,
    end_effector_position,
    forward_dynamics,
    seed_uvms,
)
from jaxuvms.dynamics.contact import end_effector_contact_force, plane_contact


@pytest.fixture(scope="module")
def setup():
    params = seed_uvms()
    zeta = task_initial_zeta(FORCE_TASK_INITIAL_Q)
    x = end_effector_position(params, zeta)
    still = Reference(x, jnp.zeros(3), jnp.zeros(3))  # no motion error
    return params, zeta, still


def _ee_acceleration(params, zeta, tau, f_contact):
    """x_dd at rest of the nominal (= plant) model under tau and the contact force."""
    xi_dot = forward_dynamics(params, zeta, jnp.zeros(9), tau, f_ee=f_contact)
    return end_effector_jacobian(params, zeta) @ xi_dot


@pytest.mark.parametrize("f_measured", [50.0, 100.0, 199.0, 201.0, 350.0])
def test_force_error_accelerates_into_the_plane_when_pressing_too_little(setup, f_measured):
    """In contact at rest, x_dd = -n K_fp (f_d - f): towards -n (into the plane, NED -z) when
    f < f_d, out of it when f > f_d. The measured force itself is compensated (-J^T f).
    (W0 = 0 here: the RBF's initial push of 1e-3 m/s^2 is not part of the force law.)"""
    params, zeta, still = setup
    p = default_params()
    p = p.replace(motion=p.motion.replace(w0=jnp.asarray(0.0)))
    state = init(p).replace(in_contact=jnp.asarray(1.0))
    f = jnp.array([0.0, 0.0, f_measured])
    _, tau = update(p, state, params, zeta, jnp.zeros(9), still, 1e-3, f_contact=f)
    x_dd = _ee_acceleration(params, zeta, tau, f)
    np.testing.assert_allclose(x_dd, [0.0, 0.0, -0.01 * (200.0 - f_measured)], atol=1e-9)
    assert np.sign(x_dd[2]) == np.sign(f_measured - 200.0)


def test_before_contact_the_law_is_the_task_space_law(setup):
    params, zeta, still = setup
    p = default_params()
    ref = force_task_approach(4000, 1e-3)
    xi = jnp.asarray(np.linspace(-0.1, 0.1, 9))
    s_fc, tau_fc = update(p, init(p), params, zeta, xi, ref, 1e-3, f_contact=jnp.zeros(3))
    s_ts, tau_ts = TS.update(p.motion, TS.init(p.motion), params, zeta, xi, ref, 1e-3)
    np.testing.assert_allclose(tau_fc, tau_ts, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(s_fc.motion.weights, s_ts.weights, rtol=1e-12)
    assert float(s_fc.in_contact) == 0.0 and float(s_fc.int_f) == 0.0


def test_contact_is_latched_and_the_normal_integral_frozen(setup):
    params, zeta, still = setup
    p = default_params()
    ref = Reference(still.pos + jnp.array([0.0, 0.01, -0.02]), jnp.zeros(3), jnp.zeros(3))
    s1, _ = update(p, init(p), params, zeta, jnp.zeros(9), ref, 1e-3,
                   f_contact=jnp.array([0.0, 0.0, 5.0]))
    assert float(s1.in_contact) == 1.0
    np.testing.assert_allclose(s1.motion.int_e, [0.0, 1e-5, 0.0], atol=1e-15)  # tangent only
    np.testing.assert_allclose(s1.int_f, 195.0 * 1e-3)
    s2, _ = update(p, s1, params, zeta, jnp.zeros(9), ref, 1e-3, f_contact=jnp.zeros(3))
    assert float(s2.in_contact) == 1.0  # contact lost for a sample: still force control


def test_force_law_needs_the_measurement(setup):
    params, zeta, still = setup
    p = default_params()
    with pytest.raises(ValueError, match="^f_contact:"):
        update(p, init(p), params, zeta, jnp.zeros(9), still, 1e-3)


def test_contact_force_reaches_the_controller_and_the_samples(setup):
    """Start 1 cm inside a plane just above the end-effector: the rollout measures k * depth,
    the controller latches contact, and 0.3 s later the force has moved towards 200 N."""
    params, zeta, _ = setup
    plane = plane_contact(height=-0.49)
    res = closed_loop(FC, FC.default_params(), params, params, State(zeta, jnp.zeros(9)), 300,
                      1e-3, force_task_approach, decimation=10, output=end_effector_output,
                      contact=end_effector_contact_force, contact_params=plane)
    assert not bool(res.diverged)
    assert isinstance(res.final_controller, ForceState)
    assert float(res.final_controller.in_contact) == 1.0
    depth = -0.49 - np.asarray(res.y[:, 2])
    np.testing.assert_allclose(res.f_contact[:, 2], 1e4 * np.maximum(depth, 0.0), atol=1e-9)
    np.testing.assert_allclose(res.f_contact[0], [0.0, 0.0, 100.0], atol=1e-9)
    assert 100.0 < float(res.f_contact[-1, 2]) < 260.0
    np.testing.assert_allclose(res.f_contact[:, :2], 0.0)


def test_a_controller_without_the_measurement_feels_contact_as_a_disturbance(setup):
    """TS takes no ``f_contact``: the rollout does not pass it, but the plant still feels the
    plane. Held 1 cm inside it (100 N along +z), the end-effector is pushed out by about
    0.5 * 100 N / Lambda_zz * t^2, which TS (holding within micrometres without contact) does
    not prevent within 20 ms."""
    params, zeta, still = setup
    plane = plane_contact(height=-0.49)
    res = closed_loop(TS, TS.default_params(), params, params, State(zeta, jnp.zeros(9)), 20,
                      1e-3, force_task_approach, decimation=1, output=end_effector_output,
                      contact=end_effector_contact_force, contact_params=plane)
    np.testing.assert_allclose(res.f_contact[0], [0.0, 0.0, 100.0], atol=1e-9)
    push = float(res.y[-1, 2] - res.y[0, 2])
    assert push > 1e-4
