"""The closed loop's and RK4's scan carries are batched from the start under vmap
(``rollout._batched_as``, ``stepping.rk4``), so that ``lax.scan``'s batching rule batches each
body once (the trace time: benchmarks/trace_time.py); the values are unchanged."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.control.rollout import _batched_as
from jaxuvms.dynamics.stepping import rk4


def _tree():
    return (jnp.arange(3.0), {"n": jnp.asarray(2, jnp.int32), "ok": jnp.asarray(True)})


def test_batched_as_keeps_the_values_and_takes_the_batch_of_any_input():
    inputs = (jnp.ones(2), None, jnp.zeros((0,)), 4.0)
    out = jax.vmap(lambda x: _batched_as(_tree(), (x, inputs)))(jnp.arange(5.0))
    for leaf, given in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(_tree())):
        assert leaf.shape == (5, *given.shape) and leaf.dtype == given.dtype
        np.testing.assert_array_equal(leaf, np.broadcast_to(given, leaf.shape))


def test_batched_as_without_a_batched_input_leaves_the_tree_as_it_is():
    out = _batched_as(_tree(), (jnp.ones(2), {"k": 3.0}))
    for leaf, given in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(_tree())):
        assert leaf.shape == given.shape
        np.testing.assert_array_equal(leaf, given)
    tree = _tree()
    assert _batched_as(tree, (None, jnp.zeros((0,)))) is tree  # no entry to take a batch from


def test_rk4_under_vmap_equals_each_member_alone():
    def step(a, y0):  # y' = -a y: one RK4 step, exact to the 4th order term
        return rk4(lambda y: [-a * y[0], a * y[0] - y[1]], [y0, 2.0 * y0], 0.1, jnp.float64)

    a = jnp.asarray([0.5, 1.0, 2.0])
    y0 = jnp.asarray([1.0, -1.0, 3.0])
    batched = jax.vmap(step)(a, y0)
    for i in range(3):
        alone = step(a[i], y0[i])
        np.testing.assert_array_equal([b[i] for b in batched], alone)
    h = 0.1 * a
    np.testing.assert_allclose(batched[0], y0 * (1 - h + h**2 / 2 - h**3 / 6 + h**4 / 24),
                               rtol=1e-15)
