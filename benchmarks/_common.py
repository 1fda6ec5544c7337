"""Shared benchmark plumbing: one thread everywhere, tables to stdout and benchmarks/results/."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"
ROOT = Path(__file__).resolve().parents[1]


def single_thread() -> None:
    """Pin BLAS, OpenMP (MUMPS) and XLA to one thread, and compile the NLP's functions before timing any solve;
    call before importing numpy/jax."""
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()
    os.environ.setdefault("JAXHO_CODEGEN", "wait")  # every timed solve runs the compiled NLP functions (jaxho.compiled)


def machine() -> str:
    """The machine a time was measured on (:func:`jaxho.runtime.machine`)."""
    from jaxho.runtime import machine as which

    return which()


def markdown_table(header: list[str], rows: list[list]) -> str:
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}" if abs(v) < 1e4 else f"{v:.0f}"
        return str(v)

    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def write(name: str, markdown: str, data: dict) -> None:
    (RESULTS / name).parent.mkdir(parents=True, exist_ok=True)  # a study's tables may sit in a folder of their own
    (RESULTS / f"{name}.md").write_text(markdown + "\n")
    (RESULTS / f"{name}.json").write_text(json.dumps(data, indent=1, default=float) + "\n")
    print(markdown)
    print(f"\nwritten: {RESULTS / (name + '.md')}, {RESULTS / (name + '.json')}", file=sys.stderr)


def moved_scene(task, obstacles, kind: str, d: float, rng):
    """``(task, obstacles)`` copied, with the UGV's start (``kind = "ugv_start"``) or the first obstacle
    (``"obstacle"``) moved ``d`` metres in a random direction (one ``rng.normal(size=2)`` draw)."""
    import numpy as np

    from jaxho.tasks import SLICES

    v = rng.normal(size=2)
    step = d * v / np.linalg.norm(v)
    task, obstacles = np.array(task, copy=True), np.array(obstacles, copy=True)
    if kind == "ugv_start":
        task[SLICES["ugv_start"].start:SLICES["ugv_start"].start + 2] += step
    elif kind == "obstacle":
        obstacles[0, :2] += step
    else:
        raise ValueError(f"kind must be 'ugv_start' or 'obstacle', got {kind!r}")
    return task, obstacles
