"""How accurate must a warm start be? (issues 4 and 6)

    python benchmarks/studies/guess_accuracy.py [--n 20] [--seed 4242] [--model PATH]

Each task is solved cold; then warm from trajectories between the cold optimum and the surrogate's
prediction, ``(1 - a) * optimum + a * prediction`` for the states and steps of both robots, turned
into a full NLP start the way every prediction is (inputs by inverse dynamics, the handover from the
predicted distances; docs/formulation.md §5). ``a = 0`` is the optimum's own trajectories, ``a = 1`` the
surrogate. Every start is solved twice: primal only (``warm.preset``) and with the cold optimum's own
multipliers attached (``warm.dual_preset``): the best a multiplier-predicting network could give.
One process, one thread, no cold fallback; iterations are what is compared (deterministic), so the
table does not depend on the machine's load.
"""

from __future__ import annotations

import argparse
import sys as _sys
import time
from pathlib import Path as _Path
from types import SimpleNamespace

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import machine, markdown_table, single_thread, write  # noqa: E402

single_thread()

import numpy as np  # noqa: E402

import jaxho  # noqa: E402
from jaxho.benchmark import ratio_of_means  # noqa: E402
from jaxho.surrogate.predict import position_rmse  # noqa: E402

ALPHAS = (0.0, 0.1, 0.25, 0.5, 0.75, 1.0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=4242)
    ap.add_argument("--model", default=None)
    args = ap.parse_args()
    cfg = jaxho.load_config().replace(warm={"fallback_cold": False})
    tasks = jaxho.sample_tasks(args.n, args.seed, cfg)
    sur = jaxho.Surrogate.load(args.model)
    pred = sur.predict(tasks)
    planner = jaxho.HandoverPlanner(cfg)
    cold_it, exact = [], {"primal": [], "duals": []}
    rows = {(a, d): [] for a in ALPHAS for d in ("primal", "duals")}
    t0 = time.perf_counter()
    for j, task in enumerate(tasks):
        c = planner.solve(task)
        cold_it.append(c.iterations)
        if not c.success:
            continue
        exact["primal"].append(planner.solve(task, init=c.as_guess()).iterations)
        exact["duals"].append(planner.solve(task, init=c.as_guess(with_duals=True)).iterations)
        for a in ALPHAS:
            xa = (1 - a) * c.x_uav + a * pred.x_uav[j]
            xg = (1 - a) * c.x_ugv + a * pred.x_ugv[j]
            dt = (1 - a) * c.dt + a * pred.dt[j]
            err = float(position_rmse(xa, c.x_uav, "uav"))
            for d in ("primal", "duals"):
                extra = {"lam_x": c.lam_x, "lam_g": c.lam_g} if d == "duals" else {}
                w = planner.solve(task, init=SimpleNamespace(x_uav=xa, x_ugv=xg, dt=dt, **extra))
                rows[(a, d)].append((w.success, w.iterations, err))
        print(f"task {j + 1}/{args.n} ({time.perf_counter() - t0:.0f} s)", flush=True)
    cold_mean = float(np.mean(cold_it))
    table, data = [], {"n": args.n, "seed": args.seed, "cold_iterations_mean": cold_mean, "rows": []}
    for d, label in (("primal", f"primal ({cfg.warm.preset})"), ("duals", f"+ the optimum's multipliers ({cfg.warm.dual_preset})")):
        it = float(np.mean(exact[d]))
        table.append(["the optimum's full NLP point (the oracle)", "0", label, "100 %", it, ratio_of_means(cold_it, exact[d])])
        data["rows"].append({"start": "oracle", "alpha": None, "multipliers": d == "duals", "iterations_mean": it})
        for a in ALPHAS:
            v = np.array(rows[(a, d)], dtype=float)
            it = float(v[:, 1].mean())
            table.append([f"a = {a:g}", f"{np.median(v[:, 2]):.3f}", label, f"{100 * v[:, 0].mean():.0f} %", it,
                          ratio_of_means(cold_it, v[:, 1])])
            data["rows"].append({"start": "interpolated", "alpha": a, "multipliers": d == "duals",
                                 "uav_rmse_median_m": float(np.median(v[:, 2])), "success": float(v[:, 0].mean()),
                                 "iterations_mean": it})
    md = [f"# How accurate must a warm start be?\n\n{args.n} tasks (seed {args.seed}), solved cold (mean "
          f"{cold_mean:.1f} iterations), then warm from `(1 - a) * cold optimum + a * surrogate prediction` "
          f"(states and steps, made into a full start like any prediction), primal only and with the cold "
          f"optimum's own multipliers; no cold fallback; {machine()}.\n",
          markdown_table(["start", "UAV RMSE to the optimum [m] (median)", "options", "success",
                          "mean iterations", "cold / warm iterations"], table)]
    write("guess_accuracy", "\n".join(md), data)


if __name__ == "__main__":
    main()
