"""Scaling with particle count: one step, one CG iteration, CG iterations per step.

    python benchmarks/scaling.py [--dx 0.01 0.00707 0.005 0.00354 0.0025] [--dtype float32]
        [--steps 10] [--repeats 3] [--coarse-cell N] [--json benchmarks/results/scaling_2d.json]

The 2D hydrostatic tank (1 m x 0.5 m of water) at each d (5.6k, 11k, 21k, 42k, 82k
particles at the defaults; dt scaled with d). At each size, after a warm-up chunk of
``steps`` steps from rest (the pressure builds up), timed from that state (median of
``repeats``, compilation excluded, chunks of ``steps`` steps):

- ``step_ms``: one step as the solver runs it (CG to the case's tolerance);
- ``step_fixed_cg_ms``: one step with CG fixed at k iterations (``cg_rtol = 0``,
  ``cg_maxiter = k``): the per-particle work without the growth of the iteration count;
- ``cg_iter_ms``: one CG iteration, (step_ms - step_fixed_cg_ms) / (cg_iters - k). (Two
  fixed counts k1 < k2 do not work in float32: with rtol = 0, CG runs into round-off,
  breaks down to NaN and stops early, so t(k2) need not exceed t(k1).)
- ``cg_iters``: median CG iterations per step of the timed chunks.

``--coarse-cell N`` runs with coarse cells of N d instead of the scheme's (the two-level CG
preconditioner of ``porisph_jax.ppe``; 0 is Jacobi only).

Slopes are least-squares fits of log(time) on log(N) (N = all SPH particles) and of
log(CG iterations) on log(1/d). The 2-core machine is shared: the sizes are timed one
after another, so the slopes carry the load changes between them (repeat and compare).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from porisph_jax import cases, io, job, neighbors, simulate, xla_options
from porisph_jax.scene import build_scene


def slope(x, y) -> float:
    """Least-squares slope of log y on log x."""
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


_COMPILED: dict = {}


def timed_chunk(scene, particles, nbrs, steps: int, repeats: int):
    """(median seconds of one chunk of ``steps`` steps from ``particles``, its stats, end)."""
    args = (particles, nbrs, scene.boundary, scene.params)
    key = (scene.facts, steps)
    if key not in _COMPILED:
        fn = xla_options.jit(simulate.make_chunk(scene.facts, steps))
        _COMPILED[key] = fn.lower(*args).compile()
    compiled = _COMPILED[key]
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out[2], out


def fixed_cg(scene, k: int):
    """The scene with CG run to exactly k iterations (rtol 0, cap k)."""
    facts = dataclasses.replace(scene.facts, cg_maxiter=k)
    params = scene.params.set(cg_rtol=jnp.zeros_like(scene.params.cg_rtol))
    return dataclasses.replace(scene, facts=facts, params=params)


def measure(cfg, dx: float, steps: int, repeats: int, k: int, coarse_cell=None) -> dict:
    cfg = job.with_resolution(cfg, dx)
    scene = build_scene(cfg)
    if coarse_cell is not None:  # the scheme's choice replaced, to compare
        scene = dataclasses.replace(
            scene, facts=dataclasses.replace(scene.facts, coarse_cell=coarse_cell)
        )
    f = scene.facts
    nbrs = neighbors.neighbor_fn(f).allocate(
        neighbors.union_positions(scene.particles.x, scene.boundary, f)
    )
    _, _, (p, nbrs, _) = timed_chunk(scene, scene.particles, nbrs, steps, 1)  # warm-up
    t_step, stats, _ = timed_chunk(scene, p, nbrs, steps, repeats)
    t1, _, _ = timed_chunk(fixed_cg(scene, k), p, nbrs, steps, repeats)
    iters = float(np.median(np.asarray(stats.cg_iters)))
    return {
        "dx": dx,
        "n_particles": f.n_particles,
        "n_fluid": f.n_fluid,
        "neighbour_slots": int(nbrs.idx.shape[1]),
        "step_ms": 1e3 * t_step / steps,
        "cg_iters": iters,
        "cg_iter_ms": 1e3 * (t_step - t1) / (steps * max(iters - k, 1.0)),
        "step_fixed_cg_ms": 1e3 * t1 / steps,
        "rebuilds": int(np.sum(np.asarray(stats.rebuilt))),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dx", type=float, nargs="+", default=[0.01, 0.00707, 0.005, 0.00354, 0.0025])
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--k", type=int, default=10, help="the fixed CG iteration count")
    ap.add_argument(
        "--coarse-cell", type=int, help="coarse CG cells in d (default: the scheme's choice)"
    )
    ap.add_argument("--json", default="benchmarks/results/scaling_2d.json")
    args = ap.parse_args()
    cfg = cases.in_dtype(cases.load_case("hydrostatic"), args.dtype)
    job.enable_dtype(cfg)
    rows = []
    for dx in args.dx:
        rows.append(measure(cfg, dx, args.steps, args.repeats, args.k, args.coarse_cell))
        print(json.dumps(rows[-1]), flush=True)
    n = [r["n_particles"] for r in rows]
    out = {
        "scene": "hydrostatic (2D tank 1 m x 0.5 m)",
        "dtype": args.dtype,
        "steps": args.steps,
        "repeats": args.repeats,
        "cg_fixed_iterations": args.k,
        "coarse_cell": args.coarse_cell,
        "sizes": rows,
        "slope_step": slope(n, [r["step_ms"] for r in rows]),
        "slope_step_fixed_cg": slope(n, [r["step_fixed_cg_ms"] for r in rows]),
        "slope_cg_iteration": slope(n, [r["cg_iter_ms"] for r in rows]),
        "slope_cg_iters_vs_resolution": slope(
            [1.0 / r["dx"] for r in rows], [r["cg_iters"] for r in rows]
        ),
        "target_step_slope": 1.1,
        "machine": job.machine(),
    }
    out["passed"] = out["slope_step"] <= out["target_step_slope"]
    if args.json:
        io.write_json(args.json, out)
    print(json.dumps({k: v for k, v in out.items() if k != "sizes"}, indent=2))


if __name__ == "__main__":
    main()
