"""Neighbour search (cell lists) and per-step pair geometry.

One jax-md Dense neighbour list (``jax_md.partition.NeighborList``) serves the whole
scene. Its point set is the union

    [fluid | wall | thin wall | virtual markers of the boundary particles]

and only the pairs some operator uses are listed: a fluid row sees fluid and boundary
particles (the SPH sums of METHOD.md §3), a marker row sees fluid only (the Shepard
interpolation of §6), a boundary row sees nothing. ``neighbor_fn`` builds it in a cell
table of the fluid and boundary points, searched for the fluid and marker rows only
(jax-md's own builder, which searches every row among all points, gives the same rows;
a rebuild on its own costs it about six times as much, docs/performance.md). Boundary
particles and markers never move, so the skin test (jax-md's: a point moved by half
the skin) only fires when fluid has moved. The porous markers are not in it: they sit
on a lattice, where the kernel sums find them by index (``porisph_jax.marker_grid``).

Thin walls (METHOD.md §8) act as a mask on the pairs, traced only when
``facts.thin``: a pair (row, j) is kept only if the segment between the two crosses no
thin wall, except that a thin-wall particle is seen only through its own wall (and the
marker of thin-wall particle j measures fluid i only if x_j–x_i crosses j's wall).
The porous-marker sums ignore thin walls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import partition, space

from porisph_jax import kernels, xla_options
from porisph_jax.state import Boundary, SceneFacts, ThinWalls, _pytree

Array = jax.Array


def displacement(facts: SceneFacts):
    """Displacement ``d(Ra, Rb) = Ra - Rb`` of the scene's space (free or periodic)."""
    if facts.periodic:
        disp, _ = space.periodic(jnp.asarray(facts.box))
    else:
        disp, _ = space.free()
    return disp


def wrap(x, facts: SceneFacts):
    """Map positions back into the periodic box (identity in free space)."""
    if not facts.periodic:
        return x
    origin = jnp.asarray(facts.origin, x.dtype)
    box = jnp.asarray(facts.box, x.dtype)
    return origin + jnp.mod(x - origin, box)


def inside_box(x, facts: SceneFacts):
    """(n,) True for positions inside the neighbour-search box (always, if periodic)."""
    if facts.periodic:
        return jnp.ones(x.shape[:1], bool)
    rel = x - jnp.asarray(facts.origin, x.dtype)
    return jnp.all((rel >= 0.0) & (rel < jnp.asarray(facts.box, x.dtype)), axis=-1)


def markers(x, boundary: Boundary, facts: SceneFacts):
    """Virtual marker positions X_J = x_j + d_j n_j of the boundary particles (§6)."""
    xb = x[facts.n_fluid :]
    return xb + boundary.dist[:, None] * boundary.normal


def union_positions(x, boundary: Boundary, facts: SceneFacts):
    """Positions seen by the neighbour search, shifted into [0, box)."""
    origin = jnp.asarray(facts.origin, x.dtype)
    parts = [x]
    if facts.has_walls:
        parts.append(markers(x, boundary, facts))
    pts = jnp.concatenate(parts) if len(parts) > 1 else x
    return pts - origin


@dataclass(frozen=True)
class CellGrid:
    """Static cell grid of the neighbour search: ``per_side`` cells of size ``cell`` [m]
    per dimension (at least ``cutoff`` wide) over the search box, or no grid
    (``per_side`` None) in a box under three cutoffs wide, where every point is a
    candidate."""

    cutoff: float
    per_side: tuple[int, ...] | None
    cell: tuple[float, ...] | None

    @staticmethod
    def of(facts: SceneFacts) -> CellGrid:
        cutoff = kernels.SUPPORT * facts.h + facts.skin
        box = np.asarray(facts.box, float)
        if not np.all(cutoff < box / 3.0):
            return CellGrid(cutoff, None, None)
        per_side = np.floor(box / cutoff).astype(int)
        return CellGrid(cutoff, tuple(map(int, per_side)), tuple(map(float, box / per_side)))

    def hash(self, points):
        """(n,) flat cell index of each point (first coordinate fastest), points outside
        the box wrapped in."""
        per_side = np.asarray(self.per_side)
        cells = jnp.floor(points / jnp.asarray(self.cell, points.dtype)).astype(jnp.int32)
        return self.flat(jnp.mod(cells, per_side)), cells

    def flat(self, cells):
        mult = np.cumprod([1, *self.per_side[:-1]]).astype(np.int32)
        return jnp.sum(cells * mult, axis=-1)

    def near(self, cells):
        """(n, 3^D) flat indices of the cells around each of ``cells`` (n, D)."""
        dim = cells.shape[-1]
        shifts = np.stack(np.meshgrid(*[np.arange(-1, 2)] * dim, indexing="ij"), -1)
        shifts = shifts.reshape(-1, dim).astype(np.int32)
        return self.flat(jnp.mod(cells[:, None, :] + shifts, np.asarray(self.per_side)))


def cell_table(hashes, n_cells: int, capacity: int):
    """(n_cells, capacity) the points of each cell in increasing index, then the point
    count n; and each cell's occupancy (overflow where above ``capacity``)."""
    n = hashes.shape[0]
    order = jnp.argsort(hashes, stable=True)
    sorted_hash = hashes[order]
    first = jnp.searchsorted(sorted_hash, jnp.arange(n_cells, dtype=hashes.dtype))
    slot = jnp.arange(n) - first[sorted_hash]
    table = jnp.full((n_cells, capacity), n, jnp.int32)
    table = table.at[sorted_hash, slot].set(order.astype(jnp.int32), mode="drop")
    return table, jnp.bincount(hashes, length=n_cells)


def _compact(idx, keep, width: int, fill: int):
    """(Q, width): each row's kept entries of ``idx`` in order, then ``fill``; and the
    largest kept count (overflow when above ``width``)."""
    count = jnp.cumsum(keep, axis=1)
    slot = jnp.where(keep & (count <= width), count - 1, width)
    rows = jnp.arange(idx.shape[0])[:, None]
    out = jnp.full((idx.shape[0], width + 1), fill, jnp.int32).at[rows, slot].set(idx)
    return out[:, :width], jnp.max(count[:, -1], initial=0)


def _search(points, facts: SceneFacts, capacity):
    """(Q, C) candidates of the query rows (fluid, then markers) in the cell table of
    capacity ``capacity``, which of them to keep, and the fullest cell (0 without a
    grid)."""
    nf, npart = facts.n_fluid, facts.n_particles
    grid = CellGrid.of(facts)
    queries = jnp.concatenate([points[:nf], points[npart:]])
    if grid.per_side is None:
        every = jnp.arange(npart, dtype=jnp.int32)
        cand, largest = jnp.broadcast_to(every, (queries.shape[0], npart)), 0
    else:
        hashes, _ = grid.hash(points[:npart])
        table, occupancy = cell_table(hashes, math.prod(grid.per_side), capacity)
        _, cells = grid.hash(queries)
        cand = table[grid.near(cells).reshape(-1)].reshape(queries.shape[0], -1)
        largest = jnp.max(occupancy)
    disp = jax.vmap(jax.vmap(displacement(facts), (None, 0)))
    j = jnp.minimum(cand, npart - 1)
    near = (cand < npart) & (jnp.sum(disp(queries, points[j]) ** 2, -1) < grid.cutoff**2)
    rows = jnp.arange(queries.shape[0])[:, None]
    return cand, near & jnp.where(rows < nf, cand != rows, cand < nf), largest


def _build(points, err, facts: SceneFacts, capacity, width: int):
    """The list of ``points`` with cells of ``capacity`` and rows of ``width``."""
    return _assemble(points, _search(points, facts, capacity), err, facts, capacity, width)


def _assemble(points, found, err, facts: SceneFacts, capacity, width: int):
    """The list from the search's ``found`` = (candidates, keep, fullest cell)."""
    nf = facts.n_fluid
    cand, keep, largest = found
    n_all = points.shape[0]
    idx, most = _compact(cand, keep, width, n_all)
    blank = jnp.full((n_all - cand.shape[0], width), n_all, jnp.int32)
    err = err.update(partition.PartitionErrorCode.NEIGHBOR_LIST_OVERFLOW, most > width)
    if capacity is not None:
        err = err.update(partition.PartitionErrorCode.CELL_LIST_OVERFLOW, largest > capacity)
    return partition.NeighborList(
        idx=jnp.concatenate([idx[:nf], blank, idx[nf:]]),
        reference_position=points,
        error=err,
        cell_list_capacity=capacity,
        max_occupancy=width,
        format=partition.NeighborListFormat.Dense,
        cell_size=CellGrid.of(facts).cutoff,
        cell_list_fn=None,
        update_fn=_Update(facts),
    )


@dataclass(frozen=True)
class _Update:
    """``update(points, nbrs)``: rebuilt at the list's capacities if a point moved by
    half the skin, else unchanged (hashable by its facts, so lists of one scene share
    their compiled code)."""

    facts: SceneFacts

    def __call__(self, points, nbrs):
        return _update(points, nbrs, self.facts)


@partial(xla_options.jit, static_argnames="facts")
def _update(points, nbrs, facts: SceneFacts):
    def rebuild(nb):
        return _build(points, nb.error, facts, nb.cell_list_capacity, nb.max_occupancy)

    return jax.lax.cond(needs_rebuild(nbrs, points, facts), rebuild, lambda nb: nb, nbrs)


@partial(xla_options.jit, static_argnames="facts")
def _fullest_cell(points, facts: SceneFacts):
    grid = CellGrid.of(facts)
    hashes, _ = grid.hash(points[: facts.n_particles])
    return jnp.max(jnp.bincount(hashes, length=math.prod(grid.per_side)))


_search_jit = xla_options.jit(_search, static_argnames=("facts", "capacity"))
_assemble_jit = xla_options.jit(_assemble, static_argnames=("facts", "capacity", "width"))


def _allocate(points, facts: SceneFacts, capacity_multiplier: float):
    """A list sized for ``points``: cells and rows ``capacity_multiplier`` times the
    fullest (one search, compiled: a new scene costs one compilation, not one per op)."""
    capacity = None
    if CellGrid.of(facts).per_side is not None:
        capacity = int(int(_fullest_cell(points, facts)) * capacity_multiplier)
    found = _search_jit(points, facts, capacity)
    cand, keep, _ = found
    most = int(jnp.max(jnp.sum(keep, axis=1), initial=0))
    width = min(int(most * capacity_multiplier), cand.shape[1], max(points.shape[0] - 1, 1))
    err = partition.PartitionError(jnp.zeros((), jnp.uint8))
    return _assemble_jit(points, found, err, facts, capacity, width)


def neighbor_fn(facts: SceneFacts, capacity_multiplier: float = 1.3):
    """Neighbour-list builder for the scene's union point set, cutoff 2 hk plus
    ``facts.skin``: a ``jax_md.partition.NeighborListFns`` whose lists are jax-md
    Dense ``NeighborList``s (module docstring).

    Only the rows that list something are searched (fluid rows: fluid and boundary
    points; marker rows: fluid points), in a cell table of the fluid and boundary points
    alone; a row lists its neighbours cell by cell (the 3^D cells in a fixed order),
    in increasing index within a cell, so the order does not depend on the capacities
    (a reallocated list orders its rows as before). jax-md's own builder searches every
    row in a cell list of all points, whose capacity the markers double where they
    overlay the fluid near a wall: the same pairs (tests/test_neighbors.py); its rebuild
    alone costs about six times as much (less inside the step: docs/performance.md).
    """
    allocate = partial(_allocate, facts=facts, capacity_multiplier=capacity_multiplier)
    return partition.NeighborListFns(allocate, _Update(facts))


def update(nbrs, x, boundary: Boundary, facts: SceneFacts):
    """``nbrs`` updated to the particles at ``x`` (rebuilt if one moved by half the skin).

    The positions go in under ``stop_gradient``: the list's integer indices carry no
    derivative and its reference positions only feed the rebuild test, so neither mode
    of differentiation needs to trace the cell-list build (in reverse mode its
    temporaries would otherwise be stored for every step).
    """
    return nbrs.update(jax.lax.stop_gradient(union_positions(x, boundary, facts)))


def needs_rebuild(nbrs, positions, facts: SceneFacts) -> Array:
    """True if ``nbrs.update(positions)`` would rebuild: a point moved by more than half
    the skin since the last build (jax-md's test, with the scene's displacement)."""
    disp = jax.vmap(displacement(facts))(positions, nbrs.reference_position)
    return jnp.any(jnp.sum(disp**2, axis=-1) > (0.5 * facts.skin) ** 2)


def overflowed(nbrs) -> Array:
    """True if the neighbour (or cell) buffer overflowed: reallocate and redo the chunk."""
    return nbrs.did_buffer_overflow


@_pytree
@dataclass(frozen=True)
class Pairs:
    """Geometry of the (row, neighbour) pairs of a set of rows, padded pairs zeroed.

    j: (R, K) neighbour index into the SPH particles (clipped into range; padded pairs
    have ``valid`` False and zero weights); valid: (R, K) inside the support;
    rij: (R, K, D) x_row - x_j; r: (R, K); w: (R, K) W_ij; gw: (R, K, D) grad_i W_ij;
    f: (R, K) F_ij = r_ij . grad W_ij / (r^2 + eta^2), eta^2 = 1e-4 hk^2 (METHOD.md).
    """

    j: Array
    valid: Array
    rij: Array
    r: Array
    w: Array
    gw: Array
    f: Array


THIN_SCOPE = "thin_walls"  # name scope of the traced thin-wall code (tests/test_step.py)


def crossings(p, q, walls: ThinWalls, xp=jnp, closed_end: bool = False):
    """(..., W) bool: the segment p–q crosses thin wall w (METHOD.md §8).

    p, q: (..., D) [m]. The segment crosses w when p and q lie strictly on opposite
    sides of w's plane and the crossing point c = p + t (q - p), t = dp / (dp - dq),
    lies on the wall: its in-plane coordinates s_k = (c - o) . e_k / |e_k|^2 in [0, 1]
    (a closed wall: a segment through the tip or edge is blocked). A point on the
    plane is on neither side. ``closed_end``: a move p -> q from one side that ends on
    the plane crosses too (a particle's move, which must not leave it on the plane:
    from there its next move would pass to either side uncounted). ``xp``: jnp
    (traced) or numpy (set-up).
    """
    o, e, n = walls.origin, walls.edges, walls.normal
    dp = xp.sum((p[..., None, :] - o) * n, axis=-1)
    dq = xp.sum((q[..., None, :] - o) * n, axis=-1)
    straddle = (dp != 0.0) & (dp * dq <= 0.0) if closed_end else dp * dq < 0.0
    t = dp / xp.where(straddle, dp - dq, 1.0)
    c = p[..., None, :] + t[..., None] * (q - p)[..., None, :] - o  # (..., W, D)
    s = xp.einsum("...wd,wkd->...wk", c, e) / xp.sum(e * e, axis=-1)
    return straddle & xp.all((s >= 0.0) & (s <= 1.0), axis=-1)


def thin_owner(j, walls: ThinWalls, facts: SceneFacts):
    """(is_thin, owner): whether SPH index j is a thin-wall particle, and its wall."""
    first = facts.n_fluid + facts.n_wall
    is_thin = (j >= first) & (j < facts.n_particles)
    k = jnp.clip(j - first, 0, facts.n_thin - 1)
    return is_thin, walls.owner[k]


def seen(cross, is_thin, owner, xp=jnp):
    """(...,) bool: the §8 visibility of pairs whose segments cross the walls as
    ``cross`` (..., W): a thin-wall particle (``is_thin``) only through its own wall
    ``owner`` (...,) int, any other particle through no thin wall."""
    own = xp.take_along_axis(cross, owner[..., None], axis=-1)[..., 0]
    return xp.where(is_thin, own, ~xp.any(cross, axis=-1))


def fluid_visibility(walls: ThinWalls, facts: SceneFacts):
    """``visible(x_rows, x_nbrs, j) -> (R, K) bool`` for the fluid rows (§8): a thin-wall
    neighbour only through its own wall, any other neighbour through no thin wall."""

    def visible(x_rows, x_nbrs, j):
        cross = crossings(x_rows[:, None, :], x_nbrs, walls)
        return seen(cross, *thin_owner(j, walls, facts))

    return visible


def marker_visibility(x_solid, walls: ThinWalls, facts: SceneFacts):
    """``visible(x_markers, x_nbrs, j) -> (Nb, K) bool`` for the virtual-marker rows (§8):
    a wall marker measures fluid through no thin wall; the marker of thin-wall particle
    j measures fluid i only if the segment x_j–x_i crosses j's own wall."""
    rows = jnp.arange(facts.n_solid)
    is_thin, owner = thin_owner(rows + facts.n_fluid, walls, facts)

    def visible(x_markers, x_nbrs, j):
        start = jnp.where(is_thin[:, None], x_solid, x_markers)
        cross = crossings(start[:, None, :], x_nbrs, walls)
        return seen(cross, is_thin[:, None], jnp.broadcast_to(owner[:, None], j.shape))

    return visible


def crossed(x_old, x_new, walls: ThinWalls):
    """(n,) bool: the move x_old -> x_new crossed a thin wall or ended on one (the §8
    check)."""
    with jax.named_scope(THIN_SCOPE):
        return jnp.any(crossings(x_old, x_new, walls, closed_end=True), axis=-1)


def pair_geometry(x_rows, idx, x_all, facts: SceneFacts, visible=None) -> Pairs:
    """Pair geometry of rows at ``x_rows`` (R, D) with neighbours ``idx`` (R, K).

    ``visible(x_rows, x_nbrs, j) -> (R, K) bool``: an extra mask (the thin walls, §8).
    """
    h, dim = facts.h, facts.dim
    n = x_all.shape[0]
    j = jnp.minimum(idx, n - 1)
    disp = jax.vmap(jax.vmap(displacement(facts), (None, 0)), (0, 0))
    x_nbrs = x_all[j]
    rij = disp(x_rows, x_nbrs)
    r2 = jnp.sum(rij**2, axis=-1)
    valid = (idx < n) & (r2 < (kernels.SUPPORT * h) ** 2) & (r2 > 0.0)
    if visible is not None:
        with jax.named_scope(THIN_SCOPE):
            valid = valid & visible(x_rows, x_nbrs, j)
    r = jnp.sqrt(jnp.where(valid, r2, 1.0))
    rij = jnp.where(valid[..., None], rij, 0.0)
    wij = jnp.where(valid, kernels.w(r, h, dim), 0.0)
    gw = kernels.grad_w(rij, jnp.where(valid, r, 0.0), h, dim)
    f = jnp.sum(rij * gw, axis=-1) / (jnp.where(valid, r, 0.0) ** 2 + 1e-4 * h**2)
    return Pairs(j=j, valid=valid, rij=rij, r=r, w=wij, gw=gw, f=f)


def restrict(pairs: Pairs, keep) -> Pairs:
    """The pairs with only those where ``keep`` (R, K) holds, the others zeroed like
    padded pairs (a one-sided support, e.g. ``gauges``' in-material gradient)."""
    valid = pairs.valid & keep
    return Pairs(
        j=pairs.j,
        valid=valid,
        rij=jnp.where(valid[..., None], pairs.rij, 0.0),
        r=pairs.r,
        w=jnp.where(valid, pairs.w, 0.0),
        gw=jnp.where(valid[..., None], pairs.gw, 0.0),
        f=jnp.where(valid, pairs.f, 0.0),
    )


def _needs_walls(boundary, facts: SceneFacts):
    if facts.thin and (boundary is None or boundary.thin is None):
        raise ValueError("a scene with thin walls needs its Boundary (with .thin) here")
    return facts.thin


def fluid_pairs(x, nbrs, facts: SceneFacts, boundary: Boundary | None = None) -> Pairs:
    """Pairs of the fluid rows (neighbours: fluid and boundary particles), the thin
    walls' visibility applied (``boundary`` is needed then)."""
    idx = nbrs.idx[: facts.n_fluid]
    visible = fluid_visibility(boundary.thin, facts) if _needs_walls(boundary, facts) else None
    return pair_geometry(
        x[: facts.n_fluid],
        jnp.where(idx < facts.n_particles, idx, x.shape[0]),
        x,
        facts,
        visible,
    )


def _fluid_only(idx, facts: SceneFacts, n):
    return jnp.where(idx < facts.n_fluid, idx, n)


def marker_pairs(x, boundary: Boundary, nbrs, facts: SceneFacts) -> Pairs:
    """Pairs of the virtual-marker rows (neighbours: fluid only)."""
    start = facts.n_particles
    idx = _fluid_only(nbrs.idx[start : start + facts.n_solid], facts, x.shape[0])
    visible = None
    if _needs_walls(boundary, facts):
        visible = marker_visibility(x[facts.n_fluid :], boundary.thin, facts)
    return pair_geometry(markers(x, boundary, facts), idx, x, facts, visible)
