"""Case `water_clock` (thesis §4.3): water drains through a suspended porous layer.

Per variant eps0 (``[validation] variants``; the kernel width follows from eps0,
``scheme.h_over_d``), from frames every ``output_every``:
- the wetting front: the median over columns of width d (that hold fluid inside or
  below the layer) of the lowest fluid particle's height, less half the pore water's
  spacing s = d / eps0^(1/D) (:func:`wetting_front`: a particle stands for a cell, so
  the water's edge lies half a spacing below the lowest particle, as
  ``hydrostatic.surface_height`` puts the surface d/2 above the highest and
  :func:`water_volume_above` counts the cells' shares); it ``arrives`` at the first
  frame where it is at or below the bottom of the material, linearly interpolated
  between the two frames around that moment;
- ``arrival_error``: |t_arrival - t_thesis| / t_thesis against the thesis' 3-D result;
- ``water_left_error``: |h - 0.2 (1 - eps0)| [m] with h the water depth above the
  material at the arrival by volume (:func:`water_volume_above`: the water volume above
  the material top per tank width), interpolated like the time. Also reported (per
  variant, not judged): ``water_left_surface``, the depth from the surface particles
  (``hydrostatic.surface_height`` minus the material top), the judged measure until
  it was seen to move by 3-5 mm from one 5 ms frame to the next around the arrival
  (the tolerance is 5 mm);
- ``volume_drift``: |V_end - V_0| / V_0 of the water volume sum(m / rho_w) over the run.
Also reported, not judged: ``arrival_time_centres`` and ``water_left_centres``, the same
with the front at the lowest particles' centres (by the time the median centre
reaches the bottom, half the front's cells have passed it).
The drip of single particles ahead of the front is what the median over columns
ignores (one column's lowest particle is one particle; the median needs half the
columns wetted).
"""

from __future__ import annotations

import numpy as np

from porisph_jax import job
from porisph_jax.cases import record, simulate_case
from porisph_jax.cases.hydrostatic import column_extremes, surface_height
from porisph_jax.scene import build_scene, porous_spacing


def front_height(x: np.ndarray, dx: float, below: float) -> float:
    """Median over columns of width d of the lowest fluid z among particles below
    ``below`` (the material top); +inf when none is below it."""
    wet = x[:, -1] < below
    if not wet.any():
        return float("inf")
    low = column_extremes(x[wet], dx, highest=False)
    width = int(np.ceil((x[:, 0].max() - x[:, 0].min()) / dx))
    low = np.concatenate([low, np.full(max(width - len(low), 0), below)])
    return float(np.median(low))


def wetting_front(lowest, spacing: float):
    """The wetting front's height [m] from the lowest particles' (:func:`front_height`,
    a float or one per frame): half the spacing of the water in the pores (``spacing``
    = d / eps0^(1/D)) lower, where their cells end."""
    return lowest - 0.5 * spacing


def water_above(x: np.ndarray, dx: float, top: float) -> float:
    """Depth of the water standing above the material top [m] (0 if none), from the
    surface particles (``hydrostatic.surface_height``)."""
    above = x[:, -1] > top
    return max(surface_height(x[above], dx) - top, 0.0) if above.sum() > 0 else 0.0


def water_volume_above(z: np.ndarray, water: np.ndarray, dx: float, top: float, width: float):
    """Depth of the water above the material top by volume [m]: sum_i (m_i / rho_w) f_i /
    width, f_i = clip((z_i + d/2 - top) / d, 0, 1) the share of particle i's cell of
    height d above the top (open water stands on the lattice of spacing d; the pore
    water's top row, at top - d / (2 eps0^(1/D)), counts 0)."""
    share = np.clip((z + 0.5 * dx - top) / dx, 0.0, 1.0)
    return float(np.sum(water * share) / width)


def crossing(t: np.ndarray, y: np.ndarray, level: float) -> float:
    """First time y(t) reaches ``level`` from above, linear between frames (nan if never)."""
    hit = np.nonzero(y <= level)[0]
    if len(hit) == 0:
        return float("nan")
    k = hit[0]
    if k == 0 or not np.isfinite(y[k - 1]):
        return float(t[k])
    return float(t[k - 1] + (t[k] - t[k - 1]) * (y[k - 1] - level) / (y[k - 1] - y[k]))


def run_variant(cfg, t_ref: float, progress: bool):
    val = cfg.validation
    scene = build_scene(cfg)
    nf, d = scene.facts.n_fluid, cfg.scene.dx
    bottom, top = float(val["material_bottom"]), float(val["material_top"])
    eps0 = cfg.porous[0].eps0
    tank = next(w for w in cfg.wall if w.shape == "tank")
    width = float(np.prod(np.subtract(tank.max, tank.min)[:-1]))
    spacing = porous_spacing(eps0, d, cfg.scene.dim)
    t, centres, left, surface = [], [], [], []

    def probe(particles, stats):
        x = np.asarray(particles.x[:nf])
        water = np.asarray(particles.mass[:nf]) / cfg.physics.rho
        t.append(float(particles.t))
        centres.append(front_height(x, d, top))
        left.append(water_volume_above(x[:, -1], water, d, top, width))
        surface.append(water_above(x, d, top))

    result = simulate_case(cfg, scene, probe, progress)
    t, centres, left, surface = map(np.asarray, (t, centres, left, surface))

    def at(t_cross, series):
        return float(np.interp(t_cross, t, series)) if np.isfinite(t_cross) else float("nan")

    t_arr = crossing(t, wetting_front(centres, spacing), bottom)
    t_centres = crossing(t, centres, bottom)
    h_arr, h_surface = at(t_arr, left), at(t_arr, surface)
    h_ref = float(val["water_depth"]) * (1.0 - eps0)
    volume = result.stats["volume"]
    metrics = {
        "arrival_time": t_arr,
        "arrival_reference": t_ref,
        "arrival_error": abs(t_arr - t_ref) / t_ref if np.isfinite(t_arr) else float("inf"),
        "water_left": h_arr,
        "water_left_reference": h_ref,
        "water_left_error": abs(h_arr - h_ref) if np.isfinite(h_arr) else float("inf"),
        "arrival_time_centres": t_centres,
        "water_left_centres": at(t_centres, left),
        "water_left_surface": h_surface,
        "water_left_surface_error": abs(h_surface - h_ref),
        "volume_drift": float(abs(volume[-1] - volume[0]) / volume[0]),
        "max_div_worst": float(np.max(result.stats["max_div"])),
    }
    return scene, result, metrics


def run(cfg, dx=None, progress=True) -> dict:
    cfg = job.with_resolution(cfg, dx)
    job.enable_dtype(cfg)
    val = cfg.validation
    variants, scenes, results = {}, [], []
    for eps0, t_ref, t_end in val["variants"]:
        variant = cfg.override({"porous[0].eps0": float(eps0), "scene.t_end": float(t_end)})
        scene, result, metrics = run_variant(variant, float(t_ref), progress)
        variants[f"eps0={eps0}"] = metrics
        scenes.append(scene)
        results.append(result)
    metrics = {
        f"{key}_{name}": m[key]
        for name, m in variants.items()
        for key in ("arrival_error", "water_left_error", "volume_drift")
    }
    thresholds, checks = {}, {}
    for name in variants:
        for key in ("arrival_error", "water_left_error"):
            thresholds[f"{key}_{name}"] = val[f"{key}_max"]
            checks[f"{key}_{name}"] = metrics[f"{key}_{name}"] <= val[f"{key}_max"]
    out = record(
        cfg,
        scenes[0],
        results[0],
        metrics,
        thresholds,
        checks,
        job.stats_summary(results[0], scenes[0]),
    )
    out["variants"] = variants
    out["wall_s"] = float(sum(r.wall_s for r in results))
    out["compile_s"] = float(sum(r.compile_s for r in results))
    out["steps"] = int(sum(r.steps for r in results))
    return out
