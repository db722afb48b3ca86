"""The closed-loop rollout with the three joint-space controllers (short horizons)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.control import BS, DL, DL_SMOOTH, NN, closed_loop, joint_task_initial_zeta
from jaxuvms.control.mismatch import nominal_model, scenario_plant
from jaxuvms.dynamics import State, seed_uvms, updated

DT = 1e-3
OFFSET = jnp.asarray([0.05, -0.04, 0.05, 0.03, -0.03, 0.04, 0.05, -0.05, 0.05])


def _offset_start(dtype=jnp.float64):
    zeta0 = joint_task_initial_zeta(dtype) + OFFSET.astype(dtype)
    return State(zeta0, jnp.zeros(9, dtype))


@pytest.fixture(scope="module")
def matched():
    plant = scenario_plant("matched")
    return plant, nominal_model(plant, "matched")


@pytest.mark.parametrize("controller", [BS, NN, DL], ids=lambda c: c.name)
def test_controller_stabilises_the_matched_plant_and_errors_shrink(matched, controller):
    """From a 3-5 cm / 2-3 degree offset on every coordinate, 3 s of the joint task."""
    plant, nominal = matched
    res = closed_loop(controller, controller.default_params(), nominal, plant, _offset_start(),
                      3000, decimation=50)
    assert not bool(res.diverged)
    err = np.abs(np.asarray(res.zeta_d - res.zeta))
    late = err[-10:]  # the last 0.5 s
    offset = np.abs(np.asarray(OFFSET))
    if controller is BS:
        # PD-like (SPEC section 5): every error shrinks but some stay. Heave settles near
        # 337 N / (lambda1 lambda2_z): the net weight against the backstepping gains.
        params = BS.default_params()
        expected = 336.88 / float(params.lambda1 * params.lambda2[2])
        assert np.all(late.max(axis=0) < offset), late.max(axis=0)
        assert 0.7 * expected < late[:, 2].mean() < 1.3 * expected
    else:
        # Integral action: every error falls below a fifth of its offset.
        assert np.all(late.max(axis=0) < offset / 5), late.max(axis=0)


def test_ise_from_the_loop_equals_ise_from_the_trajectory(matched):
    plant, nominal = matched
    res = closed_loop(NN, NN.default_params(), nominal, plant, _offset_start(), 300)
    e = np.asarray(res.zeta_d - res.zeta)
    np.testing.assert_allclose(res.metrics.ise, np.sum(e**2, axis=0) * DT, rtol=1e-12)
    np.testing.assert_allclose(res.metrics.iae, np.sum(np.abs(e), axis=0) * DT, rtol=1e-12)
    np.testing.assert_allclose(res.metrics.max_abs_error, np.abs(e).max(axis=0), rtol=1e-12)
    np.testing.assert_allclose(res.metrics.rms_effort,
                               np.sqrt(np.mean(np.asarray(res.tau) ** 2, axis=0)), rtol=1e-12)
    np.testing.assert_allclose(res.t, np.arange(300) * DT, rtol=0, atol=1e-15)


def test_decimation_samples_every_kth_step_and_keeps_the_metrics(matched):
    plant, nominal = matched
    full = closed_loop(DL, DL.default_params(), nominal, plant, _offset_start(), 200)
    sampled = closed_loop(DL, DL.default_params(), nominal, plant, _offset_start(), 200,
                          decimation=20)
    assert sampled.zeta.shape == (10, 9)
    np.testing.assert_allclose(sampled.zeta, full.zeta[::20], rtol=1e-12, atol=1e-14)
    for a, b in zip(sampled.metrics, full.metrics):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-16)


def _total_ise(controller, params, nominal, plant, state0, n_steps, **kw):
    return jnp.sum(closed_loop(controller, params, nominal, plant, state0, n_steps,
                               **kw).metrics.ise)


@pytest.mark.parametrize(
    "controller,fields",
    [(BS, ("lambda1", "gamma", "kappa")), (NN, ("k_p", "k_d", "gamma", "q")),
     (DL_SMOOTH, ("mu", "k_w", "k_n", "rho_w", "gamma"))],
    ids=lambda v: v.name if hasattr(v, "name") else "",
)
def test_gain_gradients_match_central_differences(controller, fields):
    """d ISE / d gain over 40 steps of the mismatched plant (current, wrong model)."""
    plant = scenario_plant("default")
    nominal = nominal_model(plant)
    state0 = _offset_start()
    params = controller.default_params()
    loss = jax.jit(lambda p: _total_ise(controller, p, nominal, plant, state0, 40))
    grads = jax.grad(lambda p: _total_ise(controller, p, nominal, plant, state0, 40))(params)
    for leaf in jax.tree_util.tree_leaves(grads):
        assert np.all(np.isfinite(leaf))
    for name in fields:
        value = getattr(params, name)
        direction = jnp.ones_like(value)  # all entries of a vector gain at once
        h = 1e-6 * max(1.0, float(jnp.max(jnp.abs(value))))
        plus = loss(params.replace(**{name: value + h * direction}))
        minus = loss(params.replace(**{name: value - h * direction}))
        fd = (plus - minus) / (2 * h)
        analytic = jnp.sum(getattr(grads, name) * direction)
        assert abs(float(analytic)) > 0, name
        np.testing.assert_allclose(analytic, fd, rtol=2e-4, err_msg=name)


@pytest.mark.slow  # two reverse-mode compilations of the plant: minutes on 2 cores
def test_checkpointed_gradient_equals_plain_gradient():
    """Two-level ``jax.checkpoint`` (per step and per sample block) and the per-sample one
    change memory, not values.

    BS keeps the compilation cheap: the plant's reverse mode is the same for every controller.
    """
    plant = scenario_plant("default")
    nominal = nominal_model(plant)
    state0 = _offset_start()
    params = BS.default_params()

    def grad(checkpoint):
        return jax.grad(lambda p: _total_ise(BS, p, nominal, plant, state0, 40, decimation=5,
                                             checkpoint=checkpoint))(params)

    plain = jax.tree_util.tree_leaves(grad(False))
    for mode in (True, "sample"):
        for a, b in zip(plain, jax.tree_util.tree_leaves(grad(mode))):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-16, err_msg=str(mode))


def test_an_unknown_checkpoint_is_refused():
    with pytest.raises(ValueError, match=r"checkpoint: must be one of \(False, True, 'sample'\)"):
        closed_loop(BS, BS.default_params(), seed_uvms(), seed_uvms(), _offset_start(), 10,
                    decimation=5, checkpoint="step")


def _perturbed_plants(n, rng):
    base = seed_uvms()
    scale = lambda s: jnp.asarray(1.0 + s * rng.uniform(-1, 1, n))  # noqa: E731
    mass, volume, added = scale(0.05), scale(0.02), scale(0.3)
    return jax.vmap(lambda m, v, a: base.replace(
        mass=base.mass * m, volume=base.volume * v, added_mass=base.added_mass * a))(
        mass, volume, added)


def test_vmap_over_64_perturbed_plants_equals_a_loop(rng):
    plants = _perturbed_plants(64, rng)
    nominal = seed_uvms()
    params = DL.default_params()
    state0 = _offset_start()
    batched = jax.vmap(lambda p: closed_loop(DL, params, nominal, p, state0, 25))(plants)
    for i in range(64):
        plant = jax.tree_util.tree_map(lambda x: x[i], plants)
        one = closed_loop(DL, params, nominal, plant, state0, 25)
        np.testing.assert_allclose(batched.final.zeta[i], one.final.zeta, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(batched.metrics.ise[i], one.metrics.ise, rtol=1e-10, atol=1e-20)


def test_unstable_gain_flags_its_member_and_leaves_the_others_unchanged(matched):
    """BS with lambda2 x 100 exceeds what dt = 1 ms can bear (SPEC section 5)."""
    plant, nominal = matched
    base = BS.default_params()
    scales = jnp.asarray([1.0, 0.8, 100.0, 1.2])
    batch = jax.vmap(lambda s: base.replace(lambda2=base.lambda2 * s))(scales)
    state0 = _offset_start()
    res = jax.vmap(lambda p: closed_loop(BS, p, nominal, plant, state0, 300, decimation=10))(batch)
    np.testing.assert_array_equal(np.asarray(res.diverged), [False, False, True, False])
    assert int(res.diverged_step[2]) < 300
    assert np.all(np.isfinite(np.asarray(res.final.zeta)))
    assert np.all(np.isfinite(np.asarray(res.metrics.ise)))
    for i in (0, 1, 3):
        one = closed_loop(BS, base.replace(lambda2=base.lambda2 * scales[i]), nominal, plant,
                          state0, 300, decimation=10)
        assert int(res.diverged_step[i]) == 300
        np.testing.assert_allclose(res.metrics.ise[i], one.metrics.ise, rtol=1e-10, atol=1e-20)


def test_float32_closed_loop_runs_and_tracks():
    plant = updated(seed_uvms(jnp.float32), current=jnp.asarray([0.2, 0.0, 0.0], jnp.float32))
    nominal = nominal_model(plant)
    params = DL.default_params(jnp.float32)
    res = closed_loop(DL, params, nominal, plant, _offset_start(jnp.float32), 500,
                      decimation=50)
    assert res.zeta.dtype == jnp.float32 and res.metrics.ise.dtype == jnp.float32
    assert not bool(res.diverged)
    late = np.abs(np.asarray(res.zeta_d[-1] - res.zeta[-1]))
    assert np.all(late < np.abs(np.asarray(OFFSET)) / 5), late


def test_bad_decimation_is_rejected(matched):
    plant, nominal = matched
    with pytest.raises(ValueError, match="decimation"):
        closed_loop(NN, NN.default_params(), nominal, plant, _offset_start(), 100, decimation=7)
