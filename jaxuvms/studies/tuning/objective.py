"""The tuning loss (``jaxuvms.studies.tuning``'s docstring: "Loss"): the ensemble's weighted
total ISE in units of the defaults', with the divergence penalty, CVaR and the effort penalty;
the ``Problem`` it is evaluated on and its compiled forward and value-and-gradient."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.control import ALL_CONTROLLERS, nominal_model, scenario_plant, with_plant_current
from jaxuvms.studies.cluster import DEFAULT_BARRIER_TIMEOUT, Program, process_rows
from jaxuvms.studies.sweep import model_task
from jaxuvms.studies.tuning.config import TuneConfig
from jaxuvms.studies.tuning.space import (
    TRAINING_CONTROLLER,
    GainSpace,
    gain_space,
    params_from_z,
)

DIVERGED_PENALTY = 10.0  # default losses charged to a diverged member


class Problem(NamedTuple):
    """A tuning problem: everything ``objective`` needs besides z (pytree + static parts)."""

    space: GainSpace
    base: object  # the controller's default params (untuned fields)
    nominal: object
    plant: object  # batched UVMSParams, or a Model with batched parameters
    state0: object  # batched State
    ref_loss: float  # training loss of the defaults (ISE part), the loss unit
    ref_effort: np.ndarray  # (n_dof,) ensemble-mean RMS effort of the defaults
    config: TuneConfig
    contact: object = None  # the task's contact parameters (force task's plane), or None
    task: object = None  # the scenarios.Task run (make_problem: config.task, or a model's)
    sharding: object = None  # plant, state0: global arrays sharded so (a cluster), or None
    barrier_timeout: float = DEFAULT_BARRIER_TIMEOUT  # s, a cluster's wait at a program


def _member_costs(controller, task, params, problem_parts, n_steps, dt, decimation,
                  sharding=None):
    """Per member: the task's weighted total ISE (extrapolated if frozen), RMS effort (9,),
    diverged.

    ``sharding`` (a cluster's member sharding, ``studies.cluster.member_sharding``): the gains
    are first copied to every member, the copies sharded as the members, so that each member's
    cotangent of the gains stays on its device and their sum, the copies' transpose, is one
    all-reduce after the rollouts: every all-reduce of the compiled gradient is in its entry
    computation (``tests/tune/test_tune_cluster.py``). With the gains replicated, the
    partitioner is free to reduce their cotangent inside the reverse pass's loop, once per
    step, each a Gloo round trip on CPU (``docs/cluster.md``, "Tuning on a cluster")."""
    nominal, plant, state0, contact = problem_parts

    def run(prm, p, s):
        return task.run(controller, prm, nominal, p, s, n_steps, dt, contact_params=contact,
                        decimation=decimation, checkpoint=True)
    if sharding is None:
        res = jax.vmap(lambda p, s: run(params, p, s))(plant, state0)
    else:
        n = jax.tree_util.tree_leaves(state0)[0].shape[0]
        copies = jax.tree_util.tree_map(lambda x: jax.lax.with_sharding_constraint(
            jnp.broadcast_to(x, (n, *jnp.shape(x))), sharding), params)
        res = jax.vmap(run)(copies, plant, state0)
    n_valid = jnp.maximum(res.diverged_step, 1).astype(res.metrics.ise.dtype)
    ise = task.total_ise(res.metrics.ise) * (n_steps / n_valid)
    return ise, res.metrics.rms_effort, res.diverged


def ensemble_loss(ise, diverged, cvar, ref_loss):
    """Mean (or CVaR at ``cvar``: the mean of the worst ``ceil((1 - cvar) n)`` members) of the
    members' total ISE, in units of ``ref_loss``. That CVaR equals ``jaxuvms.studies.stats.cvar``
    whenever ``(1 - cvar) n`` is an integer; kept as it is so tuning's numbers stay (stats'
    docstring says why)."""
    cost = ise / ref_loss + DIVERGED_PENALTY * diverged
    if cvar > 0:
        n = cost.shape[0]
        k = max(1, int(np.ceil((1 - cvar) * n)))
        cost = jnp.sort(cost)[n - k:]
    return jnp.mean(cost)


def effort_penalty(ratio, cfg: TuneConfig, margin=None):
    """``effort_weight * sum_c huber(max(0, r_c - (1 - margin)))`` (module docstring);
    ``margin`` defaults to ``cfg.effort_margin`` (an array: the polish's, see ``polish``)."""
    margin = cfg.effort_margin if margin is None else margin
    x = jax.nn.relu(ratio - (1 - margin))
    delta = cfg.effort_smoothing
    if delta > 0:
        x = jnp.where(x < delta, 0.5 * x * x / delta, x - 0.5 * delta)
    return cfg.effort_weight * jnp.sum(x)


def objective(problem: Problem, z, controller=None, margin=None):
    """(loss, aux) at z; aux = dict(ise_loss, effort_ratio (9,), diverged fraction).
    ``margin``: the effort penalty's (default ``config.effort_margin``)."""
    cfg = problem.config
    controller = controller or ALL_CONTROLLERS[TRAINING_CONTROLLER[cfg.controller]]
    params = params_from_z(problem.space, z, problem.base)
    dt = jnp.asarray(cfg.dt, z.dtype)
    ise, effort, diverged = _member_costs(controller, problem.task, params,
                                          (problem.nominal, problem.plant, problem.state0,
                                           problem.contact),
                                          cfg.n_steps, dt, cfg.decimation, problem.sharding)
    ise_loss = ensemble_loss(ise, diverged, cfg.cvar, problem.ref_loss)
    ratio = jnp.mean(effort, axis=0) / jnp.asarray(problem.ref_effort, z.dtype)
    penalty = effort_penalty(ratio, cfg, margin)
    aux = {"ise_loss": ise_loss, "effort_ratio": ratio,
           "diverged": jnp.mean(diverged.astype(z.dtype))}
    return ise_loss + penalty, aux


def tuning_task(config: TuneConfig, model=None):
    """The ``scenarios.Task`` ``config``'s controller is tuned on: ``config.task`` on the seed,
    the joint task carried over to ``model`` (``studies.sweep.model_task``) on a ``Model``."""
    config.check_model(model)
    return config.task if model is None else model_task(model)


def make_problem(config: TuneConfig, ensemble, dtype=jnp.float64, model=None,
                 sharding=None, barrier_timeout=DEFAULT_BARRIER_TIMEOUT) -> Problem:
    """Problem on ``ensemble`` (``.plant``, ``.state0`` batched); defaults measured on it.

    ``sharding``: on a cluster, the ``studies.cluster.member_sharding`` that ``ensemble``'s
    ``plant`` and ``state0`` are global arrays of (``tuning_ensembles(..., sharding=)``); the
    defaults' loss and effort are then reduced over all processes' members by the compiled
    program, and every program on the sharded ensemble (this one, ``compiled_functions``'s)
    is a ``studies.cluster.Program``: compiled ahead, then the others met at a barrier (at
    most ``barrier_timeout`` s), then called.

    ``model``: the ``Model`` that ``config`` names (``TuneConfig.check_model``), or None for
    the seed. On a model the controller's nominal model is ``nominal_model(
    with_plant_current(model))`` and its defaults ``params_for(model)``, as ``sweep --model``
    runs them; the gain box is ``gain_space(..., model=model)`` (DL's ``mu`` capped over the
    tuning horizon, ``space``'s docstring)."""
    config.validate(held_members=None if sharding is None
                    else len(process_rows(sharding, config.members)))
    name = config.controller
    task = tuning_task(config, model)
    if model is None:
        nominal = nominal_model(scenario_plant("default", dtype), "default")
        base = ALL_CONTROLLERS[name].default_params(dtype)
    else:
        nominal = nominal_model(with_plant_current(model, "default"), "default")
        base = ALL_CONTROLLERS[name].params_for(model, dtype)
    space = gain_space(name, nominal, config.dt, model, config.duration)
    controller = ALL_CONTROLLERS[TRAINING_CONTROLLER[name]]
    contact = task.contact_params(dtype)

    def reference(plant, state0):  # the defaults' mean ISE, mean RMS effort, diverged count
        ise, effort, diverged = _member_costs(controller, task, base,
                                              (nominal, plant, state0, contact), config.n_steps,
                                              jnp.asarray(config.dt, dtype), config.decimation)
        return jnp.mean(ise), jnp.mean(effort, axis=0), jnp.sum(diverged)

    ref_ise, ref_effort, n_diverged = _on_this_process(
        Program(reference, f"tune {name} reference", _timeout(sharding, barrier_timeout))(
            ensemble.plant, ensemble.state0))
    if n_diverged:
        raise ValueError(f"ensemble: the default {name} gains diverge on "
                         f"{int(n_diverged)} training member(s); narrow the spec")
    return Problem(space, base, nominal, ensemble.plant, ensemble.state0, float(ref_ise),
                   np.asarray(ref_effort), config, contact, task, sharding, barrier_timeout)


def _timeout(sharding, barrier_timeout):
    """A ``Program``'s barrier timeout: None (no barrier) on one process."""
    return None if sharding is None else barrier_timeout


def _on_this_process(tree):
    """Replicated results of a compiled program as NumPy arrays of this process (each holds a
    copy: no communication)."""
    return jax.tree_util.tree_map(np.asarray, tree)


def problem_dtype(problem: Problem):
    return jax.tree_util.tree_leaves(problem.base)[0].dtype


def compiled_functions(problem: Problem):
    """The forward ``loss(z) -> (loss, aux)`` and ``value_and_grad`` over z, each a
    ``CompiledLoss``: compiled ahead by its ``compile(z)`` or first call, once.

    Both take ``margin=`` (default ``config.effort_margin``) as an argument of the compiled
    program, so the polish's stricter penalty reuses them without compiling again; the
    ensemble (``plant``, ``state0``) is an argument too. On a cluster (``problem.sharding``)
    z and the margin enter as host values, replicated on every process, the members stay
    sharded, the ensemble mean's all-reduce is the partitioner's, the replicated loss, aux
    and gradient come back as arrays of this process, so the optimisers run unchanged and
    identically on every process, and each program meets the others at a barrier after its
    compilation and before every call (``studies.cluster.Program``)."""
    def loss(z, m, plant, state0):
        return objective(problem._replace(plant=plant, state0=state0), z, margin=m)

    timeout = _timeout(problem.sharding, problem.barrier_timeout)
    name = f"tune {problem.config.controller}"
    return (CompiledLoss(Program(loss, f"{name} forward loss", timeout), problem),
            CompiledLoss(Program(jax.value_and_grad(loss, has_aux=True), f"{name} gradient",
                                 timeout), problem))


class CompiledLoss:
    """``f(z, margin=config.effort_margin)`` of a ``Program`` over ``(z, margin, plant,
    state0)`` on ``problem``'s ensemble (``compiled_functions``); ``compile(z)`` compiles it
    ahead and returns the seconds it took."""

    def __init__(self, program: Program, problem: Problem):
        self.program, self.problem = program, problem

    def _args(self, z, margin):
        data = (self.problem.plant, self.problem.state0)
        if self.problem.sharding is None:
            return (z, jnp.asarray(margin, z.dtype), *data)
        return (np.asarray(z), np.asarray(margin, z.dtype), *data)

    def compile(self, z) -> float:
        return self.program.compile(*self._args(z, self.problem.config.effort_margin))

    def __call__(self, z, margin=None):
        margin = self.problem.config.effort_margin if margin is None else margin
        out = self.program(*self._args(z, margin))
        if self.problem.sharding is None:
            return out
        return jax.tree_util.tree_map(jnp.asarray, _on_this_process(out))
