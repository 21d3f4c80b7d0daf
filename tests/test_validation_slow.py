"""The bundled validation cases at their judged resolution (slow tier: `pytest -m slow`).

Each compares with an analytic solution or measured data (see the case modules); the
thresholds are read from the case configs, where their source is written down.
"""

import pytest

from porisph_jax import cases


KNOWN_FAILURES = {
    # at its judged d = 10 mm the heads of the block's pore water stray a little past the
    # porous column's bounds: mean 3.13 mm (<= 3 mm), max 12.5 mm (<= 10 mm); it passes
    # at d = 20 mm (benchmarks/results/porous_block_at_rest_dx0.0*.json)
    "porous_block_at_rest": "head_mean_error 3.13 mm > 3 mm, head_max_error 12.5 mm > 10 mm"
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
]


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        pytest.param(n, marks=pytest.mark.xfail(reason=KNOWN_FAILURES[n], strict=True))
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
