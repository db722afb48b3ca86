"""What the studies need to know about the model they run on: the seed (its ``UVMSParams`` fast
path, the default) or any ``Model`` (``jaxuvms.dynamics.model``): the names and units of the
generalized coordinates, a digest of the numbers that a run's manifest records, and the tasks of
``studies.scenarios`` carried over to a model (``model_task``: the joint task as hold and sway,
the Chapter 4 triangle and force tasks placed relative to the model's tool point and scaled by
its arm's reach, ``arm_reach``)."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.control import FC, hold_and_sway
from jaxuvms.control.model_terms import (
    check_reaches,
    end_effector_jacobian,
    end_effector_position,
)
from jaxuvms.control.references import (
    FORCE_TASK_APPROACH,
    FORCE_TASK_APPROACH_DEPTH,
    FORCE_TASK_FORCE,
    FORCE_TASK_PLANE_Z,
    FORCE_TASK_START,
    TRIANGLE_TASK_SEGMENT,
    TRIANGLE_TASK_WAYPOINTS,
    EndEffectorPath,
    end_effector_path,
    step_time,
)
from jaxuvms.dynamics.chain import tip_path
from jaxuvms.dynamics.contact import FORCE_TASK_NORMAL, plane_contact
from jaxuvms.dynamics.model import Model, Structure, seed_model
from jaxuvms.studies.scenarios import Task, force_task_error, get_task

SEED_MODEL = "seed-uvms"  # the built-in name that selects the seed's UVMSParams and scenarios
BASE_COORDINATES = ("x", "y", "z", "phi", "theta", "psi")  # zeta[:6] of a floating base, (2.2)
BASE_UNITS = ("m", "m", "m", "rad", "rad", "rad")


def coordinates(structure: Structure) -> tuple[tuple, tuple]:
    """Names and SI units of ``zeta`` for ``structure``: ``x y z phi theta psi`` (m, rad) for a
    floating base, then each joint's name (rad for a revolute joint, m for a prismatic one)."""
    base = structure.base == "floating"
    names = (BASE_COORDINATES if base else ()) + tuple(j.name for j in structure.joints)
    units = (BASE_UNITS if base else ()) + tuple(
        "rad" if j.kind == "revolute" else "m" for j in structure.joints)
    return names, units


def model_digest(model: Model) -> str:
    """SHA-256 (hex) of the model's structure (its repr) and of every parameter's dtype, shape
    and bytes: equal for bit-identical models, different when any number changes."""
    h = hashlib.sha256(repr(model.structure).encode())
    for leaf in jax.tree_util.tree_leaves(model.params):
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


# --- the tasks carried over to a model -------------------------------------------------------

MODEL_TASK_SINGULAR = 1e-6  # m/rad: below this smallest singular value of J the start is refused
# The seed's force task starts its tool 0.3 m below the plane (z = -0.5 m at (4.40), plane
# z = -0.8 m, Sec. 4.3.3): the distance a model's plane is placed from its tool, scaled.
FORCE_TASK_PLANE_DISTANCE = FORCE_TASK_START[2] - FORCE_TASK_PLANE_Z  # m


def arm_reach(model: Model) -> float:
    """The arm's length (m): the distances between consecutive joints on the path from the base
    to the tool (``|joint_position|`` of every joint of ``chain.tip_path`` after the first) plus
    the tool point's distance from the last joint (``|tool_position|``), i.e. the distance from
    the first joint to the tool with the arm stretched out. The seed's is
    ``L1 + L2 + L3 = 1.1`` m (Table 3.1); 0 without joints."""
    path = tip_path(model.structure)
    if not path:
        return 0.0
    position = np.asarray(model.params.joint_position, np.float64)
    return float(sum(np.linalg.norm(position[i]) for i in path[1:])
                 + np.linalg.norm(np.asarray(model.params.tool_position, np.float64)))


@functools.lru_cache(maxsize=1)
def seed_reach() -> float:
    """``arm_reach`` of the seed (``seed_model()``): 1.1 m."""
    return arm_reach(seed_model())


@dataclass(frozen=True)
class ModelForceError:
    """The force task's error (``scenarios.force_task_error``) with a model's desired normal
    force ``f_d`` (N) in place of the seed's 200 N: its last entry is ``f_d - f_n`` from the
    end of the approach (``FORCE_TASK_APPROACH`` s) on. Hashable (a static argument)."""

    f_d: float  # N, the normal component n . f_d of FC.params_for(model)

    def __call__(self, k, dt, ref, y, f_ee):
        e = force_task_error(k, dt, ref, y, f_ee)
        hold = step_time(k, dt) >= FORCE_TASK_APPROACH
        shift = jnp.asarray(self.f_d - FORCE_TASK_FORCE, e.dtype)
        return e.at[3].add(jnp.where(hold, shift, jnp.zeros((), e.dtype)))


@dataclass(frozen=True)
class ModelTask(Task):
    """A ``scenarios.Task`` carried over to a model (``model_task``): it starts at rest at
    ``start`` (the model's ``zeta``) and, for the force task, presses on the plane through
    ``plane_point`` (normal ``FORCE_TASK_NORMAL``, stiffness ``FORCE_TASK_STIFFNESS``)."""

    start: tuple = ()  # (n_dof,) zeta(0): base pose (m, rad) and joints (rad or m)
    plane_point: tuple | None = None  # (3,) m, inertial, a point of the force task's plane
    identity: str = "{}"  # JSON: the construction (model, start, geometry), for the manifest

    def initial_zeta(self, dtype=None):
        return jnp.asarray(np.asarray(self.start, np.float64), dtype)

    def contact_params(self, dtype=None):
        if self.contact is None:
            return None
        with jax.ensure_compile_time_eval():  # constants, not tracers, for the validation
            return plane_contact(point=self.plane_point, dtype=dtype)

    def describe(self) -> dict:
        """What identifies the task (JSON-ready): its name, model, start and geometry."""
        return {"name": self.name, **json.loads(self.identity)}


def _check_start(model: Model, start) -> np.ndarray:
    n = model.structure.n_dof
    start = np.zeros(n) if start is None else np.asarray(start, dtype=np.float64)
    if start.shape != (n,) or not np.all(np.isfinite(start)):
        raise ValueError(f"start: expected {n} finite numbers (the zeta of model "
                         f"{model.structure.name!r}: {', '.join(coordinates(model.structure)[0])})"
                         f", got shape {start.shape}")
    return start


def _carried(seed: Task, identity: dict, **fields) -> ModelTask:
    """``seed`` as a ``ModelTask`` with ``fields`` replaced and ``identity`` recorded."""
    kept = {f.name: getattr(seed, f.name) for f in dataclasses.fields(Task)}
    return ModelTask(**{**kept, **fields, "identity": json.dumps(identity)})


def _rotation_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def model_task(model: Model, task: str = "joint", start=None) -> ModelTask:
    """The task ``task`` of ``scenarios.TASKS`` carried over to ``model``, from rest at
    ``start`` (its ``zeta``, (n_dof,); default zeros: the base at the zero pose, every joint at
    zero). Controllers, horizon, largest step and the error's weights are the seed task's.

    - ``joint``: ``references.hold_and_sway(model, start)`` (the joint task (3.85) carried
      over); errors named after the model's coordinates (``coordinates``).
    - ``triangle`` (Sec. 4.2.4): the seed's triangle relative to its start (up 0.1 m, back 0.1 m
      towards the vehicle, return; 10 s quintic sides), scaled by ``arm_reach(model) /
      seed_reach()`` and turned about the inertial z axis by the tool's horizontal heading from
      the base's origin minus the seed's (+y, 90 deg), so the second side again pulls the tool
      towards the base (no turn when the tool is straight above or below the base), starting
      on the tool point (``references.end_effector_path``).
    - ``force`` (Sec. 4.3.3): the plane ``n = +z`` at ``FORCE_TASK_PLANE_DISTANCE`` (0.3 m)
      times the same scale above the tool's start (NED: -z), approached straight up in
      ``FORCE_TASK_APPROACH`` s to ``FORCE_TASK_APPROACH_DEPTH`` behind it, then pressed with
      ``FC.params_for(model)``'s ``f_d`` (the seed's 200 N by the total mass); the error is
      ``ModelForceError``.

    On ``seed_model()`` started at the seed task's ``initial_zeta`` the triangle and force
    tasks are the seed's (tested). ``ValueError``: an unknown task, a bad ``start``, a model
    the task-space controllers refuse (``model_terms.check_reaches``: no arm), or a start where
    the tool's Jacobian ``J`` (3, n_dof) is singular (smallest singular value below
    ``MODEL_TASK_SINGULAR``: ``Lambda`` of (4.6) would not exist).
    """
    seed = get_task(task)
    names, units = coordinates(model.structure)
    start = _check_start(model, start)
    name = model.structure.name
    identity = {"model": name, "start": start.tolist()}
    kept = {"start": tuple(start.tolist())}
    if task == "joint":
        return _carried(seed, identity, **kept,
                        title=f"hold and sway of {name} (the joint task (3.85) on any model)",
                        reference=hold_and_sway(model, start), coordinates=names, units=units)
    check_reaches("model", model)
    zeta0 = jnp.asarray(start)
    jac = np.asarray(end_effector_jacobian(model, zeta0), np.float64)
    smallest = float(np.linalg.svd(jac, compute_uv=False)[-1])
    if smallest < MODEL_TASK_SINGULAR:
        raise ValueError(f"start: the tool of model {name!r} is at a singularity there (smallest "
                         f"singular value of J {smallest:.3g} < {MODEL_TASK_SINGULAR:g} m/rad); "
                         f"the {task} task needs a start where J (3, {model.structure.n_dof}) "
                         f"has rank 3")
    x0 = np.asarray(end_effector_position(model, zeta0), np.float64)
    scale = arm_reach(model) / seed_reach()
    identity["scale"] = scale
    if task == "triangle":
        origin = start[:3] if model.structure.base == "floating" else np.zeros(3)
        horizontal = (x0 - origin)[:2]
        turn = 0.0 if np.linalg.norm(horizontal) < 1e-9 * max(1.0, scale) else \
            math.atan2(horizontal[1], horizontal[0]) - math.pi / 2.0
        legs = np.asarray(TRIANGLE_TASK_WAYPOINTS[1:]) - np.asarray(TRIANGLE_TASK_WAYPOINTS[0])
        reference = end_effector_path(model, start, scale * legs @ _rotation_z(turn).T,
                                      TRIANGLE_TASK_SEGMENT)
        identity.update(turn_rad=turn, waypoints=[list(p) for p in reference.waypoints])
        return _carried(seed, identity, **kept,
                        title=f"end-effector triangle on {name} (Sec. 4.2.4 carried over: "
                              f"sides x{scale:.4g}, turned {math.degrees(turn):.4g} deg)",
                        reference=reference)
    distance = FORCE_TASK_PLANE_DISTANCE * scale
    up = np.asarray(FORCE_TASK_NORMAL)  # +z: the plane's normal, towards the tool (NED)
    plane = x0 - distance * up
    reference = EndEffectorPath((tuple(x0.tolist()), tuple(
        (x0 - (distance + FORCE_TASK_APPROACH_DEPTH) * up).tolist())), FORCE_TASK_APPROACH)
    f_d = float(np.dot(np.asarray(FC.params_for(model).f_d, np.float64), up))
    identity.update(plane_point=plane.tolist(), f_d=f_d,
                    waypoints=[list(p) for p in reference.waypoints])
    return _carried(seed, identity, **kept, plane_point=tuple(plane.tolist()),
                    title=f"force task on {name} (Sec. 4.3.3 carried over: plane "
                          f"{distance:.4g} m above the tool, f_d {f_d:.4g} N)",
                    reference=reference, error=ModelForceError(f_d))
