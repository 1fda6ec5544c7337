"""The study behind the warm-start presets (issue 6): every source under every preset.

    python benchmarks/studies/warm_options.py [--n 30] [--seed 4242] [--data ../data/expert] [--model PATH]
                                      [--sources lstm,nearest,oracle] [--config FILE] [--name warm_options]

Each task is solved cold with the default options, then warm from the surrogate, from the nearest
stored mission (primal only, and with its multipliers) and from the oracle (the cold solution
itself, primal only and primal-dual) under every preset of ``[warm.presets]`` that fits the guess
(primal guesses: the presets without ``warm_start_init_point``; guesses with multipliers: those with
it, and ``cold``). All in one process, one thread, no cold fallback, so failures show. The seed is
not the benchmark's, so that the presets are not chosen on the tasks they are reported on.
"""

from __future__ import annotations

import argparse
import sys as _sys
import time
from pathlib import Path as _Path

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import ROOT, machine, markdown_table, single_thread, write  # noqa: E402

single_thread()

import jaxho  # noqa: E402
from jaxho import benchmark as bm  # noqa: E402
from jaxho.retrieval import NearestMission  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--seed", type=int, default=4242)
    ap.add_argument("--data", default=str(ROOT / "data" / "expert"))
    ap.add_argument("--model", default=None)
    ap.add_argument("--sources", default="lstm,nearest,oracle", help="which starts (nearest needs --data)")
    ap.add_argument("--config", default=None, help="a config file over configs/default.toml (e.g. per-node)")
    ap.add_argument("--name", default="warm_options")
    args = ap.parse_args()
    wanted = set(args.sources.split(","))
    unknown = wanted - {"lstm", "nearest", "oracle"}
    if unknown:
        raise SystemExit(f"unknown sources {sorted(unknown)}")
    cfg = jaxho.load_config(args.config).replace(warm={"fallback_cold": False})
    presets = dict(cfg.warm.presets)
    primal = [p for p, o in presets.items() if "warm_start_init_point" not in dict(o)]
    dual = ["cold"] + [p for p, o in presets.items() if "warm_start_init_point" in dict(o)]
    tasks = jaxho.sample_tasks(args.n, args.seed, cfg)
    sur = jaxho.Surrogate.load(args.model)
    nearest = NearestMission.from_store(args.data) if "nearest" in wanted else None
    nearest_p = nearest.primal_only() if nearest is not None else None
    planner = jaxho.HandoverPlanner(cfg)
    for p in presets:
        planner.solver_for(p)
    for init in (sur, nearest):
        if init is not None:
            planner.guess(tasks[0], init)
    rows: dict[tuple[str, str], list] = {("cold", "cold"): []}
    t0 = time.perf_counter()
    for i, task in enumerate(tasks):
        cold = planner.solve(task)
        c = bm.record(i, cold)
        rows[("cold", "cold")].append((c, c))
        starts = {"lstm": (sur, primal)} if "lstm" in wanted else {}
        if nearest is not None:
            starts.update({"nearest": (nearest_p, primal), "nearest + duals": (nearest, dual)})
        if cold.success and "oracle" in wanted:
            starts["oracle"] = (cold.as_guess(), primal)
            starts["oracle + duals"] = (cold.as_guess(with_duals=True), dual)
        for src, (init, names) in starts.items():
            for p in names:
                rows.setdefault((src, p), []).append((bm.record(i, planner.solve(task, init=init, preset=p)), c))
        print(f"task {i + 1}/{args.n} ({time.perf_counter() - t0:.0f} s)", flush=True)
    cold_t = [c.total_time for c, _ in rows[("cold", "cold")]]
    table, data = [], {}
    for (src, p), rs in rows.items():
        warm, cold = [w for w, _ in rs], [c for _, c in rs]
        W = bm.summary(warm)
        rec = {"runs": len(rs), "success": W["success_rate"], "iter_mean": W["iter_mean"], "time_mean": W["time_mean"],
               "speedup": bm.ratio_of_means(cold_t, [w.total_time for w in warm]),
               "median_cost_change": bm.median_cost_change(cold, warm), "same_handover": bm.same_handover(cold, warm)}
        data[f"{src}: {p}"] = rec
        table.append([src, p, f"{100 * rec['success']:.0f} %", rec["iter_mean"], rec["time_mean"], rec["speedup"],
                      f"{100 * rec['median_cost_change']:+.2f} %", f"{100 * rec['same_handover']:.0f} %"])
    md = [f"# Warm-start presets: every source under every preset\n\n{args.n} tasks (seed {args.seed}, not the "
          f"benchmark's), one thread, no cold fallback; surrogate {sur.meta.get('dataset_fingerprint', '')}; "
          f"[nlp] mesh {cfg.nlp.mesh!r}; "
          f"{machine()}. Presets as in configs/default.toml [warm.presets]: "
          + "; ".join(f"`{p}` = {dict(o) or 'the cold options'}" for p, o in presets.items()) + ".\n",
          markdown_table(["start", "preset", "success", "iterations (solved)", "mean time [s]", "speedup vs cold",
                          "median cost change", "same handover"], table)]
    write(args.name, "\n".join(md), {"args": vars(args), "presets": {p: dict(o) for p, o in presets.items()},
                                          "results": data})


if __name__ == "__main__":
    main()
