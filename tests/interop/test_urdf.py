"""URDF import (jaxuvms.interop.urdf) on a URDF written by others (the Reach Alpha 5) and on
UUV Simulator's plugin tags; oracles: Pinocchio on the same file, the file's own numbers,
kinetic energy for a merged link's added mass."""

import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.dynamics import chain
from jaxuvms.dynamics import model_io as io
from jaxuvms.interop.urdf import load_urdf

pin = pytest.importorskip("pinocchio")

DATA = Path(__file__).parent.parent / "data"
ALPHA = DATA / "reach_alpha_5.urdf"
SIDECAR = DATA / "reach_alpha_5_sidecar.toml"
UUV = DATA / "uuv_tags_vehicle.urdf"
FLIP = np.diag([1.0, -1.0, -1.0])


def test_alpha5_joints_axes_masses():
    model = load_urdf(ALPHA)
    s, p = model
    assert s.base == "fixed" and s.n_dof == 5
    assert [(j.name, j.kind, j.axis) for j in s.joints] == [
        ("axis_e", "revolute", (0.0, 0.0, 1.0)), ("axis_d", "revolute", (0.0, 1.0, 0.0)),
        ("axis_c", "revolute", (0.0, 1.0, 0.0)), ("axis_b", "revolute", (0.0, 0.0, -1.0)),
        ("axis_a", "prismatic", (0.0, 0.0, 1.0))]
    assert s.bodies == ("base_link", "m2_1_1_link", "m2_link", "m2_1_3_link", "m1_link",
                        "push_rod")
    # rs1_124_link (0.0001 kg) hangs on m1_link by a fixed joint: merged
    np.testing.assert_allclose(p.mass, [0.0, 0.194, 0.429, 0.115, 0.2001, 0.0001], rtol=1e-14)
    np.testing.assert_allclose(p.com[2], [-0.02, 0.0, -0.0725], rtol=1e-14)
    # axis E on the root: the mount (fixed) and its own origin composed, then turned to NED
    np.testing.assert_allclose(p.joint_position[0], FLIP @ [0.1614, 0.004, 0.0225 + 0.014],
                               rtol=1e-14)
    np.testing.assert_allclose(p.joint_rotation[0], FLIP, atol=0)


def _random_q(rng, n):
    return rng.uniform(-np.pi, np.pi, n)


def _pinocchio_fixed(z_up):
    """Pinocchio's fixed-base model of the URDF; its gravity -z (z_up) or +z (as jaxuvms's)."""
    ref = pin.buildModelFromUrdf(str(ALPHA))
    if not z_up:
        ref.gravity.linear = np.array([0.0, 0.0, 9.81])
    return ref, ref.createData()


def _symmetric(upper):
    return np.triu(upper) + np.triu(upper, 1).T


@pytest.mark.parametrize("z_up", [True, False])
def test_fixed_base_mass_matrix_equals_pinocchio(z_up):
    """M of the imported arm equals Pinocchio's crba on the same URDF to 1e-9."""
    model = load_urdf(ALPHA, z_up=z_up)
    ref, data = _pinocchio_fixed(z_up)
    q = _random_q(np.random.default_rng(1), (3, 5))
    ours = jax.jit(jax.vmap(chain.mass_matrix, in_axes=(None, 0)))(model, jnp.asarray(q))
    for k in range(3):
        np.testing.assert_allclose(ours[k], _symmetric(pin.crba(ref, data, q[k])), atol=1e-9,
                                   rtol=0)


@pytest.mark.slow  # compiling the bias forces of a 5-joint chain: ~10-20 s on 2 loaded cores
@pytest.mark.parametrize("z_up", [True, False])
def test_fixed_base_gravity_equals_pinocchio(z_up):
    """In air, the bias forces at rest (the generalised gravity) equal Pinocchio's to 1e-9;
    with z_up the root turned by Rx(pi) makes jaxuvms's +z gravity Pinocchio's -z."""
    model = load_urdf(ALPHA, z_up=z_up)
    ref, data = _pinocchio_fixed(z_up)
    q = _random_q(np.random.default_rng(1), (3, 5))
    ours = jax.jit(jax.vmap(lambda m, x: chain.bias_forces(m, x, jnp.zeros(5)),
                            in_axes=(None, 0)))(model, jnp.asarray(q))
    for k in range(3):
        np.testing.assert_allclose(ours[k], pin.computeGeneralizedGravity(ref, data, q[k]),
                                   atol=1e-9, rtol=0)


def test_floating_base_mass_matrix_equals_pinocchio():
    """Floating: the root link as the vehicle. jaxuvms's body axes are the URDF's turned by
    Rx(pi), so its M is ``T^T M_pin T`` with ``T = diag(Rx(pi), Rx(pi), I)``."""
    model = load_urdf(ALPHA, base="floating")
    ref = pin.buildModelFromUrdf(str(ALPHA), pin.JointModelFreeFlyer())
    data = ref.createData()
    rng = np.random.default_rng(2)
    zeta = np.concatenate([rng.uniform(-0.5, 0.5, 6), _random_q(rng, 5)])
    t = np.eye(11)
    t[:3, :3] = t[3:6, 3:6] = FLIP
    q_pin = pin.neutral(ref)
    q_pin[7:] = zeta[6:]
    m_ref = _symmetric(pin.crba(ref, data, q_pin))
    ours = jax.jit(chain.mass_matrix)(model, jnp.asarray(zeta))
    np.testing.assert_allclose(ours, t.T @ m_ref @ t, atol=1e-9, rtol=0)


def test_bluerov2_alpha5_arm_is_the_urdf():
    """The built-in bluerov2-alpha5's arm: each link's mass, centre of mass and inertia are the
    URDF's ``<inertial>`` (read here with ElementTree), its joint placements beyond the mount
    and axes those the importer reads from the same file."""
    builtin, imported = io.load("bluerov2-alpha5"), load_urdf(ALPHA)
    links = {e.get("name"): e.find("inertial") for e in ET.parse(ALPHA).getroot()
             .findall("link")}
    for name in ("m2_1_1_link", "m2_link", "m2_1_3_link", "m1_link"):
        i, inertial = builtin.structure.body_index(name), links[name]
        assert float(builtin.params.mass[i]) == float(inertial.find("mass").get("value"))
        np.testing.assert_array_equal(
            builtin.params.com[i], [float(v) for v in inertial.find("origin").get("xyz").split()])
        moments = inertial.find("inertia")
        np.testing.assert_array_equal(np.diag(builtin.params.inertia[i]),
                                      [float(moments.get(k)) for k in ("ixx", "iyy", "izz")])
    for j in range(1, 4):
        np.testing.assert_allclose(builtin.params.joint_position[j],
                                   imported.params.joint_position[j], atol=1e-15)
        np.testing.assert_allclose(builtin.params.joint_rotation[j],
                                   imported.params.joint_rotation[j], atol=1e-15)
        assert builtin.structure.joints[j].axis == imported.structure.joints[j].axis


def test_sidecar_hydrodynamics_arrive_in_their_bodies():
    model = load_urdf(ALPHA, SIDECAR)
    s, p = model
    assert (s.name, s.base) == ("alpha5-in-water", "floating")
    assert s.hydro == ("none", "none", "cylinder", "none", "coefficients", "none")
    assert float(p.rho) == 1000.0
    np.testing.assert_array_equal(p.current, [0.1, 0.0, 0.0])
    i = s.body_index("m2_link")
    assert float(p.cylinder_length[i]) == 0.145 and float(p.drag_width[i]) == 0.04
    np.testing.assert_array_equal(p.cylinder_centre[i], [-0.02, 0.0, -0.0725])
    # m1_link's body: its own entries plus rs1_124_link's, moved 0.09975 m along z
    b = s.body_index("m1_link")
    offset = np.array([0.0, 0.0, 0.09975])
    np.testing.assert_allclose(p.volume[b], 1.2566e-4 + 1.0e-4, rtol=1e-14)
    np.testing.assert_allclose(p.cob[b], (1.2566e-4 * np.array([0, 0, 0.05]) + 1.0e-4
                                          * (np.array([0, 0, 0.05]) + offset)) / 2.2566e-4,
                               rtol=1e-12)
    np.testing.assert_array_equal(p.linear_damping[b], [0.5, 0.5, 0.1, 0.01, 0.01, 0.001])
    own = np.diag([0.13, 0.13, 0.02, 1e-4, 1e-4, 0.0])
    merged = np.diag([0.1, 0.1, 0.02, 1e-4, 1e-4, 0.0])
    rng = np.random.default_rng(4)
    for _ in range(3):  # kinetic energy of the merged link's added mass, twist moved to it
        nu = rng.normal(size=6)
        nu_link = np.concatenate([nu[:3] + np.cross(nu[3:], offset), nu[3:]])
        np.testing.assert_allclose(nu @ (np.asarray(p.added_mass[b]) - own) @ nu,
                                   nu_link @ merged @ nu_link, rtol=1e-12)


def test_uuv_plugin_tags():
    """UUV Simulator's tags: density, volumes (a neutrally buoyant link: mass / rho), centres of
    buoyancy, full added mass, 6- and 36-number damping as magnitudes; the root turned to NED."""
    model = load_urdf(UUV, base="floating")
    s, p = model
    assert s.bodies == ("base_link", "arm_link") and s.hydro == ("coefficients",) * 2
    assert float(p.rho) == 1028.0
    np.testing.assert_allclose(p.volume, [0.0118 + 0.0004, 1.2 / 1028.0], rtol=1e-14)
    cob_up = (0.0118 * np.array([0, 0, 0.02]) + 0.0004 * np.array([0.2, 0, 0.05])) / 0.0122
    np.testing.assert_allclose(p.cob[0], FLIP @ cob_up, rtol=1e-12)
    np.testing.assert_array_equal(p.cob[1], [0.1, 0.0, 0.0])
    added_up = np.array([[6.4, 0, 0.1, 0, 0.2, 0], [0, 7.1, 0, -0.1, 0, 0],
                         [0.1, 0, 18.7, 0, 0, 0], [0, -0.1, 0, 0.19, 0, 0],
                         [0.2, 0, 0, 0, 0.14, 0], [0, 0, 0, 0, 0, 0.22]])
    six = np.kron(np.eye(2), FLIP)
    np.testing.assert_allclose(p.added_mass[0], six @ added_up @ six, atol=1e-15)
    np.testing.assert_array_equal(p.linear_damping[0], [13.7, 10.0, 33.0, 1.0, 0.8, 1.2])
    np.testing.assert_array_equal(p.quadratic_damping[0], [141.0, 217.0, 190.0, 1.19, 0.47, 1.5])
    np.testing.assert_array_equal(p.quadratic_damping[1], [3.0, 6.0, 6.0, 0.03, 0.05, 0.05])
    np.testing.assert_allclose(p.mass, [12.5, 1.2], rtol=1e-14)  # camera_link merged
    np.testing.assert_allclose(p.joint_position[0], [0.25, 0.0, 0.1], rtol=1e-14)


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_sidecar_errors_name_the_entry(tmp_path):
    bad = _write(tmp_path, "s.toml", '[[bodies]]\nname = "m2_link"\nmass = 1.0\n')
    with pytest.raises(io.ModelFileError, match=r"bodies\[0\]\.mass: comes from the URDF"):
        load_urdf(ALPHA, bad)
    bad = _write(tmp_path, "s.toml", '[[bodies]]\nname = "elbow"\nvolume = 1e-4\n'
                                     'cob = [0.0, 0.0, 0.0]\n')
    with pytest.raises(io.ModelFileError, match=r"bodies\[0\]\.name: no link 'elbow'"):
        load_urdf(ALPHA, bad)
    bad = _write(tmp_path, "s.toml", '[[bodies]]\nname = "m2_link"\nvolume = -1e-4\n'
                                     'cob = [0.0, 0.0, 0.0]\n')
    with pytest.raises(io.ModelFileError, match=r"link 'm2_link'\.volume: must be >= 0"):
        load_urdf(ALPHA, bad)


def test_uuv_positive_damping_and_unmodelled_tags_are_refused(tmp_path):
    text = UUV.read_text()
    bad = _write(tmp_path, "a.urdf", text.replace("-13.7 -10.0", "13.7 -10.0"))
    with pytest.raises(io.ModelFileError, match="negative derivatives"):
        load_urdf(bad)
    bad = _write(tmp_path, "b.urdf", text.replace("<type>fossen</type>", "<type>sphere</type>",
                                                  1))
    with pytest.raises(io.ModelFileError, match="type 'sphere' is not read"):
        load_urdf(bad)
    bad = _write(tmp_path, "c.urdf", text.replace(
        "<volume>0.0004</volume>", "<volume>0.0004</volume><scaling_damping>2</scaling_damping>"))
    with pytest.raises(io.ModelFileError, match="scaling_damping.*not modelled"):
        load_urdf(bad)


def test_missing_pinocchio_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pinocchio", None)
    with pytest.raises(ImportError, match=r"pip install jaxuvms\[urdf\]"):
        load_urdf(ALPHA)


def test_sidecar_tool_point_is_the_last_links_point(tmp_path):
    """Without a sidecar the tool is the last body's origin; a sidecar's ``[tool] position``
    is a point of the last link (Alpha 5: push_rod on the prismatic axis_a): the tool's
    inertial position equals Pinocchio's placement of that point on the same URDF."""
    assert np.array_equal(load_urdf(ALPHA).params.tool_position, np.zeros(3))
    side = _write(tmp_path, "t.toml", "[tool]\nposition = [0.0, 0.0, 0.1]\n")
    model = load_urdf(ALPHA, side, z_up=False)
    assert model.structure.bodies[-1] == "push_rod"
    np.testing.assert_array_equal(model.params.tool_position, [0.0, 0.0, 0.1])
    pm = pin.buildModelFromUrdf(str(ALPHA))
    data = pm.createData()
    q = np.array([0.3, -0.4, 0.5, 0.2, 0.01])
    pin.forwardKinematics(pm, data, q)
    expected = data.oMi[pm.njoints - 1].act(np.array([0.0, 0.0, 0.1]))
    np.testing.assert_allclose(chain.end_effector_position(model, jnp.asarray(q)), expected,
                               atol=1e-12)
    bad = _write(tmp_path, "b.toml", "[tool]\nposition = [0.0, 1e3, 0.0]\n")
    with pytest.raises(io.ModelFileError, match=r"tool\.position: must lie within 100 m"):
        load_urdf(ALPHA, bad)
    bad = _write(tmp_path, "c.toml", "[tool]\nposition = [0.0, 0.1]\n")
    with pytest.raises(io.ModelFileError, match=r"tool\.position: expected 3 real numbers"):
        load_urdf(ALPHA, bad)
