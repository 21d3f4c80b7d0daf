"""The user guide's examples are valid input: its scene files parse and lay particles."""

import re
import tomllib
from pathlib import Path

import pytest

from porisph_jax import config, porosity
from porisph_jax.scene import build_scene

GUIDE = Path(__file__).resolve().parent.parent / "docs" / "guide.md"


def _toml_blocks() -> list[str]:
    return re.findall(r"```toml\n(.*?)```", GUIDE.read_text(), flags=re.S)


def test_the_guides_scene_example_parses_and_lays_its_particles():
    scenes = [b for b in _toml_blocks() if b.lstrip().startswith("[scene]")]
    assert scenes, "docs/guide.md holds no scene example"
    for text in scenes:
        cfg = config.parse_config(tomllib.loads(text), "docs/guide.md")
        scene = build_scene(cfg)
        assert scene.facts.n_fluid > 0


def test_the_guides_porous_material_example_is_a_valid_material():
    block = next(b for b in _toml_blocks() if b.lstrip().startswith("[[porous]]"))
    material = tomllib.loads(block)["porous"][0]
    raw = {
        "fluid": [{"shape": "box", "min": [-0.8, 0.0], "max": [1.0, 0.5]}],
        "porous": [material],
    }
    cfg = config.parse_config(raw, "docs/guide.md")
    assert cfg.porous[0].eps0 == material["eps0"]


def test_the_guides_darcy_forchheimer_example_matches_the_conversion():
    text = GUIDE.read_text()
    call = re.search(
        r"from_darcy_forchheimer\(d=([\d.e+-]+), f=([\d.e+-]+), "
        r"eps0=([\d.]+), d50=([\d.]+)\)\n# \(([\d.]+), ([\d.]+)\)",
        text,
    )
    assert call is not None
    d, f, eps0, d50, alpha, beta = (float(g) for g in call.groups())
    got = porosity.from_darcy_forchheimer(d, f, eps0, d50)
    assert got == pytest.approx((alpha, beta), rel=1e-3)
