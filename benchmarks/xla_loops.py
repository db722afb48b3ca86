#!/usr/bin/env python
"""One kernel per loop against XLA's default: the closed loops with and without the commands'
``--loops one-kernel`` (``jaxuvms.cli.xla_cpu``), in one run.

    python benchmarks/xla_loops.py [--controllers BS NN DL] [--batches 1 64 1024]
        [--horizon 500] [--threads 2048] [--gradient NN DL] [--gradient-horizon 250]
        [--rounds 5] [--scheduled] [--no-fusion-emitters] [--out FILE]

Worker processes of this script, identical but for ``XLA_FLAGS``: ``one_kernel`` with the
commands' option (``xla_cpu.ONE_KERNEL``: ``xla_cpu_small_while_loop_byte_threshold`` at
``xla_cpu.THRESHOLD``, every rollout's ``while`` loop compiled as one kernel, and LLVM's machine
scheduler off), ``xla_default`` with the threshold at 1024 bytes, XLA's own default (the thunk
runtime's one call per fused kernel), and with ``--scheduled`` a third, ``one_kernel_scheduled``:
the loops one kernel with LLVM's machine scheduler on, i.e. what switching the scheduler off
costs or saves; with ``--no-fusion-emitters`` another, ``one_kernel_no_fusion_emitters``: the
commands' option and XLA's ``--xla_cpu_use_fusion_emitters=false`` (its older emitters, which
compile faster). Each compiles, cold (``jax.clear_caches()``), every
program of ``compile_time.programs`` on the seed's ``UVMSParams`` (what the commands run),
records its compile time (trace, lowering and XLA together) and checks its result against the
other worker's; then both are timed in interleaved rounds (``harness.interleaved``), one call
per worker and round:

- ``forward``: the forward closed loop (total ISE per member), per controller and batch;
- ``threads``: DL on ``--threads`` members as two Python threads running half each at once
  (``run_sweep(workers=2)``'s layout, the closed-loop yardstick's);
- ``gradient``: the checkpointed gradient of the mean total ISE with respect to the gains at
  B = 1 (``--gradient``'s controllers, ``--gradient-horizon`` steps), beside the forward pass
  of the same horizon, so the gradient's cost over the forward is measured in both workers.

The driver (this process) pins nothing; run it under ``taskset`` for one core. Writes
benchmarks/results/xla_loops.json (``harness.Results``), rewritten after every record.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor

import harness

HERE = os.path.dirname(os.path.abspath(__file__))
DECIMATION = 50
BASELINE = "xla_default"
NO_FUSION_EMITTERS = "--xla_cpu_use_fusion_emitters=false"  # XLA (JAX 0.10): the older emitters


def _configs(args) -> list[tuple]:
    """``(kind, controller, batch, n_steps)`` of every program, in the order measured."""
    out = [("forward", c, b, args.horizon) for c in args.controllers for b in args.batches]
    if args.threads:
        out.append(("threads", "DL", args.threads, args.horizon))
    for c in args.gradient:
        out += [("forward", c, 1, args.gradient_horizon),
                ("gradient", c, 1, args.gradient_horizon)]
    return out


def worker(args):
    """``--worker``: compile every configuration (one JSON line each: compile seconds and a
    checksum of the result), print ``ready``, then for each line ``k`` on stdin run
    configuration ``k`` once and print its wall time in seconds."""
    import compile_time
    import jax
    import jax.numpy as jnp

    from jaxuvms.control import CONTROLLERS

    runs = []
    pool = ThreadPoolExecutor(2)
    for kind, name, batch, n_steps in _configs(args):
        controller = CONTROLLERS[name]
        members = batch // 2 if kind == "threads" else batch
        nominal, plants = compile_time.models("params", members)
        params = controller.default_params()
        forward, gradient = compile_time.programs(controller, nominal, n_steps, DECIMATION)
        jax.clear_caches()
        t0 = time.perf_counter()
        exe = jax.jit(gradient if kind == "gradient" else forward).lower(params, plants).compile()
        compile_s = time.perf_counter() - t0
        out = jax.block_until_ready(exe(params, plants))
        checksum = float(sum(jnp.sum(jnp.abs(leaf)) for leaf in jax.tree.leaves(out)))
        print(json.dumps({"compile_s": compile_s, "checksum": checksum}), flush=True)
        if kind == "threads":
            def run(exe=exe, params=params, plants=plants):
                halves = [pool.submit(lambda: jax.block_until_ready(exe(params, plants)))
                          for _ in range(2)]
                for h in halves:
                    h.result()
        else:
            def run(exe=exe, params=params, plants=plants):
                jax.block_until_ready(exe(params, plants))
        runs.append(run)
    print("ready", flush=True)
    for line in sys.stdin:
        run = runs[int(line)]
        t0 = time.perf_counter()
        run()
        print(time.perf_counter() - t0, flush=True)


def _environment(variant: str) -> dict:
    """This process's environment with the variant's ``XLA_FLAGS``: the flags this script was
    started with and the variant's backend options (``JAXUVMS_XLA_LOOPS=xla-default``, so that
    ``harness`` adds nothing)."""
    from jaxuvms.cli import xla_cpu

    given = harness.GIVEN_XLA_FLAGS
    extra = {"one_kernel": None,
             "one_kernel_scheduled": f"{xla_cpu.SCHEDULER}=true",
             "one_kernel_no_fusion_emitters": None,
             BASELINE: f"{xla_cpu.OPTION}=1024"}[variant]
    if extra is not None:
        given = f"{given} --xla_backend_extra_options={extra}".strip()
    if variant == "one_kernel_no_fusion_emitters":
        given = f"{given} {NO_FUSION_EMITTERS}".strip()
    flags = xla_cpu.with_small_loops(given) if variant != BASELINE else given
    return dict(os.environ, XLA_FLAGS=flags, **{xla_cpu.ENV: "xla-default"})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", nargs="+", default=["BS", "NN", "DL"])
    ap.add_argument("--batches", nargs="+", type=int, default=[1, 64, 1024])
    ap.add_argument("--horizon", type=int, default=500, help="steps of the forward loops")
    ap.add_argument("--threads", type=int, default=2048, metavar="B",
                    help="DL on B members as two threads of B/2 (0: skip)")
    ap.add_argument("--gradient", nargs="*", default=["NN", "DL"], metavar="CONTROLLER",
                    help="controllers whose checkpointed gradient is measured at B = 1")
    ap.add_argument("--gradient-horizon", type=int, default=250)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--scheduled", action="store_true",
                    help="also time the loops one kernel with LLVM's machine scheduler on")
    ap.add_argument("--no-fusion-emitters", action="store_true",
                    help=f"also time the loops one kernel with {NO_FUSION_EMITTERS}")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "xla_loops.json"))
    args = ap.parse_args(argv)
    for name in ("horizon", "gradient_horizon"):
        if getattr(args, name) < 1 or getattr(args, name) % DECIMATION:
            ap.error(f"--{name.replace('_', '-')}: a positive multiple of {DECIMATION}")
    if min(args.batches) < 1 or args.threads < 0 or args.threads % 2:
        ap.error("--batches: each >= 1; --threads: an even number >= 0")
    if args.worker:
        return worker(args)
    if "--xla_backend_extra_options" in harness.GIVEN_XLA_FLAGS:
        ap.error("XLA_FLAGS sets --xla_backend_extra_options: this script sets it per worker")
    argv = list(sys.argv[1:] if argv is None else argv)
    variants = ("one_kernel",) + (("one_kernel_scheduled",) if args.scheduled else ()) + (
        ("one_kernel_no_fusion_emitters",) if args.no_fusion_emitters else ()) + (BASELINE,)
    configs = _configs(args)
    res = harness.Results(args.out, "xla_loops.py", argv, programs=[], worker_xla_flags={})
    print(harness.describe(res["machine"]), flush=True)
    workers, compiled = {}, {}
    for variant in variants:  # one after the other, so that their compile times are apart
        env = _environment(variant)
        res["worker_xla_flags"][variant] = env["XLA_FLAGS"]
        workers[variant] = harness.Worker(variant, __file__, argv, env)
        compiled[variant] = [json.loads(line) for line in workers[variant].lines()]
        for (kind, name, batch, n_steps), rec in zip(configs, compiled[variant]):
            print(f"{variant}: {kind} {name} B={batch} T={n_steps} compiled in "
                  f"{rec['compile_s']:.1f} s", flush=True)
        res.save()

    forward_us = {}
    for k, (kind, name, batch, n_steps) in enumerate(configs):
        r = harness.interleaved({v: (lambda w=workers[v]: w.ask(k)) for v in variants},
                                rounds=args.rounds, self_timed=True)
        per = batch * n_steps
        checksums = {v: compiled[v][k]["checksum"] for v in variants}
        rec = {"kind": kind, "controller": name, "batch": batch, "n_steps": n_steps,
               "timing": r, "loadavg": list(os.getloadavg()), "checksums": checksums,
               "checksum_relative_difference": max(abs(c / checksums[BASELINE] - 1.0)
                                                   for c in checksums.values()),
               "compile_s": {v: compiled[v][k]["compile_s"] for v in variants},
               "median_us_per_member_step": {v: r["median_s"][v] / per * 1e6 for v in variants},
               "rounds_one_kernel_faster": harness.rounds_faster(r, "one_kernel", BASELINE)}
        us = rec["median_us_per_member_step"]
        rec["xla_default_over_one_kernel"] = us[BASELINE] / us["one_kernel"]
        if kind == "forward":
            forward_us[(name, n_steps)] = us
        if kind == "gradient" and (name, n_steps) in forward_us:
            rec["gradient_over_forward"] = {v: us[v] / forward_us[(name, n_steps)][v]
                                            for v in variants}
        line = (f"{kind:8s} {name:3s} B={batch:4d} T={n_steps:4d}: us per member-step one "
                f"kernel {us['one_kernel']:8.2f}, XLA default {us[BASELINE]:8.2f} "
                f"({rec['xla_default_over_one_kernel']:.2f}x), one kernel faster in "
                f"{rec['rounds_one_kernel_faster']}/{args.rounds} rounds; compile "
                f"{rec['compile_s']['one_kernel']:.1f} / {rec['compile_s'][BASELINE]:.1f} s")
        if "gradient_over_forward" in rec:
            g = rec["gradient_over_forward"]
            line += f"; over the forward {g['one_kernel']:.2f}x / {g[BASELINE]:.2f}x"
        if args.scheduled:
            rec["rounds_unscheduled_faster"] = harness.rounds_faster(
                r, "one_kernel", "one_kernel_scheduled")
            line += (f"; scheduler on {us['one_kernel_scheduled']:.2f} us (off faster in "
                     f"{rec['rounds_unscheduled_faster']}/{args.rounds}), compile "
                     f"{rec['compile_s']['one_kernel_scheduled']:.1f} s")
        if args.no_fusion_emitters:
            v = "one_kernel_no_fusion_emitters"
            rec["rounds_fusion_emitters_faster"] = harness.rounds_faster(r, "one_kernel", v)
            line += (f"; fusion emitters off {us[v]:.2f} us (on faster in "
                     f"{rec['rounds_fusion_emitters_faster']}/{args.rounds}), compile "
                     f"{rec['compile_s'][v]:.1f} s")
        res.add("programs", rec)
        print(f"{line}; results differ by {rec['checksum_relative_difference']:.1e}; load "
              f"{rec['loadavg'][0]:.1f}", flush=True)
    for w in workers.values():
        w.close()


if __name__ == "__main__":
    main()
