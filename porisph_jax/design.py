"""Sheet-pile design on the steady solver: piping safety against the reinforcement.

[beyond the thesis] The thesis leaves "the optimized design to determine the dimension
and position of the sheet piles" open. ``porisph design CONFIG`` studies it on the
steady Darcy-Forchheimer solver (``seepage``): a design is one geometry (no pile, a
sea-side pile at x_s, a harbour-side pile at x_h, or both, from the tip height z_tip
up to the caisson's base z_top) at one water-level difference dH (the higher basin's
level is the lower one's plus dH). For each design, on the exit zone of ``[piping]``
(METHOD.md §9):

    mean |i|, max |i|        over the active cells whose centre lies in the zone
    F = i_c / mean |i|       the design safety factor, i_c = (Gs - 1) / (1 + e)
    F_min = i_c / max |i|    the smallest cell safety factor in the zone
    q                        the discharge per metre: the inflow through the wet surface
    piping                   mean |i| > i_c (the assessment's criterion)

The design quantity is the exit-zone mean: where the caisson's impermeable base meets
the wet crest the gradient is singular (integrable), so the max |i| grows as the grid is
refined (as h^-0.65 on this section) while the mean converges
(``benchmarks/sheet_pile_design.py convergence``).

For each geometry the critical level difference dH_c (mean |i| = i_c) is found by the
secant method on dH (the mean grows nearly in proportion to dH: two or three batched
solves). :func:`gradients` gives d(mean |i|)/d(dH, alpha, beta, z_tip) by forward-mode
differentiation through the Picard iteration, the tip through a partly open face
(:func:`closure`). The chosen design is the least total pile length whose F is at
least ``target_safety`` at ``level_difference`` (ties: the larger F); its neighbours
are the next tips of the same layout and positions (:func:`neighbours`), which
:func:`sph_check` runs as SPH jobs.

Batching: every design of the study has the grid of the section without piles; a pile
only closes the east faces of the cells it crosses (``seepage.pile_cuts``, an (nz, nx)
bool array per geometry) and dH only moves the head on the faces to the higher water,
so the solves run as ``jax.vmap`` over (cuts, dH) arrays (:func:`batch_measures`), in
batches of one design per geometry (one compiled function per study, :func:`evaluate`).
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import math
import time
from dataclasses import dataclass
from io import StringIO
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from porisph_jax import assessment, io, seepage, xla_options
from porisph_jax.config import ConfigError, DesignSection, SceneConfig
from porisph_jax.operators import safe_norm
from porisph_jax.state import _pytree

Array = jax.Array

TOL = 1e-8  # [m] Picard stops when the head changes by less (of a 0.1 m head drop)
CG_RTOL = 1e-10  # of each linear solve
MAX_PICARD = 200
CG_MAXITER = 20000
ROOT_RTOL = 1e-6  # the critical level: |mean |i| - i_c| < ROOT_RTOL i_c
ROOT_MAXITER = 12


# --------------------------------------------------------------------------- the geometries


@dataclass(frozen=True)
class Geometry:
    """One pile arrangement: layout "none", "sea", "harbour" or "both"; the sea-side and
    harbour-side pile positions x [m] (None: no such pile); tip and top heights z [m]."""

    layout: str
    sea_x: float | None
    harbour_x: float | None
    tip: float | None
    top: float

    @property
    def xs(self) -> tuple[float, ...]:
        return tuple(x for x in (self.sea_x, self.harbour_x) if x is not None)

    @property
    def piles(self) -> tuple:
        """The sheet piles as ``seepage.Section.sheet_piles`` segments ((x, tip), (x, top))."""
        return tuple(((x, self.tip), (x, self.top)) for x in self.xs)

    @property
    def depth(self) -> float:
        """top - tip [m], 0 without piles."""
        return 0.0 if self.tip is None else round(self.top - self.tip, 12)

    @property
    def length(self) -> float:
        """The total pile length [m] (the cost the design minimises)."""
        return round(self.depth * len(self.xs), 12)

    @property
    def position(self) -> str:
        """The layout and positions, e.g. "both x=0.01/0.17" (the plots' line labels)."""
        if self.layout == "none":
            return "none"
        return f"{self.layout} x=" + "/".join(f"{x:g}" for x in self.xs)

    def row(self) -> dict:
        return {
            "layout": self.layout,
            "sea_x": self.sea_x,
            "harbour_x": self.harbour_x,
            "tip": self.tip,
            "depth": self.depth,
            "length": self.length,
        }


def geometry_of(row: dict, top: float) -> Geometry:
    """The geometry of a design row (``Geometry.row`` keys)."""
    return Geometry(row["layout"], row["sea_x"], row["harbour_x"], row["tip"], top)


def pile_top(cfg: SceneConfig) -> float:
    """The piles' top z [m]: ``design.top`` or the mound's highest vertex (the crest)."""
    d = cfg.design
    return d.top if d.top is not None else max(z for _, z in cfg.porous[0].vertices)


def geometries(spec: DesignSection, top: float) -> tuple[Geometry, ...]:
    """No pile first, then every layout x position x tip of ``spec``."""
    out = [Geometry("none", None, None, None, top)]
    for layout in spec.layouts:
        seas = spec.sea_x if layout in ("sea", "both") else (None,)
        harbours = spec.harbour_x if layout in ("harbour", "both") else (None,)
        for xs, xh, tip in itertools.product(seas, harbours, spec.tips):
            out.append(Geometry(layout, xs, xh, tip, top))
    return tuple(out)


def levels_of(spec: DesignSection) -> tuple[float, ...]:
    """The studied dH [m], sorted, the design's ``level_difference`` among them."""
    return tuple(sorted({*spec.level_differences, spec.level_difference}))


# --------------------------------------------------------------------------- the batched solve


@_pytree
@dataclass(frozen=True)
class Problem:
    """The arrays every design shares: the stencil without piles, ``high`` (4, nz, nx)
    the faces to the higher water, ``zone`` (nz, nx) the exit-zone cells; ``low`` the
    lower level [m]; ca, cb: a / alpha [1/s] and b / beta [1/m] (METHOD.md §1)."""

    base: seepage.Stencil
    high: Array
    zone: Array
    low: Array
    ca: Array
    cb: Array


@dataclass(frozen=True)
class Study:
    """The static facts of a study: the section (no piles), grid, problem, i_c, the
    Du Plessis alpha, beta of the mound, the exit-zone box and the config."""

    cfg: SceneConfig
    section: seepage.Section
    grid: seepage.Grid
    problem: Problem
    i_c: float
    alpha: float
    beta: float
    zone: object


def make_study(cfg: SceneConfig, h: float | None = None) -> Study:
    """The study of ``cfg``'s ``[design]`` on its section at grid spacing h (default
    ``design.h``). Raises ConfigError naming the key when the section cannot take it."""
    if cfg.design is None:
        raise ConfigError(cfg.source, "design", "missing: the study needs a [design] table")
    jax.config.update("jax_enable_x64", True)  # the steady solver runs in float64
    h = cfg.design.h if h is None else float(h)
    try:
        section = dataclasses.replace(assessment.section_from_config(cfg), sheet_piles=())
        grid = seepage.make_grid(section, h)
        base = seepage.make_stencil(section, grid)
    except ValueError as err:
        raise ConfigError(cfg.source, "design", f"the steady section: {err}") from None
    ranges = section.levels
    if len(ranges) != 2 or ranges[0][2] == ranges[1][2]:
        raise ConfigError(
            cfg.source,
            "basin",
            "the design study needs two [[basin]] levels (a higher and a lower water)",
        )
    high_level = max(r[2] for r in ranges)
    low_level = min(r[2] for r in ranges)
    level = np.asarray(base.level)
    high = np.asarray(base.wet) & (level == high_level)
    zone_box = assessment.exit_zone(cfg)
    inside = zone_box.contains(grid.centres().reshape(-1, 2)).reshape(grid.nz, grid.nx)
    zone = inside & np.asarray(base.active)
    if not zone.any():
        raise ConfigError(
            cfg.source, "piping.exit_min", f"no active cell in the exit zone at h = {h}"
        )
    alpha, beta = seepage.resistance(section)
    a, b = seepage.drag_coefficients(section)
    ca = a / alpha if alpha > 0 else 0.0
    cb = b / beta if beta > 0 else 0.0
    problem = Problem(
        base, jnp.asarray(high), jnp.asarray(zone), *(jnp.asarray(v) for v in (low_level, ca, cb))
    )
    return Study(cfg, section, grid, problem, section.critical_gradient(), alpha, beta, zone_box)


def cuts_of(study: Study, geoms) -> np.ndarray:
    """(G, nz, nx) bool: the east faces each geometry's piles cross (``seepage.pile_cuts``)."""
    try:
        sections = [dataclasses.replace(study.section, sheet_piles=g.piles) for g in geoms]
        return np.stack([seepage.pile_cuts(s, study.grid) for s in sections])
    except ValueError as err:
        raise ConfigError(study.cfg.source, "design", f"a pile: {err}") from None


def pile_columns(study: Study, geom: Geometry) -> np.ndarray:
    """(nx,) bool: the columns of east faces the geometry's piles cross (at any height)."""
    full = dataclasses.replace(geom, tip=study.section.floor)
    return cuts_of(study, [full])[0].any(axis=0)


def closure(columns, zc, tip, top, h):
    """(nz, nx) the closed fraction of each east face in ``columns`` (nx,) by piles from
    ``tip`` to ``top`` [m]: the part of the face [z_c - h/2, z_c + h/2] they cover over
    h (rows z_c (nz,)). 0 or 1 on every face when tip and top lie on grid faces (then the
    cuts of ``seepage.pile_cuts``); in between a partly open face, continuous in tip."""
    lo = jnp.maximum(tip, zc - 0.5 * h)
    hi = jnp.minimum(top, zc + 0.5 * h)
    covered = jnp.clip((hi - lo) / h, 0.0, 1.0)
    snap = seepage._SNAP  # round-off off a whole face: closed (or open) exactly
    covered = jnp.where(covered > 1.0 - snap, 1.0, jnp.where(covered < snap, 0.0, covered))
    return jnp.where(columns[None, :], covered[:, None], 0.0)


def stencil_with(p: Problem, closed_e, dh) -> seepage.Stencil:
    """The stencil of one design: the piles close the fraction ``closed_e`` (nz, nx) of
    each east face (bool cuts: wholly) and the same west face of the next cell (the
    face's open fraction scales its transmissibility); the faces to the higher water
    hold low + dH."""
    st = p.base
    c = jnp.asarray(closed_e, st.level.dtype)
    none = jnp.zeros_like(c)
    closed = jnp.stack([c, seepage.shift(c, seepage.W), none, none])
    level = jnp.where(p.high, p.low + dh, st.level)
    return seepage.Stencil(
        st.active, jnp.where(st.link, 1.0 - closed, 0.0), st.wet & (closed < 1.0), level
    )


@_pytree
@dataclass(frozen=True)
class Measures:
    """Per design: exit-zone mean and max |i| [-], discharge per metre [m^2/s], Picard
    solves, the last head change [m] and all CG iterations."""

    mean_abs: Array
    max_abs: Array
    discharge: Array
    picard: Array
    head_change: Array
    cg_iterations: Array


def measures(p: Problem, closed_e, dh, alpha, beta, h, g, tol=TOL, cg_rtol=CG_RTOL) -> Measures:
    """The steady solve (``seepage.picard``) of one design (``stencil_with``) and its
    exit-zone measures (module doc); differentiable in dh, alpha, beta and a float
    ``closed_e`` (forward mode)."""
    st = stencil_with(p, closed_e, dh)
    a, b = alpha * p.ca, beta * p.cb
    phi, (n, change, its, _, _) = seepage.picard(
        st, h, a, b, g, tol, 1.0, cg_rtol, MAX_PICARD, CG_MAXITER
    )
    mag = safe_norm(seepage.cell_gradient(phi, st, h))
    inzone = jnp.where(p.zone, mag, 0.0)
    q = seepage.face_flux(phi, seepage.cell_conductivity(phi, st, h, a, b, g), st)
    inflow = jnp.sum(jnp.where(st.wet & (q < 0.0), -q, 0.0))
    mean = jnp.sum(inzone) / jnp.sum(p.zone)
    return Measures(mean, jnp.max(inzone), inflow, n, change, its)


@xla_options.jit
def batch_measures(p: Problem, cuts, dhs, alpha, beta, h, g) -> Measures:
    """:func:`measures` of every design, cuts (B, nz, nx) and dhs (B,), in one vmap."""
    return jax.vmap(lambda c, d: measures(p, c, d, alpha, beta, h, g))(cuts, dhs)


_COMPILED: dict = {}  # (grid, batch) -> the compiled batch_measures


def evaluate(study: Study, cuts, dhs, batch: int | None = None) -> tuple[dict, dict]:
    """The measures of the designs (cuts (B, nz, nx), dhs (B,)) as numpy arrays, in
    vmapped chunks of ``batch`` designs (default all; the last chunk padded), and the
    timing: compile_s (the first call for a grid and batch compiles), wall_s and cpu_s
    (process CPU time, all threads) of the solves."""
    p, args = study.problem, (study.alpha, study.beta, study.grid.h, study.section.g)
    n = len(dhs)
    batch = n if batch is None else batch
    pad = (-n) % batch
    cuts = np.concatenate([np.asarray(cuts), np.repeat(np.asarray(cuts)[-1:], pad, axis=0)])
    dhs = np.concatenate([np.asarray(dhs, np.float64), np.repeat(np.asarray(dhs)[-1:], pad)])
    t0 = time.perf_counter()
    key = (study.grid, batch)
    if key not in _COMPILED:
        lowered = batch_measures.lower(
            p, jnp.asarray(cuts[:batch]), jnp.asarray(dhs[:batch]), *args
        )
        _COMPILED[key] = lowered.compile()
    compiled = _COMPILED[key]
    t1, c1 = time.perf_counter(), time.process_time()
    chunks = [
        compiled(p, jnp.asarray(cuts[k : k + batch]), jnp.asarray(dhs[k : k + batch]), *args)
        for k in range(0, n + pad, batch)
    ]
    jax.block_until_ready(chunks)
    timing = {
        "compile_s": t1 - t0,
        "wall_s": time.perf_counter() - t1,
        "cpu_s": time.process_time() - c1,
    }
    out = {
        k: np.concatenate([np.asarray(getattr(c, k)) for c in chunks])[:n]
        for k in (f.name for f in dataclasses.fields(Measures))
    }
    return out, timing


def critical_levels(study: Study, cuts, known, batch=None) -> tuple[np.ndarray, np.ndarray, int]:
    """dH_c (G,) [m] with exit-zone mean |i| = i_c for each geometry: the secant method
    on dH from the two known points ``known`` = ((dH, mean |i|), (dH, mean |i|)) of
    (G,) arrays (the origin, where no water flows, may be one), steps held to a quarter
    of the current dH below it, until |mean |i| - i_c| < ROOT_RTOL i_c. Returns (dH_c,
    the mean |i| there (G,), the batched solves)."""
    (x0, f0), (x1, f1) = ((np.asarray(x, np.float64), np.asarray(f) - study.i_c) for x, f in known)
    for k in range(1, ROOT_MAXITER + 1):
        dx = x1 - x0
        slope = (f1 - f0) / np.where(dx != 0.0, dx, 1.0)
        go = (slope > 0.0) & (np.abs(f1) >= ROOT_RTOL * study.i_c)
        step = np.where(go, f1 / np.where(go, slope, 1.0), 0.0)
        x0, f0, x1 = x1, f1, np.maximum(x1 - step, 0.25 * x1)
        f1 = evaluate(study, cuts, x1, batch)[0]["mean_abs"] - study.i_c
        if np.all(np.abs(f1) < ROOT_RTOL * study.i_c):
            break
    return x1, f1 + study.i_c, k


def gradients(study: Study, geom: Geometry, dh: float, tol=TOL, cg_rtol=CG_RTOL) -> dict:
    """d(exit-zone mean |i|) / d(dH [m], alpha, beta, and the tip height z_tip [m] of a
    geometry with piles) of one design by forward-mode differentiation through the
    Picard iteration (and its CG solves), with the mean. The tip enters through
    :func:`closure` (a partly open face): the mean is smooth in z_tip inside a cell and
    has a kink where the tip crosses a grid face, so differentiate at a tip inside one.
    With the tip and top on grid faces the mean is the study's (``seepage.pile_cuts``);
    between them a pile covers part of a face where the study's closes the whole."""
    p, h, g = study.problem, study.grid.h, study.section.g
    columns = jnp.asarray(pile_columns(study, geom) if geom.xs else np.zeros(study.grid.nx, bool))
    zc = jnp.asarray(study.grid.z)

    def mean(theta):
        closed = closure(columns, zc, theta[3], geom.top, h)
        return measures(p, closed, theta[0], theta[1], theta[2], h, g, tol, cg_rtol).mean_abs

    tip = geom.tip if geom.tip is not None else geom.top
    theta = jnp.array([dh, study.alpha, study.beta, tip], jnp.float64)
    value, jac = xla_options.jit(lambda t: (mean(t), jax.jacfwd(mean)(t)))(theta)
    names = ("dH", "alpha", "beta", "tip")[: 4 if geom.xs else 3]
    slopes = dict(zip(names, map(float, jac[: len(names)]), strict=True))
    return {"mean_abs": float(value), **slopes}


# --------------------------------------------------------------------------- the study


def run(cfg: SceneConfig, h: float | None = None, progress: bool = False) -> dict:
    """The whole study of ``cfg``'s ``[design]`` (module doc): a dict with the design
    rows, the geometries with their critical dH, the chosen design and its neighbours,
    the timings."""
    study = make_study(cfg, h)
    spec = cfg.design
    geoms = geometries(spec, pile_top(cfg))
    levels = levels_of(spec)
    cuts = cuts_of(study, geoms)
    gi, li = np.meshgrid(np.arange(len(geoms)), np.arange(len(levels)), indexing="ij")
    gi, li = gi.ravel(), li.ravel()
    dhs = np.asarray(levels)[li]
    if progress:
        print(
            f"porisph design: {len(gi)} designs ({len(geoms)} geometries x {len(levels)} "
            f"levels) on {study.grid.nz} x {study.grid.nx} cells, h = {study.grid.h:g} m",
            flush=True,
        )
    m, timing = evaluate(study, cuts[gi], dhs, batch=len(geoms))
    rows = []
    for k in range(len(gi)):
        rows.append(design_row(study, geoms[gi[k]], dhs[k], {n: v[k] for n, v in m.items()}))
    for k, r in enumerate(rows):
        r.update(design=k, geometry=int(gi[k]))
    at = levels.index(spec.level_difference)
    design_rows = [rows[g * len(levels) + at] for g in range(len(geoms))]
    # the secant from the two highest levels studied (or from the origin, mean 0)
    known = [(np.zeros(len(geoms)), np.zeros(len(geoms)))]
    for lev in levels[-2:]:
        k = levels.index(lev)
        known.append((np.full(len(geoms), lev), m["mean_abs"][li == k]))
    t0 = time.perf_counter()
    dh_c, final, solves = critical_levels(study, cuts, known[-2:], batch=len(geoms))
    critical_s = time.perf_counter() - t0
    geo_rows = []
    for g, geom in enumerate(geoms):
        geo_rows.append(
            {
                "geometry": g,
                **geom.row(),
                "dH_critical": float(dh_c[g]),
                "mean_abs_at_critical": float(final[g]),
                "safety_factor": design_rows[g]["safety_factor"],
            }
        )
    chosen = choose(design_rows, spec.target_safety)
    out = {
        "config": cfg.source,
        "h": study.grid.h,
        "cells": int(np.sum(np.asarray(study.problem.base.active))),
        "exit_zone": [list(cfg.piping.exit_min), list(cfg.piping.exit_max)],
        "exit_cells": int(np.sum(np.asarray(study.problem.zone))),
        "i_c": study.i_c,
        "alpha": study.alpha,
        "beta": study.beta,
        "levels": {"low": float(study.problem.low), "differences": list(levels)},
        "level_difference": spec.level_difference,
        "target_safety": spec.target_safety,
        "design_quantity": "exit-zone mean |i|; safety factor F = i_c / mean |i|",
        "criterion": "piping where the exit-zone mean |i| > i_c",
        "designs": rows,
        "geometries": geo_rows,
        "chosen": None,
        "neighbours": [],
        "timing": {
            "designs": len(rows),
            **timing,
            "designs_per_s": len(rows) / timing["wall_s"],
            "critical_s": critical_s,
            "critical_solves": solves,
        },
    }
    if chosen is not None:
        out["chosen"] = {**design_rows[chosen], "dH_critical": geo_rows[chosen]["dH_critical"]}
        out["neighbours"] = [design_rows[k] for k in neighbours(geoms, chosen)]
    return out


def design_row(study: Study, geom: Geometry, dh: float, m: dict) -> dict:
    """One design's table row (module doc)."""
    mean, peak = float(m["mean_abs"]), float(m["max_abs"])
    return {
        **geom.row(),
        "dH": float(dh),
        "mean_abs": mean,
        "max_abs": peak,
        "safety_factor": study.i_c / mean if mean > 0.0 else math.inf,
        "min_safety_factor": study.i_c / peak if peak > 0.0 else math.inf,
        "discharge": float(m["discharge"]),
        "piping": bool(mean > study.i_c),
        "picard": int(m["picard"]),
        "converged": bool(m["head_change"] < TOL),
        "cg_iterations": int(m["cg_iterations"]),
    }


def choose(rows: list[dict], target: float) -> int | None:
    """The index of the least total pile length with safety factor >= target (ties: the
    larger safety factor); None when no row reaches the target."""
    ok = [k for k, r in enumerate(rows) if r["safety_factor"] >= target]
    if not ok:
        return None
    return min(ok, key=lambda k: (round(rows[k]["length"], 12), -rows[k]["safety_factor"]))


def neighbours(geoms, k: int) -> list[int]:
    """The two geometries next to ``geoms[k]`` along the tip height (same layout and
    positions: the next shallower and deeper, or the two nearest on one side at an
    end); for no pile, the two shortest piled geometries."""
    g = geoms[k]
    if g.layout == "none":
        piled = sorted(
            (j for j, q in enumerate(geoms) if q.layout != "none"), key=lambda j: geoms[j].length
        )
        return piled[:2]
    same = [j for j, q in enumerate(geoms) if q.position == g.position]
    line = sorted(same, key=lambda j: geoms[j].depth)
    i = line.index(k)
    if len(line) < 3:
        return [j for j in line if j != k]
    lo = min(max(i - 1, 0), len(line) - 3)
    return [j for j in line[lo : lo + 3] if j != k]


# --------------------------------------------------------------------------- outputs


def write(result: dict, out: str | Path, cfg: SceneConfig) -> Path:
    """``design.csv`` (a row per design), ``critical_levels.csv`` (a row per geometry),
    ``design.json`` (everything) and the figures ``safety_factor.png``,
    ``critical_level.png`` and ``head_chosen.png`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _csv(out / "design.csv", result["designs"])
    _csv(out / "critical_levels.csv", result["geometries"])
    io.write_json(out / "design.json", result)
    figures(result, cfg, out)
    return out / "design.csv"


def _csv(path: Path, rows: list[dict]) -> None:
    table = StringIO(newline="")
    writer = csv.DictWriter(table, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows({k: ("" if v is None else v) for k, v in r.items()} for r in rows)
    io.atomic_write_text(path, table.getvalue())


def _lines(rows: list[dict], key: str) -> dict:
    """{position label: (depths, values)} of the piled rows, and the no-pile value."""
    lines: dict = {}
    for r in rows:
        if r["layout"] == "none":
            continue
        xs = [x for x in (r["sea_x"], r["harbour_x"]) if x is not None]
        label = f"{r['layout']} x=" + "/".join(f"{x:g}" for x in xs)
        lines.setdefault(label, []).append((r["depth"], r[key]))
    return {k: tuple(np.array(c) for c in zip(*sorted(v), strict=True)) for k, v in lines.items()}


def figures(result: dict, cfg: SceneConfig, out: Path) -> None:
    """The safety factor and the critical dH against the pile depth, one line per
    position, and the head field of the chosen design beside the section without piles."""
    from matplotlib.figure import Figure  # no pyplot: the caller's backend is left alone

    def save(fig, name):
        io.atomic_write(out / name, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))

    dh = result["level_difference"]
    rows = [r for r in result["designs"] if r["dH"] == dh]
    none = next(r for r in rows if r["layout"] == "none")
    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    for label, (depth, sf) in _lines(rows, "safety_factor").items():
        ax.plot(1e3 * np.r_[0.0, depth], np.r_[none["safety_factor"], sf], "o-", ms=3, label=label)
    ax.axhline(result["target_safety"], color="k", ls="--", label="target")
    chosen = result["chosen"]
    if chosen is not None:
        ax.plot(1e3 * chosen["depth"], chosen["safety_factor"], "r*", ms=14, label="chosen")
    ax.set_xlabel("pile depth below the caisson base [mm]")
    ax.set_ylabel("safety factor i_c / exit-zone mean |i|")
    ax.set_title(f"dH = {1e3 * dh:g} mm, h = {1e3 * result['h']:g} mm")
    ax.legend(fontsize=7)
    save(fig, "safety_factor.png")

    geo = result["geometries"]
    g0 = next(r for r in geo if r["layout"] == "none")
    fig = Figure(figsize=(7, 4.5))
    ax = fig.subplots()
    for label, (depth, dc) in _lines(geo, "dH_critical").items():
        dc = np.r_[g0["dH_critical"], dc]
        ax.plot(1e3 * np.r_[0.0, depth], 1e3 * dc, "o-", ms=3, label=label)
    ax.axhline(1e3 * dh, color="k", ls="--", label="design dH")
    ax.set_xlabel("pile depth below the caisson base [mm]")
    ax.set_ylabel("critical level difference dH_c [mm]")
    ax.set_title("exit-zone mean |i| = i_c")
    ax.legend(fontsize=7)
    save(fig, "critical_level.png")

    fig = head_figure(result, cfg, Figure)
    save(fig, "head_chosen.png")


def head_figure(result: dict, cfg: SceneConfig, Figure):
    """The head fields (seepage.solve at the study's h and dH) of the chosen design and of
    the section without piles, side by side."""
    study_section = dataclasses.replace(assessment.section_from_config(cfg), sheet_piles=())
    dh = result["level_difference"]
    low = result["levels"]["low"]
    levels = tuple((a, b, low + dh if lev > low else lev) for a, b, lev in study_section.levels)
    base = dataclasses.replace(study_section, levels=levels)
    chosen = result["chosen"]
    panels = [("no sheet piles", base)]
    if chosen is not None and chosen["layout"] != "none":
        geom = geometry_of(chosen, pile_top(cfg))
        title = f"chosen: {geom.position}, tip z = {geom.tip:g} m"
        panels.insert(0, (title, dataclasses.replace(base, sheet_piles=geom.piles)))
    fig = Figure(figsize=(5.5 * len(panels), 2.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(panels), sharey=True))
    from matplotlib.patches import Rectangle

    datum = cfg.piping.datum
    for ax, (title, section) in zip(axes, panels, strict=True):
        res = seepage.solve(section, result["h"], tol=TOL, cg_rtol=CG_RTOL)
        zone = res.exit_zone(assessment.exit_zone(cfg))
        g = res.grid
        im = ax.pcolormesh(g.x, g.z, res.head - datum, cmap="viridis", shading="nearest")
        ax.contour(g.x, g.z, res.head - datum, levels=12, colors="w", linewidths=0.5)
        for (x0, z0), (x1, z1) in section.solids:
            ax.add_patch(Rectangle((x0, z0), x1 - x0, z1 - z0, color="0.6"))
        for (x, z0), (_, z1) in section.sheet_piles:
            ax.plot([x, x], [z0, z1], "r-", lw=2)
        ax.set_title(f"{title}\nexit-zone mean |i| {zone.mean_abs:.3f}", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        fig.colorbar(im, ax=ax, label="piezometric head [m]", shrink=0.8)
    axes[0].set_ylabel("z [m]")
    return fig


# --------------------------------------------------------------------------- the SPH check

_GEOMETRY_KEYS = ("layout", "sea_x", "harbour_x", "tip", "depth", "length")
_SPH_KEYS = (
    "exit_mean_sph",
    "exit_mean_steady",
    "exit_max_sph",
    "exit_max_steady",
    "gauge_rms",
    "gauge_max",
    "level_error_max",
    "n_particles",
    "wall_s",
    "compile_s",
)


def sph_config(cfg: SceneConfig, row: dict, dx: float) -> SceneConfig:
    """The SPH job of one design: the config's scene at d = dx with the design's piles
    as no-slip thin walls and the higher basin at the lower level plus dH."""
    from porisph_jax import job

    geom = geometry_of(row, pile_top(cfg))
    walls = [
        {"start": [x, geom.tip], "end": [x, geom.top], "condition": "no-slip"} for x in geom.xs
    ]
    high = max(range(len(cfg.basin)), key=lambda k: cfg.basin[k].level)
    low = min(b.level for b in cfg.basin)
    variant = cfg.override({"thin_wall": walls, f"basin[{high}].level": low + row["dH"]})
    return job.with_resolution(variant, dx)


def sph_check(
    cfg: SceneConfig, result: dict, out: str | Path, dx: float | None = None, progress=False
) -> dict:
    """The chosen design and its two neighbours as full SPH jobs (``job.run_config``,
    one after another into out/sph_<k>, as ``porisph sweep`` runs a job scene), their
    gauges and exit-zone mean |i| against the steady solver's, and whether the SPH ranks
    the three designs by exit-zone mean |i| as the study does."""
    from porisph_jax import job, sweep

    dx = cfg.design.sph_dx if dx is None else float(dx)
    if result["chosen"] is None:
        raise ConfigError(
            cfg.source, "design.target_safety", "no design reaches the target: nothing to check"
        )
    rows = [result["chosen"], *result["neighbours"]]
    checked = []
    for k, row in enumerate(rows):
        variant = sph_config(cfg, row, dx)
        if progress:
            geom = geometry_of(row, pile_top(cfg))
            print(f"porisph design: SPH job {k}: {geom.position}, tip {geom.tip:g}", flush=True)
        summary = job.run_config(variant, Path(out) / f"sph_{k}", progress=progress)
        js = sweep.job_summary(summary)
        checked.append(
            {
                **{key: row[key] for key in _GEOMETRY_KEYS},
                "dH": row["dH"],
                "study_mean_abs": row["mean_abs"],
                **{key: js[key] for key in _SPH_KEYS},
            }
        )
    keys = ("study_mean_abs", "exit_mean_steady", "exit_mean_sph")
    rank = {key: [int(i) for i in np.argsort([c[key] for c in checked])] for key in keys}
    return {
        "dx": dx,
        "designs": checked,
        "ranking": rank,
        "same_ranking": rank["exit_mean_sph"] == rank["study_mean_abs"],
        "ranking_key": "exit-zone mean |i|, ascending (index into designs)",
    }


# --------------------------------------------------------------------------- the command


def command(args) -> int:
    """``porisph design CONFIG [--out DIR] [--h H] [--sph] [--sph-dx D]``: the study into
    OUT (``write``), and with ``--sph`` the SPH check into OUT/sph_check.json. Exit code
    0; 1 when an SPH job stops or the SPH ranks the three designs otherwise."""
    import sys

    from porisph_jax.config import load_config
    from porisph_jax.simulate import SimulationError

    cfg = load_config(args.config)
    out = Path(args.out) if args.out else Path("runs") / f"{cfg.scene.name}_design"
    result = run(cfg, h=args.h, progress=not args.quiet)
    table = write(result, out, cfg)
    t = result["timing"]
    print(
        f"porisph design: {t['designs']} designs in {t['wall_s']:.1f} s (+ compile "
        f"{t['compile_s']:.1f} s), critical levels in {t['critical_s']:.1f} s; table {table}"
    )
    chosen = result["chosen"]
    if chosen is None:
        best = max(result["designs"], key=lambda r: r["safety_factor"])
        print(
            f"porisph design: no design reaches the target safety factor "
            f"{result['target_safety']:g} at dH = {result['level_difference']:g} m (the best: "
            f"{best['safety_factor']:.3g}); deepen the tips (design.tips)"
        )
        return 0
    geom = geometry_of(chosen, pile_top(cfg))
    print(
        f"porisph design: chosen {geom.position}, tip z = {geom.tip:g} m (pile length "
        f"{geom.length:g} m): safety factor {chosen['safety_factor']:.3g} >= "
        f"{result['target_safety']:g} at dH = {chosen['dH']:g} m, exit-zone mean |i| "
        f"{chosen['mean_abs']:.4g}, critical dH {chosen['dH_critical']:.4g} m"
    )
    if not args.sph:
        return 0
    try:
        check = sph_check(cfg, result, out, dx=args.sph_dx, progress=not args.quiet)
    except SimulationError as err:
        print(f"porisph design: an SPH job stopped: {err}", file=sys.stderr)
        return 1
    io.write_json(out / "sph_check.json", check)
    same = "the same" if check["same_ranking"] else "NOT the same"
    print(
        f"porisph design: SPH at d = {check['dx']:g} m ranks the three designs {same} way as "
        f"the study (exit-zone mean |i| SPH "
        + ", ".join(f"{c['exit_mean_sph']:.3f}" for c in check["designs"])
        + "; study "
        + ", ".join(f"{c['study_mean_abs']:.3f}" for c in check["designs"])
        + f"); {out / 'sph_check.json'}"
    )
    return 0 if check["same_ranking"] else 1
