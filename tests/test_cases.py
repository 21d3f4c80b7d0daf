"""The measurement helpers of the validation cases (``porisph_jax.cases``), on particle
sets whose answer is known by construction (a filled lattice, a given front)."""

import numpy as np
import pytest

from porisph_jax.cases import load_case, reference_root
from porisph_jax.cases.hydrostatic import surface_height
from porisph_jax.cases.liu1999 import eta_profile, load_profile
from porisph_jax.cases.thin_wall import (
    LevelGauge,
    column_centres,
    column_top,
    kernel_level,
    kinetic_energy,
    rest_potential_energy,
    time_mean_pressure_rms,
)
from porisph_jax.cases.water_clock import (
    crossing,
    front_height,
    water_above,
    water_volume_above,
    wetting_front,
)
from porisph_jax.config import parse_config
from porisph_jax.scene import build_scene, porous_spacing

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


def test_the_wetting_front_of_pores_full_to_the_bottom_is_the_bottom():
    # the pore water's lowest row stands half its spacing above the material's
    # bottom (0.2 m) when the pores are full down to it: the front is at the bottom
    s = porous_spacing(0.4, D, 2)
    layer = block(0.0, 0.2, 0.2, 0.4, dz=s)
    assert abs(front_height(layer, D, below=0.4) - (0.2 + s / 2)) < 1e-12
    assert abs(wetting_front(front_height(layer, D, below=0.4), s) - 0.2) < 1e-12
    # wetted half-way down, to 0.3 m: the front is there
    half = block(0.0, 0.2, 0.3, 0.4, dz=s)
    assert abs(wetting_front(front_height(half, D, below=0.4), s) - 0.3) < 1e-12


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
    from porisph_jax.cases import in_dtype
    from porisph_jax.job import F32_CG_RTOL

    cfg = load_case("hydrostatic")
    with pytest.warns(UserWarning, match="cg_rtol = 1e-08 is raised to 1e-05"):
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


def test_rest_potential_energy_is_that_of_the_sides_laid_flat():
    # two sides at their own levels on the lattice: sum m g z is exactly the rest energy;
    # the left side's water tipped into a wedge of the same volume holds more, by the
    # wedge's rho g s^2 L^3 / 24 per unit depth (surface slope s over the width L), to
    # the lattice's discretisation of the wedge
    cfg = parse_config(
        {
            "scene": {"name": "t", "dim": 2, "dx": D, "t_end": 0.1, "dt": 1e-3},
            "fluid": [{"shape": "box", "min": [0, 0], "max": [0.1, 0.1]}],
            "wall": [{"shape": "tank", "min": [0, 0], "max": [0.2, 0.2]}],
        }
    )
    rho, g = 1000.0, 9.81
    sides, levels = [(0.0, 0.1), (0.1, 0.2)], [0.2, 0.1]
    x = np.concatenate([block(0.0, 0.1, 0.0, 0.2), block(0.1, 0.2, 0.0, 0.1)])
    m = np.full(len(x), rho * D * D)
    rest = rest_potential_energy(cfg, x, m, sides, levels)
    assert np.sum(m * g * x[:, 1]) == pytest.approx(rest, rel=1e-12)
    assert rest == pytest.approx(rho * g * (0.1 * 0.2**2 + 0.1 * 0.1**2) / 2, rel=1e-12)
    # the left side as a wedge from 0.11 to 0.29 m deep (slope 2, mean depth 0.2 m)
    cols = [block(x0, x0 + D, 0.0, 0.11 + 2 * x0 + D / 2) for x0 in np.arange(0, 0.1 - D / 2, D)]
    wedge = np.concatenate(cols)
    mw = np.full(len(wedge), rho * D * D)
    assert np.sum(mw) == pytest.approx(rho * 0.1 * 0.2, rel=1e-12)
    extra = np.sum(mw * g * wedge[:, 1]) - rest_potential_energy(cfg, wedge, mw, sides[:1], [0.2])
    assert extra == pytest.approx(rho * g * 2**2 * 0.1**3 / 24, rel=0.02)


def _partitioned_tank(dim):
    """Water 0.12 m deep in a 0.3 m tank (3D: 0.1 m across) at d = 20 mm, a full-height
    thin wall at x = 0.16 m (between two lattice columns): config, scene, fluid x."""
    d = 0.02
    tank = [0.3, 0.2] if dim == 2 else [0.3, 0.1, 0.2]
    thin = (
        {"start": [0.16, -0.06], "end": [0.16, 0.26]}
        if dim == 2
        else {"origin": [0.16, -0.06, -0.06], "edge1": [0.0, 0.22, 0.0], "edge2": [0.0, 0.0, 0.32]}
    )
    raw = {
        "scene": {"name": "level", "dim": dim, "dx": d},
        "fluid": [{"shape": "box", "min": [0.0] * dim, "max": tank[:-1] + [0.12]}],
        "wall": [{"shape": "tank", "min": [0.0] * dim, "max": tank}],
        "thin_wall": [thin],
    }
    cfg = parse_config(raw)
    scene = build_scene(cfg)
    return cfg, scene, np.asarray(scene.particles.x[: scene.facts.n_fluid])


@pytest.mark.parametrize("dim", [2, 3])
def test_kernel_level_of_a_filled_block_is_its_top_next_to_walls_and_a_thin_wall(dim):
    cfg, scene, x = _partitioned_tank(dim)
    vol, gauge = np.full(len(x), 0.02**dim), LevelGauge.of(scene)
    for lo, hi in ((0.0, 0.16), (0.16, 0.3)):
        level = kernel_level(x, vol, column_centres(lo, hi, cfg), 0.04, 0.16, gauge)
        np.testing.assert_allclose(level, 0.12, atol=1e-9)  # every column, walls included
    # started above the water the column is dry: no level
    assert np.isnan(kernel_level(x, vol, column_centres(0.0, 0.16, cfg), 0.14, 0.16, gauge)).all()


@pytest.mark.parametrize("dim", [2, 3])
def test_kernel_level_reads_a_disordered_top_layer_closer_than_the_column_tops(dim):
    """The top layer moved sideways (uniform in +-d per horizontal axis, same volume, same
    heights): columns lose their top particle to their neighbours, and the highest
    particle per column plus d/2 reads 5-7 mm low; the kernel sum's half level stays
    within about 0.1 d (2.1-2.2 mm) of the laid top."""
    cfg, scene, x = _partitioned_tank(dim)
    d, rng = 0.02, np.random.default_rng(0)
    top = x[:, -1] > 0.12 - d
    moved = x.copy()
    moved[top, :-1] += rng.uniform(-d, d, (top.sum(), dim - 1))
    left = x[:, 0] < 0.16
    moved[:, :-1] = np.clip(moved[:, :-1], 1e-4, np.array([0.3, 0.1][: dim - 1]) - 1e-4)
    moved[:, 0] = np.where(
        left, np.minimum(moved[:, 0], 0.16 - 1e-4), np.maximum(moved[:, 0], 0.16 + 1e-4)
    )
    columns = surface_height(moved[left], d)
    gauge = LevelGauge.of(scene)
    vol = np.full(len(x), d**dim)
    kernel = np.mean(kernel_level(moved, vol, column_centres(0.0, 0.16, cfg), 0.04, 0.16, gauge))
    assert columns < 0.12 - 0.2 * d
    assert abs(kernel - 0.12) < 0.15 * d


def test_no_bundled_config_sets_a_method_key():
    """A case sets geometry, materials, resolution, times, outputs and tolerances; the
    numerics are the scheme's (``porisph_jax.scheme``): every bundled case and config
    parses on the defaults, and none names the scheme either."""
    import tomllib

    from porisph_jax import cases
    from porisph_jax.config import SCHEME_SET_KEYS

    for name in cases.CASES:
        raw = tomllib.loads(cases.config_path(name).read_text())
        numerics = raw.get("numerics", {})
        assert not set(numerics) & {*SCHEME_SET_KEYS, "scheme"}, name
        assert load_case(name).numerics.scheme == "porisph"


def test_each_case_is_judged_at_the_d_its_validation_table_or_scene_names():
    from porisph_jax import cases

    judged = {name: cases.judged_dx(name) for name in cases.CASES}
    assert judged["caisson"] == 0.01 and judged["liu1999"] == 0.005  # their judged_dx
    assert judged["hydrostatic"] == load_case("hydrostatic").scene.dx == 0.01
    assert judged["thin_wall_3d"] == 0.02


@pytest.fixture
def fake_case(monkeypatch):
    """The caisson and hydrostatic cases run by a module whose run returns a passing
    record at the d it is given; the d of each call."""
    import sys
    import types

    from porisph_jax import cases

    calls = []

    def run(cfg, dx=None, progress=True):
        calls.append(dx)
        d = cfg.scene.dx if dx is None else dx
        return {"dx": d, "checks": {"m": True}, "passed": True}

    monkeypatch.setitem(sys.modules, "fake_case", types.SimpleNamespace(run=run))
    for name in ("caisson", "hydrostatic"):
        monkeypatch.setitem(cases.CASES, name, "fake_case")
    return calls


def test_run_case_runs_the_judged_d_and_judges_no_other(fake_case):
    from porisph_jax import cases

    res = cases.run_case("caisson")  # its config's d is 0.02, judged at 0.01
    assert fake_case[-1] == 0.01 and res["passed"] is True and res["judged_dx"] == 0.01
    res = cases.run_case("hydrostatic")  # judged at its config's d: run as it is
    assert fake_case[-1] is None and res["passed"] is True
    res = cases.run_case("hydrostatic", dx=0.01)
    assert res["passed"] is True
    res = cases.run_case("hydrostatic", dx=0.02)
    assert fake_case[-1] == 0.02 and res["passed"] is None and res["checks"] == {}


def test_expected_run_time_is_the_record_at_the_judged_d(tmp_path):
    import json

    from porisph_jax import cases

    def rec(name, dx, wall, dtype="float64", **more):
        body = {"case": name, "dx": dx, "dtype": dtype, "wall_s": wall, "compile_s": 2.0}
        (tmp_path / f"{name}_{dx}_{dtype}.json").write_text(json.dumps({**body, **more}))

    rec("hydrostatic", 0.01, 100.0)
    rec("hydrostatic", 0.02, 10.0)  # not the judged d
    rec("dam_break", 0.02, 50.0, dtype="float32")  # not the case's dtype
    rec("caisson", 0.01, 200.0, case2={"wall_s": 300.0, "compile_s": 3.0})
    (tmp_path / "other.json").write_text(json.dumps([1, 2]))  # not a record
    assert cases.expected_seconds(tmp_path) == {"caisson": 505.0, "hydrostatic": 102.0}


def test_the_run_time_of_a_3d_case_counts_its_2d_runs():
    from porisph_jax import cases

    part = {"wall_s": 10.0, "compile_s": 1.0}
    rec = {"wall_s": 100.0, "compile_s": 5.0, "case2": {"wall_s": 90.0, "compile_s": 4.0}}
    rec["runs_2d"] = {"case1": part, "case2": part}
    assert cases.record_seconds(rec) == 100.0 + 5.0 + 90.0 + 4.0 + 2 * 11.0
