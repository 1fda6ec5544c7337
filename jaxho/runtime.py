"""What jaxho asks of the machine it runs on: native bfloat16 products and JAX's compilation cache.

* :func:`native_bfloat16` says whether JAX's default device multiplies bfloat16 matrices in
  hardware: a CPU with AMX-BF16 tiles (Intel Sapphire Rapids and later), an NVIDIA GPU of compute
  capability 8.0 or more, a TPU. ``[inference] matmul = "auto"`` (:func:`resolve_matmul`) reads
  bfloat16 operands only there; elsewhere bfloat16 is emulated and slower than float32 (measured:
  11 % slower on an AVX-512 CPU without AMX). A CPU with only AVX512-BF16 is not counted: it was
  never measured faster.
* :func:`enable_compilation_cache` points JAX's persistent compilation cache at
  ``$JAXHO_CACHE_DIR`` (default ``~/.cache/jaxho/jax``) unless the user set one, so that a second
  process does not compile the surrogate's networks again.
* :func:`nlp_cache_dir` is where :mod:`jaxho.compiled` keeps the NLP's compiled functions: beside JAX's
  cache (``~/.cache/jaxho/nlp``, or ``$JAXHO_CACHE_DIR/nlp``), off with it (``JAXHO_CACHE_DIR=off``).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

#: the operand types of the surrogate's matrix products, and ``"auto"`` (chosen by :func:`native_bfloat16`)
MATMUL_CHOICES = ("auto", "float32", "bfloat16")

#: CPU flags (``/proc/cpuinfo``) of native bfloat16 matrix products
_CPU_BF16_FLAGS = ("amx_bf16",)


def _cpu_flags(cpuinfo: str | Path = "/proc/cpuinfo") -> set[str]:
    """The CPU's feature flags (empty where ``/proc/cpuinfo`` is absent, as on macOS)."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags") and ":" in line:
            return set(line.split(":", 1)[1].split())
    return set()


def _device_has_bf16(platform: str, compute_capability: str | None, cpu_flags: set[str]) -> bool:
    """The rule of :func:`native_bfloat16`, on given facts (tested on its own)."""
    if platform == "tpu":
        return True
    if platform in ("gpu", "cuda"):
        try:
            return float(compute_capability or 0) >= 8.0
        except ValueError:
            return False
    if platform == "cpu":
        return any(f in cpu_flags for f in _CPU_BF16_FLAGS)
    return False


@functools.cache
def native_bfloat16() -> bool:
    """Whether JAX's default device has native bfloat16 matrix products (see the module docstring)."""
    import jax

    dev = jax.devices()[0]
    return _device_has_bf16(dev.platform, getattr(dev, "compute_capability", None),
                            _cpu_flags() if dev.platform == "cpu" else set())


def resolve_matmul(matmul: str) -> str:
    """``"auto"`` -> ``"bfloat16"`` where :func:`native_bfloat16`, else ``"float32"``; the others as they are."""
    if matmul not in MATMUL_CHOICES:
        raise ValueError(f"matmul = {matmul!r}; choose from {list(MATMUL_CHOICES)}")
    if matmul == "auto":
        return "bfloat16" if native_bfloat16() else "float32"
    return matmul


def cache_dir() -> Path:
    """Where jaxho keeps JAX's compiled programs: ``$JAXHO_CACHE_DIR`` or ``~/.cache/jaxho/jax``."""
    env = os.environ.get("JAXHO_CACHE_DIR")
    if env:
        return Path(env).expanduser().resolve()
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return (base / "jaxho" / "jax").resolve()


def nlp_cache_dir() -> Path | None:
    """Where :mod:`jaxho.compiled` keeps compiled NLP functions: ``$JAXHO_CACHE_DIR/nlp`` or
    ``~/.cache/jaxho/nlp`` (beside JAX's ``~/.cache/jaxho/jax``); ``None`` when ``JAXHO_CACHE_DIR`` is ``"off"``."""
    env = os.environ.get("JAXHO_CACHE_DIR")
    if env and env.lower() == "off":
        return None
    if env:
        return Path(env).expanduser().resolve() / "nlp"
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return (base / "jaxho" / "nlp").resolve()


def enable_compilation_cache() -> Path | None:
    """Turn on JAX's persistent compilation cache in :func:`cache_dir` unless one is already set
    (``jax_compilation_cache_dir``, ``JAX_COMPILATION_CACHE_DIR``) or ``JAXHO_CACHE_DIR`` is
    ``"off"``; the directory in use, or ``None`` when off. Programs that compile in more than
    0.1 s are kept (JAX's default is 1 s, which would skip the small batch sizes)."""
    import jax

    if os.environ.get("JAXHO_CACHE_DIR", "").lower() == "off":
        return None
    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    d = cache_dir()
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: run without the cache
        return None
    jax.config.update("jax_compilation_cache_dir", str(d))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)
    return d


def machine() -> str:
    """The CPU as /proc/cpuinfo names it, whether it has AVX-512 and AMX-BF16 (what bfloat16 speed depends on), its
    cores and Python: what a recorded time says about the machine that gave it."""
    import os
    import platform
    from pathlib import Path

    model, flags = platform.processor() or platform.machine(), set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and model in ("", platform.machine(), platform.processor()):
                model = value.strip()
            elif key.strip() == "flags" and not flags:
                flags = set(value.split())
    except OSError:
        pass
    units = f"AVX-512 {'yes' if 'avx512f' in flags else 'no'}, AMX-BF16 {'yes' if 'amx_bf16' in flags else 'no'}"
    return f"{model} ({platform.machine()}; {units}), {os.cpu_count()} cores, Python {platform.python_version()}"
