"""Measurements of the differentiable calibration and the batched sweeps.

    python benchmarks/calibration.py SECTION [SECTION ...] [--out FILE]

SECTION (each merged into ``benchmarks/results/calibration.json``):

* ``gradients``: d(terminal Darcy velocity)/d(alpha, beta factors) on the periodic
  Forchheimer column (d = 20 mm, 200 steps) and d(misfit)/d(alpha, beta factors) on the
  short drainage (examples/calibration/drainage.toml, 40 steps): forward mode, reverse
  mode, central finite differences (h = 1e-5 relative), float64, CG rtol 1e-12;
* ``twin``: observations made by the solver with the factors (1.3, 0.7); the fit from
  (1, 1), Gauss-Newton (forward mode) and L-BFGS-B (reverse mode): on the column
  (10 velocity samples over 0.05 s) and on the drainage (water level, velocity and
  pressure over 0.1 s, Gauss-Newton);
* ``memory``: one gradient evaluation (2 parameters) of a 1,000-step rollout of the
  drainage at d = 3.5 mm (4,464 SPH particles + 21,910 porous markers): XLA's compiled
  memory analysis of the forward run, forward mode (``jax.jacfwd``, 2 tangents) and
  reverse mode (checkpoint per chunk of ``--every`` = 10 or 25 steps, per step, none);
  wall time of the same functions measured on a ``--timed-steps`` rollout and scaled to
  1,000 steps (the run is linear in steps);
* ``batch``: 8 variants of (alpha, beta factors) of the drainage (50 steps) and of the
  column (100 steps): one vmap batch against 8 runs of one compiled function: max
  differences and the speed-up.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from porisph_jax import calibrate as cal  # noqa: E402
from porisph_jax import cases, job, sweep, xla_options  # noqa: E402
from porisph_jax import differentiable as dj  # noqa: E402
from porisph_jax.config import load_config  # noqa: E402
from porisph_jax.scene import build_scene  # noqa: E402

DRAINAGE = ROOT / "examples" / "calibration" / "drainage.toml"
KEYS = ("porous[0].alpha_factor", "porous[0].beta_factor")
TRUTH = (1.3, 0.7)


def column_scene(t_end=0.1):
    cfg = cases.load_case("forchheimer_column").override(
        {
            "scene.dx": 0.02,
            "scene.dt": 5e-4,
            "scene.t_end": t_end,
            "porous[0].d50": 0.0025,
            "numerics.cg_rtol": 1e-12,
        }
    )
    return build_scene(cfg)


def drainage_scene(dx=None, rtol=1e-12):
    cfg = job.with_resolution(load_config(DRAINAGE), dx)
    return build_scene(cfg.override({"numerics.cg_rtol": rtol}))


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t0


def _check_derivatives(f, theta, name):
    theta = np.asarray(theta, float)
    fwd_fn = xla_options.jit(jax.jacfwd(lambda th: (lambda v: (v, v))(f(th)), has_aux=True))
    rev_fn = xla_options.jit(jax.grad(f))
    (fwd, _), t_fwd = _timed(fwd_fn, jnp.asarray(theta))
    rev, t_rev = _timed(rev_fn, jnp.asarray(theta))
    fd = []
    for k in range(len(theta)):
        e = np.zeros_like(theta)
        e[k] = 1e-5 * theta[k]
        hi = float(fwd_fn(jnp.asarray(theta + e))[1])
        lo = float(fwd_fn(jnp.asarray(theta - e))[1])
        fd.append((hi - lo) / (2 * e[k]))
    fwd, rev, fd = np.asarray(fwd), np.asarray(rev), np.asarray(fd)
    return {
        "quantity": name,
        "forward": fwd.tolist(),
        "reverse": rev.tolist(),
        "finite_difference": fd.tolist(),
        "rel_error_forward_vs_fd": float(np.max(np.abs(fwd - fd) / np.abs(fd))),
        "rel_error_reverse_vs_fd": float(np.max(np.abs(rev - fd) / np.abs(fd))),
        "rel_diff_forward_vs_reverse": float(np.max(np.abs(fwd - rev) / np.abs(fwd))),
        "first_call_s": {"forward": t_fwd, "reverse": t_rev},
    }


def gradients() -> dict:
    scene = column_scene()
    m = dj.Model(scene, KEYS, 200, 50, (dj.Probe("velocity"),))
    column = _check_derivatives(
        lambda th: m.outputs(th).records[-1, 0], [1.0, 1.0], "terminal Darcy velocity [m/s]"
    )
    column.update(scene="forchheimer_column d=0.02 eps0=0.4 d50=2.5mm", steps=200)
    scene = drainage_scene()
    times = tuple(np.round(np.arange(1, 5) * 0.01, 6))
    obs = cal.Observations(
        (
            cal.Series("level", times, (0.21,) * 4, (0.1,), 0.01),
            cal.Series("velocity", times, (0.1,) * 4, (), 0.01),
            cal.Series("pressure", times, (50.0,) * 4, (0.1, 0.26), 100.0),
        ),
        KEYS,
        every=10,
        t_end=0.04,
    )
    model = cal.build_model(scene, obs)
    misfit = cal.make_misfit(model, obs)
    drain = _check_derivatives(lambda th: misfit(th)[0], [1.0, 1.0], "misfit")
    drain.update(
        scene=f"drainage d=0.02 ({scene.facts.n_particles} particles)",
        steps=model.n_steps,
        observations="water level at x=0.1, mean velocity, pressure at (0.1, 0.26); 4 times",
    )
    return {"column": column, "drainage": drain}


def _twin(scene, template, methods, max_iter=30):
    truth = dict(zip(KEYS, TRUTH, strict=True))
    obs = cal.synthetic_observations(scene, template, truth)
    out = {}
    for method in methods:
        res = cal.calibrate(scene, obs, method=method, max_iter=max_iter)
        err = np.abs(res.values - np.asarray(TRUTH)) / np.asarray(TRUTH)
        out[method] = {
            "fitted": res.values.tolist(),
            "rel_error": err.tolist(),
            "within_2_percent": bool(np.all(err <= 0.02)),
            "iterations": res.iterations,
            "gradient_evaluations": res.evaluations,
            "wall_s": res.wall_s,
            "misfit_initial": res.history[0]["misfit"],
            "misfit_final": res.misfit,
            "misfit_history": [h["misfit"] for h in res.history],
            "std_error": res.std_error.tolist(),
        }
    return out


def twin() -> dict:
    scene = column_scene()
    times = tuple(np.round(np.arange(1, 11) * 0.005, 6))
    template = cal.Observations(
        (cal.Series("velocity", times, (0.0,) * 10, (), 0.01),), KEYS, every=5
    )
    column = _twin(scene, template, ("gauss-newton", "lbfgs"))
    scene = drainage_scene(rtol=1e-10)
    times = tuple(np.round(np.arange(1, 11) * 0.01, 6))
    template = cal.Observations(
        (
            cal.Series("level", times, (0.0,) * 10, (0.1,), 0.01),
            cal.Series("velocity", times, (0.0,) * 10, (), 0.01),
            cal.Series("pressure", times, (0.0,) * 10, (0.1, 0.26), 100.0),
        ),
        KEYS,
        every=10,
    )
    drain = _twin(scene, template, ("gauss-newton",))
    return {
        "truth": list(TRUTH),
        "start": [1.0, 1.0],
        "column": {"scene": "forchheimer_column d=0.02, 100 steps", **column},
        "drainage": {"scene": "drainage d=0.02, 110 steps", **drain},
    }


def _memory(compiled) -> dict:
    m = compiled.memory_analysis()
    total = m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes
    return {
        "temp_MiB": m.temp_size_in_bytes / 2**20,
        "argument_MiB": m.argument_size_in_bytes / 2**20,
        "output_MiB": m.output_size_in_bytes / 2**20,
        "total_MiB": total / 2**20,
    }


def _gradient_fns(model):
    def f(th):
        out = model.outputs(th)
        return jnp.sum(out.records[:, 0]) + jnp.sum(out.records[:, 1])

    return {
        "reverse": xla_options.jit(jax.grad(f)),
        "forward": xla_options.jit(jax.jacfwd(f)),
        "value": xla_options.jit(f),
    }


def memory(dx: float, timed_steps: int, every: int) -> dict:
    scene = drainage_scene(dx=dx, rtol=1e-8)
    probes = (dj.Probe("level", (0.1,)), dj.Probe("velocity"))
    theta = jnp.ones(2)
    n_union = scene.facts.n_particles + scene.facts.n_solid + scene.facts.n_porous
    out = {
        "scene": f"drainage d={dx}",
        "n_particles": scene.facts.n_particles,
        "n_fluid": scene.facts.n_fluid,
        "n_porous_markers": scene.facts.n_porous,
        "n_neighbour_points": n_union,
        "parameters": 2,
        "steps": 1000,
        "function": "sum of two probe records (level, velocity) over the run",
        "compiled_memory_1000_steps": {},
        "device": str(jax.devices()[0]),
    }
    configs = [
        ("value", "chunk", every),
        ("forward", "chunk", every),
        ("reverse", "chunk", every),
        ("reverse", "chunk", 25),
        ("reverse", "step", 25),
        ("reverse", "none", every),
    ]
    for name, mode, ev in configs:
        model = dj.Model(scene, KEYS, 1000, ev, probes, checkpoint=mode)
        t0 = time.perf_counter()
        compiled = _gradient_fns(model)[name].lower(theta).compile()
        rec = _memory(compiled)
        rec["compile_s"] = time.perf_counter() - t0
        key = name if name != "reverse" else f"reverse_checkpoint_{mode}_every{ev}"
        out["compiled_memory_1000_steps"][key] = rec
        print(key, rec, flush=True)
    timing = {}
    for name, mode, ev in [
        ("value", "chunk", every),
        ("forward", "chunk", every),
        ("reverse", "chunk", every),
        ("reverse", "step", 25),
    ]:
        model = dj.Model(scene, KEYS, timed_steps, min(ev, timed_steps), probes, checkpoint=mode)
        fn = _gradient_fns(model)[name]
        fn(theta)  # compile + first run
        _, t = _timed(fn, theta)
        key = name if name != "reverse" else f"reverse_checkpoint_{mode}_every{ev}"
        timing[key] = {
            f"wall_s_{timed_steps}_steps": t,
            "wall_s_1000_steps_scaled": t * 1000 / timed_steps,
        }
        print(key, timing[key], flush=True)
    stats = xla_options.jit(model.outputs)(theta).stats
    dj.check(stats)
    out["timing"] = timing
    out["timed_steps"] = timed_steps
    out["rebuilds_in_timed_run"] = int(np.sum(stats.rebuilt))
    out["peak_rss_MiB_process"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def _batch(scene, name, n_variants, n_steps, probes) -> dict:
    model = dj.Model(scene, KEYS, n_steps, 10, probes)
    thetas = np.stack(
        [np.linspace(0.7, 1.4, n_variants), np.linspace(1.3, 0.6, n_variants)], axis=1
    )
    rb, _, wall_b, comp_b = sweep.batch_outputs(model, thetas, batched=True)
    rs, _, wall_s, comp_s = sweep.batch_outputs(model, thetas, batched=False)

    def maxdiff(field):
        return max(float(np.max(np.abs(field(a) - field(b)))) for a, b in zip(rb, rs, strict=True))

    return {
        "scene": f"{name} ({scene.facts.n_particles} particles), {n_steps} steps",
        "variants": n_variants,
        "max_abs_diff": {
            "x": maxdiff(lambda r: r.particles.x),
            "u": maxdiff(lambda r: r.particles.u),
            "p": maxdiff(lambda r: r.particles.p),
            "records": maxdiff(lambda r: r.records),
        },
        "max_pressure_Pa": float(max(np.max(np.abs(r.particles.p)) for r in rs)),
        "wall_s_batch": wall_b,
        "wall_s_sequential": wall_s,
        "speedup": wall_s / wall_b,
        "compile_s_batch": comp_b,
        "compile_s_sequential": comp_s,
    }


def batch(n_variants=8) -> dict:
    probes = (dj.Probe("velocity"), dj.Probe("level", (0.1,)))
    return {
        "device": str(jax.devices()[0]),
        "drainage": _batch(drainage_scene(rtol=1e-8), "drainage d=0.02", n_variants, 50, probes),
        "column": _batch(
            column_scene(), "forchheimer_column d=0.02", n_variants, 100, (dj.Probe("velocity"),)
        ),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("sections", nargs="+", choices=["gradients", "twin", "memory", "batch"])
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "calibration.json"))
    ap.add_argument("--dx", type=float, default=0.0035, help="memory: particle spacing")
    ap.add_argument("--timed-steps", type=int, default=50, help="memory: steps actually run")
    ap.add_argument("--every", type=int, default=10, help="memory: steps per checkpoint")
    args = ap.parse_args()
    path = Path(args.out)
    rec = json.loads(path.read_text()) if path.exists() else {}
    rec["machine"] = job.machine()
    for section in args.sections:
        t0 = time.perf_counter()
        if section == "memory":
            rec[section] = memory(args.dx, args.timed_steps, args.every)
        else:
            rec[section] = globals()[section]()
        rec[section]["section_wall_s"] = time.perf_counter() - t0
        path.write_text(json.dumps(rec, indent=2))
        print(json.dumps({section: rec[section]}, indent=2), flush=True)


if __name__ == "__main__":
    main()
