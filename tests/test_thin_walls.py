"""Thin walls: reversible boundary particles and the visibility rule (METHOD.md §8).

Checked against geometry: the segment-crossing test (middle, beyond a free end,
through the tip, parallel, a 3D rectangle), the particle layers (offsets d/2, 3d/2,
5d/2, normals towards the side served, markers on the wall), the visibility of pairs
(no fluid pair across a wall, a thin-wall particle only through its own wall, the
kernel sum of a fluid particle next to the wall and next to its free end that of a
full lattice), the wet sum of a marker on a long wall (half the support), the move
guard, and the porosity field, unchanged by a thin wall in a porous material.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from porisph_jax import boundary as bc
from porisph_jax import config, geometry, kernels, neighbors, operators, porosity
from porisph_jax.scene import build_scene, embedded, thin_wall_points
from porisph_jax.state import ThinWalls
from porisph_jax.step import scene_medium

D = 0.02


def _walls(*segments):
    """ThinWalls (numpy) of 2D segments (start, end)."""
    geo = [geometry.ThinWall.segment(a, b) for a, b in segments]
    return ThinWalls(
        origin=np.array([g.origin for g in geo]),
        edges=np.array([g.edge_array for g in geo]),
        normal=np.array([g.normal for g in geo]),
        owner=np.zeros(0, np.int32),
    )


# --------------------------------------------------------------------------- crossing


def test_segment_crossing_2d():
    walls = _walls(((0.0, 0.0), (0.0, 1.0)))  # x = 0, 0 <= z <= 1
    p = np.array([[-0.1, 0.5], [-0.1, 1.2], [-0.1, 0.9], [-0.1, 0.5], [-0.1, 0.5], [0.0, 0.5]])
    q = np.array([[0.1, 0.5], [0.1, 1.2], [0.1, 1.1], [-0.05, 0.7], [0.1, 0.5], [0.1, 0.5]])
    # middle; above the tip; through the tip exactly (z = 1 at x = 0: closed wall);
    # same side; jnp gives the same; a point on the plane is on neither side
    expected = [True, False, True, False, True, False]
    np.testing.assert_array_equal(neighbors.crossings(p, q, walls, xp=np)[:, 0], expected)
    jwalls = jax.tree_util.tree_map(jnp.asarray, walls)
    got = np.asarray(neighbors.crossings(jnp.asarray(p), jnp.asarray(q), jwalls)[:, 0])
    np.testing.assert_array_equal(got, expected)
    # just past the tip: no crossing
    assert not neighbors.crossings(
        np.array([[-0.1, 0.9]]), np.array([[0.1, 1.1 + 1e-9]]), walls, xp=np
    )[0, 0]


def test_segment_crossing_3d_rectangle():
    wall = geometry.ThinWall((0.0, 0.0, 0.0), ((0.0, 1.0, 0.0), (0.0, 0.0, 2.0)))
    np.testing.assert_allclose(wall.normal, [1.0, 0.0, 0.0])
    walls = ThinWalls(
        origin=np.array([wall.origin]),
        edges=np.array([wall.edge_array]),
        normal=np.array([wall.normal]),
        owner=np.zeros(0, np.int32),
    )
    p = np.array([[-1.0, 0.5, 1.0], [-1.0, 1.5, 1.0], [-1.0, 0.5, 2.5], [1.0, 0.2, 0.2]])
    q = np.array([[1.0, 0.5, 1.0], [1.0, 1.5, 1.0], [1.0, 0.5, 2.5], [-1.0, 0.8, 1.8]])
    np.testing.assert_array_equal(
        neighbors.crossings(p, q, walls, xp=np)[:, 0], [True, False, False, True]
    )


def test_thin_wall_geometry_distance_and_bounds():
    wall = geometry.ThinWall.segment((0.0, 0.0), (0.0, 1.0))
    np.testing.assert_allclose(wall.normal, [1.0, 0.0])
    np.testing.assert_allclose(
        wall.distance([[0.3, 0.5], [-0.3, 1.4], [0.0, -2.0]]), [0.3, 0.5, 2.0]
    )
    lo, hi = wall.bounds()
    np.testing.assert_allclose(np.concatenate([lo, hi]), [0.0, 0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="orthogonal"):
        geometry.ThinWall((0, 0, 0), ((1, 0, 0), (1, 1, 0)))


# --------------------------------------------------------------------------- particles


def test_thin_wall_particles_layers_normals_and_markers():
    d = 0.01
    wall = geometry.ThinWall.segment((0.35, 0.0), (0.35, 0.2))  # 20 cells
    x, normal, dist = thin_wall_points(wall, d)
    assert len(x) == 2 * 3 * (20 + 2 * 3)  # two sides, three layers, 3 cells past each end
    offset = x[:, 0] - 0.35
    np.testing.assert_allclose(
        np.sort(np.unique(np.round(np.abs(offset) / d, 12))), [0.5, 1.5, 2.5]
    )
    np.testing.assert_allclose(dist, np.abs(offset), atol=1e-15)
    # each normal points away from its own side, towards the side it serves
    np.testing.assert_allclose(normal[:, 0], -np.sign(offset))
    np.testing.assert_allclose(normal[:, 1], 0.0, atol=0.0)
    marker = x + dist[:, None] * normal
    np.testing.assert_allclose(marker[:, 0], 0.35, atol=1e-15)
    zs = np.unique(np.round(x[:, 1], 12))
    np.testing.assert_allclose(zs, (np.arange(-3, 23) + 0.5) * d, atol=1e-12)


def _tank_scene(wall_top=0.3, porous=None, thin=True, d=D):
    raw = {
        "scene": {"name": "thin", "dim": 2, "dx": d, "dt": 5e-4},
        "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.2]}],
        "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.4, 0.3], "condition": "slip"}],
    }
    if thin:
        raw["thin_wall"] = [{"start": [0.2, -3 * d], "end": [0.2, wall_top]}]
    if porous:
        raw["porous"] = porous
    return build_scene(config.parse_config(raw))


def _pairs(scene):
    f, x = scene.facts, scene.particles.x
    nbrs = neighbors.neighbor_fn(f).allocate(neighbors.union_positions(x, scene.boundary, f))
    return nbrs, neighbors.fluid_pairs(x, nbrs, f, scene.boundary)


@pytest.fixture(scope="module", params=[0.3, 0.1], ids=["full", "free-end"])
def tank(request):
    scene = _tank_scene(request.param)
    nbrs, pairs = _pairs(scene)
    return request.param, scene, nbrs, jax.tree_util.tree_map(np.asarray, pairs)


def test_scene_counts_and_kinds(tank):
    top, scene, _, _ = tank
    f = scene.facts
    cells = round((top + 3 * D) / D)
    assert f.thin and f.n_thin == 2 * 3 * (cells + 6)
    kind = np.asarray(scene.kind)
    assert np.sum(kind == 2) == f.n_thin and np.all(kind[-f.n_thin :] == 2)
    assert f.n_fluid == 20 * 10  # lattice points x = 0.19, 0.21 are d/2 from the wall: kept


def test_no_fluid_pair_across_a_wall_and_thin_particles_only_through_theirs(tank):
    top, scene, _, pairs = tank
    f = scene.facts
    x = np.asarray(scene.particles.x)
    xi = x[: f.n_fluid][:, None, :]
    xj = x[pairs.j]
    left_i, left_j = xi[..., 0] < 0.2, xj[..., 0] < 0.2
    zc = xi[..., 1] + (xj[..., 1] - xi[..., 1]) * (0.2 - xi[..., 0]) / np.where(
        left_i != left_j, xj[..., 0] - xi[..., 0], 1.0
    )
    through = (left_i != left_j) & (zc >= -3 * D) & (zc <= top)  # the segment crosses the wall
    fluid_j = pairs.j < f.n_fluid
    thin_j = pairs.j >= f.n_fluid + f.n_wall
    assert not np.any(pairs.valid & fluid_j & through)
    assert not np.any(pairs.valid & thin_j & ~through)
    assert np.any(pairs.valid & thin_j)  # the wall is seen, from both sides
    # every fluid particle sees a full support (tip included): the lattice kernel sum
    vol = np.asarray(scene.particles.mass) / 1000.0
    ksum = operators.kernel_sum(vol[: f.n_fluid], vol, pairs, f)
    near = np.abs(x[: f.n_fluid, 0] - 0.2) < 3 * D
    inner = near & (x[: f.n_fluid, 1] > 3 * D) & (x[: f.n_fluid, 1] < 0.2 - 3 * D)
    np.testing.assert_allclose(np.asarray(ksum)[inner], kernels.lattice_sum(2), rtol=1e-12)


def test_thin_markers_measure_fluid_across_their_wall_only(tank):
    top, scene, nbrs, _ = tank
    f = scene.facts
    x = scene.particles.x
    mp = jax.tree_util.tree_map(np.asarray, neighbors.marker_pairs(x, scene.boundary, nbrs, f))
    xs = np.asarray(x)
    rows = np.arange(f.n_wall, f.n_solid)
    side = np.sign(xs[f.n_fluid + rows, 0] - 0.2)
    seen_x = xs[mp.j[rows], 0]
    seen = mp.valid[rows]
    assert np.any(seen)
    assert np.all(np.sign(seen_x[seen] - 0.2) == -np.broadcast_to(side[:, None], seen.shape)[seen])
    # wall markers (the floor) never measure fluid across the thin wall
    floor = np.arange(f.n_wall)
    xm = np.asarray(neighbors.markers(x, scene.boundary, f))[floor]
    cross = (np.sign(xm[:, None, 0] - 0.2) * np.sign(xs[mp.j[floor], 0] - 0.2)) < 0
    assert not np.any(mp.valid[floor] & cross)


def test_wet_sum_of_a_thin_marker_is_half_the_support(tank):
    top, scene, _, _ = tank
    f = scene.facts
    x = np.asarray(scene.particles.x[f.n_fluid + f.n_wall :])
    wet = np.asarray(scene.boundary.wet_sum[f.n_wall :])
    mid = (x[:, 1] > 0.04) & (x[:, 1] < top - 0.04)  # away from the floor and the tip
    np.testing.assert_allclose(wet[mid], 0.5 * kernels.lattice_sum(2), rtol=2e-3)


def test_hold_keeps_a_particle_on_its_side():
    walls = jax.tree_util.tree_map(jnp.asarray, _walls(((0.0, 0.0), (0.0, 1.0))))
    x_old = jnp.array([[-0.01, 0.5], [-0.01, 1.05], [-0.3, 0.5]])
    x_new = jnp.array([[0.02, 0.53], [0.02, 1.05], [-0.2, 0.5]])  # across; above tip; same side
    u = jnp.array([[3.0, 3.0], [3.0, 0.0], [1.0, 0.0]])
    x, u2, held = bc.hold_at_thin_walls(x_old, x_new, u, walls)
    np.testing.assert_array_equal(np.asarray(held), [True, False, False])
    np.testing.assert_allclose(np.asarray(x), [[-0.01, 0.53], [0.02, 1.05], [-0.2, 0.5]])
    np.testing.assert_allclose(np.asarray(u2), [[0.0, 3.0], [3.0, 0.0], [1.0, 0.0]])


def test_a_move_that_ends_on_the_plane_is_a_crossing_of_a_move():
    walls = _walls(((0.0, 0.0), (0.0, 1.0)))
    p = np.array([[-0.1, 0.5], [0.0, 0.5], [-0.1, 1.5]])
    q = np.array([[0.0, 0.5], [0.1, 0.5], [0.0, 1.5]])
    # onto the plane; off it; onto the plane beyond the tip: for pairs (visibility) a
    # point on the plane is on neither side, for a move the first one crosses
    np.testing.assert_array_equal(neighbors.crossings(p, q, walls, xp=np)[:, 0], [0, 0, 0])
    np.testing.assert_array_equal(
        neighbors.crossings(p, q, walls, xp=np, closed_end=True)[:, 0], [1, 0, 0]
    )


def test_hold_keeps_float32_particles_off_the_plane():
    # float32 particles a few ulps either side of a wall at x = 0.35 (3e-8 m apart
    # there), moved 200 times at random: onto the plane exactly, by less than an ulp,
    # or by up to 1 mm. Held at their old distance alone, one on the plane would pass
    # to either side on its next move without crossing; none may ever change side
    wall = jax.tree_util.tree_map(
        lambda a: jnp.asarray(a, jnp.float32), _walls(((0.35, 0.0), (0.35, 1.0)))
    )
    rng = np.random.default_rng(0)
    w = np.float32(0.35)
    k = np.arange(1, 2049, dtype=np.float32)
    ulp = np.spacing(w)
    x = np.stack([np.concatenate([w - k * ulp, w + k * ulp]), np.full(4096, 0.5)], -1)
    x = jnp.asarray(x, jnp.float32)
    side = np.sign(np.asarray(x[:, 0]) - w)
    u = jnp.zeros_like(x)
    on_plane = 0
    for _ in range(200):
        kind = rng.integers(0, 3, len(x))
        step = np.where(kind == 1, rng.normal(0, 1e-8, len(x)), rng.normal(0, 1e-3, len(x)))
        target = np.where(kind == 0, w, np.asarray(x[:, 0]) + step).astype(np.float32)
        on_plane += int(np.sum(target == w))
        x_new = x.at[:, 0].set(jnp.asarray(target))
        x, _, _ = bc.hold_at_thin_walls(x, x_new, u, wall)
        np.testing.assert_array_equal(np.sign(np.asarray(x[:, 0]) - w), side)
    assert on_plane > 10_000  # the moves onto the plane were there to be held


# --------------------------------------------------------------------------- porosity


@pytest.mark.integration
def test_porosity_unchanged_by_a_thin_wall():
    porous = [{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.1], "eps0": 0.4, "d50": 0.01}]
    with_wall = _tank_scene(0.15, porous=porous)
    without = _tank_scene(porous=porous, thin=False)
    markers_a, markers_b = with_wall.boundary.porous.x, without.boundary.porous.x
    np.testing.assert_array_equal(np.asarray(markers_a), np.asarray(markers_b))
    # the fluid is laid differently (the wall cuts the material's lattice): compare the
    # two scenes' porosity fields at the same points, the fluid of the scene with it
    x = with_wall.particles.x[: with_wall.facts.n_fluid]
    ea = scene_medium(with_wall.particles.x, with_wall.boundary, with_wall.params, with_wall.facts)
    eb = porosity.medium(x, without.boundary.porous, without.params, without.facts)
    np.testing.assert_array_equal(np.asarray(ea.eps), np.asarray(eb.eps))
    assert float(jnp.min(ea.eps)) < 0.41  # the material is there


def test_a_thin_wall_cuts_the_fluid_lattice_of_a_material():
    """Fluid in a material is laid half a cell from a thin wall crossing it on both sides
    (module ``scene``: no void strip next to a sheet pile), at the volume of its cell."""
    porous = [
        {
            "shape": "polygon",
            "vertices": [[0.0, 0.0], [0.4, 0.0], [0.4, 0.1], [0.0, 0.1]],
            "eps0": 0.4,
            "d50": 0.01,
        }
    ]
    scene = _tank_scene(0.15, porous=porous)
    f = scene.facts
    x = np.asarray(scene.particles.x[: f.n_fluid])
    mass = np.asarray(scene.particles.mass[: f.n_fluid])
    inside = x[:, 1] < 0.1
    # spacing D / sqrt(0.4) = 31.6 mm: 0.2 / s = 6.3 -> 6 cells each side, 0.1 / s -> 3 rows
    cols = np.unique(np.round(x[inside, 0], 12))
    np.testing.assert_allclose(cols, (np.arange(12) + 0.5) / 30, atol=1e-12)
    np.testing.assert_allclose(np.unique(np.round(x[inside, 1], 12)), (np.arange(3) + 0.5) / 30)
    np.testing.assert_allclose(mass[inside], 1000.0 * 0.4 * (0.2 / 6) * (0.1 / 3), rtol=1e-12)
    assert inside.sum() == 12 * 3


def test_a_thin_wall_ending_in_a_solid_is_continued_in_it():
    """scene.embedded: the visibility geometry runs on through the wall layers of a solid
    that a wall ends in (a sheet pile under a caisson), and stops at a free end."""
    caisson = geometry.Box((0.0, 0.43), (0.185, 0.625))
    pile = geometry.ThinWall.segment((0.175, 0.23), (0.175, 0.43))  # 20 cells at d = 10 mm
    ext = embedded(pile, [caisson], 0.01, 3)
    np.testing.assert_allclose(ext.origin, [0.175, 0.23], atol=1e-15)
    np.testing.assert_allclose(ext.edges[0], [0.0, 0.23], atol=1e-15)  # 3 cells past 0.43
    # a pair across the pile above the caisson base: seen past its end, hidden by its continuation
    p, q = np.array([[0.17, 0.4228]]), np.array([[0.18, 0.445]])
    assert not neighbors.crossings(p, q, _walls(((0.175, 0.23), (0.175, 0.43))), xp=np)[0, 0]
    assert neighbors.crossings(p, q, _walls(((0.175, 0.23), (0.175, 0.46))), xp=np)[0, 0]
    # both ends free, or a solid elsewhere: unchanged; a wall through a tank floor
    free = embedded(pile, [geometry.Box((0.3, 0.0), (0.5, 0.1))], 0.01, 3)
    np.testing.assert_allclose(free.edge_array, pile.edge_array)
    tank = geometry.Tank((0.0, 0.0), (0.7, 0.55), lid=False)
    part = embedded(geometry.ThinWall.segment((0.35, 0.0), (0.35, 0.5)), [tank], 0.02, 3)
    np.testing.assert_allclose(part.origin, [0.35, -0.06], atol=1e-15)
    np.testing.assert_allclose(part.edges[0], [0.0, 0.56], atol=1e-15)
    # 3D: a rectangle from a floor up (edge 2 vertical): only its lower side continues
    box = geometry.Box((0.0, 0.0, -0.1), (1.0, 1.0, 0.0))
    wall3 = geometry.ThinWall((0.5, 0.2, 0.0), ((0.0, 0.4, 0.0), (0.0, 0.0, 0.3)))
    ext3 = embedded(wall3, [box], 0.02, 3)
    np.testing.assert_allclose(ext3.origin, [0.5, 0.2, -0.06], atol=1e-15)
    np.testing.assert_allclose(ext3.edge_array, [[0.0, 0.4, 0.0], [0.0, 0.0, 0.36]], atol=1e-15)
