"""Plan fidelity against the price of more accurate dynamics: RK2 sub-steps per interval and a shorter dt_max.

    python benchmarks/studies/substeps.py [--n 20] [--seed <benchmark.seed>] [--max-time-ratio 1.3]

One thread. The same tasks are solved cold with ``nlp.substeps`` = 1 (the default, the paper's
formulation), 2 and 3, and with ``nlp.dt_max`` halved at one sub-step; one planner per variant, the
variants interleaved task by task (their order rotated from task to task) so they share the machine's
noise. Per variant: fidelity (docs/formulation.md §6: the largest one-step UAV position error against
the continuous dynamics, median and max over the solved tasks; the median open-loop end error),
success, iterations, IPOPT time per iteration, solve time and its ratio to the default, the median
cost change against the default (tasks both solved) and the mission time. The issue's rule: keep the
default unless a variant is faithful (every solved plan's one-step error <= ``fidelity.tolerance``)
and at most ``--max-time-ratio`` times the default's mean cold time.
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
from jaxho.benchmark import relative_change  # noqa: E402
from jaxho.planner import HandoverPlanner  # noqa: E402


def variants(cfg) -> list[tuple[str, object]]:
    """``(label, config)``: the default first."""
    n = cfg.nlp
    out = [(f"substeps {s}" + (" (default)" if s == n.substeps else ""), cfg.replace(nlp={"substeps": s}))
           for s in (1, 2, 3)]
    out.append((f"substeps 1, dt_max {n.dt_max / 2:g}", cfg.replace(nlp={"substeps": 1, "dt_max": n.dt_max / 2})))
    return out


def run(sol) -> dict:
    f = sol.fidelity
    return {"success": sol.success, "status": sol.status, "iterations": sol.iterations, "time": sol.solve_time,
            "cost": sol.cost["total"], "mission_time": sol.mission_time,
            "step_uav": f.max_step_uav, "step_ugv": f.max_step_ugv,
            "open_loop_uav": f.open_loop_uav, "open_loop_ugv": f.open_loop_ugv}


def stats(rows: list[dict], base: list[dict]) -> dict:
    ok = [r for r in rows if r["success"]]
    t = np.array([r["time"] for r in rows])
    it = np.array([r["iterations"] for r in rows])
    bt = np.array([r["time"] for r in base])
    both = [i for i in range(len(rows)) if rows[i]["success"] and base[i]["success"]]
    dc = relative_change([rows[i]["cost"] for i in both], [base[i]["cost"] for i in both])
    step = np.array([r["step_uav"] for r in ok]) if ok else np.array([np.nan])
    return {
        "n": len(rows), "success_rate": len(ok) / len(rows),
        "iter_mean": float(np.mean([r["iterations"] for r in ok])) if ok else float("nan"),
        "ms_per_iter": float(1e3 * t.sum() / max(it.sum(), 1)),
        "time_mean": float(t.mean()), "time_ratio": float(t.mean() / bt.mean()),
        "median_cost_change": float(np.median(dc)) if len(dc) else float("nan"),
        "mission_time_mean": float(np.mean([r["mission_time"] for r in ok])) if ok else float("nan"),
        "step_uav_median": float(np.median(step)), "step_uav_max": float(np.max(step)),
        "step_ugv_max": float(max((r["step_ugv"] for r in ok), default=float("nan"))),
        "open_loop_uav_median": float(np.median([r["open_loop_uav"] for r in ok])) if ok else float("nan"),
    }


def main() -> None:
    cfg = jaxho.load_config()
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=cfg.benchmark.seed)
    ap.add_argument("--max-time-ratio", type=float, default=1.3, help="the issue's price limit against the default")
    args = ap.parse_args()

    tasks = jaxho.sample_tasks(args.n, args.seed, cfg)
    vs = variants(cfg)
    planners = [HandoverPlanner(c) for _, c in vs]
    rows: list[list[dict]] = [[] for _ in vs]
    bar = tqdm(range(args.n), desc=f"cold solves, {len(vs)} variants", unit="task")
    for i in bar:
        order = [(i + j) % len(vs) for j in range(len(vs))]
        done = {}
        for j in order:
            done[j] = run(planners[j].solve(tasks[i]))
        for j in range(len(vs)):
            rows[j].append(done[j])
        bar.set_postfix_str(" ".join(f"{r['iterations']}it/{100 * r['step_uav']:.1f}cm" for r in (done[j] for j in range(len(vs)))))

    S = [stats(r, rows[0]) for r in rows]
    tol = cfg.fidelity.tolerance
    for s in S:
        s["faithful"] = bool(s["step_uav_max"] <= tol and s["step_ugv_max"] <= tol)
        s["qualifies"] = bool(s["faithful"] and s["time_ratio"] <= args.max_time_ratio)
    header = ["variant", "UAV one-step error median / max [cm]", "UAV open-loop end median [cm]", "success",
              "mean iterations", "time per iteration [ms]", "mean solve time [s]", "time vs default",
              "median cost change", "mean mission time [s]", "faithful and <= " f"{args.max_time_ratio:g}x"]
    table = [[label, f"{100 * s['step_uav_median']:.1f} / {100 * s['step_uav_max']:.1f}",
              f"{100 * s['open_loop_uav_median']:.0f}", f"{100 * s['success_rate']:.0f} %", f"{s['iter_mean']:.1f}",
              f"{s['ms_per_iter']:.2f}", f"{s['time_mean']:.3f}", f"{s['time_ratio']:.2f}x",
              "-" if j == 0 else f"{100 * s['median_cost_change']:+.2f} %", f"{s['mission_time_mean']:.2f}",
              "-" if j == 0 else ("yes" if s["qualifies"] else "no")]
             for j, ((label, _), s) in enumerate(zip(vs, S))]
    winners = [vs[j][0] for j in range(1, len(vs)) if S[j]["qualifies"]]
    verdict = (f"qualifies: {', '.join(winners)} (a candidate for the default; the default is not changed here)"
               if winners else f"no variant is both faithful (<= {100 * tol:g} cm) and at most "
               f"{args.max_time_ratio:g}x the default's cold time: the default stays")
    fails = {vs[j][0]: [(i, r["status"]) for i, r in enumerate(rows[j]) if not r["success"]] for j in range(len(vs))}
    md = [f"# Plan fidelity and integrator sub-steps\n\n{args.n} tasks (seed {args.seed}), cold start, one thread, "
          f"variants interleaved; fidelity against the continuous dynamics with RK4 {cfg.fidelity.substeps} sub-steps "
          f"per interval (solved tasks); {machine()}.\n", markdown_table(header, table), "",
          "- largest one-step UGV error of any solved plan: "
          + ", ".join(f"{label} {100 * s['step_ugv_max']:.2f} cm" for (label, _), s in zip(vs, S)),
          "- build time [s]: " + ", ".join(f"{label} {p.build_time:.1f}" for (label, _), p in zip(vs, planners)),
          "- failures: " + ("; ".join(f"{k}: {v}" for k, v in fails.items() if v) or "none"),
          f"- rule: {verdict}"]
    write("substeps", "\n".join(md), {"args": vars(args), "tolerance": tol, "variants": [label for label, _ in vs],
                                      "stats": dict(zip([label for label, _ in vs], S)),
                                      "runs": dict(zip([label for label, _ in vs], rows)),
                                      "build_time": [p.build_time for p in planners], "qualifies": winners})


if __name__ == "__main__":
    main()
