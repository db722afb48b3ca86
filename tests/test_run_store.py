"""The run store of reproduce's stages (jaxuvms.studies.run_store.PieceStore): trees saved and
read back bit for bit, the manifest compared on resume (each difference named), a fresh run
replacing the old pieces, a damaged piece named and recomputed."""

import json

import numpy as np
import pytest

from jaxuvms.studies.run_store import ChunkWarning, PieceStore, load_tree, tree_arrays


def _tree():
    return {"runs": [{"label": "NN", "ise": np.array([1e-3, np.nan, -0.0]), "diverged": False,
                      "diverged_at_s": 0.1 + 0.2, "steps": np.arange(3, dtype=np.int32)}],
            "nested": {"none": None, "flag": np.bool_(True), "n": np.int64(7),
                       "x": np.float64(1 / 3), "f32": np.float32([0.1, 2.5])},
            "pair": (1, "two")}


def test_a_tree_round_trips_bit_for_bit_with_its_dtypes():
    back = load_tree(tree_arrays(_tree()))
    run = back["runs"][0]
    np.testing.assert_array_equal(run["ise"], _tree()["runs"][0]["ise"])
    assert np.signbit(run["ise"][2])  # -0.0 kept
    assert run["steps"].dtype == np.int32 and back["nested"]["f32"].dtype == np.float32
    assert run["diverged_at_s"] == 0.1 + 0.2 and back["nested"]["x"] == 1 / 3
    assert back["nested"]["flag"] is True and back["nested"]["n"] == 7
    assert back["nested"]["none"] is None and back["pair"] == [1, "two"]


def test_a_tree_with_a_key_that_is_not_a_string_is_refused():
    with pytest.raises(TypeError, match="dict keys must be strings"):
        tree_arrays({1: np.zeros(2)})


def test_pieces_are_read_back_on_resume_only(tmp_path):
    PieceStore(tmp_path, {"duration": 2.0}, resume=False).save("joint_task_NN", _tree())
    assert PieceStore(tmp_path, {"duration": 2.0}, resume=False).load("joint_task_NN") is None
    back = PieceStore(tmp_path, {"duration": 2.0}, resume=True).load("joint_task_NN")
    np.testing.assert_array_equal(back["runs"][0]["steps"], np.arange(3))
    assert json.loads((tmp_path / "manifest.json").read_text())["identity"] == {"duration": 2.0}


def test_resuming_another_run_is_refused_naming_each_difference(tmp_path):
    PieceStore(tmp_path, {"duration": 2.0, "tasks": {"dt": 0.01}}, False).save("a", _tree())
    with pytest.raises(ValueError, match=r"differing entries: duration: folder has 2\.0, this "
                                         r"run has 4\.0; tasks\.dt: folder has 0\.01, this run "
                                         r"has 0\.02"):
        PieceStore(tmp_path, {"duration": 4.0, "tasks": {"dt": 0.02}}, resume=True)


def test_a_fresh_run_replaces_the_old_pieces(tmp_path):
    PieceStore(tmp_path, {"duration": 2.0}, False).save("a", _tree())
    store = PieceStore(tmp_path, {"duration": 4.0}, resume=False)  # not resuming: no check
    store.save("b", _tree())
    assert sorted(p.name for p in (tmp_path / "pieces").iterdir()) == ["b.npz"]
    assert json.loads((tmp_path / "manifest.json").read_text())["identity"] == {"duration": 4.0}


@pytest.mark.parametrize("damage", ["truncate", "alter"])
def test_a_damaged_piece_is_named_and_recomputed(tmp_path, damage):
    PieceStore(tmp_path, {"duration": 2.0}, False).save("bench", _tree())
    path = tmp_path / "pieces" / "bench.npz"
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[:100])
    else:
        arrays = dict(np.load(path))
        arrays["a0"] = arrays["a0"] * 2
        np.savez(path, **arrays)
    with pytest.warns(ChunkWarning, match="bench.npz"):
        assert PieceStore(tmp_path, {"duration": 2.0}, resume=True).load("bench") is None
