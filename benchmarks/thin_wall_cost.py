"""Cost of the thin-wall visibility test: step time of the same scene with and without
the thin wall (docs/method.md §8).

    python benchmarks/thin_wall_cost.py [--dx 0.02] [--repeats 5]

Builds `thin_wall_partition` at dx (the same fluid on both sides) with its thin wall
and without it, and times one scan chunk of 50 steps from the initial state (median
of the repeats, compilation excluded; the two scenes are timed alternately so that a
change in the machine's load hits both). The scene with the wall also has its
n_thin reversible particles as neighbours, so the difference is the whole cost of
the thin wall: the particles plus the segment tests on every fluid and marker pair.
Prints a JSON line.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from porisph_jax import cases, config, neighbors, simulate, xla_options  # noqa: E402
from porisph_jax.scene import build_scene  # noqa: E402


def compiled_chunk(scene, steps):
    f = scene.facts
    nbrs = neighbors.neighbor_fn(f).allocate(
        neighbors.union_positions(scene.particles.x, scene.boundary, f)
    )
    fn = xla_options.jit(simulate.make_chunk(f, steps))
    args = (scene.particles, nbrs, scene.boundary, scene.params)
    return fn.lower(*args).compile(), args


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dx", type=float, default=0.02)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=50)
    args = ap.parse_args()
    cfg = cases.load_case("thin_wall_partition").replace(dx=args.dx, dt=0.05 * args.dx)
    raw = cfg.to_dict()
    raw.pop("thin_wall")
    scenes = {"with_thin_wall": build_scene(cfg), "without": build_scene(config.parse_config(raw))}
    runs = {k: compiled_chunk(s, args.steps) for k, s in scenes.items()}
    times = {k: [] for k in runs}
    for _ in range(args.repeats):
        for k, (fn, a) in runs.items():
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*a))
            times[k].append(time.perf_counter() - t0)
    ms = {k: 1e3 * float(np.median(v)) / args.steps for k, v in times.items()}
    out = {
        "dx": args.dx,
        "steps": args.steps,
        "n_fluid": scenes["without"].facts.n_fluid,
        "n_particles_with": scenes["with_thin_wall"].facts.n_particles,
        "n_particles_without": scenes["without"].facts.n_particles,
        "n_thin": scenes["with_thin_wall"].facts.n_thin,
        "step_ms_with_thin_wall": ms["with_thin_wall"],
        "step_ms_without": ms["without"],
        "overhead": ms["with_thin_wall"] / ms["without"] - 1.0,
        "device": str(jax.devices()[0]),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
