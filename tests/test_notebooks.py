"""The notebooks run top to bottom (small sizes), so they never rot.

Each runs in its own process (its own kernel); the selected ones run two at a time, as the CI machine has
two cores and a notebook's solves use one.
"""

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
MODEL = Path(__file__).resolve().parents[1] / "models" / "default" / "meta.json"
NAMES = ["quickstart", "surrogate", "benchmark", "scenes", "closed_loop"]

#: executes one notebook in a fresh kernel; prints the error outputs of its code cells as JSON
RUNNER = """
import json, sys
import nbformat
from nbclient import NotebookClient
nb = nbformat.read(sys.argv[1], as_version=4)
NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": sys.argv[2]}}).execute()
print(json.dumps([o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
                  if o.get("output_type") == "error"]))
"""


def _execute(name: str, workdir: Path) -> subprocess.CompletedProcess:
    workdir.mkdir(parents=True, exist_ok=True)
    return subprocess.run([sys.executable, "-c", RUNNER, str(NOTEBOOKS / f"{name}.ipynb"), str(workdir)],
                          capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="session")
def executed(request, tmp_path_factory):
    """The notebooks this session selected, executed two at a time: ``{name: CompletedProcess}``."""
    wanted = [n for n in NAMES if any(item.nodeid.endswith(f"test_notebook_runs[{n}]") for item in request.session.items)]
    root = tmp_path_factory.mktemp("notebooks")
    with ThreadPoolExecutor(2) as pool:
        futs = {n: pool.submit(_execute, n, root / n) for n in wanted}
    return {n: f.result() for n, f in futs.items()}


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs(name, executed):
    if name != "quickstart":
        assert MODEL.is_file(), "the shipped model models/default is missing"
    run = executed[name]
    assert run.returncode == 0, f"{name}.ipynb failed:\n{run.stderr[-4000:]}"
    errors = json.loads(run.stdout.strip().splitlines()[-1])
    assert not errors, errors
