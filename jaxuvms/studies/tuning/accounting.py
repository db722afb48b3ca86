"""Cost accounting in forward-rollout equivalents (``jaxuvms.studies.tuning``'s docstring, last
paragraph): the measured cost of a gradient, and what each method spent and reached."""

from __future__ import annotations

import time

import jax
import numpy as np

from jaxuvms.studies.progress import compiling


def _compiled_in(fn, z, label: str, log: bool) -> float:
    """Seconds of ``fn.compile(z)`` (a ``objective.CompiledLoss``: compiled ahead, once),
    shown as a compilation (``jaxuvms.studies.progress``)."""
    with compiling(label, enabled=log):
        return fn.compile(z)


def _once(fn, z) -> float:
    start = time.perf_counter()
    jax.block_until_ready(fn(z))
    return time.perf_counter() - start


def measure_cost_ratio(fwd, grad, z, repeats=5, name: str = "", log: bool = True) -> dict:
    """Median wall time of the compiled forward loss and value-and-gradient at z, and the ratio;
    ``fwd`` and ``grad`` are ``objective.compiled_functions``'s, compiled here first.

    The two are timed alternately (forward, gradient, forward, ...), so a change of the
    machine's load during the measurement falls on both. The two compilations are shown as
    progress phases (``tune <name> forward loss``, ``... gradient``) unless ``log`` is False."""
    prefix = f"tune {name} " if name else "tune "
    compile_fwd = _compiled_in(fwd, z, prefix + "forward loss", log)
    compile_grad = _compiled_in(grad, z, prefix + "gradient", log)
    times = np.array([(_once(fwd, z), _once(grad, z)) for _ in range(repeats)])
    t_fwd, t_grad = (float(v) for v in np.median(times, axis=0))
    return {"forward_s": t_fwd, "gradient_s": t_grad, "grad_cost_ratio": t_grad / t_fwd,
            "forward_compile_s": compile_fwd, "gradient_compile_s": compile_grad,
            "repeats": repeats}


def adam_equivalents(n_gradients, grad_cost_ratio):
    """Rollout equivalents spent once the loss of iterate k is known (k+1 gradients)."""
    return (np.arange(n_gradients) + 1) * grad_cost_ratio


def method_losses(method: str, hist: dict) -> np.ndarray:
    """The training loss of every iterate z[k] of a gradient method's history (Adam's last
    iterate from its final forward evaluation)."""
    if method == "adam":
        return np.append(hist["loss"], hist["final_loss"])
    return np.asarray(hist["loss"], np.float64)


def method_curve(method: str, hist: dict, grad_cost_ratio: float):
    """(equivalents, loss): every training loss a gradient method knew, with the rollout
    equivalents it had spent when it knew it. Adam knows the loss of z[k] (k < iterations)
    after k+1 gradients, that of its last iterate after one forward evaluation more; L-BFGS
    knows the loss of each iterate after its gradient (``values`` forward evaluations and
    ``gradients`` value-and-gradients so far)."""
    if method == "adam":
        n = len(hist["loss"])
        equivalents = np.append(adam_equivalents(n, grad_cost_ratio), n * grad_cost_ratio + 1)
    else:
        equivalents = np.asarray(hist["values"]) + np.asarray(hist["gradients"]) * grad_cost_ratio
    return equivalents, method_losses(method, hist)


def method_spent(method: str, hist: dict, grad_cost_ratio: float) -> float:
    """Rollout equivalents a gradient method spent in all (failed line searches included)."""
    if method == "adam":
        return len(hist["loss"]) * grad_cost_ratio + 1
    return hist["spent_values"] + hist["spent_gradients"] * grad_cost_ratio


def equivalents_to_reach(equivalents, losses, target: float):
    """First rollout-equivalent count at which a logged loss is <= ``target`` (None: never)."""
    for cost, loss in zip(equivalents, losses):
        if loss <= target:
            return float(cost)
    return None


def best_iterate(method: str, hist: dict) -> np.ndarray:
    """The iterate with the lowest logged training loss (Adam's last iterate included)."""
    return np.asarray(hist["z"][int(np.nanargmin(method_losses(method, hist)))])
