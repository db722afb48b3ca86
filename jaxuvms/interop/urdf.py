"""URDF import: a ``dynamics.model.Model`` from a robot description.

``load_urdf(path, sidecar=None)`` reads:
  * the rigid chain through Pinocchio's URDF parser (``pin.buildModelFromUrdf``; the optional
    extra ``pip install jaxuvms[urdf]``): joint axes and placements (``origin``), link
    inertials. Links hanging on ``fixed`` joints are merged into the body they hang on, as
    Pinocchio merges them (masses summed, inertias combined about the common centre of mass).
    Revolute (and continuous) and prismatic joints only; anything else is refused by name.
  * hydrodynamics, per link: UUV Simulator's plugin tags where the file has them
    (``<gazebo><plugin filename="libuuv_underwater_object_ros_plugin.so">`` with
    ``<fluid_density>`` and, per ``<link name=...>``, ``<volume>`` or
    ``<neutrally_buoyant>1``, ``<center_of_buoyancy>``, and a ``<hydrodynamic_model>`` of
    type ``fossen``: ``<added_mass>`` 36 numbers, ``<linear_damping>`` and
    ``<quadratic_damping>`` 6 numbers or a diagonal 36; UUV writes the damping as the
    negative derivatives ``X_u ...``, so the magnitudes are their negatives). Read with
    ``xml.etree``; a tag jaxuvms does not model (scaling, offsets, other model types) is
    refused by name rather than dropped. Then a TOML ``sidecar`` (a path), whose
    ``[[bodies]]`` use the model format's keys (``name`` = the link, ``volume``, ``cob``,
    ``hydrodynamics`` or ``cylinder``; ``docs/model_format.md``) and replace the plugin's
    entries of that link; an optional ``[model]`` (``name``, ``base``) and ``[water]``
    (``rho``, ``gravity``, ``current``) and ``[tool]`` (``position``, m, in the frame of the
    last body, i.e. of the link that Pinocchio's last joint carries; URDF has no tool point).
    Defaults: rho = the plugin's ``fluid_density``, else 0 (no water); gravity 9.81 m/s^2; no
    current; the tool point at the last body's origin.
A merged link's hydrodynamics are moved into its body's frame: cob by its placement, the
added mass by ``model.shift_inertia`` after the rotation, a cylinder's axis and centre;
damping only where the placement is a pure signed axis permutation (any other placement would
not keep Fossen's diagonal D1, D2 diagonal, and that is refused by name).

Frames. URDF (ROS REP 103) frames are z up; jaxuvms's inertial frame is NED (z down, gravity
+z). With ``z_up=True`` (the default) the root link's frame is turned by ``Rx(pi)``
(x forward, y to starboard, z down: the marine body frame), so an imported vehicle floats
upright at zero Euler angles and a fixed-base arm hangs as it stands in ROS; every root-link
quantity and the placements of the joints on the root are re-expressed, the other links keep
their URDF frames. ``z_up=False`` takes the root frame as it is. Floating base: the root
link is the vehicle, ``xi[:6]`` its twist at its frame origin in (turned) body axes. Fixed
base: the root link is the inertial frame; its own inertial and hydrodynamics are dropped.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import tomllib

from jaxuvms.dynamics.model import Joint, Model, Structure, body_field_zeros, shift_inertia
from jaxuvms.dynamics.model_io import (
    BodyHydro,
    EntryReader,
    ModelFileError,
    from_fields,
    read_body_hydrodynamics,
    read_tool,
    set_body_hydrodynamics,
)

GRAVITY_DEFAULT = 9.81  # m/s^2; a URDF does not state gravity
UUV_PLUGIN = "uuv_underwater_object"  # in libuuv_underwater_object_ros_plugin.so
_FLIP = np.diag([1.0, -1.0, -1.0])  # Rx(pi): z up <-> z down
_SIDECAR_TOP = ("model", "water", "bodies", "tool")
_SIDECAR_BODY = ("name", "volume", "cob", "hydrodynamics", "cylinder")
_UUV_LINK_TAGS = {"volume", "neutrally_buoyant", "center_of_buoyancy", "hydrodynamic_model",
                  "box", "cylinder", "sphere"}  # the last three: the plugin's surface geometry
_UUV_MODEL_TAGS = {"type", "added_mass", "linear_damping", "quadratic_damping"}
_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def _require_pin():
    try:
        import pinocchio as pin
    except ImportError as exc:
        raise ImportError("URDF import needs Pinocchio's URDF parser: "
                          "`pip install jaxuvms[urdf]`") from exc
    return pin


def load_urdf(path, sidecar=None, *, base=None, z_up: bool = True, dtype=None) -> Model:
    """The validated ``Model`` of the URDF file ``path`` (module docstring).

    ``sidecar``: a TOML file of hydrodynamics by link name (and optional ``[model]``,
    ``[water]``). ``base``: "floating" or "fixed"; default the sidecar's ``[model] base``,
    else "fixed". ``dtype`` defaults to JAX's default float type. Errors name the link, joint
    or sidecar entry at fault (``ModelFileError`` for the files' entries).
    """
    pin = _require_pin()
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no URDF file {str(path)!r}")
    source = str(path)
    head, water, side_bodies, tool = _read_sidecar(sidecar)
    base = base if base is not None else head.get("base", "fixed")
    if base not in ("floating", "fixed"):
        raise ValueError(f"base: must be 'floating' or 'fixed', got {base!r}")
    pm = pin.buildModelFromUrdf(source, pin.JointModelFreeFlyer())
    tree = ET.parse(source).getroot()
    rho_uuv, uuv = uuv_hydrodynamics(tree, source)
    rho = water.get("rho", rho_uuv if rho_uuv is not None else 0.0)
    links = _links_by_body(pin, pm)
    link_names = {name for body in links for name, _, _ in body}
    for name, (_, where) in side_bodies.items():
        if name not in link_names:
            raise ModelFileError(str(sidecar), f"{where}.name", f"no link {name!r} in "
                                 f"{source}; its links are {sorted(link_names)}")
    for name in uuv:
        if name not in link_names:
            raise ModelFileError(source, f"plugin link {name!r}", f"no such link; the links "
                                 f"are {sorted(link_names)}")
    nb = len(links)
    fields = body_field_zeros(nb)
    link_mass = {e.get("name"): _inertial_mass(e) for e in tree.findall("link")}
    hydro, cyl_axis, explicit_added = [], [], set()
    for i, body in enumerate(links):
        inertia = pm.inertias[i + 1]
        mass, com, rot_inertia = float(inertia.mass), np.array(inertia.lever), \
            np.array(inertia.inertia)
        parts = []
        for name, rot, pos in body:
            if name in side_bodies:
                part = side_bodies[name][0]
            elif name in uuv:
                part = uuv[name](link_mass.get(name, 0.0), rho)
            else:
                continue
            parts.append((name, _in_frame(part, rot, pos, name, body[0][0], source)))
        part = _combine(parts, body[0][0], source)
        if i == 0 and z_up:
            com, rot_inertia = _FLIP @ com, _FLIP @ rot_inertia @ _FLIP.T
            part = _in_frame(part, _FLIP, np.zeros(3), body[0][0], body[0][0], source)
        if i == 0 and base == "fixed":
            mass, com, rot_inertia = 0.0, np.zeros(3), np.zeros((3, 3))
            part = _NONE
        fields["mass"][i], fields["com"][i], fields["inertia"][i] = mass, com, rot_inertia
        set_body_hydrodynamics(fields, i, part)
        if part.kind == "cylinder" and part.added_mass is not None:
            explicit_added.add(i)
        hydro.append(part.kind)
        cyl_axis.append(None if part.cylinder is None else part.cylinder["axis"])
    joints, parents, positions, rotations = [], [], [], []
    for jid in range(2, pm.njoints):
        kind, axis = _kind_axis(pm.joints[jid], pm.names[jid], source)
        joints.append(Joint(pm.names[jid], kind, axis))
        parents.append(pm.parents[jid] - 1)
        placement = pm.jointPlacements[jid]
        rot, pos = np.array(placement.rotation), np.array(placement.translation)
        if z_up and pm.parents[jid] == 1:
            rot, pos = _FLIP @ rot, _FLIP @ pos
        rotations.append(rot)
        positions.append(pos)
    fields["joint_position"] = np.asarray(positions).reshape(len(joints), 3)
    fields["joint_rotation"] = np.asarray(rotations).reshape(len(joints), 3, 3)
    # the tool is in the last link's URDF frame; only the root's frame is turned
    fields["tool_position"] = _FLIP @ tool if z_up and not joints else tool
    structure = Structure(
        name=head.get("name", pm.name), base=base, bodies=tuple(b[0][0] for b in links),
        joints=tuple(joints), parents=tuple(parents), hydro=tuple(hydro),
        cylinder_axis=tuple(cyl_axis))
    names = structure.bodies
    return from_fields(structure, fields, rho, water.get("gravity", GRAVITY_DEFAULT),
                       water.get("current", np.zeros(3)), explicit_added,
                       f"{source} (+ sidecar {sidecar})" if sidecar else source, dtype,
                       body_label=lambda i: f"link {names[i]!r}",
                       joint_label=lambda j: f"joint {structure.joints[j].name!r}")


_NONE = BodyHydro("none", 0.0, np.zeros(3), np.zeros((6, 6)), np.zeros(6), np.zeros(6), None)


def _read_sidecar(sidecar):
    """``([model] dict, [water] dict, {link: (BodyHydro, 'bodies[k]')}, tool position (3,))``
    of a sidecar file."""
    if sidecar is None:
        return {}, {}, {}, np.zeros(3)
    source = str(sidecar)
    try:
        data = tomllib.loads(Path(sidecar).read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(source, "(syntax)", f"not valid TOML: {exc}") from None
    rd = EntryReader(source)
    rd.table(data, "", _SIDECAR_TOP)
    head = rd.table(data.get("model", {}), "model", ("name", "base"))
    for key in head:
        rd.string(head[key], f"model.{key}", ("floating", "fixed") if key == "base" else None)
    water_in = rd.table(data.get("water", {}), "water", ("rho", "gravity", "current"))
    water = {k: rd.scalar(water_in[k], f"water.{k}") for k in ("rho", "gravity")
             if k in water_in}
    if "current" in water_in:
        water["current"] = rd.vec3(water_in["current"], "water.current")
    bodies = {}
    entries = data.get("bodies", [])
    if not isinstance(entries, list):
        rd.fail("bodies", "expected an array of tables [[bodies]]")
    for k, entry in enumerate(entries):
        where = f"bodies[{k}]"
        if isinstance(entry, dict):
            for key in ("mass", "com", "inertia"):
                if key in entry:
                    rd.fail(f"{where}.{key}", "comes from the URDF's <inertial>; a sidecar "
                                              "gives only volume, cob, hydrodynamics, cylinder")
        rd.table(entry, where, _SIDECAR_BODY, required=("name",))
        name = rd.string(entry["name"], f"{where}.name")
        if name in bodies:
            rd.fail(f"{where}.name", f"link {name!r} is given twice")
        bodies[name] = (read_body_hydrodynamics(entry, where, source), where)
    return head, water, bodies, read_tool(rd, data.get("tool", {}), "tool")


def _inertial_mass(link) -> float:
    mass = link.find("inertial/mass")
    return 0.0 if mass is None else float(mass.get("value", 0.0))


def _numbers(text, where: str, source: str, counts) -> np.ndarray:
    try:
        values = np.array([float(v) for v in (text or "").split()])
    except ValueError:
        raise ModelFileError(source, where, f"expected numbers, got {text!r}") from None
    if values.size not in counts or not np.all(np.isfinite(values)):
        raise ModelFileError(source, where, f"expected {' or '.join(map(str, counts))} finite "
                                            f"numbers, got {values.size}: {text!r}")
    return values


def _uuv_damping(text, where: str, source: str) -> np.ndarray:
    """Magnitudes (6,) of UUV's damping tag: 6 numbers or a diagonal 6x6, all <= 0."""
    values = _numbers(text, where, source, (6, 36))
    if values.size == 36:
        mat = values.reshape(6, 6)
        if np.any(mat != np.diag(np.diag(mat))):
            raise ModelFileError(source, where, "only a diagonal damping matrix is modelled "
                                                "(Fossen's D1, D2 of (2.28)); off-diagonal "
                                                "entries are not zero")
        values = np.diag(mat)
    if np.any(values > 0):
        raise ModelFileError(source, where, "UUV Simulator writes damping as the negative "
                                            f"derivatives (X_u, ... <= 0); got {values}")
    return -values + 0.0


def uuv_hydrodynamics(root, source: str = "<urdf>"):
    """UUV Simulator's underwater-object plugin tags of a parsed URDF ``root``: the
    ``fluid_density`` (or None) and ``{link name: hydro(link_mass, rho) -> BodyHydro}``
    (a function, as ``<neutrally_buoyant>`` sets the volume to mass / rho)."""
    rho, links = None, {}
    for plugin in root.iter("plugin"):
        if UUV_PLUGIN not in plugin.get("filename", ""):
            continue
        if plugin.find("fluid_density") is not None:
            rho = float(_numbers(plugin.findtext("fluid_density"), "plugin fluid_density",
                                 source, (1,))[0])
        for link in plugin.findall("link"):
            name = link.get("name")
            where = f"plugin link {name!r}"
            extra = {child.tag for child in link} - _UUV_LINK_TAGS
            if extra:
                raise ModelFileError(source, f"{where} <{min(extra)}>",
                                     "not modelled by jaxuvms; remove it or fold it into the "
                                     "coefficients")
            links[name] = _uuv_link(link, where, source)
    return rho, links


def _uuv_link(link, where: str, source: str):
    neutral = (link.findtext("neutrally_buoyant") or "0").strip() in ("1", "true")
    volume = None if neutral else float(_numbers(link.findtext("volume"), f"{where} <volume>",
                                                 source, (1,))[0])
    cob = (_numbers(link.findtext("center_of_buoyancy"), f"{where} <center_of_buoyancy>",
                    source, (3,)) if link.find("center_of_buoyancy") is not None
           else np.zeros(3))
    model = link.find("hydrodynamic_model")
    added, d1, d2, kind = np.zeros((6, 6)), np.zeros(6), np.zeros(6), "none"
    if model is not None:
        extra = {child.tag for child in model} - _UUV_MODEL_TAGS
        kind_text = (model.findtext("type") or "fossen").strip()
        if extra or kind_text != "fossen":
            what = f"<{min(extra)}>" if extra else f"type {kind_text!r}"
            raise ModelFileError(source, f"{where} <hydrodynamic_model>",
                                 f"{what} is not read: only the explicit coefficients of the "
                                 f"'fossen' model (added_mass, linear_damping, "
                                 f"quadratic_damping); give others in a sidecar")
        kind = "coefficients"
        if model.find("added_mass") is not None:
            added = _numbers(model.findtext("added_mass"), f"{where} <added_mass>", source,
                             (36,)).reshape(6, 6)
        if model.find("linear_damping") is not None:
            d1 = _uuv_damping(model.findtext("linear_damping"), f"{where} <linear_damping>",
                              source)
        if model.find("quadratic_damping") is not None:
            d2 = _uuv_damping(model.findtext("quadratic_damping"),
                              f"{where} <quadratic_damping>", source)

    def hydro(link_mass: float, rho: float) -> BodyHydro:
        if volume is None and rho <= 0:
            raise ModelFileError(source, f"{where} <neutrally_buoyant>",
                                 "needs a water density > 0 (fluid_density or the sidecar's "
                                 "water.rho) to set the volume to mass / rho")
        return BodyHydro(kind, link_mass / rho if volume is None else volume, cob, added, d1,
                         d2, None)
    return hydro


def _links_by_body(pin, pm):
    """Per Pinocchio joint 1.. (one body each): ``[(link name, R, p), ...]``, the joint's own
    link first (R = I, p = 0), then the links merged into it by fixed joints, with their
    placement in the joint frame."""
    bodies = [[] for _ in range(pm.njoints - 1)]
    for frame in pm.frames:
        if frame.type == pin.FrameType.BODY and frame.parentJoint >= 1:
            placement = frame.placement
            bodies[frame.parentJoint - 1].append(
                (frame.name, np.array(placement.rotation), np.array(placement.translation)))
    return bodies


def _kind_axis(joint_model, name: str, source: str):
    short = joint_model.shortname()
    for prefix, kind in (("JointModelR", "revolute"), ("JointModelRUB", "revolute"),
                         ("JointModelP", "prismatic")):
        if short[len(prefix):] in _AXES and short.startswith(prefix):
            return kind, _AXES[short[len(prefix):]]
    if short in ("JointModelRevoluteUnaligned", "JointModelRevoluteUnboundedUnaligned"):
        return "revolute", tuple(float(v) for v in joint_model.extract().axis)
    if short == "JointModelPrismaticUnaligned":
        return "prismatic", tuple(float(v) for v in joint_model.extract().axis)
    raise ModelFileError(source, f"joint {name!r}", f"Pinocchio reads it as {short}; jaxuvms "
                                                    f"models revolute and prismatic joints only")


def _in_frame(h: BodyHydro, rot, pos, link: str, body: str, source: str) -> BodyHydro:
    """``h`` (given in the link's frame) in a frame where the link frame sits at ``(rot, pos)``
    (columns of ``rot``: link axes in that frame)."""
    if np.array_equal(rot, np.eye(3)) and not np.any(pos):
        return h
    if np.any(h.linear_damping) or np.any(h.quadratic_damping):
        permutation = np.array_equal(np.abs(rot), np.abs(rot).round()) and not np.any(pos)
        if not permutation:
            raise ModelFileError(source, f"link {link!r}", f"its damping cannot be moved into "
                                 f"body {body!r} (placed off its origin or turned off the "
                                 f"axes, Fossen's diagonal D1, D2 would not stay diagonal); "
                                 f"give the damping on link {body!r}")
    six = np.zeros((6, 6))
    six[:3, :3] = six[3:, 3:] = rot
    added = None if h.added_mass is None else np.asarray(
        shift_inertia(jnp.asarray(six @ h.added_mass @ six.T), jnp.asarray(pos)), np.float64)
    turn = np.abs(rot)  # a signed permutation: link axis j is body axis k where |R_kj| = 1
    d1 = np.concatenate([turn @ h.linear_damping[:3], turn @ h.linear_damping[3:]])
    d2 = np.concatenate([turn @ h.quadratic_damping[:3], turn @ h.quadratic_damping[3:]])
    cylinder = None
    if h.cylinder is not None:
        cylinder = dict(h.cylinder, axis=tuple(float(v) for v in rot @ h.cylinder["axis"]),
                        centre=rot @ h.cylinder["centre"] + pos)
    return BodyHydro(h.kind, h.volume, rot @ h.cob + pos, added, d1, d2, cylinder)


def _combine(parts, body: str, source: str) -> BodyHydro:
    """One body's hydrodynamics from those of its links (all in the body frame)."""
    if not parts:
        return _NONE
    if len(parts) == 1:
        return parts[0][1]
    kinds = [h.kind for _, h in parts if h.kind != "none"]
    if "cylinder" in kinds and len(kinds) > 1:
        raise ModelFileError(source, f"link {body!r}", f"its links {[n for n, _ in parts]} "
                             f"give a cylinder and other hydrodynamics; one cylinder per body")
    if "cylinder" in kinds:
        cyl = next(h for _, h in parts if h.kind == "cylinder")
    volume = sum(h.volume for _, h in parts)
    cob = sum(h.volume * h.cob for _, h in parts) / volume if volume > 0 else np.zeros(3)
    if "cylinder" in kinds:
        return cyl._replace(volume=volume, cob=cob)
    return BodyHydro("coefficients" if kinds else "none", volume, cob,
                     sum(h.added_mass for _, h in parts),
                     sum(h.linear_damping for _, h in parts),
                     sum(h.quadratic_damping for _, h in parts), None)
