"""Tests run in float64 (precision is asserted); float32 is exercised explicitly.

The CLI's persistent compilation cache is off for the suite (commands run in-process and in
subprocesses here; a cache would make a test's compile path depend on earlier runs):
tests/test_compile_cache.py switches it on where it is tested.

The suite runs the library as a Python user gets it, with XLA's own settings: the commands'
default ``--loops one-kernel`` is switched off for the commands the tests run
(``JAXUVMS_XLA_LOOPS=xla-default``; in-process it would only rewrite this process's
``XLA_FLAGS`` for the subprocesses of later tests). tests/test_xla_cpu.py tests the option and a
command under it.
"""

import os

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)
os.environ.setdefault("JAXUVMS_COMPILE_CACHE", "off")
os.environ["JAXUVMS_XLA_LOOPS"] = "xla-default"


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


def random_state(rng, scale_pose=0.5, scale_vel=0.5):
    """A random (zeta, xi) away from gimbal lock."""
    zeta = rng.uniform(-1, 1, 9) * scale_pose
    zeta[6:] = rng.uniform(-np.pi, np.pi, 3)
    xi = rng.normal(size=9) * scale_vel
    return zeta, xi


def rigid_test_models():
    """Two rigid-body parameter sets for the peer-engine cross-checks (Pinocchio, MuJoCo).

    The seed model, and an asymmetric variant: off-diagonal inertias, tilted base, other
    lengths and masses, so that no symmetry hides a frame or sign error.
    """
    import jax.numpy as jnp

    from jaxuvms.dynamics import rigid_body_only, seed_uvms, uvms_params

    seed = rigid_body_only(seed_uvms())
    tilted = np.array([[0.0, 1.0, 0.0], [0.8, 0.0, -0.6], [-0.6, 0.0, -0.8]])
    other = rigid_body_only(uvms_params(
        vehicle_mass=150.0, vehicle_inertia=(10.0, 8.0, 12.0), link_mass=(3.0, 7.0, 4.0),
        link_length=(0.25, 0.5, 0.35), base_position=(0.1, -0.05, -0.3),
        base_rotation=tilted,
    ))
    inertia = np.asarray(other.inertia).copy()
    inertia[2] += np.array([[0, 0.01, 0.002], [0.01, 0, -0.003], [0.002, -0.003, 0]])
    return [seed, other.replace(inertia=jnp.asarray(inertia))]
