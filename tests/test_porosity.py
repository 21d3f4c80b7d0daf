"""Porosity from porous markers and the medium coefficients (``porosity``, METHOD.md §1-2).

The porosity field is exactly 1 in open water and eps0 deep inside a material, also
next to a wall; Du Plessis' closure is finite (values and gradients) at eps = 1; the
semi-implicit drag stays stable where the thesis' explicit update diverges; several
materials and the alpha/beta overrides reach the coefficients.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from porisph_jax import config, geometry, porosity
from porisph_jax.cases.forchheimer_column import coefficients as reference_coefficients
from porisph_jax.scene import build_scene, generate
from porisph_jax.step import scene_medium

D = 0.01


def _config(porous, *, width=0.2, height=0.3, fluid_top=0.3, walls=True, extra=None):
    raw = {
        "scene": {"dim": 2, "dx": D, "dt": 5e-4},
        "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [width, fluid_top]}],
        "porous": porous,
    }
    if walls:
        raw["wall"] = [{"shape": "tank", "min": [0.0, 0.0], "max": [width, height]}]
    raw.update(extra or {})
    return config.parse_config(raw)


def _scene(porous, **kw):
    return build_scene(_config(porous, **kw))


def _medium(scene):
    return scene_medium(scene.particles.x, scene.boundary, scene.params, scene.facts)


def _support(scene) -> float:
    """The kernel support 2 hk of a scene [m] (hk widened for a low eps0, ``scheme``)."""
    return 2.0 * scene.facts.h


@pytest.fixture(scope="module")
def layered():
    """A tank, water 0.3 m deep, porous material (eps0 = 0.4) on the floor up to 0.15 m."""
    mat = {"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.15], "eps0": 0.4, "d50": 0.01}
    scene = _scene([mat])
    return scene, _medium(scene)


def test_porosity_is_one_in_open_water_and_eps0_deep_inside(layered):
    scene, medium = layered
    x = np.asarray(scene.particles.x[: scene.facts.n_fluid])
    eps = np.asarray(medium.eps)
    z = x[:, 1]
    support = _support(scene)
    open_water = z > 0.15 + support
    deep = z < 0.15 - support
    assert open_water.sum() > 100 and deep.sum() > 50
    assert np.all(eps[open_water] == 1.0)
    np.testing.assert_allclose(eps[deep], 0.4, atol=2e-3)
    # the transition is monotone in height and stays within [eps0, 1]
    assert eps.min() >= 0.4 - 1e-12 and eps.max() <= 1.0


def test_material_fraction_is_one_inside_a_half_at_the_surface_and_zero_outside(layered):
    # chi = sum_p V_p W_ip / (s0 - Sw): the marker-volume share of the support, with
    # the wall normalisation, so it is 1 next to the floor and the side walls as well
    scene, _ = layered
    facts = scene.facts
    x = scene.particles.x
    chi = np.asarray(porosity.material_fraction(x[: facts.n_fluid], scene.boundary.porous, facts))
    z = np.asarray(x[: facts.n_fluid, 1])
    support = _support(scene)
    deep, above = z < 0.15 - support, z > 0.15 + support
    np.testing.assert_allclose(chi[deep], 1.0, atol=5e-3)
    assert np.all(chi[above] == 0.0)
    # the first fluid row on either side of the surface: chi straddles 1/2
    assert np.all(chi[(z < 0.15) & (z > 0.15 - 0.5 * D / 0.4**0.5)] > 0.5)
    assert np.all(chi[(z > 0.15) & (z < 0.15 + 0.5 * D)] < 0.5)


def test_porosity_next_to_a_wall_is_eps0(layered):
    # the 1 - Sw normalisation (§2): particles within a support of the side walls and of
    # the floor, deep inside the material, still get eps0
    scene, medium = layered
    x = np.asarray(scene.particles.x[: scene.facts.n_fluid])
    eps = np.asarray(medium.eps)
    support = _support(scene)
    near_wall = (x[:, 1] < 0.15 - support) & (
        (x[:, 0] < support) | (x[:, 0] > 0.2 - support) | (x[:, 1] < support)
    )
    assert near_wall.sum() > 20
    np.testing.assert_allclose(eps[near_wall], 0.4, atol=3e-3)


def test_without_the_wall_normalisation_the_wall_layer_would_be_wrong(layered):
    # what the 1 - Sw term is for: with Sw dropped, the first particles at the floor
    # would get a porosity far above eps0 (guards against losing the normalisation)
    scene, _ = layered
    facts = scene.facts
    x = scene.particles.x
    sums = porosity.marker_sums(
        x[: facts.n_fluid], scene.boundary.porous, scene.params.materials, facts
    )
    eps_no_wall = 1.0 - np.asarray(sums[:, 0]) / 0.99976
    z = np.asarray(x[: facts.n_fluid, 1])
    first_layer = z < D
    assert np.all(eps_no_wall[first_layer] > 0.45)


def test_fluid_inside_a_material_is_laid_at_the_porous_spacing(layered):
    scene, _ = layered
    nf = scene.facts.n_fluid
    x = np.asarray(scene.particles.x[:nf])
    mass = np.asarray(scene.particles.mass[:nf])
    inside = x[:, 1] < 0.15
    # spacing d / sqrt(eps0): 0.15 / (0.01 / sqrt(0.4)) = 9.49 -> 9 rows, 0.2 -> 13 cols
    assert inside.sum() == 9 * 13
    np.testing.assert_allclose(mass[inside], 1000.0 * 0.4 * (0.2 / 13) * (0.15 / 9))
    np.testing.assert_allclose(mass[~inside], 1000.0 * D**2)


def test_fluid_in_a_polygon_material_fills_its_height_in_whole_rows():
    """A mound (polygon) under water: the rows fill its height exactly (the crest half a
    row above the top row, as under a caisson base), the columns keep the porous spacing
    from its lower bound, and each particle carries the water of its cell."""
    mound = {
        "shape": "polygon",
        "vertices": [[0.0, 0.0], [0.2, 0.0], [0.15, 0.13], [0.05, 0.13]],
        "eps0": 0.5,
        "d50": 0.01,
    }
    cfg = _config([mound])
    ps, _ = generate(cfg)  # the layout build_scene takes
    x, mass = ps.x[: ps.n_fluid], cfg.physics.rho * ps.water[: ps.n_fluid]
    inside = geometry.Polygon(mound["vertices"]).contains(x)
    s = D / np.sqrt(0.5)  # 14.1 mm: 0.13 / s = 9.19 -> 9 rows of 0.13 / 9
    rows = np.unique(np.round(x[inside, 1], 12))
    np.testing.assert_allclose(rows, (np.arange(9) + 0.5) * 0.13 / 9, atol=1e-12)
    cols = np.unique(np.round(x[inside, 0], 12))
    np.testing.assert_allclose(np.diff(cols), s, rtol=1e-9)
    np.testing.assert_allclose(cols[0] % s, 0.5 * s, rtol=1e-9)
    np.testing.assert_allclose(mass[inside], 1000.0 * 0.5 * s * 0.13 / 9, rtol=1e-12)


def test_du_plessis_is_finite_with_finite_gradients_at_eps_one(layered):
    alpha, beta = porosity.du_plessis(jnp.array([0.4, 0.999999, 1.0]))
    assert np.all(np.isfinite(alpha)) and np.all(np.isfinite(beta))
    assert float(alpha[2]) == 0.0 and float(beta[2]) == 0.0

    params = layered[0].params  # any params with nu, cm
    sums = jnp.array([[1.0, 0.01, 0.0, 1.0, 0.0, 1.0]])

    def a_of(eps):
        return porosity.coefficients(eps[None], sums, params).a[0]

    for eps in (0.4, 1.0 - 1e-7, 1.0):
        g = jax.grad(a_of)(jnp.array(eps))
        assert np.isfinite(float(g)), eps


_MAT = {"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.1], "eps0": 0.4, "d50": 0.01}


def test_coefficients_match_the_formulas_of_method_1(layered):
    params = layered[0].params  # nu = 1e-6, cm = 0.34
    for eps, d50 in ((0.4, 0.01), (0.5, 0.0031), (0.35, 1e-4)):
        sums = jnp.array([[2.0, 2.0 * d50, 0.0, 2.0, 0.0, 2.0]])  # weight 2, closure
        m = porosity.coefficients(jnp.array([eps]), sums, params)
        cr, a, b = reference_coefficients(eps, d50, 1e-6, 0.34)
        np.testing.assert_allclose([m.cr[0], m.a[0], m.b[0]], [cr, a, b], rtol=1e-12)


def test_constant_and_factor_overrides_and_two_materials():
    lower = dict(_MAT, max=[0.2, 0.12], alpha=500.0, beta_factor=2.0)
    upper = dict(_MAT, min=[0.0, 0.12], max=[0.2, 0.3], eps0=0.5, d50=0.003)
    scene = _scene([lower, upper], height=0.32)
    medium = _medium(scene)
    x = np.asarray(scene.particles.x[: scene.facts.n_fluid])
    z = x[:, 1]
    support = _support(scene)
    deep_lower = z < 0.12 - support
    deep_upper = (z > 0.12 + support) & (z < 0.3 - support)
    assert deep_lower.sum() > 10 and deep_upper.sum() > 10
    _, a1, b1 = reference_coefficients(0.4, 0.01, 1e-6, 0.34)
    alpha_dp1, _ = porosity.du_plessis(jnp.array(0.4))
    a1_const = a1 * 500.0 / float(alpha_dp1)  # the constant alpha replaces Du Plessis'
    np.testing.assert_allclose(np.asarray(medium.a)[deep_lower], a1_const, rtol=1e-2)
    np.testing.assert_allclose(np.asarray(medium.b)[deep_lower], 2.0 * b1, rtol=1e-2)
    _, a2, b2 = reference_coefficients(0.5, 0.003, 1e-6, 0.34)
    np.testing.assert_allclose(np.asarray(medium.a)[deep_upper], a2, rtol=1e-2)
    np.testing.assert_allclose(np.asarray(medium.b)[deep_upper], b2, rtol=1e-2)
    np.testing.assert_allclose(np.asarray(medium.eps)[deep_upper], 0.5, atol=2e-3)


def _iterate(update, n=200):
    """Drag updates of one fluid particle with the stiff coefficients (fine sand)."""
    eps, dt = 0.35, 5e-4
    cr, a, b = reference_coefficients(eps, 1e-4, 1e-6, 0.34)
    u = jnp.zeros((1, 2))
    accel = jnp.array([[0.0, -9.81]])
    scale = jnp.array([eps * dt / cr])
    for _ in range(n):
        u = update(u, accel, scale, jnp.array([a]), jnp.array([b]))
    return float(-u[0, 1]), 9.81 / a


def test_explicit_drag_blows_up_on_fine_sand_and_the_implicit_one_does_not():
    u_explicit, darcy = _iterate(porosity.explicit_drag_update, n=20)
    assert not np.isfinite(u_explicit) or abs(u_explicit) > 1e6 * darcy
    u_implicit, darcy = _iterate(porosity.implicit_drag_update)
    assert abs(u_implicit - darcy) / darcy < 1e-3


def test_stiff_periodic_column_runs_stable_at_the_darcy_limit():
    # the whole step (PPE, zero-mean singular solve) on the stiff fine sand of
    # forchheimer_column, small box: the explicit drag update would blow up here
    from porisph_jax import simulate

    box = {"min": [0.0, 0.0], "max": [0.1, 0.1]}
    raw = {
        "scene": {"dim": 2, "dx": D, "dt": 5e-4, "t_end": 0.02},
        "physics": {"turbulence": False},
        "numerics": {"periodic": True, "free_surface": False},
        "domain": box,
        "fluid": [dict(shape="box", **box)],
        "porous": [dict(shape="box", eps0=0.35, d50=1e-4, **box)],
    }
    scene = build_scene(config.parse_config(raw))
    result = simulate.run(scene, 0.02, chunk_steps=20)
    u = -np.asarray(result.particles.u[: scene.facts.n_fluid, 1])
    _, a, _ = reference_coefficients(0.35, 1e-4, 1e-6, 0.34)
    np.testing.assert_allclose(u, 9.81 / a, rtol=1e-2)


def test_darcy_forchheimer_coefficients_give_openfoams_drag(layered):
    """alpha, beta from OpenFOAM's d, f reproduce its source -(nu d + |U| f / 2) U."""
    params = layered[0].params
    nu = float(params.nu)
    for eps0, d50, d, f in ((0.4, 0.01, 2.0e6, 800.0), (0.498, 0.0031, 3.5e7, 4.0e3)):
        alpha, beta = porosity.from_darcy_forchheimer(d, f, eps0, d50)
        sums = jnp.array([[1.0, d50, alpha, 0.0, beta, 0.0]])  # constants, no closure
        m = porosity.coefficients(jnp.array([eps0]), sums, params)
        for u in (1e-4, 0.01, 0.3):
            ours = float(m.a[0]) * u + float(m.b[0]) * u * u
            openfoam = (nu * d + u * f / 2.0) * u
            assert ours == pytest.approx(openfoam, rel=1e-12)
        back = porosity.to_darcy_forchheimer(alpha, beta, eps0, d50)
        np.testing.assert_allclose(back, (d, f), rtol=1e-12)


def test_ergun_in_openfoam_form_is_alpha_150_beta_1_75():
    """Ergun's law, dp/L = 150 mu (1-e)^2 U / (e^3 D^2) + 1.75 rho (1-e) U^2 / (e^3 D),
    written as OpenFOAM's d = 150 (1-e)^2 / (e^3 D^2), f = 3.5 (1-e) / (e^3 D)."""
    eps0, d50 = 0.45, 0.02
    d = 150.0 * (1 - eps0) ** 2 / (eps0**3 * d50**2)
    f = 3.5 * (1 - eps0) / (eps0**3 * d50)
    assert porosity.from_darcy_forchheimer(d, f, eps0, d50) == pytest.approx((150.0, 1.75))


@pytest.mark.parametrize("eps0", [0.5, 0.4])  # hk = 1.2 d, and widened to 1.4 d
def test_porosity_deep_inside_is_eps0_at_the_scenes_kernel_width(eps0):
    """Normalised by the markers' own lattice sum (``porosity.marker_s0``), not the fluid
    lattice's (1.00208 against 1.00005 at 1.4 d: eps would read 0.40124)."""
    mat = {"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.15], "eps0": eps0, "d50": 0.01}
    scene = _scene([mat])
    eps = np.asarray(_medium(scene).eps)
    x = np.asarray(scene.particles.x[: scene.facts.n_fluid])
    s = _support(scene)
    inner = (x[:, 0] > s) & (x[:, 0] < 0.2 - s) & (x[:, 1] > s) & (x[:, 1] < 0.15 - s)
    assert inner.sum() > 20
    np.testing.assert_allclose(eps[inner], eps0, atol=3e-4 * (1.0 - eps0))  # the ripple


@pytest.mark.integration
def test_a_porous_prism_in_3d_fills_its_volume_and_reads_eps0_inside():
    """A trapezoidal mound (x, z) extruded across a 3D channel (d = 0.02 m), its 1 : 2
    slopes cutting the marker lattice (d / 2) in whole cells: 400 markers per y row, ten
    rows, area x span exactly; the pore water in rows fitted to the span, holding eps0
    of the mound's volume to the lattice's resolution; porosity eps0 deep inside, 1 in
    the open water, next to the side walls too."""
    d, eps0, span = 0.02, 0.5, (0.0, 0.1)
    vertices = [[0.0, 0.0], [0.6, 0.0], [0.4, 0.1], [0.2, 0.1]]
    mound = {"shape": "prism", "vertices": vertices, "span": list(span), "eps0": eps0, "d50": 0.01}
    raw = {
        "scene": {"dim": 3, "dx": d, "dt": 5e-4},
        "fluid": [{"shape": "box", "min": [0.0, 0.0, 0.0], "max": [0.6, 0.1, 0.2]}],
        "wall": [{"shape": "tank", "min": [0.0, 0.0, 0.0], "max": [0.6, 0.1, 0.3]}],
        "porous": [mound],
    }
    scene = build_scene(config.parse_config(raw))
    solid = geometry.Prism(geometry.Polygon(vertices), span)
    markers = scene.boundary.porous
    own = np.asarray(markers.wall) == 0.0
    assert own.sum() == 400 * 10
    vol = np.asarray(markers.vol)
    assert float(np.sum(vol[own])) == pytest.approx(solid.volume, rel=1e-12)
    assert solid.contains(np.asarray(markers.x)[own]).all()

    nf = scene.facts.n_fluid
    x = np.asarray(scene.particles.x[:nf])
    water = np.asarray(scene.particles.mass[:nf]) / 1000.0
    pores = solid.contains(x)
    # spacing d / eps0^(1/3) = 25.2 mm: 0.1 m / 25.2 mm = 3.97 -> 4 rows across the span
    np.testing.assert_allclose(np.unique(x[pores, 1].round(12)), (np.arange(4) + 0.5) * 0.025)
    assert float(np.sum(water[pores])) == pytest.approx(eps0 * solid.volume, rel=0.02)

    eps = np.asarray(_medium(scene).eps)
    support = _support(scene)
    # depth below the mound's slopes and crest (its floor and ends are walls)
    v = np.asarray(vertices)
    top = geometry.closest_point_on_segments(x[:, [0, 2]], v[1:], np.roll(v, -1, axis=0)[1:])[0]
    depth = np.linalg.norm(top - x[:, [0, 2]], axis=1)
    deep = pores & (depth > support)
    far = ~pores & (depth > support)
    assert deep.sum() > 10 and far.sum() > 100
    np.testing.assert_allclose(eps[deep], eps0, atol=1e-3)
    np.testing.assert_allclose(eps[far], 1.0)
