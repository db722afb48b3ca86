"""Second runs against first: what JAX's persistent compilation cache saves the CLI.

Each case is a ``python -m jaxuvms`` command run as a user runs it, in a subprocess, three times
in a row: with the cache off (``--compile-cache off``: what every run cost before the cache),
then with an empty cache folder (the first run: compiles and writes the cache), then again with
that folder (the second run: loads every program). Wall times, the cache's size and the load
average are written to the JSON after each run.

    python benchmarks/compile_cache.py                       # reproduce, sweep, tune
    python benchmarks/compile_cache.py --cases sweep tune    # some of them
    python benchmarks/compile_cache.py --cases sweep --sweep-members 8 --sweep-duration 1
    python benchmarks/compile_cache.py --cases tune --tune-args "--controller NN --members 2"
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import harness


def cases(args) -> dict:
    """name -> the command's arguments after ``jaxuvms`` (``{out}`` is the run's folder)."""
    return {
        "reproduce": ["reproduce", "--out", "{out}", *shlex.split(args.reproduce_args)],
        "sweep": ["sweep", "--out", "{out}", "--members", str(args.sweep_members),
                  "--duration", f"{args.sweep_duration:g}"],
        "tune": ["tune", "--out", "{out}", "--iterations", "1", *shlex.split(args.tune_args)],
    }


def run_once(argv: list[str], cache: str, work: Path, timeout: float) -> dict:
    out = tempfile.mkdtemp(prefix="run-", dir=work)
    cmd = [sys.executable, "-m", "jaxuvms", "--compile-cache", cache,
           *[a.replace("{out}", out) for a in argv]]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{shlex.join(cmd)} exited {done.returncode}:\n{done.stderr[-2000:]}")
    return {"wall_s": wall, "load_average_after": list(__import__("os").getloadavg())}


def cache_size(folder: Path) -> dict:
    files = [p for p in folder.rglob("*") if p.is_file()]
    return {"entries": len(files), "bytes": sum(p.stat().st_size for p in files)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", nargs="+", choices=("reproduce", "sweep", "tune"),
                    default=["reproduce", "sweep", "tune"])
    ap.add_argument("--sweep-members", type=int, default=16)
    ap.add_argument("--sweep-duration", type=float, default=2.0)
    ap.add_argument("--reproduce-args", default="",
                    help="more options of reproduce, e.g. '--no-tasks --no-bench --duration 10'")
    ap.add_argument("--tune-args", default="",
                    help="more options of tune, e.g. '--controller NN --members 2'")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per run")
    ap.add_argument("--out", default="benchmarks/results/compile_cache.json")
    args = ap.parse_args(argv)
    res = harness.Results(args.out, __file__, argv, runs={})
    print(f"[machine] {harness.describe(res['machine'])}", flush=True)
    table = cases(args)
    with tempfile.TemporaryDirectory(prefix="jaxuvms-cc-") as tmp:
        work = Path(tmp)
        for name in args.cases:
            cache = work / f"cache-{name}"
            record = {"command": shlex.join(["python", "-m", "jaxuvms", "--compile-cache",
                                             "DIR|off", *table[name]])}
            for label, folder in (("cache_off", "off"), ("first", str(cache)),
                                  ("second", str(cache))):
                record[label] = run_once(table[name], folder, work, args.timeout)
                if label == "first":
                    record["cache"] = cache_size(cache)
                res.add("runs", {name: record})
                print(f"[{name}] {label}: {record[label]['wall_s']:.1f} s", flush=True)
            record["second_over_first"] = record["second"]["wall_s"] / record["first"]["wall_s"]
            record["second_over_off"] = record["second"]["wall_s"] / record["cache_off"]["wall_s"]
            res.add("runs", {name: record})
            print(f"[{name}] second / first {record['second_over_first']:.2f}, second / off "
                  f"{record['second_over_off']:.2f}, cache {record['cache']['entries']} files "
                  f"{record['cache']['bytes'] / 2**20:.1f} MiB", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
