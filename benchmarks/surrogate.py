"""Surrogate accuracy on the test split, inference time, training time per epoch.

    python benchmarks/surrogate.py --data data/expert [--model models/default] [--write-metrics]

Accuracy: per test mission, position RMSE of each robot, velocity and attitude RMSE, relative
mission-time error and handover-index error against the expert solutions (median, mean, p90).
Inference: ``Surrogate.predict`` on 1 and on 1024 tasks after compilation (median of repeats, one
process). Training time per epoch comes from the model's training history. ``--write-metrics``
writes ``metrics.json`` beside the model.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from _common import machine, markdown_table, write

import numpy as np  # noqa: E402

import jaxho  # noqa: E402
from jaxho.data import load  # noqa: E402
from jaxho.surrogate import Surrogate, accuracy  # noqa: E402


def timed(fn, repeats):
    fn()  # compile
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", required=True)
    ap.add_argument("--model", default=None)
    ap.add_argument("--write-metrics", action="store_true")
    args = ap.parse_args()
    sur = Surrogate.load(args.model)
    ds = load(args.data)
    if ds.fingerprint() != sur.meta.get("dataset_fingerprint"):
        print(f"warning: the model was trained on dataset {sur.meta.get('dataset_fingerprint')}, this is {ds.fingerprint()}")
    te = ds.split()["test"]
    pred = sur.predict(ds.tasks[te])
    acc = accuracy(pred, ds.x_uav[te], ds.x_ugv[te], ds.dt[te], ds.handover_index[te])
    one = jaxho.sample_tasks(1, 999, sur.cfg)
    many = jaxho.sample_tasks(1024, 999, sur.cfg)
    t1 = timed(lambda: sur.predict(one), 50)
    t1024 = timed(lambda: sur.predict(many), 10)
    final = sur.meta.get("final") or {}
    epochs = sur.meta.get("epochs", {})
    train_time = sur.meta.get("train_time", {})
    per_epoch = {r: train_time[r] / max(epochs[r], 1) for r in train_time}
    rows = [[k, v["median"], v["mean"], v["p90"]] for k, v in acc.items()]
    md = [f"# Surrogate benchmark\n\nmodel {args.model or 'models/default'}, {len(te)} test missions of {args.data}; "
          f"{machine()}.\n", "## Accuracy on the test split\n",
          markdown_table(["metric", "median", "mean", "p90"], rows), "", "## Time\n",
          markdown_table(["what", "value"], [
              ["predict 1 task [ms]", 1e3 * t1], ["predict 1024 tasks [ms]", 1e3 * t1024],
              *[[f"training time per epoch, {r} network [s]", v] for r, v in per_epoch.items()],
              *[[f"epochs, {r}", v] for r, v in epochs.items()],
              *[[f"total training time, {r} [min]", v / 60] for r, v in train_time.items()],
              *[[f"final validation loss (autoregressive), {r}", (final.get(r) or {}).get("val", float("nan"))]
                for r in final],
          ])]
    data = {"accuracy": acc, "predict_1_s": t1, "predict_1024_s": t1024, "train_time_per_epoch_s": per_epoch,
            "epochs": epochs, "train_time_s": train_time, "test_missions": int(len(te)),
            "dataset_fingerprint": ds.fingerprint()}
    write("surrogate", "\n".join(md), data)
    if args.write_metrics:
        path = Path(args.model or jaxho.surrogate.DEFAULT_MODEL) / "metrics.json"
        path.write_text(json.dumps(data, indent=1) + "\n")
        print(f"metrics: {path}")


if __name__ == "__main__":
    main()
