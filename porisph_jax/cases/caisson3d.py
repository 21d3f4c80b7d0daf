"""Case `caisson3d`: the caisson breakwater across a channel (configs/caisson3d_case1.toml,
caisson3d_case2.toml: the 2D sections extruded over y = 0..W with slip side walls),
against the steady Darcy-Forchheimer solver (``porisph_jax.seepage``) and the 2D SPH.

Each 3D case runs as the main job does (``job.run_config``: basins, the [piping] gauges
on the mid-plane, the assessment), with ``[[probe]]`` s at every gauge's (x, z) on each
plane y of ``width_probe_y`` (:func:`with_width_probes`); each case's 2D file
(``case1_2d``, ``case2_2d``) runs at the same d; all into
``runs/validate_caisson3d/dx<d>/<name>``. Metrics, per case (``<tag>`` = case1, case2):

- ``gauge_rms_steady_<tag>`` (judged), ``gauge_max_steady_<tag>``: the mid-plane gauge
  heads (window means) against the steady solver's [m];
- ``gauge_rms_2d_<tag>`` (judged), ``gauge_max_2d_<tag>``: against the 2D SPH run's [m];
- ``width_variation_<tag>`` (judged): the largest range across the probe planes of a
  gauge's window-mean head [m] (:func:`width_variation`);
- reported: ``level_error_<tag>`` (the basins' window-mean levels against their
  targets [m]), ``gauge_window_std_max_<tag>`` [m], ``exit_mean_sph_<tag>``,
  ``exit_mean_steady_<tag>``, ``exit_mean_2d_<tag>`` (exit-zone mean |i|, the 3D norm
  in 3D), ``exit_ratio_error_<tag>`` (|3D SPH / steady - 1|), ``gradient_rms_<tag>``;
- ``sheet_pile_ratio_sph`` (judged): Case 2 / Case 1 exit-zone mean |i| of the 3D SPH;
  ``sheet_pile_ratio_steady``, ``sheet_pile_ratio_2d`` reported.

Judged at ``judged_dx`` (20 mm; ``cases.run_case``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from porisph_jax import job, outputs
from porisph_jax.config import SceneConfig, load_config

TAGS = ("case1", "case2")


def probe_name(gauge: int, plane: int) -> str:
    """The [[probe]] name of gauge ``gauge`` on probe plane ``plane``."""
    return f"w{gauge:02d}_{plane}"


def with_width_probes(cfg: SceneConfig, ys) -> SceneConfig:
    """``cfg`` with a [[probe]] at every [piping] gauge's (x, z) on each plane y of ``ys``
    [m] (named :func:`probe_name`), after the probes it has."""
    probes = [{"name": q.name, "point": list(q.point)} for q in cfg.probe]
    for g, (x, _, z) in enumerate(cfg.piping.gauges):
        for j, y in enumerate(ys):
            probes.append({"name": probe_name(g, j), "point": [x, float(y), z]})
    return cfg.override({"probe": probes})


def window_heads(path: str | Path, names, start: float) -> np.ndarray:
    """(len(names),) the window means (rows with t >= ``start`` [s]) of the named probes'
    heads [m] in a probes.csv (``outputs``). Raises ValueError when no row is in the
    window."""
    path = Path(path)
    header = path.read_text().splitlines()[0].split(",")
    rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    keep = rows[:, header.index("t")] >= start - 1e-9
    if not keep.any():
        raise ValueError(f"{path}: no row at t >= {start:g} s")
    cols = [header.index(f"{n}_head") for n in names]
    return rows[keep][:, cols].mean(axis=0)


def width_variation(heads) -> np.ndarray:
    """(G,) the range max - min across y of each gauge's heads ``heads`` (G, Y) [m]."""
    h = np.asarray(heads, float)
    return h.max(axis=1) - h.min(axis=1)


def _rms_max(a, b) -> tuple[float, float]:
    diff = np.asarray(a, float) - np.asarray(b, float)
    return float(np.sqrt(np.mean(diff**2))), float(np.max(np.abs(diff)))


def case_metrics(tag: str, deep: dict, flat: dict, across) -> dict:
    """The metrics of one case (module doc) from the 3D run's summary ``deep``, the 2D
    run's ``flat`` and the window-mean heads ``across`` (G, Y) on the probe planes."""
    piping, zone = deep["piping"], deep["piping"]["exit_zone"]
    sph = piping["gauges"]["sph"]
    rms_2d, max_2d = _rms_max(sph, flat["piping"]["gauges"]["sph"])
    return {
        f"gauge_rms_steady_{tag}": piping["gauges"]["rms"],
        f"gauge_max_steady_{tag}": piping["gauges"]["max"],
        f"gauge_rms_2d_{tag}": rms_2d,
        f"gauge_max_2d_{tag}": max_2d,
        f"width_variation_{tag}": float(np.max(width_variation(across))),
        f"level_error_{tag}": job.basin_level_error(deep["basins"]),
        f"gauge_window_std_max_{tag}": piping["gauges"]["window_std_max"],
        f"exit_mean_sph_{tag}": zone["sph"]["mean_abs"],
        f"exit_mean_steady_{tag}": zone["steady"]["mean_abs"],
        f"exit_mean_2d_{tag}": flat["piping"]["exit_zone"]["sph"]["mean_abs"],
        f"exit_ratio_error_{tag}": abs(zone["mean_abs_ratio"] - 1.0),
        f"gradient_rms_{tag}": piping["gradient_field"]["rms"],
    }


def thresholds(val: dict) -> dict:
    """The judged metrics' bounds from the [validation] table."""
    out = {}
    for tag in TAGS:
        out[f"gauge_rms_steady_{tag}"] = val["gauge_rms_steady_max"]
        out[f"gauge_rms_2d_{tag}"] = val["gauge_rms_2d_max"]
        out[f"width_variation_{tag}"] = val["width_variation_max"]
    out["sheet_pile_ratio_sph"] = val["sheet_pile_ratio_max"]
    return out


def _same_dtype(cfg: SceneConfig, like: SceneConfig) -> SceneConfig:
    if cfg.scene.dtype == like.scene.dtype:
        return cfg
    return cfg.override(
        {"scene.dtype": like.scene.dtype, "numerics.cg_rtol": like.numerics.cg_rtol}
    )


def _counts(summary: dict) -> dict:
    return {
        "n_particles": summary["n_particles"],
        "n_fluid": summary["n_fluid"],
        "n_markers": summary["piping"]["gradient_field"]["markers"],
    }


def _timing(summary: dict) -> dict:
    return {
        **_counts(summary),
        "steps": summary["solver"]["steps"],
        "wall_s": summary["wall_s"],
        "compile_s": summary["compile_s"],
        "step_ms": summary["solver"]["step_ms"],
    }


def run(cfg, dx=None, progress=True, out_root: str | Path = "runs/validate_caisson3d") -> dict:
    val = cfg.validation
    here = Path(cfg.source)
    ys = [float(y) for y in val["width_probe_y"]]
    deep = {"case1": job.with_resolution(cfg, dx)}
    deep["case2"] = _same_dtype(
        job.with_resolution(load_config(here.with_name(val["case2"])), dx), deep["case1"]
    )
    flat = {
        tag: _same_dtype(
            job.with_resolution(load_config(here.with_name(val[f"{tag}_2d"])), dx), deep["case1"]
        )
        for tag in TAGS
    }
    job.enable_dtype(deep["case1"])
    folder = Path(out_root) / f"dx{deep['case1'].scene.dx:g}"
    summaries, summaries_2d, metrics = {}, {}, {}
    for tag in TAGS:
        c3 = with_width_probes(deep[tag], ys)
        s3 = job.run_config(c3, folder / c3.scene.name, progress=progress)
        s2 = job.run_config(flat[tag], folder / flat[tag].scene.name, progress=progress)
        names = [probe_name(g, j) for g in range(len(c3.piping.gauges)) for j in range(len(ys))]
        heads = window_heads(
            folder / c3.scene.name / outputs.PROBES_FILE, names, c3.piping.average_from
        )
        across = heads.reshape(len(c3.piping.gauges), len(ys))
        metrics.update(case_metrics(tag, s3, s2, across))
        metrics[f"width_heads_{tag}"] = across.tolist()
        summaries[tag], summaries_2d[tag] = s3, s2
    for solver in ("sph", "steady", "2d"):
        metrics[f"sheet_pile_ratio_{solver}"] = (
            metrics[f"exit_mean_{solver}_case2"] / metrics[f"exit_mean_{solver}_case1"]
        )
    bounds = thresholds(val)
    checks = {k: bool(metrics[k] <= v) for k, v in bounds.items()}
    s1, s2 = summaries["case1"], summaries["case2"]
    c1 = deep["case1"]
    return {
        "case": "caisson3d",
        "dim": 3,
        "dx": c1.scene.dx,
        "dt": c1.scene.dt,
        "dtype": c1.scene.dtype,
        "scheme": c1.numerics.scheme,
        "width": c1.wall[0].max[1] - c1.wall[0].min[1],
        "width_probe_y": ys,
        "n_particles": s1["n_particles"],
        "n_fluid": s1["n_fluid"],
        "n_markers": _counts(s1)["n_markers"],
        "steps": s1["solver"]["steps"],
        "wall_s": s1["wall_s"],
        "compile_s": s1["compile_s"],
        "metrics": metrics,
        "thresholds": bounds,
        "checks": checks,
        "passed": bool(all(checks.values())) if checks else None,
        "solver": s1["solver"],
        "case2": {**_timing(s2), "solver": s2["solver"]},
        "runs_2d": {tag: _timing(s) for tag, s in summaries_2d.items()},
        "summaries": {
            tag: str(folder / s["scene"] / "summary.json")
            for tag, s in {**summaries, **{f"{k}_2d": v for k, v in summaries_2d.items()}}.items()
        },
    }
