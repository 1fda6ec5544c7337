"""The command line's contract: bad input is one line on stderr and exit status 2, never a traceback;
help and argument errors answer without loading JAX or CasADi."""

import json
import subprocess
import sys

import pytest

from jaxho.cli import main


def _one_line_exit_2(argv, capsys):
    """Run ``jaxho argv`` in-process; the stderr it printed (one line) after exit status 2."""
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse's own exit
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 2, (argv, rc, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("argv, needle", [
    (["generate", "--n", "0", "--out", "x"], "--n: must be a positive integer, got 0"),
    (["generate", "--n", "-1", "--out", "x"], "--n: must be a positive integer, got -1"),
    (["generate", "--workers", "0", "--out", "x"], "--workers: must be a positive integer, got 0"),
    (["benchmark", "--n", "0"], "--n: must be a positive integer, got 0"),
    (["benchmark", "--n", "-1"], "--n: must be a positive integer, got -1"),
    (["solve", "--seed", "-1"], "--seed: must be an integer >= 0, got -1"),
    (["solve", "--index", "-1"], "--index: must be an integer >= 0, got -1"),
    (["solve", "--index", "two"], "--index: must be an integer >= 0, got 'two'"),
    (["nonesuch"], "invalid choice"),
])
def test_bad_arguments_are_one_line_and_exit_2(argv, needle, capsys):
    assert needle in _one_line_exit_2(argv, capsys)


def test_bad_files_are_one_line_and_exit_2(tmp_path, capsys):
    cases = {
        "missing config": (["solve", "--config", str(tmp_path / "none.toml")], "config file not found"),
        "missing task": (["solve", "--task", str(tmp_path / "none.json")], "task file not found"),
    }
    (tmp_path / "str.json").write_text(json.dumps([0.0] * 5 + ["fast"] + [0.0] * 26))
    cases["a string"] = (["solve", "--task", str(tmp_path / "str.json")], "entry 5 is 'fast', not a number")
    (tmp_path / "broken.json").write_text("[1, 2,")
    cases["broken JSON"] = (["solve", "--task", str(tmp_path / "broken.json")], "not valid JSON")
    (tmp_path / "short.json").write_text(json.dumps({"task": [0.0] * 3}))
    cases["wrong length"] = (["solve", "--task", str(tmp_path / "short.json")], "got (3,)")
    (tmp_path / "nokey.json").write_text(json.dumps({"tasks": [0.0] * 32}))
    cases["no task entry"] = (["solve", "--task", str(tmp_path / "nokey.json")], "needs a 'task' entry")
    (tmp_path / "bad.toml").write_text("[nlp]\nhorizn = 3\n")
    cases["unknown key"] = (["solve", "--config", str(tmp_path / "bad.toml")], "horizn")
    cases["missing store"] = (["data-summary", str(tmp_path / "nostore")], "no expert store")
    for what, (argv, needle) in cases.items():
        line = _one_line_exit_2(argv, capsys)
        assert needle in line, (what, line)


def test_a_file_where_a_directory_is_needed_is_one_line_and_exit_2(tmp_path, capsys):
    """``--out`` of the writing commands and ``--data`` (a store) of the reading ones given a plain file, or a
    store that is not there: each told in one line naming the path, before any solve or training."""
    f = tmp_path / "x"
    f.write_text("not a directory")
    none = str(tmp_path / "nostore")
    cases = {
        "generate --out FILE": (["generate", "--n", "1", "--out", str(f)], f"{f} is a file, not a store directory"),
        "generate --out FILE/sub": (["generate", "--n", "1", "--out", str(f / "sub")], f"{f} is a file, not a directory"),
        "relabel --out FILE": (["relabel", "--data", none, "--out", str(f)], f"{f} is a file, not a store directory"),
        "train --out FILE": (["train", "--data", none, "--out", str(f)], f"{f} is a file, not a run directory"),
        "benchmark --out FILE": (["benchmark", "--n", "1", "--out", str(f)], f"{f} is a file, not a directory"),
        "benchmark --scenes --out FILE": (["benchmark", "--scenes", "--n", "1", "--out", str(f)], f"{f} is a file"),
        "relabel --data FILE": (["relabel", "--data", str(f), "--out", str(tmp_path / "o")], f"no expert store at {f}: it is a file"),
        "train --data FILE": (["train", "--data", str(f), "--out", str(tmp_path / "r")], f"no expert store at {f}: it is a file"),
        "data-summary FILE": (["data-summary", str(f)], f"no expert store at {f}: it is a file"),
        "relabel, no store": (["relabel", "--data", none, "--out", str(tmp_path / "o")], f"no expert store at {none}"),
        "train, no store": (["train", "--data", none, "--out", str(tmp_path / "r")], f"no expert store at {none}"),
    }
    for what, (argv, needle) in cases.items():
        line = _one_line_exit_2(argv, capsys)
        assert line.startswith(f"jaxho {argv[0]}: ") and needle in line, (what, line)
    assert f.read_text() == "not a directory" and not (tmp_path / "o").exists() and not (tmp_path / "r").exists()


def test_the_benchmark_refuses_a_store_that_is_a_file_or_missing(tmp_path, capsys):
    f = tmp_path / "x"
    f.write_text("")
    for data, needle in ((str(f), f"no expert store at {f}: it is a file"), (str(tmp_path / "none"), "no expert store")):
        line = _one_line_exit_2(["benchmark", "--n", "1", "--data", data, "--out", str(tmp_path / "b")], capsys)
        assert needle in line, line


def test_a_task_outside_its_box_names_the_entry(tmp_path, cfg, capsys):
    from jaxho.tasks import sample_task

    task = sample_task(0, 0, cfg)
    task[22] = 7.0  # x_uav(N).z above the box
    (tmp_path / "high.json").write_text(json.dumps(task.tolist()))
    line = _one_line_exit_2(["solve", "--task", str(tmp_path / "high.json")], capsys)
    assert "x_uav(N).z" in line


def test_help_version_and_errors_do_not_load_jax_or_casadi():
    code = ("import sys, jaxho.cli as c\n"
            "try:\n    c.main(['--version'])\nexcept SystemExit as e:\n    assert e.code == 0\n"
            "try:\n    c.main(['solve', '--seed', '-1'])\nexcept SystemExit as e:\n    assert e.code == 2\n"
            "heavy = [m for m in ('jax', 'casadi', 'flax', 'orbax', 'optax', 'matplotlib') if m in sys.modules]\n"
            "assert not heavy, heavy\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().startswith("jaxho ")


def test_jaxho_runs_float64_whichever_is_imported_first():
    for first in ("import jaxho, jax", "import jax, jaxho"):
        code = f"{first}\nimport jax.numpy as jnp\nassert jnp.zeros(1).dtype == jnp.float64, jnp.zeros(1).dtype\n"
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert r.returncode == 0, (first, r.stderr)


def test_the_public_api_resolves_lazily():
    import jaxho

    for name in jaxho.__all__:
        assert getattr(jaxho, name) is not None, name
    assert issubclass(jaxho.TaskError, jaxho.JaxhoError) and issubclass(jaxho.TaskError, ValueError)
    with pytest.raises(AttributeError, match="nonesuch"):
        jaxho.nonesuch  # noqa: B018


def test_a_solve_that_ended_in_an_error_prints_no_plan_rather_than_nan(cfg, monkeypatch, capsys):
    """A solve CasADi stopped with an error holds NaN where its plan would be (``planner.solve``): ``jaxho solve``
    says there is no plan, and prints no cost, mission or fidelity as nan."""
    import re

    import numpy as np

    import jaxho.planner
    from jaxho.planner import Solution

    N, nan = cfg.nlp.horizon, float("nan")

    class Crashing:
        build_time = 0.5

        def __init__(self, cfg):
            self.cfg = cfg

        def solve(self, task, obstacles=None):
            def full(*shape):
                return np.full(shape, nan)

            return Solution(task, False, "Error: evaluation failed", 0, 0.01, 0.0,
                            {"time": nan, "kappa": nan, "state": nan, "total": nan}, full(N + 1, 12), full(N + 1, 4),
                            full(N, 4), full(N, 2), full(N), full(N + 1), full(N), full(N), 0, full(7), full(7), full(3),
                            cfg=self.cfg)

    monkeypatch.setattr(jaxho.planner, "HandoverPlanner", Crashing)
    assert main(["solve"]) == 1
    out = capsys.readouterr().out
    assert "status:      Error: evaluation failed (FAILED)" in out and "plan:        none (the solve ended in an error" in out
    assert not re.search(r"\bnan\b", out.lower()), out
    fid = Crashing(cfg).solve(np.zeros(32)).fidelity
    assert fid.summary() == "undefined (the plan has no finite values)" and not fid.faithful()


def test_a_notice_on_the_jaxho_logger_is_printed_once_even_where_a_library_configured_the_root_logger(capsys):
    """The first-use trial saw the compile notice twice on the command line, once plain and once as a log record: a
    library (absl, under orbax) had given the root logger a handler. The CLI's own line is the only one."""
    import io
    import logging

    from jaxho import cli

    root_stream = io.StringIO()
    root_handler = logging.StreamHandler(root_stream)
    logging.getLogger().addHandler(root_handler)
    log = logging.getLogger("jaxho")
    saved = (list(log.handlers), log.level, log.propagate)
    try:
        log.handlers.clear()
        cli._say_on_stderr()
        logging.getLogger("jaxho.compiled").warning("jaxho: compiling the NLP's functions to C in the background")
        err = capsys.readouterr().err
        assert err.count("compiling the NLP's functions") == 1 and err.startswith("jaxho: ")
        assert root_stream.getvalue() == ""
    finally:
        logging.getLogger().removeHandler(root_handler)
        log.handlers[:] = saved[0]
        log.setLevel(saved[1])
        log.propagate = saved[2]


def test_solve_plans_a_scene_and_refuses_bad_or_walled_obstacles(tmp_path, cfg, capsys):
    """``jaxho solve --scene`` and ``--obstacles FILE``: the obstacles, the clearance and the solution's JSON; a bad
    row is one line and exit 2; a walled start is refused with its reason, exit 1, no iterations."""
    out = tmp_path / "s.json"
    assert main(["solve", "--scene", "--seed", "2028", "--index", "7", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "obstacles:" in text and "clearance:   UAV +" in text
    sol = json.loads(out.read_text())
    assert len(sol["obstacles"]) >= 1 and sol["clearance"] >= 0.0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"obstacles": [[1.0, 2.0, -0.5, 0.0, 0.0]]}))
    assert "obstacles[0].radius is -0.5" in _one_line_exit_2(["solve", "--obstacles", str(bad)], capsys)
    assert "--scene draws its own task" in _one_line_exit_2(["solve", "--scene", "--task", str(bad)], capsys)
    from jaxho.tasks import sample_task

    task = sample_task(0, 0, cfg)
    task[0:2] = [-1.6, -1.6]  # the UGV's start in the box's corner
    (tmp_path / "t.json").write_text(json.dumps(task.tolist()))
    wall = tmp_path / "wall.json"
    wall.write_text(json.dumps([[0.0, -1.9, 0.5, 0.0, 0.0], [-0.6, -0.6, 0.5, 0.0, 0.0], [-1.9, 0.0, 0.5, 0.0, 0.0]]))
    assert main(["solve", "--task", str(tmp_path / "t.json"), "--obstacles", str(wall)]) == 1
    text = capsys.readouterr().out
    assert "Infeasible_Scene" in text and "why:         standing obstacles wall the UGV's start off" in text
    assert "iterations:  0" in text


def test_a_bad_task_or_obstacle_file_is_told_before_the_planner_is_built(tmp_path, monkeypatch, capsys):
    """What CI checks from a fresh install: the one line of a bad ``--task`` is the only line (building the planner
    first would start the NLP's compiler and print its notice before it)."""
    import jaxho.planner

    def no_planner(*a, **k):
        raise AssertionError("the planner was built before the input was checked")

    monkeypatch.setattr(jaxho.planner, "HandoverPlanner", no_planner)
    assert "task file not found" in _one_line_exit_2(["solve", "--task", str(tmp_path / "missing.json")], capsys)
    bad = tmp_path / "bad.json"
    bad.write_text("[[1, 2, 0.3]]")
    assert "obstacles have shape" in _one_line_exit_2(["solve", "--obstacles", str(bad)], capsys)
