"""Batched runs and parameter sweeps: ``porisph sweep CONFIG --set KEY=V1,V2,...``.

Every combination of the ``--set`` values (their Cartesian product) is a variant. The
keys split in two:

* traced keys (``differentiable.TRACED_KEYS``: alpha, beta, D50 per material, CM, the
  relaxation alpha_r, viscosity, ...) keep the particle layout: all their variants run
  as one ``jax.vmap`` batch of ``differentiable.Model.outputs``, its rows spread over
  every visible device (``porisph_jax.devices``);
* any other config key (levels, geometry, d, eps0, ...) changes the layout: its
  variants build their own scene and run one after another, each with the batch of the
  traced variants.

Each variant runs to t_end in one compiled call (no output frames) and gives a summary
(:func:`summarise`). A scene with level-controlled basins or a ``[piping]`` table (the
caisson) runs every variant as the job does instead, one after another, each with its
outputs and the piping summary (:func:`job_summary`). :func:`write` puts one summary
per variant and a combined ``sweep.csv`` / ``sweep.json`` into the output folder.
"""

from __future__ import annotations

import csv
import itertools
import time
from io import StringIO
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from porisph_jax import devices as devs
from porisph_jax import differentiable as dj
from porisph_jax import io, job, xla_options
from porisph_jax.config import ConfigError, SceneConfig
from porisph_jax.scene import build_scene
from porisph_jax.simulate import steps_to

DEFAULT_PROBES = (dj.Probe("velocity"),)


def parse_set(text: str, source: str = "--set") -> tuple[str, list]:
    """``"KEY=V1,V2,..."`` -> (KEY, [V1, V2, ...]) (numbers where they parse)."""
    if "=" not in text:
        raise ConfigError(
            source, text, "expected KEY=V1,V2,... (e.g. porous[0].alpha_factor=0.8,1.2)"
        )
    key, raw = text.split("=", 1)
    key = key.strip()
    items = [v.strip() for v in raw.split(",") if v.strip()]
    if not key or not items:
        raise ConfigError(source, text, "expected KEY=V1,V2,... with at least one value")
    values = []
    for item in items:
        try:
            values.append(int(item) if item.lstrip("-").isdigit() else float(item))
        except ValueError:
            values.append(item)
    return key, values


def split_keys(sets: dict) -> tuple[dict, dict]:
    """(traced, layout): the --set keys that are vmapped and those run in sequence."""
    traced = {k: v for k, v in sets.items() if dj.is_traced_key(k)}
    layout = {k: v for k, v in sets.items() if not dj.is_traced_key(k)}
    return traced, layout


def _product(sets: dict) -> list[dict]:
    keys = list(sets)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*sets.values())]


def _numeric(sets: dict, source: str) -> None:
    for key, values in sets.items():
        for v in values:
            if not isinstance(v, (int, float)):
                raise ConfigError(source, key, f"a traced parameter takes numbers, got {v!r}")


def batch_outputs(model: dj.Model, thetas, batched: bool = True, devices=None):
    """Rollouts of ``model`` at every row of ``thetas`` (B, K), checked (``dj.check``).

    batched: one ``jax.vmap`` call, its rows spread over ``devices`` (default: every
    visible device; ``porisph_jax.devices``); False: B calls of the same compiled
    function (one after another, on the default device). Returns (list of B numpy
    Rollouts, the model that had enough neighbour room, wall_s of the runs, compile_s).
    """
    size = len(thetas)
    mesh = devs.batch_mesh(devices) if batched else None
    thetas = devs.spread(thetas, mesh, model.scene.params.dt.dtype)
    timing = {"compile_s": 0.0}

    def make(m):
        def one(th):
            out = m.outputs(th)
            return out, dj.health(out.stats)

        def many(th):
            out = m.batch_outputs(th)
            return out, dj.health(out.stats)

        t0 = time.perf_counter()
        if batched:
            fn = xla_options.jit(many).lower(thetas).compile()
        else:
            single = xla_options.jit(one).lower(thetas[0]).compile()

            def fn(th):
                outs = [single(th[b]) for b in range(th.shape[0])]
                return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *outs)

        timing["compile_s"] += time.perf_counter() - t0

        def run(th):
            out = fn(th)
            jax.block_until_ready(out)
            return out

        return run

    build = dj.memo(make)
    build(model)  # compile outside the timed call
    t0 = time.perf_counter()
    out, model = dj.run(model, build, thetas)
    wall_s = time.perf_counter() - t0
    host = devs.unpad(jax.tree_util.tree_map(np.asarray, out), size)
    rollouts = [jax.tree_util.tree_map(lambda a, b=b: a[b], host) for b in range(size)]
    return rollouts, model, wall_s, timing["compile_s"]


def summarise(rollout, model: dj.Model) -> dict:
    """Scalar summary of one variant's rollout."""
    st = rollout.stats
    names = [p.kind + (str(list(p.at)) if p.at else "") for p in model.probes]
    volume = np.asarray(st.volume).reshape(-1)
    return {
        "steps": int(model.n_records * model.every),
        "t_end": float(model.times[-1]),
        "u_mean_final": float(rollout.records[-1][names.index("velocity")])
        if "velocity" in names
        else None,
        "probes_final": dict(zip(names, np.asarray(rollout.records[-1]).tolist(), strict=True)),
        "max_speed": float(np.max(st.max_speed)),
        "max_cfl": float(np.max(st.cfl)),
        "max_div": float(np.max(st.max_div)),
        "volume_drift": float(abs(volume[-1] - volume[0]) / volume[0]) if volume[0] else 0.0,
        "cg_iters_mean": float(np.mean(st.cg_iters)),
        "cg_iters_max": int(np.max(st.cg_iters)),
        "n_surface_final": int(np.asarray(st.n_surface).reshape(-1)[-1]),
        "rebuilds": int(np.sum(st.rebuilt)),
    }


def is_job_scene(cfg: SceneConfig) -> bool:
    """A scene whose runs need the job between chunks: level-controlled basins (moved
    particles) or the piping assessment (gauges, markers, the steady solver)."""
    return bool(cfg.basin) or cfg.piping is not None


def job_summary(summary: dict) -> dict:
    """The scalars of one job variant for the combined table: levels, gauges, exit zone
    (both solvers) and the verdict, beside the job's own ``summary.json`` entries."""
    row = {k: v for k, v in summary.items() if isinstance(v, (int, float, bool))}
    if summary.get("basins"):
        row["level_error_max"] = job.basin_level_error(summary["basins"])
    piping = summary.get("piping")
    if piping:
        zone = piping["exit_zone"]
        row.update(
            gauge_rms=piping["gauges"]["rms"],
            gauge_max=piping["gauges"]["max"],
            exit_mean_sph=zone["sph"]["mean_abs"],
            exit_max_sph=zone["sph"]["max_abs"],
            exit_mean_steady=zone["steady"]["mean_abs"],
            exit_max_steady=zone["steady"]["max_abs"],
            i_c=zone["sph"]["i_c"],
            piping_sph=bool(zone["sph"]["mean_abs"] > zone["sph"]["i_c"]),
        )
    return row


def _job_sweep(cfg: SceneConfig, sets: dict, out: Path, progress: bool) -> list[dict]:
    """Every variant (traced keys too) as a full job, one after another: the basins move
    particles between chunks, which a vmapped rollout cannot. A variant that fails (a
    ``simulate.SimulationError``: its job saved the last good state in its folder) is
    recorded with ``status = "failed"`` and its error, and the sweep goes on."""
    from porisph_jax.simulate import SimulationError

    results = []
    for i, values in enumerate(_product(sets)):
        variant_cfg = cfg.override(values)
        if progress:
            print(f"porisph sweep: variant {i}: {values}", flush=True)
        try:
            summary = job.run_config(variant_cfg, out / f"variant_{i:03d}", progress=progress)
        except SimulationError as err:
            print(f"porisph sweep: variant {i} failed: {err}", flush=True)
            results.append({"values": values, "status": "failed", "error": str(err)})
            continue
        results.append(
            {"values": values, "status": "finished", **job_summary(summary), "job": summary}
        )
    return results


def failed(results: list[dict]) -> list[int]:
    """Indices of the variants whose job failed (``_job_sweep``)."""
    return [i for i, r in enumerate(results) if r.get("status") == "failed"]


def sweep(
    cfg: SceneConfig,
    sets: dict,
    *,
    every: int = 10,
    probes=DEFAULT_PROBES,
    batched: bool = True,
    progress: bool = False,
    out: str | Path | None = None,
) -> list[dict]:
    """Run every variant of ``sets`` (key -> values); returns one summary per variant.

    A scene with basins or a ``[piping]`` table (:func:`is_job_scene`) runs each variant
    as the job does (``job.run_config`` into ``out/variant_NNN``, its outputs and
    figures included; ``out`` is then required); any other scene runs its traced
    variants as one vmap batch per layout."""
    cfg = job.reachable_cg_rtol(cfg)
    job.enable_dtype(cfg)
    if is_job_scene(cfg):
        if out is None:
            raise ConfigError(cfg.source, "out", "a sweep of a job scene needs an output folder")
        return _job_sweep(cfg, sets, Path(out), progress)
    traced, layout = split_keys(sets)
    _numeric(traced, cfg.source)
    first = {k: v[0] for k, v in traced.items()}
    n_dev = devs.n_devices(devs.batch_mesh()) if batched else 1
    results = []
    for lay in _product(layout) or [{}]:
        variant_cfg = cfg.override({**lay, **first}) if (lay or first) else cfg
        scene = build_scene(variant_cfg)
        keys = tuple(traced)
        n_steps = steps_to(variant_cfg.scene.t_end, float(scene.params.dt))
        model = dj.Model(scene, keys, n_steps, min(every, n_steps), tuple(probes))
        combos = _product(traced) or [{}]
        thetas = np.array([[c[k] for k in keys] for c in combos], float).reshape(len(combos), -1)
        if progress:
            print(
                f"porisph sweep: {lay or 'base layout'}: {len(combos)} traced variant(s), "
                f"{scene.facts.n_particles} particles, {n_steps} steps, {n_dev} device(s)",
                flush=True,
            )
        rollouts, model, wall_s, compile_s = batch_outputs(model, thetas, batched)
        for combo, ro in zip(combos, rollouts, strict=True):
            summary = {"values": {**lay, **combo}, **summarise(ro, model)}
            summary["batch"] = {
                "size": len(combos),
                "vmapped": batched,
                "devices": n_dev,
                "wall_s": wall_s,
                "compile_s": compile_s,
                "n_particles": scene.facts.n_particles,
            }
            results.append(summary)
    return results


def write(results: list[dict], out: str | Path) -> Path:
    """One ``variant_NNN/summary.json`` per variant, ``sweep.json`` and ``sweep.csv``.
    (A job variant's folder already holds the job's own ``summary.json``; the sweep's
    goes beside it as ``sweep_summary.json``.)"""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for i, res in enumerate(results):
        folder = out / f"variant_{i:03d}"
        folder.mkdir(exist_ok=True)
        name = "sweep_summary.json" if "job" in res else "summary.json"
        io.write_json(folder / name, res)
    io.write_json(out / "sweep.json", results)
    keys = list(results[0]["values"]) if results else []
    scalars = []  # over every variant: a failed one has none (an empty cell)
    for res in results:
        scalars += [k for k, v in res.items() if isinstance(v, (int, float)) and k not in scalars]
    status = any("status" in r for r in results)
    table = StringIO(newline="")
    writer = csv.writer(table)
    writer.writerow(["variant", *keys, *(["status"] if status else []), *scalars])
    for i, res in enumerate(results):
        state = [res.get("status", "")] if status else []
        cells = [res.get(k, "") for k in scalars]
        writer.writerow([i, *[res["values"][k] for k in keys], *state, *cells])
    io.atomic_write_text(out / "sweep.csv", table.getvalue())  # like every output file
    return out / "sweep.csv"
