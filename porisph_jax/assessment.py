"""The piping assessment of a run (METHOD.md §9): SPH against the steady solver.

For a scene with a ``[piping]`` table, after the run (``job.run_config``):

* the gauge heads of SPH (``gauges.Recorder``), time-averaged over the steady window,
  and of the steady Darcy-Forchheimer solver (``seepage``) on the same section
  (:func:`section_from_config`), their differences (RMS, max); the standard deviation
  of each SPH gauge over the window, and whether the window is steady (every one
  within ``piping.steady_tolerance``; the gauges that are not are listed);
* the hydraulic gradient on the porous markers (time-averaged), its magnitude, upward
  component, the critical gradient i_c = (Gs - 1) / (1 + e) of each marker's material
  and the safety factor; the exit zone summarised (mean and max |i|, where |i| > i_c)
  by both solvers, and the verdict;
* files: ``gauges.csv`` (the SPH gauge series), ``markers.h5`` (the averaged marker
  fields), and the figures ``piping_head.png``, ``piping_gradient.png`` (|i| with the
  markers above i_c in red, as the thesis' Fig. 5.10) and ``piping_velocity.png``.

The steady solver's grid spacing is min(d / 2, 5 mm) (``steady_spacing``).

A 3D scene is taken as its x-z section extruded across y (a channel with slip side
walls): the steady solver runs on that section (:func:`section_from_config`) and is
read at the (x, z) of the gauges, the markers and the exit box (:func:`section_xz`);
the SPH gradient's magnitude is the 3D norm of grad Piezo, over every marker across the
width; the figures show the markers of the mid-plane (:func:`mid_plane`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from porisph_jax import io, kernels, piping, seepage
from porisph_jax.config import SceneConfig
from porisph_jax.geometry import Box

STEADY_H_MAX = 0.005  # [m] the coarsest steady grid the assessment uses


def steady_spacing(cfg: SceneConfig) -> float:
    """Grid spacing of the steady solver for a run at d: min(d / 2, 5 mm)."""
    return min(0.5 * cfg.scene.dx, STEADY_H_MAX)


def basin_levels(cfg: SceneConfig) -> tuple[tuple[float, float, float], ...]:
    """(x_min, x_max, level) of the open water by x, for the steady solver: each basin's
    level holds from the middle of the solids between it and its neighbour basin (the
    caisson) or, without a solid between them, from the midpoint of the two basins."""
    order = sorted(cfg.basin, key=lambda b: b.x_min)
    if not order:
        raise ValueError(f"{cfg.source}: the piping assessment needs [[basin]] levels")
    cuts = []
    for left, right in zip(order[:-1], order[1:], strict=True):
        mids = [
            0.5 * (w.min[0] + w.max[0])
            for w in cfg.wall
            if w.shape == "box" and left.x_max <= w.min[0] and w.max[0] <= right.x_min
        ]
        cuts.append(float(np.mean(mids)) if mids else 0.5 * (left.x_max + right.x_min))
    bounds = [-math.inf, *cuts, math.inf]
    return tuple((bounds[k], bounds[k + 1], b.level) for k, b in enumerate(order))


def section_xz(points) -> np.ndarray:
    """(N, 2) the (x, z) of points (N, D) [m]: where the steady section is read."""
    p = np.asarray(points, float)
    return p[..., [0, -1]]


def _pile_xz(cfg: SceneConfig, k: int, wall) -> tuple[tuple[float, float], ...]:
    """The x-z segment of thin wall ``k``: a 2D segment as it is, a 3D rectangle with one
    edge along y and the other in the x-z plane as that other edge's segment."""
    if wall.start is not None:
        return (tuple(wall.start), tuple(wall.end))
    across = [e for e in (wall.edge1, wall.edge2) if abs(e[0]) + abs(e[2]) == 0.0]
    inplane = [e for e in (wall.edge1, wall.edge2) if e[1] == 0.0]
    if len(across) != 1 or len(inplane) != 1:
        raise ValueError(
            f"{cfg.source}: thin_wall[{k}]: the steady section takes a rectangle with one "
            f"edge along y and one in the x-z plane, got edges {wall.edge1}, {wall.edge2}"
        )
    o, e = wall.origin, inplane[0]
    return ((o[0], o[2]), (o[0] + e[0], o[2] + e[2]))


def section_from_config(cfg: SceneConfig) -> seepage.Section:
    """The steady solver's section of a scene: its one porous polygon (2D) or prism (3D,
    its x-z polygon) (the mound), the x-z extent of its solid boxes (the caisson), its thin
    walls' x-z segments (the sheet piles) and its basins' levels. Raises ValueError for
    another material count or shape, or a 3D thin wall that is no extruded segment."""
    shape = "polygon" if cfg.dim == 2 else "prism"
    if len(cfg.porous) != 1 or cfg.porous[0].shape != shape:
        raise ValueError(
            f"{cfg.source}: porous: the steady solver takes one porous {shape} (the mound), "
            f"the scene has {len(cfg.porous)} material(s)"
        )
    m = cfg.porous[0]
    return seepage.Section(
        mound=m.vertices,
        eps0=m.eps0,
        d50=m.d50,
        gs=m.gs,
        alpha=m.alpha,
        alpha_factor=m.alpha_factor,
        beta=m.beta,
        beta_factor=m.beta_factor,
        solids=tuple(
            ((w.min[0], w.min[-1]), (w.max[0], w.max[-1])) for w in cfg.wall if w.shape == "box"
        ),
        sheet_piles=tuple(_pile_xz(cfg, k, t) for k, t in enumerate(cfg.thin_wall)),
        levels=basin_levels(cfg),
        nu=cfg.physics.nu,
        g=float(np.linalg.norm(cfg.physics.gravity)),
    )


def exit_zone(cfg: SceneConfig) -> Box | None:
    """The ``[piping]`` exit box (D-dimensional), or None without one."""
    pp = cfg.piping
    return None if pp.exit_min is None else Box(pp.exit_min, pp.exit_max)


def section_zone(zone: Box) -> Box:
    """The x-z box of an exit box: the zone in the steady section."""
    return Box((zone.min[0], zone.min[-1]), (zone.max[0], zone.max[-1]))


def mid_plane(px, spacing: float) -> tuple[np.ndarray, float | None]:
    """(mask (N,), y_mid): the markers at ``px`` (N, D) [m] within half a marker spacing
    ``spacing`` [m] of the mid-plane y_mid = W / 2, the middle of their extent across y
    (a lattice whose mid-plane falls between two layers gives both); in 2D every marker
    and None."""
    p = np.asarray(px, float)
    if p.shape[1] == 2:
        return np.ones(len(p), bool), None
    y = p[:, 1]
    y_mid = 0.5 * (float(y.min()) + float(y.max()))
    return np.abs(y - y_mid) <= 0.5 * spacing * (1.0 + 1e-9), y_mid


def marker_criticals(cfg: SceneConfig, scene) -> np.ndarray:
    """(Np,) the critical gradient of each porous marker's material (§9)."""
    ic = np.array([float(piping.critical_gradient(m.gs, m.eps0)) for m in cfg.porous])
    return ic[np.asarray(scene.boundary.porous.material)]


def gauge_comparison(sph: np.ndarray, steady: np.ndarray) -> dict:
    """RMS and max |SPH - steady| of the gauge heads [m]."""
    diff = np.asarray(sph) - np.asarray(steady)
    return {"rms": float(np.sqrt(np.mean(diff**2))), "max": float(np.max(np.abs(diff)))}


def gradient_field(px, i_vec, i_c, steady, support: float) -> dict:
    """The SPH hydraulic gradient ``i_vec`` (N, D) on the markers at ``px`` (N, D) against
    the steady solver's (§9): ``rms``: RMS over the markers of |i|_SPH - |i|_steady, the
    steady value that of the grid cell holding the marker's (x, z); ``above_sph`` /
    ``above_steady``: markers where |i| > i_c by each solver; ``stray_above``: SPH
    markers above i_c farther than one kernel support (in x-z) from every steady cell
    above i_c (piping shown where the steady solver has none)."""
    g = steady.grid
    p2 = section_xz(px)
    ix = np.clip(np.floor((p2[:, 0] - g.x0) / g.h).astype(int), 0, g.nx - 1)
    iz = np.clip(np.floor((p2[:, 1] - g.z0) / g.h).astype(int), 0, g.nz - 1)
    ref = np.asarray(steady.gradient_norm)[iz, ix]
    mag = np.linalg.norm(np.asarray(i_vec), axis=1)
    ok = np.isfinite(ref) & np.isfinite(mag)
    above = mag > i_c
    cells = np.asarray(steady.gradient_norm) > float(np.min(i_c))
    centres = g.centres()[cells & np.isfinite(np.asarray(steady.gradient_norm))]
    stray = 0
    for point in p2[above & ok]:
        near = centres.size and np.min(np.linalg.norm(centres - point, axis=1)) <= support
        stray += 0 if near else 1
    return {
        "rms": float(np.sqrt(np.mean((mag[ok] - ref[ok]) ** 2))),
        "markers": int(ok.sum()),
        "above_sph": int(np.sum(above & ok)),
        "above_steady": int(np.sum((ref > i_c) & ok)),
        "stray_above": int(stray),
    }


def _zone_summary(points, i_vec, zone, i_c: float):
    return piping.exit_zone_summary(points, i_vec, zone, i_c).verdict()


def assess(cfg: SceneConfig, scene, recorder, out_dir: str | Path) -> dict:
    """The assessment dict of a finished run (module doc); writes its files to out_dir."""
    out_dir = Path(out_dir)
    pp = cfg.piping
    t, series = recorder.series()
    sph_gauges = recorder.window_gauges()
    spread = recorder.window_spread()
    _write_series(out_dir / "gauges.csv", t, series, pp.gauges)
    porous = np.asarray(scene.boundary.porous.wall) == 0.0  # not the wall markers
    fields = {k: v[porous] for k, v in recorder.mean().items()}
    px = np.asarray(scene.boundary.porous.x, float)[porous]
    grad = fields["gradient"]
    i_c = marker_criticals(cfg, scene)[porous]
    mag = np.asarray(piping.gradient_magnitude(grad))
    _write_markers(out_dir / "markers.h5", px, fields, i_c, recorder.samples)

    section = section_from_config(cfg)
    h = steady_spacing(cfg)
    steady = seepage.solve(section, h)
    steady_gauges = np.asarray(steady.head_at(section_xz(pp.gauges))) - pp.datum
    out = {
        "window": [pp.average_from, float(t[-1])],
        "samples": recorder.samples,
        "datum": pp.datum,
        "gauges": {
            "points": [list(g) for g in pp.gauges],
            "sph": sph_gauges.tolist(),
            "steady": steady_gauges.tolist(),
            **gauge_comparison(sph_gauges, steady_gauges),
            "window_std": spread.tolist(),
            "window_std_max": float(np.max(spread)),
            "window_steady": bool(np.max(spread) <= pp.steady_tolerance),
            "unsteady": [
                list(g) for g, s in zip(pp.gauges, spread, strict=True) if s > pp.steady_tolerance
            ],
        },
        "steady": {
            "h": h,
            "picard_iterations": steady.picard_iterations,
            "converged": steady.converged,
        },
        "i_c": float(np.min(i_c)),
        "markers_above_i_c": int(np.sum(mag > i_c)),
        "gradient_field": gradient_field(px, grad, i_c, steady, kernels.SUPPORT * scene.facts.h),
    }
    zone = exit_zone(cfg)
    if zone is not None:
        sph_zone = _zone_summary(px, grad, zone, float(np.min(i_c)))
        steady_zone = steady.exit_zone(section_zone(zone)).verdict()
        out["exit_zone"] = {
            "box": [list(pp.exit_min), list(pp.exit_max)],
            "sph": sph_zone,
            "steady": steady_zone,
            "mean_abs_ratio": sph_zone["mean_abs"] / steady_zone["mean_abs"],
        }
        out["verdict"] = _verdict(sph_zone, steady_zone)
    shown, y_mid = mid_plane(px, cfg.scene.dx / cfg.numerics.marker_refine)
    if y_mid is not None:
        out["mid_plane"] = {"y": y_mid, "markers": int(shown.sum())}
    plane = {k: v[shown] for k, v in fields.items()}
    _figures(out_dir, cfg, px[shown], plane, mag[shown], i_c[shown], steady, y_mid)
    return out


def _verdict(sph: dict, steady: dict) -> dict:
    """Piping when the exit zone's mean |i| exceeds i_c, by either solver (their words).

    [beyond the thesis] The mean, not the max: the gradient is singular where the
    caisson's impermeable base meets the wet crest (the steady max grows like
    h^-0.65 as its grid is refined, ``seepage``), so a max over the zone says more about
    the grid than about the mound. Where single points exceed i_c is reported too.
    """
    words = {}
    for name, zone in (("sph", sph), ("steady", steady)):
        state = "piping" if zone["mean_abs"] > zone["i_c"] else "no piping"
        words[name] = (
            f"{state}: exit-zone mean |i| {zone['mean_abs']:.3g} vs i_c = {zone['i_c']:.3g} "
            f"(max {zone['max_abs']:.3g} at {[round(c, 4) for c in zone['argmax']]}; "
            f"{zone['n_exceed']} of {zone['n_points']} points above i_c)"
        )
    piping_flags = [z["mean_abs"] > z["i_c"] for z in (sph, steady)]
    return {"piping": bool(any(piping_flags)), "criterion": "exit-zone mean |i| > i_c", **words}


def _write_series(path: Path, t, series, points) -> None:
    head = "t," + ",".join(f"g{k}({';'.join(f'{c:g}' for c in p)})" for k, p in enumerate(points))
    rows = [head] + [
        f"{ti:.6g}," + ",".join(f"{v:.6g}" for v in row) for ti, row in zip(t, series, strict=True)
    ]
    io.atomic_write_text(path, "\n".join(rows) + "\n")


def _write_markers(path: Path, px, fields: dict, i_c, samples: int) -> None:
    import h5py

    def write(tmp):
        with h5py.File(tmp, "w") as f:
            f["x"] = px
            for key, value in fields.items():
                f[key] = np.asarray(value)
            f["i_c"] = i_c
            f.attrs["samples"] = samples

    io.atomic_write(path, write)


def _figures(out_dir: Path, cfg, px, fields, mag, i_c, steady, y_mid=None) -> None:
    """The head, |i| (red above i_c) and velocity maps of SPH in x-z, with the steady
    heads; ``px`` (N, D) the markers drawn (in 3D those of the mid-plane ``y_mid``)."""
    from matplotlib.figure import Figure  # no pyplot: the caller's backend is left alone

    datum = cfg.piping.datum
    size = 2.0 * cfg.scene.dx / cfg.numerics.marker_refine
    where = "" if y_mid is None else f", mid-plane y = {y_mid:g} m"
    px = section_xz(px)

    def save(fig, name):
        io.atomic_write(out_dir / name, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))

    fig = Figure(figsize=(10, 6))
    axes = fig.subplots(2, 1, sharex=True)
    sc = axes[0].scatter(px[:, 0], px[:, 1], c=fields["head"], s=size * 400, cmap="viridis")
    fig.colorbar(sc, ax=axes[0], label="piezometric head [m]")
    axes[0].set_title(f"SPH, time-averaged (datum z = {datum:g} m{where})")
    g = steady.grid
    im = axes[1].pcolormesh(g.x, g.z, steady.head - datum, cmap="viridis", shading="nearest")
    fig.colorbar(im, ax=axes[1], label="piezometric head [m]")
    axes[1].set_title(f"steady Darcy-Forchheimer solver (h = {g.h * 1e3:g} mm)")
    for ax in axes:
        ax.set_aspect("equal")
        ax.set_ylabel("z [m]")
    axes[1].set_xlabel("x [m]")
    save(fig, "piping_head.png")

    fig = Figure(figsize=(10, 3.5))
    ax = fig.subplots()
    ok = mag <= i_c
    sc = ax.scatter(px[ok, 0], px[ok, 1], c=mag[ok], s=size * 400, cmap="Greys", vmin=0.0)
    ax.scatter(px[~ok, 0], px[~ok, 1], c="red", s=size * 400, label="|i| > i_c")
    fig.colorbar(sc, ax=ax, label="|i| [-]")
    ax.set_title(f"hydraulic gradient |i| (red: above i_c = {float(np.min(i_c)):.3g}{where})")
    ax.set_aspect("equal")
    ax.legend(loc="upper right")
    save(fig, "piping_gradient.png")

    fig = Figure(figsize=(10, 3.5))
    ax = fig.subplots()
    speed = np.linalg.norm(fields["velocity"], axis=1)
    u = section_xz(fields["velocity"])
    every = max(1, len(px) // 1500)
    q = ax.quiver(
        px[::every, 0], px[::every, 1], u[::every, 0], u[::every, 1], speed[::every], cmap="plasma"
    )
    fig.colorbar(q, ax=ax, label="Darcy velocity [m/s]")
    ax.set_title(f"Darcy velocity in the mound, time-averaged (SPH{where})")
    ax.set_aspect("equal")
    save(fig, "piping_velocity.png")
