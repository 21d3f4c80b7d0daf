"""Batched runs and sweeps: a vmap batch equals the same runs one by one."""

import csv
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from porisph_jax import cases, cli, sweep
from porisph_jax import differentiable as dj
from porisph_jax.config import ConfigError, load_config
from porisph_jax.scene import build_scene

DRAINAGE = Path(__file__).resolve().parents[1] / "examples" / "calibration" / "drainage.toml"
KEYS = ("porous[0].alpha_factor", "porous[0].beta_factor", "porous[0].d50", "numerics.alpha_r")


@pytest.mark.integration
def test_vmap_batch_equals_sequential_runs():
    """Drainage (walls, free surface, porous markers, neighbour rebuilds), 3 variants of
    alpha, beta, D50 and alpha_r: one vmap batch against three runs of one compiled
    function, float64."""
    scene = build_scene(load_config(DRAINAGE))
    model = dj.Model(scene, KEYS, 40, 20, (dj.Probe("velocity"), dj.Probe("level", (0.1,))))
    thetas = np.array([[0.7, 1.3, 0.002, 0.01], [1.0, 1.0, 0.003, 0.0], [1.4, 0.6, 0.0015, 0.02]])
    batch, _, _, _ = sweep.batch_outputs(model, thetas, batched=True)
    seq, _, _, _ = sweep.batch_outputs(model, thetas, batched=False)
    assert int(np.sum(seq[0].stats.rebuilt)) > 0
    for b, s in zip(batch, seq, strict=True):
        np.testing.assert_allclose(b.particles.x, s.particles.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.particles.u, s.particles.u, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.particles.p, s.particles.p, rtol=1e-10, atol=1e-8)
        np.testing.assert_allclose(b.records, s.records, rtol=1e-12, atol=1e-14)
    # the variants differ (the batch did not run one variant three times)
    assert abs(batch[0].records[-1, 0] - batch[2].records[-1, 0]) > 1e-3


def test_parse_set():
    assert sweep.parse_set("porous[0].alpha_factor=0.8,1.2") == (
        "porous[0].alpha_factor",
        [0.8, 1.2],
    )
    assert sweep.parse_set("scene.name=a,b") == ("scene.name", ["a", "b"])
    with pytest.raises(ConfigError, match="KEY=V1"):
        sweep.parse_set("porous[0].alpha_factor")


def cli_sweep(config, sets, t_end, out) -> list[dict]:
    """``porisph sweep CONFIG --set ... --t-end T --out OUT``; the rows of sweep.csv."""
    args = ["sweep", str(config)]
    for text in sets:
        args += ["--set", text]
    assert cli.main([*args, "--t-end", str(t_end), "--out", str(out), "--quiet"]) == 0
    return list(csv.DictReader(open(out / "sweep.csv")))


@pytest.mark.integration
def test_cli_sweep_traced_and_layout(tmp_path, capsys):
    """Traced (vmapped) and layout (sequential) keys together: 2 x 2 variants."""
    out = tmp_path / "sw"
    rows = cli_sweep(
        cases.config_path("forchheimer_column"),
        ["porous[0].alpha_factor=0.5,2.0", "scene.dx=0.04,0.05"],
        0.02,
        out,
    )
    assert len(rows) == 4
    assert {r["scene.dx"] for r in rows} == {"0.04", "0.05"}
    for i in range(4):
        rec = json.loads((out / f"variant_{i:03d}" / "summary.json").read_text())
        assert rec["values"] == {
            "scene.dx": float(rows[i]["scene.dx"]),
            "porous[0].alpha_factor": float(rows[i]["porous[0].alpha_factor"]),
        }
        assert rec["batch"]["devices"] == jax.device_count()  # the batch spans them all
    # more linear drag, slower seepage, at either layout
    by = {(r["scene.dx"], r["porous[0].alpha_factor"]): float(r["u_mean_final"]) for r in rows}
    for dx in ("0.04", "0.05"):
        assert by[(dx, "2.0")] < by[(dx, "0.5")]
    assert "4 variant" in capsys.readouterr().out


def test_cli_sweep_bad_key(tmp_path, capsys):
    cfg = str(cases.config_path("forchheimer_column"))
    rc = cli.main(["sweep", cfg, "--set", "porous[0].alfa=1,2", "--out", str(tmp_path)])
    assert rc == 2
    assert "porous[0].alfa" in capsys.readouterr().err
    rc = cli.main(["sweep", cfg, "--set", "physics.nu=a,b", "--out", str(tmp_path)])
    assert rc == 2
    assert "physics.nu" in capsys.readouterr().err


@pytest.mark.integration
def test_sweep_of_a_caisson_runs_each_level_as_a_job(tmp_path):
    """A scene with basins runs every variant as the job does (basins, gauges, piping,
    the steady solver): one job folder and one sweep summary per variant, the combined
    table with the exit-zone gradients; a larger level difference gives the steady
    solver a larger exit gradient (Darcy: the gradient grows with the head drop)."""
    out = tmp_path / "sweep"
    rows = cli_sweep(cli.default_config(), ["basin[0].level=0.54,0.59"], 0.04, out)
    assert [float(r["basin[0].level"]) for r in rows] == [0.54, 0.59]
    for i, level in enumerate((0.54, 0.59)):
        job = json.loads((out / f"variant_{i:03d}" / "summary.json").read_text())
        assert job["basins"]["sea"]["target"] == level
        assert (out / f"variant_{i:03d}" / "piping_gradient.png").exists()
        swept = json.loads((out / f"variant_{i:03d}" / "sweep_summary.json").read_text())
        assert swept["values"] == {"basin[0].level": level}
    steady = [float(r["exit_mean_steady"]) for r in rows]
    assert steady[1] > steady[0] > 0.0
    assert all(np.isfinite(float(r["exit_mean_sph"])) for r in rows)


def test_sweep_of_a_job_scene_needs_an_output_folder():
    with pytest.raises(ConfigError, match="output folder"):
        sweep.sweep(load_config(cli.default_config()), {"basin[0].level": [0.55]})


def test_a_failed_job_variant_is_recorded_and_the_sweep_goes_on(tmp_path, monkeypatch, capsys):
    """A job variant that stops (simulate.SimulationError) does not end the sweep: the
    other variants run, sweep.csv lists every variant with its status (the failed one's
    cells empty), sweep.json keeps the error, and the command exits 1 naming it."""
    from porisph_jax import job, simulate

    def fake_run(cfg, out, progress=True, restart=None):
        level = cfg.basin[0].level
        if level > 0.58:
            raise simulate.SimulationError(f"non-finite value at step 7 (level {level})")
        return {"status": "finished", "n_fluid": 10, "wall_s": 1.5}

    monkeypatch.setattr(job, "run_config", fake_run)
    out = tmp_path / "sweep"
    argv = ["sweep", str(cli.default_config()), "--set", "basin[0].level=0.55,0.59,0.56"]
    assert cli.main([*argv, "--out", str(out), "--quiet"]) == 1
    assert "variant(s) 1 failed" in capsys.readouterr().err
    with open(out / "sweep.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["status"] for r in rows] == ["finished", "failed", "finished"]
    assert rows[0]["wall_s"] == "1.5" and rows[1]["wall_s"] == ""
    saved = json.loads((out / "sweep.json").read_text())
    assert "non-finite value at step 7" in saved[1]["error"]
