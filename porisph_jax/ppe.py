"""Stabilised pressure Poisson equation, matrix-free (METHOD.md §5, T2.50).

    <lap P>_i = (Cr_i/eps_i) ( (rho_w/dt) <div UD*>_i
                               + alpha_r rho_hat_i (s0 - sum_j V_j W_ij) / dt^2 )

Rows are scaled by -V_i so that the operator is symmetric positive definite:

    (M P)_i = d_i P_i - sum_{j interior fluid} c_ij P_j,     c_ij = -2 V_i V_j F_ij >= 0,
    d_i     = sum_{j fluid} c_ij + beta_N sum_{j boundary} c_ij,

where the boundary terms come from the Neumann condition P_j = (1 - beta_N) P_i
- d_j rho_w f_J . n_j, whose known part moves to the right-hand side. Free-surface rows
are Dirichlet rows (identity rows holding the free-surface value, whose coupling to the
interior rows is known and moves to the right-hand side: ``dirichlet_rhs``). With
neither walls nor a free surface (a periodic box) M is singular: the right-hand side
and the iterate are kept zero-mean.

The solve is a preconditioned CG. JAX's ``jax.scipy.sparse.linalg.cg`` reports neither
its iteration count nor its residual, which we record every step, so ``pcg`` is the same
algorithm and stopping rule (|r| <= rtol |b|, Jacobi preconditioner, warm start) written
out to return them, wrapped like JAX's in ``lax.custom_linear_solve(symmetric=True)`` so
that derivatives are implicit (one more solve), not unrolled iterations.

[beyond the thesis] Coarse cells of N d (``scheme.coarse_cell``) add a coarse-grid correction to the
Jacobi preconditioner (``with_coarse``): the interior rows are aggregated into square
cells of N d, and B r = D^-1 r + Z (Z^T M Z)^-1 Z^T r, Z the (R, nc) 0/1 aggregation
(additive two-level Schwarz, e.g. Toselli & Widlund 2005, ch. 3). Jacobi removes the
error of the short wavelengths only, so its CG needs a number of iterations that grows
like 1/d; the coarse solve (a dense Cholesky factor of the nc x nc Galerkin matrix,
formed once per step from the pairs) removes the long ones.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import jax.scipy.linalg
from jax import lax

from porisph_jax import operators
from porisph_jax.state import _pytree

Array = jax.Array


@_pytree
@dataclass(frozen=True)
class System:
    """Matrix-free PPE operator for the fluid rows.

    coef: (R, K) c_ij for interior fluid pairs (0 elsewhere); j: (R, K) neighbours;
    diag: (R,) d_i (1 on Dirichlet rows); interior: (R,) bool unknown rows;
    singular: () True when M has the constant null space; agg: (R,) coarse cell of each
    row (nc: none) and chol: (nc, nc) Cholesky factor of Z^T M Z, or None (Jacobi only;
    ``with_coarse``).
    """

    coef: Array
    j: Array
    diag: Array
    interior: Array
    singular: bool = field(default=False, metadata=dict(static=True))
    agg: Array | None = None
    chol: Array | None = None


def pair_coefficients(vol_rows, vol_all, pairs, kpair=None):
    """c_ij = -2 V_i V_j F_ij >= 0 of every pair, shape (R, K) (module docstring); times
    the pair mobility k_ij (``pair_mobility``) when given."""
    c = -2.0 * vol_rows[:, None] * operators.gather(vol_all, pairs) * pairs.f
    return c if kpair is None else c * kpair


def _fluid_neighbours(values_rows, is_fluid_nbr, pairs, fill):
    """(R, K, ...) the rows' ``values_rows`` at each pair's fluid neighbour j, ``fill``
    at boundary neighbours (whose index is not a fluid row)."""
    n = values_rows.shape[0]
    pad = jnp.full((1,) + values_rows.shape[1:], fill, values_rows.dtype)
    return jnp.concatenate([values_rows, pad])[jnp.where(is_fluid_nbr, pairs.j, n)]


def pair_mobility(k_rows, is_fluid_nbr, pairs):
    """(R, K) k_ij of the variable-coefficient PPE (``SceneFacts.ppe_form = "consistent"``):
    the harmonic mean 2 k_i k_j / (k_i + k_j) of the rows' mobilities k = eps / Cr' for
    fluid pairs (symmetric, so M stays symmetric), k_i for boundary pairs."""
    k_j = _fluid_neighbours(k_rows, is_fluid_nbr, pairs, 1.0)
    k_i = k_rows[:, None]
    return jnp.where(is_fluid_nbr, 2.0 * k_i * k_j / (k_i + k_j), k_i)


def force_term(vol_all, pairs, is_fluid_nbr, kpair, f_rows, rho):
    """sum_{j fluid} 2 V_j F_ij k_ij rho f_ij . (x_i - x_j), f_ij = (f_i + f_j) / 2, (R,):
    the known body-force part of the consistent PPE (``SceneFacts.ppe_form``)."""
    f_j = _fluid_neighbours(f_rows, is_fluid_nbr, pairs, 0.0)
    carry = jnp.sum(0.5 * (f_rows[:, None, :] + f_j) * pairs.rij, axis=-1)
    term = 2.0 * operators.gather(vol_all, pairs) * pairs.f * kpair * rho * carry
    return jnp.sum(jnp.where(is_fluid_nbr & pairs.valid, term, 0.0), axis=1)


def build_system(
    vol_rows, vol_all, pairs, interior, is_fluid_nbr, beta_n, singular=False, kpair=None
):
    """Assemble c_ij and d_i (see module docstring). ``is_fluid_nbr``: (R, K) bool."""
    c = pair_coefficients(vol_rows, vol_all, pairs, kpair)
    c_fluid = jnp.where(is_fluid_nbr, c, 0.0)
    c_wall = jnp.where(is_fluid_nbr, 0.0, c)
    diag = jnp.sum(c_fluid, axis=1) + beta_n * jnp.sum(c_wall, axis=1)
    j_interior = _fluid_neighbours(interior, is_fluid_nbr, pairs, False)
    coef = jnp.where(interior[:, None] & j_interior, c_fluid, 0.0)
    diag = jnp.where(interior, diag, 1.0)
    return System(
        coef=coef,
        j=jnp.where(is_fluid_nbr, pairs.j, 0),
        diag=diag,
        interior=interior,
        singular=singular,
    )


def dirichlet_rhs(vol_rows, vol_all, pairs, interior, is_fluid_nbr, p_dirichlet, kpair=None):
    """sum_{j Dirichlet} c_ij P_j of the interior rows (0 on Dirichlet rows), shape (R,):
    the known part of the coupling to free-surface rows that hold P_j != 0, moved to the
    right-hand side (``pair_coefficients``, as in ``build_system``)."""
    c = pair_coefficients(vol_rows, vol_all, pairs, kpair)
    dirichlet = _fluid_neighbours(~interior, is_fluid_nbr, pairs, False)
    p_j = _fluid_neighbours(p_dirichlet, is_fluid_nbr, pairs, 0.0)
    return jnp.where(interior, jnp.sum(jnp.where(dirichlet, c * p_j, 0.0), axis=1), 0.0)


def aggregates(x_rows, interior, origin, cell: float, shape: tuple[int, ...]):
    """(R,) coarse cell of each interior row, cells of size ``cell`` [m] on the grid of
    ``shape`` cells from ``origin``; Dirichlet rows get prod(shape) (no cell)."""
    cells = jnp.floor((x_rows - jnp.asarray(origin, x_rows.dtype)) / cell).astype(jnp.int32)
    flat = jnp.ravel_multi_index(tuple(cells.T), shape, mode="clip")  # clipped into the grid
    return jnp.where(interior, flat, math.prod(shape))


def coarse_matrix(system: System, agg, n_coarse: int):
    """Z^T M Z (nc, nc): the Galerkin coarse operator of the aggregation ``agg`` (R,).

    Formed from the pairs (M_ii = d_i, M_ij = -c_ij); Dirichlet rows (agg = nc) and
    their pairs (c_ij = 0) drop out; a cell without interior rows gets 1 on the diagonal
    so that the matrix stays positive definite.
    """
    a = jnp.zeros((n_coarse + 1, n_coarse + 1), system.diag.dtype)
    a = a.at[agg[:, None], agg[system.j]].add(-system.coef)
    a = a.at[agg, agg].add(system.diag)[:n_coarse, :n_coarse]
    diag = jnp.arange(n_coarse)
    return a.at[diag, diag].add(jnp.where(jnp.diagonal(a) <= 0.0, 1.0, 0.0).astype(a.dtype))


def with_coarse(system: System, agg, n_coarse: int) -> System:
    """The system with the coarse-grid correction of its preconditioner (module docstring).

    The factor carries no derivative (the solution does not depend on it). Should it fail
    (not finite: a coarse matrix that round-off left indefinite), ``preconditioner``
    falls back to Jacobi for that solve.
    """
    chol = jnp.linalg.cholesky(lax.stop_gradient(coarse_matrix(system, agg, n_coarse)))
    return dataclasses.replace(system, agg=agg, chol=chol)


def preconditioner(system: System):
    """``B(r)``: Jacobi D^-1 r, plus Z (Z^T M Z)^-1 Z^T r with a coarse factor."""
    inv_diag = lax.stop_gradient(1.0 / system.diag)
    if system.chol is None:
        return lambda r: inv_diag * r
    agg, chol = system.agg, lax.stop_gradient(system.chol)
    n_coarse = chol.shape[0]
    ok = jnp.all(jnp.isfinite(chol))  # else Jacobi: the where drops the NaN solve

    def apply(r):
        rc = jax.ops.segment_sum(r, agg, n_coarse + 1)[:n_coarse]
        ec = jnp.where(ok, jax.scipy.linalg.cho_solve((chol, True), rc), 0.0)
        return inv_diag * r + jnp.concatenate([ec, jnp.zeros((1,), ec.dtype)])[agg]

    return apply


def matvec(system: System, p):
    """(M p)_i, shape (R,)."""
    return system.diag * p - jnp.sum(system.coef * p[system.j], axis=1)


def neumann_rhs(vol_all, pairs, is_fluid_nbr, force_marker_all, rho):
    """Known part of the wall terms of row i (§5):

        sum_{j boundary} 2 V_j F_ij rho f_J . (x_i - x_j)

    i.e. the boundary particle takes P_j = (1 - beta_N) P_i + rho f_J . (x_j - x_i).
    [beyond the thesis] METHOD.md §5 writes P_j = (1 - beta_N) P_i - d_j rho f_J . n_j:
    that treats P_i as the surface pressure (the flux is cut by d_j / (d_j + distance
    of i to the wall), and a tank at rest starts with ~40 % of its hydrostatic
    pressure), and it carries no pressure along a wall, so a side-wall particle below
    or above i gets P_i: in 3D the tank's vertical edges then start a slow convection
    (0.05 m/s within 0.4 s). Carrying the pressure from x_i to x_j with the gradient
    rho f (the wall pressure of Adami et al. 2012) is exact at rest for every wall
    orientation and keeps dP/dn = rho f . n; the matrix is unchanged (still symmetric).
    """
    carry = jnp.sum(operators.gather(force_marker_all, pairs) * pairs.rij, axis=-1)
    term = 2.0 * operators.gather(vol_all, pairs) * pairs.f * rho * carry
    return jnp.sum(jnp.where(is_fluid_nbr, 0.0, term), axis=1)


def lagged_beta(p_prev_rows, vol_all, pairs, is_fluid_nbr, beta_n):
    """sum_{j boundary} 2 V_j F_ij beta_N P_i^n: the beta_N term lagged by one step.

    [beyond the thesis] beta_N P_i stays in the matrix diagonal (as in the thesis, it
    keeps CG well conditioned), and the same term at the previous pressure goes to the
    right-hand side, so the Neumann condition is not biased by beta_N P_i: the thesis'
    (1 - beta_N) P_i shifts the wall pressure by 1.5 % of the local pressure, which at
    depth H is 0.015 H / d times the hydrostatic step rho g d across the wall (0.75 at
    H = 0.5 m, d = 10 mm). Lagged, the bias is beta_N (P^{n+1} - P^n): zero at rest.
    """
    c = 2.0 * operators.gather(vol_all, pairs) * pairs.f * beta_n
    return jnp.sum(jnp.where(is_fluid_nbr, 0.0, c), axis=1) * p_prev_rows


def source(div_star, ksum, cr, eps, rho, alpha_r, dt, ksum_ref, relax):
    """Right-hand side of §5 before scaling (R,):

        (Cr/eps) (rho/dt <div UD*> + alpha_r rho_hat (s0 - sum_j V_j W_ij) / dt^2)

    [beyond the thesis] two refinements of the density-invariance term:
    ``ksum_ref`` s0 is the kernel sum of the initial lattice (``kernels.lattice_sum``,
    0.99976 in 2D) instead of 1, so that the initial state is at rest; and the term is
    applied only where ``relax`` is True: rows with no free-surface particle in their
    support. Near a free surface the kernel sum is short because the support is cut,
    not because the fluid is expanded (1 - sum ~ 0.1 one layer below the surface, which
    at alpha_r = 0.01, dt = 1 ms is a source 20 times rho g / d).
    """
    rho_hat = eps * rho
    relaxation = jnp.where(relax, alpha_r * rho_hat * (ksum_ref - ksum) / dt**2, 0.0)
    return (cr / eps) * (rho / dt * div_star + relaxation)


def relaxed_rows(interior, near_surface, ksum, ksum_ref, mode: str):
    """The rows where the density-invariance term of :func:`source` acts (R,) bool.

    "off": the interior rows with no free-surface particle in their support (their
    kernel sum is short of s0 because the support is cut). [beyond the thesis]
    "compressed": also the interior rows next to the surface whose kernel sum is above
    s0, which a cut support cannot explain: they are compressed, and the term pushes
    them apart. Without it the layers under a surface at rest slide into the gaps of
    the ones below (the 3-D partition) and the level sinks.
    """
    if mode == "compressed":
        return interior & (~near_surface | (ksum > ksum_ref))
    return interior & ~near_surface


def consistent_source(div_dyn, ksum, eps, rho, alpha_r, dt, ksum_ref, relax):
    """Right-hand side of the consistent PPE (``SceneFacts.ppe_form = "consistent"``), (R,):

        rho/dt <div UD'> + alpha_r rho_hat (s0 - sum_j V_j W_ij) / dt^2

    [beyond the thesis] §5 multiplies the whole right-hand side by Cr'/eps (Cr' = Cr
    times the implicit-drag factor) and leaves the Laplacian plain, so it solves
    (eps/Cr') lap P where the corrector's divergence asks for div((eps/Cr') grad P):
    the two differ by grad(eps/Cr') . grad P, which is rho g times the jump of eps/Cr'
    across a material's surface. The consistent form solves

        sum_j 2 V_j F_ij k_ij (P_i - P_j - rho f_ij . (x_i - x_j)) = rhs_i,

    k_ij the pair mobility (``pair_mobility``), f = g + the viscous term (the body force
    of the predictor, carried by ``force_term``), UD' = UD* - (eps dt / Cr') f. At rest
    the hydrostatic pressure of any particle arrangement solves it exactly; a boundary
    pair, whose P_j carries rho f_J already (``neumann_rhs``), contributes only
    beta_N. ``relax`` as in :func:`source` (the caller leaves out the rows whose support
    mixes lattices: ``step.mixed_lattice``).
    """
    relaxation = jnp.where(relax, alpha_r * eps * rho * (ksum_ref - ksum) / dt**2, 0.0)
    return rho / dt * div_dyn + relaxation


def _project(x, singular):
    return x - jnp.mean(x) if singular else x


def pcg(mv, b, x0, precond, rtol, maxiter: int, singular: bool = False):
    """Preconditioned CG (the algorithm of jax.scipy.sparse.linalg.cg).

    ``precond``: the inverse diagonal (Jacobi) or a function r -> B r (symmetric
    positive definite B). Returns (x, (iterations, relative residual |b - M x| / |b|)).
    """
    apply = precond if callable(precond) else (lambda r: precond * r)
    b = _project(b, singular)
    bnorm2 = jnp.vdot(b, b)
    tol2 = rtol**2 * bnorm2
    x0 = _project(x0, singular)
    r0 = b - mv(x0)
    z0 = apply(r0)
    init = (x0, r0, z0, z0, jnp.vdot(r0, z0), jnp.vdot(r0, r0), jnp.zeros((), jnp.int32))

    def cond(state):
        *_, rr, k = state
        return (rr > tol2) & (k < maxiter)

    def body(state):
        x, r, z, p, gamma, _, k = state
        ap = mv(p)
        alpha = gamma / jnp.vdot(p, ap)
        x = x + alpha * p
        r = r - alpha * ap
        z = apply(r)
        gamma_new = jnp.vdot(r, z)
        p = z + (gamma_new / gamma) * p
        return x, r, z, p, gamma_new, jnp.vdot(r, r), k + 1

    x, *_, k = lax.while_loop(cond, body, init)
    x = _project(x, singular)
    res = b - mv(x)
    rel = jnp.sqrt(jnp.vdot(res, res) / jnp.where(bnorm2 > 0, bnorm2, 1.0))
    return x, (k, rel)


def warm_start(x0, b, rhs):
    """Initial guess for M x = rhs from the guess x0 of M x = b: x0 <b, rhs> / <b, b>.

    ``lax.custom_linear_solve`` uses one solve function for the primal system and for the
    tangent (forward mode) and cotangent (reverse mode) systems, whose right-hand sides
    have other scales and directions. For the primal rhs = b the factor is exactly 1 (the
    solver's warm start from the previous pressure, unchanged bit for bit); a derivative
    system starts from x0 scaled to its rhs' component along b, so its initial residual
    is of the size of its own rhs (warm-started from x0 itself, a small tangent needed
    ~5 times the iterations).
    """
    bb = jnp.vdot(b, b)
    ok = bb > 0.0
    return x0 * jnp.where(ok, jnp.vdot(b, rhs) / jnp.where(ok, bb, 1.0), 0.0)


def solve(system: System, b, x0, rtol, maxiter: int):
    """Solve M p = b; returns (p, (iterations, relative residual)). Differentiable.

    Derivatives are implicit (``lax.custom_linear_solve``: one more solve with M, whose
    start is :func:`warm_start`); the warm start x0 and the preconditioner carry no
    derivative (the solution does not depend on them).
    """
    precond = preconditioner(system)
    mv = lambda v: matvec(system, v)  # noqa: E731

    def _solve(matvec_fn, rhs):
        start = warm_start(x0, b, rhs)
        return pcg(matvec_fn, rhs, start, precond, rtol, maxiter, system.singular)

    return lax.custom_linear_solve(mv, b, solve=_solve, symmetric=True, has_aux=True)
