"""Racing warm starts against one-core warm starts and the cold start (issue 16, item 4).

    python benchmarks/studies/race.py [--n 100] [--seed 2026] [--processes 2] [--model PATH] [--ood] [--name race]

Per task, in one run: the cold start and the default warm start in this process (one thread), then a
race of the first ``--processes`` starts of ``[warm] race`` (jaxho.race, one process each, one thread
each). Times: the one-core figures are IPOPT plus inference and guess; the race's is its wall time as
the caller sees it (dispatch to the first success). The race uses ``--processes`` cores.
"""

from __future__ import annotations

import argparse
import sys as _sys
from pathlib import Path as _Path

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import machine, markdown_table, single_thread, write  # noqa: E402

single_thread()


import jaxho  # noqa: E402
from jaxho import benchmark as bm  # noqa: E402
from jaxho.race import RacingPlanner  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--processes", type=int, default=2)
    ap.add_argument("--model", default=None)
    ap.add_argument("--ood", action="store_true")
    ap.add_argument("--name", default="race")
    args = ap.parse_args()
    cfg = jaxho.load_config()
    if args.ood:
        seed = cfg.benchmark.ood_seed if args.seed is None else args.seed
        tasks = jaxho.sample_ood_tasks(args.n, seed, cfg)
    else:
        seed = cfg.benchmark.seed if args.seed is None else args.seed
        tasks = jaxho.sample_tasks(args.n, seed, cfg)
    sur = jaxho.Surrogate.load(args.model)
    planner = jaxho.HandoverPlanner(cfg)
    planner.solve(tasks[0], init=sur)  # compile inference and build the warm solver outside the timings
    cold, warm, race, wins = [], [], [], []
    with RacingPlanner(cfg, model=args.model, processes=args.processes) as racer:
        for i, task in enumerate(tasks):
            c = planner.solve(task)
            w = planner.solve(task, init=sur)
            r = racer.solve(task)
            cold.append(bm.record(i, c))
            warm.append(bm.record(i, w))
            rr = bm.record(i, r)
            rr.solve_time, rr.init_time = r.info["race"]["wall_time"], 0.0  # the race's time is its wall time
            race.append(rr)
            wins.append(str(r.info["race"]["winner"]))
            print(f"task {i + 1}/{len(tasks)}: cold {c.iterations} it {c.solve_time:.2f} s | warm {w.iterations} it "
                  f"{w.total_time:.2f} s | race {r.iterations} it {rr.total_time:.2f} s (winner {wins[-1]})", flush=True)
    ct = [r.total_time for r in cold]
    rows, data = [], {}
    for label, runs, cores in (("cold", cold, 1), ("warm (default)", warm, 1), (f"race of {args.processes}", race, args.processes)):
        S = bm.summary(runs)
        rec = {"cores": cores, "success": S["success_rate"], "iter_mean": S["iter_mean"], "time_mean": S["time_mean"],
               "speedup": bm.ratio_of_means(ct, [r.total_time for r in runs]),
               "median_cost_change": bm.median_cost_change(cold, runs) if runs is not cold else 0.0}
        data[label] = rec
        rows.append([label, cores, f"{100 * rec['success']:.0f} %", rec["iter_mean"], rec["time_mean"],
                     f"{rec['speedup']:.2f}x", f"{100 * rec['median_cost_change']:+.2f} %"])
    winners = {w: wins.count(w) for w in sorted(set(wins))}
    md = [f"# Racing warm starts (issue 16)\n\n{len(tasks)} tasks (seed {seed}{', out of distribution' if args.ood else ''}), "
          f"model {sur.path} (relabel round {sur.relabel_round}); {machine()}. Cold and warm in this process, one "
          f"thread; the race in {args.processes} processes of one thread each, starts (UAV reflections) "
          f"{[list(v) for v in racer.variants]}, timed as its wall time. Winners: {winners}.\n",
          markdown_table(["start", "cores", "success", "mean iterations (winner)", "mean time [s]", "speedup vs cold",
                          "median cost change"], rows)]
    write(args.name, "\n".join(md), {"args": vars(args), "results": data, "winners": winners,
                                      "race_times": [r.total_time for r in race], "cold_times": ct,
                                      "warm_times": [r.total_time for r in warm]})


if __name__ == "__main__":
    main()
