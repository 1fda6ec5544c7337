"""How good a start is the exact optimum of a nearby scene? Each test scene A of a scene store is solved cold; then
copies B of it, changed by a distance d (the UGV's start moved, or one obstacle moved; a random direction; copies
whose start or goal an obstacle then holds are skipped), are solved from A's optimum with the warm preset and, beside
them, cold. A's own optimum as its start (the oracle of Table 1) is the d = 0 row; beside it, A solved from the scenes
model's start and from blends of the two (blurred starts at chosen distances from A's optimum).

This is the bound of a start that is a consistent plan (dynamics, handover and clearance all holding) of a problem d
away, against blurred plans of the problem itself (the model's start and the blends):

    python benchmarks/studies/scene_neighbour.py --data STORE [STORE ...] [--n 16] [--model scenes]
"""

from __future__ import annotations

import argparse
import sys as _sys
from pathlib import Path as _Path

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import machine, markdown_table, moved_scene, single_thread, write  # noqa: E402

single_thread()

import numpy as np  # noqa: E402

import jaxho  # noqa: E402
from jaxho.data import load  # noqa: E402
from jaxho.guess import Guess  # noqa: E402
from jaxho.obstacles import validate_obstacles  # noqa: E402

CHANGES = [("ugv_start", 0.05), ("ugv_start", 0.2), ("ugv_start", 0.5), ("ugv_start", 1.0),
           ("obstacle", 0.2), ("obstacle", 0.5)]
BLENDS = [0.1, 0.25, 0.5]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True, nargs="+")
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--model", default="per-node-scenes")
    ap.add_argument("--name", default="scene_neighbour")
    args = ap.parse_args()
    ds = load(args.data)
    cfg = ds.config
    model = jaxho.Surrogate.load(args.model)
    planner = jaxho.HandoverPlanner(cfg)
    rng = np.random.default_rng(0)
    rows_of = {"model": [], "oracle": [], **{f"blend {a}": [] for a in BLENDS}, **{f"{k} {d}": [] for k, d in CHANGES}}
    kw = dict(fallback=False, elastic=False)
    used = []
    for i in (i for i in ds.split()["test"] if ds.success[i] and ds.n_obstacles[i] > 0):
        if len(used) == args.n:
            break
        task, obs = ds.tasks[i], ds.obstacles[i, :ds.n_obstacles[i]]
        A = planner.solve(task, obstacles=obs, **kw)
        if not A.success:
            continue
        used.append(int(i))
        own = planner.solve(task, init=A, obstacles=obs, preset=cfg.warm.preset, **kw)
        pred = planner.guess(task, model, obs)
        done = {"oracle": (own, A.iterations), "model": (planner.solve(task, init=pred, obstacles=obs, **kw), A.iterations)}
        for a in BLENDS:  # the oracle moved a fraction of the way to the model's start: blurred, at a chosen distance
            w = A.w + a * (pred.w0 - A.w)
            done[f"blend {a}"] = (planner.solve(task, init=Guess(w, source="blend"), obstacles=obs, **kw), A.iterations)
        for kind, d in CHANGES:
            t, o = moved_scene(task, obs, kind, d, rng)
            try:
                validate_obstacles(o, t, cfg)
            except ValueError:
                continue
            done[f"{kind} {d}"] = (planner.solve(t, init=A, obstacles=o, preset=cfg.warm.preset, **kw),
                                   planner.solve(t, obstacles=o, **kw).iterations)
        for name, (sol, cold) in done.items():
            dist = sol.info.get("start_distance", {}).get("uav", np.nan) if sol.success else np.nan
            rows_of[name].append((sol.iterations, sol.success, dist, cold))
        print(i, " | ".join(f"{k} {s.iterations}" for k, (s, _) in done.items()), flush=True)
    rows = []
    for name, r in rows_of.items():
        if not r:
            continue
        it, ok, dist, cold = (np.asarray(c, float) for c in zip(*r))
        f = dist[np.isfinite(dist)]
        rows.append([name, len(r), f"{ok.mean() * 100:.0f} %", f"{it.mean():.1f}", f"{np.median(it):.0f}",
                     f"{np.median(f):.3f}", f"{np.percentile(f, 90):.3f}", f"{cold.mean():.1f}",
                     f"{cold.mean() / it.mean():.2f}x"])
    md = ["# The exact optimum of a nearby scene as the start", "",
          f"{len(used)} test scenes A of {', '.join(args.data)} with obstacles, solved cold; copies B changed by d "
          f"(the UGV's start or the first obstacle moved d in a random direction) solved from A's optimum with the warm "
          f"preset `{cfg.warm.preset}` and cold, side by side (no fallback, no elastic retry); {machine()}. "
          "'model': A solved from the scenes model's start, 'oracle': A from its own optimum, 'blend a': A from its "
          "optimum moved the fraction a of the way to the model's start. Distance: UAV position RMSE from the start "
          "to the optimum its solve reaches. Cold: the mean cold iterations of the scenes solved (A's for A's rows).", "",
          markdown_table(["start (change d [m])", "scenes", "success", "mean iterations", "median", "distance median [m]",
                          "p90 [m]", "cold mean iterations (same scenes)", "ratio of means"], rows)]
    write(args.name, "\n".join(md), {"scenes": used, "changes": [list(c) for c in CHANGES],
                                     "rows": {k: [list(map(float, x)) for x in v] for k, v in rows_of.items()}})


if __name__ == "__main__":
    main()
