"""Model files: a UVMS described in TOML, ``load``/``save`` and the built-in models by name.

The format (``docs/model_format.md`` has the full reference and an example) is SI throughout:
m, kg, s, rad, kg m^2, m^3, kg/m^3, m/s^2, m/s; frames as in ``jaxuvms.dynamics.model``
(URDF's joint placements, marine NED inertial frame: z down, gravity along +z). Tables:

  ``[model]``      ``name``, ``base`` ("floating" vehicle or "fixed" to the inertial frame);
  ``[water]``      ``rho`` kg/m^3, ``gravity`` m/s^2, optional ``current`` (3,) m/s inertial;
  ``[[bodies]]``   base body first, then one body per joint in joint order: ``name``, ``mass``,
                   ``inertia`` about the centre of mass ([ixx, iyy, izz, ixy, ixz, iyz] or
                   3x3), optional ``com`` (default the body origin), ``volume`` with ``cob``
                   (both or neither), and at most one of
                   ``hydrodynamics = { added_mass, linear_damping, quadratic_damping }`` (Fossen
                   coefficients; ``added_mass`` 6 diagonal numbers or 6x6 about the body
                   origin, each optional, default 0) or
                   ``cylinder = { length, radius, axis, centre, drag_coefficient, drag_width }``
                   (strip-theory added mass (2.25), derived unless ``added_mass`` is given, and
                   cross-flow drag (2.29)-(2.32)). A fixed base gives only its ``name``.
  ``[[joints]]``   ``name``, ``type`` ("revolute"/"prismatic"), ``parent``, ``child`` (body
                   names; joint ``i``'s child is ``bodies[i + 1]``), ``axis`` (unit vector of
                   the child frame), ``origin = { xyz, rpy }`` or ``origin = { xyz, rotation }``
                   (the child frame in the parent's at q = 0; ``rpy`` is URDF's roll, pitch,
                   yaw, ``rotation`` a 3x3 matrix whose columns are the child axes).
  ``[tool]``       optional: ``position`` (3,) m, the end-effector (tool) point in the frame
                   of the last body (``bodies[-1]``); without it the last body's origin.

Errors: every problem in a file raises one ``ModelFileError`` (a ``ValueError``) naming the
file, the path of the bad entry (``bodies[2].inertia``, ``joints[1].axis``) and what is
allowed: unknown and missing keys, wrong types and shapes are found while reading; the ranges
(mass > 0, inertia positive definite and triangle inequality, ...) by
``model.validate_model``, whose field and body are mapped back to the entry of the file.

``save`` writes every number with Python's shortest round-trip repr, so ``load(save(m))``
gives ``m`` bit for bit (a cylinder's added mass is written only where it differs from the
derived one; a rotation as ``rpy`` only where that reproduces it exactly).
"""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import NamedTuple

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser, as a package
    import tomli as tomllib

from jaxuvms.dynamics.model import (
    Joint,
    Model,
    Structure,
    body_field_zeros,
    model_params,
    placement_rotation,
    strip_added_mass,
    validate_model,
)

MODELS_DIR = Path(__file__).with_name("models")

_TOP = ("model", "water", "bodies", "joints", "tool")
_REQUIRED_TOP = ("model", "water", "bodies", "joints")
_TOOL_KEYS = ("position",)
_MODEL_KEYS = ("name", "base")
_WATER_KEYS = ("rho", "gravity", "current")
_BODY_KEYS = ("name", "mass", "com", "inertia", "volume", "cob", "hydrodynamics", "cylinder")
_COEFF_KEYS = ("added_mass", "linear_damping", "quadratic_damping")
_CYL_KEYS = ("length", "radius", "axis", "centre", "drag_coefficient", "drag_width",
             "added_mass")
_JOINT_KEYS = ("name", "type", "parent", "child", "axis", "origin")
_ORIGIN_KEYS = ("xyz", "rpy", "rotation")
# The TOML entry (below bodies[i]) holding each per-body ModelParams field.
_BODY_FIELD_PATH = {
    "mass": "mass", "com": "com", "inertia": "inertia", "volume": "volume", "cob": "cob",
    "linear_damping": "hydrodynamics.linear_damping",
    "quadratic_damping": "hydrodynamics.quadratic_damping",
    "cylinder_length": "cylinder.length", "cylinder_radius": "cylinder.radius",
    "cylinder_centre": "cylinder.centre", "drag_coefficient": "cylinder.drag_coefficient",
    "drag_width": "cylinder.drag_width",
}
_VALIDATE_MESSAGE = re.compile(r"^(\w+)\[(\d+)\] \((body|joint) [^)]*\): (.*)$", re.DOTALL)
_HEADER = ("# jaxuvms model file (jaxuvms.dynamics.model_io). SI units: m, kg, s, rad, kg m^2,\n"
           "# m^3, kg/m^3, m/s^2, m/s; NED inertial frame (z down, gravity along +z);\n"
           "# inertia = [ixx, iyy, izz, ixy, ixz, iyz] about the centre of mass, body axes.\n")


class ModelFileError(ValueError):
    """A model file that cannot be used: ``source`` (the file), ``path`` (the bad entry, e.g.
    ``bodies[2].inertia``) and ``reason`` (what is wrong and what is allowed)."""

    def __init__(self, source: str, path: str, reason: str):
        self.source, self.path, self.reason = source, path, reason
        super().__init__(f"{source}: {path}: {reason}")


def builtin_names() -> tuple:
    """Names of the built-in models (``load(name)``), sorted."""
    return tuple(sorted(p.stem for p in MODELS_DIR.glob("*.toml")))


def builtin_path(name: str) -> Path:
    """The file of the built-in model ``name``; ``ValueError`` listing the names otherwise."""
    if name not in builtin_names():
        raise ValueError(f"no built-in model {name!r}; built-in models: {builtin_names()}")
    return MODELS_DIR / f"{name}.toml"


def load(path_or_name, dtype=None) -> Model:
    """The validated ``Model`` of a model file, or of a built-in model by name
    (``builtin_names()``; a name is looked up only when no such file exists).

    ``dtype`` (float32 or float64) defaults to JAX's default float type. Raises
    ``ModelFileError`` naming the entry at fault, ``FileNotFoundError`` for a missing file.
    """
    path = Path(path_or_name)
    if not path.exists():
        if str(path_or_name) in builtin_names():
            path = builtin_path(str(path_or_name))
        else:
            raise FileNotFoundError(f"no model file {str(path_or_name)!r} and no built-in model "
                                    f"of that name; built-in models: {builtin_names()}")
    text = path.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(str(path), "(syntax)", f"not valid TOML: {exc}") from None
    return from_dict(data, source=str(path), dtype=dtype)


def save(model: Model, path) -> Path:
    """Write ``model`` (concrete, unbatched parameters) as a model file; return its path.

    Needs ``tomli-w`` (``pip install jaxuvms[model]``). ``load`` of the file gives the same
    model bit for bit (numbers in shortest round-trip repr).
    """
    try:
        import tomli_w
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("saving model files needs tomli-w: `pip install jaxuvms[model]`") \
            from exc
    path = Path(path)
    path.write_text(_HEADER + tomli_w.dumps(to_dict(model)), encoding="utf-8")
    return path


# --- reading --------------------------------------------------------------------------------

class EntryReader:
    """Typed access to the entries of a parsed TOML file (``source`` names it); every failure
    raises ``ModelFileError`` naming the entry's path."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, path: str, reason: str):
        raise ModelFileError(self.source, path, reason)

    def table(self, value, path: str, allowed, required=()) -> dict:
        if not isinstance(value, dict):
            self.fail(path, f"expected a table, got {_shown(value)}")
        unknown = [k for k in value if k not in allowed]
        if unknown:
            self.fail(f"{path}.{unknown[0]}" if path else unknown[0],
                      f"unknown key; allowed here: {', '.join(allowed)}")
        for key in required:
            if key not in value:
                self.fail(f"{path}.{key}" if path else key, "missing (required)")
        return value

    def string(self, value, path: str, choices=None) -> str:
        if not isinstance(value, str) or not value:
            self.fail(path, f"expected a non-empty string, got {_shown(value)}")
        if choices is not None and value not in choices:
            self.fail(path, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
        return value

    def numbers(self, value, path: str, shape: tuple, what: str) -> np.ndarray:
        """Real numbers (TOML integers or floats, not booleans) of exactly ``shape``."""
        def ok(v, dims):
            if not dims:
                return isinstance(v, (int, float)) and not isinstance(v, bool)
            return isinstance(v, list) and len(v) == dims[0] and all(ok(x, dims[1:]) for x in v)
        if not ok(value, shape):
            self.fail(path, f"expected {what}, got {_shown(value)}")
        arr = np.asarray(value, dtype=np.float64)
        if not np.all(np.isfinite(arr)):
            self.fail(path, f"all values must be finite, got {_shown(value)}")
        return arr

    def scalar(self, value, path: str) -> float:
        return float(self.numbers(value, path, (), "a real number"))

    def vec3(self, value, path: str) -> np.ndarray:
        return self.numbers(value, path, (3,), "3 real numbers [x, y, z]")

    def inertia(self, value, path: str) -> np.ndarray:
        if isinstance(value, list) and value and isinstance(value[0], list):
            return self.numbers(value, path, (3, 3), "a 3x3 matrix or 6 numbers "
                                "[ixx, iyy, izz, ixy, ixz, iyz]")
        ixx, iyy, izz, ixy, ixz, iyz = self.numbers(
            value, path, (6,), "6 numbers [ixx, iyy, izz, ixy, ixz, iyz] or a 3x3 matrix")
        return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])

    def six_by_six(self, value, path: str) -> np.ndarray:
        if isinstance(value, list) and value and isinstance(value[0], list):
            return self.numbers(value, path, (6, 6), "a 6x6 matrix or 6 diagonal numbers")
        return np.diag(self.numbers(value, path, (6,), "6 diagonal numbers or a 6x6 matrix"))


def _shown(value) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def from_dict(data: dict, source: str = "<model>", dtype=None) -> Model:
    """The validated ``Model`` of a parsed model file (the dict ``tomllib`` returns);
    ``source`` names it in errors. See the module docstring for the keys."""
    rd = EntryReader(source)
    rd.table(data, "", _TOP, required=_REQUIRED_TOP)
    head = rd.table(data["model"], "model", _MODEL_KEYS, required=_MODEL_KEYS)
    name = rd.string(head["name"], "model.name")
    base = rd.string(head["base"], "model.base", ("floating", "fixed"))
    water = rd.table(data["water"], "water", _WATER_KEYS, required=("rho", "gravity"))
    bodies, joints = data["bodies"], data["joints"]
    if not isinstance(bodies, list) or not bodies:
        rd.fail("bodies", "expected an array of tables [[bodies]] (the base body first)")
    if not isinstance(joints, list):
        rd.fail("joints", "expected an array of tables [[joints]] (`joints = []` for none)")
    if len(bodies) != len(joints) + 1:
        rd.fail("bodies", f"expected {len(joints) + 1} bodies (the base and one child per "
                          f"joint) for {len(joints)} joints, got {len(bodies)}")
    nb = len(bodies)
    fields = body_field_zeros(nb)
    names, hydro, cyl_axis, explicit_added = [], [], [], {}
    for i, entry in enumerate(bodies):
        kind, axis = _read_body(rd, entry, i, base, fields, explicit_added)
        names.append(entry["name"])
        hydro.append(kind)
        cyl_axis.append(axis)
    if len(set(names)) != nb:
        dup = next(n for n in names if names.count(n) > 1)
        rd.fail(f"bodies[{names.index(dup, names.index(dup) + 1)}].name",
                f"{dup!r} is used twice; body names must be unique")
    joint_objs, parents, positions, rotations = [], [], [], []
    for j, entry in enumerate(joints):
        joint, parent, xyz, rot = _read_joint(rd, entry, j, names, dtype)
        joint_objs.append(joint)
        parents.append(parent)
        positions.append(xyz)
        rotations.append(rot)
    joint_names = [j.name for j in joint_objs]
    for j, jn in enumerate(joint_names):
        if jn in joint_names[:j]:
            rd.fail(f"joints[{j}].name", f"{jn!r} is used twice; joint names must be unique")
    rho = rd.scalar(water["rho"], "water.rho")
    gravity = rd.scalar(water["gravity"], "water.gravity")
    current = rd.vec3(water.get("current", [0.0, 0.0, 0.0]), "water.current")
    fields["joint_position"] = np.asarray(positions).reshape(len(joints), 3)
    fields["joint_rotation"] = np.asarray(rotations).reshape(len(joints), 3, 3)
    fields["tool_position"] = read_tool(rd, data.get("tool", {}), "tool")
    structure = Structure(name=name, base=base, bodies=tuple(names), joints=tuple(joint_objs),
                          parents=tuple(parents), hydro=tuple(hydro),
                          cylinder_axis=tuple(cyl_axis))
    return from_fields(structure, fields, rho, gravity, current, explicit_added, source, dtype)


def from_fields(structure: Structure, fields: dict, rho: float, gravity: float, current,
                explicit_added=(), source: str = "<model>", dtype=None,
                body_label=lambda i: f"bodies[{i}]",
                joint_label=lambda j: f"joints[{j}]") -> Model:
    """The validated ``Model`` of ``structure`` with the per-body and per-joint ``ModelParams``
    host arrays ``fields``: the numbers as given are validated first (ranges of mass, radius,
    rho, ...), then each "cylinder" body not in ``explicit_added`` gets its strip-theory added
    mass (``model.strip_added_mass``). A ``validate_model`` error becomes a
    ``ModelFileError`` at the file entry of the field (``body_label(i).inertia``, ...)."""
    rd = EntryReader(source)
    fields = {k: np.array(v, dtype=np.float64) for k, v in fields.items()}
    derived = [i for i, kind in enumerate(structure.hydro) if kind == "cylinder"
               and i not in explicit_added]
    for stage in ("given", "derived"):
        if stage == "derived":
            for i in derived:
                fields["added_mass"][i] = np.asarray(strip_added_mass(
                    fields["mass"][i], fields["cylinder_radius"][i],
                    fields["cylinder_length"][i], rho, structure.cylinder_axis[i],
                    fields["cylinder_centre"][i]), np.float64)
        try:
            params = model_params(structure, dtype=dtype, rho=rho, gravity=gravity,
                                  current=current, **fields)
        except ValueError as exc:
            path, reason = _file_path(str(exc), structure.hydro, explicit_added, body_label,
                                      joint_label)
            rd.fail(path, reason)
    return Model(structure, params)


def read_tool(rd: EntryReader, entry, path: str) -> np.ndarray:
    """The ``position`` (3,) m of a ``[tool]`` table (``{}``: the last body's origin, zeros);
    its range is ``validate_model``'s."""
    tool = rd.table(entry, path, _TOOL_KEYS)
    return rd.vec3(tool.get("position", [0.0, 0.0, 0.0]), f"{path}.position")


class BodyHydro(NamedTuple):
    """The hydrodynamic entries of one body as a file gives them (body frame, SI).

    kind: "none", "coefficients" or "cylinder"; volume m^3 and cob (3,) m; added_mass (6, 6)
    about the body origin, or None for a cylinder whose strip-theory added mass is derived;
    linear_damping, quadratic_damping (6,); cylinder: None or a dict of ``length``,
    ``radius``, ``axis`` (unit tuple), ``centre`` (3,), ``drag_coefficient``, ``drag_width``.
    """

    kind: str
    volume: float
    cob: np.ndarray
    added_mass: np.ndarray | None
    linear_damping: np.ndarray
    quadratic_damping: np.ndarray
    cylinder: dict | None


def read_body_hydrodynamics(entry: dict, where: str, source: str) -> BodyHydro:
    """The ``volume``/``cob``/``hydrodynamics``/``cylinder`` entries of the body table
    ``entry`` (other keys are not looked at); ``where`` (e.g. ``bodies[2]``) and ``source``
    name it in a ``ModelFileError``."""
    rd = EntryReader(source)
    if ("volume" in entry) != ("cob" in entry):
        missing = "cob" if "volume" in entry else "volume"
        rd.fail(f"{where}.{missing}", "missing: give volume (m^3) and cob (centre of "
                                      "buoyancy, m) together, or neither")
    volume, cob = 0.0, np.zeros(3)
    if "volume" in entry:
        volume = rd.scalar(entry["volume"], f"{where}.volume")
        cob = rd.vec3(entry["cob"], f"{where}.cob")
    zeros6 = np.zeros(6)
    if "hydrodynamics" in entry and "cylinder" in entry:
        rd.fail(f"{where}.cylinder", "give either hydrodynamics (coefficients) or cylinder "
                                     "(strip theory), not both")
    if "hydrodynamics" in entry:
        sub = rd.table(entry["hydrodynamics"], f"{where}.hydrodynamics", _COEFF_KEYS)
        added = (rd.six_by_six(sub["added_mass"], f"{where}.hydrodynamics.added_mass")
                 if "added_mass" in sub else np.zeros((6, 6)))
        damping = [rd.numbers(sub[key], f"{where}.hydrodynamics.{key}", (6,),
                              "6 numbers (surge, sway, heave, roll, pitch, yaw)")
                   if key in sub else zeros6 for key in ("linear_damping", "quadratic_damping")]
        return BodyHydro("coefficients", volume, cob, added, *damping, None)
    if "cylinder" in entry:
        path = f"{where}.cylinder"
        sub = rd.table(entry["cylinder"], path, _CYL_KEYS, required=_CYL_KEYS[:-1])
        cyl = {key: rd.scalar(sub[key], f"{path}.{key}")
               for key in ("length", "radius", "drag_coefficient", "drag_width")}
        cyl["centre"] = rd.vec3(sub["centre"], f"{path}.centre")
        cyl["axis"] = _unit_axis(rd, sub["axis"], f"{path}.axis")
        added = (rd.six_by_six(sub["added_mass"], f"{path}.added_mass")
                 if "added_mass" in sub else None)
        return BodyHydro("cylinder", volume, cob, added, zeros6, zeros6, cyl)
    return BodyHydro("none", volume, cob, np.zeros((6, 6)), zeros6, zeros6, None)


def set_body_hydrodynamics(fields: dict, i: int, hydro: BodyHydro) -> None:
    """Write ``hydro`` into row ``i`` of the per-body ``ModelParams`` host arrays ``fields``
    (a derived cylinder added mass is left to ``from_fields``)."""
    fields["volume"][i] = hydro.volume
    fields["cob"][i] = hydro.cob
    if hydro.added_mass is not None:
        fields["added_mass"][i] = hydro.added_mass
    fields["linear_damping"][i] = hydro.linear_damping
    fields["quadratic_damping"][i] = hydro.quadratic_damping
    if hydro.cylinder is not None:
        cyl = hydro.cylinder
        fields["cylinder_length"][i] = cyl["length"]
        fields["cylinder_radius"][i] = cyl["radius"]
        fields["cylinder_centre"][i] = cyl["centre"]
        fields["drag_coefficient"][i] = cyl["drag_coefficient"]
        fields["drag_width"][i] = cyl["drag_width"]


def _read_body(rd: EntryReader, entry, i: int, base: str, fields: dict, explicit_added: dict):
    """Fill body ``i``'s rows of ``fields``; return its (hydro kind, cylinder axis)."""
    where = f"bodies[{i}]"
    if base == "fixed" and i == 0:
        rd.table(entry, where, ("name",), required=("name",))
        rd.string(entry["name"], f"{where}.name")
        return "none", None
    rd.table(entry, where, _BODY_KEYS, required=("name", "mass", "inertia"))
    rd.string(entry["name"], f"{where}.name")
    fields["mass"][i] = rd.scalar(entry["mass"], f"{where}.mass")
    fields["inertia"][i] = rd.inertia(entry["inertia"], f"{where}.inertia")
    if "com" in entry:
        fields["com"][i] = rd.vec3(entry["com"], f"{where}.com")
    hydro = read_body_hydrodynamics(entry, where, rd.source)
    set_body_hydrodynamics(fields, i, hydro)
    if hydro.kind == "cylinder" and hydro.added_mass is not None:
        explicit_added[i] = True
    return hydro.kind, None if hydro.cylinder is None else hydro.cylinder["axis"]


def _unit_axis(rd: EntryReader, value, path: str) -> tuple:
    axis = rd.vec3(value, path)
    try:
        return Joint("axis", "revolute", tuple(float(v) for v in axis)).axis
    except ValueError as exc:
        rd.fail(path, str(exc).split(": ", 1)[-1])


def _read_joint(rd: EntryReader, entry, j: int, names: list, dtype):
    """Joint ``j``: (``Joint``, parent body index, origin xyz (3,), rotation (3, 3))."""
    where = f"joints[{j}]"
    rd.table(entry, where, _JOINT_KEYS, required=_JOINT_KEYS)
    name = rd.string(entry["name"], f"{where}.name")
    kind = rd.string(entry["type"], f"{where}.type", ("revolute", "prismatic"))
    child = rd.string(entry["child"], f"{where}.child")
    if child != names[j + 1]:
        rd.fail(f"{where}.child", f"must be {names[j + 1]!r} (bodies[{j + 1}]): list the "
                                  f"bodies in joint order, joint i's child is bodies[i + 1]; "
                                  f"got {child!r}")
    parent = rd.string(entry["parent"], f"{where}.parent")
    if parent not in names[: j + 1]:
        rd.fail(f"{where}.parent", f"must name a body listed before its child "
                                   f"({', '.join(map(repr, names[: j + 1]))}), got {parent!r}")
    axis = _unit_axis(rd, entry["axis"], f"{where}.axis")
    origin = rd.table(entry["origin"], f"{where}.origin", _ORIGIN_KEYS, required=("xyz",))
    xyz = rd.vec3(origin["xyz"], f"{where}.origin.xyz")
    if ("rpy" in origin) == ("rotation" in origin):
        rd.fail(f"{where}.origin", "give exactly one of rpy (roll, pitch, yaw rad) or "
                                   "rotation (3x3, columns = child axes in the parent frame)")
    if "rpy" in origin:
        rpy = rd.vec3(origin["rpy"], f"{where}.origin.rpy")
        rot = np.asarray(placement_rotation(rpy, dtype), np.float64)
    else:
        rot = rd.numbers(origin["rotation"], f"{where}.origin.rotation", (3, 3),
                         "a 3x3 rotation matrix")
    return Joint(name, kind, axis), names.index(parent), xyz, rot


def _file_path(message: str, hydro, explicit_added, body_label, joint_label) -> tuple:
    """Map a ``validate_model`` message (``field[i] (body name): reason``) to the file entry."""
    match = _VALIDATE_MESSAGE.match(message)
    if match is None:
        field, _, reason = message.partition(": ")
        if field in ("rho", "gravity", "current"):
            return f"water.{field}", reason
        if field == "tool_position":
            return "tool.position", reason
        return "model", message
    field, index, kind, reason = match.group(1), int(match.group(2)), match.group(3), \
        match.group(4)
    if kind == "joint":
        return f"{joint_label(index)}.origin", reason
    if field == "added_mass":
        if hydro[index] == "cylinder" and index not in explicit_added:
            return f"{body_label(index)}.cylinder", \
                f"the derived strip-theory added mass: {reason}"
        sub = "cylinder" if hydro[index] == "cylinder" else "hydrodynamics"
        return f"{body_label(index)}.{sub}.added_mass", reason
    return f"{body_label(index)}.{_BODY_FIELD_PATH.get(field, field)}", reason


# --- writing --------------------------------------------------------------------------------

def to_dict(model: Model) -> dict:
    """The model file of ``model`` as a dict (what ``save`` writes); parameters must be
    concrete and unbatched."""
    structure, params = model
    validate_model(structure, params)
    p = {fl.name: np.asarray(getattr(params, fl.name)) for fl in dataclasses.fields(params)}
    if p["mass"].shape != (structure.n_bodies,):
        raise ValueError(f"save: parameters have batch axes {p['mass'].shape[:-1]}; save one "
                         f"member (e.g. jax.tree.map(lambda x: x[0], params))")
    dtype = p["mass"].dtype
    f = lambda x: [f(v) for v in x] if np.ndim(x) else float(x)
    out = {"model": {"name": structure.name, "base": structure.base},
           "water": {"rho": f(p["rho"]), "gravity": f(p["gravity"]),
                     "current": f(p["current"])},
           "bodies": [], "joints": []}
    for i, name in enumerate(structure.bodies):
        body = {"name": name}
        if i in structure.moving_bodies:
            inertia = p["inertia"][i]
            body["mass"] = f(p["mass"][i])
            body["com"] = f(p["com"][i])
            body["inertia"] = (f([inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1],
                                  inertia[0, 2], inertia[1, 2]])
                               if np.array_equal(inertia, inertia.T) else f(inertia))
            if p["volume"][i] != 0 or np.any(p["cob"][i] != 0):
                body["volume"] = f(p["volume"][i])
                body["cob"] = f(p["cob"][i])
            body.update(_hydro_entry(structure, p, i, dtype, f))
        out["bodies"].append(body)
    for j, joint in enumerate(structure.joints):
        origin = {"xyz": f(p["joint_position"][j])}
        rpy = _rpy_exactly(p["joint_rotation"][j], dtype)
        if rpy is None:
            origin["rotation"] = f(p["joint_rotation"][j])
        else:
            origin["rpy"] = rpy
        out["joints"].append({
            "name": joint.name, "type": joint.kind, "parent": structure.bodies[
                structure.parents[j]], "child": structure.bodies[j + 1],
            "axis": list(joint.axis), "origin": origin})
    out["tool"] = {"position": f(p["tool_position"])}
    return out


def _six(mat, f):
    """6 diagonal numbers if ``mat`` is diagonal, else the 6x6 matrix."""
    return f(np.diag(mat)) if np.array_equal(mat, np.diag(np.diag(mat))) else f(mat)


def _hydro_entry(structure: Structure, p: dict, i: int, dtype, f) -> dict:
    kind = structure.hydro[i]
    if kind == "coefficients":
        return {"hydrodynamics": {"added_mass": _six(p["added_mass"][i], f),
                                  "linear_damping": f(p["linear_damping"][i]),
                                  "quadratic_damping": f(p["quadratic_damping"][i])}}
    if kind == "cylinder":
        cyl = {"length": f(p["cylinder_length"][i]), "radius": f(p["cylinder_radius"][i]),
               "axis": list(structure.cylinder_axis[i]), "centre": f(p["cylinder_centre"][i]),
               "drag_coefficient": f(p["drag_coefficient"][i]),
               "drag_width": f(p["drag_width"][i])}
        derived = np.asarray(strip_added_mass(
            p["mass"][i].astype(np.float64), float(p["cylinder_radius"][i]),
            float(p["cylinder_length"][i]), float(p["rho"]), structure.cylinder_axis[i],
            p["cylinder_centre"][i].astype(np.float64)), np.float64).astype(dtype)
        if not np.array_equal(derived, p["added_mass"][i]):
            cyl["added_mass"] = _six(p["added_mass"][i], f)
        return {"cylinder": cyl}
    return {}


def _rpy_exactly(rot: np.ndarray, dtype):
    """URDF rpy whose ``placement_rotation`` (in ``dtype``) is ``rot`` bit for bit, else None."""
    r = rot.astype(np.float64)
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    if abs(math.cos(pitch)) < 1e-9:  # pitch = +-pi/2: only roll - yaw (or + yaw) is defined
        pitch = math.copysign(math.pi / 2, pitch)
        rpy = [0.0, pitch, math.atan2(-r[0, 1], r[1, 1])]
    else:
        rpy = [math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])]
    for candidate in ([v + 0.0 for v in rpy], rpy):  # + 0.0 writes -0.0 as 0.0
        back = np.asarray(placement_rotation(candidate, dtype)).astype(dtype)
        if back.tobytes() == rot.astype(dtype).tobytes():
            return candidate
    return None
