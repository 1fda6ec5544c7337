"""The scenes model's accuracy on a scene store's test split, beside the obstacle-free model and the nearest
stored scene: median / p90 position RMSE against the stored optima, and how deep the starts reach into
the obstacles (the dense clearance of each start's plan, inputs fitted to its states).

    python benchmarks/scenes_surrogate.py --data STORE [--model scenes] [--free-model default]
"""

from __future__ import annotations

import argparse

from _common import machine, markdown_table, single_thread, write

single_thread()

import numpy as np  # noqa: E402

import jaxho  # noqa: E402
from jaxho.data import load  # noqa: E402
from jaxho.feasibility import clearance  # noqa: E402
from jaxho.retrieval import NearestMission  # noqa: E402
from jaxho.states import position_rmse  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True, nargs="+")
    ap.add_argument("--model", required=True, help="the scenes model (a run's model/ or a shipped name, e.g. per-node-scenes)")
    ap.add_argument("--free-model", default=None, help="the obstacle-free model (default: the store's formulation's [warm] model)")
    ap.add_argument("--name", default="scenes_surrogate")
    args = ap.parse_args()
    ds = load(args.data)
    cfg = ds.config
    te = ds.split()["test"]
    scenes, free = jaxho.Surrogate.load(args.model), jaxho.Surrogate.load(args.free_model or jaxho.load_config().warm.model)
    nearest = NearestMission.from_dataset(ds, "train").primal_only()
    planner = jaxho.HandoverPlanner(cfg)
    M = cfg.obstacles.max
    obs = [ds.obstacles[i, :ds.n_obstacles[i]] for i in te]
    preds = {"scenes model": scenes.predict(ds.tasks[te], obstacles=obs),
             "obstacle-free model": free.predict(ds.tasks[te]),
             "nearest stored scene": nearest.predict(ds.tasks[te], obstacles=obs)}
    rows, out = [], {}
    has = ds.n_obstacles[te] > 0
    for label, p in preds.items():
        ua = position_rmse(p.x_uav, ds.x_uav[te], "uav")
        ug = position_rmse(p.x_ugv, ds.x_ugv[te], "ugv")
        # each start as the planner makes it (inputs fitted, nodes pushed out), then its dense clearance
        starts = [planner.formulation.trajectories(planner.guess(ds.tasks[i], p[k], o if len(o) else None).w0)
                  for k, (i, o) in enumerate(zip(te, obs))]
        st = {f: np.stack([s[f] for s in starts]) for f in ("x_uav", "x_ugv", "u_uav", "u_ugv", "dt")}
        mask = np.arange(M)[None] < ds.n_obstacles[te][:, None]
        c = clearance(st["x_uav"][has], st["x_ugv"][has], st["u_uav"][has], st["u_ugv"][has], st["dt"][has],
                      ds.obstacles[te][has], mask[has], cfg=cfg).worst
        rows.append([label, f"{np.median(ua[has]):.3f} / {np.percentile(ua[has], 90):.3f}",
                     f"{np.median(ug[has]):.3f} / {np.percentile(ug[has], 90):.3f}",
                     f"{np.median(ua[~has]):.3f}" if (~has).any() else "-",
                     f"{np.median(c):+.3f} / {np.percentile(c, 10):+.3f}"])
        out[label] = {"uav": ua.tolist(), "ugv": ug.tolist(), "clearance": c.tolist()}
    md = [f"# The scenes model on its store's test split\n\n{len(te)} test missions of {', '.join(map(str, ds.paths))} "
          f"({int(has.sum())} scenes, {int((~has).sum())} empty worlds); {machine()}.\n",
          markdown_table(["start", "UAV position RMSE, scenes: median / p90 [m]", "UGV, scenes [m]",
                          "UAV, empty worlds [m]", "start's dense clearance, median / p10 [m]"], rows)]
    write(args.name, "\n".join(md), out)


if __name__ == "__main__":
    main()
