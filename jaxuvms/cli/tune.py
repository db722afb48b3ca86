"""``jaxuvms tune``: the options (each number checked by its ``TuneConfig`` field's range), the
checks made before any work, the run (``jaxuvms.studies.tuning.study.run_tune``), its files
(``jaxuvms.reports.tune.write_tune_run``) and the lines it prints. ``--model NAME|FILE``
(``jaxuvms.cli.model``) tunes NN or DL on any model, the seed by default. On a
``jax.distributed`` cluster (the options of ``jaxuvms.cli.cluster``, as ``sweep``'s) the
training ensemble is sharded over every process's devices and only process 0 writes files
(``jaxuvms.studies.tuning``, "On a cluster"; ``docs/cluster.md``)."""

from __future__ import annotations

import argparse

import jax

from jaxuvms.argtypes import UsageError, writable_folder
from jaxuvms.cli.cluster import add_cluster_options, cluster_request
from jaxuvms.cli.model import add_model_argument, chosen_model
from jaxuvms.reports.tune import write_tune_run
from jaxuvms.studies import tuning
from jaxuvms.studies.cluster import barrier, join, leave, member_sharding, process_rows
from jaxuvms.studies.models import model_digest
from jaxuvms.studies.tuning.config import (
    CONTROLLER_DEFAULTS,
    DEFAULT_RUN_TIMES,
    GRADIENT_METHODS,
    TuneConfig,
    field_number,
)
from jaxuvms.studies.tuning.space import DEFAULT_CONTROLLERS, TASK_OF, TUNED_FIELDS
from jaxuvms.studies.tuning.study import run_tune


def cmd_tune(args) -> int:
    """``jaxuvms tune``: the options, the output folder and, with ``--resume``, the saved
    states are checked before anything is sampled or compiled; a bad one is a ``UsageError``.
    On a cluster the process joins first (a model is loaded as JAX arrays, which must come
    after ``jax.distributed.initialize``), so every process makes the same checks, and it
    leaves after process 0 has written the files."""
    jax.config.update("jax_enable_x64", True)
    request = cluster_request(args)  # options that do not go together: before joining
    if request is not None:
        join(request)
    controllers = args.controller or list(DEFAULT_CONTROLLERS)
    model = chosen_model(args.model, "float64")  # a bad --model: a usage error, before any work
    named = {} if model is None else {"model": model.structure.name,
                                      "model_sha256": model_digest(model)}
    sharding = None if request is None else member_sharding()
    held = None
    if sharding is not None:
        try:  # a size the devices cannot share evenly, before any work
            held = len(process_rows(sharding, args.members))
        except ValueError as exc:
            raise UsageError(f"--{exc}") from None
    try:  # the memory check sizes this process's share of the members
        configs = [TuneConfig(controller=c, members=args.members,
                              held_out_members=args.held_out_members, duration=args.duration,
                              iterations=args.iterations, cmaes_budget=args.cmaes_budget,
                              methods=args.method, learning_rate=args.learning_rate,
                              lbfgs_first_step=args.lbfgs_first_step, cvar=args.cvar,
                              effort_margin=args.effort_margin,
                              polish_iterations=args.polish_iterations,
                              seed=args.seed, **named).validate(held)
                   for c in controllers]
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    out = writable_folder(args.out)
    try:
        done = run_tune(configs, out, resume=args.resume, model=model, sharding=sharding,
                        barrier_timeout=args.barrier_timeout)
    except ValueError as exc:  # e.g. a state file of another configuration
        raise UsageError(str(exc)) from None
    if jax.process_index() != 0:
        print(f"tune: process {jax.process_index()} of {jax.process_count()} done; process 0 "
              "writes the gains, report and state files", flush=True)
        return _leave(request, args)
    written = write_tune_run(done["results"], out, model)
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
    for path in written:
        print(f"  wrote {path}")
    return _leave(request, args)


def _leave(request, args) -> int:
    """On a cluster: wait (``--barrier-timeout``) until process 0 has written the files, then
    leave; 0."""
    if request is not None:
        barrier("jaxuvms tune files written", args.barrier_timeout)
        leave()
    return 0


def add_tune_parser(subparsers) -> None:
    """Register ``tune`` on an ``argparse`` subparsers object; every number is checked by its
    field's ``FIELD_RANGES`` (``field_number``)."""
    d = TuneConfig()
    per = "; ".join(f"{c} {v['iterations']}" for c, v in CONTROLLER_DEFAULTS.items())
    horizons = "; ".join(f"{c} {v['duration']:g} s" for c, v in CONTROLLER_DEFAULTS.items())
    p = subparsers.add_parser(
        "tune", help="gradient (Adam, L-BFGS) gain tuning of NN/DL/TS/FC on an ensemble, CMA-ES "
                     "baseline", description=tuning.__doc__,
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
    add_model_argument(p)
    add_cluster_options(p)
    p.set_defaults(func=cmd_tune)
