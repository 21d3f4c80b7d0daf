"""The bundled validation cases at their judged resolution (slow tier: `pytest -m slow`).

Each compares with an analytic solution or measured data (see the case modules); the
thresholds are read from the case configs, where their source is written down.
"""

import pytest

from porisph_jax import cases


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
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
    ],
)
def test_case_passes(name):
    target = cases.load_case(name).validation.get("target_dx")  # judged only at that d
    res = cases.run_case(name, dx=target, progress=False)
    failed = {
        k: (res["metrics"][k], res["thresholds"][k]) for k, ok in res["checks"].items() if not ok
    }
    assert res["passed"], f"{name}: metric (value, threshold) failing: {failed}"


def test_case_configs_load_and_name_their_thresholds():
    for name in cases.CASES:
        cfg = cases.load_case(name)
        assert cfg.validation, name
        assert any(k.endswith("_max") for k in cfg.validation), name
