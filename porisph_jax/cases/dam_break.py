"""Case `dam_break`: Koshizuka & Oka (1996) surge front.

The front is the largest x of the fluid particles within 3 d of the floor (the surge
tip along the floor, as the experiment's front is read), sampled every output interval.
``front_rms``: RMS over the reference points with T = t sqrt(2 g / L) <= 3 of
(x_SPH(t) - x_ref(t)) / L, x_SPH linearly interpolated at the reference times;
``volume_drift``: |V_end - V_0| / V_0 of the particle-count volume sum(m / rho_hat).
"""

from __future__ import annotations

import numpy as np

from porisph_jax import job
from porisph_jax.cases import record, reference_root, simulate_case
from porisph_jax.scene import build_scene


def load_reference(rel: str) -> np.ndarray:
    """(n, 2) array of t [s], front [m] (lines that are not two numbers are skipped)."""
    rows = []
    for line in (reference_root() / rel).read_text().splitlines():
        parts = line.split()
        try:
            rows.append((float(parts[0]), float(parts[1])))
        except (ValueError, IndexError):
            continue
    return np.asarray(rows)


def front_position(x: np.ndarray, dx: float, floor: float = 0.0) -> float:
    near_floor = x[:, -1] < floor + 3.0 * dx
    return float(np.max(x[near_floor, 0])) if near_floor.any() else float("nan")


def run(cfg, dx=None, progress=True) -> dict:
    cfg = job.with_resolution(cfg, dx)
    job.enable_dtype(cfg)
    val = cfg.validation
    width = float(val["column_width"])
    g = float(np.linalg.norm(cfg.physics.gravity))
    ref = load_reference(val["reference"])
    scene = build_scene(cfg)
    nf = scene.facts.n_fluid
    samples = []

    def probe(particles, stats):
        samples.append(
            (float(particles.t), front_position(np.asarray(particles.x[:nf]), cfg.scene.dx))
        )

    result = simulate_case(cfg, scene, probe, progress)
    t_sph, x_sph = np.asarray(samples).T
    scale = np.sqrt(2.0 * g / width)
    keep = (ref[:, 0] * scale <= float(val["T_max"])) & (ref[:, 0] <= t_sph[-1])
    err = np.interp(ref[keep, 0], t_sph, x_sph) - ref[keep, 1]
    vol = result.stats["volume"]
    metrics = {
        "front_rms": float(np.sqrt(np.mean(err**2)) / width),
        "front_max_error": float(np.max(np.abs(err)) / width),
        "volume_drift": float(abs(vol[-1] - vol[0]) / vol[0]),
        "n_reference_points": int(keep.sum()),
    }
    thresholds = {"front_rms": val["front_rms_max"], "volume_drift": val["volume_drift_max"]}
    checks = {k: metrics[k] <= thresholds[k] for k in thresholds}
    out = record(cfg, scene, result, metrics, thresholds, checks, job.stats_summary(result, scene))
    out["front_history"] = {"t": t_sph.tolist(), "x": x_sph.tolist()}
    return out
