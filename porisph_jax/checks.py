"""Geometry checks of a scene, run while it is laid and before anything is compiled.

Two tables of pure checks, each raising a :class:`ConfigError` (file, key path, the bad
value, what is allowed and the fix) or returning warnings (kept in ``SceneNotes.messages``
and logged):

* :data:`CONFIG_CHECKS`, on the config alone (before any particle is laid):
  objects inside ``[domain]`` (fluid of a periodic scene is wrapped into it instead);
  fluid and wall boxes at least one spacing dx thick (a fluid box extent that is not a
  multiple of dx is laid in whole cells a little wider than dx, :func:`fluid_cells`, and
  warns; refused beyond :data:`STRETCH_MAX`; so is a fluid prism's span across y) and
  prisms at least dx long across y; tanks at least :data:`TANK_MIN_CELLS` dx wide.
* :data:`PARTICLE_CHECKS`, on the laid particles: every object lays particles; no fluid
  object loses more than :data:`TANK_LOSS_MAX` of its particles to a tank (fluid laid
  outside a tank is a mistake) nor more than :data:`SOLID_LOSS_MAX` to a solid box or
  polygon (carving an obstacle out of the water is normal: it warns above
  ``TANK_LOSS_MAX``); no fluid above an open rim outside every tank (it would fall out:
  an error) and a warning for fluid above an open rim inside a tank (it falls in and may
  spill over); the scene has fluid at all.

A new object list (``[[porous]]``) joins the domain check with one entry in
:data:`OBJECT_LISTS`; its per-object ranges belong to ``config._OBJECT_KINDS``.
"""

from __future__ import annotations

import numpy as np

from porisph_jax import kernels, scheme
from porisph_jax.config import ConfigError, SceneConfig, ThinWallSpec

TANK_LOSS_MAX = 0.02  # fraction of a fluid object a tank may swallow (lattice round-off)
SOLID_LOSS_MAX = 0.5  # fraction a solid box/polygon may carve out of a fluid object
TANK_MIN_CELLS = 5  # a tank's inner extent in dx: 2 x the support 2 hk = 2.4 dx, rounded up
_TOL = 1e-6  # relative to dx, for extents and bounds
# the widest cell a fluid box is laid in [dx]: on a lattice of spacings (dx, 1.25 dx) the
# kernel sum (hk = 1.2 dx) is within 0.24 % of the square lattice's and the moment c of
# L within 0.6 %; at 1.5 dx they are 1.3 % and 13 % off
STRETCH_MAX = 1.25
MOMENT_MIN = 0.5  # the pore water's lattice moment c below which the kernel is refused

# object lists whose extent must lie inside [domain]
OBJECT_LISTS = ("fluid", "wall", "porous", "thin_wall")


def _bounds(spec) -> tuple[np.ndarray, np.ndarray, str]:
    """Lower and upper corner (D,) [m] of an object as written, and the key holding it."""
    if isinstance(spec, ThinWallSpec):
        lo, hi = spec.geometry().bounds()
        return lo, hi, "end" if spec.start is not None else "origin"
    if spec.shape in ("polygon", "prism"):
        lo, hi = spec.geometry().bounds()
        return lo, hi, "vertices"
    return np.asarray(spec.min, float), np.asarray(spec.max, float), "max"


def _vec(v) -> list[float]:
    return [float(f"{c:.6g}") for c in v]


# --------------------------------------------------------------------------- config checks


def inside_domain(cfg: SceneConfig) -> list[str]:
    """Every fluid and wall object lies inside ``[domain]`` (when one is given).

    The fluid of a periodic scene is wrapped into the box (scene.py rules), so it is not
    checked there.
    """
    if cfg.domain is None:
        return []
    d = cfg.scene.dx
    dom_lo, dom_hi = np.asarray(cfg.domain.min), np.asarray(cfg.domain.max)
    for name in OBJECT_LISTS:
        if name in ("fluid", "porous") and cfg.numerics.periodic:
            continue
        for i, spec in enumerate(getattr(cfg, name)):
            lo, hi, key = _bounds(spec)
            below, above = lo < dom_lo - _TOL * d, hi > dom_hi + _TOL * d
            if below.any() or above.any():
                k = int(np.argmax(below | above))
                side = f"{lo[k]:g} < domain.min" if below[k] else f"{hi[k]:g} > domain.max"
                key = "min" if below.any() and key == "max" else key
                raise ConfigError(
                    cfg.source,
                    f"{name}[{i}].{key}",
                    f"the object spans {_vec(lo)} .. {_vec(hi)} [m], which is not allowed: "
                    f"every {name} object must lie inside [domain] min = "
                    f"{_vec(dom_lo)}, max = {_vec(dom_hi)} [m] (component {k}: {side}); "
                    "move the object or enlarge [domain]",
                )
    return []


def fluid_cells(extent, d: float) -> np.ndarray:
    """(D,) int: the cells per axis a fluid box of ``extent`` (D,) [m] is laid in,
    floor(extent / dx) (at least 1), each ``extent / n`` >= dx wide: the box's faces, its
    water level and its volume are exact, and no row lies nearer a face than dx/2 (a
    wall there would drop it)."""
    return np.maximum(np.floor(np.asarray(extent, float) / d + _TOL).astype(int), 1)


def box_thickness(cfg: SceneConfig) -> list[str]:
    """Fluid and wall boxes at least one dx thick and prisms one dx long; fluid box
    extents and fluid prism spans whole cells.

    A box thinner than dx gets less than one layer of particles (zero for a wall, one
    row of wrong volume for fluid): an error. A fluid extent off a multiple of dx by more
    than 1e-6 dx is laid in :func:`fluid_cells`, a little wider than dx: a warning; an
    error, naming the nearest whole-cell bounds, where a cell would be wider than
    ``STRETCH_MAX`` dx.
    """
    d = cfg.scene.dx
    warnings = []
    for name in ("fluid", "wall"):
        for i, spec in enumerate(getattr(cfg, name)):
            if spec.shape == "prism":
                warnings += _prism_span_cells(cfg, f"{name}[{i}]", spec, name == "fluid")
            if spec.shape not in ("box",):
                continue
            extent = np.asarray(spec.max) - np.asarray(spec.min)
            if np.any(extent < d * (1.0 - _TOL)):
                k = int(np.argmin(extent))
                raise ConfigError(
                    cfg.source,
                    f"{name}[{i}].max",
                    f"{_vec(spec.max)} is not allowed: the box {_vec(spec.min)} .. "
                    f"{_vec(spec.max)} [m] is {extent[k]:g} m thick in component {k}, "
                    f"less than one particle spacing dx = {d:g} [m]; a box must be at "
                    "least dx thick in every direction: make it thicker or lower scene.dx",
                )
            if name == "fluid":
                warnings += _fluid_box_cells(cfg, i, spec, extent)
    return warnings


def _prism_span_cells(cfg: SceneConfig, where: str, spec, fluid: bool) -> list[str]:
    """A prism's span at least dx long; a fluid prism's span laid in whole cells of
    :func:`fluid_cells` across y (a warning off whole cells of dx, an error beyond
    ``STRETCH_MAX`` dx), as a box's extent."""
    d = cfg.scene.dx
    y0, y1 = spec.span
    length = y1 - y0
    if length < d * (1.0 - _TOL):
        raise ConfigError(
            cfg.source,
            f"{where}.span",
            f"{_vec(spec.span)} is not allowed: the prism is {length:g} m long across y, "
            f"less than one particle spacing dx = {d:g} [m]; a prism's span must be at "
            "least dx long: lengthen it or lower scene.dx",
        )
    n = int(fluid_cells([length], d)[0])
    if not fluid or abs(n * d - length) <= _TOL * d:
        return []
    width = length / n
    if width > STRETCH_MAX * d * (1.0 + _TOL):
        raise ConfigError(
            cfg.source,
            f"{where}.span",
            f"{_vec(spec.span)} is not allowed: the span is {length / d:.4g} dx, not a "
            f"whole number of cells of dx = {d:g} m, and laid in {n} cell(s) across y its "
            f"particles would lie {width / d:.3g} dx apart (at most {STRETCH_MAX:g} dx): "
            f"set span = {_vec([y0, y0 + n * d])} or {_vec([y0, y0 + (n + 1) * d])}, or a "
            f"dx that divides {length:g} m",
        )
    return [
        f"{where}: span {length:g} m is not a whole number of dx = {d!r}: laid across y "
        f"in {n} cells of {width:.6g} m, so that its end faces and volume are exact"
    ]


def _fluid_box_cells(cfg: SceneConfig, i: int, spec, extent: np.ndarray) -> list[str]:
    """The warning (or the error) of a fluid box that is not whole cells of dx."""
    d = cfg.scene.dx
    n = fluid_cells(extent, d)
    if np.all(np.abs(n * d - extent) <= _TOL * d):
        return []
    lo, width = np.asarray(spec.min, float), extent / n
    k = int(np.argmax(width))
    if width[k] > STRETCH_MAX * d * (1.0 + _TOL):
        raise ConfigError(
            cfg.source,
            f"fluid[{i}].max",
            f"{_vec(spec.max)} is not allowed: the box {_vec(spec.min)} .. {_vec(spec.max)} "
            f"[m] is {extent[k] / d:.4g} dx in component {k}, not a whole number of cells "
            f"of dx = {d:g} m, and laid in {n[k]} cell(s) its particles would lie "
            f"{width[k] / d:.3g} dx apart (at most {STRETCH_MAX:g} dx): set max[{k}] = "
            f"{lo[k] + n[k] * d:g} or {lo[k] + (n[k] + 1) * d:g} (whole cells of dx), or "
            f"a dx that divides {extent[k]:g} m",
        )
    whole = lo + np.maximum(np.rint(extent / d), 1) * d
    return [
        f"fluid[{i}]: extent {_vec(extent)} is not a whole number of dx = {d!r}: laid in "
        f"{n.tolist()} cells of {_vec(width)} m, so that its faces, level and volume are "
        f"exact (on the lattice of dx itself with max = {_vec(whole)})"
    ]


def tank_width(cfg: SceneConfig) -> list[str]:
    """Every tank at least TANK_MIN_CELLS dx wide inside, in every direction.

    Below that the kernel support (radius 2 hk = 2.4 dx) of every fluid particle reaches
    both opposite walls and no particle sees a fluid-only neighbourhood.
    """
    d = cfg.scene.dx
    for k, spec in enumerate(cfg.wall):
        if spec.shape != "tank":
            continue
        extent = np.asarray(spec.max) - np.asarray(spec.min)
        if np.any(extent < TANK_MIN_CELLS * d * (1.0 - _TOL)):
            j = int(np.argmin(extent))
            raise ConfigError(
                cfg.source,
                f"wall[{k}].max",
                f"{_vec(spec.max)} is not allowed: the tank {_vec(spec.min)} .. "
                f"{_vec(spec.max)} [m] is {extent[j] / d:.3g} dx wide inside in component "
                f"{j}; a tank must be at least {TANK_MIN_CELLS} dx = "
                f"{TANK_MIN_CELLS * d:g} m wide in every direction (the kernel support is "
                "2.4 dx): enlarge it or lower scene.dx",
            )
    return []


def thin_wall_length(cfg: SceneConfig) -> list[str]:
    """Every thin wall at least one dx long along each edge (METHOD.md §8).

    Shorter, it gets a single row of reversible particles whose spacing is not d; a
    wall edge that is not a multiple of dx only warns (the particles along it are
    spaced length / round(length / dx)).
    """
    d = cfg.scene.dx
    warnings = []
    for i, spec in enumerate(cfg.thin_wall):
        lengths = spec.geometry().lengths
        key = "end" if spec.start is not None else "edge1"
        k = int(np.argmin(lengths))
        if lengths[k] < d * (1.0 - _TOL):
            key = key if k == 0 else "edge2"
            raise ConfigError(
                cfg.source,
                f"thin_wall[{i}].{key}",
                f"the thin wall is {lengths[k]:g} m long along edge {k}, which is not "
                f"allowed: a thin wall must be at least one particle spacing dx = {d:g} m "
                "long along every edge: make it longer or lower scene.dx",
            )
        off = np.abs(np.rint(lengths / d) * d - lengths)
        if np.any(off > _TOL * d):
            warnings.append(
                f"thin_wall[{i}]: edge lengths {_vec(lengths)} m are not multiples of "
                f"dx = {d!r}; its particles are spaced length / round(length / dx)"
            )
    return warnings


def basins_open_water(cfg: SceneConfig) -> list[str]:
    """Every ``[[basin]]`` strip is open water inside a tank (in 3D its span too): no
    porous material and no solid reaches into its x range (its level is its volume per
    plan area, full depth), and basins do not overlap; at least two basins, so that water
    can be moved. A 3D basin's span off whole cells of dx warns."""
    solids = [(f"wall[{k}]", w) for k, w in enumerate(cfg.wall) if w.shape != "tank"]
    others = [(f"porous[{k}]", p) for k, p in enumerate(cfg.porous)] + solids
    tanks = [w for w in cfg.wall if w.shape == "tank"]
    if cfg.basin and len(cfg.basin) < 2:
        raise ConfigError(
            cfg.source,
            "basin",
            "one [[basin]] is not allowed: level control moves water between basins; "
            "give two or more (or none)",
        )
    for i, b in enumerate(cfg.basin):
        where = f"basin[{i}]"
        if not any(t.min[0] - _TOL <= b.x_min and b.x_max <= t.max[0] + _TOL for t in tanks):
            raise ConfigError(
                cfg.source,
                f"{where}.x_max",
                f"the strip [{b.x_min:g}, {b.x_max:g}] m is not allowed: a basin must lie "
                "inside a tank's x range",
            )
        if b.span is not None and not any(
            t.min[1] - _TOL <= b.span[0] and b.span[1] <= t.max[1] + _TOL for t in tanks
        ):
            raise ConfigError(
                cfg.source,
                f"{where}.span",
                f"{_vec(b.span)} is not allowed: a basin's span must lie inside a tank's y "
                "range (give the channel's width, the tank's min[1] to max[1])",
            )
        for name, spec in others:
            lo, hi, _ = _bounds(spec)
            if lo[0] < b.x_max - _TOL and b.x_min + _TOL < hi[0]:
                raise ConfigError(
                    cfg.source,
                    f"{where}.x_max",
                    f"the strip [{b.x_min:g}, {b.x_max:g}] m is not allowed: it reaches "
                    f"{name} (x from {lo[0]:g} to {hi[0]:g} m); a basin is open water, full "
                    "depth: move it beyond the object",
                )
        for j, other in enumerate(cfg.basin[:i]):
            if other.x_min < b.x_max and b.x_min < other.x_max:
                raise ConfigError(cfg.source, f"{where}.x_min", f"the strip overlaps basin[{j}]")
    d = cfg.scene.dx
    return [
        f"basin[{i}]: span {_vec(b.span)} m is not a whole number of dx = {d!r}: the water "
        "across it is laid in wider cells, while the level control moves particles of d^3"
        for i, b in enumerate(cfg.basin)
        if b.span is not None
        and abs(np.rint((b.span[1] - b.span[0]) / d) * d - (b.span[1] - b.span[0])) > _TOL * d
    ]


def kernel_reach(cfg: SceneConfig) -> list[str]:
    """Every material's pore water keeps enough neighbours in the kernel's support.

    Fluid inside a material lies at the spacing d / eps0^(1/D) (2.24 d at eps0 = 0.2 in
    2D): with hk = 1.2 d its diagonal neighbours leave the support 2.4 d and the lattice
    moment c of L = c I falls to 0.08. The gradient divided by c then amplifies noise
    twelvefold (the porous column at eps0 = 0.2 blows up). The "porisph" scheme widens
    the kernel for the smallest eps0 (``scheme.h_over_d``); the thesis' hk = 1.2 d is
    refused below c = :data:`MOMENT_MIN` and warned about below
    ``scheme.MOMENT_TARGET``, as is a material too sparse for the widest kernel.
    """
    dim, hd = cfg.scene.dim, scheme.h_over_d(cfg)
    warnings = []
    for i, material in enumerate(cfg.porous):
        eps0 = material.eps0
        c = scheme.pore_moment(eps0, hd, dim)
        if c >= scheme.MOMENT_TARGET:
            continue
        spacing = eps0 ** (-1.0 / dim)
        where = f"with hk = {hd:g} dx (numerics.scheme = {cfg.numerics.scheme!r})"
        fix = (
            'use numerics.scheme = "porisph", which widens the kernel, or raise eps0'
            if cfg.numerics.scheme == "thesis"
            else "raise eps0 (the kernel is at its widest)"
        )
        if c >= MOMENT_MIN:
            warnings.append(
                f"porous[{i}]: eps0 = {eps0:g} lays the pore water at {spacing:.3g} dx, "
                f"where the SPH gradient is {c:.2f} of its value {where}; {fix}"
            )
            continue
        raise ConfigError(
            cfg.source,
            f"porous[{i}].eps0",
            f"{eps0:g} is not allowed {where}: the pore water lies at the spacing "
            f"dx / eps0^(1/{dim}) = {spacing:.3g} dx, where the kernel's support "
            f"{kernels.SUPPORT * hd:.3g} dx holds so few neighbours that the SPH gradient "
            f"is {c:.2f} of its value (at least {MOMENT_MIN} is needed): {fix}",
        )
    return warnings


CONFIG_CHECKS = (
    inside_domain,
    box_thickness,
    tank_width,
    thin_wall_length,
    basins_open_water,
    kernel_reach,
)


# --------------------------------------------------------------------------- particle checks


def objects_lay_particles(cfg: SceneConfig, x_fluid: np.ndarray, notes) -> list[str]:
    """Every fluid and wall object lays particles, and every fluid object keeps some.

    A fluid object that keeps none of them because earlier fluid objects cover it is
    redundant (an error too); one swallowed by a wall is reported by
    :func:`fluid_in_walls`.
    """
    d = cfg.scene.dx
    for i, n in enumerate(notes.fluid_laid_per_object):
        lo, hi, key = _bounds(cfg.fluid[i])
        if n == 0:
            raise ConfigError(
                cfg.source,
                f"fluid[{i}].{key}",
                f"the object {_vec(lo)} .. {_vec(hi)} [m] lays no particle on the lattice "
                f"of spacing dx = {d:g} [m]; a fluid object must hold at least one "
                "particle: make it larger or lower scene.dx",
            )
        kept, lost = notes.fluid_per_object[i], sum(notes.fluid_lost_to_wall[i])
        if kept == 0 and lost < n:
            raise ConfigError(
                cfg.source,
                f"fluid[{i}]",
                f"the object {_vec(lo)} .. {_vec(hi)} [m] adds no particle: all of its "
                f"{n} lattice points coincide with earlier fluid objects; remove it",
            )
    for k, n in enumerate(notes.wall_laid_per_object):
        if n == 0:
            lo, hi, key = _bounds(cfg.wall[k])
            raise ConfigError(
                cfg.source,
                f"wall[{k}].{key}",
                f"the solid {_vec(lo)} .. {_vec(hi)} [m] lays no wall particle at "
                f"dx = {d:g} [m]; a wall must hold at least one layer of particles: "
                "make it thicker or lower scene.dx",
            )
    return []


def fluid_in_walls(cfg: SceneConfig, x_fluid: np.ndarray, notes) -> list[str]:
    """No fluid object laid substantially inside a wall solid.

    Error when wall k drops more than TANK_LOSS_MAX of fluid i's points if k is a tank
    (fluid outside a tank's inner box, below its rim, is misplaced: fluid filling the
    tank exactly up to its walls loses none) or more than SOLID_LOSS_MAX if k is a solid
    box or polygon (an obstacle carved out of the water is normal); a warning between.
    """
    warnings = []
    for i, row in enumerate(notes.fluid_lost_to_wall):
        laid = notes.fluid_laid_per_object[i]
        f_lo, f_hi, _ = _bounds(cfg.fluid[i])
        for k, lost in enumerate(row):
            frac = lost / max(laid, 1)
            wall = cfg.wall[k]
            limit = TANK_LOSS_MAX if wall.shape == "tank" else SOLID_LOSS_MAX
            w_lo, w_hi, _ = _bounds(wall)
            what = (
                f"{lost} of its {laid} particles ({100 * frac:.3g} %) lie inside wall[{k}] "
                f"(a {wall.shape}, {_vec(w_lo)} .. {_vec(w_hi)} [m]) or within dx/2 of it"
            )
            if frac > limit:
                fix = (
                    "move the fluid inside the tank (fluid min >= tank min, max <= tank max "
                    "below the rim)"
                    if wall.shape == "tank"
                    else "move the fluid out of the solid or shrink the solid"
                )
                raise ConfigError(
                    cfg.source,
                    f"fluid[{i}]",
                    f"the object {_vec(f_lo)} .. {_vec(f_hi)} [m] is not allowed: {what}; "
                    f"a {wall.shape} may take at most {100 * limit:g} % of a fluid "
                    f"object: {fix}",
                )
            if frac > TANK_LOSS_MAX:
                warnings.append(f"fluid[{i}]: {what}; those particles are dropped")
    return warnings


def _footprint(spec, x: np.ndarray) -> np.ndarray:
    """(n,) bool: x lies over the tank's floor (laterally inside its inner box)."""
    lo, hi = np.asarray(spec.min)[:-1], np.asarray(spec.max)[:-1]
    return np.all((x[:, :-1] >= lo) & (x[:, :-1] <= hi), axis=1)


def fluid_above_rims(cfg: SceneConfig, x_fluid: np.ndarray, notes) -> list[str]:
    """Fluid above the rim of an open tank (lid = false).

    Outside the footprint of every tank (and not over a solid box or polygon) it falls
    past the walls and out of the scene: an error. Over a tank's floor but above its rim
    it falls in and may spill over: a warning (a block of water dropped into a tank is a
    legitimate scene).
    """
    tanks = [(k, w) for k, w in enumerate(cfg.wall) if w.shape == "tank"]
    if not tanks or len(x_fluid) == 0:
        return []
    warnings = []
    starts = np.cumsum((0, *notes.fluid_per_object))
    for i in range(len(cfg.fluid)):
        x = x_fluid[starts[i] : starts[i + 1]]
        inside_any = np.zeros(len(x), bool)
        for k, w in tanks:
            over = _footprint(w, x)
            inside_any |= over
            above = over & (x[:, -1] > w.max[-1])
            if not w.lid and above.any():
                warnings.append(
                    f"fluid[{i}]: {int(above.sum())} particles lie above the rim "
                    f"z = {w.max[-1]:g} m of wall[{k}] (no lid): they fall in and may spill "
                    f"over; raise wall[{k}].max or set wall[{k}].lid = true"
                )
        for w in cfg.wall:  # over a solid box or polygon, it lands on that solid
            if w.shape != "tank":
                s_lo, s_hi, _ = _bounds(w)
                inside_any |= np.all((x[:, :-1] >= s_lo[:-1]) & (x[:, :-1] <= s_hi[:-1]), axis=1)
        open_tanks = [(k, w) for k, w in tanks if not w.lid]
        if open_tanks and (~inside_any).any():
            k, w = open_tanks[0]
            lo, hi, _ = _bounds(cfg.fluid[i])
            raise ConfigError(
                cfg.source,
                f"fluid[{i}]",
                f"the object {_vec(lo)} .. {_vec(hi)} [m] is not allowed: "
                f"{int((~inside_any).sum())} of its particles lie above the rim "
                f"z = {w.max[-1]:g} m of wall[{k}] (no lid) but outside every tank, and "
                "would fall out of the scene; fluid must lie over a tank's floor: move "
                "it, widen the tank or close it (lid = true)",
            )
    return warnings


def has_fluid(cfg: SceneConfig, x_fluid: np.ndarray, notes) -> list[str]:
    """The scene has at least one fluid particle."""
    if len(x_fluid) == 0:
        raise ConfigError(
            cfg.source,
            "fluid",
            f"no fluid particles at dx = {cfg.scene.dx!r} [m]: every fluid object is empty "
            "or inside a wall; a scene needs at least one fluid particle",
        )
    return []


PARTICLE_CHECKS = (objects_lay_particles, fluid_in_walls, fluid_above_rims, has_fluid)


# --------------------------------------------------------------------------- entry points


def check_config(cfg: SceneConfig) -> list[str]:
    """Run :data:`CONFIG_CHECKS`; raises the first ConfigError, returns the warnings."""
    return [w for check in CONFIG_CHECKS for w in check(cfg)]


def check_particles(cfg: SceneConfig, x_fluid: np.ndarray, notes) -> list[str]:
    """Run :data:`PARTICLE_CHECKS` on the laid fluid (n, D) [m] and the generation notes."""
    return [w for check in PARTICLE_CHECKS for w in check(cfg, x_fluid, notes)]
