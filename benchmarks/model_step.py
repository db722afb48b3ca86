"""Cost of the generic dynamics (``jaxuvms.dynamics.chain``) per member-step.

  1. Chains n = 1..7 (a floating vehicle carrying n links; joint axes drawn from the
     coordinate axes and oblique ones, placements and inertias seeded-random; rigid, no water,
     so that Pinocchio computes the same model): the generic RK4 step, a jitted ``lax.scan``
     over a vmapped batch, in microseconds per member-step, and its compile time; beside it
     one ``pin.aba`` call on the same model from Python (``pinocchio_model(structure,
     params)``) and four of them (an RK4 step's dynamics, without the integration).
  2. The seed model in water with a (0.2, 0, 0) m/s current: the RK4 step of ``seed_model()``
     (``chain.step``) beside the seed's ``UVMSParams`` entry point (``jaxuvms.dynamics.step``, as
     benchmarks/step_throughput.py calls it: the same ``chain`` dynamics, the parameters
     converted by ``model.as_model`` inside each step; until 0dcce62 the seed's own scalar fast
     path, ``results/model_step_1core_0dcce62.json``) at batch 1 and 64, step time and compile
     time, timed interleaved, and at batch 64 with the parameters batched over the members too
     (masses and added mass scaled by U(0.95, 1.05), as a sweep's plants; each path's
     parameters split into scalars once before the loop, ``chain.entries``, after
     ``as_model`` for the ``UVMSParams``, as the rollouts do); and XLA's FLOP count per member
     of one vmapped step, of one vmapped mass matrix (for the ``UVMSParams``:
     the Jacobian path's ``dynamics.mass_matrix``) and of one vmapped forward dynamics, both
     paths.

    python benchmarks/model_step.py [--quick] [--batch 64] [--max-n 7] [--out FILE]

On a machine shared with other jobs, ``taskset -c 0 python benchmarks/model_step.py`` runs it on
one core: XLA:CPU runs independent kernels of one program concurrently on its threads, and
on two cores the generic program's time then depends on how they are scheduled (two modes,
about 1.5x apart, from one process to the next; ``benchmarks/README.md``).

Writes benchmarks/results/model_step.json (``harness.Results``).
"""

from __future__ import annotations

import argparse
import os
import re
import time

import harness
import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from jaxuvms.dynamics import (
    State,
    chain,
    forward_dynamics,
    mass_matrix,
    seed_uvms,
    step,
    updated,
)
from jaxuvms.dynamics.model import (
    SEED_STRUCTURE,
    Joint,
    Model,
    as_model,
    Structure,
    model_params,
    seed_model_params,
)

HERE = os.path.dirname(os.path.abspath(__file__))
DT = 1e-3
CURRENT = (0.2, 0.0, 0.0)


def chain_model(n: int, seed: int = 0) -> Model:
    """A floating vehicle (Table 3.1's mass and inertia) with n links of 0.3 m, 2 kg; joint
    axes: half coordinate axes, half oblique; placements seeded-random; rigid (rho = 0)."""
    rng = np.random.default_rng(seed + n)
    axes = []
    for _ in range(n):
        if rng.uniform() < 0.5:
            axes.append(tuple(np.eye(3)[rng.integers(3)]))
        else:
            a = rng.normal(size=3)
            axes.append(tuple(a / np.linalg.norm(a)))
    structure = Structure(f"chain-{n}", "floating", ("vehicle",) + tuple(
        f"link{i + 1}" for i in range(n)), tuple(Joint(f"joint{i + 1}", "revolute", axes[i])
                                                  for i in range(n)),
        tuple(range(n)), ("none",) * (n + 1), (None,) * (n + 1))
    rotations = []
    for _ in range(n):
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        q = q * np.sign(np.diag(r))
        rotations.append(q if np.linalg.det(q) > 0 else -q)
    link_inertia = np.diag([0.0015, 0.016, 0.016])
    params = model_params(
        structure, np.float64,
        mass=[200.0] + [2.0] * n,
        com=[[0.0, 0.0, 0.0]] + [[0.15, 0.0, 0.0]] * n,
        inertia=[np.diag([13.6, 7.2, 13.6])] + [link_inertia] * n,
        joint_position=np.array([[0.0, 0.0, -0.4]] + [[0.3, 0.0, 0.0]] * (n - 1)),
        joint_rotation=np.array(rotations).reshape(n, 3, 3), gravity=9.81)
    return Model(structure, params)


def states(n_dof, batch, seed=0):
    rng = np.random.default_rng(seed)
    zeta = rng.uniform(-0.5, 0.5, (batch, n_dof))
    xi = rng.normal(size=(batch, n_dof)) * 0.3
    tau = rng.normal(size=(batch, n_dof)) * 5.0
    return State(jnp.asarray(zeta), jnp.asarray(xi)), jnp.asarray(tau)


def scan_runner(step_fn, n_steps):
    """(model-or-params, state batch, tau batch) -> state after n_steps of a vmapped step."""
    def run(m, state, tau):
        batched = jax.vmap(lambda s, t: step_fn(m, s, t))
        return jax.lax.scan(lambda s, _: (batched(s, tau), None), state, None,
                            length=n_steps)[0]
    return run


def batched_runner(step_fn, split, n_steps):
    """As ``scan_runner`` with the model's parameters batched over the members too, each
    member's split into scalars once before the loop (``split``), as the rollouts do."""
    def run(m, state, tau):
        m = jax.vmap(split)(m)
        batched = jax.vmap(step_fn)
        return jax.lax.scan(lambda s, _: (batched(m, s, tau), None), state, None,
                            length=n_steps)[0]
    return run


def perturbed_seed(p, batch, seed=0):
    """``batch`` copies of the seed parameters ``p``, masses and added mass scaled by
    U(0.95, 1.05) per member."""
    scale = jnp.asarray(1 + 0.05 * np.random.default_rng(seed).uniform(-1, 1, batch))
    return jax.vmap(lambda s: p.replace(mass=p.mass * s, added_mass=p.added_mass * s))(scale)


def compile_timed(fn, *args):
    t0 = time.perf_counter()
    exe = jax.jit(fn).lower(*args).compile()
    return exe, time.perf_counter() - t0


def generic_step(model, s, t):
    return chain.step(model, s, t, DT)


def params_step(params, s, t):
    return step(params, s, t, DT)


def flops_per_member(fn, model, *batched):
    """XLA's FLOP count of ``fn(model, *members)`` vmapped over ``batched``, per member."""
    vmapped = lambda m, *b: jax.vmap(lambda *x: fn(m, *x))(*b)  # noqa: E731
    cost = harness.xla_cost(jax.jit(vmapped).lower(model, *batched).compile())
    return float(cost["flops"]) / batched[0].shape[0] if "flops" in cost else None


def record_times(rec, timing, member_steps):
    """Both paths' best and median us per member-step of ``harness.interleaved``'s ``timing``
    into ``rec``; returns the line that says them."""
    for name in ("generic", "params"):
        rec[f"{name}_us_per_member_step"] = timing["best_s"][name] / member_steps * 1e6
        rec[f"{name}_median_us_per_member_step"] = timing["median_s"][name] / member_steps * 1e6
    return (f"{rec['generic_us_per_member_step']:8.2f} vs "
            f"{rec['params_us_per_member_step']:8.2f} us/member-step (generic vs UVMSParams, "
            f"best; medians "
            f"{rec['generic_median_us_per_member_step']:.2f} vs "
            f"{rec['params_median_us_per_member_step']:.2f})")


def measure_seed_batched_params(res, args, p):
    """Item 2's batch with the parameters batched over the members, both paths interleaved."""
    batch, n_steps = args.batch, 20 if args.quick else 50
    plants = perturbed_seed(p, batch)
    models = Model(SEED_STRUCTURE, jax.vmap(seed_model_params)(plants))
    state, tau = states(9, batch)
    gen, gen_c = compile_timed(batched_runner(generic_step, chain.entries, n_steps), models,
                               state, tau)
    fast, fast_c = compile_timed(
        batched_runner(params_step, lambda q: chain.entries(as_model(q)), n_steps), plants,
        state, tau)
    agree = float(jnp.max(jnp.abs(gen(models, state, tau).xi - fast(plants, state, tau).xi)))
    r = harness.interleaved({
        "generic": lambda: jax.block_until_ready(gen(models, state, tau)),
        "params": lambda: jax.block_until_ready(fast(plants, state, tau)),
    }, rounds=3 if args.quick else 5)
    per = batch * n_steps
    rec = {"batch": batch, "n_steps": n_steps, "parameters": "batched", "generic_compile_s":
           gen_c, "params_compile_s": fast_c, "max_abs_xi_difference": agree, "timing": r,
           "loadavg": list(os.getloadavg())}
    times = record_times(rec, r, per)
    res.add("seed", rec)
    print(f"seed B={batch}, batched parameters: {times}, compile {gen_c:5.1f} vs {fast_c:5.1f} s, "
          f"|xi diff| {agree:.1e}", flush=True)


def measure_chains(res, args):
    import pinocchio as pin

    from jaxuvms.interop.pinocchio import pinocchio_configuration, pinocchio_model

    n_steps = 20 if args.quick else 50
    for n in range(1, args.max_n + 1):
        model = chain_model(n)
        state, tau = states(model.structure.n_dof, args.batch)
        exe, compile_s = compile_timed(scan_runner(generic_step, n_steps), model, state, tau)
        t = harness.timed(lambda e=exe, m=model, s=state, f=tau: jax.block_until_ready(
            e(m, s, f)), max_rep=3, min_rep=2, warmup=1)
        us = t["best_s"] / (args.batch * n_steps) * 1e6
        pmodel = pinocchio_model(model.structure, model.params)
        data = pmodel.createData()
        q = pinocchio_configuration(np.asarray(state.zeta[0]))
        v, tq = np.asarray(state.xi[0]), np.asarray(tau[0])
        calls = 2000

        def aba_loop(pm=pmodel, d=data, q=q, v=v, tq=tq, calls=calls):
            for _ in range(calls):
                pin.aba(pm, d, q, v, tq)

        ta = harness.timed(aba_loop, max_rep=3, min_rep=2, warmup=1)
        aba_us = ta["best_s"] / calls * 1e6
        rec = {"n": n, "n_dof": model.structure.n_dof, "batch": args.batch, "n_steps": n_steps,
               "generic_rk4_us_per_member_step": us, "generic_compile_s": compile_s,
               "generic_timing": t, "pin_aba_us_per_call": aba_us,
               "pin_4_aba_us": 4 * aba_us, "loadavg": list(os.getloadavg())}
        res.add("chains", rec)
        print(f"n={n}: generic RK4 {us:8.2f} us/member-step (B={args.batch}, compile "
              f"{compile_s:5.1f} s)   pin.aba {aba_us:6.2f} us/call, 4x {4 * aba_us:6.2f} us   "
              f"load {rec['loadavg'][0]:.1f}", flush=True)


def measure_seed(res, args):
    p = updated(seed_uvms(jnp.float64), current=CURRENT)
    model = Model(SEED_STRUCTURE, seed_model_params(p))
    for batch in (1, args.batch):
        n_steps = (200 if args.quick else 500) if batch == 1 else (20 if args.quick else 50)
        state, tau = states(9, batch)
        gen, gen_c = compile_timed(scan_runner(generic_step, n_steps), model, state, tau)
        fast, fast_c = compile_timed(scan_runner(params_step, n_steps), p, state, tau)
        out_g = gen(model, state, tau)
        out_f = fast(p, state, tau)
        agree = float(jnp.max(jnp.abs(out_g.xi - out_f.xi)))
        r = harness.interleaved({
            "generic": lambda g=gen, s=state, t=tau: jax.block_until_ready(g(model, s, t)),
            "params": lambda f=fast, s=state, t=tau: jax.block_until_ready(f(p, s, t)),
        }, rounds=3 if args.quick else 5)
        per = batch * n_steps
        rec = {"batch": batch, "n_steps": n_steps, "generic_compile_s": gen_c,
               "params_compile_s": fast_c, "max_abs_xi_difference": agree, "timing": r,
               "loadavg": list(os.getloadavg())}
        for name, fn, m in (("generic", generic_step, model), ("params", params_step, p)):
            rec[f"{name}_step_flops_per_member"] = flops_per_member(
                lambda m_, z, x, t, f=fn: f(m_, State(z, x), t), m, state.zeta, state.xi, tau)
        rec["generic_mass_matrix_flops_per_member"] = flops_per_member(
            chain.mass_matrix, model, state.zeta)
        rec["params_mass_matrix_flops_per_member"] = flops_per_member(
            mass_matrix, p, state.zeta)
        rec["generic_forward_dynamics_flops_per_member"] = flops_per_member(
            chain.forward_dynamics, model, state.zeta, state.xi, tau)
        rec["params_forward_dynamics_flops_per_member"] = flops_per_member(
            forward_dynamics, p, state.zeta, state.xi, tau)
        times = record_times(rec, r, per)
        for name, exe in (("generic", gen), ("params", fast)):  # in the optimised program
            rec[f"{name}_sines_and_cosines"] = len(re.findall(r" (?:sine|cosine)\(",
                                                              exe.as_text()))
        res.add("seed", rec)
        print(f"seed B={batch}: {times}, compile {gen_c:5.1f} vs {fast_c:5.1f} s, "
              f"sines and cosines in the step's program {rec['generic_sines_and_cosines']} vs "
              f"{rec['params_sines_and_cosines']}, "
              f"|xi diff| {agree:.1e}; XLA FLOP per member: step "
              f"{rec['generic_step_flops_per_member']:.0f} vs "
              f"{rec['params_step_flops_per_member']:.0f}, M "
              f"{rec['generic_mass_matrix_flops_per_member']:.0f} vs "
              f"{rec['params_mass_matrix_flops_per_member']:.0f}, forward dynamics "
              f"{rec['generic_forward_dynamics_flops_per_member']:.0f} vs "
              f"{rec['params_forward_dynamics_flops_per_member']:.0f}", flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--max-n", type=int, default=7)
    ap.add_argument("--out", default=os.path.join(HERE, "results", "model_step.json"))
    args = ap.parse_args(argv)
    res = harness.Results(args.out, "model_step.py", argv, chains=[], seed=[], dt=DT,
                          current=list(CURRENT))
    print(harness.describe(res["machine"]), flush=True)
    measure_seed(res, args)
    measure_seed_batched_params(res, args, updated(seed_uvms(jnp.float64), current=CURRENT))
    measure_chains(res, args)


if __name__ == "__main__":
    main()
