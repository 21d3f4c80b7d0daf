"""Particle state, traced parameters and static scene facts (STYLE.md habit 2).

Particle ordering, fixed for a run (all slices below are static):

    [0, n_fluid)                         fluid particles (move)
    [n_fluid, n_fluid + n_wall)          wall (ghost) particles, fixed
    [.. , n_solid)                       thin-wall particles (METHOD.md §8), fixed
    markers (not in ``Particles``)       one virtual marker per wall/thin particle
    porous markers (not in ``Particles``) fixed points filling the porous materials (§2)

``Particles`` holds what changes every step; ``Boundary`` holds arrays that are fixed
for a run but traced (normals, distances, slip flags); ``Params`` holds the float
parameters a user may sweep or differentiate; ``SceneFacts`` holds what decides which
code is compiled and is passed as a static (hashable) argument.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp

from porisph_jax import kernels

Array = jax.Array


def _pytree(cls):
    """Register a frozen dataclass as a pytree; fields with ``static`` metadata are aux."""
    fields = dataclasses.fields(cls)
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    return jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)


class _Replace:
    def set(self, **kwargs):
        """Return a copy with the given fields replaced (jax-md style)."""
        return dataclasses.replace(self, **kwargs)


def coarse_grid_shape(box, size: float) -> tuple[int, ...]:
    """Cells per dimension of a grid of cells of edge ``size`` [m] covering ``box``."""
    return tuple(max(1, math.ceil(b / size - 1e-9)) for b in box)


@dataclass(frozen=True)
class SceneFacts:
    """Static, hashable facts of a scene: they select which terms are traced.

    Attributes:
      dim: spatial dimension D (2 or 3).
      n_fluid, n_wall, n_thin: particle counts per kind (see module docstring).
      dx: initial particle spacing d [m].
      h_over_d: the smoothing length hk in units of d (``scheme.h_over_d``: 1.2 in 2-D,
        1.3 in 3-D, wider where a low porosity needs it).
      box: size of the neighbour-search box per dimension [m]; the neighbour search
        sees ``x - origin``, which lies in [0, box) for every particle at the start
        (with a margin); the periodic length if ``periodic``.
      origin: lower corner of that box in scene coordinates [m].
      periodic: periodic in every direction (no walls then).
      free_surface: run free-surface detection (METHOD.md §7) and the Dirichlet P = 0.
      turbulence: Smagorinsky eddy viscosity (METHOD.md §1).
      porous: porous terms (METHOD.md §1-4); False compiles none of them.
      n_thin: thin-wall particles (METHOD.md §8); ``thin`` (n_thin > 0) traces the
        visibility rule, a scene without thin walls compiles none of it.
      n_porous: number of porous markers (``PorousMarkers``); > 0 exactly when porous.
      The scheme's choices (``porisph_jax.scheme``, set from ``numerics.scheme``):
      surface_offset: the free-surface Dirichlet value is the hydrostatic pressure half a
        spacing below the surface (``free_surface.dirichlet_value``); False: P = 0.
      pressure_gradient: the pressure gradient of porous scenes: "plain" (the
        symmetric form T2.43) or "interface_shifted" (``step.pressure_gradient``).
      ppe_form: "thesis" (§5 as written) or "consistent" (``ppe.consistent_source``).
      surface_relaxation: "off" (no density-invariance term in the rows with a
        free-surface particle in their support, ``ppe.source``) or "compressed" (those
        rows keep it where their kernel sum exceeds s0).
      mixed_relaxation: with ppe_form "consistent", the rows whose support mixes
        lattices drop the density-invariance term ("off") or keep it ("fill"), aimed
        at ``Boundary.relax_target`` where they mixed in the fill
        (``step.initial_kernel_sum``) and at their own lattice's s0 elsewhere.
      surface_wall_cover: "particles" (every wall particle in the free-surface scan's
        cone or disc covers, the thesis) or "behind" (only those whose wall surface the
        scan point lies behind, ``free_surface.behind_walls``).
      surface_dry_walls: the wall particles whose marker lies above the water
        (``boundary.submerged``) count as air in the free-surface geometry and the
        pressure gradient (``step.surface_stage``); False: every wall particle counts.
      skin: neighbour-list skin ``dr_threshold`` [m].
      cg_maxiter: CG iteration cap.
      coarse_cell: the CG preconditioner's coarse cells, in units of d (0: Jacobi
        only; ``ppe.with_coarse``), on the grid ``coarse_shape`` over the box.
    """

    dim: int
    n_fluid: int
    n_wall: int
    dx: float
    box: tuple[float, ...]
    origin: tuple[float, ...] = ()
    n_thin: int = 0
    periodic: bool = False
    free_surface: bool = True
    turbulence: bool = True
    porous: bool = False
    n_porous: int = 0
    surface_offset: bool = True
    pressure_gradient: str = "plain"
    skin: float = 0.0
    cg_maxiter: int = 1000
    coarse_cell: int = 0
    ppe_form: str = "thesis"
    h_over_d: float = 1.2
    surface_relaxation: str = "off"
    mixed_relaxation: str = "off"
    surface_wall_cover: str = "particles"
    surface_dry_walls: bool = False

    @property
    def coarse_size(self) -> float:
        """Edge of a coarse cell [m]: ``coarse_cell`` d."""
        return self.coarse_cell * self.dx

    @property
    def coarse_shape(self) -> tuple[int, ...]:
        """Cells of the coarse grid per dimension (``coarse_cell`` d each, over the box)."""
        return coarse_grid_shape(self.box, self.coarse_size)

    @property
    def n_coarse(self) -> int:
        """Number of coarse cells (0: Jacobi only)."""
        return math.prod(self.coarse_shape) if self.coarse_cell else 0

    @property
    def h(self) -> float:
        """Smoothing length hk = ``h_over_d`` d (METHOD.md notation; 1.2 d by default)."""
        return self.h_over_d * self.dx

    @property
    def lattice_sum(self) -> float:
        """s0: the kernel sum of the initial lattice of spacing d (``kernels.lattice_sum``)."""
        return kernels.lattice_sum(self.dim, self.h_over_d)

    @property
    def n_solid(self) -> int:
        """Number of boundary particles (walls and thin walls)."""
        return self.n_wall + self.n_thin

    @property
    def n_particles(self) -> int:
        """Number of SPH particles (fluid + boundary), markers not counted."""
        return self.n_fluid + self.n_solid

    @property
    def has_walls(self) -> bool:
        return self.n_solid > 0

    @property
    def thin(self) -> bool:
        """The scene has thin walls: the visibility rule of METHOD.md §8 is traced."""
        return self.n_thin > 0


@_pytree
@dataclass(frozen=True)
class Particles(_Replace):
    """Dynamic particle state (arrays over all n_particles).

    x: (N, D) positions [m]; u: (N, D) Darcy velocity UD [m/s] (for boundary particles
    the velocity last imposed by their virtual markers); p: (N,) pressure [Pa];
    mass: (N,) particle mass [kg] (rho_w d^D); t: () time [s]; step: () step count.
    """

    x: Array
    u: Array
    p: Array
    mass: Array
    t: Array
    step: Array


@_pytree
@dataclass(frozen=True)
class MarkerGrid(_Replace):
    """The porous markers' lattice (``porisph_jax.marker_grid``): cell (prod(shape),)
    int32, the marker of each lattice cell (``n_markers`` for none); static: the lattice
    point ``base`` of index 0 [m], its ``spacing`` [m], the index ``lo`` of cell 0 and
    the grid ``shape``, ``periodic`` (indices wrap), the stencil ``offsets``."""

    cell: Array
    base: tuple = field(metadata={"static": True}, default=())
    spacing: float = field(metadata={"static": True}, default=0.0)
    lo: tuple = field(metadata={"static": True}, default=())
    shape: tuple = field(metadata={"static": True}, default=())
    periodic: bool = field(metadata={"static": True}, default=False)
    offsets: tuple = field(metadata={"static": True}, default=())
    n_markers: int = field(metadata={"static": True}, default=0)


@_pytree
@dataclass(frozen=True)
class PorousMarkers(_Replace):
    """Fixed points filling the porous materials (METHOD.md §2), one per lattice cell.

    x: (Np, D) positions [m]; vol: (Np,) marker volume V_p [m^D]; material: (Np,)
    int index into ``Materials``; wall: (Np,) 1.0 for a wall marker (a point of a wall
    solid next to a material, giving the wall sum Sw of §2), 0.0 for a porous marker.
    Markers are not SPH neighbours of anything: they define the porosity of the fluid
    around them and host the piping diagnostics. grid: their lattice
    (:class:`MarkerGrid`), through which the kernel sums find them.
    """

    x: Array
    vol: Array
    material: Array
    wall: Array
    grid: MarkerGrid | None = None


@_pytree
@dataclass(frozen=True)
class Materials(_Replace):
    """Traced per-material parameters (M,) of the porous materials (METHOD.md §1).

    eps0: porosity [-]; d50: mean grain diameter [m]; the resistance coefficients are
    alpha = alpha_const + alpha_mult * alpha_DuPlessis(eps) and likewise beta: the
    Du Plessis closure is (0, 1), a constant c is (c, 0), a multiplier f is (0, f).
    """

    eps0: Array
    d50: Array
    alpha_const: Array
    alpha_mult: Array
    beta_const: Array
    beta_mult: Array


@_pytree
@dataclass(frozen=True)
class ThinWalls(_Replace):
    """The W thin walls of a scene (METHOD.md §8): zero-thickness segments (2D) or
    rectangles (3D), ``origin + s_k edges[k]`` for s_k in [0, 1].

    origin: (W, D) a corner [m]; edges: (W, D-1, D) the edge vectors [m] (orthogonal in
    3D); normal: (W, D) unit normal; owner: (Nt,) int, the wall of each thin-wall
    particle (index into the W walls).
    """

    origin: Array
    edges: Array
    normal: Array
    owner: Array


@_pytree
@dataclass(frozen=True)
class Boundary(_Replace):
    """Fixed data of the n_solid boundary particles (METHOD.md §6).

    normal: (Nb, D) unit normal pointing from the particle into the fluid;
    dist: (Nb,) distance from the particle to the solid surface [m];
    slip: (Nb,) 1.0 for a slip wall, 0.0 for no-slip;
    wet_sum: (Nb,) kernel sum sum_i V_i W(X_J - x_i) that a fully submerged marker sees
    (``boundary.wet_kernel_sum``): 0.5 s0 on a flat wall, 0.25 s0 in a square corner.
    The virtual marker sits at ``x + dist * normal`` on the surface.
    porous: the porous markers (None in a scene without porous materials).
    thin: the thin walls (None in a scene without them); the last n_thin of the Nb
    boundary particles are theirs.
    relax_target: (n_fluid,) the kernel sum of each fluid particle whose support mixes
    lattices in the initial fill, 0 for the others (``step.initial_kernel_sum``): the
    density-invariance target of those rows (None with ``mixed_relaxation = "off"``).
    Fluid data, kept here as fixed data of the scene.
    """

    normal: Array
    dist: Array
    slip: Array
    wet_sum: Array
    porous: PorousMarkers | None = None
    thin: ThinWalls | None = None
    relax_target: Array | None = None


@_pytree
@dataclass(frozen=True)
class Params(_Replace):
    """Traced float parameters (may be swept with vmap or differentiated).

    dt [s]; rho: water density rho_w [kg/m^3]; nu: kinematic viscosity [m^2/s];
    gravity: (D,) [m/s^2]; alpha_r: PPE relaxation (METHOD.md §5); beta_n: Neumann
    coefficient (§5); cs: Smagorinsky constant (§1); cg_rtol: CG relative residual;
    cm: added-mass coefficient CM of Cr (§1); materials: the porous ``Materials`` (None
    without porous media).
    """

    dt: Array
    rho: Array
    nu: Array
    gravity: Array
    alpha_r: Array
    beta_n: Array
    cs: Array
    cg_rtol: Array
    cm: Array | None = None
    materials: Materials | None = None


def make_params(
    dim: int,
    *,
    dt: float,
    rho: float = 1000.0,
    nu: float = 1.0e-6,
    gravity=None,
    alpha_r: float = 0.01,
    beta_n: float = 0.015,
    cs: float = 0.2,
    cg_rtol: float = 1e-8,
    cm: float = 0.34,
    materials: Materials | None = None,
    dtype=None,
) -> Params:
    """Params with the thesis defaults (METHOD.md 'Parameter values of the thesis')."""
    dtype = dtype or jnp.result_type(float)
    if gravity is None:
        gravity = [0.0] * (dim - 1) + [-9.81]
    f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    return Params(
        dt=f(dt),
        rho=f(rho),
        nu=f(nu),
        gravity=f(gravity),
        alpha_r=f(alpha_r),
        beta_n=f(beta_n),
        cs=f(cs),
        cg_rtol=f(cg_rtol),
        cm=f(cm),
        materials=None if materials is None else jax.tree_util.tree_map(f, materials),
    )


@_pytree
@dataclass(frozen=True)
class StepStats(_Replace):
    """What one step did, recorded as values in the scan output (STYLE.md habit 7).

    cg_iters: CG iterations; cg_residual: final relative residual |b - A p| / |b|;
    max_div: max |<div UD^{n+1}>| over interior fluid [1/s]; volume: the water volume
    sum(m / rho_hat) from the SPH density over the fluid inside the domain box [m^D]
    (``step.water_volume``); density_error, density_error_max: mean and max of
    |rho_hat / rho_w - 1| = |sum_j V_j W_ij / s0 - 1| over the rows whose support holds
    no free-surface particle (compression of the particle distribution); max_speed:
    max |UD| / eps [m/s];
    cfl: max_speed * dt / hk; n_surface: free-surface particles; rebuilt: 1 if the
    neighbour list was rebuilt this step; overflow: neighbour buffer overflowed;
    nonfinite: number of fluid particles with a non-finite x, u or p;
    thin_crossings: fluid particles whose move x^n -> x^{n+1} crossed a thin wall this
    step (0 without thin walls, METHOD.md §8); thin_held: fluid particles whose move
    would have crossed one and was held on its side (``boundary.hold_at_thin_walls``);
    wall_held: fluid particles put back on an ordinary wall's surface this step
    (``boundary.hold_at_walls``).
    """

    cg_iters: Array
    cg_residual: Array
    max_div: Array
    volume: Array
    density_error: Array
    density_error_max: Array
    max_speed: Array
    cfl: Array
    n_surface: Array
    rebuilt: Array
    overflow: Array
    nonfinite: Array
    thin_crossings: Array
    thin_held: Array
    wall_held: Array


@dataclass(frozen=True)
class Scene:
    """Everything a run starts from: facts (static) and initial arrays (traced)."""

    facts: SceneFacts
    particles: Particles
    boundary: Boundary
    params: Params
    kind: Array = field(default=None)  # (N,) int: 0 fluid, 1 wall, 2 thin wall
    name: str = "scene"
