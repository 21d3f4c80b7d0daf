"""Steady Darcy-Forchheimer seepage on a grid (``seepage``).

- A straight porous channel between two heads has a linear head and the uniform
  velocity that solves a U + b U^2 = g dphi / L (analytic), in the Darcy, mixed and
  quadratic-dominated regimes.
- On the caisson section (Case 1) the gauge heads converge as h = 20, 10, 5 mm, the
  discharge is the same through every vertical line under the caisson and equals the
  inflow and the outflow of the wet mound surface; the heads obey the maximum principle.
- The sheet piles of Case 2 lower the exit-zone gradient.
- Bad input raises a ValueError that names the field.
"""

import math

import numpy as np
import pytest

from porisph_jax import seepage
from porisph_jax.cases.forchheimer_column import coefficients, terminal_velocity
from porisph_jax.geometry import Box

L, H = 0.4, 0.05  # channel length and height [m]
PHI1, PHI2 = 0.60, 0.52  # heads at its two ends [m]


def channel(d50: float, **kw) -> seepage.Section:
    """The strip 0 <= x <= L, 0 <= z <= H: impermeable floor and lid, water at both ends."""
    spec = dict(
        mound=((0.0, 0.0), (L, 0.0), (L, H), (0.0, H)),
        eps0=0.45,
        d50=d50,
        solids=(((-0.1, H), (L + 0.1, H + 0.1)),),
        levels=((-math.inf, 0.0, PHI1), (L, math.inf, PHI2)),
    )
    return seepage.Section(**{**spec, **kw})


def test_drag_coefficients_match_the_reference_formulas():
    """a, b of §1 from ``porosity.du_plessis`` against the independent numpy formulas."""
    sec = seepage.caisson_section()
    _, a_ref, b_ref = coefficients(0.498, 0.0031, 1e-6, 0.34)
    a, b = seepage.drag_coefficients(sec)
    assert a == pytest.approx(a_ref, rel=1e-12) and b == pytest.approx(b_ref, rel=1e-12)
    alpha, beta = seepage.resistance(sec)
    over = seepage.resistance(channel(0.003, alpha=1000.0, beta_factor=2.0))
    assert over[0] == 1000.0
    assert over[1] == pytest.approx(2.0 * seepage.resistance(channel(0.003))[1], rel=1e-15)


def test_conductivity_solves_the_forchheimer_quadratic():
    """|U| = K |i| solves a |U| + b |U|^2 = g |i| (also at |i| = 0: K = g / a)."""
    a, b, g = 45.0, 2400.0, 9.81
    i = np.array([0.0, 1e-6, 0.01, 0.3, 5.0])
    u = np.asarray(seepage.conductivity(a, b, g, i)) * i
    np.testing.assert_allclose(a * u + b * u**2, g * i, rtol=1e-13, atol=0)
    assert float(seepage.conductivity(a, b, g, 0.0)) == pytest.approx(g / a, rel=1e-15)


@pytest.mark.parametrize(
    "d50, regime",
    [(2e-4, "darcy"), (3.1e-3, "mixed"), (0.08, "quadratic")],
)
def test_straight_channel_is_analytic(d50, regime):
    """Head linear to 1e-10 of its drop, velocity the Forchheimer root to 1e-6."""
    sec = channel(d50)
    res = seepage.solve(sec, 0.01)
    a, b = seepage.drag_coefficients(sec)
    grad = (PHI1 - PHI2) / L
    u_ref = terminal_velocity(a, b, 9.81 * grad)  # root of a U + b U^2 = g grad
    quad_share = b * u_ref / a  # quadratic / linear drag: 0.005, 0.78, 153
    want = {
        "darcy": quad_share < 0.01,
        "mixed": 0.3 < quad_share < 3,
        "quadratic": quad_share > 100,
    }
    assert want[regime], quad_share
    act = res.active
    x = res.grid.centres()[..., 0][act]
    exact = PHI1 + (PHI2 - PHI1) * x / L
    head_err = np.max(np.abs(res.head[act] - exact)) / (PHI1 - PHI2)
    assert head_err < 1e-10, head_err
    u = res.velocity[act]
    assert np.max(np.abs(u[:, 0] / u_ref - 1.0)) < 1e-6
    assert np.max(np.abs(u[:, 1])) < 1e-9 * u_ref
    assert res.discharge(0.2) == pytest.approx(u_ref * H, rel=1e-6)
    assert res.converged and res.residual < 1e-10
    np.testing.assert_allclose(res.gradient_norm[act], grad, rtol=1e-9)


def test_head_interpolation_is_exact_for_the_linear_channel_head():
    """Bilinear in the active centres: exact for a linear head between them; within half
    a cell of the boundary the nearest active centres (first order)."""
    res = seepage.solve(channel(3.1e-3), 0.01)
    exact = lambda p: PHI1 + (PHI2 - PHI1) * p[:, 0] / L  # noqa: E731
    pts = np.array([[0.0123, 0.021], [0.2, 0.025], [0.391, 0.044], [0.005, 0.005]])
    np.testing.assert_allclose(res.head_at(pts), exact(pts), rtol=0, atol=1e-10)
    edge = np.array([[0.003, 0.001], [0.399, 0.049]])
    np.testing.assert_allclose(res.head_at(edge), exact(edge), atol=0.5 * 0.01 * 0.2)
    with pytest.raises(ValueError, match=r"point \(0\.5, 0\.02\) lies outside"):
        res.head_at([[0.1, 0.02], [0.5, 0.02]])


# --------------------------------------------------------------------------- the caisson

HS = (0.02, 0.01, 0.005)


@pytest.fixture(scope="module")
def case1():
    sec = seepage.caisson_section()
    return {h: seepage.solve(sec, h) for h in HS}


@pytest.fixture(scope="module")
def case2():
    return seepage.solve(seepage.caisson_section(sheet_piles=True), 0.005)


def test_caisson_gauge_heads_converge(case1):
    """Max gauge-head difference between successive grids shrinks. Measured (Case 1):
    |phi_20 - phi_10| = 2.2 mm, |phi_10 - phi_5| = 1.1 mm (order ~1: the caisson's harbour
    face x = 0.185 and the crest z = 0.43 fall between faces at 20 and 10 mm), and
    |phi_5 - phi_2.5| = 0.06 mm (benchmarks/seepage_convergence.py)."""
    heads = {h: r.head_at(seepage.CAISSON_GAUGES) for h, r in case1.items()}
    d1 = np.max(np.abs(heads[0.02] - heads[0.01]))
    d2 = np.max(np.abs(heads[0.01] - heads[0.005]))
    order = math.log2(d1 / d2)
    assert d2 < 0.7 * d1, f"gauge differences {d1:.3g}, {d2:.3g} m: observed order {order:.2f}"
    assert d2 < 2e-3
    q = [r.discharge(0.0925) for r in case1.values()]
    assert abs(q[2] - q[1]) < 0.5 * abs(q[1] - q[0]), q
    for r in case1.values():
        assert r.converged and r.residual < 1e-10 and r.picard_iterations > 3


def test_caisson_heads_lie_between_the_two_levels_and_fall_landwards(case1):
    res = case1[0.005]
    act = res.active
    assert np.all((res.head[act] > 0.465 - 1e-12) & (res.head[act] < 0.565 + 1e-12))
    row = res.head_at(seepage.CAISSON_GAUGES[6:13])  # z = 0.33, x = -0.22 ... 0.40
    assert np.all(np.diff(row) < 0.0)
    assert res.velocity[act][:, 0].mean() > 0.0  # sea to harbour


def test_caisson_discharge_is_conserved(case1):
    """Same discharge through every vertical line under the caisson (no exchange with
    the water there), equal to the inflow and outflow of the wet surface."""
    for res in case1.values():
        q = np.array([res.discharge(x) for x in (0.03, 0.06, 0.0925, 0.12, 0.15)])
        inflow, outflow = res.boundary_flux()
        assert np.ptp(q) < 1e-9 * q.mean(), q
        assert inflow == pytest.approx(outflow, rel=1e-8)
        assert inflow == pytest.approx(q.mean(), rel=1e-7)


def test_picard_relaxation_reaches_the_same_fixed_point(case1):
    relaxed = seepage.solve(seepage.caisson_section(), 0.02, relax=0.6)
    assert relaxed.picard_iterations > case1[0.02].picard_iterations
    act = relaxed.active
    np.testing.assert_allclose(relaxed.head[act], case1[0.02].head[act], rtol=0, atol=1e-9)


def test_sheet_piles_lower_the_exit_gradient(case1, case2):
    """Case 2 / Case 1 exit-zone mean |i| at h = 5 mm: measured 0.19 (0.062 / 0.330)."""
    one = case1[0.005].exit_zone(seepage.CAISSON_EXIT_ZONE)
    two = case2.exit_zone(seepage.CAISSON_EXIT_ZONE)
    ratio = two.mean_abs / one.mean_abs
    assert ratio < 0.4, f"Case2/Case1 exit mean |i| = {ratio:.3f}"
    assert one.n_points == two.n_points == 20 * 6
    assert two.max_abs < one.max_abs and two.mean_upward < one.mean_upward
    assert case2.discharge(0.0925) < 0.7 * case1[0.005].discharge(0.0925)
    # the head jumps across each pile: just sea-side of x = 0.010 above just harbour-side
    jump = case2.head_at([[0.0075, 0.33], [0.0125, 0.33]])
    assert jump[0] - jump[1] > 5e-3


def test_exit_zone_cells_and_the_critical_gradient(case1):
    res = case1[0.01]
    s = res.exit_zone(seepage.CAISSON_EXIT_ZONE)
    c = res.grid.centres()[res.active]
    assert s.n_points == int(np.sum(seepage.CAISSON_EXIT_ZONE.contains(c)))
    assert s.i_c == pytest.approx(1.63 / (1 + 0.498 / 0.502))
    assert s.min_safety_factor == pytest.approx(s.i_c / s.max_abs)


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(eps0=1.2), "Section.eps0"),
        (dict(d50=0.0), "Section.d50"),
        (dict(levels=()), "Section.levels"),
        (dict(sheet_piles=(((0.1, 0.0), (0.2, 0.04)),)), r"Section.sheet_piles\[0\]"),
        (dict(solids=(((0.1, 0.2), (0.0, 0.3)),)), r"Section.solids\[0\]"),
        (dict(mound=((0, 0), (1, 0))), "Section.mound"),
    ],
)
def test_bad_section_names_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        channel(**{"d50": 3e-3, **kw})


def test_bad_solve_input_names_the_problem():
    with pytest.raises(ValueError, match="h must be a positive"):
        seepage.solve(channel(3e-3), 0.0)
    with pytest.raises(ValueError, match="no cell centre lies in the mound"):
        seepage.solve(channel(3e-3), 1.0)
    lonely = seepage.Section(
        mound=((0.0, 0.0), (L, 0.0), (L, H), (0.0, H)), eps0=0.45, d50=3e-3,
        levels=((-math.inf, 0.0, PHI1),),
    )  # fmt: skip
    with pytest.raises(ValueError, match=r"Section.levels: no .* holds the open water"):
        seepage.solve(lonely, 0.01)
    dry = seepage.Section(
        mound=((0.0, 0.0), (L, 0.0), (L, H), (0.0, H)), eps0=0.45, d50=3e-3,
        levels=((-math.inf, math.inf, 0.02),),
    )  # fmt: skip
    with pytest.raises(ValueError, match="phreatic"):
        seepage.solve(dry, 0.01)


def test_discharge_line_must_cross_the_mound(case1):
    with pytest.raises(ValueError, match="x = 5.0"):
        case1[0.02].discharge(5.0)
    with pytest.raises(ValueError, match="outside"):
        case1[0.02].head_at([[0.05, 0.5]])  # inside the caisson
    assert isinstance(seepage.CAISSON_EXIT_ZONE, Box)
