"""TOML → SceneConfig: a valid round trip and one ConfigError per kind of mistake."""

import dataclasses

import pytest
from config_edits import DELETE, edited

from porisph_jax.config import (
    ConfigError,
    SceneConfig,
    load_config,
    parse_config,
)

VALID_TOML = """
[scene]
name = "hydrostatic"
dim = 2
dx = 0.01
t_end = 2.0
dt = 1.0e-3
output_every = 0.1
dtype = "float64"

[physics]
rho = 1000.0
nu = 1.0e-6
gravity = [0.0, -9.81]
turbulence = true
cs = 0.2

[numerics]
alpha_r = 0.01
beta_n = 0.015
cg_rtol = 1.0e-8
cg_maxiter = 1000
skin = 0.5
chunk = 50
free_surface = true
periodic = false

[domain]
min = [-0.1, -0.1]
max = [1.1, 1.0]

[[fluid]]
shape = "box"
min = [0.0, 0.0]
max = [1.0, 0.5]

[[fluid]]
shape = "polygon"
vertices = [[0.0, 0.5], [0.2, 0.5], [0.0, 0.7]]
velocity = [0.1, 0]

[[wall]]
shape = "tank"
min = [0.0, 0.0]
max = [1.0, 0.8]
lid = false
condition = "no-slip"

[[wall]]
shape = "polygon"
vertices = [[0.6, 0.0], [0.8, 0.0], [0.8, 0.2], [0.6, 0.2]]
condition = "slip"

[validation]
hydrostatic_rel_error = 0.02
probes = [[0.5, 0.1], [0.5, 0.3]]
"""

BASE = {  # the smallest valid config, as a dict
    "scene": {"dx": 0.01},
    "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [1.0, 0.5]}],
    "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [1.0, 0.8]}],
}


@pytest.fixture
def toml_file(tmp_path):
    path = tmp_path / "hydro.toml"
    path.write_text(VALID_TOML)
    return path


def test_valid_config(toml_file):
    cfg = load_config(toml_file)
    assert isinstance(cfg, SceneConfig)
    assert cfg.scene.name == "hydrostatic" and cfg.dim == 2 and cfg.dx == 0.01
    assert cfg.physics.gravity == (0.0, -9.81)
    assert cfg.numerics.cg_maxiter == 1000 and isinstance(cfg.numerics.cg_maxiter, int)
    assert cfg.domain.min == (-0.1, -0.1)
    assert [f.shape for f in cfg.fluid] == ["box", "polygon"]
    assert cfg.fluid[1].velocity == (0.1, 0.0) and cfg.fluid[0].velocity == (0.0, 0.0)
    assert cfg.wall[0].slip == 0.0 and cfg.wall[1].slip == 1.0
    assert cfg.validation["probes"] == [[0.5, 0.1], [0.5, 0.3]]
    assert cfg.source == str(toml_file)


def test_round_trip(toml_file):
    cfg = load_config(toml_file)
    again = parse_config(cfg.to_dict(), source="again")
    assert again == cfg
    assert again.to_dict() == cfg.to_dict()


def test_prisms_parse_and_round_trip():
    """A fluid, a wall and a porous prism in 3D: vertices [x, z] and span [y0, y1] kept,
    their geometry the Prism of that section and span, to_dict parsing back the same."""
    section = [[0.0, 0.0], [1.0, 0.0], [0.5, 0.4]]
    prism = {"shape": "prism", "vertices": section, "span": [0.0, 0.2]}
    cfg = parse_config(
        {
            "scene": {"dim": 3},
            "fluid": [{**prism, "velocity": [0.1, 0.0, 0.0]}],
            "wall": [{**prism, "condition": "slip"}],
            "porous": [{**prism, "eps0": 0.4, "d50": 0.01}],
        }
    )
    for spec in (cfg.fluid[0], cfg.wall[0], cfg.porous[0]):
        assert spec.shape == "prism" and spec.span == (0.0, 0.2)
        shape = spec.geometry()
        assert shape.span == (0.0, 0.2) and shape.volume == pytest.approx(0.5 * 0.4 * 0.2)
    assert parse_config(cfg.to_dict()) == cfg
    assert cfg.to_dict()["wall"][0] == {**prism, "condition": "slip"}


def test_defaults():
    cfg = parse_config(BASE)
    assert cfg.scene.dtype == "float64" and cfg.scene.t_end == 2.0
    assert cfg.numerics.skin == 0.5 and cfg.numerics.free_surface
    assert cfg.wall[0].condition == "no-slip" and not cfg.wall[0].lid
    assert cfg.domain is None and cfg.validation == {}
    cfg3 = parse_config(
        {"scene": {"dim": 3}, "fluid": [{"shape": "box", "min": [0, 0, 0], "max": [1, 1, 1]}]}
    )
    assert cfg3.physics.gravity == (0.0, 0.0, -9.81)
    assert cfg3.fluid[0].velocity == (0.0, 0.0, 0.0)
    assert cfg.numerics.scheme == "porisph" and cfg3.numerics.scheme == "porisph"


def test_replace_and_override():
    cfg = parse_config(BASE)
    new = cfg.replace(dx=0.005, t_end=1.0)
    assert new.scene.dx == 0.005 and new.scene.t_end == 1.0 and cfg.scene.dx == 0.01
    assert cfg.override({"fluid[0].velocity": [1.0, 0.0]}).fluid[0].velocity == (1.0, 0.0)
    assert dataclasses.replace(cfg, scene=dataclasses.replace(cfg.scene, dx=0.02)).dx == 0.02
    with pytest.raises(ConfigError, match=r"scene.dx.*-1.*> 0"):
        cfg.replace(dx=-1.0)  # overrides are re-validated
    with pytest.raises(ConfigError, match="did you mean 't_end'"):
        cfg.replace(tend=1.0)


def _with(path: str, value):
    """BASE with one key set (``value is DELETE`` removes it); path like 'wall[0].lid'."""
    return edited(BASE, (path, value))


# (config, key path named in the message, phrases of the message: the allowed values)
MALFORMED = [
    (_with("scene.dxx", 0.01), "scene.dxx", ["unknown key 'dxx'", "did you mean 'dx'"]),
    (_with("phyiscs.rho", 1.0), "phyiscs", ["did you mean 'physics'"]),
    (_with("scene.dx", "0.01"), "scene.dx", ["'0.01'", "a number > 0", "[m]", "got str"]),
    (_with("scene.dx", 0.0), "scene.dx", ["0.0 is not allowed", "a number > 0", "[m]"]),
    (_with("scene.dx", -0.01), "scene.dx", ["-0.01", "> 0"]),
    (_with("scene.dim", 4), "scene.dim", ["4 is not allowed", "one of 2, 3"]),
    (
        _with("physics.gravity", [0.0, 0.0, -9.81]),
        "physics.gravity",
        ["must have 2 components", "dim = 2", "[m/s^2]"],
    ),
    (
        _with("fluid", BASE["fluid"] + [{"shape": "box", "min": [0.5, 0.2], "max": [0.6, 0.2]}]),
        "fluid[1].max",
        ["must be > min", "[0.5, 0.2]"],
    ),
    (
        _with("wall[0].condition", "noslip"),
        "wall[0].condition",
        ["'noslip'", "did you mean 'no-slip'", "one of 'slip', 'no-slip'"],
    ),
    (
        _with("scene.dtype", "flaot64"),
        "scene.dtype",
        ["did you mean 'float64'", "one of 'float32', 'float64'"],
    ),
    (_with("fluid", []), "fluid", ["at least one [[fluid]]"]),
    (_with("fluid", DELETE), "fluid", ["at least one [[fluid]]"]),
    (_with("numerics.beta_n", 1.0), "numerics.beta_n", ["in [0, 1)"]),
    (_with("numerics.cg_rtol", 0), "numerics.cg_rtol", ["in (0, 1)"]),
    (_with("numerics.cg_maxiter", 10.5), "numerics.cg_maxiter", ["an integer >= 1", "float"]),
    (_with("numerics.chunk", 0), "numerics.chunk", ["an integer >= 1"]),
    (_with("numerics.scheme", "mps"), "numerics.scheme", ["'porisph'", "'thesis'"]),
    (
        _with("numerics.pressure_gradient", "lattice"),
        "numerics.pressure_gradient",
        ["not a setting", "the numerical scheme sets it", 'numerics.scheme = "porisph"'],
    ),
    (_with("physics.nu", -1e-6), "physics.nu", ["a number >= 0", "[m^2/s]"]),
    (_with("physics.turbulence", 1), "physics.turbulence", ["true or false"]),
    (_with("scene.dt", float("nan")), "scene.dt", ["not finite", "[s]"]),
    (_with("scene.dt", 5.0), "scene.dt", ["<= t_end"]),
    (
        _with("wall[0].lid", True)
        | {"wall": [{"shape": "box", "min": [0, 0], "max": [1, 1], "lid": True}]},
        "wall[0].lid",
        ["unknown key 'lid'", "for shape = 'box'"],
    ),
    (
        _with("wall[0].shape", "tnak"),
        "wall[0].shape",
        ["did you mean 'tank'", "'tank', 'box', 'polygon'"],
    ),
    (_with("wall[0].min", DELETE), "wall[0].min", ["missing key 'min'"]),
    (_with("fluid[0].velocity", [1.0]), "fluid[0].velocity", ["2 components", "[m/s]"]),
    (
        _with("fluid", [{"shape": "polygon", "vertices": [[0, 0], [1, 1], [1, 0], [0, 1]]}]),
        "fluid[0].vertices",
        ["not simple", "intersect"],
    ),
    (
        _with("fluid", [{"shape": "polygon", "vertices": [[0, 0], [1, 1]]}]),
        "fluid[0].vertices",
        ["at least 3 vertices"],
    ),
    (
        _with("fluid", [{"shape": "polygon", "vertices": [[0, 0], [1, 0], [0, "a"]]}]),
        "fluid[0].vertices[2][1]",
        ["'a'", "a number"],
    ),
    (
        {
            "scene": {"dim": 3},
            "fluid": [{"shape": "polygon", "vertices": [[0, 0], [1, 0], [0, 1]]}],
        },
        "fluid[0].shape",
        ["2D only"],
    ),
    (_with("numerics.periodic", True) | {"wall": []}, "domain", ["needs a [domain]"]),
    (
        _with("numerics.periodic", True) | {"domain": {"min": [0, 0], "max": [1, 1]}},
        "wall",
        ["not allowed with numerics.periodic"],
    ),
    (_with("domain", {"min": [0, 0], "max": [1, -1]}), "domain.max", ["must be > min"]),
    (_with("validation", 3), "validation", ["must be a table"]),
    (
        _with("fluid[0].vertices", [[0, 0], [1, 0], [0, 1]]),
        "fluid[0].vertices",
        ["unknown key 'vertices'", "for shape = 'box'"],
    ),
]


@pytest.mark.parametrize(
    "raw, path, phrases", MALFORMED, ids=[f"{i}:{m[1]}" for i, m in enumerate(MALFORMED)]
)
def test_malformed(raw, path, phrases):
    with pytest.raises(ConfigError) as err:
        parse_config(raw, source="bad.toml")
    msg = str(err.value)
    assert msg.startswith(f"bad.toml: {path}:"), msg
    assert err.value.path == path and err.value.source == "bad.toml"
    for phrase in phrases:
        assert phrase in msg, f"{phrase!r} not in {msg!r}"


def test_malformed_file(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text("[scene\ndx = 0.01\n")
    with pytest.raises(ConfigError, match="broken.toml.*invalid TOML"):
        load_config(path)
    with pytest.raises(ConfigError, match="nowhere.toml: no such file"):
        load_config(tmp_path / "nowhere.toml")
    path.write_text(VALID_TOML.replace("dx = 0.01", "dx = -0.01"))
    with pytest.raises(ConfigError, match=r"broken.toml: scene.dx: -0.01"):
        load_config(path)


def test_name_defaults_to_file_stem(tmp_path):
    path = tmp_path / "dam_break.toml"
    path.write_text('[[fluid]]\nshape = "box"\nmin = [0, 0]\nmax = [1, 1]\n')
    assert load_config(path).scene.name == "dam_break"
