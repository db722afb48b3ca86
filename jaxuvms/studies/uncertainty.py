"""Uncertainty model of the Monte Carlo sweeps and of the tuning ensembles (issue 5, item 1).

An :class:`UncertaintySpec` lists :class:`Factor` s, each one scalar random variable applied to a
group of plant parameters or initial-state entries:

- ``target``: a ``UVMSParams`` field (``mass``, ``inertia``, ``added_mass``, ``volume``,
  ``linear_damping``, ``quadratic_damping``, ``drag_coefficient``, ``current``, ...; not
  ``base_rotation``), the derived ``current_speed`` (horizontal speed of the inertial current) or
  ``current_direction`` (its heading about inertial z, rad), or the initial state ``zeta0`` /
  ``xi0`` (the joint task starts at ``joint_task_initial_zeta()`` at rest);
- ``index``: the entries along the target's first axis that share the factor (body for
  ``mass``/``inertia``/``added_mass``/``volume``, DOF for the damping, link for the drag,
  coordinate for ``zeta0``/``xi0``); ``None`` means all of them. A matrix (an inertia or an
  added-mass block) is scaled as a whole, so it stays symmetric positive (semi)definite;
- ``mode``: ``"relative"`` multiplies the base value by the draw (a factor around 1),
  ``"absolute"`` adds the draw to it (an offset in SI units);
- ``distribution``: ``"uniform"`` on ``[low, high]``; ``"normal"`` with ``mean``, ``std``;
  ``"lognormal"`` with ``log(draw) ~ N(mean, std)`` (``mean = 0``: median 1). ``low``/``high``
  truncate the normal and log-normal laws (exactly, by the inverse CDF of the truncated law).

Draws (``sample_unit``) are made on the host from the spec's recorded ``seed``: a point of the
unit cube per member, mapped through each factor's inverse CDF. Member ``i`` gets the same point
whatever the batch size, chunking or device count:

- ``"sobol"``: point ``i`` of one scrambled Sobol' sequence (``scipy.stats.qmc.Sobol``, reached
  with ``fast_forward``); balanced for any power-of-two prefix ``0..2^m-1``;
- ``"lhs"``: member ``i`` is row ``i % lhs_block`` of the Latin hypercube number
  ``i // lhs_block`` (each block of ``lhs_block`` consecutive members is one LHS design, drawn
  from ``(seed, block)``);
- ``"random"``: ``numpy.random.default_rng([seed, i])``, one independent stream per member.

Any model (``jaxuvms.dynamics.model.Model``, ``sample_model_ensemble``): a factor may also
name ``bodies``, a list of the model's body names (``Structure.bodies``) whose entries share it,
instead of ``index`` (body indices); neither means every body. Its ``target`` is then one of
``MODEL_TARGETS``: the per-body fields that ``UVMSParams`` and ``ModelParams`` share (``mass``,
``inertia``, ``volume``, ``added_mass``, ``linear_damping``, ``quadratic_damping``,
``drag_coefficient``; each scaled per body, a body's 6 damping entries or 6x6 added mass as a
whole), ``current`` and the current's ``current_speed``/``current_direction``, and the start
state ``zeta0``/``xi0`` (absolute offsets from ``hold_and_sway``'s start at rest, every
coordinate zero). A start-state factor names ``coordinates``, a list of the model's
coordinate names (``model_coordinate_names``: ``studies.models.coordinates``, i.e. ``x y z phi
theta psi`` of a floating base, or ``roll pitch yaw`` for the three angles, then the joint
names of ``Structure.joints``), instead of ``index``; neither means every coordinate. An
unknown body or coordinate is refused naming the factor and the allowed names; a factor with
``bodies`` or ``coordinates`` on the seed is refused too (the seed's factors use ``index``),
and so is a start-state factor with ``index`` on a model (its coordinates are named). In TOML::

    [[factors]]
    name = "vehicle_mass"
    target = "mass"
    bodies = ["vehicle"]
    low = 0.95
    high = 1.05

    [[factors]]
    name = "elbow0"
    target = "zeta0"
    coordinates = ["axis_c"]
    mode = "absolute"
    low = -0.02
    high = 0.02

``default_model_spec(model)`` is the seed's ``default_spec()`` carried over by one rule: each
relative factor of a per-body field keeps its law and spread, its vehicle factor (``index``
(0,)) applied to the base body of a floating base (dropped for a fixed base), its link factor
to every other body, and a factor over all entries (damping, drag) to every body; the current's
speed and heading factors as they are (around the 0.2 m/s current of
``with_plant_current``); the seed's start offsets carried over by name: its ``x0``, ``y0``,
``z0`` factors on a floating base's ``x``, ``y``, ``z`` (dropped for a fixed base), and its
joint-offset law (the three of ``q1``-``q3`` are one law, U(-0.02, 0.02) rad) once per joint
of the model, named ``<joint>_0`` (m for a prismatic joint).

The controllers' nominal model is not sampled: they keep
``nominal_model(scenario_plant("default"), "default")`` and never see the sampled truth.
Held-out ensembles (tuning) use a disjoint index range, e.g. ``HELD_OUT_OFFSET + arange(n)``.

Over 500 lines as one module on purpose: the spec (``Factor``, ``UncertaintySpec``, their checks
and TOML form), its draws and the ensembles built from them change together (a new target or
law touches all three), and a third of the text is this docstring and the checks' messages.
"""

from __future__ import annotations

import math
import sys
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.control.mismatch import scenario_plant
from jaxuvms.control.references import joint_task_initial_zeta
from jaxuvms.dynamics import State, UVMSParams, validate
from jaxuvms.dynamics.model import Model, ModelParams, field_shapes, validate_model
from jaxuvms.dynamics.params import FIELD_SHAPES
from jaxuvms.studies.models import BASE_COORDINATES
from jaxuvms.studies.models import coordinates as model_coordinates

METHODS = ("sobol", "lhs", "random")
DISTRIBUTIONS = ("uniform", "normal", "lognormal")
MODES = ("relative", "absolute")
STATE_TARGETS = {"zeta0": 9, "xi0": 9}
CURRENT_TARGETS = ("current_speed", "current_direction")
PARAM_TARGETS = tuple(k for k in FIELD_SHAPES if k != "base_rotation")
TARGETS = PARAM_TARGETS + CURRENT_TARGETS + tuple(STATE_TARGETS)
# fields that must stay > 0 (or >= 0): a relative factor on them must be > 0
_SIGNED_FIELDS = ("buoyancy_offset", "base_position", "current")
# targets of a factor on any Model: per-body fields of both parameter sets, and the current
MODEL_BODY_TARGETS = ("mass", "inertia", "volume", "added_mass", "linear_damping",
                      "quadratic_damping", "drag_coefficient")
MODEL_TARGETS = MODEL_BODY_TARGETS + ("current",) + CURRENT_TARGETS + tuple(STATE_TARGETS)
# other names a start-state factor may give a floating base's Euler angles (2.2)
ANGLE_ALIASES = {"roll": "phi", "pitch": "theta", "yaw": "psi"}
HELD_OUT_OFFSET = 1_000_000  # first member index of held-out ensembles
MAX_INDEX = 2**30  # scipy's Sobol' generator has 30 bits
FORMAT = "jaxuvms-uncertainty/1"


def _target_length(target: str) -> int | None:
    """Length of the indexable first axis of ``target`` (None: a scalar, no index)."""
    if target in STATE_TARGETS:
        return STATE_TARGETS[target]
    if target in CURRENT_TARGETS:
        return None
    shape = FIELD_SHAPES[target]
    return shape[0] if shape else None


class SpecError(ValueError):
    """A bad entry of an uncertainty spec: ``field`` names it, ``why`` states what is allowed.

    Raised by ``Factor`` as ``factor '<name>': <field>: <why>``; ``UncertaintySpec.from_dict``
    (and so ``from_toml``) reports it with the entry's path, ``factors[<i>].<field>: <why>``.
    """

    def __init__(self, field: str, why: str, where: str = ""):
        self.field, self.why = field, why
        super().__init__(f"{where}{field}: {why}")


@dataclass(frozen=True)
class Factor:
    """One uncertain scalar and the parameters it applies to (see the module docstring)."""

    name: str
    target: str
    distribution: str = "uniform"
    low: float = -math.inf
    high: float = math.inf
    mean: float = 0.0
    std: float = 0.0
    mode: str = "relative"
    index: tuple | None = None
    bodies: tuple | None = None  # body names of a Model (module docstring), instead of index
    coordinates: tuple | None = None  # coordinate names of a Model (zeta0, xi0), not index

    def __post_init__(self):
        def bad(field, why):
            raise SpecError(field, why, where=f"factor {self.name!r}: ")

        if not isinstance(self.name, str) or not self.name.strip():
            raise SpecError("name", f"must be a non-empty string, got {self.name!r}")
        for field in ("low", "high", "mean", "std"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer,
                                                                 np.floating)):
                bad(field, f"must be a number, got {value!r}")
            if math.isnan(value):
                bad(field, "must be a number, got nan")
            object.__setattr__(self, field, float(value))
        for field, allowed in (("target", TARGETS), ("distribution", DISTRIBUTIONS),
                               ("mode", MODES)):
            if not isinstance(getattr(self, field), str) or getattr(self, field) not in allowed:
                bad(field, f"must be one of {allowed}, got {getattr(self, field)!r}")
        length = _target_length(self.target)
        if self.index is not None:
            if length is None:
                bad("index", f"must be absent (None) for the scalar target {self.target!r}, "
                             f"got {self.index!r}")
            allowed = (f"an integer or a list of distinct integers in [0, {length - 1}] "
                       f"(entries of {self.target!r})")
            idx = tuple(self.index) if isinstance(self.index, (tuple, list, np.ndarray)) \
                else (self.index,)
            if not idx or any(isinstance(i, bool) or not isinstance(i, (int, np.integer))
                              for i in idx):
                bad("index", f"must be {allowed}, got {self.index!r}")
            idx = tuple(int(i) for i in idx)
            if len(set(idx)) != len(idx) or min(idx) < 0 or max(idx) >= length:
                bad("index", f"must be {allowed}, got {self.index!r}")
            object.__setattr__(self, "index", idx)
        if self.bodies is not None:
            if self.index is not None:
                bad("bodies", "give bodies (names) or index (body indices), not both")
            if self.target not in MODEL_BODY_TARGETS:
                bad("bodies", f"only for the per-body targets {MODEL_BODY_TARGETS}, got target "
                              f"{self.target!r}")
            names = tuple(self.bodies) if isinstance(self.bodies, (tuple, list)) else None
            if not names or any(not isinstance(b, str) or not b for b in names) \
                    or len(set(names)) != len(names):
                bad("bodies", f"must be a non-empty list of distinct body names, "
                              f"got {self.bodies!r}")
            object.__setattr__(self, "bodies", names)
        if self.coordinates is not None:
            if self.index is not None:
                bad("coordinates", "give coordinates (names) or index (coordinate indices), "
                                   "not both")
            if self.target not in STATE_TARGETS:
                bad("coordinates", f"only for the start-state targets {tuple(STATE_TARGETS)}, "
                                   f"got target {self.target!r}")
            names = tuple(self.coordinates) if isinstance(self.coordinates, (tuple, list)) \
                else None
            if not names or any(not isinstance(c, str) or not c for c in names) \
                    or len(set(names)) != len(names):
                bad("coordinates", f"must be a non-empty list of distinct coordinate names, "
                                   f"got {self.coordinates!r}")
            object.__setattr__(self, "coordinates", names)
        if self.std < 0:
            bad("std", f"must be >= 0 (a standard deviation), got {self.std}")
        if self.distribution == "uniform":
            for field in ("low", "high"):
                if not math.isfinite(getattr(self, field)):
                    bad(field, f"must be finite for a uniform factor, got {getattr(self, field)}")
            if not self.low < self.high:
                bad("high", f"must be > low = {self.low} (uniform on [low, high]), "
                            f"got {self.high}")
        else:
            if not math.isfinite(self.mean):
                bad("mean", f"must be finite for a {self.distribution} factor, got {self.mean}")
            if not (math.isfinite(self.std) and self.std > 0):
                bad("std", f"must be finite and > 0 for a {self.distribution} factor, "
                           f"got {self.std}")
            if not self.low < self.high:
                bad("high", f"must be > low = {self.low} (the truncation bounds), "
                            f"got {self.high}")
            if self.distribution == "lognormal" and self.high <= 0:
                bad("high", f"must be > 0 (a lognormal factor is > 0), got {self.high}")
        if self.target in ("zeta0", "xi0", "current_direction") and self.mode != "absolute":
            bad("mode", f"must be 'absolute' for target {self.target!r} (an offset from a base "
                        f"that may be zero), got {self.mode!r}")
        if (self.mode == "relative" and self.target not in _SIGNED_FIELDS
                and self.distribution != "lognormal" and not self.low > 0):
            bad("low", f"must be > 0: a relative factor on {self.target!r} multiplies a value "
                       f"that must stay > 0, got {self.low}")
        if self.mode == "absolute" and self.target in ("inertia", "added_mass"):
            bad("mode", f"must be 'relative' for target {self.target!r} (an offset would break "
                        f"the matrix's definiteness), got {self.mode!r}")

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Inverse CDF: draws of this factor for unit-cube coordinates ``u`` in [0, 1)."""
        from scipy import stats

        u = np.clip(np.asarray(u, np.float64), 2.0**-53, 1.0 - 2.0**-53)
        if self.distribution == "uniform":
            return self.low + (self.high - self.low) * u
        if self.distribution == "normal":
            lo, hi = self.low, self.high
            transform = lambda x: x  # noqa: E731
        else:  # lognormal: log(x) ~ N(mean, std), truncated to [low, high]
            lo = math.log(self.low) if self.low > 0 else -math.inf
            hi = math.log(self.high)
            transform = np.exp
        dist = stats.norm(self.mean, self.std)
        c_lo, c_hi = dist.cdf(lo), dist.cdf(hi)
        if not c_hi > c_lo:
            raise ValueError(f"factor {self.name!r}: the truncation [{self.low}, {self.high}] "
                             "holds no probability mass")
        return transform(dist.ppf(c_lo + (c_hi - c_lo) * u))

    def to_dict(self) -> dict:
        d = {k: v for k, v in asdict(self).items()}
        d["index"] = None if self.index is None else list(self.index)
        for key in ("bodies", "coordinates"):
            if d[key] is None:
                del d[key]  # the seed's factors (their manifests as before)
            else:
                d[key] = list(d[key])
        return d


@dataclass(frozen=True)
class UncertaintySpec:
    """Factors, sampling ``method`` and ``seed``; frozen and validated at construction."""

    factors: tuple
    seed: int = 0
    method: str = "sobol"
    lhs_block: int = 64  # members per Latin hypercube design (method "lhs")

    def __post_init__(self):
        object.__setattr__(self, "factors", tuple(self.factors))
        if not self.factors:
            raise ValueError("factors: need at least one factor")
        for i, f in enumerate(self.factors):
            if not isinstance(f, Factor):
                raise ValueError(f"factors[{i}]: must be a Factor, got {type(f).__name__}")
        names = [f.name for f in self.factors]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise ValueError(f"factors[{i}].name: must be unique, {name!r} is also "
                                 f"factors[{names.index(name)}]")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or not 0 <= int(self.seed) < 2**63:
            raise ValueError(f"seed: must be an integer in [0, 2^63), got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))
        if self.method not in METHODS:
            raise ValueError(f"method: must be one of {METHODS}, got {self.method!r}")
        if isinstance(self.lhs_block, bool) or not isinstance(self.lhs_block, (int, np.integer)) \
                or not 1 <= int(self.lhs_block) <= 2**20:
            raise ValueError(f"lhs_block: must be an integer in [1, 2^20], got {self.lhs_block!r}")
        _check_overlaps(self.factors)

    @property
    def names(self) -> tuple:
        return tuple(f.name for f in self.factors)

    @property
    def dim(self) -> int:
        return len(self.factors)

    def to_dict(self) -> dict:
        return {"format": FORMAT, "seed": self.seed, "method": self.method,
                "lhs_block": self.lhs_block, "factors": [f.to_dict() for f in self.factors]}

    @classmethod
    def from_dict(cls, d: dict) -> "UncertaintySpec":
        """From ``{"seed", "method", "lhs_block", "factors": [{...}, ...]}`` (TOML: ``factor``
        as an array of tables is accepted too). Every bad entry (unknown key, wrong type, nan,
        out of range) raises ``ValueError`` naming its path and what is allowed, e.g.
        ``factors[3].low: must be a number, got 'abc'``."""
        if not isinstance(d, dict):
            raise ValueError(f"spec: must be a table/dict, got {type(d).__name__}")
        d = dict(d)
        fmt = d.pop("format", FORMAT)
        if fmt != FORMAT:
            raise ValueError(f"format: must be {FORMAT!r}, got {fmt!r}")
        if "factor" in d and "factors" in d:
            raise ValueError("spec: give 'factors' or 'factor', not both")
        rows = d.pop("factors", d.pop("factor", None))
        if not isinstance(rows, list):
            raise ValueError("factors: must be a list of tables, one per factor")
        allowed = {"seed", "method", "lhs_block"}
        unknown = set(d) - allowed
        if unknown:
            raise ValueError(f"spec: unknown keys {sorted(unknown)}; allowed "
                             f"{sorted(allowed | {'factors', 'format'})}")
        fields = set(Factor.__dataclass_fields__)
        factors = []
        for i, row in enumerate(rows):
            if not isinstance(row, dict):
                raise ValueError(f"factors[{i}]: must be a table, got {type(row).__name__}")
            bad = set(row) - fields
            if bad:
                raise ValueError(f"factors[{i}]: unknown keys {sorted(bad)}; allowed "
                                 f"{sorted(fields)}")
            for field in ("name", "target"):
                if field not in row:
                    raise ValueError(f"factors[{i}].{field}: missing (every factor needs "
                                     "'name' and 'target')")
            try:
                factors.append(Factor(**row))
            except SpecError as exc:
                raise ValueError(f"factors[{i}].{exc.field}: {exc.why}") from None
        return cls(factors=tuple(factors), **d)

    @classmethod
    def from_toml(cls, path) -> "UncertaintySpec":
        if sys.version_info >= (3, 11):
            import tomllib
        else:  # pragma: no cover - Python 3.10
            import tomli as tomllib
        path = Path(path)
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"spec file {path}: not valid TOML ({exc})") from None
        return cls.from_dict(data)

    def to_toml(self) -> str:
        """TOML text that ``from_toml`` reads back to an equal spec."""
        lines = [f'format = "{FORMAT}"', f"seed = {self.seed}", f'method = "{self.method}"',
                 f"lhs_block = {self.lhs_block}", ""]
        for f in self.factors:
            lines.append("[[factors]]")
            for key, value in f.to_dict().items():
                if value is None:
                    continue  # TOML has no null: a missing index means all entries
                lines.append(f"{key} = {_toml_value(value)}")
            lines.append("")
        return "\n".join(lines)


def _toml_value(value) -> str:
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    return str(int(value))


def _check_overlaps(factors):
    """No parameter entry may be driven by two factors (the result would depend on order).

    ``current_speed`` and ``current_direction`` compose (polar coordinates of the horizontal
    current), but each excludes a ``current`` factor on its x or y component."""
    claimed: dict[str, dict] = {}
    for i, f in enumerate(factors):
        if f.target in CURRENT_TARGETS:
            group, entries = "current", {f.target}
        elif f.target == "current":
            group = "current"
            entries = set(f.index if f.index is not None else range(3))
            if entries & {0, 1}:
                entries |= set(CURRENT_TARGETS)
        elif f.bodies is not None or f.coordinates is not None:  # names: checked on the model
            group, entries = f.target, set(f.bodies or f.coordinates)
        else:
            group = f.target
            entries = set(f.index if f.index is not None else range(_target_length(f.target) or 1))
        taken = claimed.setdefault(group, {})
        shared = entries & set(taken)
        if shared:
            raise ValueError(f"factors[{i}].index: {f.name!r} drives entries of {f.target!r} "
                             f"that factors[{taken[min(shared, key=str)]}] already drives "
                             "(each entry at most one factor)")
        taken.update(dict.fromkeys(entries, i))


def _qmc(kind, d, rng):
    from scipy.stats import qmc

    cls = qmc.Sobol if kind == "sobol" else qmc.LatinHypercube
    try:
        return cls(d, scramble=True, rng=rng)
    except TypeError:  # scipy < 1.15 names it seed
        return cls(d, scramble=True, seed=rng)


def sample_unit(spec: UncertaintySpec, indices) -> np.ndarray:
    """Points of the unit cube ``(len(indices), spec.dim)`` in [0, 1) for members ``indices``.

    Member ``i``'s point depends only on ``spec`` and ``i`` (module docstring), so any batch,
    chunk or device layout of the same indices gets the same rows.
    """
    indices = np.asarray(indices)
    if indices.ndim != 1 or (indices.size and not np.issubdtype(indices.dtype, np.integer)):
        raise ValueError(f"indices: must be a 1-D integer array, got shape {indices.shape}, "
                         f"dtype {indices.dtype}")
    indices = indices.astype(np.int64)
    if indices.size and (indices.min() < 0 or indices.max() >= MAX_INDEX):
        raise ValueError(f"indices: must be in [0, 2^30), got [{indices.min()}, {indices.max()}]")
    out = np.empty((indices.size, spec.dim))
    if spec.method == "random":
        for row, i in enumerate(indices):
            out[row] = np.random.default_rng([spec.seed, int(i)]).random(spec.dim)
        return out
    if spec.method == "lhs":
        blocks = indices // spec.lhs_block
        for b in np.unique(blocks):
            design = _qmc("lhs", spec.dim, np.random.default_rng([spec.seed, int(b)])).random(
                spec.lhs_block)
            rows = blocks == b
            out[rows] = design[indices[rows] % spec.lhs_block]
        return out
    # sobol: contiguous runs of sorted indices, each reached by fast_forward from a fresh copy
    order = np.argsort(indices, kind="stable")
    sorted_idx = indices[order]
    breaks = np.flatnonzero(np.diff(sorted_idx) != 1) + 1
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*balance properties.*")
        for run in np.split(np.arange(sorted_idx.size), breaks):
            if not run.size:
                continue
            start, stop = int(sorted_idx[run[0]]), int(sorted_idx[run[-1]]) + 1
            engine = _qmc("sobol", spec.dim, np.random.default_rng(spec.seed))
            if start:
                engine.fast_forward(start)
            block = engine.random(stop - start)
            out[order[run]] = block[sorted_idx[run] - start]
    return out


def factor_values(spec: UncertaintySpec, unit) -> np.ndarray:
    """The draws ``(n, dim)`` of each factor (relative: multipliers; absolute: offsets in SI)."""
    unit = np.asarray(unit, np.float64)
    if unit.ndim != 2 or unit.shape[1] != spec.dim:
        raise ValueError(f"unit: expected shape (n, {spec.dim}), got {unit.shape}")
    return np.stack([f.ppf(unit[:, j]) for j, f in enumerate(spec.factors)], axis=1) \
        if unit.shape[0] else np.zeros((0, spec.dim))


class Ensemble(NamedTuple):
    """Sampled members: every leaf of ``plant`` and ``state0`` has a leading member axis."""

    plant: UVMSParams
    state0: State
    unit: np.ndarray  # (n, dim) points of the unit cube
    indices: np.ndarray  # (n,) member indices


def _apply(base: np.ndarray, f: Factor, draw: np.ndarray) -> np.ndarray:
    """``base`` (n, *shape) with factor ``f`` (draws (n,)) applied on its index entries."""
    return _apply_at(base, f.mode, f.index, draw)


def _apply_at(base: np.ndarray, mode: str, index, draw: np.ndarray) -> np.ndarray:
    """``base`` (n, *shape) with draws (n,) applied (``mode``) on the entries ``index`` of its
    first trailing axis (None: all)."""
    sel = slice(None) if index is None else list(index)
    w = draw.reshape((-1,) + (1,) * (base.ndim - 1))
    out = base.copy()
    if mode == "relative":
        out[:, sel] = base[:, sel] * w
    else:
        out[:, sel] = base[:, sel] + w
    return out


def _host_plants(spec: UncertaintySpec, draws: np.ndarray, base: UVMSParams) -> dict:
    """The plants' fields ``{name: (n, *shape)}`` in float64 for factor draws ``(n, dim)``
    (the initial-state factors are left to the caller); a factor with ``bodies`` is refused."""
    _refuse_bodies(spec)
    n = draws.shape[0]
    host = {k: np.broadcast_to(np.asarray(getattr(base, k), np.float64),
                               (n,) + FIELD_SHAPES[k]).copy() for k in FIELD_SHAPES}
    return _apply_factors(host, spec, draws,
                          lambda j, f, field: _apply(field, f, draws[:, j]))


def _apply_factors(host: dict, spec: UncertaintySpec, draws: np.ndarray, apply) -> dict:
    """``host`` with every factor's draws applied: ``apply(j, factor, field) -> field`` for
    the parameter fields, the current's speed and heading composed into ``host["current"]``;
    the initial-state factors are left to the caller."""
    speed = np.hypot(host["current"][:, 0], host["current"][:, 1])
    heading = np.arctan2(host["current"][:, 1], host["current"][:, 0])
    current_derived = False
    for j, f in enumerate(spec.factors):
        if f.target in STATE_TARGETS:
            continue
        if f.target == "current_speed":
            speed = speed * draws[:, j] if f.mode == "relative" else speed + draws[:, j]
            current_derived = True
        elif f.target == "current_direction":
            heading = heading + draws[:, j]
            current_derived = True
        else:
            host[f.target] = apply(j, f, host[f.target])
    if current_derived:
        if np.any(speed < 0):
            raise ValueError(f"current_speed: sampled speeds must be >= 0 m/s, got min "
                             f"{speed.min():g}; raise the factor's low bound")
        host["current"][:, 0] = speed * np.cos(heading)
        host["current"][:, 1] = speed * np.sin(heading)
    return host


def check_draws(spec: UncertaintySpec, base: UVMSParams | None = None) -> None:
    """Raise ``ValueError`` unless every draw ``spec`` can make gives a valid plant.

    Each parameter entry is driven by at most one factor, as a product with or a sum of its
    draw (monotone in it), and ``validate`` checks bounds on entries (masses > 0, volumes
    >= 0, finite, ...) or properties that a positive scale keeps (inertias SPD; relative
    factors on them are > 0). So every reachable plant is valid exactly when each factor alone,
    at either end of its range (its inverse CDF at the ends of the unit interval, as
    ``ppf`` clips them; +-8.2 std for an untruncated normal), gives a valid plant. The error
    names the factor's entry (``factors[<i>]``), that range and the field that fails. ``base``
    as in ``sample_ensemble``. Costs two plant validations per factor, whatever the ensemble.
    """
    _refuse_bodies(spec)
    base = scenario_plant("default") if base is None else base
    neutral = np.array([1.0 if f.mode == "relative" else 0.0 for f in spec.factors])
    for j, f in enumerate(spec.factors):
        if f.target in STATE_TARGETS:
            continue  # initial offsets: any finite value is a start
        try:
            ends = f.ppf(np.array([0.0, 1.0]))
        except ValueError as exc:  # a truncation that holds no probability mass
            raise ValueError(f"factors[{j}] ({f.name!r}): {exc}") from None
        draws = np.tile(neutral, (2, 1))
        draws[:, j] = ends
        try:
            validate(UVMSParams(**_host_plants(spec, draws, base)))
        except ValueError as exc:
            raise ValueError(f"factors[{j}] ({f.name!r}): its draws reach [{ends[0]:.6g}, "
                             f"{ends[1]:.6g}] ({f.mode}), which gives an invalid plant: {exc}; "
                             "narrow or truncate the factor (low/high)") from None


def sample_ensemble(spec: UncertaintySpec, indices, dtype=jnp.float64,
                    base: UVMSParams | None = None, zeta0=None) -> Ensemble:
    """Sampled plants and initial states for members ``indices``.

    ``base`` defaults to ``scenario_plant("default")`` (Tables 3.1-3.2 with the 0.2 m/s current
    along inertial x); the initial state is ``zeta0`` (default ``joint_task_initial_zeta()``;
    a task's ``initial_zeta()``, ``jaxuvms.scenarios``) at rest, plus the ``zeta0``/``xi0``
    offsets. Computed in float64 on the host, validated (``validate``: masses
    and volumes > 0, inertias SPD, ...), then cast to ``dtype``. ``check_draws`` proves the
    validation passes for every member before any is drawn.
    """
    dtype = _checked_dtype(dtype)
    base = scenario_plant("default") if base is None else base
    indices = np.asarray(indices)
    unit = sample_unit(spec, indices)
    draws = factor_values(spec, unit)
    n = indices.size
    host = _host_plants(spec, draws, base)
    zeta0 = joint_task_initial_zeta(np.float64) if zeta0 is None else zeta0
    states = {"zeta0": np.broadcast_to(np.asarray(zeta0, np.float64), (n, 9)).copy(),
              "xi0": np.zeros((n, 9))}
    for j, f in enumerate(spec.factors):
        if f.target in STATE_TARGETS:
            states[f.target] = _apply(states[f.target], f, draws[:, j])
    plant = UVMSParams(**{k: jnp.asarray(v, dtype) for k, v in host.items()})
    if n:
        validate(UVMSParams(**host))
    state0 = State(jnp.asarray(states["zeta0"], dtype), jnp.asarray(states["xi0"], dtype))
    return Ensemble(plant=plant, state0=state0, unit=unit, indices=indices.astype(np.int64))


def _checked_dtype(dtype):
    """``dtype`` as a NumPy dtype: float32, or float64 with ``jax_enable_x64`` on."""
    dtype = jnp.dtype(dtype)
    if dtype not in (jnp.float32, jnp.float64):
        raise ValueError(f"dtype: must be float32 or float64, got {dtype}")
    if dtype == jnp.float64 and not jax.config.read("jax_enable_x64"):
        raise ValueError("dtype: float64 needs jax_enable_x64")
    return dtype


def _refuse_bodies(spec: UncertaintySpec) -> None:
    for j, f in enumerate(spec.factors):
        for key, what in (("bodies", "bodies"), ("coordinates", "coordinates")):
            if getattr(f, key) is not None:
                raise ValueError(f"factors[{j}].{key} ({f.name!r}): {what} names address a "
                                 f"model's {what} (--model); the seed's factors use index")


def model_coordinate_names(structure) -> dict:
    """``{name: coordinate index}`` a start-state factor of a model may give: the names of
    ``studies.models.coordinates`` (``x y z phi theta psi`` of a floating base, then the
    joints), and ``roll pitch yaw`` for ``phi theta psi``."""
    names = {c: i for i, c in enumerate(model_coordinates(structure)[0])}
    if structure.base == "floating":
        names.update({alias: names[c] for alias, c in ANGLE_ALIASES.items()})
    return names


def _model_entries(spec: UncertaintySpec, structure) -> list:
    """Per factor, the body indices it drives (None: all entries, or a non-body target);
    ``ValueError`` naming the factor for a target a model lacks or an unknown body."""
    entries = []
    nb = structure.n_bodies
    for j, f in enumerate(spec.factors):
        where = f"factors[{j}] ({f.name!r})"
        if f.target not in MODEL_TARGETS:
            raise ValueError(f"{where}.target: on a model must be one of {MODEL_TARGETS}, got "
                             f"{f.target!r}")
        if f.target in STATE_TARGETS:
            allowed = model_coordinate_names(structure)
            if f.index is not None:
                raise ValueError(f"{where}.index: a start-state factor of a model names its "
                                 f"coordinates (coordinates = [...]), one or more of "
                                 f"{list(allowed)}; got index {list(f.index)}")
            unknown = [c for c in f.coordinates or () if c not in allowed]
            if unknown:
                raise ValueError(f"{where}.coordinates: no coordinate {unknown[0]!r} in model "
                                 f"{structure.name!r}; its coordinates are {list(allowed)}")
            entries.append(None if f.coordinates is None else
                           tuple(allowed[c] for c in f.coordinates))
        elif f.bodies is not None:
            unknown = [b for b in f.bodies if b not in structure.bodies]
            if unknown:
                raise ValueError(f"{where}.bodies: no body {unknown[0]!r} in model "
                                 f"{structure.name!r}; its bodies are {list(structure.bodies)}")
            entries.append(tuple(structure.body_index(b) for b in f.bodies))
        elif f.index is not None and f.target in MODEL_BODY_TARGETS:
            if max(f.index) >= nb:
                raise ValueError(f"{where}.index: body indices of model {structure.name!r} are "
                                 f"in [0, {nb - 1}], got {list(f.index)}")
            entries.append(f.index)
        else:
            entries.append(f.index)
    claimed: dict[str, dict] = {}  # each body or coordinate entry at most one factor
    names = {t: structure.bodies for t in MODEL_BODY_TARGETS}
    names.update(dict.fromkeys(STATE_TARGETS, model_coordinates(structure)[0]))
    for j, (f, idx) in enumerate(zip(spec.factors, entries)):
        if f.target not in names:
            continue  # the current: checked with the spec
        taken = claimed.setdefault(f.target, {})
        mine = set(range(len(names[f.target])) if idx is None else idx)
        shared = mine & set(taken)
        if shared:
            what = "body" if f.target in MODEL_BODY_TARGETS else "coordinate"
            raise ValueError(f"factors[{j}] ({f.name!r}): drives {what} "
                             f"{names[f.target][min(shared)]!r} of {f.target!r}, which "
                             f"factors[{taken[min(shared)]}] already drives (each entry at most "
                             f"one factor)")
        taken.update(dict.fromkeys(mine, j))
    return entries


def _host_model_plants(spec: UncertaintySpec, draws: np.ndarray, base: Model,
                       entries: list) -> dict:
    """The model plants' fields ``{name: (n, *shape)}`` in float64 for draws ``(n, dim)``;
    ``entries`` per factor as ``_model_entries`` resolves them (the start-state factors are
    left to the caller)."""
    shapes = field_shapes(base.structure)
    n = draws.shape[0]
    host = {k: np.broadcast_to(np.asarray(getattr(base.params, k), np.float64),
                               (n,) + shapes[k]).copy() for k in shapes}
    return _apply_factors(host, spec, draws,
                          lambda j, f, field: _apply_at(field, f.mode, entries[j], draws[:, j]))


def check_model_draws(spec: UncertaintySpec, base: Model) -> None:
    """``check_draws`` for a model: every factor's entries exist (its target a
    ``MODEL_TARGETS`` field, its bodies the model's), and each factor alone at either end of
    its range gives a plant ``validate_model`` accepts (the same argument as ``check_draws``;
    a start-state factor's coordinates exist, and any finite offset is a start).
    """
    entries = _model_entries(spec, base.structure)
    neutral = np.array([1.0 if f.mode == "relative" else 0.0 for f in spec.factors])
    for j, f in enumerate(spec.factors):
        if f.target in STATE_TARGETS:
            continue
        try:
            ends = f.ppf(np.array([0.0, 1.0]))
        except ValueError as exc:
            raise ValueError(f"factors[{j}] ({f.name!r}): {exc}") from None
        draws = np.tile(neutral, (2, 1))
        draws[:, j] = ends
        try:
            validate_model(base.structure,
                           ModelParams(**_host_model_plants(spec, draws, base, entries)))
        except ValueError as exc:
            raise ValueError(f"factors[{j}] ({f.name!r}): its draws reach [{ends[0]:.6g}, "
                             f"{ends[1]:.6g}] ({f.mode}), which gives an invalid plant: {exc}; "
                             "narrow or truncate the factor (low/high)") from None


class ModelEnsemble(NamedTuple):
    """Sampled members of a model: ``plant`` a ``Model`` whose parameters have a leading
    member axis; ``state0`` the members' starts (``zeta0`` plus the start-state offsets)."""

    plant: Model
    state0: State
    unit: np.ndarray  # (n, dim) points of the unit cube
    indices: np.ndarray  # (n,) member indices


def sample_model_ensemble(spec: UncertaintySpec, indices, base: Model, dtype=jnp.float64,
                          zeta0=None) -> ModelEnsemble:
    """Sampled plants of ``base`` (a ``Model``, e.g. ``with_plant_current(model)``) for
    members ``indices``, drawn as ``sample_ensemble`` draws (the same unit points), validated
    with ``validate_model`` in float64 and cast to ``dtype``; member ``i`` starts at ``zeta0``
    (default zeros, (n_dof,)) at rest plus its ``zeta0``/``xi0`` offsets on the named
    coordinates."""
    dtype = _checked_dtype(dtype)
    indices = np.asarray(indices)
    unit = sample_unit(spec, indices)
    draws = factor_values(spec, unit)
    entries = _model_entries(spec, base.structure)
    host = _host_model_plants(spec, draws, base, entries)
    n, n_dof = indices.size, base.structure.n_dof
    if n:
        validate_model(base.structure, ModelParams(**host))
    zeta0 = np.zeros(n_dof) if zeta0 is None else np.asarray(zeta0, np.float64)
    states = {"zeta0": np.broadcast_to(zeta0, (n, n_dof)).copy(), "xi0": np.zeros((n, n_dof))}
    for j, f in enumerate(spec.factors):
        if f.target in STATE_TARGETS:
            states[f.target] = _apply_at(states[f.target], f.mode, entries[j], draws[:, j])
    plant = Model(base.structure, ModelParams(**{k: jnp.asarray(v, dtype)
                                                for k, v in host.items()}))
    state0 = State(jnp.asarray(states["zeta0"], dtype), jnp.asarray(states["xi0"], dtype))
    return ModelEnsemble(plant=plant, state0=state0, unit=unit,
                         indices=indices.astype(np.int64))


def default_model_spec(model: Model, seed: int = 0, method: str = "sobol") -> UncertaintySpec:
    """``default_spec`` carried over to ``model`` by the rule of the module docstring: a
    vehicle factor (``index`` (0,)) on the base body of a floating base (dropped for a fixed
    base), a link factor on every other body, a factor over all entries on every body, by
    name; the current's factors kept; the start offsets of x, y, z on a floating base and the
    joints' offset law on every joint, by coordinate name."""
    structure = model.structure
    others = tuple(structure.bodies[1:])
    floating = structure.base == "floating"
    factors, joint_law = [], None
    for f in default_spec().factors:
        if f.target in STATE_TARGETS:
            (i,) = f.index
            if i >= 6:  # q1..q3: one law (default_spec), carried to every joint below
                joint_law = joint_law or f
            elif floating:
                factors.append(replace(f, index=None, coordinates=(BASE_COORDINATES[i],)))
            continue
        if f.target in MODEL_BODY_TARGETS and f.index is not None:
            if f.index == (0,):
                if structure.base != "floating":
                    continue
                bodies = (structure.bodies[0],)
            else:
                bodies = others
            f = replace(f, index=None, bodies=bodies)
        factors.append(f)
    factors += [replace(joint_law, name=f"{j.name}_0", index=None, coordinates=(j.name,))
                for j in structure.joints]
    return UncertaintySpec(factors=tuple(factors), seed=seed, method=method)


def default_spec(seed: int = 0, method: str = "sobol") -> UncertaintySpec:
    """The built-in uncertainty around the joint task's plant (``scenario_plant("default")``).

    Relative factors (multipliers of the Tables 3.1-3.2 values): vehicle mass U(0.95, 1.05),
    link masses U(0.9, 1.1); rigid-body inertias U(0.9, 1.1) (vehicle; links); added mass
    U(0.7, 1.3) (vehicle; links), the size of the nominal model's own 30% error; vehicle linear
    and quadratic damping U(0.7, 1.3); link drag coefficients log-normal, median 1, log-std 0.2,
    truncated to [0.5, 2]; vehicle volume normal N(1, 0.005) truncated to +-1.5% (1% of the
    volume is 18.5 N of buoyancy against a net weight of ~337 N), link volumes U(0.9, 1.1);
    current speed U(0.5, 1.5) times 0.2 m/s. Absolute: current heading U(-pi, pi) rad about
    inertial z (any direction); initial offsets, one factor per coordinate: vehicle x, y, z
    N(0, 0.01 m) truncated to +-3 cm, joints q1..q3 U(-0.02, 0.02) rad. 19 factors.
    """
    F = Factor
    factors = (
        F("vehicle_mass", "mass", low=0.95, high=1.05, index=(0,)),
        F("link_masses", "mass", low=0.9, high=1.1, index=(1, 2, 3)),
        F("vehicle_inertia", "inertia", low=0.9, high=1.1, index=(0,)),
        F("link_inertias", "inertia", low=0.9, high=1.1, index=(1, 2, 3)),
        F("vehicle_added_mass", "added_mass", low=0.7, high=1.3, index=(0,)),
        F("link_added_mass", "added_mass", low=0.7, high=1.3, index=(1, 2, 3)),
        F("linear_damping", "linear_damping", low=0.7, high=1.3),
        F("quadratic_damping", "quadratic_damping", low=0.7, high=1.3),
        F("link_drag", "drag_coefficient", "lognormal", mean=0.0, std=0.2, low=0.5, high=2.0),
        F("vehicle_volume", "volume", "normal", mean=1.0, std=0.005, low=0.985, high=1.015,
          index=(0,)),
        F("link_volumes", "volume", low=0.9, high=1.1, index=(1, 2, 3)),
        F("current_speed", "current_speed", low=0.5, high=1.5),
        F("current_direction", "current_direction", low=-math.pi, high=math.pi,
          mode="absolute"),
    ) + tuple(
        F(f"{c}0", "zeta0", "normal", mean=0.0, std=0.01, low=-0.03, high=0.03,
          mode="absolute", index=(i,)) for i, c in enumerate("xyz")
    ) + tuple(
        F(f"q{j}0", "zeta0", low=-0.02, high=0.02, mode="absolute", index=(5 + j,))
        for j in (1, 2, 3)
    )
    return UncertaintySpec(factors=factors, seed=seed, method=method)


__all__ = [
    "ANGLE_ALIASES",
    "DISTRIBUTIONS",
    "Ensemble",
    "Factor",
    "HELD_OUT_OFFSET",
    "METHODS",
    "MODEL_TARGETS",
    "MODES",
    "ModelEnsemble",
    "TARGETS",
    "SpecError",
    "UncertaintySpec",
    "check_draws",
    "check_model_draws",
    "default_model_spec",
    "default_spec",
    "factor_values",
    "model_coordinate_names",
    "sample_ensemble",
    "sample_model_ensemble",
    "sample_unit",
]
