"""Start-up and first-call latency: what a user waits for before jaxho answers.

Each number comes from fresh processes (a process is what a user starts), timed from outside:

* ``jaxho --help`` and ``jaxho --version`` (no JAX, no CasADi);
* ``import jaxho`` and ``jaxho.Surrogate.load()``;
* the surrogate's first ``predict`` for a batch size the process has not seen, with JAX's
  persistent compilation cache empty (the first process on a machine) and filled (every later
  one), and the steady-state latency of the same call (median of repeats);
* the steady-state latency with float32 and bfloat16 matrix products, and what ``"auto"`` chose;
* the first warm solve of a fresh process against the cold solve of the same task before it (the guess's
  input fitter is compiled by ``Surrogate.load``, and kept in the persistent cache like the networks), with the
  cache empty and filled, and the later warm starts' inference + guess time.

    python benchmarks/startup.py [--reps 5] [--sizes 1 3 64 1024] [--tasks 3]

Writes ``benchmarks/results/startup.{md,json}``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, markdown_table, single_thread, write  # noqa: E402

JAXHO = Path(sys.executable).with_name("jaxho")

PROBE = r"""
import json, sys, time
t0 = time.perf_counter()
import jaxho
sur = jaxho.Surrogate.load()
t1 = time.perf_counter()
from jaxho.runtime import resolve_matmul
tasks = jaxho.sample_tasks(max(SIZES), seed=0)
out = {"load_s": t1 - t0, "auto": resolve_matmul("auto"), "first_s": {}, "steady_ms": {}}
for n in SIZES:
    for matmul in MATMULS:
        t = time.perf_counter(); sur.predict(tasks[:n], matmul=matmul); first = time.perf_counter() - t
        times = []
        for _ in range(REPS):
            t = time.perf_counter(); sur.predict(tasks[:n], matmul=matmul); times.append(time.perf_counter() - t)
        out["first_s"][f"{n}/{matmul}"] = first
        out["steady_ms"][f"{n}/{matmul}"] = 1e3 * sorted(times)[len(times) // 2]
print("RESULT " + json.dumps(out))
"""


#: a user's first session: build the planner, load the model, then each task cold and warm
WARM_PROBE = r"""
import json, time
import jaxho
cfg = jaxho.load_config()
planner = jaxho.HandoverPlanner(cfg)
t = time.perf_counter(); sur = jaxho.Surrogate.load(); load = time.perf_counter() - t
rows = []
for task in jaxho.sample_tasks(TASKS, seed=cfg.benchmark.seed, cfg=cfg):
    cold = planner.solve(task)
    warm = planner.solve(task, init=sur)
    rows.append({"cold_s": cold.total_time, "warm_s": warm.total_time, "init_s": warm.init_time,
                 "cold_ok": cold.success, "warm_ok": warm.success})
print("RESULT " + json.dumps({"build_s": planner.build_time, "load_s": load, "rows": rows}))
"""


#: every process starts in an empty directory, as a user's would (not beside the source tree)
CWD = tempfile.mkdtemp(prefix="jaxho-startup-")


def _wall(cmd: list[str], env: dict) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, capture_output=True, cwd=CWD)
    return time.perf_counter() - t


def _probe(sizes, matmuls, reps, env) -> dict:
    code = PROBE.replace("SIZES", repr(list(sizes))).replace("MATMULS", repr(list(matmuls))).replace("REPS", str(reps))
    r = subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True, cwd=CWD)
    return json.loads(next(line for line in r.stdout.splitlines() if line.startswith("RESULT "))[7:])


def _warm_probe(tasks: int, env) -> dict:
    r = subprocess.run([sys.executable, "-c", WARM_PROBE.replace("TASKS", str(tasks))], env=env, check=True,
                       capture_output=True, text=True, cwd=CWD)
    return json.loads(next(line for line in r.stdout.splitlines() if line.startswith("RESULT "))[7:])


def jaxho_file() -> str:
    r = subprocess.run([sys.executable, "-c", "import jaxho; print(jaxho.__file__)"], check=True, capture_output=True,
                       text=True, cwd=CWD)
    return r.stdout.strip()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 3, 64, 1024])
    ap.add_argument("--tasks", type=int, default=3, help="tasks of the first-warm-solve probe (the first is the one that counts)")
    ap.add_argument("--installed", action="store_true", help="say in the table that jaxho was installed from a wheel")
    args = ap.parse_args()
    single_thread()
    cache = Path(tempfile.mkdtemp(prefix="jaxho-cache-"))
    env = {**os.environ, "JAXHO_CACHE_DIR": str(cache)}
    try:
        cli = {what: statistics.median(_wall([str(JAXHO), flag], env) for _ in range(args.reps))
               for what, flag in (("jaxho --help", "--help"), ("jaxho --version", "--version"))}
        imp = statistics.median(_wall([sys.executable, "-c", "import jaxho"], env) for _ in range(args.reps))
        heavy = statistics.median(_wall([sys.executable, "-c", "import jaxho, jaxho.planner, jaxho.surrogate"], env)
                                  for _ in range(args.reps))
        matmuls = ["float32", "bfloat16"]
        empty = _probe(args.sizes, matmuls, args.reps, env)  # fills the cache
        filled = _probe(args.sizes, matmuls, args.reps, env)
        off = _probe(args.sizes, matmuls, args.reps, {**env, "JAXHO_CACHE_DIR": "off"})
        first = {"empty": _warm_probe(args.tasks, {**env, "JAXHO_CACHE_DIR": str(cache / "warm")})}
        first["filled"] = _warm_probe(args.tasks, {**env, "JAXHO_CACHE_DIR": str(cache / "warm")})
    finally:
        shutil.rmtree(cache, ignore_errors=True)

    rows = [[what, f"{1e3 * s:.0f} ms"] for what, s in cli.items()]
    rows += [["import jaxho", f"{1e3 * imp:.0f} ms"],
             ["import jaxho + planner + surrogate (JAX, CasADi, Flax)", f"{1e3 * heavy:.0f} ms"],
             ["jaxho.Surrogate.load() in a fresh process (imports included)", f"{filled['load_s']:.2f} s"]]
    lat_rows = []
    for n in args.sizes:
        for m in matmuls:
            k = f"{n}/{m}"
            lat_rows.append([n, m, f"{off['first_s'][k]:.2f}", f"{empty['first_s'][k]:.2f}", f"{filled['first_s'][k]:.2f}",
                             f"{filled['steady_ms'][k]:.1f}"])
    md = "\n".join([
        f"# Start-up and first-call latency\n\nMachine: {machine()}; one thread; jaxho "
        f"{'installed from a wheel' if args.installed else 'from the checkout'} ({Path(jaxho_file()).parent}). "
        f"`[inference] matmul = \"auto\"` chose **{filled['auto']}** here.\n",
        markdown_table(["what", "wall time (median)"], rows), "",
        "Surrogate `predict` for a batch size the process has not seen (first call, s) and again (steady, ms). "
        "`cache off`: no persistent cache; `empty`: the first process with the cache on (it fills it); "
        "`filled`: a later process.\n",
        markdown_table(["tasks", "matmul", "first, cache off [s]", "first, cache empty [s]", "first, cache filled [s]",
                        "steady [ms]"], lat_rows), "",
        "A fresh process planning its first tasks (planner built, model loaded, then each task cold and warm): the first "
        "warm solve against the cold solve of the same task just before it, and the later warm starts' inference + "
        "guess. `Surrogate.load` compiles the guess's input fitter (its time is in the load column).\n",
        markdown_table(["cache", "build [s]", "Surrogate.load [s]", "first warm: inference + guess [ms]",
                        "first warm, total [s]", "cold, same task [s]", "later warm: inference + guess, median [ms]"],
                       [[k, f"{v['build_s']:.2f}", f"{v['load_s']:.2f}", f"{1e3 * v['rows'][0]['init_s']:.0f}",
                         f"{v['rows'][0]['warm_s']:.3f}", f"{v['rows'][0]['cold_s']:.3f}",
                         f"{1e3 * statistics.median(r['init_s'] for r in v['rows'][1:]):.0f}" if len(v["rows"]) > 1 else "-"]
                        for k, v in first.items()]),
    ])
    write("startup", md, {"machine": machine(), "args": vars(args), "cli_s": cli, "import_s": imp, "import_heavy_s": heavy,
                          "cache_off": off, "cache_empty": empty, "cache_filled": filled,
                          "first_warm_solve": first})


if __name__ == "__main__":
    main()
