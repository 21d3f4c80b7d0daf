"""Level-controlled basins: still-water levels held with a fixed particle count.

A ``[[basin]]`` is an open-water strip ``x_min <= x < x_max`` of a 2D channel (in 3D,
also ``y0 <= y < y1`` over its ``span``, the channel's width), full depth (no porous
material, no solid in it), with a still-water level; the vertical is the last axis.
Seepage through a mound drains the high basin and fills the low one; as in the thesis,
what flows out is recycled: between two scan chunks (never inside jit) particles are
moved from the top of every basin above its level to the top of every basin below it.

* The level of a basin is its water volume per unit plan area, ``sum_j m_j / rho_w / A``
  over the fluid particles in the strip, A its width W (2D) or W times its span (3D)
  (eq. B1): continuous, one particle moves it by d^D / A, while the height of the top
  particle jumps by d.
* The initial fill (``fill_to_levels``, at scene generation): the lattice holds whole
  rows, so particles are added on top of (or taken from) the top row of each basin's
  water body until its volume matches the level to within half a particle (without it
  a 20 mm lattice would start the sea at 0.56 m for 0.565 m).
* The transfer (``transfer``): the particles that equalise the basins' level errors
  (``plan``), rounded down, so nothing moves while they agree within one particle. The
  highest particles of the basin with the largest error leave; each arrives one
  spacing above the lowest surface column of the basin with the smallest, at rest,
  pressure 0. Particles of open water all have the mass
  rho_w d^D (inside a material too: rho_w eps0 (d / eps0^(1/D))^D; in 3D where the
  water is laid in whole cells across the channel), so a move keeps the mass of every
  particle.

[beyond the thesis] The thesis moves the outflow of the harbour boundary back to the sea
side; it does not say how the levels are measured. The moves are deterministic functions
of the state, so a restart from a checkpoint repeats them bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from porisph_jax.config import BasinSpec


@dataclass(frozen=True)
class Transfer:
    """One between-chunk move: ``moved`` particles; ``levels`` (B,) after it [m]."""

    moved: int
    levels: tuple[float, ...]


def cell_volume(d: float, dim: int) -> float:
    """d^D [m^D], the water of an open-water particle (d * d in 2D, bit for bit)."""
    return math.prod([d] * dim)


def in_basin(x: np.ndarray, basin: BasinSpec) -> np.ndarray:
    """(n,) True for fluid positions (n, D) in the basin's strip x_min <= x < x_max (and,
    in 3D, y0 <= y < y1 of its span)."""
    inside = (x[:, 0] >= basin.x_min) & (x[:, 0] < basin.x_max)
    if basin.span is not None:
        inside &= (x[:, 1] >= basin.span[0]) & (x[:, 1] < basin.span[1])
    return inside


def level(x: np.ndarray, water: np.ndarray, basin: BasinSpec) -> float:
    """The basin's level: its water volume per unit plan area (eq. B1) [m]."""
    return float(np.sum(water[in_basin(x, basin)]) / basin.area)


def levels(x: np.ndarray, water: np.ndarray, basins) -> tuple[float, ...]:
    """The levels of all basins [m]."""
    return tuple(level(x, water, b) for b in basins)


def excess(x: np.ndarray, water: np.ndarray, basin: BasinSpec, cell: float) -> float:
    """Water above the basin's level, in particles of volume ``cell`` (negative: missing)."""
    return (level(x, water, basin) - basin.level) * basin.area / cell


def _plan_axes(basin: BasinSpec) -> list[tuple[float, float]]:
    """The basin's horizontal extent per axis: [(x_min, x_max)], and its span in 3D."""
    return [(basin.x_min, basin.x_max)] + ([basin.span] if basin.span is not None else [])


def surface_slots(x: np.ndarray, basin: BasinSpec, d: float, n: int) -> np.ndarray:
    """(n, D) positions one spacing above the lowest surface columns of the basin.

    The columns are the cells of width d across the strip (in 3D, across its span too);
    each slot is used once and a column's top is raised by d when it takes one, so n may
    exceed the column count.
    """
    inside = x[in_basin(x, basin)]
    counts, centres, col = [], [], np.zeros(len(inside), int)
    for k, (lo, hi) in enumerate(_plan_axes(basin)):
        m = max(1, int(np.floor((hi - lo) / d)))
        counts.append(m)
        centres.append(lo + (np.arange(m) + 0.5) * (hi - lo) / m)
        col = col * m + np.clip(((inside[:, k] - lo) / (hi - lo) * m).astype(int), 0, m - 1)
    top = np.full(int(np.prod(counts)), -np.inf)
    np.maximum.at(top, col, inside[:, -1])
    top = np.where(np.isfinite(top), top, -0.5 * d)  # an empty column: from the floor
    slots = np.zeros((n, x.shape[1]))
    for k in range(n):
        c = int(np.argmin(top))
        top[c] += d
        slots[k, :-1] = [a[i] for a, i in zip(centres, np.unravel_index(c, counts), strict=True)]
        slots[k, -1] = top[c]
    return slots


def highest(x: np.ndarray, basin: BasinSpec, n: int) -> np.ndarray:
    """Indices of the n highest fluid particles in the basin (its surface)."""
    idx = np.flatnonzero(in_basin(x, basin))
    if n > idx.size:
        raise ValueError(f"basin {basin.name!r} holds {idx.size} particles, cannot give {n}")
    return idx[np.argsort(-x[idx, -1], kind="stable")[:n]]


def surface_row(x: np.ndarray, basin: BasinSpec, d: float) -> np.ndarray:
    """Indices of the fluid particles in the top lattice row of the basin's water body:
    at the height of the basin's highest particle (in 3D, within its span), in the run
    of columns along x that reaches the basin without a gap (the water over a mound
    slope beside the basin included)."""
    top = np.max(x[in_basin(x, basin), -1])
    level_row = np.abs(x[:, -1] - top) < 0.25 * d
    if basin.span is not None:
        level_row &= (x[:, 1] >= basin.span[0]) & (x[:, 1] < basin.span[1])
    row = np.flatnonzero(level_row)
    order = np.argsort(x[row, 0])
    xs = x[row[order], 0]
    gaps = np.flatnonzero(np.diff(xs) > 1.5 * d)
    start = np.concatenate([[0], gaps + 1])
    stop = np.concatenate([gaps + 1, [len(xs)]])
    centre = 0.5 * (basin.x_min + basin.x_max)
    for a, b in zip(start, stop, strict=True):
        if xs[a] - d <= centre <= xs[b - 1] + d:
            return row[order[a:b]]
    return row[order]


def fill_to_levels(x: np.ndarray, u: np.ndarray, water: np.ndarray, basins, d: float):
    """The initial fill: the water body of each basin brought to its level (module doc).

    The lattice puts the surface at a whole number of rows, h_lattice = top + d / 2.
    Whole rows of the water body (:func:`surface_row`) are first taken off, or copied
    one spacing higher, while the level is a spacing or more away (a level swept away
    from the config's water polygon); the rest of the depth, level - h_lattice, is added
    as particles one spacing above the top row, spread evenly over that row's columns
    (or taken evenly from it), so that the volume of the water body, not only of the
    strip, matches the level (the levels are then held by exchanges alone). Returns
    ``(x, u, water, changes)``; changes: particles added (+) or removed (-) per basin.
    x, u: (n, D); water: (n,) [m^D].
    """
    changes = []
    dim = x.shape[1]
    up = np.eye(dim)[-1] * d
    for basin in basins:
        n_before = len(x)
        row = surface_row(x, basin, d)
        while abs(basin.level - (float(x[row[0], -1]) + 0.5 * d)) >= d:
            if basin.level > float(x[row[0], -1]):
                new = x[row] + up
                x = np.concatenate([x, new])
                u = np.concatenate([u, np.zeros_like(new)])
                water = np.concatenate([water, np.full(len(new), cell_volume(d, dim))])
            else:
                keep = np.ones(len(x), bool)
                keep[row] = False
                x, u, water = x[keep], u[keep], water[keep]
            row = surface_row(x, basin, d)
        top = float(x[row[0], -1])
        n = int(np.rint((basin.level - (top + 0.5 * d)) * len(row) / d))
        pick = row[np.lexsort(x[row, :-1].T[::-1])]  # along x, then y
        pick = pick[np.linspace(0, len(pick) - 1, abs(n)).round().astype(int)] if n else pick[:0]
        if n > 0:
            new = x[pick].copy()
            new[:, -1] = top + d
            x = np.concatenate([x, new])
            u = np.concatenate([u, np.zeros_like(new)])
            water = np.concatenate([water, np.full(n, cell_volume(d, dim))])
        elif n < 0:
            keep = np.ones(len(x), bool)
            keep[pick] = False
            x, u, water = x[keep], u[keep], water[keep]
        changes.append(len(x) - n_before)
    return x, u, water, tuple(changes)


def plan(x: np.ndarray, water: np.ndarray, basins, cell: float) -> list[tuple[int, int, int]]:
    """Moves ``(source basin, target basin, count)`` that equalise the level errors.

    delta_k = level_k - target_k; moving n particles from s to t changes delta_s by
    -n c / A_s and delta_t by +n c / A_t (A the plan area), so
    n = (delta_s - delta_t) / (c / A_s + c / A_t)
    equalises them (rounded down: nothing moves within one particle). Pairs are taken
    from the largest error to the smallest. With the initial volume right
    (:func:`fill_to_levels`) the common error is zero: both levels are held.
    """
    delta = [level(x, water, b) - b.level for b in basins]
    moves = []
    for _ in range(len(basins)):
        src, dst = int(np.argmax(delta)), int(np.argmin(delta))
        unit_s, unit_t = cell / basins[src].area, cell / basins[dst].area
        n = int(np.floor((delta[src] - delta[dst]) / (unit_s + unit_t)))
        if n < 1:
            break
        moves.append((src, dst, n))
        delta[src] -= n * unit_s
        delta[dst] += n * unit_t
    return moves


def transfer(x, u, p, water, basins, d: float):
    """Move particles from basins above their level to those below (numpy, between chunks).

    x, u: (N_fluid, D); p, water: (N_fluid,) (water: m / rho_w). Returns
    ``(x, u, p, Transfer)`` (new arrays; the inputs are not modified).
    """
    x, u, p = np.array(x), np.array(u), np.array(p)
    cell = cell_volume(d, x.shape[1])
    moved = 0
    for src, dst, n in plan(x, water, basins, cell):
        idx = highest(x, basins[src], n)
        x[idx] = surface_slots(x, basins[dst], d, n)
        u[idx] = 0.0
        p[idx] = 0.0
        moved += n
    return x, u, p, Transfer(moved, levels(x, water, basins))


class Controller:
    """The between-chunk hook of a scene with basins: ``controller(particles) ->
    particles`` applies :func:`transfer` to the fluid rows; ``history`` keeps
    ``(t, moved, levels)`` per chunk (the level time series of the run)."""

    def __init__(self, basins, d: float, n_fluid: int, rho: float):
        self.basins, self.d, self.n_fluid, self.rho = tuple(basins), d, n_fluid, rho
        self.history: list[tuple[float, int, tuple[float, ...]]] = []

    def __call__(self, particles):
        nf = self.n_fluid
        water = np.asarray(particles.mass)[:nf] / self.rho
        x, u, p, done = transfer(
            np.asarray(particles.x)[:nf],
            np.asarray(particles.u)[:nf],
            np.asarray(particles.p)[:nf],
            water,
            self.basins,
            self.d,
        )
        self.history.append((float(particles.t), done.moved, done.levels))
        if not done.moved:
            return particles

        def put(full, rows):
            return full.at[:nf].set(jnp.asarray(rows, full.dtype))

        return particles.set(x=put(particles.x, x), u=put(particles.u, u), p=put(particles.p, p))


__all__ = [
    "Controller",
    "Transfer",
    "cell_volume",
    "in_basin",
    "level",
    "levels",
    "excess",
    "surface_slots",
    "highest",
    "surface_row",
    "fill_to_levels",
    "plan",
    "transfer",
]
