"""``jaxho benchmark`` with a model whose warm starts work (the shipped one): the warm rows must be warm solves,
not cold fallbacks, and the table must print jaxho's own numbers beside the paper's (issue 37)."""

import json
import re

import numpy as np
import pytest

from jaxho.cli import main


@pytest.mark.slow
def test_the_benchmark_table_is_made_of_warm_solves_and_its_own_numbers(tmp_path):
    out = tmp_path / "res"
    assert main(["benchmark", "--n", "2", "--seed", "5", "--model", "default", "--out", str(out)]) == 0
    data = json.loads((out / "table1.json").read_text())
    runs = data["runs"]
    cold = runs["cold"]
    assert set(runs) == {"cold", "lstm, cold options (paper)", "lstm"} and all(r["success"] for r in cold)
    for label in ("lstm, cold options (paper)", "lstm"):
        warm = runs[label]
        # warm solves, from the surrogate's start: no cold fallback in any row or in the table's count
        assert all(r["success"] and r["init_source"] == "surrogate" for r in warm), label
        assert data["sources"][label]["fallbacks"] == 0
        for w, c in zip(warm, cold):  # the start is the model's, nearer the optimum than the cold start's
            assert np.isfinite(w["start_uav"]) and w["start_uav"] < c["start_uav"], label
            assert w["init_time"] > 0
        assert sum(w["iterations"] for w in warm) < sum(c["iterations"] for c in cold), label
    # the table's jaxho columns are the runs' own means, beside the paper's constants
    text = (out / "table1.md").read_text()
    row = re.search(r"^\| average iterations \| ([\d.]+) \| ([\d.]+) \| 230\.01 \| 146\.33 \|$", text, re.M)
    assert row, text
    paper_warm = runs["lstm, cold options (paper)"]
    assert float(row.group(1)) == pytest.approx(np.mean([r["iterations"] for r in cold]), abs=0.005)
    assert float(row.group(2)) == pytest.approx(np.mean([r["iterations"] for r in paper_warm]), abs=0.005)
    assert data["table"]["fallbacks"] == 0 and "cold fallbacks 0" in text
