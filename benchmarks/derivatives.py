#!/usr/bin/env python
"""Cost of the model's derivatives: forward vs gradient for three derivative strategies.

    python benchmarks/derivatives.py [--batches 8 256] [--loop-batches 8 64] [--out FILE.json]

What costs a closed-loop gradient is differentiating the plant's forward dynamics and the
controllers' nominal model (``dynamics.nominal.nominal_torque``). Both evaluate in the scalar
recursive form; their derivatives are ``custom_jvp`` rules. This benchmark times, vmapped over
B members in float64, a ``lax.scan`` of ``R`` evaluations fed back through the state (so they
are not hoisted), its forward pass and its gradient with respect to every state input, with
each of these derivative strategies:

  ``rule`` (the library's): forward dynamics by ``M^-1 (d tau - dID)`` with forward mode
      through ``body_terms.generalized_torque`` (body Jacobians, matrix-vector products); the
      nominal torque by forward mode through the same function.
  ``full_matrix`` (the library's before 2026-12-16): forward mode through the Jacobian path
      that forms the 9x9 matrices, ``cholesky_solve(M, tau - h)`` and ``M a + C y + ...``.
  ``scalar`` (nominal torque only): JAX's own reverse mode through the scalar form.

Reported per strategy and batch: microseconds per member-evaluation forward and gradient,
their ratio, and the compile time of each. Then, for the --loop-batches, the closed loop whose
gradient tuning takes (``closed_loop.measure_reverse``: DL_SMOOTH, 100 steps, decimation 10,
checkpointed, d mean total ISE / d gains) with the library's rules. Results go to --out
(default benchmarks/results/derivatives.json) with the command as run and the machine
(``harness.machine``), rewritten after every measurement.
"""

from __future__ import annotations

import argparse
import os
import time

import harness
import jax
import numpy as np

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

from closed_loop import measure_reverse  # noqa: E402
from jaxuvms.control import nominal_model, scenario_plant  # noqa: E402
# ``nominal._torque`` is private: the "scalar" strategy times JAX's own reverse mode through
# the scalar form beneath the public ``nominal_torque``'s derivative rule (no public path)
from jaxuvms.dynamics import dynamics, nominal, recursive  # noqa: E402
from jaxuvms.dynamics.spatial import cholesky_solve  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
REPEATS = 20  # evaluations per scan


@jax.custom_jvp
def _xi_dot_full_matrix(p, zeta, xi, tau):
    return recursive.forward_dynamics(p, zeta, xi, tau)


@_xi_dot_full_matrix.defjvp
def _xi_dot_full_matrix_jvp(primals, tangents):
    def reference(p, zeta, xi, tau):
        mass, bias = dynamics.mass_matrix_and_bias(p, zeta, xi)
        return cholesky_solve(mass, tau - bias)
    return _xi_dot_full_matrix(*primals), jax.jvp(reference, primals, tangents)[1]


@jax.custom_jvp
def _torque_full_matrix(p, zeta, xi, y, a):
    return nominal.nominal_torque(p, zeta, xi, y, a)


@_torque_full_matrix.defjvp
def _torque_full_matrix_jvp(primals, tangents):
    def reference(p, zeta, xi, y, a):
        return (dynamics.mass_matrix(p, zeta) @ a + dynamics.coriolis_matrix(p, zeta, xi) @ y
                + dynamics.damping(p, zeta, xi) + dynamics.restoring(p, zeta)
                + dynamics.current_forces(p, zeta, xi))
    return _torque_full_matrix(*primals), jax.jvp(reference, primals, tangents)[1]


def _torque_scalar(p, zeta, xi, y, a):
    e = recursive.entries
    return jnp.stack(nominal._torque(p, e(zeta), e(xi), e(y), e(a)), -1)


CASES = {
    "forward_dynamics": {"rule": recursive.forward_dynamics, "full_matrix": _xi_dot_full_matrix},
    "nominal_torque": {"rule": nominal.nominal_torque, "full_matrix": _torque_full_matrix,
                       "scalar": _torque_scalar},
}


def _loss(case, fn):
    """Sum of squares after REPEATS evaluations, each fed back into the next one's state. The
    plant's parameters are one per member (as in an ensemble), the nominal model is shared
    (as the closed loop passes it)."""
    batched = case == "forward_dynamics"

    def one(p, zeta, xi, u):
        def body(acc, _):
            if case == "forward_dynamics":
                out = fn(p, zeta + 1e-3 * acc, xi, u)
            else:
                out = fn(p, zeta + 1e-3 * acc, xi, xi, u)
            return acc + out, None
        return jax.lax.scan(body, jnp.zeros(9, zeta.dtype), None, length=REPEATS)[0]

    def loss(zeta, xi, u, members):
        return jnp.sum(jax.vmap(one, (0 if batched else None, 0, 0, 0))(members, zeta, xi, u)
                       ** 2)
    return loss


def measure(case, batch, rounds=7, seed=0):
    """Every strategy of ``case`` at ``batch``: compile all, then time them in ``rounds``
    interleaved rounds (best of the rounds), so that a slow spell of this shared machine
    does not fall on one strategy only."""
    rng = np.random.default_rng(seed)
    plant = scenario_plant("default", jnp.float64)
    p = plant if case == "forward_dynamics" else nominal_model(plant)
    zeta, xi = (jnp.asarray(rng.normal(0.0, 0.3, (batch, 9))) for _ in range(2))
    u = jnp.asarray(rng.normal(0.0, 20.0 if case == "forward_dynamics" else 2.0, (batch, 9)))
    if case == "forward_dynamics":  # one parameter set per member, as in an ensemble
        p = jax.tree_util.tree_map(lambda x: jnp.asarray(np.broadcast_to(x, (batch,) + x.shape)),
                                   p)
    args = (zeta, xi, u, p)
    out, compiled = {}, {}
    for strategy, fn in CASES[case].items():
        loss = _loss(case, fn)
        out[strategy] = {"case": case, "strategy": strategy, "batch": batch,
                         "evaluations": REPEATS, "rounds": rounds}
        for name, f in (("forward", jax.jit(loss)),
                        ("gradient", jax.jit(jax.grad(loss, (0, 1, 2))))):
            start = time.perf_counter()
            compiled[strategy, name] = f.lower(*args).compile()
            out[strategy][f"{name}_compile_s"] = time.perf_counter() - start
            jax.block_until_ready(compiled[strategy, name](*args))
    best = harness.interleaved({key: lambda f=f: jax.block_until_ready(f(*args))
                                for key, f in compiled.items()}, rounds,
                               warmup_calls=0)["best_s"]  # each ran once after its compile
    for (strategy, name), seconds in best.items():
        out[strategy][f"{name}_us"] = 1e6 * seconds / (batch * REPEATS)
    for r in out.values():
        r["gradient_over_forward"] = r["gradient_us"] / r["forward_us"]
        r["load_average"] = os.getloadavg()
    return list(out.values())


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[8, 256])
    ap.add_argument("--loop-batches", type=int, nargs="+", default=[8, 64],
                    help="batches of the closed-loop gradient")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "derivatives.json"))
    args = ap.parse_args(argv)
    results = harness.Results(args.out, __file__, argv, runs=[], closed_loop=[])
    print("[machine]", harness.describe(results["machine"]), flush=True)

    for batch in args.batches:
        for case in CASES:
            for r in measure(case, batch):
                results.add("runs", r)
                print(f"{case:16s} {r['strategy']:11s} B={batch:4d}: forward "
                      f"{r['forward_us']:7.2f} us, gradient {r['gradient_us']:7.2f} us "
                      f"({r['gradient_over_forward']:5.1f}x); compile "
                      f"{r['forward_compile_s']:.1f} / {r['gradient_compile_s']:.1f} s", flush=True)
    for batch in args.loop_batches:
        r = measure_reverse(batch, 100, 10, True)
        results.add("closed_loop", r)
        print(f"closed loop DL_SMOOTH B={batch:4d} T=100 checkpointed: forward "
              f"{r['forward_s']:.3f} s, gradient {r['gradient_s']:.3f} s "
              f"({r['gradient_over_forward']:.1f}x); compile {r['forward_compile_s']:.0f} / "
              f"{r['gradient_compile_s']:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
