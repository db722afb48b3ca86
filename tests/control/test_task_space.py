"""Task-space controller (4.6)-(4.27): Lambda, the null-space projector, the three mappings
against the nominal model's forward dynamics, the RBF law's P, and a short closed loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.control import closed_loop
from jaxuvms.control.lyapunov import solve_lyapunov
from jaxuvms.control.references import (
    TRIANGLE_TASK_INITIAL_Q,
    Reference,
    task_initial_zeta,
    triangle_task,
)
from jaxuvms.control.task_space import (
    TS,
    default_params,
    end_effector_output,
    lyapunov_feedback,
    init,
    map_to_joint_space,
    null_space_projector_transpose,
    posture_acceleration,
    task_space_terms,
    update,
)
from jaxuvms.dynamics import (
    State,
    end_effector_jacobian,
    end_effector_jacobian_dot_xi,
    end_effector_position,
    forward_dynamics,
    mass_matrix,
    restoring,
    seed_uvms,
)
from tests.conftest import random_state


@pytest.fixture(scope="module")
def params():
    return seed_uvms()


def test_lambda_is_spd_and_the_inverse_of_j_minv_jt(params, rng):
    for _ in range(4):
        zeta, xi = random_state(rng)
        terms = task_space_terms(params, jnp.asarray(zeta), jnp.asarray(xi))
        m = np.asarray(mass_matrix(params, jnp.asarray(zeta)))
        j = np.asarray(end_effector_jacobian(params, jnp.asarray(zeta)))
        expected = np.linalg.inv(j @ np.linalg.inv(m) @ j.T)  # independent: dense inverses
        lam = np.asarray(terms.lam)
        np.testing.assert_allclose(lam, expected, rtol=1e-9)
        np.testing.assert_array_equal(lam, lam.T)
        assert np.linalg.eigvalsh(lam).min() > 0.0


def test_null_space_torques_never_accelerate_the_end_effector(params, rng):
    """``J M^-1 N^T v = 0`` for any v (4.11), and N^T is a projector."""
    zeta, xi = random_state(rng)
    terms = task_space_terms(params, jnp.asarray(zeta), jnp.asarray(xi))
    n_t = np.asarray(null_space_projector_transpose(terms.jac, terms.lam, terms.minv_jt))
    m_inv = np.linalg.inv(np.asarray(terms.mass))
    for v in rng.normal(size=(5, 9)) * 100.0:
        assert np.abs(np.asarray(terms.jac) @ m_inv @ n_t @ v).max() < 1e-10 * np.abs(v).max()
    np.testing.assert_allclose(n_t @ n_t, n_t, atol=1e-10)


@pytest.mark.parametrize("posture", [False, True], ids=["text", "posture"])
@pytest.mark.parametrize("mapping", ["adopted", "printed", "plain"])
def test_every_mapping_gives_the_commanded_task_acceleration(params, rng, mapping, posture):
    """On the nominal model, ``x_dd = J xi_dot + J_dot xi`` equals the bracket of (4.17) for all
    three mappings (they differ in the null space only): (4.6) -> (4.8) with Delta = 0; with a
    posture term ``K_0 e_xi`` too (it acts in the null space only)."""
    zeta, xi = (jnp.asarray(a) for a in random_state(rng))
    accel = jnp.asarray(rng.normal(size=3))
    terms = task_space_terms(params, zeta, xi)
    k0_e = jnp.asarray(rng.normal(size=9)) * 50.0 if posture else None
    tau = map_to_joint_space(mapping, 20.0, terms, accel, k0_e)
    if posture and mapping != "plain":  # the term is there: -N^T M K_0 e_xi
        n_t = null_space_projector_transpose(terms.jac, terms.lam, terms.minv_jt)
        np.testing.assert_allclose(tau - map_to_joint_space(mapping, 20.0, terms, accel),
                                   -n_t @ (terms.mass @ k0_e), rtol=1e-9, atol=1e-9)
        assert np.abs(n_t @ (terms.mass @ k0_e)).max() > 1.0
    xi_dot = forward_dynamics(params, zeta, xi, tau)
    x_dd = end_effector_jacobian(params, zeta) @ xi_dot + end_effector_jacobian_dot_xi(
        params, zeta, xi)
    np.testing.assert_allclose(x_dd, accel, atol=1e-9)


def test_adopted_and_printed_differ_by_the_null_space_part_of_h(params, rng):
    """``tau_0 = H - k_xi M xi`` vs (4.12)'s ``-k_xi M xi``: the difference is ``N^T H``, which at
    rest is the null-space part of the restoring force (SPEC section 5)."""
    zeta = task_initial_zeta(TRIANGLE_TASK_INITIAL_Q)
    xi = jnp.zeros(9)
    terms = task_space_terms(params, zeta, xi)
    n_t = null_space_projector_transpose(terms.jac, terms.lam, terms.minv_jt)
    accel = jnp.zeros(3)
    diff = map_to_joint_space("adopted", 20.0, terms, accel) - map_to_joint_space(
        "printed", 20.0, terms, accel)
    np.testing.assert_allclose(diff, n_t @ restoring(params, zeta), atol=1e-9)
    # SPEC's independent numbers at the start of the triangle task: N^T G ~ [0, -110, -239,
    # -96, 0, 0, 0, -19, -4]
    np.testing.assert_allclose(diff, [0, -110, -239, -96, 0, 0, 0, -19, -4], atol=1.0)


def test_zero_posture_stiffness_is_the_texts_law_to_the_bit(params, rng):
    """``default_params`` (the dissertation's, ``K_0 = 0``) give the same ``tau`` bit for bit as
    the mapping without a posture term, in both mappings that have ``tau_0``."""
    zeta, xi = (jnp.asarray(a) for a in random_state(rng))
    terms = task_space_terms(params, zeta, xi)
    p = default_params()
    state = init(p).replace(posture=zeta - 0.1, posture_set=jnp.asarray(1.0))
    k0_e, _ = posture_acceleration(p, state, params, zeta)
    np.testing.assert_array_equal(k0_e, np.zeros(9))
    accel = jnp.asarray([0.3, -0.2, 0.1])
    for mapping in ("adopted", "printed"):
        np.testing.assert_array_equal(map_to_joint_space(mapping, 20.0, terms, accel, k0_e),
                                      map_to_joint_space(mapping, 20.0, terms, accel))


def test_posture_is_the_first_sample_and_its_error_is_in_velocity_coordinates(params):
    """The posture held is ``zeta`` at the first sample; ``e_xi = J_I^b (zeta - zeta_0)``: a
    surge offset at zero attitude is itself, one at 90 deg yaw is a sway in the body frame;
    a yaw difference of a whole turn is no error; a ``k_0`` of another size is refused naming
    it."""
    p = default_params().replace(k_0=jnp.full(9, 100.0))
    zeta0 = jnp.asarray(task_initial_zeta(TRIANGLE_TASK_INITIAL_Q))
    state = init(p)
    assert float(state.posture_set) == 0.0 and state.posture.shape == (9,)
    k0_e, posture = posture_acceleration(p, state, params, zeta0)
    np.testing.assert_array_equal(posture, zeta0)
    np.testing.assert_array_equal(k0_e, np.zeros(9))
    state, _ = update(p, state, params, zeta0, jnp.zeros(9), triangle_task(0, 1e-3), 1e-3)
    np.testing.assert_array_equal(state.posture, zeta0)
    assert float(state.posture_set) == 1.0
    moved = zeta0.at[0].add(0.02).at[8].add(-0.01)  # 2 cm surge, joint 3 by -0.01 rad
    k0_e, _ = posture_acceleration(p, state, params, moved)
    np.testing.assert_allclose(k0_e, 100.0 * (moved - zeta0), atol=1e-14)
    turned = state.replace(posture=zeta0.at[5].set(np.pi / 2))
    k0_e, _ = posture_acceleration(p, turned, params, moved.at[5].set(np.pi / 2))
    np.testing.assert_allclose(k0_e[:3], [0.0, -2.0, 0.0], atol=1e-12)  # R^T [0.02, 0, 0]
    whole_turn = zeta0.at[5].add(2 * np.pi)
    k0_e, _ = posture_acceleration(p, state, params, whole_turn)
    np.testing.assert_allclose(k0_e, np.zeros(9), atol=1e-12)
    with pytest.raises(ValueError, match=r"k_0: must have one entry per coordinate .*\(9\), "
                                         r"got shape \(4,\)"):
        posture_acceleration(default_params().replace(k_0=jnp.ones(4)), init(p), params, zeta0)


@pytest.mark.slow  # two closed loops of the seed's TS: ~2 min of compile on a loaded 2-core CPU
def test_posture_stiffness_holds_the_vehicle_against_an_unmodelled_buoyancy(params):
    """The triangle task on a plant whose vehicle displaces 2 % more water than the nominal
    model knows (an unmodelled constant upward force, ~0.02 rho V g): with the text's
    ``tau_0`` (damping only) the vehicle still moves at the end and has drifted; with
    ``K_0 = (k_xi^2/4) I`` it is held: its displacement is 10x smaller and it is at rest. The
    end-effector tracks in both."""
    plant = params.replace(volume=params.volume.at[0].multiply(1.02))
    state0 = State(task_initial_zeta(TRIANGLE_TASK_INITIAL_Q), jnp.zeros(9))
    runs = {}
    for name, k0 in (("text", 0.0), ("posture", 100.0)):
        p = default_params().replace(k_0=jnp.full(9, k0))
        runs[name] = res = closed_loop(TS, p, params, plant, state0, 6000, 1e-3, triangle_task,
                                       decimation=100, output=end_effector_output)
        assert not bool(res.diverged)
        assert np.abs(np.asarray(res.zeta_d - res.y))[-10:].max() < 5e-3  # tracking, 5 mm
    drift = {k: np.linalg.norm(np.asarray(r.final.zeta[:3] - state0.zeta[:3]))
             for k, r in runs.items()}
    speed = {k: np.linalg.norm(np.asarray(r.final.xi[:3])) for k, r in runs.items()}
    assert drift["posture"] < 0.1 * drift["text"], drift
    assert speed["posture"] < 0.1 * speed["text"], speed


def test_lyapunov_feedback_matches_the_full_p_of_4_23(rng):
    """``F^T P s`` from the 3x3 blocks = from P of the full 9x9 A (4.21), (4.23)."""
    p = default_params()
    z, i3 = np.zeros((3, 3)), np.eye(3)
    a = np.block([[z, i3, z], [z, z, i3], [-np.diag(p.k_i), -np.diag(p.k_p), -np.diag(p.k_v)]])
    big_p = np.asarray(solve_lyapunov(jnp.asarray(a), p.q * jnp.eye(9)))
    f = np.vstack([z, z, i3])
    s = rng.normal(size=9)
    np.testing.assert_allclose(lyapunov_feedback(p, *np.split(s, 3)), f.T @ big_p @ s,
                               rtol=1e-10)


def test_adopted_law_tracks_the_triangle_on_the_matched_plant(params):
    """1.5 s of the triangle task: end-effector within 0.1 mm after 0.5 s, vehicle nearly still,
    in-loop metrics sized by the output and consistent with the samples."""
    state0 = State(task_initial_zeta(TRIANGLE_TASK_INITIAL_Q), jnp.zeros(9))
    res = closed_loop(TS, TS.default_params(), params, params, state0, 1500, 1e-3,
                      triangle_task, decimation=1, output=end_effector_output)
    assert not bool(res.diverged)
    assert res.metrics.ise.shape == (3,) and res.y.shape == (1500, 3)
    np.testing.assert_allclose(res.y[-1], end_effector_position(params, res.zeta[-1]),
                               atol=1e-15)
    e = np.asarray(res.zeta_d - res.y)
    assert np.abs(e[np.asarray(res.t) >= 0.5]).max() < 1e-4
    np.testing.assert_allclose(res.metrics.ise, np.sum(e**2, axis=0) * 1e-3, rtol=1e-9)
    assert np.abs(np.asarray(res.zeta[:, :6])).max() < 0.01


def test_reference_is_the_quintic_triangle():
    dt = 1e-3
    ref = [triangle_task(k, dt) for k in (0, 10000, 20000, 30000, 35000)]
    np.testing.assert_allclose(ref[1].pos - ref[0].pos, [0, 0, -0.1], atol=1e-12)
    np.testing.assert_allclose(ref[2].pos - ref[1].pos, [0, -0.1, 0], atol=1e-12)
    np.testing.assert_allclose(ref[3].pos, ref[0].pos, atol=1e-12)
    for r in ref:
        np.testing.assert_allclose(r.vel, 0.0, atol=1e-12)
    mid = triangle_task(5000, dt)
    assert isinstance(mid, Reference)
    # mid-side of a quintic: speed 15/8 * 0.1 m / 10 s
    np.testing.assert_allclose(mid.vel, [0, 0, -15 / 8 * 0.01], atol=1e-12)
    grad = jax.grad(lambda t: triangle_task(t, 1.0).pos[2])(2.5)
    np.testing.assert_allclose(grad, triangle_task(2500, dt).vel[2], rtol=1e-9)


def test_float32_task_space_and_force_laws_stay_float32():
    from jaxuvms.control.force import FC
    from jaxuvms.dynamics.contact import end_effector_contact_force, plane_contact

    f32 = jnp.float32
    params = seed_uvms(f32)
    zeta = task_initial_zeta(TRIANGLE_TASK_INITIAL_Q, f32)
    xi = jnp.full(9, 0.01, f32)
    ref = triangle_task(1234, jnp.asarray(1e-3, f32))
    f = end_effector_contact_force(plane_contact(height=-0.89, dtype=f32), params, zeta)  # 1 cm in
    assert f.dtype == f32 and float(f[2]) > 0.0
    for controller, extra in ((TS, {}), (FC, {"f_contact": f})):
        p = controller.default_params(f32)
        state, tau = controller.update(p, controller.init(p), params, zeta, xi, ref,
                                       jnp.asarray(1e-3, f32), **extra)
        assert tau.dtype == f32 and bool(jnp.all(jnp.isfinite(tau)))
        assert all(leaf.dtype == f32 for leaf in jax.tree_util.tree_leaves(state))
