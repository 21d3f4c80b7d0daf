"""The notebooks run top to bottom (coarse: DX = 0.04 m, t_end = 0.1 s) and draw figures."""

import os
import re
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

pytestmark = pytest.mark.integration  # each runs a notebook in a kernel of its own

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"


def _run_notebook(path: Path, cwd: Path, monkeypatch):
    monkeypatch.setenv("PORISPH_NB_DX", "0.04")
    monkeypatch.setenv("PORISPH_NB_TEND", "0.1")
    pythonpath = os.environ.get("PYTHONPATH")
    monkeypatch.setenv("PYTHONPATH", str(ROOT) + (os.pathsep + pythonpath if pythonpath else ""))
    nb = nbformat.read(path, as_version=4)
    # kernel "python3" with ipykernel in this environment starts sys.executable
    client = nbclient.NotebookClient(
        nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(cwd)}}
    )
    client.execute()  # raises CellExecutionError on the first failing cell
    return nb


def _outputs(nb):
    """(images, stream text) of an executed notebook; no cell may have raised."""
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [
        o
        for o in outputs
        if o.output_type in ("display_data", "execute_result") and "image/png" in o.get("data", {})
    ]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    return images, text


def test_quickstart_runs(tmp_path, monkeypatch):
    nb = _run_notebook(NOTEBOOKS / "quickstart.ipynb", tmp_path, monkeypatch)
    images, text = _outputs(nb)
    assert images, "the notebook drew no figure"
    assert "wall_s" in text and "particles" in text


def test_calibration_runs(tmp_path, monkeypatch):
    nb = _run_notebook(NOTEBOOKS / "calibration.ipynb", tmp_path, monkeypatch)
    images, text = _outputs(nb)
    assert len(images) >= 2, "the notebook drew fewer than two figures"
    # the twin truth is recovered (the notebook prints the fitted factors)
    alpha = float(re.search(r"alpha_factor=([0-9.]+)", text).group(1))
    beta = float(re.search(r"beta_factor=([0-9.]+)", text).group(1))
    assert abs(alpha - 1.3) < 0.026 and abs(beta - 0.7) < 0.014


def test_caisson_piping_runs(tmp_path, monkeypatch):
    monkeypatch.setenv("PORISPH_NB_CAISSON_DX", "0.02")
    nb = _run_notebook(NOTEBOOKS / "caisson_piping.ipynb", tmp_path, monkeypatch)
    images, text = _outputs(nb)
    assert len(images) >= 4, "the notebook drew fewer than four figures"
    # the steady solver's sheet-pile effect (the thesis: a large reduction)
    ratio = float(re.search(r"Case 2 / Case 1 exit-zone mean \|i\| = ([0-9.]+)", text).group(1))
    assert ratio < 0.3
    assert (tmp_path / "runs" / "notebook_caisson" / "case2" / "summary.json").exists()
