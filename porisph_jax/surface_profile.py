"""The free-surface profile: per column, the top eta of the water connected to its foot.

Columns are vertical strips along x (2-D) or cells in x-y (3-D) over the scene's extent
(:func:`columns`): of width about d, and about the pore spacing d / eps0^(1/D)
(``scene.porous_spacing``) over a porous material's extent along an axis, so that a
column through the material holds one line of its pore water.

Per column and frame (:func:`eta`) the column's particles are the fluid particles whose
centre lies within max(w, delta_i) / 2 of the column's centre along each horizontal axis
(w the column's width, delta_i = V_i^(1/D) the particle's own spacing, so that a column
narrower than a lattice still holds one of its lines) and the boundary particles inside
it. Ordered by height, they are connected from the lowest up to the first gap between
two consecutive ones larger than the larger of their kernel supports 2 hk delta / d
(2.4 delta at hk = 1.2 d), except between two boundary particles: a solid is continuous,
so water on a submerged or overtopped structure counts. Water above that gap (a drop, a
splash separated from the body by more than a kernel support) does not count, nor does
water in flight above a dry floor. eta = max (z_i + delta_i / 2) over the connected
fluid: a particle stands for a cell of height delta_i, so the water surface lies half a
spacing above the top particle's centre (as for ``free_surface.dirichlet_value``); NaN in
a column with no connected fluid (dry).

Only numpy: it runs on the output frames, outside the traced step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from porisph_jax import kernels, scheme
from porisph_jax.scene import fitted_axis, porous_spacing

_TOL = 1e-9  # a fraction of d: bounds closer than this coincide


@dataclass(frozen=True)
class Columns:
    """The columns of a scene: edges (H,) tuple of the edge arrays along each horizontal
    axis [m] (H = D - 1), the columns being their product in C order; dx: d [m];
    h_over_d: hk / d (the kernel support 2 hk delta / d links two particles)."""

    edges: tuple[np.ndarray, ...]
    dx: float
    h_over_d: float

    @property
    def centres(self) -> np.ndarray:
        """(C, H) the columns' centres [m] in C order over the axes."""
        mids = [0.5 * (e[1:] + e[:-1]) for e in self.edges]
        grid = np.meshgrid(*mids, indexing="ij")
        return np.stack([g.ravel() for g in grid], axis=1)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(e) - 1 for e in self.edges)


def axis_edges(lo: float, hi: float, d: float, spans) -> np.ndarray:
    """Column edges on [lo, hi] [m]: ``spans`` (a, b, spacing) hold equal cells of about
    their spacing (overlapping spans merged, the smaller spacing kept), the rest equal
    cells of about d (``scene.fitted_axis``: round(length / spacing) cells, at least 1)."""
    pieces = []
    for a, b, s in sorted((max(a, lo), min(b, hi), s) for a, b, s in spans):
        if b - a <= _TOL * d:
            continue
        if pieces and a < pieces[-1][1] - _TOL * d:
            pa, pb, ps = pieces[-1]
            pieces[-1] = (pa, max(pb, b), min(ps, s))
        else:
            pieces.append((a, b, s))
    edges, start = [lo], lo
    for a, b, s in pieces + [(hi, hi, d)]:
        for a0, b0, spacing in ((start, a, d), (a, b, s)):
            if b0 - a0 > _TOL * d:
                centres, widths = fitted_axis(a0, b0, spacing, (), d)
                edges.extend(centres + 0.5 * widths)
        start = max(start, b)
    return np.asarray(edges)


def columns(cfg, x0) -> Columns:
    """The columns of a config's scene: over the extent of its particles ``x0`` (N, D)
    [m] at the start (fluid and boundary, a half spacing d / 2 beyond their centres), pore
    spacing over each ``[[porous]]`` material's bounds (module doc)."""
    d, dim = cfg.scene.dx, cfg.scene.dim
    x0 = np.asarray(x0, float)
    edges = []
    for k in range(dim - 1):
        spans = []
        for material in cfg.porous:
            lo, hi = material.geometry().bounds()
            spans.append((float(lo[k]), float(hi[k]), porous_spacing(material.eps0, d, dim)))
        lo, hi = x0[:, k].min() - 0.5 * d, x0[:, k].max() + 0.5 * d
        edges.append(axis_edges(float(lo), float(hi), d, spans))
    return Columns(tuple(edges), float(d), scheme.h_over_d(cfg))


def _members(cols: Columns, xh, delta, fluid):
    """(particle, column) pairs: fluid within max(w, delta) / 2 of a column's centre along
    every axis, boundary particles (``~fluid``) inside their column. xh (n, H), delta
    (n,) [m]."""
    n = len(xh)
    cand = np.ones((n, 1), bool)
    flat = np.zeros((n, 1), np.int64)
    for k, e in enumerate(cols.edges):
        m = len(e) - 1
        own = np.searchsorted(e, xh[:, k], side="right") - 1
        offsets = np.arange(-2, 3)
        j = own[:, None] + offsets[None, :]
        ok = (j >= 0) & (j < m)
        jc = np.clip(j, 0, m - 1)
        centre, width = 0.5 * (e[jc + 1] + e[jc]), e[jc + 1] - e[jc]
        near = np.abs(xh[:, k, None] - centre) <= 0.5 * np.maximum(width, delta[:, None])
        near = np.where(fluid[:, None], near, offsets[None, :] == 0)
        ok &= near
        cand = (cand[:, :, None] & ok[:, None, :]).reshape(n, -1)
        flat = (flat[:, :, None] * m + jc[:, None, :]).reshape(n, -1)
    rows, slots = np.nonzero(cand)
    return rows, flat[rows, slots]


def eta(cols: Columns, x_fluid, delta_fluid, x_boundary) -> np.ndarray:
    """(C,) eta [m] of every column (module doc); x_fluid (n_fluid, D) and delta_fluid
    (n_fluid,) [m] the fluid particles' positions and spacings V_i^(1/D), x_boundary
    (n_solid, D) the boundary particles'. NaN for a dry column."""
    x_fluid, x_boundary = np.asarray(x_fluid, float), np.asarray(x_boundary, float)
    x = np.concatenate([x_fluid, x_boundary])
    delta = np.concatenate([np.asarray(delta_fluid, float), np.full(len(x_boundary), cols.dx)])
    fluid = np.arange(len(x)) < len(x_fluid)
    keep = np.all(np.isfinite(x), axis=1) & np.isfinite(delta)
    idx = np.flatnonzero(keep)
    rows, col = _members(cols, x[idx, :-1], delta[idx], fluid[idx])
    p = idx[rows]
    z, dp, fl = x[p, -1], delta[p], fluid[p]
    order = np.lexsort((z, col))
    col, z, dp, fl = col[order], z[order], dp[order], fl[order]
    link = kernels.SUPPORT * cols.h_over_d * dp
    same = col[1:] == col[:-1]
    gap = (z[1:] - z[:-1]) > np.maximum(link[1:], link[:-1])
    broken = same & gap & (fl[1:] | fl[:-1])
    breaks = np.concatenate([[0], np.cumsum(broken)])
    first = np.concatenate([[True], ~same])
    group = np.cumsum(first) - 1
    connected = breaks == breaks[first][group]
    out = np.full(int(np.prod(cols.shape)), np.nan)
    top = connected & fl
    np.fmax.at(out, col[top], z[top] + 0.5 * dp[top])
    return out
