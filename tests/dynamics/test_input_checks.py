"""Issue 17 item 8: wrong shapes and bad step arguments are refused at trace time, naming the
argument and what it should be; vmapped, batched and differentiated calls still work."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms import dynamics as dyn
from jaxuvms.control import NN, closed_loop

P = dyn.seed_uvms()
Z = jnp.zeros(9).at[6:].set(jnp.deg2rad(jnp.array([0.0, 90.0, -30.0])))
X = jnp.full(9, 0.1)
S = dyn.State(Z, X)
BATCHED = P.replace(mass=jnp.tile(P.mass, (2, 1)))  # an ensemble passed whole, not vmapped

ZETA_SHAPE = r"zeta: expected shape \(9,\) \(x y z phi theta psi q1 q2 q3\)"
XI_SHAPE = r"xi: expected shape \(9,\) \(u v w p q r dq1 dq2 dq3\)"

# (call, the start of its error message), one per public entry point and bad argument
CASES = {
    "mass_matrix zeta": (lambda: dyn.mass_matrix(P, Z[:8]), ZETA_SHAPE + r", got \(8,\)"),
    "mass_matrix params": (lambda: dyn.mass_matrix(BATCHED, Z),
                           r"params.mass: expected shape \(4,\), got \(2, 4\)"),
    "coriolis_matrix xi": (lambda: dyn.coriolis_matrix(P, Z, X[:6]), XI_SHAPE),
    "damping zeta": (lambda: dyn.damping(P, jnp.zeros((2, 9)), X), ZETA_SHAPE),
    "restoring zeta": (lambda: dyn.restoring(P, jnp.zeros(12)), ZETA_SHAPE),
    "current_forces xi": (lambda: dyn.current_forces(P, Z, jnp.zeros(())), XI_SHAPE),
    "bias_forces zeta": (lambda: dyn.bias_forces(P, Z[:8], X), ZETA_SHAPE),
    "inverse_dynamics xi_dot": (lambda: dyn.inverse_dynamics(P, Z, X, jnp.zeros(6)),
                                r"xi_dot: expected shape \(9,\)"),
    "forward_dynamics tau": (
        lambda: dyn.forward_dynamics(P, Z, X, jnp.zeros(12).at[9:].set(1e6)),
        r"tau: expected shape \(9,\) \(6 vehicle \+ 3 joints\) or \(\.\.\., 9\), got \(12,\)"),
    "forward_dynamics zeta": (lambda: dyn.forward_dynamics(P, Z[:8], X, jnp.zeros(9)),
                              ZETA_SHAPE + r" or \(\.\.\., 9\), got \(8,\)"),
    "forward_dynamics f_ee": (lambda: dyn.forward_dynamics(P, Z, X, jnp.zeros(9), jnp.zeros(6)),
                              r"f_ee: expected shape \(3,\)"),
    "forward_dynamics params": (lambda: dyn.forward_dynamics(BATCHED, Z, X, jnp.zeros(9)),
                                r"params.mass: expected shape \(4,\)"),
    "state_derivative tau": (lambda: dyn.state_derivative(P, S, jnp.zeros(8)), r"tau: expected"),
    "step tau": (lambda: dyn.step(P, S, jnp.zeros(12)), r"tau: expected shape \(9,\)"),
    "step zeta": (lambda: dyn.step(P, dyn.State(Z[:8], X), jnp.zeros(9)), ZETA_SHAPE),
    "step dt<0": (lambda: dyn.step(P, S, jnp.zeros(9), dt=-1e-3), r"dt: must be > 0 s"),
    "step dt=0": (lambda: dyn.step(P, S, jnp.zeros(9), dt=0), r"dt: must be > 0 s, got 0"),
    "step dt=nan": (lambda: dyn.step(P, S, jnp.zeros(9), dt=float("nan")), r"dt: must be a"),
    "step dt=inf": (lambda: dyn.step(P, S, jnp.zeros(9), dt=np.inf), r"dt: must be a number"),
    "rollout n_steps<0": (lambda: dyn.rollout(P, S, jnp.zeros(9), -5),
                          r"n_steps: must be an integer >= 1, got -5"),
    "rollout n_steps=0": (lambda: dyn.rollout(P, S, jnp.zeros(9), 0), r"n_steps: must be"),
    "rollout n_steps float": (lambda: dyn.rollout(P, S, jnp.zeros(9), 2.5),
                              r"n_steps: must be an integer >= 1, got 2.5"),
    "rollout decimation=0": (lambda: dyn.rollout(P, S, jnp.zeros(9), 10, decimation=0),
                             r"decimation: must be an integer >= 1, got 0"),
    "rollout multiple": (lambda: dyn.rollout(P, S, jnp.zeros(9), 10, decimation=3),
                         r"n_steps \(10\) must be a multiple of decimation \(3\)"),
    "rollout dt": (lambda: dyn.rollout(P, S, jnp.zeros(9), 10, dt=-1e-3), r"dt: must be > 0"),
    "rollout tau": (lambda: dyn.rollout(P, S, jnp.zeros((2, 9)), 10), r"tau: expected shape"),
    "rollout state0": (lambda: dyn.rollout(P, dyn.State(Z, X[:8]), jnp.zeros(9), 10),
                       r"state0.xi: expected shape \(9,\)"),
    "rollout params": (lambda: dyn.rollout(BATCHED, S, jnp.zeros(9), 10), r"params.mass:"),
    "end_effector_position zeta": (lambda: dyn.end_effector_position(P, jnp.zeros((3, 9))),
                                   ZETA_SHAPE),
    "end_effector_jacobian zeta": (lambda: dyn.end_effector_jacobian(P, Z[:6]), ZETA_SHAPE),
    "end_effector_jacobian_dot_xi xi": (
        lambda: dyn.end_effector_jacobian_dot_xi(P, Z, X[:3]), XI_SHAPE),
    "body_jacobians q": (lambda: dyn.body_jacobians(P, Z), r"q: expected shape \(3,\)"),
    "closed_loop n_steps=0": (lambda: closed_loop(NN, NN.default_params(), P, P, S, 0),
                              r"n_steps: must be an integer >= 1, got 0"),
    "closed_loop n_steps<0": (lambda: closed_loop(NN, NN.default_params(), P, P, S, -1),
                              r"n_steps: must be an integer >= 1, got -1"),
    "closed_loop decimation": (lambda: closed_loop(NN, NN.default_params(), P, P, S, 10,
                                                   decimation=0), r"decimation: must be"),
    "closed_loop dt": (lambda: closed_loop(NN, NN.default_params(), P, P, S, 10, dt=0.0),
                       r"dt: must be > 0 s"),
    "closed_loop state0": (lambda: closed_loop(NN, NN.default_params(), P, P,
                                               dyn.State(Z[:8], X), 10), r"state0.zeta:"),
    "closed_loop plant": (lambda: closed_loop(NN, NN.default_params(), P, BATCHED, S, 10),
                          r"plant.mass: expected shape \(4,\)"),
    "closed_loop nominal": (lambda: closed_loop(NN, NN.default_params(), BATCHED, P, S, 10),
                            r"nominal.mass: expected shape \(4,\)"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_argument_is_refused_naming_it(case):
    call, message = CASES[case]
    with pytest.raises(ValueError, match="^" + message):
        call()


def test_vmapped_batched_and_differentiated_calls_pass_the_checks():
    """Traced only (``eval_shape``): under vmap the checks see one member's shapes, a batch
    (..., 9) is accepted where the function is elementwise, a traced dt is not checked."""
    states = jnp.stack([Z, Z.at[3].set(0.3), Z.at[8].set(-1.0)])
    taus = jnp.zeros((3, 9))
    vmapped = jax.eval_shape(jax.vmap(dyn.forward_dynamics, in_axes=(None, 0, None, 0)),
                             P, states, X, taus)
    batched = jax.eval_shape(dyn.forward_dynamics, P, states, jnp.zeros((3, 9)), taus)
    assert vmapped.shape == batched.shape == (3, 9)
    axes = jax.tree_util.tree_map(lambda _: None, P).replace(mass=0)
    ensemble = P.replace(mass=jnp.stack([P.mass, P.mass * 1.1]))
    assert jax.eval_shape(jax.vmap(dyn.mass_matrix, in_axes=(axes, None)),
                          ensemble, Z).shape == (2, 9, 9)
    runs = jax.eval_shape(jax.vmap(lambda p, s: dyn.rollout(p, s, jnp.zeros(9), 4),
                                   in_axes=(axes, 0)),
                          ensemble, dyn.State(states[:2], jnp.zeros((2, 9))))
    assert runs.zeta.shape == (2, 4, 9) and runs.diverged.shape == (2,)
    # a traced dt (here -1: its value is not known when traced, so it is not refused)
    jax.eval_shape(jax.grad(lambda d: dyn.step(P, S, jnp.ones(9), dt=d).zeta[0]), -1.0)
    jax.eval_shape(lambda d: dyn.rollout(P, S, jnp.zeros(9), 4, dt=d).final, -1.0)


def test_a_batch_of_states_evaluates_each_member():
    states = jnp.stack([Z, Z.at[3].set(0.3)])
    taus = jnp.stack([jnp.zeros(9), jnp.ones(9)])
    batched = dyn.forward_dynamics(P, states, jnp.broadcast_to(X, (2, 9)), taus)
    for k in range(2):
        np.testing.assert_allclose(batched[k], dyn.forward_dynamics(P, states[k], X, taus[k]),
                                   rtol=1e-12, atol=1e-12)
