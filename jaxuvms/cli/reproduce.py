"""``jaxuvms reproduce``: the options, the checks made before any work (configs, gains file,
memory, folders), the study (``jaxuvms.studies.reproduce.run_reproduce``), its report
(``jaxuvms.reports.reproduce.write_reproduce_report``) and the verdicts it prints."""

from __future__ import annotations

import argparse

import jax.numpy as jnp

from jaxuvms.argtypes import UsageError, check_memory, number, writable_folder
from jaxuvms.cli.common import set_precision, validated
from jaxuvms.reports.reproduce import write_reproduce_report
from jaxuvms.reports.tasks import VERDICTS as CRITERION_VERDICTS
from jaxuvms.studies.constants import DT_MIN, DURATION_MAX
from jaxuvms.studies.gains import load_gains
from jaxuvms.studies.joint_task import JOINT_SAMPLE_VALUES, JointTaskConfig
from jaxuvms.studies.reproduce import reproduce_store, run_reproduce
from jaxuvms.studies.tasks import TASK_SAMPLE_VALUES, TasksConfig

VERDICTS = {True: "reproduced", False: "NOT reproduced", None: "not assessed",
            "partly": "partly reproduced"}  # a finding's ``reproduced``


def add_reproduce_parser(sub):
    """Register ``jaxuvms reproduce`` on the CLI's subparsers."""
    duration = number(0, DURATION_MAX, low_open=True, unit="s")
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
    rep.add_argument("--resume", action="store_true",
                     help="continue an interrupted run in OUT: the stages it saved "
                          "(OUT/pieces) are read back, the others run; refused, naming what "
                          "differs, when OUT holds a run of other options (OUT/manifest.json)")
    rep.set_defaults(func=cmd_reproduce)


def cmd_reproduce(args) -> int:
    set_precision(args.dtype)
    itemsize = jnp.dtype(args.dtype).itemsize
    config = validated(JointTaskConfig(duration=args.duration, dt=args.dt,
                                       controllers=tuple(args.controllers),
                                       gains_file=args.gains))
    nbytes = config.sample_bytes(config.n_runs, JOINT_SAMPLE_VALUES, itemsize)
    sizes = f"--duration {config.duration:g}"
    if args.gains:
        try:
            load_gains(args.gains)  # refuse a bad file before the runs start
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    tasks_config = None
    if not args.no_tasks:
        tasks_config = validated(TasksConfig(duration=args.tasks_duration, dt=args.dt))
        nbytes += tasks_config.sample_bytes(tasks_config.n_runs, TASK_SAMPLE_VALUES, itemsize)
        sizes += f" --tasks-duration {tasks_config.duration:g}"
    check_memory(nbytes, sizes)
    out = writable_folder(args.out)
    for sub, skipped in (("bench", args.no_bench), ("tasks", args.no_tasks)):
        if not skipped:
            writable_folder(out / sub)

    dtype = jnp.dtype(args.dtype)
    try:  # a folder of another run is refused before anything compiles
        store = reproduce_store(out, config, tasks_config, not args.no_bench, dtype, args.resume)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    result = run_reproduce(config, tasks_config, bench=not args.no_bench, dtype=dtype,
                           store=store)
    written = write_reproduce_report(result, out)
    joint = result["joint_task"]
    for r in joint["runs"]:
        state = f"diverged at {r['diverged_at_s']:.3f} s" if r["diverged"] else "stable"
        print(f"{r['label']:>12} {r['mismatch']:>8}: total ISE {r['ise'].sum():.3e}, joint ISE "
              f"{r['ise'][6:].sum():.3e}, {state}")
    for mismatch, findings in joint["findings"].items():
        for f in findings:
            print(f"  [{mismatch}] {f['finding']}: {VERDICTS[f['reproduced']]} ({f['evidence']})")
    if result["bench"] is not None:
        print("  Chapter 5 bench (simulated): see bench/bench_report.md")
    if result["tasks"] is not None:
        for mismatch, items in result["tasks"]["assessment"].items():
            for a in items:
                print(f"  [tasks, {mismatch}] {a['criterion']}: {CRITERION_VERDICTS[a['met']]} "
                      f"({a['evidence']})")
    for path in written:
        print(f"  wrote {path}")
    return 0
