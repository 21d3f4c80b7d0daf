"""benchmarks/scale_3d.py: the channel-width override and the bytes-per-particle
arithmetic against the arrays of a small scene."""

from pathlib import Path

import pytest

from benchmarks import scale_3d
from porisph_jax import cases, job, neighbors
from porisph_jax.config import load_config
from porisph_jax.scene import build_scene

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.mark.parametrize("name", ["caisson3d_case1.toml", "caisson3d_case2.toml"])
def test_with_width_spans_everything_across_the_channel(name):
    cfg = scale_3d.with_width(load_config(CONFIGS / name), 0.62)
    assert all(w.max[1] == 0.62 and w.min[1] == 0.0 for w in cfg.wall)
    assert all(o.span == (0.0, 0.62) for o in (*cfg.fluid, *cfg.porous, *cfg.basin))
    assert all(g[1] == 0.31 for g in cfg.piping.gauges)
    assert cfg.piping.exit_max[1] == 0.62
    assert all(t.edge1 == (0.0, 0.62, 0.0) for t in cfg.thin_wall)


def test_model_bytes_are_the_bytes_of_the_arrays_a_run_keeps():
    cfg = job.with_resolution(cases.load_case("hydrostatic"), 0.05)
    job.enable_dtype(cfg)
    scene = build_scene(cfg)
    f = scene.facts
    nbrs = neighbors.neighbor_fn(f).allocate(
        neighbors.union_positions(scene.particles.x, scene.boundary, f)
    )
    rec = scale_3d.memory_record(scene, nbrs, None)
    measured, model = rec["measured_bytes"], rec["model_bytes"]
    assert rec["chunk_memory_analysis"] is None  # nothing compiled
    # and the scalars t (a float) and step (int32)
    assert measured["particles"] == model["particles"] + rec["itemsize"] + 4
    for part in ("boundary", "markers", "neighbours"):
        assert measured[part] == model[part], part
    assert rec["neighbour_rows"] == f.n_fluid + 2 * f.n_solid


def test_estimates_scale_with_the_composition():
    per = scale_3d.estimate_bytes(1.0, 100.0, 300.0, 10.0, 0.75, 2.0)
    assert per == pytest.approx(0.75 * 100 + 0.25 * 300 + 2 * 10)
    assert scale_3d.estimate_bytes(1e6, 100.0, 300.0, 10.0, 0.75, 2.0) == pytest.approx(1e6 * per)
    assert scale_3d.largest_fitting(16 * scale_3d.GiB, per) == 16 * 2**30 // per
    keep = scale_3d.model_bytes(3, 4, 1, 0, 0, 100)
    assert keep["neighbours"] == 4 * 100 + 3 * 4 and keep["cg"] == 100 * 8 + 4 + 1 + 24
