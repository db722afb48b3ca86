"""Property-based tests (issue 17 item 9) of ``updated`` and ``uvms_params``: any finite value in
range is accepted and round-trips; out of range, nan, inf, a wrong shape or something that is
not real numbers raises a ValueError whose message starts with the field's (argument's) name."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxuvms.dynamics import seed_uvms, updated, uvms_params
from jaxuvms.dynamics.params import _NON_NEGATIVE, _POSITIVE, FIELD_SHAPES, UVMS_ARGUMENTS

P = seed_uvms()
SETTINGS = settings(max_examples=60, deadline=None)
NOT_NUMBERS = st.sampled_from(["abc", None, True, 1j, {"a": 1}, [1.0, "x"], [[1.0, 2.0], [3.0]]])


def _sign(field):
    return "> 0" if field in _POSITIVE else ">= 0" if field in _NON_NEGATIVE else None


def _floats(shape, sign):
    low = {"> 0": 1e-3, ">= 0": 0.0, None: -1e3}[sign]
    return st.lists(st.floats(low, 1e3), min_size=int(np.prod(shape)),
                    max_size=int(np.prod(shape))).map(lambda v: np.reshape(v, shape))


def _rotation():
    quat = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
        lambda q: np.linalg.norm(q) > 0.1)

    def matrix(q):
        w, x, y, z = np.asarray(q) / np.linalg.norm(q)
        return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    return quat.map(matrix)


def _symmetric(n_bodies, n, low):
    """Diagonally dominant symmetric matrices: diagonal in [low, 100], off-diagonal below a
    tenth of the smallest diagonal entry (positive definite when low > 0, else PSD-diagonal)."""
    diag = _floats((n_bodies, n), ">= 0").map(lambda d: low + np.clip(d, 0, 100))

    def build(d, off):
        off = np.triu(off, 1) * (0.1 / n) * d.min(axis=-1, keepdims=True)[..., None] / 1e3
        return np.einsum("bi,ij->bij", d, np.eye(n)) + off + np.swapaxes(off, -1, -2)
    return st.tuples(diag, _floats((n_bodies, n, n), None)).map(lambda a: build(*a))


def valid_field_value(field):
    shape = FIELD_SHAPES[field]
    if field == "inertia":
        return _symmetric(shape[0], 3, 0.01)
    if field == "added_mass":
        return _symmetric(shape[0], 6, 0.0)
    if field == "base_rotation":
        return _rotation()
    return _floats(shape, _sign(field))


@st.composite
def field_and_value(draw):
    field = draw(st.sampled_from(sorted(FIELD_SHAPES)))
    return field, draw(valid_field_value(field))


@SETTINGS
@given(field_and_value())
def test_updated_accepts_finite_values_in_range_and_round_trips(case):
    field, value = case
    q = updated(P, **{field: value})
    np.testing.assert_array_equal(np.asarray(getattr(q, field)), value)
    for other in FIELD_SHAPES:
        if other != field:
            assert getattr(q, other) is getattr(P, other)


def _out_of_range(draw, name, value, sign):
    """``value`` made invalid in one entry (or, for the matrix fields, as a whole)."""
    if name == "inertia":
        return -value
    if name == "base_rotation":
        return value * draw(st.sampled_from([0.5, 2.0, -1.0]))
    value = np.array(value, dtype=np.float64)
    if name == "added_mass":  # a negative diagonal entry: not positive semidefinite
        b, i = draw(st.integers(0, value.shape[0] - 1)), draw(st.integers(0, 5))
        value[b, i, i] = -draw(st.floats(0.01, 100))
        return value
    flat = value.ravel()
    flat[draw(st.integers(0, flat.size - 1))] = -draw(
        st.floats(0.0 if sign == "> 0" else 1e-3, 1e3))
    return flat.reshape(value.shape)


def _wrong_shape(draw, value):
    shape = np.shape(value)
    if draw(st.booleans()):
        return np.asarray(value)[..., :-1] if shape[-1] > 1 else np.asarray(value)[..., 0]
    return np.concatenate([np.asarray(value), np.asarray(value)[..., :1]], axis=-1)


@st.composite
def bad_case(draw, names, shapes, signs, valid):
    """(name, invalid value) of one of ``names``: non-finite, out of range, wrong shape, or
    not real numbers."""
    name = draw(st.sampled_from(names))
    value = np.array(draw(valid(name)), dtype=np.float64)
    kinds = ["nonfinite", "not numbers"]
    if signs(name) is not None or name in ("inertia", "added_mass", "base_rotation"):
        kinds.append("range")
    if shapes[name] != ():
        kinds.append("shape")
    kind = draw(st.sampled_from(kinds))
    if kind == "nonfinite":
        flat = value.ravel()
        flat[draw(st.integers(0, flat.size - 1))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        return name, flat.reshape(value.shape)
    if kind == "range":
        return name, _out_of_range(draw, name, value, signs(name))
    if kind == "shape":
        return name, _wrong_shape(draw, value)
    return name, draw(NOT_NUMBERS)


@SETTINGS
@given(bad_case(sorted(FIELD_SHAPES), FIELD_SHAPES, _sign, valid_field_value))
def test_updated_refuses_bad_values_naming_the_field(case):
    field, value = case
    try:
        updated(P, **{field: value})
    except ValueError as exc:
        assert str(exc).startswith(f"{field}:"), str(exc)
    else:
        raise AssertionError(f"{field}={value!r} was accepted")


ARG_SHAPES = {name: shape for name, (shape, _) in UVMS_ARGUMENTS.items()}


def valid_argument(name):
    if name == "base_rotation":
        return _rotation()
    shape, sign = UVMS_ARGUMENTS[name]
    return _floats(shape, sign)


# Where each argument of ``uvms_params`` lands in the parameters.
LANDS = {
    "vehicle_mass": lambda p: p.mass[0],
    "vehicle_inertia": lambda p: np.diag(p.inertia[0]),
    "vehicle_volume": lambda p: p.volume[0],
    "vehicle_added_mass": lambda p: np.diag(p.added_mass[0]),
    "link_mass": lambda p: p.mass[1:],
    "link_inertia": lambda p: np.stack([np.diag(m) for m in np.asarray(p.inertia[1:])]),
    "link_volume": lambda p: p.volume[1:],
    "buoyancy_offset": lambda p: p.buoyancy_offset,
}


@st.composite
def argument_and_value(draw):
    name = draw(st.sampled_from(sorted(UVMS_ARGUMENTS)))
    return name, draw(valid_argument(name))


@SETTINGS
@given(argument_and_value())
def test_uvms_params_accepts_finite_arguments_in_range_and_round_trips(case):
    name, value = case
    p = uvms_params(**{name: value})
    got = LANDS.get(name, lambda q: getattr(q, name))(p)
    np.testing.assert_allclose(np.asarray(got), value, rtol=1e-15, atol=0)


@SETTINGS
@given(bad_case(sorted(UVMS_ARGUMENTS), ARG_SHAPES, lambda n: UVMS_ARGUMENTS[n][1],
                valid_argument))
def test_uvms_params_refuses_bad_arguments_naming_them(case):
    name, value = case
    try:
        uvms_params(**{name: value})
    except ValueError as exc:
        assert str(exc).startswith(f"{name}:"), str(exc)
    else:
        raise AssertionError(f"{name}={value!r} was accepted")
