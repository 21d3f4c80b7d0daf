"""The scheme (porisph_jax.scheme): one method, its scene-derived kernel width and CG
coarse cells, and the thesis' method for comparison."""

import numpy as np
import pytest

from porisph_jax import kernels, scene, scheme
from porisph_jax.config import parse_config


def _cfg(dim=2, eps0=(), name="porisph"):
    lo, hi = [0.0] * dim, [0.2] * dim
    raw = {
        "scene": {"name": "s", "dim": dim, "dx": 0.02},
        "numerics": {"scheme": name},
        "fluid": [{"shape": "box", "min": lo, "max": hi}],
        "porous": [{"shape": "box", "min": lo, "max": hi, "eps0": e, "d50": 0.01} for e in eps0],
    }
    return parse_config(raw)


def test_the_pore_moment_is_the_lattice_moment_at_the_pore_spacing():
    # pore water at d / eps0^(1/D): its lattice moment c, from kernels directly
    for eps0, dim in ((0.5, 2), (0.4, 2), (0.4, 3)):
        spacing = np.asarray(eps0 ** (-1.0 / dim))
        c = float(kernels.lattice_moment_at(spacing, 1.2, dim, 1.0))
        assert scheme.pore_moment(eps0, 1.2, dim) == pytest.approx(c, rel=1e-12)


@pytest.mark.parametrize(
    "eps0, expected", [((), 1.2), ((0.5,), 1.2), ((0.8, 0.4), 1.4), ((0.35,), 1.5), ((0.2,), 1.9)]
)
def test_the_kernel_widens_for_the_smallest_porosity(eps0, expected):
    cfg = _cfg(eps0=eps0)
    hd = scheme.h_over_d(cfg)
    assert hd == expected
    if eps0:
        # the width reached holds c >= 0.9 for the smallest eps0, one step narrower not
        assert scheme.pore_moment(min(eps0), hd, 2) >= scheme.MOMENT_TARGET
        if hd > scheme.H_OVER_D_2D:
            assert scheme.pore_moment(min(eps0), hd - 0.1, 2) < scheme.MOMENT_TARGET


def test_3d_starts_at_its_own_width_and_the_thesis_keeps_1_2():
    assert scheme.h_over_d(_cfg(dim=3)) == scheme.H_OVER_D_3D == 1.3
    assert scheme.h_over_d(_cfg(dim=3, name="thesis")) == 1.2
    assert scheme.h_over_d(_cfg(eps0=(0.2,), name="thesis")) == 1.2
    # the facts of a 3D scene take it (the width its still tank is run at,
    # tests/test_step.py, integration tier)
    cfg = _cfg(dim=3)
    assert scene.scene_facts(cfg, scene.generate(cfg)[0]).h_over_d == scheme.H_OVER_D_3D


def test_coarse_cells_follow_the_scene_size():
    d = 0.01
    assert scheme.coarse_cell((0.2, 0.3), d) == 0  # under four cells of 8 d
    assert scheme.coarse_cell((0.4, 0.3), d) == 8
    # a box whose 8 d grid would hold more than MAX_COARSE_CELLS gets coarser cells
    big = (8.0, 4.0, 2.0)
    cell = scheme.coarse_cell(big, d)
    assert cell > 8 and scheme.n_coarse(big, d, cell) <= scheme.MAX_COARSE_CELLS
    assert scheme.n_coarse(big, d, cell // 2) > scheme.MAX_COARSE_CELLS


def test_the_two_schemes_differ_in_every_choice_of_the_method():
    a, b = scheme.PORISPH, scheme.THESIS
    for field in (
        "ppe_form",
        "pressure_gradient",
        "surface_offset",
        "surface_relaxation",
        "mixed_relaxation",
        "surface_wall_cover",
        "surface_dry_walls",
        "widen_kernel",
    ):
        assert getattr(a, field) != getattr(b, field), field
    assert scheme.of(_cfg()) is a and scheme.of(_cfg(name="thesis")) is b
