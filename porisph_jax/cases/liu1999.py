"""Case `liu1999`: porous dam break against the measured free surface (Liu et al. 1999).

The SPH free-surface elevation eta(x): the fluid particles are binned in x by columns
of width d; in each column eta is the height of the highest particle plus half the
local particle spacing (d outside the porous block, d / eps0^(1/D) inside it, the
spacing at which water fills the pores), 0 in a column without fluid. eta_SPH is
linearly interpolated from the column centres to the measured x positions.
``eta_rms_t<T>``: RMS over the measured points of eta_SPH - eta_measured [m] at each
compared time T; ``eta_rms``: the largest of those with T >= ``judged_from`` (judged only
at d = 5 mm: ``judged_dx``; at other d reported); ``volume_drift`` of
sum(m / rho_w). Each time is compared with the output frame nearest it (its offset is
recorded; 0 where the time step divides it). The experiment's gate took ~0.1 s to open,
which the model (an instantaneous release) does not represent: early profiles lag
(reference README).
"""

from __future__ import annotations

import numpy as np

from porisph_jax import job
from porisph_jax.cases import record, reference_root, simulate_case
from porisph_jax.scene import build_scene, porous_spacing


def load_profile(folder: str, t: float) -> np.ndarray:
    """(n, 2) measured x [m], eta [m] at time t."""
    return np.loadtxt(reference_root() / folder / f"t_{t:.1f}s.dat")


def eta_profile(x: np.ndarray, cfg) -> tuple[np.ndarray, np.ndarray]:
    """Column centres and eta of the SPH particles ``x`` (module docstring)."""
    d, dim = cfg.scene.dx, cfg.scene.dim
    wall = cfg.wall[0]
    lo, hi = float(wall.min[0]), float(wall.max[0])
    n = int(round((hi - lo) / d))
    centres = lo + (np.arange(n) + 0.5) * d
    col = np.clip(np.floor((x[:, 0] - lo) / d).astype(int), 0, n - 1)
    top = np.full(n, -np.inf)
    np.maximum.at(top, col, x[:, -1])
    half = np.full(n, 0.5 * d)
    for m in cfg.porous:
        inside = (centres >= m.min[0]) & (centres <= m.max[0])
        half[inside] = 0.5 * porous_spacing(m.eps0, d, dim)
    return centres, np.where(np.isfinite(top), top + half, 0.0)


def run(cfg, dx=None, progress=True) -> dict:
    cfg = job.with_resolution(cfg, dx)
    job.enable_dtype(cfg)
    val = cfg.validation
    times = [float(t) for t in val["times"]]
    scene = build_scene(cfg)
    nf = scene.facts.n_fluid
    frames, offsets = {}, {}

    def probe(particles, stats):  # the frame nearest each compared time
        t = float(particles.t)
        for tc in times:
            if abs(t - tc) < offsets.get(tc, 0.5 * cfg.scene.output_every + 1e-9):
                frames[tc] = eta_profile(np.asarray(particles.x[:nf]), cfg)
                offsets[tc] = abs(t - tc)

    result = simulate_case(cfg, scene, probe, progress)
    metrics, profiles = {}, {}
    for tc in times:
        ref = load_profile(val["reference"], tc)
        centres, eta = frames[tc]
        diff = np.interp(ref[:, 0], centres, eta) - ref[:, 1]
        metrics[f"eta_rms_t{tc:.1f}"] = float(np.sqrt(np.mean(diff**2)))
        profiles[f"{tc:.1f}"] = {
            "x": centres.tolist(),
            "eta": eta.tolist(),
            "time_offset": offsets[tc],
        }
    judged = [metrics[f"eta_rms_t{tc:.1f}"] for tc in times if tc >= float(val["judged_from"])]
    metrics["eta_rms"] = float(max(judged))
    volume = result.stats["volume"]
    metrics["volume_drift"] = float(abs(volume[-1] - volume[0]) / volume[0])
    thresholds = {"eta_rms": val["eta_rms_max"]}
    checks = {"eta_rms": metrics["eta_rms"] <= thresholds["eta_rms"]}
    out = record(cfg, scene, result, metrics, thresholds, checks, job.stats_summary(result, scene))
    out["profiles"] = profiles
    return out
