"""Steady Darcy-Forchheimer seepage through a porous mound on a grid.

[beyond the thesis] The independent oracle for the SPH steady state, and an answer in
seconds. 2D (x, z; z up). In the porous material the steady momentum balance of
METHOD.md §1 without inertia and the continuity equation are

    0 = -g grad phi - a U - b |U| U,    div U = 0,    phi = P / (rho_w g) + z,

U the Darcy velocity, a = alpha nu (1-eps0)^2 / (eps0^3 D50^2), b = beta (1-eps0) /
(eps0^3 D50) (§1; alpha, beta: Du Plessis, a constant or a factor on it). Solving
a |U| + b |U|^2 = g |grad phi| for |U| gives U = -K grad phi with the Forchheimer
conductivity

    K(|grad phi|) = 2 g / (a + sqrt(a^2 + 4 b g |grad phi|))   [m/s],

so div(K grad phi) = 0, solved by Picard iteration on K (``solve``).

Boundary conditions: phi = the still-water level of the side it faces on the mound
surface in contact with open water (Dirichlet); no flux through the floor, the solids
(the caisson) and across sheet piles (zero-thickness vertical segments).

Discretisation: cell-centred finite volumes on a uniform grid of spacing h whose faces
lie on multiples of h (x = 0 and z = 0 are faces). A cell is active when its centre is
in the (closed) mound polygon, above the floor and in no solid; open water when it is
in neither. Per unit width a face between active cells carries
q = K_f (phi_P - phi_N) (face length h over distance h), K_f the harmonic mean; a face
to open water carries 2 K_P (phi_P - level) (half-cell distance); faces to solid cells,
below the floor or crossed by a sheet pile carry nothing. The linear solve is Jacobi-
preconditioned CG (``ppe.pcg``, the algorithm of ``jax.scipy.sparse.linalg.cg`` that
also returns its iterations and residual) on a matrix-free operator, in float64.

Example, the caisson's reference section (Case 1, no sheet piles):

    >>> import jax; jax.config.update("jax_enable_x64", True)
    >>> from porisph_jax import seepage
    >>> res = seepage.solve(seepage.caisson_section(), h=0.005)
    >>> res.head_at(seepage.CAISSON_GAUGES) - seepage.CAISSON_DATUM    # Piezo [m]
    >>> res.exit_zone(seepage.CAISSON_EXIT_ZONE).verdict()
    >>> res.discharge(0.0925)                                        # [m^2/s]
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from porisph_jax import piping, ppe, xla_options
from porisph_jax.geometry import Box, Polygon, ThinWall
from porisph_jax.operators import safe_norm
from porisph_jax.piping import _xp
from porisph_jax.porosity import du_plessis
from porisph_jax.state import _pytree

Array = jax.Array

E, W, N, S = range(4)
_SNAP = 1e-9  # [h] a point this close to a grid line counts as on it


# --------------------------------------------------------------------------- the section


@dataclass(frozen=True)
class Section:
    """A 2D section through a porous mound (x, z; z up) [m].

    mound: vertices (m, 2) of the mound polygon; eps0: porosity; d50: mean grain
    diameter [m]; gs: grain specific gravity (for the piping verdict); alpha, beta:
    constant resistance coefficients (None: Du Plessis' closure of eps0 times
    alpha_factor, beta_factor, METHOD.md §1); nu: kinematic viscosity [m^2/s];
    g: |gravity| [m/s^2]; solids: impermeable boxes ((x0, z0), (x1, z1)); sheet_piles:
    vertical zero-thickness segments ((x, z0), (x, z1)); levels: (x_min, x_max, level)
    still-water levels [m] of the open water by x (the first range holding an open-water
    cell's centre gives its head); floor: impermeable floor height (None: the lowest
    mound vertex).
    """

    mound: tuple[tuple[float, float], ...]
    eps0: float
    d50: float
    levels: tuple[tuple[float, float, float], ...]
    solids: tuple = ()
    sheet_piles: tuple = ()
    gs: float = 2.65
    alpha: float | None = None
    alpha_factor: float = 1.0
    beta: float | None = None
    beta_factor: float = 1.0
    nu: float = 1e-6
    g: float = 9.81
    floor: float | None = None

    def __post_init__(self):
        try:
            poly = Polygon(tuple(tuple(v) for v in self.mound))
        except (ValueError, TypeError) as err:
            raise ValueError(f"Section.mound: {err}") from None
        object.__setattr__(self, "mound", poly.vertices)
        _check(0.0 < self.eps0 < 1.0, "eps0", self.eps0, "in (0, 1)")
        for name in ("d50", "nu", "g"):
            _check(getattr(self, name) > 0.0, name, getattr(self, name), "> 0")
        _check(self.gs > 1.0, "gs", self.gs, "> 1")
        for name in ("alpha", "beta"):
            v = getattr(self, name)
            _check(v is None or v >= 0.0, name, v, ">= 0 or None")
        for name in ("alpha_factor", "beta_factor"):
            _check(getattr(self, name) >= 0.0, name, getattr(self, name), ">= 0")
        object.__setattr__(self, "levels", _levels(self.levels))
        object.__setattr__(self, "solids", tuple(_solid(s, k) for k, s in enumerate(self.solids)))
        piles = tuple(_pile(p, k) for k, p in enumerate(self.sheet_piles))
        object.__setattr__(self, "sheet_piles", piles)
        if self.floor is None:
            object.__setattr__(self, "floor", float(min(z for _, z in poly.vertices)))

    @property
    def polygon(self) -> Polygon:
        """The mound as a :class:`~porisph_jax.geometry.Polygon`."""
        return Polygon(self.mound)

    @property
    def boxes(self) -> tuple[Box, ...]:
        """The solids as :class:`~porisph_jax.geometry.Box` es."""
        return tuple(Box(lo, hi) for lo, hi in self.solids)

    @property
    def walls(self) -> tuple[ThinWall, ...]:
        """The sheet piles as :class:`~porisph_jax.geometry.ThinWall` segments."""
        return tuple(ThinWall.segment(a, b) for a, b in self.sheet_piles)

    def critical_gradient(self) -> float:
        """i_c = (Gs - 1) / (1 + e) of the mound material (§9)."""
        return float(piping.critical_gradient(self.gs, self.eps0))


def _check(ok: bool, field: str, value, want: str) -> None:
    if not ok:
        raise ValueError(f"Section.{field} must be {want}, got {value!r}")


def _levels(levels) -> tuple[tuple[float, float, float], ...]:
    out = tuple(tuple(float(c) for c in r) for r in levels)
    _check(len(out) > 0, "levels", levels, "at least one (x_min, x_max, level) range")
    for k, r in enumerate(out):
        ok = len(r) == 3 and r[0] < r[1]
        _check(ok, f"levels[{k}]", r, "(x_min, x_max, level) with x_min < x_max")
        _check(math.isfinite(r[2]), f"levels[{k}]", r, "a finite level")
    return out


def _solid(s, k: int):
    try:
        lo, hi = (tuple(float(c) for c in v) for v in s)
        Box(lo, hi)
    except (ValueError, TypeError) as err:
        raise ValueError(f"Section.solids[{k}] must be ((x0, z0), (x1, z1)): {err}") from None
    return lo, hi


def _pile(p, k: int):
    try:
        (xa, za), (xb, zb) = ((float(a), float(b)) for a, b in p)
    except (ValueError, TypeError) as err:
        raise ValueError(f"Section.sheet_piles[{k}] must be ((x, z0), (x, z1)): {err}") from None
    _check(xa == xb and za != zb, f"sheet_piles[{k}]", p, "vertical, ((x, z0), (x, z1)), z0 != z1")
    return (xa, min(za, zb)), (xa, max(za, zb))


def resistance(section: Section) -> tuple[float, float]:
    """alpha, beta of the mound: constants, or Du Plessis (T2.10-T2.11) times the factors."""
    alpha_dp, beta_dp = (float(c) for c in du_plessis(section.eps0))
    alpha = section.alpha if section.alpha is not None else section.alpha_factor * alpha_dp
    beta = section.beta if section.beta is not None else section.beta_factor * beta_dp
    return alpha, beta


def drag_coefficients(section: Section) -> tuple[float, float]:
    """a = alpha nu (1-eps)^2 / (eps^3 D50^2) [1/s], b = beta (1-eps) / (eps^3 D50) [1/m] (§1)."""
    alpha, beta = resistance(section)
    eps, d50 = section.eps0, section.d50
    a = alpha * section.nu * (1.0 - eps) ** 2 / (eps**3 * d50**2)
    b = beta * (1.0 - eps) / (eps**3 * d50)
    return a, b


def conductivity(a, b, g, grad_norm):
    """Forchheimer K = 2 g / (a + sqrt(a^2 + 4 b g |grad phi|)) [m/s] (a|U| + b|U|^2 = g|i|)."""
    return 2.0 * g / (a + jnp.sqrt(a * a + 4.0 * b * g * grad_norm))


# --------------------------------------------------------------------------- the grid


@dataclass(frozen=True)
class Grid:
    """A uniform grid of nz x nx cells of spacing h [m], lower-left corner (x0, z0).

    Cell (j, i) has its centre at (x0 + (i + 1/2) h, z0 + (j + 1/2) h); fields are
    (nz, nx) arrays, row j going up.
    """

    x0: float
    z0: float
    h: float
    nx: int
    nz: int

    @property
    def x(self) -> np.ndarray:
        """Cell-centre x (nx,) [m]."""
        return self.x0 + (np.arange(self.nx) + 0.5) * self.h

    @property
    def z(self) -> np.ndarray:
        """Cell-centre z (nz,) [m]."""
        return self.z0 + (np.arange(self.nz) + 0.5) * self.h

    def centres(self) -> np.ndarray:
        """Cell centres (nz, nx, 2) [m]."""
        xx, zz = np.meshgrid(self.x, self.z)
        return np.stack([xx, zz], axis=-1)


def make_grid(section: Section, h: float) -> Grid:
    """The grid of spacing h over the mound plus one ring of cells; faces on multiples of h."""
    lo, hi = section.polygon.bounds()
    i0 = math.floor(lo[0] / h + _SNAP) - 1
    j0 = math.floor(lo[1] / h + _SNAP) - 1
    nx = math.ceil(hi[0] / h - _SNAP) + 1 - i0
    nz = math.ceil(hi[1] / h - _SNAP) + 1 - j0
    return Grid(x0=i0 * h, z0=j0 * h, h=h, nx=nx, nz=nz)


@_pytree
@dataclass(frozen=True)
class Stencil:
    """The faces of every cell, (nz, nx) and (4, nz, nx) arrays (order E, W, N, S).

    active: unknown cells; link: the face joins two active cells (not crossed by a pile;
    bool, or the open fraction in [0, 1] of a face a pile crosses in part, which scales
    its transmissibility: ``design.closure``); wet: the face joins an active cell to
    open water (Dirichlet); level: the head of that open water [m] (0 elsewhere).
    """

    active: Array
    link: Array
    wet: Array
    level: Array


_PAD = (((0, 0), (0, 1)), ((0, 0), (1, 0)), ((0, 1), (0, 0)), ((1, 0), (0, 0)))
_ALL, _FROM1, _TO1 = slice(None), slice(1, None), slice(None, -1)
_CUT = ((_ALL, _FROM1), (_ALL, _TO1), _FROM1, _TO1)


def shift(f, d: int):
    """The value of the d-neighbour (d = E, W, N, S) on each cell of a (nz, nx) field, 0
    (False) beyond the grid; rows go up in z, columns in x. numpy in, numpy out."""
    return _xp(f).pad(f[_CUT[d]], _PAD[d])


def neighbours(f):
    """The E, W, N, S neighbours' values (4, nz, nx) of a (nz, nx) field."""
    return _xp(f).stack([shift(f, d) for d in range(4)])


def classify(section: Section, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """active, water (nz, nx) bool: centre in the mound / in open water (see module doc)."""
    c = grid.centres().reshape(-1, 2)
    solid = c[:, 1] < section.floor - _SNAP * grid.h
    for box in section.boxes:
        solid |= box.contains(c)
    in_mound = section.polygon.contains(c)
    shape = (grid.nz, grid.nx)
    return (in_mound & ~solid).reshape(shape), (~in_mound & ~solid).reshape(shape)


def pile_cuts(section: Section, grid: Grid) -> np.ndarray:
    """(nz, nx) bool: the east face of the cell is crossed by a sheet pile.

    A pile at x crosses the face between the centres c_i < x <= c_{i+1} of each row whose
    centre z lies in [z0, z1] (a pile on a centre closes the face to its west).
    """
    cut = np.zeros((grid.nz, grid.nx), bool)
    for wall in section.walls:
        (x, z0), (_, z1) = sorted(map(tuple, wall.corners()), key=lambda c: c[1])
        s = (x - grid.x0) / grid.h - 0.5
        s = round(s) if abs(s - round(s)) < _SNAP else s
        i = math.ceil(s) - 1
        if 0 <= i < grid.nx - 1:
            tol = _SNAP * grid.h
            cut[(grid.z >= z0 - tol) & (grid.z <= z1 + tol), i] = True
    return cut


def level_of(section: Section, x: np.ndarray) -> np.ndarray:
    """The still-water level (n,) [m] of open-water cells at x (n,), NaN where no range
    holds x (the first range that does wins)."""
    out = np.full(x.shape, np.nan)
    for x_min, x_max, level in reversed(section.levels):
        out = np.where((x >= x_min) & (x <= x_max), level, out)
    return out


def make_stencil(section: Section, grid: Grid) -> Stencil:
    """The faces of every active cell (see :class:`Stencil`); checks the levels."""
    active, water = classify(section, grid)
    if not active.any():
        raise ValueError(f"h = {grid.h}: no cell centre lies in the mound (h too coarse?)")
    cut_e = pile_cuts(section, grid)
    none = np.zeros_like(cut_e)
    cut = np.stack([cut_e, shift(cut_e, W), none, none])
    link = active & neighbours(active) & ~cut
    wet = active & neighbours(water) & ~cut
    c = grid.centres()
    nb_x, nb_z = neighbours(c[..., 0]), neighbours(c[..., 1])
    level = np.zeros(wet.shape)
    for d in range(4):
        nb = nb_x[d], nb_z[d]
        lev = level_of(section, nb[0])
        level[d] = np.where(wet[d], lev, 0.0)
        _check_levels(wet[d], lev, c, nb)
    if not wet.any():
        raise ValueError("Section.levels: no active cell touches open water (no head is given)")
    return Stencil(*(jnp.asarray(a) for a in (active, link, wet, level)))


def _check_levels(wet, lev, c, nb) -> None:
    missing = wet & np.isnan(lev)
    if missing.any():
        j, i = np.argwhere(missing)[0]
        raise ValueError(
            f"Section.levels: no (x_min, x_max, level) range holds the open water at "
            f"({nb[0][j, i]:.6g}, {nb[1][j, i]:.6g}) next to the mound"
        )
    dry = wet & (lev < c[..., 1])
    if dry.any():
        j, i = np.argwhere(dry)[0]
        raise ValueError(
            f"Section.levels: the mound cell at ({c[j, i, 0]:.6g}, {c[j, i, 1]:.6g}) lies "
            f"above the still-water level {lev[j, i]} of the water it touches (a phreatic "
            "surface is not modelled)"
        )


# --------------------------------------------------------------------------- the discrete operator


def face_gradients(phi, st: Stencil, h):
    """(phi_N - phi_P) / distance on every face (4, nz, nx) [-]: h between cells, h/2 to
    open water (phi_N = level), 0 on closed faces (no flux)."""
    to_cell = (neighbours(phi) - phi) / h
    to_water = 2.0 * (st.level - phi) / h
    return jnp.where(st.link, to_cell, jnp.where(st.wet, to_water, 0.0))


def cell_gradient(phi, st: Stencil, h):
    """grad phi at the cell centres (nz, nx, 2): the mean of the two face gradients per axis."""
    f = face_gradients(phi, st, h)
    return jnp.stack([0.5 * (f[E] - f[W]), 0.5 * (f[N] - f[S])], axis=-1)


def transmissibilities(k, st: Stencil):
    """Face coefficients (4, nz, nx) [m/s]: harmonic mean 2 K_P K_N / (K_P + K_N) between
    active cells (times the open fraction of a partly closed face), 2 K_P to open water
    (half the distance), 0 elsewhere."""
    kn = neighbours(k)
    t_cell = jnp.where(st.link, st.link * 2.0 * k * kn / jnp.where(st.link, k + kn, 1.0), 0.0)
    t_water = jnp.where(st.wet, 2.0 * k, 0.0)
    return t_cell, t_water


def operator(t_cell, t_water, active):
    """(A phi)_P = sum_f t_f (phi_P - phi_N) + sum_wet t_w phi_P on active cells, phi on the
    rest (identity rows): symmetric positive definite. Returns (matvec, diag)."""
    diag = jnp.where(active, jnp.sum(t_cell + t_water, axis=0), 1.0)

    def matvec(phi):  # t_cell vanishes on the identity rows; five-point, fused by XLA
        return diag * phi - sum(t_cell[d] * shift(phi, d) for d in range(4))

    return matvec, diag


def rhs(t_water, st: Stencil):
    """b_P = sum_wet t_w level (nz, nx) [m^2/s]: the Dirichlet heads moved to the right."""
    return jnp.sum(t_water * st.level, axis=0)


def linear_residual(phi, k, st: Stencil):
    """|A(K) phi - b(K)| / |b(K)| over the active cells (the relative mass imbalance)."""
    t_cell, t_water = transmissibilities(k, st)
    mv, _ = operator(t_cell, t_water, st.active)
    b = rhs(t_water, st)
    r = jnp.where(st.active, mv(phi) - b, 0.0)
    return jnp.sqrt(jnp.vdot(r, r) / jnp.vdot(b, b))


def cell_conductivity(phi, st: Stencil, h, a, b, g):
    """K(|grad phi|) on every cell (nz, nx) [m/s]."""
    grad = cell_gradient(phi, st, h)
    return conductivity(a, b, g, safe_norm(grad))


def face_flux(phi, k, st: Stencil):
    """Outward flux per unit width through every face of every cell (4, nz, nx) [m^2/s]."""
    t_cell, t_water = transmissibilities(k, st)
    return t_cell * (phi - neighbours(phi)) + t_water * (phi - st.level)


def picard(st: Stencil, h, a, b, g, tol, relax, cg_rtol, max_picard: int, cg_maxiter: int):
    """Picard iteration on K: solve div(K(phi^n) grad phi) = 0 for phi*, set phi^{n+1} =
    phi^n + relax (phi* - phi^n), until max |phi* - phi^n| < tol [m] or ``max_picard``
    linear solves. The first solve is Darcy's (K = g / a, from the mean level, taken
    whole).

    Returns phi (nz, nx), the linear solves, the last head change [m], the CG iterations
    of all solves, the largest final CG residual and the head change of every solve
    (max_picard,) (NaN after the last).
    """

    def linear(phi0, k):
        t_cell, t_water = transmissibilities(k, st)
        mv, diag = operator(t_cell, t_water, st.active)
        return ppe.pcg(mv, rhs(t_water, st), phi0, 1.0 / diag, cg_rtol, cg_maxiter)

    def cond(s):
        _, _, n, change, *_ = s
        return (change >= tol) & (n < max_picard)

    def body(s):
        phi, k, n, _, its, res, history = s
        new, (n_its, n_res) = linear(phi, k)
        change = jnp.max(jnp.where(st.active, jnp.abs(new - phi), 0.0))
        phi = phi + jnp.where(n == 0, 1.0, relax) * (new - phi)
        k = cell_conductivity(phi, st, h, a, b, g)
        history = history.at[n].set(change)
        return phi, k, n + 1, change, its + n_its, jnp.maximum(res, n_res), history

    start = jnp.where(st.active, jnp.sum(st.level) / jnp.sum(st.wet), 0.0)
    k0 = jnp.where(st.active, g / a, 1.0)
    zero = jnp.zeros((), jnp.int32)
    history = jnp.full((max_picard,), jnp.nan)
    init = (start, k0, zero, jnp.asarray(jnp.inf), zero, jnp.zeros(()), history)
    phi, k, n, change, its, res, history = lax.while_loop(cond, body, init)
    return phi, (n, change, its, res, history)


@partial(xla_options.jit, static_argnames=("max_picard", "cg_maxiter"))
def steady(st: Stencil, h, a, b, g, tol, relax, cg_rtol, *, max_picard: int, cg_maxiter: int):
    """:func:`picard`, then on its phi: K, grad phi, the face fluxes and the residual of
    :func:`linear_residual`, in one compiled function. Returns (fields, stats)."""
    phi, stats = picard(st, h, a, b, g, tol, relax, cg_rtol, max_picard, cg_maxiter)
    k = cell_conductivity(phi, st, h, a, b, g)
    fields = (phi, k, cell_gradient(phi, st, h), face_flux(phi, k, st))
    return fields, (*stats, linear_residual(phi, k, st))


# --------------------------------------------------------------------------- the result


@dataclass(frozen=True)
class SeepageResult:
    """The steady seepage field on the grid; numpy arrays, NaN outside the active cells.

    head: phi = P / (rho_w g) + z (nz, nx) [m]; gradient: the hydraulic gradient
    i = grad phi (nz, nx, 2) [-] (the flow goes down it); velocity: the Darcy velocity
    U = -K grad phi (nz, nx, 2) [m/s]; conductivity: K (nz, nx) [m/s]; flux: the outward
    flux per unit width through each face E, W, N, S of each cell (4, nz, nx) [m^2/s];
    picard_iterations (linear solves, the first one Darcy's),
    head_change (the last max |phi* - phi^n| of :func:`picard` [m]), converged, history
    (the head change of every linear solve); cg_iterations (all solves together), cg_residual (the
    largest final CG residual); residual: |A(K(phi)) phi - b| / |b|, the relative mass
    imbalance of the returned field.
    """

    section: Section
    grid: Grid
    stencil: Stencil
    head: np.ndarray
    gradient: np.ndarray
    velocity: np.ndarray
    conductivity: np.ndarray
    flux: np.ndarray
    picard_iterations: int
    head_change: float
    converged: bool
    history: tuple[float, ...]
    cg_iterations: int
    cg_residual: float
    residual: float

    @property
    def active(self) -> np.ndarray:
        """(nz, nx) bool, the cells in the porous material."""
        return np.asarray(self.stencil.active)

    @property
    def gradient_norm(self) -> np.ndarray:
        """|i| (nz, nx) [-]."""
        return np.linalg.norm(self.gradient, axis=-1)

    @property
    def upward(self) -> np.ndarray:
        """The upward (exit) component i_up = -d phi / dz (nz, nx) [-] (> 0: flow up)."""
        return piping.upward_component(self.gradient)

    def boundary_flux(self) -> tuple[float, float]:
        """Total inflow and outflow through the wet mound surface [m^2/s] (both >= 0)."""
        q = self.flux[np.asarray(self.stencil.wet)]
        return float(-np.sum(q[q < 0.0])), float(np.sum(q[q > 0.0]))

    def discharge(self, x: float) -> float:
        """Discharge per unit width through the vertical line x [m] (+ towards +x) [m^2/s].

        The line is moved to the nearest column of faces; every face on it with an
        active cell on one side counts (between cells and to open water).
        """
        g = self.grid
        k = round((x - g.x0) / g.h)
        if not 1 <= k <= g.nx - 1 or not self.active[:, k - 1 : k + 1].any():
            raise ValueError(f"x = {x}: the vertical line does not cross the mound")
        q = self.flux
        west, east = self.active[:, k - 1], self.active[:, k]
        wet_w = np.asarray(self.stencil.wet)[W, :, k]
        return float(
            np.sum(np.where(west, q[E, :, k - 1], 0.0))
            - np.sum(np.where(east & wet_w, q[W, :, k], 0.0))
        )

    def head_at(self, points) -> np.ndarray:
        """phi (n,) [m] at points (n, 2): bilinear in the active cell centres around each.

        Inactive corners are dropped and the weights renormalised (nearest active corner
        where the remaining weights vanish). Raises ValueError naming the first point
        outside the mound (or inside a solid), or with no active cell around it.
        """
        p = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"points must have shape (n, 2), got {np.shape(points)}")
        self._check_inside(p)
        g = self.grid
        s = (p - [g.x0, g.z0]) / g.h - 0.5
        i0 = np.floor(s).astype(int)
        t = s - i0
        out = np.empty(len(p))
        for n, ((i, j), (tx, tz)) in enumerate(zip(i0, t, strict=True)):
            cols, rows = [i, i + 1, i, i + 1], [j, j, j + 1, j + 1]
            w = np.array([(1 - tx) * (1 - tz), tx * (1 - tz), (1 - tx) * tz, tx * tz])
            ok = self.active[rows, cols]
            if not ok.any():
                raise ValueError(f"point {tuple(p[n])}: no active cell around it at h = {g.h}")
            w = np.where(ok, w, 0.0)
            if w.sum() < 1e-12:  # only zero-weight corners are active: the nearest one
                d2 = (np.array(cols) - s[n, 0]) ** 2 + (np.array(rows) - s[n, 1]) ** 2
                w = np.eye(4)[np.argmin(np.where(ok, d2, np.inf))]
            out[n] = np.dot(w, np.where(ok, self.head[rows, cols], 0.0)) / w.sum()
        return out

    def _check_inside(self, p: np.ndarray) -> None:
        inside = self.section.polygon.contains(p)
        for box in self.section.boxes:
            inside &= ~(box.contains(p) & (box.distance(p) > 1e-12))
        if not inside.all():
            bad = tuple(float(c) for c in p[~inside][0])
            raise ValueError(f"point {bad} lies outside the porous mound")

    def exit_zone(self, zone, i_c: float | None = None) -> piping.ExitZoneSummary:
        """The gradient over the active cells whose centre lies in ``zone`` (a Box or a
        Polygon), with the critical gradient i_c (default: the mound's, §9).

        Where an impermeable face meets the wet surface (the caisson's harbour heel) the
        gradient is singular (integrable): the mean |i| converges with h, the max grows
        (caisson section: 0.55, 1.16, 1.85, 2.90 at h = 20, 10, 5, 2.5 mm).
        """
        act = self.active
        pts = self.grid.centres()[act]
        i_c = self.section.critical_gradient() if i_c is None else i_c
        return piping.exit_zone_summary(pts, self.gradient[act], zone, i_c)


def solve(
    section: Section,
    h: float,
    *,
    tol: float = 1e-10,
    max_picard: int = 200,
    relax: float = 1.0,
    cg_rtol: float = 1e-12,
    cg_maxiter: int = 20000,
) -> SeepageResult:
    """Steady Darcy-Forchheimer seepage through ``section`` on a grid of spacing h [m].

    tol: Picard stops when the head changes by less than tol [m]; relax: Picard
    under-relaxation in (0, 1]; cg_rtol, cg_maxiter: of each linear solve. float64 only
    (needs ``jax_enable_x64``). Raises ValueError on bad input, naming the field.
    """
    if not jax.config.read("jax_enable_x64"):
        raise ValueError(
            "seepage.solve runs in float64: call jax.config.update('jax_enable_x64', True)"
        )
    try:
        spacing = float(h)
    except (TypeError, ValueError):
        spacing = math.nan
    if not (spacing > 0.0 and math.isfinite(spacing)):
        raise ValueError(f"h must be a positive grid spacing [m], got {h!r}")
    if not 0.0 < relax <= 1.0:
        raise ValueError(f"relax must be in (0, 1], got {relax!r}")
    if not (tol > 0.0 and max_picard >= 1):
        raise ValueError(f"tol must be > 0 and max_picard >= 1, got {tol!r}, {max_picard!r}")
    grid = make_grid(section, spacing)
    st = make_stencil(section, grid)
    a, b = drag_coefficients(section)
    (phi, k, grad, flux), (n, change, its, cg_res, history, residual) = steady(
        st, grid.h, a, b, section.g, tol, relax, cg_rtol,
        max_picard=max_picard, cg_maxiter=cg_maxiter,
    )  # fmt: skip
    nan = partial(_masked, np.asarray(st.active))
    hist = np.asarray(history)
    return SeepageResult(
        section=section,
        grid=grid,
        stencil=st,
        head=nan(phi),
        gradient=nan(grad),
        velocity=nan(-k[..., None] * grad),
        conductivity=nan(k),
        flux=np.asarray(flux),
        picard_iterations=int(n),
        head_change=float(change),
        converged=bool(change < tol),
        history=tuple(float(c) for c in hist[np.isfinite(hist)]),
        cg_iterations=int(its),
        cg_residual=float(cg_res),
        residual=float(residual),
    )


def _masked(active: np.ndarray, f) -> np.ndarray:
    """f as numpy, NaN outside the active cells ((nz, nx) or (nz, nx, 2))."""
    f = np.asarray(f)
    return np.where(active if f.ndim == 2 else active[..., None], f, np.nan)


# --------------------------------------------------------------------------- the caisson's section

CAISSON_DATUM = 0.45  # [m] head datum of the thesis: Piezo = phi - 0.45
CAISSON_GAUGES = np.array(
    [[x, 0.40] for x in (-0.12, -0.05, 0.05, 0.135, 0.235, 0.31)]
    + [[x, 0.33] for x in (-0.22, -0.10, 0.0, 0.0925, 0.185, 0.285, 0.40)]
    + [[x, 0.23] for x in (-0.30, 0.0925, 0.285, 0.50)]
)  # (17, 2) [m]
CAISSON_EXIT_ZONE = Box((0.185, 0.40), (0.285, 0.43))  # harbour crest, within 0.03 m of it


def caisson_section(sheet_piles: bool = False) -> Section:
    """The caisson breakwater's reference section (x = 0 at the caisson's sea-side face, z up from
    the floor) [m]: rubble mound eps0 = 0.498, D50 = 3.1 mm, Gs = 2.63, crest z = 0.43
    from x = -0.10 to 0.285, slopes 1:1.5 to the floor; caisson 0 <= x <= 0.185,
    0.43 <= z <= 0.625; water 0.565 (sea, x < 0) and 0.465 (harbour, x > 0.185).
    ``sheet_piles`` (Case 2): thin piles at x = 0.010 and 0.175 from z = 0.23 to 0.43.
    Every line of it is a grid face at h = 5 and 2.5 mm; at 10 and 20 mm some fall on
    cell centres (x = 0.185, 0.175 at 10 mm; z = 0.43, x = 0.010 at 20 mm, where that
    pile closes the face x = 0) or between faces: the geometry moves by up to h/2.
    """
    piles = (((0.010, 0.23), (0.010, 0.43)), ((0.175, 0.23), (0.175, 0.43)))
    return Section(
        mound=((-0.745, 0.0), (0.93, 0.0), (0.285, 0.43), (-0.10, 0.43)),
        eps0=0.498,
        d50=0.0031,
        gs=2.63,
        solids=(((0.0, 0.43), (0.185, 0.625)),),
        sheet_piles=piles if sheet_piles else (),
        levels=((-math.inf, 0.0, 0.565), (0.185, math.inf, 0.465)),
        nu=1e-6,
        g=9.81,
    )
