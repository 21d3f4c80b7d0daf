"""Step time and neighbour-rebuild time of a scene (docs/performance.md).

    python benchmarks/step_and_rebuild.py [CONFIG] [--dx D] [--repeats 3] [--json FILE]

Builds the scene of CONFIG (default ``configs/caisson_case1.toml``) at spacing D, then
times a scan chunk of 20 steps from the initial state (median of the repeats,
compilation excluded) and a forced neighbour-list rebuild (``job.rebuild_seconds``,
median of the repeats, each a median of 5). Prints (and writes) a JSON line with the
neighbour search's point count and row width. The rebuild share of a run follows from
its rebuild count R over S steps: R t_rebuild / (S t_step + R t_rebuild).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from porisph_jax import config, io, job, neighbors, simulate, xla_options  # noqa: E402
from porisph_jax.scene import build_scene  # noqa: E402


def measure(cfg, repeats: int, steps: int = 20) -> dict:
    scene = build_scene(cfg)
    f = scene.facts
    x0 = neighbors.union_positions(scene.particles.x, scene.boundary, f)
    nbrs = neighbors.neighbor_fn(f).allocate(x0)
    args = (scene.particles, nbrs, scene.boundary, scene.params)
    compiled = xla_options.jit(simulate.make_chunk(f, steps)).lower(*args).compile()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    rebuild = [job.rebuild_seconds(scene) for _ in range(repeats)]
    return {
        "config": str(cfg.source),
        "dx": cfg.scene.dx,
        "n_particles": f.n_particles,
        "search_points": int(x0.shape[0]),
        "row_width": int(nbrs.idx.shape[1]),
        "step_ms": 1e3 * float(np.median(times)) / steps,
        "rebuild_s": float(np.median(rebuild)),
        "step_ms_all": [1e3 * t / steps for t in times],
        "rebuild_s_all": rebuild,
        "machine": job.machine(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default="configs/caisson_case1.toml")
    ap.add_argument("--dx", type=float, default=0.01)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", help="write the record here")
    args = ap.parse_args()
    cfg = job.with_resolution(config.load_config(args.config), args.dx)
    rec = measure(cfg, args.repeats)
    text = json.dumps(rec)
    print(text)
    if args.json:
        io.atomic_write_text(args.json, text + "\n")


if __name__ == "__main__":
    main()
