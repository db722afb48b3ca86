"""Throughput of ``jaxuvms.studies.sweep.run_sweep``: member-steps per second vs members, host
devices and chunk size.

For each device count (a child process per count, ``XLA_FLAGS=--xla_force_host_platform_
device_count=N`` set before JAX starts) the sweep of the joint task under ``default_spec()``
runs ``members`` members as one chunk, twice, each timed end to end (host sampling, transfer,
closed loop, results back; ``run_sweep`` traces and compiles its chunk program on every call,
so both include that) and, where there is more than one chunk, after its first chunk (the
sweep's own ``member_steps_per_s_after_first_chunk``: its steady state). At the largest
member count the smaller chunk sizes are timed as well (their functions are already compiled),
with each ``--workers`` count (chunks run at once on that many host threads).
Every record carries the load average at that moment: the machine is shared. The JSON (--out)
starts with the command as run and the machine (``harness.machine``: CPU model, SIMD flags,
cores, load), each child's ``XLA_FLAGS`` beside it, and is rewritten after every record.

    python benchmarks/sweep_throughput.py                      # BS, 2 s, members 16 128 1024
    python benchmarks/sweep_throughput.py --controller DL --members 16 64 256 1024 --devices 1 2
    python benchmarks/sweep_throughput.py --controller DL --members 512 2048 --devices 1 \
        --workers 1 2 --duration 1
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import harness


def child(args) -> None:
    import jax

    jax.config.update("jax_enable_x64", args.dtype == "float64")
    from jaxuvms.studies.sweep import SweepConfig, run_sweep
    from jaxuvms.studies.uncertainty import default_spec

    assert len(jax.local_devices()) == args.child, jax.local_devices()
    spec = default_spec()
    records = []

    def timed(members, chunk, workers=1):
        config = SweepConfig(controllers=(args.controller,), members=members, chunk=chunk,
                             duration=args.duration, dtype=args.dtype)
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        res = run_sweep(config, spec, progress=False, workers=workers)
        wall = time.perf_counter() - t0
        # run_sweep traces and compiles its chunk program on every call (the first chunk runs
        # alone): the chunks after the first are its steady state
        after = res["timing"]["per_controller"][args.controller][
            "member_steps_per_s_after_first_chunk"]
        return {"devices": args.child, "members": members, "chunk": chunk, "workers": workers,
                "n_steps": config.n_steps, "wall_s": wall,
                "member_steps_per_s": members * config.n_steps / wall,
                "us_per_member_step": wall / (members * config.n_steps) * 1e6,
                "us_per_member_step_after_first_chunk": None if after is None else 1e6 / after,
                "diverged": int(res["members"][args.controller]["diverged"].sum()),
                "load_before": load0, "load_after": os.getloadavg()[0]}

    for members in args.members:
        first = timed(members, members)
        rec = timed(members, members)
        rec["first_call_s_including_compile"] = first["wall_s"]
        records.append(rec)
        print(json.dumps(rec), flush=True)
    largest = max(args.members)
    for chunk in sorted(m for m in args.members if m < largest):
        for workers in args.workers:
            rec = timed(largest, chunk, workers)
            records.append(rec)
            print(json.dumps(rec), flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--controller", default="BS", choices=("BS", "NN", "DL", "DL_SMOOTH"))
    p.add_argument("--members", type=int, nargs="+", default=[16, 128, 1024])
    p.add_argument("--devices", type=int, nargs="+", default=[1, 2])
    p.add_argument("--duration", type=float, default=2.0, help="seconds of the joint task")
    p.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "results" /
                   "sweep_throughput.json")
    p.add_argument("--workers", type=int, nargs="+", default=[1],
                   help="run_sweep workers to time at the largest member count with the "
                        "smaller chunk sizes")
    p.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child is not None:
        child(args)
        return
    result = harness.Results(args.out, __file__, controller=args.controller,
                             duration_s=args.duration, dtype=args.dtype, child_xla_flags={},
                             records=[])
    print("machine:", harness.describe(result["machine"]), flush=True)
    for n in args.devices:
        env = {**os.environ, "JAX_PLATFORMS": "cpu",
               "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "") +
                             f" --xla_force_host_platform_device_count={n}").strip()}
        result.add("child_xla_flags", {str(n): env["XLA_FLAGS"]})
        cmd = [sys.executable, __file__, "--child", str(n), "--controller", args.controller,
               "--duration", str(args.duration), "--dtype", args.dtype, "--members",
               *map(str, args.members), "--workers", *map(str, args.workers)]
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True)
        for line in proc.stdout:
            rec = json.loads(line)
            result.add("records", rec)
            print(f"devices {rec['devices']} members {rec['members']:5d} chunk {rec['chunk']:5d} "
                  f"workers {rec['workers']}: "
                  f"{rec['us_per_member_step']:7.2f} us/member-step "
                  f"({rec['member_steps_per_s']:.3g} member-steps/s; after the first chunk "
                  f"{rec['us_per_member_step_after_first_chunk'] or float('nan'):.2f}), load "
                  f"{rec['load_before']:.1f}-{rec['load_after']:.1f}", flush=True)
        if proc.wait():
            raise SystemExit(f"child with {n} devices failed ({proc.returncode})")
    result.add("finished_utc", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))


if __name__ == "__main__":
    main()
