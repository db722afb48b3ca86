"""What every benchmark here shares: the machine it ran on, timers, interleaved rounds, JSON.

``machine()`` describes where a figure was measured: CPU model and vendor (``/proc/cpuinfo``;
``platform.processor()`` is empty on many Linux machines), the SIMD flags that matter for
vectorised float64 code, the logical cores this process may use, cache sizes, nominal clock,
load average, platform, Python, jax/jaxlib, XLA's backend and ``XLA_FLAGS``, Python's collector
thresholds, and an estimate
of the peak FLOP/s (``peak_flops``, its assumptions stated in the dict). ``describe()`` turns it
into the one line that printed tables carry, e.g. "AMD EPYC (AVX2, FMA; no AVX-512), 2 cores,
load 1.3".

``Results`` is the JSON a script writes: the command as run (``python benchmarks/<script>
<argv>``), the git commit, the machine dict, then the script's own sections; rewritten
atomically (temporary file + ``os.replace``) after each measurement, so an interrupted run
keeps what it measured. ``timed`` is a best/median timer, ``interleaved`` times several
contenders in rounds (A, B, A, B, ...) so that a change of the shared machine's load falls on
all of them alike, with per-round medians and the rounds each contender won.

A script beside this file imports it as ``import harness`` (Python puts the script's folder on
``sys.path``); ``jaxuvms`` is installed in the environment, so no script edits ``sys.path``.
"""

from __future__ import annotations

import datetime
import faulthandler
import gc
import json
import os
import platform
import re
import shlex
import statistics
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

SIMD_PREFIXES = ("sse4_2", "avx", "fma", "amx")  # also every avx512* and amx* flag

# As the commands: each rollout's loop one XLA:CPU kernel unless JAXUVMS_XLA_LOOPS=xla-default
# (jaxuvms.cli.xla_cpu; XLA reads it when JAX starts its backend, after this import).
GIVEN_XLA_FLAGS = os.environ.get("XLA_FLAGS", "")  # as the script was started, before that
try:
    from jaxuvms.cli import xla_cpu
except ImportError:  # a baseline checkout (PYTHONPATH) from before the option
    pass
else:
    if xla_cpu.resolve(None) == "one-kernel":
        xla_cpu.enable()
# As the commands: Python's collector relaxed while tracing (jaxuvms.cli.python_gc), here for
# the whole script; the thresholds in force at the start are kept for comparisons.
GIVEN_GC_THRESHOLDS = gc.get_threshold()
try:
    from jaxuvms.cli import python_gc
except ImportError:  # a baseline checkout from before it
    pass
else:
    gc.set_threshold(*python_gc.THRESHOLDS)


# --------------------------------------------------------------------------------------
# the machine
# --------------------------------------------------------------------------------------
def _cpuinfo(text: str) -> dict:
    """The first processor's fields of ``/proc/cpuinfo`` text (``key: value`` lines)."""
    fields = {}
    for line in text.splitlines():
        if not line.strip():
            if fields:
                break
            continue
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    return fields


def _size_kib(text: str) -> int | None:
    """``"512K"``, ``"32768K"``, ``"1M"``, ``"512 KB"`` -> KiB."""
    match = re.fullmatch(r"\s*(\d+)\s*([KMG]?)i?B?\s*", text, re.I)
    if not match:
        return None
    return int(match.group(1)) * {"": 1, "K": 1, "M": 1024, "G": 1024**2}[match.group(2).upper()]


def _caches(sys_cpu: Path, cpuinfo: dict) -> dict:
    """Cache sizes in KiB per instance (L1d, L1i, L2, L3) from /sys; ``/proc/cpuinfo``'s
    "cache size" (the last-level cache on Intel, L2 on AMD) where /sys says nothing."""
    out = {}
    for index in sorted(sys_cpu.glob("cache/index*")):
        try:
            level = (index / "level").read_text().strip()
            kind = (index / "type").read_text().strip()
            size = _size_kib((index / "size").read_text())
        except OSError:
            continue
        name = f"L{level}" + {"Data": "d", "Instruction": "i"}.get(kind, "")
        if size is not None:
            out[f"{name}_kib"] = size
    if not out and "cache size" in cpuinfo:
        out["cpuinfo_cache_size_kib"] = _size_kib(cpuinfo["cache size"])
    return out


def peak_flops(flags, mhz: float | None, cores: int) -> dict:
    """Peak FLOP/s estimate from the SIMD flags, the nominal clock and the core count.

    float64 lanes per vector: 8 with AVX-512, 4 with AVX or AVX2, 2 with SSE only. With FMA,
    two FMA units per core are assumed (Intel Xeon Scalable Gold/Platinum and Sapphire Rapids
    with 512-bit units; Haswell and later and AMD Zen 1-3 with 256-bit units); each FMA counts
    two FLOP. Without FMA one add and one multiply unit. float32 has twice the lanes. Nominal
    clock, no turbo, all ``cores`` busy: an upper bound the code never reaches.
    """
    flags = set(flags)
    lanes64 = 8 if "avx512f" in flags else 4 if flags & {"avx", "avx2"} else 2
    fma = "fma" in flags
    units = 2
    per_cycle64 = lanes64 * 2 * units if fma else lanes64 * 2
    ghz = (mhz or 2000.0) / 1000.0
    if "avx512f" in flags:
        basis = ("512-bit units: Xeon Scalable Gold/Platinum, Sapphire Rapids; parts with one "
                 "unit or a 256-bit datapath, e.g. AMD Zen 4, reach half")
    elif fma:
        basis = "256-bit units: AVX2, Haswell and later, AMD Zen 1-3"
    else:
        basis = "no FMA: one add and one multiply unit per core"
    return {
        "lanes_float64": lanes64,
        "fma_units_assumed": units if fma else 0,
        "flop_per_cycle_float64": per_cycle64,
        "flop_per_cycle_float32": 2 * per_cycle64,
        "peak_gflops_float64": cores * ghz * per_cycle64,
        "peak_gflops_float32": cores * ghz * 2 * per_cycle64,
        "peak_assumption": (f"{cores} cores x {ghz:.2f} GHz (nominal) x {per_cycle64} float64 "
                            f"FLOP/cycle ({lanes64} lanes x "
                            + (f"{units} FMA units x 2" if fma else "2") + f"; {basis}); "
                            "float32 twice that; no turbo"),
    }


def package_version(name: str) -> str | None:
    """The installed version of distribution ``name``, or None."""
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def machine(cpuinfo_path="/proc/cpuinfo", sys_cpu="/sys/devices/system/cpu/cpu0") -> dict:
    """Where this process runs: CPU, SIMD flags, cores, caches, clock, load, software, peak."""
    try:
        info = _cpuinfo(Path(cpuinfo_path).read_text())
    except OSError:
        info = {}
    all_flags = info.get("flags", "").split()
    flags = sorted(f for f in all_flags if f.startswith(SIMD_PREFIXES))
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    model = info.get("model name") or platform.processor() or platform.machine()
    # the nominal clock: the "@ 2.90GHz" of Intel's model name, else cpuinfo's "cpu MHz"
    # (the current clock where the kernel reports it, the nominal one on most VMs)
    at_ghz = re.search(r"@\s*([\d.]+)\s*GHz", model)
    if at_ghz:
        mhz, mhz_source = 1000.0 * float(at_ghz.group(1)), "model name"
    elif "cpu MHz" in info:
        mhz, mhz_source = float(info["cpu MHz"]), "/proc/cpuinfo cpu MHz"
    else:
        mhz, mhz_source = None, "unknown (2 GHz assumed for the peak)"
    out = {
        "cpu_model": model,
        "vendor": info.get("vendor_id"),
        "cpu_family": info.get("cpu family"),
        "simd_flags": flags,
        "cores": cores,
        "cores_online": os.cpu_count(),
        "cache": _caches(Path(sys_cpu), info),
        "mhz": mhz,
        "mhz_source": mhz_source,
        "load_average": list(os.getloadavg()),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": package_version("numpy"),
        "jax": package_version("jax"),
        "jaxlib": package_version("jaxlib"),
        "xla_backend": None,
        "xla_flags": os.environ.get("XLA_FLAGS"),
        "gc_thresholds": list(gc.get_threshold()),
    }
    if "jax" in sys.modules:  # the backend only where the script uses JAX (it starts XLA)
        out["xla_backend"] = sys.modules["jax"].default_backend()
    out.update(peak_flops(all_flags, mhz, cores))
    return out


def describe(m: dict) -> str:
    """One line for printed tables: "AMD EPYC (AVX2, FMA; no AVX-512), 2 cores, load 1.3"."""
    flags = set(m.get("simd_flags", ()))
    simd = ["AVX2" if "avx2" in flags else "AVX" if "avx" in flags else
            "SSE4.2" if "sse4_2" in flags else "no AVX"]
    if "avx512f" in flags:
        simd.append("AVX-512")
    if any(f.startswith("amx") for f in flags):
        simd.append("AMX")
    if "fma" in flags:
        simd.append("FMA")
    text = ", ".join(simd) + ("" if "avx512f" in flags else "; no AVX-512")
    load = m.get("load_average") or [float("nan")]
    return f"{m.get('cpu_model') or 'unknown CPU'} ({text}), {m.get('cores')} cores, " \
           f"load {load[0]:.1f}"


# --------------------------------------------------------------------------------------
# the JSON a run writes
# --------------------------------------------------------------------------------------
def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def _git_head() -> str | None:
    try:
        return subprocess.run(["git", "-C", str(Path(__file__).parent), "rev-parse", "HEAD"],
                              capture_output=True, text=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def command(script: str, argv=None) -> str:
    """``python benchmarks/<script> <argv>`` as one would type it again (argv: sys.argv[1:])."""
    argv = sys.argv[1:] if argv is None else list(argv)
    return shlex.join(["python", f"benchmarks/{os.path.basename(script)}", *argv])


def _json_default(obj):
    if hasattr(obj, "tolist"):  # NumPy scalars and arrays
        return obj.tolist()
    return str(obj)


class Results:
    """The run's JSON: ``command``, ``git_head``, ``started``, ``machine``, then ``sections``
    (name -> initial value: a list that ``add`` appends to, a dict it updates, or None that it
    replaces). ``save`` rewrites the file atomically and stamps ``last_write`` and the load
    average then; ``add`` saves after each record."""

    def __init__(self, path, script: str, argv=None, **sections):
        self.path = str(path)
        self.data = {"command": command(script, argv), "git_head": _git_head(),
                     "started": _now(), "machine": machine(), **sections}
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        self.save()

    def __getitem__(self, key):
        return self.data[key]

    def __setitem__(self, key, value):
        self.data[key] = value

    def add(self, section: str, record) -> None:
        current = self.data.get(section)
        if isinstance(current, list):
            current.append(record)
        elif isinstance(current, dict) and isinstance(record, dict):
            current.update(record)
        else:
            self.data[section] = record
        self.save()

    def save(self) -> None:
        self.data["last_write"] = _now()
        self.data["load_average_last"] = list(os.getloadavg())
        tmp = self.path + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(self.data, fh, indent=1, default=_json_default)
            fh.write("\n")
        os.replace(tmp, self.path)


def xla_options(items, error) -> dict:
    """``--xla-option NAME=VALUE`` items as the ``compiler_options`` dict XLA's parser takes:
    ``true``/``false`` a bool, numbers as numbers, else the string (XLA refuses the string
    ``"false"`` for a bool option). ``error(message)`` reports a malformed item (argparse's
    ``ap.error``)."""
    options = {}
    for item in items:
        name, eq, text = item.partition("=")
        if not eq or not name:
            error(f"--xla-option: expected NAME=VALUE, got {item!r}")
            continue
        value = text
        if text.strip().lower() in ("true", "false"):
            value = text.strip().lower() == "true"
        else:
            for kind in (int, float):
                try:
                    value = kind(text)
                    break
                except ValueError:
                    pass
        options[name] = value
    return options


def xla_cost(compiled) -> dict:
    """XLA's cost analysis of a compiled program (``jax.jit(f).lower(...).compile()``) as one
    dict (``flops``, ``transcendentals``, ``bytes accessed``, ...); JAX versions return it
    alone or as a one-element list; empty when the backend gives none."""
    cost = compiled.cost_analysis()
    if isinstance(cost, (list, tuple)):
        cost = cost[0] if cost else None
    return dict(cost or {})


# --------------------------------------------------------------------------------------
# timers
# --------------------------------------------------------------------------------------
def timed(fn, *, max_rep=3, min_rep=None, min_time=0.0, warmup=0, hang_timeout_s=None,
          clock=time.perf_counter) -> dict:
    """Best and median wall time of ``fn()``: ``warmup`` untimed calls, then at least
    ``min_rep`` (default ``max_rep``) timed calls and more, up to ``max_rep``, until their sum
    reaches ``min_time`` s. ``cpu_per_wall`` is the process's CPU time over wall time of the
    best call (threads in use). With ``hang_timeout_s`` a call that takes longer dumps every
    thread's stack and exits (a hang, not a slow run)."""
    min_rep = max_rep if min_rep is None else min_rep
    if hang_timeout_s:
        faulthandler.dump_traceback_later(hang_timeout_s, exit=True)
    try:
        for _ in range(warmup):
            fn()
        walls, utils = [], []
        while True:
            c0, t0 = time.process_time(), clock()
            fn()
            wall = clock() - t0
            walls.append(wall)
            utils.append((time.process_time() - c0) / wall if wall > 0 else float("nan"))
            if len(walls) >= max_rep or (len(walls) >= min_rep and sum(walls) >= min_time):
                break
    finally:
        if hang_timeout_s:
            faulthandler.cancel_dump_traceback_later()
    best = min(range(len(walls)), key=walls.__getitem__)
    return {"best_s": walls[best], "median_s": statistics.median(walls), "repeats": len(walls),
            "cpu_per_wall": utils[best]}


def interleaved(calls: dict, rounds: int, *, per_round=1, warmup_calls=1, warmup_s=0.0,
                self_timed=False, clock=time.perf_counter) -> dict:
    """Time the zero-argument callables ``calls`` (name -> callable) in interleaved rounds:
    each round runs ``per_round`` calls of the first, then of the second, ... (A, B, A, B, ...
    for one call per round), after ``warmup_calls`` interleaved untimed calls of each and, with
    ``warmup_s``, more of them for that long. A call's time is ``clock()`` around it, or, with
    ``self_timed``, the seconds the call returns (when only part of it is to be timed).

    Returns seconds: ``samples_s`` (name -> one list per round), ``round_median_s`` (name ->
    each round's median), ``median_s`` and ``best_s`` over all samples, and ``rounds_won``
    (name -> rounds in which its round median was the lowest; a tie counts for each tied)."""
    names = list(calls)

    def one(fn):
        if self_timed:
            return fn()
        t0 = clock()
        fn()
        return clock() - t0

    for _ in range(warmup_calls):
        for name in names:
            calls[name]()
    end = clock() + warmup_s
    while warmup_s and clock() < end:
        for name in names:
            calls[name]()
    samples = {name: [] for name in names}
    for _ in range(rounds):
        for name in names:
            samples[name].append([one(calls[name]) for _ in range(per_round)])
    round_median = {name: [statistics.median(r) for r in samples[name]] for name in names}
    won = dict.fromkeys(names, 0)
    for k in range(rounds):
        fastest = min(round_median[name][k] for name in names)
        for name in names:
            won[name] += round_median[name][k] == fastest
    flat = {name: [s for r in samples[name] for s in r] for name in names}
    return {"rounds": rounds, "per_round": per_round, "order": names, "samples_s": samples,
            "round_median_s": round_median,
            "median_s": {name: statistics.median(flat[name]) for name in names},
            "best_s": {name: min(flat[name]) for name in names}, "rounds_won": won}


class Worker:
    """A worker process of a benchmark script (``python SCRIPT --worker ARGS``, environment
    ``env``) that prints lines while it prepares, then ``ready``, then answers each line ``k``
    written to it with one line (a time in seconds): ``lines()`` reads what it prints before
    ``ready``, ``ask(k)`` sends ``k`` and returns the answer as a float, ``close()`` ends it.
    A worker that stops early is a ``SystemExit`` naming it and its exit status."""

    def __init__(self, label: str, script: str, argv, env=None):
        self.label = label
        self.proc = subprocess.Popen([sys.executable, os.path.abspath(script), "--worker",
                                      *argv], env=env, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True)

    def _line(self) -> str:
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f"{self.label} worker failed (exit {self.proc.wait()})")
        return line.strip()

    def lines(self) -> list[str]:
        out = []
        while (line := self._line()) != "ready":
            out.append(line)
        return out

    def ask(self, k: int) -> float:
        self.proc.stdin.write(f"{k}\n")
        self.proc.stdin.flush()
        return float(self._line())

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def rounds_faster(result: dict, a: str, b: str) -> int:
    """In how many rounds of ``interleaved``'s ``result`` ``a``'s round median beat ``b``'s."""
    return sum(x < y for x, y in zip(result["round_median_s"][a], result["round_median_s"][b]))
