"""Save and load controller gains (tuned or otherwise) as JSON.

File format ``jaxuvms-gains/1``::

    {"format": "jaxuvms-gains/1",
     "controllers": {"NN": {"k_p": [...], "k_d": [...], ...}, "DL": {...},
                     "FC": {"motion.k_p": [...], ..., "k_fp": ...}},
     "meta": {...}}

and, for the gains of a model other than the seed (``model=`` of ``save_gains``), a top-level
``"model": {"name": ..., "sha256": ...}`` (``studies.models.model_digest``); a file without it
holds the seed's gains.

Every field of the controller's parameter dataclass is stored as (nested) lists of floats; a
nested parameter dataclass (``FC``'s task-space ``motion`` gains) by dotted names.
Controllers: every entry of ``control.ALL_CONTROLLERS`` (Chapters 3 and 4).
``load_gains`` rebuilds each controller's parameters from its ``default_params(dtype)``, so the
dataclass, shapes and dtype are the controller's own; a file that names an unknown controller or
field, misses a field, has a wrong shape, a non-finite value, or a non-positive gain is refused
with a ``ValueError`` naming what is wrong. Fields whose sign is free (initial weights, RBF and
fuzzy centres) are exempt from the positivity check; every other field (gains, rates, widths,
regularisers) must be > 0.

A gains file belongs to one model: ``load_gains(path, dtype, model)`` refuses a file whose
``model`` entry is not ``model``'s (None: the seed, whose files have no entry), naming the
file, the model it records and the model asked for, and rebuilds a model's gains from
``Controller.params_for(model)`` (their shapes are the model's, n_dof per coordinate).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.control import ALL_CONTROLLERS as CONTROLLERS
from jaxuvms.control.interface import flat_fields as _fields
from jaxuvms.control.interface import with_fields
from jaxuvms.studies.models import SEED_MODEL, model_digest

FORMAT = "jaxuvms-gains/1"
# fields whose sign is free (last component of the dotted name): initial weights, centres, and
# the force task's desired force and plane normal
FREE_SIGN_FIELDS = frozenset({"w0", "phi0", "rbf_centres", "fuzzy_centres", "f_d", "normal"})
NONNEGATIVE_FIELDS = frozenset({"k_0"})  # TS's posture stiffness: 0 is the text's law


def _check_controller(name):
    if name not in CONTROLLERS:
        raise ValueError(f"controllers: unknown controller {name!r}; allowed: "
                         f"{sorted(CONTROLLERS)}")


def _defaults(name, model, dtype):
    """The parameters a file's values replace: ``default_params(dtype)`` on the seed
    (``model`` None), ``params_for(model, dtype)`` on a ``Model``."""
    _check_controller(name)
    if model is None:
        return CONTROLLERS[name].default_params(dtype)
    return CONTROLLERS[name].params_for(model, dtype)


def model_entry(model) -> dict | None:
    """The ``model`` entry of a gains file of ``model`` (None for the seed)."""
    return None if model is None else {"name": model.structure.name,
                                       "sha256": model_digest(model)}


def _check_values(controller: str, fields: dict, reference: dict) -> None:
    """Field names, shapes, finiteness and sign of ``fields`` against ``reference`` (defaults)."""
    unknown = sorted(set(fields) - set(reference))
    missing = sorted(set(reference) - set(fields))
    if unknown:
        raise ValueError(f"controllers.{controller}: unknown field(s) {unknown}; allowed: "
                         f"{sorted(reference)}")
    if missing:
        raise ValueError(f"controllers.{controller}: missing field(s) {missing}")
    for field, ref in reference.items():
        try:
            value = np.asarray(fields[field], dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"controllers.{controller}.{field}: not an array of numbers "
                             f"({exc})") from None
        if value.shape != np.shape(ref):
            raise ValueError(f"controllers.{controller}.{field}: shape {value.shape}, expected "
                             f"{np.shape(ref)}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"controllers.{controller}.{field}: non-finite value(s)")
        if field.rpartition(".")[2] == "normal" and abs(np.linalg.norm(value) - 1) > 1e-9:
            raise ValueError(f"controllers.{controller}.{field}: must be a unit vector, got "
                             f"norm {np.linalg.norm(value):g}")
        name = field.rpartition(".")[2]
        if name in NONNEGATIVE_FIELDS and not np.all(value >= 0):
            raise ValueError(f"controllers.{controller}.{field}: must be >= 0, got "
                             f"min {value.min():g}")
        if name not in FREE_SIGN_FIELDS | NONNEGATIVE_FIELDS and not np.all(value > 0):
            raise ValueError(f"controllers.{controller}.{field}: gains must be > 0, got "
                             f"min {value.min():g}")


def save_gains(path, params_by_controller: dict, meta: dict | None = None,
               model=None) -> Path:
    """Write ``{controller name: params}`` and ``meta`` (JSON-serialisable) to ``path``;
    ``model``: the ``Model`` the gains are for (recorded as the file's ``model`` entry), None
    for the seed.

    The values are checked as ``load_gains`` checks them, so a file this writes always loads
    (with the same ``model``).
    """
    if not params_by_controller:
        raise ValueError("params_by_controller: must name at least one controller")
    meta = {} if meta is None else dict(meta)
    controllers = {}
    for name, params in params_by_controller.items():
        reference = _fields(_defaults(name, model, None))
        try:
            fields = {k: np.asarray(jax.device_get(v), np.float64)
                      for k, v in _fields(params).items()}
        except AttributeError:
            raise ValueError(f"controllers.{name}: not a controller parameter dataclass "
                             f"({type(params).__name__})") from None
        _check_values(name, fields, reference)
        controllers[name] = {k: v.tolist() for k, v in fields.items()}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"format": FORMAT, "controllers": controllers, "meta": meta}
    if model is not None:
        doc["model"] = model_entry(model)
    path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    return path


def load_gains(path, dtype=None, model=None) -> dict:
    """Read a ``jaxuvms-gains/1`` file: ``{controller name: params dataclass}`` in ``dtype``,
    for ``model`` (a ``Model``; None: the seed). A file of another model is refused
    (``ValueError`` naming the file, the model it records and ``model``)."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(), parse_constant=lambda c: math.nan)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f"format: expected {FORMAT!r}, got {got!r}")
    check_model(path, doc.get("model"), model)
    controllers = doc.get("controllers")
    if not isinstance(controllers, dict) or not controllers:
        raise ValueError("controllers: must be a non-empty object {name: {field: values}}")
    out = {}
    for name, fields in controllers.items():
        _check_controller(name)
        if not isinstance(fields, dict):
            raise ValueError(f"controllers.{name}: must be an object {{field: values}}")
        defaults = _defaults(name, model, dtype)
        reference = _fields(defaults)
        _check_values(name, fields, reference)
        out[name] = with_fields(defaults, {
            k: jnp.asarray(np.asarray(fields[k], np.float64), reference[k].dtype)
            for k in reference})
    return out


def check_model(path, recorded, model) -> None:
    """Refuse the ``model`` entry ``recorded`` of gains file ``path`` unless it is
    ``model``'s (``model_entry``; None on both sides: the seed's file on the seed)."""
    wanted = model_entry(model)
    if recorded == wanted:
        return
    if recorded is not None and not (isinstance(recorded, dict) and set(recorded) ==
                                     {"name", "sha256"}):
        raise ValueError(f"model: {path}: must be an object {{name, sha256}}, got {recorded!r}")

    def words(entry):
        return (f"the seed ({SEED_MODEL})" if entry is None else
                f"model {entry['name']!r} (sha256 {entry['sha256'][:12]}...)")
    field = "model" if recorded is None or wanted is None else \
        "model.name" if recorded["name"] != wanted["name"] else "model.sha256"
    raise ValueError(f"{field}: {path} holds gains of {words(recorded)}, not of "
                     f"{words(wanted)}; tune them on that model or use its own gains file")


def load_meta(path) -> dict:
    """The ``meta`` object of a gains file (provenance: loss, ensemble, iterations...)."""
    doc = json.loads(Path(path).read_text())
    return dict(doc.get("meta", {}))
