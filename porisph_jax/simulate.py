"""Run a scene: ``lax.scan`` over chunks of steps, checks between chunks (STYLE.md habit 5).

Between two chunks (never inside jit) the driver checks the neighbour buffer (overflow:
reallocate with more room and redo the chunk), non-finite values (stop, naming the step,
the particle and the field, keeping the last good state), counts the fluid particles that
left the neighbour box, and hands the new state to the observers (output writers,
validation probes, progress) and to the ``checkpoint`` hook.

Restart: what the driver carries from one chunk to the next is a :class:`Carry`
(particles, neighbour list, capacity multiplier). ``run(..., start=carry)`` continues from
it exactly as the uninterrupted run would have: same chunk boundaries (chunks start at
multiples of ``chunk_steps`` counted from step 0), same neighbour buffer and reference
positions, hence the same particles bit for bit (``porisph_jax.checkpoint`` stores a
``Carry`` on disk).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import jax
import numpy as np
from jax import lax

from porisph_jax import neighbors, xla_options
from porisph_jax.progress import Progress
from porisph_jax.state import Particles, Scene, StepStats
from porisph_jax.step import make_step


@dataclass(frozen=True)
class Carry:
    """What the driver carries between chunks; enough to continue a run bit for bit.

    particles: the state after a chunk; nbrs: the jax-md neighbour list of that state
    (buffer ``idx``, ``reference_position`` of the last rebuild, static capacities);
    capacity_multiplier: the multiplier the next reallocation grows from.
    """

    particles: Particles
    nbrs: object
    capacity_multiplier: float


class SimulationError(RuntimeError):
    """A run stopped between chunks; ``last_good`` holds the state before the failure.

    ``carry`` holds the same state with its neighbour list (a :class:`Carry`, for a
    checkpoint), or None when the initial state itself was refused.
    """

    def __init__(
        self, message: str, last_good: Particles | None = None, carry: Carry | None = None
    ):
        super().__init__(message)
        self.last_good = last_good
        self.carry = carry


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
    """What a run produced: final state, per-step statistics and timings.

    steps: steps done by this call (after ``start`` for a restart); outside: per chunk,
    ``(step, count)`` of the fluid particles outside the neighbour box after it (they
    are not counted in ``StepStats.volume``); outside_ids: fluid indices outside at the end;
    carry: the final :class:`Carry` (to checkpoint or continue the run).
    """

    particles: Particles
    stats: dict[str, np.ndarray]
    wall_s: float
    compile_s: float
    steps: int
    reallocations: int = 0
    chunk_times: list[float] = field(default_factory=list)
    outside: list[tuple[int, int]] = field(default_factory=list)
    outside_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    carry: Carry | None = None

    @property
    def rebuilds(self) -> int:
        return int(np.sum(self.stats["rebuilt"]))

    @property
    def n_outside(self) -> int:
        """Fluid particles outside the neighbour box at the end of the run."""
        return int(self.outside_ids.size)


MAX_REALLOCATIONS = 8
CFL_LIMIT = 1.0
MAX_CFL_RETRIES = 6  # adaptive dt: redos of one chunk at a smaller step


def _more(done, n_steps, particles, t_end, dt, dt_control) -> bool:
    """Whether to run another chunk: steps left (fixed dt) or time left (adaptive)."""
    if dt_control is None:
        return done < n_steps
    return t_end - float(particles.t) > 1e-3 * dt


def _adaptive_chunk(t: float, t_end: float, dt: float, chunk_steps: int) -> tuple[int, float]:
    """Steps and dt of the next adaptive chunk: ``chunk_steps`` at dt, or the fewer steps
    that reach t_end with dt shrunk to end exactly there."""
    n = max(1, math.ceil(round((t_end - t) / dt, 9)))
    return (chunk_steps, dt) if n > chunk_steps else (n, (t_end - t) / n)


def _nonfinite_rows(particles: Particles, n_fluid: int):
    """(field, fluid index) of the first non-finite u, p or x; (None, None) if none."""
    for name in ("u", "p", "x"):
        arr = np.asarray(getattr(particles, name))[:n_fluid]
        bad = ~np.isfinite(arr.reshape(n_fluid, -1)).all(axis=1)
        if bad.any():
            return name, int(np.argmax(bad))
    return None, None


def outside_ids(particles: Particles, facts) -> np.ndarray:
    """Indices (sorted) of the fluid particles outside the neighbour box (numpy, no jit).

    Such particles left the domain: they are not counted in ``StepStats.volume`` and
    their neighbour search is meaningless; a periodic scene has none.
    """
    x = np.asarray(particles.x)[: facts.n_fluid]
    if facts.periodic:
        return np.zeros(0, np.int64)
    rel = x - np.asarray(facts.origin, x.dtype)
    inside = np.all((rel >= 0.0) & (rel < np.asarray(facts.box, x.dtype)), axis=-1)
    return np.flatnonzero(~inside)


def _describe_failure(step_fn, particles, nbrs, boundary, params, facts, n_fail: int):
    """Replay the chunk step by step from its last good state up to the failing step.

    Returns a message naming the step, the field, the particle, its position and the
    values of the field on its neighbours at the last good step.
    """
    p, nb = particles, nbrs
    for _ in range(n_fail):
        prev, prev_nb = p, nb
        p, nb, _ = step_fn(p, nb, boundary, params)
    name, idx = _nonfinite_rows(p, facts.n_fluid)
    if name is None:
        return f"step {int(p.step)}: non-finite value (not reproduced on replay)"
    x = np.asarray(prev.x[idx])
    row = np.asarray(prev_nb.idx[idx])
    row = row[row < facts.n_particles][:8]
    vals = np.asarray(getattr(prev, name))[row]
    return (
        f"non-finite '{name}' of fluid particle {idx} at step {int(p.step)} (t = "
        f"{float(p.t):.6g} s); at step {int(prev.step)} it was at x = {x.round(5).tolist()} "
        f"with {name} = {np.asarray(getattr(prev, name))[idx].tolist()}; its neighbours "
        f"{row.tolist()} had {name} = {vals.round(6).tolist()}"
    )


def steps_to(t_end: float, dt: float) -> int:
    """Total number of steps of a run to ``t_end`` (counted from step 0).

    ``dt`` may be a float32 value (``Params.dt``), off by up to 6e-8 relative: t_end / dt
    within 1e-6 relative of a whole number counts as that number (a float32 run to
    20 dt otherwise made 21 steps).
    """
    n = t_end / dt
    return max(1, math.ceil(n - 1e-6 * max(n, 1.0)))


def run(
    scene: Scene,
    t_end: float,
    *,
    chunk_steps: int = 50,
    observers=(),
    progress: bool = False,
    medium_fn=None,
    capacity_multiplier: float = 1.3,
    start: Carry | Particles | None = None,
    checkpoint=None,
    dt_control=None,
    adjust=None,
) -> RunResult:
    """Advance ``scene`` to ``t_end`` [s]; returns a ``RunResult``.

    With a fixed dt, runs up to step ceil(t_end / dt) in chunks of ``chunk_steps`` (the
    last one shorter) whose boundaries are multiples of ``chunk_steps`` counted from
    step 0. ``dt_control``: ``control(stats, dt) -> dt`` for an adaptive step
    (:func:`porisph_jax.timestep.dt_control`), called after every chunk; it changes only
    the traced ``Params.dt`` (nothing recompiles) and the run goes on until t_end, the
    last chunk's dt shrunk to end there.
    ``observers``: callables ``obs(particles, stats_chunk)`` called after every chunk
    (and once with the starting state and ``None`` stats). ``checkpoint``: callable
    ``checkpoint(carry)`` called after every chunk (after the observers) with the
    :class:`Carry` a restart needs. ``start``: continue from a :class:`Carry` (bit for
    bit as the uninterrupted run) or from bare ``Particles`` (the neighbour list is then
    allocated from their positions, with ``capacity_multiplier``: not bit-exact, see
    ``porisph_jax.checkpoint``); None starts from ``scene.particles``. Raises
    ``SimulationError`` (with ``last_good`` and ``carry``) for a non-finite starting
    state, a non-finite value or a CFL number above ``CFL_LIMIT`` during the run, or a
    neighbour buffer that keeps overflowing after ``MAX_REALLOCATIONS`` reallocations.
    With ``dt_control``, a chunk whose CFL number exceeds the limit is first redone from
    its start at a smaller step (up to ``MAX_CFL_RETRIES`` times in a row).
    ``adjust``: ``adjust(particles) -> particles``, applied to the state after every
    accepted chunk, before the observers and the checkpoint (the level control of
    :mod:`porisph_jax.basins`); it must be a deterministic function of the state.
    """
    facts, params, boundary = scene.facts, scene.params, scene.boundary
    if isinstance(start, Carry):
        particles, multiplier = start.particles, start.capacity_multiplier
    else:
        particles = scene.particles if start is None else start
        multiplier = capacity_multiplier
    name, idx = _nonfinite_rows(particles, facts.n_fluid)
    if name is not None:
        raise SimulationError(
            f"the {'initial' if start is None else 'starting'} state has a non-finite "
            f"'{name}' at fluid particle {idx}: fix the scene before running",
            None,
        )
    dt = float(params.dt)
    n_steps = steps_to(t_end, dt)
    first = int(particles.step)
    chunk_steps = max(1, min(chunk_steps, n_steps))
    nfn = neighbors.neighbor_fn(facts, multiplier)
    if isinstance(start, Carry):
        nbrs = start.nbrs
    else:
        nbrs = nfn.allocate(neighbors.union_positions(particles.x, boundary, facts))
    compiled: dict[int, object] = {}
    compile_s = 0.0

    def chunk_fn(n, nb):
        nonlocal compile_s
        key = (n, nb.idx.shape)
        if key not in compiled:
            fn = xla_options.jit(make_chunk(facts, n, medium_fn))
            t0 = time.perf_counter()
            compiled[key] = fn.lower(particles, nb, boundary, params).compile()
            compile_s += time.perf_counter() - t0
        return compiled[key]

    if first < n_steps:
        chunk_fn(min(chunk_steps - first % chunk_steps, n_steps - first), nbrs)
    for obs in observers:
        obs(particles, None)
    all_stats: list[dict] = []
    chunk_times: list[float] = []
    outside: list[tuple[int, int]] = []
    ids = outside_ids(particles, facts)
    reallocations = 0
    cfl_retries = 0
    done = first
    shown = Progress() if progress else None
    while _more(done, n_steps, particles, t_end, dt, dt_control):
        n = min(chunk_steps - done % chunk_steps, n_steps - done)
        if dt_control is not None:
            n, dt = _adaptive_chunk(float(particles.t), t_end, dt, chunk_steps)
            params = params.set(dt=jax.numpy.asarray(dt, params.dt.dtype))
        fn = chunk_fn(n, nbrs)
        t0 = time.perf_counter()
        new_p, new_nb, stats = fn(particles, nbrs, boundary, params)
        jax.block_until_ready(new_p)
        elapsed = time.perf_counter() - t0
        last_good = Carry(particles, nbrs, multiplier)
        if bool(neighbors.overflowed(new_nb)):
            reallocations += 1
            if reallocations > MAX_REALLOCATIONS:
                raise SimulationError(
                    f"the neighbour buffer overflowed {reallocations} times by step "
                    f"{int(particles.step)}: particles are packing (check dt and the "
                    f"scene)",
                    last_good=particles,
                    carry=last_good,
                )
            multiplier *= 1.25
            nfn = neighbors.neighbor_fn(facts, multiplier)
            nbrs = nfn.allocate(neighbors.union_positions(particles.x, boundary, facts))
            continue
        stats = jax.tree_util.tree_map(np.asarray, stats)
        if stats.nonfinite.any():
            k = int(np.argmax(stats.nonfinite > 0)) + 1
            message = _describe_failure(
                xla_options.jit(make_step(facts, medium_fn)),
                particles,
                nbrs,
                boundary,
                params,
                facts,
                k,
            )
            raise SimulationError(
                f"{message}; the last good state (step {int(particles.step)}) is kept",
                last_good=particles,
                carry=last_good,
            )
        if stats.cfl.max() > CFL_LIMIT:
            k = int(np.argmax(stats.cfl > CFL_LIMIT))
            if dt_control is not None and cfl_retries < MAX_CFL_RETRIES:
                # adaptive: redo the chunk from its start at a step that keeps the
                # measured speed below half the limit (a jet or splash that sped up
                # within the chunk), never more than half the step that failed
                cfl_retries += 1
                speed = max(float(stats.max_speed[k]), 1e-30)
                dt = min(0.5 * dt, 0.5 * CFL_LIMIT * facts.h / speed)
                continue
            raise SimulationError(
                f"CFL number {float(stats.cfl[k]):.3g} > {CFL_LIMIT} at step "
                f"{int(particles.step) + k + 1} (max speed {float(stats.max_speed[k]):.3g} m/s, "
                f"dt {dt:g} s, hk {facts.h:g} m): reduce dt below "
                f"{CFL_LIMIT * facts.h / max(float(stats.max_speed[k]), 1e-30):.3g} s",
                last_good=particles,
                carry=last_good,
            )
        chunk_times.append(elapsed)
        cfl_retries = 0
        particles, nbrs = new_p, new_nb
        if adjust is not None:
            particles = adjust(particles)
        done += n
        if dt_control is not None:
            dt = float(dt_control(stats, dt))
        all_stats.append(stats.__dict__)
        ids = outside_ids(particles, facts)
        outside.append((done, int(ids.size)))
        for obs in observers:
            obs(particles, stats)
        if checkpoint is not None:
            checkpoint(Carry(particles, nbrs, multiplier))
        if shown is not None:
            shown.update(
                float(particles.t),
                t_end,
                f"[{done}/{n_steps} steps]  cg {int(np.median(stats.cg_iters))} it  max|u| "
                f"{float(np.max(stats.max_speed)):.3g} m/s"
                + (f"  {ids.size} outside the domain" if ids.size else ""),
            )
    if shown is not None:
        shown.close()
    names = [f.name for f in dataclasses.fields(StepStats)]
    merged = {
        k: np.concatenate([s[k].reshape(-1) for s in all_stats]) if all_stats else np.zeros(0)
        for k in names
    }
    return RunResult(
        particles=particles,
        stats=merged,
        wall_s=float(np.sum(chunk_times)),
        compile_s=compile_s,
        steps=done - first,
        reallocations=reallocations,
        chunk_times=chunk_times,
        outside=outside,
        outside_ids=ids,
        carry=Carry(particles, nbrs, multiplier),
    )
