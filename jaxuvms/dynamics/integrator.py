"""Time stepping of (2.38): the plant state, one integrator step, and an open-loop rollout.

``zeta_dot = (J_I^b)^-1 xi`` (2.11) and ``xi_dot`` from ``forward_dynamics``. The input is held
constant over a step (zero-order hold, as a sampled controller applies it).

Two schemes, chosen by a static argument:
  ``"rk4"`` (default): classical Runge-Kutta, four dynamics evaluations per step; energy drift
     without water, gravity and input stays below 1e-9 relative over 10 s at 1 kHz.
  ``"semi_implicit_euler"``: ``xi`` first, then ``zeta`` with the new ``xi``; one evaluation
     per step, symplectic only for separable systems, so energy oscillates at O(dt).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxuvms.dynamics import checks, recursive
from jaxuvms.dynamics.params import UVMSParams
from jaxuvms.dynamics.stepping import (
    DEFAULT_DT,
    METHODS,
    Rollout,
    State,
    floating_state_is_valid,
    rk4,
    scan_rollout,
)


@jax.jit
def state_derivative(params: UVMSParams, state: State, tau, f_ee=None) -> State:
    """(zeta_dot, xi_dot)."""
    checks.inputs(params, state.zeta, state.xi, tau, f_ee)
    f_ee = None if f_ee is None else recursive.entries(f_ee)
    zeta_dot, xi_dot = recursive.derivative(params, recursive.entries(state.zeta),
                                            recursive.entries(state.xi),
                                            recursive.entries(tau), f_ee)
    return State(jnp.stack(zeta_dot, -1), jnp.stack(xi_dot, -1))


def step(params: UVMSParams, state: State, tau, dt=DEFAULT_DT, f_ee=None,
         method: str = "rk4") -> State:
    """Advance the plant by ``dt`` seconds with ``tau`` (and ``f_ee``) held constant.

    The stages work on the state's scalars (``recursive.derivative``), so under ``vmap`` the
    whole step is elementwise arithmetic over the batch. ``params``: ``UVMSParams`` or its
    ``recursive.param_entries`` (what a loop over steps passes, converted once before it).
    ``state.zeta``, ``state.xi`` and ``tau`` are (9,) or (..., 9), ``f_ee`` (3,) or (..., 3);
    other shapes raise ``ValueError`` naming the argument. ``dt`` must be finite and > 0 when
    it is a Python or NumPy number; a JAX array or traced ``dt`` is not checked.
    """
    if method not in METHODS:
        raise ValueError(f"method: must be one of {METHODS}, got {method!r}")
    checks.step_size(dt)
    return _step(params, state, tau, dt, f_ee, method)


@functools.partial(jax.jit, static_argnames=("method",))
def _step(params, state, tau, dt, f_ee, method):
    """``step``, jitted: compiled once per shape (also when called eagerly, op by op the
    scalar form would dispatch thousands of tiny operations), inlined when traced."""
    checks.inputs(params, state.zeta, state.xi, tau, f_ee)
    params = recursive.param_entries(params)  # sliced once per step, not per stage
    tau = recursive.entries(tau)
    f_ee = None if f_ee is None else recursive.entries(f_ee)
    zeta, xi = recursive.entries(state.zeta), recursive.entries(state.xi)

    def f(z, x):
        return recursive.derivative(params, z, x, tau, f_ee)

    if method == "rk4":
        y = zeta + xi

        def f_y(y_s):
            k_z, k_x = f(y_s[:9], y_s[9:])
            return list(k_z) + list(k_x)

        new = rk4(f_y, y, dt, state.xi.dtype)
        return State(jnp.stack(new[:9], -1), jnp.stack(new[9:], -1))
    # semi-implicit Euler: xi first, then zeta with the new xi
    xi_dot = f(zeta, xi)[1]
    xi_new = [x + dt * a for x, a in zip(xi, xi_dot)]
    sin, cos = recursive.trig(zeta)
    zeta_dot = recursive.coordinate_rates(xi_new, sin, cos)
    return State(jnp.stack([z + dt * r for z, r in zip(zeta, zeta_dot)], -1),
                 jnp.stack(xi_new, -1))


def rollout(params: UVMSParams, state0: State, tau, n_steps: int, dt=DEFAULT_DT,
            decimation: int = 1, method: str = "rk4") -> Rollout:
    """Open-loop simulation with a constant input ``tau`` (9,) for ``n_steps`` steps; jitted,
    with ``n_steps``, ``decimation`` and ``method`` static.

    Sample ``k`` is the state after ``(k + 1) * decimation`` steps. A member whose state is
    invalid (``state_is_valid`` with the step ``dt``: non-finite, beyond 1e6, at gimbal lock or
    in the band near it that a step cannot resolve) is flagged and keeps its last valid state,
    so in a vmapped batch it never poisons the others; the start is checked too, so a member
    that starts invalid keeps ``state0`` throughout. ``n_steps`` and ``decimation`` are integers
    >= 1, ``n_steps`` a multiple of ``decimation``; ``state0.zeta``, ``state0.xi`` and ``tau``
    have shape (9,) (one member; vmap for a batch); ``dt`` must be finite and > 0 when it is a
    Python or NumPy number (a JAX array or traced ``dt`` is not checked). Bad arguments raise
    ``ValueError`` naming them.
    """
    checks.step_size(dt)
    return _rollout(params, state0, tau, n_steps=n_steps, dt=dt, decimation=decimation,
                    method=method)


def state_is_valid(state: State, max_abs: float = 1e6, dt=None):
    """False for a diverged state: non-finite, beyond ``max_abs``, or at gimbal lock; given the
    step ``dt``, also where a step would turn phi or psi by more than ``EULER_STEP_MAX``
    (``kinematics.gimbal_lock(zeta, xi, dt)``: the band near theta = +-90 deg that the step
    cannot resolve)."""
    return floating_state_is_valid(state, max_abs, dt)


@functools.partial(jax.jit, static_argnames=("n_steps", "decimation", "method"))
def _rollout(params, state0, tau, n_steps, dt, decimation, method):
    """``rollout``, jitted; the shape and static-argument checks run when it is traced."""
    checks.sampling(n_steps, decimation)
    checks.params("params", params)
    checks.state("state0", state0)
    checks.vector("tau", tau, 9, checks.TAU)

    entries = recursive.param_entries(params)  # sliced once, not at every step
    return scan_rollout(lambda state: step(entries, state, tau, dt, method=method),
                        lambda state: state_is_valid(state, dt=dt), state0, n_steps, decimation)


