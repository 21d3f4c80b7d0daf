"""Case `caisson`: the caisson breakwater, Case 1 and Case 2, against the steady
Darcy-Forchheimer solver (``porisph_jax.seepage``) on the same section.

Each case runs as the main job does (``job.run_config``: basins, gauges, assessment,
into ``runs/validate_caisson/dx<d>/<name>``); its metrics, from ``summary.json``:
- ``level_error_<case>``: the larger |window-mean level - target| of the two basins [m]
  (``level_max_deviation_<case>``: the largest instantaneous one, reported);
- ``gauge_rms_<case>``, ``gauge_max_<case>``: SPH vs steady gauge heads [m];
- ``exit_ratio_error_<case>``: |SPH / steady exit-zone mean |i| - 1|;
- ``gradient_rms_<case>``: RMS over all porous markers of |i|_SPH - |i|_steady;
  ``stray_above_<case>``: SPH markers above i_c farther than one support from every
  steady cell above i_c (``assessment.gradient_field``);
- ``sheet_pile_ratio_sph``, ``sheet_pile_ratio_steady``: Case 2 / Case 1 exit-zone
  mean |i| of each solver.
Judged at ``judged_dx`` (10 mm; ``cases.run_case``); at other d
reported.
"""

from __future__ import annotations

from pathlib import Path

from porisph_jax import job
from porisph_jax.config import load_config


def _metrics(summary: dict, tag: str) -> dict:
    piping, basins = summary["piping"], summary["basins"]
    names = [k for k in basins if isinstance(basins[k], dict)]
    zone = piping["exit_zone"]
    return {
        f"level_error_{tag}": job.basin_level_error(basins),
        f"level_max_deviation_{tag}": max(basins[n]["window_max_deviation"] for n in names),
        f"gauge_rms_{tag}": piping["gauges"]["rms"],
        f"gauge_max_{tag}": piping["gauges"]["max"],
        f"gauge_window_std_max_{tag}": piping["gauges"]["window_std_max"],
        f"exit_mean_sph_{tag}": zone["sph"]["mean_abs"],
        f"exit_mean_steady_{tag}": zone["steady"]["mean_abs"],
        f"exit_ratio_error_{tag}": abs(zone["mean_abs_ratio"] - 1.0),
        f"gradient_rms_{tag}": piping["gradient_field"]["rms"],
        f"stray_above_{tag}": piping["gradient_field"]["stray_above"],
    }


def run(cfg, dx=None, progress=True, out_root: str | Path = "runs/validate_caisson") -> dict:
    val = cfg.validation
    cfg1 = job.with_resolution(cfg, dx)
    cfg2 = job.with_resolution(load_config(Path(cfg.source).with_name(val["case2"])), dx)
    if cfg2.scene.dtype != cfg1.scene.dtype:
        cfg2 = cfg2.override(
            {"scene.dtype": cfg1.scene.dtype, "numerics.cg_rtol": cfg1.numerics.cg_rtol}
        )
    job.enable_dtype(cfg1)
    summaries = {}
    folder = Path(out_root) / f"dx{cfg1.scene.dx:g}"
    for tag, c in (("case1", cfg1), ("case2", cfg2)):
        summaries[tag] = job.run_config(c, folder / c.scene.name, progress=progress)
    metrics = {}
    for tag, s in summaries.items():
        metrics.update(_metrics(s, tag))
    for solver in ("sph", "steady"):
        metrics[f"sheet_pile_ratio_{solver}"] = (
            metrics[f"exit_mean_{solver}_case2"] / metrics[f"exit_mean_{solver}_case1"]
        )
    thresholds = {}
    for tag in ("case1", "case2"):
        thresholds[f"level_error_{tag}"] = val["level_error_max"]
        thresholds[f"gauge_rms_{tag}"] = val["gauge_rms_max"]
        thresholds[f"gauge_max_{tag}"] = val["gauge_max_max"]
        thresholds[f"exit_ratio_error_{tag}"] = val["exit_ratio_error_max"]
        thresholds[f"gradient_rms_{tag}"] = val["gradient_rms_max"]
        thresholds[f"stray_above_{tag}"] = val["stray_above_max"]
    for solver in ("sph", "steady"):
        thresholds[f"sheet_pile_ratio_{solver}"] = val["sheet_pile_ratio_max"]
    checks = {k: metrics[k] <= v for k, v in thresholds.items()}
    s1, s2 = summaries["case1"], summaries["case2"]
    return {
        "case": "caisson",
        "dim": 2,
        "dx": cfg1.scene.dx,
        "dt": cfg1.scene.dt,
        "dtype": cfg1.scene.dtype,
        "scheme": cfg1.numerics.scheme,
        "n_particles": s1["n_particles"],
        "n_fluid": s1["n_fluid"],
        "steps": s1["solver"]["steps"],
        "wall_s": s1["wall_s"],
        "compile_s": s1["compile_s"],
        "metrics": metrics,
        "thresholds": thresholds,
        "checks": checks,
        "passed": bool(all(checks.values())) if checks else None,
        "solver": s1["solver"],
        "case2": {
            "n_particles": s2["n_particles"],
            "steps": s2["solver"]["steps"],
            "wall_s": s2["wall_s"],
            "compile_s": s2["compile_s"],
            "solver": s2["solver"],
        },
        "summaries": {
            k: str(Path(out_root) / v["scene"] / "summary.json") for k, v in summaries.items()
        },
    }
