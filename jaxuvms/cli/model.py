"""The ``--model NAME|FILE`` option that ``simulate``, ``sweep`` and ``tune`` share: the seed by
default (its ``UVMSParams`` fast path, today's numbers), otherwise a built-in model or a model file
(``jaxuvms.dynamics.model_io``), read and checked before any work."""

from __future__ import annotations

from jaxuvms.argtypes import UsageError
from jaxuvms.dynamics.model import Model
from jaxuvms.dynamics.model_io import builtin_names, load
from jaxuvms.studies.models import SEED_MODEL


def add_model_argument(parser) -> None:
    """Register ``--model`` on a command's parser."""
    parser.add_argument("--model", default=SEED_MODEL, metavar="NAME|FILE",
                        help=f"the UVMS: a built-in model ({', '.join(builtin_names())}) or a "
                             f"model file (TOML, docs/model_format.md); {SEED_MODEL} runs the "
                             f"seed's own fast path")


def chosen_model(value: str, dtype: str) -> Model | None:
    """None for the seed (``SEED_MODEL``: the callers keep its fast path), else the loaded,
    validated model in ``dtype``; an unknown name, an unreadable file or a bad entry is a
    ``UsageError`` naming ``--model`` and the entry at fault."""
    if value == SEED_MODEL:
        return None
    try:
        return load(value, dtype=dtype)
    except (OSError, ValueError) as exc:  # FileNotFoundError, ModelFileError, bad UTF-8
        raise UsageError(f"--model {value}: {exc}") from None
