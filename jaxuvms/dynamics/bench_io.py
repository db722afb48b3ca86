"""Bench files: a ``BenchParams`` (the Chapter 5 arm and its AX-12A servo model) in TOML.

Three tables, every ``BenchParams`` field once, each per-joint entry a list of 4 numbers in
joint order (``link_inertia`` 4 rows of [Ixx, Iyy, Izz]); the unit of each entry is written as
a comment beside it by ``save_bench``:

  ``[arm]``       ``link_mass`` kg, ``link_length`` m, ``link_com`` m, ``link_inertia`` kg m^2,
                  ``rotor_inertia`` kg m^2, ``gravity`` m/s^2, ``zero_offset`` rad;
  ``[friction]``  ``static_friction`` N m, ``friction_velocity`` rad/s,
                  ``viscous_friction`` N m s/rad;
  ``[servo]``     ``stall_torque`` N m, ``no_load_speed`` rad/s, ``compliance_margin`` counts,
                  ``compliance_slope`` counts, ``punch`` counts, ``speed_loop_gain`` (1).

The meaning and range of each field are ``bench_arm.BenchParams``'s and
``bench_arm.validate``'s. Every entry is required (a file states the whole bench; write the
seed's with ``save_bench(bench_arm.seed_bench(), path)`` and edit it). Errors raise
``model_io.ModelFileError`` naming the file, the entry (``servo.punch``) and what is allowed.
``save_bench`` writes each number in Python's shortest round-trip repr, so
``load_bench(save_bench(p))`` gives ``p`` bit for bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser, as a package
    import tomli as tomllib

from jaxuvms.dynamics import bench_arm
from jaxuvms.dynamics.model_io import EntryReader, ModelFileError
from jaxuvms.dynamics.params import concrete_fields

# table -> ((field, unit), ...): the file's layout, every BenchParams field exactly once.
TABLES = {
    "arm": (("link_mass", "kg"), ("link_length", "m, proximal joint to next joint"),
            ("link_com", "m, centre of mass from the proximal joint"),
            ("link_inertia", "kg m^2, [Ixx, Iyy, Izz] about the centre, link frame"),
            ("rotor_inertia", "kg m^2, reflected motor inertia at the joint"),
            ("gravity", "m/s^2"), ("zero_offset", "rad, link angle at 512 counts")),
    "friction": (("static_friction", "N m, Coulomb level"),
                 ("friction_velocity",
                  "rad/s, the controllers' tanh width (the plant's Coulomb friction is exact)"),
                 ("viscous_friction", "N m s/rad, beyond the back EMF")),
    "servo": (("stall_torque", "N m"), ("no_load_speed", "rad/s"),
              ("compliance_margin", "counts, dead band"),
              ("compliance_slope", "counts from the margin to full output"),
              ("punch", "counts 0..1023, minimum output outside the margin"),
              ("speed_loop_gain", "dimensionless, moving-speed loop")),
}
FIELD_TABLE = {field: table for table, entries in TABLES.items() for field, _ in entries}

_HEADER = ("# jaxuvms bench file (jaxuvms.dynamics.bench_io): the Chapter 5 arm and its AX-12A\n"
           "# servo model. SI units (counts where stated); per-joint lists in joint order 1-4.\n")


def load_bench(path, dtype=None) -> bench_arm.BenchParams:
    """The validated ``BenchParams`` of the bench file ``path``.

    ``dtype`` (float32 or float64) defaults to JAX's default float type. Raises
    ``ModelFileError`` naming the entry at fault (unknown or missing keys, wrong shapes,
    non-finite numbers, a value outside ``bench_arm.validate``'s range),
    ``FileNotFoundError`` for a missing file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no bench file {str(path)!r}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(str(path), "(syntax)", f"not valid TOML: {exc}") from None
    return from_dict(data, source=str(path), dtype=dtype)


def from_dict(data: dict, source: str = "<bench>", dtype=None) -> bench_arm.BenchParams:
    """The validated ``BenchParams`` of a parsed bench file (the dict ``tomllib`` returns)."""
    rd = EntryReader(source)
    rd.table(data, "", tuple(TABLES), required=tuple(TABLES))
    fields = {}
    for table, entries in TABLES.items():
        names = tuple(name for name, _ in entries)
        values = rd.table(data[table], table, names, required=names)
        for name in names:
            shape = bench_arm.FIELD_SHAPES[name]
            what = ("a real number" if not shape else
                    f"{shape[0]} rows of {shape[1]} real numbers" if len(shape) == 2 else
                    f"{shape[0]} real numbers (joints 1-4)")
            fields[name] = rd.numbers(values[name], f"{table}.{name}", shape, what)
    try:
        return bench_arm.bench_params(**fields, dtype=dtype)
    except ValueError as exc:  # validate's message starts with the field's name
        name, _, reason = str(exc).partition(": ")
        if name not in FIELD_TABLE:
            raise
        raise ModelFileError(source, f"{FIELD_TABLE[name]}.{name}", reason) from None


def _toml_value(arr: np.ndarray) -> str:
    if arr.ndim == 0:
        return repr(float(arr))
    return "[" + ", ".join(_toml_value(x) for x in arr) + "]"


def save_bench(params: bench_arm.BenchParams, path) -> Path:
    """Write ``params`` (concrete, unbatched, valid) as a bench file; return its path.

    Raises ``ValueError`` for batched or invalid parameters (``bench_arm.validate``).
    """
    bench_arm.validate(params)
    arrays = concrete_fields(params, bench_arm.FIELD_SHAPES)
    for name, arr in arrays.items():
        if arr.shape != bench_arm.FIELD_SHAPES[name]:
            raise ValueError(f"{name}: save_bench needs unbatched parameters, got shape "
                             f"{arr.shape} (expected {bench_arm.FIELD_SHAPES[name]})")
    lines = [_HEADER.rstrip("\n")]
    for table, entries in TABLES.items():
        lines += ["", f"[{table}]"]
        lines += [f"{name} = {_toml_value(np.asarray(arrays[name], np.float64))}  # {unit}"
                  for name, unit in entries]
    path = Path(path)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
