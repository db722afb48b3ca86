"""The ``--model NAME|FILE`` option that ``simulate``, ``sweep`` and ``tune`` share: the seed by
default (its ``UVMSParams`` and the dissertation's scenarios), otherwise a built-in model or a
model file (``jaxuvms.dynamics.model_io``), read and checked before any work; and ``--start
NAME=VALUE``, where a model's task starts (``studies.models.model_task``)."""

from __future__ import annotations

import argparse
import math

import numpy as np

from jaxuvms.argtypes import UsageError
from jaxuvms.dynamics.model import Model
from jaxuvms.dynamics.model_io import builtin_names, load
from jaxuvms.studies.models import SEED_MODEL, coordinates


def add_model_argument(parser) -> None:
    """Register ``--model`` on a command's parser."""
    parser.add_argument("--model", default=SEED_MODEL, metavar="NAME|FILE",
                        help=f"the UVMS: a built-in model ({', '.join(builtin_names())}) or a "
                             f"model file (TOML, docs/model_format.md); {SEED_MODEL} runs the "
                             f"seed's own parameters and scenarios")


def chosen_model(value: str, dtype: str) -> Model | None:
    """None for the seed (``SEED_MODEL``: the callers keep its ``UVMSParams``), else the loaded,
    validated model in ``dtype``; an unknown name, an unreadable file or a bad entry is a
    ``UsageError`` naming ``--model`` and the entry at fault."""
    if value == SEED_MODEL:
        return None
    try:
        return load(value, dtype=dtype)
    except (OSError, ValueError) as exc:  # FileNotFoundError, ModelFileError, bad UTF-8
        raise UsageError(f"--model {value}: {exc}") from None


def _assignment(text: str) -> tuple[str, float]:
    """An argparse ``type=``: ``NAME=VALUE`` with a finite number."""
    name, sep, value = text.partition("=")
    try:
        number = float(value)
    except ValueError:
        number = math.nan
    if not sep or not name or not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE with a finite number (SI: m, "
                                         f"rad), e.g. joint2=0.5; got {text!r}")
    return name, number


_assignment.__name__ = "NAME=VALUE"


def add_start_argument(parser) -> None:
    """Register ``--start`` (a model task's start) on a command's parser."""
    parser.add_argument("--start", type=_assignment, nargs="+", default=None,
                        metavar="NAME=VALUE",
                        help="with --model: where the task starts, by coordinate name (x y z "
                             "phi theta psi of a floating base, then the joints' names), in m "
                             "and rad; coordinates not named start at 0 (default: all 0)")


def model_start(model: Model | None, pairs) -> np.ndarray | None:
    """``zeta(0)`` (n_dof,) of ``model`` from ``--start``'s ``(name, value)`` pairs, zeros where
    none is named; None without ``--start``. ``--start`` on the seed, an unknown or repeated
    name: a ``UsageError`` naming the coordinates allowed."""
    if pairs is None:
        return None
    if model is None:
        raise UsageError(f"--start: only with --model other than {SEED_MODEL} (the seed's tasks "
                         f"start where the dissertation's do)")
    names = coordinates(model.structure)[0]
    start = np.zeros(len(names))
    seen = set()
    for name, value in pairs:
        if name not in names:
            raise UsageError(f"--start {name}=...: model {model.structure.name!r} has the "
                             f"coordinates {', '.join(names)}")
        if name in seen:
            raise UsageError(f"--start: {name} is named twice")
        seen.add(name)
        start[names.index(name)] = value
    return start
