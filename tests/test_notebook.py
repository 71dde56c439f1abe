import pytest
"""experiments/rate_distributions.ipynb runs top to bottom on a tiny results folder."""

import pathlib

import nbformat
from nbclient import NotebookClient

from tiny_results import tiny_results

NOTEBOOK = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "rate_distributions.ipynb"


@pytest.mark.slow
def test_notebook_executes_on_tiny_results(monkeypatch, tmp_path_factory):
    root = tiny_results(tmp_path_factory)
    monkeypatch.setenv("CLX_RESULTS", str(root))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOK.parent)}})
    client.execute()  # raises CellExecutionError on any failing cell
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    assert "2 results folders" in text
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 5
