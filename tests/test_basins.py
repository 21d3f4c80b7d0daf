"""Level-controlled basins (porisph_jax.basins): level, initial fill, exchanges."""

import numpy as np
import pytest

from porisph_jax import basins
from porisph_jax.config import BasinSpec

D = 0.02


def lattice(x0, x1, depth, d=D):
    """Cell-centred lattice filling [x0, x1] x [0, depth] (water volumes d^2)."""
    xs = x0 + (np.arange(round((x1 - x0) / d)) + 0.5) * d
    zs = (np.arange(round(depth / d)) + 0.5) * d
    x = np.stack(np.meshgrid(xs, zs, indexing="ij"), -1).reshape(-1, 2)
    return x, np.full(len(x), d * d)


SEA = BasinSpec(x_min=0.0, x_max=0.4, level=0.30, name="sea")
HARBOUR = BasinSpec(x_min=1.0, x_max=1.4, level=0.20, name="harbour")


def two_basins(depth_sea, depth_harbour):
    xs, ws = lattice(0.0, 0.4, depth_sea)
    xh, wh = lattice(1.0, 1.4, depth_harbour)
    return np.concatenate([xs, xh]), np.concatenate([ws, wh])


def test_level_is_volume_per_width():
    x, w = two_basins(0.30, 0.20)
    assert basins.levels(x, w, (SEA, HARBOUR)) == pytest.approx((0.30, 0.20), abs=1e-12)


def test_fill_tops_up_the_top_row_to_the_level():
    x, w = two_basins(0.28, 0.22)  # sea 20 mm low, harbour 20 mm high
    sea = BasinSpec(0.0, 0.4, 0.295, "sea")  # 15 mm above the lattice surface
    har = BasinSpec(1.0, 1.4, 0.205, "harbour")  # 15 mm below it
    u = np.zeros_like(x)
    x2, u2, w2, changes = basins.fill_to_levels(x, u, w, (sea, har), D)
    # 0.015 m x 0.4 m / d^2 = 15 particles each way
    assert changes == (15, -15)
    assert len(x2) == len(x) and u2.shape == x2.shape
    lv = basins.levels(x2, w2, (sea, har))
    assert lv == pytest.approx((0.295, 0.205), abs=0.5 * D * D / 0.4)
    added = x2[x2[:, 1] > 0.28]
    assert np.allclose(added[:, 1], 0.29)  # one spacing above the top row (0.27)


def test_fill_moves_whole_rows_when_the_level_is_far_from_the_water_polygon():
    """A level swept 50 mm below (or 55 mm above) the polygon's surface: whole rows go
    (or come) first, then the partial row; the volume matches the level either way."""
    x, w = two_basins(0.30, 0.20)
    sea = BasinSpec(0.0, 0.4, 0.25, "sea")  # 50 mm = 2.5 rows below
    har = BasinSpec(1.0, 1.4, 0.255, "harbour")  # 55 mm = 2.75 rows above
    x2, u2, w2, changes = basins.fill_to_levels(x, np.zeros_like(x), w, (sea, har), D)
    assert changes == (-50, 55)  # 0.05 m x 0.4 m / d^2 and 0.055 m x 0.4 m / d^2
    lv = basins.levels(x2, w2, (sea, har))
    assert lv == pytest.approx((0.25, 0.255), abs=0.5 * D * D / 0.4)
    sea_z = x2[x2[:, 0] < 0.4, 1]
    assert sea_z.max() == pytest.approx(0.25)  # rows 0.27, 0.29 gone, 0.25 halved
    assert np.sum(np.isclose(sea_z, 0.25)) == 10
    har_z = np.unique(x2[x2[:, 0] >= 1.0, 1].round(9))
    assert np.allclose(np.diff(har_z), D)  # the new rows continue the lattice


def test_plan_equalises_the_errors():
    x, w = two_basins(0.28, 0.22)  # sea -20 mm, harbour +20 mm: 2 x 20 particles apart
    moves = basins.plan(x, w, (SEA, HARBOUR), D * D)
    assert moves == [(1, 0, 20)]
    x, w = two_basins(0.30, 0.20)
    assert basins.plan(x, w, (SEA, HARBOUR), D * D) == []  # on target: nothing moves


def test_transfer_moves_the_harbour_surface_to_the_sea_and_keeps_everything_else():
    x, w = two_basins(0.28, 0.22)
    u = np.ones_like(x)
    p = np.arange(len(x), dtype=float)
    x2, u2, p2, done = basins.transfer(x, u, p, w, (SEA, HARBOUR), D)
    assert done.moved == 20
    assert done.levels == pytest.approx((0.30, 0.20), abs=1e-12)
    moved = np.flatnonzero(np.any(x2 != x, axis=1))
    assert len(moved) == 20
    assert np.all(x[moved, 0] >= 1.0) and np.all(x2[moved, 0] < 0.4)  # harbour -> sea
    assert np.all(x[moved, 1] > 0.2)  # the harbour's top row
    assert np.allclose(x2[moved, 1], 0.29)  # one spacing above the sea's top row
    assert np.all(u2[moved] == 0.0) and np.all(p2[moved] == 0.0)
    keep = np.setdiff1d(np.arange(len(x)), moved)
    assert np.array_equal(x2[keep], x[keep]) and np.array_equal(p2[keep], p[keep])
    assert len(np.unique(x2.round(9), axis=0)) == len(x2)  # no two particles on one slot


def test_controller_records_levels_and_is_deterministic():
    import jax.numpy as jnp

    from porisph_jax.state import Particles

    x, w = two_basins(0.28, 0.22)
    n = len(x)
    part = Particles(
        x=jnp.asarray(x),
        u=jnp.zeros((n, 2)),
        p=jnp.zeros(n),
        mass=jnp.asarray(1000.0 * w),
        t=jnp.asarray(0.5),
        step=jnp.asarray(10),
    )
    a = basins.Controller((SEA, HARBOUR), D, n, 1000.0)(part)
    control = basins.Controller((SEA, HARBOUR), D, n, 1000.0)
    b = control(part)
    assert np.array_equal(np.asarray(a.x), np.asarray(b.x))
    assert control.history[0][:2] == (0.5, 20)
