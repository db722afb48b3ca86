"""Sweeps of the Chapter 4 tasks (``jaxuvms.scenarios``): a triangle-task member is ``Task.run``
on its sampled plant and start; force-task sweeps are independent of chunking and resume
identically; the config refuses controllers and steps the task does not take; the report names
the task's coordinates and, for the force task, gives the force error in N.

Short horizons (0.2-0.3 s, the approach phase of the force task), <= 4 members; four closed loops
are compiled (triangle batch of 2 and single member, force batches of 4 and 1)."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.control import TS, nominal_model, scenario_plant
from jaxuvms.studies.scenarios import TASKS
from jaxuvms.studies.sweep import MEMBER_FIELDS, SweepConfig, run_sweep
from jaxuvms.reports.sweep import hold_time, member_columns, summarize, write_sweep_report
from jaxuvms.studies.uncertainty import default_spec, sample_ensemble, sample_unit

SPEC = default_spec(seed=3)
TRIANGLE = SweepConfig(task="triangle", controllers=("TS",), members=2, duration=0.2, chunk=2)
FORCE = SweepConfig(task="force", members=4, duration=0.3, chunk=4)


@pytest.fixture(scope="module")
def triangle():
    res = run_sweep(TRIANGLE, SPEC, progress=False)
    assert res["complete"]
    return res


@pytest.fixture(scope="module")
def force4():
    res = run_sweep(FORCE, SPEC, progress=False)
    assert res["complete"]
    return res["members"]["FC"]


def test_triangle_member_is_task_run_on_its_sampled_plant_and_start(triangle):
    task = TASKS["triangle"]
    m = triangle["members"]["TS"]
    assert m["ise"].shape == (2, 3) and not m["diverged"].any()
    assert triangle["config"].controllers == ("TS",) and triangle["config"].n_steps == 200
    ens = sample_ensemble(SPEC, np.arange(2), jnp.float64,
                          zeta0=task.initial_zeta(np.float64))
    # the start is the triangle task's (q2 = 90 deg), not the joint task's, plus the offsets
    assert np.all(np.abs(np.asarray(ens.state0.zeta[:, 7]) - np.pi / 2) < 0.2)
    nominal = nominal_model(scenario_plant("default", jnp.float64), "default")
    for i in range(2):
        plant, state0 = jax.tree_util.tree_map(lambda x: x[i], (ens.plant, ens.state0))
        direct = task.run(TS, TS.default_params(jnp.float64), nominal, plant, state0, 200,
                          1e-3)
        for key in ("ise", "iae", "max_abs_error", "rms_effort"):
            np.testing.assert_allclose(m[key][i], getattr(direct.metrics, key), rtol=1e-12,
                                       atol=1e-300, err_msg=key)
        assert not bool(direct.diverged)
    assert np.unique(m["ise"][:, 2]).size == 2  # the members differ


def test_force_sweep_is_independent_of_chunking_and_resumes_identically(tmp_path, force4):
    assert force4["ise"].shape == (4, 4) and not force4["diverged"].any()
    # 0.3 s is inside the approach: z is tracked, the hold-phase force entry is still zero
    assert np.all(force4["ise"][:, 2] > 0) and np.all(force4["ise"][:, 3] == 0)
    config = SweepConfig(**{**FORCE.__dict__, "chunk": 1, "members": 3})
    out = tmp_path / "force"
    first = run_sweep(config, SPEC, out=out, max_chunks=1, progress=False)
    assert not first["complete"] and first["members"]["FC"]["indices"].tolist() == [0]
    resumed = run_sweep(config, SPEC, out=out, resume=True, progress=False)
    assert resumed["complete"]
    direct = run_sweep(config, SPEC, progress=False)["members"]["FC"]
    for key in MEMBER_FIELDS + ("indices", "unit"):
        np.testing.assert_array_equal(resumed["members"]["FC"][key], direct[key], err_msg=key)
        if direct[key].dtype.kind == "f":
            np.testing.assert_allclose(direct[key], force4[key][:3], rtol=1e-12, atol=1e-300,
                                       err_msg=key)
        else:
            np.testing.assert_array_equal(direct[key], force4[key][:3], err_msg=key)
    manifest = json.loads((out / "manifest.json").read_text())["identity"]
    assert manifest["config"]["task"] == "force" and manifest["config"]["nominal"] == "default"
    assert manifest["scenario"].startswith(TASKS["force"].title)
    for other, match in (({"task": "triangle", "controllers": ("TS",)}, r"config\.task: folder "
                          r"has 'force'"),
                         ({"nominal": "matched"}, r"config\.nominal: folder has 'default'")):
        with pytest.raises(ValueError, match=match):
            run_sweep(SweepConfig(**{**config.__dict__, **other}), SPEC, out=out, resume=True,
                      progress=False)


@pytest.mark.parametrize("changes, message", [
    ({"task": "triangle", "controllers": ("BS",)}, r"^controllers: the triangle task takes"),
    ({"task": "force", "controllers": ("TS",)}, r"^controllers: the force task takes"),
    ({"task": "joint", "controllers": ("FC",)}, r"^controllers: the joint task takes"),
    ({"task": "force", "controllers": "FC"}, r"^controllers: must be None"),
    ({"task": "triangle", "dt": 0.0025}, r"^dt: must be in \(0, 0.002\] s \(the triangle"),
    ({"task": "force", "dt": 0.003}, r"^dt: must be in \(0, 0.002\] s \(the force"),
    ({"task": "plane"}, r"^task: must be one of \('joint', 'triangle', 'force'\)"),
    ({"task": "force", "nominal": "exact"}, r"^nominal: must be one of \('default', "
                                            r"'matched'\)"),
])
def test_config_refuses_what_the_task_does_not_take(changes, message):
    with pytest.raises(ValueError, match=message):
        SweepConfig(**changes).validate()


def test_config_defaults_come_from_the_task():
    for name, task in TASKS.items():
        config = SweepConfig(task=name).validate()
        assert config.controllers == task.default_controllers
        assert config.duration == task.duration
        assert config.n_steps == round(task.duration / 1e-3)
    assert SweepConfig().validate().controllers == ("BS", "NN", "DL")
    assert SweepConfig().validate().duration == 10.0


def test_triangle_report_uses_the_task_coordinates(tmp_path, triangle):
    summary = summarize(triangle)
    ts = summary["controllers"]["TS"]
    total = triangle["members"]["TS"]["ise"].sum(axis=1)
    assert ts["ise_total"]["mean"] == pytest.approx(total.mean(), rel=1e-12)
    assert "ise_joints" not in ts
    assert list(ts["ise_per_coordinate_mean"]) == ["x_ee", "y_ee", "z_ee"]
    assert summary["units"]["ise"] == "m^2 s (total: the sum of the three)"
    written = write_sweep_report(triangle, summary, tmp_path)
    assert {p.name for p in written} >= {"summary.json", "members.csv", "members_TS.npz",
                                         "report.md"}
    rows = (tmp_path / "members.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert len(rows) == 3 and header[:2] == ["controller", "index"]
    assert [h for h in header if h.startswith("ise_")] == ["ise_x_ee", "ise_y_ee", "ise_z_ee",
                                                           "ise_total"]
    report = (tmp_path / "report.md").read_text()
    assert report.startswith("# Monte Carlo sweep of the triangle task")
    assert "total ISE (m^2 s)" in report and TASKS["triangle"].title in report
    assert "The error is the end-effector position only" in report


def test_force_report_gives_the_force_error_in_newtons(tmp_path):
    """A synthetic 12 s force sweep (2 s of hold at 1 ms): the RMS force error is
    sqrt(ISE_f / 2 s), the total ISE weighs ISE_f by 1/k^2."""
    config = SweepConfig(task="force", members=3, duration=12.0).validate()
    assert hold_time(config) == pytest.approx(2.0, abs=1e-12)
    ise = np.array([[1e-4, 2e-4, 3e-4, 8.0], [1e-4, 1e-4, 1e-4, 18.0], [0, 0, 1e-3, 50.0]])
    unit = sample_unit(SPEC, np.arange(3))
    members = {"indices": np.arange(3), "unit": unit, "ise": ise, "iae": ise,
               "max_abs_error": ise, "rms_effort": np.ones((3, 9)),
               "diverged": np.zeros(3, bool), "diverged_step": np.full(3, config.n_steps),
               "zeta_change": np.zeros((3, 9)), "final_xi": np.zeros((3, 9))}
    members["zeta_change"][:, :3] = [[3.0, 4.0, 0.0], [0.0, 0.0, -2.0], [1.0, 2.0, 2.0]]
    members["zeta_change"][:, 3:] = 7.0  # attitude and joints: not the vehicle's drift
    members["final_xi"][:, :3] = [[0.0, 0.0, 0.1], [0.3, 0.0, 0.4], [0.0, 0.0, 0.0]]
    result = {"complete": True, "config": config, "spec": SPEC, "members": {"FC": members},
              "manifest": {"scenario": "force", "config": {**config.__dict__,
                                                           "controllers": ["FC"],
                                                           "n_steps": config.n_steps},
                           "spec": SPEC.to_dict(), "gains_sha256": {}},
              "timing": {}}
    col = member_columns(result, "FC")
    np.testing.assert_allclose(col["rms_force_error_hold"], [2.0, 3.0, 5.0], rtol=1e-12)
    np.testing.assert_array_equal(col["max_force_error_hold"], ise[:, 3])  # from max |e|
    np.testing.assert_allclose(col["ise_total"], ise[:, :3].sum(1) + ise[:, 3] / 1e8,
                               rtol=1e-12)
    np.testing.assert_allclose(col["rms_tangential_error"],
                               np.sqrt(ise[:, :2].sum(1) / 12.0), rtol=1e-12)
    np.testing.assert_allclose(col["vehicle_drift_m"], [5.0, 2.0, 3.0], rtol=1e-12)
    np.testing.assert_allclose(col["vehicle_final_speed_m_s"], [0.1, 0.5, 0.0], rtol=1e-12)
    summary = summarize(result)
    assert summary["controllers"]["FC"]["vehicle_drift_m"]["max"] == pytest.approx(5.0)
    assert summary["hold_time_s"] == pytest.approx(2.0)
    assert summary["controllers"]["FC"]["rms_force_error_hold"]["max"] == pytest.approx(5.0)
    assert summary["units"]["ise_f_n_hold"].startswith("N^2 s")
    write_sweep_report(result, summary, tmp_path)
    header = (tmp_path / "members.csv").read_text().splitlines()[0].split(",")
    assert {"ise_f_n_hold", "rms_force_error_hold", "max_force_error_hold",
            "vehicle_drift_m", "vehicle_final_speed_m_s"} <= set(header)
    report = (tmp_path / "report.md").read_text()
    assert "**weighted**" in report and "mean RMS force error (N)" in report
    assert "| FC | 25.33 | 46.8 | 3.333 |" in report  # mean and P95 of ISE_f, mean RMS force


def test_members_csv_names_a_models_inputs_and_a_fixed_base_has_no_drift(tmp_path):
    """A synthetic triangle sweep of a 10-input model (a vehicle and four joints): members.csv
    names the ten inputs, every row as long as the header; on a fixed base (``floating``
    False) there is no vehicle drift column."""
    config = SweepConfig(task="triangle", members=2, duration=1.0,
                         controllers=("TS",)).validate()
    names = ("x", "y", "z", "phi", "theta", "psi", "a", "b", "c", "d")
    ise = np.full((2, 3), 1e-4)
    members = {"indices": np.arange(2), "unit": sample_unit(SPEC, np.arange(2)), "ise": ise,
               "iae": ise, "max_abs_error": ise, "rms_effort": np.ones((2, 10)),
               "diverged": np.zeros(2, bool), "diverged_step": np.full(2, config.n_steps),
               "zeta_change": np.ones((2, 10)), "final_xi": np.zeros((2, 10))}
    for floating in (True, False):
        result = {"complete": True, "config": config, "spec": SPEC,
                  "members": {"TS": members}, "floating": floating, "inputs": names,
                  "manifest": {"scenario": "triangle", "config": {**config.__dict__,
                                                                  "controllers": ["TS"],
                                                                  "n_steps": config.n_steps},
                               "spec": SPEC.to_dict(), "gains_sha256": {}},
                  "timing": {}}
        out = tmp_path / str(floating)
        write_sweep_report(result, summarize(result), out)
        rows = (out / "members.csv").read_text().splitlines()
        header = rows[0].split(",")
        assert all(len(r.split(",")) == len(header) for r in rows[1:])
        assert [h for h in header if h.startswith("rms_effort_")][:-1] == [
            f"rms_effort_{c}" for c in names]
        assert ("vehicle_drift_m" in header) == floating
        if floating:
            assert np.sqrt(3.0) == pytest.approx(float(rows[1].split(",")[
                header.index("vehicle_drift_m")]))


def test_cli_force_sweep_takes_fc_gains(tmp_path, force4, capsys):
    """``--gains`` with FC's nested ``motion`` gains reaches the controller (the compiled loop
    of ``force4`` is reused: gains are arguments)."""
    from jaxuvms.cli import main
    from jaxuvms.control import FC
    from jaxuvms.control.interface import with_fields
    from jaxuvms.studies.gains import save_gains

    stiffer = with_fields(FC.default_params(jnp.float64),
                          {"motion.k_p": jnp.full(3, 40.0)})
    gains = tmp_path / "gains.json"
    save_gains(gains, {"FC": stiffer})
    out = tmp_path / "cli"
    argv = ["sweep", "--task", "force", "--out", str(out), "--members", "4", "--duration",
            "0.3", "--chunk", "4", "--seed", "3", "--gains", str(gains)]
    assert main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["task"] == "force" and summary["config"]["controllers"] == ["FC"]
    assert summary["config"]["duration"] == 0.3 and summary["units"]["ise_f_n_hold"]
    default_total = TASKS["force"].total_ise(force4["ise"])
    mean = summary["controllers"]["FC"]["ise_total"]["mean"]
    assert abs(mean / default_total.mean() - 1) > 1e-3  # the stiffer gains changed the run
    with pytest.raises(SystemExit):
        main(["sweep", "--task", "force", "--nominal", "exact"])
    save_gains(gains, {"TS": TS.default_params(jnp.float64)})  # not the force task's
    assert main(argv[:-2] + ["--gains", str(gains), "--resume"]) == 2
    assert "holds ['TS'], none of the swept controllers ['FC']" in capsys.readouterr().err
