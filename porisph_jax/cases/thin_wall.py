"""Cases `thin_wall_partition`, `thin_wall_gap`, `thin_wall_3d` (§8).

Water at rest on the sides of a thin wall. Metrics:
- ``crossings``: fluid particles whose move crossed the thin wall, summed over every
  step (``StepStats.thin_crossings``: the segment test of the move against the wall,
  so passing under a free end is no crossing); ``held``: moves that would have crossed
  and were held on their side (``boundary.hold_at_thin_walls``), reported;
- ``side_changes``: fluid particles on the other side of the plane x = ``wall_x`` at
  the end than at the start (judged for a full partition only);
- ``level_error``: per x range of ``sides``, |level - V / A|, V the water volume laid
  in that range (sum m / rho_w at t = 0; for one common level, all of it) and A its
  floor area; the level is the SPH free surface (:func:`kernel_level`: where the kernel
  sum above a column centre falls to half its full value) averaged over columns about
  d wide tiling the range, time-averaged over the last ``average_last`` s; the worst side
  is judged. Also reported: ``levels_columns`` / ``level_error_columns``, the same
  from the highest particle of each column plus d/2 (the top of its cell). Both read
  the top of the laid blocks exactly (tests/test_cases.py), but the column tops read
  low once the top layer is no
  longer on its lattice: a column whose top-layer particle has moved into the
  next column reads the layer below. In 3-D 27 % of the columns did (thin_wall_3d,
  the last 0.5 s), and the column tops read 15.9 mm low where the kernel level,
  the mean piezometric head and twice the mean particle height read 3-5 mm low;
  [beyond the thesis];
- ``pressure_rms_time_mean``: per side, the RMS over its particles of
  <P_i> - rho g (H - <z_i>), H its volume level, <.> each particle's time average over
  the window, over rho g H: how far the state at rest, the mean under the sloshing, is
  from hydrostatic (as ``porous_column`` averages heads); the worst side is judged
  where a threshold is given (``thin_wall_partition``). The instantaneous state is not
  at rest at 5 s: with slip walls and nu = 1e-6 nothing physical damps the sloshing
  the dam breaks leave,
  so the instantaneous pressure error is reported, not judged;
- ``pressure_rms``: per side, the RMS over its particles of P - rho g (H - z), over
  rho g H, at each frame, averaged over the frames. Also reported: each side's mean
  piezometric head P / (rho g) + z (a level from the pressure), and
  ``pressure_rms_local``: the same RMS against the hydrostatic pressure below the
  particle's own column top, P - rho g (eta - z), eta the highest particle of its
  column of width d plus d/2 (hydrostatic under the instantaneous surface: what is
  left of the pressure error once the sloshing the surge leaves is taken out).
- reported, not judged: ``kinetic_energy``: sum m |u|^2 / 2 over the fluid [J, per m
  of depth in 2D], its mean and its largest value over the window (0 at rest: how far
  from rest the window is);
  ``energy_above_rest_mean``: the kinetic plus potential energy sum m (|u|^2 / 2 + g z)
  less its value at rest (:func:`rest_potential_energy`), averaged over the window: the
  sloshing's energy, potential part included, plus what a packing other than the
  lattice's shifts: looser adds, denser takes away (the 3-D partition, whose layers
  under the surface close up, reads -0.10 J).
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from porisph_jax import job, kernels, neighbors
from porisph_jax.cases import record, simulate_case
from porisph_jax.cases.hydrostatic import column_extremes, column_keys, surface_height
from porisph_jax.scene import build_scene


def _in_range(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return (x[:, 0] >= lo) & (x[:, 0] < hi)


def column_top(x: np.ndarray, d: float) -> np.ndarray:
    """(n,) the surface above each particle: its column's highest z plus d/2 (columns of
    width d, as ``hydrostatic.surface_height``)."""
    return column_extremes(x, d)[column_keys(x, d)] + 0.5 * d


@dataclasses.dataclass(frozen=True)
class LevelGauge:
    """What :func:`kernel_level` needs of a scene: the boundary particles' positions
    ``x_bnd`` (Nb, D) (each of volume d^D), the thin walls as numpy arrays (None
    without) and each boundary particle's thin wall ``owner`` (Nb,) int (-1: an
    ordinary wall), d and hk [m]."""

    x_bnd: np.ndarray
    walls: object
    owner: np.ndarray
    d: float
    h: float

    @classmethod
    def of(cls, scene) -> LevelGauge:
        f = scene.facts
        x_bnd = np.asarray(scene.particles.x[f.n_fluid :])
        owner = np.full(len(x_bnd), -1)
        walls = None
        if f.n_thin:
            walls = jax.tree_util.tree_map(np.asarray, scene.boundary.thin)
            owner[f.n_wall :] = walls.owner
        return cls(x_bnd, walls, owner, f.dx, f.h)


def kernel_level(x, vol, centres, z_lo: float, z_hi: float, gauge: LevelGauge):
    """The SPH free surface above each column centre (C, D-1) [m]: (C,) heights [m].

    S(z) = sum_j V_j W(q - x_j), q = (centre, z), over the fluid ``x`` (n, D) of
    volumes ``vol`` and the boundary particles below z (ghost water under the
    surface; above it they stand for air), each counted only if q sees it (METHOD.md
    §8: fluid and ordinary-wall particles across no thin wall, a thin-wall particle
    through its own wall). The level is the lowest z in [z_lo, z_hi] where S falls to
    half of ``kernels.face_sum``, linear between samples d/20 apart: on a block filled
    on the lattice, its top face. For water near rest (one surface above each column);
    nan where S is below half already at z_lo or never falls below it by z_hi.
    """
    d, h = gauge.d, gauge.h
    dim = x.shape[1]
    zs = np.arange(z_lo, z_hi + 0.05 * d, 0.05 * d)
    half = 0.5 * kernels.face_sum(dim, h / d)
    pts = np.concatenate([x, gauge.x_bnd])
    vols = np.concatenate([vol, np.full(len(gauge.x_bnd), d**dim)])
    owner = np.concatenate([np.full(len(x), -1), gauge.owner])
    is_bnd = np.arange(len(pts)) >= len(x)
    reach = kernels.SUPPORT * h
    levels = np.full(len(centres), np.nan)
    for c, centre in enumerate(np.asarray(centres, float).reshape(len(centres), dim - 1)):
        near = np.all(np.abs(pts[:, :-1] - centre) < reach, axis=1)
        near &= (pts[:, -1] > z_lo - reach) & (pts[:, -1] < z_hi + reach)
        xj, vj, oj, bj = pts[near], vols[near], owner[near], is_bnd[near]
        q = np.concatenate([np.broadcast_to(centre, (len(zs), dim - 1)), zs[:, None]], 1)
        wgt = vj * kernels.w(np.linalg.norm(q[:, None, :] - xj[None], axis=-1), h, dim)
        counted = ~(bj[None, :] & (xj[None, :, -1] > zs[:, None]))
        if gauge.walls is not None:
            cross = neighbors.crossings(
                np.broadcast_to(q[:, None, :], (len(zs), len(xj), dim)),
                np.broadcast_to(xj[None], (len(zs), len(xj), dim)),
                gauge.walls,
                xp=np,
            )
            owner_j = np.broadcast_to(np.maximum(oj, 0), cross.shape[:-1])
            counted &= neighbors.seen(cross, oj >= 0, owner_j, xp=np)
        total = np.sum(np.where(counted, wgt, 0.0), axis=1)
        below = np.nonzero(total < half)[0]
        if len(below) == 0 or below[0] == 0:
            continue
        k = below[0]
        levels[c] = zs[k - 1] + (zs[k] - zs[k - 1]) * (total[k - 1] - half) / (
            total[k - 1] - total[k]
        )
    return levels


def _centres(lo: float, hi: float, d: float) -> np.ndarray:
    """The centres of the round((hi - lo) / d) equal columns that tile [lo, hi]."""
    n = max(int(round((hi - lo) / d)), 1)
    return lo + (np.arange(n) + 0.5) * (hi - lo) / n


def column_centres(lo: float, hi: float, cfg) -> np.ndarray:
    """(C, D-1) the centres of columns about d wide tiling lo <= x <= hi and (3D) the
    tank's y range."""
    d = cfg.scene.dx
    xs = _centres(lo, hi, d)
    if cfg.dim == 2:
        return xs[:, None]
    tank = next(w for w in cfg.wall if w.shape == "tank")
    ys = _centres(tank.min[1], tank.max[1], d)
    return np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)


def time_mean_pressure_rms(p: np.ndarray, z: np.ndarray, level: float, rho: float, g: float):
    """RMS over particles of <P_i> - rho g (level - <z_i>), over rho g level; ``p``, ``z``
    (frames, n) of the same particles, <.> the mean over the frames."""
    err = np.mean(p, axis=0) - rho * g * (level - np.mean(z, axis=0))
    return float(np.sqrt(np.mean(err**2)) / (rho * g * level))


def kinetic_energy(u: np.ndarray, mass: np.ndarray) -> float:
    """sum m |u|^2 / 2 [J; per m of depth in 2D]."""
    return float(0.5 * np.sum(mass * np.sum(u**2, axis=-1)))


def side_totals(x: np.ndarray, values: np.ndarray, sides) -> list[float]:
    """sum of ``values`` over each side's fluid (its x range); a single side takes all
    the fluid."""
    if len(sides) == 1:
        return [float(np.sum(values))]
    return [float(np.sum(values[_in_range(x, lo, hi)])) for lo, hi in sides]


def rest_potential_energy(cfg, x: np.ndarray, mass: np.ndarray, sides, levels) -> float:
    """sum over the sides of M g H / 2, M the side's laid water mass and H its volume
    level: sum m g z of that water at rest on the lattice [J; per m of depth in 2D]."""
    g = float(np.linalg.norm(cfg.physics.gravity))
    parts = side_totals(x, mass, sides)
    return float(sum(m * g * h / 2 for m, h in zip(parts, levels, strict=True)))


def volume_levels(cfg, x: np.ndarray, water: np.ndarray, sides) -> list[float]:
    """V / A per x range: the levels volume conservation fixes [m] (A: range x tank depth)."""
    tank = next(w for w in cfg.wall if w.shape == "tank")
    depth = float(np.prod(np.subtract(tank.max, tank.min)[1:-1])) if cfg.dim == 3 else 1.0
    volumes = side_totals(x, water, sides)
    return [v / ((hi - lo) * depth) for v, (lo, hi) in zip(volumes, sides, strict=True)]


def run(cfg, dx=None, progress=True) -> dict:
    cfg = job.with_resolution(cfg, dx)
    job.enable_dtype(cfg)
    val = cfg.validation
    scene = build_scene(cfg)
    nf, rho, d = scene.facts.n_fluid, cfg.physics.rho, cfg.scene.dx
    g = float(np.linalg.norm(cfg.physics.gravity))
    sides = [tuple(map(float, s)) for s in val["sides"]]
    x0 = np.asarray(scene.particles.x[:nf])
    mass = np.asarray(scene.particles.mass[:nf])
    water = mass / rho
    levels = volume_levels(cfg, x0, water, sides)
    rest = rest_potential_energy(cfg, x0, mass, sides, levels)
    start = cfg.scene.t_end - float(val["average_last"]) - 1e-9
    gauge = LevelGauge.of(scene)
    centres = [column_centres(lo, hi, cfg) for lo, hi in sides]
    tops, kernel, rms, heads, local, frames, energy, above = ([] for _ in range(8))

    def probe(particles, stats):
        if stats is None or float(particles.t) < start:
            return
        x, p = np.asarray(particles.x[:nf]), np.asarray(particles.p[:nf])
        frames.append((x, p))
        energy.append(kinetic_energy(np.asarray(particles.u[:nf]), mass))
        above.append(energy[-1] + float(np.sum(mass * g * x[:, -1])) - rest)
        t_row, k_row, r_row, h_row, l_row = [], [], [], [], []
        for (lo, hi), level, c in zip(sides, levels, centres, strict=True):
            m = _in_range(x, lo, hi)
            t_row.append(surface_height(x[m], d))  # top particle + d/2
            col = column_extremes(x[m], d)  # the scan: from 4 d under the median top
            z_lo, z_hi = np.median(col) - 4 * d, col.max() + 2 * d
            k_row.append(np.nanmean(kernel_level(x, water, c, z_lo, z_hi, gauge)))
            err = p[m] - rho * g * (level - x[m, -1])
            r_row.append(np.sqrt(np.mean(err**2)) / (rho * g * level))
            h_row.append(float(np.mean(p[m] / (rho * g) + x[m, -1])))
            err = p[m] - rho * g * (column_top(x[m], d) - x[m, -1])
            l_row.append(np.sqrt(np.mean(err**2)) / (rho * g * level))
        tops.append(t_row)
        kernel.append(k_row)
        rms.append(r_row)
        heads.append(h_row)
        local.append(l_row)

    result = simulate_case(cfg, scene, probe, progress)
    x_end = np.asarray(result.particles.x[:nf])
    wall_x = float(val["wall_x"])
    top, surface, err_rms, head, err_local = (
        np.mean(a, axis=0) for a in (tops, kernel, rms, heads, local)
    )
    xs, ps = (np.stack(a) for a in zip(*frames, strict=True))
    x_mean = np.mean(xs, axis=0)
    err_mean = []
    for (lo, hi), level in zip(sides, levels, strict=True):
        m = _in_range(x_mean, lo, hi)  # the side by each particle's mean position
        err_mean.append(time_mean_pressure_rms(ps[:, m], xs[:, m, -1], level, rho, g))
    metrics = {
        "crossings": int(np.sum(result.stats["thin_crossings"])),
        "held": int(np.sum(result.stats["thin_held"])),
        "steps_with_held": int(np.sum(result.stats["thin_held"] > 0)),
        "side_changes": int(np.sum((x_end[:, 0] < wall_x) != (x0[:, 0] < wall_x))),
        "level_error": float(np.max(np.abs(surface - levels))),
        "levels": [float(v) for v in surface],
        "level_error_columns": float(np.max(np.abs(top - levels))),
        "levels_columns": [float(v) for v in top],
        "volume_levels": levels,
        "head_levels": [float(v) for v in head],
        "pressure_rms": float(np.max(err_rms)),
        "pressure_rms_per_side": [float(v) for v in err_rms],
        "pressure_rms_local": [float(v) for v in err_local],
        "pressure_rms_time_mean": float(np.max(err_mean)),
        "pressure_rms_time_mean_per_side": err_mean,
        "kinetic_energy_mean": float(np.mean(energy)),
        "kinetic_energy_max": float(np.max(energy)),
        "energy_above_rest_mean": float(np.mean(above)),
        "volume_drift": float(
            abs(result.stats["volume"][-1] - result.stats["volume"][0]) / result.stats["volume"][0]
        ),
        "n_thin": scene.facts.n_thin,
    }
    thresholds = {
        k: val[f"{k}_max"]
        for k in ("crossings", "side_changes", "level_error", "pressure_rms_time_mean")
        if f"{k}_max" in val
    }
    checks = {k: metrics[k] <= thresholds[k] for k in thresholds}
    return record(cfg, scene, result, metrics, thresholds, checks, job.stats_summary(result, scene))
