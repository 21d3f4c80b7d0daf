"""Alpha and beta of the Liu et al. (1999) crushed rock fitted to
the measured free surface, and checked on held-out times.

    python benchmarks/liu1999_calibration.py [--dx 0.015] [--max-iter 5] [--fd-step 0.1]
    python benchmarks/liu1999_calibration.py --derivative-check

1. Observations: the measured profiles eta(x) at t = 0.4, 0.8, 1.2 and 1.6 s
   (``examples/calibration/liu1999_obs.py``: the ``level`` probe, the smooth depth of the
   wet column, residual scale 10 mm per profile).
2. ``calibrate.calibrate`` (Gauss-Newton) of the factors on Du Plessis' alpha and beta
   of the block, from (1, 1), bounds [0.05, 20], with the central-difference Jacobian
   in ln theta (``jacobian="fd"``, step ``--fd-step``): the forward-mode derivative of
   this violent flow over ~1,000 steps is dominated by the splash's events and gave no
   descent (``--derivative-check`` measures it against differences of several steps on
   the profiles at 0.4 and 0.8 s).
3. The case's own metric (``cases.liu1999``: the highest particle of each column plus
   half its spacing) at t = 0.4 .. 2.2 s, before (Du Plessis) and after (the fitted
   factors): 0.4-1.6 s are the fitted times, 1.8-2.2 s are held out.

The scene is ``porisph_jax/cases/liu1999.toml`` at the coarse ``--dx`` (the case itself
is judged at 5 mm), with one change: the 22 mm tail water ends half a spacing short of
the right wall (at d = 15 mm the lattice otherwise puts its last column within d/2 of
the wall, which the input check refuses; 0.1 % of the water). Writes
``benchmarks/results/liu1999_calibration_dx<d>.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "examples" / "calibration"))

from liu1999_obs import observation_text  # noqa: E402

from porisph_jax import calibrate as cal  # noqa: E402
from porisph_jax import cases, job, xla_options  # noqa: E402
from porisph_jax.cases import liu1999  # noqa: E402
from porisph_jax.scene import build_scene  # noqa: E402

FITTED = (0.4, 0.8, 1.2, 1.6)
HELD_OUT = (1.8, 2.0, 2.2)
KEYS = ("porous[0].alpha_factor", "porous[0].beta_factor")


def scene_config(dx: float):
    cfg = cases.load_case("liu1999")
    tail = cfg.fluid[1]
    cfg = cfg.override({"fluid[1].max": [float(cfg.wall[0].max[0]) - 0.5 * dx, tail.max[1]]})
    return job.with_resolution(cfg, dx)


def eta_rms(cfg, factors) -> dict:
    """The case's eta RMS [m] at every fitted and held-out time, with ``factors``."""
    times = list(FITTED + HELD_OUT)
    run_cfg = cfg.override(
        {
            KEYS[0]: float(factors[0]),
            KEYS[1]: float(factors[1]),
            "scene.t_end": max(times),
            "validation.times": times,
        }
    )
    t0 = time.perf_counter()
    out = liu1999.run(run_cfg, progress=False)
    rms = {f"{t:.1f}": out["metrics"][f"eta_rms_t{t:.1f}"] for t in times}
    return {
        "eta_rms": rms,
        "rms_fitted": max(rms[f"{t:.1f}"] for t in FITTED),
        "rms_held_out": max(rms[f"{t:.1f}"] for t in HELD_OUT),
        "wall_s": time.perf_counter() - t0,
        "profiles": out["profiles"],
    }


def derivative_check(cfg, folder) -> dict:
    """Forward-mode dr/dtheta at (1, 1) against central differences of several steps."""
    import jax.numpy as jnp
    import numpy as np

    obs = cal.parse_observations(tomllib.loads(observation_text(folder, [0.4, 0.8])))
    model = cal.build_model(build_scene(cfg), obs)
    res = cal.make_residuals(model, obs)
    f = xla_options.jit(lambda th: res(th)[0])
    theta = jnp.array([1.0, 1.0])
    r = np.asarray(f(theta))
    jac = np.asarray(xla_options.jit(jax.jacfwd(f))(theta))
    out = {"misfit": 0.5 * float(r @ r), "forward_norm": np.linalg.norm(jac, axis=0).tolist()}
    for h in (1e-3, 3e-2, 1e-1):
        cols = [
            (np.asarray(f(theta + h * e)) - np.asarray(f(theta - h * e))) / (2 * h)
            for e in np.eye(2)
        ]
        out[f"fd_norm_h{h:g}"] = [float(np.linalg.norm(c)) for c in cols]
        out[f"cosine_h{h:g}"] = [
            float(c @ jac[:, k] / (np.linalg.norm(c) * np.linalg.norm(jac[:, k])))
            for k, c in enumerate(cols)
        ]
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dx", type=float, default=0.015)
    ap.add_argument("--max-iter", type=int, default=5)
    ap.add_argument("--fd-step", type=float, default=0.1)
    ap.add_argument("--derivative-check", action="store_true")
    args = ap.parse_args()
    cfg = scene_config(args.dx)
    job.enable_dtype(cfg)
    folder = cases.reference_root() / "liu1999_porous_dam_break"
    if args.derivative_check:
        print(json.dumps(derivative_check(cfg, folder), indent=1))
        return
    obs = cal.parse_observations(tomllib.loads(observation_text(folder, list(FITTED))))
    scene = build_scene(cfg)
    res = cal.calibrate(
        scene,
        obs,
        method="gauss-newton",
        max_iter=args.max_iter,
        jacobian="fd",
        fd_step=args.fd_step,
    )
    print("fit", res.values, "misfit", res.misfit, "wall", round(res.wall_s, 1), flush=True)
    before = eta_rms(cfg, (1.0, 1.0))
    after = eta_rms(cfg, res.values)
    record = {
        "dx": args.dx,
        "n_fluid": scene.facts.n_fluid,
        "n_particles": scene.facts.n_fluid + scene.facts.n_wall,
        "calibration": res.summary(),
        "before": before,
        "after": after,
        "machine": job.machine(),
    }
    out = ROOT / "benchmarks" / "results" / f"liu1999_calibration_dx{args.dx:g}.json"
    out.write_text(json.dumps(record, indent=1) + "\n")
    for tag, r in (("Du Plessis", before), ("fitted", after)):
        line = ", ".join(f"{t}: {v * 1e3:.1f}" for t, v in r["eta_rms"].items())
        print(f"{tag}: eta RMS [mm] {line}; run {r['wall_s']:.0f} s", flush=True)
    print(out)


if __name__ == "__main__":
    main()
