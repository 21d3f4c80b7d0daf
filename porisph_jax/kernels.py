"""Cubic B-spline kernel of Monaghan & Lattanzio (1985), METHOD.md 'Notation'.

``W(r) = sigma_D (1 - 1.5 q^2 + 0.75 q^3)`` for q < 1, ``sigma_D 0.25 (2 - q)^3`` for
1 <= q < 2, 0 beyond, with q = r / hk and sigma_2 = 10 / (7 pi hk^2),
sigma_3 = 1 / (pi hk^3). The support radius is 2 hk = 2.4 d (hk = 1.2 d, the thesis'
value; ``scheme.h_over_d`` widens it for low porosity, :attr:`SceneFacts.h`).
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


MIN_SPACING = 0.8  # the lattice sums below hold for spacings s >= 0.8 d


def lattice_reach(h_over_d: float) -> int:
    """Offsets n per axis that cover the support 2 hk of a lattice of spacing 0.8 d:
    3 for hk = 1.2 d."""
    return math.ceil(SUPPORT * h_over_d / MIN_SPACING - 1e-9)


def _lattice_points(dim: int, reach: int) -> np.ndarray:
    """(K, D) the integer offsets k in [-reach, reach]^D (``lattice_reach``)."""
    k = np.arange(-reach, reach + 1)
    return np.stack(np.meshgrid(*([k] * dim), indexing="ij"), -1).reshape(-1, dim)


@functools.cache
def _lattice_offsets(dim: int, reach: int) -> np.ndarray:
    """|k| for the integer offsets k in [-reach, reach]^D (``lattice_reach``)."""
    return np.linalg.norm(_lattice_points(dim, reach), axis=1)


@functools.cache
def lattice_sum(dim: int, h_over_d: float = 1.2) -> float:
    """sum_k d^D W(|k| d) over a square/cubic lattice of spacing d (all k, self included).

    The kernel sum of a particle with a full support on the initial lattice: 0.99976 in
    2D and 1.00081 in 3D for hk = 1.2 d. Used as the reference of the density
    relaxation (``ppe.source``) so that the initial lattice is in equilibrium.
    """
    return float(np.sum(w(_lattice_offsets(dim, lattice_reach(h_over_d)), h_over_d, dim)))


@functools.cache
def face_sum(dim: int, h_over_d: float = 1.2) -> float:
    """sum_k d^D W over a full lattice of spacing d seen from the centre of a cell's top
    face (half a spacing above a lattice point). A block filled on the lattice up to a
    face has half of it there: each layer below the face mirrors an empty one above."""
    pts = _lattice_points(dim, lattice_reach(h_over_d) + 1) + 0.0
    pts[:, -1] += 0.5
    return float(np.sum(w(np.linalg.norm(pts, axis=1), h_over_d, dim)))


def _offsets_at(spacing, h: float, d: float, dim: int):
    """The lattice distances |k| s (..., K) of the offsets covering hk's support."""
    k = jnp.asarray(_lattice_offsets(dim, lattice_reach(h / d)), spacing.dtype)
    return spacing[..., None] * k


def lattice_sum_at(spacing, h: float, dim: int, d: float):
    """sum_k s^D W(|k| s) for lattice spacings s >= 0.8 d (jnp, any shape).

    The kernel sum of a particle of volume s^D with a full support on its own lattice:
    the density-relaxation reference of a porous scene, where the fluid inside a
    material lies at the spacing d / eps0^(1/D) (``ppe.source``); equals
    ``lattice_sum(dim)`` at s = d.
    """
    spacing = jnp.asarray(spacing)
    r = _offsets_at(spacing, h, d, dim)
    return jnp.sum(w(r, h, dim), axis=-1) * spacing**dim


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


def lattice_moment_at(spacing, h: float, dim: int, d: float):
    """c(s) with L = c(s) I on a lattice of spacing s: c = (1/D) sum_k s^D |dW/dr| r_k.

    L_i = sum_j V_j (x_j - x_i) (x) grad W_ij (METHOD.md §7) of a particle with a full
    support on its own lattice. With hk = 1.2 d fixed, c is 0.991 in open water but
    0.929 at the spacing d / eps0^(1/2) of eps0 = 0.5 and 0.77 at eps0 = 0.4 (2D): the
    SPH gradient and L of fluid inside a material are that much short.
    """
    spacing = jnp.asarray(spacing)
    r = _offsets_at(spacing, h, d, dim)
    return -jnp.sum(dw_dr(r, h, dim) * r, axis=-1) * spacing**dim / dim
