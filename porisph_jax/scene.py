"""Particle generation: a validated :class:`SceneConfig` → the initial :class:`Scene`.

Numpy (float64) for the generation, converted to jnp arrays of the config dtype at the
end. The rules (see also METHOD.md Notation and §6):

* Fluid, on a lattice of spacing d at cell centres. A box [a, b] gets
  ``a + (i + 0.5) w`` for ``i < n = floor((b - a) / d)`` per axis, ``w = (b - a) / n``
  (= d for a box of whole cells; ``checks.fluid_cells``: a box of another extent keeps
  its faces, level and volume, its cells up to ``checks.STRETCH_MAX`` d wide, of
  volume prod(w)); a polygon (2D) gets the points of the global lattice (cell centres
  ``origin + (i + 0.5) d``, origin 0, or ``domain.min`` when periodic) inside it; a
  prism (3D: a polygon in x-z extruded across y over its span) the product of its
  section's polygon points (x, z) and a box's cells across the span (y), of volume
  d^2 w_y. Fluid points inside a wall solid (for a
  tank: anywhere outside its inner box, below the rim) or closer than d/2 to it are
  dropped; points of a later fluid object closer than d/2 to one of an earlier object
  are merged (kept once, with the earlier object's velocity).
* Walls, three layers deep (``wall_layers``: ceil(2 hk / d) for a kernel wider than
  1.5 d, ``scheme.h_over_d``): the global-lattice points inside each solid within 3 d of
  its fluid-facing surface (a Tank: its square-cornered shell of thickness 3 d, corner
  regions included), each with the exact ``normal`` (solid → fluid) and ``dist`` of
  :mod:`porisph_jax.geometry`, so that the virtual marker ``x + dist * normal`` lies on
  the surface (§6); ``slip`` 1.0 for "slip", 0.0 for "no-slip". A lattice point shared by
  overlapping solids is kept once, from the solid with the smaller ``dist``. A box
  whose lower corner is off the global lattice gets the lattice of spacing d anchored
  at that corner instead (deduplicated against the other walls by position, to 1e-6
  d), and no box lays a point closer than d/4 to its surface (``ON_FACE``: a face
  through a particle column); a polygon or a prism lays all its global-lattice points.
  [beyond the thesis] The caisson's base (z = 0.43 m) is
  off the global lattice at d = 20 mm and its harbour face (x = 0.185 m) at d = 10
  mm: both carried wall particles on the face itself (dist 0), which the water
  reached. At d = 20 mm Case 2's exit gradient read 0.112 against the steady
  solver's 0.062, and 0.065 with these rules (docs/method.md §10).
* Porous materials (METHOD.md §2): markers on the global lattice of spacing
  d / ``numerics.marker_refine`` inside each material (a point shared by two materials
  belongs to the first), except inside or within half a marker spacing of a wall
  solid (the markers tile the space the fluid can fill), and wall markers: the same
  lattice inside the wall solids, within a kernel support of the solid surface and of
  a porous marker; they give the wall sum Sw of §2 on the porous markers' lattice (with
  the wall particles' coarser lattice the porosity of the first fluid layer at a wall
  came out 0.411 instead of 0.4, 0.423 in a corner). Marker volume
  (d / marker_refine)^D. [beyond the thesis] The default
  refinement 2 cuts the ripple of the marker kernel sum over a lattice cell from
  0.5 % (markers at d) to 0.03 %; the porosity of a particle deep inside a material
  then varies by 3e-4 (1 - eps0) with its position instead of 5e-3 (1 - eps0), which in
  fine sand (a ~ (1 - eps)^2 / eps^3) made the Darcy velocity vary by 13 % across it. Fluid laid
  inside a material is laid at the spacing d / eps0^(1/D) instead, so that it starts at
  rest (its apparent volume m / (eps0 rho) is its lattice cell). Where a fluid box
  meets a porous box, the box they share is filled with round(extent / spacing) cells
  per axis (the spacing adjusted to fill it exactly, as a periodic box needs).
  Otherwise the material's bounding box (cut to the fluid's along the axes where the
  fluid spans one interval: every axis of a box, y of a prism, :func:`interval_axes`)
  is filled the same way along the vertical axis and along the axes where both shapes
  span one interval (y, where a prism meets a prism or a box; every axis, where a
  rectangle meets a box), and along each other axis with the exact spacing from its
  lower bound; the points are then clipped to both shapes. An
  axis-aligned thin wall crossing that box cuts it along its normal, and each piece
  is filled with a whole number of cells. So the top of the box (a mound's crest
  under a caisson base) and a sheet pile lie half a cell from the nearest fluid, as
  on an open-water lattice. [beyond the thesis] With the lattice anchored at the
  mound's toe in every axis, the Case 2 caisson's top row lay 12 mm below the base
  and a column 13 mm from the sea-side pile (half a cell is 7 mm). The cell between
  the piles, closed above, never filled those voids, and its heads swung by up to
  0.18 m (docs/method.md §10).
* Thin walls (METHOD.md §8): per [[thin_wall]], points along the wall at the centres
  ``(i + 0.5) / m`` of ``m = round(length / d)`` cells per edge, continued for three
  cells past each end (``-3 <= i < m + 3``), each repeated in three layers at d/2,
  3d/2, 5d/2 on each side. [beyond the thesis] The continuation past a free end (the
  thesis' partitions have none): a ray from side A that crosses the wall near its end
  reaches points of side B beyond the end, which the visibility rule hides as fluid
  and must show as solid; without them the support of a fluid particle next to a
  submerged tip lacks up to 4 % of its kernel sum, a sink that draws the water
  through the tip (0.5 m/s within 0.1 s at d = 20 mm). A particle on side +n gets
  ``normal = -n`` (towards the side it serves, across the wall) and ``dist`` its layer
  offset, so its marker ``x + dist * normal`` lies on the wall (or its continuation).
  They are laid inside wall solids too (a wall that pierces a tank floor fills the far
  side of the floor's supports). Fluid points closer than d/2 to a thin wall are
  dropped. Where a wall ends in a wall solid (a sheet pile under a caisson), the
  visibility rule uses the wall continued by those three cells (:func:`embedded`):
  otherwise a fluid particle just below the caisson base saw the caisson's wall
  particles beyond the pile, whose markers measure the pressure on the far side; in
  Case 2 that leak doubled the exit gradient (0.127 against the steady 0.062).
* Order: all fluid, then all walls, then all thin-wall particles (kind 2).
  ``mass = rho eps_cell V_cell`` (``rho d^D`` for walls and in open water of whole
  cells); fluid ``u`` = the object's initial velocity, walls 0; ``p = 0``,
  ``t = 0``, ``step = 0``; ``kind`` 0 fluid, 1 wall, 2 thin wall.
* Neighbour box (:class:`SceneFacts`): ``origin = min(x) - 4 d``,
  ``box = max(x) - min(x) + 8 d``; periodic: ``origin = domain.min``,
  ``box = domain.max - domain.min`` (fluid wrapped into it).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from porisph_jax import basins, checks, geometry, kernels, marker_grid, neighbors, scheme, timestep
from porisph_jax import boundary as bc
from porisph_jax import step as sph_step
from porisph_jax.config import ConfigError, FluidSpec, SceneConfig
from porisph_jax.state import (
    Boundary,
    Materials,
    Particles,
    PorousMarkers,
    Scene,
    SceneFacts,
    ThinWalls,
    make_params,
)

log = logging.getLogger(__name__)

WALL_LAYERS = 3  # wall depth in particle spacings (METHOD.md §6, thesis: three layers)
ON_FACE = 0.25  # a box's lattice points nearer its surface than this many d are not laid


def wall_layers(h_over_d: float) -> int:
    """Wall depth in spacings d: three (the thesis), or enough to fill the support
    2 hk of a wider kernel (``scheme.h_over_d``)."""
    return max(WALL_LAYERS, math.ceil(kernels.SUPPORT * h_over_d - 1e-9))


MARGIN = 4  # free space around the particles in the neighbour box, in spacings
_CHUNK = 1 << 17  # points per geometry query (bounds the (n, faces, D) temporaries)
_LATTICE_TOL = 1e-9  # relative to d: inclusive lattice bounds and distance thresholds


@dataclass(frozen=True)
class SceneNotes:
    """What the generation did, for the log and the run summary.

    n_fluid_candidates: fluid points laid by all fluid objects; n_fluid_in_walls: dropped
    as inside or closer than d/2 to a wall solid; n_fluid_merged: dropped as coinciding
    (< d/2) with a point of an earlier fluid object; n_fluid_wrapped: moved into the
    periodic box; n_wall_duplicates: wall points shared by overlapping solids (kept
    once); fluid_per_object, wall_per_object: particles kept per [[fluid]] / [[wall]];
    messages: warnings in words; fluid_laid_per_object: points laid per [[fluid]];
    fluid_lost_to_wall[i][k]: points of fluid[i] dropped for wall[k];
    wall_laid_per_object: wall points per [[wall]] before duplicates are removed (the
    last three feed :mod:`porisph_jax.checks`).
    """

    n_fluid_candidates: int
    n_fluid_in_walls: int
    n_fluid_merged: int
    n_fluid_wrapped: int
    n_wall_duplicates: int
    fluid_per_object: tuple[int, ...]
    wall_per_object: tuple[int, ...]
    messages: tuple[str, ...] = ()
    fluid_laid_per_object: tuple[int, ...] = ()
    fluid_lost_to_wall: tuple[tuple[int, ...], ...] = ()
    wall_laid_per_object: tuple[int, ...] = ()
    n_fluid_at_thin_walls: int = 0
    thin_per_object: tuple[int, ...] = ()

    def summary(self) -> str:
        """One paragraph for the log."""
        s = (
            f"fluid: {sum(self.fluid_per_object)} kept of {self.n_fluid_candidates} laid "
            f"({self.n_fluid_in_walls} in or within d/2 of a wall, {self.n_fluid_merged} "
            f"merged, {self.n_fluid_wrapped} wrapped); walls: {sum(self.wall_per_object)} "
            f"({self.n_wall_duplicates} duplicates removed)"
        )
        if self.thin_per_object:
            s += (
                f"; thin walls: {sum(self.thin_per_object)} particles "
                f"({self.n_fluid_at_thin_walls} fluid points within d/2 of them dropped)"
            )
        return "; ".join([s, *self.messages])


@dataclass(frozen=True)
class ParticleSet:
    """The generated particles as float64 numpy arrays (fluid first, then walls).

    x: (N, D) [m]; u: (N, D) [m/s]; kind: (N,) int 0 fluid / 1 wall; normal: (Nw, D)
    unit solid → fluid; dist: (Nw,) [m]; slip: (Nw,) 1.0 slip, 0.0 no-slip;
    water: (N,) water volume m / rho_w of each particle [m^D]; porous_x: (Np, D) porous
    and wall markers [m]; porous_material: (Np,) int index of their [[porous]] object;
    porous_wall: (Np,) 1.0 for a wall marker; thin_owner: (Nt,) int the [[thin_wall]]
    of each thin-wall particle (kind 2, the last Nt particles; normal, dist and slip
    cover walls then thin walls).
    """

    x: np.ndarray
    u: np.ndarray
    kind: np.ndarray
    normal: np.ndarray
    dist: np.ndarray
    slip: np.ndarray
    water: np.ndarray = None
    porous_x: np.ndarray = None
    porous_material: np.ndarray = None
    porous_wall: np.ndarray = None
    thin_owner: np.ndarray = None

    @property
    def n_fluid(self) -> int:
        return int(np.sum(self.kind == 0))

    @property
    def n_wall(self) -> int:
        return int(np.sum(self.kind == 1))

    @property
    def n_thin(self) -> int:
        return int(np.sum(self.kind == 2))


# --------------------------------------------------------------------------- lattices


def box_lattice(lo, hi, d: float) -> tuple[np.ndarray, float]:
    """Cell centres ``lo + (i + 0.5) w`` (n, D) of ``checks.fluid_cells`` cells per axis,
    ``w = (hi - lo) / cells`` (d for whole cells), and the cell volume prod(w) [m^D]."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    counts = checks.fluid_cells(hi - lo, d)
    width = (hi - lo) / counts
    axes = [lo[k] + (np.arange(counts[k]) + 0.5) * width[k] for k in range(len(lo))]
    grid = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grid], axis=1), float(np.prod(width))


def lattice_indices(lo, hi, d: float, origin) -> np.ndarray:
    """Integer indices i (n, D) of the global lattice ``origin + (i + 0.5) d`` in [lo, hi].

    Inclusive, with a tolerance of 1e-9 d on the bounds.
    """
    lo, hi, origin = (np.asarray(v, float) for v in (lo, hi, origin))
    tol = _LATTICE_TOL * d
    first = np.ceil((lo - tol - origin) / d - 0.5).astype(np.int64)
    last = np.floor((hi + tol - origin) / d - 0.5).astype(np.int64)
    if np.any(last < first):
        return np.zeros((0, len(lo)), np.int64)
    axes = [np.arange(first[k], last[k] + 1) for k in range(len(lo))]
    grid = np.meshgrid(*axes, indexing="ij")
    return np.stack([g.ravel() for g in grid], axis=1)


def lattice_points(index: np.ndarray, d: float, origin) -> np.ndarray:
    """Positions ``origin + (i + 0.5) d`` (n, D) [m] of lattice indices (n, D)."""
    return np.asarray(origin, float) + (index + 0.5) * d


def _chunked(fn, points: np.ndarray) -> np.ndarray:
    """``fn(points)`` evaluated in chunks of rows (the geometry builds (n, m, D) arrays)."""
    if len(points) <= _CHUNK:
        return fn(points)
    return np.concatenate([fn(points[i : i + _CHUNK]) for i in range(0, len(points), _CHUNK)])


# --------------------------------------------------------------------------- fluid


def fluid_points(spec: FluidSpec, d: float, origin) -> tuple[np.ndarray, np.ndarray]:
    """The fluid lattice of one [[fluid]] object, (n, D) [m] (module docstring rules),
    and the volume of each point's cell (n,) [m^D]."""
    shape = spec.geometry()
    if spec.shape == "box":
        pts, cell = box_lattice(shape.lo, shape.hi, d)
        return pts, np.full(len(pts), cell)
    if spec.shape == "prism":
        section, _ = fluid_points_2d(shape.section, d, np.asarray(origin)[[0, 2]])
        across, width = box_lattice(shape.span[:1], shape.span[1:], d)
        pts = np.stack(
            [
                np.repeat(section[:, 0], len(across)),
                np.tile(across[:, 0], len(section)),
                np.repeat(section[:, 1], len(across)),
            ],
            axis=1,
        )
        return pts, np.full(len(pts), d * d * width)
    return fluid_points_2d(shape, d, origin)


def fluid_points_2d(shape: geometry.Polygon, d: float, origin) -> tuple[np.ndarray, np.ndarray]:
    """The global-lattice points (n, 2) [m] inside a polygon and their cell volumes d^2."""
    lo, hi = shape.bounds()
    pts = lattice_points(lattice_indices(lo, hi, d, origin), d, origin)
    pts = pts[_chunked(shape.contains, pts)]
    return pts, np.full(len(pts), d ** len(lo))


def porous_spacing(eps0: float, d: float, dim: int) -> float:
    """Lattice spacing d / eps0^(1/D) of fluid laid inside a material (module docstring)."""
    return d / eps0 ** (1.0 / dim)


def porous_fluid_points(
    spec: FluidSpec, material, d: float, dim: int, thin_walls=()
) -> tuple[np.ndarray, np.ndarray]:
    """Fluid points of one [[fluid]] object inside one material, and their cell volumes.

    Returns (pts (n, D), V_cell (n,)) with the rules of the module docstring
    (``thin_walls``: the scene's geometry.ThinWall objects; :func:`fitted_axis`).
    """
    region, fluid = material.geometry(), spec.geometry()
    spacing = porous_spacing(material.eps0, d, dim)
    boxes = spec.shape == "box" and material.shape == "box"
    lo, hi = region.bounds()
    f_lo, f_hi = fluid.bounds()
    shared = interval_axes(fluid)
    lo[shared], hi[shared] = np.maximum(lo, f_lo)[shared], np.minimum(hi, f_hi)[shared]
    shared = [k for k in shared if k in interval_axes(region)]
    if np.any(hi - lo <= _LATTICE_TOL * d):
        return np.zeros((0, dim)), np.zeros(0)
    axes = []
    for k in range(dim):
        cuts = _cuts(thin_walls, k, lo, hi)
        if boxes or cuts or k == dim - 1 or k in shared:
            axes.append(fitted_axis(lo[k], hi[k], spacing, cuts, d))
        else:  # anchored at the lower bound, the exact spacing
            n = int(np.floor((hi[k] - lo[k]) / spacing + 0.5 + _LATTICE_TOL))
            axes.append((lo[k] + (np.arange(n) + 0.5) * spacing, np.full(n, spacing)))
    pts = np.stack([g.ravel() for g in np.meshgrid(*[a for a, _ in axes], indexing="ij")], 1)
    cells = np.prod([g.ravel() for g in np.meshgrid(*[w for _, w in axes], indexing="ij")], 0)
    if boxes:
        return pts, cells
    keep = _chunked(region.contains, pts) & _chunked(fluid.contains, pts)
    return pts[keep], cells[keep]


def interval_axes(shape: geometry.Shape) -> list[int]:
    """The axes along which the shape spans one interval [lo, hi] at every point of the
    others: every axis of a box (and of a rectangular polygon or prism), y of a prism,
    none of another polygon."""
    section = shape.section if isinstance(shape, geometry.Prism) else shape
    if isinstance(shape, geometry.Box) or (
        isinstance(section, geometry.Polygon) and section.is_rectangle
    ):
        return list(range(shape.dim))
    return [1] if isinstance(shape, geometry.Prism) else []


def fitted_axis(lo: float, hi: float, spacing: float, cuts, d: float):
    """Cell centres and widths (n,) on [lo, hi] cut at ``cuts``: each piece holds
    ``max(round(length / spacing), 1)`` equal cells, so that a face (a bound or a cut)
    lies half a cell from the nearest centre, as on an open-water lattice."""
    edges = np.sort(np.concatenate([[lo, hi], np.clip(np.asarray(cuts, float), lo, hi)]))
    edges = edges[np.concatenate([[True], np.diff(edges) > _LATTICE_TOL * d])]
    centres, widths = [], []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        n = max(int(np.rint((b - a) / spacing)), 1)
        centres.append(a + (np.arange(n) + 0.5) * (b - a) / n)
        widths.append(np.full(n, (b - a) / n))
    return np.concatenate(centres), np.concatenate(widths)


def _cuts(thin_walls, axis: int, lo, hi) -> list[float]:
    """Positions along ``axis`` of the thin walls normal to it that cross the box."""
    cuts = []
    for wall in thin_walls:
        if abs(abs(wall.normal[axis]) - 1.0) > 1e-9:
            continue
        w_lo, w_hi = wall.bounds()
        other = np.arange(wall.dim) != axis
        if np.all(w_hi[other] > lo[other]) and np.all(w_lo[other] < hi[other]):
            cuts.append(float(wall.origin[axis]))
    return cuts


def _in_any(shapes, points: np.ndarray) -> np.ndarray:
    """(n,) bool: inside any of ``shapes``."""
    inside = np.zeros(len(points), dtype=bool)
    for shape in shapes:
        inside |= _chunked(shape.contains, points)
    return inside


def lay_fluid(spec: FluidSpec, cfg: SceneConfig, origin) -> tuple[np.ndarray, np.ndarray]:
    """All points of one [[fluid]] object and their water volumes m / rho_w (n,).

    Open water on the lattice of spacing d (:func:`fluid_points`); inside each material
    (first one wins) the points of :func:`porous_fluid_points`.
    """
    d, dim = cfg.scene.dx, cfg.scene.dim
    regions = [m.geometry() for m in cfg.porous]
    pts, cells = fluid_points(spec, d, origin)
    open_water = ~_in_any(regions, pts)
    parts, water = [pts[open_water]], [cells[open_water]]
    thin = [t.geometry() for t in cfg.thin_wall]
    for k, material in enumerate(cfg.porous):
        inner, cells = porous_fluid_points(spec, material, d, dim, thin)
        first = ~_in_any(regions[:k], inner)
        parts.append(inner[first])
        water.append(material.eps0 * cells[first])
    return np.concatenate(parts), np.concatenate(water)


def porous_markers(cfg: SceneConfig, origin, walls) -> tuple[np.ndarray, ...]:
    """Porous and wall markers (module docstring): positions (Np, D), material index
    (Np,), and the wall flag (Np,) (1.0 for a wall marker, 0.0 for a porous one)."""
    d, dim = cfg.scene.dx, cfg.scene.dim
    spacing = d / cfg.numerics.marker_refine
    regions = [m.geometry() for m in cfg.porous]
    xs, owner = [], []
    for k, region in enumerate(regions):
        lo, hi = region.bounds()
        pts = lattice_points(lattice_indices(lo, hi, spacing, origin), spacing, origin)
        pts = pts[_chunked(region.contains, pts) & ~_in_any(regions[:k], pts)]
        for shape in walls:
            pts = pts[~near_or_in_solid(shape, pts, spacing)]
        xs.append(pts)
        owner.append(np.full(len(pts), k, np.int32))
    if not xs or not sum(len(x) for x in xs):
        return np.zeros((0, dim)), np.zeros(0, np.int32), np.zeros(0)
    porous = np.concatenate(xs)
    support = kernels.SUPPORT * scheme.h_over_d(cfg) * d
    solid = wall_markers(walls, porous, spacing, support, origin)
    return (
        np.concatenate([porous, solid]),
        np.concatenate(owner + [np.zeros(len(solid), np.int32)]),
        np.concatenate([np.zeros(len(porous)), np.ones(len(solid))]),
    )


def wall_markers(walls, porous: np.ndarray, spacing: float, support: float, origin):
    """Markers of the wall solids on the porous-marker lattice, within a kernel support
    of the solid surface and of a porous marker (the Sw of §2, module docstring)."""
    if not walls or len(porous) == 0:
        return np.zeros((0, porous.shape[1]))
    tree = cKDTree(porous)
    out = []
    for shape in walls:
        boxes = _candidate_boxes(shape, support)
        idx = np.concatenate([lattice_indices(lo, hi, spacing, origin) for lo, hi in boxes])
        pts = lattice_points(idx, spacing, origin)
        keep = _chunked(lambda p, s=shape: s.contains(p, support), pts)
        dist, _ = tree.query(pts, k=1, distance_upper_bound=2.0 * support)
        out.append(idx[keep & np.isfinite(dist)])
    idx = np.unique(np.concatenate(out), axis=0)  # solids and slabs overlap
    return lattice_points(idx, spacing, origin)


def near_or_in_solid(shape: geometry.Shape, points: np.ndarray, d: float) -> np.ndarray:
    """(n,) bool: inside the wall solid, or closer than d/2 to its fluid-facing surface.

    The solid of a Tank counts here as everything outside its inner box below the rim
    (``Tank.contains`` without a thickness), so fluid laid outside a tank is dropped too.
    """
    inside = _chunked(shape.contains, points)
    near = _chunked(shape.distance, points) < 0.5 * d * (1.0 - _LATTICE_TOL)
    return inside | near


def _new_points(
    kept: list[np.ndarray], pts: np.ndarray, r: float, boxsize: np.ndarray | None
) -> np.ndarray:
    """(n,) bool: points of ``pts`` with no kept point closer than ``r``."""
    if not kept or len(pts) == 0:
        return np.ones(len(pts), dtype=bool)
    tree = cKDTree(np.concatenate(kept), boxsize=boxsize)
    dist, _ = tree.query(pts, k=1, distance_upper_bound=r)
    return ~(dist < r)


def _wrap(points: np.ndarray, lo: np.ndarray, length: np.ndarray) -> np.ndarray:
    """Positions relative to ``lo`` wrapped into [0, length) per axis."""
    r = np.mod(points - lo, length)
    return np.where(r >= length, r - length, r)


# --------------------------------------------------------------------------- walls


def _candidate_boxes(shape: geometry.Shape, depth: float) -> list[tuple[np.ndarray, ...]]:
    """Boxes (lo, hi) covering the part of the solid within ``depth`` of its surface.

    Slabs for tanks and boxes (so a large 3D tank does not lay its whole interior), the
    bounding box for a polygon.
    """
    if isinstance(shape, geometry.Tank):
        o_lo, o_hi = shape.bounds(depth)
        boxes = []
        for k in range(shape.dim):
            lo, hi = o_lo.copy(), o_hi.copy()
            hi[k] = shape.lo[k]
            boxes.append((lo, hi))
            if k < shape.dim - 1 or shape.lid:
                lo, hi = o_lo.copy(), o_hi.copy()
                lo[k] = shape.hi[k]
                boxes.append((lo, hi))
        return boxes
    if isinstance(shape, geometry.Box):
        boxes = []
        for k in range(shape.dim):
            lo, hi = shape.lo, shape.hi.copy()
            hi[k] = min(shape.lo[k] + depth, shape.hi[k])
            boxes.append((lo, hi))
            lo, hi = shape.lo.copy(), shape.hi
            lo[k] = max(shape.hi[k] - depth, shape.lo[k])
            boxes.append((lo, hi))
        return boxes
    return [shape.bounds()]


def wall_points(
    shape: geometry.Shape, d: float, origin, layers: int = WALL_LAYERS
) -> tuple[np.ndarray, ...]:
    """Wall particles of one solid: lattice indices (n, D) int, x (n, D) [m], normal
    (n, D) (unit, solid → fluid), dist (n,) [m]. Depth ``layers * d`` (METHOD.md §6)."""
    depth = layers * d
    box = isinstance(shape, geometry.Box)
    own = box and not corner_on_lattice(shape, d, origin)
    anchor = shape.lo if own else origin
    idx = [lattice_indices(lo, hi, d, anchor) for lo, hi in _candidate_boxes(shape, depth)]
    idx = np.unique(np.concatenate(idx), axis=0)  # slabs overlap at edges and corners
    x = lattice_points(idx, d, anchor)
    if own:  # deduplicated against the other walls by position (to 1e-6 d)
        idx = _OWN_LATTICE + np.rint(x / (1e-6 * d)).astype(np.int64)
    keep = _chunked(lambda p: shape.contains(p, depth), x)
    dist = _chunked(shape.distance, x)
    if box:
        keep &= dist > ON_FACE * d
    idx, x, dist = idx[keep], x[keep], dist[keep]
    normal = _chunked(shape.normal, x)
    return idx, x, normal, dist


_OWN_LATTICE = 1 << 50  # index offset of the points of a box on its own lattice


def corner_on_lattice(shape: geometry.Box, d: float, origin) -> bool:
    """The box's lower corner lies on a cell corner of the global lattice (to 1e-6 d)."""
    cells = (np.asarray(shape.lo, float) - np.asarray(origin, float)) / d
    return bool(np.all(np.abs(cells - np.rint(cells)) <= 1e-6))


def thin_wall_points(
    wall: geometry.ThinWall, d: float, layers: int = WALL_LAYERS
) -> tuple[np.ndarray, ...]:
    """Reversible particles of one thin wall (module docstring, METHOD.md §8): x (n, D)
    [m], normal (n, D) (unit, towards the side each serves), dist (n,) [m]."""
    counts = thin_cells(wall, d)
    axes = [(np.arange(-layers, c + layers) + 0.5) / c for c in counts]
    grid = np.meshgrid(*axes, indexing="ij")
    s = np.stack([g.ravel() for g in grid], axis=1)
    base = np.array(wall.origin) + s @ wall.edge_array  # (m, D) on the wall
    n = wall.normal
    xs, normals, dists = [], [], []
    for side in (1.0, -1.0):
        for layer in range(layers):
            off = (layer + 0.5) * d
            xs.append(base + side * off * n)
            normals.append(np.broadcast_to(-side * n, base.shape))
            dists.append(np.full(len(base), off))
    return np.concatenate(xs), np.concatenate(normals), np.concatenate(dists)


def thin_cells(wall: geometry.ThinWall, d: float) -> np.ndarray:
    """(D-1,) int: the cells per edge of a thin wall's particles, round(length / d)."""
    return np.maximum(np.rint(wall.lengths / d), 1).astype(int)


def embedded(wall: geometry.ThinWall, solids, d: float, layers: int) -> geometry.ThinWall:
    """The wall continued by its particles' ``layers`` cells past each side that ends
    in a wall solid (module docstring): the visibility test's geometry.

    A side ends in a solid when the point d/4 beyond the middle of that side is inside
    one of ``solids``.
    """
    o, e = np.array(wall.origin), wall.edge_array
    lo, hi = np.zeros(len(e)), np.ones(len(e))
    reach = layers / thin_cells(wall, d)
    for k in range(len(e)):
        step = 0.25 * d * e[k] / wall.lengths[k]
        middle = o + 0.5 * (e.sum(axis=0) - e[k])
        for probe, bound, sign in ((middle - step, lo, -1.0), (middle + e[k] + step, hi, 1.0)):
            if any(bool(shape.contains(probe[None])[0]) for shape in solids):
                bound[k] += sign * reach[k]
    return geometry.ThinWall(tuple(o + lo @ e), tuple(map(tuple, (hi - lo)[:, None] * e)))


def thin_walls_numpy(cfg: SceneConfig, owner: np.ndarray) -> ThinWalls:
    """The thin walls of ``cfg`` as a numpy :class:`ThinWalls` (set-up, float64), each
    :func:`embedded` in the wall solids it ends in."""
    solids = [w.geometry() for w in cfg.wall]
    layers = wall_layers(scheme.h_over_d(cfg))
    walls = [embedded(t.geometry(), solids, cfg.scene.dx, layers) for t in cfg.thin_wall]
    dim = cfg.scene.dim
    if not walls:
        z = np.zeros((0, dim))
        return ThinWalls(z, np.zeros((0, dim - 1, dim)), z, owner)
    return ThinWalls(
        origin=np.array([w.origin for w in walls]),
        edges=np.array([w.edge_array for w in walls]),
        normal=np.array([w.normal for w in walls]),
        owner=owner,
    )


def _quadrature(dim: int, h: float, per_d: int, d: float):
    """Offsets (q, D) [m] and weights (q,) of a cell-centred grid of spacing d / per_d
    over the kernel support: sum_q w_q f(X + offset_q) ~ integral of W(r) f (W's integral
    is 1)."""
    step = d / per_d
    n = int(np.ceil(kernels.SUPPORT * h / step))
    axis = (np.arange(-n, n) + 0.5) * step
    grid = np.stack([g.ravel() for g in np.meshgrid(*([axis] * dim), indexing="ij")], axis=1)
    r = np.linalg.norm(grid, axis=1)
    keep = r < kernels.SUPPORT * h
    return grid[keep], kernels.w(r[keep], h, dim) * step**dim


def thin_wet_sums(cfg: SceneConfig, ps: ParticleSet, x_surface, wet, h: float):
    """The wet kernel sums of markers that thin walls affect (METHOD.md §6, §8), (Nb,).

    The sum sum_i V_i W(X_J - x_i) a marker would see with fluid everywhere outside the
    wall solids, under the visibility rule of §8: the marker of thin-wall particle j
    sees the points q with x_j–q crossing j's wall, a wall marker those with X_J–q
    crossing no thin wall. ``boundary.wet_kernel_sum`` (s0 minus the solid particles'
    share) assumes a marker sees everything that is not solid, which next to a thin wall
    counts the fluid hidden behind it: a tip's markers then took the hidden part for
    air (P = 0) and drew the water into the tip. Computed here by quadrature for the
    thin-wall markers and for the wall markers within a support of
    a thin wall (points d/4 apart in 2D, d/3 in 3D); the others keep ``wet``.
    """
    d, dim = cfg.scene.dx, cfg.scene.dim
    offsets, weights = _quadrature(dim, h, 4 if dim == 2 else 3, d)
    weights = weights * kernels.lattice_sum(dim, scheme.h_over_d(cfg))
    thins = [t.geometry() for t in cfg.thin_wall]
    walls_np = thin_walls_numpy(cfg, ps.thin_owner)
    solids = [w.geometry() for w in cfg.wall]
    nw = ps.n_wall
    x_solid = ps.x[ps.n_fluid :]
    near = np.min([t.distance(x_surface) for t in thins], axis=0) < kernels.SUPPORT * h
    out = np.array(wet, float)
    todo = np.nonzero(near | (np.arange(len(out)) >= nw))[0]
    owner = np.concatenate([np.zeros(nw, np.int32), ps.thin_owner])
    batch = max(1, (1 << 18) // len(offsets))
    for start in range(0, len(todo), batch):
        k = todo[start : start + batch]
        q = x_surface[k][:, None, :] + offsets[None]  # (b, Q, D)
        flat = q.reshape(-1, dim)
        fluid = ~_in_any(solids, flat) if solids else np.ones(len(flat), bool)
        thin = k >= nw
        origin = np.where(thin[:, None], x_solid[k], x_surface[k])[:, None, :]
        cross = neighbors.crossings(origin, q, walls_np, xp=np)  # (b, Q, W)
        own = np.take_along_axis(cross, owner[k][:, None, None], axis=-1)[..., 0]
        seen = np.where(thin[:, None], own, ~np.any(cross, axis=-1))
        out[k] = np.sum(weights[None] * (fluid.reshape(seen.shape) & seen), axis=1)
    return out


def _dedupe_walls(idx: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Positions (into the concatenated wall arrays) to keep: one per lattice index, the
    one with the smallest dist, in the original order."""
    order = np.lexsort((dist,) + tuple(idx[:, k] for k in reversed(range(idx.shape[1]))))
    _, first = np.unique(idx[order], axis=0, return_index=True)
    return np.sort(order[first])


# --------------------------------------------------------------------------- the scene


def generate(cfg: SceneConfig) -> tuple[ParticleSet, SceneNotes]:
    """Lay the fluid and wall particles of ``cfg`` (numpy, float64); see the module doc."""
    d, dim = cfg.scene.dx, cfg.scene.dim
    periodic = cfg.numerics.periodic
    messages: list[str] = []
    if periodic:
        dom_lo, dom_hi = np.array(cfg.domain.min), np.array(cfg.domain.max)
        length = dom_hi - dom_lo
        cells = length / d
        if np.any(np.abs(cells - np.rint(cells)) > 1e-6 * np.maximum(cells, 1.0)):
            raise ConfigError(
                cfg.source,
                "domain",
                f"the periodic box {list(length)} [m] "
                f"must be a whole number of dx = {d!r} "
                f"[m] long in every direction",
            )
        origin = dom_lo
    else:
        origin = np.zeros(dim)

    messages.extend(checks.check_config(cfg))
    walls = [w.geometry() for w in cfg.wall]
    layers = wall_layers(scheme.h_over_d(cfg))
    wall_data = [wall_points(shape, d, origin, layers) for shape in walls]
    thins = [t.geometry() for t in cfg.thin_wall]
    n_at_thin = 0

    # fluid: lay, drop near walls, wrap (periodic), merge coincident objects
    kept: list[np.ndarray] = []
    vel: list[np.ndarray] = []
    water: list[np.ndarray] = []
    n_cand = n_in_walls = n_merged = n_wrapped = 0
    per_fluid, laid, lost = [], [], []
    for spec in cfg.fluid:
        pts, vols = lay_fluid(spec, cfg, origin)
        n_cand += len(pts)
        laid.append(len(pts))
        lost.append([])
        for shape in walls:
            bad = near_or_in_solid(shape, pts, d)
            n_in_walls += int(bad.sum())
            lost[-1].append(int(bad.sum()))
            pts, vols = pts[~bad], vols[~bad]
        for thin in thins:
            bad = _chunked(thin.distance, pts) < 0.5 * d * (1.0 - _LATTICE_TOL)
            n_at_thin += int(bad.sum())
            pts, vols = pts[~bad], vols[~bad]
        boxsize = None
        if periodic:  # work relative to domain.min, wrapped into [0, length)
            rel = _wrap(pts, dom_lo, length)
            n_wrapped += int(np.sum(np.any(np.abs(rel + dom_lo - pts) > 1e-9 * d, axis=1)))
            pts, boxsize = rel, length
        new = _new_points(kept, pts, 0.5 * d * (1.0 - _LATTICE_TOL), boxsize)
        n_merged += int(np.sum(~new))
        pts, vols = pts[new], vols[new]
        per_fluid.append(len(pts))
        kept.append(pts)
        water.append(vols)
        vel.append(np.broadcast_to(np.array(spec.velocity, float), pts.shape))
    x_fluid = np.concatenate(kept) + (dom_lo if periodic else 0.0)
    u_fluid = np.concatenate(vel)
    water_fluid = np.concatenate(water)
    if cfg.basin:  # whole rows: top up (or cut) each basin to its level
        x_fluid, u_fluid, water_fluid, filled = basins.fill_to_levels(
            x_fluid, u_fluid, water_fluid, cfg.basin, d
        )
        messages.extend(
            f"basin {b.name!r} filled to its level {b.level:g} m: {n:+d} particles"
            for b, n in zip(cfg.basin, filled, strict=True)
            if n
        )
    if periodic and not cfg.porous:
        full = int(np.prod(np.rint(cells)))
        if len(x_fluid) != full:
            messages.append(
                f"periodic box holds {len(x_fluid)} fluid particles, a full lattice would be {full}"
            )

    # walls: concatenate, dedupe shared lattice points (smaller dist wins)
    if wall_data:
        idx = np.concatenate([w[0] for w in wall_data])
        xw = np.concatenate([w[1] for w in wall_data])
        nw = np.concatenate([w[2] for w in wall_data])
        dw = np.concatenate([w[3] for w in wall_data])
        owner = np.concatenate([np.full(len(w[0]), k) for k, w in enumerate(wall_data)])
        keep = _dedupe_walls(idx, dw)
        n_dup = len(idx) - len(keep)
        xw, nw, dw, owner = xw[keep], nw[keep], dw[keep], owner[keep]
        sw = np.array([cfg.wall[k].slip for k in owner], float)
        per_wall = tuple(int(np.sum(owner == k)) for k in range(len(wall_data)))
    else:
        xw, nw = np.zeros((0, dim)), np.zeros((0, dim))
        dw, sw, n_dup, per_wall = np.zeros(0), np.zeros(0), 0, ()

    # thin walls (METHOD.md §8): after the walls, never deduplicated
    thin_data = [thin_wall_points(t, d, layers) for t in thins]
    xt = np.concatenate([t[0] for t in thin_data]) if thins else np.zeros((0, dim))
    nt = np.concatenate([t[1] for t in thin_data]) if thins else np.zeros((0, dim))
    dt_ = np.concatenate([t[2] for t in thin_data]) if thins else np.zeros(0)
    t_owner = np.concatenate(
        [np.full(len(t[0]), k, np.int32) for k, t in enumerate(thin_data)]
        or [np.zeros(0, np.int32)]
    )
    st = np.array([cfg.thin_wall[k].slip for k in t_owner], float)

    px, pmat, pwall = porous_markers(cfg, origin, walls)
    if periodic and len(px):
        px = _wrap(px, dom_lo, length) + dom_lo
    kinds = [np.zeros(len(x_fluid), np.int32), np.ones(len(xw), np.int32)]
    particles = ParticleSet(
        x=np.concatenate([x_fluid, xw, xt]),
        u=np.concatenate([u_fluid, np.zeros_like(xw), np.zeros_like(xt)]),
        kind=np.concatenate(kinds + [np.full(len(xt), 2, np.int32)]),
        normal=np.concatenate([nw, nt]),
        dist=np.concatenate([dw, dt_]),
        slip=np.concatenate([sw, st]),
        water=np.concatenate([water_fluid, np.full(len(xw) + len(xt), d**dim)]),
        porous_x=px,
        porous_material=pmat,
        porous_wall=pwall,
        thin_owner=t_owner,
    )
    notes = SceneNotes(
        n_fluid_candidates=n_cand,
        n_fluid_in_walls=n_in_walls,
        n_fluid_merged=n_merged,
        n_fluid_wrapped=n_wrapped,
        n_wall_duplicates=n_dup,
        fluid_per_object=tuple(per_fluid),
        wall_per_object=per_wall,
        messages=tuple(messages),
        fluid_laid_per_object=tuple(laid),
        fluid_lost_to_wall=tuple(tuple(v) for v in lost),
        wall_laid_per_object=tuple(len(w[0]) for w in wall_data),
        n_fluid_at_thin_walls=n_at_thin,
        thin_per_object=tuple(len(t[0]) for t in thin_data),
    )
    more = checks.check_particles(cfg, x_fluid, notes)
    if more:
        notes = dataclasses.replace(notes, messages=notes.messages + tuple(more))
    return particles, notes


def _dtype(cfg: SceneConfig):
    """The jnp dtype of ``scene.dtype``; float64 needs ``jax_enable_x64`` (not set here)."""
    if cfg.scene.dtype == "float64" and not jax.config.read("jax_enable_x64"):
        raise ConfigError(
            cfg.source,
            "scene.dtype",
            "'float64' needs jax_enable_x64: call jax.config.update("
            "'jax_enable_x64', True) before building the scene, or set "
            "scene.dtype = 'float32'",
        )
    return jnp.float64 if cfg.scene.dtype == "float64" else jnp.float32


def scene_facts(cfg: SceneConfig, ps: ParticleSet) -> SceneFacts:
    """The static :class:`SceneFacts` of the generated particles (module docstring)."""
    d = cfg.scene.dx
    if cfg.numerics.periodic:
        origin = np.array(cfg.domain.min)
        box = np.array(cfg.domain.max) - origin
    else:
        lo, hi = ps.x.min(axis=0), ps.x.max(axis=0)
        origin = lo - MARGIN * d
        box = (hi - lo) + 2 * MARGIN * d
    method = scheme.of(cfg)
    porous, walls = len(ps.porous_x) > 0, ps.n_wall > 0
    box = tuple(float(v) for v in box)
    return SceneFacts(
        dim=cfg.scene.dim,
        n_fluid=ps.n_fluid,
        n_wall=ps.n_wall,
        n_thin=ps.n_thin,
        dx=float(d),
        box=box,
        origin=tuple(float(v) for v in origin),
        periodic=cfg.numerics.periodic,
        free_surface=cfg.numerics.free_surface,
        turbulence=cfg.physics.turbulence,
        porous=porous,
        n_porous=len(ps.porous_x),
        surface_offset=method.surface_offset,
        pressure_gradient=method.pressure_gradient,
        skin=float(cfg.numerics.skin * d),
        cg_maxiter=int(cfg.numerics.cg_maxiter),
        coarse_cell=scheme.coarse_cell(box, float(d)),
        ppe_form=method.ppe_form,
        h_over_d=scheme.h_over_d(cfg),
        surface_relaxation=method.surface_relaxation,
        mixed_relaxation=method.mixed_relaxation if porous else "off",
        surface_wall_cover=method.surface_wall_cover if walls else "particles",
        surface_dry_walls=method.surface_dry_walls and walls and cfg.numerics.free_surface,
    )


def materials(cfg: SceneConfig) -> Materials:
    """The traced per-material parameters of the [[porous]] objects (``state.Materials``)."""

    def arr(values):
        return np.asarray(values, float)

    mats = cfg.porous
    return Materials(
        eps0=arr([m.eps0 for m in mats]),
        d50=arr([m.d50 for m in mats]),
        alpha_const=arr([0.0 if m.alpha is None else m.alpha for m in mats]),
        alpha_mult=arr([m.alpha_factor if m.alpha is None else 0.0 for m in mats]),
        beta_const=arr([0.0 if m.beta is None else m.beta for m in mats]),
        beta_mult=arr([m.beta_factor if m.beta is None else 0.0 for m in mats]),
    )


def porous_marker_state(ps: ParticleSet, spacing: float, facts: SceneFacts, dtype) -> PorousMarkers:
    """The porous markers as jnp arrays (``state.PorousMarkers``), volume spacing^D,
    with their lattice (``marker_grid.build``)."""
    box = (facts.origin, facts.box) if facts.periodic else None
    return PorousMarkers(
        x=jnp.asarray(ps.porous_x, dtype),
        vol=jnp.full(len(ps.porous_x), spacing**facts.dim, dtype),
        material=jnp.asarray(ps.porous_material, jnp.int32),
        wall=jnp.asarray(ps.porous_wall, dtype),
        grid=marker_grid.build(ps.porous_x, spacing, facts.h, box),
    )


def build_scene_with_notes(cfg: SceneConfig, check_dt: bool = True) -> tuple[Scene, SceneNotes]:
    """:func:`build_scene`, also returning the :class:`SceneNotes` of the generation."""
    dtype = _dtype(cfg)
    ps, notes = generate(cfg)
    nf = ps.n_fluid
    x_surface = ps.x[nf:] + ps.dist[:, None] * ps.normal  # the virtual markers (§6)
    dt = cfg.scene.dt
    if check_dt:  # the ordinary walls' surface (a thin wall may pierce the floor)
        dt = timestep.initial_dt(cfg, ps.x[:nf], ps.u[:nf], x_surface[: ps.n_wall])
    facts = scene_facts(cfg, ps)
    d, dim, rho = cfg.scene.dx, cfg.scene.dim, cfg.physics.rho
    n = len(ps.x)
    particles = Particles(
        x=jnp.asarray(ps.x, dtype),
        u=jnp.asarray(ps.u, dtype),
        p=jnp.zeros(n, dtype),
        mass=jnp.asarray(rho * ps.water, dtype),
        t=jnp.zeros((), dtype),
        step=jnp.zeros((), jnp.int32),
    )
    x_solid = np.asarray(ps.x)[nf:]
    wet = bc.wet_kernel_sum(
        x_surface,
        x_solid,
        np.full(len(x_solid), d**dim),
        dim,
        facts.h,
        facts.lattice_sum,
    )
    if facts.thin:
        wet = thin_wet_sums(cfg, ps, x_surface, wet, facts.h)
    boundary = Boundary(
        normal=jnp.asarray(ps.normal, dtype),
        dist=jnp.asarray(ps.dist, dtype),
        slip=jnp.asarray(ps.slip, dtype),
        wet_sum=jnp.asarray(wet, dtype),
        porous=porous_marker_state(ps, d / cfg.numerics.marker_refine, facts, dtype)
        if facts.porous
        else None,
        thin=jax.tree_util.tree_map(
            lambda a: jnp.asarray(a, jnp.int32 if a.dtype.kind == "i" else dtype),
            thin_walls_numpy(cfg, ps.thin_owner),
        )
        if facts.thin
        else None,
    )
    ph, nm = cfg.physics, cfg.numerics
    params = make_params(
        dim,
        dt=dt,
        rho=ph.rho,
        nu=ph.nu,
        gravity=ph.gravity,
        alpha_r=nm.alpha_r,
        beta_n=nm.beta_n,
        cs=ph.cs,
        cg_rtol=nm.cg_rtol,
        cm=ph.cm,
        materials=materials(cfg) if facts.porous else None,
        dtype=dtype,
    )
    if facts.mixed_relaxation != "off":
        boundary = boundary.set(
            relax_target=sph_step.initial_kernel_sum(particles, boundary, params, facts)
        )
    scene = Scene(
        facts=facts,
        particles=particles,
        boundary=boundary,
        params=params,
        kind=jnp.asarray(ps.kind, jnp.int32),
        name=cfg.scene.name,
    )
    log.info("scene %s: %s", cfg.scene.name, notes.summary())
    for message in notes.messages:
        log.warning("scene %s: %s", cfg.scene.name, message)
    return scene, notes


def build_scene(cfg: SceneConfig, check_dt: bool = True) -> Scene:
    """The initial :class:`Scene` of a validated config (fluid first, then walls).

    Arrays are jnp in ``cfg.scene.dtype`` ('float64' needs ``jax_enable_x64``); what
    was dropped or merged is logged at INFO (see :func:`build_scene_with_notes`). The
    geometry is checked while laying (:mod:`porisph_jax.checks`) and, with
    ``check_dt``, the time step (:func:`porisph_jax.timestep.initial_dt`: a fixed dt
    above the stability bound is refused; an adaptive run starts at min(dt, bound)),
    all before any array reaches JAX; problems raise :class:`ConfigError`.
    """
    return build_scene_with_notes(cfg, check_dt)[0]
