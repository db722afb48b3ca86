"""The bench arm's implicit Coulomb friction step (``bench_arm.stick_slip_velocity`` in
``bench_step``) against independent ground truth: the complementarity problem solved by
enumerating every stick-slip pattern (NumPy), the analytic stick and slide limits of one joint,
and the explicit step's chatter that it removes."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.dynamics import bench_arm as ba

H = 1e-3  # s, the step's substep
TICKS = 300


def _enumerated(a, b, bound):
    """The complementarity problem's solution by trying all 3^n patterns (stuck, sliding +,
    sliding -): the one whose linear solution is consistent (the problem is strictly convex,
    so exactly one is, up to ties on a boundary)."""
    n = b.size
    found = []
    for pattern in itertools.product((0, 1, -1), repeat=n):
        s = np.array(pattern, float)
        free = s != 0
        v = np.zeros(n)
        if free.any():
            v[free] = np.linalg.solve(a[np.ix_(free, free)], (b - bound * s)[free])
        p = b - a @ v
        if np.all(s[free] * v[free] > 0) and np.all(np.abs(p[~free]) <= bound[~free] * (1 + 1e-12)):
            found.append(v)
    assert len(found) >= 1
    return found[0]


@pytest.fixture(scope="module")
def problems():
    """200 problems of the arm's own step: ``a = M(q) + h B`` at random poses (with the truth's
    rotor inertia of tests/identify or none), ``b = a w`` for velocities ``w`` on the scale at
    which friction decides (``h f_s`` over the diagonal), ``bound = h f_s``."""
    rng = np.random.default_rng(7)
    seed = ba.seed_bench()
    mass = jax.jit(ba.mass_matrix)
    out = []
    for k in range(200):
        params = ba.updated(seed, rotor_inertia=(2e-4,) * 4) if k % 2 else seed
        q = jnp.asarray(rng.uniform(-1.5, 1.5, 4))
        damping = np.asarray(ba.back_emf_damping(params)) * rng.choice([1.0, 31.0], 4)
        a = np.asarray(mass(params, q)) + H * np.diag(damping)
        bound = H * np.asarray(params.static_friction) * rng.uniform(0.2, 2.0, 4)
        w = rng.normal(size=4) * 3.0 * bound / np.diag(a)
        out.append((a, a @ w, bound))
    return out


_solve = jax.jit(ba.stick_slip_velocity)


def test_the_step_solves_the_complementarity_problem(problems):
    """Equal to the enumeration to 1e-12 relative on every problem; the problems mix stuck and
    sliding joints (so the test sees both branches)."""
    stuck = sliding = 0
    for a, b, bound in problems:
        v, p = (np.asarray(x) for x in _solve(jnp.asarray(a), jnp.asarray(b), jnp.asarray(bound)))
        expected = _enumerated(a, b, bound)
        scale = np.abs(b).max() / np.diag(a).min()
        np.testing.assert_allclose(v, expected, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(a @ v + p, b, rtol=0, atol=1e-12 * np.abs(b).max())
        stuck += int(np.sum(expected == 0))
        sliding += int(np.sum(expected != 0))
    assert stuck > 100 and sliding > 100, (stuck, sliding)


def test_friction_never_adds_energy(problems):
    """The friction impulse is within the static level, opposes the new velocity
    (``p . v >= 0`` per joint), and the step's kinetic measure ``v^T a v`` never exceeds the
    frictionless step's (``a^-1 b``)."""
    for a, b, bound in problems:
        v, p = (np.asarray(x) for x in _solve(jnp.asarray(a), jnp.asarray(b), jnp.asarray(bound)))
        assert np.all(np.abs(p) <= bound * (1 + 1e-9))
        assert np.all(p * v >= -1e-15 * np.abs(b).max() ** 2 / np.diag(a).min())
        free = np.linalg.solve(a, b)
        assert v @ a @ v <= free @ a @ free * (1 + 1e-12)


def test_derivative_is_the_linear_solve_of_the_pattern(problems):
    """``jax.jacfwd`` of the velocity in ``b``, ``bound`` and ``a`` equals central differences
    (the pattern unchanged by the perturbation) to 1e-6 relative."""
    jac = jax.jit(jax.jacfwd(lambda a, b, bound: ba.stick_slip_velocity(a, b, bound)[0],
                             argnums=(0, 1, 2)))
    checked = 0
    for a, b, bound in problems[:20]:
        args = [jnp.asarray(x) for x in (a, b, bound)]
        derivatives = jac(*args)
        for k, (x, d) in enumerate(zip(args, derivatives)):
            eps = 1e-7 * float(jnp.abs(x).max())
            for index in np.ndindex(x.shape):
                plus, minus = list(args), list(args)
                plus[k] = x.at[index].add(eps)
                minus[k] = x.at[index].add(-eps)
                vp, vm = np.asarray(_solve(*plus)[0]), np.asarray(_solve(*minus)[0])
                if not np.array_equal(np.sign(vp), np.sign(vm)):
                    continue  # a pattern switch between the two: no derivative to compare
                fd = (vp - vm) / (2 * eps)
                np.testing.assert_allclose(np.asarray(d)[(slice(None),) + index], fd,
                                           rtol=1e-6, atol=1e-6 * np.abs(fd).max() + 1e-12)
                checked += 1
    assert checked > 400, checked


# --- the arm ----------------------------------------------------------------------------------

SEED = ba.seed_bench()
TRUTH = ba.updated(SEED, static_friction=np.asarray(SEED.static_friction) * 1.3,
                   rotor_inertia=(2e-4,) * 4, viscous_friction=(0.02, 0.03, 0.02, 0.01),
                   compliance_slope=(64.0,) * 4)  # tests/identify's truth


@jax.jit
def _ticks(params, state, servo):
    def tick(s, _):
        s = ba.bench_step(params, s, servo, H)
        return s, s

    return jax.lax.scan(tick, state, None, length=TICKS)[1]


def _servo(goal, torque_limit):
    f = lambda x: jnp.asarray(np.broadcast_to(np.asarray(x, np.float64), (4,)))  # noqa: E731
    return ba.ServoInput(f(goal), f(torque_limit), f(0.0))


@pytest.mark.parametrize("torque_limit", [1.0, 0.0])
def test_a_held_joint_stops_and_stays_at_rest(torque_limit):
    """Joint 4 (the lightest) thrown at 1 rad/s with its goal where it starts (powered, or
    torque off: back EMF only) on the tests/identify truth (rotor 2e-4 kg m^2): within 0.1 s
    every joint is exactly at rest and stays so. The explicit step this replaces (Coulomb
    ``f_s tanh(dq / 0.01)``, linearised at the old speed) chattered here: joint 4 at
    +-0.31 rad/s, its speed's sign flipping every tick (199 of 200)."""
    start = jnp.asarray(ba.quantise_position(jnp.array([0.0, 0.3, 0.4, 0.5])))
    path = _ticks(TRUTH, ba.BenchState(start, jnp.array([0.0, 0.0, 0.0, 1.0])),
                  _servo(start, torque_limit))
    dq, q = np.asarray(path.dq)[100:], np.asarray(path.q)[100:]
    assert np.all(dq == 0.0), np.abs(dq).max(axis=0)
    assert np.all(q == q[0])
    assert float(path.dq[0, 3]) > 0.1  # it was thrown


def _joint_1(limit):
    """Joint 1 (vertical axis, no gravity; the arm upright) driven at duty ``limit`` (its goal
    far ahead), the others held at their goals: the path over ``TICKS`` ms from rest."""
    goal = jnp.array([1.5, 0.0, 0.0, 0.0])
    return _ticks(TRUTH, ba.initial_state(jnp.zeros(4)), _servo(goal, [limit, 1.0, 1.0, 1.0]))


def test_below_the_static_level_a_joint_at_rest_stays_at_rest():
    """Drive 0.9 of the static level: nothing moves, to the bit."""
    level = float(TRUTH.static_friction[0] / TRUTH.stall_torque[0])
    path = _joint_1(ba.quantise_fraction(0.9 * level))
    assert np.all(np.asarray(path.q) == 0.0) and np.all(np.asarray(path.dq) == 0.0)


def test_above_the_static_level_a_joint_slides_against_the_coulomb_level():
    """Drive u above the static level: joint 1 reaches the speed at which the motor torque
    ``stall (u - dq / w0)`` balances exactly ``f_s + b dq`` (implicit Euler's fixed point is
    the ODE's), ``(stall u - f_s) / (stall / w0 + b)``, to 1e-9; the others stay at rest."""
    u = float(ba.quantise_fraction(0.3))
    path = _joint_1(u)
    f_s, b = float(TRUTH.static_friction[0]), float(TRUTH.viscous_friction[0])
    stall, w0 = float(TRUTH.stall_torque[0]), float(TRUTH.no_load_speed[0])
    terminal = (stall * u - f_s) / (stall / w0 + b)
    assert float(path.dq[-1, 0]) == pytest.approx(terminal, rel=1e-9)
    assert np.all(np.asarray(path.dq)[:, 1:] == 0.0)
