"""The NLP's functions as compiled C, cached on disk: :func:`nlpsol` in place of ``casadi.nlpsol``.

IPOPT asks the NLP for ``f``, ``g``, the gradient of ``f``, the Jacobian of ``g`` and the Hessian of the
Lagrangian at every iteration. CasADi evaluates them in its virtual machine; here they are generated as
C (``casadi.CodeGenerator``, the same operations in the same order), compiled once into a shared library
with the system compiler and loaded back (``casadi.nlpsol(name, solver, "lib.so", options)``), so a
solve takes the same iterations to the same optimum in less time per iteration
(``benchmarks/studies/iteration_cost.py``).

The library is cached in :func:`jaxho.runtime.nlp_cache_dir` (``~/.cache/jaxho/nlp``, or
``$JAXHO_CACHE_DIR/nlp``) under a hash of everything it depends on: the problem's expressions
(CasADi's serialization of ``(x, p) -> (f, g)``), the solver plugin and the options that decide which
functions it derives, CasADi's version, the compiler (its ``--version``) and the flags. A second process
loads it instead of compiling. Processes that need the same library at once (``jaxho generate``'s
workers) take turns on a lock file; the one that compiles writes a temporary file and renames it into
place, so no process ever loads a half-written library.

A library not yet in the cache is, by default (``[codegen] background = true``), compiled by a background
process of lower priority while the calling process solves in the virtual machine: a first answer never waits
on the compiler. One line on the ``jaxho`` logger says so (a warning, so that it shows without any logging
set up); :func:`refreshed` hands a solver built meanwhile its library once it is there
(:class:`jaxho.planner.HandoverPlanner` asks at every solve), and later processes load it. The long jobs
(``jaxho generate``, ``relabel``, ``benchmark``), whose every solve should be compiled, compile in the
foreground instead (:func:`waiting`, or ``JAXHO_CODEGEN=wait``). A background compile holds the library's lock
until it ends, so that no second process starts the same compile and a foreground one waits for it; one that
fails leaves its reason in ``nlp-KEY.failed``, and the virtual machine serves from then on (one line says so).

The problem may be of SX expressions (``build_nlp``'s translated NLP, fully expanded: large C, a minute to
compile) or of MX expressions over SX functions (e.g. ``map``-ped stage functions: the derivatives stay
per stage, so the C is smaller and compiles several times faster; the arithmetic is then that of the MX
graph, not the SX one's). Off (the virtual machine, as before) with ``[codegen] enabled = false``,
``JAXHO_CODEGEN=off`` or ``JAXHO_CACHE_DIR=off``, for a problem that calls a Python callback (the ``callback``
backend's JAX dynamics have no C code), and, with one line on the ``jaxho`` logger saying why, where there is
no compiler or compiling (or loading) fails.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import logging
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca

try:
    import resource
except ImportError:  # Windows
    resource = None

from .config import CodegenConfig, load_config
from .runtime import nlp_cache_dir

log = logging.getLogger("jaxho.compiled")

#: the version of this module's cache layout (part of every key)
FORMAT = 1

#: ``nlpsol`` options that change how a solve runs, never which functions the solver derives from the problem
#: (all ``<plugin>.*`` options are of that kind too, but for those in :data:`_DERIVING`)
_RUNTIME_OPTIONS = frozenset({
    "print_time", "record_time", "error_on_fail", "verbose", "verbose_init", "iteration_callback",
    "iteration_callback_step", "iteration_callback_ignore_errors", "print_in", "print_out", "dump_in", "dump_out",
    "dump", "dump_dir", "dump_format", "monitor", "show_eval_warnings", "warn_initial_bounds", "eval_errors_fatal",
    "regularity_check", "inputs_check", "max_io", "print_canonical", "user_data",
})
#: plugin options that do decide which functions are derived (IPOPT's quasi-Newton mode needs no Hessian)
_DERIVING = frozenset({"hessian_approximation", "jacobian_approximation", "gradient_approximation"})


@dataclass
class Build:
    """What one :func:`nlpsol` call did: ``"loaded"`` a cached library, ``"compiled"`` one (and loaded it),
    or fell back to the virtual machine (``"vm"``, with the ``reason``); ``seconds`` is the compile or
    load time, ``path`` the library."""

    action: str
    key: str | None = None
    path: Path | None = None
    seconds: float = 0.0
    reason: str = ""


#: every :func:`nlpsol` call's :class:`Build`, in order (tests and benchmarks read them)
BUILDS: list[Build] = []
_SAID: set[str] = set()  # fallback lines already written (one per reason and process)
_FAILED: dict[str, str] = {}  # keys whose compile failed in this process -> why (not tried again)


def enabled(settings: CodegenConfig | None = None) -> bool:
    """Whether compiled functions are wanted: ``settings.enabled`` (default ``[codegen]``), unless
    ``JAXHO_CODEGEN`` or ``JAXHO_CACHE_DIR`` is ``off``."""
    settings = settings or load_config().codegen
    off = ("off", "0", "false", "no")
    if os.environ.get("JAXHO_CODEGEN", "").strip().lower() in off:
        return False
    return settings.enabled and nlp_cache_dir() is not None


def background(settings: CodegenConfig | None = None) -> bool:
    """Whether a missing library is compiled in the background: ``settings.background`` (default ``[codegen]``),
    unless ``JAXHO_CODEGEN=wait`` (compile in the foreground and wait; what the benchmark scripts set)."""
    settings = settings or load_config().codegen
    return settings.background and os.environ.get("JAXHO_CODEGEN", "").strip().lower() != "wait"


def nlpsol(name: str, solver: str, problem: Mapping[str, Any], options: Mapping[str, Any] | None = None,
           settings: CodegenConfig | None = None) -> ca.Function:
    """``casadi.nlpsol(name, solver, problem, options)`` with the problem's functions compiled (see the
    module docstring); the virtual machine's solver where they cannot be, or while they compile in the
    background. ``settings``: ``[codegen]`` (default: configs/default.toml's)."""
    return nlpsol_build(name, solver, problem, options, settings)[0]


def nlpsol_build(name: str, solver: str, problem: Mapping[str, Any], options: Mapping[str, Any] | None = None,
                 settings: CodegenConfig | None = None) -> tuple[ca.Function, Build]:
    """:func:`nlpsol` and what it did (its :class:`Build`; ``"compiling"``: the virtual machine's solver while a
    background process compiles ``build.path``, which :func:`refreshed` then loads)."""
    options = dict(options or {})
    settings = settings or load_config().codegen
    if not enabled(settings):
        return _vm(name, solver, problem, options, "off")
    kind = type(problem["x"])
    if kind not in (ca.SX, ca.MX) or not all(isinstance(v, kind) for k, v in problem.items() if k in ("p", "f", "g")):
        return _vm(name, solver, problem, options, "the problem is not made of SX or MX expressions alone")
    if kind is ca.MX and any(f.class_name() == "CallbackInternal" for f in _oracle(problem).find_functions()):
        return _vm(name, solver, problem, options, "the problem calls a Python callback (a JAX function), which has no C code")
    command = shlex.split(settings.compiler)
    if not command or shutil.which(command[0]) is None:
        return _vm(name, solver, problem, options, f"no C compiler ({settings.compiler!r} is not on PATH)", say=True)
    directory = nlp_cache_dir()
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return _vm(name, solver, problem, options, f"the cache {directory} cannot be made ({e.strerror})", say=True)
    try:
        key = cache_key(problem, solver, options, settings)
    except RuntimeError as e:  # a problem CasADi cannot serialize cannot be generated either
        return _vm(name, solver, problem, options, f"the problem cannot be serialized ({_first_line(e)})", say=True)
    library = directory / f"nlp-{key}.so"
    failed = library.with_suffix(".failed")  # a background compile that failed left its reason here
    if key not in _FAILED and failed.is_file():
        _FAILED[key] = f"compiling the NLP's functions failed ({failed.read_text().strip()}; delete {failed} to try again)"
    if key in _FAILED:
        return _vm(name, solver, problem, options, _FAILED[key], say=True)
    if library.exists():
        loaded = _load(name, solver, library, options, problem, key)
        if loaded is not None:
            return loaded
    if background(settings):
        return _background(name, solver, problem, options, library, command, settings, key)
    with _lock(library.with_suffix(".lock")):
        if library.exists():  # another process compiled it while this one waited
            loaded = _load(name, solver, library, options, problem, key)
            if loaded is not None:
                return loaded
            library.unlink(missing_ok=True)  # unloadable (a foreign or damaged file): made again
        vm = ca.nlpsol(name, solver, dict(problem), options)
        _say_once(f"compiling:{key}", f"jaxho: compiling the NLP's functions to C, once for this problem and machine "
                                      f"(about a minute): {library}")
        try:
            seconds = _compile(vm, library, command, settings)
        except _CompileError as e:
            _FAILED[key] = f"compiling the NLP's functions failed ({e})"
            return _said(vm, key, _FAILED[key])
    loaded = _load(name, solver, library, options, problem, key, action="compiled", seconds=seconds)
    return loaded if loaded is not None else _said(vm, key, f"the library just compiled does not load ({library})")


def refreshed(name: str, solver: str, problem: Mapping[str, Any], options: Mapping[str, Any] | None,
              build: Build) -> tuple[ca.Function, Build] | None:
    """The solver over the library that a background compile (``build.action == "compiling"``) has since
    put in place, or ``None`` while it is not there (or for any other build)."""
    if build.action != "compiling" or build.path is None or not build.path.exists():
        return None
    return _load(name, solver, build.path, dict(options or {}), problem, build.key, action="loaded after compiling")


def waiting(cfg):
    """``cfg`` with ``[codegen] background = false``: a job of many solves compiles first and waits, so that every
    solve it times or stores ran the compiled functions."""
    return cfg.replace(codegen={"background": False})


def _background(name, solver, problem, options, library: Path, command, settings, key) -> tuple[ca.Function, Build]:
    """The virtual machine's solver now, and ``library`` compiled by a detached process of lower priority that
    holds the library's lock until it ends (none is started while another holds it)."""
    vm = ca.nlpsol(name, solver, dict(problem), options)
    pending = Build("compiling", key, library)
    try:
        import fcntl
    except ImportError:  # Windows: no lock; the rename alone keeps the cache whole
        fcntl = None
    fh = open(library.with_suffix(".lock"), "a")
    try:
        if fcntl is not None:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # another process is compiling it
                _say_once(f"compiling:{key}", "jaxho: another process is compiling the NLP's functions to C; solving in "
                                              f"CasADi's virtual machine until it is done ({library})")
                BUILDS.append(pending)
                return vm, pending
        if library.exists():  # compiled while this process built its solver
            loaded = _load(name, solver, library, options, problem, key)
            if loaded is not None:
                return loaded
            library.unlink(missing_ok=True)
        t0 = time.perf_counter()
        build, source = _generate(vm, library)
        spec = {"build": str(build), "source": source, "library": str(library), "command": command,
                "flags": list(settings.flags), "timeout": settings.timeout, "compiler": settings.compiler,
                "functions": vm.get_function(), "generate_seconds": round(time.perf_counter() - t0, 3)}
        (build / "spec.json").write_text(json.dumps(spec))
        try:
            with open(build / "compile.log", "w") as out:
                subprocess.Popen([sys.executable, "-m", "jaxho.compiled", str(build / "spec.json")], stdin=subprocess.DEVNULL,
                                 stdout=out, stderr=subprocess.STDOUT, pass_fds=() if fcntl is None else (fh.fileno(),),
                                 start_new_session=True, close_fds=True)
        except OSError as e:
            shutil.rmtree(build, ignore_errors=True)
            return _said(vm, key, f"the background compile could not start ({e.strerror})")
    finally:
        fh.close()  # the child holds the lock (the same open file) until it ends
    _say_once(f"compiling:{key}", "jaxho: compiling the NLP's functions to C in the background, once for this problem and "
                                  "machine (about a minute); solving in CasADi's virtual machine until then")
    BUILDS.append(pending)
    return vm, pending


def cache_key(problem: Mapping[str, Any], solver: str, options: Mapping[str, Any], settings: CodegenConfig) -> str:
    """The hash a compiled library is filed under: everything the generated code and its compilation depend on."""
    oracle = _oracle(problem)
    deriving = {}
    for k, v in sorted(options.items()):
        plugin, _, sub = k.partition(".")
        if k in _RUNTIME_OPTIONS or (sub and plugin == solver and sub not in _DERIVING):
            continue
        deriving[k] = v
    h = hashlib.sha256()
    h.update(oracle.serialize().encode())
    h.update(json.dumps({"format": FORMAT, "solver": solver, "options": deriving, "casadi": ca.__version__,
                         "compiler": _compiler_identity(settings.compiler), "flags": list(settings.flags)},
                        sort_keys=True, default=repr).encode())
    return h.hexdigest()[:24]


def _oracle(problem: Mapping[str, Any]) -> ca.Function:
    """``(x, p) -> (f, g)``, as nlpsol builds its oracle (absent entries empty)."""
    kind = type(problem["x"])
    return ca.Function("nlp", [problem["x"], problem.get("p", kind(0, 1))],
                       [problem.get("f", kind(0)), problem.get("g", kind(0, 1))], ["x", "p"], ["f", "g"])


class _CompileError(RuntimeError):
    pass


def _compile(vm: ca.Function, library: Path, command: list[str], settings: CodegenConfig) -> float:
    """Generate ``vm``'s functions as C and compile them into ``library`` (a temporary name, then renamed)."""
    t0 = time.perf_counter()
    build, source = _generate(vm, library)
    try:
        _build_library(build, source, library, command, list(settings.flags), settings.timeout, settings.compiler,
                       vm.get_function())
    finally:
        shutil.rmtree(build, ignore_errors=True)
    return time.perf_counter() - t0


def _generate(vm: ca.Function, library: Path) -> tuple[Path, str]:
    """``vm``'s functions as one C file in a new build folder beside ``library``: ``(folder, source)``."""
    build = Path(tempfile.mkdtemp(prefix=".build-", dir=library.parent))
    gen = ca.CodeGenerator("nlp.c", {})
    gen.add(vm.oracle())
    for fname in vm.get_function():
        gen.add(vm.get_function(fname))
    return build, gen.generate(f"{build}{os.sep}")


def _build_library(build: Path, source: str, library: Path, command: list[str], flags: list[str], timeout: float,
                   compiler: str, functions: list[str], background: bool = False) -> float:
    """Compile ``source`` into ``library`` (inside ``build``, then renamed into place with its ``.json``)."""
    t0 = time.perf_counter()
    target = build / library.name
    cmd = [*command, *flags, "-fPIC", "-shared", source, "-o", str(target), "-lm"]
    children = resource.getrusage(resource.RUSAGE_CHILDREN) if resource else None
    try:
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise _CompileError(f"{command[0]} ran past [codegen] timeout = {timeout:g} s") from None
    except OSError as e:
        raise _CompileError(f"{command[0]}: {e.strerror}") from None
    if run.returncode != 0 or not target.exists():
        raise _CompileError(f"{command[0]} exit {run.returncode}: {_first_line(run.stderr or run.stdout)}")
    seconds = time.perf_counter() - t0
    cpu = None
    if children is not None:  # the compiler's own CPU time (on a busy machine its wall time says little)
        now = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = round(now.ru_utime + now.ru_stime - children.ru_utime - children.ru_stime, 3)
    meta = {"casadi": ca.__version__, "compiler": _compiler_identity(compiler), "flags": flags,
            "compile_seconds": round(seconds, 3), "compile_cpu_seconds": cpu, "source_bytes": os.path.getsize(source),
            "functions": functions, "background": background, "made": time.strftime("%Y-%m-%dT%H:%M:%S")}
    (build / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    os.replace(build / "meta.json", library.with_suffix(".json"))
    os.replace(target, library)  # atomic: a reader sees no library or the whole of it
    return seconds


def _background_main(spec_path: str) -> int:
    """The background compile (``python -m jaxho.compiled BUILD/spec.json``, the file :func:`_background` writes):
    compile (one such compile at a time per cache, so a planner that builds several NLPs, e.g. a scene's for each
    obstacle count, does not load every core), put the library in place, or leave the reason in ``nlp-KEY.failed``;
    the build folder removed either way."""
    spec = json.loads(Path(spec_path).read_text())
    build, library = Path(spec["build"]), Path(spec["library"])
    try:
        os.nice(10)  # below the user's own work
    except (AttributeError, OSError):
        pass
    try:
        with _lock(library.parent / "background.lock"):  # one background compile at a time on this machine's cache
            _build_library(build, spec["source"], library, spec["command"], spec["flags"], spec["timeout"], spec["compiler"],
                           spec["functions"], background=True)
        return 0
    except _CompileError as e:
        library.with_suffix(".failed").write_text(f"{e}\n")
        return 1
    finally:
        shutil.rmtree(build, ignore_errors=True)


def _load(name, solver, library: Path, options, problem, key, action: str = "loaded", seconds: float | None = None):
    """The solver over ``library``'s functions and its :class:`Build`, or ``None`` if it does not load or does not
    fit ``problem``."""
    t0 = time.perf_counter()
    try:
        s = ca.nlpsol(name, solver, str(library), options)
    except RuntimeError as e:
        log.debug("cannot load %s: %s", library, _first_line(e))
        return None
    if s.size1_in(0) != problem["x"].numel() or s.size1_in(1) != (problem["p"].numel() if "p" in problem else 0):
        log.debug("%s does not fit the problem (%d, %d variables)", library, s.size1_in(0), s.size1_in(1))
        return None
    build = Build(action, key, library, time.perf_counter() - t0 if seconds is None else seconds)
    BUILDS.append(build)
    return s, build


def _vm(name, solver, problem, options, reason: str, say: bool = False) -> ca.Function:
    vm = ca.nlpsol(name, solver, dict(problem), options)
    return _said(vm, None, reason) if say else _record(vm, reason)


def _record(vm, reason: str, key=None):
    build = Build("vm", key, None, 0.0, reason)
    BUILDS.append(build)
    return vm, build


def _said(vm, key, reason: str):
    """``vm`` recorded as a fallback, with one line on the ``jaxho`` logger (once per reason and process)."""
    _say_once(reason, f"jaxho: {reason}; the NLP's functions run in CasADi's virtual machine (slower per iteration)")
    return _record(vm, reason, key)


def _say_once(what: str, line: str) -> None:
    """``line`` on the ``jaxho`` logger, once per ``what`` and process (a warning: it shows with no logging set up)."""
    if what not in _SAID:
        _SAID.add(what)
        log.warning("%s", line)


@contextlib.contextmanager
def _lock(path: Path):
    """An exclusive lock on ``path`` across processes (none where ``fcntl`` is missing: the rename alone keeps
    the cache whole, at the price of compiling twice)."""
    try:
        import fcntl
    except ImportError:  # Windows
        yield
        return
    with open(path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


@functools.cache
def _compiler_identity(compiler: str) -> str:
    """The compiler's path and the first line of its ``--version`` (a new compiler: a new library)."""
    command = shlex.split(compiler)
    path = shutil.which(command[0]) if command else None
    if path is None:
        return compiler
    try:
        out = subprocess.run([*command, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.TimeoutExpired):
        out = ""
    return f"{compiler} ({os.path.realpath(path)}): {_first_line(out)}"


def _first_line(text) -> str:
    lines = [ln.strip() for ln in str(text).splitlines() if ln.strip()]
    return lines[0][:300] if lines else "no output"


if __name__ == "__main__":
    sys.exit(_background_main(sys.argv[1]))
