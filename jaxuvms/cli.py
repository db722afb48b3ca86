"""Command line: ``jaxuvms <command>`` or ``python -m jaxuvms <command>``."""

from __future__ import annotations

import argparse
import sys

from jaxuvms import compile_cache
from jaxuvms.argtypes import UsageError, check_memory, number, writable_folder


def _set_precision(dtype: str):
    import jax

    jax.config.update("jax_enable_x64", dtype == "float64")


def _validated(config):
    """``config.validate()``, its ValueError (naming the field and range) a usage error."""
    try:
        return config.validate()
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def cmd_simulate(args) -> int:
    _set_precision(args.dtype)
    import numpy as np

    from jaxuvms.report import write_passive_report
    from jaxuvms.simulate import PassiveConfig, passive_bytes, run_passive

    config = _validated(PassiveConfig(duration=args.duration, dt=args.dt, members=args.members,
                                      current=tuple(args.current), seed=args.seed,
                                      spread=args.spread))
    check_memory(passive_bytes(config, np.dtype(args.dtype).itemsize),
                 f"--members {config.members} --duration {config.duration:g}")
    out = writable_folder(args.out)
    result = run_passive(config, dtype=args.dtype)
    written = write_passive_report(result, out)
    s = result["summary"]
    ens = s["ensemble"]
    spread = (f"sink P5-P95 {ens['sink_m']['p5']:.3f}-{ens['sink_m']['p95']:.3f} m"
              if ens["sink_m"] else "no statistics")
    print(f"passive UVMS, {config.duration:g} s, current {list(config.current)} m/s, "
          f"{args.dtype}: sank {s['nominal']['sink_m']:.3f} m, drifted "
          f"{s['nominal']['downstream_drift_m']:.3f} m"
          f"{' (diverged)' if s['nominal']['diverged'] else ''}; ensemble of {config.members}"
          f" ({ens['diverged']} diverged): {spread}, "
          f"{s['timing']['ensemble_member_steps_per_s']:.3g} member-steps/s")
    if not ens["sink_m"]:
        print(f"jaxuvms simulate: warning: all {config.members} ensemble members diverged; the "
              f"files hold the nominal run and the divergence flags", file=sys.stderr)
    for path in written:
        print(f"  wrote {path}")
    return 0


def cmd_reproduce(args) -> int:
    _set_precision(args.dtype)
    import jax.numpy as jnp

    from jaxuvms.report import write_joint_task_report
    from jaxuvms.reproduce import JOINT_SAMPLE_VALUES, JointTaskConfig, run_joint_task
    from jaxuvms.tasks import TASK_SAMPLE_VALUES, TasksConfig

    itemsize = jnp.dtype(args.dtype).itemsize
    config = _validated(JointTaskConfig(duration=args.duration, dt=args.dt,
                                        controllers=tuple(args.controllers),
                                        gains_file=args.gains))
    nbytes = config.sample_bytes(config.n_runs, JOINT_SAMPLE_VALUES, itemsize)
    sizes = f"--duration {config.duration:g}"
    if args.gains:
        from jaxuvms.gains import load_gains

        try:
            load_gains(args.gains)  # refuse a bad file before the runs start
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    if not args.no_tasks:
        tasks_config = _validated(TasksConfig(duration=args.tasks_duration, dt=args.dt))
        nbytes += tasks_config.sample_bytes(tasks_config.n_runs, TASK_SAMPLE_VALUES, itemsize)
        sizes += f" --tasks-duration {tasks_config.duration:g}"
    check_memory(nbytes, sizes)
    out = writable_folder(args.out)
    for sub, skipped in (("bench", args.no_bench), ("tasks", args.no_tasks)):
        if not skipped:
            writable_folder(out / sub)

    result = run_joint_task(config, dtype=jnp.dtype(args.dtype))
    written = write_joint_task_report(result, out)
    for r in result["runs"]:
        state = f"diverged at {r['diverged_at_s']:.3f} s" if r["diverged"] else "stable"
        print(f"{r['label']:>12} {r['mismatch']:>8}: total ISE {r['ise'].sum():.3e}, joint ISE "
              f"{r['ise'][6:].sum():.3e}, {state}")
    for mismatch, findings in result["findings"].items():
        for f in findings:
            verdict = {True: "reproduced", False: "NOT reproduced", None: "not assessed",
                       "partly": "partly reproduced"}[f["reproduced"]]
            print(f"  [{mismatch}] {f['finding']}: {verdict} ({f['evidence']})")
    if not args.no_bench:
        from jaxuvms.bench_sim import run_bench, write_bench_report

        bench = run_bench(duration=20.0, dtype=jnp.dtype(args.dtype))
        written += write_bench_report(bench, out / "bench")
        print("  Chapter 5 bench (simulated): see bench/bench_report.md")
    if not args.no_tasks:
        from jaxuvms.tasks import run_tasks
        from jaxuvms.tasks_report import write_tasks_report

        tasks = run_tasks(tasks_config, dtype=jnp.dtype(args.dtype))
        written += write_tasks_report(tasks, out / "tasks")
        for mismatch, items in tasks["assessment"].items():
            for a in items:
                verdict = {True: "met", False: "NOT met", None: "no verdict"}[a["met"]]
                print(f"  [tasks, {mismatch}] {a['criterion']}: {verdict} ({a['evidence']})")
    for path in written:
        print(f"  wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from jaxuvms.reproduce import JointTaskConfig
    from jaxuvms.simulate import CURRENT_MAX, DT_MIN, DURATION_MAX, MEMBERS_MAX, SEED_MAX
    from jaxuvms.simulate import PassiveConfig
    from jaxuvms.tasks import TasksConfig

    duration = number(0, DURATION_MAX, low_open=True, unit="s")
    parser = argparse.ArgumentParser(prog="jaxuvms", description=__doc__)
    parser.add_argument("--compile-cache", metavar="DIR|off", default=None,
                        help="folder of JAX's persistent compilation cache, or 'off' (default: "
                             "$JAXUVMS_COMPILE_CACHE, else ~/.cache/jaxuvms/xla)")
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser("reproduce", help="Chapter 3 joint task for BS, NN and DL, Chapter 4 "
                         "triangle and force tasks, with report",
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    rep.add_argument("--out", default="runs/reproduce", help="report folder")
    rep.add_argument("--duration", type=duration, default=JointTaskConfig.duration,
                     help=f"seconds of the joint task, at most {DURATION_MAX:g} (40 = two periods "
                          "of (3.85); findings that need a longer run are reported as not "
                          "assessed)")
    rep.add_argument("--dt", type=number(DT_MIN, JointTaskConfig.DT_MAX, unit="s"),
                     default=JointTaskConfig.dt,
                     help=f"step in seconds, in [{DT_MIN:g}, {JointTaskConfig.DT_MAX:g}] (at most "
                          f"{TasksConfig.DT_MAX:g} with the tasks)")
    rep.add_argument("--dtype", choices=("float64", "float32"), default="float64",
                     help="precision of the runs")
    rep.add_argument("--controllers", nargs="+", choices=("BS", "NN", "DL"),
                     default=["BS", "NN", "DL"], help="controllers on the joint task")
    rep.add_argument("--gains", metavar="FILE",
                     help="gains file (jaxuvms-gains/1, e.g. from jaxuvms tune): its controllers "
                          "also run with these gains, under the default mismatch")
    rep.add_argument("--no-bench", action="store_true",
                     help="skip the simulated Chapter 5 AX-12A bench (written to OUT/bench)")
    rep.add_argument("--no-tasks", action="store_true",
                     help="skip the Chapter 4 triangle and force tasks (written to OUT/tasks)")
    rep.add_argument("--tasks-duration", type=duration, default=TasksConfig.duration,
                     help=f"seconds of each Chapter 4 task, at most {DURATION_MAX:g} (30 = the "
                          "whole triangle; criteria that need a longer run are not assessed)")
    rep.set_defaults(func=cmd_reproduce)
    sim = sub.add_parser("simulate", help="passive UVMS in a current, nominal + ensemble",
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sim.add_argument("--out", default="runs/simulate", help="report folder")
    sim.add_argument("--duration", type=duration, default=PassiveConfig.duration,
                     help=f"seconds, at most {DURATION_MAX:g}")
    sim.add_argument("--dt", type=number(DT_MIN, PassiveConfig.DT_MAX, unit="s"),
                     default=PassiveConfig.dt,
                     help=f"step in seconds, in [{DT_MIN:g}, {PassiveConfig.DT_MAX:g}]")
    sim.add_argument("--dtype", choices=("float64", "float32"), default="float64",
                     help="precision of the runs")
    sim.add_argument("--members", type=number(1, MEMBERS_MAX, integer=True),
                     default=PassiveConfig.members, help=f"ensemble size, at most {MEMBERS_MAX}")
    sim.add_argument("--spread", type=number(0, 1, high_open=True), default=PassiveConfig.spread,
                     help="relative half-width of the parameter perturbations")
    sim.add_argument("--current", type=number(-CURRENT_MAX, CURRENT_MAX, unit="m/s"), nargs=3,
                     default=PassiveConfig.current, metavar=("VX", "VY", "VZ"),
                     help=f"inertial current, m/s, each in [-{CURRENT_MAX:g}, {CURRENT_MAX:g}]")
    sim.add_argument("--seed", type=number(0, SEED_MAX, integer=True),
                     default=PassiveConfig.seed, help="seed of the ensemble's draws")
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
