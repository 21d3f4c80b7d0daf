"""Piping diagnostics (METHOD.md §9, T5.1-T5.6), shared by the SPH and the grid solver.

    hydraulic gradient  i = grad Piezo = grad phi,   phi = P / (rho_w g) + z   (z up)
    upward (exit) part  i_up = -i_z     (> 0 where the head falls upwards: the seepage
                                          force lifts the grains)
    critical gradient   i_c = (Gs - 1) / (1 + e),   e = eps0 / (1 - eps0)
    safety factor       F = i_c / |i|   (inf where |i| = 0)

Every function takes numpy or jax arrays; the gradient ``i_vec`` has shape (N, D) with
the vertical component last. The element-wise functions stay in the array's own library
(so they trace under ``jit``); :func:`exit_zone_summary` is host-side (it selects a
variable number of points) and returns plain Python values.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import jax
import jax.numpy as jnp
import numpy as np

from porisph_jax.operators import safe_norm


def _xp(a):
    """jax.numpy for a jax array (or tracer), numpy otherwise."""
    return jnp if isinstance(a, jax.Array) else np


def void_ratio(eps0):
    """e = eps0 / (1 - eps0) [-] (T5.5)."""
    return eps0 / (1.0 - eps0)


def critical_gradient(gs, eps0):
    """i_c = (Gs - 1) / (1 + e), e = eps0 / (1 - eps0) (T5.4-T5.5; thesis: 0.82).

    ``gs``: grain specific gravity rho_s / rho_w; ``eps0``: porosity of the material.
    """
    return (gs - 1.0) / (1.0 + void_ratio(eps0))


def gradient_magnitude(i_vec):
    """|i| [-], (N,) from the hydraulic gradient (N, D); for jax arrays with a finite
    derivative at i = 0 (``operators.safe_norm``)."""
    if _xp(i_vec) is jnp:
        return safe_norm(i_vec)
    return np.linalg.norm(i_vec, axis=-1)


def upward_component(i_vec):
    """The upward (exit) component i_up = -i_z [-], (N,) (§9; > 0 for upward flow)."""
    return -i_vec[..., -1]


def safety_factor(i_vec, i_c):
    """F = i_c / |i| [-], (N,); inf where |i| = 0 (§9).

    Gradient-safe: the division only sees |i| > 0 (``where`` on input and output).
    """
    xp = _xp(i_vec)
    mag = gradient_magnitude(i_vec)
    ok = mag > 0.0
    return xp.where(ok, i_c / xp.where(ok, mag, 1.0), xp.inf)


@dataclass(frozen=True)
class ExitZoneSummary:
    """The hydraulic gradient over the points of an exit zone (§9), plain Python values.

    n_points: points inside the zone; mean_abs / max_abs: mean and max |i| (the norm
    over all D components); argmax: the point (D coordinates, (x, z) or (x, y, z)) of
    the max; mean_upward / max_upward: of i_up = -i_z; i_c: the critical gradient;
    exceed: every point with |i| > i_c; min_safety_factor: i_c / max |i| (None where
    max |i| = 0).
    """

    n_points: int
    mean_abs: float
    max_abs: float
    argmax: tuple[float, ...]
    mean_upward: float
    max_upward: float
    i_c: float
    exceed: tuple[tuple[float, ...], ...]
    min_safety_factor: float | None

    @property
    def piping(self) -> bool:
        """Some point of the zone has |i| > i_c."""
        return len(self.exceed) > 0

    def verdict(self) -> dict:
        """The summary as a JSON-serialisable dict, with ``piping`` and ``criterion``."""
        out = asdict(self)
        out["argmax"] = list(self.argmax)
        out["exceed"] = [list(p) for p in self.exceed]
        out["n_exceed"] = len(self.exceed)
        out["piping"] = self.piping
        out["criterion"] = "|i| > i_c"
        return out


def exit_zone_summary(points, i_vec, zone, i_c: float) -> ExitZoneSummary:
    """Summarise the gradient ``i_vec`` (N, D) at ``points`` (N, D) [m] inside ``zone``.

    ``zone``: anything with ``contains(points) -> (N,) bool``, e.g. a
    :class:`porisph_jax.geometry.Box` or :class:`~porisph_jax.geometry.Polygon` (closed).
    Raises ValueError if the shapes differ or no point lies in the zone.
    """
    p = np.asarray(points, dtype=np.float64)
    i = np.asarray(i_vec, dtype=np.float64)
    if p.ndim != 2 or p.shape != i.shape:
        raise ValueError(f"points {p.shape} and i_vec {i.shape} must both have shape (N, D)")
    inside = np.asarray(zone.contains(p), dtype=bool)
    if not inside.any():
        raise ValueError(f"zone: none of the {len(p)} points lies inside {zone}")
    p, i = p[inside], i[inside]
    mag = gradient_magnitude(i)
    up = upward_component(i)
    k = int(np.argmax(mag))
    peak = float(mag[k])
    return ExitZoneSummary(
        n_points=int(len(p)),
        mean_abs=float(np.mean(mag)),
        max_abs=peak,
        argmax=tuple(float(c) for c in p[k]),
        mean_upward=float(np.mean(up)),
        max_upward=float(np.max(up)),
        i_c=float(i_c),
        exceed=tuple(tuple(float(c) for c in q) for q in p[mag > i_c]),
        min_safety_factor=float(i_c) / peak if peak > 0.0 else None,
    )
