"""Gains files: round trip of every controller's parameters, and refusal of bad files."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.control import CONTROLLERS
from jaxuvms.gains import FORMAT, load_gains, load_meta, save_gains


def _perturbed(name, dtype):
    """Defaults scaled by distinct factors, so a field swap or a lost value shows."""
    params = CONTROLLERS[name].default_params(dtype)
    out = {}
    for i, field in enumerate(params.__dataclass_fields__):
        value = getattr(params, field)
        out[field] = value * (1.0 + 0.1 * (i + 1)) + (0.5 if field == "w0" else 0.0)
    return params.replace(**out)


@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_round_trip_every_controller(tmp_path, dtype):
    saved = {name: _perturbed(name, jnp.float64) for name in CONTROLLERS}
    path = save_gains(tmp_path / "g.json", saved, {"note": "round trip", "loss": 1.5})
    loaded = load_gains(path, dtype)
    assert set(loaded) == set(saved)
    for name, params in saved.items():
        got = loaded[name]
        assert type(got) is type(params)
        for field in params.__dataclass_fields__:
            a, b = getattr(got, field), getattr(params, field)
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
