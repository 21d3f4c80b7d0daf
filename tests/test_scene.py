"""Particle generation: counts, placement, wall normals/distances, facts and dtypes."""

import jax.numpy as jnp
import numpy as np
import pytest

from porisph_jax.config import ConfigError, parse_config
from porisph_jax.geometry import Polygon, Prism, Tank
from porisph_jax.scene import (
    box_lattice,
    build_scene,
    build_scene_with_notes,
    generate,
    scene_facts,
)
from porisph_jax.state import Scene

D = 0.01


def config(fluid, wall=(), dim=2, **sections):
    raw = {
        "scene": {"name": "test", "dim": dim, "dx": D, **sections.pop("scene", {})},
        "fluid": list(fluid),
        "wall": list(wall),
        **sections,
    }
    return parse_config(raw)


def box(lo, hi, **kw):
    return {"shape": "box", "min": list(lo), "max": list(hi), **kw}


def tank(lo, hi, **kw):
    return {"shape": "tank", "min": list(lo), "max": list(hi), **kw}


def split(scene):
    """numpy fluid x, wall x, normal, dist."""
    nf = scene.facts.n_fluid
    x = np.asarray(scene.particles.x)
    return (x[:nf], x[nf:], np.asarray(scene.boundary.normal), np.asarray(scene.boundary.dist))


@pytest.fixture(scope="module")
def hydrostatic():
    cfg = config(
        [box((0, 0), (1.0, 0.5))],
        [tank((0, 0), (1.0, 0.8))],
        physics={"nu": 1e-6},
        numerics={"skin": 0.5, "cg_maxiter": 77},
    )
    return cfg, *build_scene_with_notes(cfg)


def test_box_lattice_exact_count():
    pts, cell = box_lattice((0.0, 0.0), (1.0, 0.5), D)
    assert pts.shape == (5000, 2) and cell == pytest.approx(D**2)
    np.testing.assert_allclose(pts.min(0), [0.005, 0.005])
    np.testing.assert_allclose(pts.max(0), [0.995, 0.495])


def test_a_fluid_box_off_whole_cells_keeps_its_level_and_volume_beside_pores():
    """Water 0.025 m deep at d = 0.01 m (2.5 cells), half of it in a porous box: the open
    water is laid in 2 rows of 12.5 mm cells, the pores in 2 rows of 12.5 mm (their
    spacing 15.8 mm, fitted): both sides hold 0.025 m of water and their top rows lie
    half a cell below 0.025 m."""
    porous = [{"shape": "box", "min": [0.2, 0.0], "max": [0.4, 0.1], "eps0": 0.4, "d50": 0.01}]
    cfg = config([box((0, 0), (0.4, 0.025))], [tank((0, 0), (0.4, 0.2))], porous=porous)
    ps, notes = generate(cfg)  # the layout build_scene takes (no solver arrays needed)
    x, water = ps.x[: ps.n_fluid], ps.water[: ps.n_fluid]
    for side, eps in ((x[:, 0] < 0.2, 1.0), (x[:, 0] > 0.2, 0.4)):
        assert water[side].sum() == pytest.approx(eps * 0.2 * 0.025, rel=1e-12)
        np.testing.assert_allclose(np.unique(x[side, 1].round(9)), [0.00625, 0.01875])
    assert any("laid in [40, 2] cells of [0.01, 0.0125] m" in m for m in notes.messages)


def test_hydrostatic_counts(hydrostatic):
    cfg, scene, notes = hydrostatic
    assert isinstance(scene, Scene) and scene.name == "test"
    # U-shaped shell, 3 layers: two side walls 3 x 80 (0 < z < 0.8), the floor
    # 3 x 100 (0 < x < 1), and the two 3 x 3 corner blocks below the side walls
    assert scene.facts.n_fluid == 5000
    assert scene.facts.n_wall == 2 * 3 * 80 + 3 * 100 + 2 * 3 * 3 == 798
    assert notes.n_fluid_in_walls == 0 and notes.wall_per_object == (798,)
    kind = np.asarray(scene.kind)
    assert kind.dtype == np.int32
    np.testing.assert_array_equal(kind, [0] * 5000 + [1] * 798)  # fluid first, then walls


def test_hydrostatic_arrays(hydrostatic):
    cfg, scene, _ = hydrostatic
    p, n = scene.particles, 5798
    assert p.x.shape == (n, 2) and p.u.shape == (n, 2) and p.p.shape == (n,)
    assert p.x.dtype == jnp.float64 and scene.boundary.normal.dtype == jnp.float64
    np.testing.assert_allclose(p.mass, 1000.0 * D**2)
    assert float(jnp.abs(p.u).max()) == 0.0 and float(jnp.abs(p.p).max()) == 0.0
    assert float(p.t) == 0.0 and int(p.step) == 0 and p.step.dtype == jnp.int32
    np.testing.assert_array_equal(scene.boundary.slip, 0.0)  # no-slip by default
    pr = scene.params
    assert float(pr.dt) == 5e-4 and float(pr.rho) == 1000.0 and float(pr.nu) == 1e-6
    np.testing.assert_allclose(pr.gravity, [0.0, -9.81])
    assert float(pr.alpha_r) == 0.01 and float(pr.beta_n) == 0.015 and float(pr.cs) == 0.2


def test_hydrostatic_facts(hydrostatic):
    _, scene, _ = hydrostatic
    f = scene.facts
    assert (f.dim, f.n_thin, f.dx, f.cg_maxiter) == (2, 0, D, 77)
    assert f.skin == pytest.approx(0.5 * D) and not f.periodic and f.free_surface
    # particles span x in [-0.025, 1.025], z in [-0.025, 0.795]; margin 4 d
    np.testing.assert_allclose(f.origin, (-0.065, -0.065), atol=1e-12)
    np.testing.assert_allclose(f.box, (1.05 + 0.08, 0.82 + 0.08), atol=1e-12)
    assert all(type(v) is float for v in f.origin + f.box)
    hash(f)  # static argument


def test_no_fluid_in_walls(hydrostatic):
    _, scene, _ = hydrostatic
    xf, _, _, _ = split(scene)
    t = Tank((0.0, 0.0), (1.0, 0.8))
    assert not t.contains(xf, thickness=3 * D).any()
    assert t.distance(xf).min() >= 0.5 * D - 1e-12


def test_wall_markers_on_tank_surface(hydrostatic):
    _, scene, _ = hydrostatic
    _, xw, nw, dw = split(scene)
    np.testing.assert_allclose(np.linalg.norm(nw, axis=1), 1.0, rtol=1e-14)
    marker = xw + dw[:, None] * nw
    on_side = (np.isclose(marker[:, 0], 0.0) | np.isclose(marker[:, 0], 1.0)) & (
        (marker[:, 1] >= -1e-12) & (marker[:, 1] <= 0.8)
    )
    on_floor = (
        np.isclose(marker[:, 1], 0.0) & (marker[:, 0] >= -1e-12) & (marker[:, 0] <= 1 + 1e-12)
    )
    assert np.all(on_side | on_floor)
    # three layers: distances 0.5, 1.5, 2.5 d except in the corners (to the corner point)
    side = (xw[:, 0] < 0) & (xw[:, 1] > 0)
    np.testing.assert_allclose(np.sort(np.unique(np.round(dw[side] / D, 9))), [0.5, 1.5, 2.5])
    np.testing.assert_allclose(nw[side], np.tile([1.0, 0.0], (side.sum(), 1)))
    corner = (xw[:, 0] < 0) & (xw[:, 1] < 0)
    assert corner.sum() == 9
    k = np.argmin(np.abs(xw[:, 0] + 0.005) + np.abs(xw[:, 1] + 0.005))  # (-d/2, -d/2)
    np.testing.assert_allclose(nw[k], [2**-0.5, 2**-0.5])
    np.testing.assert_allclose(dw[k], D / 2**0.5)


def test_box_3d_counts():
    cfg = config(
        [box((0, 0, 0), (0.2, 0.1, 0.05), velocity=[0.1, 0.0, 0.0])],
        [tank((0, 0, 0), (0.2, 0.1, 0.1), condition="slip")],
        dim=3,
    )
    scene = build_scene(cfg)
    assert scene.facts.n_fluid == 20 * 10 * 5
    # the shell lattice: (20+6) x (10+6) x (10+3) minus the 20 x 10 x 10 inside
    assert scene.facts.n_wall == 26 * 16 * 13 - 20 * 10 * 10 == 3408
    np.testing.assert_allclose(scene.particles.mass, 1000.0 * D**3)
    np.testing.assert_allclose(scene.particles.u[:1000], np.tile([0.1, 0, 0], (1000, 1)))
    np.testing.assert_array_equal(scene.particles.u[1000:], 0.0)
    np.testing.assert_array_equal(scene.boundary.slip, 1.0)
    np.testing.assert_allclose(scene.params.gravity, [0.0, 0.0, -9.81])
    _, xw, nw, dw = split(scene)
    marker = xw + dw[:, None] * nw
    assert Tank((0, 0, 0), (0.2, 0.1, 0.1)).distance(marker).max() < 1e-12
    # the corner block below (x, y) = (0, 0): 27 particles with normals into the tank
    corner = np.all(xw < 0, axis=1)
    assert corner.sum() == 27 and np.all(nw[corner] > 0)


def test_polygon_fluid_and_wall():
    """Box water and a triangle of water over it, in a tank, around a caisson polygon."""
    caisson = [[0.6, 0.0], [0.8, 0.0], [0.8, 0.2], [0.6, 0.2]]
    triangle = [[0.0, 0.0], [0.4, 0.0], [0.0, 0.4]]
    cfg = config(
        [
            box((0, 0), (1.0, 0.3)),
            {"shape": "polygon", "vertices": triangle, "velocity": [0.1, 0.0]},
        ],
        [tank((0, 0), (1.0, 0.6)), {"shape": "polygon", "vertices": caisson, "condition": "slip"}],
    )
    scene, notes = build_scene_with_notes(cfg)
    # box: 100 x 30 = 3000, minus the 20 x 20 inside the caisson; the triangle lays 820
    # lattice points (i + j <= 39), of which those below z = 0.3 coincide with the box:
    # 10 + 9 + ... + 1 = 55 remain above it
    assert notes.n_fluid_candidates == 3000 + 820
    assert notes.n_fluid_in_walls == 400 and notes.n_fluid_merged == 820 - 55
    assert scene.facts.n_fluid == 2600 + 55
    # tank: 2 x 3 x 63 + 3 x 100; caisson: 20 x 20 minus its 14 x 14 core
    assert notes.wall_per_object == (2 * 3 * 63 + 3 * 100, 400 - 14 * 14)
    assert scene.facts.n_wall == 678 + 204
    xf, xw, nw, dw = split(scene)
    u = np.asarray(scene.particles.u)
    above = xf[:, 1] > 0.3
    assert above.sum() == 55 and np.all(u[:2655][above] == [0.1, 0.0])
    assert np.all(u[:2655][~above] == 0.0)  # merged points keep the box's velocity
    slip = np.asarray(scene.boundary.slip)
    assert slip.sum() == 204
    poly = Polygon(caisson)
    cw = slip == 1.0
    assert poly.contains(xw[cw]).all()
    marker = xw[cw] + dw[cw, None] * nw[cw]
    assert poly.distance(marker).max() < 1e-12
    assert not poly.contains(xf).any() and poly.distance(xf).min() >= 0.5 * D - 1e-12
    k = np.argmin(np.abs(xw[:, 0] - 0.605) + np.abs(xw[:, 1] - 0.105))
    np.testing.assert_allclose(nw[k], [-1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(dw[k], 0.005)


def test_overlapping_fluid_merged_and_wall_drop():
    cfg = config(
        [box((-0.01, 0), (0.5, 0.3)), box((0.2, 0), (0.7, 0.3))], [tank((0, 0), (1.0, 0.8))]
    )
    scene, notes = build_scene_with_notes(cfg)
    assert notes.n_fluid_in_walls == 1 * 30  # the column at x < 0 is in the wall (2 %)
    assert notes.fluid_lost_to_wall == ((30,), (0,))
    assert notes.n_fluid_merged == 30 * 30
    assert scene.facts.n_fluid == 50 * 30 + 50 * 30 - 30 * 30
    # ten columns (17 %) outside the tank: misplaced fluid, refused (checks.fluid_in_walls)
    bad = config([box((-0.1, 0), (0.5, 0.3))], [tank((0, 0), (1.0, 0.8))])
    with pytest.raises(ConfigError, match=r"fluid\[0\].*300 of its 1800 .*wall\[0\]"):
        build_scene(bad)


def test_overlapping_walls_deduplicated():
    """A box solid overlapping the tank's floor: shared lattice points are kept once."""
    cfg = config(
        [box((0, 0.1), (1.0, 0.3))], [tank((0, 0), (1.0, 0.8)), box((0.2, -0.02), (0.4, 0.05))]
    )
    scene, notes = build_scene_with_notes(cfg)
    _, xw, _, dw = split(scene)
    keys = np.round(xw / D - 0.5).astype(int)
    assert len(np.unique(keys, axis=0)) == len(keys)
    assert notes.n_wall_duplicates == 20 * 2  # z = -0.015, -0.005 rows under the box
    k = np.argmin(np.abs(xw[:, 0] - 0.305) + np.abs(xw[:, 1] + 0.005))
    assert dw[k] == pytest.approx(0.005)  # the tank's (smaller) distance wins


def test_a_box_face_through_a_particle_column_lays_none_on_it():
    """The caisson at d = 10 mm: its harbour face x = 0.185 runs through a particle
    column of the global lattice; that column (dist 0) is not laid, the next one is."""
    caisson = box((0.0, 0.43), (0.185, 0.625))
    cfg = config([box((0.3, 0.0), (0.5, 0.2))], [tank((0, 0), (1.0, 0.8)), caisson])
    _, xw, _, dw = split(build_scene(cfg))
    mine = (xw[:, 0] > 0.0) & (xw[:, 0] < 0.19) & (xw[:, 1] > 0.43) & (xw[:, 1] < 0.7)
    assert dw[mine].min() == pytest.approx(0.5 * D)
    np.testing.assert_allclose(np.unique(np.round(xw[mine, 0], 9)), (np.arange(18) + 0.5) * D)
    np.testing.assert_allclose(np.unique(np.round(xw[mine, 1], 9))[:3], [0.435, 0.445, 0.455])


def test_a_box_off_the_lattice_is_laid_from_its_lower_corner():
    """The caisson at d = 20 mm: its base z = 0.43 is off the global lattice (which
    would put a row on the base); its rows start half a spacing above the base, its
    columns half a spacing from its sea face, at the spacing d; two copies lay once."""
    d = 0.02
    caisson = box((0.0, 0.43), (0.185, 0.625))
    cfg = config(
        [box((0.3, 0.0), (0.5, 0.2))],
        [tank((0, 0), (1.0, 0.8)), caisson],
        scene={"dx": d},
    )
    scene, notes = build_scene_with_notes(cfg)
    _, xw, _, dw = split(scene)
    mine = (xw[:, 0] > 0.0) & (xw[:, 0] < 0.19) & (xw[:, 1] > 0.43) & (xw[:, 1] < 0.7)
    np.testing.assert_allclose(np.unique(np.round(xw[mine, 0], 9)), (np.arange(9) + 0.5) * d)
    zs = np.unique(np.round(xw[mine, 1], 9))
    np.testing.assert_allclose(zs, 0.43 + (np.arange(len(zs)) + 0.5) * d, atol=1e-12)
    assert dw[mine].min() > 0.25 * d
    twice = config(
        [box((0.3, 0.0), (0.5, 0.2))],
        [tank((0, 0), (1.0, 0.8)), caisson, caisson],
        scene={"dx": d},
    )
    scene2, notes2 = build_scene_with_notes(twice)
    assert scene2.facts.n_wall == scene.facts.n_wall
    assert notes2.n_wall_duplicates == notes.n_wall_duplicates + int(mine.sum())


def test_periodic_box():
    cfg = config(
        [box((0.1, 0.0), (0.3, 0.1), velocity=[1.0, 0.0])],
        domain={"min": [0.0, 0.0], "max": [0.2, 0.1]},
        numerics={"periodic": True, "free_surface": False},
    )
    scene, notes = build_scene_with_notes(cfg)
    f = scene.facts
    assert f.periodic and not f.free_surface and f.n_wall == 0
    assert f.origin == (0.0, 0.0) and f.box == pytest.approx((0.2, 0.1))
    assert f.n_fluid == 200 and notes.n_fluid_wrapped == 100 and not notes.messages
    x = np.asarray(scene.particles.x)
    assert x.min() >= 0.0 and np.all(x.max(0) < [0.2, 0.1])
    assert scene.boundary.normal.shape == (0, 2) and scene.boundary.dist.shape == (0,)
    bad = config(
        [box((0, 0), (0.2, 0.1))],
        domain={"min": [0, 0], "max": [0.205, 0.1]},
        numerics={"periodic": True},
    )
    with pytest.raises(ConfigError, match="whole number of dx"):
        build_scene(bad)


def test_float32_and_empty_fluid():
    cfg = config([box((0, 0), (0.1, 0.1))], scene={"dtype": "float32"})
    scene = build_scene(cfg)
    assert scene.particles.x.dtype == jnp.float32 and scene.params.dt.dtype == jnp.float32
    inside = config([box((-0.02, 0.1), (-0.01, 0.2))], [tank((0, 0), (1, 1))])
    with pytest.raises(ConfigError, match=r"fluid\[0\].*100 %.*wall\[0\]"):
        build_scene(inside)


def test_coarse_grid_of_the_preconditioner():
    # the scheme's coarse cells (scheme.coarse_cell): 8 d over the neighbour box of a
    # scene that spans at least four of them (ppe.with_coarse), none in a small one
    cfg = config([box((0, 0), (1.0, 0.5))], [tank((0, 0), (1.0, 0.6))])
    facts = build_scene(cfg).facts
    assert facts.coarse_cell == 8
    cell = 8 * facts.dx
    assert facts.coarse_shape == tuple(int(np.ceil(b / cell - 1e-9)) for b in facts.box)
    assert all(
        n * cell >= b > (n - 1) * cell for n, b in zip(facts.coarse_shape, facts.box, strict=True)
    )
    small = config([box((0, 0), (0.1, 0.1))], [tank((0, 0), (0.1, 0.12))])
    assert build_scene(small).facts.coarse_cell == 0


def test_wider_kernel_gets_deeper_walls():
    """A material of eps0 = 0.2 widens the kernel to hk = 1.9 d (scheme.h_over_d): the
    walls are ceil(2 x 1.9) = 4 layers deep, so that a fluid particle in a corner of the
    tank has a full support of fluid and wall particles (its kernel sum is the lattice
    sum of hk = 1.9 d)."""
    from porisph_jax import kernels

    material = {"shape": "box", "min": [0.0, 0.2], "max": [0.2, 0.3], "eps0": 0.2, "d50": 0.01}
    cfg = config([box((0, 0), (0.2, 0.1))], [tank((0, 0), (0.2, 0.3))], porous=[material])
    ps, _ = generate(cfg)  # the layout and facts build_scene takes
    facts = scene_facts(cfg, ps)
    assert facts.h == pytest.approx(0.019)
    xf, xw = ps.x[: ps.n_fluid], ps.x[ps.n_fluid :]
    assert xw[:, 0].min() == pytest.approx(-3.5 * D)  # layers at 0.5, 1.5, 2.5, 3.5 d
    corner = np.argmin(np.linalg.norm(xf, axis=1))
    r = np.linalg.norm(ps.x - xf[corner], axis=1)
    ksum = np.sum(kernels.w(r, facts.h, 2)) * D**2
    assert ksum == pytest.approx(kernels.lattice_sum(2, 1.9), rel=1e-12)
    assert facts.lattice_sum == kernels.lattice_sum(2, 1.9)


# ---------------------------------------------------------------------- prisms (3D)


def _by_position(x: np.ndarray) -> np.ndarray:
    """The order sorting points (n, D) by their lattice position (to 1e-6 d)."""
    return np.lexsort(np.rint(x / (1e-6 * D)).T[::-1])


def _rectangle(lo, hi, reverse=False):
    """The section (x, z) of the box lo..hi as prism vertices, and its span in y."""
    v = [[lo[0], lo[2]], [hi[0], lo[2]], [hi[0], hi[2]], [lo[0], hi[2]]]
    return {"vertices": v[::-1] if reverse else v, "span": [lo[1], hi[1]]}


def test_a_rectangle_prism_lays_the_particles_of_the_same_box():
    """In 3D, a caisson, a porous layer and the water as boxes, then as prisms of the
    same rectangles (vertices clockwise and counter-clockwise): the same fluid (positions
    and water volumes, in open water and in the pores), the same wall particles
    (positions, normals, dist) and the same porous markers."""
    caisson, layer = ((0.2, 0.04, 0.1), (0.34, 0.16, 0.22)), ((0.4, 0.0, 0.0), (0.6, 0.2, 0.1))
    water = ((0.0, 0.0, 0.0), (0.6, 0.2, 0.3))
    material = {"eps0": 0.4, "d50": 0.01}
    sets = []
    for as_prism in (False, True):

        def shape(lo, hi, reverse=False, as_prism=as_prism):
            if as_prism:
                return {"shape": "prism", **_rectangle(lo, hi, reverse)}
            return box(lo, hi)

        cfg = config(
            [shape(*water)],
            [tank((0, 0, 0), (0.6, 0.2, 0.4), condition="slip"), shape(*caisson, True)],
            dim=3,
            scene={"dx": 0.02},
            porous=[{**shape(*layer), **material}],
        )
        sets.append(generate(cfg)[0])
    a, b = sets
    for kind in (0, 1):
        ia, ib = _by_position(a.x[a.kind == kind]), _by_position(b.x[b.kind == kind])
        np.testing.assert_allclose(a.x[a.kind == kind][ia], b.x[b.kind == kind][ib], atol=1e-12)
        if kind == 0:
            np.testing.assert_allclose(
                a.water[: a.n_fluid][ia], b.water[: b.n_fluid][ib], rtol=1e-12
            )
    iw, jw = _by_position(a.x[a.kind == 1]), _by_position(b.x[b.kind == 1])
    np.testing.assert_array_equal(a.normal[iw], b.normal[jw])
    np.testing.assert_array_equal(a.dist[iw], b.dist[jw])
    np.testing.assert_allclose(
        a.porous_x[_by_position(a.porous_x)], b.porous_x[_by_position(b.porous_x)], atol=1e-12
    )
    assert a.n_fluid > 3000 and a.n_wall > 7000 and len(a.porous_x) > 10000


# a trapezoid (x, z) whose 1 : 2 slopes cut every lattice row in whole cells: its area
# 0.04 m^2 is 400 cells of d = 0.01 m (and 1600 of d / 2) exactly
TRAPEZOID = [[0.0, 0.0], [0.6, 0.0], [0.4, 0.1], [0.2, 0.1]]


def test_a_trapezoid_prism_of_water_holds_its_area_times_its_span():
    """The water of a prism is its 2D polygon's, row by row across the span: 400 points
    per y row, five rows over 0.05 m, 2000 d^3 = area x span."""
    span = [0.0, 0.05]
    prism, notes = build_scene_with_notes(
        config([{"shape": "prism", "vertices": TRAPEZOID, "span": span}], dim=3)
    )
    flat = build_scene(config([{"shape": "polygon", "vertices": TRAPEZOID}]))
    assert flat.facts.n_fluid == 400
    assert prism.facts.n_fluid == 5 * 400 == notes.n_fluid_candidates
    x = np.asarray(prism.particles.x)
    np.testing.assert_allclose(np.unique(x[:, 1].round(12)), [0.005, 0.015, 0.025, 0.035, 0.045])
    volume = float(np.sum(prism.particles.mass)) / 1000.0
    assert volume == pytest.approx(Polygon(TRAPEZOID).area * (span[1] - span[0]), rel=1e-12)
    np.testing.assert_allclose(x[x[:, 1] == 0.025][:, [0, 2]], np.asarray(flat.particles.x))


def test_a_prism_wall_has_exact_normals_on_its_slope():
    """A ramp (x, z) extruded across a 3D tank, its ends buried in the side walls: every
    ramp particle's marker lies on the prism's surface; those nearest the 1 : 2 slope
    have its normal (-1, 0, 2) / sqrt(5) and, along it, the distance to the plane; none
    points across the channel, and no water lies within d/2 of the ramp."""
    ramp = {"shape": "prism", "vertices": [[0.1, 0.0], [0.3, 0.0], [0.3, 0.1]]}
    cfg = config(
        [box((0, 0, 0), (0.4, 0.1, 0.2))],
        [tank((0, 0, 0), (0.4, 0.1, 0.3), condition="slip"), {**ramp, "span": [-0.03, 0.13]}],
        dim=3,
    )
    scene = build_scene(cfg)
    xf, xw, nw, dw = split(scene)
    own = np.asarray(scene.boundary.slip) == 0.0
    solid = Prism(Polygon(ramp["vertices"]), (-0.03, 0.13))
    marker = xw[own] + dw[own, None] * nw[own]
    assert own.sum() > 500 and solid.distance(marker).max() < 1e-12
    slope = np.array([-1.0, 0.0, 2.0]) / np.sqrt(5.0)
    plane = (xw[own] - [0.1, 0.0, 0.0]) @ slope  # signed distance to the slope's plane
    along = (np.abs(plane + dw[own]) < 1e-12) & (xw[own, 0] < 0.29) & (xw[own, 2] > 0.0)
    assert along.sum() > 100
    np.testing.assert_allclose(nw[own][along], np.tile(slope, (along.sum(), 1)), atol=1e-15)
    inside_channel = (xw[own, 1] > 0.0) & (xw[own, 1] < 0.1)
    assert np.all(nw[own][inside_channel, 1] == 0.0)
    assert not solid.contains(xf).any() and solid.distance(xf).min() >= 0.5 * D - 1e-12


def test_a_prism_of_water_across_a_span_off_whole_cells_keeps_its_faces_and_volume():
    """A span of 2.5 d is laid as a box's axis: 2 cells of 1.25 d across y (the section
    on the lattice), its volume exact, with a warning naming the cells."""
    span = [0.0, 0.025]
    scene, notes = build_scene_with_notes(
        config([{"shape": "prism", "vertices": TRAPEZOID, "span": span}], dim=3)
    )
    x = np.asarray(scene.particles.x)
    np.testing.assert_allclose(np.unique(x[:, 1].round(12)), [0.00625, 0.01875])
    assert scene.facts.n_fluid == 2 * 400
    volume = float(np.sum(scene.particles.mass)) / 1000.0
    assert volume == pytest.approx(Polygon(TRAPEZOID).area * 0.025, rel=1e-12)
    assert any("laid across y in 2 cells of 0.0125 m" in m for m in notes.messages)
