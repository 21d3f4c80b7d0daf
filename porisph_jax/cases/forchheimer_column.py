"""Case `forchheimer_column`: gravity-driven flow through a periodic porous box.

With no wall and no free surface the Darcy velocity stays uniform and obeys

    (Cr/eps) dU/dt = g - a U - b U |U|,   U(0) = 0     (METHOD.md §1)

whose terminal value is U_inf = (-a + sqrt(a^2 + 4 b g)) / (2 b). The reference
coefficients Cr, a, b are evaluated here from the formulas of METHOD.md §1 (Du Plessis'
alpha, beta), in numpy, and the ODE is integrated by RK4 at dt / 50, independently of
the solver. Metrics per variant (eps0, d50):
- ``terminal_error``: |U_sph(t_end) - U_ref| / U_ref, U_sph the mean Darcy velocity
  along gravity, U_ref = U_inf (the Darcy limit g / a for the stiff variant; the
  two differ by b g / a^2 ~ 1e-4 there);
- ``history_error``: max over the output times of |U_sph(t) - U_ode(t)| / U_inf.
"""

from __future__ import annotations

import math

import numpy as np

from porisph_jax import job
from porisph_jax.cases import record, simulate_case
from porisph_jax.scene import build_scene


def coefficients(eps: float, d50: float, nu: float, cm: float) -> tuple[float, float, float]:
    """Cr, a [1/s], b [1/m] of METHOD.md §1 with Du Plessis' alpha, beta (numpy)."""
    xi = 1.0 - eps
    alpha = 41.0 * eps**2 / (xi ** (2 / 3) * (1 - xi ** (1 / 3)) * (1 - xi ** (2 / 3)))
    beta = eps**2 / (1 - xi ** (2 / 3)) ** 2
    a = alpha * nu * xi**2 / (eps**3 * d50**2)
    b = beta * xi / (eps**3 * d50)
    return 1.0 + cm * xi / eps, a, b


def terminal_velocity(a: float, b: float, g: float) -> float:
    """U_inf = (-a + sqrt(a^2 + 4 b g)) / (2 b) [m/s]."""
    return (-a + math.sqrt(a * a + 4.0 * b * g)) / (2.0 * b)


def ode_history(times, eps, cr, a, b, g, dt_ode) -> np.ndarray:
    """U(t) of (Cr/eps) dU/dt = g - a U - b U |U| from rest, RK4, at ``times``."""
    rate = lambda u: eps / cr * (g - a * u - b * u * abs(u))  # noqa: E731
    out, u, t = [], 0.0, 0.0
    for target in times:
        n = max(1, math.ceil((target - t) / dt_ode - 1e-9))
        h = (target - t) / n
        for _ in range(n):
            k1 = rate(u)
            k2 = rate(u + 0.5 * h * k1)
            k3 = rate(u + 0.5 * h * k2)
            k4 = rate(u + h * k3)
            u += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6.0
        t = target
        out.append(u)
    return np.array(out)


def run_variant(cfg, progress: bool) -> dict:
    """Run one (eps0, d50) variant; returns its metrics and the scene and result."""
    scene = build_scene(cfg)
    nf = scene.facts.n_fluid
    g_vec = np.asarray(cfg.physics.gravity, float)
    g = float(np.linalg.norm(g_vec))
    down = g_vec / g
    times, speeds = [], []

    def probe(particles, stats):
        u = np.asarray(particles.u[:nf]) @ down
        times.append(float(particles.t))
        speeds.append(float(np.mean(u)))

    result = simulate_case(cfg, scene, probe, progress)
    mat = cfg.porous[0]
    cr, a, b = coefficients(mat.eps0, mat.d50, cfg.physics.nu, cfg.physics.cm)
    u_inf = terminal_velocity(a, b, g)
    stiff = cfg.scene.dt * mat.eps0 * a / cr > 2.0
    u_ref = g / a if stiff else u_inf
    ode = ode_history(np.array(times), mat.eps0, cr, a, b, g, cfg.scene.dt / 50.0)
    metrics = {
        "terminal_error": abs(speeds[-1] - u_ref) / u_ref,
        "history_error": float(np.max(np.abs(np.array(speeds) - ode)) / u_inf),
        "u_terminal": speeds[-1],
        "u_reference": u_ref,
        "dt_eps_a_over_cr": cfg.scene.dt * mat.eps0 * a / cr,
    }
    return {"metrics": metrics, "scene": scene, "result": result}


def run(cfg, dx=None, progress=True) -> dict:
    cfg = job.with_resolution(cfg, dx)
    job.enable_dtype(cfg)
    val = cfg.validation
    runs = []
    for eps0, d50, dt, t_end in val["variants"]:
        variant = cfg.override(
            {"porous[0].eps0": eps0, "porous[0].d50": d50, "scene.dt": dt, "scene.t_end": t_end}
        )
        runs.append(run_variant(variant, progress))
    metrics = {}
    for (eps0, d50, *_), r in zip(val["variants"], runs, strict=True):
        tag = f"eps{eps0:g}_d{d50 * 1000:g}mm"
        metrics.update({f"{k}[{tag}]": v for k, v in r["metrics"].items()})
    worst = {k: max(r["metrics"][k] for r in runs) for k in ("terminal_error", "history_error")}
    metrics.update(worst)
    thresholds = {
        "terminal_error": val["terminal_error_max"],
        "history_error": val["history_error_max"],
    }
    checks = {k: worst[k] <= thresholds[k] for k in thresholds}
    last = runs[-1]
    rec = record(
        cfg,
        last["scene"],
        last["result"],
        metrics,
        thresholds,
        checks,
        job.stats_summary(last["result"], last["scene"]),
    )
    rec["steps"] = sum(r["result"].steps for r in runs)
    rec["wall_s"] = sum(r["result"].wall_s for r in runs)
    rec["compile_s"] = sum(r["result"].compile_s for r in runs)
    return rec
