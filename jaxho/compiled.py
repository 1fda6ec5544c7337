"""The NLP's functions as compiled C, cached on disk: :func:`nlpsol` in place of ``casadi.nlpsol``.

IPOPT asks the NLP for ``f``, ``g``, the gradient of ``f``, the Jacobian of ``g`` and the Hessian of the
Lagrangian at every iteration. CasADi evaluates them in its virtual machine; here they are generated as
C (``casadi.CodeGenerator``, the same operations in the same order), compiled once into a shared library
with the system compiler and loaded back (``casadi.nlpsol(name, solver, "lib.so", options)``), so a
solve takes the same iterations to the same optimum in less time per iteration
(``benchmarks/iteration_cost.py``).

The library is cached in :func:`jaxho.runtime.nlp_cache_dir` (``~/.cache/jaxho/nlp``, or
``$JAXHO_CACHE_DIR/nlp``) under a hash of everything it depends on: the problem's expressions
(CasADi's serialization of ``(x, p) -> (f, g)``), the solver plugin and the options that decide which
functions it derives, CasADi's version, the compiler (its ``--version``) and the flags. A second process
loads it instead of compiling. Processes that need the same library at once (``jaxho generate``'s
workers) take turns on a lock file; the one that compiles writes a temporary file and renames it into
place, so no process ever loads a half-written library.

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


def nlpsol(name: str, solver: str, problem: Mapping[str, Any], options: Mapping[str, Any] | None = None,
           settings: CodegenConfig | None = None) -> ca.Function:
    """``casadi.nlpsol(name, solver, problem, options)`` with the problem's functions compiled (see the
    module docstring); the virtual machine's solver where they cannot be. ``settings``: ``[codegen]``
    (default: configs/default.toml's)."""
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
    if key in _FAILED:
        return _vm(name, solver, problem, options, _FAILED[key], say=True)
    library = directory / f"nlp-{key}.so"
    if library.exists():
        loaded = _load(name, solver, library, options, problem, key)
        if loaded is not None:
            return loaded
    with _lock(directory / f"nlp-{key}.lock"):
        if library.exists():  # another process compiled it while this one waited
            loaded = _load(name, solver, library, options, problem, key)
            if loaded is not None:
                return loaded
            library.unlink(missing_ok=True)  # unloadable (a foreign or damaged file): made again
        vm = ca.nlpsol(name, solver, dict(problem), options)
        try:
            seconds = _compile(vm, library, command, settings)
        except _CompileError as e:
            _FAILED[key] = f"compiling the NLP's functions failed ({e})"
            return _said(vm, key, _FAILED[key])
    loaded = _load(name, solver, library, options, problem, key, action="compiled", seconds=seconds)
    return loaded if loaded is not None else _said(vm, key, f"the library just compiled does not load ({library})")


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
    log.info("jaxho: compiling the NLP's functions to C, once for this problem and machine (about a minute): %s", library)
    build = Path(tempfile.mkdtemp(prefix=".build-", dir=library.parent))
    try:
        gen = ca.CodeGenerator("nlp.c", {})
        gen.add(vm.oracle())
        for fname in vm.get_function():
            gen.add(vm.get_function(fname))
        source = gen.generate(f"{build}{os.sep}")
        target = build / library.name
        cmd = [*command, *settings.flags, "-fPIC", "-shared", source, "-o", str(target), "-lm"]
        children = resource.getrusage(resource.RUSAGE_CHILDREN) if resource else None
        try:
            run = subprocess.run(cmd, capture_output=True, text=True, timeout=settings.timeout)
        except subprocess.TimeoutExpired:
            raise _CompileError(f"{command[0]} ran past [codegen] timeout = {settings.timeout:g} s") from None
        except OSError as e:
            raise _CompileError(f"{command[0]}: {e.strerror}") from None
        if run.returncode != 0 or not target.exists():
            raise _CompileError(f"{command[0]} exit {run.returncode}: {_first_line(run.stderr or run.stdout)}")
        seconds = time.perf_counter() - t0
        cpu = None
        if children is not None:  # the compiler's own CPU time (on a busy machine its wall time says little)
            now = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = round(now.ru_utime + now.ru_stime - children.ru_utime - children.ru_stime, 3)
        meta = {"casadi": ca.__version__, "compiler": _compiler_identity(settings.compiler), "flags": list(settings.flags),
                "compile_seconds": round(seconds, 3), "compile_cpu_seconds": cpu, "source_bytes": os.path.getsize(source),
                "functions": vm.get_function(), "made": time.strftime("%Y-%m-%dT%H:%M:%S")}
        (build / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
        os.replace(build / "meta.json", library.with_suffix(".json"))
        os.replace(target, library)  # atomic: a reader sees no library or the whole of it
        return seconds
    finally:
        shutil.rmtree(build, ignore_errors=True)


def _load(name, solver, library: Path, options, problem, key, action: str = "loaded", seconds: float | None = None):
    """The solver over ``library``'s functions, or ``None`` if it does not load or does not fit ``problem``."""
    t0 = time.perf_counter()
    try:
        s = ca.nlpsol(name, solver, str(library), options)
    except RuntimeError as e:
        log.debug("cannot load %s: %s", library, _first_line(e))
        return None
    if s.size1_in(0) != problem["x"].numel() or s.size1_in(1) != (problem["p"].numel() if "p" in problem else 0):
        log.debug("%s does not fit the problem (%d, %d variables)", library, s.size1_in(0), s.size1_in(1))
        return None
    BUILDS.append(Build(action, key, library, time.perf_counter() - t0 if seconds is None else seconds))
    return s


def _vm(name, solver, problem, options, reason: str, say: bool = False) -> ca.Function:
    vm = ca.nlpsol(name, solver, dict(problem), options)
    return _said(vm, None, reason) if say else _record(vm, reason)


def _record(vm, reason: str, key=None):
    BUILDS.append(Build("vm", key, None, 0.0, reason))
    return vm


def _said(vm, key, reason: str):
    """``vm`` recorded as a fallback, with one line on the ``jaxho`` logger (once per reason and process)."""
    if reason not in _SAID:
        _SAID.add(reason)
        log.warning("jaxho: %s; the NLP's functions run in CasADi's virtual machine (slower per iteration)", reason)
    return _record(vm, reason, key)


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
