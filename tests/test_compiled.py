"""Compiled NLP functions (jaxho.compiled): the virtual machine's iterations and optimum, a cache that a
second process loads, that concurrent processes share, and the virtual machine wherever compiling cannot be.

Most tests compile a tiny NLP (a fraction of a second); one slow test compiles the handover NLP itself."""

import json
import logging
import os
import subprocess
import sys
import textwrap

import casadi as ca
import numpy as np
import pytest

from jaxho import compiled
from jaxho.config import load_config
from jaxho.errors import ConfigError

OPTS = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-10}


def tiny(scale: float = 1.0):
    """A chained Rosenbrock NLP of 6 variables with a parameter and a ring constraint."""
    x, p = ca.SX.sym("x", 6), ca.SX.sym("p")
    f = sum(p * (x[i + 1] - x[i] ** 2) ** 2 + (1 - x[i]) ** 2 for i in range(5))
    g = ca.vertcat(scale * ca.sumsqr(x), x[0] * x[5])
    return {"x": x, "p": p, "f": f, "g": g}


ARGS = dict(x0=[-1.2, 1, -1.2, 1, -1.2, 1], p=100.0, lbg=[0, -1], ubg=[5, 1])


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """Compiled functions on (tests run with JAXHO_CODEGEN=off, tests/conftest.py), in a cache of their own."""
    monkeypatch.setenv("JAXHO_CODEGEN", "wait")  # compiled in the foreground (the background: tests of their own)
    monkeypatch.setenv("JAXHO_CACHE_DIR", str(tmp_path / "cache"))
    compiled._SAID.clear()
    return tmp_path / "cache" / "nlp"


@pytest.fixture
def background(cache, monkeypatch):
    """Compiled functions on, a missing library compiled in the background ([codegen] background = true)."""
    monkeypatch.delenv("JAXHO_CODEGEN")
    compiled._FAILED.clear()
    return cache


def _finished(library) -> None:
    """Wait for the background compile of ``library`` to end: it holds the library's lock until then."""
    with compiled._lock(library.with_suffix(".lock")):
        pass


def test_a_missing_library_compiles_in_the_background_while_the_virtual_machine_solves(background, caplog):
    settings = load_config().codegen
    assert settings.background
    with caplog.at_level(logging.WARNING, logger="jaxho.compiled"):
        s, build = compiled.nlpsol_build("tiny", "ipopt", tiny(), OPTS, settings)
        again, second = compiled.nlpsol_build("tiny", "ipopt", tiny(), OPTS, settings)  # while it compiles: no second compile
    assert build.action == second.action == "compiling" and build.path == second.path
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 1 and "in the background" in lines[0], lines  # one line says what is happening
    vm = ca.nlpsol("tiny_vm", "ipopt", tiny(), OPTS)
    r, rv = s(**ARGS), vm(**ARGS)  # the first answer comes from the virtual machine, at once
    assert s.stats()["iter_count"] == vm.stats()["iter_count"] and np.array_equal(np.asarray(r["x"]), np.asarray(rv["x"]))
    _finished(build.path)
    assert build.path.exists() and json.loads(build.path.with_suffix(".json").read_text())["background"] is True
    assert not [p for p in background.iterdir() if p.name.startswith(".build")]  # the build folder is gone
    fast, done = compiled.refreshed("tiny", "ipopt", tiny(), OPTS, build)
    assert done.action == "loaded after compiling" and done.path == build.path
    rf = fast(**ARGS)
    assert fast.stats()["n_call_nlp_hess_l"] > 0 and np.array_equal(np.asarray(rf["x"]), np.asarray(rv["x"]))
    assert compiled.refreshed("tiny", "ipopt", tiny(), OPTS, done) is None  # only a compiling build is refreshed
    _, later = compiled.nlpsol_build("tiny", "ipopt", tiny(), OPTS, settings)  # a later solver (or process) loads it
    assert later.action == "loaded"


def test_a_failed_background_compile_leaves_its_reason_and_the_virtual_machine_serves(background, caplog):
    settings = load_config().replace(codegen={"compiler": "false"}).codegen
    _, build = compiled.nlpsol_build("tiny", "ipopt", tiny(), OPTS, settings)
    assert build.action == "compiling"
    _finished(build.path)
    failed = build.path.with_suffix(".failed")
    assert failed.is_file() and "false exit 1" in failed.read_text() and not build.path.exists()
    assert compiled.refreshed("tiny", "ipopt", tiny(), OPTS, build) is None
    compiled._FAILED.clear()  # as a new process would find it
    with caplog.at_level(logging.WARNING, logger="jaxho.compiled"):
        s, vm = compiled.nlpsol_build("tiny", "ipopt", tiny(), OPTS, settings)
    assert vm.action == "vm" and "false exit 1" in vm.reason and str(failed) in vm.reason  # how to try again
    assert any("virtual machine" in r.getMessage() for r in caplog.records)
    s(**ARGS)
    assert s.stats()["return_status"] == "Solve_Succeeded"


def test_compiled_functions_take_the_same_iterations_to_the_same_optimum(cache):
    settings = load_config().codegen
    s = compiled.nlpsol("tiny", "ipopt", tiny(), OPTS, settings)
    assert compiled.BUILDS[-1].action == "compiled", compiled.BUILDS[-1]
    library = compiled.BUILDS[-1].path
    assert library.parent == cache and library.exists() and library.suffix == ".so"
    vm = ca.nlpsol("tiny_vm", "ipopt", tiny(), OPTS)
    r, rv = s(**ARGS), vm(**ARGS)
    assert s.stats()["return_status"] == vm.stats()["return_status"] == "Solve_Succeeded"
    assert s.stats()["iter_count"] == vm.stats()["iter_count"]
    assert np.array_equal(np.asarray(r["x"]), np.asarray(rv["x"]))  # the same operations: the same bits
    assert np.array_equal(np.asarray(r["lam_g"]), np.asarray(rv["lam_g"]))
    for name in ("nlp_hess_l", "nlp_jac_g"):  # and the functions really are the library's
        assert s.stats()[f"n_call_{name}"] > 0
    meta = json.loads(library.with_suffix(".json").read_text())
    assert meta["flags"] == list(settings.flags) and meta["casadi"] == ca.__version__
    again = compiled.nlpsol("tiny2", "ipopt", tiny(), {**OPTS, "ipopt.mu_init": 1e-3}, settings)  # an IPOPT option: same library
    assert compiled.BUILDS[-1].action == "loaded" and compiled.BUILDS[-1].path == library
    again(**ARGS)
    assert again.stats()["return_status"] == "Solve_Succeeded"
    assert sorted(p.suffix for p in cache.iterdir()) == [".json", ".lock", ".so"]  # no temporary left behind


def test_the_key_follows_everything_the_library_depends_on():
    settings = load_config().codegen
    key = compiled.cache_key(tiny(), "ipopt", OPTS, settings)
    assert key == compiled.cache_key(tiny(), "ipopt", OPTS, settings)  # rebuilt expressions: the same key
    same = [{**OPTS, "ipopt.tol": 1e-6}, {**OPTS, "error_on_fail": True}, {**OPTS, "ipopt.mu_init": 0.1}]
    assert all(compiled.cache_key(tiny(), "ipopt", o, settings) == key for o in same)
    other = [compiled.cache_key(tiny(2.0), "ipopt", OPTS, settings),
             compiled.cache_key(tiny(), "ipopt", {**OPTS, "ipopt.hessian_approximation": "limited-memory"}, settings),
             compiled.cache_key(tiny(), "ipopt", {**OPTS, "expand": True}, settings),
             compiled.cache_key(tiny(), "sqpmethod", {"print_time": False}, settings),
             compiled.cache_key(tiny(), "ipopt", OPTS, load_config().replace(codegen={"flags": ["-O2"]}).codegen)]
    assert len({key, *other}) == len(other) + 1


def test_a_second_process_loads_the_library_instead_of_compiling(cache):
    compiled.nlpsol("tiny", "ipopt", tiny(), OPTS)
    library = compiled.BUILDS[-1].path
    stamp = library.stat().st_mtime_ns
    out = _child(os.environ, "s = compiled.nlpsol('t', 'ipopt', tiny(), OPTS); s(**ARGS)")
    assert out["action"] == "loaded" and out["path"] == str(library) and out["status"] == "Solve_Succeeded"
    assert library.stat().st_mtime_ns == stamp


def test_concurrent_processes_compile_once_and_share_the_library(cache, tmp_path):
    slow = tmp_path / "slowcc.sh"  # a compiler that takes 2 s, so that both processes are sure to need it at once
    slow.write_text('sleep 2\nexec cc "$@"\n')
    env = {**os.environ, "SLOWCC": f"sh {slow}"}
    code = ("s = compiled.nlpsol('t', 'ipopt', tiny(), OPTS, load_config().replace(codegen={'compiler': os.environ['SLOWCC']}).codegen)\n"
            "s(**ARGS)")
    procs = [_spawn(env, code) for _ in range(2)]
    outs = [_collect(p) for p in procs]
    assert sorted(o["action"] for o in outs) == ["compiled", "loaded"]  # the lock: one compiles, the other waits and loads
    assert {o["path"] for o in outs} == {str(next(cache.glob("*.so")))} and all(o["status"] == "Solve_Succeeded" for o in outs)
    assert not [p for p in cache.iterdir() if p.name.startswith(".build")]


def test_a_damaged_library_is_made_again(cache):
    settings = load_config().codegen
    cache.mkdir(parents=True)
    library = cache / f"nlp-{compiled.cache_key(tiny(), 'ipopt', OPTS, settings)}.so"
    library.write_bytes(b"not a shared library")
    s = compiled.nlpsol("tiny", "ipopt", tiny(), OPTS, settings)
    assert compiled.BUILDS[-1].action == "compiled" and compiled.BUILDS[-1].path == library
    s(**ARGS)
    assert s.stats()["return_status"] == "Solve_Succeeded"


def test_without_a_compiler_or_when_it_fails_the_virtual_machine_serves_with_one_line(cache, caplog):
    base = load_config().codegen
    for compiler, says in (("no-such-compiler-jaxho", "is not on PATH"), ("false", "compiling the NLP's functions failed (false exit 1")):
        settings = load_config().replace(codegen={"compiler": compiler}).codegen
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="jaxho.compiled"):
            s = compiled.nlpsol("tiny", "ipopt", tiny(), OPTS, settings)
            compiled.nlpsol("tiny", "ipopt", tiny(), OPTS, settings)  # said once per process
        lines = [r.getMessage() for r in caplog.records]
        assert len(lines) == 1 and says in lines[0] and "virtual machine" in lines[0], lines
        assert compiled.BUILDS[-1].action == "vm" and says.split(" (")[0] in compiled.BUILDS[-1].reason
        s(**ARGS)
        assert s.stats()["return_status"] == "Solve_Succeeded"
    assert not list(cache.glob("*.so")) and base.compiler == "cc"


def test_the_switches_that_turn_it_off(cache, monkeypatch):
    off = load_config().replace(codegen={"enabled": False}).codegen
    compiled.nlpsol("tiny", "ipopt", tiny(), OPTS, off)
    assert compiled.BUILDS[-1].action == "vm"
    for var in ("JAXHO_CODEGEN", "JAXHO_CACHE_DIR"):
        with monkeypatch.context() as m:
            m.setenv(var, "off")
            assert not compiled.enabled(load_config().codegen)
            compiled.nlpsol("tiny", "ipopt", tiny(), OPTS)
            assert compiled.BUILDS[-1].action == "vm" and compiled.BUILDS[-1].reason == "off"
    assert not list(cache.glob("*.so"))


class Twice(ca.Callback):
    def __init__(self):
        ca.Callback.__init__(self)
        self.construct("twice", {"enable_fd": True})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def eval(self, arg):
        return [2 * arg[0]]


def test_mx_problems_compile_unless_they_call_python(cache):
    x, p = ca.MX.sym("x", 3, 4), ca.MX.sym("p")
    xs = ca.SX.sym("xs", 3)
    stage = ca.Function("stage", [xs], [ca.sumsqr(xs - 1) + xs[0] * xs[1] ** 2])
    prob = {"x": ca.vec(x), "p": p, "f": p * ca.sum2(stage.map(4)(x)), "g": ca.sum1(ca.vec(x))}
    s = compiled.nlpsol("mapped", "ipopt", prob, OPTS)
    assert compiled.BUILDS[-1].action == "compiled"
    vm = ca.nlpsol("mapped_vm", "ipopt", prob, OPTS)
    args = dict(x0=np.zeros(12), p=1.0, lbg=-1, ubg=1)
    r, rv = s(**args), vm(**args)
    assert s.stats()["iter_count"] == vm.stats()["iter_count"] and np.allclose(np.asarray(r["x"]), np.asarray(rv["x"]), atol=1e-12)
    cb = Twice()  # a Python callback (what the callback backend builds around JAX): no C for it
    y = ca.MX.sym("y", 2)
    compiled.nlpsol("cb", "ipopt", {"x": y, "f": ca.sumsqr(cb(y) - 1)}, OPTS)
    assert compiled.BUILDS[-1].action == "vm" and "callback" in compiled.BUILDS[-1].reason
    assert len(list(cache.glob("*.so"))) == 1


def test_codegen_settings_are_checked():
    with pytest.raises(ConfigError, match="flags"):
        load_config().replace(codegen={"flags": "-O2"})
    with pytest.raises(ConfigError, match="timeout"):
        load_config().replace(codegen={"timeout": 0.0})
    with pytest.raises(ConfigError, match="unknown key"):
        load_config().replace(codegen={"optimise": True})
    from jaxho.config import config_from_stored

    older = {k: v for k, v in load_config().to_dict().items() if k != "codegen"}  # a store or model made before [codegen]
    mine = {**load_config().to_dict(), "codegen": {**load_config().to_dict()["codegen"], "enabled": False}}
    assert config_from_stored(older).codegen == config_from_stored(mine).codegen == load_config().codegen  # how, not what


@pytest.mark.slow
def test_the_handover_planner_compiled_agrees_with_the_virtual_machine(background, cfg):
    """The default planner's NLP compiled with the shipped flags, in the background: it answers in the virtual
    machine at once, then with the library, the same iterations and optimum on 3 tasks."""
    from jaxho.planner import HandoverPlanner
    from jaxho.tasks import sample_tasks

    vm = HandoverPlanner(cfg.replace(codegen={"enabled": False}))
    assert compiled.BUILDS[-1].action == "vm"
    fast = HandoverPlanner(cfg)
    build = compiled.BUILDS[-1]
    assert build.action == "compiling" and fast.compiling, build
    tasks = sample_tasks(3, seed=2026, cfg=cfg)
    first = fast.solve(tasks[0])  # answered at once, in the virtual machine, while the library compiles
    _finished(build.path)
    for k, task in enumerate(tasks):
        a, b = fast.solve(task), vm.solve(task)  # the planner now solves with the library
        assert a.success and b.success
        assert a.iterations == b.iterations
        assert a.cost["total"] == pytest.approx(b.cost["total"], rel=1e-12)
        np.testing.assert_allclose(a.w, b.w, rtol=0, atol=1e-9)
        if k == 0:
            assert compiled.BUILDS[-1].action == "loaded after compiling" and not fast.compiling
            assert first.iterations == a.iterations and np.array_equal(first.w, a.w)
    again = HandoverPlanner(cfg)  # a second planner (another process would do the same): loads, no compile
    assert compiled.BUILDS[-1].action == "loaded"
    assert again.solve(task).iterations == b.iterations


PRELUDE = textwrap.dedent("""
    import json, os, sys
    sys.path.insert(0, {tests!r})
    from test_compiled import ARGS, OPTS, tiny
    from jaxho import compiled
    from jaxho.config import load_config
""")


def _spawn(env, code):
    script = PRELUDE.format(tests=os.path.dirname(__file__)) + code + (
        "\nb = compiled.BUILDS[-1]\nprint(json.dumps({'action': b.action, 'path': str(b.path), "
        "'status': s.stats()['return_status']}))\n")
    return subprocess.Popen([sys.executable, "-c", script], env=dict(env), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _collect(proc):
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


def _child(env, code):
    return _collect(_spawn(env, code))
