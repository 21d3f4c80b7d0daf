"""SPH probes of the piping check (porisph_jax.gauges): exact for linear head fields."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from porisph_jax import gauges, neighbors, operators
from porisph_jax.config import parse_config
from porisph_jax.scene import build_scene
from porisph_jax.state import ThinWalls

RHO, G = 1000.0, 9.81


def test_piezometric_head_of_hydrostatic_pressure_is_the_level():
    z = np.linspace(0.0, 0.3, 7)
    p = RHO * G * (0.3 - z)
    assert np.allclose(gauges.piezometric_head(p, z, RHO, G, 0.1), 0.2)


def _lattice(n=20, d=0.01):
    xs = (np.arange(n) + 0.5) * d
    return np.stack(np.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2), d


def test_gauge_heads_interpolate_a_linear_head_inside_a_lattice():
    x, d = _lattice()
    head = 0.3 + 0.05 * x[:, 0] - 0.02 * x[:, 1]
    pts = np.array([[0.1, 0.1], [0.105, 0.1], [0.1, 0.095]])  # nodes and cell faces
    vol = np.full(len(x), d * d)
    got = gauges.gauge_heads(
        jnp.asarray(pts), jnp.asarray(x), jnp.asarray(head), jnp.asarray(vol), 1.2 * d, 2
    )
    want = 0.3 + 0.05 * pts[:, 0] - 0.02 * pts[:, 1]
    assert np.allclose(np.asarray(got), want, atol=1e-12)


def test_gauge_heads_do_not_see_through_a_thin_wall():
    x, d = _lattice()
    head = np.where(x[:, 0] < 0.1, 0.5, 0.2)  # a sheet pile at x = 0.1 separates two heads
    walls = ThinWalls(
        origin=jnp.asarray([[0.1, 0.0]]),
        edges=jnp.asarray([[[0.0, 0.2]]]),
        normal=jnp.asarray([[1.0, 0.0]]),
        owner=jnp.zeros(1, jnp.int32),
    )
    pts = jnp.asarray([[0.095, 0.1], [0.105, 0.1]])
    vol = jnp.full(len(x), d * d)
    got = gauges.gauge_heads(pts, jnp.asarray(x), jnp.asarray(head), vol, 1.2 * d, 2, walls)
    assert np.allclose(np.asarray(got), [0.5, 0.2], atol=1e-12)
    blind = gauges.gauge_heads(pts, jnp.asarray(x), jnp.asarray(head), vol, 1.2 * d, 2)
    assert not np.allclose(np.asarray(blind), [0.5, 0.2], atol=1e-3)  # the wall matters


PORE = {
    "scene": {"name": "pore", "dx": 0.02, "dt": 5e-4, "t_end": 1.0, "dtype": "float64"},
    "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.3]}],
    "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.4, 0.4], "condition": "slip"}],
    "porous": [{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.16], "eps0": 0.5, "d50": 0.01}],
}


def test_marker_gradient_and_head_are_exact_for_a_linear_head():
    """Every particle (fluid and wall) given P = rho g (phi - z): the renormalised
    gradient is exact for linear phi, and the Shepard mean of a constant vector is that
    vector, so every marker with fluid in its support gets grad phi to round-off."""
    jax.config.update("jax_enable_x64", True)
    scene = build_scene(parse_config(PORE))
    x = np.asarray(scene.particles.x)
    slope = np.array([0.07, -0.03])
    phi = 0.4 + x @ slope
    part = scene.particles.set(p=jnp.asarray(RHO * G * (phi - x[:, 1])))
    probe = gauges.make_probe(scene, [[0.2, 0.1]], datum=0.1)
    facts = scene.facts
    nbrs = neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(part.x, scene.boundary, facts)
    )
    out = jax.tree_util.tree_map(np.asarray, probe(part, nbrs))
    porous = np.asarray(scene.boundary.porous.wall) == 0.0  # not the wall markers
    seen = porous & (np.abs(out["head"]) > 0)  # markers with fluid in their support
    assert seen.sum() > 0.99 * porous.sum()
    assert np.allclose(out["gradient"][seen], slope, atol=1e-9)
    px = np.asarray(scene.boundary.porous.x)[seen]
    # the Shepard mean of a linear head at a marker: exact up to the offset of the
    # fluid centroid (O(d) near walls and at the material's top)
    assert np.abs(out["head"][seen] - (px @ slope + 0.3)).max() < 0.05 * 0.02
    # a gauge between lattice points: the same centroid offset, at most |grad phi| d / 2
    bound = np.linalg.norm(slope) * 0.01
    assert out["gauges"][0] == pytest.approx(0.3 + np.array([0.2, 0.1]) @ slope, abs=bound)


PORE_3D = {  # PORE across a channel 0.1 m wide
    "scene": {**PORE["scene"], "name": "pore3", "dim": 3},
    "fluid": [{"shape": "box", "min": [0.0, 0.0, 0.0], "max": [0.4, 0.1, 0.3]}],
    "wall": [
        {"shape": "tank", "min": [0.0, 0.0, 0.0], "max": [0.4, 0.1, 0.4], "condition": "slip"}
    ],
    "porous": [{**PORE["porous"][0], "min": [0.0, 0.0, 0.0], "max": [0.4, 0.1, 0.16]}],
}


def test_marker_gradient_is_exact_for_a_linear_head_in_3d():
    """PORE across a 0.1 m channel, every particle given P = rho g (phi - z) with phi
    linear in x, y and z: every marker (the side walls' too) gets the three components
    of grad phi to round-off, so |i| is the 3D norm of grad phi."""
    jax.config.update("jax_enable_x64", True)
    scene = build_scene(parse_config(PORE_3D))
    x = np.asarray(scene.particles.x)
    slope = np.array([0.07, 0.02, -0.03])
    phi = 0.4 + x @ slope
    part = scene.particles.set(p=jnp.asarray(RHO * G * (phi - x[:, -1])))
    point = np.array([0.2, 0.05, 0.1])
    probe = gauges.make_probe(scene, [point], datum=0.1)
    facts = scene.facts
    nbrs = neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(part.x, scene.boundary, facts)
    )
    out = jax.tree_util.tree_map(np.asarray, probe(part, nbrs))
    porous = np.asarray(scene.boundary.porous.wall) == 0.0
    seen = porous & (np.abs(out["head"]) > 0)
    assert seen.sum() == porous.sum() and out["gradient"].shape[1] == 3
    assert np.allclose(out["gradient"][seen], slope, atol=1e-9)
    # the Shepard heads: exact up to the fluid centroid's offset, below |grad phi| d
    px = np.asarray(scene.boundary.porous.x)[seen]
    bound = np.linalg.norm(slope) * 0.02
    assert np.abs(out["head"][seen] - (px @ slope + 0.3)).max() < bound
    assert out["gauges"][0] == pytest.approx(0.3 + point @ slope, abs=bound)


def test_marker_gradient_is_one_sided_at_the_material_surface():
    """A head linear in the material (z < 0.16) and with another slope in the open water
    above it, continuous at the surface (the seepage head under still water): every
    marker, those within a support of the surface too, gets the material's gradient to
    round-off. The two-sided estimate (all fluid neighbours) mixes the slopes there."""
    jax.config.update("jax_enable_x64", True)
    scene = build_scene(parse_config(PORE))
    facts = scene.facts
    x = np.asarray(scene.particles.x)
    slope, above = np.array([0.07, -0.03]), np.array([0.07, 0.0])
    top = 0.16
    phi = 0.4 + np.where(x[:, 1] < top, x @ slope, x @ above + top * (slope - above)[1])
    part = scene.particles.set(p=jnp.asarray(RHO * G * (phi - x[:, 1])))
    nbrs = neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(part.x, scene.boundary, facts)
    )
    out = jax.tree_util.tree_map(
        np.asarray, gauges.make_probe(scene, [[0.2, 0.1]], 0.1)(part, nbrs)
    )
    porous = np.asarray(scene.boundary.porous.wall) == 0.0
    px = np.asarray(scene.boundary.porous.x)
    seen = porous & (np.abs(out["head"]) > 0)
    near = seen & (px[:, 1] > top - 2.4 * facts.h)  # markers whose support holds open water
    assert seen.sum() > 0.99 * porous.sum() and near.sum() > 20
    assert np.allclose(out["gradient"][seen], slope, atol=1e-9)
    # the two-sided particle gradient below the surface: off by a share of the jump
    pairs = neighbors.fluid_pairs(part.x, nbrs, facts, scene.boundary)
    nf = facts.n_fluid
    vol = np.asarray(part.mass) / RHO  # volumes: the share of the jump is what matters
    vol[:nf] /= np.where(x[:nf, 1] < top, 0.5, 1.0)
    head = jnp.asarray(phi)
    two_sided = np.asarray(
        operators.gradient_renormalised(head[:nf], head, jnp.asarray(vol), pairs)
    )
    rows = (x[:nf, 1] < top) & (x[:nf, 1] > top - facts.h)
    assert rows.sum() > 5
    assert np.abs(two_sided[rows, 1] - slope[1]).min() > 0.005


def test_the_window_spread_is_the_standard_deviation_over_the_window():
    """Recorder.window_spread: the standard deviation of each gauge over t >= average_from
    (a head oscillating by +-a has spread a; a steady one 0); samples before it are left
    out."""
    jax.config.update("jax_enable_x64", True)
    rec = gauges.Recorder(build_scene(parse_config(PORE)), ((0.2, 0.1), (0.1, 0.1)), 0.1, 0.5)
    t = np.linspace(0.0, 1.0, 21)
    rec.times = list(t)
    a = 0.03
    rec.gauges = [
        np.array([0.2 + (a if k % 2 else -a), 0.1 if ti >= 0.5 else 9.0]) for k, ti in enumerate(t)
    ]
    spread = rec.window_spread()
    n = int(np.sum(t >= 0.5))  # 11 samples, alternating: 6 of one sign, 5 of the other
    expected = a * np.sqrt(1.0 - (1.0 / n) ** 2)
    np.testing.assert_allclose(spread, [expected, 0.0], atol=1e-12)


def test_point_probe_reads_the_hydrostatic_pressure_beside_walls_and_in_the_pores():
    """Every particle given P = rho g (H - z): the probes read rho g (H - z_probe) to
    round-off (the head is uniform, so its Shepard mean is exact also where the support
    is cut by the floor, a wall or the surface), no velocity, and the porosity of where
    they stand: 1 in open water, about eps0 = 0.5 amid the material."""
    jax.config.update("jax_enable_x64", True)
    scene = build_scene(parse_config(PORE))
    x = np.asarray(scene.particles.x)
    level = 0.3
    part = scene.particles.set(p=jnp.asarray(RHO * G * (level - x[:, 1])))
    points = np.array([[0.2, 0.25], [0.2, 0.08], [0.005, 0.005], [0.39, 0.29]])
    out = jax.tree_util.tree_map(np.asarray, gauges.make_point_probe(scene, points)(part))
    assert np.allclose(out["head"], level, atol=1e-12)
    assert np.allclose(out["pressure"], RHO * G * (level - points[:, 1]), atol=1e-8)
    assert np.allclose(out["velocity"], 0.0) and out["velocity"].shape == (4, 2)
    assert out["porosity"][0] == pytest.approx(1.0, abs=1e-9)
    assert out["porosity"][1] == pytest.approx(0.5, abs=0.02)
    outside = gauges.make_point_probe(scene, [[0.2, 0.39]])(part)  # 3 d above the water
    assert np.isnan(np.asarray(outside["head"])).all()
