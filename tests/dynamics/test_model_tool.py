"""The tool (end-effector) point of a model file: the ``[tool]`` entry, its default, its
range, an exact round trip, and the built-ins' tool points against their own references
(the seed's tip of link 3, ``bench_arm.tip_position``)."""

import copy

import jax.numpy as jnp
import numpy as np
import pytest
import tomllib

from jaxuvms.dynamics import bench_arm, chain
from jaxuvms.dynamics import model_io as io
from jaxuvms.dynamics.model import model_params, seed_model
from tests.dynamics.test_model_io import assert_models_identical


def _seed_dict():
    return tomllib.loads(io.builtin_path("seed-uvms").read_text())


def test_absent_tool_is_the_last_bodys_origin_and_a_tool_round_trips(tmp_path):
    data = _seed_dict()
    del data["tool"]
    np.testing.assert_array_equal(io.from_dict(data).params.tool_position, 0.0)
    data["tool"] = {"position": [0.1, 1.0 / 3.0, -0.2]}
    model = io.from_dict(data)
    assert_models_identical(io.load(io.save(model, tmp_path / "m.toml")), model)
    assert io.to_dict(model)["tool"] == {"position": [0.1, 1.0 / 3.0, -0.2]}


@pytest.mark.parametrize("tool, message", [
    ({"position": [0.0, 0.0]}, r"tool\.position: expected 3 real numbers"),
    ({"position": [0.0, 0.0, float("nan")]}, r"tool\.position: all values must be finite"),
    ({"position": [0.0, 0.0, 150.0]}, r"tool\.position: must lie within 100 m of the origin "
                                      r"of the last body \(link3\), got \|p\| = 150 m"),
    ({"body": "link3"}, r"tool\.body: unknown key; allowed here: position"),
    ([0.0, 0.0, 0.1], r"tool: expected a table"),
])
def test_bad_tool_entries_name_the_entry_and_the_range(tool, message):
    data = copy.deepcopy(_seed_dict())
    data["tool"] = tool
    with pytest.raises(io.ModelFileError, match=message):
        io.from_dict(data, source="m.toml")


def test_model_params_refuses_a_non_finite_tool():
    st = seed_model().structure
    with pytest.raises(ValueError, match="tool_position: all values must be finite"):
        model_params(st, mass=[1.0] * 4, inertia=[np.eye(3)] * 4,
                     tool_position=[0.0, np.inf, 0.0])


def test_bench_tool_is_bench_arms_tip(rng):
    """ax12-bench's tool point is ``bench_arm.tip_position`` (z-up base frame), turned by the
    file's Rx(pi) into the NED inertial frame."""
    model = io.load("ax12-bench")
    params = bench_arm.seed_bench()
    for _ in range(3):
        q = rng.uniform(-1.5, 1.5, 4)
        np.testing.assert_allclose(
            chain.end_effector_position(model, jnp.asarray(q)),
            np.diag([1.0, -1.0, -1.0]) @ np.asarray(bench_arm.tip_position(params,
                                                                           jnp.asarray(q))),
            atol=1e-15)
