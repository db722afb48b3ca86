"""The main job's gains-file variant: a saved gains file runs beside the dissertation's gains."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.control import NN
from jaxuvms.studies.gains import save_gains
from jaxuvms.studies.joint_task import (
    PERIOD,
    STARTUP_MIN_DURATION,
    STEADY_MIN_DURATION,
    JointTaskConfig,
    assess_findings,
    run_joint_task,
)


def _run(label, runs):
    (run,) = [r for r in runs if r["label"] == label and r["mismatch"] == "default"]
    return run


def test_gains_file_runs_beside_the_printed_gains(tmp_path):
    defaults = NN.default_params(jnp.float64)
    same, stiffer = tmp_path / "same.json", tmp_path / "stiffer.json"
    save_gains(same, {"NN": defaults})
    save_gains(stiffer, {"NN": defaults.replace(k_p=2.0 * defaults.k_p)})
    config = JointTaskConfig(duration=0.2, controllers=("NN",), gains_file=str(same))
    runs = run_joint_task(config)["runs"]
    assert [r["label"] for r in runs] == ["NN", "NN", "NN (gains file)"]
    # the printed gains read back from the file give the printed gains' run, to the bit
    np.testing.assert_array_equal(_run("NN (gains file)", runs)["ise"], _run("NN", runs)["ise"])
    runs = run_joint_task(config.__class__(**{**config.__dict__, "gains_file": str(stiffer)}))["runs"]
    assert not np.allclose(_run("NN (gains file)", runs)["ise"], _run("NN", runs)["ise"])


def test_a_bad_gains_file_is_refused_by_name(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "jaxuvms-gains/1", "controllers": {"PD": {}}}')
    with pytest.raises(ValueError, match="PD"):
        run_joint_task(JointTaskConfig(duration=0.2, controllers=("NN",), gains_file=str(bad)))


def test_a_missing_gains_file_is_named():
    with pytest.raises(ValueError, match="gains_file: must be an existing file"):
        JointTaskConfig(gains_file="no/such/gains.json").validate()


def _synthetic_runs(duration, spacing=0.01):
    """BS, NN and DL runs of ``duration`` seconds sampled like closed_loop (t = k dt)."""
    t = np.arange(int(round(duration / spacing))) * spacing
    runs = []
    for name, scale in (("BS", 1e-2), ("NN", 1e-3), ("DL", 1e-5)):
        error = scale * np.sin(2 * np.pi * t / PERIOD)[:, None] * np.ones(9)
        runs.append({"label": name, "controller": name, "mismatch": "default", "t": t,
                     "zeta_d": np.zeros((len(t), 9)), "zeta": -error,
                     "ise": np.sum(error**2, axis=0) * spacing})
    return runs


@pytest.mark.parametrize("duration", [0.02, 1.0, STARTUP_MIN_DURATION - 0.01])
def test_a_short_run_assesses_what_it_can_and_says_what_it_cannot(duration):
    """A 1 s run used to fail (zero-size array to reduction operation maximum) after its
    minutes of computing; every finding now has a verdict or the length it needs."""
    findings = {f["key"]: f for f in assess_findings(_synthetic_runs(duration),
                                                      JointTaskConfig(duration=duration))}
    assert set(findings) == {"bs_steady_state_error", "bs_startup_transient",
                             "nn_periodic_error", "dl_smallest_errors"}
    for key, needs in (("bs_steady_state_error", "6.67"), ("bs_startup_transient", "5.5"),
                       ("nn_periodic_error", "40")):
        assert findings[key]["reproduced"] is None
        assert findings[key]["evidence"] == (f"needs a run of >= {needs} s, this one covers "
                                             f"{duration:g} s")
    assert findings["dl_smallest_errors"]["reproduced"] is True


@pytest.mark.parametrize("spacing", [0.005, 0.01, 0.015])
def test_the_bs_findings_are_assessed_from_their_stated_minimum(spacing):
    runs = _synthetic_runs(STARTUP_MIN_DURATION, spacing)
    f = {f["key"]: f for f in assess_findings(runs, JointTaskConfig())}
    assert f["bs_startup_transient"]["reproduced"] in (True, False)
    assert np.all(np.isfinite(f["bs_startup_transient"]["numbers"]["oscillation_rms_later_rad"]))
    stated = float(f"{STEADY_MIN_DURATION:.3g}")  # as the evidence states it: 6.67 s
    f = {f["key"]: f for f in assess_findings(_synthetic_runs(stated, spacing),
                                              JointTaskConfig())}
    assert f["bs_steady_state_error"]["reproduced"] in (True, False)


@pytest.mark.parametrize("fields, message", [
    ({"duration": float("inf")}, r"^duration: must be in \(0, 3600\] s, got inf$"),
    ({"duration": 0.01}, r"^duration: must be >= 0.02 s with dt = 0.001 s \(at least 10 steps "
                         r"and 2 samples at 100 Hz\), got 0.01$"),
    ({"duration": 0.05, "dt": 0.01}, r"^duration: must be >= 0.1 s with dt = 0.01 s"),
    ({"dt": 0.0}, r"^dt: must be in \[1e-05, 0.01\] s, got 0.0$"),
    ({"sample_rate": float("nan")}, r"^sample_rate: must be a finite number > 0 Hz"),
])
def test_the_joint_task_configuration_refuses_what_cannot_run(fields, message):
    with pytest.raises(ValueError, match=message):
        JointTaskConfig(**fields).validate()


def test_the_shortest_accepted_run_holds_two_samples():
    config = JointTaskConfig(duration=0.02).validate()
    assert config.n_steps == 20 and config.n_samples == 2
    assert JointTaskConfig(duration=0.02, dt=0.0015).min_duration == pytest.approx(0.021)
    assert JointTaskConfig(duration=0.021, dt=0.0015).validate().n_steps == 14


def test_an_interrupted_reproduce_resumes_to_the_uninterrupted_result(tmp_path, monkeypatch):
    """Stages saved as they end (OUT/pieces); ``resume`` reads them back, runs only the rest,
    and gives what one uninterrupted run gives, to the bit; another run's folder is refused."""
    import jaxuvms.studies.reproduce as rep

    config = JointTaskConfig(duration=0.2, controllers=("BS", "NN"))
    whole = rep.run_reproduce(config, bench=False, progress=False)
    real, calls = rep.run_joint_controller, []

    def interrupted(name, *args):
        calls.append(name)
        if name == "NN":
            raise KeyboardInterrupt
        return real(name, *args)

    monkeypatch.setattr(rep, "run_joint_controller", interrupted)
    store = rep.reproduce_store(tmp_path, config, None, False, jnp.float64, resume=False)
    with pytest.raises(KeyboardInterrupt):
        rep.run_reproduce(config, bench=False, store=store, progress=False)
    assert sorted(p.name for p in (tmp_path / "pieces").iterdir()) == ["joint_task_BS.npz"]

    monkeypatch.setattr(rep, "run_joint_controller",
                        lambda name, *args: calls.append(name) or real(name, *args))
    calls.clear()
    store = rep.reproduce_store(tmp_path, config, None, False, jnp.float64, resume=True)
    resumed = rep.run_reproduce(config, bench=False, store=store, progress=False)
    assert calls == ["NN"]  # BS read back, not recomputed
    for a, b in zip(whole["joint_task"]["runs"], resumed["joint_task"]["runs"]):
        assert a["label"] == b["label"] and a["mismatch"] == b["mismatch"]
        for key in ("ise", "iae", "zeta", "tau"):
            np.testing.assert_array_equal(a[key], b[key])
    assert resumed["joint_task"]["findings"] == whole["joint_task"]["findings"]

    other = JointTaskConfig(duration=0.3, controllers=("BS", "NN"))
    with pytest.raises(ValueError, match=r"joint_task\.duration: folder has 0\.2, this run has "
                                         r"0\.3"):
        rep.reproduce_store(tmp_path, other, None, False, jnp.float64, resume=True)
