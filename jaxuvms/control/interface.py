"""What every controller provides, so the rollout engine treats them alike.

A controller is a pair of pure functions:
  ``init(ctrl_params) -> ctrl_state``
  ``update(ctrl_params, ctrl_state, nominal, zeta, xi, reference, dt) -> (ctrl_state, tau)``
``ctrl_params`` and ``ctrl_state`` are pytrees of float arrays (gains, adaptation rates, adaptive
weights, integrals); ``nominal`` is the controller's own model (the seed's ``UVMSParams`` or a
``dynamics.model.Model``; ``model_terms`` dispatches on which); ``reference`` a
``references.Reference``. The controller's internal ODEs (integrals, adaptive laws) are
integrated by explicit Euler: ``tau`` uses the state at step k, the returned state is step k+1.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp



class Controller(NamedTuple):
    """A controller's name, default parameters and its two pure functions (hashable, static).

    ``params_for(model, dtype=None) -> ctrl_params``: defaults sized and scaled for any model by
    the rule its docstring states (None for a controller that runs on the seed only)."""

    name: str
    default_params: Callable
    init: Callable
    update: Callable
    params_for: Optional[Callable] = None


def flat_fields(params, prefix: str = "") -> dict:
    """``{dotted name: leaf}`` of a parameter dataclass, nested dataclasses flattened in field
    order (``FC``'s ``motion.k_p``, ...)."""
    out = {}
    for name in params.__dataclass_fields__:
        value = getattr(params, name)
        if hasattr(value, "__dataclass_fields__"):
            out.update(flat_fields(value, f"{prefix}{name}."))
        else:
            out[f"{prefix}{name}"] = value
    return out


def with_fields(params, values: dict):
    """``params`` with the fields named in ``values`` (dotted names, as ``flat_fields``)
    replaced."""
    top, nested = {}, {}
    for name, value in values.items():
        head, _, rest = name.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            top[name] = value
    for head, sub in nested.items():
        top[head] = with_fields(getattr(params, head), sub)
    return params.replace(**top)


def all_finite(tree):
    """True when every leaf of ``tree`` is finite."""
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
