"""Cold solves of scenes with obstacles (docs/formulation.md §2.1): success, iterations, time, dense clearance.

    python benchmarks/studies/scenes.py [--n 100] [--seed S] [--name scenes]

One thread. Scene ``i`` of ``[benchmark] scene_seed`` (``jaxho.sample_scene``) is solved cold with its
obstacles, and its task without them (side by side, the time ratio). Each scene plan is held to the
dynamics (``jaxho.feasibility.check``, 1e-6) and to the dense continuous-time clearance
(``jaxho.feasibility.clearance``, >= -0.01 m for both robots).
"""

from __future__ import annotations

import argparse
import sys as _sys
from pathlib import Path as _Path

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import machine, markdown_table, single_thread, write  # noqa: E402

single_thread()

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

import jaxho  # noqa: E402
from jaxho.feasibility import check  # noqa: E402
from jaxho.planner import HandoverPlanner  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--seed", type=int, default=None, help="scene stream (default [benchmark] scene_seed)")
    ap.add_argument("--name", default="scenes")
    args = ap.parse_args()
    cfg = jaxho.load_config()
    seed = cfg.benchmark.scene_seed if args.seed is None else args.seed
    planner = HandoverPlanner(cfg)
    rows = []
    for i in tqdm(range(args.n), desc="scenes, cold", unit="scene"):
        task, obs = jaxho.sample_scene(seed, i, cfg, planner)
        free = planner.solve(task)
        sol = planner.solve(task, obstacles=obs)
        r = {"index": i, "obstacles": len(obs), "moving": int(np.sum(np.hypot(obs[:, 3], obs[:, 4]) > 0)),
             "success": sol.success, "status": sol.status, "iterations": sol.iterations, "time": sol.solve_time,
             "free_success": free.success, "free_iterations": free.iterations, "free_time": free.solve_time,
             "cost": sol.cost["total"], "free_cost": free.cost["total"]}
        if sol.success:
            rep = check(task[None], sol.x_uav[None], sol.x_ugv[None], sol.dt[None], sol.u_uav[None], sol.u_ugv[None], cfg=cfg)
            c = sol.clearance
            r.update(worst=float(rep.worst[0]), clear_uav=c.uav, clear_ugv=c.ugv)
        rows.append(r)
    ok = [r for r in rows if r["success"]]
    clear = np.array([min(r["clear_uav"], r["clear_ugv"]) for r in ok])
    by_m = {m: [r for r in rows if r["obstacles"] == m] for m in range(1, cfg.obstacles.max + 1)}
    t_scene, t_free = sum(r["time"] for r in rows), sum(r["free_time"] for r in rows)
    table = [
        ["success", f"{100 * len(ok) / len(rows):.0f} %", f"{100 * np.mean([r['free_success'] for r in rows]):.0f} %"],
        ["mean iterations", np.mean([r["iterations"] for r in rows]), np.mean([r["free_iterations"] for r in rows])],
        ["mean solve time [s]", t_scene / len(rows), t_free / len(rows)],
        ["dense clearance of a success, min / p5 / median [m]",
         f"{clear.min():.3f} / {np.percentile(clear, 5):.3f} / {np.median(clear):.3f}" if len(ok) else "-", "-"],
        ["successes clear to -0.01 m", f"{100 * np.mean(clear >= -0.01):.0f} %" if len(ok) else "-", "-"],
        ["worst dynamics defect / box violation of a success", max((r["worst"] for r in ok), default=float("nan")), "-"],
        ["median cost change against the obstacle-free optimum",
         f"{100 * np.median([r['cost'] / r['free_cost'] - 1 for r in ok]):+.1f} %" if ok else "-", "-"],
    ]
    md = [f"# Scenes with obstacles, cold start\n\n{args.n} scenes of seed {seed} (`jaxho.sample_scene`), one thread, "
          f"obstacles.margin {cfg.obstacles.margin} m; {machine()}.\n",
          markdown_table(["metric", "with obstacles", "same tasks without"], table), "",
          "## By obstacle count\n",
          markdown_table(["obstacles", "scenes", "success", "mean iterations"],
                         [[m, len(v), f"{100 * np.mean([r['success'] for r in v]):.0f} %" if v else "-",
                           np.mean([r["iterations"] for r in v]) if v else float("nan")] for m, v in by_m.items()]),
          "", f"- failures: {[(r['index'], r['status']) for r in rows if not r['success']] or 'none'}"]
    write(args.name, "\n".join(md), {"seed": seed, "n": args.n, "margin": cfg.obstacles.margin, "rows": rows})


if __name__ == "__main__":
    main()
