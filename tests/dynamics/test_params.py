import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.dynamics import (
    cylinder_added_mass,
    rigid_body_only,
    seed_uvms,
    sphere_added_mass,
    updated,
    uvms_params,
)

# Table 3.2, links 1-3 (rounded as printed).
TABLE_3_2_LINKS = [
    [0.589, 0.589, 0.5, 0.0044, 0.0044, 0.0],
    [1.0, 0.7854, 0.7854, 0.0, 0.0105, 0.0105],
    [1.0, 0.7854, 0.7854, 0.0, 0.0105, 0.0105],
]


def test_link_added_mass_from_strip_theory_reproduces_table_3_2():
    p = seed_uvms()
    for i, row in enumerate(TABLE_3_2_LINKS):
        diag = np.diag(np.asarray(p.added_mass[i + 1]))
        np.testing.assert_allclose(diag, row, atol=6e-5, rtol=1e-3)
        off = np.asarray(p.added_mass[i + 1]) - np.diag(diag)
        assert np.all(off == 0)


def test_changing_a_link_changes_its_added_mass_consistently():
    p = uvms_params(link_length=(0.3, 0.8, 0.4))
    a = np.diag(np.asarray(p.added_mass[2]))
    # pi rho r^2 L across, (1/12) pi rho r^2 L^3 about the transverse axes
    assert a[1] == pytest.approx(np.pi * 1000 * 0.025**2 * 0.8)
    assert a[4] == pytest.approx(np.pi * 1000 * 0.025**2 * 0.8**3 / 12)
    assert float(p.volume[2]) == pytest.approx(np.pi * 0.025**2 * 0.8)


def test_cylinder_added_mass_axis_placement():
    a = np.diag(np.asarray(cylinder_added_mass(5.0, 0.025, 0.3, 1000.0, axis=2)))
    assert a[2] == pytest.approx(0.5) and a[5] == 0.0 and a[0] == pytest.approx(a[1])


def test_sphere_added_mass_is_half_displaced_mass():
    r, rho = 0.3, 1025.0
    volume = 4 / 3 * np.pi * r**3
    a = np.diag(np.asarray(sphere_added_mass(r, rho)))
    np.testing.assert_allclose(a[:3], 0.5 * rho * volume, rtol=1e-12)
    assert a[:3][0] == pytest.approx(57.9624, abs=1e-4)  # reference note 4.1
    np.testing.assert_array_equal(a[3:], 0.0)


def test_seed_values_match_tables_3_1_and_3_2():
    p = seed_uvms()
    np.testing.assert_allclose(p.mass, [200, 5, 10, 10])
    np.testing.assert_allclose(p.volume, [0.1885, 5.89e-4, 7.854e-4, 7.854e-4], rtol=1e-3)
    np.testing.assert_allclose(np.diag(np.asarray(p.added_mass[0])),
                               [38.633, 72.54, 38.633, 0.579, 0, 0.579])
    np.testing.assert_allclose(np.diagonal(np.asarray(p.inertia), axis1=1, axis2=2),
                               [[13.6, 7.2, 13.6], [0.0407, 0.0407, 0.0063],
                                [0.0093, 0.1047, 0.1047], [0.0093, 0.1047, 0.1047]])
    np.testing.assert_allclose(p.base_position, [0, 0, -0.4])
    net = float(jnp.sum(p.mass - p.rho * p.volume) * p.gravity)
    assert net == pytest.approx(337.0, abs=0.5)


def test_rigid_body_only_removes_the_water():
    p = rigid_body_only(seed_uvms())
    for name in ("added_mass", "volume", "linear_damping", "quadratic_damping",
                 "drag_coefficient", "current"):
        assert np.all(np.asarray(getattr(p, name)) == 0), name
    assert float(p.rho) == 0.0
    np.testing.assert_allclose(p.mass, seed_uvms().mass)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"link_mass": (5.0, -1.0, 10.0)}, "link_mass"),
        ({"vehicle_mass": 0.0}, "vehicle_mass"),
        ({"vehicle_volume": -0.1}, "vehicle_volume"),
        ({"vehicle_inertia": (13.6, -7.2, 13.6)}, "vehicle_inertia"),
        ({"vehicle_added_mass": (1, 1, 1, -5, 0, 0)}, "vehicle_added_mass"),
        ({"linear_damping": (20, 7, 20, 10, np.nan, 10)}, "linear_damping"),
        ({"rho": -1.0}, "rho"),
        ({"current": (0.0, np.inf, 0.0)}, "current"),
        ({"base_rotation": np.diag([1.0, 1.0, -1.0])}, "base_rotation"),
        ({"link_length": (0.3, 0.4)}, "link_length"),
    ],
)
def test_bad_parameters_raise_naming_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field}:"):
        uvms_params(**kwargs)


def test_updated_validates_and_rejects_unknown_fields():
    p = seed_uvms()
    with pytest.raises(ValueError, match="^inertia:"):
        updated(p, inertia=-np.asarray(p.inertia))
    with pytest.raises(ValueError, match="unknown"):
        updated(p, masses=p.mass)
    q = updated(p, current=[0.2, 0.0, 0.0])
    np.testing.assert_allclose(q.current, [0.2, 0, 0])


def test_batched_parameters_validate_and_mismatched_batches_do_not():
    p = seed_uvms()
    batched = p.replace(mass=jnp.tile(p.mass, (5, 1)), volume=jnp.tile(p.volume, (5, 1)))
    from jaxuvms.dynamics import validate
    validate(batched)
    with pytest.raises(ValueError, match="batch shape"):
        validate(batched.replace(volume=jnp.tile(p.volume, (4, 1))))


def test_float32_and_float64_construction():
    assert seed_uvms(dtype=jnp.float32).mass.dtype == jnp.float32
    assert seed_uvms(dtype=jnp.float64).mass.dtype == jnp.float64
    with pytest.raises(ValueError, match="^dtype:"):
        seed_uvms(dtype=jnp.int32)
