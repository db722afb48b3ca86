"""Time stepping of the seed's ``UVMSParams``: ``state_derivative``, ``step``, ``rollout``.

The dissertation's UVMS is one model among others (``model.SEED_STRUCTURE``): these entry
points take its parameters ``UVMSParams``, convert them to that model's ``ModelParams``
(``model.seed_model_params``, differentiable and batchable like every field) and run the
generic dynamics ``chain`` on it, so the seed and any other model share one implementation
(RNEA and CRBA in scalar form; ``chain``'s docstring). What they add to ``chain``'s functions
is the seed's calling convention: states (9,) or with leading batch axes (..., 9) evaluated
elementwise with shared parameters, and the argument checks of ``checks`` naming the seed's
coordinates. The schemes (``"rk4"``, ``"semi_implicit_euler"``), ``State`` and ``Rollout``
are ``stepping``'s.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from jaxuvms.dynamics import chain, checks
from jaxuvms.dynamics.model import as_model
from jaxuvms.dynamics.params import UVMSParams
from jaxuvms.dynamics.stepping import (
    DEFAULT_DT,
    METHODS,
    Rollout,
    State,
    floating_state_is_valid as state_is_valid,  # the seed's base floats
    scan_rollout,
)

__all__ = ["DEFAULT_DT", "METHODS", "Rollout", "State", "rollout", "state_derivative",
           "state_is_valid", "step"]


def _members(fn, params, zeta, xi, tau, f_ee):
    """``fn(model, zeta, xi, tau, f_ee)`` of one member, over the leading batch axes of the
    (..., 9) arguments (broadcast against each other), with ``params`` shared."""
    model = as_model(params)
    if f_ee is None:
        return jnp.vectorize(lambda z, x, t: fn(model, z, x, t, None),
                             signature="(n),(n),(n)->(n),(n)")(zeta, xi, tau)
    return jnp.vectorize(lambda z, x, t, f: fn(model, z, x, t, f),
                         signature="(n),(n),(n),(k)->(n),(n)")(zeta, xi, tau, f_ee)


def _derivative(model, zeta, xi, tau, f_ee):
    out = chain.state_derivative(model, State(zeta, xi), tau, f_ee)
    return out.zeta, out.xi


@jax.jit
def state_derivative(params: UVMSParams, state: State, tau, f_ee=None) -> State:
    """``(zeta_dot, xi_dot)`` of (2.11) and (2.38), ``f_ee`` an optional inertial force (3,)
    on the end-effector; arguments (9,) or (..., 9) (``f_ee`` (..., 3))."""
    checks.inputs(params, state.zeta, state.xi, tau, f_ee)
    return State(*_members(_derivative, params, state.zeta, state.xi, tau, f_ee))


def step(params: UVMSParams, state: State, tau, dt=DEFAULT_DT, f_ee=None,
         method: str = "rk4") -> State:
    """Advance the plant by ``dt`` seconds with ``tau`` (and ``f_ee``) held constant
    (``chain.step`` on the seed model). ``params``: ``UVMSParams``, or the seed ``Model`` of
    ``model.as_model`` (what a loop over steps passes, converted once before it).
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
    """``step``, jitted: compiled once per shape, inlined when traced."""
    checks.inputs(params, state.zeta, state.xi, tau, f_ee)

    def one(model, zeta, xi, tau, f_ee):
        new = chain.step(model, State(zeta, xi), tau, dt, f_ee=f_ee, method=method)
        return new.zeta, new.xi

    return State(*_members(one, params, state.zeta, state.xi, tau, f_ee))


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
    if method not in METHODS:
        raise ValueError(f"method: must be one of {METHODS}, got {method!r}")
    checks.step_size(dt)
    return _rollout(params, state0, tau, n_steps=n_steps, dt=dt, decimation=decimation,
                    method=method)


@functools.partial(jax.jit, static_argnames=("n_steps", "decimation", "method"))
def _rollout(params, state0, tau, n_steps, dt, decimation, method):
    """``rollout``, jitted; the shape and static-argument checks run when it is traced."""
    checks.sampling(n_steps, decimation)
    checks.params("params", params)
    checks.state("state0", state0)
    checks.vector("tau", tau, 9, checks.TAU)
    model = chain.entries(as_model(params))  # converted and split once, not at every step
    return scan_rollout(lambda state: chain.step(model, state, tau, dt, method=method),
                        lambda state: state_is_valid(state, dt=dt), state0, n_steps, decimation)
