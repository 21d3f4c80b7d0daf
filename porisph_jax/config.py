"""Scene configuration: TOML → validated, frozen dataclasses (config → scene, STYLE.md).

Every key is checked for its type, range and (for vectors) length; unknown keys are
errors with a did-you-mean suggestion. Each problem raises a :class:`ConfigError` whose
message names the file, the key path (``fluid[1].max``), the bad value and what is
allowed, with units. SI units throughout. The schema (defaults shown)::

    [scene]       name, dim = 2, dx = 0.01 [m], t_end = 2.0 [s], dt = 5e-4 [s],
                  output_every = 0.1 [s], dtype = "float64", checkpoint_frames = 1
    [physics]     rho = 1000 [kg/m^3], nu = 1e-6 [m^2/s], gravity = [0, .., -9.81] [m/s^2],
                  turbulence = true, cs = 0.2, cm = 0.34 (added mass of Cr)
    [numerics]    alpha_r = 0.01, beta_n = 0.015, cg_rtol = 1e-8, cg_maxiter = 1000,
                  skin = 0.5 [dx], chunk = 50, free_surface = true, periodic = false,
                  marker_refine = 2 (porous markers per dx per axis),
                  adaptive_dt = false, cfl = 0.2,
                  scheme = "porisph" (or "thesis": the seed thesis' method as written,
                  for comparison; :mod:`porisph_jax.scheme`)
    [domain]      min, max [m]  (optional; required when periodic)
    [[fluid]]     shape = "box" (min, max) | "polygon" (vertices, 2D only) | "prism"
                  (vertices [x, z] in x-z, span [y0, y1] across y, 3D only), velocity [m/s]
    [[wall]]      shape = "tank" (min, max, lid) | "box" (min, max) | "polygon" (vertices,
                  2D only) | "prism" (vertices, span, 3D only),
                  condition = "no-slip" | "slip"
    [[porous]]    shape = "box" (min, max) | "polygon" (vertices, 2D only) | "prism"
                  (vertices, span, 3D only), eps0 in (0, 1],
                  d50 > 0 [m], gs = 2.65 (grain specific gravity, for the piping check);
                  alpha / beta = a constant, or alpha_factor / beta_factor = a multiplier
                  on the Du Plessis closure (default: the closure, factor 1)
    [[thin_wall]] zero-thickness wall (METHOD.md §8): 2D start, end [m] (a segment);
                  3D origin [m] (a corner), edge1, edge2 [m] (two orthogonal edges of a
                  rectangle); condition = "no-slip" | "slip"
    [[basin]]     a level-controlled basin: x_min, x_max [m] (an open-water strip of
                  the channel, full depth), in 3D span = [y0, y1] [m] (across the
                  channel), level [m] (its still-water level), name
                  (:mod:`porisph_jax.basins`: filled to the level, held there by moving
                  particles between basins between chunks)
    [piping]      the piping check (METHOD.md §9): datum [m] (of the piezometric head),
                  gauges = [[x, z], ...] [m] (3D: [[x, y, z], ...]), exit_min, exit_max
                  [m] (the exit-zone box, D components), average_from [s] (the steady
                  window: average_from <= t <= t_end)
    [design]      the sheet-pile design study on the steady solver (2D, needs the
                  [piping] exit box; ``porisph_jax.design``): tips [m] (the pile tip
                  heights), sea_x, harbour_x [m] (the pile positions), layouts =
                  ["sea", "harbour", "both"], top [m] (default the mound's crest),
                  level_differences [m], level_difference = 0.1 [m] (the design's),
                  target_safety = 4.0, h = 0.01 [m] (the grid), sph_dx = 0.02 [m]
    [[probe]]     a point whose head, pressure, velocity and porosity ``porisph run``
                  writes at every output frame (``porisph_jax.outputs``): name, point [m]
    [validation]  free-form table, kept as a dict

Consistency checked here: dt <= t_end and output_every >= dt. The geometry (fluid in
walls, objects outside [domain], objects thinner than dx, narrow tanks, fluid above an
open rim) is checked when the scene is laid, before anything is compiled
(:mod:`porisph_jax.checks`); so is the time step (:mod:`porisph_jax.timestep`).

Time step. With ``adaptive_dt = false`` (the default) ``scene.dt`` is fixed and must
satisfy dt <= min(cfl hk / U_max, 0.125 hk^2 / nu), hk = 1.2 dx, U_max estimated from the
scene (sqrt(2 |g| H) for the fluid height H above its lowest point, plus the largest
initial speed); a larger dt is refused with a message giving the bound. With
``adaptive_dt = true``, ``scene.dt`` is the largest step allowed (dt_max): the run starts
at min(dt_max, that bound) and recomputes dt between scan chunks from the measured
maximum speed, dt = min(cfl hk / (max_speed + |g| T_chunk), 0.125 hk^2 / nu, dt_max)
(only the traced ``Params.dt`` changes, nothing recompiles).

Use :func:`load_config` for a file, :func:`parse_config` for a dict (a notebook), and
:meth:`SceneConfig.replace` / :meth:`SceneConfig.override` for re-validated overrides
(``cfg.replace(dx=0.005, t_end=1.0)``).
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from porisph_jax import geometry

Vector = tuple[float, ...]


class ConfigError(Exception):
    """A configuration problem: ``source`` (file), ``path`` (key path) and a message."""

    def __init__(self, source: str, path: str, message: str):
        self.source = source
        self.path = path
        where = f"{source}: {path}" if path else source
        super().__init__(f"{where}: {message}")


# --------------------------------------------------------------------------- dataclasses


@dataclass(frozen=True)
class SceneSection:
    """``[scene]``: name; dim (2 or 3); dx: particle spacing d [m]; t_end [s]; dt: fixed
    time step [s]; output_every: interval between output frames [s]; dtype of arrays;
    checkpoint_frames: write a checkpoint every this many output frames (0: only at the
    end of the run and when it fails)."""

    name: str = "scene"
    dim: int = 2
    dx: float = 0.01
    t_end: float = 2.0
    dt: float = 5.0e-4
    output_every: float = 0.1
    dtype: str = "float64"
    checkpoint_frames: int = 1


@dataclass(frozen=True)
class PhysicsSection:
    """``[physics]``: rho: water density rho_w [kg/m^3]; nu: kinematic viscosity [m^2/s];
    gravity (D,) [m/s^2]; turbulence: Smagorinsky on/off; cs: Smagorinsky constant;
    cm: the added-mass coefficient CM of Cr (METHOD.md §1)."""

    rho: float = 1000.0
    nu: float = 1.0e-6
    gravity: Vector = (0.0, -9.81)
    turbulence: bool = True
    cs: float = 0.2
    cm: float = 0.34


@dataclass(frozen=True)
class NumericsSection:
    """``[numerics]``: alpha_r: PPE relaxation (§5); beta_n: Neumann coefficient (§5);
    cg_rtol, cg_maxiter: CG tolerance and cap; skin: neighbour skin in units of dx;
    chunk: steps per scan chunk; free_surface: detect the free surface (§7); periodic:
    periodic box in every direction; marker_refine: porous markers per
    dx along each axis (markers at spacing dx / marker_refine, see ``scene``);
    adaptive_dt: recompute dt between chunks from the measured speed
    (:mod:`porisph_jax.timestep`); cfl: the Courant number C_cfl of the time-step bound
    dt <= C_cfl hk / U_max; scheme: the numerical method, "porisph" (this code's) or
    "thesis" (the seed thesis' as written, for comparison), :mod:`porisph_jax.scheme`,
    which also derives the kernel width and the CG's coarse cells from the scene."""

    alpha_r: float = 0.01
    beta_n: float = 0.015
    cg_rtol: float = 1.0e-8
    cg_maxiter: int = 1000
    skin: float = 0.5
    chunk: int = 50
    free_surface: bool = True
    periodic: bool = False
    marker_refine: int = 2
    adaptive_dt: bool = False
    cfl: float = 0.2
    scheme: str = "porisph"


@dataclass(frozen=True)
class DomainSection:
    """``[domain]``: the box [min, max] (D,) [m]; the periodic box when periodic."""

    min: Vector
    max: Vector


def _shape_geometry(spec) -> geometry.Box | geometry.Polygon | geometry.Prism:
    """A spec's ``shape = "box"`` (min, max), ``"polygon"`` (vertices) or ``"prism"``
    (vertices in x-z, span across y) geometry."""
    if spec.shape == "box":
        return geometry.Box(spec.min, spec.max)
    if spec.shape == "prism":
        return geometry.Prism(geometry.Polygon(spec.vertices), spec.span)
    return geometry.Polygon(spec.vertices)


@dataclass(frozen=True)
class FluidSpec:
    """One ``[[fluid]]`` object: a box [min, max], a 2D polygon or a 3D prism (the
    polygon ``vertices`` [x, z] extruded across y over ``span`` [y0, y1]) [m]; initial
    velocity [m/s]."""

    shape: str
    min: Vector | None = None
    max: Vector | None = None
    vertices: tuple[tuple[float, float], ...] | None = None
    span: tuple[float, float] | None = None
    velocity: Vector = (0.0, 0.0)

    def geometry(self) -> geometry.Box | geometry.Polygon | geometry.Prism:
        """The shape as a :mod:`porisph_jax.geometry` object."""
        return _shape_geometry(self)


@dataclass(frozen=True)
class WallSpec:
    """One ``[[wall]]`` solid: a tank (fluid box [min, max], optional lid), a solid box,
    a 2D solid polygon or a 3D solid prism (``vertices`` [x, z] extruded across y over
    ``span`` [y0, y1]) [m]; condition "slip" or "no-slip" (METHOD.md §6)."""

    shape: str
    min: Vector | None = None
    max: Vector | None = None
    vertices: tuple[tuple[float, float], ...] | None = None
    span: tuple[float, float] | None = None
    lid: bool = False
    condition: str = "no-slip"

    @property
    def slip(self) -> float:
        """1.0 for a slip wall, 0.0 for no-slip (``Boundary.slip``)."""
        return 1.0 if self.condition == "slip" else 0.0

    def geometry(self) -> geometry.Tank | geometry.Box | geometry.Polygon | geometry.Prism:
        """The solid as a :mod:`porisph_jax.geometry` object."""
        if self.shape == "tank":
            return geometry.Tank(self.min, self.max, lid=self.lid)
        return _shape_geometry(self)


@dataclass(frozen=True)
class PorousSpec:
    """One ``[[porous]]`` material: a box [min, max], a 2D polygon or a 3D prism
    (``vertices`` [x, z] extruded across y over ``span`` [y0, y1]) [m]; eps0: porosity;
    d50: mean grain diameter [m]; gs: grain specific gravity rho_s / rho_w; alpha, beta:
    constant resistance coefficients (None: the Du Plessis closure times alpha_factor,
    beta_factor), METHOD.md §1."""

    shape: str
    eps0: float
    d50: float
    min: Vector | None = None
    max: Vector | None = None
    vertices: tuple[tuple[float, float], ...] | None = None
    span: tuple[float, float] | None = None
    gs: float = 2.65
    alpha: float | None = None
    alpha_factor: float = 1.0
    beta: float | None = None
    beta_factor: float = 1.0

    def geometry(self) -> geometry.Box | geometry.Polygon | geometry.Prism:
        """The region as a :mod:`porisph_jax.geometry` object."""
        return _shape_geometry(self)


@dataclass(frozen=True)
class ThinWallSpec:
    """One ``[[thin_wall]]``: a 2D segment start → end, or a 3D rectangle origin +
    s1 edge1 + s2 edge2 (s in [0, 1], edges orthogonal) [m]; condition "slip" or
    "no-slip" (METHOD.md §8)."""

    start: Vector | None = None
    end: Vector | None = None
    origin: Vector | None = None
    edge1: Vector | None = None
    edge2: Vector | None = None
    condition: str = "no-slip"

    @property
    def slip(self) -> float:
        """1.0 for a slip wall, 0.0 for no-slip (``Boundary.slip``)."""
        return 1.0 if self.condition == "slip" else 0.0

    def geometry(self) -> geometry.ThinWall:
        """The wall as a :class:`porisph_jax.geometry.ThinWall`."""
        if self.start is not None:
            return geometry.ThinWall.segment(self.start, self.end)
        return geometry.ThinWall(self.origin, (self.edge1, self.edge2))


@dataclass(frozen=True)
class BasinSpec:
    """One ``[[basin]]``: the open-water strip x_min <= x < x_max [m] (in 3D also
    span[0] <= y < span[1], the channel's width), full depth, whose still-water level
    [m] is held (``porisph_jax.basins``); name: a label."""

    x_min: float
    x_max: float
    level: float
    name: str = "basin"
    span: tuple[float, float] | None = None

    @property
    def width(self) -> float:
        """The strip's extent along x [m]."""
        return self.x_max - self.x_min

    @property
    def area(self) -> float:
        """Its plan area [m^2] (3D) or its width [m] (2D): the level's divisor."""
        if self.span is None:
            return self.width
        return self.width * (self.span[1] - self.span[0])


@dataclass(frozen=True)
class PipingSection:
    """``[piping]`` (METHOD.md §9): datum of the piezometric head [m]; gauges (G, D)
    points [m]; exit_min, exit_max: the exit-zone box [m] (D components; in 3D a box
    across the channel is the x-z box extruded over its span); average_from: start of the
    steady averaging window [s] (it ends at t_end); steady_tolerance: the largest
    standard deviation of a gauge head over the window [m] for the window to count as
    steady (``assessment``: a run above it says so)."""

    datum: float
    gauges: tuple[tuple[float, ...], ...] = ()
    exit_min: Vector | None = None
    exit_max: Vector | None = None
    average_from: float = 0.0
    steady_tolerance: float = 0.005


DESIGN_LAYOUTS = ("sea", "harbour", "both")


@dataclass(frozen=True)
class DesignSection:
    """``[design]``, the sheet-pile study (``porisph_jax.design``): tips: the pile tip
    heights z [m] (each pile runs from its tip up to ``top``); sea_x, harbour_x: the
    positions x [m] of a sea-side and a harbour-side pile; layouts: which piles a
    design has ("sea", "harbour" or "both", one tip for both); top: the piles' top
    z [m] (None: the mound's highest vertex); level_differences: the water-level
    differences dH [m] studied (the higher basin's level is the lower one's plus
    dH); level_difference: the dH [m] the design must hold (studied too);
    target_safety: the least safety factor i_c / (exit-zone mean |i|) of a design;
    h: the steady solver's grid spacing [m]; sph_dx: d [m] of the SPH check."""

    tips: tuple[float, ...]
    sea_x: tuple[float, ...] = ()
    harbour_x: tuple[float, ...] = ()
    layouts: tuple[str, ...] = DESIGN_LAYOUTS
    top: float | None = None
    level_differences: tuple[float, ...] = (0.05, 0.1, 0.15)
    level_difference: float = 0.1
    target_safety: float = 4.0
    h: float = 0.01
    sph_dx: float = 0.02


@dataclass(frozen=True)
class ProbeSpec:
    """One ``[[probe]]``: a point [m] (D,) whose piezometric head, pressure, velocity
    and porosity are written at every output frame (``porisph_jax.outputs``); name: its
    label, the prefix of its columns in probes.csv."""

    name: str
    point: Vector


@dataclass(frozen=True)
class SceneConfig:
    """A validated scene description. ``source`` names where it came from (messages)."""

    scene: SceneSection
    physics: PhysicsSection
    numerics: NumericsSection
    fluid: tuple[FluidSpec, ...]
    wall: tuple[WallSpec, ...] = ()
    porous: tuple[PorousSpec, ...] = ()
    domain: DomainSection | None = None
    thin_wall: tuple[ThinWallSpec, ...] = ()
    basin: tuple[BasinSpec, ...] = ()
    piping: PipingSection | None = None
    design: DesignSection | None = None
    probe: tuple[ProbeSpec, ...] = ()
    validation: dict = field(default_factory=dict)
    source: str = field(default="<dict>", compare=False)

    @property
    def dim(self) -> int:
        return self.scene.dim

    @property
    def dx(self) -> float:
        return self.scene.dx

    def to_dict(self) -> dict:
        """The TOML-shaped dict of this config (``parse_config(cfg.to_dict()) == cfg``)."""
        out: dict[str, Any] = {
            "scene": dataclasses.asdict(self.scene),
            "physics": _listify(dataclasses.asdict(self.physics)),
            "numerics": dataclasses.asdict(self.numerics),
        }
        if self.domain is not None:
            out["domain"] = _listify(dataclasses.asdict(self.domain))
        out["fluid"] = [_spec_dict(f, _FLUID_KEYS[f.shape]) for f in self.fluid]
        if self.wall:
            out["wall"] = [_spec_dict(w, _WALL_KEYS[w.shape]) for w in self.wall]
        if self.porous:
            out["porous"] = [_porous_dict(p) for p in self.porous]
        if self.thin_wall:
            out["thin_wall"] = [_spec_dict(t, _THIN_KEYS[self.scene.dim]) for t in self.thin_wall]
        if self.basin:
            out["basin"] = [
                {k: v for k, v in _listify(dataclasses.asdict(b)).items() if v is not None}
                for b in self.basin
            ]
        if self.piping is not None:
            out["piping"] = _piping_dict(self.piping)
        if self.design is not None:
            out["design"] = _listify(dataclasses.asdict(self.design))
            if self.design.top is None:
                del out["design"]["top"]
        if self.probe:
            out["probe"] = [{"name": q.name, "point": list(q.point)} for q in self.probe]
        if self.validation:
            out["validation"] = copy.deepcopy(self.validation)
        return out

    def override(self, overrides: Mapping[str, Any]) -> SceneConfig:
        """A re-validated copy with dotted keys replaced: ``{"scene.dx": 0.005}``.

        List items are addressed as ``"fluid[0].velocity"``.
        """
        d = self.to_dict()
        for key, value in overrides.items():
            _set_path(d, key, value, self.source)
        return parse_config(d, source=self.source)

    def replace(self, **kwargs: Any) -> SceneConfig:
        """A re-validated copy with fields replaced.

        Keywords are either a section name (``physics=PhysicsSection(...)``, ``fluid=``)
        or a key that is unique across the sections ``scene``, ``physics`` and
        ``numerics`` (``dx=``, ``t_end=``, ``nu=``, ``chunk=`` ...).
        """
        sections = {
            "scene",
            "physics",
            "numerics",
            "domain",
            "fluid",
            "wall",
            "porous",
            "thin_wall",
            "basin",
            "piping",
            "design",
            "probe",
            "validation",
        }
        direct = {k: v for k, v in kwargs.items() if k in sections}
        cfg = dataclasses.replace(self, **direct) if direct else self
        dotted = {}
        for key, value in kwargs.items():
            if key in sections:
                continue
            owner = _SHORT_KEYS.get(key)
            if owner is None:
                raise ConfigError(
                    self.source,
                    key,
                    "cannot override: unknown key"
                    + _did_you_mean(key, list(_SHORT_KEYS) + sorted(sections)),
                )
            dotted[f"{owner}.{key}"] = value
        return cfg.override(dotted)


def _listify(d: dict) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


def _spec_dict(spec, keys: tuple[str, ...]) -> dict:
    out = {}
    for k in keys:
        v = getattr(spec, k)
        if k == "vertices":
            v = [list(p) for p in v]
        elif isinstance(v, tuple):
            v = list(v)
        out[k] = v
    return out


def _piping_dict(piping: PipingSection) -> dict:
    out = {
        "datum": piping.datum,
        "average_from": piping.average_from,
        "steady_tolerance": piping.steady_tolerance,
    }
    out["gauges"] = [list(g) for g in piping.gauges]
    if piping.exit_min is not None:
        out["exit_min"], out["exit_max"] = list(piping.exit_min), list(piping.exit_max)
    return out


def _porous_dict(spec: PorousSpec) -> dict:
    out = _spec_dict(spec, _POROUS_KEYS[spec.shape])
    return {k: v for k, v in out.items() if v is not None}


def _set_path(d: dict, key: str, value: Any, source: str) -> None:
    parts = key.split(".")
    node: Any = d
    for i, part in enumerate(parts):
        name, index = part, None
        if part.endswith("]") and "[" in part:
            name, idx = part[:-1].split("[", 1)
            index = int(idx)
        last = i == len(parts) - 1
        if last and index is None:
            node[name] = value
            return
        if index is None:
            node = node.setdefault(name, {})
        else:
            try:
                item = node[name][index]
            except (KeyError, IndexError, TypeError):
                raise ConfigError(source, key, f"cannot override: no item {part}") from None
            if last:
                node[name][index] = value
                return
            node = item


# --------------------------------------------------------------------------- key checks


@dataclass(frozen=True)
class _Key:
    """One scalar/vector key: how to check it and how to describe it in a message."""

    kind: str  # "float" | "int" | "bool" | "str" | "choice" | "vector" | "vertices" | "interval"
    doc: str  # meaning with units, e.g. "initial particle spacing d [m]"
    lo: float | None = None
    lo_open: bool = False
    hi: float | None = None
    hi_open: bool = False
    choices: tuple[str, ...] = ()
    ints: tuple[int, ...] = ()  # allowed int values, if restricted

    def allowed(self, dim: int | None = None) -> str:
        """A sentence saying what values are allowed (``dim``: the vector length D)."""
        if self.kind == "choice":
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.ints:
            return "one of " + ", ".join(str(i) for i in self.ints)
        base = {
            "float": "a number",
            "int": "an integer",
            "bool": "true or false",
            "str": "a string",
            "vector": f"a list of {dim or 'D'} numbers",
            "vertices": "a list of [x, z] pairs",
            "interval": "a list of 2 numbers [lo, hi], lo < hi",
        }[self.kind]
        rng = []
        if self.lo is not None:
            rng.append(f"{'>' if self.lo_open else '>='} {self.lo:g}")
        if self.hi is not None:
            rng.append(f"{'<' if self.hi_open else '<='} {self.hi:g}")
        if self.lo is not None and self.hi is not None:
            lb = "(" if self.lo_open else "["
            rb = ")" if self.hi_open else "]"
            return f"{base} in {lb}{self.lo:g}, {self.hi:g}{rb}"
        return f"{base} {' and '.join(rng)}".rstrip()


def _fmt(value: Any) -> str:
    return repr(value)


class _Checker:
    """Validation helpers bound to one source (file name) for the messages."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, path: str, message: str) -> ConfigError:
        return ConfigError(self.source, path, message)

    def bad(self, path: str, value: Any, spec: _Key, why: str = "") -> ConfigError:
        why = f" ({why})" if why else ""
        return self.fail(
            path, f"{_fmt(value)} is not allowed{why}: {spec.doc} must be {spec.allowed()}"
        )

    def table(self, path: str, value: Any) -> dict:
        if not isinstance(value, dict):
            raise self.fail(
                path,
                f"{_fmt(value)} is not allowed: must be a table "
                f"([{path}] in TOML), got {type(value).__name__}",
            )
        return value

    def unknown_keys(self, path: str, table: dict, allowed: list[str], context: str = "") -> None:
        for key in table:
            if key not in allowed:
                where = f"{path}.{key}" if path else str(key)
                ctx = f" {context}" if context else ""
                raise self.fail(
                    where,
                    f"unknown key {key!r}{ctx}"
                    f"{_did_you_mean(str(key), allowed)}; allowed keys: "
                    f"{', '.join(allowed)}",
                )

    def number(self, path: str, value: Any, spec: _Key) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.bad(path, value, spec, f"got {type(value).__name__}")
        v = float(value)
        if not math.isfinite(v):
            raise self.bad(path, value, spec, "not finite")
        return v

    def value(self, path: str, value: Any, spec: _Key, dim: int | None = None) -> Any:
        """Check ``value`` against ``spec``; returns the normalised value."""
        k = spec.kind
        if k == "bool":
            if not isinstance(value, bool):
                raise self.bad(path, value, spec, f"got {type(value).__name__}")
            return value
        if k in ("str", "choice"):
            if not isinstance(value, str):
                raise self.bad(path, value, spec, f"got {type(value).__name__}")
            if k == "choice" and value not in spec.choices:
                hint = _did_you_mean(value, spec.choices).strip(" ()")
                raise self.bad(path, value, spec, hint)
            if k == "str" and not value:
                raise self.bad(path, value, spec, "empty")
            return value
        if k == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.bad(path, value, spec, f"got {type(value).__name__}")
            if spec.ints and value not in spec.ints:
                raise self.bad(path, value, spec)
            self._range(path, value, value, spec)
            return value
        if k == "float":
            v = self.number(path, value, spec)
            self._range(path, value, v, spec)
            return v
        if k == "vector":
            return self.vector(path, value, spec, dim)
        if k == "vertices":
            return self.vertices(path, value, spec)
        if k == "interval":
            return self.interval(path, value, spec)
        raise AssertionError(k)  # pragma: no cover

    def _range(self, path: str, raw: Any, v: float, spec: _Key) -> None:
        if spec.lo is not None and (v < spec.lo or (spec.lo_open and v == spec.lo)):
            raise self.bad(path, raw, spec)
        if spec.hi is not None and (v > spec.hi or (spec.hi_open and v == spec.hi)):
            raise self.bad(path, raw, spec)

    def vector(self, path: str, value: Any, spec: _Key, dim: int) -> Vector:
        if not isinstance(value, (list, tuple)):
            raise self.fail(
                path,
                f"{_fmt(value)} is not allowed: {spec.doc} must be a list "
                f"of {dim} numbers (dim = {dim}), got "
                f"{type(value).__name__}",
            )
        if len(value) != dim:
            raise self.fail(
                path,
                f"{_fmt(value)} is not allowed: {spec.doc} must have "
                f"{dim} components (dim = {dim}), got {len(value)}",
            )
        comp = _Key("float", spec.doc + " component")
        return tuple(self.number(f"{path}[{i}]", c, comp) for i, c in enumerate(value))

    def interval(self, path: str, value: Any, spec: _Key) -> tuple[float, float]:
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            many = isinstance(value, (list, tuple))
            got = f"{len(value)} item(s)" if many else type(value).__name__
            raise self.fail(
                path,
                f"{_fmt(value)} is not allowed: {spec.doc} must be {spec.allowed()}, got {got}",
            )
        comp = _Key("float", spec.doc + " bound")
        lo, hi = (self.number(f"{path}[{i}]", c, comp) for i, c in enumerate(value))
        if not lo < hi:
            raise self.fail(
                path,
                f"{_fmt(value)} is not allowed: {spec.doc} must be {spec.allowed()} "
                f"(its upper bound {hi:g} is not above its lower bound {lo:g})",
            )
        return lo, hi

    def vertices(self, path: str, value: Any, spec: _Key) -> tuple[tuple[float, float], ...]:
        if not isinstance(value, (list, tuple)):
            raise self.fail(
                path,
                f"{_fmt(value)} is not allowed: {spec.doc} must be "
                f"{spec.allowed()}, got {type(value).__name__}",
            )
        if len(value) < 3:
            raise self.fail(
                path,
                f"{_fmt(value)} is not allowed: a polygon needs at least "
                f"3 vertices, got {len(value)}",
            )
        pt = _Key("vector", "a polygon vertex [x, z] [m]")
        verts = tuple(self.vector(f"{path}[{i}]", v, pt, 2) for i, v in enumerate(value))
        problem = geometry.polygon_problem(verts)
        if problem is not None:
            raise self.fail(
                path,
                f"{_fmt(value)} is not allowed: {problem}; "
                "a polygon must be simple (no self-intersection)",
            )
        return verts


def _did_you_mean(word: str, options) -> str:
    match = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    return f" (did you mean {match[0]!r}?)" if match else ""


# --------------------------------------------------------------------------- the schema

_SCENE_KEYS: dict[str, _Key] = {
    "name": _Key("str", "scene.name (a label)"),
    "dim": _Key("int", "the spatial dimension D", ints=(2, 3)),
    "dx": _Key("float", "the initial particle spacing d [m]", lo=0.0, lo_open=True),
    "t_end": _Key("float", "the end time [s]", lo=0.0, lo_open=True),
    "dt": _Key("float", "the fixed time step [s]", lo=0.0, lo_open=True),
    "output_every": _Key("float", "the interval between output frames [s]", lo=0.0, lo_open=True),
    "dtype": _Key("choice", "the array dtype", choices=("float32", "float64")),
    "checkpoint_frames": _Key(
        "int", "the number of output frames between checkpoints (0: at the end only)", lo=0
    ),
}
_PHYSICS_KEYS: dict[str, _Key] = {
    "rho": _Key("float", "the water density rho_w [kg/m^3]", lo=0.0, lo_open=True),
    "nu": _Key("float", "the kinematic viscosity [m^2/s]", lo=0.0),
    "gravity": _Key("vector", "the gravity vector [m/s^2]"),
    "turbulence": _Key("bool", "Smagorinsky turbulence on/off"),
    "cs": _Key("float", "the Smagorinsky constant Cs [-]", lo=0.0),
    "cm": _Key("float", "the added-mass coefficient CM [-]", lo=0.0),
}

_NUMERICS_KEYS: dict[str, _Key] = {
    "alpha_r": _Key("float", "the PPE relaxation alpha_r [-]", lo=0.0),
    "beta_n": _Key("float", "the Neumann coefficient beta_N [-]", lo=0.0, hi=1.0, hi_open=True),
    "cg_rtol": _Key(
        "float", "the CG relative tolerance [-]", lo=0.0, lo_open=True, hi=1.0, hi_open=True
    ),
    "cg_maxiter": _Key("int", "the CG iteration cap", lo=1),
    "skin": _Key("float", "the neighbour skin [in units of dx]", lo=0.0),
    "chunk": _Key("int", "the number of steps per scan chunk", lo=1),
    "free_surface": _Key("bool", "free-surface detection on/off"),
    "periodic": _Key("bool", "periodic box on/off"),
    "marker_refine": _Key("int", "the porous markers per dx per axis", ints=(1, 2, 3, 4)),
    "adaptive_dt": _Key("bool", "the adaptive time step on/off"),
    "cfl": _Key("float", "the Courant number C_cfl [-]", lo=0.0, lo_open=True, hi=1.0),
    "scheme": _Key("choice", "the numerical scheme", choices=("porisph", "thesis")),
}
# keys the scheme sets (:mod:`porisph_jax.scheme`): refused with the reason, not as unknown
SCHEME_SET_KEYS = (
    "density_correction",
    "surface_pressure",
    "pressure_gradient",
    "ppe_form",
    "coarse_cell",
    "h_over_d",
    "surface_relaxation",
    "mixed_relaxation",
    "surface_wall_cover",
)
_BOX_KEY = {
    "min": _Key("vector", "the lower corner [m]"),
    "max": _Key("vector", "the upper corner [m]"),
}
_VERTICES_KEY = _Key("vertices", "the polygon vertices [m] (of a prism: its section in x-z)")
_SPAN_KEY = _Key("interval", "the prism's extent across y, [y0, y1] [m]")
_VELOCITY_KEY = _Key("vector", "the initial velocity [m/s]")
_LID_KEY = _Key("bool", "the tank lid on/off")
_CONDITION_KEY = _Key("choice", "the wall condition", choices=("slip", "no-slip"))
_SHAPE_FLUID = _Key("choice", "the fluid shape", choices=("box", "polygon", "prism"))
_SHAPE_WALL = _Key("choice", "the wall shape", choices=("tank", "box", "polygon", "prism"))

# the geometric keys of each shape (in to_dict order)
_SHAPE_KEYS = {
    "box": ("min", "max"),
    "tank": ("min", "max", "lid"),
    "polygon": ("vertices",),
    "prism": ("vertices", "span"),
}


def _zeros(dim: int) -> Vector:
    return (0.0,) * dim


@dataclass(frozen=True)
class _ObjectKind:
    """What one kind of object list (``[[fluid]]``, ``[[wall]]``) accepts.

    spec: the dataclass built; shape: the allowed shapes; keys: the per-object keys
    beyond the geometry, each with its check and a default ``default(dim)`` (None:
    required). A per-object range check, or a new object kind (e.g. ``[[porous]]`` with
    ``eps0`` in (0, 1] and ``d50`` > 0 [m]), is one entry here.
    """

    spec: type
    shape: _Key
    keys: dict[str, tuple[_Key, Any]]


_OBJECT_KINDS: dict[str, _ObjectKind] = {
    "fluid": _ObjectKind(FluidSpec, _SHAPE_FLUID, {"velocity": (_VELOCITY_KEY, _zeros)}),
    "wall": _ObjectKind(
        WallSpec, _SHAPE_WALL, {"condition": (_CONDITION_KEY, lambda dim: "no-slip")}
    ),
}


def _keys_of(kind: str, shape: str) -> tuple[str, ...]:
    """All keys an object of ``kind`` and ``shape`` takes, in to_dict order."""
    return ("shape", *_SHAPE_KEYS[shape], *_OBJECT_KINDS[kind].keys)


_FLUID_KEYS = {s: _keys_of("fluid", s) for s in _SHAPE_FLUID.choices}
_WALL_KEYS = {s: _keys_of("wall", s) for s in _SHAPE_WALL.choices}
_POROUS_MATERIAL = ("eps0", "d50", "gs", "alpha", "alpha_factor", "beta", "beta_factor")
_POROUS_KEYS = {
    shape: ("shape", *_SHAPE_KEYS[shape], *_POROUS_MATERIAL)
    for shape in ("box", "polygon", "prism")
}
_MATERIAL_KEYS: dict[str, _Key] = {
    "eps0": _Key("float", "the porosity eps0 [-]", lo=0.0, lo_open=True, hi=1.0),
    "d50": _Key("float", "the mean grain diameter D50 [m]", lo=0.0, lo_open=True),
    "gs": _Key("float", "the grain specific gravity Gs [-]", lo=1.0, lo_open=True),
    "alpha": _Key("float", "the constant resistance coefficient alpha [-]", lo=0.0),
    "alpha_factor": _Key("float", "the factor on Du Plessis' alpha [-]", lo=0.0),
    "beta": _Key("float", "the constant resistance coefficient beta [-]", lo=0.0),
    "beta_factor": _Key("float", "the factor on Du Plessis' beta [-]", lo=0.0),
}
_SHAPE_POROUS = _Key("choice", "the porous shape", choices=("box", "polygon", "prism"))
_TOP_LEVEL = (
    "scene",
    "physics",
    "numerics",
    "domain",
    "fluid",
    "wall",
    "porous",
    "thin_wall",
    "basin",
    "piping",
    "design",
    "probe",
    "validation",
)
_THIN_KEYS = {2: ("start", "end", "condition"), 3: ("origin", "edge1", "edge2", "condition")}
_THIN_GEOMETRY: dict[str, _Key] = {
    "start": _Key("vector", "the start point of the thin wall [m]"),
    "end": _Key("vector", "the end point of the thin wall [m]"),
    "origin": _Key("vector", "a corner of the thin rectangle [m]"),
    "edge1": _Key("vector", "the first edge vector of the thin rectangle [m]"),
    "edge2": _Key("vector", "the second edge vector of the thin rectangle [m]"),
}

_SHORT_KEYS: dict[str, str] = {
    **{k: "scene" for k in _SCENE_KEYS},
    **{k: "physics" for k in _PHYSICS_KEYS},
    **{k: "numerics" for k in _NUMERICS_KEYS},
}


def _section(
    chk: _Checker,
    raw: dict,
    name: str,
    keys: dict[str, _Key],
    cls,
    dim: int | None,
    defaults: Mapping[str, Any] | None = None,
) -> Any:
    defaults = defaults or {}
    table = chk.table(name, raw.get(name, {}))
    chk.unknown_keys(name, table, list(keys))
    values = {}
    for key, spec in keys.items():
        if key in table:
            values[key] = chk.value(f"{name}.{key}", table[key], spec, dim)
        elif key in defaults:
            values[key] = defaults[key]
    return cls(**values)


def _required(
    chk: _Checker, table: dict, path: str, key: str, spec: _Key, dim: int, context: str
) -> Any:
    if key not in table:
        raise chk.fail(
            f"{path}.{key}",
            f"missing key {key!r} ({context}): {spec.doc} must be {spec.allowed(dim)}",
        )
    return chk.value(f"{path}.{key}", table[key], spec, dim)


def _corners(chk: _Checker, table: dict, path: str, dim: int, what: str):
    lo = _required(chk, table, path, "min", _BOX_KEY["min"], dim, what)
    hi = _required(chk, table, path, "max", _BOX_KEY["max"], dim, what)
    for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
        if not a < b:
            raise chk.fail(
                f"{path}.max",
                f"{list(hi)} is not allowed: the upper corner "
                f"[m] must be > min = {list(lo)} in every "
                f"component (component {i}: {b:g} <= {a:g})",
            )
    return lo, hi


def _shape_of(chk: _Checker, table: dict, path: str, spec: _Key, dim: int) -> str:
    if "shape" not in table:
        raise chk.fail(f"{path}.shape", f"missing key 'shape': {spec.doc} must be {spec.allowed()}")
    shape = chk.value(f"{path}.shape", table["shape"], spec)
    if shape == "polygon" and dim == 3:
        raise chk.fail(
            f"{path}.shape",
            "'polygon' is not allowed with dim = 3: polygons are 2D only; use 'prism' "
            "(the same vertices [x, z], extruded across y over span = [y0, y1]) or 'box'",
        )
    if shape == "prism" and dim == 2:
        raise chk.fail(
            f"{path}.shape",
            "'prism' is not allowed with dim = 2: a prism is 3D only (a polygon in x-z "
            "extruded across y); use 'polygon' with the same vertices and drop span",
        )
    return shape


def _geometry_keys(chk: _Checker, table: dict, path: str, kind: str, shape: str, dim: int):
    """The geometric values of one object: min, max (and lid), vertices, or vertices
    and span."""
    what = f"a {kind} {shape}"
    if shape == "polygon":
        why = f"{what} needs vertices"
        verts = _required(chk, table, path, "vertices", _VERTICES_KEY, dim, why)
        return {"vertices": verts}
    if shape == "prism":
        why = f"{what} needs vertices (its section in x-z) and span (its extent across y)"
        return {
            key: _required(chk, table, path, key, spec, dim, why)
            for key, spec in (("vertices", _VERTICES_KEY), ("span", _SPAN_KEY))
        }
    lo, hi = _corners(chk, table, path, dim, f"{what} needs min and max")
    out = {"min": lo, "max": hi}
    if shape == "tank":
        out["lid"] = chk.value(f"{path}.lid", table.get("lid", False), _LID_KEY)
    return out


def _object(chk: _Checker, kind: str, table: Any, path: str, dim: int):
    """One ``[[fluid]]`` / ``[[wall]]`` table, checked against ``_OBJECT_KINDS[kind]``."""
    spec = _OBJECT_KINDS[kind]
    table = chk.table(path, table)
    shape = _shape_of(chk, table, path, spec.shape, dim)
    chk.unknown_keys(path, table, list(_keys_of(kind, shape)), f"for shape = {shape!r}")
    values = _geometry_keys(chk, table, path, kind, shape, dim)
    for key, (key_spec, default) in spec.keys.items():
        if key in table:
            values[key] = chk.value(f"{path}.{key}", table[key], key_spec, dim)
        elif default is None:
            values[key] = _required(chk, table, path, key, key_spec, dim, f"a {kind} object")
        else:
            values[key] = default(dim)
    return spec.spec(shape, **values)


def _porous(chk: _Checker, table: Any, path: str, dim: int) -> PorousSpec:
    table = chk.table(path, table)
    shape = _shape_of(chk, table, path, _SHAPE_POROUS, dim)
    chk.unknown_keys(path, table, list(_POROUS_KEYS[shape]), f"for shape = {shape!r}")
    what = "a porous material needs eps0 and d50"
    values = {
        k: _required(chk, table, path, k, _MATERIAL_KEYS[k], dim, what) for k in ("eps0", "d50")
    }
    for k in _POROUS_MATERIAL[2:]:
        if k in table:
            values[k] = chk.value(f"{path}.{k}", table[k], _MATERIAL_KEYS[k])
    for coef in ("alpha", "beta"):
        if coef in table and f"{coef}_factor" in table:
            raise chk.fail(
                f"{path}.{coef}_factor",
                f"give either {coef} (a constant) or {coef}_factor (a multiplier on the "
                f"Du Plessis closure), not both",
            )
    geometry_values = _geometry_keys(chk, table, path, "porous", shape, dim)
    return PorousSpec(shape, **geometry_values, **values)


def _thin_wall(chk: _Checker, table: Any, path: str, dim: int) -> ThinWallSpec:
    """One ``[[thin_wall]]`` table: a segment (2D) or an orthogonal rectangle (3D)."""
    table = chk.table(path, table)
    keys = _THIN_KEYS[dim]
    chk.unknown_keys(path, table, list(keys), f"for a thin wall in dim = {dim}")
    what = (
        "a 2D thin wall needs start and end"
        if dim == 2
        else ("a 3D thin wall needs origin, edge1 and edge2")
    )
    values = {k: _required(chk, table, path, k, _THIN_GEOMETRY[k], dim, what) for k in keys[:-1]}
    values["condition"] = chk.value(
        f"{path}.condition", table.get("condition", "no-slip"), _CONDITION_KEY
    )
    if dim == 2 and values["start"] == values["end"]:
        raise chk.fail(
            f"{path}.end",
            f"{list(values['end'])} is not allowed: the end point [m] must differ from "
            f"start = {list(values['start'])} (a thin wall needs a non-zero length)",
        )
    if dim == 3:
        e1, e2 = values["edge1"], values["edge2"]
        n1, n2 = math.hypot(*e1), math.hypot(*e2)
        for key, n in (("edge1", n1), ("edge2", n2)):
            if n == 0.0:
                raise chk.fail(
                    f"{path}.{key}",
                    f"{list(values[key])} is not allowed: an edge vector [m] must have a "
                    "non-zero length",
                )
        dot = sum(a * b for a, b in zip(e1, e2, strict=True))
        if abs(dot) > 1e-9 * n1 * n2:
            raise chk.fail(
                f"{path}.edge2",
                f"{list(e2)} is not allowed: edge1 and edge2 [m] must be orthogonal (a "
                f"rectangle), but edge1 . edge2 = {dot:g} m^2; make them perpendicular",
            )
    return ThinWallSpec(**values)


_BASIN_KEYS: dict[str, _Key] = {
    "name": _Key("str", "the basin name (a label)"),
    "x_min": _Key("float", "the basin's lower x bound [m]"),
    "x_max": _Key("float", "the basin's upper x bound [m]"),
    "level": _Key("float", "the basin's still-water level [m]", lo=0.0, lo_open=True),
    "span": _Key("interval", "the basin's extent across y (3D), [y0, y1] [m]"),
}
# the keys of a basin in each dimension
_BASIN_DIM_KEYS = {
    2: ("name", "x_min", "x_max", "level"),
    3: ("name", "x_min", "x_max", "level", "span"),
}
_PIPING_KEYS: dict[str, _Key] = {
    "datum": _Key("float", "the datum of the piezometric head [m]"),
    "exit_min": _Key("vector", "the lower corner of the exit zone [m]"),
    "exit_max": _Key("vector", "the upper corner of the exit zone [m]"),
    "average_from": _Key("float", "the start of the steady averaging window [s]", lo=0.0),
    "steady_tolerance": _Key(
        "float",
        "the largest standard deviation of a gauge head over the steady window [m]",
        lo=0.0,
        lo_open=True,
    ),
}


def _basin(chk: _Checker, table: Any, path: str, dim: int) -> BasinSpec:
    """One ``[[basin]]`` table, x_min < x_max; in 3D with its span across y."""
    table = chk.table(path, table)
    chk.unknown_keys(path, table, list(_BASIN_DIM_KEYS[dim]), f"for a basin in dim = {dim}")
    what = "a basin needs x_min, x_max and level" + (
        " and, in 3D, span (its extent across y, the channel's width)" if dim == 3 else ""
    )
    values = {
        k: _required(chk, table, path, k, _BASIN_KEYS[k], dim, what)
        for k in _BASIN_DIM_KEYS[dim][1:]
    }
    values["name"] = chk.value(f"{path}.name", table.get("name", path), _BASIN_KEYS["name"])
    if not values["x_min"] < values["x_max"]:
        raise chk.fail(
            f"{path}.x_max",
            f"{values['x_max']!r} is not allowed: the basin's upper x bound [m] must be > "
            f"x_min = {values['x_min']!r}",
        )
    return BasinSpec(**values)


def _points(chk: _Checker, value: Any, path: str, dim: int) -> tuple[tuple[float, ...], ...]:
    """A list of points [m] of ``dim`` components, [x, z] or [x, y, z] (the gauges)."""
    axes = "[x, z]" if dim == 2 else "[x, y, z]"
    if not isinstance(value, (list, tuple)):
        raise chk.fail(
            path,
            f"{_fmt(value)} is not allowed: the gauges must be a list of {axes} points "
            f"[m], got {type(value).__name__}",
        )
    pt = _Key("vector", f"a gauge point {axes} [m]")
    return tuple(chk.vector(f"{path}[{i}]", v, pt, dim) for i, v in enumerate(value))


def _piping(chk: _Checker, raw: Any, dim: int, t_end: float) -> PipingSection:
    """The ``[piping]`` table: datum required; gauges and the exit box's corners of
    ``dim`` components; the exit box both corners or none."""
    table = chk.table("piping", raw)
    chk.unknown_keys("piping", table, [*_PIPING_KEYS, "gauges"])
    datum = _required(chk, table, "piping", "datum", _PIPING_KEYS["datum"], dim, "[piping]")
    values: dict[str, Any] = {"datum": datum}
    if "gauges" in table:
        values["gauges"] = _points(chk, table["gauges"], "piping.gauges", dim)
    if ("exit_min" in table) != ("exit_max" in table):
        raise chk.fail(
            "piping.exit_max" if "exit_min" in table else "piping.exit_min",
            "missing: the exit zone needs both exit_min and exit_max (the box corners) [m]",
        )
    if "exit_min" in table:
        lo, hi = _corners(
            chk,
            {"min": table["exit_min"], "max": table["exit_max"]},
            "piping.exit",
            dim,
            "the exit zone",
        )
        values["exit_min"], values["exit_max"] = lo, hi
    if "average_from" in table:
        start = chk.value(
            "piping.average_from", table["average_from"], _PIPING_KEYS["average_from"]
        )
        if start >= t_end:
            raise chk.fail(
                "piping.average_from",
                f"{start!r} is not allowed: the steady window starts [s] before t_end = "
                f"{t_end!r} [s]; lower it or raise scene.t_end",
            )
        values["average_from"] = start
    if "steady_tolerance" in table:
        values["steady_tolerance"] = chk.value(
            "piping.steady_tolerance", table["steady_tolerance"], _PIPING_KEYS["steady_tolerance"]
        )
    return PipingSection(**values)


_PROBE_KEYS: dict[str, _Key] = {
    "name": _Key("str", "the probe's name (a label, the prefix of its CSV columns)"),
    "point": _Key("vector", "the probe point [m]"),
}
_PROBE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]*$")


def _probes(chk: _Checker, items: list, dim: int) -> tuple[ProbeSpec, ...]:
    """The ``[[probe]]`` tables: name and point required, names unique and plain."""
    out: list[ProbeSpec] = []
    for i, table in enumerate(items):
        path = f"probe[{i}]"
        table = chk.table(path, table)
        chk.unknown_keys(path, table, list(_PROBE_KEYS))
        what = "a probe needs a name and a point"
        name, point = (
            _required(chk, table, path, k, spec, dim, what) for k, spec in _PROBE_KEYS.items()
        )
        if not _PROBE_NAME.match(name):
            raise chk.fail(
                f"{path}.name",
                f"{name!r} is not allowed: {_PROBE_KEYS['name'].doc} must start with a letter "
                "or digit and hold letters, digits, '_' and '-' only (it names CSV columns)",
            )
        if any(q.name == name for q in out):
            raise chk.fail(
                f"{path}.name",
                f"{name!r} is not allowed: another [[probe]] has this name; give each a "
                "name of its own",
            )
        out.append(ProbeSpec(name, point))
    return tuple(out)


_DESIGN_KEYS: dict[str, _Key] = {
    "tips": _Key("float", "a pile tip height z [m]"),
    "sea_x": _Key("float", "a sea-side pile position x [m]"),
    "harbour_x": _Key("float", "a harbour-side pile position x [m]"),
    "layouts": _Key("choice", "a pile layout", choices=DESIGN_LAYOUTS),
    "top": _Key("float", "the piles' top height z [m]"),
    "level_differences": _Key(
        "float", "a water-level difference dH [m]", lo=0.0, lo_open=True
    ),
    "level_difference": _Key(
        "float", "the design's water-level difference dH [m]", lo=0.0, lo_open=True
    ),
    "target_safety": _Key("float", "the target safety factor [-]", lo=0.0, lo_open=True),
    "h": _Key("float", "the steady solver's grid spacing h [m]", lo=0.0, lo_open=True),
    "sph_dx": _Key("float", "the SPH check's particle spacing d [m]", lo=0.0, lo_open=True),
}
_DESIGN_LISTS = ("tips", "sea_x", "harbour_x", "layouts", "level_differences")


def _design_list(chk: _Checker, value: Any, path: str, spec: _Key) -> tuple:
    """A list of values of ``spec`` (the [design] ranges), each checked by name."""
    if not isinstance(value, (list, tuple)):
        raise chk.fail(
            path,
            f"{_fmt(value)} is not allowed: must be a list, each item {spec.doc} "
            f"({spec.allowed()}), got {type(value).__name__}",
        )
    return tuple(chk.value(f"{path}[{i}]", v, spec) for i, v in enumerate(value))


def _design(chk: _Checker, raw: Any, dim: int, piping, porous) -> DesignSection:
    """The ``[design]`` table: tips required, below the top; each layout's positions
    given; the [piping] exit box and one porous polygon (the steady section) present."""
    table = chk.table("design", raw)
    if dim != 2:
        raise chk.fail("design", "[design] is allowed with dim = 2 only (the steady solver)")
    chk.unknown_keys("design", table, list(_DESIGN_KEYS))
    if piping is None or piping.exit_min is None:
        raise chk.fail(
            "design",
            "[design] needs the exit zone: add [piping] with exit_min and exit_max [m]",
        )
    if len(porous) != 1 or porous[0].shape != "polygon":
        raise chk.fail(
            "design",
            f"[design] needs one porous polygon (the mound), the scene has {len(porous)} "
            "[[porous]] material(s)",
        )
    if "tips" not in table:
        raise chk.fail(
            "design.tips", "missing key 'tips': the pile tip heights z [m], a list of numbers"
        )
    values: dict[str, Any] = {}
    for key, spec in _DESIGN_KEYS.items():
        if key in table:
            if key in _DESIGN_LISTS:
                values[key] = _design_list(chk, table[key], f"design.{key}", spec)
            else:
                values[key] = chk.value(f"design.{key}", table[key], spec)
    design = DesignSection(**values)
    for key in ("tips", "layouts", "level_differences"):
        if not getattr(design, key):
            raise chk.fail(f"design.{key}", f"[] is not allowed: give at least one {key} value")
    for layout in design.layouts:
        for side in ("sea", "harbour"):
            if layout in (side, "both") and not getattr(design, f"{side}_x"):
                raise chk.fail(
                    f"design.{side}_x",
                    f"missing: the layout {layout!r} needs at least one {side}-side pile "
                    f"position x [m]; give {side}_x or drop {layout!r} from design.layouts",
                )
    top = design.top if design.top is not None else max(z for _, z in porous[0].vertices)
    for i, tip in enumerate(design.tips):
        if not tip < top:
            raise chk.fail(
                f"design.tips[{i}]",
                f"{tip!r} is not allowed: a pile tip height z [m] must lie below the piles' "
                f"top z = {top!r} (design.top, default the mound's crest)",
            )
    return design


def _objects(chk: _Checker, raw: dict, name: str) -> list:
    items = raw.get(name, [])
    if isinstance(items, dict):  # [fluid] written instead of [[fluid]]: accept one table
        items = [items]
    if not isinstance(items, list):
        raise chk.fail(
            name, f"{_fmt(items)} is not allowed: must be an array of tables ([[{name}]] in TOML)"
        )
    return items


# --------------------------------------------------------------------------- entry points


def parse_config(raw: Mapping[str, Any], source: str = "<dict>") -> SceneConfig:
    """Validate a TOML-shaped dict and return the :class:`SceneConfig`.

    Raises :class:`ConfigError` naming ``source``, the key path, the value and what is
    allowed.
    """
    chk = _Checker(source)
    if not isinstance(raw, Mapping):
        raise chk.fail("", f"a config must be a table (a dict), got {type(raw).__name__}")
    raw = dict(raw)
    chk.unknown_keys("", raw, list(_TOP_LEVEL), "at the top level")

    default_name = Path(source).stem if not source.startswith("<") else "scene"
    scene = _section(chk, raw, "scene", _SCENE_KEYS, SceneSection, None, {"name": default_name})
    dim = scene.dim
    if scene.dt > scene.t_end:
        raise chk.fail(
            "scene.dt",
            f"{scene.dt!r} is not allowed: the time step [s] must "
            f"be <= t_end = {scene.t_end!r} [s]",
        )
    if scene.output_every < scene.dt:
        raise chk.fail(
            "scene.output_every",
            f"{scene.output_every!r} is not allowed: the interval between output frames "
            f"[s] must be >= dt = {scene.dt!r} [s] (one frame per step at most); raise "
            "scene.output_every or lower scene.dt",
        )
    physics = _section(
        chk,
        raw,
        "physics",
        _PHYSICS_KEYS,
        PhysicsSection,
        dim,
        {"gravity": tuple([0.0] * (dim - 1) + [-9.81])},
    )
    for key in SCHEME_SET_KEYS:
        if key in raw.get("numerics", {}):
            raise chk.fail(
                f"numerics.{key}",
                "is not a setting: the numerical scheme sets it, from the scene where it "
                'depends on it (porisph_jax.scheme); remove the key (numerics.scheme = '
                '"porisph", the default, or "thesis" chooses the method)',
            )
    numerics = _section(chk, raw, "numerics", _NUMERICS_KEYS, NumericsSection, None)

    domain = None
    if "domain" in raw:
        table = chk.table("domain", raw["domain"])
        chk.unknown_keys("domain", table, ["min", "max"])
        lo, hi = _corners(chk, table, "domain", dim, "[domain] needs min and max")
        domain = DomainSection(lo, hi)

    fluid_items = _objects(chk, raw, "fluid")
    if not fluid_items:
        raise chk.fail(
            "fluid", "missing: at least one [[fluid]] object (a box or a polygon) is required"
        )
    fluid = tuple(_object(chk, "fluid", t, f"fluid[{i}]", dim) for i, t in enumerate(fluid_items))
    wall_items = _objects(chk, raw, "wall")
    wall = tuple(_object(chk, "wall", t, f"wall[{i}]", dim) for i, t in enumerate(wall_items))
    porous = tuple(
        _porous(chk, t, f"porous[{i}]", dim) for i, t in enumerate(_objects(chk, raw, "porous"))
    )

    thin_wall = tuple(
        _thin_wall(chk, t, f"thin_wall[{i}]", dim)
        for i, t in enumerate(_objects(chk, raw, "thin_wall"))
    )

    if numerics.periodic:
        if thin_wall:
            raise chk.fail(
                "thin_wall",
                f"{len(thin_wall)} thin wall(s) are not allowed with numerics.periodic = "
                "true (the visibility test works in free space): remove them or the "
                "periodic box",
            )
        if domain is None:
            raise chk.fail(
                "domain",
                "missing: numerics.periodic = true needs a [domain] "
                "table with min and max (the periodic box) [m]",
            )
        if wall:
            raise chk.fail(
                "wall",
                f"{len(wall)} wall object(s) are not allowed with "
                "numerics.periodic = true (a periodic box has no walls)",
            )

    basin = tuple(
        _basin(chk, t, f"basin[{i}]", dim) for i, t in enumerate(_objects(chk, raw, "basin"))
    )
    piping = _piping(chk, raw["piping"], dim, scene.t_end) if "piping" in raw else None
    design = _design(chk, raw["design"], dim, piping, porous) if "design" in raw else None
    probe = _probes(chk, _objects(chk, raw, "probe"), dim)

    validation = {}
    if "validation" in raw:
        validation = copy.deepcopy(chk.table("validation", raw["validation"]))

    return SceneConfig(
        scene=scene,
        physics=physics,
        numerics=numerics,
        fluid=fluid,
        wall=wall,
        porous=porous,
        domain=domain,
        thin_wall=thin_wall,
        basin=basin,
        piping=piping,
        design=design,
        probe=probe,
        validation=validation,
        source=source,
    )


def load_config(path: str | Path) -> SceneConfig:
    """Read and validate a TOML scene file (see the module docstring for the schema)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(str(path), "", "no such file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(path), "", f"invalid TOML: {e}") from None
    return parse_config(raw, source=str(path))


__all__ = [
    "ConfigError",
    "SceneConfig",
    "SceneSection",
    "PhysicsSection",
    "NumericsSection",
    "DomainSection",
    "FluidSpec",
    "WallSpec",
    "PorousSpec",
    "ThinWallSpec",
    "BasinSpec",
    "PipingSection",
    "DesignSection",
    "ProbeSpec",
    "parse_config",
    "load_config",
]
