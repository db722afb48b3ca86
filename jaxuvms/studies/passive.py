"""The passive-response job: a UVMS released uncontrolled in a current, nominal and as a
Monte Carlo ensemble of perturbed hydrodynamic parameters.

It exercises the whole Chapter 2 model (added mass, damping, drag, buoyancy, current) and
the batched rollout, and reports physics one can check by hand: the seed's ~337 N net weight
sinks the system, the current carries it downstream, the arm folds under its own net weight.

The seed (``model=None``) runs on its ``UVMSParams`` (``dynamics.rollout``: ``chain`` on the seed
model) from the arm configuration of Sec. 4.2.4. Any other ``Model`` runs on
``dynamics.chain.rollout`` from rest with every coordinate zero (a model file holds no start
configuration); its ensemble
scales the same ``ENSEMBLE_FIELDS`` of ``ModelParams`` (one factor per body), its summary
names the coordinates after its structure (``studies.models.coordinates``), and the seed-only
end-effector position is left out (the chain's kinetic energy is reported for every model).
A fixed base has no sink or drift: those entries are None and the final joint coordinates say
what happened.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.dynamics import (
    DEFAULT_DT,
    Model,
    State,
    chain,
    end_effector_position,
    kinetic_energy,
    rollout,
    seed_uvms,
    updated,
)
from jaxuvms.studies.constants import COORDINATE_UNITS, COORDINATES
from jaxuvms.studies.models import coordinates, model_digest
from jaxuvms.studies.progress import busy, compiling
from jaxuvms.studies.sampled import SampledRun

# fields perturbed in the ensemble, each scaled by U(1 - spread, 1 + spread)
ENSEMBLE_FIELDS = ("mass", "volume", "added_mass", "linear_damping", "quadratic_damping",
                   "drag_coefficient")
MEMBERS_MAX = 1_000_000  # ensemble members; the memory check (cli) usually binds first
SEED_MAX = 2**32 - 1
CURRENT_MAX = 10.0  # m/s, each inertial component given on the command line
# numbers stored per sample and member, per coordinate: zeta and xi of the rollout, and the
# host copy of zeta (27 for the seed's nine coordinates)
PASSIVE_VALUES_PER_COORDINATE = 3
PASSIVE_SAMPLE_VALUES = PASSIVE_VALUES_PER_COORDINATE * len(COORDINATES)


@dataclass(frozen=True)
class PassiveConfig(SampledRun):
    duration: float = 10.0  # s
    dt: float = DEFAULT_DT  # s
    members: int = 256
    spread: float = 0.1  # relative half-width of the uniform perturbations
    current: tuple = (0.2, 0.0, 0.0)  # m/s, inertial
    arm_deg: tuple = (0.0, 90.0, -30.0)  # start configuration (Sec. 4.2.4)
    sample_rate: float = 100.0  # Hz of the stored trajectories
    seed: int = 0

    DT_MAX = 0.05  # s

    def validate(self):
        self._check_sampling()
        self._check([
            ("members", 1 <= self.members <= MEMBERS_MAX, f"in [1, {MEMBERS_MAX}]"),
            ("spread", 0 <= self.spread < 1, "in [0, 1)"),
            ("seed", 0 <= self.seed <= SEED_MAX, f"an integer in [0, {SEED_MAX}]"),
        ])
        if len(self.current) != 3 or not np.all(np.isfinite(self.current)):
            raise ValueError(f"current: must be 3 finite values in m/s, got {self.current}")
        return self


def passive_bytes(config: PassiveConfig, itemsize: int, model: Model | None = None) -> int:
    """Estimated bytes of the arrays ``run_passive`` keeps, from the sizes alone: for every
    member and the nominal run, the stored samples (``PASSIVE_VALUES_PER_COORDINATE`` numbers
    per coordinate each) and three copies of the parameters (host draws, broadcast batch,
    perturbed batch); ``model`` None is the seed."""
    if model is None:
        leaves, values = jax.tree_util.tree_leaves(seed_uvms()), PASSIVE_SAMPLE_VALUES
    else:
        leaves = jax.tree_util.tree_leaves(model.params)
        values = PASSIVE_VALUES_PER_COORDINATE * model.structure.n_dof
    params = sum(np.size(leaf) for leaf in leaves)
    members = config.members + 1
    return config.sample_bytes(members, values, itemsize) + members * 3 * params * itemsize


def ensemble_parameters(nominal, members: int, spread: float, seed: int):
    """Perturbed copies of ``nominal`` (``UVMSParams`` or ``ModelParams``: both have the
    ``ENSEMBLE_FIELDS``, per body first): host-side draws so member i is layout independent."""
    rng = np.random.default_rng(seed)
    changes = {}
    for name in ENSEMBLE_FIELDS:
        base = np.asarray(getattr(nominal, name))
        # one factor per body (or per component for vectors), the same for a matrix's entries
        factor_shape = (members,) + base.shape[:1] + (1,) * (base.ndim - 1)
        changes[name] = base * rng.uniform(1 - spread, 1 + spread, size=factor_shape)
    batched = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (members,) + x.shape),
                                     nominal)
    return batched.replace(**{k: jnp.asarray(v, nominal.mass.dtype) for k, v in changes.items()})


def ensemble_stats(values, kept) -> dict | None:
    """Mean, std, P5, P50, P95, min and max of ``values[kept]`` (the members that did not
    diverge); None when no member is kept."""
    v = np.asarray(values)[kept]
    if not v.size:
        return None
    return {"mean": float(v.mean()), "std": float(v.std()),
            "p5": float(np.percentile(v, 5)), "p50": float(np.percentile(v, 50)),
            "p95": float(np.percentile(v, 95)), "min": float(v.min()), "max": float(v.max())}


def _timed_runs(run_one, nominal, batch, progress: bool = True):
    """``run_one(nominal)`` (compile included in its time) and the jitted ``vmap`` of
    ``run_one`` over ``batch`` (compiled first, timed alone), each phase shown
    (``jaxuvms.studies.progress``) unless ``progress`` is False."""
    t0 = time.perf_counter()
    with busy("simulate nominal", "compiling and running", "done in", progress):
        nominal_run = jax.block_until_ready(run_one(nominal))
    nominal_seconds = time.perf_counter() - t0
    with compiling("simulate ensemble", progress):
        compiled = jax.jit(jax.vmap(run_one)).lower(batch).compile()
    members = jax.tree_util.tree_leaves(batch)[0].shape[0]
    t0 = time.perf_counter()
    with busy("simulate ensemble", f"running {members} members", "ran in", progress):
        ens = jax.block_until_ready(compiled(batch))
    return nominal_run, ens, nominal_seconds, time.perf_counter() - t0


def _timing(config: PassiveConfig, nominal_seconds: float, ensemble_seconds: float) -> dict:
    return {
        "nominal_seconds_including_compile": nominal_seconds,
        "ensemble_seconds": ensemble_seconds,
        "ensemble_member_steps_per_s": config.members * config.n_steps / ensemble_seconds,
        "backend": jax.default_backend(),
    }


def _outcome(config: PassiveConfig, nominal_run, ens, zeta0, names, energy, floating: bool,
             end_effector: dict | None = None, per_coordinate: bool = False) -> tuple[dict, dict]:
    """The summary's ``nominal`` and ``ensemble`` entries, the seed's and any model's: the final
    coordinates ``names``, the sink (z, m) and downstream drift (x, m) from ``zeta0`` (None for
    a fixed base, ``floating`` False), ``end_effector`` (the seed's; left out when None), the
    largest kinetic energy ``energy`` (J), and the ensemble's statistics over the members that
    did not diverge (also every final coordinate's with ``per_coordinate``)."""
    final = np.asarray(nominal_run.final.zeta)
    ens_final = np.asarray(ens.final.zeta)
    finite = ~np.asarray(ens.diverged)

    def stat(values):
        return ensemble_stats(values, finite) if floating else None

    nominal = {
        "final_zeta": dict(zip(names, final.tolist())),
        "sink_m": float(final[2] - zeta0[2]) if floating else None,
        "downstream_drift_m": float(final[0]) if floating else None,
        **(end_effector or {}),
        "max_kinetic_energy_J": float(energy.max()),
        "diverged": bool(nominal_run.diverged),
    }
    ensemble = {
        "members": config.members,
        "perturbed_fields": list(ENSEMBLE_FIELDS),
        "spread": config.spread,
        "seed": config.seed,
        "diverged": int((~finite).sum()),
        "sink_m": stat(ens_final[:, 2] - float(zeta0[2])),
        "downstream_drift_m": stat(ens_final[:, 0]),
        "final_roll_rad": stat(ens_final[:, 3]),
    }
    if per_coordinate:
        ensemble["final_zeta"] = {c: ensemble_stats(ens_final[:, k], finite)
                                  for k, c in enumerate(names)}
    return nominal, ensemble


def run_passive(config: PassiveConfig, dtype=None, model: Model | None = None,
                progress: bool = True) -> dict:
    """Run the nominal and ensemble rollouts; return arrays and a JSON-ready summary.

    ``model`` None is the seed on its ``UVMSParams`` (``dtype`` its precision); otherwise ``model``
    (its own dtype) on ``dynamics.chain`` with ``config.current`` as its current, from rest
    with every coordinate zero (``config.arm_deg`` is the seed's). Diverged members
    (``rollout`` flags and freezes them) are counted and left out of the ensemble statistics,
    which are None when every member diverged; the summary's ``sample_rate`` is the rate of the
    stored samples (every step when ``dt`` is longer than ``1 / config.sample_rate``). The
    result's ``coordinates`` and ``units`` name the columns of ``zeta``. ``progress``: show
    the compilations and runs (``jaxuvms.studies.progress``)."""
    config.validate()
    if model is not None:
        return _run_model(config, model, progress)
    nominal = updated(seed_uvms(dtype=dtype), current=list(config.current))
    dtype = nominal.mass.dtype
    zeta0 = jnp.zeros(9, dtype).at[6:].set(jnp.deg2rad(jnp.asarray(config.arm_deg, dtype)))
    start = State(zeta0, jnp.zeros(9, dtype))
    tau = jnp.zeros(9, dtype)
    n, dec, dt = config.n_steps, config.decimation, config.dt

    batch = ensemble_parameters(nominal, config.members, config.spread, config.seed)
    nominal_run, ens, nominal_seconds, ensemble_seconds = _timed_runs(
        lambda p: rollout(p, start, tau, n, dt, decimation=dec), nominal, batch, progress)

    times = (np.arange(n // dec) + 1) * dec * dt
    ee = jax.vmap(lambda z: end_effector_position(nominal, z))(nominal_run.zeta)
    energy = jax.vmap(lambda z, x: kinetic_energy(nominal, z, x))(nominal_run.zeta,
                                                                 nominal_run.xi)
    nominal_summary, ensemble_summary = _outcome(
        config, nominal_run, ens, zeta0, COORDINATES, energy, True,
        {"end_effector_start_m": np.asarray(end_effector_position(nominal, zeta0)).tolist(),
         "end_effector_final_m": np.asarray(ee[-1]).tolist()})

    net_weight = float(jnp.sum(nominal.mass - nominal.rho * nominal.volume) * nominal.gravity)
    summary = {
        "scenario": "passive: seed UVMS released at rest, no control, constant current",
        "config": {**config.__dict__, "current": list(config.current),
                   "arm_deg": list(config.arm_deg), "n_steps": n, "decimation": dec,
                   "sample_rate": 1.0 / (dec * dt),
                   "dtype": str(jnp.dtype(dtype)), "integrator": "rk4"},
        "net_weight_N": net_weight,
        "nominal": nominal_summary,
        "ensemble": ensemble_summary,
        "timing": _timing(config, nominal_seconds, ensemble_seconds),
    }
    return {
        "summary": summary,
        "times": times,
        "coordinates": COORDINATES,
        "units": COORDINATE_UNITS,
        "zeta": np.asarray(nominal_run.zeta),
        "xi": np.asarray(nominal_run.xi),
        "end_effector": np.asarray(ee),
        "ensemble_zeta": np.asarray(ens.zeta),
        "ensemble_diverged": np.asarray(ens.diverged),
    }


def _run_model(config: PassiveConfig, model: Model, progress: bool = True) -> dict:
    """``run_passive`` on any ``Model`` (``dynamics.chain``); see ``run_passive``."""
    structure = model.structure
    nominal = model.params.replace(
        current=jnp.asarray(config.current, model.params.current.dtype))
    dtype = nominal.mass.dtype
    zeta0 = jnp.zeros(structure.n_dof, dtype)
    start = State(zeta0, zeta0)
    n, dec, dt = config.n_steps, config.decimation, config.dt

    batch = ensemble_parameters(nominal, config.members, config.spread, config.seed)
    nominal_run, ens, nominal_seconds, ensemble_seconds = _timed_runs(
        lambda p: chain.rollout(Model(structure, p), start, zeta0, n, dt, decimation=dec),
        nominal, batch, progress)

    names, units = coordinates(structure)
    floating = structure.base == "floating"
    energy = jax.vmap(lambda z, x: chain.kinetic_energy(Model(structure, nominal), z, x))(
        nominal_run.zeta, nominal_run.xi)
    nominal_summary, ensemble_summary = _outcome(config, nominal_run, ens, zeta0, names, energy,
                                                 floating, per_coordinate=True)

    net_weight = float(jnp.sum(nominal.mass - nominal.rho * nominal.volume) * nominal.gravity)
    summary = {
        "scenario": f"passive: {structure.name} released at rest, no control, constant current",
        "model": {"name": structure.name, "base": structure.base, "n_dof": structure.n_dof,
                  "sha256": model_digest(model)},
        "config": {**{k: v for k, v in config.__dict__.items() if k != "arm_deg"},
                   "current": list(config.current), "start": "rest, every coordinate zero",
                   "n_steps": n, "decimation": dec, "sample_rate": 1.0 / (dec * dt),
                   "dtype": str(jnp.dtype(dtype)), "integrator": "rk4"},
        "net_weight_N": net_weight,
        "nominal": nominal_summary,
        "ensemble": ensemble_summary,
        "timing": _timing(config, nominal_seconds, ensemble_seconds),
    }
    return {
        "summary": summary,
        "times": (np.arange(n // dec) + 1) * dec * dt,
        "coordinates": names,
        "units": units,
        "zeta": np.asarray(nominal_run.zeta),
        "xi": np.asarray(nominal_run.xi),
        "ensemble_zeta": np.asarray(ens.zeta),
        "ensemble_diverged": np.asarray(ens.diverged),
    }
