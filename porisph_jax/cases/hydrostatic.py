"""Case `hydrostatic` / `hydrostatic_3d`: water at rest in a tank.

Metrics, all against the analytic rho g (H - z) with H the initial water depth:
- ``pressure_rms``: RMS over fluid particles of P - rho g (H - z), divided by rho g H,
  time-averaged over the frames of the last 0.2 s;
- ``speed_max_fraction``: max |U| over all steps after ``speed_after`` s (the last step
  of a shorter run, as ``porisph bench --t-end`` makes), over sqrt(g H);
- ``surface_drift``: change of the free-surface height, the mean over columns of width
  d of the highest fluid particle, between t = 0 and the end [m].
The tank walls reach the water level: with walls higher than the water, the fluid in
the corner between a wall and the free surface is not at rest (the wall particles
above the surface see the fluid below them), an open limitation.
"""

from __future__ import annotations

import numpy as np

from porisph_jax import job
from porisph_jax.cases import record, simulate_case
from porisph_jax.scene import build_scene


def column_keys(x: np.ndarray, dx: float) -> np.ndarray:
    """(n,) the index of each particle's occupied column of width d in every horizontal
    direction (the columns numbered in sorted order)."""
    horiz = np.floor(x[:, :-1] / dx).astype(int)
    return np.unique(horiz, axis=0, return_inverse=True)[1].reshape(-1)


def column_extremes(x: np.ndarray, dx: float, highest: bool = True) -> np.ndarray:
    """The highest (or lowest) particle's z in each occupied column of width d in every
    horizontal direction, one value per column [m] (in ``column_keys`` order)."""
    keys = column_keys(x, dx)
    out = np.full(keys.max() + 1, -np.inf if highest else np.inf)
    (np.maximum if highest else np.minimum).at(out, keys, x[:, -1])
    return out


def surface_height(x: np.ndarray, dx: float) -> float:
    """Water surface height [m]: the mean over horizontal bins of width d of the highest
    particle's z, plus d/2 (a particle stands for a cell of height d: a block filled on
    the lattice from z0 to z1 has its top particles at z1 - d/2)."""
    return float(np.mean(column_extremes(x, dx))) + 0.5 * dx


def run(cfg, dx=None, progress=True) -> dict:
    cfg = job.with_resolution(cfg, dx)
    job.enable_dtype(cfg)
    val = cfg.validation
    depth = float(val["depth"])
    scene = build_scene(cfg)
    nf, rho = scene.facts.n_fluid, cfg.physics.rho
    g = float(np.linalg.norm(cfg.physics.gravity))
    frames = []

    def probe(particles, stats):
        if stats is not None and float(particles.t) >= cfg.scene.t_end - 0.2 - 1e-9:
            frames.append((np.asarray(particles.x[:nf]), np.asarray(particles.p[:nf])))

    x_start = np.asarray(scene.particles.x[:nf])
    result = simulate_case(cfg, scene, probe, progress)
    errors = [p - rho * g * (depth - x[:, -1]) for x, p in frames]
    rms = float(np.mean([np.sqrt(np.mean(e**2)) for e in errors]) / (rho * g * depth))
    t = np.arange(1, result.steps + 1) * cfg.scene.dt
    late = t >= min(float(val["speed_after"]), t[-1])  # a shorter run: its last step
    speed = float(np.max(result.stats["max_speed"][late]) / np.sqrt(g * depth))
    x_end = np.asarray(result.particles.x[:nf])
    drift = abs(surface_height(x_end, cfg.scene.dx) - surface_height(x_start, cfg.scene.dx))
    metrics = {"pressure_rms": rms, "speed_max_fraction": speed, "surface_drift": drift}
    thresholds = {
        "pressure_rms": val["pressure_rms_max"],
        "speed_max_fraction": val["speed_max_fraction"],
        "surface_drift": val["surface_drift_max"],
    }
    judged = val.get("judge", list(thresholds))
    checks = {k: metrics[k] <= thresholds[k] for k in judged}
    return record(cfg, scene, result, metrics, thresholds, checks, job.stats_summary(result, scene))
