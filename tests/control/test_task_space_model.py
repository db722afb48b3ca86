"""The task-space controllers TS, TS_PRINTED, TS_JT and the force controller FC on any Model
(issue 15): on ``seed_model()`` they equal the seed's ``UVMSParams`` path (its end-effector
terms and M from the Jacobian path of ``dynamics``); on
bluerov2-alpha5 TS tracks a reachable end-effector reference and FC presses on a compliant
plane; a model without an arm is refused naming it; ``params_for``'s rule. Closed loops on a
Model compile for about a minute on a loaded 2-core CPU, so they are ``slow``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms import dynamics as dyn
from jaxuvms.control import force, references, task_space
from jaxuvms.control.references import (
    FORCE_TASK_INITIAL_Q,
    TRIANGLE_TASK_INITIAL_Q,
    force_task_approach,
    task_initial_zeta,
    triangle_task,
)
from jaxuvms.control.rollout import closed_loop
from jaxuvms.dynamics import State, chain, model_io, seed_model
from jaxuvms.dynamics.contact import end_effector_contact_force, plane_contact
from jaxuvms.dynamics.model import Model, Structure, model_params

VARIANTS = (task_space.TS, task_space.TS_PRINTED, task_space.TS_JT)
ALPHA_Q0 = (0.5, 1.0, 1.5, 0.5)  # rad: a bent Alpha 5, inside its joint limits


def _one_sample(nominal, zeta, xi, f_contact):
    """tau and the next controller state of the three TS variants and FC at one sample."""
    ts, fc = task_space.TS.params_for(nominal), force.FC.params_for(nominal)
    return _one_sample_jit(ts, fc, nominal, zeta, xi, f_contact)


@jax.jit
def _one_sample_jit(ts, fc, nominal, zeta, xi, f_contact):
    ref = triangle_task(1234, 1e-3)
    out = []
    for c in VARIANTS:
        state = c.init(ts).replace(int_e=jnp.asarray([0.01, -0.02, 0.005]))
        out.append(c.update(ts, state, nominal, zeta, xi, ref, 1e-3))
    out.append(force.FC.update(fc, force.FC.init(fc), nominal, zeta, xi, ref, 1e-3,
                               f_contact=f_contact))
    return out


@jax.jit
def _terms_and_maps(nominal, zeta, xi):
    terms = task_space.task_space_terms(nominal, zeta, xi)
    accel = jnp.asarray([0.3, -0.2, 0.5])
    return terms, [task_space.map_to_joint_space(m, 20.0, terms, accel)
                   for m in task_space.MAPPINGS]


@pytest.mark.slow
def test_seed_model_task_space_terms_and_mappings_equal_the_seed(rng):
    """x_e, J xi, J, J_dot xi, M, H, M^-1 J^T, Lambda and the three mappings' tau on
    ``seed_model()`` equal the seed's ``UVMSParams`` path (the Jacobian path's) to 1e-10
    (relative). Slow: the
    two models' M and H compile for about 30 s on a loaded 2-core CPU."""
    zeta = np.asarray(task_initial_zeta(TRIANGLE_TASK_INITIAL_Q)) + rng.normal(size=9) * 0.05
    xi = rng.normal(size=9) * 0.1
    ours = _terms_and_maps(seed_model(), jnp.asarray(zeta), jnp.asarray(xi))
    seed = _terms_and_maps(dyn.seed_uvms(), jnp.asarray(zeta), jnp.asarray(xi))
    for a, b in zip(jax.tree_util.tree_leaves(ours), jax.tree_util.tree_leaves(seed)):
        np.testing.assert_allclose(a, b, atol=1e-10 * max(1.0, np.abs(b).max()), rtol=0)
    assert np.abs(ours[1][0]).max() > 1.0  # a real torque, not zeros


@pytest.mark.slow
def test_seed_model_task_space_and_force_laws_equal_the_seed(rng):
    """One sample of TS, TS_PRINTED, TS_JT and FC (in contact): tau and the next controller
    state on ``seed_model()`` equal those on the seed's ``UVMSParams`` to 1e-10."""
    zeta = np.asarray(task_initial_zeta(TRIANGLE_TASK_INITIAL_Q))
    zeta = zeta + rng.normal(size=9) * 0.05
    xi = rng.normal(size=9) * 0.1
    f = jnp.asarray([0.0, 0.0, 150.0])
    ours = _one_sample(seed_model(), jnp.asarray(zeta), jnp.asarray(xi), f)
    seed = _one_sample(dyn.seed_uvms(), jnp.asarray(zeta), jnp.asarray(xi), f)
    for a, b in zip(jax.tree_util.tree_leaves(ours), jax.tree_util.tree_leaves(seed)):
        np.testing.assert_allclose(a, b, atol=1e-10 * max(1.0, np.abs(b).max()), rtol=0)
    assert np.abs(ours[0][1]).max() > 1.0  # a real torque, not zeros


def test_params_for_rule():
    """TS: the seed's gains on every model, and the null-space posture stiffness K_0 =
    k_xi^2/4 per coordinate; FC: f_d scaled by the total mass and the force gains by its
    inverse; the seed's UVMSParams get default_params (K_0 = 0)."""
    m = model_io.load("bluerov2-alpha5")
    ts, seed_ts = task_space.TS.params_for(m), task_space.default_params()
    np.testing.assert_array_equal(ts.k_0, np.full(10, 100.0))
    np.testing.assert_array_equal(seed_ts.k_0, np.zeros(9))
    np.testing.assert_array_equal(task_space.TS.params_for(dyn.seed_uvms()).k_0, np.zeros(9))
    for a, b in zip(jax.tree_util.tree_leaves(ts.replace(k_0=seed_ts.k_0)),
                    jax.tree_util.tree_leaves(seed_ts)):
        np.testing.assert_array_equal(a, b)
    fc, seed_fc = force.FC.params_for(m), force.default_params()
    for name in ("normal", "stiffness"):
        np.testing.assert_array_equal(getattr(fc, name), getattr(seed_fc, name))
    ratio = float(np.sum(m.params.mass)) / 225.0
    np.testing.assert_allclose(fc.f_d, np.asarray(seed_fc.f_d) * ratio, rtol=1e-12)
    assert 10.0 < float(fc.f_d[2]) < 16.0
    for name in ("k_fp", "k_fv", "k_fi"):  # K_f f_d, the acceleration at a relative error, kept
        np.testing.assert_allclose(getattr(fc, name), getattr(seed_fc, name) / ratio,
                                   rtol=1e-12)
    np.testing.assert_allclose(fc.k_fp * fc.f_d[2], seed_fc.k_fp * seed_fc.f_d[2], rtol=1e-12)
    fc_seed_model = force.FC.params_for(seed_model())
    for name in ("k_fp", "k_fv", "k_fi"):
        np.testing.assert_array_equal(getattr(fc_seed_model, name), getattr(seed_fc, name))
    np.testing.assert_array_equal(force.FC.params_for(seed_model()).f_d, seed_fc.f_d)
    np.testing.assert_array_equal(force.FC.params_for(dyn.seed_uvms()).f_d, seed_fc.f_d)


def _vehicle_alone():
    st = Structure("lonely-rov", "floating", ("vehicle",), (), (), ("none",), (None,))
    return Model(st, model_params(st, mass=[10.0], inertia=[np.eye(3)]))


def test_a_model_without_an_arm_is_refused_naming_it():
    vehicle = _vehicle_alone()
    for c in VARIANTS + (force.FC,):
        with pytest.raises(ValueError, match="lonely-rov.*no joints"):
            c.params_for(vehicle)
    p = task_space.default_params()
    z = jnp.zeros(6)
    with pytest.raises(ValueError, match="nominal: model 'lonely-rov' has no joints"):
        task_space.TS.update(p, task_space.init(p), vehicle, z, z, triangle_task(0, 1e-3),
                             1e-3)


def test_a_fixed_base_with_two_joints_to_the_tool_is_refused():
    from jaxuvms.dynamics.model import Joint

    joints = (Joint("a", "revolute", (0.0, 0.0, 1.0)), Joint("b", "revolute", (0.0, 1.0, 0.0)))
    st = Structure("two-link", "fixed", ("w", "l1", "l2"), joints, (0, 1), ("none",) * 3,
                   (None,) * 3)
    m = Model(st, model_params(st, mass=[0, 1, 1], inertia=[np.zeros((3, 3))] + [np.eye(3)] * 2))
    with pytest.raises(ValueError, match="two-link.*fixed base and 2 joint"):
        task_space.TS.params_for(m)


def test_contact_force_acts_at_a_models_tool_point():
    """``end_effector_contact_force`` on a Model: ``k d n`` at its tool point."""
    m = model_io.load("bluerov2-alpha5")
    zeta = jnp.asarray(np.concatenate([np.zeros(6), ALPHA_Q0]))
    x = np.asarray(chain.end_effector_position(m, zeta))
    plane = plane_contact(point=x + np.array([0.0, 0.0, 0.003]))  # tool 3 mm into the plane
    np.testing.assert_allclose(end_effector_contact_force(plane, m, zeta), [0.0, 0.0, 30.0],
                               rtol=1e-9)
    away = plane_contact(point=x - np.array([0.0, 0.0, 0.003]))
    np.testing.assert_array_equal(end_effector_contact_force(away, m, zeta), 0.0)


def test_end_effector_path_starts_on_the_tool_and_refuses_bad_input():
    m = model_io.load("bluerov2-alpha5")
    zeta0 = np.concatenate([np.zeros(6), ALPHA_Q0])
    ref = references.end_effector_path(m, zeta0, [[0.0, 0.03, 0.0]], 1.0)
    hash(ref)
    r0 = ref(0, 1e-3)
    np.testing.assert_allclose(r0.pos, chain.end_effector_position(m, jnp.asarray(zeta0)),
                               atol=1e-15)
    np.testing.assert_array_equal(r0.vel, 0.0)
    np.testing.assert_allclose(ref(1000, 1e-3).pos - r0.pos, [0.0, 0.03, 0.0], atol=1e-12)
    with pytest.raises(ValueError, match="zeta0"):
        references.end_effector_path(m, np.zeros(9), [[0.0, 0.0, 0.1]], 1.0)
    with pytest.raises(ValueError, match="offsets"):
        references.end_effector_path(m, zeta0, [0.0, 0.0, 0.1], 1.0)
    with pytest.raises(ValueError, match="segment"):
        references.end_effector_path(m, zeta0, [[0.0, 0.0, 0.1]], 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("controller", VARIANTS, ids=lambda c: c.name)
def test_seed_model_task_space_closed_loop_equals_the_seed(controller):
    """The triangle task's first 0.3 s: trajectory and input on seed_model() (nominal and
    plant) equal the seed's ``UVMSParams`` path to 1e-10."""
    zeta0 = task_initial_zeta(TRIANGLE_TASK_INITIAL_Q)
    state0 = State(zeta0, jnp.zeros(9))
    kw = dict(reference=triangle_task, decimation=10, output=task_space.end_effector_output)
    p = controller.params_for(seed_model())
    ours = closed_loop(controller, p, seed_model(), seed_model(), state0, 300, **kw)
    seed = closed_loop(controller, p, dyn.seed_uvms(), dyn.seed_uvms(), state0, 300, **kw)
    for name in ("zeta", "xi", "tau", "y"):
        np.testing.assert_allclose(getattr(ours, name), getattr(seed, name), atol=1e-10,
                                   rtol=0)
    assert not bool(ours.diverged)


@pytest.mark.slow
def test_seed_model_force_closed_loop_equals_the_seed():
    """FC on the force task's approach with the plane 0.5 mm above the start (contact near
    0.55 s, 0.8 s simulated): seed_model() plant and nominal equal the seed's to 1e-9 in
    state, tau and force."""
    zeta0 = task_initial_zeta(FORCE_TASK_INITIAL_Q)
    x0 = np.asarray(dyn.end_effector_position(dyn.seed_uvms(), zeta0))
    plane = plane_contact(point=x0 - np.array([0.0, 0.0, 0.0005]))
    kw = dict(reference=force_task_approach, decimation=10,
              output=task_space.end_effector_output, contact=end_effector_contact_force,
              contact_params=plane)
    p = force.FC.params_for(seed_model())
    state0 = State(zeta0, jnp.zeros(9))
    ours = closed_loop(force.FC, p, seed_model(), seed_model(), state0, 800, **kw)
    seed = closed_loop(force.FC, p, dyn.seed_uvms(), dyn.seed_uvms(), state0, 800, **kw)
    assert float(ours.final_controller.in_contact) == 1.0
    assert np.asarray(ours.f_contact)[-1, 2] > 1.0
    for name in ("zeta", "xi", "tau", "f_contact"):
        np.testing.assert_allclose(getattr(ours, name), getattr(seed, name),
                                   atol=1e-9 * max(1.0, np.abs(getattr(seed, name)).max()),
                                   rtol=0)


@pytest.mark.slow
def test_ts_tracks_a_reachable_reference_on_bluerov2_alpha5():
    """TS (params_for) on BlueROV2 + Alpha 5, nominal = plant: the tool starts 17 mm off a
    reference of two 3-cm legs (1 s each, then held); after 5 s the error is below a fifth of
    the start's, everything finite."""
    m = model_io.load("bluerov2-alpha5")
    zeta0 = np.concatenate([np.zeros(6), ALPHA_Q0])
    ref = references.end_effector_path(m, zeta0, [[0.0, 0.03, 0.0], [0.03, 0.03, 0.02]], 1.0)
    start = zeta0.copy()
    start[6:] += 0.05
    out = closed_loop(task_space.TS, task_space.TS.params_for(m), m, m,
                      State(jnp.asarray(start), jnp.zeros(10)), 5000, reference=ref,
                      decimation=100, output=task_space.end_effector_output)
    err = np.linalg.norm(np.asarray(out.zeta_d) - np.asarray(out.y), axis=1)
    assert not bool(out.diverged) and np.all(np.isfinite(np.asarray(out.tau)))
    assert err[0] > 0.01
    assert err[-1] < 0.2 * err[0], err


@pytest.mark.slow
def test_fc_presses_on_the_plane_with_a_model_plant():
    """FC (params_for: f_d = 13.1 N) on BlueROV2 + Alpha 5 against a plane 1 cm above the
    tool, approached in 1 s: contact is detected, the plant feels the force (it acts through
    chain.step), and after 5 s the normal force is within 10% of f_d."""
    m = model_io.load("bluerov2-alpha5")
    zeta0 = np.concatenate([np.zeros(6), ALPHA_Q0])
    x0 = np.asarray(chain.end_effector_position(m, jnp.asarray(zeta0)))
    plane = plane_contact(point=x0 - np.array([0.0, 0.0, 0.01]))
    ref = references.EndEffectorPath((tuple(x0), tuple(x0 - np.array([0.0, 0.0, 0.011]))), 1.0)
    p = force.FC.params_for(m)
    out = closed_loop(force.FC, p, m, m, State(jnp.asarray(zeta0), jnp.zeros(10)), 5000,
                      reference=ref, decimation=250, output=task_space.end_effector_output,
                      contact=end_effector_contact_force, contact_params=plane)
    f = np.asarray(out.f_contact)[:, 2]
    assert not bool(out.diverged)
    assert float(out.final_controller.in_contact) == 1.0
    assert f[0] == 0.0 and f.max() > 0.5 * float(p.f_d[2])
    np.testing.assert_allclose(f[-1], float(p.f_d[2]), rtol=0.1)
