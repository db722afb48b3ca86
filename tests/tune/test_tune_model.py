"""``jaxuvms tune --model NAME|FILE``: tuning on any model. The configuration names the model
(name and SHA-256), a resume with another model and a gains file of another model are refused
naming the field; the gain boxes around ``params_for(model)`` keep their stability caps
(checked by an independent eigen-solver); one tiny run on bluerov2-alpha5 end to end (slow: the
generic closed loop's gradient compiles for minutes)."""

import json

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from jaxuvms.cli import main
from jaxuvms.control import ALL_CONTROLLERS, hold_and_sway, nominal_model, with_plant_current
from jaxuvms.dynamics import chain
from jaxuvms.dynamics.model import Model
from jaxuvms.dynamics.model_io import load
from jaxuvms.studies.gains import load_gains, load_meta, save_gains
from jaxuvms.studies.models import model_digest
from jaxuvms.studies.tuning.config import TuneConfig
from jaxuvms.studies.tuning.evaluation import tuning_ensembles
from jaxuvms.studies.tuning.space import gain_bounds
from jaxuvms.studies.tuning.state import check_resume, save_state, state_header, state_path
from jaxuvms.studies.tuning.study import run_tune

TINY = dict(members=2, held_out_members=2, duration=0.2, decimation=10, iterations=2)


@pytest.fixture(scope="module")
def rov():
    return load("bluerov2-alpha5")


@pytest.fixture(scope="module")
def bench():
    return load("ax12-bench")


def _config(model, controller="NN", **kw):
    return TuneConfig(controller=controller, model=model.structure.name,
                      model_sha256=model_digest(model), **(TINY | kw)).validate()


def _heavier(model):
    return Model(model.structure, model.params.replace(mass=model.params.mass * 1.01))


def test_config_names_the_model_and_the_seed_fingerprint_is_unchanged(rov, bench):
    seed = TuneConfig(controller="NN", **TINY)
    assert "model" not in seed.resume_fields()  # the seed's fingerprint as before models
    on_rov = _config(rov)
    assert on_rov.resume_fields()["model"] == "bluerov2-alpha5"
    assert on_rov.resume_fields()["model_sha256"] == model_digest(rov)
    assert on_rov.fingerprint() != seed.fingerprint() != _config(bench).fingerprint()
    on_rov.check_model(rov)
    with pytest.raises(ValueError, match=r"^model: the configuration has 'bluerov2-alpha5', the "
                                         r"model given has 'ax12-bench'"):
        on_rov.check_model(bench)
    with pytest.raises(ValueError, match=r"^model_sha256: the configuration has '[0-9a-f]{64}'"):
        on_rov.check_model(_heavier(rov))
    with pytest.raises(ValueError, match=r"^model: the configuration has None"):
        seed.check_model(rov)
    with pytest.raises(ValueError, match=r"^controller: on a model \(model 'bluerov2-alpha5'\) "
                                         r"must be one of \('NN', 'DL'\)"):
        _config(rov, controller="TS", duration=1.0, decimation=10)
    with pytest.raises(ValueError, match=r"^model_sha256: give model and model_sha256 together"):
        TuneConfig(controller="NN", model="bluerov2-alpha5", **TINY).validate()
    with pytest.raises(ValueError, match=r"^model_sha256: must be 64 lower-case hex digits"):
        TuneConfig(controller="NN", model="x", model_sha256="abc", **TINY).validate()
    with pytest.raises(ValueError, match=r"^model: the configuration has 'bluerov2-alpha5'"):
        run_tune([on_rov], "/nonexistent/never-written", model=bench)  # before any work


def test_resume_with_another_model_is_refused_naming_the_field(tmp_path, rov, bench):
    on_rov = _config(rov)
    path = state_path(tmp_path, "NN", "adam")
    save_state(path, {**state_header(on_rov), "iteration": np.asarray(1)})
    check_resume([on_rov], tmp_path)  # its own model: accepted
    with pytest.raises(ValueError, match=r"model: 'bluerov2-alpha5' -> 'ax12-bench'; "
                                         r"model_sha256: '[0-9a-f]{64}' -> '[0-9a-f]{64}'"):
        check_resume([_config(bench)], tmp_path)
    with pytest.raises(ValueError, match=r"model_sha256: '[0-9a-f]{64}' -> '[0-9a-f]{64}'\); "):
        check_resume([_config(_heavier(rov))], tmp_path)
    with pytest.raises(ValueError, match=r"model: 'bluerov2-alpha5' -> None; model_sha256: "):
        check_resume([TuneConfig(controller="NN", **TINY)], tmp_path)  # the seed


def test_gains_file_records_its_model_and_another_model_is_refused(tmp_path, rov, bench):
    gains = {"NN": ALL_CONTROLLERS["NN"].params_for(rov)}  # DL's first params_for: ~25 s
    path = save_gains(tmp_path / "rov.json", gains, {"note": "defaults"}, model=rov)
    doc = json.loads(path.read_text())
    assert doc["model"] == {"name": "bluerov2-alpha5", "sha256": model_digest(rov)}
    loaded = load_gains(path, model=rov)
    assert np.asarray(loaded["NN"].k_p).shape == (10,)
    for field in ("k_p", "k_d", "k_i", "gamma"):
        np.testing.assert_array_equal(np.asarray(getattr(loaded["NN"], field)),
                                      np.asarray(getattr(gains["NN"], field)))
    assert load_meta(path) == {"note": "defaults"}
    with pytest.raises(ValueError, match=r"^model: .*rov\.json holds gains of model "
                                         r"'bluerov2-alpha5' \(sha256 [0-9a-f]{12}\.\.\.\), not "
                                         r"of the seed \(seed-uvms\)"):
        load_gains(path)  # the seed's readers (reproduce, sweep) pass no model
    with pytest.raises(ValueError, match=r"^model\.name: .*holds gains of model "
                                         r"'bluerov2-alpha5'.*not of model 'ax12-bench'"):
        load_gains(path, model=bench)
    with pytest.raises(ValueError, match=r"^model\.sha256: .*not of model 'bluerov2-alpha5'"):
        load_gains(path, model=_heavier(rov))
    seed_file = save_gains(tmp_path / "seed.json", {"NN": ALL_CONTROLLERS["NN"].default_params()})
    assert "model" not in json.loads(seed_file.read_text())  # the seed's files as before
    with pytest.raises(ValueError, match=r"^model: .*seed\.json holds gains of the seed "
                                         r"\(seed-uvms\), not of model 'bluerov2-alpha5'"):
        load_gains(seed_file, model=rov)
    with pytest.raises(ValueError, match=r"controllers\.NN\.k_p: shape \(10,\), expected \(9,\)"):
        save_gains(tmp_path / "no-model.json", {"NN": gains["NN"]})  # a model's, as the seed's


def test_nn_boxes_on_a_model_are_hurwitz(rov, bench):
    for model in (rov, bench):
        nn = gain_bounds("NN", nominal_model(with_plant_current(model)), 1e-3, model=model)
        defaults = ALL_CONTROLLERS["NN"].params_for(model)
        np.testing.assert_allclose(nn["k_p"][1], 4 * np.asarray(defaults.k_p), rtol=1e-15)
        # every point of the box Hurwitz: (K_D K_P)_min > K_I,max per coordinate (space doc)
        assert np.all(nn["k_d"][0] * nn["k_p"][0] > nn["k_i"][1])


@pytest.mark.slow  # DL's params_for and the cap compile the generic mass matrix: ~30 s at load 8
def test_dl_boxes_on_a_model_keep_their_caps(rov, bench):
    dt, horizon = 1e-3, 0.2
    for model in (rov, bench):
        nominal = nominal_model(with_plant_current(model))
        dl = gain_bounds("DL", nominal, dt, model=model, horizon=horizon)
        defaults = ALL_CONTROLLERS["DL"].params_for(model)
        mu_hi = dl["mu"][1]
        assert mu_hi.shape == (model.structure.n_dof,)
        assert np.all(mu_hi <= 4 * np.asarray(defaults.mu) * (1 + 1e-12))
        assert dl["rho_w"][1] <= float(defaults.c_w) / dt * (1 + 1e-12)
        # dt lambda_max(M^-1 diag(mu_hi)) <= 1 along the horizon, by scipy's generalised
        # symmetric eigen-solver (diag(mu) v = lambda M v), not the code's own form
        reference = hold_and_sway(nominal)
        worst = 0.0
        for k in np.linspace(0, round(horizon / dt), 9).astype(int):
            mass = np.asarray(chain.mass_matrix(nominal, reference(k, jnp.asarray(dt)).pos))
            worst = max(worst, scipy.linalg.eigh(np.diag(mu_hi), mass, eigvals_only=True).max())
        assert dt * worst <= 1 + 1e-9


def test_tuning_ensembles_of_a_model_are_its_sweep_draws(rov):
    from jaxuvms.studies.uncertainty import (
        HELD_OUT_OFFSET,
        default_model_spec,
        sample_model_ensemble,
    )

    spec, train, held_out = tuning_ensembles(2, 3, model=rov)
    assert spec == default_model_spec(rov)
    base = with_plant_current(rov)
    again = sample_model_ensemble(spec, HELD_OUT_OFFSET + np.arange(3), base)
    np.testing.assert_array_equal(np.asarray(held_out.plant.params.mass),
                                  np.asarray(again.plant.params.mass))
    np.testing.assert_array_equal(np.asarray(held_out.state0.zeta),
                                  np.asarray(again.state0.zeta))
    assert train.state0.zeta.shape == (2, 10) and np.any(np.asarray(train.state0.zeta))
    with pytest.raises(ValueError, match=r"^task: on a model only the joint task"):
        tuning_ensembles(2, 2, task="triangle", model=rov)


def test_tune_cli_refuses_a_bad_model_and_a_seed_only_controller(tmp_path, capsys):
    out = tmp_path / "tune"
    assert main(["tune", "--model", "no-such-model", "--out", str(out)]) == 2
    assert "--model no-such-model:" in capsys.readouterr().err
    assert main(["tune", "--model", "bluerov2-alpha5", "--controller", "TS", "--out",
                 str(out)]) == 2
    assert "controller: on a model (model 'bluerov2-alpha5') must be one of ('NN', 'DL')" in \
        capsys.readouterr().err
    assert not out.exists()


@pytest.mark.slow
def test_tune_on_bluerov2_alpha5_writes_its_gains(tmp_path, capsys, rov):
    out = tmp_path / "tune"
    args = ["tune", "--model", "bluerov2-alpha5", "--controller", "NN", "--members", "2",
            "--held-out-members", "2", "--duration", "1", "--iterations", "2", "--method",
            "adam", "--cmaes-budget", "0", "--learning-rate", "0.05", "--out", str(out)]
    assert main(args) == 0
    assert "NN (joint task): held-out mean ISE" in capsys.readouterr().out
    gains = load_gains(out / "gains.json", model=rov)
    assert np.asarray(gains["NN"].k_p).shape == (10,)
    report = json.loads((out / "tune.json").read_text())[0]
    assert report["model"] == {"name": "bluerov2-alpha5", "sha256": model_digest(rov)}
    assert report["inputs"][6:] == ["axis_e", "axis_d", "axis_c", "axis_b"]
    loss = report["adam"]["loss"]
    assert loss[0] == pytest.approx(1.0, rel=1e-12)  # the defaults score 1
    assert np.all(np.isfinite(loss)) and report["held_out"]["default"]["diverged"] == 0
    assert "Model `bluerov2-alpha5`" in (out / "tune_report.md").read_text()
    assert main(args[:2] + ["ax12-bench"] + args[3:] + ["--resume"]) == 2
    assert "model: 'bluerov2-alpha5' -> 'ax12-bench'" in capsys.readouterr().err
