"""Case `porous_column` (thesis §4.2): water falling into a porous layer comes to rest.

Metrics, over the frames of the last ``average_last`` seconds (time averages):
- ``water_top_error``: |mean surface height - water_top| [m], the surface height being
  the mean over columns of width d of the highest fluid particle
  (``hydrostatic.surface_height``);
- ``head_mean_error``, ``head_max_error``: mean and max over the fluid particles of
  |<Piezo_i> - head| [m], Piezo_i = P_i / (rho |g|) + z_i (METHOD.md §9, datum at the
  floor), <.> the time average of each particle's head over the frames;
- also reported: the same head errors inside the material (z < its top), the worst
  step's max |div U|, and the drift of the water volume from the SPH density
  (``step.water_volume``) over the run.
With ``thesis = true`` in ``[validation]`` the case also runs with ``numerics.scheme =
"thesis"`` (the seed thesis' method as written) and reports the same metrics under
``metrics_thesis`` (not judged): the thesis' overestimate of the head inside the
material (its §4.2) beside this code's scheme; a variant that stops reports why
(``stopped``) and the case is judged on the scheme's run.
"""

from __future__ import annotations

import numpy as np

from porisph_jax import job
from porisph_jax.cases import record, simulate_case
from porisph_jax.cases.hydrostatic import surface_height
from porisph_jax.gauges import piezometric_head
from porisph_jax.scene import build_scene
from porisph_jax.simulate import SimulationError


def measure(cfg, progress=True):
    """Run the scene; returns (scene, result, metrics) (module docstring)."""
    val = cfg.validation
    scene = build_scene(cfg)
    nf, rho = scene.facts.n_fluid, cfg.physics.rho
    g = float(np.linalg.norm(cfg.physics.gravity))
    start = cfg.scene.t_end - float(val["average_last"]) - 1e-9
    heads, tops = [], []

    def probe(particles, stats):
        if stats is not None and float(particles.t) >= start:
            x, p = np.asarray(particles.x[:nf]), np.asarray(particles.p[:nf])
            heads.append(piezometric_head(p, x[:, -1], rho, g, 0.0))
            tops.append(surface_height(x, cfg.scene.dx))

    result = simulate_case(cfg, scene, probe, progress)
    head = np.mean(heads, axis=0)
    err = np.abs(head - float(val["head"]))
    x_end = np.asarray(result.particles.x[:nf])
    top_of_material = max(float(m.max[-1]) for m in cfg.porous if m.shape == "box")
    inside = x_end[:, -1] < top_of_material
    volume = result.stats["volume"]
    metrics = {
        "water_top_error": abs(float(np.mean(tops)) - float(val["water_top"])),
        "water_top": float(np.mean(tops)),
        "head_mean_error": float(np.mean(err)),
        "head_max_error": float(np.max(err)),
        "head_mean_error_inside": float(np.mean(err[inside])) if inside.any() else 0.0,
        "head_max_error_inside": float(np.max(err[inside])) if inside.any() else 0.0,
        "max_div_worst": float(np.max(result.stats["max_div"])),
        "volume_drift": float(abs(volume[-1] - volume[0]) / volume[0]),
    }
    return scene, result, metrics


VARIANTS = {"thesis": {"numerics.scheme": "thesis"}}  # [validation] switch -> overrides


def run(cfg, dx=None, progress=True) -> dict:
    cfg = job.with_resolution(cfg, dx)
    job.enable_dtype(cfg)
    val = cfg.validation
    scene, result, metrics = measure(cfg, progress)
    thresholds = {
        "water_top_error": val["water_top_error_max"],
        "head_mean_error": val["head_mean_error_max"],
        "head_max_error": val["head_max_error_max"],
    }
    checks = {k: metrics[k] <= thresholds[k] for k in thresholds}
    out = record(cfg, scene, result, metrics, thresholds, checks, job.stats_summary(result, scene))
    for tag, overrides in VARIANTS.items():  # reported, not judged (module docstring)
        if not val.get(tag, False):
            continue
        try:
            _, var_result, var_metrics = measure(cfg.override(overrides), progress)
        except SimulationError as err:  # a comparison that stops is reported as such
            out[f"metrics_{tag}"] = {"stopped": str(err)}
            continue
        out[f"metrics_{tag}"] = var_metrics
        out[f"solver_{tag}"] = job.stats_summary(var_result, scene)
        out[f"wall_s_{tag}"] = var_result.wall_s
    return out
