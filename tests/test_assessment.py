"""The piping assessment (porisph_jax.assessment): the steady section of a config, the
basin levels by x, the gauge comparison and the verdict."""

import math

import jax
import numpy as np
import pytest

from porisph_jax import assessment, seepage
from porisph_jax.cli import default_config
from porisph_jax.config import load_config

CONFIGS = default_config().parent


@pytest.fixture(scope="module")
def cfgs():
    return {k: load_config(CONFIGS / f"caisson_case{k}.toml") for k in (1, 2)}


def test_configs_hold_the_reference_section(cfgs):
    """configs/ and seepage.caisson_section (both typed from the reference section) agree."""
    for k, cfg in cfgs.items():
        got = assessment.section_from_config(cfg)
        ref = seepage.caisson_section(sheet_piles=k == 2)
        for name in ("mound", "eps0", "d50", "gs", "solids", "sheet_piles", "nu"):
            a, b = np.asarray(getattr(got, name), float), np.asarray(getattr(ref, name), float)
            assert a.shape == b.shape and np.allclose(a, b), name
        assert np.allclose(cfg.piping.gauges, seepage.CAISSON_GAUGES)
        assert cfg.piping.datum == seepage.CAISSON_DATUM


def test_both_cases_run_the_same_numerics(cfgs):
    """Case 2 / Case 1's exit gradient (the sheet-pile ratio) compares the sheet piles, not two
    numerics: the two configs' [numerics] tables are equal (kernel width included)."""
    assert cfgs[1].numerics == cfgs[2].numerics


def test_basin_levels_split_at_the_caisson(cfgs):
    levels = assessment.basin_levels(cfgs[1])
    assert levels == ((-math.inf, 0.0925, 0.565), (0.0925, math.inf, 0.465))


def test_steady_heads_of_the_config_match_the_reference_section(cfgs):
    jax.config.update("jax_enable_x64", True)
    a = seepage.solve(assessment.section_from_config(cfgs[1]), 0.01)
    b = seepage.solve(seepage.caisson_section(), 0.01)
    pts = seepage.CAISSON_GAUGES
    assert np.allclose(a.head_at(pts), b.head_at(pts), atol=1e-9)


def test_gauge_comparison():
    out = assessment.gauge_comparison([0.1, 0.2, 0.3], [0.1, 0.21, 0.27])
    assert out["max"] == pytest.approx(0.03)
    assert out["rms"] == pytest.approx(math.sqrt((0.01**2 + 0.03**2) / 3))


def _zone(mean, peak, n_exceed=0, i_c=0.8):
    return {
        "mean_abs": mean,
        "max_abs": peak,
        "argmax": [0.19, 0.42],
        "i_c": i_c,
        "n_exceed": n_exceed,
        "n_points": 40,
    }


def test_verdict_judges_the_zone_mean_not_a_singular_peak():
    v = assessment._verdict(_zone(0.3, 1.9, 4), _zone(0.33, 1.85, 4))
    assert v["piping"] is False and "no piping" in v["steady"] and "4 of 40" in v["steady"]
    v = assessment._verdict(_zone(0.9, 1.9, 30), _zone(0.33, 1.85, 4))
    assert v["piping"] is True and v["sph"].startswith("piping")


def _linear_head_run(cfg, slope, tmp_path, monkeypatch):
    """The assessment of ``cfg`` at rest with every particle at P = rho g (phi - z), phi =
    0.5 + slope . (x, z) the same across y: one sample of the job's gauges.Recorder, the
    steady solver on a 20 mm grid."""
    from porisph_jax import gauges
    from porisph_jax.scene import build_scene

    monkeypatch.setattr(assessment, "steady_spacing", lambda cfg: 0.02)
    scene = build_scene(cfg)
    x = np.asarray(scene.particles.x)
    phi = 0.5 + assessment.section_xz(x) @ slope
    u = np.zeros_like(x)
    u[:, 0] = 1e-3  # a uniform seepage velocity along x
    p = 1000.0 * 9.81 * (phi - x[:, -1])
    part = scene.particles.set(p=jax.numpy.asarray(p), u=jax.numpy.asarray(u))
    pp = cfg.piping
    recorder = gauges.Recorder(scene, pp.gauges, pp.datum, 0.0)
    recorder(part)
    return assessment.assess(cfg, scene, recorder, tmp_path)


@pytest.mark.integration
def test_a_scene_uniform_across_y_assesses_as_its_2d_section(tmp_path, monkeypatch):
    """Case 1 at d = 40 mm, 2D and across a 0.2 m channel, under one linear head
    uniform across y: the same steady answer; on every 3D marker (ten layers of the 2D
    markers) the exact grad phi, with i_y = 0; the same exit zone and verdict; gauges
    within |grad phi| d / 4 (the 2D and 3D pore lattices differ); the gradient field
    within 1 % (18 of the 1112 2D markers, at the harbour toe's few particles at this
    d, are off by up to 4 %); the figures drawn from the two marker layers beside the
    mid-plane y = 0.1 m."""
    import h5py
    from test_caisson3d import with_width

    jax.config.update("jax_enable_x64", True)
    slope = np.array([-0.4, 0.1])
    flat = load_config(CONFIGS / "caisson_case1.toml").replace(dx=0.04, dt=4e-3)
    deep = load_config(CONFIGS / "caisson3d_case1.toml")
    deep = with_width(deep, 0.2).replace(dx=0.04, dt=4e-3)
    a = _linear_head_run(flat, slope, tmp_path / "2d", monkeypatch)
    b = _linear_head_run(deep, slope, tmp_path / "3d", monkeypatch)
    ga, gb = a["gauges"], b["gauges"]
    np.testing.assert_allclose(gb["steady"], ga["steady"], atol=1e-12)
    np.testing.assert_allclose(gb["sph"], ga["sph"], atol=0.25 * np.linalg.norm(slope) * 0.04)
    assert b["exit_zone"]["steady"] == a["exit_zone"]["steady"]
    za, zb = a["exit_zone"]["sph"], b["exit_zone"]["sph"]
    assert zb["mean_abs"] == pytest.approx(np.linalg.norm(slope), rel=1e-9)
    for key in ("mean_abs", "max_abs", "mean_upward", "max_upward"):
        assert zb[key] == pytest.approx(za[key], rel=1e-9), key
    assert zb["n_points"] == 10 * za["n_points"] and len(zb["argmax"]) == 3
    with h5py.File(tmp_path / "3d" / "markers.h5") as f:
        grad = f["gradient"][:]
    assert np.allclose(grad, [slope[0], 0.0, slope[1]], rtol=0.0, atol=1e-9)
    fa, fb = a["gradient_field"], b["gradient_field"]
    assert fb["rms"] == pytest.approx(fa["rms"], rel=0.01)
    for key in ("markers", "above_sph", "above_steady", "stray_above"):
        assert fb[key] == 10 * fa[key], key
    va, vb = a["verdict"], b["verdict"]
    assert (vb["piping"], vb["steady"]) == (va["piping"], va["steady"])
    head = "no piping: exit-zone mean |i| 0.412 vs i_c = 0.818"  # |grad phi| = 0.412
    assert va["sph"].startswith(head) and vb["sph"].startswith(head)
    assert b["mid_plane"] == {"y": pytest.approx(0.1), "markers": 2 * fa["markers"]}
    assert "mid_plane" not in a
    for name in ("gauges.csv", "markers.h5", "piping_head.png", "piping_gradient.png"):
        assert (tmp_path / "3d" / name).exists(), name
    header = (tmp_path / "3d" / "gauges.csv").read_text().splitlines()[0]
    assert header.startswith("t,g0(-0.12;0.1;0.4),")
