"""The 3D caisson's cost: step time, memory per particle, and 3D against 2D throughput.

    python benchmarks/scale_3d.py [--config configs/caisson3d_case1.toml]
        [--dx 0.04 0.02] [--width 0.2 0.1] [--dtype float64 ...] [--steps 5] [--repeats 3]
        [--memory-dx D ...] [--memory-width 0.62 ...] [--memory-dtype float64 ...]
        [--split-memory] [--compare-2d configs/caisson_case1.toml] [--dx-2d 0.01 0.005]
        [--coarse-cell-2d N ...] [--no-2d] [--flow-seconds 2.5]
        [--json benchmarks/results/scale_3d_cpu.json] [--note TEXT]

(a) Step time. The 3D Case 1 at each (d, W), W the channel width (:func:`with_width`:
the tank's and the caisson's y extent, the prisms' and basins' spans, the mid-plane
gauges' y, the exit box and the thin walls across the channel; dt scaled with d as
``job.with_resolution`` does). After compiling a scan chunk of ``--steps`` steps, one
chunk from the initial state (the pressure builds up) is a warm-up, then ``--repeats``
chunks follow one after another from its end state, dt updated between chunks as the
config's adaptive dt does (``timestep.dt_control``; the basins' level control, which a
run applies between chunks, is left out). Recorded: median step time over the timed
chunks, CG iterations per step (median, max), neighbour rebuilds, the build and compile
times, and the projected wall time of ``--flow-seconds`` of flow: steps = flow / dt, dt
the adapted step after the last chunk (the config's dt_max while the seepage is slow).
:func:`projection` scales a measured step to the target scene (d = 10 mm across 0.62 m,
:data:`TARGET`) by its SPH particle count, next to the thesis' 20 h on 96 cores for
2.5 s at d = 10 mm (about 382,000 water particles).

(b) Memory. The bytes of what a run keeps (particles, boundary data, porous markers and
their lattice, the neighbour list: rows for the fluid, the boundary particles and their
markers, each ``row_width`` int32 wide, jax-md's Dense format) measured on the arrays,
next to :func:`model_bytes` (which also counts the PPE system and the CG vectors); the
compiled chunk's temporaries (XLA's ``memory_analysis``) and the neighbour allocation's
search. ``--split-memory`` adds the temporaries of one step with and without the
neighbour update and of the porous markers' stencil sums. ``--memory-dx`` scenes are
only built and compiled. :func:`memory_estimates` fits the chunk's temporaries over the
3D scenes of one float type as bytes per fluid and per boundary particle
(:func:`temp_fit`), adds what a run keeps, and gives the estimate for N SPH particles of
the target's composition and the largest N that fits 16 GiB (host) and 80 GiB (GPU).
Where the device reports ``memory_stats`` (GPU), its ``peak_bytes_in_use`` is recorded
after the compilation and after the run (the build's peak included).

(c) 3D against 2D. The 2D Case 1 (``--compare-2d``) timed the same way at ``--dx-2d``
(the scheme's coarse CG cells, and those of ``--coarse-cell-2d`` N d); each 3D size of
the 2D runs' float type is paired with the 2D size nearest in SPH particles and the
ratio of their time per particle-step recorded (target: <= 5).

The machine's load (``os.getloadavg``) is recorded before and after each measurement.
The record is rewritten after every stage, so a run cut short keeps what it measured.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from porisph_jax import cases, io, job, neighbors, simulate, timestep, xla_options  # noqa: E402
from porisph_jax.config import SceneConfig, load_config  # noqa: E402
from porisph_jax.scene import build_scene  # noqa: E402

GiB = 2**30
THESIS = {
    "wall_hours": 20.0,
    "cores": 96,
    "flow_seconds": 2.5,
    "dx": 0.01,
    "water_particles": 382_000,
}
# The 3D Case 1 at d = 10 mm across the 0.62 m channel (counts of configs/caisson3d_case1.toml):
# fluid, wall, porous markers (material and wall markers together).
TARGET = {"dx": 0.01, "width": 0.62, "n_fluid": 681_136, "n_wall": 204_492, "n_markers": 2_678_534}


def with_width(cfg: SceneConfig, width: float) -> SceneConfig:
    """The same 3D caisson across a channel ``width`` [m] wide (y from 0 to width): the
    tank's and the caisson's y extent, the prisms' and basins' spans, the mid-plane gauges
    (y = width / 2), the exit box and the thin walls across the channel."""
    d = cfg.to_dict()
    for wall in d["wall"]:
        wall["max"][1] = width
    for item in d.get("fluid", []) + d.get("porous", []) + d.get("basin", []):
        item["span"] = [0.0, width]
    if "piping" in d:
        for gauge in d["piping"].get("gauges", []):
            gauge[1] = 0.5 * width
        if "exit_max" in d["piping"]:
            d["piping"]["exit_max"][1] = width
    for wall in d.get("thin_wall", []):
        wall["edge1"] = [0.0, width, 0.0]
    keys = ("wall", "fluid", "porous", "basin", "piping", "thin_wall")
    return cfg.override({k: d[k] for k in keys if k in d})


def scene_config(path, dx: float, width: float | None, dtype: str | None) -> SceneConfig:
    """The config at spacing dx (dt scaled with it), channel width (3D) and float type."""
    cfg = cases.in_dtype(load_config(path), dtype)
    if width is not None:
        cfg = with_width(cfg, width)
    cfg = job.with_resolution(cfg, dx)
    job.enable_dtype(cfg)
    return cfg


# -- memory ------------------------------------------------------------------------------


def nbytes(tree) -> int:
    """Bytes of the arrays of a pytree."""
    return int(sum(x.nbytes for x in jax.tree_util.tree_leaves(tree)))


def model_bytes(
    dim: int,
    itemsize: int,
    n_fluid: int,
    n_solid: int,
    n_markers: int,
    row_width: int,
    lattice_cells: int = 0,
    relax_target: bool = True,
) -> dict:
    """Bytes of what a run keeps, by part, from the counts (the layouts of ``state`` and
    ``neighbors``):

    - particles: x, u (D floats each), p, mass per SPH particle;
    - boundary: normal (D), dist, slip, wet_sum per boundary particle, relax_target per
      fluid particle (with ``mixed_relaxation``);
    - markers: x (D), vol, wall (floats), material (int32) per porous marker; one int32
      per cell of their lattice;
    - neighbours: int32 rows of ``row_width`` for the fluid, the boundary particles (blank
      rows) and their virtual markers, and the reference positions (D floats) of the
      fluid, boundary and virtual-marker points;
    - cg: the PPE system (a float coefficient and an int32 index per fluid row and slot,
      diagonal and interior flag) and CG's x, r, z, p, A p and b per fluid row.
    """
    b, n_sph = itemsize, n_fluid + n_solid
    parts = {
        "particles": n_sph * (2 * dim + 2) * b,
        "boundary": n_solid * (dim + 3) * b + (n_fluid * b if relax_target else 0),
        "markers": n_markers * ((dim + 2) * b + 4) + 4 * lattice_cells,
        "neighbours": (n_fluid + 2 * n_solid) * (4 * row_width + dim * b),
        "cg": n_fluid * (row_width * (b + 4) + b + 1 + 6 * b),
    }
    parts["total"] = sum(parts.values())
    return parts


def estimate_bytes(
    n_sph: float,
    per_fluid: float,
    per_solid: float,
    per_marker: float,
    fluid_share: float,
    markers_per_sph: float,
) -> float:
    """Bytes of a scene of ``n_sph`` SPH particles, ``fluid_share`` of them fluid and
    ``markers_per_sph`` porous markers per SPH particle, at the given bytes per fluid
    row, boundary particle and marker."""
    n_fluid = fluid_share * n_sph
    return (
        n_fluid * per_fluid + (n_sph - n_fluid) * per_solid + markers_per_sph * n_sph * per_marker
    )


def largest_fitting(budget_bytes: float, bytes_per_sph: float) -> int:
    """The most SPH particles whose estimate fits ``budget_bytes``."""
    return int(budget_bytes // bytes_per_sph)


def compiled_memory(compiled) -> dict | None:
    """XLA's memory analysis of a compiled function (bytes), or None where unavailable."""
    try:
        m = compiled.memory_analysis()
    except Exception:  # not every backend or jaxlib provides it
        return None
    if m is None:
        return None
    keys = (
        "argument_size_in_bytes",
        "output_size_in_bytes",
        "temp_size_in_bytes",
        "alias_size_in_bytes",
        "generated_code_size_in_bytes",
    )
    return {k: int(getattr(m, k)) for k in keys if hasattr(m, k)}


def device_memory() -> dict | None:
    """The device's ``memory_stats`` (peak and current bytes in use), None on the CPU."""
    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:
        return None
    if not stats:
        return None
    keys = ("peak_bytes_in_use", "bytes_in_use", "bytes_limit", "largest_alloc_size")
    return {k: int(stats[k]) for k in keys if k in stats}


def allocation_memory(scene) -> dict | None:
    """Memory analysis of the neighbour allocation's search (``neighbors._search``) at the
    scene's cell capacity: its candidates per row are 3^D cells of that capacity."""
    f = scene.facts
    points = neighbors.union_positions(scene.particles.x, scene.boundary, f)
    grid = neighbors.CellGrid.of(f)
    if grid.per_side is None:
        return None
    capacity = int(int(neighbors._fullest_cell(points, f)) * 1.3)
    compiled = neighbors._search_jit.lower(points, f, capacity).compile()
    out = compiled_memory(compiled)
    if out is not None:  # its candidates and their mask are outputs, the list is built later
        out["bytes"] = out["temp_size_in_bytes"] + out["output_size_in_bytes"]
        out["cell_capacity"] = capacity
        out["candidates_per_row"] = capacity * 3**f.dim
    return out


def memory_record(scene, nbrs, chunk_compiled) -> dict:
    """(b): measured bytes by part, the model's, and the compiled temporaries."""
    f, bnd = scene.facts, scene.boundary
    itemsize = np.dtype(scene.particles.x.dtype).itemsize
    porous = bnd.porous
    width = int(nbrs.idx.shape[1])
    n_markers = 0 if porous is None else int(porous.x.shape[0])
    cells = 0 if porous is None or porous.grid is None else int(porous.grid.cell.size)
    measured = {
        "particles": nbytes(scene.particles),
        "boundary": nbytes(dataclasses.replace(bnd, porous=None)),
        "markers": 0 if porous is None else nbytes(porous),
        "neighbours": nbytes((nbrs.idx, nbrs.reference_position)),
    }
    measured["total"] = sum(measured.values())
    model = model_bytes(
        f.dim, itemsize, f.n_fluid, f.n_solid, n_markers, width, cells, bnd.relax_target is not None
    )
    rows = f.n_fluid + 2 * f.n_solid
    chunk = compiled_memory(chunk_compiled)
    rec = {
        "itemsize": itemsize,
        "row_width": width,
        "neighbour_rows": int(nbrs.idx.shape[0]),
        "n_markers": n_markers,
        "marker_lattice_cells": cells,
        "measured_bytes": measured,
        "model_bytes": model,
        "chunk_memory_analysis": chunk,
        "allocation_memory_analysis": allocation_memory(scene),
        "per_sph_particle": {k: v / f.n_particles for k, v in measured.items()},
    }
    if chunk is not None:
        rec["chunk_temp_per_row_slot"] = chunk["temp_size_in_bytes"] / (rows * width)
    alloc = rec["allocation_memory_analysis"]
    if alloc is not None:
        rec["allocation_bytes_per_row"] = alloc["bytes"] / (f.n_fluid + f.n_solid)
    return rec


def split_memory(scene, nbrs) -> dict:
    """XLA's temporaries [bytes] of one step, of one step without the neighbour update
    (its difference: the rebuild's cell search and compaction), and of the porous
    markers' stencil sums over the fluid rows (``marker_grid.sums``, two columns)."""
    from porisph_jax import marker_grid
    from porisph_jax.step import make_step

    f, args = scene.facts, (scene.particles, nbrs, scene.boundary, scene.params)

    def temp(fn, *a):
        m = compiled_memory(fn.lower(*a).compile())
        return None if m is None else m["temp_size_in_bytes"]

    out = {
        "step": temp(xla_options.jit(make_step(f)), *args),
        "step_without_neighbour_update": temp(
            xla_options.jit(make_step(f, update_neighbors=False)), *args
        ),
    }
    porous = scene.boundary.porous
    if porous is not None and porous.grid is not None:
        x = scene.particles.x[: f.n_fluid]
        props = jax.numpy.ones((f.n_porous, 2), x.dtype)
        sums = jax.jit(lambda x, g, p: marker_grid.sums(x, g, p, f.h, f.dim))
        out["marker_sums"] = temp(sums, x, porous.grid, props)
        out["marker_stencil"] = len(porous.grid.offsets)
    return out


# -- timing ------------------------------------------------------------------------------


def measure(
    cfg: SceneConfig,
    steps: int,
    repeats: int,
    flow_seconds: float,
    out=None,
    memory_only: bool = False,
    split: bool = False,
    coarse_cell: int | None = None,
    rec: dict | None = None,
) -> dict:
    """(a) for one config: build, compile, warm-up chunk, ``repeats`` timed chunks, into
    ``rec``. ``memory_only``: build and compile only (b); ``split``: also the memory
    analysis of a step without the neighbour update and of the marker stencil sums
    (:func:`split_memory`); ``coarse_cell``: the CG's coarse cells in d instead of the
    scheme's choice."""
    rec = {} if rec is None else rec
    rec.update(
        {
            "config": str(cfg.source),
            "dim": cfg.dim,
            "dx": cfg.scene.dx,
            "dtype": cfg.scene.dtype,
            "steps_per_chunk": steps,
            "chunks": repeats,
            "memory_only": memory_only,
            "load_before": os.getloadavg(),
        }
    )
    if cfg.dim == 3:
        rec["width"] = cfg.wall[0].max[1] - cfg.wall[0].min[1]
    t0 = time.perf_counter()
    scene = build_scene(cfg)
    if coarse_cell is not None:  # the scheme's choice replaced, to compare
        facts = dataclasses.replace(scene.facts, coarse_cell=coarse_cell)
        scene = dataclasses.replace(scene, facts=facts)
    f = scene.facts
    rec.update(
        build_s=time.perf_counter() - t0,
        n_fluid=f.n_fluid,
        n_wall=f.n_wall,
        n_thin=f.n_thin,
        n_particles=f.n_particles,
        n_porous_markers=f.n_porous,
        coarse_cell=f.coarse_cell,
        h_over_d=f.h_over_d,
    )
    _flush(out, rec, "built")
    multiplier = 1.3
    nbrs = neighbors.neighbor_fn(f, multiplier).allocate(
        neighbors.union_positions(scene.particles.x, scene.boundary, f)
    )
    params, boundary = scene.params, scene.boundary
    compiled: dict = {}

    def chunk_fn(nb):
        key = nb.idx.shape
        if key not in compiled:
            t = time.perf_counter()
            fn = xla_options.jit(simulate.make_chunk(f, steps))
            compiled[key] = fn.lower(scene.particles, nb, boundary, params).compile()
            rec.setdefault("compile_s", 0.0)
            rec["compile_s"] += time.perf_counter() - t
        return compiled[key]

    fn = chunk_fn(nbrs)
    rec["memory"] = memory_record(scene, nbrs, fn)
    if split:
        rec["memory"]["split"] = split_memory(scene, nbrs)
    rec["device_memory_compiled"] = device_memory()
    if memory_only:
        rec["load_after"] = os.getloadavg()
        _flush(out, rec, "done")
        return rec
    _flush(out, rec, "compiled")
    control = timestep.dt_control(cfg) if cfg.numerics.adaptive_dt else None
    particles, dt = scene.particles, float(params.dt)
    rec["dt_initial"] = dt
    times, stats_all, reallocations = [], [], 0
    while len(times) < repeats + 1:  # the first chunk is the warm-up
        params = params.set(dt=jax.numpy.asarray(dt, params.dt.dtype))
        fn = chunk_fn(nbrs)
        t = time.perf_counter()
        p, nb, stats = jax.block_until_ready(fn(particles, nbrs, boundary, params))
        elapsed = time.perf_counter() - t
        if bool(neighbors.overflowed(nb)):  # as simulate.run: more room, redo the chunk
            reallocations += 1
            multiplier *= 1.25
            nbrs = neighbors.neighbor_fn(f, multiplier).allocate(
                neighbors.union_positions(particles.x, boundary, f)
            )
            continue
        stats = jax.tree_util.tree_map(np.asarray, stats)
        particles, nbrs = p, nb
        times.append(elapsed)
        stats_all.append(stats)
        if control is not None:
            dt = float(control(stats, dt))
        rec["chunk_s"] = times
        _flush(out, rec, f"chunk {len(times)}")
    timed = stats_all[1:]
    cg = np.concatenate([s.cg_iters for s in timed])
    step_s = float(np.median(times[1:])) / steps
    flow_steps = math.ceil(flow_seconds / dt - 1e-9)
    rec.update(
        step_s=step_s,
        step_s_chunks=[t / steps for t in times[1:]],
        warmup_step_s=times[0] / steps,
        cg_iters_median=float(np.median(cg)),
        cg_iters_max=int(cg.max()),
        cg_iters_warmup_median=float(np.median(stats_all[0].cg_iters)),
        rebuilds=int(sum(int(np.sum(s.rebuilt)) for s in stats_all)),
        rebuilds_timed=int(sum(int(np.sum(s.rebuilt)) for s in timed)),
        reallocations=reallocations,
        max_speed=float(max(float(np.max(s.max_speed)) for s in stats_all)),
        nonfinite=int(sum(int(np.sum(s.nonfinite)) for s in stats_all)),
        row_width_end=int(nbrs.idx.shape[1]),
        dt_run=dt,
        dt_max=cfg.scene.dt,
        particle_steps_per_s=f.n_particles / step_s,
        flow_seconds=flow_seconds,
        flow_steps=flow_steps,
        projected_flow_hours=flow_steps * step_s / 3600.0,
        device_memory=device_memory(),
        load_after=os.getloadavg(),
    )
    _flush(out, rec, "done")
    return rec


_DOC: dict = {}


def _flush(out, rec, stage: str) -> None:
    """Rewrite the record file with ``rec`` at ``stage`` (a run cut short keeps it)."""
    rec["stage"] = stage
    if out is not None:
        io.write_json(out, _DOC)
    print(
        f"scale_3d: {rec.get('dim')}D d {rec.get('dx')} {stage} "
        f"({rec.get('n_particles', '?')} particles)",
        file=sys.stderr,
        flush=True,
    )


# -- summaries ---------------------------------------------------------------------------


def temp_fit(recs: list[dict]) -> dict:
    """The compiled chunk's temporaries as a fluid + b boundary particles [bytes each]:
    least squares over ``recs`` (3D records of one float type) where their compositions
    differ, else every SPH particle alike (a = b = temp / N)."""
    rows = [
        (
            r["n_fluid"],
            r["n_particles"] - r["n_fluid"],
            r["memory"]["chunk_memory_analysis"]["temp_size_in_bytes"],
        )
        for r in recs
        if (r.get("memory") or {}).get("chunk_memory_analysis")
    ]
    if not rows:
        return {"per_fluid": 0.0, "per_solid": 0.0, "scenes": 0, "how": "none"}
    a = np.array([[nf, ns] for nf, ns, _ in rows], float)
    t = np.array([tmp for *_, tmp in rows], float)
    if len(rows) >= 2 and np.linalg.matrix_rank(a) == 2:
        (per_f, per_s), *_ = np.linalg.lstsq(a, t, rcond=None)
        if per_f > 0 and per_s > 0:
            worst = float(np.max(np.abs(a @ [per_f, per_s] - t) / t))
            return {
                "per_fluid": float(per_f),
                "per_solid": float(per_s),
                "scenes": len(rows),
                "how": "least squares",
                "largest_misfit": worst,
            }
    per = float(t.sum() / a.sum())
    return {"per_fluid": per, "per_solid": per, "scenes": len(rows), "how": "per particle"}


def memory_estimates(
    recs: list[dict],
    target=TARGET,
    sizes=(0.8e6, 2.0e6),
    budgets=(("host_16GiB", 16 * GiB), ("gpu_80GiB", 80 * GiB)),
) -> dict:
    """(b) from the 3D records of one float type: bytes per fluid particle, boundary
    particle and porous marker (what a run keeps, :func:`model_bytes`, plus the chunk's
    temporaries, :func:`temp_fit`), the estimate at ``sizes`` SPH particles of
    ``target``'s composition, and the largest scene of that composition per budget."""
    last = max(recs, key=lambda r: r["n_particles"])
    mem = last["memory"]
    width, b, dim = mem["row_width"], mem["itemsize"], last["dim"]
    keep_f = model_bytes(dim, b, 1, 0, 0, width)["total"]
    keep_s = model_bytes(dim, b, 0, 1, 0, width, relax_target=False)["total"]
    keep_m = model_bytes(dim, b, 0, 0, 1, width)["total"]
    keep_m += 4 * mem["marker_lattice_cells"] / max(mem["n_markers"], 1)  # the lattice
    fit = temp_fit(recs)
    per_fluid, per_solid = keep_f + fit["per_fluid"], keep_s + fit["per_solid"]
    n_t = target["n_fluid"] + target["n_wall"]
    share, mps = target["n_fluid"] / n_t, target["n_markers"] / n_t
    per_sph = estimate_bytes(1.0, per_fluid, per_solid, keep_m, share, mps)
    keep_sph = estimate_bytes(1.0, keep_f, keep_s, keep_m, share, mps)
    return {
        "dtype": last["dtype"],
        "from": [f"d {r['dx']} W {r.get('width')} ({r['n_particles']})" for r in recs],
        "row_width": width,
        "composition": {"fluid_share": share, "markers_per_sph": mps, "of": target},
        "kept_bytes": {
            "per_fluid": keep_f,
            "per_solid": keep_s,
            "per_marker": keep_m,
            "per_sph": keep_sph,
        },
        "temp_fit": fit,
        "bytes_per_fluid": per_fluid,
        "bytes_per_solid": per_solid,
        "bytes_per_marker": keep_m,
        "bytes_per_sph_particle": per_sph,
        "estimate_GiB": {f"{n:.3g}": n * per_sph / GiB for n in sizes},
        "target_GiB": n_t * per_sph / GiB,
        "largest_sph_particles": {k: largest_fitting(v, per_sph) for k, v in budgets},
    }


def projection(rec: dict, target=TARGET, dt_max_at=None) -> dict:
    """The 2.5 s wall time of the target scene from a measured one: the step time scaled
    by the SPH particle count (linear in N, the CG iterations as measured), the steps at
    the target's dt (the config's dt_max scaled with d)."""
    n_t = target["n_fluid"] + target["n_wall"]
    step = rec["step_s"] * n_t / rec["n_particles"]
    dt = dt_max_at if dt_max_at is not None else rec["dt_max"] * target["dx"] / rec["dx"]
    steps = math.ceil(rec["flow_seconds"] / dt - 1e-9)
    hours = steps * step / 3600.0
    return {
        "target": target,
        "step_s": step,
        "dt": dt,
        "steps": steps,
        "hours": hours,
        "thesis_hours": THESIS["wall_hours"],
        "over_thesis": hours / THESIS["wall_hours"],
    }


def pair_2d(rec3: dict, recs2: list[dict]) -> dict:
    """(c): a 3D record against the 2D record nearest in SPH particles."""
    r2 = min(recs2, key=lambda r: abs(math.log(r["n_particles"] / rec3["n_particles"])))
    per3 = rec3["step_s"] / rec3["n_particles"]
    per2 = r2["step_s"] / r2["n_particles"]
    return {
        "dx_3d": rec3["dx"],
        "width_3d": rec3.get("width"),
        "n_3d": rec3["n_particles"],
        "dx_2d": r2["dx"],
        "n_2d": r2["n_particles"],
        "particle_steps_per_s_3d": 1.0 / per3,
        "particle_steps_per_s_2d": 1.0 / per2,
        "ratio_per_particle_step": per3 / per2,
        "cg_iters_3d": rec3["cg_iters_median"],
        "cg_iters_2d": r2["cg_iters_median"],
        "row_width_3d": rec3["memory"]["row_width"],
        "row_width_2d": r2["memory"]["row_width"],
        "target_ratio": 5.0,
        "passed": per3 / per2 <= 5.0,
    }


def _per(ap, values, keys, name):
    """One value for every key, or one per key."""
    if len(values) == 1:
        return list(values) * len(keys)
    if len(values) != len(keys):
        ap.error(f"{name} takes one value or one per d")
    return list(values)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs/caisson3d_case1.toml"))
    ap.add_argument("--dx", type=float, nargs="+", default=[0.04, 0.02])
    ap.add_argument(
        "--width",
        type=float,
        nargs="+",
        default=[0.2, 0.1],
        help="channel width [m] per d (one value: all)",
    )
    ap.add_argument(
        "--dtype",
        choices=("float32", "float64"),
        nargs="+",
        default=["float64"],
        help="float type per d (one value: all)",
    )
    ap.add_argument(
        "--dtype-2d",
        choices=("float32", "float64"),
        help="float type of the 2D runs (default: the first --dtype)",
    )
    ap.add_argument("--steps", type=int, default=5, help="steps per chunk")
    ap.add_argument("--repeats", type=int, default=3, help="timed chunks after the warm-up")
    ap.add_argument("--compare-2d", default=str(ROOT / "configs/caisson_case1.toml"))
    ap.add_argument("--dx-2d", type=float, nargs="+", default=[0.01, 0.005])
    ap.add_argument("--no-2d", action="store_true", help="skip (c)")
    ap.add_argument(
        "--coarse-cell-2d",
        type=int,
        nargs="*",
        default=[],
        help="also time the 2D runs with coarse CG cells of N d",
    )
    ap.add_argument(
        "--memory-dx",
        type=float,
        nargs="*",
        default=[],
        help="3D scenes only built and compiled, for (b)",
    )
    ap.add_argument("--memory-width", type=float, nargs="*", default=[0.62])
    ap.add_argument(
        "--memory-dtype", choices=("float32", "float64"), nargs="*", default=["float64"]
    )
    ap.add_argument(
        "--split-memory",
        action="store_true",
        help="also the memory analysis of a step without the neighbour update "
        "and of the marker sums (two more compilations per 3D scene)",
    )
    ap.add_argument("--flow-seconds", type=float, default=2.5)
    ap.add_argument("--json", default=str(ROOT / "benchmarks/results/scale_3d_cpu.json"))
    ap.add_argument("--note", default="", help="a note kept in the record")
    args = ap.parse_args(argv)
    widths, dtypes = (
        _per(ap, args.width, args.dx, "--width"),
        _per(ap, args.dtype, args.dx, "--dtype"),
    )
    m_widths = _per(ap, args.memory_width, args.memory_dx, "--memory-width")
    m_dtypes = _per(ap, args.memory_dtype, args.memory_dx, "--memory-dtype")
    out = args.json or None
    _DOC.clear()
    _DOC.update(
        script="benchmarks/scale_3d.py",
        argv=sys.argv[1:] if argv is None else list(argv),
        note=args.note,
        machine=job.machine(),
        thesis=THESIS,
        runs_3d=[],
        runs_2d=[],
    )
    if out:
        io.write_json(out, _DOC)
    runs = [(dx, w, t, False) for dx, w, t in zip(args.dx, widths, dtypes, strict=True)]
    runs += [(dx, w, t, True) for dx, w, t in zip(args.memory_dx, m_widths, m_dtypes, strict=True)]
    for dx, width, dtype, memory_only in runs:
        rec: dict = {}
        _DOC["runs_3d"].append(rec)
        measure(
            scene_config(args.config, dx, width, dtype),
            args.steps,
            args.repeats,
            args.flow_seconds,
            out,
            memory_only,
            args.split_memory,
            rec=rec,
        )
        if not memory_only:
            rec["projection_to_target"] = projection(rec)
        _flush(out, rec, "done")
        _DOC["memory_estimates"] = {
            t: memory_estimates([r for r in _DOC["runs_3d"] if r.get("memory") and r["dtype"] == t])
            for t in sorted({r["dtype"] for r in _DOC["runs_3d"] if r.get("memory")})
        }
    if not args.no_2d:
        dtype_2d = args.dtype_2d or dtypes[0]
        for dx in args.dx_2d:
            for cell in [None, *args.coarse_cell_2d]:
                rec = {"coarse_cell_set": cell}
                _DOC["runs_2d"].append(rec)
                measure(
                    scene_config(args.compare_2d, dx, None, dtype_2d),
                    args.steps,
                    args.repeats,
                    args.flow_seconds,
                    out,
                    coarse_cell=cell,
                    rec=rec,
                )
        same = [r for r in _DOC["runs_3d"] if r["dtype"] == dtype_2d and not r["memory_only"]]
        for cell in [None, *args.coarse_cell_2d]:
            twod = [r for r in _DOC["runs_2d"] if r["coarse_cell_set"] == cell]
            key = "ratio_3d_2d" if cell is None else f"ratio_3d_2d_coarse_cell_{cell}"
            _DOC[key] = [pair_2d(r, twod) for r in same]
    if out:
        io.write_json(out, _DOC)
    for r in _DOC["runs_3d"]:
        if r["memory_only"]:
            continue
        print(
            f"3D d {r['dx']} W {r['width']} {r['dtype']}: {r['n_particles']} particles, "
            f"{r['step_s']:.3g} s/step, CG {r['cg_iters_median']:.0f}, "
            f"2.5 s of flow {r['projected_flow_hours']:.3g} h"
        )
    for key in [k for k in _DOC if k.startswith("ratio_3d_2d")]:
        for r in _DOC[key]:
            print(
                f"{key}: 3D/2D per particle-step at {r['n_3d']} / {r['n_2d']} particles: "
                f"{r['ratio_per_particle_step']:.2f}"
            )
    for t, e in _DOC.get("memory_estimates", {}).items():
        print(
            f"{t}: {e['bytes_per_sph_particle']:.0f} B per SPH particle, "
            f"{e['target_GiB']:.1f} GiB at the target, largest {e['largest_sph_particles']}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
