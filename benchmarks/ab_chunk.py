"""One solver chunk compiled two ways in one process, timed alternately (an A/B).

Used by ``cpu_fusions.py`` (compiler options) and ``closed_forms.py`` (the closed-form
2x2 / 3x3 linear algebra against LAPACK). For each case:d:dtype, one chunk of ``steps``
steps from the scene's state after a warm-up chunk is compiled once per variant and the
variants are timed alternately (``repeats`` times each, medians, compilation
excluded). Recorded per case: the step time of each variant, their ratio, and the
largest differences between the two of the end pressure (over the largest pressure,
at least 1 Pa) and of the end positions (over d).

A variant is ``(compiler_options, patch)``: the options for ``jax.jit`` and a context
manager (or None) in force while the chunk is traced, e.g. one that swaps a function.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import time

import jax
import numpy as np

from porisph_jax import cases, io, job, neighbors, simulate
from porisph_jax.scene import build_scene


def measure(case: str, dx: float, dtype: str, steps: int, repeats: int, variants: dict) -> dict:
    (a, b) = variants  # two variant names: a is the reference, b the change
    cfg = cases.in_dtype(cases.load_case(case), dtype)
    job.enable_dtype(cfg)
    scene = build_scene(job.with_resolution(cfg, dx))
    f = scene.facts
    x = neighbors.union_positions(scene.particles.x, scene.boundary, f)
    nbrs = neighbors.neighbor_fn(f).allocate(x)
    chunk = simulate.make_chunk(f, steps)
    compiled = {}
    for name, (opts, patch) in variants.items():
        jax.clear_caches()  # no inner jit's trace is reused from the other variant
        with patch() if patch else contextlib.nullcontext():
            lowered = jax.jit(chunk, compiler_options=opts).lower(
                scene.particles, nbrs, scene.boundary, scene.params
            )
        compiled[name] = lowered.compile()
    p, nbrs, _ = compiled[b](scene.particles, nbrs, scene.boundary, scene.params)
    args = (p, nbrs, scene.boundary, scene.params)
    times, ends = {k: [] for k in compiled}, {}
    for _ in range(repeats):
        for name, fn in compiled.items():
            t0 = time.perf_counter()
            ends[name] = jax.block_until_ready(fn(*args))[0]
            times[name].append(time.perf_counter() - t0)
    ms = {k: 1e3 * float(np.median(v)) / steps for k, v in times.items()}
    pa, pb = (np.asarray(ends[k].p[: f.n_fluid], float) for k in (a, b))
    xa, xb = (np.asarray(ends[k].x[: f.n_fluid], float) for k in (a, b))
    return {
        "case": case,
        "dx": dx,
        "dtype": dtype,
        "n_particles": f.n_particles,
        f"step_ms_{a}": ms[a],
        f"step_ms_{b}": ms[b],
        "speed_up": ms[a] / ms[b],
        "end_pressure_difference": float(np.max(np.abs(pa - pb)) / max(np.max(np.abs(pa)), 1.0)),
        "end_position_difference": float(np.max(np.abs(xa - xb)) / dx),
        "compiled": compiled,
    }


def main(variants: dict, default_cases: list, default_json: str, extra=None):
    """Parse ``--cases --steps --repeats --json``, measure each case, write the record.

    ``extra(row)`` may add fields to a row from its compiled chunks (``row["compiled"]``,
    dropped before the row is recorded).
    """
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", nargs="+", default=default_cases, help="case:d:dtype")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=default_json)
    args = ap.parse_args()
    rows = []
    for spec in args.cases:
        case, dx, dtype = spec.split(":")
        row = measure(case, float(dx), dtype, args.steps, args.repeats, variants)
        if extra:
            extra(row)
        row.pop("compiled")
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = {"steps": args.steps, "repeats": args.repeats, "rows": rows, "machine": job.machine()}
    if args.json:
        io.write_json(args.json, out)
