"""A first study of IPOPT options for warm starts (towards issue 6): iterations, time, success, cost.

    python benchmarks/warm_options.py [--n 20] [--seed 2026]

Each task is solved cold with the default options, then warm from the shipped surrogate and from the
oracle (the cold solution itself, primal only) under several option sets, all in one process, one
thread. No cold fallback, so failures show.
"""

from __future__ import annotations

import argparse
import time

from _common import machine, markdown_table, single_thread, write

single_thread()

import numpy as np  # noqa: E402

import jaxho  # noqa: E402

VARIANTS = {
    "defaults (as cold)": {},
    "mu_init 1e-3, push 1e-6": {"mu_init": 1e-3, "bound_push": 1e-6, "bound_frac": 1e-6},
    "mu_init 1e-4, push 1e-6": {"mu_init": 1e-4, "bound_push": 1e-6, "bound_frac": 1e-6},
    "mu_init 1e-5, push 1e-8": {"mu_init": 1e-5, "bound_push": 1e-8, "bound_frac": 1e-8},
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=2026)
    args = ap.parse_args()
    cfg = jaxho.load_config().replace(warm={"fallback_cold": False})
    tasks = jaxho.sample_tasks(args.n, args.seed, cfg)
    sur = jaxho.Surrogate.load()
    cold_planner = jaxho.HandoverPlanner(cfg)
    planners = {name: jaxho.HandoverPlanner(cfg, ipopt=opts) for name, opts in VARIANTS.items()}
    sur.predict(tasks[:1])
    cold_planner.guess(tasks[0], sur)
    rows = {("cold", "defaults"): []}
    for name in VARIANTS:
        rows[("surrogate", name)] = []
        rows[("oracle", name)] = []
    t0 = time.perf_counter()
    for i, task in enumerate(tasks):
        cold = cold_planner.solve(task)
        rows[("cold", "defaults")].append((cold.success, cold.iterations, cold.total_time, cold.cost["total"], cold))
        for name, pl in planners.items():
            w = pl.solve(task, init=sur)
            rows[("surrogate", name)].append((w.success, w.iterations, w.total_time, w.cost["total"], cold))
            if cold.success:
                o = pl.solve(task, init=cold.as_guess())
                rows[("oracle", name)].append((o.success, o.iterations, o.total_time, o.cost["total"], cold))
        print(f"task {i + 1}/{args.n} ({time.perf_counter() - t0:.0f} s)", flush=True)
    cold_t = np.mean([r[2] for r in rows[("cold", "defaults")]])
    table, data = [], {}
    for (src, name), rs in rows.items():
        ok = [r for r in rs if r[0]]
        dc = [(r[3] - r[4].cost["total"]) / r[4].cost["total"] for r in ok if r[4].success]
        t = float(np.mean([r[2] for r in rs]))
        rec = {"success": len(ok) / len(rs), "iter_mean": float(np.mean([r[1] for r in ok])) if ok else float("nan"),
               "time_mean": t, "speedup": float(cold_t / t), "median_cost_change": float(np.median(dc)) if dc else float("nan")}
        data[f"{src}: {name}"] = rec
        table.append([src, name, f"{100 * rec['success']:.0f} %", rec["iter_mean"], rec["time_mean"], rec["speedup"],
                      f"{100 * rec['median_cost_change']:+.2f} %"])
    md = [f"# Warm-start IPOPT options, a first study\n\n{args.n} tasks (seed {args.seed}), one thread, no cold fallback; "
          f"{machine()}.\n", markdown_table(["start", "IPOPT options", "success", "iterations (solved)",
                                             "mean time [s]", "speedup vs cold", "median cost change"], table)]
    write("warm_options", "\n".join(md), {"args": vars(args), "variants": VARIANTS, "results": data})


if __name__ == "__main__":
    main()
