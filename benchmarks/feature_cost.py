"""Step time of the same scene with and without optional terms (compile only what's needed).

    python benchmarks/feature_cost.py [--dx 0.02] [--repeats 5]

Builds the hydrostatic tank, then times one scan chunk of 50 steps (median of the
repeats, compilation excluded) for: all terms; no turbulence (Smagorinsky not traced);
no free-surface detection (the lid closed, `free_surface = false`). Prints a JSON line.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from porisph_jax import cases, neighbors, simulate, xla_options  # noqa: E402
from porisph_jax.scene import build_scene  # noqa: E402


def chunk_ms(scene, steps=50, repeats=5) -> float:
    f = scene.facts
    nbrs = neighbors.neighbor_fn(f).allocate(
        neighbors.union_positions(scene.particles.x, scene.boundary, f)
    )
    fn = xla_options.jit(simulate.make_chunk(f, steps))
    compiled = fn.lower(scene.particles, nbrs, scene.boundary, scene.params).compile()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(scene.particles, nbrs, scene.boundary, scene.params))
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times)) / steps


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dx", type=float, default=0.02)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cfg = cases.load_case("hydrostatic").replace(dx=args.dx)
    full = build_scene(cfg)
    no_turb = dataclasses.replace(full, facts=dataclasses.replace(full.facts, turbulence=False))
    closed = build_scene(cfg.override({"wall[0].lid": True, "numerics.free_surface": False}))
    out = {
        "dx": args.dx,
        "n_particles": full.facts.n_particles,
        "step_ms_all_terms": chunk_ms(full, repeats=args.repeats),
        "step_ms_no_turbulence": chunk_ms(no_turb, repeats=args.repeats),
        "step_ms_no_free_surface_closed_tank": chunk_ms(closed, repeats=args.repeats),
        "note": "closed tank has a lid (more wall particles) and no Dirichlet rows",
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
