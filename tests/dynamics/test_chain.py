"""The generic dynamics (``jaxuvms.dynamics.chain``): the seed model against today's reference
``jaxuvms.dynamics`` term by term, the vehicle alone against Fossen's equations written here in
NumPy, physics oracles on random models and the seed, and grad/vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxuvms.dynamics as dyn
from jaxuvms.dynamics import chain, model_io
from jaxuvms.dynamics.model import (
    SEED_STRUCTURE,
    Model,
    Structure,
    model_params,
    seed_model,
    seed_model_params,
)
from tests.dynamics.test_chain_models import random_model, random_state

REL = 1e-12


@jax.jit
def _reference(p, zeta, xi, tau):
    """Today's ``jaxuvms.dynamics`` on the seed parameters ``p``, one compilation: M,
    xi_dot, ID(xi_dot), G, ``C xi + H_c``, D."""
    acc = dyn.forward_dynamics(p, zeta, xi, tau)
    return (dyn.mass_matrix(p, zeta), acc, dyn.inverse_dynamics(p, zeta, xi, acc),
            dyn.restoring(p, zeta),
            dyn.coriolis_matrix(p, zeta, xi) @ xi + dyn.current_forces(p, zeta, xi),
            dyn.damping(p, zeta, xi))


@jax.jit
def _quantities(model, zeta, xi, tau):
    """M, h, xi_dot and ID(xi_dot) in one compilation per structure."""
    acc = chain.forward_dynamics(model, zeta, xi, tau)
    return (chain.mass_matrix(model, zeta), chain.bias_forces(model, zeta, xi), acc,
            chain.inverse_dynamics(model, zeta, xi, acc))


def _close(ours, ref, rel=REL):
    ref = np.asarray(ref)
    np.testing.assert_allclose(ours, ref, atol=rel * max(1.0, np.abs(ref).max()), rtol=0)


# ---------------------------------------------------------------------------------------------
# the seed model equals today's reference implementation
# ---------------------------------------------------------------------------------------------


def test_seed_model_is_seed_uvms():
    a, b = seed_model().params, seed_model_params(dyn.seed_uvms())
    for name in a.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert seed_model().structure.n_dof == 9


def _seed_in_current():
    return dyn.updated(dyn.seed_uvms(), current=[0.2, -0.1, 0.05],
                       buoyancy_offset=[[0, 0, -0.02], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]],
                       base_position=[0.05, -0.02, -0.4])


def test_seed_model_equals_fast_path_in_water_with_current(rng):
    """M and h against the Jacobian reference (``dynamics.mass_matrix_and_bias``, eager),
    xi_dot against its solve; the term-by-term comparison (C xi + H_c, D, G, today's forward
    dynamics) is the slow test below."""
    p = _seed_in_current()
    model = Model(SEED_STRUCTURE, seed_model_params(p))
    for _ in range(2):
        zeta, xi = rng.uniform(-1, 1, 9), rng.normal(size=9)
        tau = rng.normal(size=9) * 20
        mass, bias, acc, tau_back = _quantities(model, zeta, xi, tau)
        ref_mass, ref_bias = (np.asarray(a) for a in dyn.mass_matrix_and_bias(p, zeta, xi))
        _close(mass, ref_mass)
        _close(bias, ref_bias)
        _close(acc, np.linalg.solve(ref_mass, tau - ref_bias), 1e-11)
        _close(tau_back, tau)


def test_coordinate_rates_equal_the_kinematics_array_form_and_its_gimbal_clamp(rng):
    """``chain.coordinate_rates`` (scalar form, what the step integrates) equals
    ``kinematics.coordinate_rates`` (2.11), also at and beside theta = +-90 deg, where both clamp
    ``cos theta``; a fixed base's rates are its joint rates."""
    from jaxuvms.dynamics.kinematics import coordinate_rates

    model = seed_model()
    thetas = [0.3, np.pi / 2, -np.pi / 2, np.pi / 2 - 1e-8]
    for theta in thetas:
        zeta, xi = rng.uniform(-1, 1, 9), rng.normal(size=9)
        zeta[4] = theta
        ours, ref = chain.coordinate_rates(model, zeta, xi), coordinate_rates(zeta, xi)
        assert np.all(np.isfinite(ours))
        _close(ours, ref)
    fixed = model_io.load("ax12-bench")
    xi = rng.normal(size=fixed.structure.n_dof)
    np.testing.assert_array_equal(chain.coordinate_rates(fixed, np.zeros_like(xi), xi), xi)


@pytest.mark.slow
def test_seed_model_equals_reference_in_water_with_current(rng):
    p = _seed_in_current()
    still = dyn.updated(p, current=[0.0, 0.0, 0.0])
    dry = dyn.updated(p, linear_damping=np.zeros(6), quadratic_damping=np.zeros(6),
                      drag_coefficient=np.zeros(3))
    model = lambda q: Model(SEED_STRUCTURE, seed_model_params(q))
    for _ in range(4):
        zeta, xi = rng.uniform(-1, 1, 9), rng.normal(size=9)
        tau = rng.normal(size=9) * 20
        mass, bias, acc, tau_back = _quantities(model(p), zeta, xi, tau)
        ref_mass, ref_acc, _, _, _, ref_damping = _reference(p, zeta, xi, tau)
        _close(mass, ref_mass)
        _close(acc, ref_acc)
        _close(tau_back, tau)
        # term by term: G at rest in still water, C xi + H_c without damping, D the difference
        _close(_quantities(model(still), zeta, np.zeros(9), tau)[1],
               _reference(still, zeta, xi, tau)[3])
        h_dry = _quantities(model(dry), zeta, xi, tau)[1]
        _, _, _, ref_g, ref_c, _ = _reference(dry, zeta, xi, tau)
        _close(h_dry - ref_g, ref_c)
        _close(bias - h_dry, ref_damping)
        # inverse dynamics at an arbitrary acceleration
        a = rng.normal(size=9)
        _close(chain.inverse_dynamics(model(p), zeta, xi, a), dyn.inverse_dynamics(p, zeta, xi, a))


# ---------------------------------------------------------------------------------------------
# n = 0: Fossen's equations, written independently
# ---------------------------------------------------------------------------------------------


def _s(a):
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def _m2c(m, nu):
    """Fossen's m2c: C(nu) of a 6x6 inertia (Fossen 2011, (3.46) and (6.43))."""
    m = 0.5 * (m + m.T)
    a = m[:3, :3] @ nu[:3] + m[:3, 3:] @ nu[3:]
    b = m[3:, :3] @ nu[:3] + m[3:, 3:] @ nu[3:]
    return np.block([[np.zeros((3, 3)), -_s(a)], [-_s(a), -_s(b)]])


def _rzyx(phi, theta, psi):
    cf, sf, ct, st, cp, sp = (np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta),
                              np.cos(psi), np.sin(psi))
    return np.array([[cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
                     [sp * ct, cp * cf + sf * st * sp, -cp * sf + st * sp * cf],
                     [-st, ct * sf, ct * cf]])


def _gvect(w, b, theta, phi, r_g, r_b):
    """Fossen's g(eta) (2011, (4.6)) for weight W and buoyancy B."""
    st, ct, sf, cf = np.sin(theta), np.cos(theta), np.sin(phi), np.cos(phi)
    return np.array([
        (w - b) * st,
        -(w - b) * ct * sf,
        -(w - b) * ct * cf,
        -(r_g[1] * w - r_b[1] * b) * ct * cf + (r_g[2] * w - r_b[2] * b) * ct * sf,
        (r_g[2] * w - r_b[2] * b) * st + (r_g[0] * w - r_b[0] * b) * ct * cf,
        -(r_g[0] * w - r_b[0] * b) * ct * sf - (r_g[1] * w - r_b[1] * b) * st,
    ])


VEHICLE = Structure("vehicle", "floating", ("hull",), (), (), ("coefficients",), (None,))


def test_vehicle_alone_is_fossen_term_by_term(rng):
    m, rho, grav = 180.0, 1025.0, 9.81
    r_g, r_b = np.array([0.02, -0.01, 0.05]), np.array([0.01, 0.02, -0.03])
    i_c = np.array([[12.0, 0.4, -0.3], [0.4, 9.0, 0.2], [-0.3, 0.2, 14.0]])
    a = rng.normal(size=(6, 6))
    m_a = a @ a.T * 5.0
    d1, d2 = rng.uniform(5, 30, 6), rng.uniform(10, 100, 6)
    volume, v_c = 0.18, np.array([0.3, -0.2, 0.1])
    full = {"mass": [m], "com": [r_g], "inertia": [i_c], "volume": [volume], "cob": [r_b],
                "added_mass": [m_a], "linear_damping": [d1], "quadratic_damping": [d2], "rho": rho,
                "gravity": grav, "current": v_c}

    def model(**changes):
        return Model(VEHICLE, model_params(VEHICLE, np.float64, **{**full, **changes}))

    m_rb = np.block([[m * np.eye(3), -m * _s(r_g)], [m * _s(r_g), i_c - m * _s(r_g) @ _s(r_g)]])
    zero6 = np.zeros((1, 6))
    for _ in range(3):
        eta = np.concatenate([rng.uniform(-5, 5, 3), rng.uniform(-1, 1, 3)])
        nu, tau = rng.normal(size=6), rng.normal(size=6) * 50
        v_cb = _rzyx(*eta[3:]).T @ v_c
        nu_r = nu - np.concatenate([v_cb, np.zeros(3)])
        c_rb = _m2c(m_rb, nu) @ nu
        c_a = _m2c(m_a, nu_r) @ nu_r + m_a @ np.concatenate([np.cross(nu[3:], v_cb), np.zeros(3)])
        damp = (d1 + d2 * np.abs(nu_r)) * nu_r
        g = _gvect(m * grav, rho * volume * grav, eta[4], eta[3], r_g, r_b)
        cases = [  # (model, expected bias): each term alone, then all of them
            (model(added_mass=[np.zeros((6, 6))], linear_damping=zero6, quadratic_damping=zero6,
                   gravity=0.0), c_rb),
            (model(linear_damping=zero6, quadratic_damping=zero6, gravity=0.0), c_rb + c_a),
            (model(added_mass=[np.zeros((6, 6))], gravity=0.0), c_rb + damp),
            (model(), c_rb + c_a + damp + g),
        ]
        for mdl, expected in cases:
            mass, bias, acc, _ = _quantities(mdl, eta, nu, tau)
            _close(bias, expected)
        _close(mass, m_rb + m_a)
        _close(acc, np.linalg.solve(m_rb + m_a, tau - expected))
        # at rest in the current, nu_r = -(v_c, 0): g, the Munk moment C_A(nu_r) nu_r, the drag
        rest = np.concatenate([-v_cb, np.zeros(3)])
        _close(_quantities(model(), eta, np.zeros(6), tau)[1],
               g + _m2c(m_a, rest) @ rest + (d1 + d2 * np.abs(rest)) * rest)


# ---------------------------------------------------------------------------------------------
# physics oracles
# ---------------------------------------------------------------------------------------------

@jax.jit
def _one_pass_and_separate(model, zeta, xi, tau):
    """``mass_matrix_and_bias`` and, in the same compilation, the separate ``mass_matrix`` and
    ``bias_forces`` and ``M^-1 (tau - h)`` beside ``forward_dynamics``."""
    mass, bias = chain.mass_matrix_and_bias(model, zeta, xi)
    ref_mass, ref_bias = chain.mass_matrix(model, zeta), chain.bias_forces(model, zeta, xi)
    return ((mass, bias, chain.forward_dynamics(model, zeta, xi, tau)),
            (ref_mass, ref_bias, jnp.linalg.solve(ref_mass, tau - ref_bias)))


@pytest.mark.parametrize("n, base, tree", [(1, "floating", False), (3, "fixed", True)])
def test_mass_matrix_and_bias_equals_the_two_separate_passes(rng, n, base, tree):
    """One pass (kinematics shared by the CRBA and the RNEA) gives ``mass_matrix`` and
    ``bias_forces`` (M, h), and ``forward_dynamics`` (built on it) their solve, to 1e-12 on
    random models in water with a current: a floating base, a fixed base with a tree."""
    model = random_model(rng, n, base=base, water=True, tree=tree)
    for _ in range(3):
        zeta, xi, tau = random_state(rng, model.structure)
        ours, ref = _one_pass_and_separate(model, zeta, xi, tau)
        for a, b in zip(ours, ref):
            _close(a, b, rel=1e-12)


ORACLE_MODELS = [(1, "floating", False), (2, "fixed", False)]  # (n, base, tree), in water


@pytest.mark.parametrize("n, base, tree", ORACLE_MODELS)
def test_mass_matrix_spd_and_damping_dissipates(n, base, tree):
    """M symmetric positive definite; damping and drag never add energy in still water:
    ``xi . (h - h_without_damping) >= 0``."""
    rng = np.random.default_rng(7 + n)
    model = random_model(rng, n, base, water=True, tree=tree)
    still = Model(model.structure, model.params.replace(current=jnp.zeros(3)))
    p = still.params
    undamped = Model(model.structure, p.replace(
        linear_damping=jnp.zeros_like(p.linear_damping),
        quadratic_damping=jnp.zeros_like(p.quadratic_damping),
        drag_coefficient=jnp.zeros_like(p.drag_coefficient)))
    for mdl in (model, seed_model()):
        zeta, xi, tau = random_state(rng, mdl.structure)
        mass = np.asarray(_quantities(mdl, zeta, xi, tau)[0])
        np.testing.assert_allclose(mass, mass.T, atol=1e-12 * np.abs(mass).max())
        assert np.linalg.eigvalsh(mass).min() > 0
    for _ in range(20):
        zeta, xi, tau = random_state(rng, model.structure, scale=2.0)
        power = xi @ (_quantities(still, zeta, xi, tau)[1] - _quantities(undamped, zeta, xi,
                                                                          tau)[1])
        assert power >= -1e-12


@jax.jit
def _run(model, state, tau, n_steps_proxy):
    """RK4 for as many steps as ``n_steps_proxy`` has entries; the states at every step."""
    def one(s, _):
        s = chain.step(model, s, tau, 1e-3)
        return s, s
    return jax.lax.scan(one, state, n_steps_proxy)[1]


def test_energy_conserved_without_damping_gravity_or_current():
    """Kinetic energy (rigid + added, Kirchhoff's fluid) is conserved by the unforced
    motion: a floating tree, without water and with added mass but no damping or drag."""
    rng = np.random.default_rng(3)
    model = random_model(rng, 1, "floating", water=True)
    p = model.params
    for added in (True, False):
        params = p.replace(linear_damping=jnp.zeros_like(p.linear_damping),
                           quadratic_damping=jnp.zeros_like(p.quadratic_damping),
                           drag_coefficient=jnp.zeros_like(p.drag_coefficient),
                           gravity=jnp.zeros(()), current=jnp.zeros(3),
                           added_mass=p.added_mass if added else jnp.zeros_like(p.added_mass))
        mdl = Model(model.structure, params)
        zeta, xi, _ = random_state(rng, mdl.structure, scale=0.5)
        states = _run(mdl, dyn.State(jnp.asarray(zeta), jnp.asarray(xi)),
                      jnp.zeros(mdl.structure.n_dof), jnp.zeros(1000))
        e0 = chain.kinetic_energy(mdl, zeta, xi)
        e1 = chain.kinetic_energy(mdl, states.zeta[-1], states.xi[-1])
        assert abs(e1 - e0) / e0 < 1e-9


def test_heavy_sinks_and_light_rises():
    """A floating vehicle with a link, released at rest in still water: with less volume than
    its weight needs it sinks (z grows, NED), with more it rises, monotonically."""
    model = random_model(np.random.default_rng(5), 1, "floating", water=True)
    p = model.params.replace(current=jnp.zeros(3))
    state = dyn.State(jnp.zeros(7), jnp.zeros(7))
    total = float(p.mass.sum()) / 1000.0  # m^3 of water weighing as much as the bodies
    for scale, sign in ((0.7, 1.0), (1.3, -1.0)):
        volume = p.volume / p.volume.sum() * total * scale
        mdl = Model(model.structure, p.replace(volume=volume))
        z = _run(mdl, state, jnp.zeros(7), jnp.zeros(300)).zeta[:, 2]
        assert sign * z[-1] > 1e-3 and np.all(sign * np.diff(np.asarray(z)) > 0)


def test_neutrally_buoyant_vehicle_drifts_with_the_current():
    """Released at rest in a current, a neutrally buoyant vehicle (centre of buoyancy above
    the centre of mass) ends at rest relative to the water: moving with the current."""
    v_c = np.array([0.3, -0.2, 0.1])
    params = model_params(VEHICLE, np.float64, mass=[100.0], com=[[0, 0, 0.05]],
                          inertia=[np.diag([5.0, 6.0, 7.0])], volume=[0.1], cob=[[0, 0, -0.05]],
                          added_mass=[np.diag([20.0, 40.0, 60.0, 1.0, 2.0, 3.0])],
                          linear_damping=[[200.0] * 3 + [50.0] * 3],
                          quadratic_damping=[[50.0] * 6], rho=1000.0, gravity=9.81,
                          current=v_c)
    mdl = Model(VEHICLE, params)
    states = _run(mdl, dyn.State(jnp.zeros(6), jnp.zeros(6)), jnp.zeros(6), jnp.zeros(8000))
    zeta, xi = np.asarray(states.zeta[-1]), np.asarray(states.xi[-1])
    np.testing.assert_allclose(dyn.kinematics.body_to_inertial_rotation(zeta[3:6]) @ xi[:3],
                               v_c, atol=1e-4)
    np.testing.assert_allclose(xi[3:], 0.0, atol=1e-4)


# ---------------------------------------------------------------------------------------------
# grad and vmap
# ---------------------------------------------------------------------------------------------


def _vehicle_in_current(rng):
    """The vehicle alone in water with a current (small compilations), and a state."""
    a = rng.normal(size=(6, 6))
    params = model_params(VEHICLE, np.float64, mass=[150.0], com=[[0.01, 0.02, 0.05]],
                          inertia=[np.diag([10.0, 12.0, 14.0])], volume=[0.14],
                          cob=[[0.0, 0.0, -0.02]], added_mass=[a @ a.T * 5.0],
                          linear_damping=[[20.0] * 6], quadratic_damping=[[40.0] * 6],
                          rho=1000.0, gravity=9.81, current=[0.2, -0.1, 0.05])
    model = Model(VEHICLE, params)
    zeta, xi, tau = (jnp.asarray(v) for v in random_state(rng, VEHICLE))
    return model, params, zeta, xi, tau


def test_vmap_over_parameters(rng):
    """vmap over a batch of masses equals the loop."""
    _, params, zeta, xi, tau = _vehicle_in_current(rng)
    masses = params.mass * jnp.linspace(0.9, 1.1, 3)[:, None]

    def acc(mass):
        return chain.forward_dynamics(Model(VEHICLE, params.replace(mass=mass)), zeta, xi, tau)

    batched = jax.jit(jax.vmap(acc))(masses)
    for k in range(3):
        _close(batched[k], acc(masses[k]), 1e-13)


@pytest.mark.slow
def test_grad_through_a_step_matches_central_differences(rng):
    """Reverse mode through one RK4 step, with respect to the parameters, equals central
    differences (slow: the reverse-mode compilation takes 10-30 s on a loaded 2-core CPU)."""
    _, params, zeta, xi, tau = _vehicle_in_current(rng)

    @jax.jit
    def loss(p):
        s = chain.step(Model(VEHICLE, p), dyn.State(zeta, xi), tau, 1e-2)
        return jnp.sum(s.xi ** 2) + jnp.sum(s.zeta ** 2)

    grad = jax.jit(jax.grad(loss))(params)
    h = 1e-6
    for field, index in (("mass", 0), ("current", 0), ("cob", (0, 2)), ("added_mass", (0, 1, 1)),
                         ("quadratic_damping", (0, 4))):
        base = getattr(params, field)
        up = loss(params.replace(**{field: base.at[index].add(h)}))
        down = loss(params.replace(**{field: base.at[index].add(-h)}))
        np.testing.assert_allclose(getattr(grad, field)[index], (up - down) / (2 * h),
                                   rtol=1e-6, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["seed-uvms", "ax12-bench", "bluerov2-alpha5"])
def test_oracles_on_builtin_models(name):
    """Every built-in model (``model_io``): M symmetric positive definite, damping and drag
    dissipate in still water, xi_dot solves (2.38) (ID(FD(tau)) = tau). Slow: one compilation
    per model."""

    model = model_io.load(name, np.float64)
    rng = np.random.default_rng(17)
    p = model.params.replace(current=jnp.zeros(3))
    still = Model(model.structure, p)
    undamped = Model(model.structure, p.replace(
        linear_damping=jnp.zeros_like(p.linear_damping),
        quadratic_damping=jnp.zeros_like(p.quadratic_damping),
        drag_coefficient=jnp.zeros_like(p.drag_coefficient)))
    for _ in range(5):
        zeta, xi, tau = random_state(rng, model.structure)
        mass, bias, _, tau_back = _quantities(still, zeta, xi, tau)
        mass = np.asarray(mass)
        np.testing.assert_allclose(mass, mass.T, atol=1e-12 * np.abs(mass).max())
        assert np.linalg.eigvalsh(mass).min() > 0
        _close(tau_back, tau, 1e-10)
        assert xi @ (bias - _quantities(undamped, zeta, xi, tau)[1]) >= -1e-12


@pytest.mark.slow  # two compilations of the RNEA on two built-in models
@pytest.mark.parametrize("name", ["bluerov2-alpha5", "ax12-bench"])
def test_nominal_torque_at_y_equal_xi_is_inverse_dynamics(rng, name):
    """``M a + C(zeta, xi) y + D + G + H_c`` with the second velocity ``y = xi`` is the RNEA."""
    model = model_io.load(name, np.float64)
    n = model.structure.n_dof
    zeta, xi, a = (jnp.asarray(rng.normal(size=n) * 0.3) for _ in range(3))
    np.testing.assert_allclose(chain.nominal_torque(model, zeta, xi, xi, a),
                               chain.inverse_dynamics(model, zeta, xi, a), rtol=0, atol=1e-12)
