"""Case `robustness`: stiff and extreme scenes must stay sound (no reference solution).

Each variant (``[validation] variants``: name, base case, changed keys) runs its base
case's scene with the keys changed. Per variant:
- ``completed``: 1 if the run reached t_end (no non-finite value, no CFL stop), else 0
  (the error message is kept in the record);
- ``volume_drift``: |V_end - V_0| / V_0 of sum(m / rho_w) inside the domain;
- ``div_dt``: the worst step's max |div U| times dt (``worst_div_step`` names it);
- ``cg_converged``: 1 if every step's CG reached its tolerance within its iteration cap
  (``worst_cg_step``: the step with the most iterations).
"""

from __future__ import annotations

import numpy as np

from porisph_jax import job
from porisph_jax.cases import in_dtype, load_case, record, simulate_case
from porisph_jax.scene import build_scene
from porisph_jax.simulate import SimulationError


def run_variant(cfg, progress: bool) -> tuple[dict, object, object]:
    scene = build_scene(cfg)
    try:
        result = simulate_case(cfg, scene, lambda p, s: None, progress)
    except SimulationError as err:
        return {"completed": 0.0, "error": str(err)}, scene, None
    st = result.stats
    # the step of each step (adaptive runs change it): cfl = max_speed dt / hk
    moving = st["max_speed"] > 0
    speed = np.where(moving, st["max_speed"], 1.0)
    dts = np.where(moving, st["cfl"] * scene.facts.h / speed, cfg.scene.dt)
    div_dt = st["max_div"] * dts
    vol = st["volume"]
    converged = (st["cg_residual"] <= float(cfg.numerics.cg_rtol) * (1 + 1e-9)) & (
        st["cg_iters"] < scene.facts.cg_maxiter
    )
    metrics = {
        "completed": 1.0,
        "volume_drift": float(abs(vol[-1] - vol[0]) / vol[0]),
        "div_dt": float(np.max(div_dt)),
        "worst_div_step": int(np.argmax(div_dt)) + 1,
        "cg_converged": float(np.all(converged)),
        "worst_cg_step": int(np.argmax(st["cg_iters"])) + 1,
        "cg_iters_max": int(np.max(st["cg_iters"])),
        "steps": int(result.steps),
        "wall_s": float(result.wall_s),
        "n_particles": int(scene.facts.n_particles),
    }
    return metrics, scene, result


def run(cfg, dx=None, progress=True) -> dict:
    val = cfg.validation
    variants, runs = {}, []
    for name, base, changes in val["variants"]:
        base_cfg = in_dtype(load_case(base), cfg.scene.dtype)
        vcfg = job.with_resolution(base_cfg.override(dict(changes)), dx)
        job.enable_dtype(vcfg)
        metrics, scene, result = run_variant(vcfg, progress)
        variants[name] = metrics
        runs.append((scene, result))
    metrics, thresholds, checks = {}, {}, {}
    for name, m in variants.items():
        ok = m["completed"] == 1.0
        metrics[f"completed_{name}"] = m["completed"]
        checks[f"completed_{name}"] = ok
        if ok:
            for key, limit in (
                ("volume_drift", val["volume_drift_max"]),
                ("div_dt", val["div_dt_max"]),
            ):
                metrics[f"{key}_{name}"] = m[key]
                thresholds[f"{key}_{name}"] = limit
                checks[f"{key}_{name}"] = m[key] <= limit
            metrics[f"cg_converged_{name}"] = m["cg_converged"]
            checks[f"cg_converged_{name}"] = m["cg_converged"] == 1.0
    done = [(s, r) for s, r in runs if r is not None]
    scene, result = done[0] if done else runs[0]
    out = record(
        cfg,
        scene,
        result or _Empty(),
        metrics,
        thresholds,
        checks,
        job.stats_summary(result, scene) if result is not None else {},
    )
    out["variants"] = variants
    out["wall_s"] = float(sum(m.get("wall_s", 0.0) for m in variants.values()))
    return out


class _Empty:
    """Stands in for a run result when no variant completed."""

    steps, wall_s, compile_s = 0, 0.0, 0.0
