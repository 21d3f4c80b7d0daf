"""The 3D caissons (configs/caisson3d_case1.toml, _case2.toml): the 2D sections extruded
across a channel, with the 2D files' [piping] on the mid-plane; laid as five rows of the
2D water, and a few steps at d = 40 mm (slow)."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from porisph_jax import assessment, basins, geometry, simulate
from porisph_jax.config import BasinSpec, SceneConfig, load_config
from porisph_jax.scene import build_scene, generate

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
CASES = [
    ("caisson_case1.toml", "caisson3d_case1.toml"),
    ("caisson_case2.toml", "caisson3d_case2.toml"),
]
W = 0.1  # the channel width of the files [m]


def with_width(cfg: SceneConfig, width: float) -> SceneConfig:
    """The same 3D caisson across a channel ``width`` [m] wide (y from 0 to width): the
    tank, the caisson, the prisms' and basins' spans, the thin walls, the mid-plane
    gauges and the exit box across the channel."""
    d = cfg.to_dict()
    d["wall"][0]["max"][1] = d["wall"][1]["max"][1] = width
    for item in d["fluid"] + d["porous"] + d["basin"]:
        item["span"] = [0.0, width]
    for gauge in d["piping"]["gauges"]:
        gauge[1] = 0.5 * width
    d["piping"]["exit_max"][1] = width
    for wall in d.get("thin_wall", []):
        wall["edge1"] = [0.0, width, 0.0]
    keys = ("wall", "fluid", "porous", "basin", "piping", "thin_wall")
    return cfg.override({k: d[k] for k in keys if k in d})


def _pair(case):
    flat, deep = (load_config(CONFIGS / name) for name in case)
    return flat, deep


@pytest.mark.parametrize("case", CASES, ids=["case1", "case2"])
def test_the_3d_caisson_is_the_2d_section_across_the_channel(case):
    """Same levels, mound, material, caisson and piles in x-z; the tank, the caisson, the
    mound, the water, the basins, the piles and the exit box span the channel; [piping]
    is the 2D one's with the 17 gauges on y = W / 2."""
    flat, deep = _pair(case)
    assert deep.dim == 3 and deep.scene.dx == flat.scene.dx
    for key in ("t_end", "dt", "output_every", "dtype"):
        assert getattr(deep.scene, key) == getattr(flat.scene, key)
    assert deep.numerics == flat.numerics
    (tank2, box2), (tank3, box3) = flat.wall, deep.wall
    for a, b in ((tank2, tank3), (box2, box3)):
        assert (b.min[0], b.min[2], b.max[0], b.max[2]) == a.min + a.max
        assert (b.min[1], b.max[1], b.condition, b.shape) == (0.0, W, a.condition, a.shape)
    for a, b in ((flat.porous[0], deep.porous[0]), (flat.fluid[0], deep.fluid[0])):
        assert b.shape == "prism" and b.vertices == a.vertices and b.span == (0.0, W)
    for a, b in zip(flat.basin, deep.basin, strict=True):
        assert b == BasinSpec(a.x_min, a.x_max, a.level, a.name, span=(0.0, W))
    m2, m3 = flat.porous[0], deep.porous[0]
    assert (m3.eps0, m3.d50, m3.gs) == (m2.eps0, m2.d50, m2.gs)
    p2, p3 = flat.piping, deep.piping
    assert [(g[0], g[2]) for g in p3.gauges] == list(p2.gauges)
    assert all(g[1] == 0.5 * W for g in p3.gauges)
    assert (p3.exit_min[0], p3.exit_min[2], p3.exit_max[0], p3.exit_max[2]) == (
        p2.exit_min + p2.exit_max
    )
    assert (p3.exit_min[1], p3.exit_max[1]) == (0.0, W)
    for key in ("datum", "average_from", "steady_tolerance"):
        assert getattr(p3, key) == getattr(p2, key)
    assert len(deep.thin_wall) == len(flat.thin_wall)
    for a, b in zip(flat.thin_wall, deep.thin_wall, strict=True):
        assert (b.origin[0], b.origin[2]) == a.start and b.origin[1] == 0.0
        assert b.edge1 == (0.0, W, 0.0) and b.edge2 == pytest.approx(
            (0.0, 0.0, a.end[1] - a.start[1])
        )


@pytest.mark.parametrize("case", CASES, ids=["case1", "case2"])
def test_the_steady_section_of_the_3d_caisson_is_the_2d_one(case):
    """The steady solver's section of the 3D file (the prism's polygon, the caisson's and
    the piles' x-z extent, the basin levels) is the 2D file's, and so is its exit box in
    x-z."""
    flat, deep = _pair(case)
    s2, s3 = (assessment.section_from_config(c) for c in (flat, deep))
    for f in dataclasses.fields(s2):
        a, b = getattr(s2, f.name), getattr(s3, f.name)
        if isinstance(a, tuple):  # the piles' tops are 0.23 + 0.2 in 3D: to round-off
            np.testing.assert_allclose(np.asarray(b, float), np.asarray(a, float), atol=1e-12)
        else:
            assert a == b, f.name
    zone2, zone3 = assessment.exit_zone(flat), assessment.exit_zone(deep)
    assert assessment.section_zone(zone3) == zone2


@pytest.mark.parametrize("case", CASES, ids=["case1", "case2"])
def test_the_3d_caisson_lays_five_rows_of_the_2d_open_water(case):
    """At d = 20 mm the open water is the 2D section's (both without their basins'
    top-up), once per lattice row across the 0.1 m channel; the pore water holds W times
    the 2D pore water (its lattice d / eps0^(1/3) is not the 2D one's) to 2 %."""
    flat, deep = (cfg.replace(basin=()) for cfg in _pair(case))
    p2, _ = generate(flat)
    p3, _ = generate(deep)
    mound2 = flat.porous[0].geometry()
    mound3 = deep.porous[0].geometry()
    x2, x3 = p2.x[: p2.n_fluid], p3.x[: p3.n_fluid]
    pores2, pores3 = mound2.contains(x2), mound3.contains(x3)
    assert (~pores3).sum() == 5 * (~pores2).sum()
    np.testing.assert_allclose(np.unique(x3[~pores3, 1].round(12)), [0.01, 0.03, 0.05, 0.07, 0.09])
    water2, water3 = p2.water[: p2.n_fluid], p3.water[: p3.n_fluid]
    assert water3[pores3].sum() == pytest.approx(W * water2[pores2].sum(), rel=0.02)
    # thin-wall particles: five rows and the three-cell continuation past each side wall
    assert isinstance(mound3, geometry.Prism) and p3.n_thin == (5 + 2 * 3) * p2.n_thin


def test_the_3d_basins_fill_the_channel_to_their_levels():
    """The initial fill brings both basins to their levels within one particle (d^3 over
    the plan area: the fill matches the volume of the whole water body, the slopes'
    water included, to half a particle of its top layer)."""
    cfg = _pair(CASES[0])[1]
    ps, notes = generate(cfg)
    x, water = ps.x[: ps.n_fluid], ps.water[: ps.n_fluid]
    one = cfg.dx**3 / min(b.area for b in cfg.basin)
    targets = [b.level for b in cfg.basin]
    assert basins.levels(x, water, cfg.basin) == pytest.approx(targets, abs=one)
    assert any("basin 'sea' filled to its level 0.565 m" in m for m in notes.messages)


@pytest.mark.slow  # a minute for both: the 3D porous scene's compile
@pytest.mark.parametrize("case", CASES, ids=["case1", "case2"])
def test_the_3d_caisson_runs_a_few_steps_at_d_40mm(case):
    """Five steps at d = 40 mm across a 0.2 m channel (the narrowest tank of 5 d; 0.1 m
    is refused at this d): finite, nobody leaves, the start-up speeds below 0.5 m/s."""
    cfg = with_width(_pair(case)[1], 0.2).replace(dx=0.04, dt=4e-3)
    scene = build_scene(cfg)
    result = simulate.run(scene, 5 * float(scene.params.dt), chunk_steps=5)
    nf = scene.facts.n_fluid
    u = np.asarray(result.particles.u[:nf])
    assert int(result.particles.step) == 5 and result.n_outside == 0
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(np.asarray(result.particles.p)))
    assert np.linalg.norm(u, axis=1).max() < 0.5


def test_the_case_lays_probes_at_every_gauge_on_each_plane_across_the_width():
    """cases.caisson3d: a [[probe]] per gauge and plane y, at the gauge's (x, z)."""
    from porisph_jax.cases import caisson3d

    cfg = _pair(CASES[0])[1]
    ys = cfg.validation["width_probe_y"]
    probed = caisson3d.with_width_probes(cfg, ys)
    assert len(probed.probe) == len(cfg.probe) + 17 * len(ys)
    by_name = {q.name: q.point for q in probed.probe}
    for g, (x, _, z) in enumerate(cfg.piping.gauges):
        for j, y in enumerate(ys):
            assert by_name[caisson3d.probe_name(g, j)] == (x, y, z)
    assert all(0.0 < y < W for y in ys)


def test_the_case_reads_window_means_across_the_width_from_probes_csv(tmp_path):
    """The window means of the probes' heads from probes.csv (outputs' columns), and each
    gauge's range across y."""
    from porisph_jax import outputs
    from porisph_jax.cases import caisson3d

    cfg = caisson3d.with_width_probes(_pair(CASES[0])[1].replace(probe=()), [0.02, 0.08])
    header = outputs.probe_header(cfg)
    n = len(cfg.probe)
    t = np.array([0.0, 0.5, 1.0, 1.5])
    heads = 0.1 + 0.001 * np.arange(n)[None, :] + t[:, None]  # head grows with t
    rows = []
    for k, ti in enumerate(t):
        values = np.zeros((n, 6))  # head, pressure, u_x, u_y, u_z, porosity
        values[:, 0] = heads[k]
        rows.append(",".join(f"{v:.12g}" for v in [ti, 10 * k, *values.ravel()]))
    path = tmp_path / outputs.PROBES_FILE
    path.write_text(",".join(header) + "\n" + "\n".join(rows) + "\n")
    names = [caisson3d.probe_name(g, j) for g in range(17) for j in range(2)]
    got = caisson3d.window_heads(path, names, 0.5)
    np.testing.assert_allclose(got, heads[1:].mean(axis=0), atol=1e-12)
    spread = caisson3d.width_variation(got.reshape(17, 2))
    np.testing.assert_allclose(spread, 0.001, atol=1e-12)
    with pytest.raises(ValueError, match="no row"):
        caisson3d.window_heads(path, names, 2.0)


def test_the_case_judges_its_four_bounds_and_compares_with_the_2d_run():
    """The judged metrics and their bounds from the [validation] table; a case's metrics
    from the 3D and 2D summaries."""
    from porisph_jax.cases import caisson3d

    val = _pair(CASES[0])[1].validation
    bounds = caisson3d.thresholds(val)
    assert bounds["gauge_rms_steady_case1"] == 8e-3 and bounds["gauge_rms_2d_case2"] == 3e-3
    assert bounds["width_variation_case1"] == 2e-3 and bounds["sheet_pile_ratio_sph"] == 0.3
    assert len(bounds) == 7

    def summary(sph, exit_mean):
        zone = {"sph": {"mean_abs": exit_mean}, "steady": {"mean_abs": 0.33}}
        zone["mean_abs_ratio"] = exit_mean / 0.33
        gauges = {"sph": sph, "rms": 0.004, "max": 0.006, "window_std_max": 0.001}
        piping = {"gauges": gauges, "exit_zone": zone, "gradient_field": {"rms": 0.04}}
        level = {"target": 0.565, "window_mean": 0.566, "last": 0.565}
        return {"piping": piping, "basins": {"sea": level, "moved_total": 3}}

    deep, flat = summary([0.1, 0.2], 0.30), summary([0.103, 0.196], 0.27)
    m = caisson3d.case_metrics("case1", deep, flat, [[0.1, 0.1015], [0.2, 0.2]])
    assert m["gauge_rms_2d_case1"] == pytest.approx(np.sqrt((0.003**2 + 0.004**2) / 2))
    assert m["gauge_max_2d_case1"] == pytest.approx(0.004)
    assert m["width_variation_case1"] == pytest.approx(0.0015)
    assert m["gauge_rms_steady_case1"] == 0.004 and m["exit_mean_2d_case1"] == 0.27
    assert m["exit_ratio_error_case1"] == pytest.approx(0.03 / 0.33)
    assert m["level_error_case1"] == pytest.approx(0.001)


def test_the_case_runs_both_cases_in_3d_and_2d_and_writes_one_record(tmp_path, monkeypatch):
    """cases.caisson3d.run with the job replaced by one that writes probes.csv and returns
    a summary: four runs (3D and 2D of each case) into dx0.02/<name>, the judged metrics
    and the particle counts in the record."""
    from porisph_jax import cases, outputs
    from porisph_jax.cases import caisson3d

    ran = []

    def fake_run(cfg, out_dir, progress=True):
        ran.append((cfg.scene.name, cfg.dim, cfg.scene.dx, Path(out_dir)))
        Path(out_dir).mkdir(parents=True)
        n = len(cfg.probe)
        if n:
            row = [1.0, 100, *np.tile([0.3, 0.0, 0.0, 0.0, 0.0, 0.5], n)]
            text = ",".join(outputs.probe_header(cfg)) + "\n" + ",".join(map(str, row)) + "\n"
            (Path(out_dir) / outputs.PROBES_FILE).write_text(text)
        exit_mean = 0.3 if cfg.scene.name.endswith("case1") else 0.06
        zone = {"sph": {"mean_abs": exit_mean}, "steady": {"mean_abs": exit_mean}}
        gauges = {"sph": [0.05] * 17, "rms": 0.004, "max": 0.006, "window_std_max": 0.001}
        piping = {
            "gauges": gauges,
            "exit_zone": {**zone, "mean_abs_ratio": 1.0},
            "gradient_field": {"rms": 0.04, "markers": 10},
        }
        level = {"target": 0.5, "window_mean": 0.5, "last": 0.5}
        solver = {"steps": 100, "step_ms": 10.0}
        return {
            "scene": cfg.scene.name,
            "n_particles": 1000 * cfg.dim,
            "n_fluid": 100 * cfg.dim,
            "wall_s": 1.0,
            "compile_s": 0.5,
            "solver": solver,
            "piping": piping,
            "basins": {"sea": level},
        }

    monkeypatch.setattr(caisson3d.job, "run_config", fake_run)
    rec = caisson3d.run(cases.load_case("caisson3d"), progress=False, out_root=tmp_path)
    names = [(name, dim) for name, dim, _, _ in ran]
    assert names == [
        ("caisson3d_case1", 3),
        ("caisson_case1", 2),
        ("caisson3d_case2", 3),
        ("caisson_case2", 2),
    ]
    assert all(dx == 0.02 and out.parent == tmp_path / "dx0.02" for _, _, dx, out in ran)
    assert rec["passed"] is True and set(rec["checks"]) == set(rec["thresholds"])
    assert rec["metrics"]["width_variation_case1"] == 0.0
    assert rec["metrics"]["sheet_pile_ratio_sph"] == pytest.approx(0.2)
    assert (rec["n_particles"], rec["case2"]["n_particles"]) == (3000, 3000)
    assert rec["runs_2d"]["case1"]["n_particles"] == 2000
    assert rec["width"] == pytest.approx(W) and rec["dim"] == 3
    assert cases.record_seconds(rec) == pytest.approx(4 * 1.5)
