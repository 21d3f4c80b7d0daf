"""The measurement helpers of the validation cases (``porisph_jax.cases``), on particle
sets whose answer is known by construction (a filled lattice, a given front)."""

import numpy as np
import pytest

from porisph_jax.cases import load_case, reference_root
from porisph_jax.cases.hydrostatic import surface_height
from porisph_jax.cases.liu1999 import eta_profile, load_profile
from porisph_jax.cases.thin_wall import column_top, kinetic_energy, time_mean_pressure_rms
from porisph_jax.cases.water_clock import (
    crossing,
    front_height,
    water_above,
    water_volume_above,
)
from porisph_jax.scene import porous_spacing

D = 0.01


def block(x0, x1, z0, z1, dx=D, dz=D):
    """Cell-centred lattice filling [x0, x1] x [z0, z1]."""
    xs = np.arange(x0 + dx / 2, x1 - 1e-12, dx)
    zs = np.arange(z0 + dz / 2, z1 - 1e-12, dz)
    return np.stack(np.meshgrid(xs, zs, indexing="ij"), -1).reshape(-1, 2)


def test_surface_height_of_a_filled_block_is_its_top():
    assert abs(surface_height(block(0.0, 0.2, 0.1, 0.37), D) - 0.37) < 1e-12


def test_front_height_is_the_median_lowest_particle_and_ignores_a_drip():
    x = block(0.0, 0.2, 0.25, 0.4)  # wetted down to 0.25 in every column
    drip = np.array([[0.105, 0.05]])  # one particle fallen far ahead
    assert abs(front_height(np.vstack([x, drip]), D, below=0.4) - 0.255) < 1e-12
    # half the columns wetted deeper: the median moves to the deeper half's edge
    deep = block(0.0, 0.12, 0.15, 0.25)
    assert front_height(np.vstack([x, deep]), D, below=0.4) < 0.255
    assert front_height(block(0.0, 0.2, 0.45, 0.6), D, below=0.4) == np.inf


def test_water_above_and_crossing():
    x = np.vstack(
        [block(0.0, 0.2, 0.2, 0.4, dz=porous_spacing(0.5, D, 2)), block(0.0, 0.2, 0.4, 0.47)]
    )
    assert abs(water_above(x, D, top=0.4) - 0.07) < 1e-12
    assert water_above(block(0.0, 0.2, 0.2, 0.4), D, top=0.4) == 0.0
    t = np.array([0.0, 0.1, 0.2, 0.3])
    y = np.array([np.inf, 0.3, 0.22, 0.18])
    assert abs(crossing(t, y, 0.2) - 0.25) < 1e-12
    assert np.isnan(crossing(t, y, 0.1))


def test_water_volume_above_the_material_is_the_open_water_per_width():
    """Pore water of eps0 = 0.4 (spacing d / 0.4^(1/2), adjusted to fill the 0.2 m layer
    as the scene does; water volume eps0 s^2) below the top counts nothing; a block
    0.07 m deep above it counts 0.07 m, and the same block sunk by d/4 into the top
    counts the 0.0675 m above it."""
    s = 0.2 / round(0.2 / porous_spacing(0.4, D, 2))
    pores = block(0.0, 0.2, 0.2, 0.4, dx=s, dz=s)
    for sink, depth in ((0.0, 0.07), (0.25 * D, 0.0675)):
        water_block = block(0.0, 0.2, 0.4 - sink, 0.47 - sink)
        z = np.concatenate([pores[:, 1], water_block[:, 1]])
        water = np.concatenate([np.full(len(pores), 0.4 * s**2), np.full(len(water_block), D**2)])
        assert water_volume_above(z, water, D, 0.4, 0.2) == pytest.approx(depth, rel=1e-12)


def test_liu1999_eta_of_the_initial_layout_matches_the_measured_t0_profile():
    # the set-up of the case config laid as a lattice: eta equals the measured t = 0
    # profile within the digitisation and a lattice cell (the README's consistency)
    try:
        reference_root()
    except FileNotFoundError:
        pytest.skip("the measured reference data (shared/reference) are not on this machine")
    cfg = load_case("liu1999")
    x = np.vstack([block(0.0, 0.28, 0.0, 0.24), block(0.28, 0.89, 0.0, 0.02)])
    centres, eta = eta_profile(x, cfg)
    ref = load_profile(cfg.validation["reference"], 0.0)
    diff = np.interp(ref[:, 0], centres, eta) - ref[:, 1]
    assert np.max(np.abs(diff)) < 0.012
    inside = (centres > 0.3) & (centres < 0.59)
    half = 0.5 * porous_spacing(cfg.porous[0].eps0, cfg.scene.dx, 2)
    np.testing.assert_allclose(eta[inside], 0.015 + half)


def test_float32_variant_of_a_case_loosens_only_the_cg_tolerance():
    from porisph_jax.cases import F32_CG_RTOL, in_dtype

    cfg = load_case("hydrostatic")
    f32 = in_dtype(cfg, "float32")
    assert f32.scene.dtype == "float32" and f32.numerics.cg_rtol == F32_CG_RTOL
    assert f32.scene.dx == cfg.scene.dx and f32.fluid == cfg.fluid
    assert in_dtype(cfg, "float64") is cfg and in_dtype(cfg, None) is cfg


def test_column_top_is_the_hydrostatic_depth_of_each_particle():
    # two filled columns of different heights: every particle gets its own column's top
    low, high = block(0.0, 0.1, 0.0, 0.2), block(0.1, 0.2, 0.0, 0.35)
    x = np.concatenate([low, high])
    top = column_top(x, D)
    np.testing.assert_allclose(top[: len(low)], 0.2, atol=1e-12)
    np.testing.assert_allclose(top[len(low) :], 0.35, atol=1e-12)


def test_time_mean_pressure_of_a_standing_oscillation_is_hydrostatic():
    # a column whose particles oscillate vertically and whose pressure swings about the
    # hydrostatic value over whole periods: the instantaneous error is not zero, the
    # time-mean state is exactly hydrostatic
    rho, g, level = 1000.0, 9.81, 0.2
    z0 = block(0.0, 0.1, 0.0, level)[:, 1]
    phase = np.linspace(0.0, 2 * np.pi, 16, endpoint=False)[:, None]
    z = z0 + 0.003 * np.sin(phase + 5 * z0)
    p = rho * g * (level - z) + 200.0 * np.cos(phase + 3 * z0)
    assert time_mean_pressure_rms(p, z, level, rho, g) < 1e-12
    assert time_mean_pressure_rms(p[:1], z[:1], level, rho, g) > 0.05
    # a uniform offset of 1 % of rho g level reads 1 %
    off = time_mean_pressure_rms(p + 0.01 * rho * g * level, z, level, rho, g)
    assert off == pytest.approx(0.01, rel=1e-9)


def test_kinetic_energy_is_half_m_u_squared():
    u = np.array([[3.0, 4.0], [0.0, 0.0], [1.0, 0.0]])
    assert kinetic_energy(u, np.array([2.0, 5.0, 4.0])) == pytest.approx(0.5 * (2 * 25 + 4 * 1))
