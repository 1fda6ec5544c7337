"""Where the surrogate's position error lies: nodes, axes, timing, the handover place, bias vs variance.

    python benchmarks/studies/error_anatomy.py --data data/expert [data/expert-1 ...] [--model DIR ...] [--train-sample 2000]

For the first ``--model`` (default: the shipped one), on the test split of the stores and on a sample
of their training split, with the configured ``[inference]`` (and on the test split without the
position fusion, ``fuse=0``):

- the median position error per node, and per node the share of expert steps at ``dt_min``
  (where the mesh is dense the nodes sit close together, so those nodes repeat one place's error);
- the node-wise RMSE per axis;
- the time-free path error: each predicted node's distance to the expert's path (the polyline, resampled),
  RMS over the nodes. Node-wise RMSE minus this is what the timing along the path costs;
- the handover place: distance between predicted and expert positions at the expert's handover node;
- the mission time: signed error (bias) and how the steps at ``dt_min`` and the free steps contribute.

With several ``--model``s: each model's own medians and those of the average of all their predictions
(each with its mirror images): how much variance an ensemble could still remove.
"""

from __future__ import annotations

import argparse
import sys as _sys
from pathlib import Path as _Path

import numpy as np  # noqa: E402

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import machine, markdown_table, write  # noqa: E402

from jaxho.data import load  # noqa: E402
from jaxho.states import COLUMNS  # noqa: E402
from jaxho.surrogate import Surrogate  # noqa: E402
from jaxho.surrogate.predict import position_rmse, rms  # noqa: E402

#: nodes of the expert path between two of its nodes, for the time-free path error
RESAMPLE = 10


def path_error(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """``(n, K, d)`` predicted nodes vs ``(n, K, d)`` expert nodes: RMS over nodes of the distance to the expert's polyline."""
    w = np.linspace(0.0, 1.0, RESAMPLE, endpoint=False)[None, None, :, None]
    dense = (true[:, :-1, None] + (true[:, 1:, None] - true[:, :-1, None]) * w).reshape(len(true), -1, true.shape[-1])
    dense = np.concatenate([dense, true[:, -1:]], axis=1)
    out = np.empty(len(pred))
    for i in range(len(pred)):  # (K, M) distances per mission keeps memory small
        d = np.linalg.norm(pred[i][:, None] - dense[i][None], axis=-1).min(axis=1)
        out[i] = np.sqrt(np.mean(d ** 2))
    return out


def anatomy(pred, ds, idx, dt_min: float) -> dict:
    """The numbers of one prediction of missions ``idx`` of ``ds``."""
    out = {}
    at_min = np.isclose(ds.dt[idx], dt_min, rtol=0.0, atol=1e-4)
    for robot in ("uav", "ugv"):
        pos = COLUMNS[robot]["position"]
        P = getattr(pred, f"x_{robot}")[..., pos]
        R = getattr(ds, f"x_{robot}")[idx][..., pos]
        k = ds.handover_index[idx]
        rows = np.arange(len(idx))
        out[robot] = {
            "node_rmse_m": float(np.median(rms(P, R))),
            "path_rmse_m": float(np.median(path_error(P, R))),
            "per_axis_rmse_m": [float(np.median(np.sqrt(np.mean((P[..., a] - R[..., a]) ** 2, axis=-1))))
                                for a in range(P.shape[-1])],
            "handover_place_m": float(np.median(np.linalg.norm(P[rows, k] - R[rows, k], axis=-1))),
            "per_node_m": np.median(np.linalg.norm(P - R, axis=-1), axis=0).tolist(),
        }
    T_pred, T_true = pred.dt.sum(axis=1), ds.dt[idx].sum(axis=1)
    err = pred.dt - ds.dt[idx]
    out["time"] = {
        "signed_rel_error_median": float(np.median(T_pred / T_true - 1.0)),
        "signed_rel_error_mean": float(np.mean(T_pred / T_true - 1.0)),
        "share_under_3pct": float(np.mean(T_pred / T_true - 1.0 < -0.03)),
        "steps_at_dt_min": float(at_min.mean()),
        "steps_at_dt_min_per_node": at_min.mean(axis=0).tolist(),
        "dt_at_min_steps_median_s": float(np.median(pred.dt[at_min])),
        "error_from_min_steps_s": float(np.mean((err * at_min).sum(axis=1))),
        "error_from_free_steps_s": float(np.mean((err * ~at_min).sum(axis=1))),
        "true_T_mean_s": float(T_true.mean()),
    }
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True, nargs="+", help="expert store(s)")
    ap.add_argument("--model", nargs="*", default=[None], help="model directories (default: the shipped one)")
    ap.add_argument("--train-sample", type=int, default=2000, help="training missions compared with the test split")
    args = ap.parse_args()
    models = [Surrogate.load(m) for m in (args.model or [None])]
    names = [m or "models/default" for m in (args.model or [None])]
    sur = models[0]
    ds = load(args.data)
    sp = ds.split()
    rng = np.random.default_rng(0)
    parts = {"test": sp["test"], "train (sample)": np.sort(rng.permutation(sp["train"])[:args.train_sample])}
    dt_min = sur.cfg.nlp.dt_min
    res = {p: anatomy(sur.predict(ds.tasks[i]), ds, i, dt_min) for p, i in parts.items()}
    res["test, unfused"] = anatomy(sur.predict(ds.tasks[parts["test"]], fuse=0), ds, parts["test"], dt_min)

    te = res["test"]
    seen = ds.fingerprint() == sur.meta.get("dataset_fingerprint")
    note = "" if seen else (" **The model was trained on another dataset: some of these training missions are unseen by it.**")
    groups = [(0, 1), (1, 5), (5, 35), (35, 40), (40, 41)]
    md = [f"# Error anatomy\n\nmodel {names[0]} (configured `[inference]`), {len(parts['test'])} test missions and "
          f"{len(parts['train (sample)'])} training missions of {' + '.join(args.data)}; {machine()}.{note}\n",
          "## Node-wise RMSE vs the path alone, per axis, the handover place (medians)\n",
          markdown_table(["split", "robot", "node-wise RMSE [m]", "time-free path RMSE [m]", "per axis x / y (/ z) [m]",
                          "at the expert's handover node [m]"],
                         [[p, r.upper(), v[r]["node_rmse_m"], v[r]["path_rmse_m"],
                           " / ".join(f"{a:.3f}" for a in v[r]["per_axis_rmse_m"]), v[r]["handover_place_m"]]
                          for p, v in res.items() for r in ("uav", "ugv")]), "",
          "## Per node (test split): median position error, share of expert steps at dt_min\n",
          markdown_table(["nodes", "UAV [m]", "UGV [m]", "steps at dt_min"],
                         [[f"{a}-{b - 1}" if b - a > 1 else str(a), float(np.mean(te["uav"]["per_node_m"][a:b])),
                           float(np.mean(te["ugv"]["per_node_m"][a:b])),
                           f"{100 * np.mean(te['time']['steps_at_dt_min_per_node'][a:min(b, 40)]):.0f} %" if a < 40 else "(goal)"]
                          for a, b in groups]), "",
          "## Mission time: bias and where it comes from\n",
          markdown_table(["split", "signed error median", "mean", "missions under -3 %", "steps at dt_min",
                          "predicted dt there (median) [s]", "sum of dt errors: steps at dt_min [s]", "free steps [s]",
                          "expert T (mean) [s]"],
                         [[p, f"{100 * v['time']['signed_rel_error_median']:+.1f} %", f"{100 * v['time']['signed_rel_error_mean']:+.1f} %",
                           f"{100 * v['time']['share_under_3pct']:.1f} %", f"{100 * v['time']['steps_at_dt_min']:.0f} %",
                           v["time"]["dt_at_min_steps_median_s"], f"{v['time']['error_from_min_steps_s']:+.3f}",
                           f"{v['time']['error_from_free_steps_s']:+.3f}", v["time"]["true_T_mean_s"]]
                          for p, v in res.items()])]
    data = {"models": names, "test_missions": int(len(parts["test"])), "train_sample": int(len(parts["train (sample)"])),
            "dt_min": dt_min, "trained_on_this_dataset": seen, "anatomy": res, "dataset_fingerprint": ds.fingerprint()}
    if len(models) > 1:
        te_idx = parts["test"]
        preds = [m.predict(ds.tasks[te_idx], reflections=("x", "y")) for m in models]
        rows = []
        def medians(x_uav, x_ugv):  # the median position RMSE of each robot
            return [float(np.median(position_rmse(x_uav, ds.x_uav[te_idx], "uav"))),
                    float(np.median(position_rmse(x_ugv, ds.x_ugv[te_idx], "ugv")))]

        for name, p in zip(names, preds):
            rows.append([name, *medians(p.x_uav, p.x_ugv)])
        mean_uav = np.mean([p.x_uav for p in preds], axis=0)
        mean_ugv = np.mean([p.x_ugv for p in preds], axis=0)
        rows.append([f"average of the {len(models)} (each with its 4 images: {4 * len(models)} network runs)",
                     *medians(mean_uav, mean_ugv)])
        md += ["", "## Ensemble ceiling (test split, both networks with their mirror images)\n",
               markdown_table(["prediction", "UAV position RMSE [m]", "UGV position RMSE [m]"], rows)]
        data["ensemble"] = [{"prediction": r[0], "uav_position_rmse_m": r[1], "ugv_position_rmse_m": r[2]} for r in rows]
    write("error_anatomy", "\n".join(md), data)


if __name__ == "__main__":
    main()
