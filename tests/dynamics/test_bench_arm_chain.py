"""The bench arm's rigid-body dynamics (5.1) run on ``dynamics.chain`` (``bench_arm.arm_model``:
the built-in ``ax12-bench`` structure with a ``BenchParams``' numbers). Oracle: the projected
Newton-Euler (Kane) form on bench_arm's own kinematics (``link_frames``, ``jacobians``, which
share nothing with chain), ``M = sum_i m_i Jv_i^T Jv_i + Jw_i^T I_i Jw_i``, ``C dq = sum_i m_i
Jv_i^T (Jv_i_dot dq) + Jw_i^T (I_i (Jw_i_dot dq) + w_i x I_i w_i)``, ``G = dV/dq`` with
``V = g sum_i m_i z_i``; on the seed arm and on arms with other masses, inertias, lengths,
centres, offsets and gravity, float64, 1e-12 relative."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms.dynamics import bench_arm as ba
from jaxuvms.dynamics import chain

TOL = 1e-12


def _kane(params, q, dq):
    """``M``, ``C dq``, ``G`` of (5.1) in the Kane form (module docstring)."""
    def kinematics(x):
        jv, jw = ba.jacobians(params, x)
        rots = ba.link_frames(params, x)[0]
        return jv, jw, jnp.einsum("iab,ib,icb->iac", rots, params.link_inertia, rots)

    (jv, jw, inertia), (jv_dot, jw_dot, _) = jax.jvp(kinematics, (q,), (dq,))
    omega = jw @ dq
    moment = (jnp.einsum("iab,ib->ia", inertia, jw_dot @ dq)
              + jnp.cross(omega, jnp.einsum("iab,ib->ia", inertia, omega)))
    mass = (jnp.einsum("i,iaj,iak->jk", params.link_mass, jv, jv)
            + jnp.einsum("iaj,iab,ibk->jk", jw, inertia, jw))
    coriolis = (jnp.einsum("i,iaj,ia->j", params.link_mass, jv, jv_dot @ dq)
                + jnp.einsum("iaj,ia->j", jw, moment))
    gravity = jax.grad(lambda x: ba.potential_energy(params, x))(q)
    return mass, coriolis, gravity


@jax.jit
def _both(params, q, dq, tau, ddq):
    m_ref, c_ref, g_ref = _kane(params, q, dq)
    model = ba.arm_model(params)
    m, c, g = ba.dynamics_terms(params, q, dq)
    ours = (m, c, g, ba.gravity_torque(params, q), chain.forward_dynamics(model, q, dq, tau),
            ba.inverse_dynamics(params, q, dq, ddq))
    ref = (m_ref, c_ref, g_ref, g_ref, jnp.linalg.solve(m_ref, tau - c_ref - g_ref),
           m_ref @ ddq + c_ref + g_ref)
    return ours, ref


def _arms(rng):
    seed = ba.seed_bench()
    return {"seed": seed, "other": ba.updated(
        seed, link_mass=[0.07, 0.05, 0.04, 0.02], link_length=[0.1, 0.09, 0.12, 0.07],
        link_com=[0.05, 0.06, 0.1, 0.03], link_inertia=rng.uniform(1e-6, 3e-5, (4, 3)),
        zero_offset=[0.3, -0.2, 0.4, 0.1], gravity=9.7)}


@pytest.mark.parametrize("arm", ["seed", "other"])
def test_chain_dynamics_of_the_bench_arm_equal_the_kane_form(arm, rng):
    params = _arms(rng)[arm]
    names = ("M", "C dq", "G", "gravity_torque", "forward dynamics", "inverse dynamics")
    for _ in range(6):
        q = jnp.asarray(rng.uniform(-3.0, 3.0, 4))
        dq, tau = jnp.asarray(rng.normal(0.0, 3.0, 4)), jnp.asarray(rng.normal(0.0, 0.5, 4))
        ddq = jnp.asarray(rng.normal(0.0, 30.0, 4))
        for name, a, b in zip(names, *_both(params, q, dq, tau, ddq)):
            scale = float(np.max(np.abs(b)))
            np.testing.assert_allclose(a, b, rtol=0, atol=TOL * scale, err_msg=name)


def test_arm_model_tool_point_is_tip_position(rng):
    """The chain's tool point (NED) is ``tip_position`` (z up) turned by ``diag(1, -1, -1)``."""
    for params in _arms(rng).values():
        q = jnp.asarray(rng.uniform(-3.0, 3.0, 4))
        tool = chain.end_effector_position(ba.arm_model(params), q)
        np.testing.assert_allclose(np.diag([1.0, -1.0, -1.0]) @ np.asarray(tool),
                                   ba.tip_position(params, q), rtol=0, atol=1e-15)


def test_arm_model_is_traceable_and_differentiable(rng):
    """``arm_model`` of traced parameters: vmap over masses, grad of G with respect to them
    against G's linearity in the masses."""
    params = ba.seed_bench()
    q = jnp.asarray(rng.uniform(-1.0, 1.0, 4))
    grad = jax.jacfwd(lambda m: ba.gravity_torque(params.replace(link_mass=m), q))(
        params.link_mass)
    np.testing.assert_allclose(grad @ params.link_mass, ba.gravity_torque(params, q),
                               rtol=1e-12, atol=1e-15)
    masses = params.link_mass * jnp.asarray(rng.uniform(0.5, 1.5, (3, 4)))
    batch = jax.vmap(lambda m: ba.gravity_torque(params.replace(link_mass=m), q))(masses)
    for m, g in zip(masses, batch):
        np.testing.assert_allclose(g, ba.gravity_torque(params.replace(link_mass=m), q),
                                   rtol=1e-13, atol=1e-16)
