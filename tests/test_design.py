"""The sheet-pile design study (``design``) on the caisson section, coarse (h = 20 mm).

- The batched solves (pile cuts and levels as arrays, one vmap) give what the steady
  solver gives for each design built as its own section (``seepage.solve``).
- d(exit-zone mean |i|)/d(dH, alpha, beta) by forward-mode differentiation through the
  Picard iteration agrees with central finite differences (1e-4 relative).
- At the critical level difference the steady solver's exit-zone mean equals i_c.
- The chosen design reaches the target with the least total pile length; its
  neighbours lie next to it along the tip height; deeper piles raise the safety factor.
- ``porisph design`` writes the tables, the record and the figures; bad [design] input
  names the key; the notebook runs.
"""

import dataclasses
import json
import math
import re
from pathlib import Path

import jax
import numpy as np
import pytest
from config_edits import DELETE, edited

from porisph_jax import assessment, cli, design, seepage
from porisph_jax.config import ConfigError, load_config, parse_config

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "sheet_pile_design.toml"
SMALL = """[design]
tips = [0.39, 0.31, 0.23]
sea_x = [0.01]
harbour_x = [0.17]
layouts = ["harbour", "both"]
level_differences = [0.1, 0.15]
level_difference = 0.1
target_safety = 4.0
h = 0.02
"""


@pytest.fixture(scope="module")
def cfg():
    full = load_config(CONFIG).to_dict()
    full["design"] = {
        "tips": [0.39, 0.31, 0.23],
        "sea_x": [0.01],
        "harbour_x": [0.17],
        "layouts": ["harbour", "both"],
        "level_differences": [0.1, 0.15],
        "level_difference": 0.1,
        "target_safety": 4.0,
        "h": 0.02,
    }
    return parse_config(full, "<small design>")


@pytest.fixture(scope="module")
def study(cfg):
    return design.make_study(cfg)


@pytest.fixture(scope="module")
def result(cfg):
    return design.run(cfg)


def _single(study, geom, dh, **kw):
    """The design as its own section (seepage.solve builds its stencil from the piles)."""
    low = float(study.problem.low)
    levels = tuple((a, b, low + dh if lev > low else lev) for a, b, lev in study.section.levels)
    section = dataclasses.replace(study.section, sheet_piles=geom.piles, levels=levels)
    return seepage.solve(section, study.grid.h, **kw)


def test_batched_designs_match_the_single_solver(study, result):
    """Exit-zone mean and max |i| and the discharge of the vmapped solves against
    seepage.solve of each design's own section (same tolerances)."""
    geoms = design.geometries(study.cfg.design, 0.43)
    rows = [result["designs"][k] for k in (0, 3, 13)]  # none, harbour, both; 2 levels
    for r in rows:
        res = _single(study, geoms[r["geometry"]], r["dH"], tol=design.TOL, cg_rtol=design.CG_RTOL)
        zone = res.exit_zone(study.zone)
        inflow, outflow = res.boundary_flux()
        assert r["mean_abs"] == pytest.approx(zone.mean_abs, rel=1e-9)
        assert r["max_abs"] == pytest.approx(zone.max_abs, rel=1e-9)
        assert r["discharge"] == pytest.approx(inflow, rel=1e-9)
        assert inflow == pytest.approx(outflow, rel=1e-6)  # steady: what enters leaves
    assert [r["layout"] for r in rows] == ["none", "harbour", "both"]
    assert len({r["dH"] for r in rows}) == 2


def test_gradients_match_central_differences(study):
    """AD (forward mode through Picard and CG) against central differences, step 1e-4
    relative, both at tight tolerances (float64); the tip height z_tip inside a cell
    (a partly open face)."""
    geom = design.Geometry("harbour", None, 0.17, 0.305, 0.43)  # faces at 0.30, 0.32
    tight = {"tol": 1e-12, "cg_rtol": 1e-14}
    ad = design.gradients(study, geom, 0.1, **tight)
    columns = design.pile_columns(study, geom)
    p, h, g, zc = study.problem, study.grid.h, study.section.g, study.grid.z
    theta = np.array([0.1, study.alpha, study.beta, geom.tip])
    steps = 1e-4 * theta
    thetas = np.concatenate([theta + np.diag(steps), theta - np.diag(steps), theta[None]])

    @jax.jit
    @jax.vmap
    def mean(t):
        closed = design.closure(columns, zc, t[3], 0.43, h)
        return design.measures(p, closed, t[0], t[1], t[2], h, g, **tight).mean_abs

    f = np.asarray(mean(thetas))
    assert ad["mean_abs"] == pytest.approx(f[8], rel=1e-12)
    fd = (f[:4] - f[4:8]) / (2.0 * steps)
    for k, name in enumerate(("dH", "alpha", "beta", "tip")):
        assert ad[name] == pytest.approx(fd[k], rel=1e-4), name
    assert ad["dH"] > 0.0  # a larger level difference drives a larger exit gradient
    assert ad["tip"] > 0.0  # a higher tip (a shorter pile) too


def test_closure_is_the_pile_cut_for_tips_on_grid_faces(cfg):
    """closure() closes the faces pile_cuts closes, wholly, for tips and top on grid
    faces (h = 10 mm), and a face in part for a tip inside a cell."""
    study = design.make_study(cfg, 0.01)
    base = np.asarray(study.problem.base.link)
    zc = study.grid.z
    for tip in (0.30, 0.26, 0.20):
        geom = design.Geometry("both", 0.01, 0.17, tip, 0.43)
        closed = design.closure(design.pile_columns(study, geom), zc, tip, 0.43, study.grid.h)
        cut = design.cuts_of(study, [geom])[0]
        a = np.asarray(design.stencil_with(study.problem, closed, 0.1).link)
        b = np.asarray(design.stencil_with(study.problem, cut, 0.1).link)
        np.testing.assert_array_equal(a[base], b[base])
    half = design.closure(np.array([True]), np.array([0.31]), 0.305, 0.43, 0.02)
    assert float(half[0, 0]) == pytest.approx(0.75)


def test_critical_level_brings_the_exit_mean_to_i_c(study, result):
    """seepage.solve at the study's dH_c of two geometries: exit-zone mean |i| = i_c."""
    geoms = design.geometries(study.cfg.design, 0.43)
    for k in (0, 2):
        row = result["geometries"][k]
        res = _single(study, geoms[k], row["dH_critical"])
        assert res.exit_zone(study.zone).mean_abs == pytest.approx(study.i_c, rel=1e-5)
    deeper = [r["dH_critical"] for r in result["geometries"] if r["layout"] == "harbour"]
    assert np.all(np.diff(deeper) > 0.0)  # deeper tips hold a larger level difference


def test_chosen_design_is_the_least_pile_length_that_meets_the_target(result):
    at = [r for r in result["designs"] if r["dH"] == result["level_difference"]]
    chosen, target = result["chosen"], result["target_safety"]
    assert chosen is not None and chosen["safety_factor"] >= target
    shorter = [r for r in at if r["length"] < chosen["length"]]
    assert shorter and all(r["safety_factor"] < target for r in shorter)
    same = [r for r in at if r["length"] == chosen["length"]]
    assert chosen["safety_factor"] == max(r["safety_factor"] for r in same)
    for r in result["neighbours"]:
        assert (r["layout"], r["sea_x"], r["harbour_x"]) == (
            chosen["layout"],
            chosen["sea_x"],
            chosen["harbour_x"],
        )
    tips = sorted({r["tip"] for r in at if r["tip"] is not None})
    k, n = tips.index(chosen["tip"]), len(tips)
    lo = min(max(k - 1, 0), n - 3)  # the next tips on both sides, or two on one at an end
    assert sorted(tips.index(r["tip"]) for r in result["neighbours"]) == [
        j for j in range(lo, lo + 3) if j != k
    ]
    for r in at:  # the safety factors: i_c over the mean and over the max
        assert r["safety_factor"] == pytest.approx(result["i_c"] / r["mean_abs"], rel=1e-12)
        assert r["min_safety_factor"] <= r["safety_factor"]
        assert r["piping"] == (r["mean_abs"] > result["i_c"]) and r["converged"]


def test_deeper_piles_raise_the_safety_factor(result):
    for layout in ("harbour", "both"):
        rows = [r for r in result["designs"] if r["layout"] == layout and r["dH"] == 0.1]
        sf = [r["safety_factor"] for r in sorted(rows, key=lambda r: r["depth"])]
        assert np.all(np.diff(sf) > 0.0), layout


def test_choose_without_a_design_that_meets_the_target():
    rows = [{"length": 0.0, "safety_factor": 1.0}, {"length": 0.1, "safety_factor": 2.0}]
    assert design.choose(rows, 3.0) is None
    assert design.choose(rows, 2.0) == 1
    assert design.choose(rows, 0.5) == 0


def test_cli_writes_the_tables_the_record_and_the_figures(tmp_path, capsys):
    text = CONFIG.read_text().split("\n[design]\n")[0] + "\n" + SMALL
    path = tmp_path / "small.toml"
    path.write_text(text)
    out = tmp_path / "out"
    assert cli.main(["design", str(path), "--out", str(out), "--quiet"]) == 0
    assert "chosen harbour x=0.17" in capsys.readouterr().out
    record = json.loads((out / "design.json").read_text())
    lines = (out / "design.csv").read_text().splitlines()
    assert len(lines) == 1 + len(record["designs"]) == 1 + 7 * 2
    assert len((out / "critical_levels.csv").read_text().splitlines()) == 1 + 7
    for name in ("safety_factor.png", "critical_level.png", "head_chosen.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    assert record["chosen"]["tip"] in (0.39, 0.31, 0.23)


def test_cli_without_a_design_table_names_it(capsys):
    assert cli.main(["design", str(ROOT / "configs" / "caisson_case1.toml")]) == 2
    assert "design: missing" in capsys.readouterr().err


def test_sph_config_puts_the_piles_and_the_level(cfg, result):
    row = result["chosen"]
    sph = design.sph_config(cfg, {**row, "dH": 0.15}, 0.02)
    assert [(w.start, w.end) for w in sph.thin_wall] == [
        ((row["harbour_x"], row["tip"]), (row["harbour_x"], 0.43))
    ]
    assert sorted(b.level for b in sph.basin) == pytest.approx([0.465, 0.615])
    assert sph.scene.dx == 0.02


@pytest.mark.parametrize(
    "change, path, words",
    [
        (("design.tips", [0.5]), "design.tips[0]", "below the piles' top"),
        (("design.layouts", ["sea"]), "design.sea_x", "needs at least one sea-side"),
        (("design.layouts", ["pile"]), "design.layouts[0]", "one of 'sea', 'harbour', 'both'"),
        (("design.tipz", [0.3]), "design.tipz", "did you mean 'tips'"),
        (("design.level_difference", -0.1), "design.level_difference", "> 0"),
        (("design.level_differences", 0.1), "design.level_differences", "must be a list"),
        (("design.target_safety", 0.0), "design.target_safety", "> 0"),
        (("design.tips", DELETE), "design.tips", "missing key 'tips'"),
    ],
)
def test_bad_design_input_names_the_key(change, path, words):
    base = load_config(CONFIG).to_dict()
    base["design"] = {"tips": [0.3], "harbour_x": [0.17], "layouts": ["harbour"]}
    with pytest.raises(ConfigError, match=r".*") as err:
        parse_config(edited(base, change), "bad.toml")
    assert f"bad.toml: {path}:" in str(err.value) and words in str(err.value)


def test_design_needs_the_exit_box():
    base = load_config(CONFIG).to_dict()
    base["piping"] = {k: v for k, v in base["piping"].items() if not k.startswith("exit")}
    with pytest.raises(ConfigError, match=r"design: \[design\] needs the exit zone"):
        parse_config(base, "bad.toml")


def test_design_table_round_trips():
    cfg = load_config(CONFIG)
    assert parse_config(cfg.to_dict(), cfg.source) == cfg
    assert cfg.design.top is None and design.pile_top(cfg) == 0.43
    assert design.levels_of(cfg.design) == (0.05, 0.1, 0.15)
    assert len(design.geometries(cfg.design, 0.43)) == 1 + 7 * (2 + 2 + 4)
    assert not math.isnan(assessment.section_from_config(cfg).critical_gradient())


@pytest.mark.integration
def test_notebook_runs(tmp_path, monkeypatch):
    """The notebook top to bottom at h = 10 mm (the tips on grid faces) on a small
    design grid."""
    pytest.importorskip("nbclient")
    from test_notebooks import _outputs, _run_notebook

    monkeypatch.setenv("PORISPH_NB_DESIGN_H", "0.01")
    monkeypatch.setenv("PORISPH_NB_DESIGN_SMALL", "1")
    nb = _run_notebook(ROOT / "notebooks" / "sheet_pile_design.ipynb", tmp_path, monkeypatch)
    images, text = _outputs(nb)
    assert len(images) >= 3, "the notebook drew fewer than three figures"
    assert "chosen: harbour pile(s)" in text
    ad, fd = re.search(r"AD ([-0-9.e]+), central difference ([-0-9.e]+)", text).groups()
    assert float(ad) == pytest.approx(float(fd), rel=1e-2)
