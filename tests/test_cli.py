import json
import subprocess
import sys

import pytest

from jaxuvms.cli import main
from jaxuvms.simulate import PassiveConfig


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


@pytest.mark.parametrize("argv, message", [
    (["--duration", "-1"], "must be > 0"),
    (["--members", "0"], "must be >= 1"),
    (["--dtype", "float16"], "invalid choice"),
])
def test_simulate_rejects_bad_arguments(argv, message):
    proc = subprocess.run([sys.executable, "-m", "jaxuvms", "simulate", *argv],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert message in proc.stderr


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
    assert (out / "report.md").exists() and (out / "metrics.md").exists()
    assert (out / "trajectories.npz").exists()
    assert not (out / "tasks").exists()  # --no-tasks


@pytest.mark.parametrize("argv, message", [
    (["--duration", "0"], "must be > 0"),
    (["--controllers", "PID"], "invalid choice"),
    (["--dt", "0.5"], "dt: must be in (0, 0.01]"),
    (["--tasks-duration", "0"], "must be > 0"),
    (["--gains", "no/such/gains.json"], "gains_file: must be an existing file"),
    (["--dt", "0.005"], "dt: must be in (0, 0.002]"),  # the Chapter 4 tasks' bound
])
def test_reproduce_rejects_bad_arguments(argv, message):
    proc = subprocess.run([sys.executable, "-m", "jaxuvms", "reproduce", *argv],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert message in proc.stderr


def test_reproduce_refuses_a_bad_gains_file_before_running(tmp_path):
    bad = tmp_path / "gains.json"
    bad.write_text('{"format": "jaxuvms-gains/1", "controllers": {"NN": {"k_p": [1.0]}}}')
    proc = subprocess.run([sys.executable, "-m", "jaxuvms", "reproduce", "--gains", str(bad),
                           "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "NN" in proc.stderr and "jaxuvms reproduce:" in proc.stderr
    assert not (tmp_path / "out").exists()
