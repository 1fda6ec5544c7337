"""What a new user meets first (issue 35): the first warm start of a process compiles nothing, the progress line
counts what it says, a feasibility report says each field's unit."""

import dataclasses
import os
import subprocess
import sys

import pytest

#: a fresh process: load the model, then the first warm start; what it compiled, and what the cache holds
FIRST_WARM = r"""
import json, os, sys
import jaxho
from jaxho import guess

cfg = jaxho.load_config()
planner = jaxho.HandoverPlanner(cfg)
sur = jaxho.Surrogate.load()
fit = guess._input_fitter(cfg)
compiled, networks = fit._cache_size(), sur._run._cache_size()
task = jaxho.sample_tasks(1, seed=cfg.benchmark.seed, cfg=cfg)[0]
g = planner.guess(task, sur)
print("RESULT " + json.dumps({"fitters": guess._fitter.cache_info().currsize, "compiled": [compiled, fit._cache_size()],
                              "networks": [networks, sur._run._cache_size()],
                              "source": g.source, "cache": sorted(os.listdir(sys.argv[1]))}))
"""


@pytest.mark.slow
def test_a_first_warm_start_compiles_nothing_and_the_guess_is_kept_in_the_persistent_cache(tmp_path):
    import json

    cache = tmp_path / "cache"
    env = {**os.environ, "JAXHO_CACHE_DIR": str(cache)}
    run = subprocess.run([sys.executable, "-c", FIRST_WARM, str(cache)], env=env, capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(next(ln for ln in run.stdout.splitlines() if ln.startswith("RESULT "))[7:])
    assert out["fitters"] == 1 and out["compiled"][0] == 1  # Surrogate.load compiled the fitter for the model's problem
    assert out["compiled"][1] == 1  # ... and the first warm start used that program: it compiled nothing of its own
    assert out["networks"][0] == 2 and out["networks"][1] == 2  # both networks, for one task, compiled at load only
    assert any(name.startswith("jit_fit-") for name in out["cache"]), out["cache"]  # kept for the next process


def test_the_progress_line_counts_stored_solving_queued_and_waiting_attempts():
    from jaxho.data.generate import progress_counts

    assert progress_counts(12, 4, 1, 2) == ("attempts 12 stored, 2 solving on 2 workers, 2 queued, "
                                            "1 solved, waiting for an earlier one")
    assert progress_counts(0, 1, 0, 2) == "attempts 0 stored, 1 solving on 2 workers"
    assert progress_counts(3, 2, 0, 1) == "attempts 3 stored, 1 solving on 1 worker, 1 queued"


def test_a_feasibility_report_states_the_unit_of_each_field():
    from jaxho.feasibility import Report

    names = [f.name for f in dataclasses.fields(Report)]
    assert set(Report.UNITS) == set(names)
    doc = Report.__doc__
    for name in names:
        assert f"``{name}``" in doc, name
    assert "N for a rotor thrust" in doc and Report.UNITS["input_violation"].startswith("N ")
