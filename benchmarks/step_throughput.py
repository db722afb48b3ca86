#!/usr/bin/env python
"""Throughput of the jaxuvms dynamics step on this machine, with Pinocchio, MuJoCo and NumPy.

    python benchmarks/step_throughput.py [--quick] [--out FILE.json] [--no-profile]
                                         [--no-baselines] [--no-layouts]

What it does, in one process (see benchmarks/README.md for the results and how to read them):
  0. Checks that the independent NumPy model (benchmarks/numpy_step.py) agrees with
     ``jaxuvms.dynamics.forward_dynamics`` and ``step`` to 1e-9 in float64; aborts if not.
  1. jaxuvms ``step`` (full hydrodynamics: ``seed_uvms()`` with current (0.2, 0, 0)), random
     states drawn on the host, float64 and float32, methods "rk4" and "semi_implicit_euler",
     batch sizes 1 ... 16384: a jitted ``lax.scan`` of ``n_steps`` steps over a vmapped batch,
     ``block_until_ready``, best of several repeats; compile time reported separately.
  2. Layouts at B = 16384: ``lax.map`` over chunks of 64 / 256 members (vmap inside, the
     whole scan per chunk), and two Python threads each running half the batch (plain and
     chunked).
  3. XLA cost analysis (FLOPs executed and with fusion off, transcendentals, bytes per
     member-step) of one vmapped step, kernel counts of the optimised HLO, fraction of peak.
  4. Baselines: Pinocchio (rigid bodies only; Python loop of aba + integrate, and the batched
     OpenMP ``abaInParallel`` + vectorised NumPy Lie-group integration), MuJoCo (rigid MJCF;
     ``mj_step`` Python loop, ``mujoco.rollout`` C loop single member and batched on 2
     threads), and the NumPy single-member full model.
  5. Profile of one dynamics evaluation: the scalar CRBA + RNEA path that ``step`` uses
     against the Jacobian reference path, and their pieces (9x9 solves, Jacobians).
Every timed record carries the load average at the time: the machine is shared. The JSON
starts with the command as run and the machine (CPU model, SIMD flags, cores, load; the peak
FLOP/s estimate the fractions of peak use: ``harness.machine``).
Results go to ``--out`` (default benchmarks/results/step_throughput.json), rewritten after
every measurement, so an interrupted run keeps what it measured.
"""

from __future__ import annotations

import argparse
import faulthandler
import os
import re
import sys
import threading
import time

import harness
import jax
import numpy as np

jax.config.update("jax_enable_x64", True)  # the benchmark needs both precisions
import jax.numpy as jnp  # noqa: E402

from jaxuvms.dynamics import (  # noqa: E402
    State,
    body_jacobians,
    forward_dynamics,
    mass_matrix_and_bias,
    rigid_body_only,
    seed_uvms,
    state_derivative,
    step,
    updated,
)
from jaxuvms.dynamics.kinematics import coordinate_rates  # noqa: E402
from jaxuvms.dynamics import chain  # noqa: E402
from jaxuvms.dynamics.model import as_model  # noqa: E402
from jaxuvms.dynamics.spatial import cholesky_solve  # noqa: E402
from numpy_step import NumpyUVMS  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
DT = 1e-3
CURRENT = (0.2, 0.0, 0.0)
METHODS = ("rk4", "semi_implicit_euler")
DTYPES = {"float64": np.float64, "float32": np.float32}
HANG_TIMEOUT_S = 300  # one measurement longer than this is a hang: dump stacks and exit


def timed(fn, min_time, max_rep, min_rep=2):
    """``harness.timed`` as every measurement here uses it: one warm-up call, at least
    ``min_rep`` timed calls until ``min_time`` s or ``max_rep`` calls, the hang guard on."""
    return harness.timed(fn, max_rep=max_rep, min_rep=min_rep, min_time=min_time, warmup=1,
                         hang_timeout_s=HANG_TIMEOUT_S)


def host_states(batch, dtype, seed=0):
    """Random states and inputs drawn on the host (identical across precisions and layouts)."""
    rng = np.random.default_rng(seed)
    zeta = np.empty((batch, 9))
    zeta[:, :3] = rng.uniform(-1.0, 1.0, (batch, 3))
    zeta[:, 3:6] = rng.uniform(-0.5, 0.5, (batch, 3))
    zeta[:, 6:] = rng.uniform(-np.pi, np.pi, (batch, 3))
    xi = rng.normal(size=(batch, 9)) * 0.3
    tau = rng.normal(size=(batch, 9)) * np.array([50, 50, 50, 10, 10, 10, 5, 5, 5.0])
    return zeta.astype(dtype), xi.astype(dtype), tau.astype(dtype)


def params_for(dtype):
    return updated(seed_uvms(dtype=dtype), current=CURRENT)


# --------------------------------------------------------------------------------------
# 0. correctness of the NumPy model against jaxuvms
# --------------------------------------------------------------------------------------
def check_numpy_model(res, n_states=5, tol=1e-9):
    params = params_for(jnp.float64)
    ref = NumpyUVMS(params)
    zeta, xi, tau = host_states(n_states, np.float64, seed=123)
    worst = {"forward_dynamics": 0.0, "step_rk4": 0.0, "step_semi_implicit_euler": 0.0}
    for i in range(n_states):
        a_np = ref.forward_dynamics(zeta[i], xi[i], tau[i])
        a_jx = np.asarray(forward_dynamics(params, zeta[i], xi[i], tau[i]))
        scale = max(1.0, np.abs(a_jx).max())
        worst["forward_dynamics"] = max(worst["forward_dynamics"],
                                        np.abs(a_np - a_jx).max() / scale)
        for method in METHODS:
            z_np, x_np = ref.step(zeta[i], xi[i], tau[i], DT, method)
            s_jx = step(params, State(jnp.asarray(zeta[i]), jnp.asarray(xi[i])),
                        jnp.asarray(tau[i]), DT, method=method)
            err = max(np.abs(z_np - np.asarray(s_jx.zeta)).max(),
                      np.abs(x_np - np.asarray(s_jx.xi)).max())
            worst["step_" + method] = max(worst["step_" + method], err)
    ok = all(v <= tol for v in worst.values())
    res.add("check", {"numpy_vs_jaxuvms_float64": worst, "tolerance": tol, "passed": ok,
                      "n_states": n_states})
    print(f"[check] NumPy model vs jaxuvms (float64, {n_states} random states, current "
          f"{CURRENT}): " + ", ".join(f"{k} {v:.2e}" for k, v in worst.items()))
    if not ok:
        sys.exit(f"ABORT: the NumPy model disagrees with jaxuvms beyond {tol}: {worst}")


# --------------------------------------------------------------------------------------
# 1-2. jaxuvms step throughput
# --------------------------------------------------------------------------------------
def _scan_fn(method, n_steps):
    """(params, state, tau) -> state after n_steps: lax.scan over a vmapped step."""
    def run(params, state, tau):
        batched = jax.vmap(lambda s, t: step(params, s, t, DT, method=method))

        def body(s, _):
            return batched(s, tau), None

        return jax.lax.scan(body, state, None, length=n_steps)[0]

    return run


def _chunked_fn(method, n_steps, chunk):
    """lax.map over chunks of ``chunk`` members; each chunk runs its whole scan (vmap inside)."""
    inner = _scan_fn(method, n_steps)

    def run(params, state, tau):
        batch = tau.shape[0]
        if batch % chunk:
            raise ValueError(f"batch {batch} is not a multiple of chunk {chunk}")

        def split(a):
            return a.reshape((batch // chunk, chunk) + a.shape[1:])

        out = jax.lax.map(lambda args: inner(params, *args),
                          (jax.tree_util.tree_map(split, state), split(tau)))
        return jax.tree_util.tree_map(lambda a: a.reshape((batch,) + a.shape[2:]), out)

    return run


_COMPILED = {}


def compiled_runner(kind, method, n_steps, chunk, params, state, tau):
    """Compile (once per shape/dtype) and return (executable, compile seconds)."""
    key = (kind, method, n_steps, chunk, str(tau.dtype), tau.shape)
    if key not in _COMPILED:
        fn = _scan_fn(method, n_steps) if kind == "vmap" else _chunked_fn(method, n_steps, chunk)
        t0 = time.perf_counter()
        exe = jax.jit(fn).lower(params, state, tau).compile()
        _COMPILED[key] = (exe, time.perf_counter() - t0)
    return _COMPILED[key]


def steps_for(batch, quick):
    """Scan length per batch size: enough member-steps per call to time, few at huge batch."""
    table = {1: 1000, 4: 500, 16: 250, 64: 100, 256: 50, 1024: 25, 4096: 10, 16384: 10}
    n = table.get(batch, max(10, 25600 // batch))
    return max(10, n // 2) if quick else n


def measure_jaxuvms(dtype_name, method, batch, layout, quick, chunk=None, threads=1):
    dtype = DTYPES[dtype_name]
    params = params_for(jnp.dtype(dtype))
    zeta, xi, tau = host_states(batch, dtype)
    n_steps = steps_for(batch, quick)
    kind = "vmap" if chunk is None else "chunked"
    per = batch // threads
    parts = []
    for k in range(threads):
        sl = slice(k * per, (k + 1) * per)
        parts.append((State(jnp.asarray(zeta[sl]), jnp.asarray(xi[sl])), jnp.asarray(tau[sl])))
    exe, compile_s = compiled_runner(kind, method, n_steps, chunk, params, *parts[0])
    outs = [None] * threads

    if threads == 1:
        def call():
            outs[0] = jax.block_until_ready(exe(params, *parts[0]))
    else:
        def work(k):
            outs[k] = jax.block_until_ready(exe(params, *parts[k]))

        def call():
            ths = [threading.Thread(target=work, args=(k,)) for k in range(threads)]
            for th in ths:
                th.start()
            for th in ths:
                th.join()

    min_time = 0.4 if quick else 1.5
    t = timed(call, min_time=min_time, max_rep=3 if quick else 5)
    finite = all(bool(np.isfinite(np.asarray(o.xi)).all()) for o in outs)
    member_steps = batch * n_steps
    rec = {
        "engine": "jaxuvms", "model": "full hydrodynamics, current (0.2, 0, 0)",
        "dtype": dtype_name, "method": method, "batch": batch, "layout": layout,
        "chunk": chunk, "threads": threads, "n_steps": n_steps, "compile_s": compile_s,
        **t,
        "us_per_member_step": t["best_s"] / member_steps * 1e6,
        "member_steps_per_s": member_steps / t["best_s"],
        "finite": finite, "loadavg": list(os.getloadavg()),
    }
    print(f"[jaxuvms] {dtype_name:7s} {method:19s} B={batch:6d} {layout:16s} "
          f"{rec['us_per_member_step']:9.3f} us/member-step  "
          f"{rec['member_steps_per_s'] / 1e3:9.1f} k/s  compile {compile_s:5.2f} s  "
          f"cpu/wall {t['cpu_per_wall']:.2f}  x{t['repeats']}  load {rec['loadavg'][0]:.2f}",
          flush=True)
    return rec


# --------------------------------------------------------------------------------------
# 3. FLOPs and kernel counts
# --------------------------------------------------------------------------------------
def hlo_counts(text):
    entry = text[text.index("ENTRY"):] if "ENTRY" in text else text
    return {
        "fusions_total": len(re.findall(r"\bfusion\(", text)),
        "dots_unfused": len(re.findall(r"\bdot\(", text)),
        "custom_calls": len(re.findall(r"custom-call\(", text)),
        "custom_call_targets": sorted(set(re.findall(r'custom_call_target="([^"]+)"', text))),
        "entry_instructions": len(re.findall(r"^\s+\S+ = ", entry, re.M)),
    }


def flops_record(dtype_name, method, batch, cpu):
    dtype = DTYPES[dtype_name]
    params = params_for(jnp.dtype(dtype))
    zeta, xi, tau = host_states(batch, dtype)

    def one(params, z, x, t):
        return jax.vmap(lambda zz, xx, tt: step(params, State(zz, xx), tt, DT, method=method))(
            z, x, t)

    def derivative(params, z, x, t):
        return jax.vmap(lambda zz, xx, tt: state_derivative(params, State(zz, xx), tt))(z, x, t)

    def costs(fn, options=None):
        exe = jax.jit(fn).lower(params, zeta, xi, tau).compile(options)
        cost = harness.xla_cost(exe)
        return exe, {k: cost.get(k, float("nan")) / batch
                     for k in ("flops", "transcendentals", "bytes accessed")}

    # the RK4 stages are a lax.scan of 4: XLA's cost analysis counts its body once, so three
    # more dynamics evaluations are added. "unfused" compiles with XLA's fusion pass off:
    # the arithmetic the model needs; the fused count includes what XLA recomputes.
    extra = 3 if method == "rk4" else 0
    exe, fused = costs(one)
    unfused = costs(one, {"xla_disable_hlo_passes": "fusion"})[1]
    if extra:
        d_fused = costs(derivative)[1]
        d_unfused = costs(derivative, {"xla_disable_hlo_passes": "fusion"})[1]
        for total, part in ((fused, d_fused), (unfused, d_unfused)):
            for k in total:
                total[k] += extra * part[k]
    counts = hlo_counts(exe.as_text())
    peak = cpu["peak_gflops_" + dtype_name] * 1e9
    rec = {
        "dtype": dtype_name, "method": method, "batch": batch,
        "flops_per_member_step": fused["flops"],
        "flops_unfused_per_member_step": unfused["flops"],
        "transcendentals_per_member_step": fused["transcendentals"],
        "bytes_accessed_per_member_step": fused["bytes accessed"],
        "hlo": counts,
        "peak_flops": peak,
        "note": "XLA cost_analysis of ONE vmapped step (a scan body counted once: RK4 adds "
                "3 x state_derivative); fused = executed, unfused = fusion pass disabled",
    }
    print(f"[flops] {dtype_name} {method:19s} B={batch}: "
          f"{rec['flops_per_member_step']:.0f} FLOP executed "
          f"({rec['flops_unfused_per_member_step']:.0f} unfused), "
          f"{rec['transcendentals_per_member_step']:.0f} transcendentals, "
          f"{rec['bytes_accessed_per_member_step'] / 1e3:.0f} kB accessed per member-step; "
          f"{counts['fusions_total']} fusions, {counts['dots_unfused']} dots, "
          f"{counts['custom_calls']} custom calls {counts['custom_call_targets']}", flush=True)
    return rec


# --------------------------------------------------------------------------------------
# 4. baselines
# --------------------------------------------------------------------------------------
def _baseline(res, name, scheme, model, us, batch=1, **extra):
    rec = {"engine": name, "scheme": scheme, "model": model, "batch": batch,
           "us_per_member_step": us, "member_steps_per_s": 1e6 / us,
           "loadavg": list(os.getloadavg()), **extra}
    res.add("baselines", rec)
    print(f"[baseline] {name:44s} {scheme:20s} B={batch:6d} {us:9.3f} us/member-step  "
          f"{1e3 / us:9.1f} k/s  load {rec['loadavg'][0]:.2f}", flush=True)


def baseline_numpy(res, quick):
    model = NumpyUVMS(params_for(jnp.float64))
    zeta, xi, tau = (a[0] for a in host_states(1, np.float64))
    for method, n in (("rk4", 150 if quick else 600), ("semi_implicit_euler",
                                                     500 if quick else 2000)):
        def run():
            z, x = zeta, xi
            for _ in range(n):
                z, x = model.step(z, x, tau, DT, method)

        t = timed(run, min_time=0.5, max_rep=3)
        _baseline(res, "numpy (plain NumPy, single member, Python)", method,
                  "full hydrodynamics", t["best_s"] / n * 1e6, n_steps=n, **t)


def _ff_integrate(q, v):
    """Vectorised pinocchio.integrate for [free-flyer, 3 revolute]: q (10, B), v (9, B).

    (p, R) o exp6([v_lin, w]) with v in the local frame; quaternion (x, y, z, w).
    """
    vl, w = v[:3], v[3:6]
    th2 = np.sum(w * w, axis=0)
    th = np.sqrt(th2)
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(ths)) / ths**2)  # (1 - cos t)/t^2
    c = np.where(small, 1.0 / 6.0 - th2 / 120.0, (ths - np.sin(ths)) / ths**3)
    wxv = np.cross(w, vl, axis=0)
    trans_local = vl + b * wxv + c * np.cross(w, wxv, axis=0)
    # local -> world: rotate by the current quaternion
    qx, qy, qz, qw = q[3], q[4], q[5], q[6]
    u = np.stack([qx, qy, qz])
    t2 = 2.0 * np.cross(u, trans_local, axis=0)
    p_new = q[:3] + trans_local + qw * t2 + np.cross(u, t2, axis=0)
    # quaternion of exp3(w): [sin(t/2) w/t, cos(t/2)]
    half = np.where(small, 0.5 - th2 / 48.0, np.sin(0.5 * ths) / ths)
    dx, dy, dz = half * w
    dw = np.cos(0.5 * th)
    nx = qw * dx + qx * dw + qy * dz - qz * dy
    ny = qw * dy - qx * dz + qy * dw + qz * dx
    nz = qw * dz + qx * dy - qy * dx + qz * dw
    nw = qw * dw - qx * dx - qy * dy - qz * dz
    norm = np.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
    return np.concatenate([p_new, np.stack([nx, ny, nz, nw]) / norm, q[7:] + v[6:]], axis=0)


def baseline_pinocchio(res, quick):
    try:
        import pinocchio as pin

        from jaxuvms.interop.pinocchio import pinocchio_configuration, pinocchio_model
    except ImportError as exc:
        print(f"[baseline] pinocchio skipped: {exc}")
        return
    params = rigid_body_only(seed_uvms(jnp.float64))
    model = pinocchio_model(params)
    data = model.createData()
    zeta, xi, tau = host_states(1, np.float64)
    q0, v0, t0 = pinocchio_configuration(zeta[0]), xi[0].copy(), tau[0].copy()
    n = 3000 if quick else 20000

    def loop_sie():
        q, v = q0, v0
        for _ in range(n):
            v = v + DT * pin.aba(model, data, q, v, t0)
            q = pin.integrate(model, q, v * DT)

    def loop_rk4():  # RK4 on the Lie group: stages via integrate, one final integrate
        q, v = q0, v0
        h = DT
        for _ in range(n // 4):
            a1 = pin.aba(model, data, q, v, t0)
            v2 = v + 0.5 * h * a1
            a2 = pin.aba(model, data, pin.integrate(model, q, 0.5 * h * v), v2, t0)
            v3 = v + 0.5 * h * a2
            a3 = pin.aba(model, data, pin.integrate(model, q, 0.5 * h * v2), v3, t0)
            v4 = v + h * a3
            a4 = pin.aba(model, data, pin.integrate(model, q, h * v3), v4, t0)
            q = pin.integrate(model, q, h / 6.0 * (v + 2 * v2 + 2 * v3 + v4))
            v = v + h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)

    def loop_aba():
        for _ in range(n):
            pin.aba(model, data, q0, v0, t0)

    label = "pinocchio Python loop (incl. Python overhead)"
    t = timed(loop_sie, 0.5, 3)
    _baseline(res, label, "semi_implicit_euler", "rigid body only",
              t["best_s"] / n * 1e6, detail="v += dt aba(q, v, tau); q = integrate(q, v dt)", **t)
    t = timed(loop_rk4, 0.5, 3)
    _baseline(res, label, "rk4", "rigid body only", t["best_s"] / (n // 4) * 1e6,
              detail="4 aba + 4 integrate per step", **t)
    t = timed(loop_aba, 0.5, 3)
    _baseline(res, "pinocchio aba call only (Python loop)", "one ABA", "rigid body only",
              t["best_s"] / n * 1e6, **t)

    if not hasattr(pin, "abaInParallel"):
        print("[baseline] pinocchio.abaInParallel not available: no batched number")
        return
    batches = (1024,) if quick else (1024, 16384)
    for batch in batches:
        z, x, tt = host_states(batch, np.float64)
        q = np.stack([pinocchio_configuration(zz) for zz in z], axis=1)
        v = np.ascontiguousarray(x.T)
        tau_b = np.ascontiguousarray(tt.T)
        # the vectorised integrator must match pinocchio.integrate
        dv = v * DT
        ref = np.stack([pin.integrate(model, q[:, i], dv[:, i]) for i in range(8)], axis=1)
        err = np.abs(_ff_integrate(q[:, :8], dv[:, :8]) - ref).max()
        if err > 1e-12:
            print(f"[baseline] SKIP batched pinocchio: vectorised integrate differs from "
                  f"pinocchio.integrate by {err:.2e}")
            return
        n_b = 5 if quick else 10
        for threads in (1, 2):
            pool = pin.ModelPool(model, threads)
            acc = np.zeros((model.nv, batch))

            def run_sie():
                qq, vv = q, v
                for _ in range(n_b):
                    pin.abaInParallel(threads, pool, qq, vv, tau_b, acc)
                    vv = vv + DT * acc
                    qq = _ff_integrate(qq, vv * DT)

            def run_aba():
                for _ in range(n_b):
                    pin.abaInParallel(threads, pool, q, v, tau_b, acc)

            t = timed(run_sie, 0.5, 3)
            _baseline(res, f"pinocchio abaInParallel({threads} thr) + numpy integrate",
                      "semi_implicit_euler", "rigid body only",
                      t["best_s"] / (n_b * batch) * 1e6, batch=batch, threads=threads, **t)
            t = timed(run_aba, 0.5, 3)
            _baseline(res, f"pinocchio abaInParallel({threads} thr), ABA only",
                      "one ABA", "rigid body only", t["best_s"] / (n_b * batch) * 1e6,
                      batch=batch, threads=threads, **t)


def baseline_mujoco(res, quick):
    try:
        import mujoco
        from mujoco import rollout as mj_rollout

        from jaxuvms.interop.mujoco import mujoco_model, mujoco_qpos_qvel
    except ImportError as exc:
        print(f"[baseline] mujoco skipped: {exc}")
        return
    params = rigid_body_only(seed_uvms(jnp.float64))
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    n = 3000 if quick else 20000
    for scheme, integrator in (("semi_implicit_euler", "Euler"), ("rk4", "RK4")):
        model = mujoco_model(params, integrator=integrator, dt=DT)
        data = mujoco.MjData(model)

        def initial(batch):
            z, x, _ = host_states(batch, np.float64)
            out = np.empty((batch, mujoco.mj_stateSize(model, spec)))
            for i in range(batch):
                data.qpos[:], data.qvel[:] = mujoco_qpos_qvel(z[i], x[i])
                data.time = 0.0
                mujoco.mj_getState(model, data, out[i], spec)
            return out

        s0 = initial(1)[0]

        def loop():
            mujoco.mj_setState(model, data, s0, spec)
            for _ in range(n):
                mujoco.mj_step(model, data)

        t = timed(loop, 0.5, 3)
        _baseline(res, f"mujoco mj_step Python loop ({integrator})", scheme,
                  "rigid body only", t["best_s"] / n * 1e6, integrator=integrator, **t)

        # C loop, single member, on the calling thread
        with mj_rollout.Rollout(nthread=0) as pool:
            st = s0[None]

            def run_c():
                pool.rollout(model, data, st, nstep=n)

            t = timed(run_c, 0.5, 3)
        _baseline(res, f"mujoco rollout C loop, 1 thread ({integrator})", scheme,
                  "rigid body only", t["best_s"] / n * 1e6, integrator=integrator, **t)

        batches = (1024,) if quick else (64, 1024, 16384)
        for batch in batches:
            states = initial(batch)
            nstep = max(20, min(1000, 400_000 // batch)) // (2 if quick else 1)
            out = np.empty((batch, nstep, states.shape[1]))
            for threads in ((2,) if batch < 16384 else (1, 2)):
                datas = [mujoco.MjData(model) for _ in range(threads)]
                with mj_rollout.Rollout(nthread=threads if threads > 1 else 0) as pool:
                    def run_b():
                        pool.rollout(model, datas, states, nstep=nstep, state=out)

                    t = timed(run_b, 0.5, 3)
                _baseline(res, f"mujoco rollout batched, {threads} thr ({integrator})", scheme,
                          "rigid body only", t["best_s"] / (nstep * batch) * 1e6,
                          batch=batch, threads=threads, integrator=integrator, n_steps=nstep,
                          **t)


# --------------------------------------------------------------------------------------
# 5. profile of one dynamics evaluation
# --------------------------------------------------------------------------------------
def _cho_solve(m, b):
    return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(m), b)


def _reference_forward_dynamics(p, z, x, t):
    """The Jacobian path (``M = sum J_i^T M_i J_i``, jvp for J_dot) that ``step`` used before."""
    m, h = mass_matrix_and_bias(p, z, x)
    return cholesky_solve(m, t - h)


def profile(res, quick):
    """Per-member time of the pieces of one dynamics evaluation, float64, vmapped, one call."""
    params = params_for(jnp.float64)
    batch = 1024 if quick else 4096
    zeta, xi, tau = (jnp.asarray(a) for a in host_states(batch, np.float64))
    mass, bias = jax.jit(jax.vmap(lambda z, x: mass_matrix_and_bias(params, z, x)))(zeta, xi)
    rhs = tau - bias
    pieces = {
        "forward_dynamics (CRBA + RNEA, scalar form; step uses it)": (
            jax.vmap(forward_dynamics, (None, 0, 0, 0)), (params, zeta, xi, tau)),
        "reference forward dynamics (Jacobian path + unrolled Cholesky)": (
            jax.vmap(_reference_forward_dynamics, (None, 0, 0, 0)), (params, zeta, xi, tau)),
        "mass_matrix_and_bias, Jacobian path (public)": (
            jax.vmap(mass_matrix_and_bias, (None, 0, 0)), (params, zeta, xi)),
        "mass_matrix_and_bias, chain (CRBA + RNEA, scalar form)": (
            jax.vmap(chain.mass_matrix_and_bias, (None, 0, 0)), (as_model(params), zeta, xi)),
        "body_jacobians + jvp (J, Jdot)": (
            jax.vmap(lambda p, z, x: jax.jvp(lambda q: body_jacobians(p, q), (z[6:9],),
                                             (x[6:9],)), (None, 0, 0)), (params, zeta, xi)),
        "9x9 solve: unrolled Cholesky (spatial.cholesky_solve)": (
            jax.vmap(cholesky_solve), (mass, rhs)),
        "9x9 solve: LAPACK cho_factor + cho_solve": (jax.vmap(_cho_solve), (mass, rhs)),
        "coordinate_rates": (jax.vmap(coordinate_rates), (zeta, xi)),
    }
    for name, (fn, args) in pieces.items():
        exe = jax.jit(fn).lower(*args).compile()
        t = timed(lambda: jax.block_until_ready(exe(*args)), 0.3, 7, min_rep=5)
        counts = hlo_counts(exe.as_text())
        cost = harness.xla_cost(exe)
        rec = {"piece": name, "batch": batch, "layout": "vmap", "dtype": "float64",
               "us_per_member": t["best_s"] / batch * 1e6, **t, "hlo": counts,
               "flops_per_member": cost.get("flops", float("nan")) / batch,
               "loadavg": list(os.getloadavg())}
        res.add("profile", rec)
        print(f"[profile] {name:64s} {rec['us_per_member']:7.3f} us/member "
              f"{rec['flops_per_member']:8.0f} FLOP ({counts['fusions_total']} fusions, "
              f"{counts['custom_calls']} custom calls)  load {rec['loadavg'][0]:.2f}",
              flush=True)


# --------------------------------------------------------------------------------------
# summary table
# --------------------------------------------------------------------------------------
def summarize(res, cpu):
    data = res.data
    rows = data["jaxuvms"] + data["layouts"]
    best = {}
    for r in rows:
        key = (r["dtype"], r["method"])
        if key not in best or r["us_per_member_step"] < best[key]["us_per_member_step"]:
            best[key] = r
    flops = {(f["dtype"], f["method"]): f for f in data["flops"] if f["batch"] > 1}
    summary = {"best": {}, "peak_gflops": {k: cpu["peak_gflops_" + k] for k in DTYPES}}
    lines = ["", "=" * 100, "jaxuvms best per precision and scheme", "-" * 100]
    for (dt, method), r in sorted(best.items()):
        fl = flops.get((dt, method))
        achieved = fl["flops_per_member_step"] * r["member_steps_per_s"] if fl else float("nan")
        useful = (fl["flops_unfused_per_member_step"] * r["member_steps_per_s"] if fl
                  else float("nan"))
        peak = cpu["peak_gflops_" + dt] * 1e9
        frac, frac_useful = achieved / peak, useful / peak
        summary["best"][f"{dt}/{method}"] = {
            "batch": r["batch"], "layout": r["layout"], "us": r["us_per_member_step"],
            "member_steps_per_s": r["member_steps_per_s"], "loadavg": r.get("loadavg"),
            "gflops": achieved / 1e9, "fraction_of_peak": frac,
            "gflops_unfused_count": useful / 1e9, "fraction_of_peak_unfused_count": frac_useful}
        lines.append(f"{dt:8s} {method:20s} {r['us_per_member_step']:8.3f} us/member-step "
                     f"({r['member_steps_per_s'] / 1e3:8.1f} k/s) at B={r['batch']}, "
                     f"{r['layout']}; {achieved / 1e9:6.2f} GFLOP/s executed = "
                     f"{100 * frac:5.2f}% of peak ({100 * frac_useful:5.2f}% counting the "
                     "unfused FLOPs)")
    lines += ["-" * 100, "peers vs jaxuvms float64 at its best batch/layout (same scheme; "
              "ratio = peer time / jaxuvms time, < 1: peer faster)", "-" * 100]
    for b in data["baselines"]:
        scheme = b["scheme"] if b["scheme"] in METHODS else "semi_implicit_euler"
        ref = best.get(("float64", scheme))
        ratio = b["us_per_member_step"] / ref["us_per_member_step"] if ref else float("nan")
        b["ratio_vs_jaxuvms_f64_best"] = ratio
        lines.append(f"{b['engine']:52s} {b['scheme']:20s} B={b['batch']:6d} "
                     f"{b['us_per_member_step']:9.3f} us  ratio {ratio:7.3f}  [{b['model']}]")
    lines.append("=" * 100)
    res.add("summary", summary)
    print("\n".join(lines), flush=True)


# --------------------------------------------------------------------------------------
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer batch sizes and repeats")
    ap.add_argument("--out", default=os.path.join(HERE, "results", "step_throughput.json"))
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument("--no-baselines", action="store_true")
    ap.add_argument("--no-layouts", action="store_true")
    ap.add_argument("--batches", type=int, nargs="+", metavar="B",
                    help="batch sizes of the main sweep (default: 1 64 1024 4096 with --quick, "
                         "1 4 16 64 256 1024 4096 16384 otherwise)")
    ap.add_argument("--no-flops", action="store_true")
    args = ap.parse_args(argv)
    faulthandler.enable()

    meta = {"quick": args.quick, "dt": DT, "current": CURRENT,
            "pinocchio": harness.package_version("pin"),
            "mujoco": harness.package_version("mujoco")}
    res = harness.Results(args.out, __file__, argv, meta=meta, check={}, jaxuvms=[], layouts=[],
                          flops=[], baselines=[], profile=[], summary={})
    cpu = res["machine"]
    print(f"[meta] {harness.describe(cpu)}; {cpu['mhz']} MHz; peak "
          f"{cpu['peak_gflops_float64']:.1f} GFLOP/s float64 ({cpu['peak_assumption']}); "
          f"jax {jax.__version__}", flush=True)
    t_start = time.perf_counter()

    check_numpy_model(res)

    batches = (1, 64, 1024, 4096) if args.quick else (1, 4, 16, 64, 256, 1024, 4096, 16384)
    if args.batches:
        if min(args.batches) < 1:
            ap.error(f"--batches: each must be >= 1, got {args.batches}")
        batches = tuple(args.batches)
    for dtype_name in DTYPES:
        for method in METHODS:
            for batch in batches:
                res.add("jaxuvms", measure_jaxuvms(dtype_name, method, batch, "vmap",
                                                   args.quick))
    for dtype_name in DTYPES if not args.no_flops else ():
        for method in METHODS:
            for batch in (1, 64):
                res.add("flops", flops_record(dtype_name, method, batch, cpu))

    if not args.no_layouts:
        for dtype_name in DTYPES:
            for method in METHODS:
                for batch in (4096,) if args.quick else (16384,):
                    for layout, chunk, threads in (("chunks of 64", 64, 1),
                                                   ("chunks of 256", 256, 1),
                                                   ("2 threads", None, 2),
                                                   ("2 threads x chunks of 256", 256, 2)):
                        res.add("layouts", measure_jaxuvms(dtype_name, method, batch, layout,
                                                           args.quick, chunk, threads))

    if not args.no_baselines:
        baseline_numpy(res, args.quick)
        baseline_pinocchio(res, args.quick)
        baseline_mujoco(res, args.quick)
    if not args.no_profile:
        profile(res, args.quick)
    summarize(res, cpu)
    res.data["meta"]["total_s"] = time.perf_counter() - t_start
    res.data["meta"]["loadavg_end"] = list(os.getloadavg())
    res.save()
    print(f"[done] {res.data['meta']['total_s']:.0f} s; results in {args.out}")


if __name__ == "__main__":
    main()
