"""``jaxuvms sweep``: the options, the checks made before any work (config, memory, folder,
cluster options), the sweep (``jaxuvms.studies.sweep.run_sweep``), its report
(``jaxuvms.reports.sweep``) and the lines it prints; ``--model NAME|FILE`` sweeps any model
(``jaxuvms.cli.model``) on any ``--task`` carried over to it (``jaxuvms.studies.models.
model_task``; a model without an arm is refused for triangle and force, a usage error), with
``--gains`` a file written for that model (``tune --model``), the seed by default."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import sys
import warnings
from pathlib import Path

import jax.numpy as jnp

from jaxuvms.argtypes import UsageError, check_memory, number, writable_folder
from jaxuvms.cli.cluster import add_cluster_options, cluster_request
from jaxuvms.cli.model import add_model_argument, add_start_argument, chosen_model, model_start
from jaxuvms.control import ALL_CONTROLLERS, MISMATCHES
from jaxuvms.studies.cluster import barrier, join, leave
from jaxuvms.studies.constants import DURATION_MAX
from jaxuvms.studies.gains import load_gains
from jaxuvms.studies.models import model_task
from jaxuvms.studies.run_store import ChunkWarning
from jaxuvms.studies.scenarios import TASKS
from jaxuvms.studies.sweep import (
    MAX_CHUNK,
    MAX_WORKERS,
    SweepConfig,
    result_bytes,
    run_sweep,
)
from jaxuvms.studies.uncertainty import (
    MAX_INDEX,
    UncertaintySpec,
    default_model_spec,
    default_spec,
)


_workers_count = number(1, MAX_WORKERS, integer=True)


def _workers(text: str):
    """``--workers``: ``auto`` or an integer in [1, MAX_WORKERS]."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        return _workers_count(text)
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"{exc} (or 'auto')") from None


def resolved_workers(workers) -> int:
    """``--workers``' number: ``auto`` is one thread per CPU core this process may use (its
    affinity mask: a Slurm or ``taskset`` allocation, not the machine's count), at most
    MAX_WORKERS, on the CPU backend, and 1 on an accelerator. Two chunk threads on the two
    cores of an AMD EPYC (Zen 3, AVX2) ran the default sweep's 64-member chunks 2.3x faster
    than one (benchmarks/README.md, "Chunks on two threads"). Called after the cluster join: it starts JAX's backend."""
    if workers != "auto":
        return workers
    import jax

    if jax.default_backend() != "cpu":
        return 1
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(MAX_WORKERS, cores or 1))


def add_sweep_parser(sub):
    """Register ``jaxuvms sweep`` on the CLI's subparsers."""
    p = sub.add_parser("sweep", help="Monte Carlo robustness sweep of a task under the default "
                                     "uncertainty (joint: BS, NN, DL; triangle: TS, TS_PRINTED, "
                                     "TS_JT; force: FC)")
    p.add_argument("--task", choices=tuple(TASKS), default=SweepConfig.task,
                   help="joint (Sec. 3.4.2), triangle (Sec. 4.2.4) or force (Sec. 4.3.3); "
                        "default %(default)s")
    p.add_argument("--out", default="runs/sweep",
                   help="output folder (chunks, manifest, report), checked writable before any "
                        "work; a run that saves no chunk leaves it as it was")
    p.add_argument("--members", type=number(1, MAX_INDEX, integer=True),
                   default=SweepConfig.members,
                   help="ensemble size (default %(default)s)")
    p.add_argument("--first-index", type=number(0, MAX_INDEX - 1, integer=True), default=0,
                   help="index of the first member (e.g. 1000000 for a held-out ensemble)")
    p.add_argument("--controller", nargs="+", choices=tuple(ALL_CONTROLLERS), default=None,
                   help="controllers to sweep, taken by the task (default: the task's "
                        + "; ".join(f"{t.name} {' '.join(t.default_controllers)}"
                                    for t in TASKS.values()) + ")")
    p.add_argument("--nominal", choices=MISMATCHES, default=SweepConfig.nominal,
                   help="the controllers' nominal model, nominal_model(scenario_plant(N), "
                        "N): 'default' (the default) is the joint task's mismatch (SPEC section "
                        "7), 'matched' Tables 3.1-3.2 without current")
    p.add_argument("--spec", type=Path, default=None,
                   help="uncertainty spec (TOML); default: the built-in default_spec() "
                        "(with --model: default_model_spec(model))")
    p.add_argument("--seed", type=number(0, 2**63 - 1, integer=True), default=None,
                   help="override the spec's sampling seed")
    p.add_argument("--sampler", choices=("sobol", "lhs", "random"), default=None,
                   help="override the spec's sampling method")
    p.add_argument("--duration", type=number(0, DURATION_MAX, low_open=True, unit="s"),
                   default=None,
                   help=f"seconds of the task, at most {DURATION_MAX:g} (default: the task's; "
                        + ", ".join(f"{t.name} {t.duration:g}" for t in TASKS.values()) + ")")
    p.add_argument("--dt", type=number(0, max(t.max_dt for t in TASKS.values()),
                                       low_open=True, unit="s"), default=SweepConfig.dt,
                   help="step in seconds (at most the task's max_dt: "
                        + ", ".join(f"{t.name} {t.max_dt:g}" for t in TASKS.values()) + ")")
    p.add_argument("--chunk", type=number(1, MAX_CHUNK, integer=True),
                   default=SweepConfig.chunk,
                   help="members per compiled batch (default %(default)s)")
    p.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    p.add_argument("--gains", type=Path, default=None,
                   help="gains file (jaxuvms-gains/1 JSON) for the controllers it names; with "
                        "--model, one written for that model (tune --model), another's refused")
    p.add_argument("--resume", action="store_true",
                   help="continue the sweep in --out (its manifest must match); damaged chunk "
                        "files are named and recomputed")
    p.add_argument("--max-chunks", type=number(0, MAX_INDEX, integer=True), default=None,
                   help="stop after this many new chunks (continue later with --resume)")
    p.add_argument("--workers", type=_workers, default="auto",
                   help="chunks run at once on this many threads after the first, or 'auto': "
                        "one per CPU core this process may use on a CPU, 1 on an accelerator "
                        "(default %(default)s); results do not depend on it")
    add_model_argument(p)
    add_start_argument(p)
    add_cluster_options(p)
    p.set_defaults(func=cmd_sweep)
    return p


def _show_chunk_warning(show, message, category, *args, **kwargs):
    """A ``ChunkWarning`` as one line on stderr (the others as ``show`` shows them)."""
    if issubclass(category, ChunkWarning):
        print(f"jaxuvms sweep: warning: {message}", file=sys.stderr, flush=True)
    else:
        show(message, category, *args, **kwargs)


def model_task_or_usage_error(model, args):
    """``model_task(model, args.task, start)`` with ``--start``'s start (``model_start``), None
    for the seed (``model`` None); a model the task cannot run on (no arm, a singular start) is
    a ``UsageError`` naming ``--model``, ``--task`` and ``--start``."""
    start = model_start(model, args.start)  # --start on the seed: a UsageError
    if model is None:
        return None
    try:
        return model_task(model, args.task, start)
    except ValueError as exc:
        where = "" if args.start is None else " --start " + " ".join(
            f"{name}={value:g}" for name, value in args.start)
        raise UsageError(f"--model {args.model} --task {args.task}{where}: {exc}") from None


def cmd_sweep(args) -> int:
    """The command; on a cluster (``jaxuvms.studies.cluster``) it joins after the checks that need no
    JAX backend and before any computation, and leaves after process 0 wrote the report."""
    import jax

    jax.config.update("jax_enable_x64", args.dtype == "float64")
    from jaxuvms.reports.sweep import summarize, summary_lines, write_sweep_report

    model = chosen_model(args.model, args.dtype)  # a bad --model: a usage error, before any work
    task = model_task_or_usage_error(model, args)
    out = Path(args.out)
    created = not out.exists()
    request = None
    try:
        request = cluster_request(args)
        spec = (default_spec() if model is None else default_model_spec(model)) \
            if args.spec is None else UncertaintySpec.from_toml(args.spec)
        if args.seed is not None or args.sampler is not None:
            spec = dataclasses.replace(spec, seed=spec.seed if args.seed is None else args.seed,
                                       method=args.sampler or spec.method)
        config = SweepConfig(controllers=None if args.controller is None else
                             tuple(args.controller), members=args.members,
                             first_index=args.first_index, duration=args.duration, dt=args.dt,
                             chunk=min(args.chunk, args.members), dtype=args.dtype,
                             task=args.task, nominal=args.nominal).validate()
        n_dof = 9 if model is None else model.structure.n_dof
        check_memory(result_bytes(config, spec, n_dof), f"--members {config.members} with "
                     f"{len(config.controllers)} controller(s)")
        writable_folder(out)  # before any work: a folder that cannot take the chunks fails now
        if request is not None:
            join(request)  # before the first JAX computation (the gains below are arrays)
        gains = None
        if args.gains is not None:
            loaded = load_gains(args.gains, jnp.dtype(args.dtype), model)  # of this model
            gains = {k: v for k, v in loaded.items() if k in config.controllers}
            if not gains:
                raise ValueError(f"gains: {args.gains} holds {sorted(loaded)}, none of the "
                                 f"swept controllers {list(config.controllers)}")
        with warnings.catch_warnings():
            warnings.showwarning = functools.partial(_show_chunk_warning, warnings.showwarning)
            result = run_sweep(config, spec, gains, out=out, resume=args.resume,
                               max_chunks=args.max_chunks, workers=resolved_workers(args.workers),
                               barrier_timeout=args.barrier_timeout, model=model, task=task)
    except (ValueError, OSError) as exc:  # a joined process then leaves as cluster.py says
        print(f"jaxuvms sweep: {exc}", file=sys.stderr)
        return 2
    finally:  # a run that saved nothing leaves no folder it created (run_sweep's promise)
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
    if result["complete"]:
        summary = summarize(result)
        written = write_sweep_report(result, summary, out)
        for line in summary_lines(summary):
            print(line)
        for path in written:
            print(f"  wrote {path}")
    elif args.max_chunks is not None or jax.process_index() == 0:
        why = ("stopped by --max-chunks" if args.max_chunks is not None else
               "chunks missing after the other processes finished")
        print(f"sweep incomplete ({why}); continue with --resume --out {args.out}",
              file=sys.stderr)
    else:
        print(f"sweep: process {jax.process_index()} of {jax.process_count()} wrote its chunks; "
              "process 0 merges them and writes the report", file=sys.stderr)
    if request is not None:
        barrier("jaxuvms sweep report written", args.barrier_timeout)
        leave()
    return 0
