"""Bundled validation cases: ``porisph validate CASE``.

Each case is a TOML config in this folder (its acceptance thresholds sit in its
``[validation]`` table, next to a comment saying where they come from) and a Python
function that runs it, compares with its reference and returns the result record:
``case, dx, n_particles, steps, wall_s, compile_s, metrics{...}, thresholds{...},
passed``. ``wall_s`` excludes compilation, which ``compile_s`` reports. A case is
judged at one resolution, :func:`judged_dx` (``judged_dx`` in its ``[validation]``
table, else its ``scene.dx``); :func:`run_case` runs it there unless told another d,
where ``passed`` is None (not judged) and ``checks`` is empty.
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
    "caisson3d": "porisph_jax.cases.caisson3d",
}
CONFIGS = {  # cases whose config is a user config (configs/)
    "caisson": "caisson_case1.toml",
    "caisson3d": "caisson3d_case1.toml",
}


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


def in_dtype(cfg, dtype: str | None):
    """The config in another float type; float32 raises cg_rtol to what it reaches
    (``job.reachable_cg_rtol``)."""
    if dtype is None or dtype == cfg.scene.dtype:
        return cfg
    from porisph_jax import job

    return job.reachable_cg_rtol(cfg.override({"scene.dtype": dtype}))


def judged_dx(name: str) -> float:
    """The particle spacing d [m] at which a case's ``[validation]`` thresholds are judged:
    its ``judged_dx``, else its ``scene.dx``."""
    cfg = load_case(name)
    return float(cfg.validation.get("judged_dx", cfg.scene.dx))


def is_judged(dx: float | None, judged: float) -> bool:
    """Whether a run at ``dx`` (None: the judged d) is judged."""
    return dx is None or abs(float(dx) - judged) <= 1e-9 * judged


def run_case(
    name: str, dx: float | None = None, progress: bool = True, dtype: str | None = None
) -> dict:
    """Run a bundled case at its judged d, or at ``dx`` (not judged elsewhere), optionally
    in another float type; its result record, with ``judged_dx``."""
    import importlib

    module = importlib.import_module(CASES[name])
    cfg, judged = load_case(name), judged_dx(name)
    at = judged if dx is None and abs(judged - cfg.scene.dx) > 1e-9 * judged else dx
    res = module.run(in_dtype(cfg, dtype), dx=at, progress=progress)
    res["judged_dx"] = judged
    if not is_judged(dx, judged):
        res["checks"], res["passed"] = {}, None
    return res


def record_seconds(rec: dict) -> float:
    """Run time of a result record [s]: its wall + compile time, with the caisson's Case 2
    (``case2``) and the 2D runs a 3D case compares with (``runs_2d``)."""
    total = rec["wall_s"] + rec["compile_s"]
    parts = [rec["case2"]] if "case2" in rec else []
    parts += list(rec.get("runs_2d", {}).values())
    for part in parts:
        total += part["wall_s"] + part["compile_s"]
    return float(total)


def expected_seconds(results: str | Path) -> dict:
    """Per case, the run time [s] of its record in ``results`` (``porisph validate --json``
    files) at its judged d and its config's dtype; a case without one is left out."""
    import json

    out = {}
    for path in sorted(Path(results).glob("*.json")):
        rec = json.loads(path.read_text())
        name = rec.get("case") if isinstance(rec, dict) else None
        if name not in CASES or "wall_s" not in rec or name in out:
            continue
        same_dtype = rec.get("dtype") == load_case(name).scene.dtype
        if same_dtype and is_judged(rec["dx"], judged_dx(name)):
            out[name] = record_seconds(rec)
    return out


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
        "scheme": cfg.numerics.scheme,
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
