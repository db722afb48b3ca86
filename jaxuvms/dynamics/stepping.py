"""Time stepping of (2.38) for any model: the plant state, the two schemes, the rollout scan.

``zeta_dot`` from (2.11) and ``xi_dot`` from the forward dynamics; the input is held constant
over a step (zero-order hold, as a sampled controller applies it). Two schemes, chosen by a
static argument (``chain.step``; ``integrator.step`` for the seed's ``UVMSParams``):
  ``"rk4"`` (default): classical Runge-Kutta, four dynamics evaluations per step; energy drift
     without water, gravity and input stays below 1e-9 relative over 10 s at 1 kHz.
  ``"semi_implicit_euler"``: ``xi`` first, then ``zeta`` with the new ``xi``; one evaluation
     per step, symplectic only for separable systems, so energy oscillates at O(dt).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxuvms.dynamics.kinematics import gimbal_lock

DEFAULT_DT = 1e-3  # s, the dissertation's 1 kHz
METHODS = ("rk4", "semi_implicit_euler")


class State(NamedTuple):
    """Plant state: ``zeta`` (n_dof,) positions/angles, ``xi`` (n_dof,) body-frame velocities
    and joint rates (9 each for the seed)."""

    zeta: jax.Array
    xi: jax.Array


def rk4(f, y, dt, dtype):
    """One classical Runge-Kutta step of ``y_dot = f(y)``, ``y`` any pytree (``chain.step``
    passes the state's list of scalars), ``dtype`` the precision of the stage coefficients.

    The four stages run as a ``lax.scan`` (one compiled dynamics evaluation, stage results
    materialised between evaluations); unrolled, XLA compiles for many minutes.
    """
    offsets = jnp.asarray([0.0, 0.5, 0.5, 1.0], dtype) * dt
    weights = jnp.asarray([1.0, 2.0, 2.0, 1.0], dtype)
    tree = jax.tree_util.tree_map

    def stage(carry, coef):
        k_prev, acc = carry
        offset, weight = coef
        k = f(tree(lambda yk, kk: yk + offset * kk, y, k_prev))
        return (k, tree(lambda a, kk: a + weight * kk, acc, k)), None

    # zeros batched wherever y is under vmap (jnp.zeros_like's are not): otherwise the scan's
    # batching rule traces the stage once with an unbatched carry and again with it batched
    zeros = tree(lambda v: jnp.where(True, jnp.zeros((), v.dtype), v), y)
    (_, acc), _ = jax.lax.scan(stage, (zeros, zeros), (offsets, weights))
    return tree(lambda yk, a: yk + dt / 6.0 * a, y, acc)


def floating_state_is_valid(state: State, max_abs: float = 1e6, dt=None):
    """False for a diverged state of a floating base (``zeta[3:6]`` its Euler angles):
    non-finite, beyond ``max_abs``, or at gimbal lock; given the
    step ``dt``, also where a step would turn phi or psi by more than ``EULER_STEP_MAX``
    (``kinematics.gimbal_lock(zeta, xi, dt)``: the band near theta = +-90 deg that the step
    cannot resolve)."""
    finite = jnp.all(jnp.isfinite(state.zeta)) & jnp.all(jnp.isfinite(state.xi))
    bounded = (jnp.max(jnp.abs(state.zeta)) < max_abs) & (jnp.max(jnp.abs(state.xi)) < max_abs)
    return finite & bounded & ~gimbal_lock(state.zeta, state.xi, dt)


class Rollout(NamedTuple):
    """Result of a rollout (``chain.rollout``, ``integrator.rollout``): samples every
    ``decimation`` steps, and a divergence flag."""

    zeta: jax.Array  # (n_samples, n_dof)
    xi: jax.Array  # (n_samples, n_dof)
    final: State
    diverged: jax.Array  # () bool; the state is frozen at the last valid value from then on


def scan_rollout(advance, is_valid, state0: State, n_steps: int, decimation: int) -> Rollout:
    """The open-loop scan of ``chain.rollout`` (and of the seed's ``integrator.rollout``):
    ``advance(state)`` one step, ``is_valid(state)`` the divergence test; an invalid member keeps
    its last valid state."""

    def one(carry, _):
        state, diverged = carry
        new = advance(state)
        bad = diverged | ~is_valid(new)
        state = jax.tree_util.tree_map(lambda old, nw: jnp.where(bad, old, nw), state, new)
        return (state, bad), None

    def block(carry, _):
        carry, _ = jax.lax.scan(one, carry, None, length=decimation)
        return carry, carry[0]

    (final, diverged), samples = jax.lax.scan(
        block, (state0, ~is_valid(state0)), None, length=n_steps // decimation
    )
    return Rollout(samples.zeta, samples.xi, final, diverged)
