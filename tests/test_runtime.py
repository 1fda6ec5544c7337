"""What jaxho asks of the machine: the bfloat16 capability rule and the persistent compilation cache."""

import os
import subprocess
import sys

import pytest

from jaxho import runtime


def test_bfloat16_only_where_the_hardware_multiplies_it_natively(tmp_path):
    rule = runtime._device_has_bf16
    assert rule("tpu", None, set())
    assert rule("gpu", "8.0", set()) and rule("gpu", "9.0", set())
    assert not rule("gpu", "7.5", set()) and not rule("gpu", None, set())
    assert rule("cpu", None, {"avx512f", "amx_tile", "amx_bf16"})
    assert not rule("cpu", None, {"avx512f", "avx512_bf16"})  # never measured faster: float32
    assert not rule("cpu", None, set()) and not rule("metal", None, {"amx_bf16"})
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 amx_bf16 amx_tile\n\nprocessor\t: 1\n")
    assert runtime._cpu_flags(info) == {"fpu", "sse2", "avx2", "amx_bf16", "amx_tile"}
    assert runtime._cpu_flags(tmp_path / "absent") == set()


def test_auto_resolves_by_capability_and_names_are_checked():
    assert runtime.resolve_matmul("auto") == ("bfloat16" if runtime.native_bfloat16() else "float32")
    assert runtime.resolve_matmul("float32") == "float32" and runtime.resolve_matmul("bfloat16") == "bfloat16"
    with pytest.raises(ValueError, match="float16"):
        runtime.resolve_matmul("float16")


def _run(code: str, **env) -> subprocess.CompletedProcess:
    full = {k: v for k, v in os.environ.items() if k not in ("JAXHO_CACHE_DIR", "JAX_COMPILATION_CACHE_DIR")}
    r = subprocess.run([sys.executable, "-c", code], env={**full, **env}, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return r


@pytest.mark.slow
def test_the_surrogate_fills_the_compilation_cache_and_respects_the_users(tmp_path):
    predict = ("import jax, jaxho\nsur = jaxho.Surrogate.load()\nsur.predict(jaxho.sample_tasks(3, seed=0))\n"
               "print(jax.config.jax_compilation_cache_dir)\n")
    mine = tmp_path / "jaxho-cache"
    r = _run(predict, JAXHO_CACHE_DIR=str(mine))
    assert r.stdout.strip().splitlines()[-1] == str(mine.resolve())
    assert any(mine.iterdir()), "nothing was written to the compilation cache"
    theirs = tmp_path / "users-own"
    r = _run(predict, JAXHO_CACHE_DIR=str(mine), JAX_COMPILATION_CACHE_DIR=str(theirs))
    assert r.stdout.strip().splitlines()[-1] == str(theirs)  # a cache the user chose is kept
    r = _run(predict, JAXHO_CACHE_DIR="off")
    assert r.stdout.strip().splitlines()[-1] in ("None", "")
