"""The 3D caissons (configs/caisson3d_case1.toml, _case2.toml): the 2D sections extruded
across a channel, with the 2D files' [piping] on the mid-plane; laid as five rows of the
2D water, and a few steps at d = 40 mm (slow)."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from porisph_jax import assessment, basins, geometry, simulate
from porisph_jax.config import BasinSpec, SceneConfig, load_config
from porisph_jax.scene import build_scene, generate

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
CASES = [
    ("caisson_case1.toml", "caisson3d_case1.toml"),
    ("caisson_case2.toml", "caisson3d_case2.toml"),
]
W = 0.1  # the channel width of the files [m]


def with_width(cfg: SceneConfig, width: float) -> SceneConfig:
    """The same 3D caisson across a channel ``width`` [m] wide (y from 0 to width): the
    tank, the caisson, the prisms' and basins' spans, the thin walls, the mid-plane
    gauges and the exit box across the channel."""
    d = cfg.to_dict()
    d["wall"][0]["max"][1] = d["wall"][1]["max"][1] = width
    for item in d["fluid"] + d["porous"] + d["basin"]:
        item["span"] = [0.0, width]
    for gauge in d["piping"]["gauges"]:
        gauge[1] = 0.5 * width
    d["piping"]["exit_max"][1] = width
    for wall in d.get("thin_wall", []):
        wall["edge1"] = [0.0, width, 0.0]
    keys = ("wall", "fluid", "porous", "basin", "piping", "thin_wall")
    return cfg.override({k: d[k] for k in keys if k in d})


def _pair(case):
    flat, deep = (load_config(CONFIGS / name) for name in case)
    return flat, deep


@pytest.mark.parametrize("case", CASES, ids=["case1", "case2"])
def test_the_3d_caisson_is_the_2d_section_across_the_channel(case):
    """Same levels, mound, material, caisson and piles in x-z; the tank, the caisson, the
    mound, the water, the basins, the piles and the exit box span the channel; [piping]
    is the 2D one's with the 17 gauges on y = W / 2."""
    flat, deep = _pair(case)
    assert deep.dim == 3 and deep.scene.dx == flat.scene.dx
    for key in ("t_end", "dt", "output_every", "dtype"):
        assert getattr(deep.scene, key) == getattr(flat.scene, key)
    assert deep.numerics == flat.numerics
    (tank2, box2), (tank3, box3) = flat.wall, deep.wall
    for a, b in ((tank2, tank3), (box2, box3)):
        assert (b.min[0], b.min[2], b.max[0], b.max[2]) == a.min + a.max
        assert (b.min[1], b.max[1], b.condition, b.shape) == (0.0, W, a.condition, a.shape)
    for a, b in ((flat.porous[0], deep.porous[0]), (flat.fluid[0], deep.fluid[0])):
        assert b.shape == "prism" and b.vertices == a.vertices and b.span == (0.0, W)
    for a, b in zip(flat.basin, deep.basin, strict=True):
        assert b == BasinSpec(a.x_min, a.x_max, a.level, a.name, span=(0.0, W))
    m2, m3 = flat.porous[0], deep.porous[0]
    assert (m3.eps0, m3.d50, m3.gs) == (m2.eps0, m2.d50, m2.gs)
    p2, p3 = flat.piping, deep.piping
    assert [(g[0], g[2]) for g in p3.gauges] == list(p2.gauges)
    assert all(g[1] == 0.5 * W for g in p3.gauges)
    assert (p3.exit_min[0], p3.exit_min[2], p3.exit_max[0], p3.exit_max[2]) == (
        p2.exit_min + p2.exit_max
    )
    assert (p3.exit_min[1], p3.exit_max[1]) == (0.0, W)
    for key in ("datum", "average_from", "steady_tolerance"):
        assert getattr(p3, key) == getattr(p2, key)
    assert len(deep.thin_wall) == len(flat.thin_wall)
    for a, b in zip(flat.thin_wall, deep.thin_wall, strict=True):
        assert (b.origin[0], b.origin[2]) == a.start and b.origin[1] == 0.0
        assert b.edge1 == (0.0, W, 0.0) and b.edge2 == pytest.approx(
            (0.0, 0.0, a.end[1] - a.start[1])
        )


@pytest.mark.parametrize("case", CASES, ids=["case1", "case2"])
def test_the_steady_section_of_the_3d_caisson_is_the_2d_one(case):
    """The steady solver's section of the 3D file (the prism's polygon, the caisson's and
    the piles' x-z extent, the basin levels) is the 2D file's, and so is its exit box in
    x-z."""
    flat, deep = _pair(case)
    s2, s3 = (assessment.section_from_config(c) for c in (flat, deep))
    for f in dataclasses.fields(s2):
        a, b = getattr(s2, f.name), getattr(s3, f.name)
        if isinstance(a, tuple):  # the piles' tops are 0.23 + 0.2 in 3D: to round-off
            np.testing.assert_allclose(np.asarray(b, float), np.asarray(a, float), atol=1e-12)
        else:
            assert a == b, f.name
    zone2, zone3 = assessment.exit_zone(flat), assessment.exit_zone(deep)
    assert assessment.section_zone(zone3) == zone2


@pytest.mark.parametrize("case", CASES, ids=["case1", "case2"])
def test_the_3d_caisson_lays_five_rows_of_the_2d_open_water(case):
    """At d = 20 mm the open water is the 2D section's (both without their basins'
    top-up), once per lattice row across the 0.1 m channel; the pore water holds W times
    the 2D pore water (its lattice d / eps0^(1/3) is not the 2D one's) to 2 %."""
    flat, deep = (cfg.replace(basin=()) for cfg in _pair(case))
    p2, _ = generate(flat)
    p3, _ = generate(deep)
    mound2 = flat.porous[0].geometry()
    mound3 = deep.porous[0].geometry()
    x2, x3 = p2.x[: p2.n_fluid], p3.x[: p3.n_fluid]
    pores2, pores3 = mound2.contains(x2), mound3.contains(x3)
    assert (~pores3).sum() == 5 * (~pores2).sum()
    np.testing.assert_allclose(np.unique(x3[~pores3, 1].round(12)), [0.01, 0.03, 0.05, 0.07, 0.09])
    water2, water3 = p2.water[: p2.n_fluid], p3.water[: p3.n_fluid]
    assert water3[pores3].sum() == pytest.approx(W * water2[pores2].sum(), rel=0.02)
    # thin-wall particles: five rows and the three-cell continuation past each side wall
    assert isinstance(mound3, geometry.Prism) and p3.n_thin == (5 + 2 * 3) * p2.n_thin


def test_the_3d_basins_fill_the_channel_to_their_levels():
    """The initial fill brings both basins to their levels within one particle (d^3 over
    the plan area: the fill matches the volume of the whole water body, the slopes'
    water included, to half a particle of its top layer)."""
    cfg = _pair(CASES[0])[1]
    ps, notes = generate(cfg)
    x, water = ps.x[: ps.n_fluid], ps.water[: ps.n_fluid]
    one = cfg.dx**3 / min(b.area for b in cfg.basin)
    targets = [b.level for b in cfg.basin]
    assert basins.levels(x, water, cfg.basin) == pytest.approx(targets, abs=one)
    assert any("basin 'sea' filled to its level 0.565 m" in m for m in notes.messages)


@pytest.mark.slow  # a minute for both: the 3D porous scene's compile
@pytest.mark.parametrize("case", CASES, ids=["case1", "case2"])
def test_the_3d_caisson_runs_a_few_steps_at_d_40mm(case):
    """Five steps at d = 40 mm across a 0.2 m channel (the narrowest tank of 5 d; 0.1 m
    is refused at this d): finite, nobody leaves, the start-up speeds below 0.5 m/s."""
    cfg = with_width(_pair(case)[1], 0.2).replace(dx=0.04, dt=4e-3)
    scene = build_scene(cfg)
    result = simulate.run(scene, 5 * float(scene.params.dt), chunk_steps=5)
    nf = scene.facts.n_fluid
    u = np.asarray(result.particles.u[:nf])
    assert int(result.particles.step) == 5 and result.n_outside == 0
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(np.asarray(result.particles.p)))
    assert np.linalg.norm(u, axis=1).max() < 0.5
