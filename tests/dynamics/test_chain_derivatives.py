"""The derivative rule of the generic forward dynamics (``chain``'s ``d xi_dot = M^-1 (d tau -
dID)``) against plain autodiff of ``M^-1 (tau + J^T f_ee - h)`` built from the public
``chain.mass_matrix``, ``chain.bias_forces`` and ``chain.end_effector_jacobian`` (no custom
rule on that path), forward and reverse mode, in every argument: parameters, ``zeta``, ``xi``,
``tau`` and the tool force; and ``scalar.runtime_one`` a constant to autodiff."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.dynamics import chain
from jaxuvms.dynamics import scalar as sc
from jaxuvms.dynamics.model import Model, seed_model
from jaxuvms.dynamics.model_io import load
from tests.dynamics.test_chain_models import random_model, random_state

REL = 1e-8


def _reference(model, zeta, xi, tau, f_ee):
    mass = chain.mass_matrix(model, zeta)
    rhs = tau + chain.end_effector_jacobian(model, zeta).T @ f_ee - chain.bias_forces(
        model, zeta, xi)
    return jnp.linalg.solve(mass, rhs)


def _models():
    seed = seed_model()
    current = Model(seed.structure, seed.params.replace(current=jnp.asarray([0.2, -0.1, 0.05])))
    rng = np.random.default_rng(7)
    return {"seed-in-current": current, "ax12-bench": load("ax12-bench"),
            "random-tree-in-water": random_model(rng, 4, water=True, tree=True)}


MODELS = _models()
# the default suite checks the floating seed model in water and current, forward mode; the
# other models and reverse mode compile for tens of seconds each (slow)
SLOW = pytest.mark.slow
FORWARD_CASES = ["seed-in-current"] + [pytest.param(n, marks=SLOW) for n in list(MODELS)[1:]]


SYMMETRIC = ("inertia", "added_mass")  # symmetric fields: only the symmetric part of a gradient


def _param_direction(name, a, rng):
    """A random tangent of parameter field ``name`` (value ``a``) that keeps it valid:
    symmetric for an inertia, ``R S(w)`` for a joint rotation ``R``."""
    a = np.asarray(a)
    if name == "joint_rotation":
        w = rng.normal(size=a.shape[:-1])
        sk = np.zeros(a.shape)
        sk[..., 0, 1], sk[..., 0, 2], sk[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
        return jnp.asarray(a @ (sk - np.swapaxes(sk, -1, -2)) * 1e-2)
    d = rng.normal(size=a.shape) * 1e-2 * (np.abs(a) + 1e-2)
    if name in SYMMETRIC:
        d = d + np.swapaxes(d, -1, -2)
    return jnp.asarray(d)


def _directions(model, rng):
    """Random tangents of every argument (the parameters: every field)."""
    n = model.structure.n_dof
    params = model.params.replace(**{
        name: _param_direction(name, getattr(model.params, name), rng)
        for name in model.params.__dataclass_fields__})
    return (Model(model.structure, params),) + tuple(
        jnp.asarray(rng.normal(size=k)) for k in (n, n, n, 3))


def _primals(model, rng):
    zeta, xi, tau = (jnp.asarray(v) for v in random_state(rng, model.structure, 0.5))
    return model, zeta, xi, tau, jnp.asarray(rng.normal(size=3) * 5.0)


def _close(ours, ref):
    ref = np.asarray(ref)
    np.testing.assert_allclose(ours, ref, atol=REL * max(1.0, np.abs(ref).max()), rtol=0)


@jax.jit
def _forward_jvps(primals, tangents):
    ours = jax.jvp(chain.forward_dynamics, primals, tangents)
    ref = jax.jvp(_reference, primals, tangents)
    return ours, ref


@jax.jit
def _reverse(primals, weights, directions):
    """Both gradients of ``weights . xi_dot``: in ``zeta``, ``xi``, ``tau``, ``f_ee`` whole, in
    the parameters along ``directions`` (a symmetric field's gradient is defined up to its
    antisymmetric part, a rotation's up to its normal part)."""
    def grads(f):
        g = jax.grad(lambda *args: weights @ f(*args), tuple(range(5)))(*primals)
        along = sum(jnp.vdot(a, b) for a, b in zip(jax.tree_util.tree_leaves(g[0].params),
                                                    jax.tree_util.tree_leaves(
                                                        directions[0].params)))
        return (along,) + g[1:]

    return grads(chain.forward_dynamics), grads(_reference)


@pytest.mark.parametrize("name", FORWARD_CASES)
def test_forward_mode_rule_equals_autodiff_of_the_solve(name, rng):
    model = MODELS[name]
    primals = _primals(model, rng)
    (val, tan), (val_ref, tan_ref) = _forward_jvps(primals, _directions(model, rng))
    _close(val, val_ref)
    _close(tan, tan_ref)
    assert np.abs(np.asarray(tan)).max() > 1e-3  # a real perturbation


@SLOW
@pytest.mark.parametrize("name", list(MODELS))
def test_reverse_mode_rule_equals_autodiff_of_the_solve(name, rng):
    model = MODELS[name]
    primals = _primals(model, rng)
    ours, ref = _reverse(primals, jnp.asarray(rng.normal(size=model.structure.n_dof)),
                         _directions(model, rng))
    for g, r in zip(ours, ref):
        _close(g, r)


def test_runtime_one_is_one_and_a_constant_to_autodiff():
    zeta = jnp.asarray([0.3, -0.2])
    assert sc.runtime_one(zeta) == 1.0
    grad = jax.grad(lambda z: sc.materialize(z[1] * z[0], sc.runtime_one(z), "t"))(zeta)
    np.testing.assert_array_equal(grad, [-0.2, 0.3])
    _, linear = jax.linearize(sc.runtime_one, zeta)
    assert not jax.make_jaxpr(linear)(zeta).eqns  # its tangent: a constant 0, no operation
