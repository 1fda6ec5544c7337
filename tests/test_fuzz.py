"""Hostile input, thrown at random (hypothesis): tasks, obstacle arrays, task files and config files, at the
validators and at the command line. The only outcomes allowed are a valid result or a named
:class:`~jaxho.errors.JaxhoError`; any other exception is a bug."""

import json
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from jaxho.config import _SECTIONS, DEFAULT_CONFIG, load_config
from jaxho.errors import ConfigError, JaxhoError, TaskError
from jaxho.obstacles import ObstacleError, validate_obstacles
from jaxho.tasks import sample_task, task_box, validate_task, validate_tasks

CFG = load_config()
TASK = sample_task(0, 2, CFG)
#: the fuzzing's own budget: enough examples to find the usual holes, no wall-clock limit (deadline=None)
FUZZ = settings(max_examples=int(os.environ.get("JAXHO_FUZZ_EXAMPLES", 150)), deadline=None, derandomize="JAXHO_FUZZ_EXAMPLES" not in os.environ,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**30, 10**30),
                    st.floats(-10, 10))
scalars = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=6))
json_values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=40),
                                                           st.dictionaries(st.text(max_size=6), inner, max_size=4)),
                           max_leaves=60)


def near(base: np.ndarray):
    """``base`` with a few entries replaced by hostile numbers (non-finite, huge, out of the box)."""
    return st.lists(st.tuples(st.integers(0, base.size - 1), numbers), max_size=3).map(
        lambda edits: _edited(base, edits))


def _edited(base, edits):
    out = np.array(base, dtype=np.float64, copy=True).reshape(-1)
    for i, v in edits:
        out[i] = float(v) if abs(float(v)) < 1e308 else math.copysign(math.inf, float(v))
    return out.reshape(np.shape(base))


tasks = st.one_of(
    near(TASK),
    hnp.arrays(np.float64, st.sampled_from([(32,), (31,), (33,), (), (1, 32), (2, 16), (0,)]),
               elements=st.floats(allow_nan=True, allow_infinity=True, width=64)),
    hnp.arrays(st.sampled_from([np.int64, np.bool_, np.complex128, np.float32]), st.sampled_from([(32,), (3,)])),
    json_values,
)

obstacle_rows = st.lists(st.lists(numbers, min_size=5, max_size=5), max_size=6)
obstacles = st.one_of(
    obstacle_rows,
    hnp.arrays(np.float64, st.sampled_from([(1, 5), (2, 5), (3, 4), (5,), (0, 5), (2, 5, 1), ()]),
               elements=st.one_of(st.floats(-20, 20), st.sampled_from([math.nan, math.inf, -math.inf]))),
    json_values,
)


def _assert_valid_task(arr):
    lo, hi = task_box(CFG)
    assert isinstance(arr, np.ndarray) and arr.shape == (32,) and arr.dtype == np.float64
    assert np.all(np.isfinite(arr)) and np.all(arr >= lo) and np.all(arr <= hi)


@FUZZ
@given(tasks)
@example("")
@example({})
@example(np.full(32, 1 + 1j))
@example([[1.0] * 32, [1.0] * 31])
def test_random_tasks_are_valid_or_named(task):
    try:
        out = validate_task(task, CFG)
    except TaskError as e:
        assert "task" in str(e)
    else:
        _assert_valid_task(out)
    try:
        many = validate_tasks(task, CFG)
    except TaskError:
        pass
    else:
        for t in many:
            _assert_valid_task(t)


@FUZZ
@given(obstacles)
@example([["a", 1, 1, 1, 1]])
@example([[1.0, 1.0, 0.3], [1.0, 1.0, 0.3, 0.0, 0.0]])
def test_random_obstacle_arrays_are_valid_or_named(obs):
    try:
        out = validate_obstacles(obs, TASK, CFG)
    except ObstacleError as e:
        assert "obstacle" in str(e)
    else:
        assert out.ndim == 2 and out.shape[1] == 5 and len(out) <= CFG.obstacles.max
        assert np.all(np.isfinite(out)) and np.all(out[:, 2] > 0)


# ----------------------------------------------------------------------------- files

def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return '""'


SECTION_KEYS = {name: [f.name for f in cls.__dataclass_fields__.values()] for name, cls in _SECTIONS.items()}
toml_scalars = st.one_of(st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True, allow_infinity=True),
                         st.floats(-5, 5), st.text(max_size=5))
toml_values = st.recursive(toml_scalars, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                               st.dictionaries(st.text("abcxyz", min_size=1, max_size=4),
                                                                               inner, max_size=3)), max_leaves=12)


@st.composite
def config_texts(draw):
    """A config file: mostly real sections and keys with random values, some unknown ones, or plain garbage."""
    if draw(st.integers(0, 9)) == 0:
        return draw(st.text(max_size=80))
    lines = []
    for section in draw(st.lists(st.sampled_from(sorted(SECTION_KEYS) + ["nonesuch"]), max_size=3, unique=True)):
        lines.append(f"[{section}]")
        keys = SECTION_KEYS.get(section, []) + ["nonesuch"]
        for key in draw(st.lists(st.sampled_from(keys), max_size=3, unique=True)):
            lines.append(f"{key} = {_toml_value(draw(toml_values))}")
    return "\n".join(lines) + "\n"


def _file(tmp: Path, name: str, content) -> Path:
    p = tmp / name
    if isinstance(content, bytes):
        p.write_bytes(content)
    else:
        p.write_text(content, encoding="utf-8", errors="surrogatepass") if isinstance(content, str) else None
    return p


task_files = st.one_of(json_values.map(json.dumps), tasks.map(lambda t: json.dumps(np.asarray(t).tolist())
                                                               if isinstance(t, np.ndarray) and t.dtype.kind in "fib"
                                                               else json.dumps(str(t))),
                       near(TASK).map(lambda t: json.dumps({"task": t.tolist()})),
                       st.binary(max_size=64), st.text(max_size=40))


@FUZZ
@given(config_texts())
@example("[ugv]\nstate_min = false\n")  # holes the fuzzing found (each raised a TypeError or let NaN through)
@example("[data]\nsplit = false\n")
@example("[warm]\npresets = false\n")
@example("[nlp]\ndt_min = nan\n")
@example("[uav]\nstate_max = [1.0, \"a\"]\n")
def test_random_config_files_load_or_are_named(text):
    with tempfile.TemporaryDirectory() as d:
        path = _file(Path(d), "cfg.toml", text)
        try:
            cfg = load_config(path)
        except ConfigError as e:
            assert str(e)
        else:
            assert cfg.nlp.horizon >= 1


class _Reached(Exception):
    """The stub planner's: the command line accepted every input and went on to plan."""


@FUZZ
@given(task_files, st.one_of(st.none(), config_texts()))
def test_the_command_line_names_any_bad_task_or_config_file(monkeypatch_module, text, cfg_text):
    from jaxho.cli import main

    with tempfile.TemporaryDirectory() as d:
        argv = ["solve", "--task", str(_file(Path(d), "task.json", text))]
        if cfg_text is not None:
            argv += ["--config", str(_file(Path(d), "cfg.toml", cfg_text))]
        err = _capture_stderr()
        try:
            rc = main(argv)
        except _Reached:
            return
        finally:
            text_err = err.close()
        assert rc == 2, text_err
        lines = text_err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("jaxho solve: ") and "Traceback" not in text_err, text_err


class _capture_stderr:
    def __init__(self):
        import io

        self.old, self.buf = sys.stderr, io.StringIO()
        sys.stderr = self.buf

    def close(self) -> str:
        sys.stderr = self.old
        return self.buf.getvalue()


@pytest.fixture(scope="module")
def monkeypatch_module():
    """The planner replaced by a stub that stops the command once the input is accepted (nothing is solved)."""
    import jaxho.planner

    mp = pytest.MonkeyPatch()

    def stub(*a, **k):
        raise _Reached

    mp.setattr(jaxho.planner, "HandoverPlanner", stub)
    yield mp
    mp.undo()


def test_the_default_config_is_what_the_fuzzing_starts_from():
    assert DEFAULT_CONFIG.is_file() and set(SECTION_KEYS) == set(_SECTIONS)
    with pytest.raises(JaxhoError):
        validate_obstacles([["a", 1, 1, 1, 1]], TASK, CFG)
    with pytest.raises(JaxhoError):
        validate_task({"x": 1}, CFG)
