"""Gains files: round trip of every controller's parameters, and refusal of bad files."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.control import ALL_CONTROLLERS as CONTROLLERS
from jaxuvms.control.interface import flat_fields, with_fields
from jaxuvms.studies.gains import FORMAT, load_gains, load_meta, save_gains


def _perturbed(name, dtype):
    """Defaults scaled by distinct factors, so a field swap or a lost value shows (the plane
    normal, a unit vector, is reversed instead)."""
    params = CONTROLLERS[name].default_params(dtype)
    out = {}
    for i, (field, value) in enumerate(flat_fields(params).items()):
        out[field] = -value if field == "normal" else \
            value * (1.0 + 0.1 * (i + 1)) + (0.5 if field.endswith("w0") else 0.0)
    return with_fields(params, out)


def test_every_controller_has_flat_fields():
    fc = flat_fields(CONTROLLERS["FC"].default_params())
    assert "motion.k_p" in fc and "k_fp" in fc and "motion" not in fc
    assert set(CONTROLLERS) >= {"BS", "NN", "DL", "DL_SMOOTH", "TS", "TS_PRINTED", "TS_JT", "FC"}


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_round_trip_every_controller(tmp_path, dtype):
    saved = {name: _perturbed(name, jnp.float64) for name in CONTROLLERS}
    path = save_gains(tmp_path / "g.json", saved, {"note": "round trip", "loss": 1.5})
    loaded = load_gains(path, dtype)
    assert set(loaded) == set(saved)
    for name, params in saved.items():
        got = loaded[name]
        assert type(got) is type(params)
        assert type(getattr(got, "motion", None)) is type(getattr(params, "motion", None))
        got_fields = flat_fields(got)
        for field, b in flat_fields(params).items():
            a = got_fields[field]
            assert a.dtype == jnp.dtype(dtype) and a.shape == b.shape
            tol = 0 if dtype == jnp.float64 else 1e-6
            np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b), rtol=tol)
    assert load_meta(path) == {"note": "round trip", "loss": 1.5}
    assert json.loads(path.read_text())["format"] == FORMAT


def _write(tmp_path, doc):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))
    return path


def _good_doc(tmp_path):
    path = save_gains(tmp_path / "good.json", {"NN": CONTROLLERS["NN"].default_params()})
    return json.loads(path.read_text())


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(format="other/1"), "format"),
    (lambda d: d["controllers"].update(XX=d["controllers"]["NN"]), "unknown controller 'XX'"),
    (lambda d: d["controllers"]["NN"].update(k_x=[1.0]), r"unknown field\(s\) \['k_x'\]"),
    (lambda d: d["controllers"]["NN"].pop("gamma"), r"missing field\(s\) \['gamma'\]"),
    (lambda d: d["controllers"]["NN"].update(k_p=[1.0] * 8), r"NN.k_p: shape \(8,\)"),
    (lambda d: d["controllers"]["NN"].update(q=-2.0), "NN.q: gains must be > 0"),
    (lambda d: d["controllers"]["NN"].update(gamma=0.0), "NN.gamma: gains must be > 0"),
    (lambda d: d["controllers"]["NN"].update(k_d=["a"] * 9), "NN.k_d: not an array"),
    (lambda d: d.update(controllers={}), "controllers: must be a non-empty"),
])
def test_invalid_files_name_the_problem(tmp_path, edit, message):
    doc = _good_doc(tmp_path)
    edit(doc)
    with pytest.raises(ValueError, match=message):
        load_gains(_write(tmp_path, doc))


def test_non_finite_value_refused(tmp_path):
    doc = _good_doc(tmp_path)
    text = json.dumps(doc).replace('"q": 200.0', '"q": NaN')
    path = tmp_path / "nan.json"
    path.write_text(text)
    with pytest.raises(ValueError, match="NN.q: non-finite"):
        load_gains(path)


def test_free_sign_fields_may_be_negative(tmp_path):
    params = CONTROLLERS["DL"].default_params()
    path = save_gains(tmp_path / "g.json", {"DL": params.replace(w0=jnp.asarray(-0.3))})
    assert float(load_gains(path)["DL"].w0) == -0.3


def test_save_refuses_bad_gains(tmp_path):
    params = CONTROLLERS["NN"].default_params()
    with pytest.raises(ValueError, match="NN.k_p: gains must be > 0"):
        save_gains(tmp_path / "g.json", {"NN": params.replace(k_p=-params.k_p)})
    with pytest.raises(ValueError, match="unknown controller"):
        save_gains(tmp_path / "g.json", {"XX": params})
    with pytest.raises(ValueError, match="NN.q: non-finite"):
        save_gains(tmp_path / "g.json", {"NN": params.replace(q=jnp.asarray(jnp.inf))})


def test_nested_force_gains_checked_by_dotted_name(tmp_path):
    path = save_gains(tmp_path / "g.json", {"FC": CONTROLLERS["FC"].default_params()})
    doc = json.loads(path.read_text())
    assert "motion.k_p" in doc["controllers"]["FC"]
    doc["controllers"]["FC"]["motion.k_v"] = [-1.0, 5.0, 5.0]
    with pytest.raises(ValueError, match=r"FC.motion.k_v: gains must be > 0"):
        load_gains(_write(tmp_path, doc))
    doc = json.loads(path.read_text())
    assert doc["controllers"]["FC"]["motion.k_0"] == [0.0] * 9  # the text's law: 0 is allowed
    doc["controllers"]["FC"]["motion.k_0"] = [1.0] * 8 + [-1.0]
    with pytest.raises(ValueError, match=r"FC.motion.k_0: must be >= 0, got min -1"):
        load_gains(_write(tmp_path, doc))
    doc = json.loads(path.read_text())
    doc["controllers"]["FC"]["normal"] = [0.0, 0.0, 2.0]
    with pytest.raises(ValueError, match="FC.normal: must be a unit vector"):
        load_gains(_write(tmp_path, doc))
    doc = json.loads(path.read_text())
    doc["controllers"]["FC"]["f_d"] = [0.0, 0.0, -50.0]  # sign free: a pull is a valid request
    assert float(load_gains(_write(tmp_path, doc))["FC"].f_d[2]) == -50.0
