"""DL's defaults on any model keep its inner loop monotone along the whole task (issue 15).

The inner loop of DL gives ``s_n`` the poles ``mu / lambda(M)`` (3.65); with tau held over an
explicit step of dt = ``DEFAULT_DT`` it decays monotonically iff ``dt lambda_max(M^-1 diag(mu))
<= 1``. ``params_for``'s rule looks at ``PERIOD_SAMPLES`` poses of one period of
``hold_and_sway``; the checks here look at 400 other poses of the same period and take the
eigenvalues of the non-symmetric ``M^-1 diag(mu)`` (NumPy ``eig`` of ``solve(M, diag(mu))``),
not the rule's symmetric form. The rule and the checks compile the generic mass matrix of each
model (about 40 s for ``ax12-bench`` on a loaded core), so every check on a model is ``slow``;
the seed's own path is checked fast.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.control import DL, closed_loop, joint_task_initial_zeta
from jaxuvms.control import model_terms as mt
from jaxuvms.control import sliding_mode as sm
from jaxuvms.control.references import hold_and_sway
from jaxuvms.dynamics import DEFAULT_DT, State, seed_uvms
from jaxuvms.dynamics.model_io import load

CHECK_POSES = 400


def _poses(model, start=None, samples=CHECK_POSES):
    """``samples`` poses of one 20 s period, at steps other than the rule's 128 (1 ms grid)."""
    ks = np.round(np.linspace(7, 20000 + 7, samples, endpoint=False)).astype(int)
    ref = hold_and_sway(model, start)
    return jax.vmap(lambda k: ref(k, jnp.asarray(DEFAULT_DT)).pos)(jnp.asarray(ks))


def _steps(model, mu, poses):
    """``dt |lambda|_max(M^-1 diag(mu))`` at each pose (eig of the non-symmetric product)."""
    mass = np.asarray(jax.vmap(lambda z: mt.mass_matrix(model, z))(poses))
    n = mass.shape[-1]
    gain = np.diag(np.broadcast_to(np.asarray(mu, np.float64), (n,)))
    ev = np.linalg.eigvals(np.linalg.solve(mass, np.broadcast_to(gain, mass.shape)))
    assert np.all(np.abs(ev.imag) < 1e-9 * np.abs(ev).max())  # similar to an SPD matrix
    assert np.all(ev.real > 0)
    return DEFAULT_DT * ev.real.max(axis=-1)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ax12-bench", "bluerov2-alpha5", "seed-uvms"])
def test_default_mu_is_monotone_along_the_whole_period(name):
    model = load(name)
    params = DL.params_for(model)
    steps = _steps(model, params.mu, _poses(model))
    assert steps.max() <= 1.0 + 1e-9, steps.max()
    assert steps.max() > 0.5  # not so timid that it stopped damping: 0.61 to 0.9 on these
    if name == "bluerov2-alpha5":  # the start's rule (before): 2.35 here, above even 2
        start = 50.0 * mt.inertia_ratio(model, jnp.zeros(model.structure.n_dof),
                                         joint_task_initial_zeta())
        assert _steps(model, start, _poses(model)).max() > 2.0


@pytest.mark.slow
def test_coupling_scales_mu_down_by_one_factor():
    """The printed mu = 150 on ax12-bench: the per-coordinate rule alone would reach 2.7 (its
    coordinates are strongly coupled); one common factor brings it to 0.9 at the rule's poses
    and below 1 at the checked ones; rho_n and gamma keep the inertia ratio alone."""
    model = load("ax12-bench")
    params = DL.params_for(model, mu=sm.PRINTED_MU)
    poses = sm.period_poses(hold_and_sway(model), np.float64)
    seed_poses = sm.period_poses(hold_and_sway(seed_uvms(), np.asarray(joint_task_initial_zeta())),
                                 np.float64)
    ratio = np.asarray(mt.inertia_ratio(model, poses, seed_poses))
    factor = np.asarray(params.mu) / (sm.PRINTED_MU * ratio)
    np.testing.assert_allclose(factor, factor[0], rtol=1e-12)
    assert _steps(model, sm.PRINTED_MU * ratio, _poses(model)).max() > 2.0
    assert float(mt.inner_loop_step(model, poses, params.mu, DEFAULT_DT)) == pytest.approx(
        sm.MU_STEP_BOUND, rel=1e-12)
    assert _steps(model, params.mu, _poses(model)).max() <= 1.0 + 1e-9
    np.testing.assert_allclose(params.rho_n, 1.5 * ratio, rtol=1e-12)
    np.testing.assert_allclose(params.gamma, 2.0 * ratio, rtol=1e-12)
    narrow = DL.params_for(model, jnp.float32, mu=sm.PRINTED_MU)  # float64 model, float32 gains
    assert {leaf.dtype for leaf in jax.tree_util.tree_leaves(narrow)} == {np.dtype(np.float32)}
    np.testing.assert_allclose(narrow.mu, params.mu, rtol=1e-5)


@pytest.mark.parametrize("mu", [50.0, sm.PRINTED_MU])
def test_the_seeds_path_is_default_params(mu):
    for got, want in zip(jax.tree_util.tree_leaves(DL.params_for(seed_uvms(), mu=mu)),
                         jax.tree_util.tree_leaves(sm.default_params(mu=mu))):
        np.testing.assert_array_equal(got, want)
        assert got.dtype == want.dtype


@pytest.mark.slow
def test_on_the_seed():
    """The seed's scalar mu = 50 along its own joint task meets the criterion the rule carries
    over (0.68); ``seed-uvms`` started where the joint task starts keeps the seed's vehicle
    gains (ratio 1: the same vehicle at the same poses) and stays below 1 on its joints too
    (their gains are the seed joints' median's, ``seed_per_coordinate``, not each joint's)."""
    seed = seed_uvms()
    start = np.asarray(joint_task_initial_zeta())
    assert _steps(seed, 50.0, _poses(seed, start)).max() == pytest.approx(0.68, abs=0.01)
    model = load("seed-uvms")
    params = DL.params_for(model, zeta0=start)
    np.testing.assert_allclose(params.mu[:6], 50.0, rtol=1e-9)
    np.testing.assert_allclose(params.rho_n[:6], 1.5, rtol=1e-9)
    assert _steps(model, params.mu, _poses(model, start)).max() <= 1.0 + 1e-9


@pytest.mark.slow  # a 20 000-step closed loop of a 10-DOF model: ~80 s with its compilation
def test_a_whole_period_on_bluerov2_alpha5_stays_tracked():
    """DL (sign switch) on ``bluerov2-alpha5``, nominal = plant, the joints started 0.05 rad
    off, over one whole period of ``hold_and_sway`` (20 s at 1 ms): with the defaults the last
    10 s track to 2.5e-6 (rad or m) and no input exceeds 8.2 N or N m; with the start's rule
    (dt lambda_max 2.35 somewhere along the period) the last 10 s are 0.34 rad off, and the
    first joint's torque reaches 456 N m."""
    model = load("bluerov2-alpha5")
    n = model.structure.n_dof
    state0 = State(jnp.zeros(n).at[6:].set(0.05), jnp.zeros(n))
    params = DL.params_for(model)
    start_rule = params.replace(mu=50.0 * mt.inertia_ratio(model, jnp.zeros(n),
                                                           joint_task_initial_zeta()))
    late = {}
    for label, p in (("defaults", params), ("start's rule", start_rule)):
        out = closed_loop(DL, p, model, model, state0, 20000, decimation=100,
                          reference=hold_and_sway(model))
        assert not bool(out.diverged)
        err = np.abs(np.asarray(out.zeta_d - out.zeta))
        late[label] = (err[err.shape[0] // 2:].max(), np.abs(np.asarray(out.tau)).max())
    assert late["defaults"][0] < 1e-4 and late["defaults"][1] < 20.0, late
    assert late["start's rule"][0] > 0.1, late
