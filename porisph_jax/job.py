"""A run as users start it: config -> scene -> simulate -> output folder.

Kept apart from the numerics (I/O only here): writes the HDF5/XDMF particle series
(``io.ParticleWriter``) and the free-surface profile, probe series and porous markers
(``outputs``) every ``output_every`` seconds, a checkpoint every
``checkpoint_frames`` frames, at the end and on a failure (``checkpoint``), and a
``summary.json``; ``run_config(..., restart=CHECKPOINT)`` continues a run.
"""

from __future__ import annotations

import platform
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from porisph_jax import (
    basins,
    checkpoint,
    gauges,
    io,
    neighbors,
    outputs,
    simulate,
    timestep,
    xla_options,
)
from porisph_jax.config import SceneConfig
from porisph_jax.scene import build_scene


def enable_dtype(cfg: SceneConfig) -> None:
    """Switch on 64-bit JAX when the config asks for float64, or has a ``[piping]``
    table, whose steady solver (``porisph_jax.seepage``) runs in float64 (before any
    array). A float32 scene stays float32 with x64 on: its arrays carry their dtype."""
    if cfg.scene.dtype == "float64" or cfg.piping is not None:
        jax.config.update("jax_enable_x64", True)


F32_CG_RTOL = 1.0e-5  # the tightest CG tolerance float32 reaches reliably


def reachable_cg_rtol(cfg: SceneConfig) -> SceneConfig:
    """A float32 config with ``numerics.cg_rtol`` raised to at least ``F32_CG_RTOL``, with a
    warning naming the value used (a float32 residual stalls near 1e-6 of |b|: a tighter
    tolerance runs CG to its cap every step); any other config as it is."""
    rtol = cfg.numerics.cg_rtol
    if cfg.scene.dtype != "float32" or rtol >= F32_CG_RTOL:
        return cfg
    warnings.warn(
        f"{cfg.source}: scene.dtype = \"float32\" reaches no CG tolerance below "
        f"{F32_CG_RTOL:g}: numerics.cg_rtol = {rtol:g} is raised to {F32_CG_RTOL:g} "
        '(scene.dtype = "float64" solves tighter)',
        stacklevel=2,
    )
    return cfg.override({"numerics.cg_rtol": F32_CG_RTOL})


def with_resolution(
    cfg: SceneConfig, dx: float | None = None, t_end: float | None = None
) -> SceneConfig:
    """Override d (and scale dt with it, keeping the CFL number) and/or t_end."""
    changes = {}
    if dx is not None:
        changes["dx"] = float(dx)
        changes["dt"] = cfg.scene.dt * float(dx) / cfg.scene.dx
    if t_end is not None:
        changes["t_end"] = float(t_end)
        pp = cfg.piping
        if pp is not None and pp.average_from >= float(t_end):
            warnings.warn(
                f"{cfg.source}: t_end = {float(t_end):g} s ends before the steady window "
                f"(piping.average_from = {pp.average_from:g} s): the gauges and gradients "
                f"are averaged over the second half of the run instead",
                stacklevel=2,
            )
            cfg = cfg.override(
                {"scene.t_end": float(t_end), "piping.average_from": 0.5 * float(t_end)}
            )
    return cfg.replace(**changes) if changes else cfg


def chunk_steps(cfg: SceneConfig) -> int:
    """Steps per scan chunk: the config's chunk, cut to one output interval."""
    per_output = max(1, round(cfg.scene.output_every / cfg.scene.dt))
    return max(1, min(cfg.numerics.chunk, per_output))


def machine() -> dict:
    """Where a run ran (recorded with every result)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import os

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "jax": jax.__version__,
        "device": str(jax.devices()[0]),
        "python": platform.python_version(),
        "xla_cpu_ynn_fusions": xla_options.ynn_fusions(),  # off by default (xla_options)
    }


def rebuild_seconds(scene) -> float:
    """Median time of one forced neighbour-list rebuild minus a no-rebuild update [s]."""
    facts = scene.facts
    nfn = neighbors.neighbor_fn(facts)
    x0 = neighbors.union_positions(scene.particles.x, scene.boundary, facts)
    nbrs = nfn.allocate(x0)
    update = xla_options.jit(lambda x, nb: nb.update(x).idx)
    shift = jnp.zeros_like(x0).at[: facts.n_fluid].add(facts.skin + 0.1 * facts.dx)
    x1 = x0 + shift
    for x in (x0, x1):
        jax.block_until_ready(update(x, nbrs))

    def timed(x):
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            jax.block_until_ready(update(x, nbrs))
            times.append(time.perf_counter() - t0)
        return float(np.median(times))

    return max(0.0, timed(x1) - timed(x0))


def stats_summary(result: simulate.RunResult, scene) -> dict:
    """Solver statistics of a run (CG, divergence, volume, speed, rebuilds)."""
    st = result.stats
    vol = st["volume"]
    t_rebuild = rebuild_seconds(scene)
    return {
        "steps": result.steps,
        "cg_rtol": float(f"{float(scene.params.cg_rtol):.7g}"),  # float32 holds 7 digits
        "cg_iters_median": float(np.median(st["cg_iters"])),
        "cg_iters_max": int(np.max(st["cg_iters"])),
        "cg_residual_max": float(np.max(st["cg_residual"])),
        "max_div_max": float(np.max(st["max_div"])),
        "volume_drift": float(abs(vol[-1] - vol[0]) / vol[0]),
        "density_error_mean": float(np.mean(st["density_error"])),
        "density_error_max": float(np.max(st["density_error_max"])),
        "max_speed": float(np.max(st["max_speed"])),
        "cfl_max": float(np.max(st["cfl"])),
        "neighbour_rebuilds": result.rebuilds,
        "neighbour_reallocations": result.reallocations,
        "rebuild_s": t_rebuild,
        "rebuild_share": float(result.rebuilds * t_rebuild / max(result.wall_s, 1e-12)),
        "step_ms": 1e3 * result.wall_s / max(result.steps, 1),
        "wall_held_total": int(np.sum(st["wall_held"])) if "wall_held" in st else 0,
    }


def frame_fields(particles, scene) -> dict:
    """Fields written per output frame."""
    return {
        "x": np.asarray(particles.x),
        "u": np.asarray(particles.u),
        "p": np.asarray(particles.p),
    }


def frame_steps(cfg: SceneConfig) -> int:
    """Steps between two output frames: a whole number of chunks, frames at its multiples."""
    steps = chunk_steps(cfg)
    return steps * max(1, round(cfg.scene.output_every / (cfg.scene.dt * steps)))


def left_domain(result: simulate.RunResult, shown: int = 20) -> dict:
    """Fluid particles outside the neighbour box: at the end, at most per chunk, when first.

    ``particles``: the first ``shown`` of their fluid indices at the end.
    """
    first = next((step for step, count in result.outside if count), None)
    return {
        "count": result.n_outside,
        "max_per_chunk": max((count for _, count in result.outside), default=0),
        "first_step": first,
        "particles": result.outside_ids[:shown].tolist(),
    }


def _writer(out_dir: Path, cfg: SceneConfig, scene, restart_step: int | None):
    """The output series: a new one, or (restart) the one on disk cut at ``restart_step``.

    Returns ``(writer, reopened)``; a restart into a folder without the series starts one.
    """
    name, kind = cfg.scene.name, np.asarray(scene.kind)
    static = out_dir / f"{name}.h5"
    if restart_step is not None and static.exists():
        writer = io.ParticleWriter.reopen(out_dir, name, drop_after=restart_step)
        if writer.n != len(kind):
            raise checkpoint.CheckpointError(
                static,
                "n_particles",
                f"the series in {out_dir} has {writer.n} particles, the scene {len(kind)}: "
                "restart into another folder (--out)",
            )
        return writer, True
    return io.ParticleWriter(out_dir, name, kind, cfg.scene.dim), False


def _restart_point(path, scene, cfg: SceneConfig):
    """Read, check and restore a checkpoint; returns ``(Checkpoint, Carry)``."""
    ckpt = checkpoint.read(path)
    carry = checkpoint.restore(ckpt, scene)
    n_steps = simulate.steps_to(cfg.scene.t_end, cfg.scene.dt)
    if ckpt.step >= n_steps:
        raise checkpoint.CheckpointError(
            path,
            "step",
            f"the checkpoint is at step {ckpt.step} (t = {ckpt.t:g} s), the run ends at step "
            f"{n_steps} (t_end = {cfg.scene.t_end:g} s): raise t_end (--t-end) to go on",
        )
    steps = chunk_steps(cfg)
    if ckpt.chunk_steps != steps or ckpt.step % steps:
        warnings.warn(
            f"{path}: written with chunks of {ckpt.chunk_steps} steps at step {ckpt.step}, "
            f"this run uses chunks of {steps}: the restart is valid but not bit-exact "
            "(keep numerics.chunk and scene.output_every)",
            stacklevel=3,
        )
    return ckpt, carry


def run_config(
    cfg: SceneConfig,
    out_dir: str | Path,
    *,
    progress: bool = True,
    observers=(),
    restart: str | Path | None = None,
) -> dict:
    """Run ``cfg`` and write its outputs into ``out_dir``; returns the summary dict.

    Writes a checkpoint (``out_dir/checkpoint.h5``, see ``porisph_jax.checkpoint``)
    every ``scene.checkpoint_frames`` output frames, at the end, and on a
    ``SimulationError`` (the last good state; the error is raised again, naming the
    file). ``restart``: a checkpoint of a run of the same scene to continue from; the
    output series in ``out_dir`` is cut at its step and continued.
    """
    cfg = reachable_cg_rtol(cfg)
    enable_dtype(cfg)
    scene = build_scene(cfg)  # input errors stop here, before any output or compilation
    out_dir = Path(out_dir)
    steps, per_frame = chunk_steps(cfg), frame_steps(cfg)
    per_checkpoint = per_frame * cfg.scene.checkpoint_frames
    ckpt_path = out_dir / checkpoint.FILE_NAME
    start, restart_info = None, None
    if restart is not None:  # checked before anything is written
        ckpt, start = _restart_point(restart, scene, cfg)
        restart_info = {
            "checkpoint": str(restart),
            "step": ckpt.step,
            "t": ckpt.t,
            "reason": ckpt.reason,
            "chunk_steps": ckpt.chunk_steps,
        }
    out_dir.mkdir(parents=True, exist_ok=True)
    if restart is None and ckpt_path.exists():
        ckpt_path.unlink()  # a new run: the old checkpoint is of another run
    writer, reopened = _writer(out_dir, cfg, scene, None if start is None else ckpt.step)
    measured = outputs.FrameOutputs(cfg, scene, out_dir, None if start is None else ckpt.step)
    write_times: list[float] = []
    next_t = {"t": 0.0}

    def write(particles, stats):
        if stats is None and reopened:
            return  # the frame at the restart step (if any) is on disk already
        t = float(particles.t)
        if cfg.numerics.adaptive_dt:  # by time: adaptive chunks do not last a fixed time
            due = stats is None or t >= next_t["t"] - 1e-9 * cfg.scene.output_every
        else:
            due = stats is None or int(particles.step) % per_frame == 0
        if due:
            writer.write_frame(t, int(particles.step), frame_fields(particles, scene))
            measured(particles)
            next_t["t"] = t + cfg.scene.output_every

    def save(carry, reason="output", message=""):
        t0 = time.perf_counter()
        checkpoint.save(ckpt_path, carry, scene, chunk_steps=steps, reason=reason, message=message)
        write_times.append(time.perf_counter() - t0)

    def periodic(carry):
        if per_checkpoint and int(carry.particles.step) % per_checkpoint == 0:
            save(carry)

    control = basins.Controller(cfg.basin, cfg.scene.dx, scene.facts.n_fluid, cfg.physics.rho)
    recorder = None
    if cfg.piping is not None:
        pp = cfg.piping
        recorder = gauges.Recorder(scene, pp.gauges, pp.datum, pp.average_from)
        observers = (recorder, *observers)
    try:
        result = simulate.run(
            scene,
            cfg.scene.t_end,
            chunk_steps=steps,
            observers=(write, *observers),
            progress=progress,
            start=start,
            checkpoint=periodic,
            dt_control=timestep.dt_control(cfg) if cfg.numerics.adaptive_dt else None,
            adjust=control if cfg.basin else None,
        )
    except simulate.SimulationError as err:
        if err.carry is None:
            raise
        save(err.carry, "failure", str(err))
        io.write_summary(
            out_dir,
            {
                "scene": cfg.scene.name,
                "config": str(cfg.source),
                "status": "failed",
                "error": str(err),
                "checkpoint": {"file": ckpt_path.name, "step": int(err.carry.particles.step)},
                "restart": restart_info,
                "frames": len(writer.frames),
                "machine": machine(),
            },
        )
        raise simulate.SimulationError(
            f"{err}; the last good state (step {int(err.carry.particles.step)}) is saved in "
            f"{ckpt_path} (porisph run CONFIG --restart {ckpt_path})",
            last_good=err.last_good,
            carry=err.carry,
        ) from None
    periodic_writes = len(write_times)
    save(result.carry, "end")
    summary = {
        "scene": cfg.scene.name,
        "config": str(cfg.source),
        "status": "finished",
        "dx": cfg.scene.dx,
        "dt": cfg.scene.dt,
        "t_end": float(result.particles.t),
        "dtype": cfg.scene.dtype,
        "n_fluid": scene.facts.n_fluid,
        "n_particles": scene.facts.n_particles,
        "wall_s": result.wall_s,
        "compile_s": result.compile_s,
        "frames": len(writer.frames),
        "output": {
            "xdmf": writer.xdmf_path.name,
            "hdf5": f"{cfg.scene.name}.h5",
            **measured.files(),
        },
        "checkpoint": {
            "file": ckpt_path.name,
            "every_frames": cfg.scene.checkpoint_frames,
            "writes": periodic_writes + 1,
            "write_s_max": max(write_times),
        },
        "restart": restart_info,
        "left_domain": left_domain(result),
        "solver": stats_summary(result, scene),
        "machine": machine(),
    }
    if cfg.basin:
        summary["basins"] = basin_summary(cfg, control)
    if recorder is not None:
        from porisph_jax import assessment  # matplotlib and the steady solver: only here

        summary["piping"] = assessment.assess(cfg, scene, recorder, out_dir)
        gauge = summary["piping"]["gauges"]
        if not gauge["window_steady"]:
            warnings.warn(
                f"{cfg.source}: the steady window is not steady: gauge heads vary by up to "
                f"{gauge['window_std_max']:.3g} m (standard deviation; piping."
                f"steady_tolerance = {cfg.piping.steady_tolerance:g} m) at "
                f"{', '.join(str(tuple(g)) for g in gauge['unsteady'])}; their window means "
                f"are no steady heads (summary.json piping.gauges.window_std)",
                stacklevel=2,
            )
    io.write_summary(out_dir, summary)
    return summary


def basin_summary(cfg: SceneConfig, control: basins.Controller) -> dict:
    """Levels of the basins: targets, the last value, and over the steady window
    (``piping.average_from`` to the end; the whole run without [piping]) the mean and the
    largest deviation from the target; particles moved."""
    start = cfg.piping.average_from if cfg.piping is not None else 0.0
    t = np.array([h[0] for h in control.history])
    lv = np.array([h[2] for h in control.history]).reshape(len(t), len(cfg.basin))
    keep = t >= start - 1e-9
    out = {"moved_total": int(sum(h[1] for h in control.history)), "window_from": start}
    for k, b in enumerate(cfg.basin):
        window = lv[keep, k] if keep.any() else lv[-1:, k]
        out[b.name] = {
            "target": b.level,
            "last": float(lv[-1, k]),
            "window_mean": float(window.mean()),
            "window_max_deviation": float(np.max(np.abs(window - b.level))),
        }
    return out


def basin_level_error(summary_basins: dict) -> float:
    """The larger |window mean - target| of the basins of a :func:`basin_summary` [m]."""
    names = [k for k, v in summary_basins.items() if isinstance(v, dict)]
    return max(abs(summary_basins[n]["window_mean"] - summary_basins[n]["target"]) for n in names)
