"""One tuning job's configuration (``TuneConfig``): its defaults per controller, the ranges of its
numbers (shared with the command line's options), the model it runs on and the memory check
made before any work."""

from __future__ import annotations

import argparse
import hashlib
import json
import numbers
import re
from dataclasses import asdict, dataclass

from jaxuvms import argtypes
from jaxuvms.argtypes import number
from jaxuvms.dynamics import DEFAULT_DT
from jaxuvms.studies.constants import DURATION_MAX
from jaxuvms.studies.models import model_digest
from jaxuvms.studies.scenarios import TASKS
from jaxuvms.studies.tuning.space import TASK_OF, TUNED_FIELDS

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
# controllers tuned on any model (``TuneConfig.model``): the joint-space laws with params_for, on
# the joint task carried over (``studies.sweep.model_task``: hold_and_sway(model))
MODEL_CONTROLLERS = ("NN", "DL")
SHA256_PATTERN = re.compile(r"[0-9a-f]{64}")
EFFORT_RTOL = 1e-9  # "not raised": tuned/default RMS effort <= 1 + this (rounding of equal gains)
# (low, high, options of argtypes.number) of every numeric TuneConfig field, finite bounds all:
# TuneConfig.validate and the command line's options (--members for members, ...) both check them
FIELD_RANGES = {
    "members": (1, 100_000, {"integer": True}),
    "held_out_members": (1, 100_000, {"integer": True}),
    "duration": (0, DURATION_MAX, {"low_open": True, "unit": "s"}),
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


def memory_estimate(config, held_members=None) -> dict:
    """Estimated bytes of the largest buffers of a run of ``config`` on this process, before
    anything compiles.

    ``gradient``: the checkpointed value-and-gradient keeps per training member one step's
    residuals and one carry per sample block plus, inside the block being differentiated, one
    per step (README, ``closed_loop``): ``held_members (GRADIENT_MEMBER_BYTES + (n_steps /
    decimation + decimation) GRADIENT_SLOT_BYTES)``. ``held_members``: the training members
    this process holds, default all ``config.members``; on a cluster its share
    (``len(studies.cluster.process_rows(sharding, members))``), since the member axis is
    sharded and each device keeps the rollouts of its own rows only. ``samples``: a held-out
    evaluation keeps every member's sampled trajectory, ``held_out_members (n_steps /
    decimation) SAMPLE_BYTES`` (every process runs the whole held-out ensemble)."""
    held = config.members if held_members is None else held_members
    blocks = config.n_steps // config.decimation
    slots = blocks + config.decimation
    return {"gradient": float(held) * (GRADIENT_MEMBER_BYTES + slots * GRADIENT_SLOT_BYTES),
            "samples": float(config.held_out_members) * blocks * SAMPLE_BYTES}


def check_fits_memory(config, held_members=None) -> None:
    """Refuse sizes whose estimated buffers on this process (``memory_estimate``, of its
    ``held_members`` training members, default all) exceed what a run may take
    (``argtypes.memory_limit``), naming the fields that set them and the limit."""
    limit = argtypes.memory_limit()
    need = memory_estimate(config, held_members)
    gib = 2.0 ** 30
    share = ("" if held_members is None or held_members == config.members else
             f" ({held_members} on this process)")
    for field, key, buffer in (("members", "gradient", "the gradient needs"),
                               ("held_out_members", "samples", "the held-out trajectories need")):
        if need[key] > limit:
            raise ValueError(
                f"{field} x duration: {buffer} ~{need[key] / gib:.3g} GiB, more than the "
                f"{limit / gib:.3g} GiB allowed ({argtypes.MEMORY_FRACTION:.0%} of this "
                f"machine's memory) for {getattr(config, field)} members"
                f"{share if field == 'members' else ''} x {config.duration:g} s "
                f"at decimation {config.decimation}; use fewer --{field.replace('_', '-')}"
                f"{', more processes' if share and field == 'members' else ''} or a shorter "
                "--duration")


@dataclass(frozen=True)
class TuneConfig:
    """One tuning job for one controller (a key of ``TUNED_FIELDS``) on its task (``TASK_OF``).

    ``duration``, ``iterations`` and ``methods`` left at ``None`` take the controller's
    ``CONTROLLER_DEFAULTS``. ``iterations`` counts the iterations of each gradient method
    (one gradient each; L-BFGS adds its line search's forward evaluations). ``model`` and
    ``model_sha256``: the name and ``studies.models.model_digest`` of the ``Model`` tuned on
    (``MODEL_CONTROLLERS`` only), None for the seed's ``UVMSParams``; ``run_tune`` checks them
    against the model it is given, and a resume compares them with the state files'.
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
    model: str | None = None  # name of the Model tuned on (None: the seed)
    model_sha256: str | None = None  # its studies.models.model_digest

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

    def validate(self, held_members=None):
        """Refuse a config that cannot run or cannot finish, naming the field: an unknown
        controller or method, a number that is not finite or outside ``FIELD_RANGES`` (the
        command line's ranges, checked by the same parser), a horizon shorter than 10 samples,
        or sizes whose rollouts cannot fit in this process's memory (``check_fits_memory``;
        ``held_members``: the training members it holds, on a cluster its share; default
        all)."""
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
        if (self.model is None) != (self.model_sha256 is None):
            raise ValueError(f"model_sha256: give model and model_sha256 together (or neither, "
                             f"the seed), got model {self.model!r}, model_sha256 "
                             f"{self.model_sha256!r}")
        if self.model is not None:
            if not isinstance(self.model, str) or not self.model:
                raise ValueError(f"model: must be a model's name, got {self.model!r}")
            if not (isinstance(self.model_sha256, str)
                    and SHA256_PATTERN.fullmatch(self.model_sha256)):
                raise ValueError(f"model_sha256: must be 64 lower-case hex digits, got "
                                 f"{self.model_sha256!r}")
            if self.controller not in MODEL_CONTROLLERS:
                raise ValueError(f"controller: on a model (model {self.model!r}) must be one of "
                                 f"{MODEL_CONTROLLERS} (the joint task, hold_and_sway), got "
                                 f"{self.controller!r}")
        check_fits_memory(self, held_members)
        return self

    def check_model(self, model) -> None:
        """Refuse ``model`` (a ``Model``, or None for the seed) unless it is the one this
        configuration names (``model``, ``model_sha256``), naming the field that differs."""
        name = None if model is None else model.structure.name
        digest = None if model is None else model_digest(model)
        for field, value in (("model", name), ("model_sha256", digest)):
            if getattr(self, field) != value:
                raise ValueError(f"{field}: the configuration has {getattr(self, field)!r}, the "
                                 f"model given has {value!r}")

    @property
    def n_steps(self) -> int:
        n = int(round(self.duration / self.dt))
        return n - n % self.decimation

    def resume_fields(self) -> dict:
        """What determines the iterates, as JSON values: every field but ``iterations``,
        ``cmaes_budget``, ``methods`` and ``polish_iterations``, so a resumed run may also be
        extended or run another method (resume refuses any other change). On the seed
        (``model`` None) the model fields are left out, so the seed's fingerprints are those
        of the configurations before models could be tuned."""
        d = asdict(self)
        del d["iterations"], d["cmaes_budget"], d["methods"], d["polish_iterations"]
        if self.model is None:
            del d["model"], d["model_sha256"]
        return json.loads(json.dumps(d))

    def fingerprint(self) -> str:
        """Hash of ``resume_fields``."""
        return hashlib.sha256(json.dumps(self.resume_fields(), sort_keys=True).encode()
                              ).hexdigest()[:16]
