"""Porosity from porous markers and the medium coefficients (METHOD.md §1-2, T2.4-T2.11,
T3.25-T3.26).

Every fluid particle gets, each step, from the porous markers within its support:

    eps_i = 1 - sum_p (1 - eps0_p) W_ip V_p / (s0 - Sw_i),  Sw_i = sum_{wall q} W_iq V_q

(§2 with several materials; s0 is the markers' lattice kernel sum, :func:`marker_s0`; Sw is
summed over wall markers on the porous markers' lattice, see ``scene``), the
marker-weighted grain diameter and resistance coefficients, and from them

    Cr = 1 + CM (1 - eps) / eps,   a = alpha nu (1 - eps)^2 / (eps^3 D50^2),
    b = beta (1 - eps) / (eps^3 D50),  alpha, beta: Du Plessis, constant or multiplier.

Nothing here is traced in a scene without porous materials (``SceneFacts.porous``).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from porisph_jax import kernels, marker_grid, operators
from porisph_jax.state import Materials, Params, PorousMarkers, SceneFacts, _pytree

Array = jax.Array

DU_PLESSIS_A = 41.0  # the constant of Du Plessis' alpha closure (T2.10)


@_pytree
@dataclass(frozen=True)
class Medium:
    """Per-fluid-row medium coefficients (§1): porosity, Cr, and the drag a, b."""

    eps: Array
    cr: Array
    a: Array
    b: Array


def open_water(n_fluid: int, dtype) -> Medium:
    """eps = 1, Cr = 1, no drag: the medium of a scene without porous materials."""
    one = jnp.ones((n_fluid,), dtype)
    zero = jnp.zeros((n_fluid,), dtype)
    return Medium(eps=one, cr=one, a=zero, b=zero)


def marker_sums(x_f, markers: PorousMarkers, materials: Materials, facts: SceneFacts):
    """The marker kernel weights summed at the fluid particles ``x_f`` (n_fluid, D) (§2).

    With w_ip = (1 - eps0_p) V_p W_ip (the solid volume of porous marker p seen by fluid
    i), returns (n_fluid, 7): sum w, the w-weighted sums of D50, alpha_const,
    alpha_mult, beta_const, beta_mult, and the wall sum Sw = sum over wall markers of
    V_q W_iq (``marker_grid.sums``: the markers are found on their lattice).
    """
    m = markers.material
    porous = 1.0 - markers.wall
    props = jnp.stack(
        [
            porous,
            porous * materials.d50[m],
            porous * materials.alpha_const[m],
            porous * materials.alpha_mult[m],
            porous * materials.beta_const[m],
            porous * materials.beta_mult[m],
        ],
        axis=-1,
    )
    solid = (1.0 - materials.eps0[m]) * markers.vol
    props = jnp.concatenate([solid[:, None] * props, (markers.wall * markers.vol)[:, None]], -1)
    return marker_grid.sums(x_f, markers.grid, props, facts.h, facts.dim)


def material_fraction(x_f, markers: PorousMarkers, facts: SceneFacts):
    """chi_i = sum_p V_p W_ip / (s0 - Sw_i) over the porous markers, (n_fluid,) (§2's sum
    without the solid fraction): 1 deep inside a material, 1/2 on its plane surface, 0
    outside. ``chi >= 1/2`` is "inside a material" (the one-sided gradient of §9,
    ``gauges``)."""
    props = jnp.stack([(1.0 - markers.wall) * markers.vol, markers.wall * markers.vol], -1)
    sums = marker_grid.sums(x_f, markers.grid, props, facts.h, facts.dim)
    return _wall_normalised(sums[:, 0], sums[:, 1], marker_s0(markers, facts))


def marker_s0(markers: PorousMarkers, facts: SceneFacts) -> float:
    """s0 of §2: the kernel sum sum_p V_p W_ip of a full support of the markers' lattice
    (spacing s = d / marker_refine), ``kernels.lattice_sum(D, hk / s)``: 1.00017 in 2D at
    hk = 1.2 d, 1.00005 at 1.4 d (markers at d / 2). Not the fluid lattice's sum (0.99976
    and 1.00208 there): with that, eps deep inside a material of eps0 = 0.4 reads 0.39975
    at 1.2 d and 0.40124 at 1.4 d, and the drag a (~ (1 - eps)^2 / eps^3) 1-2 % off."""
    return kernels.lattice_sum(facts.dim, facts.h / markers.grid.spacing)


def porosity(solid_sum, wall_sum, s0: float, eps_floor):
    """eps_i = 1 - solid_i / (s0 - Sw_i), clipped into [eps_floor, 1] (§2, T3.26).

    [beyond the thesis] normalised by the markers' lattice kernel sum s0
    (:func:`marker_s0`) instead of 1, so that a fluid particle deep inside a material
    gets eps0 to within the markers' ripple, 3e-4 (1 - eps0), at any kernel width. The
    floor (the smallest eps0 of the scene) keeps a particle next to a wall corner, where
    s0 - Sw is small, from an eps below any material's.
    """
    return jnp.clip(1.0 - _wall_normalised(solid_sum, wall_sum, s0), eps_floor, 1.0)


def _wall_normalised(total, wall_sum, s0):
    """total / (s0 - Sw), the §2 normalisation; 0 where s0 - Sw <= 1e-6 (inside a wall)."""
    room = s0 - wall_sum
    return jnp.where(room > 1e-6, total / jnp.where(room > 1e-6, room, 1.0), 0.0)


def du_plessis(eps):
    """Du Plessis' resistance coefficients alpha(eps), beta(eps) (T2.10-T2.11), (R,) each.

        alpha = 41 eps^2 / (xi^(2/3) (1 - xi^(1/3)) (1 - xi^(2/3))),  xi = 1 - eps,
        beta  = eps^2 / (1 - xi^(2/3))^2.

    At eps = 1 alpha is 0/0: the guarded branch returns alpha = beta = 0 there (a and b
    vanish in open water anyway), with finite values and gradients on both sides.
    """
    xi = 1.0 - eps
    ok = xi > 1e-9
    xs = jnp.where(ok, xi, 0.5)
    c1, c2 = jnp.cbrt(xs), jnp.cbrt(xs) ** 2
    alpha = DU_PLESSIS_A * eps**2 / (c2 * (1.0 - c1) * (1.0 - c2))
    beta = eps**2 / (1.0 - c2) ** 2
    return jnp.where(ok, alpha, 0.0), jnp.where(ok, beta, 0.0)


def from_darcy_forchheimer(d: float, f: float, eps0: float, d50: float) -> tuple[float, float]:
    """The constant alpha, beta [-] of a material (``[[porous]]`` alpha, beta) that give
    OpenFOAM's Darcy-Forchheimer coefficients d [1/m^2] and f [1/m].

    OpenFOAM's source S = -(mu d + rho |U| f / 2) U acts on the superficial velocity
    U = UD; per unit mass it is the drag nu d UD + (f / 2) |UD| UD, and §1's is
    a UD + b |UD| UD. So a = nu d and b = f / 2, that is

        alpha = d eps0^3 D50^2 / (1 - eps0)^2,   beta = f eps0^3 D50 / (2 (1 - eps0)),

    the same steady pressure drop for the same discharge, whatever nu (eps0 < 1).
    """
    solid = 1.0 - eps0
    return d * eps0**3 * d50**2 / solid**2, f * eps0**3 * d50 / (2.0 * solid)


def to_darcy_forchheimer(alpha: float, beta: float, eps0: float, d50: float):
    """OpenFOAM's d [1/m^2], f [1/m] of a material with resistance coefficients alpha,
    beta (the inverse of :func:`from_darcy_forchheimer`)."""
    solid = 1.0 - eps0
    return alpha * solid**2 / (eps0**3 * d50**2), 2.0 * beta * solid / (eps0**3 * d50)


def coefficients(eps, sums, params: Params) -> Medium:
    """Cr, a and b of §1 from the porosity and the marker sums of :func:`marker_sums`."""
    total = sums[:, 0]
    has = total > 0.0
    mean = sums[:, 1:6] / jnp.where(has, total, 1.0)[:, None]
    d50 = jnp.where(has, mean[:, 0], 1.0)
    alpha_dp, beta_dp = du_plessis(eps)
    alpha = mean[:, 1] + mean[:, 2] * alpha_dp
    beta = mean[:, 3] + mean[:, 4] * beta_dp
    xi = jnp.where(has, 1.0 - eps, 0.0)
    a = alpha * params.nu * xi**2 / (eps**3 * d50**2)
    b = beta * xi / (eps**3 * d50)
    cr = 1.0 + params.cm * (1.0 - eps) / eps
    return Medium(eps=eps, cr=cr, a=a, b=b)


def medium(x_f, markers, params: Params, facts: SceneFacts) -> Medium:
    """The porous medium seen by the fluid particles at ``x_f`` this step (§1-2)."""
    sums = marker_sums(x_f, markers, params.materials, facts)
    s0 = marker_s0(markers, facts)
    eps = porosity(sums[:, 0], sums[:, 6], s0, jnp.min(params.materials.eps0))
    return coefficients(eps, sums, params)


def implicit_drag_update(u, accel, scale, a, b):
    """Predictor with semi-implicit drag (§4): UD* = (UD + s f) / (1 + s (a + b |UD|)).

    ``accel``: (R, D) g + <nuE lap UD>; ``scale``: (R,) s = eps dt / Cr. Stable for any
    s a (fine sand: s a ~ 20 at the thesis step); equals :func:`explicit_drag_update` to
    first order in s.
    """
    speed = operators.safe_norm(u)
    return (u + scale[:, None] * accel) / (1.0 + scale * (a + b * speed))[:, None]


def drag_damping(scale, a, b, speed):
    """1 + s (a + b |UD^n|), the divisor of the semi-implicit drag (§4), shape (R,).

    [beyond the thesis] With the drag implicit in UD^{n+1}, the corrector is
    UD^{n+1} = UD* - (s / damping) grad P / rho_w and the PPE's factor Cr / eps becomes
    Cr damping / eps (per row): the pressure step is damped by the same drag as the
    predictor. METHOD.md §4 applies the pressure undamped; in fine sand (s a ~ 20) that
    over-corrects the velocity 20-fold and a wetting front blows up. For coarse rubble
    damping - 1 is ~1e-2 (porous column: 0.014) and the two agree to that order.
    """
    return 1.0 + scale * (a + b * speed)


def explicit_drag_update(u, accel, scale, a, b):
    """The thesis' explicit predictor UD* = UD + s (f - a UD - b UD |UD|) (T2.34).

    Unstable once s (a + 2 b |UD|) > 2; kept to show it (tests), not used by the solver.
    """
    speed = operators.safe_norm(u)
    return u + scale[:, None] * (accel - (a + b * speed)[:, None] * u)
