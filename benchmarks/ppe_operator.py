"""The matrix-free PPE operator against a compiled CSR product of the same matrix
(performance target: one application at most 2x the CSR time, 20,000 particles, 2D).

    python benchmarks/ppe_operator.py [--dx 0.005] [--dtype float32] [--repeats 7]
        [--inner 100] [--json benchmarks/results/ppe_operator_2d.json]

Builds the 2D hydrostatic tank at ``dx`` (d = 5 mm: 20,000 fluid rows), assembles its PPE
system at the initial state as the step does for open water (``scene_system``) and the
same matrix in scipy CSR (``to_csr``; tests/test_bench.py checks that the two products
agree to round-off). Times, back to back in one process and interleaved (the 2-core
machine is shared, so only ratios within a run mean much), the median over ``repeats``
of ``inner`` applications:

- ``matrix_free``: ``ppe.matvec`` inside a compiled ``fori_loop`` (as CG applies it);
- ``matrix_free_call``: one jitted call per application (dispatch included);
- ``csr``: scipy's compiled CSR kernel (``csr_matvec`` into a preallocated vector);
- diagnostics of what limits the operator: ``matrix_free_sequential_j`` (the same
  arrays with neighbour indices i, i+1, ...: no scattered gather), ``matrix_free_compact``
  (the rows cut to their nonzeros, padded to the widest row: no empty neighbour slots),
  ``matrix_free_cell_order`` (fluid particles renumbered by neighbour-search cell first),
  and ``compaction_per_step``, the cost of compacting the rows once (``compact_rows``,
  traced; per step in a solver) against the saving per application.
Prints and writes one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from scipy.sparse import _sparsetools

from porisph_jax import cases, free_surface, io, job, kernels, neighbors, ppe, xla_options
from porisph_jax.scene import build_scene


def scene_system(scene) -> ppe.System:
    """The PPE system of an open-water scene at its current state, as ``step`` builds it
    (fluid pairs, V = m / rho, free-surface rows Dirichlet, Neumann walls)."""
    f, x = scene.facts, scene.particles.x
    nbrs = neighbors.neighbor_fn(f).allocate(neighbors.union_positions(x, scene.boundary, f))
    pairs = neighbors.fluid_pairs(x, nbrs, f, scene.boundary)
    vol_all = scene.particles.mass / scene.params.rho
    eps = jnp.ones((f.n_fluid,), x.dtype)
    surface = free_surface.detect(
        vol_all, pairs, eps, f, free_surface.surface_geometry(vol_all, pairs), scene.boundary
    )
    return ppe.build_system(
        vol_all[: f.n_fluid], vol_all, pairs, ~surface, pairs.j < f.n_fluid, scene.params.beta_n
    )


def to_csr(system: ppe.System) -> sp.csr_matrix:
    """The matrix M of ``ppe.matvec`` in CSR: d_i on the diagonal, -c_ij off it (the
    empty neighbour slots, c_ij = 0, left out)."""
    coef, j = np.asarray(system.coef), np.asarray(system.j)
    n, k = coef.shape
    keep = coef.reshape(-1) != 0.0
    rows = np.repeat(np.arange(n), k)[keep]
    off = sp.csr_matrix((-coef.reshape(-1)[keep], (rows, j.reshape(-1)[keep])), shape=(n, n))
    return (off + sp.diags(np.asarray(system.diag))).tocsr().astype(coef.dtype)


def compact(system: ppe.System) -> ppe.System:
    """The same operator with each row's nonzeros first, cut to the widest row."""
    coef, j = np.asarray(system.coef), np.asarray(system.j)
    order = np.argsort(coef == 0.0, axis=1, kind="stable")
    width = int((coef != 0.0).sum(axis=1).max())
    take = lambda a: jnp.asarray(np.take_along_axis(a, order, axis=1)[:, :width])  # noqa: E731
    return dataclasses.replace(system, coef=take(coef), j=take(j))


def compact_rows(coef, j, width: int):
    """The traced form of :func:`compact` (what the solver would do every step): each
    row's nonzeros moved to the front by a scatter, cut to ``width``; also returns
    whether a row had more."""
    nz = coef != 0.0
    pos = jnp.cumsum(nz, axis=1) - 1
    slot = jnp.where(nz & (pos < width), pos, width)
    rows = jnp.arange(coef.shape[0])[:, None]
    put = lambda a: jnp.zeros((coef.shape[0], width + 1), a.dtype).at[rows, slot].set(a)  # noqa: E731
    return put(coef)[:, :width], put(j)[:, :width], jnp.any(pos[:, -1] >= width)


def cell_ordered(scene):
    """The scene with its fluid particles renumbered by neighbour-search cell (row-major
    over cells of size 2 hk + skin), i.e. spatially sorted."""
    f = scene.facts
    x = np.asarray(scene.particles.x[: f.n_fluid]) - np.asarray(f.origin)
    cell = np.floor(x / (kernels.SUPPORT * f.h + f.skin)).astype(np.int64)
    order = np.lexsort(cell.T[::-1])
    perm = np.concatenate([order, np.arange(f.n_fluid, f.n_particles)])
    p = scene.particles
    return dataclasses.replace(
        scene, particles=p.set(x=p.x[perm], u=p.u[perm], p=p.p[perm], mass=p.mass[perm])
    )


def repeated_matvec(inner: int):
    """Compiled ``v -> M^inner v`` (scaled each time), the way CG applies M."""

    @xla_options.jit
    def run(system, v):
        scale = jnp.asarray(1.0, v.dtype) / jnp.max(system.diag)
        return jax.lax.fori_loop(0, inner, lambda _, p: scale * ppe.matvec(system, p), v)

    return run


def csr_kernel(a: sp.csr_matrix, v: np.ndarray, inner: int):
    """``inner`` applications of scipy's compiled CSR kernel (y = A x, y preallocated)."""
    y = np.zeros_like(v)
    n = a.shape[0]

    def run():
        for _ in range(inner):
            y[:] = 0.0
            _sparsetools.csr_matvec(n, n, a.indptr, a.indices, a.data, v, y)
        return y

    return run


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dx", type=float, default=0.005)
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--inner", type=int, default=100)
    ap.add_argument("--json", default="benchmarks/results/ppe_operator_2d.json")
    args = ap.parse_args()
    cfg = job.with_resolution(cases.in_dtype(cases.load_case("hydrostatic"), args.dtype), args.dx)
    job.enable_dtype(cfg)
    scene = build_scene(cfg)
    system = scene_system(scene)
    a = to_csr(system)
    v_np = np.random.default_rng(0).standard_normal(a.shape[0]).astype(a.dtype)
    v = jnp.asarray(v_np)
    seq = np.minimum(np.arange(a.shape[0])[:, None] + np.arange(system.j.shape[1]), a.shape[0] - 1)
    variants = {
        "matrix_free": system,
        "matrix_free_sequential_j": dataclasses.replace(system, j=jnp.asarray(seq, jnp.int32)),
        "matrix_free_compact": compact(system),
        "matrix_free_cell_order": scene_system(cell_ordered(scene)),
    }
    loop = repeated_matvec(args.inner)
    one = xla_options.jit(ppe.matvec)
    runs = {k: (lambda s=s: loop(s, v).block_until_ready()) for k, s in variants.items()}

    def calls():
        for _ in range(args.inner):
            one(system, v).block_until_ready()

    runs["matrix_free_call"] = calls
    squeeze = xla_options.jit(compact_rows, static_argnums=2)
    width = variants["matrix_free_compact"].j.shape[1]

    def compaction():  # counted per application, like the others: divide by inner
        for _ in range(args.inner):
            jax.block_until_ready(squeeze(system.coef, system.j, width))

    runs["compaction_per_step"] = compaction
    runs["csr"] = csr_kernel(a, v_np, args.inner)
    for fn in runs.values():  # compile and warm up
        fn()
    times = {k: [] for k in runs}
    for _ in range(args.repeats):
        for k, fn in runs.items():
            t0 = time.perf_counter()
            fn()
            times[k].append((time.perf_counter() - t0) / args.inner)
    us = {k: 1e6 * float(np.median(t)) for k, t in times.items()}
    out = {
        "dx": args.dx,
        "dtype": args.dtype,
        "n_rows": int(a.shape[0]),
        "n_particles": scene.facts.n_particles,
        "width": int(system.j.shape[1]),
        "width_compact": int(variants["matrix_free_compact"].j.shape[1]),
        "nnz": int(a.nnz),
        "nnz_per_row": a.nnz / a.shape[0],
        "inner": args.inner,
        "repeats": args.repeats,
        "us_per_application": us,
        "ratio_to_csr": {k: v / us["csr"] for k, v in us.items() if k != "csr"},
        "compaction_break_even_cg_iterations": us["compaction_per_step"]
        / max(us["matrix_free"] - us["matrix_free_compact"], 1e-9),
        "target_ratio": 2.0,
        "passed": us["matrix_free"] <= 2.0 * us["csr"],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "machine": job.machine(),
    }
    if args.json:
        io.write_json(args.json, out)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
