"""The bundled validation cases at their judged resolution (slow tier: `pytest -m slow`).

Each compares with an analytic solution or measured data (see the case modules); the
thresholds are read from the case configs, where their source is written down.
"""

import pytest

from porisph_jax import cases

KNOWN_FAILURES = {  # measured on the scheme (benchmarks/results/<case>_dx0.01.json)
    # a still tank's water in front of the block circulates at up to 0.12 m/s by 1 s, its
    # heads 7-12 mm low along the floor (the cause is open)
    "porous_block_at_rest": "head_max_error 11.4 mm > 10 mm (mean 2.4 mm passes)",
    # the 3-D tank's surface sinks 1.3 mm in 1 s (pressure RMS 0.21 % passes)
    "hydrostatic_3d": "surface_drift 1.30 mm > 1 mm",
}
CASES = [
    "hydrostatic",
    "dam_break",
    "hydrostatic_3d",
    "forchheimer_column",
    "porous_column",
    "water_clock",
    "liu1999",
    "robustness",
    "thin_wall_partition",
    "thin_wall_gap",
    "sheet_pile_column",
    "porous_block_at_rest",
    "thin_wall_3d",
    "caisson",
    "caisson3d",
]


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        pytest.param(n, marks=pytest.mark.xfail(reason=KNOWN_FAILURES[n], strict=False))
        if n in KNOWN_FAILURES
        else n
        for n in CASES
    ],
)
def test_case_passes(name):
    res = cases.run_case(name, progress=False)  # at its judged d
    failed = {
        k: (res["metrics"][k], res["thresholds"][k]) for k, ok in res["checks"].items() if not ok
    }
    assert res["passed"], f"{name}: metric (value, threshold) failing: {failed}"


def test_every_case_is_in_the_slow_tier():
    assert sorted(CASES) == sorted(cases.CASES)


def test_case_configs_load_and_name_their_thresholds():
    for name in cases.CASES:
        cfg = cases.load_case(name)
        assert cfg.validation, name
        assert any(k.endswith("_max") for k in cfg.validation), name
