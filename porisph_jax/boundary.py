"""Wall boundary conditions through virtual markers (METHOD.md §5-6, T3.1-T3.11).

Each boundary particle j has a marker X_J = x_j + d_j n_j on the solid surface; marker
values are Shepard interpolations over fluid neighbours (``operators.shepard`` over the
marker pairs of ``neighbors.marker_pairs``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from porisph_jax import kernels, neighbors, operators


def wet_kernel_sum(markers, x_solid, vol_solid, dim: int, h: float, ksum_ref: float):
    """Kernel sum a marker would see with fluid all around it (numpy, at set-up).

    s0 minus the boundary particles' share: s0 - sum_k V_k W(X_J - x_k), where the
    boundary particles fill the solid side of every support (three layers). Markers,
    (Nb, D); returns (Nb,). (Markers next to thin walls: ``scene.thin_wet_sums``.)
    """
    from scipy.spatial import cKDTree

    markers = np.asarray(markers, float)
    x_solid = np.asarray(x_solid, float)
    vol_solid = np.asarray(vol_solid, float)
    tree = cKDTree(x_solid)
    out = np.full(len(markers), ksum_ref)
    for i, nbrs in enumerate(tree.query_ball_point(markers, kernels.SUPPORT * h)):
        if nbrs:
            r = np.linalg.norm(x_solid[nbrs] - markers[i], axis=1)
            out[i] -= float(np.sum(vol_solid[nbrs] * kernels.w(r, h, dim)))
    return np.maximum(out, 0.0)


def _tangential(v, normal):
    return v - jnp.sum(v * normal, axis=-1, keepdims=True) * normal


def wall_velocity(u_all, vol_all, mpairs, boundary):
    """Boundary-particle velocity from its marker (§6): (Nb, D).

    slip: u_j = <u>_J - (<u>_J . n) n;  no-slip: u_j = -(<u>_J - (<u>_J . n) n).
    """
    tangential = _tangential(operators.shepard(u_all, vol_all, mpairs), boundary.normal)
    sign = 2.0 * boundary.slip - 1.0
    return sign[:, None] * tangential


def wall_divergence_velocity(u_star_all, u_old_all, vol_all, mpairs, boundary):
    """Boundary-particle velocity in the PPE divergence <div UD*> (Nb, D):

        v_j = <UD*>_J - (<UD^n>_J . n_j) n_j

    [beyond the thesis] With the Neumann condition of §5 (dP/dn = rho_w f . n) the
    pressure already removes the part dt f . n of the normal velocity that the
    predictor adds; what is left for the divergence to see is the normal velocity the
    fluid had at step n. Giving the boundary particles the slip/no-slip velocity of §6
    (zero normal velocity) counts the predictor's part twice: at rest a source
    rho_w g / d sits in the first fluid layer (with the normal-only wall carry the
    hydrostatic case at d = 10 mm then ended with a 1.7 % pressure error and particles
    at 6 % of sqrt(g H)). Here, at rest,
    v_j . n = UD* . n (no source), and impinging fluid has its normal velocity of step n
    cancelled. The slip/no-slip velocities of ``wall_velocity`` serve the viscous term.
    """
    star = operators.shepard(u_star_all, vol_all, mpairs)
    old = operators.shepard(u_old_all, vol_all, mpairs)
    return star - jnp.sum(old * boundary.normal, axis=-1, keepdims=True) * boundary.normal


def wall_pressure(p_all, x_all, force_marker, vol_all, mpairs, boundary, rho):
    """Boundary-particle pressure after the solve (§6, with the carry of §5):

        P_j = sum_i V_i W_Ji (P_i + rho f_J . (x_j - x_i)) / max(sum_i V_i W_Ji, wet_sum_J)

    The plain-Shepard form of the thesis, ``<P>_J - d_j rho <f>_J . n_j``, is this with
    every fluid pressure taken at its own height: biased low by rho |g| times the mean
    height of the fluid neighbours above the marker (~ d). [beyond the thesis] Each
    fluid pressure is first carried to x_j with the gradient rho f (Adami et al. 2012),
    exact for a fluid at rest. The mean is normalised by max(sum_i V_i W_Ji, wet_sum_J):
    a submerged marker gets its Shepard value, one that sees less fluid than it would
    submerged (above or at the free surface, where the rest of its support is air at
    P = 0) counts the air as P = 0. Without that, wall particles above the water carry
    the pressure of the fluid below them and push the fluid at the wall-surface corner.
    """
    x_wall = x_all[-boundary.dist.shape[0] :]
    xi = operators.gather(x_all, mpairs)
    carry = jnp.sum(force_marker[:, None, :] * (x_wall[:, None, :] - xi), axis=-1)
    carried = operators.gather(p_all, mpairs) + rho * carry
    weight = operators.gather(vol_all, mpairs) * mpairs.w
    total = jnp.maximum(jnp.sum(weight, axis=1), boundary.wet_sum)
    has = total > 0.0
    return jnp.where(has, jnp.sum(weight * carried, axis=1) / jnp.where(has, total, 1.0), 0.0)


SUBMERGED_FRACTION = 0.3  # of the submerged sum: the least a marker in the water sees


def submerged(vol_all, mpairs, boundary, n_wall: int, gravity):
    """(n_solid,) bool: the boundary particles whose marker lies in the water: its fluid
    kernel sum sum_i V_i W_Ji at least SUBMERGED_FRACTION of what it sees submerged
    (``Boundary.wet_sum``), or the fluid it sees lying above it (against ``gravity``:
    a floor under a thin film stays wet); thin-wall particles always count (both their
    faces are wetted where either is). Beside still water a marker half a spacing below
    the surface sees 0.78 of its submerged sum (0.46 in the corner of a 3-D tank), one
    half a spacing above it 0.22, the next 0.004 (d = 10 mm in 2-D, 20 mm in 3-D).

    [beyond the thesis] A wall rising above the water fills the support of the particles
    at the waterline on the air side too: their outward normal tilts away from the wall
    (16 degrees at d = 10 mm) and the surface gradient, taken along it, pushes them off
    the wall at 0.2 g. The wall particles stand for the mirror image of the water; where
    their marker is dry there is no water to mirror, and the free-surface rows take
    them as air (``step.surface_stage``).
    """
    weight = operators.gather(vol_all, mpairs) * mpairs.w
    fluid_sum = jnp.sum(weight, axis=1)
    down = gravity / jnp.maximum(jnp.linalg.norm(gravity), 1e-30)
    above = jnp.sum(weight * jnp.sum(-mpairs.rij * down, axis=-1), axis=1) < 0.0
    wet = (fluid_sum >= SUBMERGED_FRACTION * boundary.wet_sum) | above
    thin = jnp.arange(fluid_sum.shape[0]) >= n_wall
    return wet | thin


def neumann_pair_pressure(p_rows, p_all, force_marker_all, pairs, is_fluid_nbr, rho):
    """Neighbour pressures of the fluid rows in the corrector's pressure gradient, (R, K).

    Fluid neighbours keep their pressure; a boundary neighbour j of row i takes the
    Neumann value the PPE gave it in row i (§5, ``ppe.neumann_rhs``):
    P_j = P_i + rho f_J . (x_j - x_i), f_J the force at j's marker.

    [beyond the thesis] The thesis (and :func:`wall_pressure`) give the wall particle one
    Shepard pressure from its marker. That value is not the one the PPE solved with, and
    the two part where the marker sees little fluid: a wetting front arriving at the
    floor of a porous column (the wall pressure ~1 kPa under fluid at ~11 kPa, the
    marker's sum normalised by its submerged sum). The arrival's pressure impulse then
    pulls the front into the wall instead of stopping it, the next step needs a larger
    impulse, and within ~30 steps one particle moves at 465 m/s (porous column, t =
    0.98 s). With the PPE's own wall values, the corrector applies the pressure the
    solve was made for. At rest (full support, fluid at rest) the two are the same
    (both carry P with the gradient rho f); :func:`wall_pressure` stays the boundary
    particles' output value.
    """
    carry = jnp.sum(operators.gather(force_marker_all, pairs) * pairs.rij, axis=-1)
    wall = p_rows[:, None] - rho * carry
    return jnp.where(is_fluid_nbr, operators.gather(p_all, pairs), wall)


def hold_at_thin_walls(x_old, x_new, u_new, walls):
    """Keep every fluid particle on its side of the thin walls (METHOD.md §8):
    (x, u, held), (n, D), (n, D), (n,) bool.

    [beyond the thesis] A move x_old -> x_new that crosses thin wall w (the segment
    test of ``neighbors.crossings``, so passing beyond a free end is no crossing) is
    cut back along w's normal to the particle's old distance from the wall,
    ``x = x_new + ((x_old - x_new) . n) n``, and the normal part of its velocity is
    removed, ``u = u - (u . n) n`` (tangential motion kept). The thin wall's
    particles repel the fluid through the pressure as any wall does, but a
    free-surface particle (P = 0, the front of a surge) feels no wall pressure: in
    front of an ordinary wall it sinks into the wall's layers, in front of a thin wall
    it would come out on the other side, where the wall then pushes it away. Walls are
    applied in order (a static loop over the W walls); ``held`` marks the particles
    that were held this step.

    A move that ends on the wall's plane is held too, and a held particle is kept at
    least ``HOLD_ULPS`` units in the last place of its coordinates off the plane: a
    particle on the plane is on neither side, so its next move would pass to either
    side without crossing. Where the old distance is larger (always, in float64 at
    any practical size) the cut is the one above; in float32 a particle held within
    a few ulps of the plane (3e-8 m at x = 0.35 m) crossed the partition that way
    (``thin_wall_partition``: 5 side changes in 5 s, none counted).
    """
    with jax.named_scope(neighbors.THIN_SCOPE):
        return _hold(x_old, x_new, u_new, walls)


HOLD_ULPS = 64  # a held particle's least distance from a thin wall's plane [ulp]


def _hold(x_old, x_new, u_new, walls):
    held = jnp.zeros(x_new.shape[:1], bool)
    ulp = jnp.finfo(x_new.dtype).eps
    for w in range(walls.origin.shape[0]):
        one = jax.tree_util.tree_map(lambda a, w=w: a[w : w + 1], walls)
        hit = neighbors.crossings(x_old, x_new, one, closed_end=True)[:, 0]
        o, n = walls.origin[w], walls.normal[w]
        back = jnp.sum((x_old - x_new) * n, axis=-1)
        dp = jnp.sum((x_old - o) * n, axis=-1)  # the old distance, signed
        scale = jnp.maximum(jnp.max(jnp.abs(x_new), -1), jnp.max(jnp.abs(o)))
        gap = HOLD_ULPS * ulp * scale
        back = back + jnp.where(jnp.abs(dp) < gap, jnp.sign(dp) * gap - dp, 0.0)
        x_new = jnp.where(hit[:, None], x_new + back[:, None] * n, x_new)
        u_new = jnp.where(hit[:, None], u_new - jnp.sum(u_new * n, -1, keepdims=True) * n, u_new)
        held = held | hit
    return x_new, u_new, held


def hold_at_walls(x_new, u_new, pairs, x_all, boundary, facts):
    """Keep fluid particles out of the ordinary walls: (x, u, held), held (n,) bool.

    [beyond the thesis] The walls repel the fluid through the pressure only, and a
    free-surface particle (P = 0: a surge tip, a splash, the water line on a wall) feels
    none: it can sink through the wall's layers and leave the tank (the porous column
    and the falling-slab impacts lost 0.5 % of their water that way). Each fluid
    particle's wall neighbour j with the nearest marker X_J = x_j + d_j n_j (the point
    of the surface it stands for) gives the local wall surface and its normal n_j; a
    particle whose new position lies behind it, s = (x - X_J) . n_j < 0, is put back on
    the surface, x <- x - s n_j, and the part of its velocity into the wall is removed
    (tangential motion kept). At rest and in ordinary flow no particle comes near (the
    first fluid layer stays ~d from the surface), so nothing changes there.

    A marker stands for its face element only, the patch of side d around X_J: only
    markers whose element holds the particle's foot on the plane (tangential offset
    |t| <= d sqrt(D - 1) / 2) count, the nearest of them decides. A face's plane runs on
    beyond a convex corner: at the caisson's harbour corner, whose face (x = 0.185 m) is
    off the wall lattice (last column 0.17 m at d = 20 mm), the base's corner marker is
    the nearest one of water leaving the gap under the caisson, and that water was put
    on the base's plane past the corner, a ledge along which it slid into the harbour.
    """
    n_fluid, n_wall = facts.n_fluid, facts.n_wall
    is_wall = pairs.valid & (pairs.j >= n_fluid) & (pairs.j < n_fluid + n_wall)
    b_all = jnp.clip(pairs.j - n_fluid, 0, n_wall - 1)
    wall_markers = neighbors.markers(x_all, boundary, facts)
    offset = x_new[:, None, :] - wall_markers[b_all]
    r2 = jnp.sum(offset**2, axis=-1)
    s_all = jnp.sum(offset * boundary.normal[b_all], axis=-1)
    patch = 0.25 * (facts.dim - 1) * facts.dx**2 * (1.0 + 1e-6)  # (d sqrt(D - 1) / 2)^2
    on_element = r2 - s_all**2 <= patch
    r = jnp.where(is_wall & on_element, r2, jnp.inf)
    k = jnp.argmin(r, axis=1)
    has = jnp.isfinite(jnp.min(r, axis=1))
    b = jnp.take_along_axis(b_all, k[:, None], axis=1)[:, 0]
    normal = boundary.normal[b]
    s = jnp.take_along_axis(s_all, k[:, None], axis=1)[:, 0]
    held = has & (s < 0.0)
    x_out = jnp.where(held[:, None], x_new - s[:, None] * normal, x_new)
    un = jnp.sum(u_new * normal, axis=-1)
    u_out = jnp.where((held & (un < 0.0))[:, None], u_new - un[:, None] * normal, u_new)
    return x_out, u_out, held
