"""The neighbour list of ``neighbors.neighbor_fn`` against brute force and against
jax-md's own builder.

Rows of the union point set [fluid | wall | markers]: a fluid row must list exactly its
fluid and wall neighbours within the cutoff, a marker row exactly its fluid neighbours, a
wall row nothing. jax-md keeps every pair within cutoff + skin (2 hk + ``facts.skin``),
so the list is compared with brute force at that radius, and its pairs within 2 hk with
brute force at 2 hk.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax_md import partition

from porisph_jax import config, kernels, neighbors
from porisph_jax.scene import build_scene

D = 0.01


def _tank_scene():
    raw = {
        "scene": {"name": "nbrs", "dim": 2, "dx": D},
        "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.12, 0.08]}],
        "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.16, 0.12]}],
    }
    return build_scene(config.parse_config(raw))


def _periodic_scene(dim=2, n=8):
    raw = {
        "scene": {"name": "nbrs-periodic", "dim": dim, "dx": D},
        "numerics": {"periodic": True, "free_surface": False},
        "domain": {"min": [-0.03] * dim, "max": [-0.03 + n * D] * dim},
        "fluid": [{"shape": "box", "min": [-0.03] * dim, "max": [-0.03 + n * D] * dim}],
    }
    return build_scene(config.parse_config(raw))


def min_image(dx, facts):
    if not facts.periodic:
        return dx
    box = np.asarray(facts.box)
    return dx - box * np.round(dx / box)


def brute_force(points, rows, cols, radius, facts):
    """{row: set(cols within radius)} by all pairs (numpy, minimum image if periodic)."""
    out = {}
    for i in rows:
        dx = min_image(points[i] - points[cols], facts)
        r = np.linalg.norm(dx, axis=1)
        out[i] = {int(j) for j, rj in zip(cols, r, strict=True) if 0.0 < rj < radius}
    return out


@jax.jit
def update(nbrs, points):
    """``nbrs.update(points)`` compiled (the buffer shape is static, as in the step)."""
    return nbrs.update(points)


def listed(idx, i, n_all):
    """Indices listed in row i of a (numpy) neighbour buffer, padding dropped."""
    return [int(j) for j in idx[i] if j < n_all]


@pytest.fixture(scope="module")
def tank():
    scene = _tank_scene()
    facts = scene.facts
    nf = facts.n_fluid
    # move the fluid a little (less than half the skin: no rebuild needed) and jitter it
    x = np.asarray(scene.particles.x).copy()
    x[:nf] += np.random.default_rng(0).uniform(-0.2, 0.2, (nf, 2)) * D
    x = jnp.asarray(x)
    nbrs = neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(x, scene.boundary, facts)
    )
    points = np.asarray(neighbors.union_positions(x, scene.boundary, facts))
    return scene, x, nbrs, points


def test_union_point_set_layout(tank):
    scene, x, nbrs, points = tank
    facts = scene.facts
    assert points.shape == (facts.n_particles + facts.n_solid, 2)
    assert nbrs.idx.shape[0] == points.shape[0]
    # shifted into [0, box) and the markers lie on the tank surface
    assert np.all(points >= 0.0) and np.all(points < np.asarray(facts.box))
    mk = np.asarray(neighbors.markers(x, scene.boundary, facts))
    np.testing.assert_allclose(points[facts.n_particles :], mk - np.asarray(facts.origin))
    on_surface = np.isclose(mk[:, 0], 0.0) | np.isclose(mk[:, 0], 0.16) | np.isclose(mk[:, 1], 0.0)
    assert on_surface.all()


def test_fluid_rows_match_brute_force(tank):
    scene, _, nbrs, points = tank
    facts = scene.facts
    nf, npart, n_all = facts.n_fluid, facts.n_particles, points.shape[0]
    assert not bool(neighbors.overflowed(nbrs))
    cutoff = kernels.SUPPORT * facts.h
    rows = range(nf)
    with_skin = brute_force(points, rows, np.arange(npart), cutoff + facts.skin, facts)
    within = brute_force(points, rows, np.arange(npart), cutoff, facts)
    idx = np.asarray(nbrs.idx)
    n_wall_pairs = 0
    for i in rows:
        got = listed(idx, i, n_all)
        assert len(got) == len(set(got)), f"row {i}: duplicates"
        assert set(got) - {i} == with_skin[i], f"fluid row {i}"
        r = np.linalg.norm(points[got] - points[i], axis=1)
        assert {j for j, rj in zip(got, r, strict=True) if 0 < rj < cutoff} == within[i]
        n_wall_pairs += sum(j >= nf for j in got)
    assert n_wall_pairs > 0  # the walls are seen


def test_marker_and_wall_rows_match_brute_force(tank):
    scene, _, nbrs, points = tank
    facts = scene.facts
    nf, npart, n_all = facts.n_fluid, facts.n_particles, points.shape[0]
    cutoff = kernels.SUPPORT * facts.h + facts.skin
    markers = range(npart, n_all)
    expected = brute_force(points, markers, np.arange(nf), cutoff, facts)
    idx = np.asarray(nbrs.idx)
    seen = 0
    for i in markers:
        got = listed(idx, i, n_all)
        assert set(got) == expected[i], f"marker row {i}"
        assert all(j < nf for j in got)
        seen += len(got)
    assert seen > 0
    for i in range(nf, npart):  # boundary rows list nothing
        assert listed(idx, i, n_all) == []


def test_fluid_pairs_geometry_matches_brute_force(tank):
    scene, x, nbrs, _ = tank
    facts = scene.facts
    pairs = jax.tree_util.tree_map(np.asarray, neighbors.fluid_pairs(x, nbrs, facts))
    xn = np.asarray(x)
    valid, j = pairs.valid, pairs.j
    cutoff = kernels.SUPPORT * facts.h
    for i in range(facts.n_fluid):
        r = np.linalg.norm(xn[i] - xn, axis=1)
        expected = set(np.flatnonzero((r > 0) & (r < cutoff)))
        ji = j[i][valid[i]]
        assert set(ji) == expected
        np.testing.assert_allclose(pairs.rij[i][valid[i]], xn[i] - xn[ji], atol=1e-15)
        np.testing.assert_allclose(
            pairs.w[i][valid[i]], kernels.w(r[ji], facts.h, 2), rtol=1e-10, atol=1e-12
        )
    # padded pairs carry zero weights
    assert np.all(pairs.w[~valid] == 0.0)
    assert np.all(pairs.gw[~valid] == 0.0)
    assert np.all(pairs.f[~valid] == 0.0)
    assert np.all(pairs.f[valid] < 0.0)  # F_ij < 0 (METHOD.md notation)


def test_update_after_a_small_move_does_not_rebuild(tank):
    scene, x, nbrs, _ = tank
    facts = scene.facts
    moved = x.at[: facts.n_fluid].add(0.2 * facts.skin)  # < skin / 2
    new = update(nbrs, neighbors.union_positions(moved, scene.boundary, facts))
    assert not bool(neighbors.overflowed(new))
    np.testing.assert_array_equal(new.reference_position, nbrs.reference_position)
    moved = x.at[: facts.n_fluid].add(0.6 * facts.skin)  # > skin / 2: rebuilt
    new = update(nbrs, neighbors.union_positions(moved, scene.boundary, facts))
    assert np.any(np.asarray(new.reference_position) != np.asarray(nbrs.reference_position))


def test_overflow_is_flagged_when_particles_are_packed(tank):
    scene, x, nbrs, _ = tank
    facts = scene.facts
    nf = facts.n_fluid
    # squeeze the fluid to half its spacing around its centre: many more neighbours
    xf = x[:nf]
    centre = jnp.mean(xf, axis=0)
    packed = x.at[:nf].set(centre + 0.5 * (xf - centre))
    new = update(nbrs, neighbors.union_positions(packed, scene.boundary, facts))
    assert bool(neighbors.overflowed(new))
    assert int(new.error.code) & partition.PartitionErrorCode.CELL_LIST_OVERFLOW  # cells too
    assert not bool(neighbors.overflowed(nbrs))
    # a fresh allocation fits again
    fresh = neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(packed, scene.boundary, facts)
    )
    assert not bool(neighbors.overflowed(fresh))
    assert fresh.idx.shape[1] > nbrs.idx.shape[1]


def test_capacity_multiplier_sets_the_buffer(tank):
    scene, x, nbrs, points = tank
    facts = scene.facts
    tight = neighbors.neighbor_fn(facts, capacity_multiplier=1.0).allocate(
        neighbors.union_positions(x, scene.boundary, facts)
    )
    counts = (np.asarray(tight.idx) < points.shape[0]).sum(axis=1)
    assert tight.idx.shape[1] == counts.max()  # exactly full
    assert nbrs.idx.shape[1] == int(counts.max() * 1.3)


def test_wrap_is_identity_in_free_space(tank):
    scene, x, _, _ = tank
    np.testing.assert_array_equal(neighbors.wrap(x + 10.0, scene.facts), x + 10.0)


@pytest.fixture(scope="module")
def periodic():
    scene = _periodic_scene()
    facts = scene.facts
    x = scene.particles.x
    nbrs = neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(x, scene.boundary, facts)
    )
    return scene, x, nbrs


def test_wrap_maps_into_the_periodic_box(periodic):
    scene, x, _ = periodic
    facts = scene.facts
    origin, box = np.asarray(facts.origin), np.asarray(facts.box)
    shifts = np.array([[1.0, -2.0], [-3.0, 0.0], [2.0, 7.0]]) * box
    for s in shifts:
        wrapped = np.asarray(neighbors.wrap(x + s, facts))
        assert np.all(wrapped >= origin) and np.all(wrapped < origin + box)
        np.testing.assert_allclose(wrapped, np.asarray(x), atol=1e-12)
    # a point just below the origin goes to the top of the box
    y = np.asarray(neighbors.wrap(jnp.asarray([origin - 1e-3]), facts))[0]
    np.testing.assert_allclose(y, origin + box - 1e-3, atol=1e-12)


def test_periodic_displacement_is_minimum_image(periodic):
    scene, _, _ = periodic
    facts = scene.facts
    disp = neighbors.displacement(facts)
    box = np.asarray(facts.box)
    rng = np.random.default_rng(3)
    a = rng.uniform(0, 1, (50, 2)) * box
    b = rng.uniform(0, 1, (50, 2)) * box
    got = np.asarray(jax.vmap(disp)(jnp.asarray(a), jnp.asarray(b)))
    np.testing.assert_allclose(got, min_image(a - b, facts), atol=1e-12)
    assert np.all(np.abs(got) <= box / 2 + 1e-12)
    # free space: plain difference
    free = neighbors.displacement(_tank_scene().facts)
    np.testing.assert_allclose(np.asarray(free(jnp.asarray(a[0]), jnp.asarray(b[0]))), a[0] - b[0])


def test_periodic_list_matches_brute_force_across_the_boundary(periodic):
    scene, x, nbrs = periodic
    facts = scene.facts
    assert facts.n_wall == 0
    points = np.asarray(neighbors.union_positions(x, scene.boundary, facts))
    n = facts.n_fluid
    cutoff = kernels.SUPPORT * facts.h + facts.skin
    expected = brute_force(points, range(n), np.arange(n), cutoff, facts)
    idx = np.asarray(nbrs.idx)
    for i in range(n):
        assert set(listed(idx, i, n)) - {i} == expected[i], f"row {i}"
    # every particle has the same (full) number of neighbours on the periodic lattice
    counts = {len(v) for v in expected.values()}
    assert len(counts) == 1
    pairs = jax.tree_util.tree_map(np.asarray, neighbors.fluid_pairs(x, nbrs, facts))
    nvalid = pairs.valid.sum(axis=1)
    assert np.all(nvalid == nvalid[0])
    # the corner particle sees its images across both edges: a pair r_ij ~ (d, d)
    corner = int(np.argmin(np.sum(np.asarray(x), axis=1)))
    rij = pairs.rij[corner][pairs.valid[corner]]
    assert np.any(np.all(rij > 0, axis=1)) and np.any(np.all(rij < 0, axis=1))


def jax_md_list(facts, points):
    """jax-md's own Dense builder over all the points, with the scene's row rules as its
    mask (fluid rows: fluid and boundary; marker rows: fluid; boundary rows: none)."""
    nf, npart = facts.n_fluid, facts.n_particles

    def mask(idx):
        rows = jnp.arange(idx.shape[0])[:, None]
        keep = jnp.where(rows < nf, idx < npart, (rows >= npart) & (idx < nf))
        return jnp.where(keep, idx, idx.shape[0])

    fns = partition.neighbor_list(
        neighbors.displacement(facts),
        np.asarray(facts.box),
        r_cutoff=kernels.SUPPORT * facts.h,
        dr_threshold=facts.skin,
        capacity_multiplier=1.3,
        custom_mask_function=mask,
        format=partition.NeighborListFormat.Dense,
    )
    return fns.allocate(points)


def assert_same_rows(a, b, n_all):
    for i in range(a.shape[0]):
        assert sorted(listed(a, i, n_all)) == sorted(listed(b, i, n_all)), f"row {i}"


@pytest.mark.parametrize(
    "make",
    [_tank_scene, lambda: _periodic_scene(n=16), lambda: _periodic_scene(n=8)],
    ids=["tank", "periodic-cells", "periodic-all-pairs"],
)
def test_same_rows_as_jax_md_builder_before_and_after_a_rebuild(make):
    scene = make()
    facts = scene.facts
    rng = np.random.default_rng(1)
    x = np.asarray(scene.particles.x).copy()
    x[: facts.n_fluid] += rng.uniform(-0.3, 0.3, x[: facts.n_fluid].shape) * D
    points = neighbors.union_positions(jnp.asarray(x), scene.boundary, facts)
    ours = neighbors.neighbor_fn(facts).allocate(points)
    ref = jax_md_list(facts, points)
    assert ours.idx.shape == ref.idx.shape  # the same width: int(1.3 x most neighbours)
    n_all = points.shape[0]
    assert_same_rows(np.asarray(ours.idx), np.asarray(ref.idx), n_all)
    x[: facts.n_fluid] += rng.uniform(-1.0, 1.0, x[: facts.n_fluid].shape) * facts.skin
    moved = neighbors.union_positions(jnp.asarray(x), scene.boundary, facts)
    rebuilt = update(ours, moved)
    assert not bool(neighbors.overflowed(rebuilt))
    np.testing.assert_array_equal(rebuilt.reference_position, moved)
    assert_same_rows(np.asarray(rebuilt.idx), np.asarray(update(ref, moved).idx), n_all)


def test_row_order_does_not_depend_on_the_capacities(tank):
    """A reallocated list (larger cells and rows) orders every row as before, so a run
    that reallocated sums its pairs in the same order as one that did not."""
    scene, x, nbrs, points = tank
    wide = neighbors.neighbor_fn(scene.facts, capacity_multiplier=2.0).allocate(
        neighbors.union_positions(x, scene.boundary, scene.facts)
    )
    assert wide.cell_list_capacity > nbrs.cell_list_capacity
    k = nbrs.idx.shape[1]
    assert wide.idx.shape[1] > k
    np.testing.assert_array_equal(np.asarray(wide.idx)[:, :k], np.asarray(nbrs.idx))
    assert np.all(np.asarray(wide.idx)[:, k:] == points.shape[0])
