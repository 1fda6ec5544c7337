"""Cold-start planning: success, iterations, time; the translated NLP against a hand-written SX one.

    python benchmarks/studies/cold_start.py [--n 100] [--seed 0] [--callback-n 5] [--config F --name NAME]

One thread. Each task is solved by jaxho's planner (JAX dynamics translated to SX) and by a
hand-written CasADi SX version of the same NLP (jaxho/reference.py), interleaved, from the same cold
start and with the same IPOPT options; then the first tasks again through the Callback path.
IPOPT time per iteration is compared as the ratio of totals (time / iterations) measured side by side.
Every jaxho optimum is also checked against the hand-written dynamics (the largest one-step defect of
either robot) and its cost against the hand-written solve's (the share within 1 %). ``--config``
(e.g. ``configs/paper-literal.toml``) benchmarks another NLP; ``--name`` names the result files.
"""

from __future__ import annotations

import argparse
import sys as _sys
import time
from pathlib import Path as _Path

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import machine, markdown_table, single_thread, write  # noqa: E402

single_thread()

import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

import jaxho  # noqa: E402
from jaxho import reference as ref  # noqa: E402
from jaxho.benchmark import median_of_ratios, relative_change  # noqa: E402
from jaxho.planner import HandoverPlanner  # noqa: E402


def stats(rows):
    it = np.array([r["iterations"] for r in rows])
    t = np.array([r["time"] for r in rows])
    ok = np.array([r["success"] for r in rows])
    return {
        "n": len(rows), "success_rate": float(ok.mean()), "iter_mean": float(it.mean()), "iter_min": int(it.min()),
        "iter_max": int(it.max()), "time_mean": float(t.mean()), "ms_per_iter": float(1e3 * t.sum() / it.sum()),
    }


def defect(sol, cfg) -> float:
    """The largest one-step defect of both robots' trajectories under the hand-written RK2 (jaxho/reference.py)."""
    worst = 0.0
    for k in range(cfg.nlp.horizon):
        a = ref.uav_rk2_np(sol.x_uav[k], sol.u_uav[k], sol.dt[k], cfg) - sol.x_uav[k + 1]
        g = ref.ugv_rk2_np(sol.x_ugv[k], sol.u_ugv[k], sol.dt[k], cfg) - sol.x_ugv[k + 1]
        worst = max(worst, float(np.max(np.abs(a))), float(np.max(np.abs(g))))
    return worst


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--callback-n", type=int, default=5)
    ap.add_argument("--config", default=None, help="config TOML laid over configs/default.toml")
    ap.add_argument("--name", default="cold_start", help="result file name under benchmarks/results/")
    args = ap.parse_args()

    cfg = jaxho.load_config(args.config)
    tasks = jaxho.sample_tasks(args.n, args.seed, cfg)
    planner = HandoverPlanner(cfg)
    t0 = time.perf_counter()
    hand = ref.HandwrittenNLP(cfg) if cfg.nlp.mesh == "per-node" else ref.HandwrittenPhasesNLP(cfg)
    hand_solver = hand.solver(planner.options)
    hand_build = time.perf_counter() - t0

    ours, theirs = [], []
    for task in tqdm(tasks, desc="cold: translated vs hand-written", unit="task"):
        sol = planner.solve(task)
        ours.append({"success": sol.success, "status": sol.status, "iterations": sol.iterations,
                     "time": sol.solve_time, "cost": sol.cost["total"], "defect": defect(sol, cfg)})
        lo, hi = hand.bounds(task)
        w0 = planner.cold_start(task).w0
        t = time.perf_counter()
        res = hand_solver(x0=w0, lbx=lo, ubx=hi, lbg=hand.lbg, ubg=hand.ubg)
        dt = time.perf_counter() - t
        st = hand_solver.stats()
        theirs.append({"success": st["return_status"] == "Solve_Succeeded", "status": st["return_status"],
                       "iterations": int(st["iter_count"]), "time": dt, "cost": float(res["f"])})

    cb_rows, cb_ref = [], []
    cb_build = float("nan")
    if args.callback_n > 0:
        cb = HandoverPlanner(cfg, backend="callback")
        cb_build = cb.build_time
        for task in tqdm(tasks[: args.callback_n], desc="cold: Callback path", unit="task"):
            sol = cb.solve(task)
            cb_rows.append({"success": sol.success, "status": sol.status, "iterations": sol.iterations,
                            "time": sol.solve_time, "cost": sol.cost["total"]})
            again = planner.solve(task)  # the translated path on the same task, side by side
            cb_ref.append({"success": again.success, "status": again.status, "iterations": again.iterations,
                           "time": again.solve_time, "cost": again.cost["total"]})

    S, H = stats(ours), stats(theirs)
    both = [i for i in range(args.n) if ours[i]["success"] and theirs[i]["success"]]
    rel = relative_change([ours[i]["cost"] for i in both], [theirs[i]["cost"] for i in both])  # costs are > 0
    same = np.mean(np.abs(rel) < 1e-6) if len(rel) else float("nan")
    within = np.mean(np.abs(rel) <= 0.01) if len(rel) else float("nan")
    worst_defect = max((r["defect"] for r in ours if r["success"]), default=float("nan"))
    med_ours = float(np.median([ours[i]["cost"] for i in both]))
    med_theirs = float(np.median([theirs[i]["cost"] for i in both]))
    per_task = median_of_ratios([r["time"] / r["iterations"] for r in ours], [r["time"] / r["iterations"] for r in theirs])
    header = ["metric", "jaxho (JAX -> SX)", "hand-written SX"]
    rows = [
        ["success rate", f"{100 * S['success_rate']:.1f} %", f"{100 * H['success_rate']:.1f} %"],
        ["iterations mean / min / max", f"{S['iter_mean']:.1f} / {S['iter_min']} / {S['iter_max']}",
         f"{H['iter_mean']:.1f} / {H['iter_min']} / {H['iter_max']}"],
        ["mean solve time [s]", S["time_mean"], H["time_mean"]],
        ["IPOPT time per iteration [ms]", S["ms_per_iter"], H["ms_per_iter"]],
        ["build time [s]", planner.build_time, hand_build],
        ["median optimal cost (both succeeded)", med_ours, med_theirs],
    ]
    md = [f"# Cold-start benchmark\n\n{args.n} tasks, seed {args.seed}, one thread, config "
          f"`{args.config or 'configs/default.toml'}`; {machine()}.\n",
          markdown_table(header, rows), "",
          f"- per-iteration time ratio jaxho / hand-written: {S['ms_per_iter'] / H['ms_per_iter']:.3f} "
          f"(ratio of totals), median of per-task ratios {per_task:.3f}",
          f"- median cost difference {100 * (med_ours - med_theirs) / med_theirs:+.3f} %; "
          f"same optimum (|rel| < 1e-6) on {100 * same:.0f} % of the {len(both)} tasks both solved; "
          f"median |rel| {np.median(np.abs(rel)):.2e}; within 1 % on {100 * within:.0f} %",
          f"- largest dynamics defect of a jaxho optimum under the hand-written RK2: {worst_defect:.1e}"]
    if cb_rows:
        C, R = stats(cb_rows), stats(cb_ref)
        md += ["", f"## Callback path ({args.callback_n} tasks, dynamics as one JaxCallback over all stages)\n",
               markdown_table(["metric", "JaxCallback (MX)", "translated (SX), same tasks"], [
                   ["success rate", f"{100 * C['success_rate']:.0f} %", f"{100 * R['success_rate']:.0f} %"],
                   ["iterations mean", C["iter_mean"], R["iter_mean"]],
                   ["IPOPT time per iteration [ms]", C["ms_per_iter"], R["ms_per_iter"]],
                   ["build time [s] (Callback: incl. JAX compile)", cb_build, planner.build_time],
               ]), "", f"- per-iteration ratio Callback / translated: {C['ms_per_iter'] / R['ms_per_iter']:.1f}x"]
    fails = [(i, r["status"]) for i, r in enumerate(ours) if not r["success"]]
    md += ["", f"- jaxho failures: {fails if fails else 'none'}"]
    write(args.name, "\n".join(md), {"args": vars(args), "within_1pct": float(within), "max_defect": worst_defect,
                                      "jaxho": S, "handwritten": H, "per_task_ratio_median":
                                        per_task, "ours": ours, "theirs": theirs,
                                        "callback": cb_rows, "callback_translated": cb_ref,
                                        "build": {"jaxho": planner.build_time, "handwritten": hand_build,
                                                  "callback": cb_build}})


if __name__ == "__main__":
    main()
