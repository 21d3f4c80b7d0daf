"""Kernel sums over the porous markers without a neighbour search (METHOD.md §2, §9).

The porous and wall markers are fixed and sit on one lattice, ``b0 + k s`` (k integer,
spacing s = d / ``marker_refine``, ``scene.porous_markers``). So the markers within a
support of a point x are found by index arithmetic: with k0 the lattice index nearest
to x, they are among ``k0 + o`` for the offsets o of the static stencil
``|o| s <= 2 hk + s sqrt(D) / 2`` (97 offsets in 2-D at the default refinement). A
:class:`MarkerGrid` maps each lattice cell to its marker (or to none); the sum

    sum_p W(x - x_p) a_p     over the markers p within 2 hk of x

is the same sum as over the pairs of a neighbour list, so the markers need not be in
the neighbour search (they would be 60 % of its points in the caisson, and most of its
cell capacity). In a periodic scene the lattice must tile the box (s divides it).

Everything here is traced in porous scenes only (``SceneFacts.porous``).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from porisph_jax import kernels, neighbors
from porisph_jax.state import MarkerGrid

_TOL = 1e-6  # markers off their lattice by more than this share of s: not one lattice


def offsets(spacing: float, h: float, dim: int) -> tuple[tuple[int, ...], ...]:
    """The stencil: integer offsets o with |o| s <= 2 hk + s sqrt(D) / 2 (module doc)."""
    reach = kernels.SUPPORT * h / spacing + 0.5 * math.sqrt(dim)
    n = math.ceil(reach)
    axes = np.meshgrid(*[np.arange(-n, n + 1)] * dim, indexing="ij")
    grid = np.stack([a.ravel() for a in axes], axis=1)
    keep = np.sqrt(np.sum(grid.astype(float) ** 2, axis=1)) <= reach + 1e-12
    return tuple(tuple(int(v) for v in row) for row in grid[keep])


def build(x_markers, spacing: float, h: float, periodic_box=None) -> MarkerGrid:
    """The :class:`MarkerGrid` of markers at ``x_markers`` (Np, D) [m] on one lattice of
    spacing ``spacing``; ``periodic_box``: (origin, lengths) of a periodic scene (the
    lattice must divide each length). Raises ValueError otherwise."""
    x = np.asarray(x_markers, float)
    n, dim = x.shape
    b0 = x[0]
    k = np.rint((x - b0) / spacing).astype(np.int64)
    off = np.max(np.abs(x - (b0 + k * spacing))) / spacing
    if off > _TOL:
        raise ValueError(f"porous markers are not on one lattice of spacing {spacing:g} m")
    if periodic_box is not None:
        lengths = np.asarray(periodic_box[1], float)
        cells = np.rint(lengths / spacing).astype(np.int64)
        if np.any(np.abs(cells * spacing - lengths) > _TOL * spacing):
            raise ValueError(
                f"the marker spacing {spacing:g} m does not divide the periodic box "
                f"{lengths.tolist()} m"
            )
        lo, shape = np.zeros(dim, np.int64), cells
        k = np.mod(k, cells)
    else:
        lo = k.min(axis=0)
        shape = k.max(axis=0) - lo + 1
    cell = np.full(int(np.prod(shape)), n, np.int32)
    cell[np.ravel_multi_index(tuple((k - lo).T), tuple(shape))] = np.arange(n, dtype=np.int32)
    return MarkerGrid(
        cell=jnp.asarray(cell),
        base=tuple(float(v) for v in b0),
        spacing=float(spacing),
        lo=tuple(int(v) for v in lo),
        shape=tuple(int(v) for v in shape),
        periodic=periodic_box is not None,
        offsets=offsets(spacing, h, dim),
        n_markers=int(n),
    )


def stencil(x, grid: MarkerGrid, h: float, dim: int, walls=None):
    """(R, S) marker index (``n_markers`` for none) and kernel weight W(x_i - x_p) of the
    stencil around each point x (R, D) [m]; zero weight outside the support and, with
    ``walls`` (``ThinWalls``), for a point-marker pair that crosses a thin wall."""
    base = jnp.asarray(grid.base, x.dtype)
    k0 = jnp.floor((x - base) / grid.spacing + 0.5).astype(jnp.int32)
    q = k0[:, None, :] + jnp.asarray(grid.offsets, jnp.int32)[None]  # (R, S, D)
    points = base + q.astype(x.dtype) * grid.spacing
    r = jnp.sqrt(jnp.sum((x[:, None, :] - points) ** 2, axis=-1))
    shape = jnp.asarray(grid.shape, jnp.int32)
    local = q - jnp.asarray(grid.lo, jnp.int32)
    if grid.periodic:
        local, inside = jnp.mod(local, shape), True
    else:
        inside = jnp.all((local >= 0) & (local < shape), axis=-1)
    flat = jnp.ravel_multi_index(tuple(jnp.moveaxis(local, -1, 0)), grid.shape, mode="clip")
    marker = jnp.where(inside, grid.cell[flat], grid.n_markers)
    support = (r < kernels.SUPPORT * h) & (marker < grid.n_markers)
    if walls is not None:
        support &= ~neighbors.crossed(x[:, None, :], points, walls)
    return marker, jnp.where(support, kernels.w(r, h, dim), 0.0)


def sums(x, grid: MarkerGrid, props, h: float, dim: int):
    """(R, C): sum_p W(x_i - x_p) props_p over the markers, ``props`` (Np, C) (§2)."""
    marker, w = stencil(x, grid, h, dim)
    padded = jnp.concatenate([props, jnp.zeros((1, props.shape[1]), props.dtype)])
    return jnp.einsum("rs,rsc->rc", w, padded[marker])


def shepard_to_markers(x, vol, values, grid: MarkerGrid, h: float, dim: int, walls=None):
    """The Shepard mean sum_i V_i W_pi a_i / sum_i V_i W_pi at every marker p of the
    points x (R, D) with volumes ``vol`` (R,) and ``values`` (R, ...) (0 with none), the
    transpose of :func:`sums` (§9: the fields on the porous markers). ``walls``: thin
    walls (``ThinWalls``) a point-marker pair may not cross (a sheet pile separates two
    heads, as for the gauges); None: all pairs count."""
    marker, w = stencil(x, grid, h, dim, walls)
    n_markers = grid.n_markers
    weight = (vol[:, None] * w).reshape(-1)
    idx = marker.reshape(-1)
    total = jnp.zeros(n_markers, x.dtype).at[idx].add(weight, mode="drop")
    flat = jnp.broadcast_to(values[:, None], marker.shape + values.shape[1:])
    flat = flat.reshape((-1,) + values.shape[1:])
    extra = (None,) * (values.ndim - 1)
    num = jnp.zeros((n_markers,) + values.shape[1:], values.dtype)
    num = num.at[idx].add(weight[(...,) + extra] * flat, mode="drop")
    has = total > 0.0
    return jnp.where(has[(...,) + extra], num / jnp.where(has, total, 1.0)[(...,) + extra], 0.0)
