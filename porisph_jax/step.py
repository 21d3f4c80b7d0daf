"""One projection step of the stabilised ISPH (METHOD.md §4-7), composed of named stages.

``make_step(facts)`` returns ``step(particles, nbrs, boundary, params) ->
(particles, nbrs, StepStats)``, the composition

    local -> predictor (§4) -> free surface (§7) -> PPE system (§5) -> solve
          -> wall pressures (§6) -> pressure gradient -> corrector (§4, §6, §8)
          -> statistics

of the pure stage functions below. The scheme (``porisph_jax.scheme``) is read once,
from the static ``SceneFacts``, when the step is built, and so is which terms are
traced: no free-surface code without a free surface, no turbulence code without
turbulence, no wall code without walls, no porous code without porous media, no
thin-wall visibility (METHOD.md §8) without thin walls.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from porisph_jax import boundary as bc
from porisph_jax import free_surface, kernels, neighbors, operators, porosity, ppe, small_linalg
from porisph_jax.porosity import Medium, open_water
from porisph_jax.state import Boundary, Params, Particles, SceneFacts, StepStats

Array = jax.Array


def _concat(fluid_values, boundary_values, facts: SceneFacts):
    return jnp.concatenate([fluid_values, boundary_values]) if facts.has_walls else fluid_values


def _boundary_zeros(facts: SceneFacts, like, trailing=()):
    return jnp.zeros((facts.n_solid,) + trailing, like.dtype)


def eddy_viscosity(u_int_rows, u_int_all, vol_all, pairs, params: Params, facts: SceneFacts):
    """Smagorinsky nuT = (Cs Delta)^2 S, Delta = 2.4 d (§1, T2.7)."""
    s2 = operators.strain_rate_sq(u_int_rows, u_int_all, vol_all, pairs)
    ok = s2 > 0.0
    s = jnp.where(ok, jnp.sqrt(jnp.where(ok, s2, 1.0)), 0.0)  # finite derivative at 0
    return (params.cs * 2.4 * facts.dx) ** 2 * s


def scene_medium(x, boundary: Boundary, params, facts) -> Medium:
    """The medium of the fluid rows: open water, or the porous medium of §1-2."""
    nf = facts.n_fluid
    if not facts.porous:
        return open_water(nf, x.dtype)
    return porosity.medium(x[:nf], boundary.porous, params, facts)


def volumes(mass, eps, rho, facts: SceneFacts):
    """(V_f, V_all): the fluid rows' volumes m / (eps rho_w) (§3) and, with the boundary
    particles' m / rho_w appended, those of every neighbour."""
    nf = facts.n_fluid
    vol_f = mass[:nf] / (eps * rho)
    return vol_f, _concat(vol_f, mass[nf:] / rho, facts)


def lattice_references(vol_f, facts: SceneFacts):
    """(s0, c) of each row's own lattice, spacing V^(1/D): the kernel sum s0 that the
    density relaxation aims at (``ppe.source``) and the moment c of L = c I
    (``kernels.lattice_moment_at``). Without porous media: the constant lattice sum of
    spacing d and c = None (nothing corrected).

    [beyond the thesis] Fluid inside a material lies at the spacing d / eps0^(1/D),
    where the kernel sum differs from that of spacing d and the SPH gradient and the
    matrix L of §7 are short by the factor c (0.93 at eps0 = 0.5, 0.77 at 0.4 with
    hk = 1.2 d in 2-D). With the thesis' plain gradient the porous column comes to
    rest with its head high at the floor; the scheme's gradient renormalises by L_i^-1
    and falls back on grad / c where L_i cannot be inverted
    (:func:`renormalised_pressure_gradient`). The free-surface test keeps the thesis' L.
    """
    if not facts.porous:
        return facts.lattice_sum, None
    spacing = vol_f ** (1.0 / facts.dim)
    return (
        kernels.lattice_sum_at(spacing, facts.h, facts.dim, facts.dx),
        kernels.lattice_moment_at(spacing, facts.h, facts.dim, facts.dx),
    )


TRACE_MIN = 0.3  # tr L_i / D below this at a free-surface row (a lone particle): keep c
DET_MIN = 0.05  # det L_i below this at an interior row (an isolated particle): keep c


def renormalised_pressure_gradient(grad, lmat, moment, interior):
    """The interior rows' pressure gradient L_i^-1 grad, L_i = sum_j V_j (x_j - x_i) (x)
    grad W_ij over all the row's neighbours (fluid, wall, thin wall;
    ``operators.correction_matrix``); rows at a free surface or with det L_i <= DET_MIN
    keep grad / c (c: the lattice moment of :func:`lattice_references`). Shape (R, D),
    or (R, D, m) for m gradients at once. See :func:`surface_moment` for the
    free-surface rows.

    [beyond the thesis] The lattice moment c is exact only inside a uniform lattice.
    Where the porous lattice (spacing d / eps0^(1/D)) meets open water or the wall
    lattice (spacing d), L_i differs from c I by up to tens of per cent (L_zz / c spans
    0.2-1.2 in the caisson mound's transition layer at d = 20 mm), and a mound at rest
    would hold its water with a biased pressure gradient.
    """
    ok = interior & (small_linalg.det(lmat) > DET_MIN)
    solved = small_linalg.solve_where(ok, lmat, grad)  # grad (R, D) or (R, D, m)
    keep = ok.reshape((-1,) + (1,) * (grad.ndim - 1))
    return jnp.where(keep, solved, grad / moment.reshape(keep.shape))


MIXED_VOLUME = 0.05  # a neighbour whose volume differs from the row's by more: mixed


def mixed_lattice(vol_rows, vol_all, pairs):
    """(R,) True for rows whose support mixes lattices: a neighbour (fluid or boundary)
    whose volume differs from the row's own by more than MIXED_VOLUME (the porous
    lattice, spacing d / eps0^(1/D), meeting open water or the wall lattice, spacing d).
    There the kernel sum differs from the lattice's s0 and sum_j V_j grad W_ij is not
    zero even with every particle on its initial lattice (:func:`pressure_gradient`,
    ``ppe.consistent_source``)."""
    v_j = operators.gather(vol_all, pairs)
    off = jnp.abs(v_j / vol_rows[:, None] - 1.0) > MIXED_VOLUME
    return jnp.any(pairs.valid & off, axis=1)


def initial_kernel_sum(particles: Particles, boundary: Boundary, params: Params, facts):
    """(n_fluid,) ``Boundary.relax_target``: sum_j V_j W_ij of the fluid rows whose
    support mixes lattices in the initial fill (§3, §5), 0 in the others; at least the
    own lattice's s0 in the rows whose support the free surface cuts.

    [beyond the thesis] Where lattices meet, the lattice's s0 is not the kernel sum even
    with every particle in place, so the consistent PPE (``ppe.consistent_source``)
    cannot aim those rows' density-invariance term at s0. Dropping the term leaves only
    the minimum-pressure form's weak repulsion to hold their particles apart: at the
    caisson's toes, where the slope meets the floor, the open water beside the pore
    lattice then sinks towards the floor and a jet grows along it. Aimed at the kernel
    sum each particle had in the fill, the fill at rest gives the same pressure as
    without the term, and a particle keeps its target as it moves. A row that comes to
    mix later (water entering the pores beside a wall, a pore particle sliding along a
    sheet pile) has no fill target: it keeps the term aimed at its own lattice's s0
    (``relaxation``). Dropped there, nothing holds those rows' particles apart but the
    weak repulsion, and the pore water beside the walls of the porous column compresses
    by 1-2 % (its level 4 mm low at d = 10 mm). A support the surface cuts is short of
    its sum for want of neighbours, not by expansion: a particle that carried that sum
    into the interior (the caisson's harbour water over the crest, driven down the slope)
    was held compressed, its kernel sum 40 % over the target, and its pressure pulsed at
    the caisson's face. At the surface the term acts only on a row above its target
    (``ppe.relaxed_rows``), so a target raised to s0 leaves the fill at rest.
    """
    nbrs = neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(particles.x, boundary, facts)
    )
    return _fill_kernel_sum(particles, nbrs, boundary, params, facts)


@functools.partial(jax.jit, static_argnames="facts")
def _fill_kernel_sum(particles, nbrs, boundary, params, facts):
    """``initial_kernel_sum`` on an allocated neighbour list, compiled as one program (the
    scene is built once: op by op, its hundred small programs compile one by one)."""
    loc = local(particles, nbrs, boundary, params, facts, None)
    ksum = operators.kernel_sum(loc.vol_f, loc.vol_all, loc.pairs, facts)
    target = ksum
    if facts.free_surface:  # a support the surface cuts: at least the lattice's s0
        surface = surface_rows(loc, boundary, params, facts)[0]
        cut = surface | near_surface_rows(surface, loc.pairs, facts)
        target = jnp.where(cut, jnp.maximum(ksum, lattice_references(loc.vol_f, facts)[0]), ksum)
    return jnp.where(mixed_lattice(loc.vol_f, loc.vol_all, loc.pairs), target, 0.0)


def surface_moment(lmat, moment):
    """(R,) tr L_i / D: the divisor of the free-surface rows' difference gradient in
    porous scenes (instead of c; c where tr L_i / D <= TRACE_MIN, a particle nearly
    alone). A surface row's support is cut, so tr L / D is about 0.75 where the lattice
    gives c = 1; dividing by c would leave the surface rows' gradient 25 % short."""
    trace = jnp.trace(lmat, axis1=-2, axis2=-1) / lmat.shape[-1]
    return jnp.where(trace > TRACE_MIN, trace, moment)


def water_volume(vol_water, density, deep, x_f, facts: SceneFacts):
    """() sum_i m_i / rho_hat_i [m^D] over the fluid inside the domain box: the water
    volume from the SPH density rho_hat_i = rho_w sum_j V_j W_ij / s0_i (§3, T3.14) of
    the rows away from the free surface (``deep``), and m_i / rho_w at the rows whose
    support the surface cuts (their kernel sum is short of s0 for want of neighbours,
    not by expansion). A compressed or expanded interior changes it; so does a particle
    that leaves the box."""
    v = jnp.where(deep, vol_water / density, vol_water)
    return jnp.sum(jnp.where(neighbors.inside_box(x_f, facts), v, 0.0))


# --- the stages ---------------------------------------------------------------------


class Local(NamedTuple):
    """What every stage reads of the particles' neighbourhood this step."""

    x: Array  # (N,) positions, fluid first
    pairs: neighbors.Pairs  # the fluid rows' pairs
    mpairs: neighbors.Pairs | None  # the boundary markers' pairs (None without walls)
    medium: Medium
    vol_f: Array  # (n_fluid,) V_i = m_i / (eps_i rho_w)
    vol_all: Array  # (N,) with the boundary particles' m / rho_w
    eps_all: Array  # (N,) porosity, 1 at the boundary particles
    is_fluid_nbr: Array  # (R, K) the pair's neighbour is a fluid particle


def local(particles, nbrs, boundary, params, facts, medium_fn) -> Local:
    """The pairs, the medium (§1-2) and the volumes (§3) of the particles."""
    x = particles.x
    pairs = neighbors.fluid_pairs(x, nbrs, facts, boundary)
    medium = (
        scene_medium(x, boundary, params, facts)
        if medium_fn is None
        else medium_fn(x, pairs, facts)
    )
    vol_f, vol_all = volumes(particles.mass, medium.eps, params.rho, facts)
    mpairs = neighbors.marker_pairs(x, boundary, nbrs, facts) if facts.has_walls else None
    eps_all = _concat(medium.eps, jnp.ones((facts.n_solid,), x.dtype), facts)
    return Local(x, pairs, mpairs, medium, vol_f, vol_all, eps_all, pairs.j < facts.n_fluid)


def with_walls(v_f, loc: Local, boundary, facts, rule=bc.wall_velocity):
    """Fluid values plus the boundary particles' values from their markers (§6)."""
    if not facts.has_walls:
        return v_f
    v_all = _concat(v_f, _boundary_zeros(facts, v_f, v_f.shape[1:]), facts)
    return _concat(v_f, rule(v_all, loc.vol_all, loc.mpairs, boundary), facts)


class Predicted(NamedTuple):
    u_all: Array  # (N, D) U^n with the boundary particles' velocities
    accel: Array  # (n_fluid, D) g + viscous acceleration
    force: Array  # (n_fluid, D) accel less the drag at U^n (f of §5-6)
    u_star: Array  # (n_fluid, D) UD*
    scale_p: Array  # (n_fluid, 1) eps dt / Cr' of the projection
    cr_p: Array  # (n_fluid,) Cr' = Cr times the implicit drag's damping


def predictor(particles, loc: Local, boundary, params, facts) -> Predicted:
    """§4: UD* = UD^n + (eps dt / Cr) (g + viscous + Smagorinsky), with the drag of
    §1 taken semi-implicitly (``porosity.implicit_drag_update``); the projection sees
    the same implicit drag (``porosity.drag_damping``)."""
    nf, pairs, eps, cr = facts.n_fluid, loc.pairs, loc.medium.eps, loc.medium.cr
    u_f = particles.u[:nf]
    u_all = with_walls(u_f, loc, boundary, facts)
    nu_e = jnp.full((nf,), params.nu, u_f.dtype)
    if facts.turbulence:
        u_int = u_all / loc.eps_all[:, None]
        nu_e = nu_e + eddy_viscosity(u_int[:nf], u_int, loc.vol_all, pairs, params, facts)
    nu_e = nu_e / eps
    nu_j = operators.gather(_concat(nu_e, _boundary_zeros(facts, nu_e), facts), pairs)
    nu_j = jnp.where(loc.is_fluid_nbr, nu_j, nu_e[:, None])
    visc = operators.viscous(u_f, u_all, nu_e[:, None] + nu_j, loc.vol_all, pairs)
    accel = params.gravity + visc
    scale = (eps * params.dt / cr)[:, None]
    if not facts.porous:
        return Predicted(u_all, accel, accel, u_f + scale * accel, scale, cr)
    med = loc.medium
    speed_d = operators.safe_norm(u_f)
    force = accel - (med.a + med.b * speed_d)[:, None] * u_f
    u_star = porosity.implicit_drag_update(u_f, accel, scale[:, 0], med.a, med.b)
    damping = porosity.drag_damping(scale[:, 0], med.a, med.b, speed_d)
    return Predicted(u_all, accel, force, u_star, scale / damping[:, None], cr * damping)


class Surface(NamedTuple):
    surface: Array  # (n_fluid,) bool free-surface rows (Dirichlet)
    geometry: free_surface.SurfaceGeometry | None
    p_surface: Array  # (n_fluid,) their Dirichlet value


def surface_stage(loc: Local, pred: Predicted, boundary, params, facts) -> Surface:
    """§7: the free-surface rows and their Dirichlet value (0, or the hydrostatic
    pressure half a spacing below the surface, ``free_surface.dirichlet_value``)."""
    nf = facts.n_fluid
    zeros = jnp.zeros((nf,), loc.x.dtype)
    if not facts.free_surface:
        return Surface(jnp.zeros((nf,), bool), None, zeros)
    surface, geometry = surface_rows(loc, boundary, params, facts)
    if not facts.surface_offset:
        return Surface(surface, geometry, zeros)
    value = free_surface.dirichlet_value(
        pred.force, geometry.normal, loc.vol_f, params.rho, facts.dim
    )
    return Surface(surface, geometry, jnp.where(surface, value, 0.0))


def surface_rows(loc: Local, boundary, params, facts):
    """§7 in a scene with a free surface: (surface (n_fluid,) bool, the surface geometry),
    both of the volumes with the dry wall particles' zeroed (``boundary.submerged``)."""
    nf = facts.n_fluid
    vol_all = loc.vol_all
    if facts.surface_dry_walls:  # dry wall particles are air (``boundary.submerged``)
        wet = bc.submerged(loc.vol_all, loc.mpairs, boundary, facts.n_wall, params.gravity)
        vol_all = _concat(loc.vol_f, jnp.where(wet, loc.vol_all[nf:], 0.0), facts)
    geometry = free_surface.surface_geometry(vol_all, loc.pairs)
    surface = free_surface.detect(vol_all, loc.pairs, loc.medium.eps, facts, geometry, boundary)
    return surface, geometry


def near_surface_rows(surface, pairs, facts):
    """(R,) bool rows with a free-surface particle in their support."""
    surf_all = _concat(surface, jnp.zeros((facts.n_solid,), bool), facts)
    return jnp.any(pairs.valid & operators.gather(surf_all, pairs), axis=1)


class Relaxation(NamedTuple):
    ksum: Array  # (n_fluid,) sum_j V_j W_ij
    ksum_ref: Array  # (n_fluid,) the kernel sum each row's density term aims at
    moment: Array | None  # (n_fluid,) the lattice moment c (porous scenes)
    relax: Array  # (n_fluid,) bool rows that keep the density-invariance term
    deep: Array  # (n_fluid,) bool rows whose support no surface or mixed lattice cuts
    mixed: Array | None  # (n_fluid,) bool rows whose support mixes lattices


def relaxation(loc: Local, surf: Surface, boundary, facts) -> Relaxation:
    """§5: which rows keep the density-invariance term alpha_r (s0 - sum V W) and the s0
    each aims at (:func:`lattice_references`, :func:`initial_kernel_sum`,
    ``ppe.relaxed_rows``)."""
    nf, pairs = facts.n_fluid, loc.pairs
    ksum_ref, moment = lattice_references(loc.vol_f, facts)
    ksum = operators.kernel_sum(loc.vol_f, loc.vol_all, pairs, facts)
    interior = ~surf.surface
    if facts.free_surface:
        near_surface = near_surface_rows(surf.surface, pairs, facts)
        relax = ppe.relaxed_rows(interior, near_surface, ksum, ksum_ref, facts.surface_relaxation)
        deep = interior & ~near_surface
    else:
        relax = deep = jnp.ones((nf,), bool)
    consistent = facts.ppe_form == "consistent"
    uses_mixed = consistent or facts.pressure_gradient == "interface_shifted"
    mixed = mixed_lattice(loc.vol_f, loc.vol_all, pairs) if facts.porous and uses_mixed else None
    if facts.porous and consistent and facts.mixed_relaxation == "fill":
        # rows that met in the fill aim at the fill's kernel sum, the others at their s0
        filled = mixed & (boundary.relax_target > 0.0)
        ksum_ref = jnp.where(filled, boundary.relax_target, ksum_ref)
    return Relaxation(ksum, ksum_ref, moment, relax, deep, mixed)


class Walls(NamedTuple):
    f_marker: Array  # (n_solid, D) the force f at the boundary markers
    f_marker_all: Array  # (N, D) the same, zeros at the fluid rows


def wall_forces(loc: Local, pred: Predicted, facts) -> Walls | None:
    """§6: the Shepard mean of f at each boundary particle's marker (None without walls)."""
    if not facts.has_walls:
        return None
    f_all = _concat(pred.force, _boundary_zeros(facts, pred.force, pred.force.shape[1:]), facts)
    f_marker = operators.shepard(f_all, loc.vol_all, loc.mpairs)
    return Walls(f_marker, _concat(jnp.zeros_like(pred.force), f_marker, facts))


def ppe_system(particles, loc: Local, pred: Predicted, surf: Surface, rel: Relaxation,
               walls: Walls | None, boundary, params, facts):  # fmt: skip
    """§5: the stabilised PPE's operator and right-hand side, (System, b, p0).

    ``ppe_form = "thesis"``: T2.50 as written (``ppe.source``, ``ppe.neumann_rhs``).
    ``"consistent"`` [beyond the thesis]: div(k grad P) with k = eps / Cr' and the body
    force carried in the pairs (``ppe.consistent_source``, ``ppe.force_term``): exact at
    rest for any particle arrangement and porosity field, so a mound and its basins hold
    hydrostatic pressure where the thesis' form reads the basins' heads low.
    """
    nf, pairs, rho, dt = facts.n_fluid, loc.pairs, params.rho, params.dt
    eps, p_f = loc.medium.eps, particles.p[:nf]
    interior = ~surf.surface
    consistent = facts.ppe_form == "consistent"
    u_div = pred.u_star - pred.scale_p * pred.accel if consistent else pred.u_star

    def divergence_rule(v, vol, mp, b):
        return bc.wall_divergence_velocity(v, pred.u_all, vol, mp, b)

    u_div_all = with_walls(u_div, loc, boundary, facts, divergence_rule)
    div_star = operators.divergence(u_div, u_div_all, loc.vol_all, pairs)
    if consistent:
        kpair = ppe.pair_mobility(eps / pred.cr_p, loc.is_fluid_nbr, pairs)
        src = ppe.consistent_source(
            div_star, rel.ksum, eps, rho, params.alpha_r, dt, rel.ksum_ref, rel.relax
        )
        src = src + ppe.force_term(loc.vol_all, pairs, loc.is_fluid_nbr, kpair, pred.accel, rho)
    else:
        kpair = None
        src = ppe.source(
            div_star, rel.ksum, pred.cr_p, eps, rho, params.alpha_r, dt, rel.ksum_ref, rel.relax
        )
    if walls is not None:
        lagged = ppe.lagged_beta(p_f, loc.vol_all, pairs, loc.is_fluid_nbr, params.beta_n)
        if consistent:  # the wall pairs carry the body force exactly: only beta_N is left
            known = -(eps / pred.cr_p) * lagged
        else:
            neumann = ppe.neumann_rhs(loc.vol_all, pairs, loc.is_fluid_nbr, walls.f_marker_all, rho)
            known = neumann - lagged
    else:
        known = jnp.zeros_like(src)
    singular = not facts.has_walls and not facts.free_surface
    row_scale = loc.vol_f
    system = ppe.build_system(
        row_scale, loc.vol_all, pairs, interior, loc.is_fluid_nbr, params.beta_n, singular, kpair
    )
    if facts.coarse_cell and not singular:  # two-level preconditioner (ppe)
        agg = ppe.aggregates(
            loc.x[:nf], interior, facts.origin, facts.coarse_size, facts.coarse_shape
        )
        system = ppe.with_coarse(system, agg, facts.n_coarse)
    b = -row_scale * (src - known)
    if facts.free_surface and facts.surface_offset:
        b = b + ppe.dirichlet_rhs(
            row_scale, loc.vol_all, pairs, interior, loc.is_fluid_nbr, surf.p_surface, kpair
        )
    b = jnp.where(interior, b, surf.p_surface)
    return system, b, jnp.where(interior, p_f, surf.p_surface)


def solve_pressure(system, b, p0, params, facts):
    """§5: P^{n+1} by preconditioned CG; (P, (iterations, residual)).

    [beyond the thesis] No tension under a free surface: negative pressures are set to
    0 (as MPS and most free-surface ISPH codes do). A thin fast film over a wall, whose
    rows are nearly all Dirichlet, otherwise gets -1e5 Pa and collapses into the wall.
    Without a free surface the pressure level is arbitrary and nothing is clamped."""
    p_new, info = ppe.solve(system, b, p0, params.cg_rtol, facts.cg_maxiter)
    return (jnp.maximum(p_new, 0.0) if facts.free_surface else p_new), info


def wall_pressures(particles, p_new, loc: Local, pred: Predicted, walls: Walls | None,
                   boundary, params, facts):  # fmt: skip
    """§6: (P_all, U_wall, P_pairs): every particle's pressure (the boundary particles'
    from their markers, ``boundary.wall_pressure``), the boundary particles' velocity,
    and the neighbour pressures of the corrector's gradient (the PPE's Neumann values,
    ``boundary.neumann_pair_pressure``; None without walls)."""
    nf = facts.n_fluid
    if walls is None:
        return p_new, particles.u[nf:], None
    p_all0 = _concat(p_new, _boundary_zeros(facts, p_new), facts)
    p_wall = bc.wall_pressure(
        p_all0, loc.x, walls.f_marker, loc.vol_all, loc.mpairs, boundary, params.rho
    )
    p_all = _concat(p_new, p_wall, facts)
    u_wall = with_walls(pred.u_star, loc, boundary, facts)[nf:]
    p_pairs = bc.neumann_pair_pressure(
        p_new, p_all, walls.f_marker_all, loc.pairs, loc.is_fluid_nbr, params.rho
    )
    return p_all, u_wall, p_pairs


def pressure_gradient(p_new, p_all, p_pairs, loc: Local, surf: Surface, rel: Relaxation, facts):
    """(n_fluid, D) grad P of the corrector.

    Without porous media, and with the thesis' ``"plain"`` scheme: the symmetric form
    (T2.43). ``"interface_shifted"`` in porous scenes [beyond the thesis]: the rows in
    open water whose support holds one lattice keep the symmetric form; elsewhere the
    minimum-pressure form (``operators.gradient_shifted``) renormalised by L_i^-1
    (:func:`renormalised_pressure_gradient`). The symmetric form's spurious part
    2 P_i sum_j V_j grad W_ij vanishes on a uniform lattice but not where lattices
    meet, where it grows with the depth P_i; the minimum-pressure form keeps every pair
    repulsive with a spurious part that scales with the pressure change across one
    support instead. Free-surface rows take the mirrored gradient of §7 (with the
    surface offset, of the difference form divided by :func:`surface_moment` in the
    pores). Every row's gradient sees every wall particle, dry or wet; only the
    surface rows' normal is the surface stage's, which counts dry wall particles as
    air (``facts.surface_dry_walls``), and their divisor n.L.n is of the L that their
    difference sum G sees.

    [beyond the thesis] For a linear pressure G = L^T grad P, so (G . n) / (n.L.n) is
    exact wherever grad P lies along n, whatever the support holds: with L and G of the
    same volumes a waterline particle at a wall that rises above the water (the wall
    filling its support on the air side) feels the hydrostatic gradient exactly. With
    the dry wall particles dropped from G and L as well, water that ran along a wall
    while it was dry (the porous column's fall into its material) came to rest pressed
    against it, its head 13 mm low; with them in the normal as well, the waterline
    particle's normal tilted 16 degrees off the wall and the gradient pushed it off.
    """
    pairs, vol_all = loc.pairs, loc.vol_all
    grad_sym = operators.gradient_symmetric(p_new, p_all, vol_all, pairs, p_pairs)
    renormalise = facts.porous and facts.pressure_gradient == "interface_shifted"
    grad_p = grad_sym
    if facts.free_surface and not facts.surface_dry_walls:
        lmat = surf.geometry.lmat  # the free-surface test's L (same volumes and pairs)
    elif renormalise or facts.free_surface:
        lmat = operators.correction_matrix(vol_all, pairs)
    if renormalise:
        plain = (loc.medium.eps >= 1.0) & ~rel.mixed  # open water on one lattice
        shifted = operators.gradient_shifted(p_new, p_all, vol_all, pairs, p_pairs)
        grad_p = renormalised_pressure_gradient(shifted, lmat, rel.moment, ~surf.surface)
        grad_p = jnp.where(plain[:, None], grad_sym, grad_p)
    if not facts.free_surface:
        return grad_p
    grad_s = grad_p
    if facts.surface_offset:
        grad_s = operators.gradient_difference(p_new, p_all, vol_all, pairs, p_pairs)
        if renormalise:  # open water: unscaled, as without porous media
            scale = jnp.where(plain, 1.0, surface_moment(lmat, rel.moment))
            grad_s = grad_s / scale[:, None]
    geometry = dataclasses.replace(surf.geometry, lmat=lmat)
    return jnp.where(
        surf.surface[:, None], free_surface.mirrored_gradient(grad_s, geometry), grad_p
    )


class Corrected(NamedTuple):
    x: Array  # (n_fluid, D) x^{n+1}
    u: Array  # (n_fluid, D) UD^{n+1}
    wall_held: Array  # (n_fluid,) bool put back on a wall's surface
    thin_held: Array  # (n_fluid,) bool held on its side of a thin wall


def corrector(particles, pred: Predicted, grad_p, loc: Local, boundary, params, facts):
    """§4: UD^{n+1} = UD* - (eps dt / Cr') grad P / rho_w, x^{n+1} = x^n + dt UD / eps;
    a particle stays out of the walls (``boundary.hold_at_walls``, §6) and on its side
    of the thin walls (``boundary.hold_at_thin_walls``, §8)."""
    nf = facts.n_fluid
    x_f = loc.x[:nf]
    u_new = pred.u_star - pred.scale_p * grad_p / params.rho
    x_new = neighbors.wrap(x_f + params.dt * u_new / loc.medium.eps[:, None], facts)
    none = jnp.zeros((nf,), bool)
    wall_held = thin_held = none
    if facts.n_wall > 0:
        x_new, u_new, wall_held = bc.hold_at_walls(x_new, u_new, loc.pairs, loc.x, boundary, facts)
    if facts.thin:
        x_new, u_new, thin_held = bc.hold_at_thin_walls(x_f, x_new, u_new, boundary.thin)
    return Corrected(x_new, u_new, wall_held, thin_held)


def statistics(particles, new: Corrected, p_new, cg_info, loc: Local, surf: Surface,
               rel: Relaxation, boundary, params, facts, rebuilt, nbrs_new):  # fmt: skip
    """What the step did: the ``state.StepStats`` of this step."""
    nf = facts.n_fluid
    iters, residual = cg_info
    interior = ~surf.surface
    density = rel.ksum / rel.ksum_ref  # rho_hat / rho_w of each row (§3)
    u_new_all = with_walls(new.u, loc, boundary, facts)
    div_new = operators.divergence(new.u, u_new_all, loc.vol_all, loc.pairs)
    speed = operators.safe_norm(new.u) / loc.medium.eps
    finite = (
        jnp.all(jnp.isfinite(new.x), axis=-1)
        & jnp.all(jnp.isfinite(new.u), axis=-1)
        & jnp.isfinite(p_new)
    )
    deep = rel.deep
    zero = jnp.zeros((), jnp.int32)
    return StepStats(
        cg_iters=iters,
        cg_residual=residual,
        max_div=jnp.max(jnp.where(interior, jnp.abs(div_new), 0.0)),
        volume=water_volume(particles.mass[:nf] / params.rho, density, deep, loc.x[:nf], facts),
        density_error=jnp.sum(jnp.where(deep, jnp.abs(density - 1.0), 0.0))
        / jnp.maximum(jnp.sum(deep), 1),
        density_error_max=jnp.max(jnp.where(deep, jnp.abs(density - 1.0), 0.0)),
        max_speed=jnp.max(speed),
        cfl=jnp.max(speed) * params.dt / facts.h,
        n_surface=jnp.sum(surf.surface),
        rebuilt=rebuilt,
        overflow=neighbors.overflowed(nbrs_new),
        nonfinite=jnp.sum(~finite),
        thin_crossings=jnp.sum(neighbors.crossed(loc.x[:nf], new.x, boundary.thin))
        if facts.thin
        else zero,
        thin_held=jnp.sum(new.thin_held) if facts.thin else zero,
        wall_held=jnp.sum(new.wall_held) if facts.n_wall > 0 else zero,
    )


def make_step(facts: SceneFacts, medium_fn=None, update_neighbors: bool = True):
    """Build the step function for a scene: the stages above, composed.

    ``medium_fn(x, pairs, facts) -> Medium`` replaces the scene's medium (open water, or
    the porous medium of its markers) by a custom model; None uses the scene's.
    ``update_neighbors`` False: the step uses ``nbrs`` as given (the caller updates it,
    as the batched rollout of ``differentiable`` does for a whole batch at once).
    """
    nf = facts.n_fluid

    def step(particles: Particles, nbrs, boundary: Boundary, params: Params):
        if update_neighbors:
            nbrs_new = neighbors.update(nbrs, particles.x, boundary, facts)
        else:
            nbrs_new = nbrs
        rebuilt = jnp.any(nbrs_new.reference_position != nbrs.reference_position)
        loc = local(particles, nbrs_new, boundary, params, facts, medium_fn)
        pred = predictor(particles, loc, boundary, params, facts)
        surf = surface_stage(loc, pred, boundary, params, facts)
        rel = relaxation(loc, surf, boundary, facts)
        walls = wall_forces(loc, pred, facts)
        system, b, p0 = ppe_system(particles, loc, pred, surf, rel, walls, boundary, params, facts)
        p_new, cg_info = solve_pressure(system, b, p0, params, facts)
        p_all, u_wall, p_pairs = wall_pressures(
            particles, p_new, loc, pred, walls, boundary, params, facts
        )
        grad_p = pressure_gradient(p_new, p_all, p_pairs, loc, surf, rel, facts)
        new = corrector(particles, pred, grad_p, loc, boundary, params, facts)
        stats = statistics(
            particles, new, p_new, cg_info, loc, surf, rel, boundary, params, facts, rebuilt,
            nbrs_new,
        )  # fmt: skip
        particles = particles.set(
            x=jnp.concatenate([new.x, loc.x[nf:]]),
            u=_concat(new.u, u_wall, facts),
            p=p_all,
            t=particles.t + params.dt,
            step=particles.step + 1,
        )
        return particles, nbrs_new, stats

    return step
