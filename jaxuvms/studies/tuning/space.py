"""The tuned gains of each controller, their boxes, and the log-sigmoid map from an unconstrained
``z`` to gains inside the box (``jaxuvms.studies.tuning``'s docstring: "Parameterisation").

On any ``Model`` (``gain_bounds(..., model=...)``) the boxes are the same factors around
``Controller.params_for(model)`` (NN's per-coordinate gains are the seed's vehicle values and
its joints' median, so the Hurwitz argument of the docstring holds as it stands), with DL's
caps carried over: ``rho_w <= c_w / dt`` as on the seed, and ``mu`` (per coordinate on a model)
capped by a common factor so that ``dt lambda_max(M(zeta_d)^-1 diag(mu)) <= 1`` along
``hold_and_sway(model)`` over the tuning horizon (``mu_cap_factor``; with a scalar ``mu``
that is the seed's ``mu <= lambda_min(M) / dt``). The cap is taken over the poses the run
visits (the horizon), where it matters: the box reaches 4x the defaults. The defaults
themselves keep ``dt lambda_max <= 0.9`` along a whole period (``control.sliding_mode.
params_for`` sizes ``mu`` by the smallest effective inertia along it; on ``bluerov2-alpha5``
the first joint's varies about 20-fold with the arm's pose), so the box always contains
them."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.control import ALL_CONTROLLERS, hold_and_sway, joint_task
from jaxuvms.control.interface import flat_fields, with_fields
from jaxuvms.dynamics import DEFAULT_DT, chain, mass_matrix

TUNED_FIELDS = {  # dotted names for nested parameters (control.interface.flat_fields)
    "NN": ("k_p", "k_d", "k_i", "gamma"),
    "DL": ("k_n", "mu", "rho_n", "k_w", "rho_w", "gamma"),
    "TS": ("k_p", "k_v", "k_i", "k_xi", "gamma"),
    "FC": ("k_fp", "k_fv", "k_fi", "motion.k_p", "motion.k_v", "motion.k_i"),
}
TASK_OF = {"NN": "joint", "DL": "joint", "TS": "triangle", "FC": "force"}  # jaxuvms.scenarios
TRAINING_CONTROLLER = {"NN": "NN", "DL": "DL_SMOOTH", "TS": "TS", "FC": "FC"}  # DL: smooth sign
DEFAULT_CONTROLLERS = ("NN", "DL")  # what ``jaxuvms tune`` runs without --controller
BOX_FACTOR = 4.0  # every gain in [default / 4, default * 4] unless listed in BOX_FACTORS
BOX_FACTORS = {  # narrower boxes where factor 4 would leave the Hurwitz region (docstring)
    ("TS", "k_p"): 2.0, ("TS", "k_v"): 2.0, ("TS", "k_i"): 2.0,
    ("FC", "motion.k_p"): 2.0, ("FC", "motion.k_v"): 2.0, ("FC", "motion.k_i"): 2.0,
}


def lambda_min_along_joint_task(nominal, dt=DEFAULT_DT, duration=20.0, samples=81) -> float:
    """Smallest eigenvalue of the nominal M(zeta_d(t)) over one period of (3.85), kg m^2."""
    ks = np.linspace(0, round(duration / dt), samples).astype(int)
    zetas = jax.vmap(lambda k: joint_task(k, jnp.asarray(dt)).pos)(jnp.asarray(ks))
    eig = jax.vmap(lambda z: jnp.linalg.eigvalsh(mass_matrix(nominal, z)))(zetas)
    return float(jnp.min(eig))


def mu_cap_factor(nominal, mu, dt=DEFAULT_DT, duration=20.0, samples=81) -> float:
    """Largest ``c`` with ``dt lambda_max(M^-1 diag(c mu)) <= 1`` at ``samples`` times
    ``zeta_d(t)``, ``t`` in [0, ``duration``] s, of ``hold_and_sway(nominal)`` (a ``Model``;
    ``chain.mass_matrix``), ``mu``
    (n_dof,) the default per-coordinate ``mu``. ``lambda_max(M^-1 D)`` is that of the
    symmetric ``D^1/2 M^-1 D^1/2``; the explicit inner loop of DL is monotone below 1."""
    reference = hold_and_sway(nominal)
    ks = np.linspace(0, round(duration / dt), samples).astype(int)
    zetas = jax.vmap(lambda k: reference(k, jnp.asarray(dt)).pos)(jnp.asarray(ks))
    root = jnp.sqrt(jnp.asarray(mu, jnp.float64))

    def lam_max(z):
        a = root[:, None] * jnp.linalg.inv(chain.mass_matrix(nominal, z)) * root[None, :]
        return jnp.max(jnp.linalg.eigvalsh(0.5 * (a + a.T)))
    return float(1.0 / (dt * jnp.max(jax.vmap(lam_max)(zetas))))


def gain_bounds(name: str, nominal, dt=DEFAULT_DT, model=None, horizon=None) -> dict:
    """``{field: (lo, hi)}`` (NumPy arrays shaped like the field); see the module docstring.
    ``model``: a ``Model`` (its controller's nominal model ``nominal``), boxes around
    ``params_for(model)``, DL's ``mu`` capped over ``horizon`` s (the tuning horizon; None:
    one period, 20 s); None: the seed's around ``default_params``, capped over one period."""
    if name not in TUNED_FIELDS:
        raise ValueError(f"controller: must be one of {sorted(TUNED_FIELDS)}, got {name!r}")
    controller = ALL_CONTROLLERS[name]
    defaults = controller.default_params(None) if model is None else controller.params_for(model)
    values = flat_fields(defaults)
    bounds = {}
    for f in TUNED_FIELDS[name]:
        g = np.asarray(values[f], np.float64)
        factor = BOX_FACTORS.get((name, f), BOX_FACTOR)
        bounds[f] = (g / factor, g * factor)
    if name == "DL":
        mu_max = (lambda_min_along_joint_task(nominal, dt) / dt if model is None  # dt mu/lambda<=1
                  else np.asarray(values["mu"], np.float64)
                  * mu_cap_factor(nominal, values["mu"], dt,
                                  20.0 if horizon is None else horizon))
        lo, hi = bounds["mu"]
        bounds["mu"] = (lo, np.minimum(hi, mu_max))
        lo, hi = bounds["rho_w"]
        bounds["rho_w"] = (lo, np.minimum(hi, float(defaults.c_w) / dt))  # rho_w dt / c_w <= 1
    for f, (lo, hi) in bounds.items():
        g = np.asarray(values[f])
        if not np.all((lo < g) & (g < hi)):
            raise ValueError(f"{name}.{f}: default {g} outside its box [{lo}, {hi}]")
    return bounds


class GainSpace(NamedTuple):
    """Flat unconstrained z <-> a controller's params; ``lo``/``hi`` flat (d,) NumPy."""

    name: str
    fields: tuple
    shapes: tuple
    lo: np.ndarray
    hi: np.ndarray

    @property
    def dim(self) -> int:
        return int(self.lo.size)


def gain_space(name: str, nominal, dt=DEFAULT_DT, model=None, horizon=None) -> GainSpace:
    """The ``GainSpace`` of ``gain_bounds(name, nominal, dt, model, horizon)``."""
    bounds = gain_bounds(name, nominal, dt, model, horizon)
    fields = TUNED_FIELDS[name]
    shapes = tuple(np.shape(bounds[f][0]) for f in fields)
    lo = np.concatenate([np.ravel(bounds[f][0]) for f in fields])
    hi = np.concatenate([np.ravel(bounds[f][1]) for f in fields])
    return GainSpace(name, fields, shapes, lo, hi)


def gains_from_z(space: GainSpace, z):
    """Flat gains (d,) = exp(log lo + (log hi - log lo) sigmoid(z)), clipped to [lo, hi] (at a
    saturated sigmoid ``exp(log hi)`` can round one ulp above ``hi``)."""
    lo, hi = jnp.asarray(np.log(space.lo), z.dtype), jnp.asarray(np.log(space.hi), z.dtype)
    g = jnp.exp(lo + (hi - lo) * jax.nn.sigmoid(z))
    return jnp.clip(g, jnp.asarray(space.lo, z.dtype), jnp.asarray(space.hi, z.dtype))


def z_from_gains(space: GainSpace, gains) -> np.ndarray:
    """Inverse of ``gains_from_z`` (gains strictly inside the box)."""
    gains = np.asarray(gains, np.float64)
    if not np.all((gains > space.lo) & (gains < space.hi)):
        raise ValueError(f"gains: must lie strictly inside the box of {space.name}")
    u = (np.log(gains) - np.log(space.lo)) / (np.log(space.hi) - np.log(space.lo))
    return np.log(u) - np.log1p(-u)


def params_from_z(space: GainSpace, z, base):
    """``base`` (the controller's params) with the tuned fields set from ``z``."""
    flat = gains_from_z(space, z)
    values = flat_fields(base)
    out, i = {}, 0
    for f, shape in zip(space.fields, space.shapes):
        n = int(np.prod(shape, dtype=int))
        out[f] = flat[i:i + n].reshape(shape).astype(values[f].dtype)
        i += n
    return with_fields(base, out)


def z_from_params(space: GainSpace, params) -> np.ndarray:
    values = flat_fields(params)
    flat = np.concatenate([np.ravel(np.asarray(values[f], np.float64)) for f in space.fields])
    return z_from_gains(space, flat)
