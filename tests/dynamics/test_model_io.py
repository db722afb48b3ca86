"""Model files (jaxuvms.dynamics.model_io): built-ins, exact round trips, errors at the entry.

Oracles: the seed file against ``model.seed_model()`` leaf by leaf, bit for bit; the bench file
against ``bench_arm``'s own kinematics and energy; ``load(save(m))`` against ``m`` bit for bit.
"""

import copy
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tomllib

from jaxuvms.dynamics import bench_arm
from jaxuvms.dynamics import model_io as io
from jaxuvms.dynamics.model import Model, seed_model


def assert_models_identical(a: Model, b: Model):
    """Same structure, and every parameter leaf with the same dtype, shape and bytes."""
    assert a.structure == b.structure
    for field in dataclasses.fields(a.params):
        x, y = np.asarray(getattr(a.params, field.name)), np.asarray(getattr(b.params, field.name))
        assert (x.dtype, x.shape) == (y.dtype, y.shape), field.name
        assert x.tobytes() == y.tobytes(), field.name


def builtin_dict(name):
    return tomllib.loads(io.builtin_path(name).read_text())


def test_builtin_names():
    assert io.builtin_names() == ("ax12-bench", "bluerov2-alpha5", "seed-uvms")


def test_seed_file_is_seed_model_bit_for_bit():
    assert_models_identical(io.load("seed-uvms"), seed_model())


def test_seed_file_in_float32():
    """float32: every leaf but the derived link added masses is bit for bit; those round once
    more here (derived in float64, then cast) than in ``seed_model`` (cast, then shifted)."""
    a, b = io.load("seed-uvms", dtype=jnp.float32), seed_model(jnp.float32)
    assert a.structure == b.structure
    for field in dataclasses.fields(a.params):
        x, y = np.asarray(getattr(a.params, field.name)), np.asarray(getattr(b.params, field.name))
        assert x.dtype == y.dtype == np.float32
        if field.name == "added_mass":
            np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-9)
        else:
            assert x.tobytes() == y.tobytes(), field.name


@pytest.mark.parametrize("name", ["seed-uvms", "ax12-bench", "bluerov2-alpha5"])
@pytest.mark.parametrize("dtype", [None, jnp.float32])
def test_save_then_load_is_exact(tmp_path, name, dtype):
    model = io.load(name, dtype=dtype)
    again = io.load(io.save(model, tmp_path / "m.toml"), dtype=dtype)
    assert_models_identical(again, model)


def test_round_trip_keeps_what_the_short_forms_cannot_say(tmp_path):
    """Full 6x6 added mass, a general inertia, an explicit cylinder added mass, a rotation no
    rpy reproduces exactly, a current: all written in their long form and read back exactly."""
    data = builtin_dict("seed-uvms")
    rng = np.random.default_rng(3)
    a = rng.normal(size=(6, 6))
    data["bodies"][0]["hydrodynamics"]["added_mass"] = (a @ a.T + np.eye(6)).tolist()
    data["bodies"][2]["inertia"] = [0.01, 0.1, 0.1, 0.001, -0.002, 0.003]
    data["bodies"][3]["cylinder"]["added_mass"] = [1.0, 2.0, 3.0, 0.1, 0.2, 0.3]
    theta = 0.3
    data["joints"][2]["origin"] = {"xyz": [0.4, 0.0, 0.0], "rotation": [
        [np.cos(theta), 0.0, np.sin(theta)], [0.0, 1.0, 0.0], [-np.sin(theta), 0.0,
                                                                np.cos(theta)]]}
    data["water"]["current"] = [0.2, -0.1, 0.05]
    model = io.from_dict(data)
    written = io.to_dict(model)
    assert len(written["bodies"][0]["hydrodynamics"]["added_mass"]) == 6  # a 6x6 matrix
    assert "added_mass" in written["bodies"][3]["cylinder"]
    assert "added_mass" not in written["bodies"][1]["cylinder"]  # derived: not written
    assert_models_identical(io.load(io.save(model, tmp_path / "m.toml")), model)


def test_ax12_bench_is_bench_arm_kinematics_and_energy():
    """Centres of mass by an independent forward kinematics of the file's joints equal
    ``bench_arm.link_frames``; so do masses, inertias and the potential energy, at random q."""
    model = io.load("ax12-bench")
    bench = bench_arm.seed_bench()
    p = model.params
    assert model.structure.base == "fixed" and model.structure.n_dof == 4
    np.testing.assert_array_equal(p.mass[1:], bench.link_mass)
    for i in range(4):
        np.testing.assert_array_equal(np.diag(p.inertia[i + 1]), bench.link_inertia[i])
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = rng.uniform(-np.pi, np.pi, 4)
        rot, pos, coms = np.eye(3), np.zeros(3), []
        for j, joint in enumerate(model.structure.joints):
            pos = pos + rot @ np.asarray(p.joint_position[j])
            axis = np.asarray(joint.axis)
            k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]],
                          [-axis[1], axis[0], 0]])
            turn = np.eye(3) + np.sin(q[j]) * k + (1 - np.cos(q[j])) * k @ k  # Rodrigues
            rot = rot @ np.asarray(p.joint_rotation[j]) @ turn
            coms.append(pos + rot @ np.asarray(p.com[j + 1]))
        coms = np.array(coms)
        flip = np.diag([1.0, -1.0, -1.0])  # NED world -> bench_arm's z-up base frame
        np.testing.assert_allclose(coms @ flip.T, bench_arm.link_frames(bench, q)[1],
                                   atol=1e-15)
        height = -coms[:, 2]  # NED z is down
        np.testing.assert_allclose(float(p.gravity) * np.sum(np.asarray(p.mass[1:]) * height),
                                   bench_arm.potential_energy(bench, q), rtol=1e-13)


def test_bluerov2_alpha5_numbers():
    model = io.load("bluerov2-alpha5")
    s, p = model
    assert (s.base, s.n_joints, s.n_dof) == ("floating", 4, 10)
    assert s.hydro == ("coefficients", "cylinder", "cylinder", "cylinder", "cylinder")
    np.testing.assert_allclose(float(jnp.sum(p.mass)), 13.5 + 0.341 + 0.194 + 0.429 + 0.115
                               + 0.2, rtol=1e-12)
    np.testing.assert_array_equal(np.diag(p.added_mass[0]),
                                  [6.36, 7.12, 18.68, 0.189, 0.135, 0.222])
    # net weight in water: the vehicle trims 1 N heavy [vB]; the arm adds about 0.6 kg
    weight = float(p.gravity) * float(jnp.sum(p.mass))
    buoyancy = float(p.rho * p.gravity * jnp.sum(p.volume))
    assert 0.0 < weight - buoyancy < 10.0


def test_load_by_unknown_name_lists_the_builtins():
    with pytest.raises(FileNotFoundError, match="seed-uvms"):
        io.load("no-such-model")


def _set(data, path, value):
    """Set (or with value ``...`` delete) the entry at ``path`` like ``bodies[2].inertia``."""
    keys = []
    for part in path.split("."):
        name, _, index = part.partition("[")
        keys.append(name)
        if index:
            keys.append(int(index[:-1]))
    target = data
    for key in keys[:-1]:
        target = target[key]
    if value is ...:
        del target[keys[-1]]
    else:
        target[keys[-1]] = value


ERRORS = [
    # (model, path set, value, path named, words of the reason)
    ("seed-uvms", "bodies[2].colour", "red", "bodies[2].colour", "unknown key"),
    ("seed-uvms", "bodies[1].mass", ..., "bodies[1].mass", "missing"),
    ("seed-uvms", "water", ..., "water", "missing"),
    ("seed-uvms", "bodies[2].inertia", [1.0, 2.0], "bodies[2].inertia", "6 numbers"),
    ("seed-uvms", "bodies[1].mass", True, "bodies[1].mass", "a real number"),
    ("seed-uvms", "bodies[1].mass", float("nan"), "bodies[1].mass", "finite"),
    ("seed-uvms", "water.current", [0.0, float("inf"), 0.0], "water.current", "finite"),
    ("seed-uvms", "bodies[1].com", [0.0, "x", 0.0], "bodies[1].com", "3 real numbers"),
    ("seed-uvms", "joints[1].axis", [0.0, 2.0, 0.0], "joints[1].axis", "unit vector"),
    ("seed-uvms", "joints[1].type", "ball", "joints[1].type", "'revolute', 'prismatic'"),
    ("seed-uvms", "joints[1].child", "link3", "joints[1].child", "'link2'"),
    ("seed-uvms", "joints[0].parent", "hull", "joints[0].parent", "before its child"),
    ("seed-uvms", "model.base", "wobbly", "model.base", "'floating', 'fixed'"),
    ("seed-uvms", "bodies[2].mass", -1.0, "bodies[2].mass", "must be > 0 kg"),
    ("seed-uvms", "bodies[3].inertia", [1.0, 1.0, 3.0, 0.0, 0.0, 0.0], "bodies[3].inertia",
     "triangle inequality"),
    ("seed-uvms", "bodies[3].inertia", [1.0, 1.0, -1.0, 0.0, 0.0, 0.0], "bodies[3].inertia",
     "positive definite"),
    ("seed-uvms", "bodies[0].hydrodynamics.added_mass", [-1.0, 0, 0, 0, 0, 0],
     "bodies[0].hydrodynamics.added_mass", "positive semidefinite"),
    ("seed-uvms", "bodies[0].hydrodynamics.quadratic_damping", [1.0, 1, 1, 1, 1, -1],
     "bodies[0].hydrodynamics.quadratic_damping", ">= 0"),
    ("seed-uvms", "bodies[1].cylinder.radius", 0.0, "bodies[1].cylinder.radius", "> 0 m"),
    ("seed-uvms", "bodies[2].volume", -0.1, "bodies[2].volume", ">= 0"),
    ("seed-uvms", "bodies[2].cob", ..., "bodies[2].cob", "together"),
    ("seed-uvms", "water.rho", -1.0, "water.rho", ">= 0"),
    ("seed-uvms", "joints[0].origin.rotation", [[1.0, 0, 0], [0, 1.0, 0], [0, 0, -1.0]],
     "joints[0].origin", "proper rotation"),
    ("seed-uvms", "joints[2].origin.rotation", [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]],
     "joints[2].origin", "exactly one of rpy"),
    ("ax12-bench", "bodies[0].mass", 1.0, "bodies[0].mass", "unknown key"),
    ("ax12-bench", "joints[2].name", "joint1", "joints[2].name", "used twice"),
    ("ax12-bench", "bodies[3].name", "link1", "bodies[3].name", "used twice"),
]


@pytest.mark.parametrize("name, where, value, path, words", ERRORS)
def test_errors_name_the_entry_and_the_allowed_range(name, where, value, path, words):
    data = copy.deepcopy(builtin_dict(name))
    _set(data, where, value)
    with pytest.raises(io.ModelFileError) as info:
        io.from_dict(data, source="f.toml")
    assert info.value.path == path
    assert words in info.value.reason
    assert str(info.value).startswith(f"f.toml: {path}: ")


def test_syntax_error_names_the_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[model\nname = 1\n")
    with pytest.raises(io.ModelFileError, match="bad.toml: .syntax.: not valid TOML"):
        io.load(bad)


def test_ax12_bench_file_is_arm_model_of_the_seed_bench():
    """The built-in ``ax12-bench`` file holds Table 5.1's numbers as ``bench_arm.arm_model``
    maps a ``BenchParams`` onto the chain: every ``ModelParams`` field of the loaded file equals
    that of ``arm_model(seed_bench())``, and a changed parameter lands in its field."""
    loaded = io.load("ax12-bench")
    mapped = bench_arm.arm_model(bench_arm.seed_bench())
    assert mapped.structure == loaded.structure
    for name in loaded.params.__dataclass_fields__:
        np.testing.assert_allclose(getattr(mapped.params, name), getattr(loaded.params, name),
                                   rtol=0, atol=1e-15, err_msg=name)
    other = bench_arm.arm_model(bench_arm.updated(
        bench_arm.seed_bench(), link_mass=[0.07, 0.05, 0.04, 0.02],
        link_length=[0.1, 0.09, 0.12, 0.07], link_com=[0.05, 0.06, 0.1, 0.03], gravity=9.7))
    np.testing.assert_array_equal(other.params.mass[1:], [0.07, 0.05, 0.04, 0.02])
    np.testing.assert_array_equal(other.params.com[1:, 2], [0.05, 0.06, 0.1, 0.03])
    np.testing.assert_array_equal(other.params.joint_position[1:, 2], [0.1, 0.09, 0.12])
    np.testing.assert_array_equal(other.params.tool_position, [0.0, 0.0, 0.07])
    assert float(other.params.gravity) == 9.7


def test_docs_example_loads():
    """The example of docs/model_format.md is a valid model (vehicle + one cylinder link)."""
    from pathlib import Path

    text = (Path(__file__).parents[2] / "docs" / "model_format.md").read_text()
    example = text.split("```toml\n", 1)[1].split("```", 1)[0]
    model = io.from_dict(tomllib.loads(example), source="docs example")
    assert model.structure.n_dof == 7
    assert model.structure.hydro == ("coefficients", "cylinder")


def test_vehicle_alone_file():
    data = builtin_dict("seed-uvms")
    data["bodies"], data["joints"] = data["bodies"][:1], []
    model = io.from_dict(data)
    assert model.structure.n_dof == 6 and model.structure.n_joints == 0


def test_save_refuses_a_batch(tmp_path):
    model = io.load("ax12-bench")
    batch = model._replace(params=jax.tree.map(lambda x: jnp.stack([x, x]), model.params))
    with pytest.raises(ValueError, match="batch axes"):
        io.save(batch, tmp_path / "b.toml")
