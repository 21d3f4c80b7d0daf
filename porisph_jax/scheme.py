"""The numerical scheme: one method for every scene (``numerics.scheme``).

A scene's config sets geometry, materials, resolution, times and outputs; the numerics
follow from the scheme and from the scene itself:

* ``"porisph"`` (the default), the method of this code (``docs/numerics.md``): the
  consistent PPE div(k grad P) with the body force carried in the pairs
  (``ppe.consistent_source``); the pressure gradient by the row's support (the
  symmetric form in open water on one lattice, the minimum-pressure form renormalised
  by L_i^-1 inside a material and where lattices meet, ``step``); the free-surface value
  half a spacing outside the surface particles (``free_surface.dirichlet_value``); the
  density-invariance term kept in the rows next to the surface where they are
  compressed (``ppe.relaxed_rows``) and where lattices meet, aimed at the fill's kernel
  sum in the rows that met in the fill (``step.initial_kernel_sum``), at the lattice's
  s0 in the others; a wall covers in
  the free-surface scan only behind its surface (``free_surface.behind_walls``), and
  its particles above the water are air to the free-surface rows
  (``boundary.submerged``).
* ``"thesis"``, the seed thesis' method as written, for comparison: its PPE (§5 as
  written), the symmetric pressure gradient without any correction for the pore
  lattice, P = 0 on the free-surface particles, its cover rule, hk = 1.2 d.

What depends on the scene is derived from it (:func:`h_over_d`, :func:`coarse_cell`):
the kernel width from the smallest porosity, the interface terms wherever porosity
changes (only a porous scene traces them), the surface rules wherever there is a free
surface, the CG's coarse cells from the scene's size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from porisph_jax import kernels
from porisph_jax.state import coarse_grid_shape

H_OVER_D_2D = 1.2  # the thesis' hk / d
# [beyond the thesis] 3-D scenes at 1.3 d: at 1.2 d the water next to the side walls of a
# still 3-D tank starts to move within 0.1 s, the speed growing e-fold every 0.05 s (a
# sheet in the second layer from each wall); ``hydrostatic_3d`` ends 1 s 5.3 mm low at
# 1.2 d, within 0.42 mm at 1.3 d
H_OVER_D_3D = 1.3
MOMENT_TARGET = 0.9  # the pore lattice moment c the widened kernel reaches (:func:`h_over_d`)
H_OVER_D_MAX = 2.5
COARSE_CELL = 8  # coarse CG cells of 8 d (``ppe.with_coarse``) ...
COARSE_MIN_CELLS = 4  # ... once the box spans at least this many of them ...
MAX_COARSE_CELLS = 2048  # ... doubled while more (the coarse matrix is factorised densely)


@dataclass(frozen=True)
class Scheme:
    """The static choices of one scheme (their meaning: ``state.SceneFacts``)."""

    name: str
    ppe_form: str
    pressure_gradient: str
    surface_offset: bool
    surface_relaxation: str
    mixed_relaxation: str
    surface_wall_cover: str
    surface_dry_walls: bool  # dry wall particles are air to the surface rows (step)
    widen_kernel: bool  # hk widened for low porosity (:func:`h_over_d`)


PORISPH = Scheme(
    name="porisph",
    ppe_form="consistent",
    pressure_gradient="interface_shifted",
    surface_offset=True,
    surface_relaxation="compressed",
    mixed_relaxation="fill",
    surface_wall_cover="behind",
    surface_dry_walls=True,
    widen_kernel=True,
)
THESIS = Scheme(
    name="thesis",
    ppe_form="thesis",
    pressure_gradient="plain",
    surface_offset=False,
    surface_relaxation="off",
    mixed_relaxation="off",
    surface_wall_cover="particles",
    surface_dry_walls=False,
    widen_kernel=False,
)
SCHEMES = {s.name: s for s in (PORISPH, THESIS)}


def of(cfg) -> Scheme:
    """The scheme a config names (``numerics.scheme``)."""
    return SCHEMES[cfg.numerics.scheme]


def pore_moment(eps0: float, h_over_d: float, dim: int) -> float:
    """c of the pore water's lattice, spacing d / eps0^(1/D), for hk = h_over_d d
    (``kernels.lattice_moment_at``, in units d = 1)."""
    spacing = eps0 ** (-1.0 / dim)
    return float(kernels.lattice_moment_at(np.asarray(spacing), h_over_d, dim, 1.0))


def widened(eps0: float, dim: int, base: float) -> float:
    """The smallest hk / d >= ``base``, in steps of 0.1 up to :data:`H_OVER_D_MAX`, whose
    pore lattice moment c reaches :data:`MOMENT_TARGET` (:data:`H_OVER_D_MAX` if none
    does)."""
    start = round(10 * base)
    for k in range(start, round(10 * H_OVER_D_MAX) + 1):
        if pore_moment(eps0, k / 10, dim) >= MOMENT_TARGET:
            return k / 10
    return H_OVER_D_MAX


def base_h_over_d(dim: int) -> float:
    """hk / d of a scene without low porosity: 1.2 in 2-D (the thesis), 1.3 in 3-D."""
    return H_OVER_D_3D if dim == 3 else H_OVER_D_2D


def h_over_d(cfg) -> float:
    """The smoothing length hk / d of a scene.

    ``"porisph"``: :func:`base_h_over_d`, widened (:func:`widened`) until the pore water
    of the material with the smallest eps0 keeps a lattice moment c >= 0.9. Fluid in a
    material lies at the spacing d / eps0^(1/D): with hk = 1.2 d, c is 0.93 at eps0 =
    0.5, 0.77 at 0.4 and 0.08 at 0.2 (2-D), the diagonal neighbours leaving the support,
    and the gradient divided by c amplifies noise. ``"thesis"``: 1.2.
    """
    scheme = of(cfg)
    if not scheme.widen_kernel:
        return H_OVER_D_2D
    base = base_h_over_d(cfg.scene.dim)
    if not cfg.porous:
        return base
    eps0 = min(m.eps0 for m in cfg.porous)
    return widened(eps0, cfg.scene.dim, base)


def coarse_cell(box, dx: float) -> int:
    """The CG preconditioner's coarse cells in units of d (``ppe.with_coarse``):
    :data:`COARSE_CELL` once the box spans :data:`COARSE_MIN_CELLS` of them along its
    longest side (doubled while the grid would hold more than :data:`MAX_COARSE_CELLS`),
    else 0 (Jacobi only: a small scene converges in a few dozen iterations without
    it). Jacobi's CG needs iterations that grow like 1/d; the coarse solve removes the
    long wavelengths (at d = 10 mm the caisson's median CG drops from 224 to 34)."""
    if max(box) / (COARSE_CELL * dx) < COARSE_MIN_CELLS - 1e-9:
        return 0
    cell = COARSE_CELL
    while n_coarse(box, dx, cell) > MAX_COARSE_CELLS:
        cell *= 2
    return cell


def n_coarse(box, dx: float, cell: int) -> int:
    """Coarse cells over the box (0 without them), as ``SceneFacts.n_coarse``."""
    return math.prod(coarse_grid_shape(box, cell * dx)) if cell else 0
