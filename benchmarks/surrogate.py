"""Surrogate accuracy on the test split, inference time, training time per epoch.

    python benchmarks/surrogate.py --data data/expert [--model models/default] [--write-metrics] [--fuse-scan] [--name N]

Accuracy: per test mission, position RMSE of each robot, velocity and attitude RMSE, relative
mission-time error and handover-index error against the expert solutions (median, mean, p90).
Inference: ``Surrogate.predict`` on 1 and on 1024 tasks after compilation (median of repeats, one
process). For the configured ``[inference]`` (the headline numbers: the UAV network's prediction of
each task averaged with its mirror images', the UGV network alone, bfloat16 products), for both
networks with their images, for both alone (``reflections=()``), for these with float32 products,
and the configured images without the position fusion (``fuse=0``).
``--fuse-scan`` chooses ``[inference] fuse``: the median position RMSE on the *validation* split for a
grid of weights per network (the test split is only reported, at the configured weights).
Training time per epoch comes from the model's training history. ``--write-metrics`` writes
``metrics.json`` beside the model.

``--spread M`` (default 100, 0 skips it) asks how unique the labels are: the first M test tasks are
solved again from two other starts (the surrogate's prediction and the nearest training mission),
and each new optimum is compared node by node with the stored cold optimum. Where two optima of
equal cost differ by as much as the prediction does, the RMSE against one of them is bounded below
by that spread, not by the network.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np  # noqa: E402
from _common import machine, markdown_table, write

import jaxho  # noqa: E402
from jaxho.config import per_robot_reflections, per_robot_weights  # noqa: E402
from jaxho.cost import symmetric_axes  # noqa: E402
from jaxho.data import load  # noqa: E402
from jaxho.states import COLUMNS  # noqa: E402
from jaxho.surrogate import Surrogate, accuracy  # noqa: E402
from jaxho.surrogate.fuse import fuse_positions  # noqa: E402
from jaxho.surrogate.predict import position_rmse, rms  # noqa: E402


def timed(fn, repeats):
    fn()  # compile
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def optimum_spread(ds, idx, sur, nearest, cfg) -> dict[str, dict[str, float]]:
    """Medians over tasks ``idx``: each start's guess and its optimum against the stored cold optimum."""
    from jaxho import HandoverPlanner

    planner = HandoverPlanner(cfg)
    tasks = ds.tasks[idx]
    out = {}
    for label, pred in (("surrogate", sur.predict(tasks)), ("nearest training mission", nearest.primal_only().predict(tasks))):
        rows = []
        for j, i in enumerate(idx):
            sol = planner.solve(tasks[j], init=pred[j], fallback=False)
            if not sol.success:
                continue
            rows.append([position_rmse(pred.x_uav[j], ds.x_uav[i], "uav"), position_rmse(pred.x_ugv[j], ds.x_ugv[i], "ugv"),
                         position_rmse(sol.x_uav, ds.x_uav[i], "uav"), position_rmse(sol.x_ugv, ds.x_ugv[i], "ugv"),
                         sol.cost["total"] / ds.cost[i].sum() - 1.0, sol.handover_index == ds.handover_index[i]])
        a = np.array(rows, dtype=float)
        out[label] = {"solved": len(rows), "tasks": len(idx),
                      "guess_uav_rmse_m": float(np.median(a[:, 0])), "guess_ugv_rmse_m": float(np.median(a[:, 1])),
                      "optimum_uav_rmse_m": float(np.median(a[:, 2])), "optimum_ugv_rmse_m": float(np.median(a[:, 3])),
                      "median_cost_change": float(np.median(a[:, 4])), "same_handover": float(a[:, 5].mean()),
                      "same_optimum_5cm": float(np.mean(a[:, 2] < 0.05))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True, nargs="+", help="expert store(s); the test split of each")
    ap.add_argument("--model", default=None)
    ap.add_argument("--write-metrics", action="store_true")
    ap.add_argument("--spread", type=int, default=100, help="test tasks for the optimum-spread study (0: skip)")
    ap.add_argument("--fuse-scan", action="store_true", help="scan [inference] fuse on the validation split")
    ap.add_argument("--name", default="surrogate", help="result file name under benchmarks/results/")
    args = ap.parse_args()
    sur = Surrogate.load(args.model)
    ds = load(args.data)
    if ds.fingerprint() != sur.meta.get("dataset_fingerprint"):
        print(f"warning: the model was trained on dataset {sur.meta.get('dataset_fingerprint')}, this is {ds.fingerprint()}")
    te = ds.split()["test"]
    one = jaxho.sample_tasks(1, 999, sur.cfg)
    many = jaxho.sample_tasks(1024, 999, sur.cfg)
    inf = sur.cfg.inference
    sym = list(symmetric_axes(sur.cfg.nlp))  # the mirror images the model's objective has (none for the paper's Q = I)
    conf = (tuple(sur.reflections.items()), inf.matmul)  # the configured images, cut to those
    both, alone = per_robot_reflections(sym), per_robot_reflections([])
    fused = inf.fuse
    off = per_robot_weights(0.0)
    conf = (*conf, fused)
    variants = {}  # (reflections per network, matmul, fusion) -> accuracy and times; the configured one first
    for refl, mm, fu in dict.fromkeys([conf, (both, inf.matmul, fused), (alone, inf.matmul, fused), (conf[0], inf.matmul, off),
                                       (conf[0], "float32", fused), (both, "float32", fused), (alone, "float32", fused)]):
        pred = sur.predict(ds.tasks[te], reflections=refl, matmul=mm, fuse=fu)
        variants[refl, mm, fu] = {"accuracy": accuracy(pred, ds.x_uav[te], ds.x_ugv[te], ds.dt[te], ds.handover_index[te]),
                                  "predict_1_s": timed(lambda r=refl, m=mm, f=fu: sur.predict(one, reflections=r, matmul=m, fuse=f), 50),
                                  "predict_1024_s": timed(lambda r=refl, m=mm, f=fu: sur.predict(many, reflections=r, matmul=m, fuse=f), 10)}
    head = variants[conf]
    acc, t1, t1024 = head["accuracy"], head["predict_1_s"], head["predict_1024_s"]
    final = sur.meta.get("final") or {}
    exported = sur.meta.get("exported") or {}  # models exported before restore_best have no such record
    epochs = sur.meta.get("epochs", {})
    train_time = sur.meta.get("train_time", {})
    per_epoch = {r: train_time[r] / max(epochs[r], 1) for r in train_time}
    rows = [[k, v["median"], v["mean"], v["p90"]] for k, v in acc.items()]
    def images(refl):
        return ", ".join(f"{r.upper()} {list(axes)}" for r, axes in refl)

    def name(v):
        fuse = "fused " + ", ".join(f"{r.upper()} {lam:g}" for r, lam in v[2]) if any(lam for _, lam in v[2]) else "unfused"
        return f"reflections {images(v[0])}; {v[1]} products; {fuse}" + (" (configured)" if v == conf else "")

    md = [f"# Surrogate benchmark\n\nmodel {args.model or 'models/default'}, {len(te)} test missions of {' + '.join(args.data)}; "
          f"{machine()}; chunks of {inf.chunk} rows.\n", f"## Accuracy on the test split ({name(conf)})\n",
          markdown_table(["metric", "median", "mean", "p90"], rows), "",
          "## Mirror images averaged vs the network alone; bfloat16 vs float32 products; fused vs unfused positions\n",
          markdown_table(["prediction", "UAV position [m]", "UGV position [m]", "mission time", "handover index",
                          "1 task [ms]", "1024 tasks [ms]"],
                         [[name(r), v["accuracy"]["uav_position_rmse_m"]["median"], v["accuracy"]["ugv_position_rmse_m"]["median"],
                           v["accuracy"]["mission_time_rel_error"]["median"], v["accuracy"]["handover_index_error"]["median"],
                           1e3 * v["predict_1_s"], 1e3 * v["predict_1024_s"]] for r, v in variants.items()]),
          "", "## Time\n",
          markdown_table(["what", "value"], [
              ["predict 1 task [ms]", 1e3 * t1], ["predict 1024 tasks [ms]", 1e3 * t1024],
              *[[f"training time per epoch, {r} network [s]", v] for r, v in per_epoch.items()],
              *[[f"epochs, {r}", v] for r, v in epochs.items()],
              *[[f"total training time, {r} [min]", v / 60] for r, v in train_time.items()],
              *[[f"final validation loss (autoregressive), {r}", (final.get(r) or {}).get("val", float("nan"))]
                for r in final],
              *[[f"exported epoch, {r}", e["epoch"]] for r, e in exported.items() if e],
              *[[f"exported validation loss, {r}", e["val"]] for r, e in exported.items() if e],
          ])]
    scan = {}
    if args.fuse_scan:
        va = ds.split()["val"]
        grid = [0.0, 5.0, 10.0, 20.0, 40.0, 80.0, 160.0, 320.0, 640.0, 1280.0]
        raw = sur.predict(ds.tasks[va], fuse=0.0)
        for robot in ("uav", "ugv"):
            pos, vel = COLUMNS[robot]["position"], COLUMNS[robot]["velocity"]
            x = getattr(raw, f"x_{robot}")
            ref = getattr(ds, f"x_{robot}")[va][..., pos]
            scan[robot] = {lam: float(np.median(rms(fuse_positions(x[..., pos], x[..., vel], raw.dt, lam), ref)))
                           for lam in grid}
        md += ["", f"## Choosing `[inference] fuse`: median position RMSE [m] on the {len(va)} validation missions "
               f"(configured images; configured: " + ", ".join(f"{r.upper()} {lam:g}" for r, lam in fused) + ")\n",
               markdown_table(["weight", *[f"{r.upper()}" for r in scan]],
                              [[f"{lam:g}", *[scan[r][lam] for r in scan]] for lam in grid])]
    spread = {}
    if args.spread > 0:
        from jaxho import NearestMission

        spread = optimum_spread(ds, te[:args.spread], sur, NearestMission.from_dataset(ds, "train"), sur.cfg)
        md += ["", f"## How unique are the labels? ({args.spread} test tasks solved again from two other starts)\n",
               "Node-wise position RMSE against the stored cold optimum (median): of the start itself, and of the "
               "optimum IPOPT reaches from it (default warm preset). `same optimum` = that optimum within 5 cm "
               "of the cold one.\n",
               markdown_table(["start", "solved", "start UAV [m]", "start UGV [m]", "its optimum UAV [m]",
                               "its optimum UGV [m]", "median cost change", "same handover", "same optimum"],
                              [[k, f"{v['solved']}/{v['tasks']}", v["guess_uav_rmse_m"], v["guess_ugv_rmse_m"],
                                v["optimum_uav_rmse_m"], v["optimum_ugv_rmse_m"], f"{100 * v['median_cost_change']:+.3f} %",
                                f"{100 * v['same_handover']:.0f} %", f"{100 * v['same_optimum_5cm']:.0f} %"]
                               for k, v in spread.items()])]
    data = {"accuracy": acc, "reflections": {r: list(axes) for r, axes in conf[0]}, "matmul": conf[1], "chunk": inf.chunk,
            "fuse": dict(fused), "fuse_scan_val": scan,
            "by_variant": {"/".join(f"{r}:{','.join(axes) or 'none'}" for r, axes in refl) + f"/{mm}/fuse:"
                           + ",".join(f"{lam:g}" for _, lam in fu): v for (refl, mm, fu), v in variants.items()},
            "optimum_spread": spread, "predict_1_s": t1, "predict_1024_s": t1024, "train_time_per_epoch_s": per_epoch,
            "epochs": epochs, "train_time_s": train_time, "test_missions": int(len(te)),
            "dataset_fingerprint": ds.fingerprint()}
    write(args.name, "\n".join(md), data)
    if args.write_metrics:
        path = Path(args.model or jaxho.surrogate.DEFAULT_MODEL) / "metrics.json"
        path.write_text(json.dumps(data, indent=1) + "\n")
        print(f"metrics: {path}")


if __name__ == "__main__":
    main()
