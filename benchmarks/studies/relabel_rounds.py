"""Self-consistent labels, round by round (issue 16, docs/formulation.md §3.4): one row per model.

    python benchmarks/studies/relabel_rounds.py \\
        --round model=default labels=DATA/expert relabel=DATA/relabel-1 bench=R0/in.json ood=R0/ood.json \\
        --round model=RUN1/model labels=DATA/relabel-1 relabel=DATA/relabel-2 bench=R1/in.json ood=R1/ood.json

Per round: ``model`` (a model directory or shipped name), ``labels`` (the store(s) it was trained on,
comma-separated; the first store's val/test split is where its RMSE is measured), ``relabel`` (optional:
the store ``jaxho relabel`` made from ``labels`` with this model: share replaced, their shift, the
prediction-to-optimum distance), ``bench`` and ``ood`` (optional: the JSON that ``jaxho benchmark`` and
``jaxho benchmark --ood`` wrote for this model; its ``lstm`` row is the default warm start).
"""

from __future__ import annotations

import argparse
import json
import sys as _sys
from pathlib import Path as _Path

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import machine, markdown_table, single_thread, write  # noqa: E402

single_thread()

import numpy as np  # noqa: E402

import jaxho  # noqa: E402
from jaxho.data import Store, load  # noqa: E402
from jaxho.relabel import REPLACED  # noqa: E402
from jaxho.states import position_rmse  # noqa: E402

KEYS = ("model", "labels", "relabel", "bench", "ood")


def parse_round(items: list[str]) -> dict[str, str]:
    out = {}
    for it in items:
        k, sep, v = it.partition("=")
        if not sep or k not in KEYS:
            raise SystemExit(f"--round takes key=value with keys {KEYS}, got {it!r}")
        out[k] = v
    if "model" not in out or "labels" not in out:
        raise SystemExit("each --round needs model= and labels=")
    return out


def q(x) -> tuple[float, float]:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return (float(np.median(x)), float(np.percentile(x, 90))) if x.size else (float("nan"), float("nan"))


def own_label_rmse(sur, labels: str) -> dict[str, dict[str, float]]:
    """Median position RMSE of the model's predictions against its own labels, on the first store's val and test split."""
    ds = load(labels.split(",")[0])
    sp = ds.split()
    out = {}
    for part in ("val", "test"):
        idx = sp[part]
        pred = sur.predict(ds.tasks[idx])
        out[part] = {"uav": float(np.median(position_rmse(pred.x_uav, ds.x_uav[idx], "uav"))),
                     "ugv": float(np.median(position_rmse(pred.x_ugv, ds.x_ugv[idx], "ugv")))}
    return out


def relabel_stats(path: str) -> dict[str, float]:
    """From a relabelled store: share of the successes replaced, their median shift, and the prediction-to-optimum
    distances (UAV and UGV median / p90), over every success and over the test split."""
    st = Store.open(path)
    ds = load(path)
    label, dist, shift = st.read("label"), st.read("start_distance"), st.read("warm_shift")
    ok = ds.success.astype(bool)
    rep = label == REPLACED
    # the source's split (a store still being relabelled would split its part differently)
    test = load(st.attrs["provenance"]["source"]).split()["test"]
    test = test[test < st.committed]
    return {"attempts": st.committed, "test_missions": len(test),
            "replaced": float(rep.sum() / ok.sum()), "shift_uav": q(shift[rep, 0])[0], "shift_ugv": q(shift[rep, 1])[0],
            "dist_uav": q(dist[ok, 0]), "dist_ugv": q(dist[ok, 1]), "dist_uav_test": q(dist[test, 0]),
            "dist_ugv_test": q(dist[test, 1])}


def bench_stats(path: str) -> dict[str, float]:
    """The default warm start's row (``lstm``) of a ``jaxho benchmark`` JSON."""
    data = json.loads(open(path).read())
    T = data["sources"]["lstm"]
    W = T["warm"]
    return {"n": data["n"], "seed": data["seed"], "success": W["success_rate"], "iterations": W["iter_mean"],
            "cold_iterations": T["cold"]["iter_mean"], "speedup": T["speedup_ratio_of_means"],
            "cost_change": T["median_cost_change"], "start_uav": (W.get("start_uav_median"), W.get("start_uav_p90")),
            "start_ugv": (W.get("start_ugv_median"), W.get("start_ugv_p90")), "time": W["time_mean"],
            "cold_time": T["cold"]["time_mean"], "fallbacks": int(T.get("fallbacks", 0))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--round", action="append", nargs="+", required=True, metavar="KEY=VALUE")
    ap.add_argument("--name", default="relabel_rounds")
    args = ap.parse_args()
    rows, data = [], []
    nan2 = (float("nan"), float("nan"))
    for r in map(parse_round, args.round):
        sur = jaxho.Surrogate.load(r["model"])
        labels_round = int(Store.open(r["labels"].split(",")[0]).attrs.get("provenance", {}).get("round", 0))
        rec = {"spec": r, "relabel_round": sur.relabel_round, "labels_round": labels_round,
               "rmse": own_label_rmse(sur, r["labels"])}
        if "relabel" in r:
            rec["relabel"] = relabel_stats(r["relabel"])
        for k in ("bench", "ood"):
            if k in r:
                rec[k] = bench_stats(r[k])
        data.append(rec)
        R, B, Od = rec.get("relabel", {}), rec.get("bench", {}), rec.get("ood", {})

        def pair(v, d=3):
            return "-" if v is None or v[0] is None or v[0] != v[0] else f"{v[0]:.{d}f} / {v[1]:.{d}f}"

        def one(v, fmt):
            return "-" if v is None or v != v else fmt.format(v)

        def ok(S):  # success after the cold fallback, and how many warm solves needed it
            return "-" if "success" not in S else f"{S['success']:.0%}" + (f" ({S['fallbacks']} cold fallback)" if S["fallbacks"] else "")

        rows.append([sur.relabel_round, labels_round, one(R.get("replaced"), "{:.1%}"), one(R.get("shift_uav"), "{:.3f}"),
                     pair(R.get("dist_uav_test")), pair(R.get("dist_ugv_test")), pair(B.get("start_uav", nan2)),
                     f"{rec['rmse']['val']['uav']:.3f} / {rec['rmse']['test']['uav']:.3f}",
                     f"{rec['rmse']['val']['ugv']:.3f} / {rec['rmse']['test']['ugv']:.3f}",
                     one(B.get("iterations"), "{:.1f}"), one(B.get("speedup"), "{:.2f}x"),
                     ok(B), one(B.get("cost_change"), "{:+.2%}"),
                     one(Od.get("iterations"), "{:.1f}"), one(Od.get("speedup"), "{:.2f}x"), ok(Od),
                     one(Od.get("cost_change"), "{:+.2%}")])
    md = ["# Self-consistent labels, round by round (issue 16)\n",
          f"Machine: {machine()}. Round r's model is trained on round r's labels (0: the cold-start optima); its "
          "relabelling makes round r+1's labels. Distances are position RMSE over the 41 nodes, median / p90: "
          "'prediction to optimum' over the relabelled store's test split (missions no round trained on), 'on benchmark tasks' over the "
          "benchmark's warm solves (`jaxho benchmark --n 100`, seed 2026; OOD seed 2027). RMSE against the round's "
          "`labels` on the first store's val / test split. Warm = the default preset, inference included; cost "
          "change = median against cold on the same tasks. 'RMSE against labels of round' says whose labels the RMSE "
          "columns use: the row's own round, or another round's for a comparison on the same labels.\n",
          markdown_table(["round", "RMSE against labels of round", "labels replaced", "their median UAV shift [m]",
                          "prediction to optimum, test split, UAV [m]", "UGV [m]", "on benchmark tasks, UAV [m]",
                          "UAV RMSE val / test [m]", "UGV RMSE val / test [m]",
                          "warm iterations", "speedup", "success", "cost change", "OOD iterations",
                          "OOD speedup", "OOD success", "OOD cost change"], rows)]
    write(args.name, "\n".join(md), {"rounds": data, "machine": machine()})


if __name__ == "__main__":
    main()
