"""The main job: the caisson breakwater (configs/caisson_case1.toml), its basins, gauges
and assessment; the channel length does not change the answer (slow)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from porisph_jax import cli, job
from porisph_jax.cases import config_path
from porisph_jax.config import load_config


@pytest.mark.integration
def test_porisph_run_without_config_runs_caisson_case1(tmp_path):
    out = tmp_path / "run"
    code = cli.main(["run", "--t-end", "0.05", "--out", str(out), "--quiet"])
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scene"] == "caisson_case1" and summary["status"] == "finished"
    assert set(summary["basins"]) >= {"sea", "harbour", "moved_total"}
    piping = summary["piping"]
    assert len(piping["gauges"]["sph"]) == len(piping["gauges"]["steady"]) == 17
    assert np.all(np.isfinite(piping["gauges"]["sph"]))
    assert piping["exit_zone"]["steady"]["n_points"] > 0
    assert "verdict" in piping and "criterion" in piping["verdict"]
    for name in (
        "caisson_case1.xdmf",
        "gauges.csv",
        "markers.h5",
        "piping_head.png",
        "piping_gradient.png",
        "piping_velocity.png",
        "checkpoint.h5",
    ):
        assert (out / name).exists(), name


def _longer_channel(cfg, extra: float):
    """The same section with both channels ``extra`` metres longer (tank, water, basins)."""
    d = cfg.to_dict()
    tank = d["wall"][0]
    tank["min"][0] -= extra
    tank["max"][0] += extra
    verts = d["fluid"][0]["vertices"]
    for v in verts:
        if v[0] <= -1.2 + 1e-9:
            v[0] -= extra
        elif v[0] >= 1.4 - 1e-9:
            v[0] += extra
    d["basin"][0]["x_min"] -= extra
    d["basin"][1]["x_max"] += extra
    return cfg.override({"wall": d["wall"], "fluid": d["fluid"], "basin": d["basin"]})


@pytest.mark.slow
def test_channel_length_does_not_change_the_gauge_heads(tmp_path):
    """Basins 0.4 m longer on both sides: the gauge heads (window means) agree within
    2 mm (d = 20 mm, 0.6 s; the gauge tolerance against the steady solver is 5 mm RMS)."""
    base = load_config(cli.default_config())
    base = base.override({"scene.t_end": 0.6, "piping.average_from": 0.3})
    heads = []
    for k, cfg in enumerate((base, _longer_channel(base, 0.4))):
        s = job.run_config(cfg, tmp_path / str(k), progress=False)
        heads.append(np.array(s["piping"]["gauges"]["sph"]))
    diff = np.abs(heads[1] - heads[0])
    print(
        f"channel +0.4 m: max gauge difference {1e3 * diff.max():.2f} mm, RMS "
        f"{1e3 * np.sqrt(np.mean(diff**2)):.2f} mm"
    )
    assert diff.max() < 2e-3, diff


@pytest.mark.integration
def test_float32_caisson_job_runs_its_float64_steady_solver(tmp_path):
    # a fresh process (x64 off, as for a user): the float32 SPH run and the float64
    # steady solver of the same job (job.enable_dtype), without a traceback
    text = config_path("caisson").read_text()
    cfg_file = tmp_path / "case1_f32.toml"
    cfg_file.write_text(text.replace('dtype = "float64"', 'dtype = "float32"'))
    assert 'dtype = "float32"' in cfg_file.read_text()
    out = tmp_path / "run"
    args = ["run", str(cfg_file), "--t-end", "0.05", "--out", str(out), "--quiet"]
    code = f"import sys; from porisph_jax import cli; sys.exit(cli.main({args!r}))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["dtype"] == "float32" and summary["status"] == "finished"
    assert np.all(np.isfinite(summary["piping"]["gauges"]["steady"]))
    assert np.all(np.isfinite(summary["piping"]["gauges"]["sph"]))
