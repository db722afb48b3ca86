"""XLA's FLOP count of the generic dynamics (``jaxuvms.dynamics.chain``) on the seed model: a
guard on the scalar form with its stage cuts. Before them the generic forward dynamics cost
3.5x the XLA FLOPs per member of the seed's own scalar fast path (XLA:CPU recomputed small
array products inside every consumer); that fast path, since replaced by ``chain``, counted
10 000 FLOPs per member at one member and 9 572 at 64 (``python benchmarks/model_step.py
--quick --max-n 0`` at 0dcce62, ``benchmarks/results/model_step_1core_0dcce62.json``), which
is the budget here (``benchmarks/README.md``, "Generic dynamics")."""

import jax
import jax.numpy as jnp
import pytest

import jaxuvms.dynamics as dyn
from jaxuvms.dynamics import chain
from jaxuvms.dynamics.model import SEED_STRUCTURE, Model, seed_model_params

BATCH = 8
FAST_PATH_FLOPS = 10_000  # per member, the retired fast path's forward dynamics


def _flops_per_member(fn, model, *batched):
    """XLA's FLOP count of ``fn(model, *member)`` vmapped over ``batched``, per member."""
    compiled = jax.jit(lambda m, *b: jax.vmap(lambda *x: fn(m, *x))(*b)).lower(
        model, *batched).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) and cost else cost
    if not cost or "flops" not in cost:
        pytest.skip("this backend gives no cost analysis")
    return float(cost["flops"]) / BATCH


@pytest.mark.slow  # a compilation of a vmapped forward dynamics: about 60 s on a loaded core
def test_seed_forward_dynamics_costs_at_most_the_former_fast_paths_flops_plus_ten_percent(rng):
    p = dyn.updated(dyn.seed_uvms(), current=[0.2, 0.0, 0.0])
    model = Model(SEED_STRUCTURE, seed_model_params(p))
    zeta = jnp.asarray(rng.uniform(-0.5, 0.5, (BATCH, 9)))
    xi = jnp.asarray(rng.normal(size=(BATCH, 9)))
    tau = jnp.asarray(rng.normal(size=(BATCH, 9)) * 5.0)
    generic = _flops_per_member(chain.forward_dynamics, model, zeta, xi, tau)
    assert generic <= 1.1 * FAST_PATH_FLOPS, generic
