"""The notebooks run top to bottom (small sizes), so they never rot."""

from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
MODEL = Path(__file__).resolve().parents[1] / "models" / "default" / "meta.json"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["quickstart", "surrogate", "benchmark", "scenes", "closed_loop"])
def test_notebook_runs(name, tmp_path):
    import nbformat
    from nbclient import NotebookClient

    if name != "quickstart":
        assert MODEL.is_file(), "the shipped model models/default is missing"
    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
