"""Where the compile time of a closed loop and of its gradient goes, and what the gradient costs.

Issue 18, items 2 and 5. In one process, cold (``jax.clear_caches()`` before each program, no
persistent cache), on the joint task of Sec. 3.4.2 with SPEC section 7's mismatch and current:

  1. ``plant``: the plant alone, a ``lax.scan`` of 200 RK4 steps at B = 1, on the seed's
     ``UVMSParams`` (path ``params``: ``dynamics.step``, which runs ``dynamics.chain`` on
     ``model.as_model``; until 0dcce62 the seed's own scalar fast path, then named ``fast``) and
     on ``seed_model()`` (path ``generic``: ``dynamics.chain.step``).
  2. ``loops``: per controller, path and batch B (members differing in their plant's masses,
     vmapped): the forward closed loop (``control.closed_loop``, the total ISE per member) and
     the gradient of the members' mean total ISE with respect to the controller's gains
     (``checkpoint=True``, two-level, decimation ``--decimation``), each as trace time, lowering
     time, XLA compile time, HLO instruction count before (``lower().as_text("hlo")``) and after
     XLA's passes (``compile().as_text()``), XLA's temp memory (``memory_analysis()``), at two
     horizons; and the run time of the gradient over the forward's at each horizon (interleaved
     rounds, ``harness.interleaved``), so one sees whether the ratio and the memory stay flat
     in the horizon. At the first horizon, on request, the same gradient not checkpointed
     (``--plain-gradient``) and checkpointed per sample only (``--sample-gradient``,
     ``checkpoint="sample"``), timed in the same rounds.

    python benchmarks/compile_time.py [--controllers DL NN] [--paths params generic]
        [--batches 1 64] [--horizons 500 2000] [--decimation 50] [--rounds 3] [--no-plant]
        [--plain-gradient] [--sample-gradient] [--xla-option NAME=VALUE ...]
        [--compare-with DIR] [--out FILE]

``--compare-with DIR`` times only the forward loops (first horizon), this checkout against the
``jaxuvms`` package in DIR (e.g. ``git worktree add /tmp/base <rev>``), each in its own worker
process, in interleaved rounds: a change must not slow the run.

Writes benchmarks/results/compile_time.json (``harness.Results``), rewritten after every record,
with the folder of the ``jaxuvms`` it measured (``package``: a baseline checkout on
``PYTHONPATH`` measures that one).
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time

import harness
import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import jaxuvms  # noqa: E402
from jaxuvms.control import CONTROLLERS, closed_loop  # noqa: E402
from jaxuvms.control.mismatch import nominal_model, with_plant_current  # noqa: E402
from jaxuvms.control.references import joint_task_initial_zeta  # noqa: E402
from jaxuvms.dynamics import State, chain, seed_uvms, step  # noqa: E402
from jaxuvms.dynamics.model import Model, seed_model  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
DT = 1e-3
_INSTRUCTION = re.compile(r"^\s*(ROOT\s+)?%?[\w.\-]+\s*=\s*\S")


def hlo_instructions(text: str) -> int:
    """Instructions (``name = op(...)`` lines) of an HLO module's text."""
    return sum(1 for line in text.splitlines() if _INSTRUCTION.match(line))


def staged(fn, *args, options=None) -> tuple:
    """``(compiled, record)``: ``fn`` jitted, traced, lowered and compiled cold (with XLA's
    per-program ``compiler_options`` ``options``), each stage timed, with the HLO instruction
    counts and XLA's memory analysis."""
    jax.clear_caches()
    jitted = jax.jit(fn)
    t0 = time.perf_counter()
    traced = jitted.trace(*args)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile(compiler_options=options or None)
    t3 = time.perf_counter()
    mem = compiled.memory_analysis()
    rec = {"trace_s": t1 - t0, "lower_s": t2 - t1, "compile_s": t3 - t2, "total_s": t3 - t0,
           "jaxpr_equations": len(traced.jaxpr.eqns),
           "hlo_instructions_unoptimised": hlo_instructions(lowered.as_text(dialect="hlo")),
           "hlo_instructions_optimised": hlo_instructions(compiled.as_text()),
           "temp_bytes": getattr(mem, "temp_size_in_bytes", None),
           "generated_code_bytes": getattr(mem, "generated_code_size_in_bytes", None),
           "flops": harness.xla_cost(compiled).get("flops")}
    return compiled, rec


def models(path: str, batch: int):
    """``(nominal, plants)`` of the joint task's default mismatch: the nominal of the seed (its
    ``UVMSParams`` or ``seed_model()``) and ``batch`` plants with the current, their masses
    scaled by 0.95..1.05 (a leading axis on every parameter)."""
    true = seed_uvms() if path == "params" else seed_model()
    nominal = nominal_model(true, "default")
    plant = with_plant_current(true, "default")
    scale = jnp.linspace(0.95, 1.05, batch) if batch > 1 else jnp.ones(1)
    base = plant.params if path == "generic" else plant

    def member(s):
        return base.replace(mass=base.mass * s)

    batched = jax.vmap(member)(scale)
    return nominal, (Model(plant.structure, batched) if path == "generic" else batched)


def programs(controller, nominal, n_steps, decimation):
    """The forward (total ISE per member) and the gradient (of the members' mean total ISE with
    respect to the gains, checkpointed) of the closed loop."""
    state0 = State(joint_task_initial_zeta(), jnp.zeros(9))

    def total_ise(params, plant, checkpoint):
        out = closed_loop(controller, params, nominal, plant, state0, n_steps, DT,
                          decimation=decimation, checkpoint=checkpoint)
        return jnp.sum(out.metrics.ise)

    def forward(params, plants):
        return jax.vmap(lambda pl: total_ise(params, pl, False))(plants)

    def gradient(params, plants, checkpoint=True):
        return jax.grad(lambda g: jnp.mean(jax.vmap(
            lambda pl: total_ise(g, pl, checkpoint))(plants)))(params)

    return forward, gradient


def measure_plant(res, args):
    state = State(joint_task_initial_zeta(), jnp.zeros(9))
    tau = jnp.zeros(9)
    for path, model, fn in (("params", seed_uvms(), step), ("generic", seed_model(), chain.step)):
        def scan(m, s, f=fn):
            return jax.lax.scan(lambda x, _: (f(m, x, tau, DT), None), s, None, length=200)[0]

        _, rec = staged(scan, model, state, options=args.options)
        rec.update(path=path, n_steps=200, batch=1, loadavg=list(os.getloadavg()))
        res.add("plant", rec)
        print(f"plant {path:7s}: trace {rec['trace_s']:5.2f} s, lower {rec['lower_s']:5.2f} s, "
              f"XLA {rec['compile_s']:5.2f} s, HLO {rec['hlo_instructions_unoptimised']} -> "
              f"{rec['hlo_instructions_optimised']} instructions", flush=True)


def measure_loop(res, args, controller, path, batch):
    nominal, plants = models(path, batch)
    params = controller.default_params()
    rec = {"controller": controller.name, "path": path, "batch": batch,
           "decimation": args.decimation, "horizons": []}
    res.add("loops", rec)  # saved again after each horizon
    for n_steps in args.horizons:
        forward, gradient = programs(controller, nominal, n_steps, args.decimation)
        fwd, fwd_rec = staged(forward, params, plants, options=args.options)
        grad, grad_rec = staged(gradient, params, plants, options=args.options)
        check = np.asarray(fwd(params, plants))
        if not np.all(np.isfinite(check)):
            raise SystemExit(f"{controller.name} {path} B={batch}: non-finite ISE {check}")
        calls = {"forward": lambda: jax.block_until_ready(fwd(params, plants)),
                 "gradient": lambda: jax.block_until_ready(grad(params, plants))}
        variants = {}  # the gradient otherwise checkpointed, at the first horizon
        if n_steps == args.horizons[0]:
            variants = {name: mode for name, mode, asked in (
                ("not_checkpointed", False, args.plain_gradient),
                ("sample_checkpointed", "sample", args.sample_gradient)) if asked}
        for name, mode in variants.items():
            exe, variants[name] = staged(lambda g, pl, m=mode: gradient(g, pl, m), params,
                                         plants, options=args.options)
            calls[f"gradient_{name}"] = lambda e=exe: jax.block_until_ready(e(params, plants))
        timing = harness.interleaved(calls, rounds=args.rounds)
        per = batch * n_steps
        h = {"n_steps": n_steps, "forward": fwd_rec, "gradient": grad_rec, "timing": timing,
             "forward_us_per_member_step": timing["median_s"]["forward"] / per * 1e6,
             "gradient_us_per_member_step": timing["median_s"]["gradient"] / per * 1e6,
             "gradient_over_forward": timing["median_s"]["gradient"]
             / timing["median_s"]["forward"],
             "loadavg": list(os.getloadavg())}
        for name, variant in variants.items():
            h[f"gradient_{name}"] = variant
            h[f"{name}_over_forward"] = (timing["median_s"][f"gradient_{name}"]
                                         / timing["median_s"]["forward"])
            print(f"  gradient {name.replace('_', ' ')}: trace {variant['trace_s']:.2f} s, XLA "
                  f"{variant['compile_s']:.2f} s, temp {variant['temp_bytes'] / 2**20:.2f} MiB, "
                  f"{h[f'{name}_over_forward']:.2f}x the forward", flush=True)
        rec["horizons"].append(h)
        res.save()
        print(f"{controller.name:3s} {path:7s} B={batch:3d} T={n_steps:5d}: forward "
              f"trace {fwd_rec['trace_s']:5.2f} lower {fwd_rec['lower_s']:5.2f} XLA "
              f"{fwd_rec['compile_s']:5.2f} s ({fwd_rec['hlo_instructions_unoptimised']} -> "
              f"{fwd_rec['hlo_instructions_optimised']} instr, temp "
              f"{fwd_rec['temp_bytes'] / 2**20:.2f} MiB); gradient trace "
              f"{grad_rec['trace_s']:5.2f} lower {grad_rec['lower_s']:5.2f} XLA "
              f"{grad_rec['compile_s']:5.2f} s ({grad_rec['hlo_instructions_unoptimised']} -> "
              f"{grad_rec['hlo_instructions_optimised']} instr, temp "
              f"{grad_rec['temp_bytes'] / 2**20:.2f} MiB); run "
              f"{h['forward_us_per_member_step']:.2f} / {h['gradient_us_per_member_step']:.2f} "
              f"us per member-step = {h['gradient_over_forward']:.2f}x; load "
              f"{h['loadavg'][0]:.1f}", flush=True)


def _configs(args):
    return [(name, path, batch) for name in args.controllers for path in args.paths
            for batch in args.batches]


def worker(args):
    """``--worker``: compile the forward closed loop of every configuration at the first
    horizon, print ``ready``, then for each line ``k`` on stdin run configuration ``k`` once
    and print its wall time in seconds (``compare`` drives two of them)."""
    runs = []
    for name, path, batch in _configs(args):
        nominal, plants = models(path, batch)
        params = CONTROLLERS[name].default_params()
        forward, _ = programs(CONTROLLERS[name], nominal, args.horizons[0], args.decimation)
        exe = jax.jit(forward).lower(params, plants).compile()
        jax.block_until_ready(exe(params, plants))
        runs.append((exe, params, plants))
    print("ready", flush=True)
    for line in sys.stdin:
        exe, params, plants = runs[int(line)]
        t0 = time.perf_counter()
        jax.block_until_ready(exe(params, plants))
        print(time.perf_counter() - t0, flush=True)


def compare(res, args, argv):
    """``--compare-with DIR``: the forward closed loop's time per member-step of this checkout
    and of the ``jaxuvms`` in DIR (a baseline, e.g. a ``git worktree``), each compiled in its
    own worker process, timed in interleaved rounds (this, baseline, this, ...)."""
    argv = [a for a in (sys.argv[1:] if argv is None else argv)]
    i = argv.index("--compare-with")
    del argv[i:i + 2]
    workers = {}
    for label, path in (("this", None), ("baseline", os.path.abspath(args.compare_with))):
        env = dict(os.environ)
        if path:
            env["PYTHONPATH"] = path + os.pathsep + env.get("PYTHONPATH", "")
        workers[label] = harness.Worker(label, __file__, argv, env)
    for worker_ in workers.values():
        worker_.lines()

    n_steps = args.horizons[0]
    for k, (name, path, batch) in enumerate(_configs(args)):
        r = harness.interleaved({label: (lambda w=w: w.ask(k)) for label, w in workers.items()},
                                rounds=args.rounds, self_timed=True)
        per = batch * n_steps
        rec = {"controller": name, "path": path, "batch": batch, "n_steps": n_steps,
               "timing": r, "loadavg": list(os.getloadavg()),
               **{f"{label}_median_us_per_member_step": r["median_s"][label] / per * 1e6
                  for label in workers}}
        res.add("compare", rec)
        print(f"{name:3s} {path:7s} B={batch:3d}: forward "
              f"{rec['this_median_us_per_member_step']:.2f} (this) vs "
              f"{rec['baseline_median_us_per_member_step']:.2f} (baseline) us per member-step,"
              f" rounds won {r['rounds_won']}, load {rec['loadavg'][0]:.1f}", flush=True)
    for w in workers.values():
        w.close()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", nargs="+", default=["DL", "NN"], choices=sorted(CONTROLLERS))
    ap.add_argument("--paths", nargs="+", default=["params", "generic"],
                    choices=["params", "generic"])
    ap.add_argument("--batches", nargs="+", type=int, default=[1, 64])
    ap.add_argument("--horizons", nargs="+", type=int, default=[500, 2000])
    ap.add_argument("--decimation", type=int, default=50)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--plain-gradient", action="store_true",
                    help="also the gradient without checkpointing, at the first horizon")
    ap.add_argument("--sample-gradient", action="store_true",
                    help="also the gradient checkpointed per sample only (checkpoint='sample'), "
                         "at the first horizon")
    ap.add_argument("--no-plant", action="store_true", help="skip the plant-alone programs")
    ap.add_argument("--xla-option", action="append", default=[], metavar="NAME=VALUE",
                    help="an XLA compiler option for every program measured (repeatable)")
    ap.add_argument("--compare-with", metavar="DIR",
                    help="only time the forward loops against the jaxuvms in DIR (interleaved)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "compile_time.json"))
    args = ap.parse_args(argv)
    args.options = harness.xla_options(args.xla_option, ap.error)
    for n in args.horizons:
        if n < 1 or n % args.decimation:
            ap.error(f"--horizons: each a multiple of --decimation {args.decimation}, got {n}")
    if min(args.batches) < 1:
        ap.error(f"--batches: each >= 1, got {args.batches}")
    if args.worker:
        return worker(args)
    if args.compare_with:
        res = harness.Results(args.out, "compile_time.py", argv, compare=[], dt=DT,
                              baseline=os.path.abspath(args.compare_with))
        print(harness.describe(res["machine"]), flush=True)
        return compare(res, args, argv)
    res = harness.Results(args.out, "compile_time.py", argv, plant=[], loops=[], dt=DT,
                          xla_options=args.options,
                          package=os.path.dirname(os.path.abspath(jaxuvms.__file__)))
    print(harness.describe(res["machine"]), flush=True)
    if not args.no_plant:
        measure_plant(res, args)
    for name in args.controllers:
        for path in args.paths:
            for batch in args.batches:
                measure_loop(res, args, CONTROLLERS[name], path, batch)


if __name__ == "__main__":
    main()
