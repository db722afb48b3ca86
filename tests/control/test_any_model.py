"""The joint-space controllers and the closed loop on any Model (issue 15, item 4).

Independent references: the Jacobian path (``body_terms.generalized_torque``,
``kinematics``) for ``seed_model()``, the joint-task ISE recorded with the seed's former scalar
fast path (``tests/data/joint_task_ise.json``), ``dynamics.chain.inverse_dynamics`` for the
two-velocity RNEA at ``y = xi``, ``joint_task`` for the hold-and-sway reference on the seed,
forward-mode derivatives for its rates, central differences for a gradient. Compiling a closed loop of a
Model takes tens of seconds on a loaded core, so the rollouts are ``slow``.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.control import BS, DL, NN, closed_loop, joint_task, joint_task_initial_zeta
from jaxuvms.control import model_terms as mt
from jaxuvms.control.mismatch import nominal_model, with_plant_current
from jaxuvms.control.references import hold_and_sway
from jaxuvms.control.sliding_mode import period_poses
from jaxuvms.dynamics import State, seed_uvms
from jaxuvms.dynamics.model import Model, seed_model, seed_model_params
from jaxuvms.dynamics.model_io import load

FLOATING, FIXED = "bluerov2-alpha5", "ax12-bench"


def _random(rng, n, scale=0.4):
    return [jnp.asarray(rng.uniform(-1, 1, n) * scale) for _ in range(4)]


@pytest.mark.slow
def test_model_terms_equal_the_jacobian_path_on_the_seed_model(rng):
    """C(zeta, xi) y of the seed's definition (y != xi), J_I^b, its rate and (J_I^b)^-1 of
    ``seed_model()`` (and of the seed's ``UVMSParams``) against the Jacobian path."""
    from jaxuvms.dynamics.body_terms import generalized_torque
    from jaxuvms.dynamics.kinematics import coordinate_rates, velocity_transform

    model, seed = seed_model(), seed_uvms()
    zeta, xi, y, a = _random(rng, 9)
    jac, jac_dot = jax.jvp(velocity_transform, (zeta,), (xi,))
    references = ((mt.zeta_rate, (zeta, xi), coordinate_rates(zeta, xi)),
                  (mt.velocity_transform_times, (zeta, y), jac @ y),
                  (mt.velocity_transform_rate_times, (zeta, xi, y), jac_dot @ y))
    for nominal in (model, seed):
        np.testing.assert_allclose(mt.nominal_torque(nominal, zeta, xi, y, a),
                                   generalized_torque(seed, zeta, xi, y, a), rtol=0, atol=1e-11)
        for f, args, ref in references:
            np.testing.assert_allclose(f(nominal, *args), ref, rtol=0, atol=1e-14)


def test_mass_matrix_and_bias_of_a_model_is_the_crba_and_the_rnea(rng):
    """TS and FC's (M, H) of a Model, one forward kinematics, equal the two separate passes."""
    from jaxuvms.dynamics import chain

    model = load(FLOATING)
    zeta, xi, _, _ = _random(rng, model.structure.n_dof)
    mass, bias = mt.mass_matrix_and_bias(model, zeta, xi)
    np.testing.assert_allclose(mass, chain.mass_matrix(model, zeta), rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(bias, chain.bias_forces(model, zeta, xi), rtol=1e-13,
                               atol=1e-12)


def test_fixed_base_transform_is_identity(rng):
    model = load(FIXED)
    zeta, xi, y, _ = _random(rng, model.structure.n_dof)
    np.testing.assert_array_equal(mt.velocity_transform_times(model, zeta, y), y)
    np.testing.assert_array_equal(mt.velocity_transform_rate_times(model, zeta, xi, y), 0 * y)
    np.testing.assert_array_equal(mt.zeta_rate(model, zeta, xi), xi)


def test_hold_and_sway_is_the_joint_task_on_the_seed_with_exact_rates():
    ref = hold_and_sway(seed_model(), start=np.asarray(joint_task_initial_zeta()))
    dt = jnp.asarray(1e-3)
    for k in (0, 777, 12345):
        for got, want in zip(ref(k, dt), joint_task(k, dt)):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-15)
    model = load(FLOATING)
    start = np.linspace(0.1, 1.0, model.structure.n_dof)
    ref = hold_and_sway(model, start=start)
    r = ref(1500, dt)
    np.testing.assert_array_equal(r.pos[:6], start[:6])  # the vehicle holds its start pose
    pos = lambda t: ref(t, 1.0).pos  # noqa: E731
    vel = lambda t: ref(t, 1.0).vel  # noqa: E731
    t = jnp.asarray(1.5)
    np.testing.assert_allclose(jax.jvp(pos, (t,), (1.0,))[1], ref(t, 1.0).vel, atol=1e-14)
    np.testing.assert_allclose(jax.jvp(vel, (t,), (1.0,))[1], ref(t, 1.0).acc, atol=1e-14)
    with pytest.raises(ValueError, match=r"start: expected shape \(10,\)"):
        hold_and_sway(model, start=np.zeros(9))


def test_nominal_model_of_a_model_is_the_seed_rule_on_the_seed():
    """SPEC section 7 on a Model equals the rule on UVMSParams, carried to the Model."""
    p = seed_uvms()
    got = nominal_model(seed_model(), "default").params
    want = seed_model_params(nominal_model(p, "default"))
    for field in got.__dataclass_fields__:
        np.testing.assert_allclose(getattr(got, field), getattr(want, field), rtol=1e-14,
                                   atol=1e-15, err_msg=field)
    assert nominal_model(seed_model(), "matched") is not None
    plant = with_plant_current(load(FIXED))
    np.testing.assert_array_equal(plant.params.current, [0.2, 0.0, 0.0])


def test_wrong_sizes_are_refused_naming_the_expected_size():
    model = load(FLOATING)
    params = NN.params_for(model)
    with pytest.raises(ValueError, match=r"state0.zeta: expected shape \(10,\) "
                                         r"\(6 base \+ 4 joints\), got \(9,\)"):
        closed_loop(NN, params, model, model, State(jnp.zeros(9), jnp.zeros(9)), 10)
    fixed = load(FIXED)
    with pytest.raises(ValueError, match=r"state0.xi: expected shape \(4,\) \(4 joints\)"):
        closed_loop(NN, NN.params_for(fixed), fixed, fixed, State(jnp.zeros(4), jnp.zeros(5)), 10)
    with pytest.raises(ValueError, match=r"nominal: expected a model of the plant's n_dof 10"):
        closed_loop(NN, params, fixed, model, State(jnp.zeros(10), jnp.zeros(10)), 10)


@pytest.mark.slow
def test_params_for_sizes_and_rule():
    model = load(FLOATING)
    n = model.structure.n_dof
    ratio = mt.inertia_ratio(model, jnp.zeros(n), joint_task_initial_zeta())
    nn = NN.params_for(model)
    assert nn.k_p.shape == (n,) and NN.init(nn).weights.shape == (5, n)
    np.testing.assert_array_equal(nn.k_p[:6], NN.default_params().k_p[:6])
    np.testing.assert_array_equal(nn.k_d[6:], 100.0)  # the median of the seed's joints
    dl = DL.params_for(model)  # the smallest inertia along a period (test_dl_defaults_model)
    seed_start = np.asarray(joint_task_initial_zeta())
    period_ratio = mt.inertia_ratio(
        model, period_poses(hold_and_sway(model), np.float64),
        period_poses(hold_and_sway(seed_uvms(), seed_start), np.float64))
    np.testing.assert_allclose(dl.mu, 50.0 * period_ratio)  # 0.61 < 0.9: no common factor
    np.testing.assert_allclose(dl.rho_n, 1.5 * period_ratio)
    bs = BS.params_for(model)
    np.testing.assert_allclose(bs.lambda2[:6], BS.default_params().lambda2[:6] * ratio[:6])
    assert BS.init(bs).phi.shape == (3, n)
    assert NN.params_for(seed_uvms()).k_p.shape == (9,)


def _offset_start(model, offset=0.05):
    n = model.structure.n_dof
    return State(jnp.zeros(n).at[n - model.structure.n_joints:].set(offset), jnp.zeros(n))


@pytest.mark.slow
@pytest.mark.parametrize("name", [FLOATING, FIXED])
@pytest.mark.parametrize("controller", [BS, NN, DL], ids=lambda c: c.name)
def test_tracking_error_shrinks_on_other_models(name, controller):
    """Matched nominal, joints started 0.05 rad off the hold-and-sway reference: after 0.3 s
    the joint error is below its start, nothing diverged."""
    model = load(name)
    out = closed_loop(controller, controller.params_for(model), model, model,
                      _offset_start(model), 300, decimation=100, reference=hold_and_sway(model))
    assert not bool(out.diverged)
    err = np.max(np.abs(np.asarray(out.zeta_d - out.zeta)), axis=-1)
    assert err[0] == pytest.approx(0.05)
    final = np.max(np.abs(np.asarray(hold_and_sway(model)(300, 1e-3).pos - out.final.zeta)))
    assert final < 0.5 * err[0], (err, final)


@pytest.mark.slow
def test_mismatched_default_scenario_runs_finite():
    model = load(FLOATING)
    out = closed_loop(DL, DL.params_for(model), nominal_model(model), with_plant_current(model),
                      _offset_start(model), 200, decimation=100, reference=hold_and_sway(model))
    assert not bool(out.diverged)
    assert np.all(np.isfinite(np.asarray(out.metrics.ise)))


@pytest.mark.slow
def test_vmap_over_plants_and_grad_of_ise():
    model = load(FIXED)
    ref = hold_and_sway(model)
    state0 = _offset_start(model)
    params = NN.params_for(model)
    scale = jnp.asarray([1.0, 1.3])
    plants = Model(model.structure, jax.vmap(
        lambda s: model.params.replace(mass=model.params.mass * s))(scale))

    def ise(p, plant, n_steps):
        out = closed_loop(NN, p, model, plant, state0, n_steps, reference=ref)
        return jnp.sum(out.metrics.ise)

    batch = jax.vmap(lambda plant: ise(params, plant, 20))(plants)
    one = ise(params, Model(model.structure, model.params.replace(mass=model.params.mass * 1.3)),
              20)
    np.testing.assert_allclose(batch[1], one, rtol=1e-12)
    assert batch[0] != batch[1]

    def of_kp(k):
        return ise(params.replace(k_p=params.k_p.at[0].set(k)), model, 20)

    k0, h = params.k_p[0], 1e-3
    grad = jax.grad(of_kp)(k0)
    central = (of_kp(k0 + h) - of_kp(k0 - h)) / (2 * h)
    assert np.isfinite(grad)
    np.testing.assert_allclose(grad, central, rtol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("controller", [BS, NN, DL], ids=lambda c: c.name)
def test_seed_model_reproduces_the_joint_task_ise_of_the_former_fast_path(controller):
    """The main job's joint task (``studies.joint_task``: two periods of (3.85) at 1 kHz, RK4,
    each controller's defaults), matched and with SPEC section 7's mismatch and current, on
    ``seed_model()`` and on the seed's ``UVMSParams``: the ISE per coordinate that the seed's own
    scalar fast path gave before the generic dynamics replaced it
    (``tests/data/joint_task_ise.json``, recorded at 0dcce62 by
    ``tests/data/record_joint_task_ise.py``), to 1e-10 relative (issue 15, item 5)."""
    import json
    import pathlib

    from jaxuvms.studies.joint_task import JointTaskConfig
    from jaxuvms.studies.scenarios import TASKS

    recorded = json.loads((pathlib.Path(__file__).parents[1] / "data" /
                           "joint_task_ise.json").read_text())
    config, task = JointTaskConfig(), TASKS["joint"]
    assert (config.n_steps, config.dt) == (recorded["n_steps"], recorded["dt"])
    state0 = State(task.initial_zeta(jnp.float64), jnp.zeros(9))
    params = controller.default_params()
    for mismatch in ("matched", "default"):
        for name, true in (("params", seed_uvms()), ("model", seed_model())):
            plant = with_plant_current(true, mismatch)
            res = task.run(controller, params, nominal_model(true, mismatch), plant, state0,
                           config.n_steps, config.dt, decimation=config.decimation)
            assert not bool(res.diverged), (name, mismatch)
            np.testing.assert_allclose(
                np.asarray(res.metrics.ise), recorded["ise"][f"{controller.name}/{mismatch}"],
                rtol=1e-10, atol=0, err_msg=f"{controller.name}, {mismatch}, {name}")
