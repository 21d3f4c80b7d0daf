"""The cost of a neighbour-list rebuild inside the step's scan (docs/performance.md).

    python benchmarks/rebuild_in_scan.py [CASE] [--dx D] [--dtype float32] [--steps 20]
        [--repeats 5] [--json FILE]

``job.rebuild_seconds`` times a rebuild on its own (one jitted update); inside the
compiled chunk a rebuild can cost differently (fusion, caches). Here the same chunk of
``steps`` steps from the case's initial state is compiled twice: with the case's skin
(no rebuild in the chunk) and with a skin of 1e-9 d (a rebuild at every step after the
first, since the particles move). The difference per rebuild is the in-scan cost, a
lower bound: the zero skin also narrows the rows (fewer pairs within cutoff + skin),
which makes the rest of its step slightly cheaper.
Prints (and writes) one JSON object: ms per step each way, rebuilds, row widths.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

from porisph_jax import cases, io, job, neighbors, simulate, xla_options
from porisph_jax.scene import build_scene


def chunk_ms(cfg, steps: int, repeats: int) -> dict:
    """Median ms per step of a compiled ``steps``-step chunk from the initial state."""
    scene = build_scene(cfg)
    f = scene.facts
    nbrs = neighbors.neighbor_fn(f).allocate(
        neighbors.union_positions(scene.particles.x, scene.boundary, f)
    )
    args = (scene.particles, nbrs, scene.boundary, scene.params)
    compiled = xla_options.jit(simulate.make_chunk(f, steps)).lower(*args).compile()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return {
        "ms_per_step": 1e3 * float(np.median(times)) / steps,
        "rebuilds": int(np.sum(np.asarray(out[2].rebuilt))),
        "row_width": int(nbrs.idx.shape[1]),
        "n_particles": f.n_particles,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", nargs="?", default="dam_break")
    ap.add_argument("--dx", type=float, default=0.04)
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", help="write the record here")
    args = ap.parse_args()
    base = job.with_resolution(cases.in_dtype(cases.load_case(args.case), args.dtype), args.dx)
    job.enable_dtype(base)
    runs = {}
    for name, skin in (("case_skin", base.numerics.skin), ("zero_skin", 1e-9)):
        runs[name] = chunk_ms(base.override({"numerics.skin": skin}), args.steps, args.repeats)
    extra = runs["zero_skin"]["rebuilds"] - runs["case_skin"]["rebuilds"]
    delta = runs["zero_skin"]["ms_per_step"] - runs["case_skin"]["ms_per_step"]
    out = {
        "case": args.case,
        "dx": args.dx,
        "dtype": args.dtype,
        "steps": args.steps,
        "repeats": args.repeats,
        "runs": runs,
        "rebuild_ms_in_scan": delta * args.steps / max(extra, 1),
        "machine": job.machine(),
    }
    if args.json:
        io.write_json(args.json, out)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
