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


# ---------------------------------------------------------------------- 3D


def channel(x0, x1, width, depth, d=D):
    """Cell-centred lattice filling [x0, x1] x [0, width] x [0, depth] (volumes d^3)."""
    axes = [x0 + (np.arange(round((x1 - x0) / d)) + 0.5) * d]
    axes += [(np.arange(round(ext / d)) + 0.5) * d for ext in (width, depth)]
    x = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return x, np.full(len(x), d**3)


WIDTH = 0.1  # the channel [m]: five columns across
SEA_3D = BasinSpec(0.0, 0.4, 0.30, "sea", span=(0.0, WIDTH))
HARBOUR_3D = BasinSpec(1.0, 1.4, 0.20, "harbour", span=(0.0, WIDTH))


def channel_basins(depth_sea, depth_harbour):
    xs, ws = channel(0.0, 0.4, WIDTH, depth_sea)
    xh, wh = channel(1.0, 1.4, WIDTH, depth_harbour)
    return np.concatenate([xs, xh]), np.concatenate([ws, wh])


def test_a_3d_basin_level_is_volume_per_plan_area():
    x, w = channel_basins(0.30, 0.20)
    assert SEA_3D.area == pytest.approx(0.4 * WIDTH)
    assert basins.levels(x, w, (SEA_3D, HARBOUR_3D)) == pytest.approx((0.30, 0.20), abs=1e-12)
    half = BasinSpec(0.0, 0.4, 0.3, "half", span=(0.0, 0.5 * WIDTH))  # y < 0.05 only
    assert basins.in_basin(x, SEA_3D).sum() == 20 * 5 * 15
    assert basins.in_basin(x, half).sum() == 20 * 2 * 15  # the columns y = 0.01, 0.03


def test_a_3d_fill_tops_up_the_top_layer_across_the_channel():
    """15 mm above the lattice surface of a 0.4 m x 0.1 m basin: 0.015 x 0.04 / d^3 = 75
    particles, one spacing above the top layer, spread along x; 75 taken in the other."""
    x, w = channel_basins(0.28, 0.22)
    sea = BasinSpec(0.0, 0.4, 0.295, "sea", span=(0.0, WIDTH))
    har = BasinSpec(1.0, 1.4, 0.205, "harbour", span=(0.0, WIDTH))
    x2, u2, w2, changes = basins.fill_to_levels(x, np.zeros_like(x), w, (sea, har), D)
    assert changes == (75, -75) and u2.shape == x2.shape and x2.shape[1] == 3
    lv = basins.levels(x2, w2, (sea, har))
    assert lv == pytest.approx((0.295, 0.205), abs=0.5 * D**3 / sea.area)
    added = x2[(x2[:, 0] < 0.4) & (x2[:, 2] > 0.28)]
    assert len(added) == 75 and np.allclose(added[:, 2], 0.29) and np.ptp(added[:, 0]) > 0.3
    assert len(np.unique(x2.round(9), axis=0)) == len(x2)


def test_a_3d_transfer_lays_the_moved_particles_on_the_sea_surface_columns():
    """Sea 20 mm low, harbour 20 mm high: 0.02 x 0.04 / d^3 = 100 particles apart, the
    plan's count rounded down (99 here, the quotient a hair below 100), each to a column
    of its own one spacing above the sea's top layer."""
    x, w = channel_basins(0.28, 0.22)
    x2, u2, p2, done = basins.transfer(
        x, np.ones_like(x), np.zeros(len(x)), w, (SEA_3D, HARBOUR_3D), D
    )
    n = basins.plan(x, w, (SEA_3D, HARBOUR_3D), D**3)[0][2]
    assert done.moved == n and n in (99, 100)
    unit = D**3 / SEA_3D.area  # one particle's share of a level
    assert done.levels == pytest.approx((0.30, 0.20), abs=unit * (1.0 + 1e-9))
    moved = np.flatnonzero(np.any(x2 != x, axis=1))
    assert len(moved) == n and np.all(x[moved, 0] >= 1.0) and np.all(x2[moved, 0] < 0.4)
    assert np.allclose(x2[moved, 2], 0.29)  # one spacing above the sea's top layer (0.27)
    assert len(np.unique(x2[moved][:, :2].round(9), axis=0)) == n  # of the 20 x 5 columns
    assert np.all((x2[moved, 1] > 0.0) & (x2[moved, 1] < WIDTH)) and np.all(u2[moved] == 0.0)
