"""Expert-data throughput with 1 and 2 local workers on the same 20 tasks, and the projected time for 5000.

    python benchmarks/generation.py [--n 20] [--seed 100]

Each run fills a fresh store (in a temporary folder) with the first ``n`` attempts of the same task
stream, so both solve exactly the same tasks; the time includes starting the workers and building
their solvers, as a user would see it.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from _common import machine, markdown_table, write

import jaxho  # noqa: E402
from jaxho.data import generate, load  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=100)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--target", type=int, default=5000)
    args = ap.parse_args()
    cfg = jaxho.load_config()
    rows, data = [], {}
    for w in args.workers:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            generate(Path(tmp) / "s", cfg, n=args.n, seed=args.seed, workers=w, progress=False)
            wall = time.perf_counter() - t0
            ds = load(Path(tmp) / "s")
        thr = len(ds) / wall
        rate = ds.success.mean()
        data[w] = {"wall": wall, "attempts": len(ds), "throughput": thr, "success_rate": float(rate),
                   "solve_time_sum": float(ds.solve_time.sum())}
        rows.append([w, len(ds), wall, thr, float(ds.solve_time.sum()) / wall,
                     args.target / rate / thr / 3600])
    base = data[args.workers[0]]["throughput"]
    for r, w in zip(rows, args.workers):
        r.insert(4, data[w]["throughput"] / base)
    md = [f"# Expert-data generation throughput\n\n{args.n} successes, seed {args.seed}; {machine()}.\n",
          markdown_table(["workers", "attempts", "wall [s]", "attempts/s", f"speedup vs {args.workers[0]}",
                          "busy solvers (solve time / wall)", f"projected h for {args.target}"], rows)]
    write("generation", "\n".join(md), {"args": vars(args), "runs": data})


if __name__ == "__main__":
    main()
