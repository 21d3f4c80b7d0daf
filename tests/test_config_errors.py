"""Malformed input: one mistake per config, each refused with a clear ConfigError.

Each case is the valid BASE scene with one mistake. The message must name the file
(``source``), the key path, the bad value and what is allowed; none may reach the solver:
the error is raised by the config or scene-building code (config.py, checks.py,
timestep.py, scene.py) before anything is compiled. The CLI turns them into exit code 2
with the message on stderr and no traceback.
"""

import subprocess
import sys
import traceback
from pathlib import Path

import pytest
from config_edits import DELETE, edited

from porisph_jax import cli, simulate
from porisph_jax.config import ConfigError, load_config, parse_config
from porisph_jax.scene import build_scene

BASE = {  # valid: a 0.4 x 0.2 m water block in a 0.6 x 0.4 m tank, d = 2 cm
    "scene": {"name": "base", "dx": 0.02, "dt": 5e-4, "t_end": 1.0, "output_every": 0.1},
    "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.2]}],
    "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.6, 0.4]}],
}
BASE_TOML = """
[scene]
name = "base"
dx = 0.02
dt = 5.0e-4
t_end = 1.0

[[fluid]]
shape = "box"
min = [0.0, 0.0]
max = [0.4, 0.2]

[[wall]]
shape = "tank"
min = [0.0, 0.0]
max = [0.6, 0.4]
"""


def _with(*changes):
    """BASE with keys set: ("scene.dx", 0.0), ("fluid[0].max", [...]); DELETE removes."""
    return edited(BASE, *changes)


def _box(lo, hi, **kw):
    return {"shape": "box", "min": list(lo), "max": list(hi), **kw}


_TRIANGLE = [[0.1, 0.0], [0.3, 0.0], [0.2, 0.1]]
_SAND = {"eps0": 0.4, "d50": 0.01}
_BASE_3D = {  # BASE across a 0.1 m wide channel
    "scene": {**BASE["scene"], "dim": 3},
    "fluid": [_box((0.0, 0.0, 0.0), (0.4, 0.1, 0.2))],
    "wall": [{"shape": "tank", "min": [0.0, 0.0, 0.0], "max": [0.6, 0.1, 0.4]}],
}


# (id, config, key path, phrases: the bad value and what is allowed). Stage "parse": the
# schema (parse_config); "scene": the geometry and time-step checks (build_scene).
PARSE_ERRORS = [
    (
        "unknown-key",
        _with(("scene.dxx", 0.01)),
        "scene.dxx",
        ["unknown key 'dxx'", "did you mean 'dx'", "allowed keys"],
    ),
    (
        "unknown-section",
        _with(("numerical.cfl", 0.2)),
        "numerical",
        ["unknown key 'numerical'", "did you mean 'numerics'"],
    ),
    (
        "unknown-object-key",
        _with(("fluid[0].velocty", [0, 0])),
        "fluid[0].velocty",
        ["did you mean 'velocity'", "for shape = 'box'"],
    ),
    (
        "dx-string",
        _with(("scene.dx", "2 cm")),
        "scene.dx",
        ["'2 cm'", "a number > 0", "[m]", "got str"],
    ),
    ("dx-negative", _with(("scene.dx", -0.02)), "scene.dx", ["-0.02", "a number > 0", "[m]"]),
    ("dim-5", _with(("scene.dim", 5)), "scene.dim", ["5 is not allowed", "one of 2, 3"]),
    (
        "dtype",
        _with(("scene.dtype", "double")),
        "scene.dtype",
        ["'double'", "one of 'float32', 'float64'"],
    ),
    ("t_end-zero", _with(("scene.t_end", 0.0)), "scene.t_end", ["0.0", "> 0", "[s]"]),
    ("dt-above-t_end", _with(("scene.dt", 2.0)), "scene.dt", ["2.0", "<= t_end = 1.0", "[s]"]),
    (
        "output-below-dt",
        _with(("scene.output_every", 1e-4)),
        "scene.output_every",
        ["0.0001", ">= dt = 0.0005", "[s]", "raise scene.output_every"],
    ),
    (
        "gravity-3-in-2d",
        _with(("physics.gravity", [0.0, 0.0, -9.81])),
        "physics.gravity",
        ["[0.0, 0.0, -9.81]", "must have 2 components", "dim = 2", "[m/s^2]"],
    ),
    (
        "gravity-2-in-3d",
        {
            "scene": {"dim": 3},
            "physics": {"gravity": [0.0, -9.81]},
            "fluid": [_box((0, 0, 0), (0.2, 0.2, 0.2))],
        },
        "physics.gravity",
        ["[0.0, -9.81]", "must have 3 components", "dim = 3"],
    ),
    (
        "gravity-not-number",
        _with(("physics.gravity", [0.0, "down"])),
        "physics.gravity[1]",
        ["'down'", "a number"],
    ),
    ("rho-zero", _with(("physics.rho", 0)), "physics.rho", ["0 is not allowed", "> 0", "[kg/m^3]"]),
    ("nu-negative", _with(("physics.nu", -1e-6)), "physics.nu", ["-1e-06", ">= 0", "[m^2/s]"]),
    (
        "cfl-above-1",
        _with(("numerics.cfl", 1.5)),
        "numerics.cfl",
        ["1.5 is not allowed", "Courant number", "in (0, 1]"],
    ),
    (
        "adaptive-not-bool",
        _with(("numerics.adaptive_dt", "yes")),
        "numerics.adaptive_dt",
        ["'yes'", "true or false"],
    ),
    (
        "chunk-float",
        _with(("numerics.chunk", 2.5)),
        "numerics.chunk",
        ["2.5", "an integer >= 1", "got float"],
    ),
    (
        "condition",
        _with(("wall[0].condition", "sticky")),
        "wall[0].condition",
        ["'sticky'", "one of 'slip', 'no-slip'"],
    ),
    (
        "shape",
        _with(("fluid[0].shape", "circle")),
        "fluid[0].shape",
        ["'circle'", "one of 'box', 'polygon'"],
    ),
    (
        "min-above-max",
        _with(("fluid[0].max", [0.4, -0.1])),
        "fluid[0].max",
        ["[0.4, -0.1]", "must be > min = [0.0, 0.0]", "component 1"],
    ),
    (
        "missing-max",
        _with(("wall[0].max", DELETE)),
        "wall[0].max",
        ["missing key 'max'", "a list of 2 numbers"],
    ),
    (
        "velocity-length",
        _with(("fluid[0].velocity", [1.0, 0.0, 0.0])),
        "fluid[0].velocity",
        ["[1.0, 0.0, 0.0]", "must have 2 components", "[m/s]"],
    ),
    (
        "polygon-self-intersecting",
        _with(
            ("fluid", [{"shape": "polygon", "vertices": [[0, 0], [0.2, 0.2], [0.2, 0], [0, 0.2]]}])
        ),
        "fluid[0].vertices",
        ["[[0, 0], [0.2, 0.2], [0.2, 0], [0, 0.2]]", "must be simple"],
    ),
    (
        "prism-in-2d",
        _with(("fluid", [{"shape": "prism", "vertices": _TRIANGLE, "span": [0.0, 0.1]}])),
        "fluid[0].shape",
        ["'prism' is not allowed with dim = 2", "3D only", "use 'polygon'", "drop span"],
    ),
    (
        "polygon-in-3d",
        {**_BASE_3D, "wall": [{"shape": "polygon", "vertices": _TRIANGLE}]},
        "wall[0].shape",
        ["'polygon' is not allowed with dim = 3", "use 'prism'", "span = [y0, y1]"],
    ),
    (
        "prism-no-span",
        {**_BASE_3D, "porous": [{"shape": "prism", "vertices": _TRIANGLE, **_SAND}]},
        "porous[0].span",
        ["missing key 'span'", "a porous prism needs vertices", "[y0, y1] [m]"],
    ),
    (
        "prism-span-reversed",
        {**_BASE_3D, "fluid": [{"shape": "prism", "vertices": _TRIANGLE, "span": [0.2, 0.0]}]},
        "fluid[0].span",
        ["[0.2, 0.0]", "lo < hi", "upper bound 0 is not above its lower bound 0.2"],
    ),
    (
        "prism-span-length",
        {**_BASE_3D, "fluid": [{"shape": "prism", "vertices": _TRIANGLE, "span": [0, 1, 2]}]},
        "fluid[0].span",
        ["[0, 1, 2]", "a list of 2 numbers", "got 3 item(s)"],
    ),
    (
        "basin-3d-no-span",
        {**_BASE_3D, "basin": [{"x_min": 0.4, "x_max": 0.6, "level": 0.1}] * 2},
        "basin[0].span",
        ["missing key 'span'", "in 3D, span (its extent across y", "[y0, y1] [m]"],
    ),
    (
        "basin-2d-span",
        _with(("basin", [{"x_min": 0.4, "x_max": 0.6, "level": 0.1, "span": [0.0, 0.1]}])),
        "basin[0].span",
        ["unknown key 'span' for a basin in dim = 2", "name, x_min, x_max, level"],
    ),
    ("no-fluid", _with(("fluid", [])), "fluid", ["missing", "at least one [[fluid]]"]),
    (
        "periodic-no-domain",
        _with(("numerics.periodic", True), ("wall", [])),
        "domain",
        ["periodic = true needs a [domain]", "[m]"],
    ),
    (
        "thin-wall-unknown-key",
        _with(("thin_wall", [{"begin": [0.2, 0.0], "end": [0.2, 0.3]}])),
        "thin_wall[0].begin",
        ["unknown key 'begin'", "for a thin wall in dim = 2", "allowed keys: start, end"],
    ),
    (
        "thin-wall-missing-end",
        _with(("thin_wall", [{"start": [0.2, 0.0]}])),
        "thin_wall[0].end",
        ["missing key 'end'", "needs start and end", "a list of 2 numbers"],
    ),
    (
        "thin-wall-zero-length",
        _with(("thin_wall", [{"start": [0.2, 0.1], "end": [0.2, 0.1]}])),
        "thin_wall[0].end",
        ["[0.2, 0.1] is not allowed", "must differ from start", "non-zero length"],
    ),
    (
        "thin-wall-condition",
        _with(("thin_wall", [{"start": [0.2, 0.0], "end": [0.2, 0.3], "condition": "slippy"}])),
        "thin_wall[0].condition",
        ["'slippy'", "one of 'slip', 'no-slip'"],
    ),
    (
        "thin-wall-3d-not-rectangle",
        {
            "scene": {"dim": 3, "dx": 0.02},
            "fluid": [_box((0, 0, 0), (0.2, 0.2, 0.2))],
            "thin_wall": [{"origin": [0.1, 0, 0], "edge1": [0, 0.2, 0], "edge2": [0, 0.1, 0.2]}],
        },
        "thin_wall[0].edge2",
        ["must be orthogonal", "edge1 . edge2 = 0.02 m^2", "perpendicular"],
    ),
    (
        "thin-wall-3d-2d-keys",
        {
            "scene": {"dim": 3, "dx": 0.02},
            "fluid": [_box((0, 0, 0), (0.2, 0.2, 0.2))],
            "thin_wall": [{"start": [0.1, 0, 0], "end": [0.1, 0.2, 0]}],
        },
        "thin_wall[0].start",
        ["unknown key 'start'", "dim = 3", "origin, edge1, edge2"],
    ),
    (
        "thin-wall-periodic",
        _with(
            ("numerics.periodic", True),
            ("wall", []),
            ("domain", {"min": [0.0, 0.0], "max": [0.6, 0.4]}),
            ("thin_wall", [{"start": [0.2, 0.0], "end": [0.2, 0.3]}]),
        ),
        "thin_wall",
        ["not allowed with numerics.periodic = true", "remove them"],
    ),
    (
        "basin-x-reversed",
        _with(("basin", [{"x_min": 0.3, "x_max": 0.1, "level": 0.2}])),
        "basin[0].x_max",
        ["0.1 is not allowed", "must be > x_min = 0.3"],
    ),
    (
        "basin-level-missing",
        _with(("basin", [{"x_min": 0.0, "x_max": 0.1}])),
        "basin[0].level",
        ["missing key 'level'", "still-water level [m]"],
    ),
    (
        "piping-window-after-end",
        _with(("piping", {"datum": 0.1, "average_from": 2.0})),
        "piping.average_from",
        ["2.0 is not allowed", "before t_end = 1.0"],
    ),
    (
        "piping-steady-tolerance-zero",
        _with(("piping", {"datum": 0.1, "steady_tolerance": 0.0})),
        "piping.steady_tolerance",
        ["0.0 is not allowed", "standard deviation of a gauge head"],
    ),
    (
        "piping-exit-half",
        _with(("piping", {"datum": 0.1, "exit_min": [0.0, 0.0]})),
        "piping.exit_max",
        ["missing", "both exit_min and exit_max"],
    ),
    (
        "piping-gauge-3-components",
        _with(("piping", {"datum": 0.1, "gauges": [[0.1, 0.1, 0.1]]})),
        "piping.gauges[0]",
        ["must have 2 components", "gauge point [x, z]"],
    ),
    (
        "piping-3d-gauge-2-components",
        {**_BASE_3D, "piping": {"datum": 0.1, "gauges": [[0.1, 0.05, 0.1], [0.1, 0.1]]}},
        "piping.gauges[1]",
        ["must have 3 components", "gauge point [x, y, z]"],
    ),
    (
        "probe-no-point",
        _with(("probe", [{"name": "P1"}])),
        "probe[0].point",
        ["missing key 'point'", "the probe point [m]"],
    ),
    (
        "probe-3-components",
        _with(("probe", [{"name": "P1", "point": [0.1, 0.1, 0.1]}])),
        "probe[0].point",
        ["must have 2 components", "probe point"],
    ),
    (
        "probe-name-comma",
        _with(("probe", [{"name": "P,1", "point": [0.1, 0.1]}])),
        "probe[0].name",
        ["'P,1' is not allowed", "letters, digits"],
    ),
    (
        "probe-name-twice",
        _with(
            ("probe", [{"name": "P1", "point": [0.1, 0.1]}, {"name": "P1", "point": [0.2, 0.1]}])
        ),
        "probe[1].name",
        ["'P1' is not allowed", "another [[probe]] has this name"],
    ),
]

SCENE_ERRORS = [
    (
        "thin-wall-shorter-than-dx",
        _with(("thin_wall", [{"start": [0.5, 0.0], "end": [0.5, 0.01]}])),
        "thin_wall[0].end",
        ["0.01 m long", "at least one particle spacing dx = 0.02 m", "make it longer"],
    ),
    (
        "thin-wall-outside-domain",
        _with(
            ("domain", {"min": [-0.1, -0.1], "max": [0.7, 0.5]}),
            ("thin_wall", [{"start": [0.5, 0.0], "end": [0.5, 0.6]}]),
        ),
        "thin_wall[0].end",
        ["every thin_wall object must lie inside [domain]", "0.6 > domain.max"],
    ),
    (
        "fluid-outside-tank",
        _with(("fluid[0].min", [-0.1, 0.0])),
        "fluid[0]",
        ["[-0.1, 0.0] .. [0.4, 0.2]", "wall[0]", "(20 %)", "at most 2 %", "inside the tank"],
    ),
    (
        "fluid-inside-solid",
        _with(("wall", BASE["wall"] + [_box((0.1, -0.1), (0.5, 0.3))])),
        "fluid[0]",
        ["wall[1]", "a box", "(75 %)", "at most 50 %", "out of the solid"],
    ),
    (
        "fluid-outside-domain",
        _with(("domain", {"min": [-0.1, -0.1], "max": [0.3, 0.5]})),
        "fluid[0].max",
        [
            "[0.0, 0.0] .. [0.4, 0.2]",
            "inside [domain]",
            "max = [0.3, 0.5]",
            "0.4 > domain.max",
            "enlarge [domain]",
        ],
    ),
    (
        "fluid-below-domain",
        _with(("domain", {"min": [0.0, 0.05], "max": [0.7, 0.5]})),
        "fluid[0].min",
        ["0 < domain.min", "min = [0.0, 0.05]"],
    ),
    (
        "tank-outside-domain",
        _with(("domain", {"min": [-0.1, -0.1], "max": [0.5, 0.5]}), ("fluid[0].max", [0.2, 0.2])),
        "wall[0].max",
        ["[0.0, 0.0] .. [0.6, 0.4]", "every wall object", "0.6 > domain.max"],
    ),
    (
        "fluid-thinner-than-dx",
        _with(("fluid[0].max", [0.4, 0.01])),
        "fluid[0].max",
        ["[0.4, 0.01]", "0.01 m thick in component 1", "dx = 0.02", "at least dx thick"],
    ),
    (
        "fluid-box-cells-too-wide",
        _with(("fluid[0].max", [0.4, 0.03])),
        "fluid[0].max",
        ["[0.4, 0.03]", "1.5 dx in component 1", "1.5 dx apart", "at most 1.25 dx"]
        + ["set max[1] = 0.02 or 0.04", "a dx that divides 0.03 m"],
    ),
    (
        "wall-box-thinner-than-dx",
        _with(("wall", BASE["wall"] + [_box((0.45, 0.0), (0.46, 0.2))])),
        "wall[1].max",
        ["[0.46, 0.2]", "0.01 m thick in component 0", "at least dx thick"],
    ),
    (
        "tank-too-narrow",
        _with(("wall[0].max", [0.08, 0.4]), ("fluid[0].max", [0.08, 0.2])),
        "wall[0].max",
        ["[0.08, 0.4]", "4 dx wide", "at least 5 dx = 0.1 m"],
    ),
    (
        "fluid-above-rim-outside-tank",
        _with(("fluid", [_box((0.0, 0.0), (0.4, 0.2)), _box((0.7, 0.5), (0.8, 0.6))])),
        "fluid[1]",
        [
            "[0.7, 0.5] .. [0.8, 0.6]",
            "above the rim z = 0.4",
            "no lid",
            "outside every tank",
            "lid = true",
        ],
    ),
    (
        "polygon-too-small",
        _with(
            (
                "fluid",
                [
                    BASE["fluid"][0],
                    {"shape": "polygon", "vertices": [[0.5, 0.3], [0.505, 0.3], [0.5, 0.305]]},
                ],
            )
        ),
        "fluid[1].vertices",
        ["[0.5, 0.3] .. [0.505, 0.305]", "lays no particle", "dx = 0.02"],
    ),
    (
        "fluid-duplicate",
        _with(("fluid", [BASE["fluid"][0], _box((0.1, 0.0), (0.3, 0.1))])),
        "fluid[1]",
        ["[0.1, 0.0] .. [0.3, 0.1]", "adds no particle", "coincide", "remove it"],
    ),
    (
        "dt-above-cfl",
        _with(("scene.dt", 4e-3)),
        "scene.dt",
        [
            "0.004 is not allowed",
            "<= 0.002486 s",
            "CFL bound",
            "H = 0.19",
            "lower scene.dt",
            "numerics.adaptive_dt = true",
        ],
    ),
    (
        "dt-above-viscous",
        _with(("physics.nu", 0.5)),
        "scene.dt",
        ["0.0005 is not allowed", "<= 0.000144", "viscous bound", "0.125 hk^2 / nu"],
    ),
    (
        "one-basin",
        _with(("basin", [{"x_min": 0.4, "x_max": 0.6, "level": 0.1}])),
        "basin",
        ["one [[basin]] is not allowed", "give two or more"],
    ),
    (
        "prism-span-too-stretched",
        {**_BASE_3D, "fluid": [{"shape": "prism", "vertices": _TRIANGLE, "span": [0.0, 0.03]}]},
        "fluid[0].span",
        ["1.5 dx", "1.5 dx apart (at most 1.25 dx)", "set span = [0.0, 0.02] or [0.0, 0.04]"],
    ),
    (
        "prism-span-thinner-than-dx",
        {
            **_BASE_3D,
            "wall": [
                *_BASE_3D["wall"],
                {"shape": "prism", "vertices": _TRIANGLE, "span": [0.0, 0.01]},
            ],
        },
        "wall[1].span",
        ["[0.0, 0.01] is not allowed", "0.01 m long across y", "at least dx long"],
    ),
    (
        "basin-span-outside-the-tank",
        {
            **_BASE_3D,
            "basin": [
                {"x_min": 0.45, "x_max": 0.5, "level": 0.1, "span": [0.0, 0.2]},
                {"x_min": 0.5, "x_max": 0.6, "level": 0.1, "span": [0.0, 0.1]},
            ],
        },
        "basin[0].span",
        ["[0.0, 0.2] is not allowed", "inside a tank's y range", "the channel's width"],
    ),
    (
        "basin-over-porous",
        _with(
            ("porous", [_box((0.0, 0.0), (0.2, 0.1), eps0=0.4, d50=0.01)]),
            (
                "basin",
                [
                    {"x_min": 0.0, "x_max": 0.1, "level": 0.2},
                    {"x_min": 0.4, "x_max": 0.6, "level": 0.2},
                ],
            ),
        ),
        "basin[0].x_max",
        ["reaches porous[0]", "open water, full depth"],
    ),
    (
        "porosity-too-low-for-the-thesis-kernel",
        _with(
            ("porous", [_box((0.0, 0.0), (0.4, 0.1), eps0=0.2, d50=0.01)]),
            ("numerics", {"scheme": "thesis"}),
        ),
        "porous[0].eps0",
        [
            "0.2 is not allowed with hk = 1.2 dx (numerics.scheme = 'thesis')",
            "2.24 dx",
            "0.08 of its value",
            'use numerics.scheme = "porisph", which widens the kernel',
        ],
    ),
]

TOML_SYNTAX = [
    ("unclosed-table", BASE_TOML.replace("[scene]", "[scene"), ["invalid TOML", "line 2"]),
    ("missing-value", BASE_TOML.replace("dx = 0.02", "dx ="), ["invalid TOML", "line 4"]),
    (
        "duplicate-key",
        BASE_TOML.replace("dx = 0.02", "dx = 0.02\ndx = 0.01"),
        ["invalid TOML", "line 5"],
    ),
    ("unterminated-string", BASE_TOML.replace('"base"', '"base'), ["invalid TOML", "line 3"]),
    (
        "bad-array",
        BASE_TOML.replace("max = [0.4, 0.2]", "max = [0.4 0.2]"),
        ["invalid TOML", "line 11"],
    ),
]

_OWN_CODE = ("config.py", "checks.py", "timestep.py", "scene.py")


def _raised_in_input_code(err: ConfigError) -> None:
    """The error comes from the config/scene code, not from the solver."""
    origin = traceback.extract_tb(err.__traceback__)[-1].filename
    assert Path(origin).name in _OWN_CODE, origin


def test_base_is_valid():
    cfg = parse_config(BASE, source="base.toml")
    scene = build_scene(cfg)
    assert scene.facts.n_fluid == 20 * 10


@pytest.mark.parametrize("name, raw, path, phrases", PARSE_ERRORS, ids=[c[0] for c in PARSE_ERRORS])
def test_schema_errors(name, raw, path, phrases):
    with pytest.raises(ConfigError) as info:
        parse_config(raw, source="bad.toml")
    err = info.value
    assert err.source == "bad.toml" and err.path == path, str(err)
    assert str(err).startswith(f"bad.toml: {path}: ")
    for phrase in phrases:
        assert phrase in str(err), f"{phrase!r} not in {str(err)!r}"
    _raised_in_input_code(err)


@pytest.mark.parametrize("name, raw, path, phrases", SCENE_ERRORS, ids=[c[0] for c in SCENE_ERRORS])
def test_geometry_and_time_step_errors(name, raw, path, phrases, monkeypatch):
    cfg = parse_config(raw, source="bad.toml")  # the schema accepts it ...
    monkeypatch.setattr(  # ... and nothing reaches the compiled solver
        simulate, "make_chunk", lambda *a, **k: pytest.fail("reached the solver")
    )
    with pytest.raises(ConfigError) as info:
        build_scene(cfg)
    err = info.value
    assert err.source == "bad.toml" and err.path == path, str(err)
    for phrase in phrases:
        assert phrase in str(err), f"{phrase!r} not in {str(err)!r}"
    _raised_in_input_code(err)


@pytest.mark.parametrize("name, text, phrases", TOML_SYNTAX, ids=[c[0] for c in TOML_SYNTAX])
def test_toml_syntax_errors(name, text, phrases, tmp_path):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.source == str(path)
    assert str(info.value).startswith(f"{path}: ")
    for phrase in phrases:
        assert phrase in str(info.value), f"{phrase!r} not in {str(info.value)!r}"


def test_at_least_25_cases_and_5_geometry():
    geometry = [c for c in SCENE_ERRORS if not c[0].startswith("dt-")]
    assert len(PARSE_ERRORS) + len(SCENE_ERRORS) + len(TOML_SYNTAX) >= 25
    assert len(geometry) >= 5


def test_warnings_are_kept_not_raised():
    """A solid carving a quarter of the water, fluid above an open rim over the tank and a
    box off the lattice only warn (SceneNotes.messages)."""
    from porisph_jax.scene import build_scene_with_notes

    raw = _with(
        ("wall", BASE["wall"] + [_box((0.3, 0.0), (0.4, 0.2))]),
        ("fluid", [_box((0.0, 0.0), (0.41, 0.2)), _box((0.0, 0.42), (0.1, 0.5))]),
        ("scene.dt", 2e-4),
    )
    _, notes = build_scene_with_notes(parse_config(raw))
    text = " | ".join(notes.messages)
    assert "fluid[0]: extent" in text and "not a whole number of dx" in text
    assert "lie inside wall[1]" in text and "dropped" in text
    assert "fluid[1]: 20 particles lie above the rim z = 0.4 m of wall[0]" in text


@pytest.mark.parametrize("scheme, warned", [("thesis", True), ("porisph", False)])
def test_a_short_pore_kernel_warns_under_the_thesis_scheme_only(scheme, warned):
    """eps0 = 0.4 (2D): pore water at 1.58 d, c = 0.77 with the thesis' hk = 1.2 d (a
    warning); the porisph scheme widens the kernel to 1.4 d (c = 0.97), no warning. The
    notes and the facts of the scene's generation (``build_scene_with_notes`` passes
    both on)."""
    from porisph_jax.scene import generate, scene_facts

    raw = _with(
        ("porous", [_box((0.0, 0.0), (0.4, 0.1), eps0=0.4, d50=0.01)]),
        ("numerics", {"scheme": scheme}),
    )
    cfg = parse_config(raw)
    particles, notes = generate(cfg)
    text = " | ".join(notes.messages)
    expected = "porous[0]: eps0 = 0.4 lays the pore water at 1.58 dx, where the SPH gradient"
    assert (expected in text) == warned, text
    assert scene_facts(cfg, particles).h_over_d == (1.2 if warned else 1.4)
    if warned:
        assert "0.77 of its value" in text


# --------------------------------------------------------------------------- the CLI


@pytest.fixture
def no_solver(monkeypatch):
    monkeypatch.setattr(simulate, "run", lambda *a, **k: pytest.fail("reached the solver"))


@pytest.mark.parametrize(
    "text, phrases",
    [
        (BASE_TOML.replace("dx = 0.02", "dx = -0.02"), ["scene.dx: -0.02 is not allowed", "> 0"]),
        (BASE_TOML.replace("[scene", "[scene\n"), ["invalid TOML"]),
        (
            BASE_TOML.replace("min = [0.0, 0.0]\nmax = [0.4", "min = [-0.2, 0.0]\nmax = [0.4", 1),
            ["fluid[0]", "wall[0]", "at most 2 %"],
        ),
        (BASE_TOML.replace("dt = 5.0e-4", "dt = 5.0e-3"), ["scene.dt", "CFL bound"]),
    ],
    ids=["schema", "syntax", "geometry", "time-step"],
)
def test_cli_exit_code_2_without_traceback(text, phrases, tmp_path, capsys, no_solver):
    bad = tmp_path / "BAD.toml"
    bad.write_text(text)
    out = tmp_path / "out"
    rc = cli.main(["run", str(bad), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert f"porisph: {bad}" in err and "Traceback" not in err
    for phrase in phrases:
        assert phrase in err, f"{phrase!r} not in {err!r}"
    assert not out.exists()  # refused before any output


@pytest.mark.integration
def test_cli_subprocess(tmp_path):
    bad = tmp_path / "BAD.toml"
    bad.write_text(BASE_TOML.replace("dx = 0.02", "dxx = 0.02"))
    proc = subprocess.run(
        [sys.executable, "-m", "porisph_jax.cli", "run", str(bad), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=600,  # the import of jax alone takes minutes on a loaded 2-core machine
        cwd=Path(__file__).resolve().parents[1],
    )
    assert proc.returncode == 2
    assert "scene.dxx: unknown key 'dxx'" in proc.stderr and "did you mean 'dx'" in proc.stderr
    assert "Traceback" not in proc.stderr
