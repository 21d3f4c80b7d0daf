"""``porisph bench`` (porisph_jax.bench), the GPU script's entry and the PPE-vs-CSR
comparison (benchmarks/ppe_operator.py), at tiny sizes on the CPU."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import ppe_operator
from porisph_jax import bench, cases, cli, job
from porisph_jax.scene import build_scene

ROOT = Path(__file__).resolve().parents[1]
FIELDS = {
    "case", "dx", "dtype", "n_particles", "steps", "repeats", "wall_s", "wall_s_runs",
    "compile_s", "particle_steps_per_s", "cg_iters_median", "cg_iters_max", "rebuild_share",
    "metrics", "passed", "primary_metric", "machine",
}  # fmt: skip


def _readme(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"head\n{bench.BEGIN}\nold\n{bench.END}\ntail\n")
    return readme


@pytest.mark.integration
def test_bench_command_writes_records_table_and_plot(tmp_path):
    results, docs, readme = tmp_path / "results.json", tmp_path / "docs", _readme(tmp_path)
    argv = ["bench", "hydrostatic", "--dx", "0.05", "--dtype", "float32", "--t-end", "0.05"]
    argv += ["--repeats", "2", "--quiet", "--results", str(results), "--docs", str(docs)]
    assert cli.main([*argv, "--readme", str(readme)]) == 0
    (rec,) = json.loads(results.read_text())["records"]
    assert FIELDS <= set(rec)
    assert rec["case"] == "hydrostatic" and rec["dtype"] == "float32" and rec["repeats"] == 2
    assert rec["wall_s"] == pytest.approx(float(np.median(rec["wall_s_runs"])))
    assert rec["particle_steps_per_s"] == pytest.approx(
        rec["n_particles"] * rec["steps"] / rec["wall_s"]
    )
    assert rec["primary_metric"] == "pressure_rms" and rec["metrics"]["pressure_rms"] > 0
    assert rec["cg_iters_max"] >= rec["cg_iters_median"] > 0
    assert 0.0 <= rec["rebuild_share"] <= 1.0
    assert rec["machine"]["cores"] and rec["machine"]["jax"]
    assert (docs / "bench_hydrostatic.png").stat().st_size > 0
    md = (docs / "benchmarks.md").read_text()
    assert "| hydrostatic | 0.05 | float32 |" in md and "bench_hydrostatic.png" in md
    body = readme.read_text()
    assert "old" not in body and "| hydrostatic | 0.05 |" in body and body.endswith("tail\n")
    # rendering again from the file alone gives the same table
    assert cli.main(["bench", "--render", "--results", str(results), "--docs", str(docs),
                     "--readme", str(readme)]) == 0  # fmt: skip
    assert readme.read_text() == body


def test_merge_replaces_the_same_case_d_and_dtype():
    old = [{"case": "a", "dx": 0.02, "dtype": "float32", "v": 1},
           {"case": "a", "dx": 0.01, "dtype": "float32", "v": 1}]  # fmt: skip
    new = [{"case": "a", "dx": 0.02, "dtype": "float32", "v": 2}]
    merged = bench.merge(old, new)
    assert [(r["dx"], r["v"]) for r in merged] == [(0.02, 2), (0.01, 1)]


@pytest.mark.integration
def test_gpu_script_runs_the_3d_scenes_at_tiny_size(tmp_path):
    """The 3D caisson (benchmarks/scale_3d.py, one timed step at d = 40 mm across 0.2 m)
    and the 3D column (scene3d) of the GPU script, on the CPU."""
    out, caisson = tmp_path / "gpu.json", tmp_path / "caisson.json"
    env = dict(
        os.environ,
        PYTHON=sys.executable,
        PORISPH_SKIP_INSTALL="1",
        PORISPH_BENCH_OUT=str(out),
        PORISPH_BENCH_ARGS="--dx 0.04 0.033 --steps 2 --repeats 1",
        PORISPH_CAISSON3D_OUT=str(caisson),
        PORISPH_CAISSON3D_ARGS="--dx 0.04 --width 0.2 --steps 1 --repeats 1",
        JAX_PLATFORMS="cpu",
    )
    subprocess.run(["bash", str(ROOT / "benchmarks" / "gpu_run.sh")], env=env, check=True)
    recs = json.loads(out.read_text())["records"]
    assert [r["dx"] for r in recs] == [0.04, 0.033]
    assert all(r["dim"] == 3 and r["steps"] == 2 and FIELDS <= set(r) for r in recs)
    assert recs[0]["n_particles"] < recs[1]["n_particles"]
    (run,) = json.loads(caisson.read_text())["runs_3d"]
    assert (run["dx"], run["width"], run["dtype"], run["stage"]) == (0.04, 0.2, "float32", "done")
    assert run["step_s"] > 0 and run["cg_iters_median"] > 0 and run["projected_flow_hours"] > 0


def test_csr_matrix_is_the_matrix_free_operator():
    cfg = job.with_resolution(cases.load_case("hydrostatic"), 0.05)  # float64
    system = ppe_operator.scene_system(build_scene(cfg))
    a = ppe_operator.to_csr(system)
    v = np.random.default_rng(1).standard_normal(a.shape[0])
    want = np.asarray(ppe_operator.ppe.matvec(system, jnp.asarray(v)))
    scale = np.abs(want).max()
    assert np.abs(a @ v - want).max() <= 1e-12 * scale
    y = ppe_operator.csr_kernel(a, v, 1)()  # the timed kernel is the same product
    assert np.abs(y - want).max() <= 1e-12 * scale
    # the diagnostics' compacted and cell-ordered operators are the same matrix
    compact = ppe_operator.compact(system)
    assert compact.j.shape[1] < system.j.shape[1]
    assert np.abs(np.asarray(ppe_operator.ppe.matvec(compact, jnp.asarray(v))) - want).max() <= (
        1e-12 * scale
    )
    assert a.nnz < system.coef.size + a.shape[0]
