"""``samples/amfst_tour.ipynb`` runs top to bottom (nbclient) and draws its figures.

Skipped with a reason when nbclient, nbformat or a Python kernel (ipykernel) is absent.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[1] / "samples" / "amfst_tour.ipynb"
MIN_FIGURES = 4


@pytest.mark.slow
def test_tour_notebook_runs_and_draws_its_figures(tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat", reason="nbformat is not installed (pip install nbformat)")
    nbclient = pytest.importorskip("nbclient", reason="nbclient is not installed (pip install nbclient)")
    pytest.importorskip("ipykernel", reason="no Python kernel: ipykernel is not installed (pip install ipykernel)")
    # the kernel must import this checkout and draw inline (an inherited MPLBACKEND=Agg would hide the figures)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(NOTEBOOK.parents[1]), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.delenv("MPLBACKEND", raising=False)
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbclient.NotebookClient(nb, timeout=240, kernel_name="python3",
                            resources={"metadata": {"path": str(NOTEBOOK.parent)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    figures = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(figures) >= MIN_FIGURES
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    for name in ("chain", "MFST-4", "A-MFST-4", "no mask"):
        assert name in text
