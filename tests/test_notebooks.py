"""The notebooks run top to bottom (small sizes), so they never rot, and every cell that draws shows its figure.

Each runs in its own process (its own kernel); the selected ones run two at a time, as the CI machine has
two cores and a notebook's solves use one.
"""

import json
import os
import re
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
MODEL = Path(__file__).resolve().parents[1] / "models" / "default" / "meta.json"
NAMES = ["quickstart", "surrogate", "benchmark", "scenes", "closed_loop"]

#: a cell that draws: it calls one of jaxho.plots' figures, or shows an image
PLOT_CELL = re.compile(r"\b(plot_\w+|raincloud|sources_figure|Image)\(")

#: executes one notebook in a fresh kernel, headless; prints, as JSON, the error outputs of its code cells and, for
#: each code cell, its source and the MIME types of its outputs
RUNNER = """
import json, sys
import nbformat
from nbclient import NotebookClient
nb = nbformat.read(sys.argv[1], as_version=4)
NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": sys.argv[2]}}).execute()
code = [c for c in nb.cells if c.cell_type == "code"]
outs = [o for c in code for o in c.get("outputs", [])]
print(json.dumps({"errors": [o for o in outs if o.get("output_type") == "error"],
                  "cells": [[c.source, sorted({m for o in c.get("outputs", []) for m in o.get("data", {})})] for c in code],
                  "texts": [o.get("text", "") if o.get("output_type") == "stream" else
                            o.get("data", {}).get("text/markdown", "") + o.get("data", {}).get("text/plain", "") for o in outs]}))
"""


def _execute(name: str, workdir: Path) -> subprocess.CompletedProcess:
    workdir.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}  # as a fresh headless kernel starts
    return subprocess.run([sys.executable, "-c", RUNNER, str(NOTEBOOKS / f"{name}.ipynb"), str(workdir)],
                          capture_output=True, text=True, timeout=900, env=env)


@pytest.fixture(scope="session")
def executed(request, tmp_path_factory):
    """The notebooks this session selected, executed two at a time: ``{name: CompletedProcess}``."""
    wanted = [n for n in NAMES if any(item.nodeid.endswith((f"test_notebook_runs[{n}]", f"test_notebook_shows_its_results[{n}]"))
                                      for item in request.session.items)]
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
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert not result["errors"], result["errors"]
    plots = [(src, mimes) for src, mimes in result["cells"] if PLOT_CELL.search(src)]
    assert plots, f"{name}.ipynb has no cell that draws"
    for src, mimes in plots:  # each shows its figure as an image, not as '<Figure size ... with 2 Axes>'
        assert "image/png" in mimes, (name, src, mimes)


#: what each notebook must print (regular expression: least number of matches): its results, and where it shows
#: a refusal (the scenes notebook catches ObstacleError itself), each of the refusals
SHOWS = {
    "quickstart": {r"Solve_Succeeded": 2, r"worst UAV defect \d": 1, r"handover at k = \d+": 1,
                   r"iterations: default \d+, per-node \d+": 1,
                   r"refused: the surrogate at \S+ was trained for another formulation": 2},
    "surrogate": {r"task 0: cold \d+ it .* warm \d+ it": 1, r"task 1: cold \d+ it .* warm \d+ it": 1},
    "benchmark": {r"\| average iterations \| \d": 1, r"speedup \(ratio of mean times": 1},
    "scenes": {r"refused: obstacles\[0\]\.radius is -0\.2: it must be > 0": 1, r"refused: obstacles\[0\]\.x is nan": 1,
               r"refused: obstacles\[0\] \(x, y, radius\) holds the UAV's start": 1, r"refused: ": 3,
               r"obstacle-free: Solve_Succeeded": 1, r"the default start among obstacles: cold": 1,
               r"dense clearance: UAV [+-]\d": 1, r"speedup of the obstacle-free model: \d": 1,
               r"speedup of the scenes model \(per-node\): \d": 1},
    "closed_loop": {r"handover error \d\.\d+ m at": 1, r"warm solves: (median )?\d": 1, r"deadline: \d+ iterations": 1,
                    r"latency 0\.2 s \(iterations\): \d+ replans solved": 1, r"\d+ of \d+ replans missed the deadline": 1},
}


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_notebook_shows_its_results(name, executed):
    """Not only no error: each notebook prints what it is there to show (issue 37)."""
    run = executed[name]
    assert run.returncode == 0, f"{name}.ipynb failed:\n{run.stderr[-4000:]}"
    text = "\n".join(json.loads(run.stdout.strip().splitlines()[-1])["texts"])
    for pattern, least in SHOWS[name].items():
        assert len(re.findall(pattern, text)) >= least, (name, pattern, text[-3000:])
