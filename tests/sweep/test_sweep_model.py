"""``jaxuvms sweep --model NAME|FILE``: the uncertainty of any model (factors by body name and
start-state factors by coordinate name, the default spec's rule), its draws, the refusals
(unknown model, unknown body or coordinate, names on the seed) and one tiny sweep end to end
with a refused resume of another model (slow: it compiles the closed loop). The seed's default
numbers are tests/sweep/test_sweep.py's."""

import json

import numpy as np
import pytest

from jaxuvms.cli import main
from jaxuvms.control import with_plant_current
from jaxuvms.dynamics.model_io import load
from jaxuvms.studies.models import model_digest
from jaxuvms.studies.uncertainty import (
    Factor,
    SpecError,
    UncertaintySpec,
    check_draws,
    check_model_draws,
    default_model_spec,
    model_coordinate_names,
    default_spec,
    sample_model_ensemble,
    sample_unit,
)


@pytest.fixture(scope="module")
def rov():
    return load("bluerov2-alpha5")


def test_default_model_spec_follows_the_seed_spreads(rov):
    spec = default_model_spec(rov)
    seed = {f.name: f for f in default_spec().factors}
    links = tuple(rov.structure.bodies[1:])
    for f in spec.factors:
        s = seed.get(f.name, seed["q10"])  # a joint's offset: the seed's joint law
        assert (f.distribution, f.low, f.high, f.mean, f.std, f.mode) == \
            (s.distribution, s.low, s.high, s.mean, s.std, s.mode)
        if s.target == "zeta0":
            continue  # the start offsets: by coordinate name, below
        if s.index == (0,):
            assert f.bodies == ("vehicle",)
        elif s.index is not None:
            assert f.bodies == links
    state = {f.name: f for f in spec.factors if f.target in ("zeta0", "xi0")}
    joints = [j.name for j in rov.structure.joints]
    assert list(state) == ["x0", "y0", "z0"] + [f"{j}_0" for j in joints]
    for name, c in zip(state, ["x", "y", "z"] + joints):
        assert state[name].coordinates == (c,) and state[name].index is None
    assert len(spec.factors) == 13 + 3 + len(joints)
    bench = default_model_spec(load("ax12-bench"))  # a fixed base: no vehicle factors
    assert not any(f.name.startswith("vehicle") for f in bench.factors)
    assert [f.coordinates for f in bench.factors if f.target == "zeta0"] == \
        [(j.name,) for j in load("ax12-bench").structure.joints]  # no x0, y0, z0


def test_spec_with_bodies_round_trips(tmp_path, rov):
    spec = default_model_spec(rov)
    path = tmp_path / "spec.toml"
    path.write_text(spec.to_toml())
    assert UncertaintySpec.from_toml(path) == spec
    assert "bodies" not in default_spec().to_dict()["factors"][0]  # the seed's as before


def test_model_draws_scale_the_named_bodies(rov):
    spec = default_model_spec(rov)
    base = with_plant_current(rov)
    ens = sample_model_ensemble(spec, np.arange(8), base)
    m0 = np.asarray(base.params.mass)
    ratio = np.asarray(ens.plant.params.mass) / m0
    assert np.all((ratio[:, 0] >= 0.95) & (ratio[:, 0] <= 1.05))
    np.testing.assert_allclose(ratio[:, 1:], ratio[:, 1:2] * np.ones((1, 4)), rtol=1e-14)
    assert np.all((ratio[:, 1] >= 0.9) & (ratio[:, 1] <= 1.1)) and np.ptp(ratio[:, 1]) > 0
    speed = np.hypot(*np.asarray(ens.plant.params.current)[:, :2].T)
    assert np.all((speed >= 0.1 - 1e-12) & (speed <= 0.3 + 1e-12))  # U(0.5, 1.5) x 0.2 m/s
    np.testing.assert_array_equal(np.asarray(ens.plant.params.joint_position[3]),
                                  np.asarray(base.params.joint_position))
    zeta0 = np.asarray(ens.state0.zeta)
    assert zeta0.shape == (8, 10) and not np.any(np.asarray(ens.state0.xi))
    assert not np.any(zeta0[:, 3:6])  # the default spec offsets x, y, z and the joints only
    assert np.all(np.abs(zeta0[:, :3]) <= 0.03) and np.all(np.abs(zeta0[:, 6:]) <= 0.02)
    assert np.all(np.ptp(zeta0[:, [0, 1, 2, 6, 7, 8, 9]], axis=0) > 0)
    # member i's plant does not depend on the batch it is drawn in
    alone = sample_model_ensemble(spec, np.array([5]), base)
    np.testing.assert_array_equal(np.asarray(alone.plant.params.mass[0]),
                                  np.asarray(ens.plant.params.mass[5]))
    np.testing.assert_array_equal(ens.unit, sample_unit(spec, np.arange(8)))


def test_unknown_body_is_refused_naming_factor_and_bodies(rov):
    spec = UncertaintySpec(factors=(Factor("tail", "mass", low=0.9, high=1.1,
                                           bodies=("vehicle", "tail_fin")),))
    with pytest.raises(ValueError, match=r"factors\[0\] \('tail'\)\.bodies: no body "
                                         r"'tail_fin'.*'vehicle', 'm2_1_1_link'"):
        check_model_draws(spec, rov)


def test_body_factors_overlap_and_misuse_refused(rov):
    both = UncertaintySpec(factors=(
        Factor("v", "mass", low=0.9, high=1.1, bodies=("vehicle",)),
        Factor("all", "mass", low=0.9, high=1.1)))
    with pytest.raises(ValueError, match=r"factors\[1\] \('all'\).*'vehicle'.*factors\[0\]"):
        check_model_draws(both, rov)
    with pytest.raises(SpecError, match="bodies.*not both"):
        Factor("x", "mass", low=0.9, high=1.1, index=(0,), bodies=("vehicle",))
    with pytest.raises(SpecError, match="bodies: only for the per-body targets"):
        Factor("x", "current", low=0.9, high=1.1, bodies=("vehicle",), mode="absolute")
    seed_spec = UncertaintySpec(factors=(Factor("v", "mass", low=0.9, high=1.1,
                                                bodies=("vehicle",)),))
    with pytest.raises(ValueError, match=r"factors\[0\]\.bodies.*seed's factors use index"):
        check_draws(seed_spec)
    state = UncertaintySpec(factors=(Factor("x0", "zeta0", low=-0.1, high=0.1,
                                            mode="absolute", index=(0,)),))
    with pytest.raises(ValueError, match=r"factors\[0\] \('x0'\)\.index: a start-state "
                                         r"factor of a model names its coordinates.*'axis_b'"):
        check_model_draws(state, rov)
    current = UncertaintySpec(factors=(Factor("c", "base_position", low=0.9, high=1.1),))
    with pytest.raises(ValueError, match=r"factors\[0\] \('c'\)\.target: on a model"):
        check_model_draws(current, rov)


def _state_spec(*factors):
    return UncertaintySpec(factors=tuple(Factor(name, target, low=low, high=high,
                                                mode="absolute", coordinates=names)
                                         for name, target, names, low, high in factors))


def test_start_state_factors_offset_the_named_coordinates(rov):
    spec = _state_spec(("elbow", "zeta0", ("axis_c",), -0.2, -0.1),
                       ("heave", "zeta0", ("z",), 0.5, 0.6),
                       ("spin", "xi0", ("yaw", "axis_e"), 0.01, 0.02))  # yaw: psi, index 5
    ens = sample_model_ensemble(spec, np.arange(6), with_plant_current(rov))
    zeta, xi = np.asarray(ens.state0.zeta), np.asarray(ens.state0.xi)
    i = model_coordinate_names(rov.structure)
    assert (i["axis_c"], i["z"], i["yaw"], i["psi"], i["axis_e"]) == (8, 2, 5, 5, 6)
    assert np.all((zeta[:, 8] >= -0.2) & (zeta[:, 8] <= -0.1))
    assert np.all((zeta[:, 2] >= 0.5) & (zeta[:, 2] <= 0.6))
    np.testing.assert_array_equal(np.delete(zeta, [2, 8], axis=1), 0.0)
    np.testing.assert_array_equal(xi[:, 5], xi[:, 6])  # one draw shared by its coordinates
    assert np.all((xi[:, 5] >= 0.01) & (xi[:, 5] <= 0.02))
    np.testing.assert_array_equal(np.delete(xi, [5, 6], axis=1), 0.0)
    # member i's offset is its unit point through the factor's law, U(-0.2, -0.1)
    np.testing.assert_allclose(zeta[:, 8], -0.2 + 0.1 * ens.unit[:, 0], rtol=0, atol=1e-15)
    assert UncertaintySpec.from_dict(spec.to_dict()) == spec and spec.to_dict()["factors"][0]["coordinates"] == ["axis_c"]
    bench = load("ax12-bench")  # a fixed base has no x .. yaw
    check_model_draws(_state_spec(("j", "zeta0", ("joint2",), -0.1, 0.1)), bench)
    with pytest.raises(ValueError, match=r"factors\[0\] \('r'\)\.coordinates: no coordinate "
                                         r"'roll' in model 'ax12-bench'; its coordinates are "
                                         r"\['joint1', 'joint2', 'joint3', 'joint4'\]"):
        check_model_draws(_state_spec(("r", "zeta0", ("roll",), -0.1, 0.1)), bench)


def test_start_state_factors_refused_naming_entry_and_allowed(rov, tmp_path):
    with pytest.raises(ValueError, match=r"factors\[0\] \('t'\)\.coordinates: no coordinate "
                                         r"'tilt' in model 'bluerov2-alpha5'; its coordinates "
                                         r"are \['x', 'y', 'z', 'phi', 'theta', 'psi', "
                                         r"'axis_e', .*'roll', 'pitch', 'yaw'\]"):
        check_model_draws(_state_spec(("t", "zeta0", ("x", "tilt"), -0.1, 0.1)), rov)
    with pytest.raises(ValueError, match=r"factors\[1\] \('b'\): drives coordinate 'phi' of "
                                         r"'zeta0', which factors\[0\] already drives"):
        check_model_draws(_state_spec(("a", "zeta0", ("phi",), -0.1, 0.1),
                                      ("b", "zeta0", ("roll",), -0.1, 0.1)), rov)
    with pytest.raises(ValueError, match=r"factors\[1\]\.index: 'b' drives entries of 'zeta0'"):
        _state_spec(("a", "zeta0", ("x",), -0.1, 0.1), ("b", "zeta0", ("x",), -0.1, 0.1))
    with pytest.raises(ValueError, match=r"factors\[0\]\.coordinates \('s'\): coordinates names "
                                         r"address a model's coordinates \(--model\); the seed's "
                                         r"factors use index"):
        check_draws(_state_spec(("s", "zeta0", ("x",), -0.1, 0.1)))
    with pytest.raises(SpecError, match="coordinates: only for the start-state targets"):
        Factor("m", "mass", low=0.9, high=1.1, coordinates=("x",))
    with pytest.raises(SpecError, match="coordinates.*not both"):
        Factor("m", "zeta0", low=-1, high=1, mode="absolute", index=(0,), coordinates=("x",))
    with pytest.raises(SpecError, match="coordinates: must be a non-empty list of distinct"):
        Factor("m", "zeta0", low=-1, high=1, mode="absolute", coordinates=("x", "x"))
    bad = tmp_path / "bad.toml"  # at load, the path of the entry
    bad.write_text('[[factors]]\nname = "q"\ntarget = "xi0"\ncoordinates = "axis_e"\n'
                   'mode = "absolute"\nlow = -0.1\nhigh = 0.1\n')
    with pytest.raises(ValueError, match=r"^factors\[0\]\.coordinates: must be a non-empty "
                                         r"list of distinct coordinate names, got 'axis_e'"):
        UncertaintySpec.from_toml(bad)


def test_sweep_cli_refuses_bad_model_and_bad_body(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", "--model", "no-such-model", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxuvms sweep: error: --model no-such-model:")
    spec = tmp_path / "bad.toml"
    spec.write_text('[[factors]]\nname = "fin"\ntarget = "mass"\nbodies = ["fin"]\n'
                    'low = 0.9\nhigh = 1.1\n')
    assert main(["sweep", "--model", "bluerov2-alpha5", "--spec", str(spec), "--members", "2",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "factors[0] ('fin').bodies: no body 'fin'" in err and "'vehicle'" in err
    assert not out.exists()  # refused before any work


@pytest.mark.slow
def test_sweep_bluerov2_alpha5_end_to_end_and_resume_of_another_model(tmp_path, capsys):
    out = tmp_path / "sweep"
    args = ["sweep", "--members", "2", "--chunk", "2", "--duration", "0.02", "--controller",
            "BS", "NN", "DL", "--out", str(out)]
    assert main(args + ["--model", "bluerov2-alpha5"]) == 0
    printed = capsys.readouterr().out
    assert all(f"{c}: total ISE" in printed for c in ("BS", "NN", "DL"))
    s = json.loads((out / "summary.json").read_text())
    assert s["model"] == {"name": "bluerov2-alpha5",
                          "sha256": model_digest(load("bluerov2-alpha5"))}
    names = ["x", "y", "z", "phi", "theta", "psi", "axis_e", "axis_d", "axis_c", "axis_b"]
    for c in ("BS", "NN", "DL"):
        assert list(s["controllers"][c]["ise_per_coordinate_mean"]) == names
        assert s["controllers"][c]["failure"]["failures"] == 0
    header = (out / "members.csv").read_text().splitlines()[0].split(",")
    assert [h for h in header if h.startswith("ise_") and h != "ise_total"] == \
        [f"ise_{c}" for c in names] + ["ise_joints"]
    assert [h for h in header if h.startswith("rms_effort_") and h != "rms_effort_total"] == \
        [f"rms_effort_{c}" for c in names]
    assert "on bluerov2-alpha5" in (out / "report.md").read_text()
    assert main(args + ["--model", "ax12-bench", "--resume"]) == 2
    err = capsys.readouterr().err
    assert "model.name: folder has 'bluerov2-alpha5', this run has 'ax12-bench'" in err
    assert main(args + ["--resume"]) == 2  # the seed: no model entry
    assert "model: folder has {'name': 'bluerov2-alpha5'" in capsys.readouterr().err
