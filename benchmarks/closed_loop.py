#!/usr/bin/env python
"""Closed-loop throughput and gradient cost of jaxuvms.control.closed_loop on this machine.

    python benchmarks/closed_loop.py [--quick] [--yardstick-only] [--rounds R] [--chunk N ...]
                                     [--profile] [--generic-only [--model NAME|FILE]] [--out FILE.json]

In one process:
  1. Forward closed loop (hydrodynamic plant with current + controller with its mismatched
     nominal model, RK4 at 1 ms) for BS, NN and DL, float64 and float32, vmapped over perturbed
     plants, batch 1 ... 4096 (16384 without --quick is too slow for this 2-core machine and is
     left to --full): member-steps/s, us per member-step, compile time.
  2. Reverse mode for DL_SMOOTH (d total ISE / d gains): run time against the forward pass of
     the same batch and horizon, and XLA's temporary memory (compiled memory analysis) for two
     horizons, with and without checkpointing, so one sees whether memory grows with the
     horizon.
  3. Yardstick in the same run: MuJoCo's C step (mj_step loop, mujoco.rollout single member
     and batched on 1 and 2 threads) on the rigid-only model exported by jaxuvms.interop.mujoco.
  4. Where the time goes, B = 1024 float64: each part alone in a lax.scan of the same length as
     the closed loop (plant RK4 step; each controller's update; the controllers' nominal model
     ``model_terms.nominal_torque``), its time per member-step and, except for the plant
     (see step_throughput.py), XLA's FLOP count per member-step (cost analysis of one vmapped
     evaluation); the rest of the closed loop is the rollout's bookkeeping (reference, validity
     checks, metrics, selects).
  5. The issue's "must" in interleaved rounds (``measure_yardstick``; alone with
     --yardstick-only): the DL float64 closed loop on 2048 members, as one call and as two
     Python threads running half the batch each (what ``run_sweep(workers=2)`` does with
     chunks), against MuJoCo's batched rollout of the same 2048 members on 1 and 2 threads,
     each timed once per round (--rounds, default 7); medians, bests, and in how many rounds
     DL on two threads beat MuJoCo on two. With ``--chunk N``, DL also on 1 and 2 threads in
     consecutive calls of N members each (one call's intermediates then stay in cache).
  6. With --profile only: where the DL loop's time goes (``profile_stages``), kernel time per
     part (plant, nominal model, controller and rollout) and per stage of the dynamics, from
     an XLA trace of one run at B = 1024 (20 steps).
  7. With --generic-only only: the seed's closed loop (BS, NN, DL, float64) with plant and
     nominal as ``Model``s of ``SEED_STRUCTURE`` against the same loop on the seed's
     ``UVMSParams`` (the same ``dynamics.chain`` dynamics, converted by ``model.as_model``;
     until 0dcce62 the seed's own scalar fast path,
     ``results/closed_loop_generic_1core_0dcce62.json``), the same numbers, batches 1, 64 and
     1024, timed interleaved (--rounds), and both compile times; with --model, that model's DL loop too
     (``DL.params_for(model)``, ``hold_and_sway(model)``, its plants perturbed as item 1's).
Results go to --out (default benchmarks/results/closed_loop.json), with the command as run and
the machine (``harness.machine``: CPU model, SIMD flags, cores, load), rewritten after every
measurement, so an interrupted run keeps what it measured.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

if "--profile" in sys.argv:  # XLA reads its flags when the backend starts: before jax
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_cpu_enable_xprof_traceme=true").strip()

from concurrent.futures import ThreadPoolExecutor

import harness  # noqa: E402
import jax  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

from jaxuvms.control import (  # noqa: E402
    BS,
    DL,
    DL_SMOOTH,
    NN,
    closed_loop,
    joint_task,
    joint_task_initial_zeta,
    nominal_model,
    scenario_plant,
)
from jaxuvms.control.references import hold_and_sway  # noqa: E402
from jaxuvms.dynamics import State, rigid_body_only, seed_uvms, step  # noqa: E402
from jaxuvms.dynamics.model import SEED_STRUCTURE, Model, seed_model_params  # noqa: E402
from jaxuvms.control.model_terms import nominal_torque  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
DT = 1e-3


def _plants(batch, dtype, seed=0):
    """``batch`` plants: masses, volumes and added mass scaled by U(0.95, 1.05) each."""
    rng = np.random.default_rng(seed)
    base = scenario_plant("default", dtype)
    scale = [jnp.asarray(1 + 0.05 * rng.uniform(-1, 1, batch), dtype) for _ in range(3)]
    return jax.vmap(lambda m, v, a: base.replace(mass=base.mass * m, volume=base.volume * v,
                                                 added_mass=base.added_mass * a))(*scale)


def _forward_fn(controller, n_steps, reference=joint_task):
    def run(params, nominal, plants, state0):
        res = jax.vmap(lambda p: closed_loop(controller, params, nominal, p, state0, n_steps,
                                             decimation=n_steps, reference=reference))(plants)
        return res.metrics.ise, res.diverged
    return jax.jit(run)


def _as_model(p):
    """Seed parameters (a batch of them, or one) as ``Model``s of ``SEED_STRUCTURE``."""
    return Model(SEED_STRUCTURE, seed_model_params(p) if p.mass.ndim == 1
                 else jax.vmap(seed_model_params)(p))


def _model_plants(model, batch, seed=0):
    """``batch`` plants of ``model``: masses, volumes and added mass scaled by U(0.95, 1.05)
    each, as ``_plants``."""
    rng = np.random.default_rng(seed)
    dtype = model.params.mass.dtype
    scale = [jnp.asarray(1 + 0.05 * rng.uniform(-1, 1, batch), dtype) for _ in range(3)]
    base = model.params
    params = jax.vmap(lambda m, v, a: base.replace(mass=base.mass * m, volume=base.volume * v,
                                                   added_mass=base.added_mass * a))(*scale)
    return Model(model.structure, params)


def measure_generic(record, batches=(1, 64, 1024), rounds=7, model_name=None):
    """Item 7: the seed's closed loop on ``Model``s against its ``UVMSParams``; each
    row goes to ``record(section, row)`` as it is measured (``generic_seed``,
    ``generic_model``)."""
    from jaxuvms.dynamics.model_io import load

    dtype = jnp.float64
    state0 = State(joint_task_initial_zeta(dtype), jnp.zeros(9, dtype))
    nominal = nominal_model(scenario_plant("default", dtype))
    for batch in batches:
        n_steps = 50 if batch >= 1024 else 200
        plants = _plants(batch, dtype)
        for controller in (BS, NN, DL):
            params = controller.default_params(dtype)
            calls, compile_s, outputs = {}, {}, {}
            for path, nom, pl in (("params", nominal, plants),
                                  ("generic", _as_model(nominal), _as_model(plants))):
                start = time.perf_counter()
                exe = _forward_fn(controller, n_steps).lower(params, nom, pl, state0).compile()
                compile_s[path] = time.perf_counter() - start
                outputs[path] = exe(params, nom, pl, state0)
                calls[path] = (lambda e=exe, g=params, n=nom, q=pl: jax.block_until_ready(
                    e(g, n, q, state0)))
            ise_f, ise_g = (np.asarray(outputs[k][0]) for k in ("params", "generic"))
            res = harness.interleaved(calls, rounds)
            per = batch * n_steps
            row = {"controller": controller.name, "batch": batch, "n_steps": n_steps,
                   "compile_s": compile_s,
                   "median_us": {k: 1e6 * v / per for k, v in res["median_s"].items()},
                   "best_us": {k: 1e6 * v / per for k, v in res["best_s"].items()},
                   "rounds_won": res["rounds_won"],
                   "ise_max_relative_difference": float(np.max(np.abs(ise_g - ise_f)
                                                               / np.abs(ise_f))),
                   "load_average": os.getloadavg()}
            row["generic_over_params"] = {
                "median": row["median_us"]["generic"] / row["median_us"]["params"],
                "best": row["best_us"]["generic"] / row["best_us"]["params"],
                "compile": compile_s["generic"] / compile_s["params"]}
            record("generic_seed", row)
            print(f"[generic] {controller.name:3s} B={batch:5d}: median "
                  f"{row['median_us']['generic']:8.3f} vs {row['median_us']['params']:8.3f} "
                  f"us/member-step (Model vs UVMSParams, {row['generic_over_params']['median']:.3f}x),"
                  f" compile {compile_s['generic']:.1f} vs {compile_s['params']:.1f} s, "
                  f"ISE rel. difference {row['ise_max_relative_difference']:.1e}, load "
                  f"{row['load_average'][0]:.1f}", flush=True)
    if model_name is not None:
        model = load(model_name)
        n = model.structure.n_dof
        start = np.zeros(n)
        state = State(jnp.asarray(start, model.params.mass.dtype), jnp.zeros(n, dtype))
        params = DL.params_for(model, dtype)
        for batch in batches:
            n_steps = 50 if batch >= 1024 else 200
            plants = _model_plants(model, batch)
            t0 = time.perf_counter()
            exe = _forward_fn(DL, n_steps, hold_and_sway(model, start)).lower(
                params, model, plants, state).compile()
            c = time.perf_counter() - t0
            t = harness.timed(lambda e=exe, q=plants: jax.block_until_ready(
                e(params, model, q, state)), max_rep=rounds, min_rep=2, warmup=1)
            r = {"model": model.structure.name, "n_dof": n, "batch": batch, "n_steps": n_steps,
                 "compile_s": c, "best_us": 1e6 * t["best_s"] / (batch * n_steps),
                 "load_average": os.getloadavg()}
            record("generic_model", r)
            print(f"[generic] DL on {r['model']} B={batch:5d}: {r['best_us']:8.3f} "
                  f"us/member-step, compile {c:.1f} s", flush=True)


def _best_time(fn, *args, repeats=3):
    """Best of ``repeats`` timed calls of ``fn(*args)`` to completion (no warm-up call)."""
    return harness.timed(lambda: jax.block_until_ready(fn(*args)), max_rep=repeats)["best_s"]


def measure_forward(controller, dtype_name, batch, n_steps):
    dtype = jnp.dtype(dtype_name)
    params = controller.default_params(dtype)
    plants = _plants(batch, dtype)
    nominal = nominal_model(scenario_plant("default", dtype))
    state0 = State(joint_task_initial_zeta(dtype), jnp.zeros(9, dtype))
    fn = _forward_fn(controller, n_steps)
    start = time.perf_counter()
    compiled = fn.lower(params, nominal, plants, state0).compile()
    compile_s = time.perf_counter() - start
    seconds = _best_time(compiled, params, nominal, plants, state0)
    member_steps = batch * n_steps
    return {"controller": controller.name, "dtype": dtype_name, "batch": batch,
            "n_steps": n_steps, "compile_s": compile_s, "seconds": seconds,
            "member_steps_per_s": member_steps / seconds,
            "us_per_member_step": 1e6 * seconds / member_steps,
            "load_average": os.getloadavg()}


def _split_runner(controller, dtype_name, batch, n_steps, threads, chunk=None):
    """A callable running the forward closed loop on ``batch`` members: one call on the whole
    batch (``threads == 1``) or the batch split into ``threads`` equal parts run at once from
    that many Python threads (XLA releases the GIL while it executes), and its compile time.
    With ``chunk``, each thread runs its part as consecutive calls on ``chunk`` members (what
    ``run_sweep(workers=..., chunk=...)`` does), so one call's intermediates stay in cache."""
    dtype = jnp.dtype(dtype_name)
    params = controller.default_params(dtype)
    plants = _plants(batch, dtype)
    nominal = nominal_model(scenario_plant("default", dtype))
    state0 = State(joint_task_initial_zeta(dtype), jnp.zeros(9, dtype))
    size = batch // threads
    chunk = chunk or size
    if size % chunk:
        raise ValueError(f"chunk: expected a divisor of the {size} members a thread runs, "
                         f"got {chunk}")

    def piece(i):
        return jax.tree_util.tree_map(lambda a: a[i * chunk:(i + 1) * chunk], plants)
    parts = [[piece(t * size // chunk + i) for i in range(size // chunk)]
             for t in range(threads)]
    start = time.perf_counter()
    compiled = _forward_fn(controller, n_steps).lower(params, nominal, parts[0][0],
                                                      state0).compile()
    compile_s = time.perf_counter() - start

    def run_part(part):
        return [jax.block_until_ready(compiled(params, nominal, p, state0)) for p in part]
    if threads == 1:
        return (lambda: run_part(parts[0])), compile_s
    pool = ThreadPoolExecutor(threads)

    def run():
        return [f.result() for f in [pool.submit(run_part, part) for part in parts]]
    return run, compile_s


def measure_yardstick(batch=2048, n_steps=200, rounds=7, chunks=()):
    """The issue's "must" in interleaved rounds: DL float64 closed loop (one call; two threads
    on half the batch each; with ``chunks``, also on 1 and 2 threads in calls of each chunk
    size) and MuJoCo's batched rollout (1 and 2 threads) on ``batch`` members, each timed once
    per round, so that a change of machine load hits all alike."""
    contenders = {}
    compile_s = {}
    for threads in (1, 2):
        for chunk in (None, *chunks):
            name = f"dl_{threads}_thread" + (f"_chunk_{chunk}" if chunk else "")
            run, compile_s[name] = _split_runner(DL, "float64", batch, n_steps, threads, chunk)
            contenders[name] = (run, batch * n_steps)
    mujoco = _mujoco_batched(batch, n_steps)
    if mujoco is not None:
        for threads in (1, 2):
            contenders[f"mujoco_{threads}_thread"] = (mujoco(threads), batch * n_steps)
    res = harness.interleaved({name: run for name, (run, _) in contenders.items()}, rounds)
    times = {name: [1e6 * t / member_steps for per_round in res["samples_s"][name]
                    for t in per_round]
             for name, (_, member_steps) in contenders.items()}
    out = {"batch": batch, "n_steps": n_steps, "rounds": rounds, "compile_s": compile_s,
           "us_per_member_step": times,
           "median_us": {k: float(np.median(v)) for k, v in times.items()},
           "best_us": {k: float(np.min(v)) for k, v in times.items()},
           "rounds_won": res["rounds_won"], "load_average": os.getloadavg()}
    if mujoco is not None:
        out["dl_2_thread_over_mujoco_2_thread"] = {
            "median": out["median_us"]["dl_2_thread"] / out["median_us"]["mujoco_2_thread"],
            "best": out["best_us"]["dl_2_thread"] / out["best_us"]["mujoco_2_thread"],
            "rounds_faster": harness.rounds_faster(res, "dl_2_thread", "mujoco_2_thread")}
    return out


def profile_stages(batch=1024, n_steps=20, trace_dir=None):
    """Where the DL closed loop's time goes: one run under ``jax.profiler`` with XLA's
    per-kernel trace events (``--xla_cpu_enable_xprof_traceme``, set by ``--profile`` before
    JAX starts), each kernel's time attributed through its HLO metadata to the plant step or
    the controllers' nominal model and to the dynamics' stage (``scalar.materialize``'s
    ``stage_<name>`` scopes; kernels outside a stage count as "other" of their part, e.g. the
    plant's Cholesky factor and solve). Kernel time summed over threads."""
    import collections
    import glob
    import gzip
    import re
    import tempfile

    dtype = jnp.float64
    params = DL.default_params(dtype)
    plants = _plants(batch, dtype)
    nominal = nominal_model(scenario_plant("default", dtype))
    state0 = State(joint_task_initial_zeta(dtype), jnp.zeros(9, dtype))
    compiled = _forward_fn(DL, n_steps).lower(params, nominal, plants, state0).compile()
    jax.block_until_ready(compiled(params, nominal, plants, state0))  # warm-up
    part_of = {}
    for name, op in re.findall(r'\n\s*%?(\S+) = .*?op_name="([^"]*)"', compiled.as_text()):
        part = ("nominal model" if "nominal_torque" in op else
                "plant" if "jit(_step)" in op else "controller and rollout")
        stage = re.search(r"stage_(\w+)", op)
        part_of[name] = (part, stage.group(1) if stage else "other")
    trace_dir = trace_dir or tempfile.mkdtemp(prefix="jaxuvms_profile_")
    start = time.perf_counter()
    jax.profiler.start_trace(trace_dir, create_perfetto_trace=True)
    jax.block_until_ready(compiled(params, nominal, plants, state0))
    jax.profiler.stop_trace()
    wall = time.perf_counter() - start
    traces = sorted(glob.glob(os.path.join(trace_dir, "**", "*.trace.json.gz"), recursive=True))
    with gzip.open(traces[-1]) as f:
        events = json.load(f)
    events = events["traceEvents"] if isinstance(events, dict) else events
    us, calls = collections.Counter(), collections.Counter()
    for e in events:
        if e.get("ph") == "X" and e.get("name") in part_of:
            us[part_of[e["name"]]] += e["dur"]
            calls[part_of[e["name"]]] += 1
    total = sum(us.values())
    if not total:
        return {"skipped": "no per-kernel events in the trace (run with --profile, which sets "
                           "--xla_cpu_enable_xprof_traceme=true before JAX starts)"}
    rows = [{"part": part, "stage": stage, "kernel_us_per_member_step": t / (batch * n_steps),
             "share": t / total, "kernels_per_step": calls[(part, stage)] / n_steps}
            for (part, stage), t in us.most_common()]
    return {"batch": batch, "n_steps": n_steps, "trace_dir": trace_dir,
            "wall_s_traced_run": wall, "kernels_per_step": sum(calls.values()) / n_steps,
            "kernel_us_per_member_step": total / (batch * n_steps), "rows": rows,
            "load_average": os.getloadavg()}


def _memory(compiled):
    mem = compiled.memory_analysis()
    if mem is None:
        return None
    return {"temp_bytes": int(mem.temp_size_in_bytes),
            "argument_bytes": int(mem.argument_size_in_bytes),
            "output_bytes": int(mem.output_size_in_bytes)}


def measure_reverse(batch, n_steps, decimation, checkpoint):
    """Forward and gradient of the total ISE for DL_SMOOTH; time and XLA temp memory."""
    dtype = jnp.float64
    params = DL_SMOOTH.default_params(dtype)
    plants = _plants(batch, dtype)
    nominal = nominal_model(scenario_plant("default", dtype))
    state0 = State(joint_task_initial_zeta(dtype), jnp.zeros(9, dtype))

    def loss(p):
        res = jax.vmap(lambda pl: closed_loop(DL_SMOOTH, p, nominal, pl, state0, n_steps,
                                              decimation=decimation,
                                              checkpoint=checkpoint))(plants)
        return jnp.mean(jnp.sum(res.metrics.ise, axis=-1))

    out = {"batch": batch, "n_steps": n_steps, "decimation": decimation,
           "checkpoint": checkpoint}
    for name, fn in (("forward", jax.jit(loss)), ("gradient", jax.jit(jax.grad(loss)))):
        start = time.perf_counter()
        compiled = fn.lower(params).compile()
        out[f"{name}_compile_s"] = time.perf_counter() - start
        out[f"{name}_s"] = _best_time(compiled, params, repeats=2)
        out[f"{name}_memory"] = _memory(compiled)
    out["gradient_over_forward"] = out["gradient_s"] / out["forward_s"]
    out["load_average"] = os.getloadavg()
    return out


def _mujoco_batched(batch, nstep):
    """``rollout(threads)``: a callable running ``mujoco.rollout`` on ``batch`` members of the
    rigid-only model for ``nstep`` steps on that many threads (None without mujoco)."""
    try:
        import mujoco
        from mujoco import rollout as mj_rollout
    except ImportError:
        return None
    from jaxuvms.interop.mujoco import mujoco_model

    model = mujoco_model(rigid_body_only(seed_uvms()))
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    state = np.zeros((1, mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)))
    mujoco.mj_getState(model, data, state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    states = np.repeat(state, batch, axis=0)
    out = np.empty((batch, nstep, state.shape[1]))

    def rollout(threads):
        datas = [mujoco.MjData(model) for _ in range(threads)]
        pool = mj_rollout.Rollout(nthread=threads if threads > 1 else 0)
        return lambda: pool.rollout(model, datas, states, nstep=nstep, state=out)
    return rollout


def measure_mujoco(n_steps):
    try:
        import mujoco
        from mujoco import rollout as mj_rollout
    except ImportError:
        return {"skipped": "mujoco not installed"}
    from jaxuvms.interop.mujoco import mujoco_model

    model = mujoco_model(rigid_body_only(seed_uvms()))
    data = mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    start = time.perf_counter()
    for _ in range(n_steps):
        mujoco.mj_step(model, data)
    loop_us = 1e6 * (time.perf_counter() - start) / n_steps
    state = np.zeros((1, mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)))
    mujoco.mj_getState(model, data, state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    mj_rollout.rollout(model, data, state, nstep=10)  # warm-up
    start = time.perf_counter()
    mj_rollout.rollout(model, data, state, nstep=n_steps)
    rollout_us = 1e6 * (time.perf_counter() - start) / n_steps
    batched = {}
    batch, nstep = 1024, max(20, n_steps // 20)
    rollout = _mujoco_batched(batch, nstep)
    for threads in (1, 2):
        best = harness.timed(rollout(threads), max_rep=3, warmup=1)["best_s"]
        batched[f"{threads}_thread"] = 1e6 * best / (batch * nstep)
    return {"mj_step_python_loop_us": loop_us, "rollout_c_loop_us": rollout_us,
            "rollout_batched_1024_us": batched,
            "model": "rigid-only UVMS MJCF (jaxuvms.interop.mujoco), RK4, 1 ms",
            "mujoco": mujoco.__version__}


def _flops_per_member(fn, args, batch):
    """XLA's FLOP count of one vmapped evaluation of ``fn``, per member (None if unavailable)."""
    cost = harness.xla_cost(jax.jit(fn).lower(*args).compile())
    return float(cost["flops"]) / batch if "flops" in cost else None


def measure_parts(batch, n_steps, dtype_name="float64"):
    """Each part of the closed loop alone, per member-step: time in a scan of ``n_steps``
    (best of 3) and XLA FLOPs of one evaluation. States near the joint task's start."""
    dtype = jnp.dtype(dtype_name)
    rng = np.random.default_rng(1)
    plants = _plants(batch, dtype)
    nominal = nominal_model(scenario_plant("default", dtype))
    zeta = jnp.asarray(joint_task_initial_zeta(np.float64) + 0.01 * rng.normal(size=(batch, 9)),
                       dtype)
    xi = jnp.asarray(0.01 * rng.normal(size=(batch, 9)), dtype)
    dt = jnp.asarray(DT, dtype)
    parts = {}

    def record(name, scanned, one, args):
        fn = jax.jit(scanned)
        start = time.perf_counter()
        compiled = fn.lower(*args).compile()
        compile_s = time.perf_counter() - start
        seconds = _best_time(compiled, *args)
        parts[name] = {"us_per_member_step": 1e6 * seconds / (batch * n_steps),
                       "flops_per_member_step": None if one is None else _flops_per_member(
                           one, args, batch),
                       "compile_s": compile_s}
        flops = parts[name]["flops_per_member_step"]
        print(f"[parts] {name:28s} {parts[name]['us_per_member_step']:8.3f} us/member-step, "
              f"{flops or float('nan'):9.0f} FLOP", flush=True)

    tau0 = jnp.zeros((batch, 9), dtype)

    def plant_scan(pl, z, x, tau):
        def body(s, _):
            return jax.vmap(lambda p, s1, t: step(p, s1, t, dt))(pl, s, tau), None
        return jax.lax.scan(body, State(z, x), None, length=n_steps)[0]

    # no FLOP count for the plant here: compiling its unrolled vmapped step alone took over
    # 10 minutes on the loaded machine; step_throughput.py reports its FLOPs
    record("plant RK4 step", plant_scan, None, (plants, zeta, xi, tau0))

    def nominal_one(z, x, y, a):
        return jax.vmap(lambda *v: nominal_torque(nominal, *v))(z, x, y, a)

    def nominal_scan(z, x, y, a):
        def body(acc, _):  # the carry feeds back so the loop body is not hoisted
            return acc + 1e-9 * nominal_one(z + acc, x + acc, y, a), None
        return jax.lax.scan(body, jnp.zeros_like(x), None, length=n_steps)[0]

    record("nominal model (RNEA)", nominal_scan, nominal_one, (zeta, xi, xi, xi))

    for controller in (BS, NN, DL):
        params = controller.default_params(dtype)
        cstate = jax.vmap(lambda _: controller.init(params))(jnp.arange(batch))

        def update_one(cs, z, x, k, controller=controller, params=params):
            ref = joint_task(k, dt)
            return jax.vmap(lambda s, zz, xx: controller.update(params, s, nominal, zz, xx, ref,
                                                                 dt))(cs, z, x)

        def update_scan(cs, z, x, update_one=update_one):
            def body(carry, k):
                cs, acc = carry
                cs, tau = update_one(cs, z + 1e-9 * acc, x + 1e-9 * acc, k)
                return (cs, acc + tau), None
            return jax.lax.scan(body, (cs, jnp.zeros_like(x)), jnp.arange(n_steps))[0]

        record(f"{controller.name} update", update_scan,
               lambda cs, z, x, u=update_one: u(cs, z, x, 0), (cstate, zeta, xi))
    return parts


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer batch sizes, shorter horizons")
    ap.add_argument("--full", action="store_true", help="include batch 16384")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "closed_loop.json"))
    ap.add_argument("--yardstick-only", action="store_true",
                    help="only the interleaved rounds of DL against MuJoCo (item 5)")
    ap.add_argument("--rounds", type=int, default=7, help="rounds of the yardstick (item 5)")
    ap.add_argument("--chunk", type=int, nargs="+", default=[], metavar="N",
                    help="the yardstick's DL also in calls of N members per thread")
    ap.add_argument("--profile", action="store_true",
                    help="only the kernel time per part and stage of the DL loop (item 6)")
    ap.add_argument("--generic-only", action="store_true",
                    help="only the seed's loop on Models against its UVMSParams (item 7)")
    ap.add_argument("--model", help="with --generic-only: also this model's DL loop (a "
                                    "built-in name or a model file)")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds: must be >= 1, got {args.rounds}")
    if args.model and not args.generic_only:
        ap.error("--model: only with --generic-only")
    batches = (1, 1024) if args.quick else (1, 16, 256, 1024, 4096)
    if args.full:
        batches += (16384,)
    results = harness.Results(args.out, __file__, argv, mujoco=None, parts=None, forward=[],
                              reverse=[], yardstick_rounds=None, generic_seed=[],
                              generic_model=[])
    print("[machine]", harness.describe(results["machine"]), flush=True)

    def yardstick_rounds():
        results.add("yardstick_rounds", measure_yardstick(rounds=args.rounds,
                                                          chunks=args.chunk))
        r = results["yardstick_rounds"]
        print("[yardstick rounds] median us/member-step", r["median_us"], "best",
              r["best_us"], "DL 2 threads / MuJoCo 2 threads",
              r.get("dl_2_thread_over_mujoco_2_thread"), flush=True)

    if args.yardstick_only:
        yardstick_rounds()
        return 0
    if args.generic_only:
        measure_generic(results.add, (1, 64) if args.quick else (1, 64, 1024),
                        rounds=args.rounds, model_name=args.model)
        return 0
    if args.profile:
        results.add("profile", profile_stages())
        r = results["profile"]
        for row in r.get("rows", []):
            print(f"[profile] {row['part']:24s} {row['stage']:16s} {100 * row['share']:5.1f}%  "
                  f"{row['kernels_per_step']:6.0f} kernels/step", flush=True)
        print("[profile]", {k: v for k, v in r.items() if k != "rows"}, flush=True)
        return 0
    results.add("mujoco", measure_mujoco(2000 if args.quick else 20000))
    print("[mujoco]", results["mujoco"], flush=True)
    results.add("parts", {"batch": 1024, "n_steps": 50, "dtype": "float64",
                          **measure_parts(1024, 50)})
    for controller in (BS, NN, DL):
        for dtype_name in ("float64", "float32"):
            for batch in batches:
                n_steps = 50 if batch >= 1024 else 200
                r = measure_forward(controller, dtype_name, batch, n_steps)
                results.add("forward", r)
                print(f"[forward] {r['controller']:3s} {dtype_name} B={batch:6d} "
                      f"{r['us_per_member_step']:9.3f} us/member-step "
                      f"({r['member_steps_per_s']:.3g}/s), compile {r['compile_s']:.1f} s",
                      flush=True)
    horizons = (100, 200) if args.quick else (200, 400)
    for checkpoint in (False, True):
        for n_steps in horizons[:1] if args.quick and not checkpoint else horizons:
            r = measure_reverse(8, n_steps, 10, checkpoint)
            results.add("reverse", r)
            mem = r["gradient_memory"] or {}
            print(f"[reverse] DL_SMOOTH B=8 T={n_steps} checkpoint={checkpoint}: gradient "
                  f"{r['gradient_over_forward']:.2f}x forward, temp "
                  f"{mem.get('temp_bytes', float('nan')) / 2**20:.2f} MiB", flush=True)
    yardstick_rounds()
    results.add("yardstick", _yardstick(results))
    print("[yardstick]", results["yardstick"], flush=True)
    return 0


def _yardstick(results):
    """The issue's "must": DL closed loop (float64, largest batch) against MuJoCo's C step."""
    dl = [r for r in results["forward"] if r["controller"] == "DL" and r["dtype"] == "float64"]
    mj = results["mujoco"] or {}
    if not dl or "rollout_c_loop_us" not in mj:
        return None
    best = max(dl, key=lambda r: r["batch"])
    out = {"dl_float64_batch": best["batch"], "dl_us_per_member_step": best["us_per_member_step"],
           "mujoco_rollout_single_us": mj["rollout_c_loop_us"]}
    out.update({f"mujoco_rollout_batched_{k}_us": v
                for k, v in mj.get("rollout_batched_1024_us", {}).items()})
    for key in [k for k in out if k.startswith("mujoco")]:
        out["dl_over_" + key[:-3]] = out["dl_us_per_member_step"] / out[key]
    return out


if __name__ == "__main__":
    sys.exit(main())
