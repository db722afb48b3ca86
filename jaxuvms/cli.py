"""Command line: ``jaxuvms <command>`` or ``python -m jaxuvms <command>``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from jaxuvms import compile_cache
from jaxuvms.argtypes import UsageError


def _positive_float(text):
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _positive_int(text):
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def _set_precision(dtype: str):
    import jax

    jax.config.update("jax_enable_x64", dtype == "float64")


def cmd_simulate(args) -> int:
    _set_precision(args.dtype)
    from jaxuvms.report import write_passive_report
    from jaxuvms.simulate import PassiveConfig, run_passive

    config = PassiveConfig(duration=args.duration, dt=args.dt, members=args.members,
                           current=tuple(args.current), seed=args.seed, spread=args.spread)
    try:
        config.validate()
    except ValueError as exc:
        print(f"jaxuvms simulate: {exc}", file=sys.stderr)
        return 2
    result = run_passive(config, dtype=args.dtype)
    written = write_passive_report(result, Path(args.out))
    s = result["summary"]
    print(f"passive UVMS, {config.duration:g} s, current {list(config.current)} m/s, "
          f"{args.dtype}: sank {s['nominal']['sink_m']:.3f} m, drifted "
          f"{s['nominal']['downstream_drift_m']:.3f} m; ensemble of {config.members}: "
          f"sink P5-P95 {s['ensemble']['sink_m']['p5']:.3f}-{s['ensemble']['sink_m']['p95']:.3f}"
          f" m, {s['timing']['ensemble_member_steps_per_s']:.3g} member-steps/s")
    for path in written:
        print(f"  wrote {path}")
    return 0


def cmd_reproduce(args) -> int:
    _set_precision(args.dtype)
    from jaxuvms.reproduce import JointTaskConfig, run_joint_task
    from jaxuvms.report import write_joint_task_report

    config = JointTaskConfig(duration=args.duration, dt=args.dt,
                             controllers=tuple(args.controllers), gains_file=args.gains)
    try:
        config.validate()
        if args.gains:
            from jaxuvms.gains import load_gains

            load_gains(args.gains)  # refuse a bad file before the runs start
        if not args.no_tasks:
            from jaxuvms.tasks import TasksConfig

            tasks_config = TasksConfig(duration=args.tasks_duration, dt=args.dt).validate()
    except ValueError as exc:
        print(f"jaxuvms reproduce: {exc}", file=sys.stderr)
        return 2
    import jax.numpy as jnp

    result = run_joint_task(config, dtype=jnp.dtype(args.dtype))
    written = write_joint_task_report(result, Path(args.out))
    for r in result["runs"]:
        state = f"diverged at {r['diverged_at_s']:.3f} s" if r["diverged"] else "stable"
        print(f"{r['label']:>12} {r['mismatch']:>8}: total ISE {r['ise'].sum():.3e}, joint ISE "
              f"{r['ise'][6:].sum():.3e}, {state}")
    for mismatch, findings in result["findings"].items():
        for f in findings:
            verdict = {True: "reproduced", False: "NOT reproduced", None: "not assessable",
                       "partly": "partly reproduced"}[f["reproduced"]]
            print(f"  [{mismatch}] {f['finding']}: {verdict} ({f['evidence']})")
    if not args.no_bench:
        from jaxuvms.bench_sim import run_bench, write_bench_report

        bench = run_bench(duration=20.0, dtype=jnp.dtype(args.dtype))
        written += write_bench_report(bench, Path(args.out) / "bench")
        print("  Chapter 5 bench (simulated): see bench/bench_report.md")
    if not args.no_tasks:
        from jaxuvms.tasks import run_tasks
        from jaxuvms.tasks_report import write_tasks_report

        tasks = run_tasks(tasks_config, dtype=jnp.dtype(args.dtype))
        written += write_tasks_report(tasks, Path(args.out) / "tasks")
        for mismatch, items in tasks["assessment"].items():
            for a in items:
                verdict = {True: "met", False: "NOT met", None: "reported"}[a["met"]]
                print(f"  [tasks, {mismatch}] {a['criterion']}: {verdict} ({a['evidence']})")
    for path in written:
        print(f"  wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxuvms", description=__doc__)
    parser.add_argument("--compile-cache", metavar="DIR|off", default=None,
                        help="folder of JAX's persistent compilation cache, or 'off' (default: "
                             "$JAXUVMS_COMPILE_CACHE, else ~/.cache/jaxuvms/xla)")
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser("reproduce", help="Chapter 3 joint task for BS, NN and DL, Chapter 4 "
                         "triangle and force tasks, with report")
    rep.add_argument("--out", default="runs/reproduce", help="report folder")
    rep.add_argument("--duration", type=_positive_float, default=40.0,
                     help="seconds (default 40: two periods of (3.85))")
    rep.add_argument("--dt", type=_positive_float, default=1e-3, help="step in seconds")
    rep.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    rep.add_argument("--controllers", nargs="+", choices=("BS", "NN", "DL"),
                     default=["BS", "NN", "DL"])
    rep.add_argument("--gains", metavar="FILE",
                     help="gains file (jaxuvms-gains/1, e.g. from jaxuvms tune): its controllers "
                          "also run with these gains, under the default mismatch")
    rep.add_argument("--no-bench", action="store_true",
                     help="skip the simulated Chapter 5 AX-12A bench (written to OUT/bench)")
    rep.add_argument("--no-tasks", action="store_true",
                     help="skip the Chapter 4 triangle and force tasks (written to OUT/tasks)")
    rep.add_argument("--tasks-duration", type=_positive_float, default=30.0,
                     help="seconds of each Chapter 4 task (default 30: the whole triangle)")
    rep.set_defaults(func=cmd_reproduce)
    sim = sub.add_parser("simulate", help="passive UVMS in a current, nominal + ensemble")
    sim.add_argument("--out", default="runs/simulate", help="report folder")
    sim.add_argument("--duration", type=_positive_float, default=10.0, help="seconds")
    sim.add_argument("--dt", type=_positive_float, default=1e-3, help="step in seconds")
    sim.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    sim.add_argument("--members", type=_positive_int, default=256, help="ensemble size")
    sim.add_argument("--spread", type=float, default=0.1,
                     help="relative half-width of the parameter perturbations")
    sim.add_argument("--current", type=float, nargs=3, default=(0.2, 0.0, 0.0),
                     metavar=("VX", "VY", "VZ"), help="inertial current, m/s")
    sim.add_argument("--seed", type=int, default=0)
    sim.set_defaults(func=cmd_simulate)

    from jaxuvms.hardware.emulate import add_emulate_parser

    add_emulate_parser(sub)

    from jaxuvms.hardware.cli import add_hardware_parser

    add_hardware_parser(sub)
    from jaxuvms.tune import add_tune_parser
    add_tune_parser(sub)
    from jaxuvms.sweep import add_sweep_parser
    add_sweep_parser(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    compile_cache.enable(compile_cache.resolve(args.compile_cache))
    try:
        return args.func(args)
    except UsageError as exc:  # a bad value found after parsing: a usage error, status 2
        print(f"jaxuvms {args.command}: error: {exc}", file=sys.stderr)
        return 2
