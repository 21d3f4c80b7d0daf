"""One projection step of the stabilised ISPH (METHOD.md §4-7), composed from the modules.

``make_step(facts)`` returns ``step(particles, nbrs, boundary, params) ->
(particles, nbrs, StepStats)``. Which terms are traced is decided by the static
``SceneFacts``: no free-surface code without a free surface, no turbulence code without
turbulence, no wall code without walls, no porous code without porous media, no
thin-wall visibility (METHOD.md §8) without thin walls.
"""

from __future__ import annotations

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

    [beyond the thesis] With hk = 1.2 d fixed, fluid inside a material lies at the
    spacing d / eps0^(1/D), where the kernel sum differs from that of spacing d and the
    SPH gradient and the matrix L of §7 are short by the factor c (0.93 at eps0 = 0.5,
    0.77 at 0.4, 0.08 at 0.2 in 2D). Uncorrected, the porous column comes to rest with
    the piezometric head 0.05 m too high at the floor (the pressure gradient must be 1/c
    times rho g to hold the water). The pressure gradient of every row is divided by c
    (the divergence and the Laplacian carry the same factor, so the projection stays
    consistent). Two variants made the porous column blow up when its wetting front
    reached the floor: leaving the free-surface rows (whose mirrored gradient is capped
    at n.L.n = 1/2) uncorrected, and dividing L of the free-surface test by c as well;
    so the free-surface test keeps the thesis' L.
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
    """``numerics.pressure_gradient = "renormalised"`` (porous scenes): the interior rows'
    pressure gradient L_i^-1 grad, L_i = sum_j V_j (x_j - x_i) (x) grad W_ij over all the
    row's neighbours (fluid, wall, thin wall; ``operators.correction_matrix``); rows at a
    free surface or with det L_i <= DET_MIN keep grad / c (c: the lattice moment of
    :func:`lattice_references`). Shape (R, D), or (R, D, m) for m gradients at once.
    See :func:`surface_moment` for the free-surface rows.

    [beyond the thesis] The lattice moment c is exact only inside a uniform lattice.
    Where the porous lattice (spacing d / eps0^(1/D)) meets open water or the wall
    lattice (spacing d), L_i differs from c I by up to tens of per cent (in the
    caisson's mound at d = 20 mm L_zz / c spans 0.2-1.2 in the transition layer). A
    mound at rest then holds its water with a biased pressure gradient: the caisson's
    gauge heads came out 17 mm (RMS) above the steady seepage solver's, 3.5 mm with
    L_i^-1 and :func:`surface_moment` (d = 20 mm, 0.6 s). Not the default: in the
    porous column (water falling into a dry layer) it makes the arrival of the wetting
    front at the floor blow up (det threshold 0.05), or worsens the head (mean 12.3
    against 9.4 mm, threshold 0.25); the slow seepage of the caisson configs uses it.
    With ``pressure_gradient = "shifted"`` ``grad`` is the minimum-pressure form
    (``operators.gradient_shifted``) instead of the symmetric one: the porous column's
    head comes out right to 1.3 mm on average (d = 10 mm), but the caisson's gauges at
    d = 10 mm read 7.0 mm RMS from the steady solver's (6.1 mm with the symmetric form),
    and water landing on fine sand (D50 = 0.1 mm, robustness case) blows up with it
    (CFL 3.1 at step 338) where the symmetric form stays stable.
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
    zero even with every particle on its initial lattice (``interface_pressure_gradient``,
    ``ppe.consistent_source``)."""
    v_j = operators.gather(vol_all, pairs)
    off = jnp.abs(v_j / vol_rows[:, None] - 1.0) > MIXED_VOLUME
    return jnp.any(pairs.valid & off, axis=1)


def initial_kernel_sum(particles: Particles, boundary: Boundary, params: Params, facts):
    """(n_fluid,) sum_j V_j W_ij of every fluid row in the initial fill (§3, §5):
    ``Boundary.relax_target`` with ``numerics.mixed_relaxation = "initial"``; with
    "fill", 0 in the rows whose support does not mix lattices in the fill (they drop the
    term if they come to mix, as with "off").

    [beyond the thesis] The consistent PPE (``ppe.consistent_source``) leaves the
    density-invariance term out of the rows whose support mixes lattices
    (:func:`mixed_lattice`), where the lattice's s0 is not the kernel sum even with every
    particle in place. Only the minimum-pressure form's weak repulsion then holds their
    particles apart: at the caisson's toes, where the 34-degree slope meets the floor,
    the open water beside the mound's pore lattice sinks to within 2 mm of the floor in
    0.1 s (the fill leaves a void in the toe's tip, thinner than one pore spacing), and
    from there a jet grows along the floor (1.5-2 m/s; ``docs/porous_interfaces.md``).
    With this target the mixed rows keep the term, aimed at the kernel sum their
    particle had in the fill, so the fill at rest gives the same pressure as without it.
    A particle keeps its target as it moves (the mound's seepage moves its particles by
    centimetres over a run; a particle the basins move to the sea's surface keeps its
    own too). With "initial" a row that comes to mix later (a pore particle sliding
    along a sheet pile, open water reaching the mound) is aimed at a kernel sum of
    another arrangement, and Case 2's cell between the piles takes pressure jumps of
    110-190 mm of head; with "fill" such rows drop the term, and both caisson cases run
    to 3 s without the jet or the jumps (the configs' setting).
    """
    nbrs = neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(particles.x, boundary, facts)
    )
    pairs = neighbors.fluid_pairs(particles.x, nbrs, facts, boundary)
    eps = scene_medium(particles.x, boundary, params, facts).eps
    vol_f, vol_all = volumes(particles.mass, eps, params.rho, facts)
    ksum = operators.kernel_sum(vol_f, vol_all, pairs, facts)
    if facts.mixed_relaxation == "fill":
        return jnp.where(mixed_lattice(vol_f, vol_all, pairs), ksum, 0.0)
    return ksum


def interface_pressure_gradient(grad_sym, grad_min, lmat, moment, interior, mixed):
    """``numerics.pressure_gradient = "interface"`` (porous scenes), shape (R, D):

    * rows whose support mixes lattices (``mixed``): L_i^-1 times the minimum-pressure
      form ``grad_min`` (``operators.gradient_shifted``);
    * rows inside one porous lattice: L_i^-1 times the symmetric form
      (:func:`renormalised_pressure_gradient`, as ``"renormalised"``);
    * rows in open water whose support holds one lattice get the symmetric form
      ``grad_sym`` as such, the gradient of a scene without porous media (applied in
      ``make_step``, as for ``"interface_shifted"``).

    [beyond the thesis] On its initial lattice a porous block in still water then holds
    hydrostatic pressure without moving: the symmetric form's spurious part
    2 P_i sum_j V_j grad W_ij vanishes on a uniform lattice but not where lattices
    meet, and there it grows with the depth P_i (with ``"renormalised"`` the block's
    head settles 7 mm high at d = 20 mm, 25 mm at d = 10 mm, and L_i^-1 amplifies the
    same part below the free surface of open water: 13 mm low). The minimum-pressure
    form keeps every pair repulsive (the pure difference form let the caisson's mound
    blow up) with a spurious part that scales with the pressure change across one
    support instead. Measured in ``docs/porous_interfaces.md``.
    """
    # one solve with both right-hand sides: two concurrent LAPACK calls from XLA's
    # threads hung a d = 5 mm caisson run (46,841 particles) in a futex wait
    both = renormalised_pressure_gradient(
        jnp.stack([grad_sym, grad_min], axis=-1), lmat, moment, interior
    )
    return jnp.where(mixed[:, None], both[..., 1], both[..., 0])


def surface_moment(lmat, moment):
    """(R,) tr L_i / D: with ``pressure_gradient = "renormalised"`` the divisor of the
    free-surface rows' difference gradient (instead of c; c where tr L_i / D <=
    TRACE_MIN, a particle nearly alone). A surface row's support is cut, so tr L / D is
    about 0.75 where the lattice gives c = 1; without this the caisson's gauges read
    12 mm (RMS) high with the interior rows renormalised."""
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


def make_step(facts: SceneFacts, medium_fn=None, update_neighbors: bool = True):
    """Build the step function for a scene.

    ``medium_fn(x, pairs, facts) -> Medium`` replaces the scene's medium (open water, or
    the porous medium of its markers) by a custom model; None uses the scene's.
    ``update_neighbors`` False: the step uses ``nbrs`` as given (the caller updates it,
    as the batched rollout of ``differentiable`` does for a whole batch at once).
    """
    nf = facts.n_fluid

    def step(particles: Particles, nbrs, boundary: Boundary, params: Params):
        rho, dt = params.rho, params.dt
        if update_neighbors:
            nbrs_new = neighbors.update(nbrs, particles.x, boundary, facts)
        else:
            nbrs_new = nbrs
        rebuilt = jnp.any(nbrs_new.reference_position != nbrs.reference_position)
        x = particles.x
        pairs = neighbors.fluid_pairs(x, nbrs_new, facts, boundary)
        x_f, u_f, p_f = x[:nf], particles.u[:nf], particles.p[:nf]
        if medium_fn is None:
            medium = scene_medium(x, boundary, params, facts)
        else:
            medium = medium_fn(x, pairs, facts)
        eps, cr = medium.eps, medium.cr
        vol_f, vol_all = volumes(particles.mass, eps, rho, facts)
        is_fluid_nbr = pairs.j < nf
        eps_all = _concat(eps, jnp.ones((facts.n_solid,), x.dtype), facts)
        # §3: ``dpairs`` carry the weights of the density-dependent sums, ``row_scale``
        # the PPE row scale that keeps M symmetric (V_i, or m_i / rho_w uncorrected).
        uncorrected = facts.porous and not facts.density_correction
        if uncorrected:
            ratio = operators.density_ratio(eps, eps_all, pairs)
            dpairs, row_scale = operators.uncorrected_pairs(pairs, ratio), vol_f * eps
        else:
            dpairs, row_scale = pairs, vol_f
        mpairs = neighbors.marker_pairs(x, boundary, nbrs_new, facts) if facts.has_walls else None

        def with_walls(v_f, rule=bc.wall_velocity):
            """Fluid values plus boundary-particle values from the markers (§6)."""
            if not facts.has_walls:
                return v_f
            v_all = _concat(v_f, _boundary_zeros(facts, v_f, v_f.shape[1:]), facts)
            return _concat(v_f, rule(v_all, vol_all, mpairs, boundary), facts)

        # Predictor (§4) with viscosity, Smagorinsky and (semi-implicit) drag.
        u_all = with_walls(u_f)
        nu_e = jnp.full((nf,), params.nu, x.dtype)
        if facts.turbulence:
            u_int = u_all / eps_all[:, None]
            nu_e = nu_e + eddy_viscosity(u_int[:nf], u_int, vol_all, dpairs, params, facts)
        nu_e = nu_e / eps
        nu_j = operators.gather(_concat(nu_e, _boundary_zeros(facts, nu_e), facts), pairs)
        nu_j = jnp.where(is_fluid_nbr, nu_j, nu_e[:, None])
        nu_pair = nu_e[:, None] + (ratio * nu_j if uncorrected else nu_j)
        visc = operators.viscous(u_f, u_all, nu_pair, vol_all, pairs)
        accel = params.gravity + visc
        scale = (eps * dt / cr)[:, None]
        if facts.porous:
            speed_d = operators.safe_norm(u_f)
            force = accel - (medium.a + medium.b * speed_d)[:, None] * u_f
            u_star = porosity.implicit_drag_update(u_f, accel, scale[:, 0], medium.a, medium.b)
            # the pressure step sees the same implicit drag (porosity.drag_damping)
            damping = porosity.drag_damping(scale[:, 0], medium.a, medium.b, speed_d)
            scale_p, cr_p = scale / damping[:, None], cr * damping
        else:
            force = accel
            u_star = u_f + scale * accel
            scale_p, cr_p = scale, cr

        # Free surface (§7): Dirichlet rows.
        ksum_ref, moment = lattice_references(vol_f, facts)
        if facts.free_surface:
            geometry = free_surface.surface_geometry(vol_all, pairs)
            surface = free_surface.detect(vol_all, pairs, eps, facts, geometry, boundary)
        else:
            surface = jnp.zeros((nf,), bool)
        interior = ~surface
        if facts.free_surface and facts.surface_offset:
            p_surface = jnp.where(
                surface,
                free_surface.dirichlet_value(force, geometry.normal, vol_f, rho, facts.dim),
                0.0,
            )
        else:
            p_surface = jnp.zeros((nf,), x.dtype)

        # Stabilised PPE (§5) with the Neumann wall condition. The consistent form
        # (ppe.consistent_source) sees UD* without its body force, carried in the pairs.
        consistent = facts.ppe_form == "consistent" and not uncorrected
        u_div = u_star - scale_p * accel if consistent else u_star
        u_div_all = with_walls(
            u_div, lambda v, vol, mp, b: bc.wall_divergence_velocity(v, u_all, vol, mp, b)
        )
        div_star = operators.divergence(u_div, u_div_all, vol_all, dpairs)
        ksum = operators.kernel_sum(vol_f, vol_all, dpairs, facts)
        if facts.free_surface:
            surf_all = _concat(surface, jnp.zeros((facts.n_solid,), bool), facts)
            near_surface = jnp.any(pairs.valid & operators.gather(surf_all, pairs), axis=1)
            relax = ppe.relaxed_rows(
                interior, near_surface, ksum, ksum_ref, facts.surface_relaxation
            )
            deep = interior & ~near_surface
        else:
            relax = jnp.ones((nf,), bool)
            deep = relax
        interface = facts.porous and facts.pressure_gradient == "interface"
        open_plain = facts.porous and facts.pressure_gradient in ("interface", "interface_shifted")
        if facts.porous and (consistent or open_plain):
            mixed = mixed_lattice(vol_f, vol_all, pairs)
        if consistent and facts.porous:
            dropped = mixed  # s0 is not the kernel sum where lattices meet
            if facts.mixed_relaxation != "off":  # the fill's own kernel sum, where kept
                keep = mixed & (boundary.relax_target > 0.0)
                ksum_ref = jnp.where(keep, boundary.relax_target, ksum_ref)
                dropped = mixed & ~keep
            relax = relax & ~dropped
            deep = deep & ~dropped
        if consistent:  # [beyond the thesis] div (k grad P) with the body-force carry
            kpair = ppe.pair_mobility(eps / cr_p, is_fluid_nbr, pairs)
            src = ppe.consistent_source(
                div_star, ksum, eps, rho, params.alpha_r, dt, ksum_ref, relax
            )
            src = src + ppe.force_term(vol_all, pairs, is_fluid_nbr, kpair, accel, rho)
        else:
            kpair = None
            src = ppe.source(div_star, ksum, cr_p, eps, rho, params.alpha_r, dt, ksum_ref, relax)
        if facts.has_walls:
            f_all = _concat(force, _boundary_zeros(facts, force, force.shape[1:]), facts)
            f_marker = operators.shepard(f_all, vol_all, mpairs)
            f_marker_all = _concat(jnp.zeros_like(u_f), f_marker, facts)
            lagged = ppe.lagged_beta(p_f, vol_all, dpairs, is_fluid_nbr, params.beta_n)
            if consistent:  # the wall pairs carry the body force exactly: only beta_N is left
                known = -(eps / cr_p) * lagged
            else:
                known = ppe.neumann_rhs(vol_all, dpairs, is_fluid_nbr, f_marker_all, rho) - lagged
        else:
            known = jnp.zeros_like(src)
        singular = not facts.has_walls and not facts.free_surface
        system = ppe.build_system(
            row_scale, vol_all, dpairs, interior, is_fluid_nbr, params.beta_n, singular, kpair
        )
        if facts.coarse_cell and not singular:  # two-level preconditioner (ppe)
            agg = ppe.aggregates(x_f, interior, facts.origin, facts.coarse_size, facts.coarse_shape)
            system = ppe.with_coarse(system, agg, facts.n_coarse)
        b = -row_scale * (src - known)
        if facts.free_surface and facts.surface_offset:
            b = b + ppe.dirichlet_rhs(
                row_scale, vol_all, dpairs, interior, is_fluid_nbr, p_surface, kpair
            )
        b = jnp.where(interior, b, p_surface)
        p_new, (iters, residual) = ppe.solve(
            system, b, jnp.where(interior, p_f, p_surface), params.cg_rtol, facts.cg_maxiter
        )
        # [beyond the thesis] no tension under a free surface: negative pressures are set
        # to 0 (as MPS and most free-surface ISPH codes do). A thin fast film over a wall
        # (the dam-break surge tip), whose rows are nearly all Dirichlet, otherwise gets
        # -1e5 Pa and its particles collapse into the wall. (Without a free surface the
        # pressure level is arbitrary and nothing is clamped.)
        if facts.free_surface:
            p_new = jnp.maximum(p_new, 0.0)
        if facts.has_walls:
            p_all0 = _concat(p_new, _boundary_zeros(facts, p_new), facts)
            p_wall = bc.wall_pressure(p_all0, x, f_marker, vol_all, mpairs, boundary, rho)
            p_all = _concat(p_new, p_wall, facts)
            u_wall = with_walls(u_star)[nf:]
            # the boundary pressures of the gradient are the PPE's Neumann values
            p_pairs = bc.neumann_pair_pressure(p_new, p_all, f_marker_all, pairs, is_fluid_nbr, rho)
        else:
            p_all = p_new
            u_wall = particles.u[nf:]
            p_pairs = None

        # Corrector and position update (§4).
        renormalise = facts.porous and facts.pressure_gradient != "lattice"
        if uncorrected:
            grad_p = operators.gradient_uncorrected(p_new, p_all, vol_all, pairs, ratio, p_pairs)
        elif renormalise and facts.pressure_gradient in ("shifted", "interface_shifted"):
            grad_p = operators.gradient_shifted(p_new, p_all, vol_all, pairs, p_pairs)
        else:
            grad_p = operators.gradient_symmetric(p_new, p_all, vol_all, pairs, p_pairs)
        if open_plain:  # the rows in open water on one lattice keep the plain symmetric form
            plain = (eps >= 1.0) & ~mixed
            grad_sym = (
                grad_p
                if interface
                else operators.gradient_symmetric(p_new, p_all, vol_all, pairs, p_pairs)
            )
        if renormalise:
            # the free-surface test's L (same volumes and pairs), else computed here
            lmat = (
                geometry.lmat if facts.free_surface else operators.correction_matrix(vol_all, pairs)
            )
            if interface:
                grad_p = interface_pressure_gradient(
                    grad_p, operators.gradient_shifted(p_new, p_all, vol_all, pairs, p_pairs),
                    lmat, moment, interior, mixed,
                )  # fmt: skip
            else:
                grad_p = renormalised_pressure_gradient(grad_p, lmat, moment, interior)
            if open_plain:
                grad_p = jnp.where(plain[:, None], grad_sym, grad_p)
        elif facts.porous:
            grad_p = grad_p / moment[:, None]
        if facts.free_surface:
            grad_s = grad_p
            if facts.surface_offset:
                grad_s = operators.gradient_difference(p_new, p_all, vol_all, pairs, p_pairs)
                if facts.porous:
                    scale = surface_moment(lmat, moment) if renormalise else moment
                    if open_plain:  # open water: unscaled, as without porous media
                        scale = jnp.where(plain, 1.0, scale)
                    grad_s = grad_s / scale[:, None]
            grad_p = jnp.where(
                surface[:, None], free_surface.mirrored_gradient(grad_s, geometry), grad_p
            )
        u_new = u_star - scale_p * grad_p / rho
        x_new = neighbors.wrap(x_f + dt * u_new / eps[:, None], facts)
        if facts.n_wall > 0:
            x_new, u_new, wall_held = bc.hold_at_walls(x_new, u_new, pairs, x, boundary, facts)
        if facts.thin:  # no fluid particle crosses a thin wall (§8)
            x_new, u_new, held = bc.hold_at_thin_walls(x_f, x_new, u_new, boundary.thin)

        density = ksum / ksum_ref  # rho_hat / rho_w of each row (§3)
        u_new_all = with_walls(u_new)
        div_new = operators.divergence(u_new, u_new_all, vol_all, dpairs)
        speed = operators.safe_norm(u_new) / eps
        finite = (
            jnp.all(jnp.isfinite(x_new), axis=-1)
            & jnp.all(jnp.isfinite(u_new), axis=-1)
            & jnp.isfinite(p_new)
        )
        stats = StepStats(
            cg_iters=iters,
            cg_residual=residual,
            max_div=jnp.max(jnp.where(interior, jnp.abs(div_new), 0.0)),
            volume=water_volume(particles.mass[:nf] / rho, density, deep, x_f, facts),
            density_error=jnp.sum(jnp.where(deep, jnp.abs(density - 1.0), 0.0))
            / jnp.maximum(jnp.sum(deep), 1),
            density_error_max=jnp.max(jnp.where(deep, jnp.abs(density - 1.0), 0.0)),
            max_speed=jnp.max(speed),
            cfl=jnp.max(speed) * dt / facts.h,
            n_surface=jnp.sum(surface),
            rebuilt=rebuilt,
            overflow=neighbors.overflowed(nbrs_new),
            nonfinite=jnp.sum(~finite),
            thin_crossings=jnp.sum(neighbors.crossed(x_f, x_new, boundary.thin))
            if facts.thin
            else jnp.zeros((), jnp.int32),
            thin_held=jnp.sum(held) if facts.thin else jnp.zeros((), jnp.int32),
            wall_held=jnp.sum(wall_held) if facts.n_wall > 0 else jnp.zeros((), jnp.int32),
        )
        new = particles.set(
            x=jnp.concatenate([x_new, x[nf:]]),
            u=_concat(u_new, u_wall, facts),
            p=p_all,
            t=particles.t + dt,
            step=particles.step + 1,
        )
        return new, nbrs_new, stats

    return step
