"""Scenes nobody tuned the scheme for, run on the defaults and compared with a reference.

    python benchmarks/untuned_scenes.py [--json benchmarks/results/untuned_scenes.json]

* ``coarse_column``: the porous column (``porous_column``) with another material, eps0 =
  0.35 and D50 = 5 mm. Reference: volume and hydrostatics. The pores take 0.2 x 0.4 x
  0.35 = 0.028 m^2 of the 0.1 m^2 of water, so the water top and the piezometric head
  (datum at the floor) are 0.4 + 0.072 / 0.2 = 0.76 m.
* ``dam_break_on_step``: a 0.3 x 0.4 m water column released in a 1.6 m tank onto a
  porous step (eps0 = 0.45, D50 = 10 mm, 0.4 m long, 0.1 m high, 0.8 m from the gate),
  to 2 s. Reference: volume (the water volume from the SPH density, ``step.water_volume``,
  within 1 %) and the at-rest head 2 s on is not judged (the water still sloshes).
* ``caisson_dh0.05``: the caisson's Case 1 with the sea at 0.515 m (a level difference of
  0.05 m instead of 0.1 m) at d = 20 mm to 3 s. Reference: the steady Darcy-Forchheimer
  solver on the same section (gauges RMS, exit-zone mean |i|).
* ``tall_tank``: the hydrostatic tank (``hydrostatic``) with its walls 0.2 m above the
  water (0.7 m high, as most scenes' tanks are), to 2 s. Reference: the analytic
  hydrostatic pressure, with the case's own bounds.

Each row reports the run's warnings (none is expected), its metrics, and wall time.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import jax

from porisph_jax import cases, io, job
from porisph_jax.cases import hydrostatic, porous_column
from porisph_jax.config import load_config, parse_config


def _row(res: dict) -> dict:
    """The fields of a validation record that a scene's row keeps."""
    keys = ("metrics", "thresholds", "checks", "passed", "wall_s", "n_particles")
    return {k: res[k] for k in keys}


def coarse_column():
    cfg = cases.load_case("porous_column").override(
        {
            "porous[0].eps0": 0.35,
            "porous[0].d50": 0.005,
            "validation.water_top": 0.76,
            "validation.head": 0.76,
            "validation.thesis": False,
        }
    )
    return _row(porous_column.run(cfg, progress=False))


DAM_BREAK_ON_STEP = {
    "scene": {"name": "dam_break_on_step", "dim": 2, "dx": 0.01, "t_end": 2.0, "dt": 5e-4},
    "numerics": {"adaptive_dt": True, "cg_rtol": 1e-6},
    "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.3, 0.4]}],
    "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [1.6, 0.6], "condition": "no-slip"}],
    "porous": [
        {"shape": "box", "min": [0.8, 0.0], "max": [1.2, 0.1], "eps0": 0.45, "d50": 0.01}
    ],
}


def dam_break_on_step():
    from porisph_jax import simulate, timestep
    from porisph_jax.scene import build_scene

    cfg = parse_config(DAM_BREAK_ON_STEP)
    job.enable_dtype(cfg)
    scene = build_scene(cfg)
    result = simulate.run(
        scene,
        cfg.scene.t_end,
        chunk_steps=job.chunk_steps(cfg),
        progress=False,
        dt_control=timestep.dt_control(cfg),
    )
    st = job.stats_summary(result, scene)
    drift = st["volume_drift"]
    return {
        "metrics": {
            "volume_drift": drift,
            "density_error_max": st["density_error_max"],
            "max_speed": st["max_speed"],
            "cfl_max": st["cfl_max"],
            "left_domain": int(len(result.outside_ids)),
        },
        "thresholds": {"volume_drift": 0.01},
        "checks": {"volume_drift": drift <= 0.01},
        "passed": bool(drift <= 0.01),
        "wall_s": result.wall_s,
        "n_particles": scene.facts.n_particles,
    }


def caisson_dh():
    cfg = load_config(cases.config_path("caisson"))
    cfg = cfg.override(
        {
            "basin[0].level": 0.515,
            "fluid[0].vertices": [
                [-1.2, 0.0], [1.4, 0.0], [1.4, 0.465], [0.185, 0.465], [0.185, 0.43],
                [0.0, 0.43], [0.0, 0.515], [-1.2, 0.515],
            ],
        }
    )  # fmt: skip
    out = Path("runs/untuned/caisson_dh0.05")
    summary = job.run_config(cfg, out, progress=False)
    piping = summary["piping"]
    zone = piping["exit_zone"]
    metrics = {
        "gauge_rms": piping["gauges"]["rms"],
        "gauge_max": piping["gauges"]["max"],
        "gauge_window_std_max": piping["gauges"]["window_std_max"],
        "exit_mean_sph": zone["sph"]["mean_abs"],
        "exit_mean_steady": zone["steady"]["mean_abs"],
        "exit_ratio_error": abs(zone["mean_abs_ratio"] - 1.0),
        "gradient_rms": piping["gradient_field"]["rms"],
        "stray_above": piping["gradient_field"]["stray_above"],
    }
    thresholds = {"gauge_rms": 5e-3, "exit_ratio_error": 0.25}
    checks = {k: metrics[k] <= v for k, v in thresholds.items()}
    return {
        "metrics": metrics,
        "thresholds": thresholds,
        "checks": checks,
        "passed": all(checks.values()),
        "wall_s": summary["wall_s"],
        "n_particles": summary["n_particles"],
    }


def tall_tank():
    cfg = cases.load_case("hydrostatic").override({"wall[0].max": [1.0, 0.7]})
    return _row(hydrostatic.run(cfg, progress=False))


SCENES = {
    "coarse_column": coarse_column,
    "tall_tank": tall_tank,
    "dam_break_on_step": dam_break_on_step,
    "caisson_dh0.05": caisson_dh,
}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("scenes", nargs="*", default=list(SCENES))
    ap.add_argument("--json", default="benchmarks/results/untuned_scenes.json")
    args = ap.parse_args()
    jax.config.update("jax_enable_x64", True)
    rows = {}
    for name in args.scenes:
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                row = SCENES[name]()
            except Exception as err:  # a blow-up is a result here, recorded as such
                row = {"passed": False, "error": f"{type(err).__name__}: {err}"}
        row["warnings"] = [str(w.message) for w in caught]
        row["total_s"] = time.perf_counter() - t0
        rows[name] = row
        print(name, row.get("passed"), row.get("metrics", row.get("error")), flush=True)
    io.write_json(args.json, io.jsonable({"scheme": "porisph (defaults)", "scenes": rows}))


if __name__ == "__main__":
    main()
