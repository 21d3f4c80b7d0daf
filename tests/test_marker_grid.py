"""The porous markers found on their lattice (``marker_grid``) give the same kernel sums
as a brute-force sum over every marker, in free space and in a periodic box; the
Shepard mean onto the markers is the transpose and reproduces a constant field."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from porisph_jax import kernels, marker_grid
from porisph_jax.config import parse_config
from porisph_jax.scene import build_scene
from porisph_jax.state import ThinWalls

D = 0.01
H = 1.2 * D


def _brute(x, xm, a, periodic_length=None):
    rel = x[:, None, :] - xm[None, :, :]
    if periodic_length is not None:
        rel -= periodic_length * np.rint(rel / periodic_length)
    r = np.sqrt(np.sum(rel**2, axis=-1))
    w = np.where(r < kernels.SUPPORT * H, np.asarray(kernels.w(jnp.asarray(r), H, 2)), 0.0)
    return w @ a


@pytest.fixture(scope="module")
def markers():
    """Markers at s = d/2 on a sloped patch (a polygon), with random properties."""
    jax.config.update("jax_enable_x64", True)
    s = 0.5 * D
    k = np.stack(np.meshgrid(np.arange(-10, 30), np.arange(0, 20), indexing="ij"), -1)
    k = k.reshape(-1, 2)
    k = k[k[:, 1] <= 20 - 0.5 * k[:, 0]]  # a slope: not a box
    xm = 0.123 + (k + 0.5) * s
    return xm, s


def test_sums_equal_the_brute_force_sum_over_every_marker(markers):
    xm, s = markers
    rng = np.random.default_rng(0)
    grid = marker_grid.build(xm, s, H)
    lo, hi = xm.min(0) - 3 * D, xm.max(0) + 3 * D  # points inside, at and beyond the edge
    x = lo + rng.random((400, 2)) * (hi - lo)
    props = rng.random((len(xm), 3))
    got = np.asarray(marker_grid.sums(jnp.asarray(x), grid, jnp.asarray(props), H, 2))
    np.testing.assert_allclose(got, _brute(x, xm, props), rtol=1e-12, atol=1e-12)
    assert np.abs(got).max() > 0 and np.any(got[:, 0] == 0.0)  # some points see none


def test_the_periodic_stencil_wraps(markers):
    s = 0.5 * D
    length = 0.2
    k = np.stack(np.meshgrid(np.arange(40), np.arange(40), indexing="ij"), -1).reshape(-1, 2)
    xm = (k + 0.5) * s
    keep = xm[:, 1] < 0.06  # a layer across the box: its sums wrap in x only
    xm = xm[keep]
    grid = marker_grid.build(xm, s, H, ((0.0, 0.0), (length, length)))
    x = np.random.default_rng(1).random((300, 2)) * length
    a = np.ones((len(xm), 1))
    got = np.asarray(marker_grid.sums(jnp.asarray(x), grid, jnp.asarray(a), H, 2))
    np.testing.assert_allclose(got, _brute(x, xm, a, length), rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="does not divide the periodic box"):
        marker_grid.build(xm, s, H, ((0.0, 0.0), (0.2013, 0.2)))


def test_markers_off_one_lattice_are_refused(markers):
    xm, s = markers
    with pytest.raises(ValueError, match="not on one lattice"):
        marker_grid.build(np.concatenate([xm, xm[:1] + 0.3 * s]), s, H)


def test_shepard_to_markers_is_the_transpose(markers):
    xm, s = markers
    grid = marker_grid.build(xm, s, H)
    rng = np.random.default_rng(2)
    x = xm.min(0) + rng.random((500, 2)) * (xm.max(0) - xm.min(0))
    vol = rng.random(500) * D * D
    vals = rng.random((500, 2))
    got = np.asarray(
        marker_grid.shepard_to_markers(
            jnp.asarray(x), jnp.asarray(vol), jnp.asarray(vals), grid, H, 2
        )
    )
    num = _brute(xm, x, vol[:, None] * vals)  # sum_i V_i W_pi a_i at every marker
    den = _brute(xm, x, vol[:, None])
    seen = den[:, 0] > 0
    np.testing.assert_allclose(got[seen], num[seen] / den[seen], rtol=1e-10)
    assert np.all(got[~seen] == 0.0)


def test_shepard_to_markers_takes_no_point_across_a_thin_wall(markers):
    # a wall x = 0.2 across the whole patch: each marker's mean is the brute-force mean
    # over the points on its own side only
    xm, s = markers
    grid = marker_grid.build(xm, s, H)
    walls = ThinWalls(
        origin=np.array([[0.2, 0.0]]),
        edges=np.array([[[0.0, 0.5]]]),
        normal=np.array([[1.0, 0.0]]),
        owner=np.zeros(0, np.int32),
    )
    rng = np.random.default_rng(3)
    x = xm.min(0) + rng.random((600, 2)) * (xm.max(0) - xm.min(0))
    vol, vals = rng.random(600) * D * D, rng.random(600)
    args = (jnp.asarray(x), jnp.asarray(vol), jnp.asarray(vals), grid, H, 2)
    got = np.asarray(marker_grid.shepard_to_markers(*args, walls))
    expected = np.zeros(len(xm))
    for right in (False, True):
        rows, cols = (xm[:, 0] > 0.2) == right, (x[:, 0] > 0.2) == right
        num = _brute(xm[rows], x[cols], (vol * vals)[cols, None])[:, 0]
        den = _brute(xm[rows], x[cols], vol[cols, None])[:, 0]
        expected[rows] = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-14)
    without = np.asarray(marker_grid.shepard_to_markers(*args))
    assert np.max(np.abs(without - got)) > 1e-2  # the wall matters beside it


def test_a_scene_with_no_porous_material_builds_no_grid():
    scene = build_scene(
        parse_config(
            {
                "scene": {"dim": 2, "dx": D, "dt": 5e-4},
                "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.1, 0.1]}],
                "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.1, 0.2]}],
            }
        )
    )
    assert scene.boundary.porous is None and not scene.facts.porous
