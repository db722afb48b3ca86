"""The compliant plane (4.36)-(4.37): one-sided, k * depth along n, validated, differentiable."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.control.references import FORCE_TASK_INITIAL_Q, task_initial_zeta
from jaxuvms.dynamics import State, end_effector_position, seed_uvms, step
from jaxuvms.dynamics.contact import (
    contact_force,
    end_effector_contact_force,
    penetration,
    plane_contact,
)


def test_force_task_plane_is_one_sided_with_k_times_depth_along_n():
    plane = plane_contact()  # z = -0.8, n = +z, k = 1e4
    # off the plane (free side, z > -0.8 in NED) and exactly on it: no force
    for z in (-0.5, -0.79, -0.8):
        np.testing.assert_array_equal(contact_force(plane, jnp.array([0.3, -1.0, z])), 0.0)
    # 2 cm inside: 200 N along +n, pushing the end-effector back out; nothing tangential
    f = contact_force(plane, jnp.array([0.3, -1.0, -0.82]))
    np.testing.assert_allclose(f, [0.0, 0.0, 200.0], rtol=1e-12, atol=1e-12)
    assert float(penetration(plane, jnp.array([5.0, 7.0, -0.83]))) == pytest.approx(0.03)


def test_tilted_plane_force_is_normal_and_ignores_tangential_offsets(rng):
    normal = np.array([1.0, -2.0, 2.0]) / 3.0
    plane = plane_contact(normal=normal * 7.0, point=(0.1, 0.2, 0.3), stiffness=5e3)
    np.testing.assert_allclose(plane.normal, normal, atol=1e-15)
    tangent = np.cross(normal, [0.0, 0.0, 1.0])
    for depth in (-0.05, 0.0, 0.004, 0.05):
        x = np.array([0.1, 0.2, 0.3]) - depth * normal + rng.normal() * tangent
        f = np.asarray(contact_force(plane, jnp.asarray(x)))
        np.testing.assert_allclose(f, 5e3 * max(depth, 0.0) * normal, atol=1e-9)
        assert np.dot(f, normal) >= 0.0  # never pulls


@pytest.mark.parametrize("kwargs, field", [
    ({"normal": (0.0, 0.0, 0.0)}, "^normal:"),
    ({"normal": (0.0, float("nan"), 1.0)}, "^normal:"),
    ({"stiffness": 0.0}, "^stiffness:"),
    ({"stiffness": -1e4}, "^stiffness:"),
    ({"height": float("inf")}, "^height:"),
    ({"point": (0.0, float("nan"), 0.0)}, "^point:"),
])
def test_plane_contact_names_the_bad_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        plane_contact(**kwargs)


def test_end_effector_contact_force_gradient_matches_central_differences():
    params = seed_uvms()
    zeta = task_initial_zeta(FORCE_TASK_INITIAL_Q)  # end-effector at z = -0.5
    plane = plane_contact(height=-0.49)  # 1 cm inside (the plane lies above, at z = -0.49)
    f = lambda z: end_effector_contact_force(plane, params, z)  # noqa: E731
    np.testing.assert_allclose(f(zeta), [0.0, 0.0, 100.0], rtol=1e-9)
    jac = np.asarray(jax.jacfwd(f)(zeta))
    h = 1e-6
    fd = np.stack([(f(zeta.at[i].add(h)) - f(zeta.at[i].add(-h))) / (2 * h) for i in range(9)], 1)
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-4)
    # = -k n n^T J_e: heave pushes the end-effector out of the plane, 1e4 N per metre
    assert jac[2, 2] == pytest.approx(-1e4)
    assert np.all(jac[:2] == 0.0)
    # off the plane the force and its gradient vanish
    free = plane_contact(height=-0.51)
    np.testing.assert_array_equal(jax.jacfwd(lambda z: end_effector_contact_force(
        free, params, z))(zeta), 0.0)


def test_gradient_through_a_contact_rollout_matches_central_differences():
    """Forward-mode derivative of the plant pressed on the plane for 30 steps (force held over
    each step, as in ``closed_loop``), w.r.t. the stiffness and the plane height."""
    params = seed_uvms()
    zeta0 = task_initial_zeta(FORCE_TASK_INITIAL_Q)
    tau = jnp.zeros(9)

    base = plane_contact()

    def plane(stiffness, height):
        return base.replace(stiffness=stiffness, point=base.normal * height)

    @jax.jit
    def final_height(stiffness, height):
        def one(state, _):
            f = end_effector_contact_force(plane(stiffness, height), params, state.zeta)
            return step(params, state, tau, 1e-3, f_ee=f), None

        state, _ = jax.lax.scan(one, State(zeta0, jnp.zeros(9)), None, length=30)
        return end_effector_position(params, state.zeta)[2]

    args = (jnp.asarray(1e4), jnp.asarray(-0.49))
    grads = jax.jacfwd(final_height, argnums=(0, 1))(*args)
    for i, h in enumerate((10.0, 1e-5)):
        up = list(args)
        dn = list(args)
        up[i] = up[i] + h
        dn[i] = dn[i] - h
        fd = (final_height(*up) - final_height(*dn)) / (2 * h)
        assert np.isfinite(float(grads[i]))
        np.testing.assert_allclose(float(grads[i]), float(fd), rtol=1e-5)
    assert float(grads[0]) > 0.0  # a stiffer plane pushes the end-effector further down (+z)
