"""The scenes' cold start through the corridor (jaxho.corridor) against the straight legs pushed out of the obstacles
node by node (corridor.enabled = false), scene by scene on the same scenes, interleaved (docs/formulation.md §2.1.1).

    python benchmarks/studies/corridor_start.py --n 100 --seed 2028 --name formulation/corridor_start

Per start: success (IPOPT's own, without the elastic retry, and after it), iterations, time (start and solve), cost;
the side-by-side table of the scenes both solve. One process, one thread.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from _common import machine, markdown_table, single_thread, write  # noqa: E402

single_thread()

import numpy as np  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--seed", type=int, default=2028)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--name", default="formulation/corridor_start")
    args = ap.parse_args()

    from jaxho.config import load_config
    from jaxho.planner import HandoverPlanner
    from jaxho.scenes import sample_scene

    cfg = load_config()
    planners = {"corridor": HandoverPlanner(cfg), "pushed": HandoverPlanner(cfg.replace(corridor={"enabled": False}))}
    runs = []
    for i in range(args.first, args.first + args.n):
        task, obs = sample_scene(args.seed, i, cfg, planners["corridor"])
        row = {"scene": i, "obstacles": len(obs)}
        for name, pl in planners.items():
            t0 = time.perf_counter()
            guess = pl.cold_start(task, obs)
            t_start = time.perf_counter() - t0
            hard = pl.solve(task, init=guess, obstacles=obs, elastic=False)
            sol = hard if hard.success else pl.solve(task, obstacles=obs)  # the elastic retry as solve() does
            row[name] = {"hard": bool(hard.success), "success": bool(sol.success), "status": sol.status,
                         "iterations": int(sol.iterations if not hard.success else hard.iterations),
                         "start_time": t_start, "time": t_start + (hard.solve_time if hard.success else sol.total_time),
                         "cost": float(sum(sol.cost.values())) if sol.success else None}
        runs.append(row)
        print(i, len(obs), {k: (row[k]["status"][:20], row[k]["iterations"], round(row[k]["time"], 2)) for k in planners},
              flush=True)

    both = [r for r in runs if r["corridor"]["success"] and r["pushed"]["success"]]
    table = []
    for name in planners:
        ok = [r for r in runs if r[name]["success"]]
        table.append([name, f"{sum(r[name]['hard'] for r in runs)}/{len(runs)}", f"{len(ok)}/{len(runs)}",
                      np.mean([r[name]["iterations"] for r in both]), np.mean([r[name]["time"] for r in both]),
                      np.mean([r[name]["start_time"] for r in runs]) * 1e3])
    dc = [r["corridor"]["cost"] / r["pushed"]["cost"] - 1 for r in both]
    fails = {k: [(r["scene"], r["obstacles"], r[k]["status"]) for r in runs if not r[k]["success"]] for k in planners}
    md = (f"# Scenes' cold start: corridor or pushed straight legs\n\n{len(runs)} scenes of seed {args.seed} "
          f"(jaxho.sample_scene), interleaved scene by scene, one thread; {machine()}.\n\n"
          + markdown_table(["start", "solved without the elastic retry", "solved", f"mean iterations ({len(both)} both solve)",
                            "mean time [s]", "start's own time [ms]"], table)
          + f"\n\n- cost of the corridor's optimum over the pushed start's, same scenes: median {np.median(dc) * 100:+.2f} %, "
            f"lower on {sum(d < -1e-4 for d in dc)}, higher on {sum(d > 1e-4 for d in dc)} (another side of an obstacle)\n"
          + "".join(f"- {k} failures (scene, obstacles, status): {v}\n" for k, v in fails.items()))
    write(args.name, md, {"n": len(runs), "seed": args.seed, "runs": runs, "machine": machine()})


if __name__ == "__main__":
    main()
