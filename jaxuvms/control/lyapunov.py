"""Differentiable solution of the Lyapunov equation ``P E + E^T P = -Q`` (3.50).

Solved as the linear system ``(I (x) E^T + E^T (x) I) vec(P) = -vec(Q)`` with ``jnp.linalg.solve``,
so it is differentiable in ``E`` and ``Q``. With diagonal gains the NN error dynamics (3.37)-(3.38)
decouple into one 3x3 block per coordinate (SPEC section 5), solved block-wise.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def solve_lyapunov(e, q):
    """Symmetric ``P`` with ``P E + E^T P = -Q`` for a Hurwitz ``E`` (n, n)."""
    n = e.shape[-1]
    eye = jnp.eye(n, dtype=e.dtype)
    # Row-major vec: vec(P E) = (I (x) E^T) vec(P), vec(E^T P) = (E^T (x) I) vec(P).
    op = jnp.kron(eye, e.T) + jnp.kron(e.T, eye)
    p = jnp.linalg.solve(op, -q.reshape(-1)).reshape(n, n)
    return 0.5 * (p + p.T)


def pid_error_matrix(k_i, k_p, k_d):
    """One coordinate's block of E (3.38) for the state ``[int e, e, e_dot]``: (3, 3)."""
    z, o = jnp.zeros_like(k_p), jnp.ones_like(k_p)
    return jnp.stack([jnp.stack([z, o, z]), jnp.stack([z, z, o]), jnp.stack([-k_i, -k_p, -k_d])])


def pid_lyapunov_blocks(k_i, k_p, k_d, q):
    """P of (3.50) for the E of (3.38) with diagonal gains (9,) and ``Q = q I``: (9, 3, 3).

    Block i couples ``(int e_i, e_i, e_dot_i)``, i.e. entries ``(i, 9 + i, 18 + i)`` of the full
    27x27 P.
    """
    blocks = jax.vmap(pid_error_matrix)(k_i, k_p, k_d)
    q_block = q * jnp.eye(3, dtype=blocks.dtype)
    return jax.vmap(lambda e: solve_lyapunov(e, q_block))(blocks)


def pid_lyapunov_last_row(k_i, k_p, k_d, q):
    """Row 3 of each block of ``pid_lyapunov_blocks`` in closed form, ``(p13, p23, p33)``: (9, 3).

    The row ``F^T P`` the NN law (3.54) needs, without a linear solve in the per-step law. With
    ``a, b, c = k_i, k_p, k_d`` (Hurwitz: ``a, c > 0``, ``b c > a``) the six equations of
    ``P E + E^T P = -q I`` give ``p13 = q / (2 a)``, ``p33 = q (a b + a + c) / (2 a (b c - a))``
    and ``p23 = c p33 - q / 2`` (the bench law's ``pid_lyapunov_closed_form`` has all six).
    """
    p13 = q / (2.0 * k_i)
    p33 = q * (k_i * k_p + k_i + k_d) / (2.0 * k_i * (k_p * k_d - k_i))
    return jnp.stack([p13, k_d * p33 - 0.5 * q, p33], -1)
