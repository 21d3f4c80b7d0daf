"""Cases `thin_wall_partition`, `thin_wall_gap`, `thin_wall_3d` (thin-wall issue, §8).

Water at rest on the sides of a thin wall. Metrics:
- ``crossings``: fluid particles whose move crossed the thin wall, summed over every
  step (``StepStats.thin_crossings``: the segment test of the move against the wall,
  so passing under a free end is no crossing); ``held``: moves that would have crossed
  and were held on their side (``boundary.hold_at_thin_walls``), reported;
- ``side_changes``: fluid particles on the other side of the plane x = ``wall_x`` at
  the end than at the start (judged for a full partition only);
- ``level_error``: per x range of ``sides``, |level - V / A|, V the water volume laid
  in that range (sum m / rho_w at t = 0; for one common level, all of it) and A its
  floor area; the level is the mean over columns of width d of the highest particle
  plus d/2 (the top of its cell), time-averaged over the last ``average_last`` s; the
  worst side is judged;
- ``pressure_rms``: per side, the RMS over its particles of P - rho g (H - z), H its
  volume level, over rho g H, time-averaged; the worst side is judged where a
  threshold is given. Also reported: each side's mean piezometric head
  P / (rho g) + z (a level from the pressure), and ``pressure_rms_local``: the same
  RMS against the hydrostatic pressure below the particle's own column top,
  P - rho g (eta - z), eta the highest particle of its column of width d plus d/2
  (hydrostatic under the instantaneous surface: what is left of the pressure error
  once the sloshing the surge leaves is taken out).
- reported, not judged: ``pressure_rms_time_mean``: per side, the RMS over its
  particles of <P_i> - rho g (H - <z_i>), <.> each particle's time average over the
  window (the mean state under the sloshing, as ``porous_column`` averages heads);
  ``kinetic_energy``: sum m |u|^2 / 2 over the fluid [J, per m of depth in 2D], its mean
  and its largest value over the window (0 at rest: how far from rest the window is).
"""

from __future__ import annotations

import numpy as np

from porisph_jax import job
from porisph_jax.cases import record, simulate_case
from porisph_jax.cases.hydrostatic import column_extremes, column_keys, surface_height
from porisph_jax.scene import build_scene


def _in_range(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return (x[:, 0] >= lo) & (x[:, 0] < hi)


def column_top(x: np.ndarray, d: float) -> np.ndarray:
    """(n,) the surface above each particle: its column's highest z plus d/2 (columns of
    width d, as ``hydrostatic.surface_height``)."""
    return column_extremes(x, d)[column_keys(x, d)] + 0.5 * d


def time_mean_pressure_rms(p: np.ndarray, z: np.ndarray, level: float, rho: float, g: float):
    """RMS over particles of <P_i> - rho g (level - <z_i>), over rho g level; ``p``, ``z``
    (frames, n) of the same particles, <.> the mean over the frames."""
    err = np.mean(p, axis=0) - rho * g * (level - np.mean(z, axis=0))
    return float(np.sqrt(np.mean(err**2)) / (rho * g * level))


def kinetic_energy(u: np.ndarray, mass: np.ndarray) -> float:
    """sum m |u|^2 / 2 [J; per m of depth in 2D]."""
    return float(0.5 * np.sum(mass * np.sum(u**2, axis=-1)))


def volume_levels(cfg, x: np.ndarray, water: np.ndarray, sides) -> list[float]:
    """V / A per x range: the levels volume conservation fixes [m] (A: range x tank depth)."""
    tank = next(w for w in cfg.wall if w.shape == "tank")
    depth = float(np.prod(np.subtract(tank.max, tank.min)[1:-1])) if cfg.dim == 3 else 1.0
    if len(sides) == 1:
        return [float(np.sum(water)) / ((sides[0][1] - sides[0][0]) * depth)]
    return [float(np.sum(water[_in_range(x, lo, hi)])) / ((hi - lo) * depth) for lo, hi in sides]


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
    start = cfg.scene.t_end - float(val["average_last"]) - 1e-9
    tops, rms, heads, local, frames, energy = [], [], [], [], [], []

    def probe(particles, stats):
        if stats is None or float(particles.t) < start:
            return
        x, p = np.asarray(particles.x[:nf]), np.asarray(particles.p[:nf])
        frames.append((x, p))
        energy.append(kinetic_energy(np.asarray(particles.u[:nf]), mass))
        t_row, r_row, h_row, l_row = [], [], [], []
        for (lo, hi), level in zip(sides, levels, strict=True):
            m = _in_range(x, lo, hi)
            t_row.append(surface_height(x[m], d))  # top particle + d/2
            err = p[m] - rho * g * (level - x[m, -1])
            r_row.append(np.sqrt(np.mean(err**2)) / (rho * g * level))
            h_row.append(float(np.mean(p[m] / (rho * g) + x[m, -1])))
            err = p[m] - rho * g * (column_top(x[m], d) - x[m, -1])
            l_row.append(np.sqrt(np.mean(err**2)) / (rho * g * level))
        tops.append(t_row)
        rms.append(r_row)
        heads.append(h_row)
        local.append(l_row)

    result = simulate_case(cfg, scene, probe, progress)
    x_end = np.asarray(result.particles.x[:nf])
    wall_x = float(val["wall_x"])
    top, err_rms, head, err_local = (np.mean(a, axis=0) for a in (tops, rms, heads, local))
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
        "level_error": float(np.max(np.abs(top - levels))),
        "levels": [float(v) for v in top],
        "volume_levels": levels,
        "head_levels": [float(v) for v in head],
        "pressure_rms": float(np.max(err_rms)),
        "pressure_rms_per_side": [float(v) for v in err_rms],
        "pressure_rms_local": [float(v) for v in err_local],
        "pressure_rms_time_mean": err_mean,
        "kinetic_energy_mean": float(np.mean(energy)),
        "kinetic_energy_max": float(np.max(energy)),
        "volume_drift": float(
            abs(result.stats["volume"][-1] - result.stats["volume"][0]) / result.stats["volume"][0]
        ),
        "n_thin": scene.facts.n_thin,
    }
    thresholds = {
        k: val[f"{k}_max"]
        for k in ("crossings", "side_changes", "level_error", "pressure_rms")
        if f"{k}_max" in val
    }
    checks = {k: metrics[k] <= thresholds[k] for k in thresholds}
    return record(cfg, scene, result, metrics, thresholds, checks, job.stats_summary(result, scene))
