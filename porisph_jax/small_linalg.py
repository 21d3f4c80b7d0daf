"""Closed forms for the per-row 2x2 and 3x3 matrices of the SPH operators (§7, §9).

Every fluid row carries its own correction matrix L_i (``operators.
correction_matrix``): its smallest symmetric eigenvalue detects the free surface, and
L_i^-1 renormalises gradients. ``jnp.linalg.eigvalsh``, ``det`` and ``solve`` hand a
batch of such matrices to LAPACK one small matrix at a time on the CPU: at 5,618
particles the 2x2 ``eigvalsh`` alone took 7.7 ms of a 37 ms step, the LU solves 2 ms
(``docs/performance.md``). The forms below are elementwise array arithmetic, which XLA
fuses with the neighbour sums that build L_i, on every backend.

Cramer's rule (``solve``) is exact for a nonsingular matrix but does not pivot; the
solver calls it through ``solve_where``, guarded by a determinant or eigenvalue
threshold, with the identity in place of the rows below it.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jax import lax


def det(a):
    """Determinant of each (..., D, D) matrix, D = 2 or 3, shape (...)."""
    if a.shape[-1] == 2:
        return a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    if a.shape[-1] == 3:
        return jnp.sum(a[..., 0, :] * _cofactor_row(a, 0), axis=-1)
    raise ValueError(f"small_linalg.det: matrices must be 2x2 or 3x3, got {a.shape[-2:]}")


def _cofactor_row(a, i: int):
    """(..., 3) the cofactors C_i0, C_i1, C_i2 of row i of a 3x3 matrix."""
    j, k = (i + 1) % 3, (i + 2) % 3
    return jnp.cross(a[..., j, :], a[..., k, :])


def adjugate(a):
    """adj(A) = det(A) A^-1 of each (..., D, D) matrix, D = 2 or 3."""
    if a.shape[-1] == 2:
        row0 = jnp.stack([a[..., 1, 1], -a[..., 0, 1]], axis=-1)
        row1 = jnp.stack([-a[..., 1, 0], a[..., 0, 0]], axis=-1)
        return jnp.stack([row0, row1], axis=-2)
    if a.shape[-1] == 3:
        cof = jnp.stack([_cofactor_row(a, i) for i in range(3)], axis=-2)
        return jnp.swapaxes(cof, -1, -2)
    raise ValueError(f"small_linalg.adjugate: matrices must be 2x2 or 3x3, got {a.shape[-2:]}")


def solve(a, b):
    """x = A^-1 b for (R, D, D) A and b of shape (R, D) or (R, D, m) (Cramer's rule)."""
    adj = adjugate(a)
    inv_det = 1.0 / det(a)
    if b.ndim == a.ndim - 1:
        return jnp.einsum("rij,rj->ri", adj, b) * inv_det[:, None]
    return jnp.einsum("rij,rjm->rim", adj, b) * inv_det[:, None, None]


def solve_where(ok, a, b):
    """A^-1 b on the rows where ``ok`` (R,) is True, b itself on the others.

    The others solve with the identity in place of A, so that neither the value nor
    the gradient meets a singular matrix (``jnp.where`` differentiates both branches).
    """
    eye = jnp.eye(a.shape[-1], dtype=a.dtype)
    return solve(jnp.where(ok[:, None, None], a, eye), b)


def smallest_symmetric_eigenvalue(s):
    """The smallest eigenvalue of each symmetric (R, D, D) matrix, D = 2 or 3, shape (R,).

    D = 2: (a + c)/2 - sqrt(((a - c)/2)^2 + b^2). D = 3: the trigonometric form of the
    cubic's roots (Smith 1961): with q = tr/3, p^2 = |A - qI|_F^2 / 6 and
    r = det((A - qI)/p)/2, the eigenvalues are q + 2p cos(acos(r)/3 + 2 pi k/3), the
    smallest at k = 1. Only compared with thresholds (free-surface detection), so no
    gradient is carried (its derivative is singular where eigenvalues coincide).
    """
    s = lax.stop_gradient(s)
    dim = s.shape[-1]
    if dim == 2:
        half_diff = 0.5 * (s[:, 0, 0] - s[:, 1, 1])
        return 0.5 * (s[:, 0, 0] + s[:, 1, 1]) - jnp.sqrt(half_diff**2 + s[:, 0, 1] ** 2)
    if dim != 3:
        raise ValueError(f"small_linalg: matrices must be 2x2 or 3x3, got {s.shape[-2:]}")
    q = jnp.trace(s, axis1=-2, axis2=-1) / 3.0
    shifted = s - q[:, None, None] * jnp.eye(3, dtype=s.dtype)
    p = jnp.sqrt(jnp.sum(shifted**2, axis=(-2, -1)) / 6.0)
    round_off = p > 1e3 * jnp.finfo(s.dtype).eps * jnp.maximum(jnp.abs(q), 1.0)
    p_safe = jnp.where(round_off, p, 1.0)
    r = jnp.clip(0.5 * det(shifted / p_safe[:, None, None]), -1.0, 1.0)
    phi = jnp.arccos(r) / 3.0
    return jnp.where(round_off, q + 2.0 * p * jnp.cos(phi + 2.0 * math.pi / 3.0), q)
