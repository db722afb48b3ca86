"""Scale of a DL sweep on a ``jax.distributed`` cluster of local processes (issue 19, item 6):
member-steps per second against the number of processes, and the distributed path's overhead
against a plain one-process run at equal work.

Every case runs the same sweep (``run_sweep``: DL on the joint task, ``--members`` members in
chunks of ``--chunk``, ``--duration`` s at 1 kHz, float64, its chunk files written to a fresh
folder): ``plain`` is one process that joins no cluster; ``P`` processes (each of
``--processes``) are children on 127.0.0.1 that join one cluster (``studies.cluster.join``, a
free port, Gloo), process ``p`` running the chunks ``c % P == p`` and process 0 merging them
after the barrier, as ``jaxuvms sweep --coordinator ...`` does.

Every case's processes are started once, at once, and each runs a warm-up sweep of one chunk
per process (its compile), then waits. The cases then run in interleaved rounds (plain, 1,
2, 4, plain, 1, ...: ``harness.interleaved``, one untimed round first), the same sweep each
time into a fresh folder, so that the cases of one round see the same machine and no round
pays JAX's import, the joining or a compile. A case's time is taken on its process 0 from a
barrier at the round's start to the end of ``run_sweep`` (its chunks, the barrier, the
merge). Reported: per case the median wall time and rate over the rounds and, in each round,
its wall time over the plain run's (for the 1-process cluster, 1 + the distributed path's
overhead at equal work), median and range; the load average before and after each run (the
machine may be shared).

    python benchmarks/cluster_scale.py                              # 1, 2, 4 processes
    python benchmarks/cluster_scale.py --processes 1 2 --members 256 --chunk 32 --duration 0.5

The JSON (``--out``) starts with the command and the machine (``harness.machine``: CPU model,
SIMD flags, cores, load) and is rewritten after every case.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import harness

DEADLINE = 3600  # s for one case's processes
HEARTBEAT = 600  # s; JAX's 100 s ended a 4-process case when the shared machine stalled


def case_name(n: int, cluster: bool) -> str:
    return f"cluster, {n} process{'es' if n > 1 else ''}" if cluster else "plain"


PREFIX = "cluster_scale: "  # the children's lines to the parent (JAX and Gloo print too)


def say(record) -> None:
    print(PREFIX + json.dumps(record), flush=True)


def child(args) -> None:
    """One process of a case: joins its cluster (unless plain), runs a warm-up sweep of one
    chunk per process (its compile), says it is ready, then runs the measured sweep once for
    every ``round K`` line on its stdin, into a fresh folder, until ``end``."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxuvms.studies.cluster import barrier, join, leave
    from jaxuvms.studies.sweep import SweepConfig, run_sweep

    cluster = args.port is not None
    if cluster:
        join({"coordinator_address": f"127.0.0.1:{args.port}", "num_processes": args.of,
              "process_id": args.child, "heartbeat_timeout_seconds": HEARTBEAT})
    folder = Path(args.folder)
    warm = SweepConfig(controllers=("DL",), members=args.chunk * args.of, chunk=args.chunk,
                       duration=args.duration)
    run_sweep(warm, out=folder / "warm", progress=False)
    config = SweepConfig(controllers=("DL",), members=args.members, chunk=args.chunk,
                         duration=args.duration)
    say({"ready": args.child})
    for line in sys.stdin:
        if line.strip() == "end":
            break
        k = int(line.split()[1])
        if cluster:
            barrier(f"cluster_scale round {k} start", DEADLINE)
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        res = run_sweep(config, out=folder / f"run{k}", progress=False)
        wall = time.perf_counter() - t0
        if args.child != 0:
            say({"done": k})
            continue
        assert res["complete"], "the measured sweep is incomplete"
        steps = args.members * config.n_steps
        say({"case": case_name(args.of, cluster), "call": k,
             "processes": args.of, "cluster": cluster, "members": args.members,
             "chunk": args.chunk, "n_steps": config.n_steps, "wall_s": wall,
             "member_steps_per_s": steps / wall,
             "diverged": int(res["members"]["DL"]["diverged"].sum()),
             "load_before": load0, "load_after": os.getloadavg()[0]})
    if cluster:
        leave()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Case:
    """The processes of one case (plain, or a cluster of ``n``), started once and kept: each
    round runs their measured sweep again (``child``), so no round pays the import, the
    joining or the compile, and the cases of one round see the same machine."""

    def __init__(self, args, n: int, cluster: bool, folder: str):
        env = {k: v for k, v in os.environ.items()
               if not k.startswith(("SLURM_", "OMPI_", "PMI", "JAX_COORDINATOR"))}
        env.update(JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
        self.name = case_name(n, cluster)
        port = str(free_port()) if cluster else None
        self.procs = []
        for i in range(n):
            cmd = [sys.executable, __file__, "--child", str(i), "--of", str(n),
                   "--folder", folder, "--members", str(args.members), "--chunk",
                   str(args.chunk), "--duration", str(args.duration)]
            if port is not None:
                cmd += ["--port", port]
            self.procs.append(subprocess.Popen(cmd, env=env, stdin=subprocess.PIPE,
                                               stdout=subprocess.PIPE, text=True))

    def _read(self, proc) -> dict:
        for line in proc.stdout:
            if line.startswith(PREFIX):
                return json.loads(line[len(PREFIX):])
        raise SystemExit(f"{self.name}: a process ended (exit status {proc.wait()})")

    def ready(self) -> None:
        for proc in self.procs:
            self._read(proc)

    def run(self, k: int) -> dict:
        """Round ``k``: every process runs the measured sweep; process 0's record."""
        for proc in self.procs:
            proc.stdin.write(f"round {k}\n")
            proc.stdin.flush()
        return [self._read(proc) for proc in self.procs][0]

    def close(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                try:
                    proc.stdin.write("end\n")
                    proc.stdin.close()
                    proc.wait(timeout=60)
                except (OSError, subprocess.TimeoutExpired):
                    proc.kill()
                    proc.wait()


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--processes", type=int, nargs="+", default=[1, 2, 4])
    p.add_argument("--members", type=int, default=512)
    p.add_argument("--chunk", type=int, default=64)
    p.add_argument("--duration", type=float, default=1.0, help="seconds of the joint task")
    p.add_argument("--rounds", type=int, default=5, help="rounds of plain, 1, 2, 4 ...")
    p.add_argument("--out", type=Path, default=Path(__file__).parent / "results" /
                   "cluster_scale.json")
    p.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--of", type=int, default=1, help=argparse.SUPPRESS)
    p.add_argument("--port", default=None, help=argparse.SUPPRESS)
    p.add_argument("--folder", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child is not None:
        child(args)
        return
    if args.rounds < 1:
        p.error(f"--rounds: must be >= 1, got {args.rounds}")
    for n in args.processes:
        if n < 1 or args.members % (args.chunk * n):
            p.error(f"--members: must be a multiple of --chunk x each of --processes "
                    f"({args.chunk} x {n}), got {args.members}")
    result = harness.Results(args.out, __file__, controller="DL", members=args.members,
                             chunk=args.chunk, duration_s=args.duration, rounds=args.rounds,
                             records=[], summary=None)
    print("machine:", harness.describe(result["machine"]), flush=True)
    with tempfile.TemporaryDirectory(prefix="cluster_scale-") as tmp:
        cases = []
        try:
            for n, cluster in [(1, False)] + [(n, True) for n in args.processes]:
                folder = Path(tmp) / f"{n}-{cluster}"
                folder.mkdir()
                cases.append(Case(args, n, cluster, str(folder)))
            for case in cases:  # their warm-ups (compiles) at once: not timed
                case.ready()
            calls = {case.name: functools.partial(measured, case, result) for case in cases}
            timing = harness.interleaved(calls, args.rounds, warmup_calls=1, self_timed=True)
        finally:
            for case in cases:
                case.close()
    result.add("interleaved", timing)
    result.add("summary", summary(timing, result["records"]))
    for name, row in result["summary"].items():
        print(f"{name:>22}: median {row['median_wall_s']:.2f} s, "
              f"{row['median_member_steps_per_s']:.4g} member-steps/s; wall / plain's in its "
              f"round: median {row['median_wall_over_plain']:.3f} "
              f"(range {row['min_wall_over_plain']:.3f}-{row['max_wall_over_plain']:.3f})")
    result.add("finished_utc", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))


def measured(case, result) -> float:
    """One round of ``case`` (``harness.interleaved``'s call): its record kept, its seconds."""
    rec = case.run(len(result["records"]))
    result.add("records", rec)
    print(f"{rec['case']:>22}: {rec['wall_s']:7.2f} s, {rec['member_steps_per_s']:.4g} "
          f"member-steps/s, load {rec['load_before']:.1f}-{rec['load_after']:.1f}", flush=True)
    return rec["wall_s"]


def summary(timing: dict, records) -> dict:
    """Per case, over the timed rounds (``harness.interleaved``'s result): the median wall
    time and rate, and its wall time over the plain run's of the same round (for the
    1-process cluster, 1 + the distributed path's overhead at equal work) as median and
    range; the loads of its records."""
    plain = [r[0] for r in timing["samples_s"]["plain"]]
    steps = records[0]["members"] * records[0]["n_steps"]
    timed = records[timing["per_round"] * len(timing["order"]):]  # after the warm-up round
    out = {}
    for name, rounds in timing["samples_s"].items():
        walls = [r[0] for r in rounds]
        ratios = [w / p for w, p in zip(walls, plain)]
        out[name] = {"median_wall_s": statistics.median(walls),
                     "median_member_steps_per_s": steps / statistics.median(walls),
                     "median_wall_over_plain": statistics.median(ratios),
                     "min_wall_over_plain": min(ratios), "max_wall_over_plain": max(ratios),
                     "loads": [(r["load_before"], r["load_after"]) for r in timed
                               if r["case"] == name]}
    return out


if __name__ == "__main__":
    main()
