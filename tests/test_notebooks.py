"""The notebooks in notebooks/ run top to bottom (nbclient, kernel python3 of this venv) at
small sizes (JAXTRACK_NOTEBOOK_SMALL=1) without an error, writing their figures, and are
stored with their outputs cleared. No cell may run longer than CELL_TIMEOUT (a hang); how
fast they run is not asserted here."""

import os
import sys
from pathlib import Path

import pytest

from conftest import SHARED

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
#: seconds one cell (or the kernel's start) may take before nbclient stops it as hung
#: (generous: a loaded 2-core CPU)
CELL_TIMEOUT = 600
NAMES = ["01_quickstart.ipynb", "02_tuning.ipynb", "03_real_data.ipynb"]


def test_outputs_cleared_in_the_repo():
    for name in NAMES:
        nb = nbformat.read(NOTEBOOKS / name, as_version=4)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert not cell.outputs and cell.execution_count is None, f"{name}: clear the outputs before committing"
        assert nb.metadata.kernelspec.name == "python3"


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs(name, tmp_path, monkeypatch):
    monkeypatch.setenv("JAXTRACK_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("JAXTRACK_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.setenv("JAXTRACK_SHARED", str(SHARED))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    # the kernel must be this interpreter (the venv's python3), wherever jupyter looks
    monkeypatch.setenv("PATH", str(Path(sys.executable).parent) + os.pathsep + os.environ.get("PATH", ""))
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, startup_timeout=CELL_TIMEOUT, kernel_name="python3",
                                     resources={"metadata": {"path": str(NOTEBOOKS)}})
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert not errors
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    if name.startswith("01"):
        assert "fig6.png" in pngs
    elif name.startswith("02"):
        assert {"mota_heatmap.png", "velocity_rmse.png"} <= set(pngs) and (tmp_path / "best.yaml").exists()
    elif (SHARED / "data/real/moveit_perception").exists():
        assert "moveit_tracks.png" in pngs and (tmp_path / "moveit_background.npz").exists()
