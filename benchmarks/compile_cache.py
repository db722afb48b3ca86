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
    python benchmarks/compile_cache.py --cases tune --compare-with /tmp/base --rounds 3

``--compare-with DIR`` times second runs of this checkout against the ``jaxuvms`` in DIR (a
``git worktree`` of a baseline, put first on the subprocesses' ``PYTHONPATH``): each fills its
own cache folder with a first run, then ``--rounds`` rounds each run both again (this,
baseline, this, ...), so a change to what a cached run still does (import, tracing, the
simulation) is measured against its baseline in the same hour; no cache-off run.
"""

from __future__ import annotations

import argparse
import os
import shlex
import statistics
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


def run_once(argv: list[str], cache: str, work: Path, timeout: float, package=None) -> dict:
    """One run of ``python -m jaxuvms`` with the cache folder ``cache`` (or ``off``); with
    ``package``, the ``jaxuvms`` in that folder (first on ``PYTHONPATH``)."""
    out = tempfile.mkdtemp(prefix="run-", dir=work)
    cmd = [sys.executable, "-m", "jaxuvms", "--compile-cache", cache,
           *[a.replace("{out}", out) for a in argv]]
    env = None
    if package:
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            filter(None, [package, os.environ.get("PYTHONPATH")])))
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{shlex.join(cmd)} exited {done.returncode}:\n{done.stderr[-2000:]}")
    return {"wall_s": wall, "load_average_after": list(os.getloadavg())}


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
    ap.add_argument("--compare-with", metavar="DIR",
                    help="time second runs against the jaxuvms in DIR (a baseline checkout)")
    ap.add_argument("--rounds", type=int, default=3, help="with --compare-with: rounds")
    ap.add_argument("--out", default="benchmarks/results/compile_cache.json")
    args = ap.parse_args(argv)
    if args.rounds < 1:
        ap.error(f"--rounds: >= 1, got {args.rounds}")
    if args.compare_with and not os.path.isdir(os.path.join(args.compare_with, "jaxuvms")):
        ap.error(f"--compare-with: {args.compare_with} holds no jaxuvms package")
    res = harness.Results(args.out, __file__, argv, runs={}, compare={},
                          baseline=args.compare_with and os.path.abspath(args.compare_with))
    print(f"[machine] {harness.describe(res['machine'])}", flush=True)
    table = cases(args)
    if args.compare_with:
        return compare(res, args, table)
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


def compare(res, args, table) -> int:
    """``--compare-with``: per case, a first run of each checkout into its own cache folder,
    then ``--rounds`` rounds of second runs, this checkout then the baseline."""
    packages = {"this": None, "baseline": os.path.abspath(args.compare_with)}
    with tempfile.TemporaryDirectory(prefix="jaxuvms-cc-") as tmp:
        work = Path(tmp)
        for name in args.cases:
            record = {"command": shlex.join(["python", "-m", "jaxuvms", "--compile-cache",
                                             "DIR", *table[name]]), "first": {},
                      "second": {label: [] for label in packages}}
            caches = {label: str(work / f"cache-{name}-{label}") for label in packages}
            for label, package in packages.items():
                record["first"][label] = run_once(table[name], caches[label], work,
                                                  args.timeout, package)
                res.add("compare", {name: record})
                print(f"[{name}] first run, {label}: "
                      f"{record['first'][label]['wall_s']:.1f} s", flush=True)
            for k in range(args.rounds):
                for label, package in packages.items():
                    record["second"][label].append(
                        run_once(table[name], caches[label], work, args.timeout, package))
                    res.add("compare", {name: record})
                print(f"[{name}] round {k + 1}: second run " + ", ".join(
                    f"{label} {record['second'][label][-1]['wall_s']:.1f} s"
                    for label in packages), flush=True)
            walls = {label: [r["wall_s"] for r in record["second"][label]] for label in packages}
            record["second_median_s"] = {label: statistics.median(w) for label, w in walls.items()}
            record["rounds_this_faster"] = sum(a < b for a, b in zip(walls["this"],
                                                                      walls["baseline"]))
            res.add("compare", {name: record})
            med = record["second_median_s"]
            print(f"[{name}] second run, median: this {med['this']:.1f} s, baseline "
                  f"{med['baseline']:.1f} s ({med['this'] / med['baseline']:.2f}x; this faster "
                  f"in {record['rounds_this_faster']} of {args.rounds} rounds)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
