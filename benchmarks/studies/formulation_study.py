"""The formulations' cold optima side by side (issue 32's small study): mesh, handover node, a third phase.

For each variant (a config over the default one) and the same unseen tasks, solved cold, one thread:
success, iterations, IPOPT time; mission time as planned and as flown (the tracker, no disturbances:
time to the goal, goal and handover error, :func:`jaxho.closed_loop.flown`); the largest one-step UAV error
and the open-loop end error (:attr:`jaxho.Solution.fidelity`); the cost in the variant's own terms and in
the per-node terms; and how far a 5 cm move of the UGV's start (a random direction per task) moves the
cold optimum (UAV and UGV position RMSE, and the handover node's change).

    python benchmarks/studies/formulation_study.py --n 30                      # benchmarks/results/formulation/study.md
    python benchmarks/studies/formulation_study.py --n 100 --seed 2026 --variants per-node phases-20 --name table1
    python benchmarks/studies/formulation_study.py --n 100 --seed 2027 --ood --variants per-node phases-20 --name ood
"""

from __future__ import annotations

import argparse
import sys as _sys
import time
from pathlib import Path as _Path

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import markdown_table, single_thread, write  # noqa: E402

single_thread()

import numpy as np  # noqa: E402

#: name -> [nlp] changes over configs/default.toml
VARIANTS = {
    "per-node": {"mesh": "per-node", "cost_weighting": "nodes"},
    "phases-12": {"mesh": "phases", "handover_node": 12, "cost_weighting": "time"},
    "phases-20": {"mesh": "phases", "handover_node": 20, "cost_weighting": "time"},
    "phases-28": {"mesh": "phases", "handover_node": 28, "cost_weighting": "time"},
    "phases-20+30": {"mesh": "phases", "handover_node": 20, "phase_breaks": [30], "cost_weighting": "time"},
    "phases-20+34": {"mesh": "phases", "handover_node": 20, "phase_breaks": [34], "cost_weighting": "time"},
    "phases-20-nodes": {"mesh": "phases", "handover_node": 20, "cost_weighting": "nodes"},
}


def run_variant(name: str, changes: dict, tasks: np.ndarray, moved: np.ndarray, base_cfg) -> dict:
    from jaxho.closed_loop import flown
    from jaxho.cost import cost_dict
    from jaxho.planner import HandoverPlanner
    from jaxho.states import position_rmse

    cfg = base_cfg.replace(nlp=changes)
    per_node = base_cfg.replace(nlp=VARIANTS["per-node"]).nlp
    planner = HandoverPlanner(cfg)
    rows = []
    for i, (task, other) in enumerate(zip(tasks, moved)):
        sol = planner.solve(task)
        row = {"task": i, "success": sol.success, "status": sol.status, "iterations": sol.iterations,
               "solve_time": sol.solve_time}
        if sol.success:
            fid = sol.fidelity
            row.update(mission_time=sol.mission_time, handover_time=float(np.sum(sol.dt[:sol.handover_index])),
                       handover_index=sol.handover_index, cost=sol.cost["total"],
                       cost_per_node=cost_dict(sol.x_uav, sol.kappa, sol.dt, per_node)["total"],
                       max_step_uav=float(fid.max_step_uav), open_loop_uav=float(fid.open_loop_uav),
                       **{f"flown_{k}": v for k, v in flown(sol, cfg).items() if k != "mission_time"})
            near = planner.solve(other)
            if near.success:
                row.update(shift_uav=float(position_rmse(near.x_uav, sol.x_uav, "uav")),
                           shift_ugv=float(position_rmse(near.x_ugv, sol.x_ugv, "ugv")),
                           shift_node=abs(near.handover_index - sol.handover_index))
        rows.append(row)
        print(f"{name} task {i}: {sol.status} {sol.iterations} it", flush=True)
    return {"name": name, "nlp": changes, "rows": rows}


def summarise(res: dict) -> dict:
    rows = res["rows"]
    ok = [r for r in rows if r["success"]]

    def med(key):
        vals = [r[key] for r in ok if key in r]
        return float(np.median(vals)) if vals else float("nan")

    def mean(key):
        vals = [r[key] for r in ok if key in r]
        return float(np.mean(vals)) if vals else float("nan")

    return {"variant": res["name"], "success": len(ok) / len(rows), "iterations": float(np.mean([r["iterations"] for r in rows])),
            "time": float(np.mean([r["solve_time"] for r in rows])), "mission_time": med("mission_time"),
            "time_to_goal": med("flown_time_to_goal"), "handover_time": med("handover_time"),
            "max_step_cm": 100 * med("max_step_uav"), "open_loop_cm": 100 * med("open_loop_uav"),
            "flown_goal_cm": 100 * med("flown_goal_error"), "flown_handover_cm": 100 * med("flown_handover_error"),
            "cost": mean("cost"), "cost_per_node": mean("cost_per_node"),
            "shift_uav_cm": 100 * med("shift_uav"), "shift_ugv_cm": 100 * med("shift_ugv"), "shift_node": med("shift_node")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--seed", type=int, default=2030, help="task stream (disjoint from data 0-2 and Table 1's 2026)")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--move", type=float, default=0.05, help="m: the UGV start's move of the sensitivity study")
    ap.add_argument("--ood", action="store_true", help="out-of-distribution tasks (jaxho.sample_ood_tasks) of --seed")
    ap.add_argument("--name", default="study")
    args = ap.parse_args()

    import jaxho
    from jaxho.tasks import SLICES, sample_ood_tasks, sample_tasks

    base = jaxho.load_config()
    tasks = (sample_ood_tasks if args.ood else sample_tasks)(args.n, args.seed, base)
    rng = np.random.default_rng([args.seed, 5])
    moved = tasks.copy()
    for t in moved:
        v = rng.normal(size=2)
        t[SLICES["ugv_start"].start:SLICES["ugv_start"].start + 2] += args.move * v / np.linalg.norm(v)
    t0 = time.time()
    results = [run_variant(v, VARIANTS[v], tasks, moved, base) for v in args.variants]
    S = [summarise(r) for r in results]
    from _common import machine

    header = ["variant", "cold success", "iterations", "IPOPT time [s]", "mission time [s] (median)", "flown: time to goal [s]",
              "handover time [s]", "max one-step UAV error [cm]", "open-loop end [cm]", "flown: goal error [cm]",
              "flown: handover error [cm]", "cost (own terms)", "cost (per-node terms)",
              f"{args.move * 100:.0f} cm move: UAV shift [cm]", "UGV shift [cm]", "handover node change"]
    table = markdown_table(header, [[s["variant"], f"{100 * s['success']:.0f} %", s["iterations"], s["time"], s["mission_time"],
                                     s["time_to_goal"], s["handover_time"], s["max_step_cm"], s["open_loop_cm"], s["flown_goal_cm"],
                                     s["flown_handover_cm"], s["cost"], s["cost_per_node"], s["shift_uav_cm"], s["shift_ugv_cm"],
                                     s["shift_node"]] for s in S])
    kind = "out-of-distribution tasks" if args.ood else "tasks"
    md = (f"# Formulations' cold optima side by side\n\n{args.n} {kind} of seed {args.seed}, cold start, one thread, "
          f"{machine()}; medians over the successful solves except iterations, time and costs (means). "
          f"Command: `python benchmarks/studies/formulation_study.py --n {args.n} --seed {args.seed} --variants {' '.join(args.variants)} "
          f"--name {args.name}{' --ood' * args.ood}` ({time.time() - t0:.0f} s).\n\n{table}\n\nVariants ([nlp] over configs/default.toml):\n\n"
          + "\n".join(f"- `{v}`: {VARIANTS[v]}" for v in args.variants))
    write(f"formulation/{args.name}", md, {"summary": S, "runs": results, "seed": args.seed, "n": args.n})


if __name__ == "__main__":
    main()
