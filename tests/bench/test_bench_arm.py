"""The bench arm (5.1) and the AX-12A servo model."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.dynamics import bench_arm as ba
from jaxuvms.hardware import control_table as ct

DT = 0.05  # one shared step length, so the jitted step compiles once per parameter structure


@pytest.fixture(scope="module")
def params():
    return ba.seed_bench()


@jax.jit
def _step(params, state, servo_input):
    return ba.bench_step(params, state, servo_input, DT)


_gravity = jax.jit(ba.gravity_torque)
_measure = jax.jit(ba.measure)
_load = jax.jit(ba.present_load)


def _hold(params, state, servo_input, seconds):
    for _ in range(int(round(seconds / DT))):
        state = _step(params, state, servo_input)
    return state


def _servo(goal, torque_limit=1.0, moving_speed=0.0):
    """Canonical float64 (4,) arrays, so the jitted step never retraces on weak types."""
    f = lambda x: jnp.asarray(np.broadcast_to(np.asarray(x, np.float64), (4,)))  # noqa: E731
    return ba.ServoInput(f(goal), f(torque_limit), f(moving_speed))


def test_units_match_the_control_table():
    assert ba.RAD_PER_COUNT == pytest.approx(ct.RAD_PER_COUNT, rel=1e-12)
    assert ba.ZERO_COUNTS == ct.ZERO_COUNTS
    assert ba.RAD_S_PER_SPEED_UNIT == pytest.approx(ct.RAD_S_PER_SPEED_UNIT, rel=1e-12)
    assert np.degrees(ba.RAD_PER_COUNT) == pytest.approx(0.2933, abs=1e-4)
    for counts in (0, 100, 512, 700, 1023):
        assert float(ba.counts_to_rad(counts)) == pytest.approx(ct.position_to_rad(counts))
        assert float(ba.rad_to_counts(ba.counts_to_rad(counts))) == pytest.approx(counts)


def test_position_quantisation_rounds_clips_and_passes_gradients():
    half = 0.5 * ba.RAD_PER_COUNT
    x = jnp.array([0.0, 0.4 * half, 1.2 * half, -1.2 * half, 10.0, -10.0])
    got = np.asarray(ba.rad_to_counts(ba.quantise_position(x)))
    np.testing.assert_allclose(got, [512, 512, 513, 511, 1023, 0], atol=1e-9)
    # Straight-through: the gradient of the rounding is one inside the range.
    assert float(jax.grad(lambda a: ba.quantise_position(a))(0.3)) == pytest.approx(1.0)


def test_speed_and_load_are_register_values(params):
    state = ba.BenchState(jnp.zeros(4), jnp.array([0.0, 0.3, -5.0, 20.0]))
    speed = np.asarray(_measure(params, state).velocity) / ba.RAD_S_PER_SPEED_UNIT
    np.testing.assert_allclose(speed, [0, round(0.3 / ba.RAD_S_PER_SPEED_UNIT),
                                       round(-5.0 / ba.RAD_S_PER_SPEED_UNIT), 1023], atol=1e-9)
    load = np.asarray(_load(params, state, _servo(jnp.full(4, 0.5), 0.3)))
    assert np.all(np.abs(load) <= round(0.3 * 1023) / 1023 + 1e-12)
    np.testing.assert_allclose(load * 1023, np.round(load * 1023), atol=1e-9)


@jax.jit
def _model_and_oracles(params, q, dq):
    """The model's M, C dq, G beside autodiff of the Lagrangian and the bodies' kinetic energy."""
    dm = jax.jacfwd(lambda x: ba.mass_matrix(params, x))(q)
    c_ref = (dm @ dq) @ dq - 0.5 * jnp.einsum("j,jkl,k->l", dq, dm, dq)
    g_ref = jax.grad(lambda x: ba.potential_energy(params, x))(q)
    jv, jw = ba.jacobians(params, q)
    v, w = jv @ dq, jw @ dq
    rots = ba.link_frames(params, q)[0]
    inertia = jnp.einsum("iab,ib,icb->iac", rots, params.link_inertia, rots)
    kinetic = 0.5 * (jnp.sum(params.link_mass * jnp.sum(v**2, -1))
                     + jnp.einsum("ia,iab,ib->", w, inertia, w))
    return (ba.mass_matrix(params, q), ba.coriolis_torque(params, q, dq),
            _gravity(params, q), c_ref, g_ref, kinetic)


def test_dynamics_match_the_lagrangian(params, rng):
    q = jnp.asarray(rng.uniform(-1.5, 1.5, 4))
    dq = jnp.asarray(rng.normal(size=4))
    m, c, g, c_ref, g_ref, kinetic = _model_and_oracles(params, q, dq)
    assert np.all(np.linalg.eigvalsh(np.asarray(m)) > 0)
    np.testing.assert_allclose(c, c_ref, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(g, g_ref, rtol=1e-10, atol=1e-14)
    assert float(kinetic) == pytest.approx(float(0.5 * dq @ m @ dq), rel=1e-12)


def test_gravity_sign_per_joint(params):
    g = float(params.gravity)
    m, length, com = (np.asarray(x) for x in (params.link_mass, params.link_length,
                                              params.link_com))
    for q1 in (0.0, 1.0, -2.0):
        # Joint 1 is about the vertical: never loaded by gravity.
        q = jnp.array([q1, 0.4, -0.2, 0.7])
        assert abs(float(_gravity(params, q)[0])) < 1e-15
    # Upright: no load on the pitch joints.
    np.testing.assert_allclose(_gravity(params, jnp.zeros(4)), 0.0, atol=1e-15)
    # Arm horizontal along +x by q2 = +90 deg: gravity pulls q2 positive, G2 = -g sum m_i x_i.
    g2 = -g * (m[1] * com[1] + m[2] * (length[1] + com[2])
               + m[3] * (length[1] + length[2] + com[3]))
    tau = np.asarray(_gravity(params, jnp.array([0.0, np.pi / 2, 0.0, 0.0])))
    assert tau[1] == pytest.approx(g2, rel=1e-12)
    assert tau[3] == pytest.approx(-g * m[3] * com[3], rel=1e-12)
    # Negative tilt of each pitch joint alone: gravity pulls it further negative (G > 0).
    for j in (1, 2, 3):
        q = jnp.zeros(4).at[j].set(-0.3)
        assert float(_gravity(params, q)[j]) > 0.0


def test_compliance_law_holds_goal_against_gravity(params):
    """Without friction or punch the servo settles where the compliance ramp balances gravity:
    ``|e| = margin + slope |G| / stall`` counts."""
    plant = ba.updated(params, static_friction=np.zeros(4), punch=np.zeros(4))
    goal = ba.counts_to_rad(jnp.array([570.0, 688.0, 590.0, 571.0]))  # register values
    state = _hold(plant, ba.initial_state(goal), _servo(goal), 1.5)
    assert np.max(np.abs(np.asarray(state.dq))) < 1e-6
    error = np.asarray((goal - state.q) / ba.RAD_PER_COUNT)
    g = np.asarray(_gravity(plant, state.q))
    predicted = np.asarray(plant.compliance_margin + plant.compliance_slope * np.abs(g) / 1.5)
    # Joint 1 carries no load: it stays where it started, within the margin.
    assert abs(error[0]) <= float(plant.compliance_margin[0])
    np.testing.assert_allclose(np.abs(error[1:]), predicted[1:], rtol=1e-6)
    # Gravity pulls each loaded joint the way its sign says: the error opposes G.
    assert np.all(np.sign(error[1:]) == np.sign(g[1:]))
    # With the default punch (32/1023 of 1.5 N m = 0.047 N m) the wrist's load (< 0.018 N m)
    # is held inside the compliance margin: the punch pushes it back at the margin's edge.
    with_punch = ba.updated(plant, punch=params.punch)
    assert abs(float(_gravity(with_punch, goal)[3])) < 1.5 * 32 / 1023
    state = ba.initial_state(goal)
    worst = 0.0
    for _ in range(30):
        state = _step(with_punch, state, _servo(goal))
        worst = max(worst, abs(float((goal[3] - state.q[3]) / ba.RAD_PER_COUNT)))
    assert worst <= float(plant.compliance_margin[3]) + 0.05


def test_servo_saturates_at_the_torque_limit(params):
    params = ba.updated(params, static_friction=np.zeros(4))
    goal = jnp.array([0.0, 1.2, 0.3, 0.2])
    start = ba.initial_state(goal)
    gravity = np.abs(np.asarray(_gravity(params, goal)))
    weak = 0.5 * gravity[1] / 1.5  # half the torque joint 2 needs
    servo = _servo(goal, torque_limit=weak)
    load = np.asarray(_load(params, start, servo))
    assert np.all(np.abs(load) <= round(weak * 1023) / 1023 + 1e-12)
    state = _hold(params, start, servo, 1.0)
    # Joint 2 cannot hold: it sags far beyond the compliance band and its drive is at the limit.
    assert float(state.q[1] - goal[1]) > 0.2
    load = np.asarray(_load(params, state, servo))
    assert load[1] == pytest.approx(-round(weak * 1023) / 1023)
    # Full torque holds the same pose within the compliance band.
    held = _hold(params, start, _servo(goal), 1.0)
    band = float(params.compliance_margin[1] + params.compliance_slope[1]) * ba.RAD_PER_COUNT
    assert abs(float(held.q[1] - goal[1])) < band


def test_speed_limit_respected(params):
    limit = 0.5  # rad/s
    start = ba.initial_state(jnp.zeros(4))
    goal = jnp.array([1.5, 0.0, 0.0, 0.0])
    limited, free, state = [], [], start
    for _ in range(20):
        state = _step(params, state, _servo(goal, moving_speed=limit))
        limited.append(abs(float(state.dq[0])))
    state = start
    for _ in range(20):
        state = _step(params, state, _servo(goal))
        free.append(abs(float(state.dq[0])))
    register = round(limit / ba.RAD_S_PER_SPEED_UNIT) * ba.RAD_S_PER_SPEED_UNIT
    assert max(limited) <= register + 1e-9
    assert max(limited) > 0.9 * register
    assert max(free) > 2.0 * limit


def test_an_unpowered_arm_only_loses_energy(params):
    """Servo drive off (torque limit 0) and no gravity: back EMF and friction only dissipate,
    and the Coulomb friction stops the arm in finite time: exactly at rest within 50 ms (the
    friction step itself: tests/bench/test_coulomb_step.py)."""
    plant = ba.updated(params, viscous_friction=np.full(4, 0.01), gravity=0.0)
    state = ba.BenchState(jnp.array([0.2, 0.5, -0.4, 0.3]), jnp.array([1.0, -2.0, 3.0, -4.0]))
    off = _servo(jnp.zeros(4), torque_limit=0.0)
    step = jax.jit(lambda s: ba.bench_step(plant, s, off, 1e-3))
    energy = jax.jit(ba.energy)
    energies = [float(energy(plant, state))]
    for _ in range(50):
        state = step(state)
        energies.append(float(energy(plant, state)))
    assert np.all(np.diff(energies) <= 0.0) and energies[1] < energies[0]
    assert np.all(np.asarray(state.dq) == 0.0) and energies[-1] == 0.0


@pytest.mark.parametrize("field, value", [
    ("compliance_slope", (0.0, 32.0, 32.0, 32.0)),
    ("punch", (32.0, 2000.0, 32.0, 32.0)),
    ("link_mass", (0.06, -0.06, 0.06, 0.03)),
    ("static_friction", (np.nan, 0.1, 0.1, 0.1)),
    ("friction_velocity", (0.0, 0.01, 0.01, 0.01)),
])
def test_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ba.bench_params(**{field: value})


def test_updated_casts_and_validates(params):
    changed = ba.updated(params, punch=[0, 10, 20, 30])
    assert changed.punch.dtype == params.punch.dtype and not changed.punch.weak_type
    with pytest.raises(ValueError, match="compliance_margin"):
        ba.updated(params, compliance_margin=[1, 1, 300, 1])
    with pytest.raises(ValueError, match="unknown"):
        ba.updated(params, slope=[1, 1, 1, 1])


def test_validation_checks_com_within_link():
    with pytest.raises(ValueError, match="link_com"):
        ba.bench_params(link_com=(0.08, 0.08, 0.2, 0.06))


def test_vmap_over_servo_parameters_equals_a_loop(params):
    slopes = jnp.array([16.0, 32.0, 64.0])
    friction = jnp.array([0.05, 0.117, 0.2])
    batch = params.replace(
        compliance_slope=jnp.broadcast_to(slopes[:, None], (3, 4)),
        static_friction=jnp.broadcast_to(friction[:, None], (3, 4)),
        **{k: jnp.broadcast_to(getattr(params, k), (3,) + getattr(params, k).shape)
           for k in ba.FIELD_SHAPES if k not in ("compliance_slope", "static_friction")})
    ba.validate(batch)
    state = ba.initial_state(jnp.array([0.5, 0.3, -0.5, 0.1]))
    servo = _servo(jnp.array([0.6, 0.1, -0.3, 0.0]))
    batched = jax.jit(jax.vmap(_step, in_axes=(0, None, None)))(batch, state, servo)
    for i in range(3):
        single = _step(jax.tree_util.tree_map(lambda x: x[i], batch), state, servo)
        np.testing.assert_allclose(batched.q[i], single.q, rtol=1e-12, atol=1e-15)
        # dq: to 1e-12 of its largest entry (the batched and the single program round
        # differently, 1e-16).
        np.testing.assert_allclose(batched.dq[i], single.dq, rtol=0,
                                   atol=1e-12 * float(np.abs(single.dq).max()))
    # The perturbation matters: a steeper slope lags more.
    assert not np.allclose(batched.q[0], batched.q[2])


def test_substeps_are_at_most_one_millisecond(params):
    state = ba.initial_state(jnp.array([0.0, 0.2, 0.0, 0.0]))
    servo = _servo(jnp.array([0.3, 0.2, 0.0, 0.0]))
    coarse = _step(params, state, servo)  # static dt: a scan of 50 substeps of 1 ms
    # A traced dt takes the fori_loop path: the same 50 substeps, and 50 calls of 1 ms each
    # (one substep per call) reproduce them.
    traced = jax.jit(lambda s, dt: ba.bench_step(params, s, servo, dt))
    np.testing.assert_allclose(traced(state, DT).q, coarse.q, rtol=1e-12, atol=1e-15)
    fine = state
    for _ in range(50):
        fine = traced(fine, 1e-3)
    np.testing.assert_allclose(fine.q, coarse.q, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(fine.dq, coarse.dq, rtol=1e-10, atol=1e-13)


def test_tip_position_of_the_assumed_geometry(params):
    length = np.asarray(params.link_length)
    tip = jax.jit(ba.tip_position)
    np.testing.assert_allclose(tip(params, jnp.zeros(4)), [0, 0, length.sum()], atol=1e-15)
    # q2 = +90 deg lays links 2-4 along +x; q1 = +90 deg turns that to +y.
    reach = length[1:].sum()
    np.testing.assert_allclose(tip(params, jnp.array([0.0, np.pi / 2, 0.0, 0.0])),
                               [reach, 0, length[0]], atol=1e-15)
    np.testing.assert_allclose(tip(params, jnp.array([np.pi / 2, np.pi / 2, 0.0, 0.0])),
                               [0, reach, length[0]], atol=1e-15)
    # The pitch joints are parallel: q3 = -q2 points link 3 up again.
    np.testing.assert_allclose(tip(params, jnp.array([0.0, np.pi / 2, -np.pi / 2, 0.0])),
                               [length[1], 0, length[0] + length[2] + length[3]], atol=1e-15)


@jax.jit
def _inverse_dynamics_and_reference(params, q, dq, ddq):
    m, coriolis, gravity = ba.dynamics_terms(params, q, dq)
    mass_columns = jax.jacfwd(lambda a: ba.inverse_dynamics(params, q, dq, a))(ddq)
    return ba.inverse_dynamics(params, q, dq, ddq), m @ ddq + coriolis + gravity, mass_columns, m


def test_inverse_dynamics_equals_mass_matrix_and_bias(params, rng):
    """``inverse_dynamics`` (the chain's RNEA with the acceleration) against M ddq + C dq + G of
    ``dynamics_terms`` (CRBA and the bias at zero acceleration), on the seed arm and on one with
    offsets and other masses/inertias."""
    other = ba.updated(params, zero_offset=[0.3, -0.2, 0.4, 0.1],
                       link_mass=[0.07, 0.05, 0.04, 0.02],
                       link_inertia=rng.uniform(1e-6, 3e-5, (4, 3)))
    for arm in (params, other):
        for _ in range(20):
            q = jnp.asarray(rng.uniform(-3.0, 3.0, 4))
            dq, ddq = jnp.asarray(rng.normal(0.0, 3.0, 4)), jnp.asarray(rng.normal(0.0, 30.0, 4))
            tau, tau_ref, mass, mass_ref = _inverse_dynamics_and_reference(arm, q, dq, ddq)
            np.testing.assert_allclose(tau, tau_ref, rtol=0, atol=1e-12 * np.max(np.abs(tau_ref)))
            np.testing.assert_allclose(mass, mass_ref, rtol=0,
                                       atol=1e-12 * np.max(np.abs(mass_ref)))
