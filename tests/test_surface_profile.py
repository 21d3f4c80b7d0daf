"""The free-surface profile (porisph_jax.surface_profile) against the level a scene is laid to.

A still tank filled to H has its surface at H (the top particles' centres lie d / 2 below
it); a column through a porous material sees the pore water laid to the level; a drop
separated from the water by more than a kernel support, or falling over a dry floor, does
not count.
"""

import numpy as np
import pytest

from porisph_jax import gauges, surface_profile
from porisph_jax.config import parse_config
from porisph_jax.scene import build_scene, porous_spacing

D = 0.02


def _raw(fluid, dim=2, porous=(), top=0.4):
    lo, hi = [0.0] * dim, [0.2] * (dim - 1) + [top]
    return {
        "scene": {"name": "profile", "dim": dim, "dx": D, "dt": 5e-4, "t_end": 0.1},
        "fluid": [{"shape": "box", "min": a, "max": b} for a, b in fluid],
        "wall": [{"shape": "tank", "min": lo, "max": hi}],
        "porous": [
            {"shape": "box", "min": a, "max": b, "eps0": eps, "d50": 0.01} for a, b, eps in porous
        ],
    }


def _profile(raw):
    """(centres (C, H), eta (C,)) of a scene as laid (t = 0)."""
    cfg = parse_config(raw)
    scene = build_scene(cfg, check_dt=False)
    nf = scene.facts.n_fluid
    x = np.asarray(scene.particles.x)
    volume = np.asarray(gauges.make_point_probe(scene, [])(scene.particles)["volume"])
    cols = surface_profile.columns(cfg, x)
    eta = surface_profile.eta(cols, x[:nf], volume ** (1.0 / cfg.dim), x[nf:])
    return cols, eta


def _inside(cols, width=0.2):
    c = cols.centres
    return np.all((c > 0.0) & (c < width), axis=1)


@pytest.mark.parametrize("dim", [2, 3])
def test_a_still_tank_shows_its_level(dim):
    level = 0.12
    cols, eta = _profile(_raw([([0.0] * dim, [0.2] * (dim - 1) + [level])], dim))
    inside = _inside(cols)
    assert inside.sum() == (0.2 / D) ** (dim - 1)
    assert np.max(np.abs(eta[inside] - level)) <= 0.5 * D
    assert np.all(np.isnan(eta[~inside]))  # the tank walls' columns are dry


def test_columns_through_a_material_are_of_its_pore_spacing():
    eps0 = 0.4
    cols = surface_profile.columns(
        parse_config(_raw([([0.0, 0.0], [0.2, 0.1])], porous=[([0.1, 0.0], [0.2, 0.06], eps0)])),
        np.array([[0.01, 0.01], [0.19, 0.01]]),
    )
    (edges,) = cols.edges
    width = np.diff(edges)
    assert edges[0] == pytest.approx(0.0) and edges[-1] == pytest.approx(0.2)
    pore = porous_spacing(eps0, D, 2)
    assert np.allclose(width[edges[:-1] < 0.1 - 1e-12], D)
    assert np.all(np.abs(width[edges[:-1] >= 0.1 - 1e-12] - pore) < 0.25 * pore)


def test_pore_water_below_and_above_the_water_table():
    """Water to 0.1 m over a material to 0.06 m (left) and a material to 0.16 m that the
    water table lies inside (right): the level is 0.1 m in every column."""
    level = 0.1
    materials = [([0.0, 0.0], [0.1, 0.06], 0.4), ([0.1, 0.0], [0.2, 0.16], 0.5)]
    cols, eta = _profile(_raw([([0.0, 0.0], [0.2, level])], porous=materials))
    inside = _inside(cols)
    assert np.max(np.abs(eta[inside] - level)) <= 0.5 * D


@pytest.mark.parametrize("gap", [3.0, 6.0])
def test_a_drop_above_the_surface_does_not_count(gap):
    """A 2 x 2 drop whose lowest centres lie ``gap`` d above the top particles' centres
    (a support is 2.4 d): the profile is the level."""
    level = 0.12
    z0 = level - 0.5 * D + gap * D - 0.5 * D
    drop = ([0.06, z0], [0.1, z0 + 2 * D])
    cols, eta = _profile(_raw([([0.0, 0.0], [0.2, level]), drop]))
    inside = _inside(cols)
    assert np.max(np.abs(eta[inside] - level)) <= 0.5 * D


def test_a_drop_within_a_support_counts_and_one_over_a_dry_floor_does_not():
    level = 0.12
    near = ([0.02, level + D], [0.06, level + 3 * D])  # centres 2 d above the top ones
    dry = ([0.14, 0.2], [0.18, 0.24])  # over the dry right half
    cols, eta = _profile(_raw([([0.0, 0.0], [0.1, level]), near, dry]))
    x = cols.centres[:, 0]
    assert np.allclose(eta[(x > 0.02) & (x < 0.06)], level + 3 * D)
    assert np.allclose(eta[(x > 0.06) & (x < 0.1)], level)
    assert np.all(np.isnan(eta[x > 0.1]))
