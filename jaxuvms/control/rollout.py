"""Closed-loop rollout: plant (true parameters) + controller (its own nominal model) + reference.

One ``lax.scan`` at ``dt`` (1 ms by default). Step ``k`` (integer, ``t = k dt``):
  1. ``reference(k, dt)`` gives ``zeta_d`` and its derivatives;
  2. the controller maps the measured ``(zeta, xi)`` to ``tau`` and its next state;
  3. the plant advances by ``dynamics.chain.step`` with ``tau`` held over the step;
  4. the metrics of step k (error ``e_k = zeta_d(t_k) - zeta_k``, effort ``tau_k``) are added.
ISE, IAE (left Riemann sums ``sum_k e_k^2 dt``, ``sum_k |e_k| dt``, SPEC section 8), max |e| and
the RMS effort accumulate in the carry, so nothing of length ``n_steps`` is stored; samples are
kept every ``decimation`` steps (sample j is the state at step ``j * decimation`` and the input
applied there).

Plant and nominal are each the seed's ``UVMSParams`` or a ``dynamics.model.Model`` of any
structure; the plant is stepped by ``dynamics.chain.step`` (the seed's ``UVMSParams`` as the
seed model, ``model.as_model``), and what else differs (the controllers' model terms, the
outputs) is chosen by the Python type, static at trace time. Vectors have the plant's
``n_dof`` entries (9 for the seed; 6 + n for a floating base, n for a fixed one) and the
nominal's must agree.

A step whose new plant state is invalid (``state_is_valid`` with bound ``max_abs`` and the step
``dt``: NaN/Inf, beyond the bound, gimbal lock or the band near it in which one step would turn
phi or psi by more than ``kinematics.EULER_STEP_MAX``) or whose input or controller state is not
finite is rejected: the member is flagged and frozen at its last valid state, its metrics stop
accumulating, and in a vmapped batch the other members are untouched. The start is checked the
same way: a member that starts invalid is flagged at step 0 (``diverged_step`` 0, zero
metrics) and keeps ``state0``. ``checkpoint=True`` wraps the per-step and the
per-sample bodies in ``jax.checkpoint`` (two-level), so reverse-mode memory grows with
``n_steps / decimation + decimation`` carries instead of ``n_steps`` steps' residuals;
``checkpoint="sample"`` wraps the per-sample body only: reverse mode keeps one carry per
sample and, for the sample being differentiated, every step's residuals (``decimation`` of
them), and recomputes each step once instead of twice (benchmarks/README.md, "The gradient's
checkpoints").

Task space and contact (Chapter 4), both optional and static:
  ``output(plant, zeta, xi) -> y``: the tracked quantity, so that ``e = ref.pos - y`` (default:
     ``zeta``; task space: the true end-effector position, 3 entries). Metrics and the sampled
     ``zeta_d`` then have the size of ``y``, and ``ClosedLoop.y`` holds the samples of ``y``.
  ``contact(contact_params, plant, zeta, xi) -> f_ee`` (3,): an inertial force on the
     end-effector (e.g. ``dynamics.contact.end_effector_contact_force``: the seed's tip, or a
     ``Model``'s tool point), evaluated at the start of each step and held over it, like
     ``tau``; it acts on the plant through ``step(..., f_ee=...)`` (``dynamics.step`` or
     ``dynamics.chain.step``: ``J^T f_ee`` in (2.38)). Its value is the force sensor's
     measurement: a controller whose ``update`` takes a keyword ``f_contact`` receives it
     (others, e.g. BS/NN/DL, feel it only as a disturbance), and ``ClosedLoop.f_contact``
     holds its samples.
  ``error(k, dt, ref, y, f_ee) -> e``: what the metrics accumulate (default ``ref.pos - y``),
     e.g. the force task's tangential position and normal force errors
     (``jaxuvms.scenarios.force_task_error``); ``f_ee`` is ``None`` without ``contact``. The
     metrics then have the size of ``e``; the sampled ``zeta_d`` stays ``ref.pos``.
"""

from __future__ import annotations

import functools
import inspect
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxuvms.control.interface import Controller, all_finite
from jaxuvms.control.model_terms import (
    check_model,
    coordinate_meaning,
    is_model,
    n_dof,
)
from jaxuvms.control.references import joint_task, step_time
from jaxuvms.dynamics import DEFAULT_DT, State, chain, checks
from jaxuvms.dynamics.model import as_model

DEFAULT_MAX_ABS = 1e3  # bound on |zeta| and |xi| entries beyond which a member counts as diverged
CHECKPOINTS = (False, True, "sample")  # closed_loop's checkpoint: none, two-level, per sample


class Metrics(NamedTuple):
    """Per-coordinate metrics over the valid steps: (n_dof,), or the size of ``output``."""

    ise: jax.Array  # sum e^2 dt, rad^2 s or m^2 s
    iae: jax.Array  # sum |e| dt
    max_abs_error: jax.Array  # max |e|
    rms_effort: jax.Array  # sqrt(mean tau^2), N or N m


class _Accumulator(NamedTuple):
    sq_error: jax.Array
    abs_error: jax.Array
    max_abs_error: jax.Array
    sq_effort: jax.Array
    n_valid: jax.Array


class ClosedLoop(NamedTuple):
    """Result of ``closed_loop``; sampled arrays have a leading axis n_steps // decimation."""

    t: jax.Array  # (n,) s, t = k dt at each sample
    zeta: jax.Array  # (n, n_dof)
    xi: jax.Array  # (n, n_dof)
    zeta_d: jax.Array  # (n, n_dof) reference at the sample ((n, d) with an ``output`` of size d)
    tau: jax.Array  # (n, n_dof) input applied at the sample
    metrics: Metrics
    final: State
    final_controller: Any
    diverged: jax.Array  # () bool
    diverged_step: jax.Array  # () int, first rejected step (n_steps when none)
    y: Any = None  # (n, d) tracked output at the sample, when ``output`` is given
    f_contact: Any = None  # (n, 3) contact force on the end-effector, when ``contact`` is given


def _accumulate(acc: _Accumulator, e, tau, dt, valid) -> _Accumulator:
    w = jnp.where(valid, 1.0, 0.0)
    return _Accumulator(
        sq_error=acc.sq_error + w * e**2 * dt,
        abs_error=acc.abs_error + w * jnp.abs(e) * dt,
        max_abs_error=jnp.where(valid, jnp.maximum(acc.max_abs_error, jnp.abs(e)),
                                acc.max_abs_error),
        sq_effort=acc.sq_effort + w * tau**2,
        n_valid=acc.n_valid + valid.astype(acc.n_valid.dtype),
    )


def _metrics(acc: _Accumulator) -> Metrics:
    n = jnp.maximum(acc.n_valid, 1).astype(acc.sq_effort.dtype)
    return Metrics(acc.sq_error, acc.abs_error, acc.max_abs_error, jnp.sqrt(acc.sq_effort / n))


def _select(keep_new, new, old):
    return jax.tree_util.tree_map(lambda a, b: jnp.where(keep_new, a, b), new, old)


def _batched_as(tree, inputs):
    """``tree`` unchanged, every leaf batched under ``vmap`` if any leaf of ``inputs`` is.

    The scan's carry starts partly unbatched when the batch is over the plants or the gains
    (``state0``, the controller's initial state and the metrics' zeros are shared) and is
    batched after one step; ``lax.scan``'s batching rule then traces the loop body once with the
    unbatched carry, finds it batched, and traces it again, at every level of the nested scans
    (samples, steps, RK4 stages). Batched from the start, each body is batched once
    (benchmarks/trace_time.py, "forward" against "forward_unbatched"). Each leaf is
    ``where(True, leaf, witness)``: XLA folds the select and drops the witness (a sum of one
    entry of every input leaf), so nothing of it is computed."""
    entries = [jnp.ravel(x)[0] for x in jax.tree_util.tree_leaves(inputs) if jnp.size(x)]
    if not entries:
        return tree
    witness = sum(e.astype(jnp.float32) for e in entries)
    return jax.tree_util.tree_map(lambda c: jnp.where(True, c, witness.astype(c.dtype)), tree)


def closed_loop(controller: Controller, ctrl_params, nominal, plant,
                state0: State, n_steps: int, dt=DEFAULT_DT, reference=joint_task,
                decimation: int = 1, checkpoint: bool | str = False, max_abs=DEFAULT_MAX_ABS,
                method: str = "rk4", output=None, contact=None,
                contact_params=None, error=None) -> ClosedLoop:
    """Simulate ``n_steps`` steps of the closed loop (jitted); see the module docstring.

    ``nominal`` and ``plant``: each a ``UVMSParams`` or a ``Model`` (of the same ``n_dof``).

    ``controller`` (a ``Controller``), ``reference`` (``reference(k, dt) -> Reference``),
    ``n_steps``, ``decimation``, ``checkpoint`` (one of ``CHECKPOINTS``: the module docstring),
    ``method``, ``output``, ``contact`` and ``error`` are static. Differentiable in
    ``ctrl_params``, ``nominal``, ``plant``, ``state0`` and ``contact_params``; vmap it over any
    of them.

    Checked when traced, each failure a ``ValueError`` naming the argument: ``n_steps`` and
    ``decimation`` integers >= 1 with ``n_steps`` a multiple of ``decimation``; ``state0.zeta``
    and ``state0.xi`` of shape (9,) (per member under vmap); every field of ``nominal`` and
    ``plant`` of its own shape; the input ``tau`` the controller returns (9,). ``dt`` must be
    finite and > 0 when it is a Python or NumPy number; a JAX array or traced ``dt`` is not
    checked.
    """
    checks.step_size(dt)
    if checkpoint not in CHECKPOINTS:
        raise ValueError(f"checkpoint: must be one of {CHECKPOINTS}, got {checkpoint!r}")
    return _closed_loop(controller, ctrl_params, nominal, plant, state0, n_steps=n_steps, dt=dt,
                        reference=reference, decimation=decimation, checkpoint=checkpoint,
                        max_abs=max_abs, method=method, output=output, contact=contact,
                        contact_params=contact_params, error=error)


def _check_models(nominal, plant) -> None:
    """The checks of ``closed_loop``'s two models (at trace time, ``ValueError`` naming them)."""
    for name, model in (("nominal", nominal), ("plant", plant)):
        if is_model(model):
            check_model(name, model)
        else:
            checks.params(name, model)
    if n_dof(nominal) != n_dof(plant):
        raise ValueError(f"nominal: expected a model of the plant's n_dof {n_dof(plant)} "
                         f"({coordinate_meaning(plant)}), got n_dof {n_dof(nominal)}")


@functools.partial(
    jax.jit,
    static_argnames=("controller", "n_steps", "reference", "decimation", "checkpoint", "method",
                     "output", "contact", "error"),
)
def _closed_loop(controller, ctrl_params, nominal, plant, state0, n_steps, dt, reference,
                 decimation, checkpoint, max_abs, method, output, contact, contact_params,
                 error) -> ClosedLoop:
    """``closed_loop``, jitted; its argument checks run when it is traced."""
    checks.sampling(n_steps, decimation)
    _check_models(nominal, plant)
    n = n_dof(plant)
    meaning = coordinate_meaning(plant)
    checks.vector("state0.zeta", state0.zeta, n, checks.ZETA if n == 9 else meaning)
    checks.vector("state0.xi", state0.xi, n, checks.XI if n == 9 else meaning)
    dtype = state0.zeta.dtype
    dt = jnp.asarray(dt, dtype)  # t = k dt in the state's precision (float32 runs stay float32)
    zeros = jnp.zeros(n, dtype)
    measures = contact is not None and "f_contact" in inspect.signature(
        controller.update).parameters

    # the seed's UVMSParams as the seed model; converted and split once, not at every step
    plant_entries = chain.entries(as_model(plant))

    def advance(state, tau, f_ee):
        return chain.step(plant_entries, state, tau, dt, f_ee=f_ee, method=method)

    def is_valid(state):
        return chain.state_is_valid(plant_entries, state, max_abs, dt)

    def one(carry, k):
        state, cstate, acc, alive = carry
        ref = reference(k, dt)
        y = state.zeta if output is None else output(plant, state.zeta, state.xi)
        f_ee = None if contact is None else contact(contact_params, plant, state.zeta, state.xi)
        sensed = {"f_contact": f_ee} if measures else {}
        cnew, tau = controller.update(ctrl_params, cstate, nominal, state.zeta, state.xi, ref, dt,
                                      **sensed)
        checks.vector(f"tau returned by {controller.name}.update", tau, n,
                      checks.TAU if n == 9 else meaning)
        new = advance(state, tau, f_ee)
        valid = alive & is_valid(new) & all_finite((tau, cnew))
        e = ref.pos - y if error is None else error(k, dt, ref, y, f_ee)
        acc = _accumulate(acc, e, tau, dt, valid)
        carry = (_select(valid, new, state), _select(valid, cnew, cstate), acc, valid)
        return carry, (state.zeta, state.xi, ref.pos, tau,
                       None if output is None else y, f_ee)

    if checkpoint is True or (checkpoint and decimation == 1):
        one = jax.checkpoint(one)

    def block(carry, k0):
        # one program for every step of a sample, the first step's outputs kept: a sampled and
        # an unsampled copy of the step doubled what XLA compiles (benchmarks/compile_time.py)
        carry, outputs = jax.lax.scan(one, carry, k0 + jnp.arange(decimation))
        return carry, jax.tree_util.tree_map(lambda x: x[0], outputs)

    if decimation == 1:
        block = one
    elif checkpoint:
        block = jax.checkpoint(block)

    if error is None:
        shape = jax.eval_shape(reference, 0, dt).pos.shape  # shape only, no ops traced
    else:
        def first_error():
            y0 = state0.zeta if output is None else output(plant, state0.zeta, state0.xi)
            f0 = None if contact is None else contact(contact_params, plant, state0.zeta,
                                                      state0.xi)
            return error(0, dt, reference(0, dt), y0, f0)
        shape = jax.eval_shape(first_error).shape
    e0 = zeros if shape == zeros.shape else jnp.zeros(shape, dtype)
    acc0 = _Accumulator(e0, e0, e0, zeros, jnp.zeros((), jnp.int32))
    carry0 = _batched_as((state0, controller.init(ctrl_params), acc0, is_valid(state0)),
                         (ctrl_params, nominal, plant, state0, contact_params))
    k_samples = jnp.arange(n_steps // decimation) * decimation
    (final, cfinal, acc, alive), (zeta, xi, zeta_d, tau, y, f_contact) = jax.lax.scan(
        block, carry0, k_samples)
    return ClosedLoop(
        t=step_time(k_samples, dt),
        zeta=zeta, xi=xi, zeta_d=zeta_d, tau=tau,
        metrics=_metrics(acc),
        final=final,
        final_controller=cfinal,
        diverged=~alive,
        diverged_step=acc.n_valid,
        y=y,
        f_contact=f_contact,
    )
