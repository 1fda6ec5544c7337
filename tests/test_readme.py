"""The README is what a new user meets first (issue 35): its Python example runs as written and succeeds, its
command table lists what ``--help`` lists, and its pipeline's commands parse."""

import argparse
import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from jaxho.cli import build_parser

README = Path(__file__).resolve().parents[1] / "README.md"
TEXT = README.read_text()


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    ap = build_parser()
    return next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction)).choices


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {o for a in parser._actions for o in a.option_strings if o.startswith("--") and o != "--help"}


def test_the_command_table_lists_every_option_of_every_command():
    rows = re.findall(r"^\| `jaxho ([a-z-]+)([^`]*)` \|", TEXT, re.M)
    assert rows, "no command table in README.md"
    listed: dict[str, set[str]] = {}
    for command, rest in rows:
        listed.setdefault(command, set()).update(re.findall(r"--[a-z][a-z-]*", rest))
    parsers = _subparsers()
    assert set(parsers) <= set(listed), f"commands missing from the table: {sorted(set(parsers) - set(listed))}"
    assert "Every subcommand that builds a planner or a surrogate takes `--config FILE`" in TEXT
    for command, parser in parsers.items():
        have = _options(parser)
        # --config is said once for all below the table
        assert listed[command] | ({"--config"} & have) == have, (command, sorted(have ^ (listed[command] | {"--config"})))


def test_every_pipeline_command_in_the_readme_parses():
    """The pipeline takes hours as written (5000 missions), so its commands are parsed, not run."""
    block = re.search(r"```bash\n(.*?)```", TEXT, re.S).group(1)
    lines = [ln.split("#")[0].strip().rstrip("&").strip() for ln in block.splitlines()]
    lines = [ln for ln in lines if ln.startswith("jaxho ")]
    assert len(lines) >= 8
    for line in lines:
        try:
            build_parser().parse_args(shlex.split(line)[1:])
        except SystemExit as e:
            pytest.fail(f"README's `{line}` does not parse (exit {e.code})")


#: runs the README's Python example in the current directory; every solve it makes itself is recorded
RUN_EXAMPLE = r"""
import json, sys
import jaxho.planner as P

made = []
solve = P.HandoverPlanner.solve

def recorded(self, *a, **k):
    sol = solve(self, *a, **k)
    if sys._getframe(1).f_code.co_filename == "README.md":
        made.append(sol)
    return sol

P.HandoverPlanner.solve = recorded
ns = {}
exec(compile(sys.argv[1], "README.md", "exec"), ns)
print("RESULT " + json.dumps({"solves": [[s.status, s.init_source, s.iterations] for s in made],
                              "flight": bool(ns["flight"].success), "fidelity": type(ns["sol"].fidelity.max_step_uav).__name__}))
"""


@pytest.mark.slow
def test_the_python_example_runs_as_written_and_every_solve_succeeds(tmp_path, cfg):
    code = re.search(r"```python\n(.*?)```", TEXT, re.S).group(1)
    assert "jaxho.data.generate(" in code and "from_store(store.path)" in code  # it makes the store it retrieves from
    run = subprocess.run([sys.executable, "-c", RUN_EXAMPLE, code], cwd=tmp_path, capture_output=True, text=True,
                         timeout=900)
    assert run.returncode == 0, run.stderr[-3000:]
    out = json.loads(next(ln for ln in run.stdout.splitlines() if ln.startswith("RESULT "))[7:])
    assert len(out["solves"]) == 6, out
    for status, source, _ in out["solves"]:
        assert status == "Solve_Succeeded" and "+cold" not in source, out  # no warm start needed the cold fallback
    assert out["flight"] and out["fidelity"] == "float"
    assert (tmp_path / "mission.png").stat().st_size > 10_000 and (tmp_path / "my-store" / "zarr.json").is_file()
    assert "Solve_Succeeded" in run.stdout and "success:" in run.stdout
