"""The CPU compiler's YNN fusions on and off: step time of the solver's chunk (xla_options).

    python benchmarks/cpu_fusions.py [--cases hydrostatic:0.01:float64 ...] [--steps 10]
        [--repeats 3] [--json benchmarks/results/cpu_fusions.json]

For each case:d:dtype, one chunk of ``steps`` steps from the scene's state after a
warm-up chunk is compiled twice, with XLA's default options (YNN fusions on, as jaxlib
0.10 does) and with ``xla_options.NO_YNN``, and timed alternately (``repeats`` times
each, medians, compilation excluded). Recorded per case: the step time each way, their
ratio, the YNN fusions in each compiled chunk, and the largest differences between the
two of the end pressure (over the largest pressure, at least 1 Pa) and of the end
positions (over d): the option changes the summation order, not the sums.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from porisph_jax import cases, io, job, neighbors, simulate, xla_options
from porisph_jax.scene import build_scene

DEFAULT = ["hydrostatic:0.01:float64", "hydrostatic:0.01:float32", "dam_break:0.02:float32"]


def measure(case: str, dx: float, dtype: str, steps: int, repeats: int) -> dict:
    cfg = cases.in_dtype(cases.load_case(case), dtype)
    job.enable_dtype(cfg)
    scene = build_scene(job.with_resolution(cfg, dx))
    f = scene.facts
    x = neighbors.union_positions(scene.particles.x, scene.boundary, f)
    nbrs = neighbors.neighbor_fn(f).allocate(x)
    chunk = simulate.make_chunk(f, steps)
    compiled, ynn = {}, {}
    for name, opts in (("default", None), ("no_ynn", xla_options.NO_YNN)):
        lowered = jax.jit(chunk, compiler_options=opts).lower(
            scene.particles, nbrs, scene.boundary, scene.params
        )
        compiled[name] = lowered.compile()
        ynn[name] = compiled[name].as_text().count("__ynn_fusion")
    p, nbrs, _ = compiled["no_ynn"](scene.particles, nbrs, scene.boundary, scene.params)
    args = (p, nbrs, scene.boundary, scene.params)
    times, ends = {k: [] for k in compiled}, {}
    for _ in range(repeats):
        for name, fn in compiled.items():
            t0 = time.perf_counter()
            ends[name] = jax.block_until_ready(fn(*args))[0]
            times[name].append(time.perf_counter() - t0)
    ms = {k: 1e3 * float(np.median(v)) / steps for k, v in times.items()}
    pa, pb = (np.asarray(ends[k].p[: f.n_fluid], float) for k in ("default", "no_ynn"))
    xa, xb = (np.asarray(ends[k].x[: f.n_fluid], float) for k in ("default", "no_ynn"))
    return {
        "case": case,
        "dx": dx,
        "dtype": dtype,
        "n_particles": f.n_particles,
        "step_ms_default": ms["default"],
        "step_ms_no_ynn": ms["no_ynn"],
        "speed_up": ms["default"] / ms["no_ynn"],
        "ynn_fusions_default": ynn["default"],
        "ynn_fusions_no_ynn": ynn["no_ynn"],
        "end_pressure_difference": float(np.max(np.abs(pa - pb)) / max(np.max(np.abs(pa)), 1.0)),
        "end_position_difference": float(np.max(np.abs(xa - xb)) / dx),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", nargs="+", default=DEFAULT, help="case:d:dtype")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default="benchmarks/results/cpu_fusions.json")
    args = ap.parse_args()
    rows = []
    for spec in args.cases:
        case, dx, dtype = spec.split(":")
        rows.append(measure(case, float(dx), dtype, args.steps, args.repeats))
        print(json.dumps(rows[-1]), flush=True)
    out = {"steps": args.steps, "repeats": args.repeats, "rows": rows, "machine": job.machine()}
    if args.json:
        io.write_json(args.json, out)


if __name__ == "__main__":
    main()
