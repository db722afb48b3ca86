"""The controllers' nominal-model products on the seed's ``UVMSParams`` (``chain.nominal_torque``
on ``as_model(p)``: RNEA in scalar form with two velocities; ``model_terms``' closed-form
``J_I^b``) against the Jacobian reference path: ``M a + C y + D + G + H_c`` from
``mass_matrix``, ``coriolis_matrix``, ``damping``, ``restoring`` and ``current_forces``;
``J_I^b v`` and its rate from ``velocity_transform`` and ``jax.jvp``. Float64, 1e-12 relative,
on the parameter set of test_seed_path (current, buoyancy offsets, full added mass, tilted
base)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.dynamics import (
    coriolis_matrix,
    damping,
    inverse_dynamics,
    mass_matrix,
    restoring,
    velocity_transform,
)
from jaxuvms.control import model_terms
from jaxuvms.dynamics import chain
from jaxuvms.dynamics.body_terms import generalized_torque
from jaxuvms.dynamics.dynamics import current_forces
from jaxuvms.dynamics.model import as_model
from tests.conftest import random_state
from tests.dynamics.test_seed_path import _general_params

TOL = 1e-12


def _torque(p, zeta, xi, y, a):
    """The seed's nominal torque as the controllers evaluate it."""
    return chain.nominal_torque(as_model(p), zeta, xi, y, a)


def _reference_torque(p, zeta, xi, y, a):
    return (mass_matrix(p, zeta) @ a + coriolis_matrix(p, zeta, xi) @ y + damping(p, zeta, xi)
            + restoring(p, zeta) + current_forces(p, zeta, xi))


def _case(rng):
    zeta, xi = map(jnp.asarray, random_state(rng))
    return zeta, xi, jnp.asarray(rng.normal(size=9)), jnp.asarray(rng.normal(size=9))


def _close(a, b, tol=TOL):
    scale = max(float(jnp.max(jnp.abs(b))), 1.0)
    np.testing.assert_allclose(a, b, rtol=0, atol=tol * scale)


def test_nominal_torque_matches_jacobian_path(rng):
    p = _general_params(rng)
    for _ in range(4):
        zeta, xi, y, a = _case(rng)
        _close(_torque(p, zeta, xi, y, a), _reference_torque(p, zeta, xi, y, a))


def test_generalized_torque_matches_matrix_form(rng):
    """``body_terms.generalized_torque`` (matrix-vector form, the derivative rules' path)."""
    p = _general_params(rng)
    for _ in range(4):
        zeta, xi, y, a = _case(rng)
        _close(generalized_torque(p, zeta, xi, y, a), _reference_torque(p, zeta, xi, y, a))


def test_nominal_torque_with_y_xi_is_inverse_dynamics(rng):
    p = _general_params(rng)
    zeta, xi, _, a = _case(rng)
    _close(_torque(p, zeta, xi, xi, a), inverse_dynamics(p, zeta, xi, a))


def test_nominal_torque_at_rest_without_current_is_restoring(rng):
    """Independent of the reference's C: at rest, in still water, only G remains."""
    p = _general_params(rng).replace(current=jnp.zeros(3))
    zeta, _, _, _ = _case(rng)
    z = jnp.zeros(9)
    _close(_torque(p, zeta, z, z, z), restoring(p, zeta))


def _symmetric_tangent(p, rng):
    """A random tangent of every parameter field, symmetric where the field is an inertia (the
    two paths agree on symmetric inertias only) and ``R S(w)`` for
    the base rotation (the two paths agree on rotations, not on arbitrary 3x3 matrices)."""
    def draw(name, x):
        t = rng.normal(size=x.shape)
        if name in ("inertia", "added_mass"):
            t = t + np.swapaxes(t, -1, -2)
        if name == "base_rotation":
            t = np.asarray(x) @ (t - t.T)
        return jnp.asarray(t, x.dtype)
    return p.replace(**{n: draw(n, getattr(p, n)) for n in p.__dataclass_fields__})


def test_nominal_torque_derivatives_match_jacobian_path(rng):
    """Forward mode in every argument and parameter field, reverse mode in the state."""
    p = _general_params(rng)
    zeta, xi, y, a = _case(rng)
    args = (p, zeta, xi, y, a)
    tangents = (_symmetric_tangent(p, rng),) + tuple(
        jnp.asarray(rng.normal(size=9)) for _ in range(4))
    _, fast = jax.jvp(_torque, args, tangents)
    _, ref = jax.jvp(_reference_torque, args, tangents)
    _close(fast, ref, 1e-10)
    w = jnp.asarray(rng.normal(size=9))
    g_fast = jax.grad(lambda *x: w @ _torque(p, *x), argnums=(0, 1, 2, 3))(
        *args[1:])
    g_ref = jax.grad(lambda *x: w @ _reference_torque(p, *x), argnums=(0, 1, 2, 3))(*args[1:])
    for f, r in zip(g_fast, g_ref):
        _close(f, r, 1e-10)


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_nominal_torque_vmaps_in_both_precisions(rng, dtype):
    p = _general_params(rng)
    cases = [_case(rng) for _ in range(5)]
    batch = [jnp.stack([c[k] for c in cases]) for k in range(4)]
    p_t = jax.tree_util.tree_map(lambda x: x.astype(dtype), p)
    out = jax.vmap(_torque, in_axes=(None, 0, 0, 0, 0))(
        p_t, *(b.astype(dtype) for b in batch))
    assert out.dtype == dtype
    ref = jnp.stack([_reference_torque(p, *c) for c in cases])
    tol = TOL if dtype == jnp.float64 else 1e-5
    _close(out, ref, tol)


def test_velocity_transform_products_match_matrix_and_jvp(rng):
    for _ in range(4):
        zeta, _, zeta_dot, v = _case(rng)
        jac, jac_dot = jax.jvp(velocity_transform, (zeta,), (zeta_dot,))
        p = _general_params(rng)
        _close(model_terms.velocity_transform_times(p, zeta, v), jac @ v)
        _close(model_terms.velocity_transform_rate_times(p, zeta, zeta_dot, v), jac_dot @ v)
