"""Tracing time of the closed loops and their gradients under two settings of Python's collector.

Issue 18, item 2: JAX's tracing is paid on every run, the persistent compilation cache's hits
included (the cache is keyed on the traced program). In one process, per controller, the
forward closed loop (total ISE per member) and its checkpointed gradient with respect to the
gains (``compile_time.programs``: the joint task, the default mismatch, B members, vmapped),
and the forward closed loop of the first member alone without ``vmap`` (``unbatched``: what
batching adds to the trace), are traced
and lowered (``jax.jit(f).trace(...).lower()``, no XLA compile), after ``jax.clear_caches()``
and a full collection, under the collector's thresholds in force when the script started
(``default``: ``harness.GIVEN_GC_THRESHOLDS``, CPython's own unless set) and under the
commands' (``relaxed``: ``jaxuvms.cli.python_gc.THRESHOLDS``), in interleaved rounds (default,
relaxed, default, ...). Each record has the seconds of trace and lowering, the jaxpr's
equations (sub-jaxprs included), the collector's passes per generation during the trace
(``gc.get_stats``), and what a full collection right after it finds unreachable (the cyclic
garbage a setting left behind) with the process's resident memory before and after that
collection.

    python benchmarks/trace_time.py [--controllers NN DL BS] [--batch 1] [--horizon 250]
        [--decimation 50] [--rounds 3] [--out FILE]

Writes benchmarks/results/trace_time.json (``harness.Results``), rewritten after every record.
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import time

import compile_time
import harness
import jax
import jax.numpy as jnp

from jaxuvms.cli import python_gc
from jaxuvms.control import CONTROLLERS, closed_loop
from jaxuvms.control.references import joint_task_initial_zeta
from jaxuvms.dynamics import State

HERE = os.path.dirname(os.path.abspath(__file__))


def _rss_mib() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def equations(jaxpr) -> int:
    """Equations of a jaxpr, those of its sub-jaxprs (scan and loop bodies, ...) included."""
    n = 0
    for eqn in jaxpr.eqns:
        n += 1
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                inner = getattr(sub, "jaxpr", sub)  # a ClosedJaxpr's jaxpr, or a Jaxpr
                if hasattr(inner, "eqns"):
                    n += equations(inner)
    return n


def _passes() -> list:
    return [s["collections"] for s in gc.get_stats()]


def trace_once(fn, args, thresholds) -> dict:
    """Trace and lower ``fn(*args)`` cold under the collector's ``thresholds``."""
    jax.clear_caches()
    gc.collect()
    with python_gc.relaxed(thresholds):
        passes0 = _passes()
        t0 = time.perf_counter()
        traced = jax.jit(fn).trace(*args)
        t1 = time.perf_counter()
        lowered = traced.lower()
        t2 = time.perf_counter()
        passes = [b - a for a, b in zip(passes0, _passes())]
    rss = _rss_mib()
    unreachable = gc.collect()
    rec = {"trace_s": t1 - t0, "lower_s": t2 - t1, "jaxpr_equations": equations(traced.jaxpr.jaxpr),
           "passes_per_generation": passes, "unreachable_after": unreachable,
           "rss_mib_before_collect": rss, "rss_mib_after_collect": _rss_mib()}
    del traced, lowered
    return rec


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", nargs="+", default=["NN", "DL", "BS"],
                    choices=sorted(CONTROLLERS))
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--horizon", type=int, default=250)
    ap.add_argument("--decimation", type=int, default=50)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "trace_time.json"))
    args = ap.parse_args(argv)
    if args.batch < 1:
        ap.error(f"--batch: >= 1, got {args.batch}")
    if args.horizon < 1 or args.horizon % args.decimation:
        ap.error(f"--horizon: a positive multiple of --decimation {args.decimation}, "
                 f"got {args.horizon}")
    if args.rounds < 1:
        ap.error(f"--rounds: >= 1, got {args.rounds}")
    settings = {"default": harness.GIVEN_GC_THRESHOLDS, "relaxed": python_gc.THRESHOLDS}
    res = harness.Results(args.out, "trace_time.py", argv, settings=settings, loops=[],
                          batch=args.batch, horizon=args.horizon, decimation=args.decimation)
    print(harness.describe(res["machine"]), f"thresholds {settings}", flush=True)
    for name in args.controllers:
        controller = CONTROLLERS[name]
        nominal, plants = compile_time.models("generic", args.batch)
        params = controller.default_params()
        forward, gradient = compile_time.programs(controller, nominal, args.horizon,
                                                  args.decimation)
        state0 = State(joint_task_initial_zeta(), jnp.zeros(9))

        def unbatched(params, plant, c=controller, nominal=nominal):
            return jnp.sum(closed_loop(c, params, nominal, plant, state0, args.horizon,
                                       compile_time.DT, decimation=args.decimation).metrics.ise)

        first = jax.tree_util.tree_map(lambda a: a[0], plants)
        for program, fn, data in (("forward", forward, plants),
                                  ("forward_unbatched", unbatched, first),
                                  ("gradient", gradient, plants)):
            rec = {"controller": name, "program": program,
                   "rounds": {s: [] for s in settings}}
            for _ in range(args.rounds):
                for setting, thresholds in settings.items():
                    rec["rounds"][setting].append(trace_once(fn, (params, data), thresholds))
            for setting in settings:
                rec[f"{setting}_median_trace_s"] = statistics.median(
                    r["trace_s"] for r in rec["rounds"][setting])
                rec[f"{setting}_median_lower_s"] = statistics.median(
                    r["lower_s"] for r in rec["rounds"][setting])
            rec["rounds_relaxed_faster"] = sum(
                r["trace_s"] < d["trace_s"]
                for d, r in zip(rec["rounds"]["default"], rec["rounds"]["relaxed"]))
            rec["loadavg"] = list(os.getloadavg())
            res.add("loops", rec)
            last = {s: rec["rounds"][s][-1] for s in settings}
            print(f"{name:3s} {program:17s}: trace {rec['default_median_trace_s']:.2f} s default "
                  f"-> {rec['relaxed_median_trace_s']:.2f} s relaxed "
                  f"({rec['rounds_relaxed_faster']} of {args.rounds} rounds faster); lower "
                  f"{rec['default_median_lower_s']:.2f} -> {rec['relaxed_median_lower_s']:.2f} "
                  f"s; passes {last['default']['passes_per_generation']} -> "
                  f"{last['relaxed']['passes_per_generation']}; unreachable after "
                  f"{last['default']['unreachable_after']} -> "
                  f"{last['relaxed']['unreachable_after']}; "
                  f"{rec['rounds']['default'][0]['jaxpr_equations']} equations; load "
                  f"{rec['loadavg'][0]:.1f}", flush=True)


if __name__ == "__main__":
    main()
