"""Gradient-based gain tuning through the differentiable closed loop, with a CMA-ES baseline.

The gains of one controller are tuned on its task (``TASK_OF``, ``jaxuvms.scenarios``): NN
(Sec. 3.2) and DL (Sec. 3.3) on the joint task (Sec. 3.4.2), TS (Sec. 4.2, adopted mapping) on
the end-effector triangle (Sec. 4.2.4), FC (Sec. 4.3) on the force task (Sec. 4.3.3), against
an ensemble of sampled plants (``jaxuvms.uncertainty``) whose members start at the task's
``initial_zeta`` plus the spec's offsets. The controller keeps its fixed nominal model
(``nominal_model(scenario_plant("default"))``), it never sees the sampled truth.

Parameterisation (``GainSpace``). Every tuned gain ``g`` is positive and bounded through a
log-sigmoid map of an unconstrained ``z``::

    g = exp(log lo + (log hi - log lo) * sigmoid(z))

so Adam's steps are relative changes, and no iterate (of Adam or of CMA-ES) can leave the box.
The boxes (``gain_bounds``) are what the closed loop bears at dt = 1 ms:

- NN (3.33): with the model exact, the error obeys ``e''' + K_D e'' + K_P e' + K_I e = 0`` per
  coordinate, Hurwitz iff ``K_D K_P > K_I``. Each of k_p, k_d, k_i, gamma lives in
  [default/4, default*4]; per coordinate the smallest ``K_D K_P`` of the box exceeds its largest
  ``K_I``: (12.5)(25) = 312 > 200 (roll, pitch, yaw), (12.5)(62.5) = 781 > 200 (x, y, z, q1),
  (25)(62.5) = 1562 > 400 (q2, q3); so every point of the box is Hurwitz, and the real parts of
  the poles (they sum to -K_D) stay above -400 1/s, 0.4 per 1 ms step.
- DL (3.61)-(3.66): the inner loop gives ``s_n`` the pole ``mu / lambda(M)``; an explicit
  1 ms step (tau held over the step) is stable for ``dt mu / lambda_min(M) < 2`` and monotone
  for ``< 1``. lambda_min of the nominal M along the joint task is 0.085 kg m^2
  (``lambda_min_along_joint_task``), so ``mu <= lambda_min / dt`` (85; the printed 150 sits at
  1.76, which is why it limit-cycles, SPEC section 5) and ``mu >= 50/4``. The outer loop's gain
  inside the saturation layer is ``rho_w / c_w`` (3.81)-(3.82): ``rho_w <= c_w / dt`` (3.0)
  keeps it <= 1 rad per step. k_n, k_w, rho_n, gamma: [default/4, default*4].
- TS (4.15)-(4.18): with the model exact, each task-space axis obeys
  ``e''' + K_v e'' + K_p e' + K_i e = 0`` (4.18), Hurwitz iff ``K_v K_p > K_i``; the defaults
  (4.35) are K_p = 10, K_v = 5, K_i = 5. A factor 4 would break it ((1.25)(2.5) = 3.1 < 20), so
  k_p, k_v, k_i live in [default/2, default*2]: (2.5)(5) = 12.5 > 10, every point Hurwitz, and
  the real parts of the poles stay above -K_v >= -10 1/s (0.01 per 1 ms step). k_xi (null-space
  damping (4.12), 20 1/s) and gamma ((4.27), 20): [default/4, default*4]; the largest k_xi,
  80 1/s, is dt k_xi = 0.08 per 1 ms step, well inside explicit stability (< 2) and monotone
  (< 1) damping.
- FC (4.38)-(4.39) read as in SPEC section 5 (``control.force``): while touching, the normal
  force error obeys ``f''' + k K_fv f'' + k K_fp f' + k K_fi f = 0`` (k = 1e4 N/m, the plane's
  stiffness), Hurwitz iff ``k K_fv K_fp > K_fi``. k_fp, k_fv, k_fi (0.01, 0.005, 0.005) live in
  [default/4, default*4]: (k K_fv)_min (k K_fp)_min = (12.5)(25) = 312 > (k K_fi)_max = 200.
  The fast pole at the box's stiff corner (k K_fv = 200 1/s) is near -200 1/s, 0.2 per 1 ms
  step, below 0.3/dt. The motion gains ``motion.k_p``, ``motion.k_v``, ``motion.k_i`` (the TS
  law along the approach and on the tangent plane) take TS's factor 2 for the same reason;
  the rest of the motion loop (k_xi, gamma, q, RBF) stays at its defaults.

Loss (``objective``): per member the task's weighted total ISE (``Task.total_ise``, SPEC
section 8) over the horizon: the plain sum over the nine coordinates of (3.85) for the joint
task, over the end-effector's x, y, z for the triangle, and for the force task x, y, z of the
approach plus the normal force error weighted by 1/k^2 (a force error counted as the depth
error that produces it). The ensemble loss is its mean (or CVaR at level
``cvar``: mean of the worst ``1 - cvar`` fraction), divided by the same loss of the
dissertation's gains on the training ensemble (so the defaults score 1). A member that diverges
is frozen by ``closed_loop``; its ISE is extrapolated to the horizon and charged a penalty of
``DIVERGED_PENALTY`` default losses. Effort constraint (``effort_penalty``, an exact penalty
rounded at its corner): with ``r_c`` the ensemble-mean RMS effort of coordinate c divided by
that of the default gains and ``x_c = max(0, r_c - (1 - effort_margin))``,
``effort_weight * sum_c huber(x_c)`` is added (c: the nine joint-space inputs tau, on every
task), ``huber(x) = x^2 / (2 delta)`` below ``delta = effort_smoothing`` and ``x - delta / 2``
above, so tuned gains do not buy their ISE with torque. The rounding matters because the
defaults sit on all nine constraint boundaries: with the plain ``max(0, .)`` the ratios'
last digits (rounding puts some a hair above 1) decided the start's gradient, which was the
penalty's slope (DL: norm 57 with it, 0.78 with the rounded corner) and threw
Adam's first steps away from the ISE descent; crossing a boundary later kicked the gradient
by the full slope again. DL is tuned with
``DL_SMOOTH`` (``tanh(s / eps)``) and evaluated with ``sign`` restored; TS and FC are trained
and evaluated as themselves. Rollouts are ``task.run`` (the plane's parameters built once and
passed in, so they are arguments of the compiled loss) with ``checkpoint=True``
(``closed_loop``'s two-level checkpointing).

Default horizons (``CONTROLLER_DEFAULTS``): NN and DL 1 s of the joint task; TS 5 s of the
triangle (half of its first side); FC 15 s of the force task, so that the approach (10 s;
contact near 9.3 s) is followed by about 5 s of pressing. TS's and FC's default iteration
counts (16, 4) are sized from the measured cost of one forward and one gradient evaluation on
8 members (TS: 4.4 s and 20.7 s, compiles 94 s and 240 s; FC: 5.4 s and 49 s, compiles 19 s
and 193 s; 2 shared cores at load 2-5) so that a default run of either takes about 15 minutes
on an idle 2-core machine (``DEFAULT_RUN_TIMES``).

Optimisers, all on the same loss, ensemble and ``z`` (``methods`` picks the gradient ones):

- ``run_adam``: optax Adam after global-norm clipping, inside ``optax.apply_if_finite`` (a
  non-finite gradient skips the update). Every iteration logs the loss and the gradient norm and
  saves the full state (z, optimiser state, history) to NPZ, so ``resume`` continues
  identically.
- ``run_lbfgs``: L-BFGS (``jaxuvms.lbfgs``): one gradient per iteration, the step length from
  an Armijo line search that spends forward evaluations only (1 equivalent each, against 7-14
  for a gradient). Adam's step is fixed in z units whatever the curvature; at the defaults
  every effort constraint is active, so along the ISE descent the penalty's curvature
  (``effort_weight / effort_smoothing``) limits the useful step, and L-BFGS learns that
  curvature from its pairs. State and history saved every iteration, like Adam's.
- ``run_cmaes``: CMA-ES (``cma``), starting at the defaults' z with step ``sigma0``; its state
  (pickled, inside the NPZ) is saved every generation too. Its budget defaults to the largest
  a gradient method spent.

The tuned gains written out are the best iterate (training loss) of the gradient method with
the lowest training loss; every method's best is evaluated on the held-out ensemble. The
rounded corner lets a penalised optimum sit a little above the effort constraint (by about
lambda delta / effort_weight, lambda the constraint's multiplier), so if that iterate uses more
effort than allowed on the training ensemble, ``polish`` continues from it with L-BFGS for
``polish_iterations`` on the same loss with margin ``effort_margin + effort_smoothing`` (the
corner wholly below the allowed effort; a penalty continuation), and the polished gains are
written out. The margin is an argument of the compiled loss, so this costs no compile.
Searching with that margin from the start does worse: at the defaults it sets the full slope
on all nine constraints (``benchmarks/README.md``, "L-BFGS beside Adam").

Checks before any work (``TuneConfig.validate``, ``cmd_tune``): every number finite and inside
``FIELD_RANGES`` (the command line's options use the same ranges); sizes whose checkpointed
gradient or held-out trajectories would need more than ``argtypes.memory_limit`` (half the
machine's memory; ``memory_estimate``, ``check_fits_memory``) refused, naming the limit; ``--out`` proven writable; and on ``--resume``
every state file the run would read compared with the new configuration (``check_resume``:
each differing field named, saved value -> new value), before anything is sampled or compiled.

Cost is counted in forward-rollout equivalents: one evaluation of the ensemble loss (all
members) is 1; one gradient evaluation is ``grad_cost_ratio`` = (time of value-and-gradient) /
(time of the forward loss), both measured on the compiled functions in the same run
(``measure_cost_ratio``).
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import numbers
import pickle
import sys
import time
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms import argtypes
from jaxuvms.argtypes import UsageError, number, writable_folder
from jaxuvms.control import ALL_CONTROLLERS, joint_task, nominal_model, scenario_plant
from jaxuvms.control.interface import flat_fields, with_fields
from jaxuvms.dynamics import DEFAULT_DT, mass_matrix
from jaxuvms.scenarios import TASKS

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
GRADIENT_METHODS = ("adam", "lbfgs")  # run_adam, run_lbfgs
# per controller: rollout horizon (s), iterations and gradient methods of a default run (module
# docstring); TS and FC run Adam only by default, their run times below were measured so
CONTROLLER_DEFAULTS = {
    "NN": {"duration": 1.0, "iterations": 20, "methods": GRADIENT_METHODS},
    "DL": {"duration": 1.0, "iterations": 20, "methods": GRADIENT_METHODS},
    "TS": {"duration": 5.0, "iterations": 16, "methods": ("adam",)},
    "FC": {"duration": 15.0, "iterations": 4, "methods": ("adam",)},
}
# from the runs of 2026-12-16 (2 shared cores, load 2-5, so upper bounds for an idle machine):
# TS default run 19.5 min wall (764 s user CPU); FC 2-iteration run 11.7 min, i.e. ~500 s fixed
# (compiles, cost measurement, held-out runs) + ~100 s per iteration (gradient 49 s + CMA-ES's
# equal share), so 4 iterations ~15 min. Both measured before the polish, which adds up to
# polish_iterations + 1 = 7 gradients when it runs: ~2.5 min (TS) and ~6 min (FC) at those costs
DEFAULT_RUN_TIMES = ("TS 15 min (19.5 min measured at load 3-5), FC 15 min (estimated from a "
                     "2-iteration run, 11.7 min), each plus up to ~2.5 / ~6 min of polish "
                     "(7 gradients, estimated from the measured gradient cost)")
DIVERGED_PENALTY = 10.0  # default losses charged to a diverged member
HELD_OUT_OFFSET = 1_000_000  # held-out members: indices HELD_OUT_OFFSET + arange(n)
FORMAT = "jaxuvms-tune-state/1"
EFFORT_RTOL = 1e-9  # "not raised": tuned/default RMS effort <= 1 + this (rounding of equal gains)
MAX_DURATION = 3600.0  # s: the longest horizon (a default run uses 1-15 s)
# (low, high, options of argtypes.number) of every numeric TuneConfig field, finite bounds all:
# TuneConfig.validate and the command line's options (--members for members, ...) both check them
FIELD_RANGES = {
    "members": (1, 100_000, {"integer": True}),
    "held_out_members": (1, 100_000, {"integer": True}),
    "duration": (0, MAX_DURATION, {"low_open": True, "unit": "s"}),
    "dt": (0, DEFAULT_DT, {"low_open": True, "unit": "s"}),  # BS/DL need dt <= 1 ms (SPEC 5)
    "iterations": (0, 10_000, {"integer": True}),
    "learning_rate": (0, 10, {"low_open": True}),
    "lbfgs_first_step": (0, 2, {"low_open": True}),
    "polish_iterations": (0, 10_000, {"integer": True}),
    "clip_norm": (0, 1e6, {"low_open": True}),
    "cvar": (0, 1, {"high_open": True}),
    "effort_weight": (0, 1e6, {}),
    "effort_margin": (0, 1, {"high_open": True}),
    "effort_smoothing": (0, 1, {"high_open": True}),
    "cmaes_budget": (0, 100_000, {"unit": "rollout equivalents"}),
    "cmaes_sigma0": (0, 10, {"low_open": True}),
    "seed": (0, 2**32 - 2, {"integer": True}),  # CMA-ES draws with seed + 1 < 2^32
    "decimation": (1, 100_000, {"integer": True}),
}
# bytes of the compiled value-and-gradient's buffers per training member: a fixed part (one
# step's rematerialised residuals) and a part per checkpoint slot (memory_estimate), rounded up
# from XLA's memory_analysis (float64, CPU): NN 207 kB + 580 B per slot (2 members, 1 s and 20 s
# at decimation 100, 2026-12-17), DL 159 kB + 810 B (8 x 1000 and 256 x 20 000 steps at
# decimation 50, benchmarks/README.md, "Memory of the tuning gradient"), FC 364 kB in all for one
# member over its default 15 s (250 slots; the model gives 518 kB); TS (the law inside FC's
# motion loop) not measured. DL's figure comes from a benchmark; NN's and FC's from one-off
# memory_analysis() calls on the compiled gradient (no command kept: re-measure before relying
# on more than the order of magnitude). Per held-out member and sample of its kept trajectory: zeta, xi,
# reference, tau (9 each), output and contact force (3 each)
GRADIENT_MEMBER_BYTES = 256 * 1024
GRADIENT_SLOT_BYTES = 1024
SAMPLE_BYTES = (4 * 9 + 3 + 3) * 8


def field_number(name: str):
    """The ``argtypes.number`` parser of TuneConfig field ``name`` (``FIELD_RANGES``)."""
    low, high, options = FIELD_RANGES[name]
    return number(low, high, **options)


def memory_estimate(config) -> dict:
    """Estimated bytes of the largest buffers of a run of ``config``, before anything compiles.

    ``gradient``: the checkpointed value-and-gradient keeps per training member one step's
    residuals and one carry per sample block plus, inside the block being differentiated, one
    per step (README, ``closed_loop``): ``members (GRADIENT_MEMBER_BYTES + (n_steps /
    decimation + decimation) GRADIENT_SLOT_BYTES)``. ``samples``: a held-out evaluation keeps
    every member's sampled trajectory, ``held_out_members (n_steps / decimation)
    SAMPLE_BYTES``."""
    blocks = config.n_steps // config.decimation
    slots = blocks + config.decimation
    return {"gradient": float(config.members) * (GRADIENT_MEMBER_BYTES
                                                 + slots * GRADIENT_SLOT_BYTES),
            "samples": float(config.held_out_members) * blocks * SAMPLE_BYTES}


def check_fits_memory(config) -> None:
    """Refuse sizes whose estimated buffers (``memory_estimate``) exceed what a run may take
    (``argtypes.memory_limit``), naming the fields that set them and the limit."""
    limit = argtypes.memory_limit()
    need = memory_estimate(config)
    gib = 2.0 ** 30
    for field, key, buffer in (("members", "gradient", "the gradient needs"),
                               ("held_out_members", "samples", "the held-out trajectories need")):
        if need[key] > limit:
            raise ValueError(
                f"{field} x duration: {buffer} ~{need[key] / gib:.3g} GiB, more than the "
                f"{limit / gib:.3g} GiB allowed ({argtypes.MEMORY_FRACTION:.0%} of this "
                f"machine's memory) for {getattr(config, field)} members x {config.duration:g} s "
                f"at decimation {config.decimation}; use fewer --{field.replace('_', '-')} or a "
                "shorter --duration")


def lambda_min_along_joint_task(nominal, dt=DEFAULT_DT, duration=20.0, samples=81) -> float:
    """Smallest eigenvalue of the nominal M(zeta_d(t)) over one period of (3.85), kg m^2."""
    ks = np.linspace(0, round(duration / dt), samples).astype(int)
    zetas = jax.vmap(lambda k: joint_task(k, jnp.asarray(dt)).pos)(jnp.asarray(ks))
    eig = jax.vmap(lambda z: jnp.linalg.eigvalsh(mass_matrix(nominal, z)))(zetas)
    return float(jnp.min(eig))


def gain_bounds(name: str, nominal, dt=DEFAULT_DT) -> dict:
    """``{field: (lo, hi)}`` (NumPy arrays shaped like the field); see the module docstring."""
    if name not in TUNED_FIELDS:
        raise ValueError(f"controller: must be one of {sorted(TUNED_FIELDS)}, got {name!r}")
    defaults = ALL_CONTROLLERS[name].default_params(None)
    values = flat_fields(defaults)
    bounds = {}
    for f in TUNED_FIELDS[name]:
        g = np.asarray(values[f], np.float64)
        factor = BOX_FACTORS.get((name, f), BOX_FACTOR)
        bounds[f] = (g / factor, g * factor)
    if name == "DL":
        mu_max = lambda_min_along_joint_task(nominal, dt) / dt  # dt mu / lambda_min <= 1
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


def gain_space(name: str, nominal, dt=DEFAULT_DT) -> GainSpace:
    bounds = gain_bounds(name, nominal, dt)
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


@dataclass(frozen=True)
class TuneConfig:
    """One tuning job for one controller (a key of ``TUNED_FIELDS``) on its task (``TASK_OF``).

    ``duration``, ``iterations`` and ``methods`` left at ``None`` take the controller's
    ``CONTROLLER_DEFAULTS``. ``iterations`` counts the iterations of each gradient method
    (one gradient each; L-BFGS adds its line search's forward evaluations).
    """

    controller: str = "NN"
    members: int = 8  # training ensemble
    held_out_members: int = 16
    duration: float | None = None  # s, horizon of every rollout
    dt: float = DEFAULT_DT
    iterations: int | None = None  # per gradient method
    methods: tuple | None = None  # gradient methods, a subset of GRADIENT_METHODS
    learning_rate: float = 0.1  # Adam's, in z (log-sigmoid) units
    lbfgs_first_step: float = 0.1  # L-BFGS: infinity norm of its first (steepest) step, z units
    polish_iterations: int = 6  # L-BFGS iterations of the strict-penalty polish (0: none)
    clip_norm: float = 1.0
    cvar: float = 0.0  # 0: mean ISE; in (0, 1): CVaR at that level
    effort_weight: float = 10.0
    effort_margin: float = 0.0  # penalise effort above (1 - margin) x the defaults'
    effort_smoothing: float = 0.01  # delta of the penalty's rounded corner (0: exact max)
    cmaes_budget: float | None = None  # rollout equivalents; None: Adam's (equal budget); 0: skip
    cmaes_sigma0: float = 0.5
    seed: int = 0  # CMA-ES seed (the ensemble's seed is the uncertainty spec's)
    decimation: int = 100

    def __post_init__(self):
        for key, value in CONTROLLER_DEFAULTS.get(self.controller, {}).items():
            if getattr(self, key) is None:
                object.__setattr__(self, key, value)
        if self.methods is not None:
            object.__setattr__(self, "methods", tuple(self.methods))

    @property
    def task(self):
        """The ``scenarios.Task`` the controller is tuned on."""
        return TASKS[TASK_OF[self.controller]]

    def validate(self):
        """Refuse a config that cannot run or cannot finish, naming the field: an unknown
        controller or method, a number that is not finite or outside ``FIELD_RANGES`` (the
        command line's ranges, checked by the same parser), a horizon shorter than 10 samples,
        or sizes whose rollouts cannot fit in memory (``check_fits_memory``)."""
        if self.controller not in TUNED_FIELDS:
            raise ValueError(f"controller: must be one of {sorted(TUNED_FIELDS)}, got "
                             f"{self.controller!r}")
        for name in FIELD_RANGES:
            value = getattr(self, name)
            if name == "cmaes_budget" and value is None:  # None: the gradient methods' budget
                continue
            kind = numbers.Integral if FIELD_RANGES[name][2].get("integer") else numbers.Real
            typed = isinstance(value, kind) and not isinstance(value, bool)
            try:  # the command line's parser; "?" (refused by it) for a value of another type
                field_number(name)(str(value) if typed else "?")
            except argparse.ArgumentTypeError as exc:  # its range text, with the value given
                allowed = str(exc).rsplit(", got ", 1)[0]
                raise ValueError(f"{name}: {allowed}, got {value!r}") from None
        if not (self.methods is not None and len(self.methods) >= 1
                and set(self.methods) <= set(GRADIENT_METHODS)
                and len(set(self.methods)) == len(self.methods)):
            raise ValueError(f"methods: must be one or more of {GRADIENT_METHODS}, each once, got "
                             f"{self.methods!r}")
        shortest = 10 * self.decimation * self.dt
        if self.duration < shortest:
            raise ValueError(f"duration: must be >= {shortest:g} s (10 samples of decimation "
                             f"{self.decimation}), got {self.duration!r}")
        check_fits_memory(self)
        return self

    @property
    def n_steps(self) -> int:
        n = int(round(self.duration / self.dt))
        return n - n % self.decimation

    def resume_fields(self) -> dict:
        """What determines the iterates, as JSON values: every field but ``iterations``,
        ``cmaes_budget``, ``methods`` and ``polish_iterations``, so a resumed run may also be
        extended or run another method (resume refuses any other change)."""
        d = asdict(self)
        del d["iterations"], d["cmaes_budget"], d["methods"], d["polish_iterations"]
        return json.loads(json.dumps(d))

    def fingerprint(self) -> str:
        """Hash of ``resume_fields``."""
        return hashlib.sha256(json.dumps(self.resume_fields(), sort_keys=True).encode()
                              ).hexdigest()[:16]


def state_path(out, controller: str, part: str) -> Path:
    """The state file of ``part`` (a gradient method, ``cmaes`` or ``polish``) in ``out``."""
    return Path(out) / f"{controller}_{part}_state.npz"


def state_header(config: TuneConfig) -> dict:
    """The arrays every state file starts with: format, fingerprint, the resume fields (JSON)."""
    return {"format": np.asarray(FORMAT), "fingerprint": np.asarray(config.fingerprint()),
            "config": np.asarray(json.dumps(config.resume_fields(), sort_keys=True))}


def load_state(path: Path, config: TuneConfig):
    """The saved arrays of ``path`` (``np.load``, lazy) if it is a state file of ``config``,
    else ValueError naming the file and each differing field (``field: saved -> new``)."""
    try:
        data = np.load(path, allow_pickle=False)
        saved_format = str(data["format"]) if "format" in data.files else None
        saved_fingerprint = str(data["fingerprint"]) if "fingerprint" in data.files else None
        saved = json.loads(str(data["config"])) if "config" in data.files else None
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        raise ValueError(f"resume: cannot read {path} ({exc}); delete it or use a new "
                         "--out") from None
    if saved_format != FORMAT:
        raise ValueError(f"resume: {path} is not a {FORMAT} state file (format "
                         f"{saved_format!r})")
    if saved_fingerprint == config.fingerprint():
        return data
    if saved is None:  # written before the configuration was saved with the state
        what = f"fingerprint {saved_fingerprint} -> {config.fingerprint()}"
    else:
        new = config.resume_fields()
        what = "; ".join(f"{k}: {saved.get(k)!r} -> {v!r}" for k, v in new.items()
                         if saved.get(k) != v)
    raise ValueError(f"resume: {path} belongs to another tuning configuration ({what}); use a "
                     "new --out or the same options")


def check_resume(configs: list, out) -> None:
    """Every state file in ``out`` that a resumed run of ``configs`` would read belongs to its
    configuration (``load_state``); checked before anything is sampled or compiled."""
    for config in configs:
        for part in (*config.methods, "cmaes", "polish"):
            path = state_path(out, config.controller, part)
            if path.exists():
                load_state(path, config)


class Problem(NamedTuple):
    """A tuning problem: everything ``objective`` needs besides z (pytree + static parts)."""

    space: GainSpace
    base: object  # the controller's default params (untuned fields)
    nominal: object
    plant: object  # batched UVMSParams
    state0: object  # batched State
    ref_loss: float  # training loss of the defaults (ISE part), the loss unit
    ref_effort: np.ndarray  # (9,) ensemble-mean RMS effort of the defaults
    config: TuneConfig
    contact: object = None  # the task's contact parameters (force task's plane), or None


def _member_costs(controller, task, params, problem_parts, n_steps, dt, decimation):
    """Per member: the task's weighted total ISE (extrapolated if frozen), RMS effort (9,),
    diverged."""
    nominal, plant, state0, contact = problem_parts
    res = jax.vmap(lambda p, s: task.run(controller, params, nominal, p, s, n_steps, dt,
                                         contact_params=contact, decimation=decimation,
                                         checkpoint=True))(plant, state0)
    n_valid = jnp.maximum(res.diverged_step, 1).astype(res.metrics.ise.dtype)
    ise = task.total_ise(res.metrics.ise) * (n_steps / n_valid)
    return ise, res.metrics.rms_effort, res.diverged


def ensemble_loss(ise, diverged, cvar, ref_loss):
    """Mean (or CVaR at ``cvar``) of the members' total ISE, in units of ``ref_loss``."""
    cost = ise / ref_loss + DIVERGED_PENALTY * diverged
    if cvar > 0:
        n = cost.shape[0]
        k = max(1, int(np.ceil((1 - cvar) * n)))
        cost = jnp.sort(cost)[n - k:]
    return jnp.mean(cost)


def effort_penalty(ratio, cfg: TuneConfig, margin=None):
    """``effort_weight * sum_c huber(max(0, r_c - (1 - margin)))`` (module docstring);
    ``margin`` defaults to ``cfg.effort_margin`` (an array: the polish's, see ``polish``)."""
    margin = cfg.effort_margin if margin is None else margin
    x = jax.nn.relu(ratio - (1 - margin))
    delta = cfg.effort_smoothing
    if delta > 0:
        x = jnp.where(x < delta, 0.5 * x * x / delta, x - 0.5 * delta)
    return cfg.effort_weight * jnp.sum(x)


def objective(problem: Problem, z, controller=None, margin=None):
    """(loss, aux) at z; aux = dict(ise_loss, effort_ratio (9,), diverged fraction).
    ``margin``: the effort penalty's (default ``config.effort_margin``)."""
    cfg = problem.config
    controller = controller or ALL_CONTROLLERS[TRAINING_CONTROLLER[cfg.controller]]
    params = params_from_z(problem.space, z, problem.base)
    dt = jnp.asarray(cfg.dt, z.dtype)
    ise, effort, diverged = _member_costs(controller, cfg.task, params,
                                          (problem.nominal, problem.plant, problem.state0,
                                           problem.contact),
                                          cfg.n_steps, dt, cfg.decimation)
    ise_loss = ensemble_loss(ise, diverged, cfg.cvar, problem.ref_loss)
    ratio = jnp.mean(effort, axis=0) / jnp.asarray(problem.ref_effort, z.dtype)
    penalty = effort_penalty(ratio, cfg, margin)
    aux = {"ise_loss": ise_loss, "effort_ratio": ratio,
           "diverged": jnp.mean(diverged.astype(z.dtype))}
    return ise_loss + penalty, aux


def make_problem(config: TuneConfig, ensemble, dtype=jnp.float64) -> Problem:
    """Problem on ``ensemble`` (``.plant``, ``.state0`` batched); defaults measured on it."""
    config.validate()
    name = config.controller
    nominal = nominal_model(scenario_plant("default", dtype), "default")
    space = gain_space(name, nominal, config.dt)
    base = ALL_CONTROLLERS[name].default_params(dtype)
    controller = ALL_CONTROLLERS[TRAINING_CONTROLLER[name]]
    contact = config.task.contact_params(dtype)
    ise, effort, diverged = jax.jit(functools.partial(
        _member_costs, controller, config.task, n_steps=config.n_steps,
        decimation=config.decimation))(
        base, (nominal, ensemble.plant, ensemble.state0, contact),
        dt=jnp.asarray(config.dt, dtype))
    if bool(jnp.any(diverged)):
        raise ValueError(f"ensemble: the default {name} gains diverge on "
                         f"{int(jnp.sum(diverged))} training member(s); narrow the spec")
    return Problem(space, base, nominal, ensemble.plant, ensemble.state0,
                   float(jnp.mean(ise)), np.asarray(jnp.mean(effort, axis=0)), config, contact)


def problem_dtype(problem: Problem):
    return jax.tree_util.tree_leaves(problem.base)[0].dtype


def compiled_functions(problem: Problem):
    """Jitted forward ``loss(z) -> (loss, aux)`` and ``value_and_grad`` over z.

    Both take ``margin=`` (default ``config.effort_margin``) as an argument of the compiled
    program, so the polish's stricter penalty reuses them without compiling again."""
    loss = lambda z, m: objective(problem, z, margin=m)  # noqa: E731
    fwd_m = jax.jit(loss)
    grad_m = jax.jit(jax.value_and_grad(loss, has_aux=True))
    m0 = problem.config.effort_margin

    def fwd(z, margin=m0):
        return fwd_m(z, jnp.asarray(margin, z.dtype))

    def grad(z, margin=m0):
        return grad_m(z, jnp.asarray(margin, z.dtype))
    return fwd, grad


def _compiled_in(fn, z) -> float:
    """Seconds of the first call (compile + one evaluation) minus a second call's."""
    start = time.perf_counter()
    jax.block_until_ready(fn(z))
    first = time.perf_counter() - start
    return first - _once(fn, z)


def _once(fn, z) -> float:
    start = time.perf_counter()
    jax.block_until_ready(fn(z))
    return time.perf_counter() - start


def measure_cost_ratio(fwd, grad, z, repeats=5) -> dict:
    """Median wall time of the compiled forward loss and value-and-gradient at z, and the ratio.

    The two are timed alternately (forward, gradient, forward, ...), so a change of the
    machine's load during the measurement falls on both."""
    compile_fwd = _compiled_in(fwd, z)
    compile_grad = _compiled_in(grad, z)
    times = np.array([(_once(fwd, z), _once(grad, z)) for _ in range(repeats)])
    t_fwd, t_grad = (float(v) for v in np.median(times, axis=0))
    return {"forward_s": t_fwd, "gradient_s": t_grad, "grad_cost_ratio": t_grad / t_fwd,
            "forward_compile_s": compile_fwd, "gradient_compile_s": compile_grad,
            "repeats": repeats}


def optimiser(config: TuneConfig):
    import optax

    return optax.apply_if_finite(
        optax.chain(optax.clip_by_global_norm(config.clip_norm),
                    optax.adam(config.learning_rate)), max_consecutive_errors=5)


def _save_npz(path: Path, arrays: dict):
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)


def _progress(label, i, total, start, loss, extra=""):
    elapsed = time.perf_counter() - start
    eta = elapsed / max(i, 1) * (total - i)
    print(f"[tune {label}] {i}/{total} loss {loss:.4g} {extra} {elapsed:.0f} s, "
          f"ETA {eta:.0f} s", file=sys.stderr, flush=True)


def run_adam(problem: Problem, grad, fwd, state_path: Path, resume=False, log=True) -> dict:
    """Adam on z from the defaults; state saved to ``state_path`` (NPZ) after every iteration.

    Returns the history: z (iterations+1, d) with z[k] the k-th iterate, loss/ise_loss/
    grad_norm/effort_ratio/diverged at z[0..iterations-1] (from the gradient evaluations) and
    the loss of the last iterate (one forward evaluation).
    """
    cfg = problem.config
    opt = optimiser(cfg)
    dtype = problem_dtype(problem)
    z = jnp.asarray(z_from_params(problem.space, problem.base), dtype)
    opt_state = opt.init(z)
    hist = {"z": [np.asarray(z)], "loss": [], "ise_loss": [], "grad_norm": [],
            "effort_ratio": [], "diverged": [], "finite": []}
    start_iter = 0
    if resume and state_path.exists():
        z, opt_state, hist, start_iter = _load_adam(state_path, cfg, opt_state, dtype)
    step = jax.jit(lambda g, s, z: _adam_step(opt, g, s, z))
    start = time.perf_counter()
    for k in range(start_iter, cfg.iterations):
        (loss, aux), g = grad(z)
        gnorm = float(jnp.linalg.norm(g))
        z, opt_state = step(g, opt_state, z)
        hist["z"].append(np.asarray(z))
        hist["loss"].append(float(loss))
        hist["ise_loss"].append(float(aux["ise_loss"]))
        hist["grad_norm"].append(gnorm)
        hist["effort_ratio"].append(np.asarray(aux["effort_ratio"]))
        hist["diverged"].append(float(aux["diverged"]))
        hist["finite"].append(bool(np.isfinite(gnorm) and np.isfinite(float(loss))))
        leaves = jax.tree_util.tree_leaves(opt_state)
        _save_npz(state_path, {
            **state_header(cfg), "iteration": np.asarray(k + 1),
            **{f"opt_{i}": np.asarray(x) for i, x in enumerate(leaves)},
            **{f"hist_{key}": np.asarray(v) for key, v in hist.items()},
        })
        if log:
            _progress(f"{cfg.controller} adam", k + 1, cfg.iterations, start, float(loss),
                      f"|grad| {gnorm:.3g}")
    final_loss, final_aux = fwd(z)
    out = {key: np.asarray(v) for key, v in hist.items()}
    out["final_loss"] = float(final_loss)
    out["final_ise_loss"] = float(final_aux["ise_loss"])
    return out


def _adam_step(opt, g, opt_state, z):
    import optax

    updates, opt_state = opt.update(g, opt_state, z)
    return optax.apply_updates(z, updates), opt_state


def _load_adam(path: Path, cfg: TuneConfig, template_state, dtype):
    data = load_state(path, cfg)
    leaves, treedef = jax.tree_util.tree_flatten(template_state)
    restored = [jnp.asarray(data[f"opt_{i}"], jnp.asarray(x).dtype) for i, x in enumerate(leaves)]
    opt_state = jax.tree_util.tree_unflatten(treedef, restored)
    hist = {key[5:]: list(data[key]) for key in data.files if key.startswith("hist_")}
    for key in ("loss", "ise_loss", "grad_norm", "diverged"):
        hist[key] = [float(x) for x in hist[key]]
    hist["finite"] = [bool(x) for x in hist["finite"]]
    z = jnp.asarray(hist["z"][-1], dtype)
    return z, opt_state, hist, int(data["iteration"])


def run_lbfgs(problem: Problem, grad, fwd, state_path: Path, resume=False, log=True, *,
              z0=None, margin=None, iterations=None, label="lbfgs") -> dict:
    """L-BFGS (``jaxuvms.lbfgs``) on z from the defaults (or ``z0``); state saved after every
    iteration. ``margin`` and ``iterations`` override the config's (``polish``).

    Each iteration spends one value-and-gradient and its line search's forward evaluations
    (``lbfgs.step``). Returns the history: z (n+1, d) with z[0] the start, and at each z[k]
    loss/ise_loss/grad_norm/effort_ratio/diverged (from its gradient evaluation) and the
    cumulative ``values`` (forward evaluations) and ``gradients`` spent once it was known;
    ``converged`` if a line search found no decrease (the run stops there).
    """
    from jaxuvms import lbfgs

    cfg = problem.config
    dtype = problem_dtype(problem)
    extra = () if margin is None else (margin,)  # fwd/grad's own default: the config's
    iterations = cfg.iterations if iterations is None else iterations
    opts = lbfgs.LbfgsOptions(first_step=cfg.lbfgs_first_step).validate()
    hist = {"z": [], "loss": [], "ise_loss": [], "grad_norm": [], "effort_ratio": [],
            "diverged": [], "values": [], "gradients": []}
    aux = {}

    def value(z):
        return float(fwd(jnp.asarray(z, dtype), *extra)[0])

    def value_and_grad(z):
        (loss, aux["last"]), g = grad(jnp.asarray(z, dtype), *extra)
        return float(loss), np.asarray(g, np.float64)

    def record(st):
        a = aux["last"]
        for key, v in (("z", st.z), ("loss", st.f), ("ise_loss", float(a["ise_loss"])),
                       ("grad_norm", float(np.linalg.norm(st.g))),
                       ("effort_ratio", np.asarray(a["effort_ratio"])),
                       ("diverged", float(a["diverged"])), ("values", st.values),
                       ("gradients", st.gradients)):
            hist[key].append(v)

    if resume and state_path.exists():
        data = load_state(state_path, cfg)
        st = lbfgs.LbfgsState(*(data[f"state_{f}"] for f in lbfgs.LbfgsState._fields))
        st = st._replace(f=float(st.f), values=int(st.values), gradients=int(st.gradients),
                         converged=bool(st.converged))
        hist = {key: list(data[f"hist_{key}"]) for key in hist}
    else:
        st = lbfgs.init(z_from_params(problem.space, problem.base) if z0 is None else z0,
                        value_and_grad)
        record(st)
    start, done = time.perf_counter(), len(hist["loss"]) - 1
    for k in range(done, iterations):
        if st.converged:
            break
        st = lbfgs.step(st, value, value_and_grad, opts)
        if st.gradients > hist["gradients"][-1]:  # a new iterate (else the search failed)
            record(st)
        _save_npz(state_path, {
            **state_header(cfg),
            **{f"state_{f}": np.asarray(v) for f, v in zip(st._fields, st)},
            **{f"hist_{key}": np.asarray(v) for key, v in hist.items()},
        })
        if log:
            _progress(f"{cfg.controller} {label}", k + 1, iterations, start, st.f,
                      f"|grad| {hist['grad_norm'][-1]:.3g}, {st.values} forward + "
                      f"{st.gradients} gradients")
    out = {key: np.asarray(v) for key, v in hist.items()}
    out.update(converged=bool(st.converged), spent_values=int(st.values),
               spent_gradients=int(st.gradients))
    return out


def polish(problem: Problem, grad, fwd, z, state_path: Path, resume=False, log=True):
    """The strict-penalty continuation of the chosen iterate ``z`` (module docstring): None if
    ``z`` already keeps every training effort ratio <= 1 - effort_margin (or there is no
    penalty or no polish iteration), else ``run_lbfgs`` from ``z`` for ``polish_iterations``
    on the penalty with margin ``effort_margin + effort_smoothing``, whose rounded corner lies
    wholly below the allowed effort. Its history, plus the margin used."""
    cfg = problem.config
    allowed = 1 - cfg.effort_margin + EFFORT_RTOL
    ratio = np.asarray(fwd(jnp.asarray(z, problem_dtype(problem)))[1]["effort_ratio"])
    if cfg.polish_iterations == 0 or cfg.effort_weight == 0 or ratio.max() <= allowed:
        return None
    strict = cfg.effort_margin + cfg.effort_smoothing
    if resume and state_path.exists():  # a polish of another start (the runs were extended)
        resume = np.array_equal(np.load(state_path)["hist_z"][0], np.asarray(z))
    hist = run_lbfgs(problem, grad, fwd, state_path, resume, log, z0=np.asarray(z),
                     margin=strict, iterations=cfg.polish_iterations, label="polish")
    hist.update(margin=strict, start_effort_ratio=ratio)
    return hist


def run_cmaes(problem: Problem, fwd, budget: float, state_path: Path, resume=False,
              log=True) -> dict:
    """CMA-ES on z from the defaults, at most ``budget`` forward evaluations (whole generations).

    History per generation: evaluations so far (rollout equivalents), best loss so far, the
    generation's best loss and the best z so far.
    """
    import cma

    cfg = problem.config
    dtype = problem_dtype(problem)
    z0 = z_from_params(problem.space, problem.base)
    es = cma.CMAEvolutionStrategy(z0, cfg.cmaes_sigma0,
                                  {"seed": cfg.seed + 1, "verbose": -9, "maxfevals": np.inf})
    hist = {"evaluations": [], "best_loss": [], "generation_best": [], "best_z": []}
    best = (np.inf, z0)
    if resume and state_path.exists():
        data = load_state(state_path, cfg)
        es, rng_state = pickle.loads(data["es"].tobytes())
        np.random.set_state(rng_state)  # cma samples from NumPy's global generator
        hist = {key: list(data[f"hist_{key}"]) for key in hist}
        if hist["best_loss"]:
            best = (float(hist["best_loss"][-1]), np.asarray(hist["best_z"][-1]))
    evaluations = int(hist["evaluations"][-1]) if hist["evaluations"] else 0
    start = time.perf_counter()
    while evaluations + es.popsize <= budget:
        xs = es.ask()
        losses = [float(fwd(jnp.asarray(x, dtype))[0]) for x in xs]
        losses = [v if np.isfinite(v) else 1e6 for v in losses]
        es.tell(xs, losses)
        evaluations += len(xs)
        i = int(np.argmin(losses))
        if losses[i] < best[0]:
            best = (losses[i], np.asarray(xs[i]))
        hist["evaluations"].append(evaluations)
        hist["best_loss"].append(best[0])
        hist["generation_best"].append(losses[i])
        hist["best_z"].append(best[1])
        _save_npz(state_path, {
            **state_header(cfg),
            "es": np.frombuffer(pickle.dumps((es, np.random.get_state())), np.uint8),
            **{f"hist_{key}": np.asarray(v) for key, v in hist.items()},
        })
        if log:
            _progress(f"{cfg.controller} cma-es", evaluations, int(budget), start,
                      best[0], f"(pop {es.popsize})")
    out = {key: np.asarray(v) for key, v in hist.items()}
    out["popsize"] = int(es.popsize)
    out["budget"] = float(budget)
    return out


def adam_equivalents(n_gradients, grad_cost_ratio):
    """Rollout equivalents spent once the loss of iterate k is known (k+1 gradients)."""
    return (np.arange(n_gradients) + 1) * grad_cost_ratio


def method_losses(method: str, hist: dict) -> np.ndarray:
    """The training loss of every iterate z[k] of a gradient method's history (Adam's last
    iterate from its final forward evaluation)."""
    if method == "adam":
        return np.append(hist["loss"], hist["final_loss"])
    return np.asarray(hist["loss"], np.float64)


def method_curve(method: str, hist: dict, grad_cost_ratio: float):
    """(equivalents, loss): every training loss a gradient method knew, with the rollout
    equivalents it had spent when it knew it. Adam knows the loss of z[k] (k < iterations)
    after k+1 gradients, that of its last iterate after one forward evaluation more; L-BFGS
    knows the loss of each iterate after its gradient (``values`` forward evaluations and
    ``gradients`` value-and-gradients so far)."""
    if method == "adam":
        n = len(hist["loss"])
        equivalents = np.append(adam_equivalents(n, grad_cost_ratio), n * grad_cost_ratio + 1)
    else:
        equivalents = np.asarray(hist["values"]) + np.asarray(hist["gradients"]) * grad_cost_ratio
    return equivalents, method_losses(method, hist)


def method_spent(method: str, hist: dict, grad_cost_ratio: float) -> float:
    """Rollout equivalents a gradient method spent in all (failed line searches included)."""
    if method == "adam":
        return len(hist["loss"]) * grad_cost_ratio + 1
    return hist["spent_values"] + hist["spent_gradients"] * grad_cost_ratio


def equivalents_to_reach(equivalents, losses, target: float):
    """First rollout-equivalent count at which a logged loss is <= ``target`` (None: never)."""
    for cost, loss in zip(equivalents, losses):
        if loss <= target:
            return float(cost)
    return None


def best_iterate(method: str, hist: dict) -> np.ndarray:
    """The iterate with the lowest logged training loss (Adam's last iterate included)."""
    return np.asarray(hist["z"][int(np.nanargmin(method_losses(method, hist)))])


@functools.lru_cache(maxsize=8)
def _evaluator(controller_name: str, task_name: str, n_steps: int, decimation: int):
    """One jitted held-out rollout per controller, task and horizon (compiled once, reused)."""
    task = TASKS[task_name]
    return jax.jit(lambda p, nominal, pl, s0, dt, contact: jax.vmap(lambda a, b: task.run(
        ALL_CONTROLLERS[controller_name], p, nominal, a, b, n_steps, dt, contact_params=contact,
        decimation=decimation))(pl, s0))


def evaluate(controller_name: str, params, nominal, ensemble, config: TuneConfig) -> dict:
    """Held-out metrics of ``params`` under the evaluation controller (DL with ``sign``) on
    the controller's task; ISE totals weighted by ``task.total_ise``."""
    dtype = jax.tree_util.tree_leaves(params)[0].dtype
    task = config.task
    res = _evaluator(controller_name, task.name, config.n_steps, config.decimation)(
        params, nominal, ensemble.plant, ensemble.state0, jnp.asarray(config.dt, dtype),
        task.contact_params(dtype))
    ise = np.asarray(res.metrics.ise)
    effort = np.asarray(res.metrics.rms_effort)
    total = task.total_ise(ise)
    return {
        "mean_ise": float(total.mean()),
        "p90_ise": float(np.quantile(total, 0.9)),
        "max_ise": float(total.max()),
        "mean_ise_per_coordinate": ise.mean(axis=0).tolist(),
        "mean_rms_effort_per_coordinate": effort.mean(axis=0).tolist(),
        "diverged": int(np.sum(np.asarray(res.diverged))),
        "members": int(total.size),
    }


def tune_controller(config: TuneConfig, train, held_out, out: Path, resume=False,
                    log=True) -> dict:
    """Adam and CMA-ES for ``config.controller`` on ``train``; before/after on ``held_out``."""
    out.mkdir(parents=True, exist_ok=True)
    name = config.controller
    start = time.perf_counter()
    problem = make_problem(config, train, problem_dtype_of(train))
    fwd, grad = compiled_functions(problem)
    dtype = problem_dtype(problem)
    z0 = jnp.asarray(z_from_params(problem.space, problem.base), dtype)
    cost = measure_cost_ratio(fwd, grad, z0)
    ratio = cost["grad_cost_ratio"]
    if log:
        print(f"[tune {name}] forward {cost['forward_s']:.3g} s, gradient {cost['gradient_s']:.3g}"
              f" s: one gradient = {ratio:.2f} rollout equivalents (compile {cost['forward_compile_s']:.0f}"
              f" + {cost['gradient_compile_s']:.0f} s)", file=sys.stderr, flush=True)
    runners = {"adam": run_adam, "lbfgs": run_lbfgs}
    hists = {m: runners[m](problem, grad, fwd, state_path(out, name, m), resume, log)
             for m in config.methods}
    spent = {m: float(method_spent(m, h, ratio)) for m, h in hists.items()}
    budget = max(spent.values()) if config.cmaes_budget is None else config.cmaes_budget
    cmaes = (run_cmaes(problem, fwd, budget, state_path(out, name, "cmaes"), resume, log)
             if budget > 0 else None)
    best_z = {m: best_iterate(m, h) for m, h in hists.items()}
    finals = {m: float(np.nanmin(method_losses(m, h))) for m, h in hists.items()}
    tuned_method = min(finals, key=finals.get)  # lowest training loss (held-out not looked at)
    evals = {"default": evaluate(name, problem.base, problem.nominal, held_out, config)}
    for m in hists:
        evals[m] = evaluate(name, params_from_z(problem.space, jnp.asarray(best_z[m], dtype),
                                                problem.base), problem.nominal, held_out, config)
    comparison = {"cmaes": None, "methods": {
        m: {"final_loss": finals[m], "equivalents": spent[m]} for m in hists}}
    if cmaes is not None and len(cmaes["best_loss"]):
        cma_params = params_from_z(problem.space, jnp.asarray(cmaes["best_z"][-1], dtype),
                                   problem.base)
        evals["cmaes"] = evaluate(name, cma_params, problem.nominal, held_out, config)
        target = float(cmaes["best_loss"][-1])
        cma_total = float(cmaes["evaluations"][-1])
        default_loss = float(fwd(z0)[0])  # 1 unless effort_margin > 0 (then + the penalty)
        comparison["cmaes"] = {"final_loss": target, "equivalents": cma_total,
                               "default_loss": default_loss,
                               "improved_on_defaults": target < default_loss}
        for m, h in hists.items():
            reach = equivalents_to_reach(*method_curve(m, h, ratio), target)
            comparison["methods"][m].update({
                "equivalents_to_reach_cmaes_final": reach,
                "fraction_of_cmaes_equivalents": None if reach is None else reach / cma_total,
                "meets_quarter_budget": reach is not None and reach <= 0.25 * cma_total})
    factors = {m: evals["default"]["mean_ise"] / evals[m]["mean_ise"] for m in hists}
    polished = polish(problem, grad, fwd, best_z[tuned_method], state_path(out, name, "polish"),
                      resume, log)
    z_tuned, tuned_key = best_z[tuned_method], tuned_method
    if polished is not None:  # every accepted step lowered the strict loss: the last is best
        polished.update(start_method=tuned_method,
                        equivalents=method_spent("lbfgs", polished, ratio))
        z_tuned, tuned_key = polished["z"][-1], "polished"
        evals["polished"] = evaluate(name, params_from_z(problem.space, jnp.asarray(
            z_tuned, dtype), problem.base), problem.nominal, held_out, config)
    tuned = params_from_z(problem.space, jnp.asarray(z_tuned, dtype), problem.base)
    effort_ratio = (np.asarray(evals[tuned_key]["mean_rms_effort_per_coordinate"])
                    / np.asarray(evals["default"]["mean_rms_effort_per_coordinate"]))
    result = {
        "controller": name, "training_controller": TRAINING_CONTROLLER[name],
        "task": config.task.name, "task_title": config.task.title,
        "coordinates": config.task.coordinates, "units": config.task.units,
        "weights": config.task.total_weights(),
        "config": asdict(config), "bounds": {"lo": problem.space.lo, "hi": problem.space.hi,
                                             "fields": problem.space.fields},
        "training_reference": {"mean_ise": problem.ref_loss, "rms_effort": problem.ref_effort},
        "train_indices": np.asarray(train.indices), "held_out_indices": np.asarray(held_out.indices),
        "cost": cost, "methods": list(hists), **hists, "cmaes": cmaes, "held_out": evals,
        "comparison": comparison, "tuned_method": tuned_method, "polish": polished,
        "held_out_ise_reduction": evals["default"]["mean_ise"] / evals[tuned_key]["mean_ise"],
        "held_out_ise_reduction_per_method": factors,
        "held_out_effort_ratio_per_coordinate": effort_ratio,
        "held_out_effort_not_raised": bool(np.all(effort_ratio <= 1.0 + EFFORT_RTOL)),
        "tuned_params": tuned, "wall_s": time.perf_counter() - start,
    }
    return result


def problem_dtype_of(ensemble):
    return ensemble.state0.zeta.dtype


def tuning_ensembles(members: int, held_out_members: int, dtype=jnp.float64, task="joint"):
    """Training members ``arange(members)`` and held-out ``HELD_OUT_OFFSET + arange(n)`` of the
    default uncertainty spec (disjoint indices), starting from ``task``'s ``initial_zeta``
    (plus the spec's initial offsets)."""
    from jaxuvms.uncertainty import default_spec, sample_ensemble

    spec = default_spec()
    zeta0 = np.asarray(TASKS[task].initial_zeta(jnp.float64), np.float64)
    train = sample_ensemble(spec, np.arange(members), dtype=dtype, zeta0=zeta0)
    held_out = sample_ensemble(spec, HELD_OUT_OFFSET + np.arange(held_out_members), dtype=dtype,
                               zeta0=zeta0)
    return spec, train, held_out


def run_tune(configs: list, out: Path, resume=False, log=True) -> dict:
    """Tune every config's controller; write gains.json, curves, report and tune.json. With
    ``resume``, the state files in ``out`` are checked against ``configs`` first
    (``check_resume``)."""
    from jaxuvms.gains import save_gains
    from jaxuvms.tune_report import write_tune_report

    out = Path(out)
    if resume:
        check_resume(configs, out)
    results = []
    for config in configs:
        _, train, held_out = tuning_ensembles(config.members, config.held_out_members,
                                              task=config.task.name)
        results.append(tune_controller(config, train, held_out, out, resume, log))
    meta = {"source": "jaxuvms tune", "mismatch": "default (nominal_model of the default plant)",
            "controllers": {r["controller"]: {
                "task": r["task"], "task_title": r["task_title"],
                "held_out_ise_reduction": r["held_out_ise_reduction"],
                "tuned_method": r["tuned_method"], "polished": r["polish"] is not None,
                "training_controller": r["training_controller"],
                "members": r["config"]["members"], "duration_s": r["config"]["duration"],
                "iterations": r["config"]["iterations"]} for r in results}}
    gains_path = save_gains(out / "gains.json", {r["controller"]: r["tuned_params"]
                                                for r in results}, meta)
    written = [gains_path] + write_tune_report(results, out)
    return {"results": results, "written": written}


def cmd_tune(args) -> int:
    """``jaxuvms tune``: the options, the output folder and, with ``--resume``, the saved
    states are checked before anything is sampled or compiled; a bad one is a ``UsageError``."""
    jax.config.update("jax_enable_x64", True)
    controllers = args.controller or list(DEFAULT_CONTROLLERS)
    try:
        configs = [TuneConfig(controller=c, members=args.members,
                              held_out_members=args.held_out_members, duration=args.duration,
                              iterations=args.iterations, cmaes_budget=args.cmaes_budget,
                              methods=args.method, learning_rate=args.learning_rate,
                              lbfgs_first_step=args.lbfgs_first_step, cvar=args.cvar,
                              effort_margin=args.effort_margin,
                              polish_iterations=args.polish_iterations,
                              seed=args.seed).validate()
                   for c in controllers]
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    out = writable_folder(args.out)
    try:
        done = run_tune(configs, out, resume=args.resume)
    except ValueError as exc:  # e.g. a state file of another configuration
        raise UsageError(str(exc)) from None
    for r in done["results"]:
        cma = r["comparison"]["cmaes"]
        ev, per = r["held_out"], r["held_out_ise_reduction_per_method"]
        line = (f"{r['controller']} ({r['task']} task): held-out mean ISE "
                f"{ev['default']['mean_ise']:.3e} -> " + ", ".join(
                    f"{m} {ev[m]['mean_ise']:.3e} (x{per[m]:.2f})" for m in r["methods"])
                + (f", CMA-ES {ev['cmaes']['mean_ise']:.3e}" if "cmaes" in ev else "")
                + f"; tuned gains from {r['tuned_method']}"
                + ("" if r["polish"] is None else f", polished {ev['polished']['mean_ise']:.3e}"
                   f" (x{r['held_out_ise_reduction']:.2f})")
                + f", RMS effort not raised: {r['held_out_effort_not_raised']}")
        if cma is not None:
            line += (f"; CMA-ES final loss {cma['final_loss']:.3g} after "
                     f"{cma['equivalents']:.0f} equivalents")
            for m in r["methods"]:
                reach = r["comparison"]["methods"][m]["equivalents_to_reach_cmaes_final"]
                frac = r["comparison"]["methods"][m]["fraction_of_cmaes_equivalents"]
                line += f", {m} " + ("never reached it" if reach is None else
                                     f"reached it after {reach:.0f} ({frac:.2f})")
        print(line)
    for path in done["written"]:
        print(f"  wrote {path}")
    return 0


def add_tune_parser(subparsers) -> None:
    """Register ``tune`` on an ``argparse`` subparsers object; every number is checked by its
    field's ``FIELD_RANGES`` (``field_number``)."""
    d = TuneConfig()
    per = "; ".join(f"{c} {v['iterations']}" for c, v in CONTROLLER_DEFAULTS.items())
    horizons = "; ".join(f"{c} {v['duration']:g} s" for c, v in CONTROLLER_DEFAULTS.items())
    p = subparsers.add_parser(
        "tune", help="gradient (Adam, L-BFGS) gain tuning of NN/DL/TS/FC on an ensemble, CMA-ES "
                     "baseline", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller", action="append", choices=sorted(TUNED_FIELDS),
                   help="controller to tune (repeatable), on its task: "
                        + ", ".join(f"{c} {t}" for c, t in TASK_OF.items())
                        + f"; default {' and '.join(DEFAULT_CONTROLLERS)}. On an idle 2-core "
                          "machine a default run takes about: " + DEFAULT_RUN_TIMES)
    p.add_argument("--iterations", type=field_number("iterations"), default=None,
                   help=f"iterations of each gradient method (default per controller: {per})")
    p.add_argument("--method", action="append", choices=GRADIENT_METHODS,
                   help="gradient method (repeatable): adam (optax, fixed step) or lbfgs "
                        "(L-BFGS, steps from a forward-only line search); default per "
                        "controller: " + "; ".join(f"{c} {'+'.join(v['methods'])}"
                                                   for c, v in CONTROLLER_DEFAULTS.items()))
    p.add_argument("--members", type=field_number("members"), default=d.members,
                   help=f"training ensemble size (default {d.members})")
    p.add_argument("--held-out-members",
                   type=field_number("held_out_members"), default=d.held_out_members,
                   help=f"held-out ensemble size (default {d.held_out_members})")
    p.add_argument("--duration", type=field_number("duration"), default=None,
                   help=f"rollout horizon in s (default per controller: {horizons})")
    p.add_argument("--learning-rate", type=field_number("learning_rate"), default=d.learning_rate,
                   help=f"Adam step in z units (default {d.learning_rate:g})")
    p.add_argument("--polish-iterations",
                   type=field_number("polish_iterations"), default=d.polish_iterations,
                   help="L-BFGS iterations on the strict effort penalty from the chosen iterate "
                        "when it uses more effort than allowed on the training ensemble "
                        f"(default {d.polish_iterations}; 0: none)")
    p.add_argument("--lbfgs-first-step",
                   type=field_number("lbfgs_first_step"), default=d.lbfgs_first_step,
                   help="L-BFGS: largest entry of its first step in z units (default "
                        f"{d.lbfgs_first_step:g})")
    p.add_argument("--cvar", type=field_number("cvar"), default=d.cvar,
                   help="0: mean ISE (default); in (0, 1): CVaR of the members' ISE at that level")
    p.add_argument("--effort-margin", type=field_number("effort_margin"), default=d.effort_margin,
                   help="penalise RMS effort above (1 - margin) x the defaults' (default "
                        f"{d.effort_margin:g}; e.g. {d.effort_smoothing:g}, the penalty's "
                        "rounding, puts the whole rounded corner below the defaults' effort)")
    p.add_argument("--cmaes-budget", type=field_number("cmaes_budget"), default=None,
                   help="CMA-ES budget in forward-rollout equivalents (default: "
                        "the largest spent by a gradient method; 0 skips it)")
    p.add_argument("--seed", type=field_number("seed"), default=d.seed, help="CMA-ES seed")
    p.add_argument("--out", default="runs/tune", help="folder for gains.json, curves, report")
    p.add_argument("--resume", action="store_true",
                   help="continue from the state files in --out (same options required)")
    p.set_defaults(func=cmd_tune)
