"""XLA's FLOP count of the generic dynamics (``jaxuvms.dynamics.chain``) against the seed's fast
path on the seed model: a guard on the scalar form with its stage cuts. Before it the generic
forward dynamics cost 3.5x the fast path's XLA FLOPs per member (XLA:CPU recomputed small
array products inside every consumer); ``benchmarks/model_step.py`` records both
(``benchmarks/README.md``, "Generic dynamics")."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxuvms.dynamics as dyn
from jaxuvms.dynamics import chain
from jaxuvms.dynamics.model import SEED_STRUCTURE, Model, seed_model_params

BATCH = 8


def _flops_per_member(fn, model, *batched):
    """XLA's FLOP count of ``fn(model, *member)`` vmapped over ``batched``, per member."""
    compiled = jax.jit(lambda m, *b: jax.vmap(lambda *x: fn(m, *x))(*b)).lower(
        model, *batched).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) and cost else cost
    if not cost or "flops" not in cost:
        pytest.skip("this backend gives no cost analysis")
    return float(cost["flops"]) / BATCH


@pytest.mark.slow  # two compilations of a vmapped forward dynamics: 113 s at load 11, 2 cores
def test_seed_forward_dynamics_costs_at_most_the_fast_paths_flops_plus_ten_percent(rng):
    p = dyn.updated(dyn.seed_uvms(), current=[0.2, 0.0, 0.0])
    model = Model(SEED_STRUCTURE, seed_model_params(p))
    zeta = jnp.asarray(rng.uniform(-0.5, 0.5, (BATCH, 9)))
    xi = jnp.asarray(rng.normal(size=(BATCH, 9)))
    tau = jnp.asarray(rng.normal(size=(BATCH, 9)) * 5.0)
    generic = _flops_per_member(chain.forward_dynamics, model, zeta, xi, tau)
    fast = _flops_per_member(dyn.forward_dynamics, p, zeta, xi, tau)
    assert generic <= 1.1 * fast, (generic, fast)
    np.testing.assert_allclose(jax.vmap(lambda z, x, t: chain.forward_dynamics(model, z, x, t))(
        zeta, xi, tau), dyn.forward_dynamics(p, zeta, xi, tau), rtol=0, atol=1e-9)
