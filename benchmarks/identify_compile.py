"""Where the compile time of the bench fit goes (issue 20: a bench recovery test small enough
for the default suite).

In one process, cold (``jax.clear_caches()`` before each program, no persistent cache), on the
default suite's bench recovery problem (tests/identify/test_identify_bench.py): a synthetic
steps log of ``--seconds`` s (``identification.bench.synthetic_log``), one replayed segment,
the unknowns ``--fields`` (4 per field), position and speed residuals. Each program's trace,
lowering and XLA compile time, HLO instruction counts before and after XLA's passes, XLA's
temp memory and, once compiled, its best run time (and ``synthetic_log_s``: the wall time of
making the log, its program's compilation included, as the test does):

  ``residual``            the residual alone (``jax.jit(residual_function(...))``)
  ``jacobian``            its Jacobian alone (``jax.jit(jax.jacfwd(residual))``)
  ``residual_and_jacobian``  both as one program (``fit.compiled``: what ``fit.least_squares``
                          compiles; the residual is ``jacfwd``'s primal pass)
  ``all_channels``        position, speed and load without derivatives (``sampled`` on every
                          channel: ``model_outputs``' program, which the recovery test's
                          synthetic log once used)
  ``tick``                one 1 ms ``bench_arm.bench_step`` alone
  ``tick_pushforward``    its pushforward along p tangents of the unknowns (``jax.jacfwd``)
  ``mass_matrix_and_bias``  ``dynamics.chain.mass_matrix_and_bias`` of the arm alone

    python benchmarks/identify_compile.py [--seconds 1.5]
        [--fields static_friction compliance_slope] [--programs NAME ...] [--rounds 3]
        [--xla-option NAME=VALUE ...] [--out FILE]

``--xla-option`` passes XLA options to every program's compilation (e.g.
``xla_cpu_use_fusion_emitters=false``, a diagnosis, not a setting of the library). Writes
benchmarks/results/identify_compile.json (``harness.Results``), rewritten after every program.
"""

from __future__ import annotations

import argparse
import os
import time

import harness
import jax
import jax.numpy as jnp
import numpy as np
from compile_time import staged

jax.config.update("jax_enable_x64", True)

from jaxuvms.dynamics import bench_arm, chain  # noqa: E402
from jaxuvms.dynamics.bench_arm import BenchState, ServoInput  # noqa: E402
from jaxuvms.studies.identification import bench as ib  # noqa: E402
from jaxuvms.studies.identification.fit import compiled  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
CHANNELS = ("position", "velocity")
PROGRAMS = ("residual", "jacobian", "residual_and_jacobian", "all_channels", "tick",
            "tick_pushforward", "mass_matrix_and_bias")


def problem(seconds: float, fields):
    """``(programs, args)``: name -> function and its arguments, on the recovery test's
    problem (the truth: the seed with static friction 1.3x, compliance slope 64; the fit's
    start: the seed's values of ``fields``, the truth's otherwise)."""
    seed = bench_arm.seed_bench()
    truth = bench_arm.updated(seed, static_friction=np.asarray(seed.static_friction) * 1.3,
                              compliance_slope=(64.0,) * 4)
    start = bench_arm.updated(truth, **{f: getattr(seed, f) for f in fields})
    t0 = time.perf_counter()
    log = ib.synthetic_log(truth, seconds, fields, CHANNELS)  # compiles residual_and_jacobian
    synthetic_s = time.perf_counter() - t0
    replay = ib.make_replay(log, CHANNELS, None, start.link_mass.dtype)
    items = ib.unknowns(start, fields)
    residual = ib.residual_function(ib.places(items), CHANNELS)
    reference = ib.references(start, items)
    theta = jnp.zeros(len(items))
    state = BenchState(replay.q0[0], replay.dq0[0])
    servo = ServoInput(replay.goal[1], replay.torque_limit[1], replay.moving_speed)

    def tick(theta, reference, start, state, servo):
        return bench_arm.bench_step(ib.apply(start, items, theta, reference), state, servo,
                                    ib.TICK_S)

    def tick_pushforward(theta, reference, start, state, servo):
        return jax.jacfwd(tick)(theta, reference, start, state, servo)

    def arm(theta, reference, start, state):
        params = ib.apply(start, items, theta, reference)
        return chain.mass_matrix_and_bias(bench_arm.arm_model(params), state.q, state.dq)

    full = (theta, reference, start, replay)
    return {
        "residual": (residual, full),
        "jacobian": (jax.jacfwd(residual), full),
        "residual_and_jacobian": (compiled(residual), full),
        "all_channels": (lambda p, r: ib.sampled(p, r, ib.CHANNELS), (start, replay)),
        "tick": (tick, (theta, reference, start, state, servo)),
        "tick_pushforward": (tick_pushforward, (theta, reference, start, state, servo)),
        "mass_matrix_and_bias": (arm, (theta, reference, start, state)),
    }, {"cycles": int(log.t.size), "ticks": int(replay.command.shape[1]),
        "unknowns": len(items), "residuals": int(replay.measured.size),
        "synthetic_log_s": synthetic_s}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=1.5)
    ap.add_argument("--fields", nargs="+", default=["static_friction", "compliance_slope"],
                    choices=ib.FITTABLE)
    ap.add_argument("--programs", nargs="+", default=list(PROGRAMS), choices=PROGRAMS)
    ap.add_argument("--rounds", type=int, default=3, help="runs timed per program (best kept)")
    ap.add_argument("--xla-option", action="append", default=[], metavar="NAME=VALUE",
                    help="an XLA compiler option for every program measured (repeatable)")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "identify_compile.json"))
    args = ap.parse_args(argv)
    options = harness.xla_options(args.xla_option, ap.error)
    if args.rounds < 1:
        ap.error(f"--rounds: must be >= 1, got {args.rounds}")
    programs, size = problem(args.seconds, tuple(args.fields))
    res = harness.Results(args.out, "identify_compile.py", argv, programs=[],
                          problem={"seconds": args.seconds, "fields": args.fields, **size},
                          xla_options=options)
    print(harness.describe(res["machine"]), size, flush=True)
    for name in args.programs:
        fn, fn_args = programs[name]
        exe, rec = staged(fn, *fn_args, options=options)
        run = harness.timed(lambda e=exe, a=fn_args: jax.block_until_ready(e(*a)),
                            max_rep=args.rounds)
        rec.update(program=name, run=run, loadavg=list(os.getloadavg()))
        res.add("programs", rec)
        print(f"{name:22s}: trace {rec['trace_s']:5.2f} s, lower {rec['lower_s']:5.2f} s, XLA "
              f"{rec['compile_s']:6.2f} s, HLO {rec['hlo_instructions_unoptimised']} -> "
              f"{rec['hlo_instructions_optimised']} instructions; run {run['best_s']:.4f} s; "
              f"load {rec['loadavg'][0]:.1f}", flush=True)


if __name__ == "__main__":
    main()
