"""float32 (the GPU production default) against float64 on the same short run.

The suite runs with x64 enabled; a float32 config builds float32 arrays, and every
traced array must stay float32 (no silent promotion), with the same physics.
"""

import numpy as np
import pytest

from porisph_jax import simulate
from porisph_jax.config import parse_config
from porisph_jax.scene import build_scene


def _tank(dtype):
    return parse_config(
        {
            "scene": {
                "name": "tank",
                "dim": 2,
                "dx": 0.04,
                "t_end": 0.05,
                "dt": 1e-3,
                "dtype": dtype,
            },
            "numerics": {"cg_rtol": 1e-6},
            "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.4, 0.2]}],
            "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.4, 0.2]}],
        }
    )


def test_float32_matches_float64_on_a_tank_at_rest():
    runs = {}
    for dtype in ("float32", "float64"):
        scene = build_scene(_tank(dtype))
        runs[dtype] = simulate.run(scene, 0.05, chunk_steps=25)
    p32 = runs["float32"].particles
    p64 = runs["float64"].particles
    assert p32.x.dtype == np.float32 and p32.p.dtype == np.float32
    assert p64.x.dtype == np.float64
    nf = int(np.sum(np.asarray(build_scene(_tank("float64")).kind) == 0))
    rho_g_h = 1000.0 * 9.81 * 0.2
    dp = np.abs(np.asarray(p32.p[:nf], np.float64) - np.asarray(p64.p[:nf]))
    assert dp.max() < 1e-3 * rho_g_h
    dx = np.abs(np.asarray(p32.x[:nf], np.float64) - np.asarray(p64.x[:nf]))
    assert dx.max() < 1e-6
    assert runs["float32"].stats["cg_residual"].max() < 1e-5


def test_float32_raises_a_cg_tolerance_it_cannot_reach_and_says_so():
    from porisph_jax.job import F32_CG_RTOL, reachable_cg_rtol

    tight = _tank("float32").override({"numerics.cg_rtol": 1e-8})
    with pytest.warns(UserWarning, match=r"numerics.cg_rtol = 1e-08 is raised to 1e-05"):
        assert reachable_cg_rtol(tight).numerics.cg_rtol == F32_CG_RTOL
    loose, f64 = _tank("float32"), _tank("float64").override({"numerics.cg_rtol": 1e-8})
    loose = loose.override({"numerics.cg_rtol": 1e-4})
    assert reachable_cg_rtol(loose) is loose and reachable_cg_rtol(f64) is f64


@pytest.mark.integration
def test_a_float32_job_records_the_cg_tolerance_it_used(tmp_path):
    """``porisph run`` of a float32 scene with the default cg_rtol = 1e-8: the summary
    says 1e-5 was used, and CG reached it."""
    from porisph_jax import job

    cfg = _tank("float32").override({"numerics.cg_rtol": 1e-8, "scene.t_end": 0.004})
    with pytest.warns(UserWarning, match="raised to 1e-05"):
        summary = job.run_config(cfg, tmp_path / "run", progress=False)
    solver = summary["solver"]
    assert solver["cg_rtol"] == pytest.approx(1e-5, rel=1e-6)
    assert solver["cg_residual_max"] <= solver["cg_rtol"]
    assert summary["dtype"] == "float32"
