"""Free-surface detection, porosity adapted (METHOD.md §7, Marrone et al. 2010, T3.18-T3.24).

lambda_i is the smallest eigenvalue of L_i = sum_j V_j (x_j - x_i) (x) grad W_ij:
lambda <= 0.20 free surface, lambda > 0.75 interior, in between the umbrella scan:
i is on the surface unless a neighbour lies in the cone of half-angle pi/4 around the
outward normal (|x_j - x_i| < sqrt(2) H_i) or in the scan disc |x_j - T| < H_i beyond it,
with T = x_i + H_i n_i and H_i = hk / eps_i^(1/D) (1.2 d / eps_i^(1/D) in the thesis).
With ``SceneFacts.surface_wall_cover = "behind"`` (the scheme's) a wall particle covers
only where T lies behind its wall's surface (:func:`behind_walls`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp

from porisph_jax import operators, small_linalg
from porisph_jax.state import _pytree

LAMBDA_SURFACE = 0.20
LAMBDA_INTERIOR = 0.75
# The name scope of the detection's equations; a scene without a free surface traces
# none of them (tests/test_step.py).
SCOPE = "free_surface"


def smallest_eigenvalue(lmat):
    """Smallest eigenvalue of the symmetric part of L, shape (R,)."""
    sym = 0.5 * (lmat + jnp.swapaxes(lmat, -1, -2))
    return small_linalg.smallest_symmetric_eigenvalue(sym)


def outward_normal(lmat, vol_all, pairs, lam):
    """n_i = l / |l|, l = -L_i^-1 sum_j V_j grad W_ij (§7); unit vectors, (R, D)."""
    gsum = jnp.sum(operators.gather(vol_all, pairs)[..., None] * pairs.gw, axis=1)
    ok = lam > 1e-3
    vec = -small_linalg.solve_where(ok, lmat, gsum)
    norm = operators.safe_norm(vec)
    has = norm > 0.0
    return jnp.where(has[:, None], vec / jnp.where(has, norm, 1.0)[:, None], 0.0)


@_pytree
@dataclass(frozen=True)
class SurfaceGeometry:
    """Per-row kernel geometry shared by detection and the surface gradient (§7).

    lmat: (R, D, D) L_i; lam: (R,) its smallest eigenvalue; normal: (R, D) outward n_i.
    """

    lmat: jax.Array
    lam: jax.Array
    normal: jax.Array


def surface_geometry(vol_all, pairs) -> SurfaceGeometry:
    """L_i, lambda_i and n_i of the rows, computed once per step."""
    with jax.named_scope(SCOPE):
        lmat = operators.correction_matrix(vol_all, pairs)
        lam = smallest_eigenvalue(lmat)
        normal = outward_normal(lmat, vol_all, pairs, lam)
    return SurfaceGeometry(lmat=lmat, lam=lam, normal=normal)


def detect(vol_all, pairs, eps_rows, facts, geometry: SurfaceGeometry | None = None, boundary=None):
    """Boolean (R,) free-surface flag for the fluid rows (§7).

    ``boundary``: the scene's ``Boundary``, needed with ``facts.surface_wall_cover ==
    "behind"`` (the scheme's, :func:`behind_walls`) in a scene with walls.
    """
    if facts.surface_wall_cover == "behind" and facts.n_wall > 0 and boundary is None:
        raise ValueError(
            "free_surface.detect: a scene with walls needs its boundary (the cover rule "
            "reads the walls' surfaces): pass boundary=scene.boundary"
        )
    geometry = geometry if geometry is not None else surface_geometry(vol_all, pairs)
    with jax.named_scope(SCOPE):
        big_h = facts.h / eps_rows ** (1.0 / facts.dim)
        cover = pairs.valid
        if facts.surface_wall_cover == "behind" and facts.n_wall > 0:
            cover = cover & behind_walls(geometry.normal, big_h, pairs, boundary, facts)
        return _umbrella(geometry, pairs, big_h, cover)


def behind_walls(normal, big_h, pairs, boundary, facts):
    """(R, K) bool: neighbour j may cover row i in the umbrella scan (§7).

    [beyond the thesis] True for fluid and thin-wall neighbours; a wall particle j
    covers only where the scan point T_i = x_i + H_i n_i lies behind its wall's
    surface, the plane through its marker X_j = x_j + d_j n_j with normal n_j:
    (T_i - X_j) . n_j = r_ij . n_j + H_i n_i . n_j - d_j < 0. Then the void that n_i
    points into is the wall. With every wall particle covering (the thesis), a pore
    particle at the wetting front beside a side wall is covered by the wall particles
    below it in its cone of radius sqrt(2) H_i (31 mm at eps = 0.4, hk = 1.4 d), takes a
    PPE pressure instead of the surface's and is pushed down ahead of the front
    (``water_clock``). A particle on a floor (n_i down) or
    against a wall (n_i into it) is still covered.
    """
    nf = facts.n_fluid
    jb = jnp.clip(pairs.j - nf, 0, facts.n_solid - 1)
    n_j = boundary.normal[jb]
    height = (
        jnp.sum(pairs.rij * n_j, axis=-1)
        + big_h[:, None] * jnp.sum(normal[:, None, :] * n_j, axis=-1)
        - boundary.dist[jb]
    )
    is_wall = (pairs.j >= nf) & (pairs.j < nf + facts.n_wall)
    return ~is_wall | (height < 0.0)


def _umbrella(geometry: SurfaceGeometry, pairs, big_h, cover):
    """The thresholds on lambda_i and the umbrella scan of :func:`detect`; ``cover``
    (R, K): the pairs that may cover (valid, and :func:`behind_walls` where it acts)."""
    lam, normal = geometry.lam, geometry.normal
    xji = -pairs.rij
    r = jnp.where(pairs.valid, pairs.r, jnp.inf)
    near = r < math.sqrt(2.0) * big_h[:, None]
    cos_angle = jnp.sum(xji * normal[:, None, :], axis=-1)
    in_cone = near & (cos_angle > math.cos(math.pi / 4.0) * r)
    to_scan = xji - big_h[:, None, None] * normal[:, None, :]
    in_disc = ~near & (jnp.sum(to_scan**2, axis=-1) < big_h[:, None] ** 2)
    covered = jnp.any(cover & (in_cone | in_disc), axis=1)
    return (lam <= LAMBDA_SURFACE) | ((lam <= LAMBDA_INTERIOR) & ~covered)


def dirichlet_value(force_rows, normal, vol_rows, rho, dim: int):
    """Free-surface pressure P_i = rho max(0, -f_i . n_i) delta_i / 2, delta_i = V_i^(1/D).

    [beyond the thesis] The thesis sets P = 0 on the free-surface particles. A particle
    stands for a cell of size delta_i, so the water surface lies half a spacing outside
    it: P = 0 there and the quasi-static gradient rho f carry the pressure to the
    particle. With P = 0 at the particle the whole column's pressure is short by
    rho g delta / 2, i.e. delta / (2 H) of rho g H: 1 % for d = 10 mm under 0.5 m, 3.3 %
    for the 3D column (d = 20 mm, H = 0.3 m). ``n`` is the outward normal of §7; the
    max(0, .) keeps the value >= 0 where the force points out of the fluid (overhangs,
    the underside of a jet), where the particle keeps P = 0.
    """
    outward = -jnp.sum(force_rows * normal, axis=-1)
    return rho * jnp.maximum(outward, 0.0) * 0.5 * vol_rows ** (1.0 / dim)


def mirrored_gradient(grad_rows, geometry: SurfaceGeometry):
    """Pressure gradient of free-surface particles: (G . n) / max(n.L.n, 1/2) n (R, D).

    [beyond the thesis] A free-surface particle has no neighbours on its air side, so
    the difference sum G = sum_j V_j (P_j - P_i) grad W_ij (``operators.
    gradient_difference``; the §3 symmetric sum is the same where P_i = 0), which for a
    linear field is L^T grad P, sees only the filled part of its support: under a flat
    surface n.L.n is 1/2 and the top layer feels half the hydrostatic gradient (it falls at g/2 and
    sinks into the next layer). Dividing the normal part by n.L.n restores it (the image
    P -> -P across the surface does the same); the tangential part is dropped, as P = 0
    along the surface demands. The divisor is capped at 1/2 (at most the mirror image's
    doubling) so that splashes with an almost empty support are not amplified; a film
    on a wall, whose support the wall particles fill, keeps n.L.n ~ 1 and is not doubled.
    n is the outward normal of §7.
    """
    normal = geometry.normal
    nln = jnp.einsum("ri,rij,rj->r", normal, geometry.lmat, normal)
    scale = 1.0 / jnp.maximum(nln, 0.5)
    return (jnp.sum(grad_rows * normal, axis=-1) * scale)[:, None] * normal
