"""Monte Carlo robustness sweeps: a task under a sampled plant, per controller (issue 5).

A sweep runs one task of ``jaxuvms.scenarios.TASKS`` (``SweepConfig.task``): the joint task of
Sec. 3.4.2 ((3.85), vehicle holding the zero pose; BS, NN, DL), the end-effector triangle of
Sec. 4.2.4 (TS, TS_PRINTED, TS_JT) or the force task on the compliant plane of Sec. 4.3.3 (FC).
Every member ``i`` is one closed loop of that task (``Task.run``, i.e. ``control.closed_loop``
with the task's reference, output, contact and error) on the plant ``sample_ensemble`` draws for
index ``i`` from an ``UncertaintySpec``, started from the task's ``initial_zeta`` plus the sampled
initial-state offsets. The controller keeps one fixed nominal model, ``nominal_model(
scenario_plant(nominal), nominal)`` with ``SweepConfig.nominal`` ``"default"`` (the joint task's
mismatch, SPEC section 7) or ``"matched"`` (Tables 3.1-3.2 without current, the model Chapter 4
assumes): it does not know the sampled truth. Only the in-loop metrics are kept (ISE, IAE,
max |e|, per entry of the task's error; RMS effort per input; divergence flag and step) and
the end of the run (``zeta_change``: final minus initial ``zeta``; ``final_xi``: the final
velocities; from which the report reads how far a floating vehicle drifted in the task-space
tasks, where nothing holds its position), so memory per member is constant in the horizon.

Engine. Members run in chunks of ``chunk``; each chunk is one jitted ``vmap`` of the closed
loop, its member axis sharded over all local devices (``jax.sharding.Mesh`` with one axis,
``NamedSharding(mesh, P("members"))``; gains and nominal model replicated). The last chunk is
padded (copies of its last member, dropped afterwards), so every chunk has one shape and one
compile. Draws are made on the host from the member index (``uncertainty.sample_unit``), so
results do not depend on the chunk size or device count (tested to 1e-9 in float64). After the
first chunk (which compiles), ``workers`` chunks run at once on host threads: on a CPU, where
one XLA call leaves the cores partly idle between its small kernels (and runs on one core
when its loop is one kernel, the commands' default: ``cli.xla_cpu``), that is the way to fill
them (results identical, tested).

Any model (``run_sweep(..., model=...)``, ``jaxuvms sweep --model NAME|FILE``): the task
``config.task`` carried over to the model (``studies.models.model_task``, default start zeros:
the joint task as ``references.hold_and_sway(model)``, errors named after the model's
coordinates; the triangle and the force task placed relative to the model's tool point, scaled
by its arm's reach, with the seed task's controllers), from rest at the task's start plus the
sampled offsets, with ``Controller.params_for(model)`` gains or a gains file written for this
model (``gains.load_gains(path, dtype, model)`` refuses another model's, naming both), plants of
``with_plant_current(model)`` (the 0.2 m/s current) drawn by ``uncertainty.
sample_model_ensemble`` from a spec (default ``default_model_spec(model)``), nominal model
``nominal_model(with_plant_current(model, nominal), nominal)``. A model the task-space
controllers cannot drive (no arm) is refused before any work, naming it. The manifest records
``model`` (its name and ``model_digest``) and ``task`` (``ModelTask.describe``: start, scale,
waypoints, plane, desired force), so a folder of another model or task (or of the seed, whose
manifest has neither) is refused on resume naming the entry. The seed (``model=None``) runs as
before.

Chunk files (``jaxuvms.studies.run_store.RunFolder``). With an output folder, each finished
chunk is written to ``chunks/<controller>/chunk_<c>.npz`` (atomically: temporary file, then
rename) with the SHA-256 of its arrays inside it (``sha256``), beside ``manifest.json`` (task
and its scenario text, nominal model, spec, seed, members, horizon, dt, dtype, chunk,
controllers, SHA-256 of each controller's gains). The checksum lives in the chunk's own file,
not in the manifest, so workers on threads or on several processes sharing the folder never
rewrite one file in turn (no lost update, no lock), and a chunk and its checksum appear together
with one rename. Everything that can fail before a chunk runs is checked first (the config, the
gains, the folder, and every draw of the spec: ``uncertainty.check_draws``), and the manifest is
written just before the first chunk is saved: a run that fails earlier leaves the folder as it
was.
``resume=True`` loads the chunks already there and runs the rest, so an interrupted sweep ends
with the same numbers (bit for bit) as an uninterrupted one. A chunk file that cannot be read
(truncated, empty), holds other members, or whose checksum does not match its contents is named
in a ``ChunkWarning`` and recomputed; one without a checksum (written before they existed, its
bytes verified by the zip's CRC-32) is used and rewritten with one. A folder whose manifest
differs (another task included) is refused with a ``ValueError`` naming the differing entries,
and a folder that holds a sweep is continued only with ``resume`` (or by the processes of one
split sweep, ``process_count > 1``, which share it as they start). A folder that holds
no chunk holds no results: it takes any sweep, with or without ``resume``, whose manifest
replaces the old one when its first chunk is saved.

Several hosts (``jax.distributed``). Members are independent, so no collective is needed
until the report: start the same command on every process with a shared output folder. From
the command line, ``jaxuvms sweep --coordinator HOST:PORT --num-processes N --process-id I``
(or ``--cluster auto`` under Slurm or Open MPI) joins the cluster first
(``jaxuvms.studies.cluster``; recipe and tested cases in ``docs/cluster.md``); from Python, call
``jax.distributed.initialize()`` before anything else::

    import jax; jax.distributed.initialize()
    from jaxuvms.studies.sweep import SweepConfig, run_sweep
    run_sweep(SweepConfig(members=65536), spec, out="/shared/sweep")

Process ``p`` of ``P`` (``jax.process_index()``/``jax.process_count()``) runs the chunks ``c``
with ``c % P == p`` on its own local devices (its slice of the member indices) and writes their
files; a barrier (``jaxuvms.cluster.barrier``, at most ``barrier_timeout`` seconds) then lets
process 0 read every chunk and return the full result, identical array for array to the
one-process sweep (tested with 2 and 3 local processes); the others return their part,
``complete=False``. A process that dies leaves the chunks saved so far (each file whole or
absent); JAX ends the others after its heartbeat timeout, and ``resume=True`` on any number of
processes completes the sweep to the same result (tested). Without ``jax.distributed`` the same
split is available explicitly: ``process_index``/``process_count`` arguments (job arrays),
then one ``resume=True`` run merges the folder.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxuvms.argtypes import check_number
from jaxuvms.control import (
    ALL_CONTROLLERS,
    MISMATCHES,
    nominal_model,
    scenario_plant,
    with_plant_current,
)
from jaxuvms.control.interface import flat_fields
from jaxuvms.control.rollout import DEFAULT_MAX_ABS
from jaxuvms.dynamics import DEFAULT_DT, Model
from jaxuvms.studies.cluster import DEFAULT_BARRIER_TIMEOUT, MAX_TIMEOUT, barrier
from jaxuvms.studies.constants import COORDINATES
from jaxuvms.studies.models import ModelTask, coordinates, model_digest, model_task
from jaxuvms.studies.progress import compiling, phase
from jaxuvms.studies.run_store import RunFolder
from jaxuvms.studies.scenarios import TASKS, get_task
from jaxuvms.studies.uncertainty import (
    MAX_INDEX,
    UncertaintySpec,
    check_draws,
    check_model_draws,
    default_model_spec,
    default_spec,
    sample_ensemble,
    sample_model_ensemble,
)

FORMAT = "jaxuvms-sweep/2"  # /2: chunks hold zeta_change and final_xi
MEMBER_FIELDS = ("ise", "iae", "max_abs_error", "rms_effort", "diverged", "diverged_step",
                 "zeta_change", "final_xi")
METHODS = ("rk4", "euler")
MAX_CHUNK = 1 << 20  # members per compiled batch
MAX_WORKERS = 64  # host threads running chunks at once
MAX_STEPS = 10_000_000  # steps of one member (duration / dt): 10 000 s at 1 kHz


@dataclass(frozen=True)
class SweepConfig:
    """What one sweep runs; ``validate`` names the bad field and its allowed range and returns
    the config with ``controllers`` and ``duration`` filled in from the task."""

    controllers: tuple | None = None  # None: the task's default_controllers
    members: int = 64
    first_index: int = 0  # members are indices first_index .. first_index + members - 1
    duration: float | None = None  # s; None: the task's (joint 10 s, triangle 30 s, force 20 s)
    dt: float = DEFAULT_DT  # s; <= the task's max_dt (joint 1 ms: BS and DL, SPEC section 5)
    chunk: int = 64  # members per compiled batch (rounded up to a multiple of the devices)
    dtype: str = "float64"
    method: str = "rk4"
    max_abs: float = DEFAULT_MAX_ABS  # divergence bound on |zeta|, |xi| entries
    task: str = "joint"  # a key of jaxuvms.scenarios.TASKS
    nominal: str = "default"  # the controllers' nominal model: nominal_model(scenario_plant(n), n)

    @property
    def scenario(self):
        """The ``jaxuvms.scenarios.Task`` this sweep runs."""
        return get_task(self.task)

    @property
    def n_steps(self) -> int:
        duration = self.scenario.duration if self.duration is None else self.duration
        return max(1, int(round(duration / self.dt)))

    @property
    def n_chunks(self) -> int:
        return -(-self.members // self.chunk)

    def validate(self) -> "SweepConfig":
        def require(name, ok, allowed):
            if not ok:
                raise ValueError(f"{name}: must be {allowed}, got {getattr(self, name)!r}")

        def is_int(v):
            return isinstance(v, (int, np.integer)) and not isinstance(v, bool)

        require("task", isinstance(self.task, str) and self.task in TASKS,
                f"one of {tuple(TASKS)}")
        task = self.scenario
        require("controllers", self.controllers is None or isinstance(self.controllers,
                                                                      (tuple, list)),
                f"None (the task's defaults) or a list of names from {task.controllers}")
        controllers = task.default_controllers if self.controllers is None else \
            task.check_controllers(self.controllers)
        duration = task.duration if self.duration is None else self.duration
        require("nominal", self.nominal in MISMATCHES, f"one of {MISMATCHES}")
        require("members", is_int(self.members) and 1 <= self.members <= MAX_INDEX,
                "an integer in [1, 2^30]")
        require("first_index", is_int(self.first_index) and 0 <= self.first_index
                and self.first_index + (self.members if is_int(self.members) else 0)
                <= MAX_INDEX, "an integer >= 0 with first_index + members <= 2^30")
        require("duration", isinstance(duration, (int, float)) and math.isfinite(duration)
                and duration > 0, "> 0 s and finite")
        require("dt", isinstance(self.dt, (int, float)) and 0 < self.dt <= task.max_dt,
                f"in (0, {task.max_dt:g}] s (the {task.name} task's max_dt)")
        if duration / self.dt > MAX_STEPS + 0.5:
            raise ValueError(f"duration: must be at most {MAX_STEPS} steps of dt = {self.dt:g} "
                             f"s, i.e. <= {MAX_STEPS * self.dt:g} s, got {duration:g} s")
        require("chunk", is_int(self.chunk) and 1 <= self.chunk <= MAX_CHUNK,
                "an integer in [1, 2^20]")
        require("dtype", self.dtype in ("float32", "float64"), "'float32' or 'float64'")
        require("method", self.method in METHODS, f"one of {METHODS}")
        require("max_abs", isinstance(self.max_abs, (int, float)) and self.max_abs > 0,
                "> 0")
        return dataclasses.replace(self, controllers=controllers, duration=duration)


def gains_digest(params) -> str:
    """SHA-256 of a controller's parameters (every field as float64, in field order)."""
    h = hashlib.sha256()
    for name, value in flat_fields(params).items():
        value = np.ascontiguousarray(np.asarray(value, np.float64))
        h.update(name.encode())
        h.update(str(value.shape).encode())
        h.update(value.tobytes())
    return h.hexdigest()


CHUNK_FIELDS = ("indices", "unit") + MEMBER_FIELDS  # the arrays of a chunk file


def _controller_params(config: SweepConfig, gains: dict | None, model: Model | None = None
                       ) -> dict:
    """Each swept controller's parameters in the config's dtype: ``gains[name]`` where given,
    else ``default_params`` (the seed) or ``params_for(model)``. A given controller's fields
    must have the default's shapes (a model's are its n_dof per coordinate)."""
    gains = gains or {}
    unknown = sorted(set(gains) - set(ALL_CONTROLLERS))
    if unknown:
        raise ValueError(f"gains: unknown controllers {unknown}; allowed "
                         f"{sorted(ALL_CONTROLLERS)}")
    dtype = jnp.dtype(config.dtype)
    cast = functools.partial(jax.tree_util.tree_map, lambda x: jnp.asarray(x, dtype))
    if model is None:
        return {name: cast(gains[name]) if name in gains else
                ALL_CONTROLLERS[name].default_params(dtype) for name in config.controllers}
    params = {}
    for name in config.controllers:
        params[name] = ALL_CONTROLLERS[name].params_for(model, dtype)
        if name not in gains:
            continue
        ours = flat_fields(params[name])
        for field, value in flat_fields(gains[name]).items():
            if field in ours and np.shape(value) != np.shape(ours[field]):
                raise ValueError(f"gains.{name}.{field}: shape {np.shape(value)}, model "
                                 f"{model.structure.name!r} takes {np.shape(ours[field])}")
        params[name] = cast(gains[name])
    return params


def scenario_text(config: SweepConfig) -> str:
    """The task's title and the controllers' nominal model, as the manifest records them."""
    n = config.nominal
    return f"{config.scenario.title}; nominal model nominal_model(scenario_plant({n!r}), {n!r})"


def manifest(config: SweepConfig, spec: UncertaintySpec, params: dict) -> dict:
    """What identifies a sweep's results (compared on resume)."""
    cfg = dataclasses.asdict(config)
    cfg["controllers"] = list(config.controllers)
    cfg["n_steps"] = config.n_steps
    return {
        "format": FORMAT,
        "scenario": scenario_text(config),
        "config": cfg,
        "spec": spec.to_dict(),
        "gains_sha256": {name: gains_digest(p) for name, p in params.items()},
    }


@functools.lru_cache(maxsize=None)
def result_bytes(config: SweepConfig, spec: UncertaintySpec, n_dof: int = 9) -> int:
    """An upper estimate of the host memory a whole sweep's results take: per member, each
    controller's four metrics and its final ``zeta_change`` and ``xi`` (at most ``max(9,
    n_dof)`` coordinates each), its divergence flag and step, and the member's factor draws and
    initial state, all 8-byte numbers."""
    n = max(9, n_dof)
    per_member = len(config.controllers) * (6 * n + 2) + len(spec.factors) + 2 * n
    return 8 * per_member * config.members


def _chunk_function(task, controller, n_steps: int, method: str):
    """jit of ``task.run`` vmapped over (plant, state0); metrics and the final state only
    (decimation n_steps)."""

    def member(ctrl_params, nominal, p, s, dt, max_abs):
        res = task.run(controller, ctrl_params, nominal, p, s, n_steps, dt,
                       decimation=n_steps, max_abs=max_abs, method=method)
        return (res.metrics, res.diverged, res.diverged_step, res.final.zeta - s.zeta,
                res.final.xi)

    return jax.jit(jax.vmap(member, in_axes=(None, None, 0, 0, None, None)))


def _pad(tree, size: int):
    """Pad the leading axis of every leaf to ``size`` with copies of its last entry."""
    def pad(x):
        x = jnp.asarray(x)
        extra = size - x.shape[0]
        return x if extra == 0 else jnp.concatenate([x, jnp.repeat(x[-1:], extra, 0)])
    return jax.tree_util.tree_map(pad, tree)


def assigned_chunks(n_chunks: int, process_index: int, process_count: int) -> list[int]:
    """Chunks of process ``process_index`` of ``process_count``: ``c % count == index``."""
    if not (isinstance(process_count, int) and process_count >= 1):
        raise ValueError(f"process_count: must be an integer >= 1, got {process_count!r}")
    if not (isinstance(process_index, int) and 0 <= process_index < process_count):
        raise ValueError(f"process_index: must be an integer in [0, {process_count - 1}], got "
                         f"{process_index!r}")
    return list(range(process_index, n_chunks, process_count))


def run_sweep(config: SweepConfig = SweepConfig(), spec: UncertaintySpec | None = None,
              gains: dict | None = None, out=None, resume: bool = False,
              max_chunks: int | None = None, process_index: int | None = None,
              process_count: int | None = None, devices=None, progress: bool = True,
              workers: int = 1, barrier_timeout: float = DEFAULT_BARRIER_TIMEOUT,
              model: Model | None = None, task: ModelTask | None = None) -> dict:
    """Run (or continue) a sweep; see the module docstring.

    ``gains``: ``{controller name: params}`` (e.g. from ``jaxuvms.gains.load_gains``); the
    others use their ``default_params``. ``max_chunks``: stop after running this many new
    chunks (a sweep split over sessions; with ``out``, continue later with ``resume``).
    ``workers``: chunks run at once on that many host threads after the first (which
    compiles); results do not depend on it. On a 2-core CPU two workers ran 4096 members of
    DL in chunks of 512 1.66x faster than one (benchmarks/README.md, "Chunks on two threads");
    use chunks of 512 or more members. ``barrier_timeout``: seconds a process of a
    ``jax.distributed`` cluster waits for the others once its chunks are written
    (``jaxuvms.cluster.barrier``).
    Returns ``{"complete": bool, "config", "spec", "manifest", "members": {controller:
    {"indices", "unit", "ise", "iae", "max_abs_error", "rms_effort", "diverged",
    "diverged_step", "zeta_change", "final_xi"}}, "floating": bool, "timing": {...}}``;
    ``config`` is the validated one (controllers and duration filled in from the task);
    ``ise``, ``iae`` and ``max_abs_error`` have one column per entry of the task's error
    (``Task.coordinates``), ``rms_effort``, ``zeta_change`` (final minus initial ``zeta``, of
    a diverged member its last valid state's) and ``final_xi`` one per input (n_dof);
    ``floating``: whether the first six are a vehicle's (the seed, a floating-base model);
    ``inputs``: the names of the n_dof coordinates (and inputs).
    When incomplete, ``members`` holds what this process has (in member order).
    ``model``: any ``Model`` instead of the seed (module docstring); ``task``: the
    ``ModelTask`` it runs (default ``model_task(model, config.task)``; another start, e.g.),
    only with ``model``, built for it and named ``config.task``. The result's ``task`` is the
    ``Task`` run.
    """
    config = config.validate()
    if model is None:
        if task is not None:
            raise ValueError("task: a ModelTask is for a model's sweep (model=...)")
        task = config.scenario
    elif task is None:
        task = model_task(model, config.task)  # refuses a model without an arm, naming it
    elif not (isinstance(task, ModelTask) and task.name == config.task
              and task.describe().get("model") == model.structure.name):
        raise ValueError(f"task: must be model_task(model, {config.task!r}) of model "
                         f"{model.structure.name!r}, got {getattr(task, 'title', task)!r}")
    if spec is None:
        spec = default_spec() if model is None else default_model_spec(model)
    if not isinstance(spec, UncertaintySpec):
        raise ValueError(f"spec: must be an UncertaintySpec, got {type(spec).__name__}")
    if max_chunks is not None and not (isinstance(max_chunks, int) and max_chunks >= 0):
        raise ValueError(f"max_chunks: must be an integer >= 0, got {max_chunks!r}")
    if resume and out is None:
        raise ValueError("resume: needs an output folder (out)")
    if not (isinstance(workers, int) and not isinstance(workers, bool)
            and 1 <= workers <= MAX_WORKERS):
        raise ValueError(f"workers: must be an integer in [1, {MAX_WORKERS}], got {workers!r}")
    why = (check_number(barrier_timeout, 0, MAX_TIMEOUT, low_open=True, unit="s")
           if isinstance(barrier_timeout, (int, float)) and not isinstance(barrier_timeout, bool)
           else f"must be a number in (0, {MAX_TIMEOUT}] s, got {barrier_timeout!r}")
    if why is not None:
        raise ValueError(f"barrier_timeout: {why}")
    multihost = process_index is None and process_count is None and jax.process_count() > 1
    if process_index is None and process_count is None:
        process_index, process_count = jax.process_index(), jax.process_count()
    elif process_index is None or process_count is None:
        raise ValueError("process_index and process_count: give both or neither")
    if process_count > 1 and out is None:
        raise ValueError("out: a sweep split over processes needs a shared output folder")
    dtype = jnp.dtype(config.dtype)
    if model is None:
        check_draws(spec)  # every draw the spec can make gives a valid plant: fail here
        params = _controller_params(config, gains)
        doc = manifest(config, spec, params)
    else:
        base = with_plant_current(model, "default")
        check_model_draws(spec, base)
        params = _controller_params(config, gains, model)
        doc = {**manifest(config, spec, params), "scenario": task.title,
               "model": {"name": model.structure.name, "sha256": model_digest(model)},
               "task": task.describe()}
    folder = None if out is None else RunFolder(Path(out), doc, resume,
                                                shared=process_count > 1, fields=CHUNK_FIELDS)

    devices = list(jax.local_devices() if devices is None else devices)
    mesh = jax.sharding.Mesh(np.array(devices), ("members",))
    batched = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("members"))
    replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    padded = -(-config.chunk // len(devices)) * len(devices)
    truth = scenario_plant(config.nominal, dtype) if model is None else \
        with_plant_current(model, config.nominal)
    nominal = jax.device_put(nominal_model(truth, config.nominal), replicated)
    zeta0 = task.initial_zeta(np.float64)
    dt = jax.device_put(jnp.asarray(config.dt, dtype), replicated)
    max_abs = jax.device_put(jnp.asarray(config.max_abs, dtype), replicated)
    all_indices = config.first_index + np.arange(config.members, dtype=np.int64)
    chunks = [all_indices[c * config.chunk:(c + 1) * config.chunk]
              for c in range(config.n_chunks)]
    mine = assigned_chunks(config.n_chunks, process_index, process_count)
    compiled = {}  # controller -> (jitted chunk function, its replicated gains)

    def run_chunk(name, c):
        t0 = time.perf_counter()
        ens = sample_ensemble(spec, chunks[c], dtype, zeta0=zeta0) if model is None else \
            sample_model_ensemble(spec, chunks[c], base, dtype, zeta0=zeta0)
        plant = jax.device_put(_pad(ens.plant, padded), batched)
        state0 = jax.device_put(_pad(ens.state0, padded), batched)
        if name not in compiled:  # compiled by a controller's first chunk, run alone
            cparams = jax.device_put(params[name], replicated)
            with compiling(f"sweep {name}", enabled=progress):
                fn = _chunk_function(task, ALL_CONTROLLERS[name], config.n_steps,
                                     config.method).lower(
                    cparams, nominal, plant, state0, dt, max_abs).compile()
            compiled[name] = (fn, cparams)
        fn, cparams = compiled[name]
        metrics, diverged, diverged_step, zeta_change, final_xi = jax.device_get(
            fn(cparams, nominal, plant, state0, dt, max_abs))
        n = len(chunks[c])
        arrays = {"indices": chunks[c], "unit": ens.unit,
                  "ise": metrics.ise[:n], "iae": metrics.iae[:n],
                  "max_abs_error": metrics.max_abs_error[:n],
                  "rms_effort": metrics.rms_effort[:n],
                  "diverged": diverged[:n], "diverged_step": diverged_step[:n],
                  "zeta_change": zeta_change[:n], "final_xi": final_xi[:n]}
        arrays = {k: np.asarray(v) for k, v in arrays.items()}
        if folder is not None:
            folder.save(name, c, arrays)
        return c, arrays, time.perf_counter() - t0

    results = {name: {} for name in config.controllers}
    timing = {"devices": len(devices), "padded_chunk": padded, "workers": workers,
              "per_controller": {}}
    budget = math.inf if max_chunks is None else max_chunks
    stopped = False
    for name in config.controllers:
        pending = []
        for c in mine:
            arrays = None if folder is None else folder.load(name, c, chunks[c])[0]
            if arrays is None:
                pending.append(c)  # absent, or unusable (named in a ChunkWarning)
            else:
                results[name][c] = arrays
        now = pending if math.isinf(budget) else pending[:int(budget)]
        stopped = len(now) < len(pending)

        ran, first_seconds, run_seconds = 0, None, 0.0
        bar = phase(f"sweep {name}", total=len(pending), unit="chunks", enabled=progress)
        # the first chunk alone (it compiles), then the others on ``workers`` threads at once
        with bar:
            for group, threads in ((now[:1], 1), (now[1:], workers)):
                t0 = time.perf_counter()
                if group and threads > 1:
                    bar.rebase()  # the ETA from the chunks that run together, not the first
                for c, arrays, seconds in _run_chunks(functools.partial(run_chunk, name),
                                                      group, threads):
                    results[name][c] = arrays
                    ran += 1
                    bar.update(info=f"{len(chunks[c]) / seconds:.1f} members/s, "
                                    f"{int(np.sum(arrays['diverged']))} diverged")
                if first_seconds is None:
                    first_seconds = time.perf_counter() - t0 if group else None
                else:
                    run_seconds = time.perf_counter() - t0
        budget -= ran
        timing["per_controller"][name] = {
            "chunks_run": ran,
            "first_chunk_s_including_compile": first_seconds,
            "member_steps_per_s_after_first_chunk":
                (ran - 1) * config.chunk * config.n_steps / run_seconds
                if ran > 1 and run_seconds > 0 else None,
        }
        if stopped:
            break

    if multihost and folder is not None:
        barrier("jaxuvms sweep chunks written", barrier_timeout)
        if process_index == 0:  # read every chunk the other processes wrote
            for name in config.controllers:
                for c in range(config.n_chunks):
                    if c in results[name]:
                        continue
                    arrays, bad = folder.load(name, c, chunks[c])
                    if bad:  # named in a ChunkWarning: recomputed here
                        arrays = run_chunk(name, c)[1]
                    if arrays is not None:
                        results[name][c] = arrays
    complete = all(len(results[name]) == config.n_chunks for name in config.controllers)
    members = {}
    for name, by_chunk in results.items():
        if by_chunk:
            parts = [by_chunk[c] for c in sorted(by_chunk)]
            members[name] = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return {"complete": complete, "config": config, "spec": spec, "manifest": doc,
            "members": members, "timing": timing, "task": task,
            "floating": model is None or model.structure.base == "floating",
            "inputs": COORDINATES if model is None else coordinates(model.structure)[0]}


def _run_chunks(run_chunk, chunks, workers):
    """``run_chunk(c)`` for each chunk, results in order: in this thread, or on ``workers``
    threads at once (XLA releases the GIL while a chunk executes, so chunks overlap on the
    cores). Stopping early (an exception, Ctrl-C) cancels the chunks not yet started; those
    running finish and are saved."""
    if workers == 1:
        yield from map(run_chunk, chunks)
        return
    pool = ThreadPoolExecutor(workers, thread_name_prefix="jaxuvms-sweep")
    try:
        yield from pool.map(run_chunk, chunks)
    finally:
        pool.shutdown(wait=True, cancel_futures=True)

