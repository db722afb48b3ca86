"""Random models for the generic-dynamics tests (``jaxuvms.dynamics.chain``): chains and trees
of n joints with random kinds, axes (coordinate axes and oblique ones), placements, inertias
and, in water, random hydrodynamic descriptions."""

import numpy as np

from jaxuvms.dynamics.model import (
    Joint,
    Model,
    Structure,
    model_params,
    strip_added_mass,
)


def random_rotation(rng):
    """A uniformly random proper rotation (QR of a Gaussian matrix, signs fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _axis(rng):
    if rng.uniform() < 0.5:
        return tuple(np.eye(3)[rng.integers(3)])
    a = rng.normal(size=3)
    return tuple(a / np.linalg.norm(a))


def random_inertia(rng, mass, scale):
    """Inertia of a random box of ``mass`` (sides up to ``scale``), randomly rotated: SPD and
    obeying the triangle inequality by construction."""
    x, y, z = rng.uniform(0.2, 1.0, 3) * scale
    diag = mass / 12.0 * np.array([y * y + z * z, x * x + z * z, x * x + y * y])
    rot = random_rotation(rng)
    return rot @ np.diag(diag) @ rot.T


def random_model(rng, n, base="floating", water=False, tree=False, prismatic=True, tool=None):
    """A random validated ``Model`` (float64). Without ``water``: no added mass, damping,
    drag, buoyancy or current (rho = 0), the rigid model a rigid-body engine sees. ``tool``:
    its ``tool_position`` (3,) m in the last body (default the last body's origin)."""
    nb = n + 1
    kinds = ["prismatic" if prismatic and rng.uniform() < 0.25 else "revolute"
             for _ in range(n)]
    joints = tuple(Joint(f"j{i}", kinds[i], _axis(rng)) for i in range(n))
    parents = []
    for i in range(n):  # a tree in depth-first order (as URDF parsers and Pinocchio number it):
        path = [i]       # the parent is body i or one of its ancestors
        while tree and path[-1] != 0:
            path.append(parents[path[-1] - 1])
        parents.append(int(rng.choice(path)) if tree else i)
    parents = tuple(parents)
    moving = range(0 if base == "floating" else 1, nb)
    if water:
        hydro = ["none" if i not in moving else str(rng.choice(["coefficients", "cylinder"]))
                 for i in range(nb)]
    else:
        hydro = ["none"] * nb
    cyl_axis = [_axis(rng) if h == "cylinder" else None for h in hydro]
    structure = Structure(name=f"random-{n}", base=base, bodies=("base",) + tuple(
        f"b{i}" for i in range(1, nb)), joints=joints, parents=parents, hydro=tuple(hydro),
        cylinder_axis=tuple(cyl_axis))

    rho = 1000.0 if water else 0.0
    f = {k: np.zeros(s) for k, s in {
        "mass": (nb,), "com": (nb, 3), "inertia": (nb, 3, 3), "volume": (nb,), "cob": (nb, 3),
        "added_mass": (nb, 6, 6), "linear_damping": (nb, 6), "quadratic_damping": (nb, 6),
        "cylinder_length": (nb,), "cylinder_radius": (nb,), "cylinder_centre": (nb, 3),
        "drag_coefficient": (nb,), "drag_width": (nb,)}.items()}
    for i in moving:
        mass = rng.uniform(50, 200) if i == 0 else rng.uniform(0.5, 5.0)
        scale = 1.0 if i == 0 else 0.4
        f["mass"][i] = mass
        f["com"][i] = rng.uniform(-0.2, 0.2, 3)
        f["inertia"][i] = random_inertia(rng, mass, scale)
        f["volume"][i] = mass / 1000.0 * rng.uniform(0.8, 1.2)
        f["cob"][i] = f["com"][i] + rng.uniform(-0.05, 0.05, 3)
        if hydro[i] == "coefficients":
            a = rng.normal(size=(6, 6)) * np.sqrt(mass) * 0.2
            f["added_mass"][i] = a @ a.T
            f["linear_damping"][i] = rng.uniform(0, 20, 6)
            f["quadratic_damping"][i] = rng.uniform(0, 50, 6)
        elif hydro[i] == "cylinder":
            length, radius = rng.uniform(0.2, 0.6), rng.uniform(0.02, 0.05)
            centre = rng.uniform(-0.3, 0.3, 3)
            f["cylinder_length"][i], f["cylinder_radius"][i] = length, radius
            f["cylinder_centre"][i] = centre
            f["drag_coefficient"][i] = rng.uniform(0.8, 1.2)
            f["drag_width"][i] = 2 * radius
            f["added_mass"][i] = np.asarray(strip_added_mass(mass, radius, length, rho,
                                                             cyl_axis[i], centre))
    params = model_params(
        structure, dtype=np.float64, **f,
        joint_position=rng.uniform(-0.5, 0.5, (n, 3)),
        joint_rotation=np.array([random_rotation(rng) for _ in range(n)]).reshape(n, 3, 3),
        rho=rho, gravity=9.81, current=rng.uniform(-0.3, 0.3, 3) if water else np.zeros(3),
        tool_position=np.zeros(3) if tool is None else tool)
    return Model(structure, params)


def random_state(rng, structure, scale=1.0):
    """``(zeta, xi, tau)`` for ``structure``, away from gimbal lock."""
    n = structure.n_dof
    zeta = rng.uniform(-1, 1, n) * scale
    xi = rng.normal(size=n) * scale
    tau = rng.normal(size=n) * 10.0
    return zeta, xi, tau
