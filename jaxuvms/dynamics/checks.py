"""Argument checks of the dynamics and closed-loop API, made when a function is traced.

Shapes and static arguments (``n_steps``, ``decimation``) are known at trace time, so these
checks are plain Python that runs once per trace (or once per eager call) and adds nothing to
the compiled code; under ``vmap`` the shapes seen are those of one member. A step ``dt`` is
checked only when it is a Python or NumPy number: a traced or device-array ``dt`` has no value
at trace time (it cannot be checked without a host round-trip).
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from jaxuvms.argtypes import check_number
from jaxuvms.dynamics.params import FIELD_SHAPES, UVMSParams

ZETA = "x y z phi theta psi q1 q2 q3"
XI = "u v w p q r dq1 dq2 dq3"
TAU = "6 vehicle + 3 joints"
XI_DOT = "body-frame accelerations and joint accelerations"
F_EE = "inertial force on the end-effector"
Q = "joint angles q1 q2 q3"


def _shape(value) -> tuple:
    shape = getattr(value, "shape", None)  # arrays and tracers: no conversion
    return tuple(shape) if shape is not None else np.shape(value)


def vector(name: str, value, size: int, meaning: str, batched: bool = False) -> None:
    """Raise ``ValueError`` unless ``value`` has shape ``(size,)`` (or ``(..., size)`` when
    ``batched``), naming the argument and the expected shape."""
    shape = _shape(value)
    if shape == (size,) or (batched and len(shape) > 1 and shape[-1] == size):
        return
    expected = f"({size},) ({meaning})" + (f" or (..., {size})" if batched else "")
    raise ValueError(f"{name}: expected shape {expected}, got {shape}")


def state(name: str, value, batched: bool = False) -> None:
    """``value.zeta`` and ``value.xi`` of a ``State``, each (9,) (or (..., 9) when batched)."""
    vector(f"{name}.zeta", value.zeta, 9, ZETA, batched)
    vector(f"{name}.xi", value.xi, 9, XI, batched)


def params(name: str, value) -> None:
    """Every field of a ``UVMSParams`` has exactly its own shape (``FIELD_SHAPES``): a
    parameter ensemble is run by ``vmap`` over a leading axis, never passed whole. (The seed
    ``Model`` of ``model.as_model``, made from checked parameters before a loop, passes
    unchecked.)"""
    if not isinstance(value, UVMSParams):
        return
    for field, shape in FIELD_SHAPES.items():
        got = _shape(getattr(value, field))
        if got != shape:
            raise ValueError(
                f"{name}.{field}: expected shape {shape}, got {got} (to run an ensemble, give "
                "the fields a leading axis and jax.vmap over it)")


def count(name: str, value, low: int = 1) -> None:
    """An integer (static) argument ``>= low``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ValueError(f"{name}: must be an integer >= {low}, got {value!r}")


def sampling(n_steps, decimation) -> None:
    """``n_steps`` and ``decimation`` integers >= 1, ``n_steps`` a multiple of ``decimation``
    (a rollout keeps one sample every ``decimation`` steps)."""
    count("n_steps", n_steps)
    count("decimation", decimation)
    if n_steps % decimation:
        raise ValueError(f"n_steps ({n_steps}) must be a multiple of decimation ({decimation})")


def step_size(value, name: str = "dt") -> None:
    """A step that is a Python or NumPy number must be finite and > 0 (seconds); a JAX array
    or tracer is not checked (its value is unknown at trace time)."""
    if isinstance(value, bool):
        raise ValueError(f"{name}: must be a number > 0 s, got {value}")
    if isinstance(value, (float, int)):  # also np.float64: one fast test
        values = (float(value),)
    elif isinstance(value, (np.ndarray, np.generic)):
        values = np.asarray(value, dtype=np.float64).ravel().tolist()
    else:
        return
    for v in values:
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name}: {check_number(v, 0, low_open=True, unit='s')}")


def model(p, zeta, xi=None, batched: bool = False) -> None:
    """The common arguments ``(params, zeta[, xi])`` of the model functions."""
    params("params", p)
    vector("zeta", zeta, 9, ZETA, batched)
    if xi is not None:
        vector("xi", xi, 9, XI, batched)


def inputs(p, zeta, xi, tau, f_ee=None) -> None:
    """What ``forward_dynamics`` and ``step`` take: ``zeta``, ``xi``, ``tau`` (9,) or
    (..., 9) (a batch evaluated elementwise with shared parameters), ``f_ee`` (3,) or (..., 3)."""
    model(p, zeta, xi, batched=True)
    vector("tau", tau, 9, TAU, batched=True)
    if f_ee is not None:
        vector("f_ee", f_ee, 3, F_EE, batched=True)
