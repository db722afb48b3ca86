"""The end-effector of any model (``chain.end_effector_position``, ``end_effector_jacobian``,
``end_effector_jacobian_dot_xi``, ``f_ee`` in the dynamics) against independent oracles:
the seed's own kinematics and dynamics on ``seed_model()``; Pinocchio's frame placement, frame
Jacobian, classical frame acceleration and ``aba`` with an external force on random chains and
trees; the derivative of the position along the coordinate rates (2.11); and the time
derivative of ``J xi`` along a trajectory."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxuvms import dynamics as dyn
from jaxuvms.dynamics import chain, seed_model
from jaxuvms.dynamics.kinematics import coordinate_rates
from tests.conftest import random_state as seed_random_state
from tests.dynamics.test_chain_models import random_model, random_state

TOL = 1e-12


@jax.jit
def _ours(model, zeta, xi, tau, f_ee):
    """Position, J, J_dot xi and xi_dot with f_ee in one compilation."""
    return (chain.end_effector_position(model, zeta), chain.end_effector_jacobian(model, zeta),
            chain.end_effector_jacobian_dot_xi(model, zeta, xi),
            chain.forward_dynamics(model, zeta, xi, tau, f_ee))


@jax.jit
def _kinematics(model, zeta, xi):
    return (chain.end_effector_position(model, zeta), chain.end_effector_jacobian(model, zeta),
            chain.end_effector_jacobian_dot_xi(model, zeta, xi))


def test_seed_model_end_effector_equals_the_seed(rng):
    """Position, J and J_dot xi: seed_model() through the generic chain equals the seed's
    kinematics (``dynamics.kinematics``) to 1e-12 (float64)."""
    model, p = seed_model(), dyn.seed_uvms()
    np.testing.assert_array_equal(model.params.tool_position, [0.4, 0.0, 0.0])
    for _ in range(4):
        zeta, xi = (jnp.asarray(v) for v in seed_random_state(rng))
        pos, jac, jdot_xi = _kinematics(model, zeta, xi)
        np.testing.assert_allclose(pos, dyn.end_effector_position(p, zeta), atol=TOL, rtol=0)
        np.testing.assert_allclose(jac, dyn.end_effector_jacobian(p, zeta), atol=TOL, rtol=0)
        np.testing.assert_allclose(jdot_xi, dyn.end_effector_jacobian_dot_xi(p, zeta, xi),
                                   atol=1e-11, rtol=0)


@pytest.mark.slow
def test_seed_model_end_effector_force_equals_the_seed(rng):
    """Forward dynamics and a step (both methods) with an end-effector force: seed_model()
    equals the seed's (2.38) with ``J_e^T f_ee``. Slow: the seed's step compiles for minutes
    on a loaded 2-core CPU."""
    model, p = seed_model(), dyn.seed_uvms()
    zeta, xi = (jnp.asarray(v) for v in seed_random_state(rng))
    tau = jnp.asarray(rng.normal(size=9) * 20.0)
    f_ee = jnp.asarray(rng.normal(size=3) * 50.0)
    ours = chain.forward_dynamics(model, zeta, xi, tau, f_ee)
    np.testing.assert_allclose(ours, dyn.forward_dynamics(p, zeta, xi, tau, f_ee),
                               atol=1e-10, rtol=0)
    assert np.abs(ours - chain.forward_dynamics(model, zeta, xi, tau)).max() > 1e-3
    for method in ("rk4", "semi_implicit_euler"):
        a = chain.step(model, dyn.State(zeta, xi), tau, 1e-3, f_ee=f_ee, method=method)
        b = dyn.step(p, dyn.State(zeta, xi), tau, 1e-3, f_ee=f_ee, method=method)
        np.testing.assert_allclose(a.zeta, b.zeta, atol=TOL, rtol=0)
        np.testing.assert_allclose(a.xi, b.xi, atol=1e-12, rtol=0)


def _rates_np(model, zeta, xi):
    return np.asarray(coordinate_rates(zeta, xi)) if model.structure.base == "floating" \
        else np.asarray(xi)


QUICK = [(0, "floating", False), (2, "fixed", False), (3, "floating", True)]
SLOW = [(3, "floating", False), (4, "fixed", True), (5, "floating", True)]


@pytest.mark.parametrize("n, base, tree", QUICK + [
    pytest.param(*c, marks=pytest.mark.slow) for c in SLOW])
def test_end_effector_against_pinocchio(n, base, tree):
    """Pinocchio's "tool" frame (``pinocchio_model`` puts it at ``tool_position`` on the last
    body): its placement, its LOCAL_WORLD_ALIGNED Jacobian (linear rows), its classical
    acceleration at zero joint acceleration (= J_dot xi) and ``aba`` with an external force on
    the tool point (= forward_dynamics with f_ee), random rigid chains and trees (three quick
cases, the rest slow: each structure compiles anew)."""
    pin = pytest.importorskip("pinocchio")
    from jaxuvms.interop.pinocchio import pinocchio_configuration, pinocchio_model

    rng = np.random.default_rng(500 + 10 * n + tree)
    model = random_model(rng, n, base, tree=tree, tool=rng.uniform(-0.3, 0.3, 3))
    st = model.structure
    pm = pinocchio_model(st, model.params)
    data = pm.createData()
    fid = pm.getFrameId("tool")
    world = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for _ in range(2):
        zeta, xi, tau = random_state(rng, st)
        q = pinocchio_configuration(zeta) if base == "floating" else zeta
        f_ee = rng.normal(size=3) * 20.0
        pos, jac_ours, jdot_xi, ours = _ours(model, zeta, xi, tau, f_ee)
        pin.forwardKinematics(pm, data, q, xi, np.zeros(st.n_dof))
        pin.updateFramePlacements(pm, data)
        np.testing.assert_allclose(pos, data.oMf[fid].translation, atol=1e-12, rtol=0)
        jac = pin.computeFrameJacobian(pm, data, q, fid, world)[:3]
        np.testing.assert_allclose(jac_ours, jac, atol=1e-12, rtol=0)
        pin.forwardKinematics(pm, data, q, xi, np.zeros(st.n_dof))
        acc = pin.getFrameClassicalAcceleration(pm, data, fid, world).linear
        np.testing.assert_allclose(jdot_xi, acc, atol=1e-11 * max(1.0, np.abs(acc).max()),
                                   rtol=0)
        # the force at the tool point as a wrench on the last body's joint, in its local frame
        joint_id = pm.frames[fid].parentJoint
        pin.forwardKinematics(pm, data, q)
        rot = data.oMi[joint_id].rotation
        local = rot.T @ f_ee
        fext = [pin.Force.Zero() for _ in range(pm.njoints)]
        fext[joint_id] = pin.Force(local, np.cross(np.asarray(model.params.tool_position),
                                                   local))
        expected = pin.aba(pm, data, q, xi, tau, fext)
        np.testing.assert_allclose(ours, expected,
                                   atol=1e-9 * max(1.0, np.abs(expected).max()), rtol=0)


@pytest.mark.parametrize("n, base", [(3, "floating"), (2, "fixed")])
def test_jacobian_is_the_derivative_of_the_position_along_the_rates(n, base):
    """``J xi = (d x_e / d zeta) zeta_dot`` with ``zeta_dot`` from (2.11), by forward-mode
    differentiation of the position alone (water, a tree on the floating base)."""
    rng = np.random.default_rng(7 + n)
    model = random_model(rng, n, base, water=True, tree=base == "floating",
                         tool=rng.uniform(-0.3, 0.3, 3))
    for _ in range(3):
        zeta, xi, _ = (jnp.asarray(v) for v in random_state(rng, model.structure))
        rates = jnp.asarray(_rates_np(model, zeta, xi))
        _, x_dot = jax.jvp(lambda z: chain.end_effector_position(model, z), (zeta,), (rates,))
        np.testing.assert_allclose(chain.end_effector_jacobian(model, zeta) @ xi, x_dot,
                                   atol=1e-12, rtol=0)


def test_jacobian_dot_xi_is_the_time_derivative_along_a_trajectory():
    """At constant ``xi`` (so ``xi_dot = 0``), ``d/dt (J(zeta(t)) xi) = J_dot xi``: a central
    difference of ``J xi`` at ``zeta(+-h)``, the coordinates integrated by (2.11) with RK4."""
    rng = np.random.default_rng(3)
    model = random_model(rng, 3, "floating", tool=rng.uniform(-0.3, 0.3, 3))
    zeta, xi, _ = (jnp.asarray(v) for v in random_state(rng, model.structure))
    rates = lambda z: coordinate_rates(z, xi)  # noqa: E731  (2.11), floating base

    @jax.jit
    def flow(h, steps=20):  # zeta(h) at constant xi
        dt = h / steps

        def rk4(_, z):
            k1 = rates(z)
            k2 = rates(z + 0.5 * dt * k1)
            k3 = rates(z + 0.5 * dt * k2)
            k4 = rates(z + dt * k3)
            return z + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)

        return jax.lax.fori_loop(0, steps, rk4, zeta)

    h = 1e-4
    jxi = lambda z: np.asarray(chain.end_effector_jacobian(model, z) @ xi)  # noqa: E731
    central = (jxi(flow(h)) - jxi(flow(-h))) / (2 * h)
    np.testing.assert_allclose(chain.end_effector_jacobian_dot_xi(model, zeta, xi), central,
                               atol=1e-6 * max(1.0, np.abs(central).max()), rtol=0)


def test_joints_off_the_tip_path_have_zero_columns():
    """On a tree, a joint that does not carry the last body does not move the tool."""
    from jaxuvms.dynamics.model import Joint, Model, Structure, model_params

    joints = tuple(Joint(f"j{i}", "revolute", (0.0, 0.0, 1.0)) for i in range(3))
    st = Structure("tree", "fixed", ("w", "a", "b", "c"), joints, (0, 1, 0), ("none",) * 4,
                   (None,) * 4)
    params = model_params(st, mass=[0, 1, 1, 1], inertia=[np.zeros((3, 3))] + [np.eye(3)] * 3,
                          joint_position=[[0, 0, 0], [1, 0, 0], [0, 1, 0]],
                          tool_position=[0.5, 0, 0])
    model = Model(st, params)
    assert chain.tip_path(st) == (2,)
    jac = np.asarray(chain.end_effector_jacobian(model, jnp.asarray([0.3, -0.2, 0.1])))
    np.testing.assert_array_equal(jac[:, :2], 0.0)
    assert np.abs(jac[:, 2]).max() > 0.1


def test_f_ee_of_the_wrong_size_is_refused():
    model = seed_model()
    z = jnp.zeros(9)
    with pytest.raises(ValueError, match="f_ee"):
        chain.forward_dynamics(model, z, z, z, jnp.zeros(2))
    with pytest.raises(ValueError, match="f_ee"):
        chain.step(model, dyn.State(z, z), z, 1e-3, f_ee=jnp.zeros(4))
