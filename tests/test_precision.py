"""float32 (the GPU production default) against float64 on the same short run.

The suite runs with x64 enabled; a float32 config builds float32 arrays, and every
traced array must stay float32 (no silent promotion), with the same physics.
"""

import numpy as np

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
