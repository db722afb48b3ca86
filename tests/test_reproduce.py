"""The main job's gains-file variant: a saved gains file runs beside the dissertation's gains."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.control import NN
from jaxuvms.gains import save_gains
from jaxuvms.reproduce import JointTaskConfig, run_joint_task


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
