"""Bundled validation cases: ``porisph validate CASE``.

Each case is a TOML config in this folder (its acceptance thresholds sit in its
``[validation]`` table, next to a comment saying where they come from) and a Python
function that runs it, compares with its reference and returns the result record:
``case, dx, n_particles, steps, wall_s, compile_s, metrics{...}, thresholds{...},
passed`` (None when the case judges nothing at this d or dtype). ``wall_s`` excludes
compilation, which ``compile_s`` reports.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path

from porisph_jax.config import load_config

CASES = {
    "hydrostatic": "porisph_jax.cases.hydrostatic",
    "hydrostatic_3d": "porisph_jax.cases.hydrostatic",
    "dam_break": "porisph_jax.cases.dam_break",
    "forchheimer_column": "porisph_jax.cases.forchheimer_column",
    "porous_column": "porisph_jax.cases.porous_column",
    "water_clock": "porisph_jax.cases.water_clock",
    "liu1999": "porisph_jax.cases.liu1999",
    "robustness": "porisph_jax.cases.robustness",
    "thin_wall_partition": "porisph_jax.cases.thin_wall",
    "thin_wall_gap": "porisph_jax.cases.thin_wall",
    "thin_wall_3d": "porisph_jax.cases.thin_wall",
    "sheet_pile_column": "porisph_jax.cases.porous_column",
    "porous_block_at_rest": "porisph_jax.cases.porous_column",
    "caisson": "porisph_jax.cases.caisson",
}
CONFIGS = {"caisson": "caisson_case1.toml"}  # cases whose config is a user config (configs/)


def config_path(name: str) -> Path:
    """Path of a bundled case config."""
    if name not in CASES:
        raise KeyError(f"unknown validation case '{name}'; known cases: {', '.join(CASES)}")
    if name in CONFIGS:
        return Path(str(resources.files("porisph_jax").joinpath("configs", CONFIGS[name])))
    return Path(str(resources.files(__package__).joinpath(f"{name}.toml")))


def load_case(name: str):
    return load_config(config_path(name))


def reference_root() -> Path:
    """The measured-data folder: $PORISPH_REFERENCE, else ../shared/reference of the repo.

    Raises FileNotFoundError naming both places when neither exists.
    """
    env = os.environ.get("PORISPH_REFERENCE")
    candidates = [Path(env)] if env else []
    here = Path(__file__).resolve()
    candidates += [p / "shared" / "reference" for p in here.parents]
    candidates += [Path.cwd().parent / "shared" / "reference", Path.cwd() / "shared" / "reference"]
    for c in candidates:
        if c.is_dir():
            return c
    raise FileNotFoundError(
        "reference data not found: set PORISPH_REFERENCE to the folder holding "
        "dam_break/ and liu1999_porous_dam_break/ (the project's shared/reference)"
    )


F32_CG_RTOL = 1.0e-5  # the tightest CG tolerance float32 reaches reliably


def in_dtype(cfg, dtype: str | None):
    """The config in another float type; float32 loosens cg_rtol to ``F32_CG_RTOL``
    (a float32 residual stalls near 1e-6 of |b|, and CG would run to its cap)."""
    if dtype is None or dtype == cfg.scene.dtype:
        return cfg
    changes = {"scene.dtype": dtype}
    if dtype == "float32":
        changes["numerics.cg_rtol"] = max(cfg.numerics.cg_rtol, F32_CG_RTOL)
    return cfg.override(changes)


def run_case(
    name: str, dx: float | None = None, progress: bool = True, dtype: str | None = None
) -> dict:
    """Run a bundled case (optionally at another d or float type); its result record."""
    import importlib

    module = importlib.import_module(CASES[name])
    return module.run(in_dtype(load_case(name), dtype), dx=dx, progress=progress)


def simulate_case(cfg, scene, probe, progress: bool):
    """Run a case's scene to its t_end with its chunking, calling ``probe`` per chunk."""
    from porisph_jax import job, simulate, timestep

    return simulate.run(
        scene,
        cfg.scene.t_end,
        chunk_steps=job.chunk_steps(cfg),
        observers=(probe,),
        progress=progress,
        dt_control=timestep.dt_control(cfg) if cfg.numerics.adaptive_dt else None,
    )


def record(cfg, scene, result, metrics: dict, thresholds: dict, checks: dict, solver: dict) -> dict:
    """The JSON record of a validation run."""
    return {
        "case": cfg.scene.name,
        "dim": cfg.scene.dim,
        "dx": cfg.scene.dx,
        "dt": cfg.scene.dt,
        "dtype": cfg.scene.dtype,
        "n_particles": scene.facts.n_particles,
        "n_fluid": scene.facts.n_fluid,
        "steps": result.steps,
        "wall_s": result.wall_s,
        "compile_s": result.compile_s,
        "metrics": metrics,
        "thresholds": thresholds,
        "checks": checks,
        "passed": bool(all(checks.values())) if checks else None,  # None: nothing judged
        "solver": solver,
    }
