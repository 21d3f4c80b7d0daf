"""Exact closest points, distances, normals and inside tests of porisph_jax.geometry."""

import numpy as np
import pytest

from porisph_jax.geometry import Box, Polygon, Prism, Tank, polygon_problem

S2, S3, S5 = np.sqrt(2.0), np.sqrt(3.0), np.sqrt(5.0)


def check(shape, p, closest, normal, dist):
    """Closest point, unit normal and distance of shape at point p, against hand values."""
    np.testing.assert_allclose(shape.closest_surface_point([p])[0], closest, atol=1e-15)
    np.testing.assert_allclose(shape.normal([p])[0], normal, atol=1e-15)
    np.testing.assert_allclose(shape.distance([p])[0], dist, rtol=1e-14, atol=1e-16)


# ---------------------------------------------------------------------- box


@pytest.mark.parametrize(
    "p, closest, normal, dist",
    [
        ((0.1, 0.5), (0.0, 0.5), (-1.0, 0.0), 0.1),  # inside, nearest the left face
        ((0.5, 0.97), (0.5, 1.0), (0.0, 1.0), 0.03),  # inside, nearest the top
        ((0.8, 0.4), (1.0, 0.4), (1.0, 0.0), 0.2),  # inside, nearest the right face
        ((1.3, 1.4), (1.0, 1.0), (-0.6, -0.8), 0.5),  # outside the corner: into the box
        ((0.0, 0.5), (0.0, 0.5), (-1.0, 0.0), 0.0),  # on the surface: the face normal
    ],
)
def test_box_2d(p, closest, normal, dist):
    check(Box((0.0, 0.0), (1.0, 1.0)), p, closest, normal, dist)


def test_box_3d():
    box = Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    check(box, (0.5, 0.05, 0.5), (0.5, 0.0, 0.5), (0.0, -1.0, 0.0), 0.05)
    check(box, (0.5, 0.5, 0.9), (0.5, 0.5, 1.0), (0.0, 0.0, 1.0), 0.1)
    check(box, (1.1, 1.1, 1.1), (1.0, 1.0, 1.0), (-1 / S3, -1 / S3, -1 / S3), 0.1 * S3)


def test_box_contains():
    box = Box((0.0, 0.0), (1.0, 0.5))
    pts = [(0.5, 0.25), (0.0, 0.0), (1.0, 0.5), (1.01, 0.25), (0.5, -0.01), (0.02, 0.25)]
    np.testing.assert_array_equal(box.contains(pts), [True, True, True, False, False, True])
    # with a thickness: only the layer within 0.03 of the surface
    np.testing.assert_array_equal(
        box.contains(pts, thickness=0.03), [False, True, True, False, False, True]
    )


def test_box_rejects_bad_corners():
    with pytest.raises(ValueError, match="min"):
        Box((0.0, 1.0), (1.0, 1.0))


# ---------------------------------------------------------------------- tank


TANK = Tank((0.0, 0.0), (1.0, 0.8))


@pytest.mark.parametrize(
    "p, closest, normal, dist",
    [
        ((-0.005, 0.3), (0.0, 0.3), (1.0, 0.0), 0.005),  # left wall
        ((1.015, 0.6), (1.0, 0.6), (-1.0, 0.0), 0.015),  # right wall
        ((0.5, -0.025), (0.5, 0.0), (0.0, 1.0), 0.025),  # floor
        ((-0.01, -0.02), (0.0, 0.0), (1 / S5, 2 / S5), 0.01 * S5),  # lower-left corner
        ((1.03, -0.04), (1.0, 0.0), (-0.6, 0.8), 0.05),  # lower-right corner
        ((-0.005, 0.8), (0.0, 0.8), (1.0, 0.0), 0.005),  # the rim: side walls stop at the top
        ((0.5, 0.4), (0.5, 0.0), (0.0, -1.0), 0.4),  # fluid point: the floor is nearest
        ((0.1, 0.79), (0.0, 0.79), (-1.0, 0.0), 0.1),  # not the (open) top face
        ((0.0, 0.3), (0.0, 0.3), (1.0, 0.0), 0.0),  # on the wall: the face normal
    ],
)
def test_tank_2d(p, closest, normal, dist):
    check(TANK, p, closest, normal, dist)


def test_tank_with_lid():
    tank = Tank((0.0, 0.0), (1.0, 0.8), lid=True)
    check(tank, (0.5, 0.82), (0.5, 0.8), (0.0, -1.0), 0.02)  # inside the lid
    check(tank, (-0.01, 0.81), (0.0, 0.8), (1 / S2, -1 / S2), 0.01 * S2)  # upper corner
    assert tank.contains([(0.5, 0.81)], 0.03)[0]
    assert not TANK.contains([(0.5, 0.81)], 0.03)[0]


def test_tank_contains():
    pts = [
        (-0.005, 0.3),
        (0.5, -0.025),
        (-0.029, -0.029),  # shell, corner region
        (0.5, 0.4),
        (-0.035, 0.3),
        (-0.005, 0.81),  # fluid, beyond the shell, above rim
        (0.5, 0.8),
        (0.0, 0.4),
        (-0.03, 0.8),
    ]  # top plane (open), inner face, rim corner
    expect = [True, True, True, False, False, False, False, True, True]
    np.testing.assert_array_equal(TANK.contains(pts, thickness=0.03), expect)
    # without a thickness: everything outside the inner box, below the rim
    np.testing.assert_array_equal(
        TANK.contains([(-5.0, 0.3), (0.5, -3.0), (-5.0, 0.9)]), [True, True, False]
    )


def test_tank_3d():
    tank = Tank((0.0, 0.0, 0.0), (1.0, 1.0, 0.5))
    check(tank, (-0.01, 0.5, 0.2), (0.0, 0.5, 0.2), (1.0, 0.0, 0.0), 0.01)  # wall x = 0
    check(tank, (0.5, 1.02, 0.2), (0.5, 1.0, 0.2), (0.0, -1.0, 0.0), 0.02)  # wall y = 1
    check(tank, (0.3, 0.4, -0.01), (0.3, 0.4, 0.0), (0.0, 0.0, 1.0), 0.01)  # floor
    check(tank, (-0.01, -0.02, 0.3), (0.0, 0.0, 0.3), (1 / S5, 2 / S5, 0.0), 0.01 * S5)
    check(
        tank, (-0.01, -0.01, -0.01), (0.0, 0.0, 0.0), (1 / S3, 1 / S3, 1 / S3), 0.01 * S3
    )  # corner
    check(tank, (0.5, 0.5, 0.45), (0.5, 0.5, 0.0), (0.0, 0.0, -1.0), 0.45)  # open top
    np.testing.assert_array_equal(
        tank.contains(
            [
                (0.5, 0.5, -0.02),
                (0.5, 0.5, 0.2),
                (0.5, -0.01, 0.5),
                (0.5, -0.01, 0.51),
                (-0.02, -0.02, -0.02),
            ],
            0.03,
        ),
        [True, False, True, False, True],
    )


# ---------------------------------------------------------------------- polygons


TRIANGLE_CCW = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)]


@pytest.mark.parametrize("vertices", [TRIANGLE_CCW, TRIANGLE_CCW[::-1]])
@pytest.mark.parametrize(
    "p, closest, normal, dist",
    [
        ((0.2, 0.1), (0.2, 0.0), (0.0, -1.0), 0.1),  # nearest the bottom edge
        ((0.1, 0.3), (0.0, 0.3), (-1.0, 0.0), 0.1),  # nearest the left edge
        ((0.4, 0.4), (0.5, 0.5), (1 / S2, 1 / S2), 0.1 * S2),  # nearest the hypotenuse
        ((2.0, -1.0), (1.0, 0.0), (-1 / S2, 1 / S2), S2),  # outside, nearest a vertex
        ((0.5, 0.0), (0.5, 0.0), (0.0, -1.0), 0.0),  # on an edge: the outward edge normal
    ],
)
def test_triangle(vertices, p, closest, normal, dist):
    check(Polygon(vertices), p, closest, normal, dist)


def test_polygon_orientation_normalised():
    a, b = Polygon(TRIANGLE_CCW), Polygon(TRIANGLE_CCW[::-1])
    assert a.area == pytest.approx(0.5) and b.area == pytest.approx(0.5)
    np.testing.assert_allclose(
        sorted(map(tuple, a.edge_normals)), sorted(map(tuple, b.edge_normals))
    )
    assert a.segments.shape == (3, 2, 2)


def test_polygon_contains():
    tri = Polygon(TRIANGLE_CCW)
    pts = [(0.2, 0.2), (0.6, 0.6), (0.5, 0.5), (-0.1, 0.5), (0.0, 0.0), (0.3, -1e-3)]
    np.testing.assert_array_equal(tri.contains(pts), [True, False, True, False, True, False])
    np.testing.assert_array_equal(
        tri.contains(pts, thickness=0.1), [False, False, True, False, True, False]
    )


def test_caisson_polygon_matches_box():
    """A rectangle as a polygon (the caisson: 185 mm x 195 mm on a 430 mm crest) gives
    exactly the closest points and normals of the same Box, at random points."""
    lo, hi = (0.4, 0.43), (0.585, 0.625)
    poly = Polygon([(lo[0], lo[1]), (lo[0], hi[1]), (hi[0], hi[1]), (hi[0], lo[1])])  # CW
    box = Box(lo, hi)
    check(poly, (0.41, 0.5), (0.4, 0.5), (-1.0, 0.0), 0.01)
    check(poly, (0.5, 0.62), (0.5, 0.625), (0.0, 1.0), 0.005)
    pts = np.random.default_rng(0).uniform((0.3, 0.3), (0.7, 0.7), size=(500, 2))
    np.testing.assert_allclose(
        poly.closest_surface_point(pts), box.closest_surface_point(pts), atol=1e-15
    )
    np.testing.assert_allclose(poly.normal(pts), box.normal(pts), atol=1e-12)
    np.testing.assert_array_equal(poly.contains(pts), box.contains(pts))


def test_l_shape_reflex_vertex():
    """Inside an L-shaped solid the point nearest the reflex vertex (1, 1) gets it as the
    closest point: a diagonal normal, exactly."""
    ell = Polygon([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)])
    check(ell, (0.9, 0.95), (1.0, 1.0), (2 / S5, 1 / S5), 0.05 * S5)
    assert ell.contains([(0.9, 0.95)])[0] and not ell.contains([(1.5, 1.5)])[0]


def test_markers_on_surface_and_unit_normals():
    """x + dist * normal is the closest surface point, and |normal| = 1, for all shapes."""
    rng = np.random.default_rng(1)
    shapes = [
        TANK,
        Polygon(TRIANGLE_CCW),
        Box((0.0, 0.0, 0.0), (1.0, 2.0, 0.5)),
        Tank((0.0, 0.0, 0.0), (1.0, 1.0, 0.5)),
        Prism(Polygon(TRIANGLE_CCW), (0.2, 0.7)),
    ]
    for shape in shapes:
        p = rng.uniform(-0.2, 1.2, size=(300, shape.dim))
        n, d = shape.normal(p), shape.distance(p)
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, rtol=1e-14)
        np.testing.assert_allclose(p + d[:, None] * n, shape.closest_surface_point(p), atol=1e-14)


@pytest.mark.parametrize(
    "vertices, problem",
    [
        ([(0, 0), (1, 1), (1, 0), (0, 1)], "intersect"),  # bow tie
        ([(0, 0), (1, 0)], "at least 3"),
        ([(0, 0), (1, 0), (1, 0), (0, 1)], "coincide"),
        ([(0, 0), (2, 0), (1, 0), (1, 1)], "fold back"),
        ([(0, 0), (1, 0), (2, 0)], "fold back"),  # zero area
        ([(0, 0), (2, 0), (2, 2), (1, 0.0), (0, 2)], "intersect"),  # vertex touching an edge
    ],
)
def test_polygon_problems(vertices, problem):
    assert problem in polygon_problem(vertices)
    with pytest.raises(ValueError, match=problem):
        Polygon(vertices)


def test_simple_polygons_pass():
    assert polygon_problem(TRIANGLE_CCW) is None
    assert polygon_problem([(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)]) is None


# ---------------------------------------------------------------------- prisms


# a mound section: floor 0 <= x <= 3, crest 1 <= x <= 2 at z = 1 (slopes 1 : 1), y in [0, 1]
MOUND = Prism(Polygon([(0.0, 0.0), (3.0, 0.0), (2.0, 1.0), (1.0, 1.0)]), (0.0, 1.0))


@pytest.mark.parametrize(
    "p, closest, normal, dist",
    [
        ((2.3, 0.5, 0.4), (2.45, 0.5, 0.55), (1 / S2, 0.0, 1 / S2), 0.15 * S2),  # the slope
        ((1.5, 0.5, 0.9), (1.5, 0.5, 1.0), (0.0, 0.0, 1.0), 0.1),  # the crest
        ((1.5, 0.05, 0.5), (1.5, 0.0, 0.5), (0.0, -1.0, 0.0), 0.05),  # the cap y = 0
        ((1.5, 0.98, 0.5), (1.5, 1.0, 0.5), (0.0, 1.0, 0.0), 0.02),  # the cap y = 1
        ((0.7, 0.5, 0.3), (0.5, 0.5, 0.5), (-1 / S2, 0.0, 1 / S2), 0.2 * S2),  # the other slope
        ((3.0, 1.5, 1.0), (2.5, 1.0, 0.5), (-1 / S3, -1 / S3, -1 / S3), 0.5 * S3),  # outside
        ((1.5, -0.3, 1.4), (1.5, 0.0, 1.0), (0.0, 0.6, -0.8), 0.5),  # beyond the crest edge
        ((2.5, 0.5, 0.5), (2.5, 0.5, 0.5), (1 / S2, 0.0, 1 / S2), 0.0),  # on the slope
        ((1.5, 1.0, 0.5), (1.5, 1.0, 0.5), (0.0, 1.0, 0.0), 0.0),  # on the cap
    ],
)
def test_prism_closest_points_and_normals(p, closest, normal, dist):
    check(MOUND, p, closest, normal, dist)


def test_prism_contains_bounds_and_volume():
    pts = [(1.5, 0.5, 0.5), (2.6, 0.5, 0.5), (1.5, -0.01, 0.5), (0.0, 1.0, 0.0), (1.5, 0.5, 1.1)]
    np.testing.assert_array_equal(MOUND.contains(pts), [True, False, False, True, False])
    # within 0.1 of the surface: the slope and cap points, not the core
    near = [(2.3, 0.5, 0.6), (1.5, 0.05, 0.5), (1.5, 0.5, 0.5)]
    np.testing.assert_array_equal(MOUND.contains(near, thickness=0.1), [True, True, False])
    lo, hi = MOUND.bounds()
    np.testing.assert_array_equal(lo, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(hi, [3.0, 1.0, 1.0])
    assert MOUND.volume == pytest.approx(2.0)
    assert MOUND.face_normals.shape == (6, 3)


def test_rectangle_prism_is_the_box_bit_for_bit():
    """A prism whose section is a rectangle (the caisson, in any vertex order) has the
    closest points, normals and inside test of the same box, exactly: at random points,
    at lattice points (where faces tie at equal distance) and on the surface."""
    lo, hi = np.array([0.0, 0.0, 0.43]), np.array([0.185, 0.1, 0.625])
    box = Box(tuple(lo), tuple(hi))
    corners = [(lo[0], lo[2]), (hi[0], lo[2]), (hi[0], hi[2]), (lo[0], hi[2])]
    d = 0.005
    axes = [np.arange(a - 0.03, b + 0.03, d) for a, b in zip(lo, hi, strict=True)]
    lattice = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(2)
    on_surface = box.closest_surface_point(rng.uniform(lo - 0.05, hi + 0.05, (2000, 3)))
    for vertices in (corners, corners[::-1], corners[2:] + corners[:2]):
        prism = Prism(Polygon(vertices), (lo[1], hi[1]))
        for p in (rng.uniform(lo - 0.05, hi + 0.05, (5000, 3)), lattice, lattice + 0.5 * d):
            np.testing.assert_array_equal(
                prism.closest_surface_point(p), box.closest_surface_point(p)
            )
            np.testing.assert_array_equal(prism.normal(p), box.normal(p))
            np.testing.assert_array_equal(prism.contains(p), box.contains(p))
            np.testing.assert_array_equal(prism.contains(p, 0.015), box.contains(p, 0.015))
        np.testing.assert_array_equal(prism.normal(on_surface), box.normal(on_surface))


def test_prism_rejects_a_bad_span_and_section():
    with pytest.raises(ValueError, match="span"):
        Prism(Polygon(TRIANGLE_CCW), (1.0, 1.0))
    with pytest.raises(ValueError, match="intersect"):
        Prism([(0, 0), (1, 1), (1, 0), (0, 1)], (0.0, 1.0))
