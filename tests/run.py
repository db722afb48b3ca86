"""Run the test suite as one pytest process per test folder, several folders at once.

``make test`` calls this. One process per folder (and one for the top-level ``test_*.py``
files): a single process that compiled every folder's XLA programs crashed once inside the
XLA:CPU compiler (segmentation fault after ~200 tests), and so did the tests/dynamics process
once it held 24 files (an abort inside XLA's compile after ~180 tests, a test that passes
alone); so a folder of more than ``FILES_PER_GROUP`` test files runs as several processes of
consecutive files.
Most of the suite's time is XLA compilation, which runs on one core, so folders run in parallel,
as many at once as there are cores (at most one per 6 GiB of memory: a folder's process peaks
near 4.5 GiB), the heaviest folders first. Each folder's output is printed whole when it ends,
with its wall time; the exit status is 1 if any folder failed.

Usage: ``python tests/run.py [--jobs N] [pytest options...]`` (e.g. ``-m slow``).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

TESTS = Path(__file__).resolve().parent
# Longest first (wall times of the last full runs), so the slowest folder never starts last.
HEAVY_FIRST = ("control", "dynamics", "sweep", "tune", "hardware", "bench")
GIB_PER_JOB = 6
FILES_PER_GROUP = 12


def _chunks(folder: str) -> list[list[str]]:
    """The folder as one group, or its test files in consecutive groups of at most
    ``FILES_PER_GROUP``."""
    files = sorted(str(p) for p in (TESTS / folder).glob("test_*.py"))
    if len(files) <= FILES_PER_GROUP:
        return [[str(TESTS / folder)]]
    n = -(-len(files) // FILES_PER_GROUP)
    size = -(-len(files) // n)
    return [files[i:i + size] for i in range(0, len(files), size)]


def groups() -> list[list[str]]:
    folders = sorted(p.name for p in TESTS.iterdir()
                     if p.is_dir() and any(p.glob("test_*.py")))
    order = [f for f in HEAVY_FIRST if f in folders] + [f for f in folders if f not in HEAVY_FIRST]
    out = [chunk for f in order for chunk in _chunks(f)]
    top = sorted(str(p) for p in TESTS.glob("test_*.py"))
    if top:
        out.insert(min(len(out), len(HEAVY_FIRST) - 2), top)
    return out


def default_jobs() -> int:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):
        memory = GIB_PER_JOB
    return max(1, min(cores or 1, int(memory // GIB_PER_JOB)))


def run_group(paths: list[str], extra: list[str]) -> tuple[list[str], int, float, str]:
    start = time.monotonic()
    with tempfile.TemporaryFile(mode="w+") as log:
        rc = subprocess.call([sys.executable, "-m", "pytest", *paths, *extra],
                             stdout=log, stderr=subprocess.STDOUT, cwd=TESTS.parent)
        log.seek(0)
        return paths, rc, time.monotonic() - start, log.read()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=int(os.environ.get("TEST_JOBS", 0)) or None,
                        help="folders at once (default: cores, at most one per 6 GiB; "
                             "env TEST_JOBS)")
    args, extra = parser.parse_known_args(argv)
    jobs = args.jobs or default_jobs()
    if jobs < 1:
        parser.error(f"--jobs: must be >= 1, got {jobs}")
    todo = groups()
    print(f"{len(todo)} test groups, {jobs} at once", flush=True)
    failed = []
    start = time.monotonic()
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(run_group, paths, extra) for paths in todo]
        for future in futures:
            paths, rc, wall, output = future.result()
            name = " ".join(os.path.relpath(p, TESTS.parent) for p in paths)
            print(f"== pytest {name}  (exit {rc}, {wall:.0f} s)\n{output}", flush=True)
            if rc not in (0, 5):  # 5: nothing collected (e.g. -m slow on a folder with none)
                failed.append(name)
    print(f"== {len(todo)} groups in {time.monotonic() - start:.0f} s; "
          + (f"FAILED: {', '.join(failed)}" if failed else "all passed"), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
