"""One tuning run, stage by stage: problem -> cost -> optimise -> evaluate -> polish
(``tune_controller``), for every configuration of a run (``run_tune``), on the seed or on any
``Model`` (``model=``: its ensembles, nominal model, defaults and task as ``sweep --model``
has them; the configurations name it, ``TuneConfig.model``)."""

from __future__ import annotations

import time
from dataclasses import asdict
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from jaxuvms.studies.tuning.accounting import (
    best_iterate,
    equivalents_to_reach,
    measure_cost_ratio,
    method_curve,
    method_losses,
    method_spent,
)
from jaxuvms.studies.cluster import DEFAULT_BARRIER_TIMEOUT
from jaxuvms.studies.progress import note
from jaxuvms.studies.tuning.config import EFFORT_RTOL, TuneConfig
from jaxuvms.studies.tuning.evaluation import evaluate, problem_dtype_of, tuning_ensembles
from jaxuvms.studies.constants import COORDINATES
from jaxuvms.studies.models import coordinates
from jaxuvms.studies.tuning.objective import compiled_functions, make_problem, problem_dtype
from jaxuvms.studies.tuning.optimizers import polish, run_adam, run_cmaes, run_lbfgs
from jaxuvms.studies.tuning.space import TRAINING_CONTROLLER, params_from_z, z_from_params
from jaxuvms.studies.tuning.state import check_resume, state_path


def tune_controller(config: TuneConfig, train, held_out, out: Path, resume=False,
                    log=True, model=None, sharding=None,
                    barrier_timeout=DEFAULT_BARRIER_TIMEOUT) -> dict:
    """Adam and CMA-ES for ``config.controller`` on ``train``; before/after on ``held_out``.
    ``model``: the ``Model`` that ``config`` names (None: the seed). ``sharding``: on a
    cluster, the ``studies.cluster.member_sharding`` of ``train``'s global arrays
    (``tuning_ensembles``); every process then runs this same function to the same result,
    waiting at most ``barrier_timeout`` s for the others at each program on that ensemble
    (``studies.cluster.Program``)."""
    out.mkdir(parents=True, exist_ok=True)
    name = config.controller
    start = time.perf_counter()
    problem = make_problem(config, train, problem_dtype_of(train), model, sharding,
                           barrier_timeout)
    task = problem.task
    fwd, grad = compiled_functions(problem)
    dtype = problem_dtype(problem)
    z0 = jnp.asarray(z_from_params(problem.space, problem.base), dtype)
    cost = measure_cost_ratio(fwd, grad, z0, name=name, log=log)
    ratio = cost["grad_cost_ratio"]
    note(f"[tune {name}] forward {cost['forward_s']:.3g} s, gradient {cost['gradient_s']:.3g}"
         f" s: one gradient = {ratio:.2f} rollout equivalents (compile "
         f"{cost['forward_compile_s']:.0f} + {cost['gradient_compile_s']:.0f} s)", log)
    runners = {"adam": run_adam, "lbfgs": run_lbfgs}
    hists = {m: runners[m](problem, grad, fwd, state_path(out, name, m), resume, log)
             for m in config.methods}
    spent = {m: float(method_spent(m, h, ratio)) for m, h in hists.items()}
    budget = max(spent.values()) if config.cmaes_budget is None else config.cmaes_budget
    cmaes = (run_cmaes(problem, fwd, budget, state_path(out, name, "cmaes"), resume, log)
             if budget > 0 else None)
    best_z = {m: best_iterate(m, h) for m, h in hists.items()}
    finals = {m: float(np.nanmin(method_losses(m, h))) for m, h in hists.items()}
    tuned_method = min(finals, key=finals.get)  # lowest training loss (held-out not looked at)
    evals = {"default": evaluate(name, problem.base, problem.nominal, held_out, config, task)}
    for m in hists:
        evals[m] = evaluate(name, params_from_z(problem.space, jnp.asarray(best_z[m], dtype),
                                                problem.base), problem.nominal, held_out, config,
                            task)
    comparison = {"cmaes": None, "methods": {
        m: {"final_loss": finals[m], "equivalents": spent[m]} for m in hists}}
    if cmaes is not None and len(cmaes["best_loss"]):
        cma_params = params_from_z(problem.space, jnp.asarray(cmaes["best_z"][-1], dtype),
                                   problem.base)
        evals["cmaes"] = evaluate(name, cma_params, problem.nominal, held_out, config, task)
        target = float(cmaes["best_loss"][-1])
        cma_total = float(cmaes["evaluations"][-1])
        default_loss = float(fwd(z0)[0])  # 1 unless effort_margin > 0 (then + the penalty)
        comparison["cmaes"] = {"final_loss": target, "equivalents": cma_total,
                               "default_loss": default_loss,
                               "improved_on_defaults": target < default_loss}
        for m, h in hists.items():
            reach = equivalents_to_reach(*method_curve(m, h, ratio), target)
            comparison["methods"][m].update({
                "equivalents_to_reach_cmaes_final": reach,
                "fraction_of_cmaes_equivalents": None if reach is None else reach / cma_total,
                "meets_quarter_budget": reach is not None and reach <= 0.25 * cma_total})
    factors = {m: evals["default"]["mean_ise"] / evals[m]["mean_ise"] for m in hists}
    polished = polish(problem, grad, fwd, best_z[tuned_method], state_path(out, name, "polish"),
                      resume, log)
    z_tuned, tuned_key = best_z[tuned_method], tuned_method
    if polished is not None:  # every accepted step lowered the strict loss: the last is best
        polished.update(start_method=tuned_method,
                        equivalents=method_spent("lbfgs", polished, ratio))
        z_tuned, tuned_key = polished["z"][-1], "polished"
        evals["polished"] = evaluate(name, params_from_z(problem.space, jnp.asarray(
            z_tuned, dtype), problem.base), problem.nominal, held_out, config, task)
    tuned = params_from_z(problem.space, jnp.asarray(z_tuned, dtype), problem.base)
    effort_ratio = (np.asarray(evals[tuned_key]["mean_rms_effort_per_coordinate"])
                    / np.asarray(evals["default"]["mean_rms_effort_per_coordinate"]))
    result = {
        "controller": name, "training_controller": TRAINING_CONTROLLER[name],
        "task": task.name, "task_title": task.title,
        "coordinates": task.coordinates, "units": task.units,
        "weights": task.total_weights(),
        "inputs": COORDINATES if model is None else coordinates(model.structure)[0],
        "model": None if model is None else {"name": config.model,
                                             "sha256": config.model_sha256},
        "config": asdict(config), "bounds": {"lo": problem.space.lo, "hi": problem.space.hi,
                                             "fields": problem.space.fields},
        "training_reference": {"mean_ise": problem.ref_loss, "rms_effort": problem.ref_effort},
        "train_indices": np.asarray(train.indices), "held_out_indices": np.asarray(held_out.indices),
        "cost": cost, "methods": list(hists), **hists, "cmaes": cmaes, "held_out": evals,
        "comparison": comparison, "tuned_method": tuned_method, "polish": polished,
        "held_out_ise_reduction": evals["default"]["mean_ise"] / evals[tuned_key]["mean_ise"],
        "held_out_ise_reduction_per_method": factors,
        "held_out_effort_ratio_per_coordinate": effort_ratio,
        "held_out_effort_not_raised": bool(np.all(effort_ratio <= 1.0 + EFFORT_RTOL)),
        "tuned_params": tuned, "wall_s": time.perf_counter() - start,
    }
    return result


def run_tune(configs: list, out: Path, resume=False, log=True, model=None,
             sharding=None, barrier_timeout=DEFAULT_BARRIER_TIMEOUT) -> dict:
    """Tune every config's controller (``tune_controller``), its state files in ``out``; with
    ``resume``, those files are checked against ``configs`` first (``check_resume``). Returns
    ``{"results": [...]}``, one result per config; ``jaxuvms.reports.tune.write_tune_run``
    writes gains.json, the curves, the report and tune.json. ``model``: a ``Model`` that every
    config names (``TuneConfig.check_model``, checked first), or None for the seed.

    ``sharding``: on a ``jax.distributed`` cluster, ``studies.cluster.member_sharding()``: the
    training ensemble is sharded over every process's devices (``tuning``'s docstring, "On a
    cluster"); every process calls ``run_tune`` with the same arguments, only process 0 writes
    the state files, and every process returns the same result; ``barrier_timeout``: how
    long (s) a process waits for the others at each program (``tune_controller``)."""
    out = Path(out)
    for config in configs:
        config.check_model(model)
    if resume:
        check_resume(configs, out)
    results = []
    for config in configs:
        _, train, held_out = tuning_ensembles(config.members, config.held_out_members,
                                              task=config.task.name, model=model,
                                              sharding=sharding)
        results.append(tune_controller(config, train, held_out, out, resume, log, model,
                                       sharding, barrier_timeout))
    return {"results": results}
