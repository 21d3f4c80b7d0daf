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
