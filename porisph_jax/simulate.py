"""Run a scene: ``lax.scan`` over chunks of steps, checks between chunks (STYLE.md habit 5).

Between two chunks (never inside jit) the driver checks the neighbour buffer (overflow:
reallocate with more room and redo the chunk), non-finite values (stop, naming the step,
the particle and the field, keeping the last good state) and hands the new state to the
observers (output writers, validation probes, progress).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from porisph_jax import neighbors
from porisph_jax.state import Particles, Scene
from porisph_jax.step import make_step


class SimulationError(RuntimeError):
    """A run stopped between chunks; ``last_good`` holds the state before the failure."""

    def __init__(self, message: str, last_good: Particles | None = None):
        super().__init__(message)
        self.last_good = last_good


def make_chunk(facts, n_steps: int, medium_fn=None):
    """``chunk(particles, nbrs, boundary, params) -> (particles, nbrs, stats)``, n_steps steps."""
    step = make_step(facts, medium_fn)

    def chunk(particles, nbrs, boundary, params):
        def body(carry, _):
            p, nb = carry
            p, nb, stats = step(p, nb, boundary, params)
            return (p, nb), stats

        (particles, nbrs), stats = lax.scan(body, (particles, nbrs), None, length=n_steps)
        return particles, nbrs, stats

    return chunk


@dataclass
class RunResult:
    """What a run produced: final state, per-step statistics and timings."""

    particles: Particles
    stats: dict[str, np.ndarray]
    wall_s: float
    compile_s: float
    steps: int
    reallocations: int = 0
    chunk_times: list[float] = field(default_factory=list)

    @property
    def rebuilds(self) -> int:
        return int(np.sum(self.stats["rebuilt"]))


def _first_nonfinite(particles: Particles, n_fluid: int):
    for name in ("x", "u", "p"):
        arr = np.asarray(getattr(particles, name))[:n_fluid]
        bad = ~np.isfinite(arr.reshape(n_fluid, -1)).all(axis=1)
        if bad.any():
            return name, int(np.argmax(bad))
    return None, None


def run(scene: Scene, t_end: float, *, chunk_steps: int = 50, observers=(),
        progress: bool = False, medium_fn=None, capacity_multiplier: float = 1.3) -> RunResult:
    """Advance ``scene`` to ``t_end`` [s] with its fixed dt; returns a ``RunResult``.

    ``observers``: callables ``obs(particles, stats_chunk)`` called after every chunk
    (including once with the initial state and ``None`` stats).
    """
    facts, params, boundary = scene.facts, scene.params, scene.boundary
    dt = float(params.dt)
    n_steps = max(1, math.ceil(round(t_end / dt, 9)))
    chunk_steps = max(1, min(chunk_steps, n_steps))
    n_chunks = math.ceil(n_steps / chunk_steps)
    nfn = neighbors.neighbor_fn(facts, capacity_multiplier)
    particles = scene.particles
    nbrs = nfn.allocate(neighbors.union_positions(particles.x, boundary, facts))

    def compile_chunk(nb):
        fn = jax.jit(make_chunk(facts, chunk_steps, medium_fn))
        t0 = time.perf_counter()
        compiled = fn.lower(particles, nb, boundary, params).compile()
        return compiled, time.perf_counter() - t0

    compiled, compile_s = compile_chunk(nbrs)
    for obs in observers:
        obs(particles, None)
    all_stats: list[dict] = []
    chunk_times: list[float] = []
    reallocations = 0
    i = 0
    while i < n_chunks:
        t0 = time.perf_counter()
        new_p, new_nb, stats = compiled(particles, nbrs, boundary, params)
        jax.block_until_ready(new_p)
        elapsed = time.perf_counter() - t0
        if bool(neighbors.overflowed(new_nb)):
            reallocations += 1
            nbrs = nfn.allocate(neighbors.union_positions(particles.x, boundary, facts),
                                extra_capacity=4)
            compiled, extra = compile_chunk(nbrs)
            compile_s += extra
            continue
        stats = jax.tree_util.tree_map(np.asarray, stats)
        if stats.nonfinite.any():
            k = int(np.argmax(stats.nonfinite > 0))
            name, idx = _first_nonfinite(new_p, facts.n_fluid)
            raise SimulationError(
                f"non-finite value at step {int(particles.step) + k + 1} (t = "
                f"{float(particles.t) + (k + 1) * dt:.6g} s): field '{name}' of fluid "
                f"particle {idx}; the last good state (step {int(particles.step)}) is kept",
                last_good=particles)
        chunk_times.append(elapsed)
        particles, nbrs = new_p, new_nb
        all_stats.append(stats.__dict__)
        for obs in observers:
            obs(particles, stats)
        i += 1
        if progress:
            print(f"\r  t = {float(particles.t):.4f} s  [{i}/{n_chunks}]  "
                  f"cg {int(np.median(stats.cg_iters))} it  max|u| "
                  f"{float(np.max(stats.max_speed)):.3g} m/s", end="", file=sys.stderr)
    if progress:
        print(file=sys.stderr)
    merged = {k: np.concatenate([s[k].reshape(-1) for s in all_stats]) for k in all_stats[0]}
    return RunResult(particles=particles, stats=merged, wall_s=float(np.sum(chunk_times)),
                     compile_s=compile_s, steps=n_chunks * chunk_steps,
                     reallocations=reallocations, chunk_times=chunk_times)


def jnp_dtype(name: str):
    """jnp dtype from its config name ('float32' | 'float64')."""
    return {"float32": jnp.float32, "float64": jnp.float64}[name]
