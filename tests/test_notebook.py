"""notebooks/ablations.ipynb runs top to bottom at tiny sizes, so it never rots."""

import os

import nbformat
from nbclient import NotebookClient

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_ablation_notebook_executes(tmp_path, monkeypatch):
    monkeypatch.setenv("LAIFO_NOTEBOOK_SIZE", "tiny")
    nb = nbformat.read(os.path.join(ROOT, "notebooks", "ablations.ipynb"), as_version=4)
    NotebookClient(nb, timeout=900, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "sizes: tiny" in text and "imitation reward on random-policy frames" in text
    assert sum("image/png" in o.get("data", {}) for o in outputs) >= 3  # the frames and both ablations' plots
