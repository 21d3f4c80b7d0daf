"""Cubic B-spline kernel of Monaghan & Lattanzio (1985), METHOD.md 'Notation'.

``W(r) = sigma_D (1 - 1.5 q^2 + 0.75 q^3)`` for q < 1, ``sigma_D 0.25 (2 - q)^3`` for
1 <= q < 2, 0 beyond, with q = r / hk and sigma_2 = 10 / (7 pi hk^2),
sigma_3 = 1 / (pi hk^3). The support radius is 2 hk = 2.4 d.
"""

from __future__ import annotations

import functools
import math

import jax.numpy as jnp
import numpy as np

SUPPORT = 2.0  # support radius in units of hk


def sigma(dim: int, h: float) -> float:
    """Normalisation sigma_D of the cubic spline for smoothing length h [m]."""
    if dim == 2:
        return 10.0 / (7.0 * math.pi * h**2)
    if dim == 3:
        return 1.0 / (math.pi * h**3)
    raise ValueError(f"kernel: dimension must be 2 or 3, got {dim}")


@functools.cache
def lattice_sum(dim: int, h_over_d: float = 1.2) -> float:
    """sum_k d^D W(|k| d) over a square/cubic lattice of spacing d (all k, self included).

    The kernel sum of a particle with a full support on the initial lattice: 0.99976 in
    2D and 1.00081 in 3D for hk = 1.2 d. Used as the reference of the density
    relaxation (``ppe.source``) so that the initial lattice is in equilibrium.
    """
    k = np.arange(-3, 4)
    pts = np.stack(np.meshgrid(*([k] * dim), indexing="ij"), -1).reshape(-1, dim)
    r = np.linalg.norm(pts, axis=1)
    return float(np.sum(w(r, h_over_d, dim)))


def w(r, h: float, dim: int):
    """Kernel value W(r) [1/m^D] for distances r [m] (any shape)."""
    xp = np if isinstance(r, np.ndarray) else jnp
    q = r / h
    inner = 1.0 - 1.5 * q**2 + 0.75 * q**3
    outer = 0.25 * xp.maximum(2.0 - q, 0.0) ** 3
    return sigma(dim, h) * xp.where(q < 1.0, inner, outer)


def dw_dr(r, h: float, dim: int):
    """Radial derivative dW/dr [1/m^(D+1)] (<= 0) for distances r [m]."""
    q = r / h
    inner = -3.0 * q + 2.25 * q**2
    outer = -0.75 * jnp.clip(2.0 - q, 0.0) ** 2
    return sigma(dim, h) / h * jnp.where(q < 1.0, inner, outer)


def grad_w(rij, r, h: float, dim: int):
    """Gradient of W_ij with respect to x_i: dW/dr * r_ij / r, shape (..., D).

    ``rij = x_i - x_j``. Safe at r = 0 (returns 0 there, with finite gradients).
    """
    positive = r > 0.0
    safe_r = jnp.where(positive, r, 1.0)
    factor = jnp.where(positive, dw_dr(r, h, dim) / safe_r, 0.0)
    return factor[..., None] * rij
