"""Frictionless, elastically compliant contact plane of Sec. 4.3.1 (4.36)-(4.37).

The environment is the half-space behind a plane through ``point`` with unit normal ``normal``;
``normal`` points from the environment into free space. (4.36)-(4.37) give the force the
end-effector exerts on the environment, ``f_e = K (x - x_c)`` with ``K = k n n^T``; the
reaction on the end-effector, which the plant feels (``step(..., f_ee=...)``) and a force sensor
measures, is its opposite. The contact is one-sided (SPEC section 5): with the penetration depth
``d = n . (x_c - x)``,

    f_ee = k max(d, 0) n        (inertial frame, N)

so the force is zero off the plane, ``k d`` inside it, along ``n`` (pushing the end-effector
out), and never pulls. Tangential components are zero (frictionless).

The force task (Sec. 4.3.3, SPEC section 6): plane ``z = -0.8`` m, ``n = [0, 0, 1]``, ``k = 1e4``
N/m. In NED (z down) that plane lies above the end-effector's start at z = -0.5 m; the desired
200 N along +z means 2 cm of penetration at rest.

Everything is pure JAX (jit, vmap and grad through it). The force has a kink at ``d = 0``
(its derivative jumps from 0 to ``k``); gradients are finite and exact on either side.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.dynamics import chain
from jaxuvms.dynamics.kinematics import end_effector_position
from jaxuvms.dynamics.model import Model

FORCE_TASK_PLANE_HEIGHT = -0.8  # m, inertial z of the plane (Sec. 4.3.3)
FORCE_TASK_NORMAL = (0.0, 0.0, 1.0)  # Sec. 4.3.3, pointing into free space (NED: down)
FORCE_TASK_STIFFNESS = 1e4  # N/m (Sec. 4.3.3)


@chex.dataclass(frozen=True, mappable_dataclass=False)
class PlaneContact:
    """A compliant plane; every field a float leaf (batchable, differentiable).

    Attributes:
      point: (3,) m, a point ``x_c`` of the unperturbed plane, inertial frame (4.36).
      normal: (3,) unit normal ``n`` pointing out of the environment (4.37).
      stiffness: () N/m, ``k`` of (4.37).
    """

    point: jax.Array
    normal: jax.Array
    stiffness: jax.Array


def validate_contact(contact: PlaneContact) -> PlaneContact:
    """Check a concrete ``PlaneContact``; raise ``ValueError`` naming the bad field."""
    point, normal, k = (np.asarray(x, float) for x in (contact.point, contact.normal,
                                                        contact.stiffness))
    if point.shape != (3,) or not np.all(np.isfinite(point)):
        raise ValueError(f"point: must be 3 finite numbers (m), got {point.tolist()}")
    if normal.shape != (3,) or not np.all(np.isfinite(normal)) \
            or abs(np.linalg.norm(normal) - 1.0) > 1e-6:
        raise ValueError(f"normal: must be a finite unit 3-vector, got {normal.tolist()}")
    if k.shape != () or not np.isfinite(k) or k <= 0:
        raise ValueError(f"stiffness: must be a finite number > 0 N/m, got {k}")
    return contact


def plane_contact(height: float = FORCE_TASK_PLANE_HEIGHT, normal=FORCE_TASK_NORMAL,
                  stiffness: float = FORCE_TASK_STIFFNESS, point=None, dtype=None) -> PlaneContact:
    """The plane of the force task (defaults), validated.

    ``normal`` is normalised (a zero or non-finite one raises). The plane passes through
    ``point`` when given, else through ``height * normal`` (for the default normal: the plane
    ``z = height``).
    """
    n = np.asarray(normal, float)
    norm = float(np.linalg.norm(n)) if n.shape == (3,) else float("nan")
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f"normal: must be a finite non-zero 3-vector, got {n.tolist()}")
    n = n / norm
    if point is None:
        if not np.isfinite(height):
            raise ValueError(f"height: must be finite (m), got {height}")
        point = height * n
    contact = PlaneContact(point=jnp.asarray(point, dtype), normal=jnp.asarray(n, dtype),
                           stiffness=jnp.asarray(stiffness, dtype))
    return validate_contact(contact)


def penetration(contact: PlaneContact, x):
    """Signed depth ``d = n . (x_c - x)`` (m) of the point ``x`` behind the plane (> 0: inside)."""
    return jnp.dot(contact.normal, contact.point - x)


def contact_force(contact: PlaneContact, x):
    """Force on a point ``x`` (3,) of the end-effector, inertial frame (N): the reaction to
    (4.36)-(4.37), ``k max(d, 0) n``; zero off the plane, never pulling."""
    return contact.stiffness * jnp.maximum(penetration(contact, x), 0.0) * contact.normal


def end_effector_contact_force(contact: PlaneContact, params, zeta, xi=None):
    """``f_ee(zeta)`` (3,) on the end-effector of the UVMS ``params``: the seed's
    ``UVMSParams`` (the tip of link 3) or a ``Model`` (its tool point,
    ``chain.end_effector_position``).

    The signature ``(contact_params, plant, zeta, xi)`` is what ``closed_loop(contact=...)``
    calls; the frictionless elastic plane does not depend on ``xi``.
    """
    del xi
    tip = chain.end_effector_position(params, zeta) if isinstance(params, Model) \
        else end_effector_position(params, zeta)
    return contact_force(contact, tip)
