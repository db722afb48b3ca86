import argparse
import json
import subprocess
import sys

import numpy as np
import pytest

from jaxuvms import argtypes
from jaxuvms.cli import simulate as simulate_command
from jaxuvms.studies import reproduce
from jaxuvms.cli import build_parser, main
from jaxuvms.reports.passive import write_passive_report
from jaxuvms.studies.passive import PassiveConfig, ensemble_stats


def test_simulate_writes_a_complete_report(tmp_path):
    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out), "--duration", "0.2", "--members", "4"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["n_steps"] == 200
    assert summary["ensemble"]["members"] == 4 and summary["ensemble"]["diverged"] == 0
    # released at rest, ~337 N net weight: it starts to sink
    assert summary["nominal"]["sink_m"] > 0.0
    assert abs(summary["net_weight_N"] - 336.9) < 0.5
    rows = (out / "trajectory.csv").read_text().splitlines()
    assert len(rows) == 1 + 20  # header + 100 Hz samples over 0.2 s
    assert (out / "report.md").exists() and (out / "ensemble.npz").exists()


def test_passive_config_names_the_bad_field():
    with pytest.raises(ValueError, match="^spread:"):
        PassiveConfig(spread=1.5).validate()
    with pytest.raises(ValueError, match="^current:"):
        PassiveConfig(current=(0.1, float("nan"), 0.0)).validate()


def test_reproduce_writes_the_joint_task_report(tmp_path):
    out = tmp_path / "rep"
    argv = ["reproduce", "--out", str(out), "--duration", "0.3", "--controllers", "NN",
            "--no-bench", "--no-tasks"]
    assert main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["duration_s"] == pytest.approx(0.3)
    labels = {(r["label"], r["mismatch"]) for r in summary["runs"]}
    assert labels == {("NN", "default"), ("NN", "matched")}
    for r in summary["runs"]:
        assert not r["diverged"]
        assert set(r["metrics"]["ise"]) == {"x", "y", "z", "phi", "theta", "psi", "q1", "q2", "q3"}
    # a 0.3 s run cannot judge a 20 s period
    nn = [f for f in summary["findings"]["default"] if f["key"] == "nn_periodic_error"][0]
    assert nn["reproduced"] is None
    report = (out / "report.md").read_text()
    assert "0.3 s (0.015 periods of (3.85))" in report
    assert "(Written for the default 40 s run; this one covers 0.3 s" in report
    assert "| NN repeats a similar joint error every period | default | not assessed | needs a " \
           "run of >= 40 s, this one covers 0.3 s |" in report
    assert (out / "metrics.md").exists()
    assert (out / "trajectories.npz").exists()
    assert not (out / "tasks").exists()  # --no-tasks


def test_reproduce_refuses_a_bad_gains_file_before_running(tmp_path):
    bad = tmp_path / "gains.json"
    bad.write_text('{"format": "jaxuvms-gains/1", "controllers": {"NN": {"k_p": [1.0]}}}')
    proc = subprocess.run([sys.executable, "-m", "jaxuvms", "reproduce", "--gains", str(bad),
                           "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "NN" in proc.stderr and "jaxuvms reproduce:" in proc.stderr
    assert not (tmp_path / "out").exists()


@pytest.fixture
def no_work(monkeypatch):
    """Every job's work function fails the test if reached: a refusal must come before it."""
    def reached(*args, **kwargs):
        raise AssertionError("the work started")

    for module, name in ((simulate_command, "run_passive"), (reproduce, "run_joint_controller"),
                         (reproduce, "run_triangle_mapping"), (reproduce, "run_force_task"),
                         (reproduce, "run_bench")):
        monkeypatch.setattr(module, name, reached)


def _refused(argv, capsys):
    """Exit status and the one error line of ``jaxuvms argv``, run in-process."""
    try:
        status = main(argv)
    except SystemExit as exc:  # argparse's own usage errors
        status = exc.code
    errors = [line for line in capsys.readouterr().err.splitlines() if "error" in line]
    assert len(errors) == 1, errors
    return status, errors[0]


@pytest.mark.parametrize("argv, message", [
    (["--duration", "-1"], "argument --duration: must be in (0, 3600] s, got -1"),
    (["--duration", "inf"], "argument --duration: must be a number in (0, 3600] s, got inf"),
    (["--duration", "0.005"], "duration: must be >= 0.02 s with dt = 0.001 s"),
    (["--duration", "0.1", "--dt", "0.05"], "duration: must be >= 0.5 s with dt = 0.05 s"),
    (["--dt", "0"], "argument --dt: must be in [1e-05, 0.05] s, got 0"),
    (["--dt", "nan"], "argument --dt: must be a number in [1e-05, 0.05] s, got nan"),
    (["--members", "0"], "argument --members: must be in [1, 1000000], got 0"),
    (["--members", "2.5"], "argument --members: must be an integer in [1, 1000000]"),
    (["--spread", "1"], "argument --spread: must be in [0, 1), got 1"),
    (["--current", "1e300", "0", "0"], "argument --current: must be in [-10, 10] m/s"),
    (["--current", "0", "inf", "0"], "argument --current: must be a number in [-10, 10] m/s"),
    (["--seed", "-1"], "argument --seed: must be in [0, 4294967295], got -1"),
    (["--dtype", "float16"], "invalid choice"),
    (["--members", "100000", "--duration", "3600"],
     "--members 100000 --duration 3600 needs ~7.24e+03 GiB of memory, more than the"),
])
def test_simulate_refuses_bad_values_before_any_work(argv, message, no_work, capsys, tmp_path):
    status, line = _refused(["simulate", "--out", str(tmp_path / "out"), *argv], capsys)
    assert status == 2 and line.startswith("jaxuvms simulate: error: ")
    assert message in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, message", [
    (["--duration", "0"], "argument --duration: must be in (0, 3600] s, got 0"),
    (["--duration", "inf"], "argument --duration: must be a number in (0, 3600] s, got inf"),
    (["--duration", "1e400"], "argument --duration: must be a number in (0, 3600] s, got inf"),
    (["--duration", "0.01"], "duration: must be >= 0.02 s with dt = 0.001 s"),
    (["--tasks-duration", "inf"], "argument --tasks-duration: must be a number in (0, 3600] s"),
    (["--tasks-duration", "0.01"], "duration: must be >= 0.02 s with dt = 0.001 s"),
    (["--controllers", "PID"], "invalid choice"),
    (["--dt", "0.5"], "argument --dt: must be in [1e-05, 0.01] s, got 0.5"),
    (["--dt", "1e-6"], "argument --dt: must be in [1e-05, 0.01] s, got 1e-06"),
    (["--dt", "0.005"], "dt: must be in [1e-05, 0.002] s"),  # the Chapter 4 tasks' bound
    (["--gains", "no/such/gains.json"], "gains_file: must be an existing file"),
])
def test_reproduce_refuses_bad_values_before_any_work(argv, message, no_work, capsys, tmp_path):
    status, line = _refused(["reproduce", "--out", str(tmp_path / "out"), *argv], capsys)
    assert status == 2 and line.startswith("jaxuvms reproduce: error: ")
    assert message in line
    assert not (tmp_path / "out").exists()


def test_a_run_that_cannot_fit_in_memory_is_refused(no_work, capsys, tmp_path, monkeypatch):
    monkeypatch.setattr(argtypes, "memory_limit", lambda: 2**30)
    # (7 joint-task runs + 8 task runs) x 360 000 samples x 74 numbers x 8 bytes = 2.98 GiB
    status, line = _refused(["reproduce", "--out", str(tmp_path / "out"), "--duration", "3600",
                             "--tasks-duration", "3600"], capsys)
    assert status == 2 and not (tmp_path / "out").exists()
    assert line == ("jaxuvms reproduce: error: --duration 3600 --tasks-duration 3600 needs "
                    "~2.98 GiB of memory, more than the 1 GiB allowed (50% of this machine's "
                    "memory)")


def test_an_ensemble_that_cannot_fit_in_memory_is_refused(no_work, capsys, tmp_path,
                                                          monkeypatch):
    monkeypatch.setattr(argtypes, "memory_limit", lambda: 2**30)
    # a short run: 1 000 001 runs x (2 samples x 27 numbers + 3 x 241 parameters) x 8 bytes
    status, line = _refused(["simulate", "--out", str(tmp_path / "out"), "--members",
                             "1000000", "--duration", "0.02"], capsys)
    assert status == 2 and "--members 1000000 --duration 0.02 needs ~5.79 GiB" in line


@pytest.mark.parametrize("command", ["simulate", "reproduce"])
def test_an_unwritable_out_is_refused_before_any_work(command, no_work, capsys, tmp_path):
    taken = tmp_path / "file"
    taken.write_text("")
    status, line = _refused([command, "--out", str(taken)], capsys)
    assert status == 2 and f"--out: {taken} exists and is not a folder" in line
    status, line = _refused([command, "--out", "/proc/x"], capsys)
    assert status == 2 and "--out: cannot write to /proc/x" in line
    if command == "reproduce":  # the bench and tasks subfolders are checked too
        (tmp_path / "rep").mkdir()
        (tmp_path / "rep" / "tasks").write_text("")
        status, line = _refused([command, "--out", str(tmp_path / "rep")], capsys)
        assert status == 2 and "tasks exists and is not a folder" in line


@pytest.mark.parametrize("command", ["simulate", "reproduce"])
def test_help_shows_every_default(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    text = " ".join(capsys.readouterr().out.split())
    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    options = [a for a in sub.choices[command]._actions if a.dest != "help"]
    assert text.count("(default: ") == len(options)
    assert "--dt DT step in seconds, in [1e-05," in text and "(default: 0.001)" in text
    assert "(default: float64)" in text


def test_a_coarse_step_samples_every_step():
    """dt longer than the 10 ms sample interval: every step is kept (it used to fail, naming
    sample_rate, which is no option)."""
    config = PassiveConfig(dt=0.02, duration=0.2).validate()
    assert config.decimation == 1 and config.n_steps == 10 and config.n_samples == 10


def test_ensemble_statistics_leave_out_diverged_members():
    values = np.array([1.0, 2.0, 3.0, 1e300])
    assert ensemble_stats(values, np.array([True, True, True, False]))["max"] == 3.0
    assert ensemble_stats(values, np.zeros(4, bool)) is None  # used to raise IndexError


def test_the_passive_report_of_an_ensemble_that_all_diverged(tmp_path):
    summary = {"config": {"arm_deg": [0, 90, -30], "current": [10, 10, 10], "duration": 0.5,
                          "dt": 0.05, "integrator": "rk4", "dtype": "float64"},
               "net_weight_N": 336.9,
               "nominal": {"sink_m": 0.1, "downstream_drift_m": 0.2, "diverged": True,
                           "final_zeta": {"phi": 0.3}},
               "ensemble": {"members": 2, "perturbed_fields": ["mass"], "spread": 0.1,
                            "seed": 0, "diverged": 2, "sink_m": None,
                            "downstream_drift_m": None, "final_roll_rad": None},
               "timing": {"ensemble_member_steps_per_s": 1.0, "backend": "cpu"}}
    t = np.arange(1, 11) * 0.05
    result = {"summary": summary, "times": t, "zeta": np.zeros((10, 9)),
              "xi": np.zeros((10, 9)), "end_effector": np.zeros((10, 3)),
              "ensemble_zeta": np.zeros((2, 10, 9)), "ensemble_diverged": np.ones(2, bool)}
    names = {p.name for p in write_passive_report(result, tmp_path)}
    assert {"summary.json", "trajectory.csv", "ensemble.npz", "report.md"} <= names
    md = (tmp_path / "report.md").read_text()
    assert "2 diverged: no ensemble statistics (every member diverged)" in md
    assert "| sink (m) | 0.1000 | - | - | - |" in md and "nominal run diverged" in md


@pytest.mark.slow
def test_simulate_reports_an_ensemble_that_all_diverged(tmp_path, capsys):
    out = tmp_path / "sim"
    assert main(["simulate", "--out", str(out), "--dt", "0.05", "--duration", "0.5",
                 "--members", "2", "--current", "10", "10", "10"]) == 0
    assert "all 2 ensemble members diverged" in capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["ensemble"]["diverged"] == 2 and s["ensemble"]["sink_m"] is None
    assert s["config"]["sample_rate"] == pytest.approx(20.0)  # every 0.05 s step
    assert "every member diverged" in (out / "report.md").read_text()
    assert len((out / "trajectory.csv").read_text().splitlines()) == 1 + 10
    assert np.load(out / "ensemble.npz")["diverged"].all()
