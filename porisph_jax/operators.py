"""SPH operators with the mass and density correction (METHOD.md §3, T3.12-T3.17).

Every operator is a sum over the pairs of a set of rows (``neighbors.Pairs``). Arrays
suffixed ``_all`` are indexed by neighbour (length n_particles); ``_rows`` by row.
``vol_all`` are the particle volumes V_j = m_j / rho_hat_j; under the correction the
neighbour's mass enters only as V_j rho_hat_i, so every sum below weighs by V_j.
Padded pairs carry zero weights, so no sum needs a mask.
"""

from __future__ import annotations

import jax.numpy as jnp

from porisph_jax import kernels, small_linalg


def safe_norm(v):
    """|v| over the last axis with a finite derivative at v = 0 (STYLE.md habit 6).

    ``jnp.linalg.norm`` has the tangent v . dv / |v| = 0/0 there (the first step from
    rest), which makes forward-mode derivatives NaN; here the tangent at 0 is 0.
    """
    s = jnp.sum(v * v, axis=-1)
    ok = s > 0.0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, s, 1.0)), 0.0)


def gather(values_all, pairs):
    """Neighbour values a_j, shape (R, K, ...)."""
    return values_all[pairs.j]


def divergence(u_rows, u_all, vol_all, pairs):
    """<div U>_i = sum_j V_j (U_j - U_i) . grad W_ij, shape (R,) (§3)."""
    du = gather(u_all, pairs) - u_rows[:, None, :]
    return jnp.sum(gather(vol_all, pairs) * jnp.sum(du * pairs.gw, axis=-1), axis=1)


def laplacian(p_rows, p_all, vol_all, pairs):
    """<lap P>_i = sum_j 2 V_j F_ij (P_i - P_j), shape (R,) (§3)."""
    dp = p_rows[:, None] - gather(p_all, pairs)
    return jnp.sum(2.0 * gather(vol_all, pairs) * pairs.f * dp, axis=1)


def viscous(u_rows, u_all, nu_pair, vol_all, pairs):
    """<nuE lap U>_i = sum_j V_j (nuE_i + nuE_j) F_ij (U_i - U_j), shape (R, D) (§3).

    ``nu_pair``: (R, K) the pair viscosity nuE_i + nuE_j.
    """
    coef = gather(vol_all, pairs) * nu_pair * pairs.f
    du = u_rows[:, None, :] - gather(u_all, pairs)
    return jnp.sum(coef[..., None] * du, axis=1)


def gradient_symmetric(p_rows, p_all, vol_all, pairs, p_pairs=None):
    """<grad P>_i = sum_j V_j (P_j + P_i) grad W_ij, shape (R, D) (§3).

    ``p_pairs``: (R, K) neighbour pressures P_j per pair, replacing ``p_all`` gathered
    (the boundary neighbours' Neumann values, ``boundary.neumann_pair_pressure``).
    """
    p_j = gather(p_all, pairs) if p_pairs is None else p_pairs
    coef = gather(vol_all, pairs) * (p_j + p_rows[:, None])
    return jnp.sum(coef[..., None] * pairs.gw, axis=1)


def _offset_gradient(p_j, p_ref, vol_all, pairs):
    """sum_j V_j (P_j - p_ref_i) grad W_ij, shape (R, D)."""
    coef = gather(vol_all, pairs) * (p_j - p_ref[:, None])
    return jnp.sum(coef[..., None] * pairs.gw, axis=1)


def gradient_difference(p_rows, p_all, vol_all, pairs, p_pairs=None):
    """sum_j V_j (P_j - P_i) grad W_ij = L_i^T grad P for linear P, shape (R, D): the
    free-surface rows' gradient before ``free_surface.mirrored_gradient``. ``p_pairs`` as
    in :func:`gradient_symmetric`."""
    p_j = gather(p_all, pairs) if p_pairs is None else p_pairs
    return _offset_gradient(p_j, p_rows, vol_all, pairs)


def gradient_shifted(p_rows, p_all, vol_all, pairs, p_pairs=None):
    """sum_j V_j (P_j - P^_i) grad W_ij with P^_i = min(P_i, min_j P_j), shape (R, D):
    the minimum-pressure form of MPS (Koshizuka & Oka 1996) in SPH weights.

    [beyond the thesis] It is the difference form (exact for linear P after L_i^-1) plus
    (P_i - P^_i) sum_j V_j grad W_ij, which keeps every pair repulsive (P_j - P^_i >= 0)
    like the symmetric form, but whose spurious part scales with the pressure change
    across one support, not with P_i itself: where the porous lattice meets open water
    sum_j V_j grad W_ij is not zero and the symmetric form's 2 P_i sum_j V_j grad W_ij
    grows with depth. ``p_pairs`` as in :func:`gradient_symmetric`."""
    p_j = gather(p_all, pairs) if p_pairs is None else p_pairs
    p_hat = jnp.minimum(p_rows, jnp.min(jnp.where(pairs.valid, p_j, jnp.inf), axis=1))
    return _offset_gradient(p_j, p_hat, vol_all, pairs)


def kernel_sum(vol_rows, vol_all, pairs, facts):
    """sum_j V_j W_ij with the self term V_i W(0), shape (R,) (§3 density, §5)."""
    w0 = kernels.sigma(facts.dim, facts.h)
    return jnp.sum(gather(vol_all, pairs) * pairs.w, axis=1) + vol_rows * w0


def strain_rate_sq(u_rows, u_all, vol_all, pairs):
    """S_i^2 = -1/2 sum_j V_j |U_i - U_j|^2 F_ij >= 0 (intrinsic velocities), (R,) (§1)."""
    du2 = jnp.sum((u_rows[:, None, :] - gather(u_all, pairs)) ** 2, axis=-1)
    return -0.5 * jnp.sum(gather(vol_all, pairs) * du2 * pairs.f, axis=1)


def shepard(values_all, vol_all, pairs):
    """Shepard interpolation sum_j V_j phi_j W_ij / sum_j V_j W_ij (0 with no neighbour).

    values_all may have trailing dimensions; returns shape (R, ...) (§6 markers, §9).
    """
    weight = gather(vol_all, pairs) * pairs.w
    total = jnp.sum(weight, axis=1)
    has = total > 0.0
    vals = gather(values_all, pairs)
    extra = (None,) * (vals.ndim - 2)
    num = jnp.sum(weight[(...,) + extra] * vals, axis=1)
    denom = jnp.where(has, total, 1.0)[(...,) + extra]
    return jnp.where(has[(...,) + extra], num / denom, 0.0)


def correction_matrix(vol_all, pairs):
    """L_i = sum_j V_j (x_j - x_i) (x) grad W_ij, shape (R, D, D) (§7, §9); ~ I inside."""
    outer = -pairs.rij[..., :, None] * pairs.gw[..., None, :]
    return jnp.sum(gather(vol_all, pairs)[..., None, None] * outer, axis=1)


def gradient_renormalised(phi_rows, phi_all, vol_all, pairs):
    """grad phi_i = L_i^-1 sum_j V_j (phi_j - phi_i) grad W_ij, exact for linear phi (§9).

    Rows whose L is (near) singular fall back to the un-renormalised sum.
    """
    lmat = correction_matrix(vol_all, pairs)
    dphi = gather(phi_all, pairs) - phi_rows[:, None]
    raw = jnp.sum((gather(vol_all, pairs) * dphi)[..., None] * pairs.gw, axis=1)
    ok = jnp.abs(small_linalg.det(lmat)) > 1e-6
    return small_linalg.solve_where(ok, lmat, raw)  # raw itself where L is singular
