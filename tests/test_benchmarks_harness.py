"""benchmarks/harness.py (the machine dict, peak estimate, timers, interleaved rounds, JSON)
and that every benchmark script still starts (``--help``)."""

import gc
import importlib
import importlib.util
import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _load_harness():
    """harness as a script imports it; the collector's thresholds it sets (as the commands do)
    are put back, so that the rest of the suite runs on its own."""
    spec = importlib.util.spec_from_file_location("harness", BENCHMARKS / "harness.py")
    module = importlib.util.module_from_spec(spec)
    before = gc.get_threshold()
    try:
        spec.loader.exec_module(module)
        module.SET_GC_THRESHOLDS = gc.get_threshold()
    finally:
        gc.set_threshold(*before)
    return module


harness = _load_harness()


def _cpuinfo_flags():
    text = Path("/proc/cpuinfo").read_text()
    line = next(line for line in text.splitlines() if line.startswith("flags"))
    return set(line.partition(":")[2].split())


@pytest.mark.skipif(not Path("/proc/cpuinfo").exists(), reason="needs Linux /proc/cpuinfo")
def test_machine_names_this_cpu_and_its_simd_flags():
    m = harness.machine()
    assert m["cpu_model"].strip()
    listed = _cpuinfo_flags()
    expected = {f for f in listed if f.startswith(("sse4_2", "avx", "fma", "amx"))}
    assert set(m["simd_flags"]) == expected
    assert m["cores"] == len(os.sched_getaffinity(0))
    assert len(m["load_average"]) == 3
    assert m["jax"] and m["jaxlib"] and m["python"]
    assert m["peak_gflops_float64"] > 0
    json.dumps(m)  # serialisable as it is


def test_machine_reads_the_files_it_is_given(tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nvendor_id\t: GenuineIntel\nmodel name\t: Intel(R) "
                       "Xeon(R) Platinum 8375C CPU @ 2.90GHz\ncpu MHz\t\t: 3500.000\n"
                       "cache size\t: 55296 KB\nflags\t\t: fpu sse4_2 avx avx2 fma avx512f "
                       "avx512bw amx_tile\n\nprocessor\t: 1\nmodel name\t: other\n")
    cache = tmp_path / "cpu0" / "cache" / "index2"
    cache.mkdir(parents=True)
    (cache / "level").write_text("2\n")
    (cache / "type").write_text("Unified\n")
    (cache / "size").write_text("1280K\n")
    m = harness.machine(cpuinfo, tmp_path / "cpu0")
    assert m["cpu_model"].startswith("Intel(R) Xeon(R) Platinum 8375C")
    assert m["vendor"] == "GenuineIntel"
    assert m["simd_flags"] == ["amx_tile", "avx", "avx2", "avx512bw", "avx512f", "fma", "sse4_2"]
    assert m["mhz"] == 2900.0 and m["mhz_source"] == "model name"  # nominal, not current
    assert m["cache"] == {"L2_kib": 1280}
    assert harness.describe(m).startswith("Intel(R) Xeon(R) Platinum 8375C CPU @ 2.90GHz "
                                          "(AVX2, AVX-512, AMX, FMA), ")
    # without /sys cache entries, cpuinfo's "cache size" is kept under its own name
    assert harness.machine(cpuinfo, tmp_path / "none")["cache"] == {
        "cpuinfo_cache_size_kib": 55296}


def test_peak_estimate_avx2_fma_is_4_lanes_2_fma_units():
    peak = harness.peak_flops({"sse4_2", "avx", "avx2", "fma"}, 2000.0, 2)
    assert peak["lanes_float64"] == 4 and peak["fma_units_assumed"] == 2
    assert peak["flop_per_cycle_float64"] == 16 and peak["flop_per_cycle_float32"] == 32
    assert peak["peak_gflops_float64"] == pytest.approx(2 * 2.0 * 16)
    assert "256-bit" in peak["peak_assumption"] and "512" not in peak["peak_assumption"]


def test_peak_estimate_avx512_and_no_fma():
    peak = harness.peak_flops({"avx", "avx2", "fma", "avx512f"}, 3000.0, 4)
    assert peak["lanes_float64"] == 8 and peak["flop_per_cycle_float64"] == 32
    assert peak["peak_gflops_float64"] == pytest.approx(4 * 3.0 * 32)
    assert peak["peak_gflops_float32"] == pytest.approx(2 * 4 * 3.0 * 32)
    assert "512-bit" in peak["peak_assumption"]
    no_fma = harness.peak_flops({"avx"}, 1000.0, 1)
    assert no_fma["flop_per_cycle_float64"] == 8 and no_fma["fma_units_assumed"] == 0
    assert harness.peak_flops(set(), 1000.0, 1)["flop_per_cycle_float64"] == 4  # SSE2


def test_the_harness_relaxes_the_collector_as_the_commands_do_and_records_it():
    from jaxuvms.cli import python_gc

    assert harness.SET_GC_THRESHOLDS == python_gc.THRESHOLDS
    assert harness.GIVEN_GC_THRESHOLDS == gc.get_threshold()  # what the script started with
    assert harness.machine()["gc_thresholds"] == list(gc.get_threshold())


def test_describe_says_what_is_missing():
    m = {"cpu_model": "AMD EPYC", "simd_flags": ["avx", "avx2", "fma", "sse4_2"], "cores": 2,
         "load_average": [1.26, 1.0, 0.5]}
    assert harness.describe(m) == "AMD EPYC (AVX2, FMA; no AVX-512), 2 cores, load 1.3"


class FakeClock:
    """Each call of a contender advances time by that contender's next duration."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_interleaved_rounds_order_and_counting():
    clock, order = FakeClock(), []
    durations = {"A": iter([9, 9, 1, 5, 1, 1, 5, 5] + [1] * 10),  # warm-up call first
                 "B": iter([9, 2, 2, 2, 2, 9, 9] + [1] * 10)}

    def contender(name):
        def call():
            order.append(name)
            clock.now += next(durations[name])
        return call

    res = harness.interleaved({"A": contender("A"), "B": contender("B")}, rounds=3,
                              per_round=2, warmup_calls=1, clock=clock)
    assert order == ["A", "B"] + ["A", "A", "B", "B"] * 3
    assert res["samples_s"] == {"A": [[9, 1], [5, 1], [1, 5]], "B": [[2, 2], [2, 2], [9, 9]]}
    assert res["round_median_s"] == {"A": [5, 3, 3], "B": [2, 2, 9]}
    assert res["rounds_won"] == {"A": 1, "B": 2}
    assert harness.rounds_faster(res, "A", "B") == 1
    assert res["median_s"] == {"A": 3, "B": 2} and res["best_s"] == {"A": 1, "B": 2}


def test_interleaved_self_timed_ties_count_for_both():
    res = harness.interleaved({"A": lambda: 1.0, "B": lambda: 1.0}, rounds=2, self_timed=True,
                              warmup_calls=0)
    assert res["rounds_won"] == {"A": 2, "B": 2}


def test_timed_best_median_and_min_time():
    clock = FakeClock()
    steps = iter([4, 1, 3, 2])

    def fn():
        clock.now += next(steps)

    t = harness.timed(fn, max_rep=3, warmup=1, clock=clock)
    assert (t["best_s"], t["median_s"], t["repeats"]) == (1, 2, 3)
    clock.now, steps = 0.0, iter([5, 5, 5, 5])
    assert harness.timed(fn, max_rep=4, min_rep=1, min_time=9, clock=clock)["repeats"] == 2


def test_results_json_records_command_and_machine(tmp_path):
    out = tmp_path / "sub" / "run.json"
    res = harness.Results(out, "/somewhere/benchmarks/demo.py", ["--quick", "a b"], rows=[],
                          summary={})
    saved = json.loads(out.read_text())
    assert saved["command"] == "python benchmarks/demo.py --quick 'a b'"
    assert saved["machine"]["cpu_model"] and saved["rows"] == []
    res.add("rows", {"x": 1})
    res.add("summary", {"best": 2})
    res.add("other", 3)
    saved = json.loads(out.read_text())
    assert saved["rows"] == [{"x": 1}] and saved["summary"] == {"best": 2} and saved["other"] == 3
    assert not list(tmp_path.glob("sub/*.tmp"))


SCRIPTS = sorted(p.name for p in BENCHMARKS.glob("*.py")
                 if p.name not in ("harness.py", "numpy_step.py"))


def test_every_benchmark_script_starts():
    """``--help`` of every script exits 0, the scripts run at once (about 20 s in all)."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}

    def run(name):
        return name, subprocess.run([sys.executable, str(BENCHMARKS / name), "--help"],
                                    capture_output=True, text=True, timeout=120, env=env,
                                    cwd=BENCHMARKS.parent)

    assert "step_throughput.py" in SCRIPTS and len(SCRIPTS) >= 7
    with ThreadPoolExecutor(2) as pool:
        for name, proc in pool.map(run, SCRIPTS):
            assert proc.returncode == 0, f"{name} --help: {proc.stderr[-2000:]}"
            assert "usage:" in proc.stdout, name


def _bench_module(name, monkeypatch):
    """A benchmark script imported as a module, as Python runs it: its folder on sys.path."""
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    monkeypatch.delitem(sys.modules, name, raising=False)
    return importlib.import_module(name)


def test_closed_loop_yardstick_rounds_on_the_harness(monkeypatch):
    """The DL-against-MuJoCo rounds, with instant contenders: per-round samples per
    member-step, rounds won, and the pairwise count of the issue's "must"."""
    cl = _bench_module("closed_loop", monkeypatch)
    monkeypatch.setattr(cl, "_split_runner", lambda *args: ((lambda: None), 0.5))
    monkeypatch.setattr(cl, "_mujoco_batched", lambda batch, nstep: lambda threads: lambda: None)
    out = cl.measure_yardstick(batch=4, n_steps=5, rounds=3)
    assert set(out["us_per_member_step"]) == {"dl_1_thread", "dl_2_thread", "mujoco_1_thread",
                                              "mujoco_2_thread"}
    assert all(len(v) == 3 for v in out["us_per_member_step"].values())
    assert sum(out["rounds_won"].values()) >= 3
    assert 0 <= out["dl_2_thread_over_mujoco_2_thread"]["rounds_faster"] <= 3
    assert out["compile_s"] == {"dl_1_thread": 0.5, "dl_2_thread": 0.5}


def test_xla_options_are_typed_as_xlas_parser_wants_them():
    """``--xla-option``: ``false`` a bool (XLA refuses the string for a bool option), numbers
    as numbers, anything else the string; an item without ``=`` reported through ``error``."""
    options = harness.xla_options(["xla_cpu_use_fusion_emitters=false", "a=3", "b=0.5",
                                   "c=fast", "d=True"], error=pytest.fail)
    assert options == {"xla_cpu_use_fusion_emitters": False, "a": 3, "b": 0.5, "c": "fast",
                       "d": True}
    assert type(options["a"]) is int
    errors = []
    harness.xla_options(["nothing"], error=errors.append)
    assert errors == ["--xla-option: expected NAME=VALUE, got 'nothing'"]
