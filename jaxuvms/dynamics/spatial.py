"""Small 3-D and 6-D algebra shared by the dynamics modules.

Conventions (Fossen / SNAME, as in MSS): a twist is ``nu = [v; omega]`` (linear first), a
wrench is ``[f; n]``; ``skew(a) @ b == cross(a, b)``.
"""

from __future__ import annotations

import jax.numpy as jnp


def skew(a):
    """Cross-product matrix S(a), with ``S(a) b = a x b`` (the ``S`` of (2.21))."""
    a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2]
    z = jnp.zeros_like(a1)
    return jnp.stack(
        [
            jnp.stack([z, -a3, a2], axis=-1),
            jnp.stack([a3, z, -a1], axis=-1),
            jnp.stack([-a2, a1, z], axis=-1),
        ],
        axis=-2,
    )


def rot_x(angle):
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack(
        [jnp.stack([o, z, z], -1), jnp.stack([z, c, -s], -1), jnp.stack([z, s, c], -1)], -2
    )


def rot_y(angle):
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack(
        [jnp.stack([c, z, s], -1), jnp.stack([z, o, z], -1), jnp.stack([-s, z, c], -1)], -2
    )


def rot_z(angle):
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack(
        [jnp.stack([c, -s, z], -1), jnp.stack([s, c, z], -1), jnp.stack([z, z, o], -1)], -2
    )


def safe_norm(x, axis=-1):
    """Euclidean norm whose gradient at ``x = 0`` is 0 instead of NaN (double-``where``)."""
    sq = jnp.sum(x * x, axis=axis)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


def coriolis_from_inertia(inertia6, nu):
    """Fossen's skew-symmetric Coriolis-centripetal matrix C(nu) of a symmetric 6x6 inertia.

    (2.21): ``C = [[0, -S(a)], [-S(a), -S(b)]]`` with ``a = M11 v + M12 w``,
    ``b = M21 v + M22 w``. Used for both the rigid-body and the added-mass parts
    (``m2c`` in MSS). ``C(nu) nu == spatial_force_cross(nu, inertia6 @ nu)``.
    """
    m = 0.5 * (inertia6 + jnp.swapaxes(inertia6, -1, -2))
    p = jnp.einsum("...ij,...j->...i", m, nu)
    sa, sb = skew(p[..., :3]), skew(p[..., 3:])
    top = jnp.concatenate([jnp.zeros_like(sa), -sa], axis=-1)
    bottom = jnp.concatenate([-sa, -sb], axis=-1)
    return jnp.concatenate([top, bottom], axis=-2)


def spatial_force_cross(nu, momentum):
    """``nu x* h`` = [w x h_lin; w x h_ang + v x h_lin]: the Kirchhoff bias ``C(nu) nu``."""
    v, w = nu[..., :3], nu[..., 3:]
    hl, ha = momentum[..., :3], momentum[..., 3:]
    return jnp.concatenate([jnp.cross(w, hl), jnp.cross(w, ha) + jnp.cross(v, hl)], axis=-1)


def block_diag_inertia(mass, inertia3):
    """Rigid-body 6x6 inertia at the centre of mass: blockdiag(m I3, I_c)."""
    eye = jnp.eye(3, dtype=inertia3.dtype)
    m = mass[..., None, None] * eye
    z = jnp.zeros_like(inertia3)
    return jnp.concatenate(
        [jnp.concatenate([m, z], -1), jnp.concatenate([z, inertia3], -1)], -2
    )


def cholesky_solve(matrix, rhs):
    """Solve ``matrix @ x = rhs`` for a small symmetric positive-definite matrix.

    Cholesky factorisation and the two triangular solves written out entry by entry (the size
    is static, so the loops unroll at trace time). Under ``vmap`` every entry becomes one
    elementwise operation over the batch, which XLA fuses; on CPU this is about twice as fast
    as the LAPACK custom calls of ``jax.scipy.linalg.cho_solve`` for a 9x9 matrix, and it
    differentiates like any arithmetic. A matrix that is not positive definite yields NaN
    (rollouts flag it), never a silently wrong answer. Only the lower triangle is read.
    """
    n = matrix.shape[-1]
    x = cholesky_solve_entries(lambda i, j: matrix[..., i, j], [rhs[..., i] for i in range(n)])
    return jnp.stack(x, axis=-1)


def cholesky_factor_entries(lower, n):
    """Cholesky factor of an n x n matrix on scalars: ``lower(i, j)`` (i >= j) gives the
    entries; returns ``(low, inv_diag)``, the strictly lower entries ``low[i][j]`` (i > j)
    and the reciprocals of the diagonal, the form ``cholesky_solve_factored`` takes."""
    low = [[None] * n for _ in range(n)]
    inv_diag = [None] * n
    for j in range(n):
        s = lower(j, j)
        for k in range(j):
            s = s - low[j][k] * low[j][k]
        d = jnp.sqrt(s)
        inv_diag[j] = 1.0 / d
        for i in range(j + 1, n):
            s = lower(i, j)
            for k in range(j):
                s = s - low[i][k] * low[j][k]
            low[i][j] = s * inv_diag[j]
    return low, inv_diag


def cholesky_solve_factored(factor, rhs):
    """The two triangular solves with ``factor = cholesky_factor_entries(...)``: linear in
    the list ``rhs`` of n scalars (so it transposes for reverse mode); returns a list."""
    low, inv_diag = factor
    n = len(rhs)
    y = [None] * n
    for i in range(n):
        s = rhs[i]
        for k in range(i):
            s = s - low[i][k] * y[k]
        y[i] = s * inv_diag[i]
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i]
        for k in range(i + 1, n):
            s = s - low[k][i] * x[k]
        x[i] = s * inv_diag[i]
    return x


def cholesky_solve_entries(lower, rhs):
    """``cholesky_solve`` on scalars: ``lower(i, j)`` (i >= j) gives the matrix entries,
    ``rhs`` is a list of n scalars; returns the solution as a list of n scalars."""
    return cholesky_solve_factored(cholesky_factor_entries(lower, len(rhs)), rhs)
