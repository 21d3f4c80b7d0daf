"""Tests of porisph_jax.io: frames round trip, XDMF index, atomic files, summary.json."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest

from porisph_jax import io

REPO = Path(__file__).resolve().parents[1]


def _fields(rng, n, dim, k):
    return {
        "x": rng.normal(size=(n, dim)),
        "u": rng.normal(size=(n, dim)).astype(np.float32),
        "p": rng.normal(size=n) + k,
        "eps": np.full(n, 0.4 + 0.1 * k),
        "free_surface": rng.random(n) > 0.5,
        "n_neighbours": rng.integers(0, 40, size=n),
        "stress": rng.normal(size=(n, dim, dim)),
    }


def _write_series(out, dim, n=7, frames=3, name="fluid"):
    rng = np.random.default_rng(dim)
    kind = np.array([0] * (n - 2) + [1, 2])
    writer = io.ParticleWriter(out, name, kind, dim)
    written = []
    for k in range(frames):
        f = _fields(rng, n, dim, k)
        writer.write_frame(0.05 * k, 10 * k, f)
        written.append((0.05 * k, 10 * k, f))
    return writer, kind, written


def _parse_ref(ref):
    file, _, dataset = ref.strip().partition(":")
    return file, dataset


@pytest.mark.parametrize("dim", [2, 3])
def test_frames_round_trip(tmp_path, dim):
    writer, kind, written = _write_series(tmp_path, dim)
    assert len(writer) == 3
    frames = io.read_frames(tmp_path, "fluid")
    assert [(t, s) for t, s, _ in frames] == [(t, s) for t, s, _ in written]
    for (_, _, got), (_, _, want) in zip(frames, written, strict=True):
        assert set(got) == set(want)
        for key, value in want.items():
            assert got[key].shape == value.shape, key
            assert got[key].dtype == value.dtype, key
            np.testing.assert_array_equal(got[key], value, err_msg=key)
    static = io.read_static(tmp_path, "fluid")
    np.testing.assert_array_equal(static["kind"], kind)
    assert static["dim"] == dim and static["n_particles"] == len(kind)
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == [
        "fluid_00000000.h5",
        "fluid_00000010.h5",
        "fluid_00000020.h5",
    ]
    sub = io.read_frames(tmp_path, "fluid", fields=["p"])
    assert list(sub[1][2]) == ["p"]


@pytest.mark.parametrize("dim", [2, 3])
def test_xdmf_references_exist(tmp_path, dim):
    _, kind, written = _write_series(tmp_path, dim)
    n = len(kind)
    root = ET.parse(tmp_path / "fluid.xdmf").getroot()
    assert root.tag == "Xdmf" and root.get("Version") == "3.0"
    series = root.find("Domain/Grid")
    assert series.get("GridType") == "Collection"
    assert series.get("CollectionType") == "Temporal"
    grids = series.findall("Grid")
    assert len(grids) == 3
    for grid, (t, step, fields) in zip(grids, written, strict=True):
        assert grid.get("GridType") == "Uniform"
        assert float(grid.find("Time").get("Value")) == t
        topo = grid.find("Topology")
        assert topo.get("TopologyType") == "Polyvertex"
        assert topo.get("NumberOfElements") == str(n)
        geom = grid.find("Geometry")
        assert geom.get("GeometryType") == "XYZ"
        attrs = {a.get("Name"): a for a in grid.findall("Attribute")}
        assert set(attrs) == (set(fields) - {"x"}) | {"kind"}
        assert attrs["u"].get("AttributeType") == "Vector"
        assert attrs["p"].get("AttributeType") == "Scalar"
        assert attrs["stress"].get("AttributeType") == "Tensor"
        items = [topo.find("DataItem"), geom.find("DataItem")]
        items += [a.find("DataItem") for a in attrs.values()]
        for item in items:
            file, dataset = _parse_ref(item.text)
            assert not Path(file).is_absolute()
            dims = tuple(int(d) for d in item.get("Dimensions").split())
            with h5py.File(tmp_path / file, "r") as f:
                ds = f[dataset]
                assert ds.shape == dims or (ds.shape, dims) == ((n,), (n, 1)), item.text
                assert ds.dtype.itemsize == int(item.get("Precision"))
                assert (
                    ds.dtype.kind
                    == {"Float": "f", "Int": "i", "UChar": "u"}[item.get("NumberType")]
                )
        # ParaView wants 3 components: positions and 2-D vectors are zero-padded.
        _, ds_name = _parse_ref(geom.find("DataItem").text)
        with h5py.File(tmp_path / f"frames/fluid_{step:08d}.h5", "r") as f:
            assert f["x"].shape == (n, 3) and f["u"].shape == (n, 3)
            assert f["stress"].shape == (n, 9)
            if dim == 2:
                assert np.all(f["x"][:, 2] == 0) and np.all(f["u"][:, 2] == 0)
            np.testing.assert_array_equal(f["x"][:, :dim], fields["x"])


def test_reopen_rebuilds_index(tmp_path):
    _, kind, written = _write_series(tmp_path, 2)
    (tmp_path / "fluid.xdmf").unlink()  # killed between a frame and its index update
    (tmp_path / "frames" / ".fluid_00000030.h5.abc.tmp").write_bytes(b"partial")
    writer = io.ParticleWriter.reopen(tmp_path, "fluid")
    assert [r.step for r in writer.frames] == [0, 10, 20]
    assert not list((tmp_path / "frames").glob("*.tmp"))
    assert len(ET.parse(tmp_path / "fluid.xdmf").findall("Domain/Grid/Grid")) == 3
    np.testing.assert_array_equal(writer.kind, kind)
    writer.write_frame(0.15, 30, written[0][2])
    assert len(ET.parse(tmp_path / "fluid.xdmf").findall("Domain/Grid/Grid")) == 4

    # Restart from the checkpoint at step 10: later frames go.
    writer = io.ParticleWriter.reopen(tmp_path, "fluid", drop_after=10)
    assert [r.step for r in writer.frames] == [0, 10]
    assert [s for _, s, _ in io.read_frames(tmp_path, "fluid")] == [0, 10]
    times = [
        g.find("Time").get("Value")
        for g in ET.parse(tmp_path / "fluid.xdmf").findall("Domain/Grid/Grid")
    ]
    assert [float(v) for v in times] == [0.0, 0.05]


def test_new_writer_starts_new_series(tmp_path):
    _write_series(tmp_path, 3)
    with pytest.raises(FileExistsError):
        io.ParticleWriter(tmp_path, "fluid", np.zeros(7, int), 3, overwrite=False)
    writer = io.ParticleWriter(tmp_path, "fluid", np.zeros(7, int), 3)
    assert len(writer) == 0 and io.read_frames(tmp_path, "fluid") == []
    assert ET.parse(tmp_path / "fluid.xdmf").findall("Domain/Grid/Grid") == []


def test_rewriting_a_step_replaces_it(tmp_path):
    writer, _, written = _write_series(tmp_path, 2)
    writer.write_frame(0.5, 10, written[2][2])
    frames = io.read_frames(tmp_path, "fluid")
    assert [(t, s) for t, s, _ in frames] == [(0.0, 0), (0.5, 10), (0.1, 20)]
    assert len(writer.frames) == 3


def test_write_frame_rejects_bad_fields(tmp_path):
    writer = io.ParticleWriter(tmp_path, "w", np.zeros(4, int), 2)
    x = np.zeros((4, 2))
    with pytest.raises(ValueError, match="'x'"):
        writer.write_frame(0.0, 0, {"p": np.zeros(4)})
    with pytest.raises(ValueError, match="'x'"):
        writer.write_frame(0.0, 0, {"x": np.zeros((4, 3))})
    with pytest.raises(ValueError, match="'p'"):
        writer.write_frame(0.0, 0, {"x": x, "p": np.zeros(3)})
    with pytest.raises(ValueError, match="reserved"):
        writer.write_frame(0.0, 0, {"x": x, "kind": np.zeros(4)})
    with pytest.raises(ValueError, match="finite"):
        writer.write_frame(float("nan"), 0, {"x": x})
    with pytest.raises(ValueError, match="name"):
        io.ParticleWriter(tmp_path, "../evil", np.zeros(4, int), 2)
    assert io.read_frames(tmp_path, "w") == []


def test_atomic_write_keeps_old_file_on_error(tmp_path):
    target = tmp_path / "a.txt"
    io.atomic_write_text(target, "old")

    def failing(tmp):
        Path(tmp).write_text("half-written")
        raise RuntimeError("killed")

    with pytest.raises(RuntimeError, match="killed"):
        io.atomic_write(target, failing)
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]

    with pytest.raises(KeyError):
        with io.atomic_open(target) as f:
            f.write("new")
            raise KeyError("boom")
    assert target.read_text() == "old"

    io.atomic_write(target, lambda tmp: Path(tmp).write_text("new"))
    assert target.read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
    # h5py writes through the temporary path as well.
    io.atomic_write(tmp_path / "b.h5", lambda tmp: h5py.File(tmp, "w").close())
    assert h5py.is_hdf5(tmp_path / "b.h5")


def test_summary_numpy_and_nonfinite(tmp_path):
    summary = {
        "case": "dam_break",
        "n_fluid": np.int64(1200),
        "dt": np.float32(1e-4),
        "ok": np.bool_(True),
        "volume_error": float("nan"),
        "gauges": {"h": np.array([0.1, np.inf, -np.inf]), "t": (0.0, 0.5)},
        "counts": np.arange(3, dtype=np.int32),
        "path": tmp_path / "x",
        "nothing": None,
    }
    path = io.write_summary(tmp_path, summary)
    assert path == tmp_path / "summary.json"

    def no_constants(name):
        raise ValueError(f"invalid JSON constant {name}")

    data = json.loads(path.read_text(), parse_constant=no_constants)
    assert data == {
        "case": "dam_break",
        "n_fluid": 1200,
        "dt": pytest.approx(1e-4),
        "ok": True,
        "volume_error": "nan",
        "gauges": {"h": [0.1, "inf", "-inf"], "t": [0.0, 0.5]},
        "counts": [0, 1, 2],
        "path": str(tmp_path / "x"),
        "nothing": None,
    }
    assert io.read_summary(tmp_path) == data
    with pytest.raises(TypeError, match="summary.bad"):
        io.write_summary(tmp_path, {"bad": object()})
    assert json.loads(path.read_text())["case"] == "dam_break"  # old summary intact


def test_killed_writer_leaves_readable_files(tmp_path):
    """SIGKILL a process writing frames: every frame file and the index stay readable."""
    script = textwrap.dedent(f"""
        import numpy as np
        from porisph_jax import io
        n = 50
        w = io.ParticleWriter({str(tmp_path)!r}, "run", np.zeros(n, int), 3)
        rng = np.random.default_rng(0)
        for step in range(20000):
            w.write_frame(0.001 * step, step, {{"x": rng.random((n, 3)), "p": rng.random(n)}})
    """)
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, stdin=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        frames_dir = tmp_path / "frames"
        while time.monotonic() < deadline and proc.poll() is None:
            if frames_dir.is_dir() and len(list(frames_dir.glob("run_*.h5"))) >= 5:
                break
            time.sleep(0.02)
        assert proc.poll() is None, "writer process ended before it could be killed"
        time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    frames = io.read_frames(tmp_path, "run")
    assert len(frames) >= 5
    assert [s for _, s, _ in frames] == list(range(len(frames)))
    grids = ET.parse(tmp_path / "run.xdmf").findall("Domain/Grid/Grid")
    assert len(frames) - 1 <= len(grids) <= len(frames)
    writer = io.ParticleWriter.reopen(tmp_path, "run")
    assert len(writer) == len(frames)
    assert not list(frames_dir.glob("*.tmp"))


def test_csv_series_appends_and_a_restart_cuts_at_its_step(tmp_path):
    path = tmp_path / "p.csv"
    series = io.CsvSeries(path, ("t", "step", "eta"))
    series.append([[0.0, 0, 0.5], [0.1, 10, float("nan")]])
    series.append([[0.2, 20, 0.25]])
    with open(path, "a", encoding="utf-8") as f:
        f.write("0.3,30,0.1")  # a row cut off by a killed run
    got = io.read_csv(path)
    assert list(got) == ["t", "step", "eta"] and got["step"].tolist() == [0, 10, 20, 30]
    assert np.isnan(got["eta"][1]) and got["eta"][2] == 0.25
    again = io.CsvSeries(path, ("t", "step", "eta"), after_step=10)
    assert io.read_csv(path)["step"].tolist() == [0, 10]
    again.append([[0.2, 20, 0.125]])
    assert io.read_csv(path)["eta"].tolist()[-1] == 0.125
    io.CsvSeries(path, ("t", "step", "other"), after_step=10)  # another header: a new file
    assert io.read_csv(path)["step"].size == 0
