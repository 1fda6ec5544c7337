"""The default formulation's warm start, lever by lever (issue 42): the surrogate's start as it is, projected onto
the RK2 model (``[warm] repair``), with multipliers fitted to it (``[warm] duals``), under IPOPT presets made for
primal and for primal-dual starts; the exact optimum with and without its own multipliers beside (the ceilings).

Every task is solved cold, then from every start under every preset, one after the other in one process, one
thread; a start's time includes the surrogate's inference, the repair and the fit. No cold fallback, so a failure
shows (counted at its iterations and time). The seed is not Table 1's, so the choice is not made on its tasks.

    python benchmarks/studies/warm_levers.py --n 30 --seed 4343 --name warm_levers
"""

from __future__ import annotations

import argparse
import sys as _sys
import time
from pathlib import Path as _Path

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import machine, markdown_table, single_thread, write  # noqa: E402

single_thread()

import numpy as np  # noqa: E402

#: start -> ([warm] changes of its guess, the presets it is solved with)
STARTS = {
    "surrogate": ({"repair": False, "duals": "none"}, ("mu3", "mu4mb", "mu5mb")),
    "surrogate, repaired": ({"repair": True, "duals": "none"}, ("mu3", "mu4mb", "mu5mb")),
    "surrogate, repaired, LS multipliers": ({"repair": True, "duals": "least-squares"}, ("dual3", "dual5", "dual7")),
    "surrogate, LS multipliers": ({"repair": False, "duals": "least-squares"}, ("dual3", "dual5")),
}
ORACLES = {"optimum": ("mu3", "mu5mb"), "optimum + its multipliers": ("dual3", "dual5", "dual7"),
           "optimum + LS multipliers": ("dual5", "dual7")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--seed", type=int, default=4343)
    ap.add_argument("--model", default=None, help="the surrogate (default: the config's [warm] model)")
    ap.add_argument("--config", default=None)
    ap.add_argument("--name", default="warm_levers")
    args = ap.parse_args()

    import jaxho
    from jaxho.formulation import formulation
    from jaxho.guess import Guess

    cfg = jaxho.load_config(args.config)
    planner = jaxho.HandoverPlanner(cfg)
    sur = jaxho.Surrogate.load(args.model or cfg.warm.model)
    tasks = jaxho.sample_tasks(args.n, args.seed, cfg)
    forms = {name: formulation(cfg.replace(warm=changes)) for name, (changes, _) in STARTS.items()}

    def start(name, task):  # what planner.guess does, with this start's [warm] settings
        t0 = time.perf_counter()
        p = sur.predict(task[None])
        g = forms[name].start(task, p.x_uav[0], p.x_ugv[0], p.dt[0], source=name)
        return Guess(g.w0, name, g.lam_x0, g.lam_g0, time.perf_counter() - t0)

    for name in STARTS:  # compile every program outside the timings
        planner.solve(tasks[0], init=start(name, tasks[0]), fallback=False)
    rows = {}

    def add(key, sol, extra=0.0):
        rows.setdefault(key, []).append((sol.iterations, sol.total_time + extra, sol.success, sol.cost["total"]))

    for i, task in enumerate(tasks):
        cold = planner.solve(task)
        add(("cold", "cold"), cold)
        for name, (_, presets) in STARTS.items():
            g = start(name, task)
            for preset in presets:
                add((name, preset), planner.solve(task, init=g, preset=preset, fallback=False))
        if cold.success:
            lam_x, lam_g = planner.formulation.duals(task, cold.w)
            for label, presets in ORACLES.items():
                g = (cold.as_guess() if label == "optimum" else cold.as_guess(with_duals=True) if "its" in label
                     else Guess(cold.w, label, lam_x, lam_g))
                for preset in presets:
                    add((label, preset), planner.solve(task, init=g, preset=preset, fallback=False))
        print(f"task {i}: cold {cold.iterations} it", flush=True)

    cold = np.array(rows[("cold", "cold")])
    header = ["start", "preset", "success", "mean iterations", "median", "mean time [s]", "speedup (ratio of means)",
              "median cost change"]
    table = []
    for (name, preset), r in rows.items():
        r = np.array(r)
        n = len(r)
        c = cold[:n] if name in STARTS or name == "cold" else cold[cold[:, 2] > 0][:n]
        change = np.median((r[:, 3] - c[:, 3]) / c[:, 3]) if n else float("nan")
        table.append([name, preset, f"{100 * r[:, 2].mean():.0f} %", float(r[:, 0].mean()), float(np.median(r[:, 0])),
                      float(r[:, 1].mean()), f"{c[:, 1].mean() / r[:, 1].mean():.2f}x", f"{100 * change:+.2f} %"])
    md = (f"# The default's warm start, lever by lever ({args.n} tasks of seed {args.seed})\n\n{machine()}; one thread; "
          f"no cold fallback; times include inference, repair and fit.\n\n" + markdown_table(header, table))
    write(f"formulation/{args.name}", md, {"args": vars(args), "rows": {f"{a} | {b}": v for (a, b), v in rows.items()}})


if __name__ == "__main__":
    main()
