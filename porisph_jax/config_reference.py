"""The config reference, docs/config_reference.md, generated from the schema in ``config``.

The schema is the single source: each key's definition (with units) and its allowed values
come from the ``config._Key`` that ``parse_config`` checks it with; its default from what
``parse_config`` fills in for a minimal 2D and 3D scene (so dimension-dependent defaults
show both), or from the section's dataclass. The sections are ``config._TOP_LEVEL`` in
order; a section's keys are ``config._<NAME>_KEYS`` unless :data:`_OBJECT_KEYS` composes
them from the shared geometric keys.

    python -m porisph_jax.config_reference      # rewrites docs/config_reference.md
"""

from __future__ import annotations

import dataclasses
import re
import sys
import typing
from pathlib import Path
from typing import Any

from porisph_jax import config as C

DOC_PATH = Path(__file__).resolve().parent.parent / "docs" / "config_reference.md"

# the keys of the sections that share the geometric keys (box corners, polygon vertices,
# a prism's vertices and span)
_OBJECT_KEYS: dict[str, dict[str, C._Key]] = {
    "domain": dict(C._BOX_KEY),
    "fluid": {
        "shape": C._SHAPE_FLUID,
        **C._BOX_KEY,
        "vertices": C._VERTICES_KEY,
        "span": C._SPAN_KEY,
        "velocity": C._VELOCITY_KEY,
    },
    "wall": {
        "shape": C._SHAPE_WALL,
        **C._BOX_KEY,
        "vertices": C._VERTICES_KEY,
        "span": C._SPAN_KEY,
        "lid": C._LID_KEY,
        "condition": C._CONDITION_KEY,
    },
    "porous": {
        "shape": C._SHAPE_POROUS,
        **C._BOX_KEY,
        "vertices": C._VERTICES_KEY,
        "span": C._SPAN_KEY,
        **C._MATERIAL_KEYS,
    },
    "thin_wall": {**C._THIN_GEOMETRY, "condition": C._CONDITION_KEY},
}
# keys checked by a helper of their own rather than a _Key of the section's table
_EXTRA_KEYS: dict[str, dict[str, C._Key]] = {
    "piping": {"gauges": C._Key("vector", "a head gauge point [x, z] (3D: [x, y, z]) [m]")},
}
# the keys of a section that apply to some shapes (or dimensions) only
_SHAPE_KEYS: dict[str, dict[Any, tuple[str, ...]]] = {
    "fluid": C._FLUID_KEYS,
    "wall": C._WALL_KEYS,
    "porous": C._POROUS_KEYS,
    "thin_wall": {f"dim = {d}": keys for d, keys in C._THIN_KEYS.items()},
    "basin": {f"dim = {d}": keys for d, keys in C._BASIN_DIM_KEYS.items()},
}
# defaults that parse_config derives from the source rather than takes from the dataclass
_DEFAULT_NOTES = {
    ("scene", "name"): "the file's name without .toml",
    ("scene", "dim"): "`2`",
    ("basin", "name"): "its key path, `basin[i]`",
    ("design", "top"): "the mound's highest vertex",
}

_INTRO = {
    "scene": "What is simulated, how finely and for how long. Rules: dt <= t_end and "
    "output_every >= dt; a fixed dt above the stability bound is refused with the bound "
    "(see the guide, *Time step*).",
    "physics": "The fluid and the closures of METHOD's momentum equation (docs/method.md, "
    "section 1).",
    "numerics": "The solver's settings. The method is chosen as a whole by `scheme` "
    "(docs/numerics.md); the kernel width and the CG's coarse cells follow from the scene.",
    "domain": "Optional bounding box; required when numerics.periodic = true (then it is "
    "the periodic box, and no [[wall]] or [[thin_wall]] is allowed).",
    "fluid": "Initial water: one table per region (at least one). A polygon is 2D only; a "
    "prism (3D only) is a polygon in x-z, its vertices [x, z], extruded across y over span.",
    "wall": "Solids filled with wall particles. A tank is the open-topped box of water "
    "min..max with its walls laid outside it (lid = true closes it). A polygon is 2D only; "
    "a prism (3D only) is a polygon in x-z extruded across y over span.",
    "porous": "Porous materials. alpha and alpha_factor exclude each other (so do beta and "
    "beta_factor); with neither, the Du Plessis closure is used (docs/guide.md, "
    "*Resistance coefficients*). A polygon is 2D only; a prism (3D only) is a polygon in "
    "x-z extruded across y over span.",
    "thin_wall": "Zero-thickness walls (sheet piles, partitions): a segment in 2D, a "
    "rectangle with orthogonal edges in 3D. Not allowed with numerics.periodic = true.",
    "basin": "A full-depth open-water strip (in 3D across the channel, over span) whose "
    "still-water level is held by moving particles between basins between scan chunks.",
    "piping": "The piping check (heads at gauges, the exit gradient, the safety "
    "factor) averaged over average_from <= t <= t_end; average_from < t_end. In 3D the "
    "gauges are [x, y, z] points and the exit box has 3D corners (across the channel: the "
    "x-z box extruded over its span); the steady solver it is compared with takes the "
    "scene's x-z section.",
    "design": "The sheet-pile design study (docs/guide_design.md): pile layouts and tip "
    "heights tried against water-level differences, each judged by the exit zone's safety "
    "factor. Needs [piping] with an exit zone and one porous polygon (the mound).",
    "probe": "Named points whose piezometric head (from z = 0), pressure, Darcy velocity "
    "and porosity `porisph run` writes at every output frame to probes.csv (docs/guide.md, "
    "*Outputs*).",
    "validation": "A free-form table kept as a dict: the reference values and bounds a "
    "validation case judges against. Not read by `porisph run`.",
}


def _minimal(dim: int) -> dict:
    """A scene with one object of every kind, for the defaults parse_config fills in."""
    lo, hi = [0.0] * dim, [1.0] * dim
    box = {"shape": "box", "min": lo, "max": hi}
    raw: dict[str, Any] = {
        "scene": {"dim": dim},
        "fluid": [dict(box)],
        "wall": [{"shape": "tank", "min": lo, "max": hi}],
        "porous": [{**box, "eps0": 0.5, "d50": 0.01}],
    }
    if dim == 2:
        raw["thin_wall"] = [{"start": [0.5, 0.0], "end": [0.5, 1.0]}]
        raw["basin"] = [{"x_min": 0.0, "x_max": 0.5, "level": 0.5}]
        raw["piping"] = {"datum": 0.0}
    else:
        unit = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
        raw["thin_wall"] = [{"origin": lo, "edge1": unit[0], "edge2": unit[1]}]
        raw["basin"] = [{"x_min": 0.0, "x_max": 0.5, "level": 0.5, "span": [0.0, 1.0]}]
        raw["piping"] = {"datum": 0.0}
    return raw


def _parsed_defaults(dim: int) -> dict[str, dict[str, Any]]:
    """section -> key -> the value parse_config gives a key left out (dimension ``dim``)."""
    cfg = C.parse_config(_minimal(dim))
    out = {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if isinstance(value, tuple) and value:
            value = value[0]
        if dataclasses.is_dataclass(value):
            out[f.name] = {g.name: getattr(value, g.name) for g in dataclasses.fields(value)}
    return out


def _section_class(name: str) -> type | None:
    """The dataclass a section is parsed into (from SceneConfig's annotations)."""
    hint = typing.get_type_hints(C.SceneConfig).get(name)
    stack = [hint]
    while stack:
        t = stack.pop()
        if dataclasses.is_dataclass(t):
            return t
        stack.extend(typing.get_args(t))
    return None


def section_keys(name: str) -> dict[str, C._Key]:
    """The keys a section accepts, each with the check parse_config applies."""
    keys = _OBJECT_KEYS.get(name)
    if keys is None:
        keys = getattr(C, f"_{name.upper()}_KEYS", None)
    if keys is None:
        keys = {}
    return {**keys, **_EXTRA_KEYS.get(name, {})}


def _toml(value: Any) -> str:
    """A value as it is written in TOML."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float):
        text = format(value, "g")
        return re.sub(r"e([+-])0*(\d)", lambda m: f"e{m[1].lstrip('+')}{m[2]}", text)
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return str(value)


def _default(name: str, key: str, defaults: dict, cls: type | None) -> str:
    """The default column: required, a value (2D / 3D where they differ), or none."""
    fields = {f.name: f for f in dataclasses.fields(cls)} if cls else {}
    f = fields.get(key)
    if f is not None and f.default is dataclasses.MISSING and f.default_factory is (
        dataclasses.MISSING
    ):
        return "required"
    if (name, key) in _DEFAULT_NOTES:
        return _DEFAULT_NOTES[name, key]
    required = ("min", "max", "vertices", "span", "start", "end", "origin", "edge1", "edge2")
    if key in (*required, "shape"):
        return "required"
    values = [d.get(name, {}).get(key, dataclasses.MISSING) for d in defaults.values()]
    values = [v for v in values if v is not dataclasses.MISSING]
    if not values and f is not None:
        values = [f.default]
    if not values or all(v is None for v in values):
        return "none"
    texts = [f"`{_toml(v)}`" for v in values]
    if len(set(texts)) == 1:
        return texts[0]
    return " / ".join(f"{t} ({d}D)" for t, d in zip(texts, defaults, strict=True))


def _applies(name: str, key: str) -> str:
    """Which shapes (or dimensions) a key belongs to, where not all."""
    groups = _SHAPE_KEYS.get(name)
    if not groups:
        return ""
    having = [str(g) for g, keys in groups.items() if key in keys]
    if len(having) == len(groups):
        return ""
    return " (" + ", ".join(f"shape = {g}" if "dim" not in g else g for g in having) + ")"


def _escape(text: str) -> str:
    return text.replace("|", "\\|")


def _is_list(cls, key: str, spec: C._Key) -> bool:
    """Whether a key takes a list of values that its _Key checks one by one (a list of
    vectors, such as the gauges, included)."""
    hint = typing.get_type_hints(cls).get(key) if cls else None
    if typing.get_origin(hint) is not tuple:
        return False
    if spec.kind not in ("vector", "vertices"):
        return True
    args = typing.get_args(hint)
    return spec.kind == "vector" and bool(args) and typing.get_origin(args[0]) is tuple


def _table(name: str, keys: dict[str, C._Key], defaults: dict, cls) -> list[str]:
    lines = ["| key | allowed | default | definition |", "|---|---|---|---|"]
    for key, spec in keys.items():
        allowed = spec.allowed() + _applies(name, key)
        if _is_list(cls, key, spec):
            allowed = "a list, each " + allowed
        allowed = _escape(allowed).replace("'", '"')
        lines.append(
            f"| `{key}` | {allowed} | {_default(name, key, defaults, cls)} | {_escape(spec.doc)} |"
        )
    return lines


def _heading(name: str, cls) -> str:
    many = typing.get_origin(typing.get_type_hints(C.SceneConfig).get(name)) is tuple
    return f"## [[{name}]]" if many else f"## [{name}]"


def _intro(name: str, cls) -> str:
    if name in _INTRO:
        return _INTRO[name]
    doc = (cls.__doc__ or "").strip().split("\n\n")[0] if cls else ""
    return " ".join(doc.split())


def reference() -> str:
    """The text of docs/config_reference.md."""
    defaults = {2: _parsed_defaults(2), 3: _parsed_defaults(3)}
    out = [
        "# Config reference",
        "",
        "Every key of a scene file (TOML), its allowed values, its default and its "
        "definition with units (SI throughout). Generated from the schema "
        "(`python -m porisph_jax.config_reference`); do not edit by hand. A key not listed "
        "is an error naming the nearest valid key; a bad value is an error naming the key, "
        "the value and what is allowed. A default written `x (2D) / y (3D)` depends on "
        "scene.dim; a D-vector has D components. How to write a scene: docs/guide.md.",
    ]
    for name in C._TOP_LEVEL:
        cls = _section_class(name)
        keys = section_keys(name)
        out += ["", _heading(name, cls), "", _intro(name, cls)]
        if not keys:
            continue
        out += ["", *_table(name, keys, defaults, cls)]
    return "\n".join(out) + "\n"


def write(path: Path = DOC_PATH) -> Path:
    """Write :func:`reference` to ``path`` (docs/config_reference.md)."""
    path.write_text(reference())
    return path


if __name__ == "__main__":  # pragma: no cover
    print(write(Path(sys.argv[1]) if len(sys.argv) > 1 else DOC_PATH))
