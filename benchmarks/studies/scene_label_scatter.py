"""How smooth is the map from a scene to its optimum? Each test scene of a scene store and a copy with the UGV's start
moved 5 cm (a random direction; copies whose start an obstacle then holds are skipped) are solved cold, from the
obstacle-free model's start and from the scenes model's start; the table gives how far apart the two optima are
(UAV position RMSE over the nodes). On obstacle-free tasks the optima reached from the surrogate's starts moved
0.019 m where the cold ones moved 0.25 m (issue 16), which is why relabelling helps there.

    python benchmarks/studies/scene_label_scatter.py --data STORE [STORE ...] [--n 14] [--model scenes]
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
from jaxho.obstacles import validate_obstacles  # noqa: E402
from jaxho.states import position_rmse  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True, nargs="+")
    ap.add_argument("--n", type=int, default=14)
    ap.add_argument("--model", default="per-node-scenes")
    ap.add_argument("--step", type=float, default=0.05, help="m: how far the UGV's start moves")
    ap.add_argument("--name", default="scene_label_scatter")
    args = ap.parse_args()
    ds = load(args.data)
    cfg = ds.config
    free, sc = jaxho.Surrogate.load("per-node"), jaxho.Surrogate.load(args.model)
    planner = jaxho.HandoverPlanner(cfg)
    rng = np.random.default_rng(0)
    starts = {"cold": lambda t, o: None, "obstacle-free model": lambda t, o: free.predict(t[None]),
              "scenes model": lambda t, o: sc.predict(t[None], obstacles=[o])}
    dist = {k: [] for k in starts}
    its = {k: [] for k in starts}
    used = []
    for i in (i for i in ds.split()["test"] if ds.success[i] and ds.n_obstacles[i] > 0):
        if len(used) == args.n:
            break
        task, obs = ds.tasks[i], ds.obstacles[i, :ds.n_obstacles[i]]
        moved, _ = moved_scene(task, obs, "ugv_start", args.step, rng)
        try:
            validate_obstacles(obs, moved, cfg)
        except ValueError:
            continue
        used.append(int(i))
        for name, start in starts.items():
            a = planner.solve(task, init=start(task, obs), obstacles=obs, fallback=False, elastic=False)
            b = planner.solve(moved, init=start(moved, obs), obstacles=obs, fallback=False, elastic=False)
            ok = a.success and b.success
            dist[name].append(float(position_rmse(a.x_uav[None], b.x_uav[None], "uav")[0]) if ok else np.nan)
            its[name].append((a.iterations + b.iterations) / 2)
        print(i, " | ".join(f"{k} {v[-1]:.3f} m" for k, v in dist.items()), flush=True)
    rows = []
    for name in starts:
        x = np.asarray(dist[name])
        f = x[np.isfinite(x)]
        rows.append([name, f"{len(f)}/{len(x)}", f"{np.median(f):.3f}", f"{np.percentile(f, 90):.3f}",
                     f"{np.mean(f > 0.1) * 100:.0f} %", f"{np.mean(its[name]):.0f}"])
    md = ["# How far the optimum moves when a scene moves a little", "",
          f"{len(used)} test scenes of {', '.join(args.data)} with obstacles, each beside a copy with the UGV's start "
          f"moved {args.step * 100:.0f} cm; {machine()}. Distance: UAV position RMSE between the two optima; both solved "
          "from the same kind of start, the warm ones with the warm preset (no fallback, no elastic retry).", "",
          markdown_table(["start", "pairs solved", "median [m]", "p90 [m]", "moved > 0.1 m", "mean iterations"], rows)]
    write(args.name, "\n".join(md), {"scenes": used, "step": args.step, "distance": dist, "iterations": its})


if __name__ == "__main__":
    main()
