"""Free-surface detection (METHOD.md §7) on still blocks of water, 2D and 3D.

A still block in a tank (walls at the sides and below) has exactly its top layer on the
free surface, whether the tank wall ends at the water level or rises above it; a
free-standing block (no walls at all) has exactly its outer ring, corners included.
"""

import dataclasses
import functools

import jax
import numpy as np
import pytest

from porisph_jax import config, free_surface, neighbors, operators, step
from porisph_jax.scene import build_scene

D = 0.01


def _build(dim, fluid_hi, tank_hi=None):
    raw = {
        "scene": {"name": "surface", "dim": dim, "dx": D},
        "fluid": [{"shape": "box", "min": [0.0] * dim, "max": list(fluid_hi)}],
    }
    if tank_hi is not None:
        raw["wall"] = [{"shape": "tank", "min": [0.0] * dim, "max": list(tank_hi)}]
    return build_scene(config.parse_config(raw))


@functools.partial(jax.jit, static_argnums=2)
def _detect(x, nbrs, facts, mass, boundary, params):
    """The flags, lambda and normals as the step computes them: the scene's own medium
    (eps = 1 without porous media) and wall data."""
    pairs = neighbors.fluid_pairs(x, nbrs, facts, boundary)
    medium = step.scene_medium(x, boundary, params, facts)
    _, vol = step.volumes(mass, medium.eps, params.rho, facts)
    lmat = operators.correction_matrix(vol, pairs)
    lam = free_surface.smallest_eigenvalue(lmat)
    normal = free_surface.outward_normal(lmat, vol, pairs, lam)
    return free_surface.detect(vol, pairs, medium.eps, facts, None, boundary), lam, normal


@functools.cache
def detect_case(dim, fluid_hi, tank_hi=None):
    """(surface flags, lambda, fluid positions, normals) of a block, numpy (cached)."""
    return detect(_build(dim, fluid_hi, tank_hi))


def detect(scene):
    """(surface flags, lambda, fluid positions, outward normals) of a scene, numpy."""
    facts = scene.facts
    x = scene.particles.x
    nbrs = neighbors.neighbor_fn(facts).allocate(
        neighbors.union_positions(x, scene.boundary, facts)
    )
    assert not bool(neighbors.overflowed(nbrs))
    surface, lam, normal = _detect(
        x, nbrs, facts, scene.particles.mass, scene.boundary, scene.params
    )
    return (
        np.asarray(surface),
        np.asarray(lam),
        np.asarray(x[: facts.n_fluid]),
        np.asarray(normal),
    )


def top_layer(x):
    return np.isclose(x[:, -1], x[:, -1].max())


def outer_ring(x):
    return np.any(np.isclose(x, x.min(0)) | np.isclose(x, x.max(0)), axis=1)


CASES_2D = {
    "tank-level-with-water": ((0.2, 0.1), (0.2, 0.1)),
    "tank-above-water": ((0.2, 0.1), (0.2, 0.2)),
}


@pytest.mark.parametrize("case", sorted(CASES_2D))
def test_block_in_tank_marks_exactly_the_top_layer_2d(case):
    fluid_hi, tank_hi = CASES_2D[case]
    surface, lam, x, _ = detect_case(2, fluid_hi, tank_hi)
    expected = top_layer(x)
    assert expected.sum() == 20 and len(x) == 200
    np.testing.assert_array_equal(surface, expected)
    # interior particles (including those against the walls) are clearly interior
    below = x[:, -1] < x[:, -1].max() - 1.5 * D
    assert np.all(lam[below] > free_surface.LAMBDA_INTERIOR)


def test_free_standing_block_marks_exactly_its_outer_ring_2d():
    surface, lam, x, _ = detect_case(2, (0.2, 0.1))
    expected = outer_ring(x)
    assert expected.sum() == 2 * (20 + 10) - 4
    np.testing.assert_array_equal(surface, expected)
    corners = np.all(np.isclose(x, x.min(0)) | np.isclose(x, x.max(0)), axis=1)
    assert corners.sum() == 4 and surface[corners].all()
    # the corners (lambda ~ 0.29) are caught by the umbrella scan, not the eigenvalue alone
    assert np.all(lam[corners] <= free_surface.LAMBDA_INTERIOR)
    assert np.all(lam[~expected] > free_surface.LAMBDA_INTERIOR)


def test_block_in_tank_marks_exactly_the_top_layer_3d():
    surface, lam, x, _ = detect_case(3, (0.08, 0.08, 0.06), (0.08, 0.08, 0.1))
    expected = top_layer(x)
    assert expected.sum() == 64 and len(x) == 384
    np.testing.assert_array_equal(surface, expected)
    below = x[:, -1] < x[:, -1].max() - 1.5 * D
    assert np.all(lam[below] > free_surface.LAMBDA_INTERIOR)


def test_free_standing_block_marks_exactly_its_outer_shell_3d():
    surface, _, x, _ = detect_case(3, (0.06, 0.06, 0.06))
    expected = outer_ring(x)
    assert expected.sum() == 6**3 - 4**3
    np.testing.assert_array_equal(surface, expected)


def test_outward_normal_points_up_at_the_top_and_out_at_the_sides():
    surface, _, xf, normal = detect_case(2, (0.2, 0.1))
    top = top_layer(xf) & (np.abs(xf[:, 0] - 0.1) < 0.03)
    assert top.sum() == 6
    np.testing.assert_allclose(
        normal[top], np.broadcast_to([0.0, 1.0], normal[top].shape), atol=1e-10
    )
    left = np.isclose(xf[:, 0], xf[:, 0].min()) & (np.abs(xf[:, 1] - 0.05) < 0.015)
    assert left.sum() == 2
    np.testing.assert_allclose(
        normal[left], np.broadcast_to([-1.0, 0.0], normal[left].shape), atol=1e-10
    )
    np.testing.assert_allclose(np.linalg.norm(normal[surface], axis=1), 1.0, rtol=1e-12)


def _scene_flags(raw, cover="behind"):
    """(surface flags, fluid positions) of a scene's initial state (numpy), with the
    cover rule ``cover`` (``SceneFacts.surface_wall_cover``)."""
    scene = build_scene(config.parse_config(raw))
    facts = dataclasses.replace(scene.facts, surface_wall_cover=cover)
    flags, _, x, _ = detect(dataclasses.replace(scene, facts=facts))
    return flags, x


def _pore_water(fluid_lo):
    """Water in the pores of a material (eps0 = 0.4: the scheme's hk = 1.4 d, as in
    ``water_clock``) filling a tank 0.2 x 0.3 m, the water from ``fluid_lo`` to the top."""
    return {
        "scene": {"name": "pores", "dim": 2, "dx": D},
        "fluid": [{"shape": "box", "min": [0.0, fluid_lo], "max": [0.2, 0.3]}],
        "porous": [
            {"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.3], "eps0": 0.4, "d50": 0.01}
        ],
        "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.2, 0.3]}],
    }


def test_a_wall_covers_a_wetting_front_beside_it_only_with_the_thesis_rule():
    # pore water hanging above dry pores (a wetting front at z = 0.15 m): its lowest row
    # faces the void below and is all free surface with "behind"; with every wall
    # particle covering (the thesis) the two particles beside the side walls are
    # covered by the wall below them (the water clock's wall columns then lead)
    for cover in ("particles", "behind"):
        flags, x = _scene_flags(_pore_water(0.15), cover)
        lowest, top = np.isclose(x[:, 1], x[:, 1].min()), np.isclose(x[:, 1], x[:, 1].max())
        assert lowest.sum() == 13 and flags[top].all() and not flags[~lowest & ~top].any()
        beside = lowest & ((x[:, 0] < 0.01) | (x[:, 0] > 0.19))
        assert beside.sum() == 2 and flags[lowest & ~beside].all()
        assert np.all(flags[beside] == (cover == "behind"))


def _open_water(case):
    fluid_hi, tank_hi = CASES_2D[case]
    return {
        "scene": {"name": "surface", "dim": 2, "dx": D},
        "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": list(fluid_hi)}],
        "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": list(tank_hi)}],
    }


@pytest.mark.parametrize("case", ["pores-on-the-floor", *sorted(CASES_2D)])
def test_with_behind_a_floor_and_the_side_walls_still_cover(case):
    # pore water on the floor, open water in a tank level with it or above it: exactly
    # the top layer is free surface, as with the thesis' rule
    raw = _pore_water(0.0) if case == "pores-on-the-floor" else _open_water(case)
    flags, x = _scene_flags(raw)
    assert np.array_equal(flags, top_layer(x))
