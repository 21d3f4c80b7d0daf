"""The run folder's outputs for comparison with measurements (porisph_jax.outputs).

A still tank run by ``job.run_config`` (d = 2 cm, 20 steps): its probes read the
hydrostatic pressure rho g (H - z) and its profile the level H. A porous tank's markers
form a point series of their own whose XDMF parses and names the marker arrays.
"""

import xml.etree.ElementTree as ET

import h5py
import jax.numpy as jnp
import numpy as np
import pytest

from porisph_jax import io, job, outputs
from porisph_jax.config import parse_config
from porisph_jax.scene import build_scene

RHO, G, D, LEVEL = 1000.0, 9.81, 0.02, 0.16
PROBES = {"deep": [0.1, 0.03], "mid": [0.05, 0.09], "corner": [0.01, 0.01]}


def _tank(**extra):
    return {
        "scene": {"name": "still", "dx": D, "dt": 1e-3, "t_end": 0.02, "output_every": 0.01},
        "numerics": {"chunk": 10},
        "fluid": [{"shape": "box", "min": [0.0, 0.0], "max": [0.2, LEVEL]}],
        "wall": [{"shape": "tank", "min": [0.0, 0.0], "max": [0.2, 0.2]}],
        **extra,
    }


@pytest.fixture(scope="module")
def still_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("still")
    probes = [{"name": k, "point": v} for k, v in PROBES.items()]
    summary = job.run_config(parse_config(_tank(probe=probes)), out, progress=False)
    return out, summary


@pytest.mark.integration  # a full job (compiles the step)
@pytest.mark.integration
def test_probes_in_a_still_tank_read_the_hydrostatic_pressure(still_run):
    out, summary = still_run
    assert summary["output"]["probes"] == outputs.PROBES_FILE
    series = io.read_csv(out / outputs.PROBES_FILE)
    assert np.allclose(series["step"], [0, 10, 20])
    for name, (_, z) in PROBES.items():
        want = RHO * G * (LEVEL - z)
        # the hydrostatic validation's bound: 1 % of rho g H
        assert abs(series[f"{name}_pressure"][-1] - want) <= 0.01 * RHO * G * LEVEL, name
        assert abs(series[f"{name}_head"][-1] - LEVEL) <= 0.01 * LEVEL, name
        assert abs(series[f"{name}_u_x"][-1]) < 1e-3 and abs(series[f"{name}_u_z"][-1]) < 1e-3
        assert series[f"{name}_porosity"][-1] == pytest.approx(1.0)


@pytest.mark.integration  # a full job (compiles the step)
@pytest.mark.integration
def test_the_profile_of_a_still_tank_is_its_level(still_run):
    out, summary = still_run
    assert summary["output"]["surface_profile"] == outputs.PROFILE_FILE
    rows = io.read_csv(out / outputs.PROFILE_FILE)
    assert set(rows) == {"t", "step", "x", "eta"}
    last = rows["step"] == 20
    inside = last & (rows["x"] > 0.0) & (rows["x"] < 0.2)
    assert inside.sum() == round(0.2 / D)
    assert np.max(np.abs(rows["eta"][inside] - LEVEL)) <= 0.5 * D


def _refs(grid):
    for item in grid.iter("DataItem"):
        path, dataset = item.text.strip().split(":")
        yield path, dataset, tuple(int(n) for n in item.get("Dimensions").split())


def test_the_markers_xdmf_parses_and_names_the_marker_arrays(tmp_path):
    """Written for a hydrostatic pressure field: the markers' head is the level and their
    gradient zero (the pore water's), their porosity the material's eps0."""
    raw = _tank(
        porous=[{"shape": "box", "min": [0.0, 0.0], "max": [0.2, 0.08], "eps0": 0.5, "d50": 0.01}]
    )
    cfg = parse_config(raw)
    scene = build_scene(cfg)
    x = np.asarray(scene.particles.x)
    part = scene.particles.set(p=jnp.asarray(RHO * G * (LEVEL - x[:, 1])))
    frames = outputs.FrameOutputs(cfg, scene, tmp_path)
    frames(part)
    frames(part.set(step=part.step + 10, t=part.t + 0.01))
    assert frames.files()["markers_xdmf"] == "still_markers.xdmf"
    root = ET.parse(tmp_path / "still_markers.xdmf").getroot()
    steps = root.find("Domain/Grid")
    assert steps.get("CollectionType") == "Temporal" and len(steps.findall("Grid")) == 2
    grid = steps.find("Grid")
    names = {a.get("Name") for a in grid.findall("Attribute")}
    assert {"porosity", "head", "gradient", "velocity", "kind"} <= names
    n_markers = int(grid.find("Topology").get("NumberOfElements"))
    porous = np.asarray(scene.boundary.porous.wall) == 0.0
    assert n_markers == porous.sum()
    for path, dataset, shape in _refs(grid):
        with h5py.File(tmp_path / path, "r") as f:
            assert np.prod(f[dataset].shape) == np.prod(shape), (path, dataset)
    data = io.read_frames(tmp_path, "still_markers")[-1][2]
    wet = np.isfinite(data["head"])
    assert wet.mean() > 0.95
    assert np.allclose(data["head"][wet], LEVEL, atol=1e-9)
    assert np.allclose(data["gradient"][wet], 0.0, atol=1e-9)
    assert np.allclose(data["porosity"], 0.5)
    # the particles' own series is another file: its frames are not the markers'
    assert [s for _, s, _ in io.read_frames(tmp_path, "still")] == []


def test_probe_columns_name_each_probe_and_quantity_in_3d():
    raw = {
        "scene": {"dim": 3, "dx": D},
        "fluid": [{"shape": "box", "min": [0.0, 0.0, 0.0], "max": [0.1, 0.1, 0.1]}],
        "probe": [{"name": "a", "point": [0.05, 0.05, 0.02]}, {"name": "b-2", "point": [0, 0, 0]}],
    }
    header = outputs.probe_header(parse_config(raw))
    quantities = ["head", "pressure", "u_x", "u_y", "u_z", "porosity"]
    assert header == ("t", "step", *(f"{n}_{q}" for n in ("a", "b-2") for q in quantities))
    values = {
        "head": np.array([1.0, 2.0]),
        "pressure": np.array([3.0, 4.0]),
        "velocity": np.array([[5.0, 6.0, 7.0], [8.0, 9.0, 10.0]]),
        "porosity": np.array([0.5, 1.0]),
    }
    assert outputs.probe_row(values) == [1, 3, 5, 6, 7, 0.5, 2, 4, 8, 9, 10, 1.0]
