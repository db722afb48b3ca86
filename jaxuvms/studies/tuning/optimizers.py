"""The optimisers of a tuning run, all on the same loss, ensemble and ``z``: Adam, L-BFGS, the
strict-penalty polish and CMA-ES (``jaxuvms.studies.tuning``'s docstring: "Optimisers"), each
saving its state after every iteration or generation so a resumed run continues identically."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.studies.progress import phase
from jaxuvms.studies.tuning import lbfgs
from jaxuvms.studies.tuning.config import EFFORT_RTOL, TuneConfig
from jaxuvms.studies.tuning.objective import Problem, problem_dtype
from jaxuvms.studies.tuning.space import z_from_params
from jaxuvms.studies.tuning.state import load_state, save_state, state_header


def optimiser(config: TuneConfig):
    import optax

    return optax.apply_if_finite(
        optax.chain(optax.clip_by_global_norm(config.clip_norm),
                    optax.adam(config.learning_rate)), max_consecutive_errors=5)


def run_adam(problem: Problem, grad, fwd, state_path: Path, resume=False, log=True) -> dict:
    """Adam on z from the defaults; state saved to ``state_path`` (NPZ) after every iteration.

    Returns the history: z (iterations+1, d) with z[k] the k-th iterate, loss/ise_loss/
    grad_norm/effort_ratio/diverged at z[0..iterations-1] (from the gradient evaluations) and
    the loss of the last iterate (one forward evaluation).
    """
    cfg = problem.config
    opt = optimiser(cfg)
    dtype = problem_dtype(problem)
    z = jnp.asarray(z_from_params(problem.space, problem.base), dtype)
    opt_state = opt.init(z)
    hist = {"z": [np.asarray(z)], "loss": [], "ise_loss": [], "grad_norm": [],
            "effort_ratio": [], "diverged": [], "finite": []}
    start_iter = 0
    if resume and state_path.exists():
        z, opt_state, hist, start_iter = _load_adam(state_path, cfg, opt_state, dtype)
    step = jax.jit(lambda g, s, z: _adam_step(opt, g, s, z))
    bar = phase(f"tune {cfg.controller} adam", cfg.iterations, "iterations", start_iter, log)
    for k in range(start_iter, cfg.iterations):
        (loss, aux), g = grad(z)
        gnorm = float(jnp.linalg.norm(g))
        z, opt_state = step(g, opt_state, z)
        hist["z"].append(np.asarray(z))
        hist["loss"].append(float(loss))
        hist["ise_loss"].append(float(aux["ise_loss"]))
        hist["grad_norm"].append(gnorm)
        hist["effort_ratio"].append(np.asarray(aux["effort_ratio"]))
        hist["diverged"].append(float(aux["diverged"]))
        hist["finite"].append(bool(np.isfinite(gnorm) and np.isfinite(float(loss))))
        leaves = jax.tree_util.tree_leaves(opt_state)
        save_state(state_path, {
            **state_header(cfg), "iteration": np.asarray(k + 1),
            **{f"opt_{i}": np.asarray(x) for i, x in enumerate(leaves)},
            **{f"hist_{key}": np.asarray(v) for key, v in hist.items()},
        })
        bar.update(info=f"loss {float(loss):.4g}, |grad| {gnorm:.3g}")
    bar.close()
    final_loss, final_aux = fwd(z)
    out = {key: np.asarray(v) for key, v in hist.items()}
    out["final_loss"] = float(final_loss)
    out["final_ise_loss"] = float(final_aux["ise_loss"])
    return out


def _adam_step(opt, g, opt_state, z):
    import optax

    updates, opt_state = opt.update(g, opt_state, z)
    return optax.apply_updates(z, updates), opt_state


def _load_adam(path: Path, cfg: TuneConfig, template_state, dtype):
    data = load_state(path, cfg)
    leaves, treedef = jax.tree_util.tree_flatten(template_state)
    restored = [jnp.asarray(data[f"opt_{i}"], jnp.asarray(x).dtype) for i, x in enumerate(leaves)]
    opt_state = jax.tree_util.tree_unflatten(treedef, restored)
    hist = {key[5:]: list(data[key]) for key in data if key.startswith("hist_")}
    for key in ("loss", "ise_loss", "grad_norm", "diverged"):
        hist[key] = [float(x) for x in hist[key]]
    hist["finite"] = [bool(x) for x in hist["finite"]]
    z = jnp.asarray(hist["z"][-1], dtype)
    return z, opt_state, hist, int(data["iteration"])


def run_lbfgs(problem: Problem, grad, fwd, state_path: Path, resume=False, log=True, *,
              z0=None, margin=None, iterations=None, label="lbfgs") -> dict:
    """L-BFGS (``jaxuvms.lbfgs``) on z from the defaults (or ``z0``); state saved after every
    iteration. ``margin`` and ``iterations`` override the config's (``polish``).

    Each iteration spends one value-and-gradient and its line search's forward evaluations
    (``lbfgs.step``). Returns the history: z (n+1, d) with z[0] the start, and at each z[k]
    loss/ise_loss/grad_norm/effort_ratio/diverged (from its gradient evaluation) and the
    cumulative ``values`` (forward evaluations) and ``gradients`` spent once it was known;
    ``converged`` if a line search found no decrease (the run stops there).
    """
    cfg = problem.config
    dtype = problem_dtype(problem)
    extra = () if margin is None else (margin,)  # fwd/grad's own default: the config's
    iterations = cfg.iterations if iterations is None else iterations
    opts = lbfgs.LbfgsOptions(first_step=cfg.lbfgs_first_step).validate()
    hist = {"z": [], "loss": [], "ise_loss": [], "grad_norm": [], "effort_ratio": [],
            "diverged": [], "values": [], "gradients": []}
    aux = {}

    def value(z):
        return float(fwd(jnp.asarray(z, dtype), *extra)[0])

    def value_and_grad(z):
        (loss, aux["last"]), g = grad(jnp.asarray(z, dtype), *extra)
        return float(loss), np.asarray(g, np.float64)

    def record(st):
        a = aux["last"]
        for key, v in (("z", st.z), ("loss", st.f), ("ise_loss", float(a["ise_loss"])),
                       ("grad_norm", float(np.linalg.norm(st.g))),
                       ("effort_ratio", np.asarray(a["effort_ratio"])),
                       ("diverged", float(a["diverged"])), ("values", st.values),
                       ("gradients", st.gradients)):
            hist[key].append(v)

    if resume and state_path.exists():
        data = load_state(state_path, cfg)
        st = lbfgs.LbfgsState(*(data[f"state_{f}"] for f in lbfgs.LbfgsState._fields))
        st = st._replace(f=float(st.f), values=int(st.values), gradients=int(st.gradients),
                         converged=bool(st.converged))
        hist = {key: list(data[f"hist_{key}"]) for key in hist}
    else:
        st = lbfgs.init(z_from_params(problem.space, problem.base) if z0 is None else z0,
                        value_and_grad)
        record(st)
    done = len(hist["loss"]) - 1
    bar = phase(f"tune {cfg.controller} {label}", iterations, "iterations", done, log)
    for k in range(done, iterations):
        if st.converged:
            break
        st = lbfgs.step(st, value, value_and_grad, opts)
        if st.gradients > hist["gradients"][-1]:  # a new iterate (else the search failed)
            record(st)
        save_state(state_path, {
            **state_header(cfg),
            **{f"state_{f}": np.asarray(v) for f, v in zip(st._fields, st)},
            **{f"hist_{key}": np.asarray(v) for key, v in hist.items()},
        })
        bar.update(info=f"loss {st.f:.4g}, |grad| {hist['grad_norm'][-1]:.3g}, {st.values} "
                        f"forward + {st.gradients} gradients")
    bar.close()
    out = {key: np.asarray(v) for key, v in hist.items()}
    out.update(converged=bool(st.converged), spent_values=int(st.values),
               spent_gradients=int(st.gradients))
    return out


def polish(problem: Problem, grad, fwd, z, state_path: Path, resume=False, log=True):
    """The strict-penalty continuation of the chosen iterate ``z`` (module docstring): None if
    ``z`` already keeps every training effort ratio <= 1 - effort_margin (or there is no
    penalty or no polish iteration), else ``run_lbfgs`` from ``z`` for ``polish_iterations``
    on the penalty with margin ``effort_margin + effort_smoothing``, whose rounded corner lies
    wholly below the allowed effort. Its history, plus the margin used."""
    cfg = problem.config
    allowed = 1 - cfg.effort_margin + EFFORT_RTOL
    ratio = np.asarray(fwd(jnp.asarray(z, problem_dtype(problem)))[1]["effort_ratio"])
    if cfg.polish_iterations == 0 or cfg.effort_weight == 0 or ratio.max() <= allowed:
        return None
    strict = cfg.effort_margin + cfg.effort_smoothing
    if resume and state_path.exists():  # a polish of another start (the runs were extended)
        resume = np.array_equal(np.load(state_path)["hist_z"][0], np.asarray(z))
    hist = run_lbfgs(problem, grad, fwd, state_path, resume, log, z0=np.asarray(z),
                     margin=strict, iterations=cfg.polish_iterations, label="polish")
    hist.update(margin=strict, start_effort_ratio=ratio)
    return hist


def run_cmaes(problem: Problem, fwd, budget: float, state_path: Path, resume=False,
              log=True) -> dict:
    """CMA-ES on z from the defaults, at most ``budget`` forward evaluations (whole generations).

    History per generation: evaluations so far (rollout equivalents), best loss so far, the
    generation's best loss and the best z so far. The state file holds every generation's
    asked points and their losses (plain arrays, no pickle); a resumed run rebuilds the strategy
    from its seed and replays them (ask, check the points are the saved ones, tell the saved
    losses), which leaves it, and NumPy's global generator that cma samples from, exactly where
    the interrupted run was. A file whose points the replay does not reproduce (another cma
    version) is refused, naming it.
    """
    import cma

    cfg = problem.config
    dtype = problem_dtype(problem)
    z0 = z_from_params(problem.space, problem.base)
    es = cma.CMAEvolutionStrategy(z0, cfg.cmaes_sigma0,
                                  {"seed": cfg.seed + 1, "verbose": -9, "maxfevals": np.inf})
    hist = {"evaluations": [], "best_loss": [], "generation_best": [], "best_z": []}
    asked, told = [], []  # per generation: the points (popsize, dim) and their losses
    best = (np.inf, z0)
    if resume and state_path.exists():
        data = load_state(state_path, cfg)
        if "asked" not in data:
            raise ValueError(f"resume: {state_path}: a CMA-ES state of an older jaxuvms (a "
                             "pickled strategy, no longer read); delete it or use a new --out")
        for xs, losses in zip(data["asked"], data["told"]):
            if not np.array_equal(np.asarray(es.ask()), xs):
                raise ValueError(f"resume: {state_path}: replaying its CMA-ES generations does "
                                 "not reproduce the saved points (another cma version?); "
                                 "delete it or use a new --out")
            es.tell(list(xs), list(losses))
            asked.append(xs)
            told.append(losses)
        hist = {key: list(data[f"hist_{key}"]) for key in hist}
        if hist["best_loss"]:
            best = (float(hist["best_loss"][-1]), np.asarray(hist["best_z"][-1]))
    evaluations = int(hist["evaluations"][-1]) if hist["evaluations"] else 0
    bar = phase(f"tune {cfg.controller} cma-es", int(budget), "evaluations", evaluations, log)
    while evaluations + es.popsize <= budget:
        xs = es.ask()
        losses = [float(fwd(jnp.asarray(x, dtype))[0]) for x in xs]
        losses = [v if np.isfinite(v) else 1e6 for v in losses]
        es.tell(xs, losses)
        asked.append(np.asarray(xs))
        told.append(np.asarray(losses))
        evaluations += len(xs)
        i = int(np.argmin(losses))
        if losses[i] < best[0]:
            best = (losses[i], np.asarray(xs[i]))
        hist["evaluations"].append(evaluations)
        hist["best_loss"].append(best[0])
        hist["generation_best"].append(losses[i])
        hist["best_z"].append(best[1])
        save_state(state_path, {
            **state_header(cfg), "asked": np.stack(asked), "told": np.stack(told),
            **{f"hist_{key}": np.asarray(v) for key, v in hist.items()},
        })
        bar.update(len(xs), info=f"best loss {best[0]:.4g} (pop {es.popsize})")
    bar.close()
    out = {key: np.asarray(v) for key, v in hist.items()}
    out["popsize"] = int(es.popsize)
    out["budget"] = float(budget)
    return out
