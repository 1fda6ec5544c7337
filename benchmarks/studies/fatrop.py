"""FATROP (shipped with CasADi) on the handover NLP, against IPOPT: success, iterations, optimum, time per iteration.

    python benchmarks/studies/fatrop.py [--config FILE] [--n 5] [--seed 4242] [--timeout 30] [--max-iter 1000]
                                [--boundary bounds equalities] [--cost nlp stagewise] [--name NAME]

The planner's NLP (``jaxho.formulation.build_nlp`` of ``--config``: the per-node mesh by default, the two phases with
``the default``; ``configs/per-node.toml``), with FATROP's structure detection ``auto`` (it reads the stages from the
constraint Jacobian's sparsity and the ``equality`` flags), cold (the planner's cold start) and warm from
IPOPT's optimum. IPOPT is the planner's (``HandoverPlanner(cfg).solve``); both run CasADi's virtual machine
(``[codegen]`` off), so the time per iteration compares the two algorithms' own work on the same functions.

FATROP takes the Lagrangian Hessian per stage only: CasADi's interface projects it onto the stages' diagonal
blocks and silently drops the rest. The two phases' ``cost_weighting = "time"`` state term
``dt_k (q_k + q_k+1) / 2`` couples ``h_k`` (stage ``k``) with ``x_uav,k+1`` (stage ``k+1``), so FATROP then runs on
an inexact Hessian; ``--cost stagewise`` also runs the equivalent NLP whose term is ``h_k (q(x_k) +
q(F(x_k, u_k, h_k))) / 2`` (``F``: the UAV's RK2 step, equal to ``x_k+1`` wherever the dynamics hold, so the
feasible set, the optima and their cost are the same; the Hessian is then exactly block-diagonal). The
reported FATROP cost is the planner NLP's objective at FATROP's point, beside its largest row violation.

Each FATROP solve runs in a child process with a wall-clock limit (in a temporary directory: CasADi's
interface writes ``nlp_hess_l.casadi`` to the working directory), because FATROP has been seen to loop
without end on the per-node NLP (no wall-time option stops it from inside).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys as _sys
import tempfile
import time
from pathlib import Path
from pathlib import Path as _Path

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import machine, markdown_table, single_thread, write  # noqa: E402

single_thread()

import numpy as np  # noqa: E402


def _config(path, boundary):
    import jaxho

    cfg = jaxho.load_config(path) if path else jaxho.load_config()
    return cfg.replace(nlp={"boundary": boundary}, codegen={"enabled": False})


def stagewise_cost(nlp, cfg):
    """The objective with every term inside one stage (``--cost stagewise``, the module's docstring)."""
    import casadi as ca

    from jaxho.formulation import formulation
    from jaxho.ocp import stage_functions

    s = formulation(cfg).symbols(nlp.layout, nlp.w)
    F = stage_functions(cfg)
    N, n = cfg.nlp.horizon, cfg.nlp
    xa, dt, kappa = s["x_uav"], s["dt"], s["kappa"]
    Wq = ca.DM(np.asarray(n.state_weight, dtype=float))
    f = 0
    for k in range(N):
        x, x_next = xa[k, :].T, F["uav_step"](xa[k, :].T, s["u_uav"][k, :].T, dt[k])
        q, q_next = ca.dot(Wq, x * x), ca.dot(Wq, x_next * x_next)
        f += n.w_time * dt[k] + n.w_kappa * kappa[k + 1] * dt[k] + n.w_state * dt[k] * (q + q_next) / 2
    return f


def _fatrop_child(config, boundary, cost, task, w0, warm, conn, max_iter):
    import casadi as ca

    from jaxho.formulation import build_nlp, variable_bounds

    os.chdir(tempfile.mkdtemp(prefix="jaxho-fatrop-"))
    cfg = _config(config, boundary)
    nlp = build_nlp(cfg)
    problem = nlp.problem()
    if cost == "stagewise":
        problem = {**problem, "f": stagewise_cost(nlp, cfg)}
    eq = [bool(v) for v in np.asarray(nlp.lbg) == np.asarray(nlp.ubg)]
    opts = {"structure_detection": "auto", "equality": eq, "print_time": False, "error_on_fail": False,
            "fatrop": {"print_level": 0, "max_iter": max_iter, "tol": cfg.ipopt.tol}}
    if warm:
        opts["fatrop"].update({"mu_init": 1e-5, "bound_push": 1e-8, "bound_frac": 1e-8})
    S = ca.nlpsol("f", "fatrop", problem, opts)
    lbw, ubw = variable_bounds(task, cfg, nlp.layout)
    t0 = time.perf_counter()
    c0 = time.process_time()
    r = S(x0=w0, p=task, lbx=lbw, ubx=ubw, lbg=nlp.lbg, ubg=nlp.ubg)
    t, cpu = time.perf_counter() - t0, time.process_time() - c0
    st = S.stats()
    w = np.asarray(r["x"]).ravel()
    f, g = nlp.functions()(w, task)
    g = np.asarray(g).ravel()
    viol = float(max(np.max(np.maximum(nlp.lbg - g, g - nlp.ubg), initial=0.0),
                     np.max(np.maximum(lbw - w, w - ubw), initial=0.0)))
    fs = {k: float(v) for k, v in st.get("fatrop", {}).items()}
    conn.send({"status": str(st.get("return_status")), "success": bool(st.get("success")),
               "iter": int(st.get("iter_count", 0) or 0), "time": t, "cpu": cpu, "cost": float(f),
               "viol": viol, "structure": {"nx": list(st.get("nx", [])), "nu": list(st.get("nu", [])),
                                           "ng": list(st.get("ng", []))}, "fatrop": fs})


def fatrop(config, boundary, cost, task, w0, warm, timeout, max_iter):
    ctx = mp.get_context("spawn")
    a, b = ctx.Pipe()
    p = ctx.Process(target=_fatrop_child, args=(config, boundary, cost, task, w0, warm, b, max_iter))
    p.start()
    t0 = time.perf_counter()
    p.join(timeout + 60)  # the child builds the NLP and FATROP's functions first
    if p.is_alive():
        p.kill()
        p.join()
        return {"status": "hung (killed)", "success": False, "iter": None, "time": time.perf_counter() - t0,
                "cost": float("nan"), "viol": float("nan")}
    return a.recv() if a.poll() else {"status": f"crashed (exit {p.exitcode})", "success": False, "iter": None,
                                      "time": float("nan"), "cost": float("nan"), "viol": float("nan")}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=None, help="a config file (the NLP's formulation), e.g. per-node")
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--seed", type=int, default=4242)
    ap.add_argument("--timeout", type=float, default=30.0, help="wall seconds per FATROP solve (after its set-up)")
    ap.add_argument("--max-iter", type=int, default=1000)
    ap.add_argument("--boundary", nargs="+", default=["bounds"], choices=["bounds", "equalities"])
    ap.add_argument("--cost", nargs="+", default=["nlp"], choices=["nlp", "stagewise"])
    ap.add_argument("--name", default="fatrop")
    ap.add_argument("--render", default=None, metavar="JSON", help="only write the tables of an earlier run's JSON again")
    args = ap.parse_args()
    if args.render:
        saved = json.loads(Path(args.render).read_text())
        return write(Path(args.render).stem, render(saved["runs"], saved["args"], saved.get("machine")), saved)
    config = os.path.abspath(args.config) if args.config else None  # the children work in a temporary directory
    import jaxho

    data = []
    for boundary in args.boundary:
        cfg = _config(config, boundary)
        planner = jaxho.HandoverPlanner(cfg)
        for i, task in enumerate(jaxho.sample_tasks(args.n, args.seed, cfg)):
            c = planner.solve(task)
            ipopt_ms = 1e3 * c.solve_time / max(c.iterations, 1)
            for start, w0, warm in (("cold", planner.cold_start(task).w0, False), ("IPOPT optimum", c.w, True)):
                for cost in args.cost:
                    r = fatrop(config, boundary, cost, task, w0, warm, args.timeout, args.max_iter)
                    rec = {"boundary": boundary, "cost_form": cost, "task": i, "start": start, **r,
                           "ipopt_status": c.status, "ipopt_success": c.success, "ipopt_iter": c.iterations,
                           "ipopt_time": c.solve_time, "ipopt_cost": c.cost["total"]}
                    data.append(rec)
                    print(boundary, cost, i, start, _outcome(r), r["iter"], f"{r['time']:.3g} s; IPOPT {c.status} "
                          f"{c.iterations} it, {ipopt_ms:.3g} ms/it", flush=True)
    write(args.name, render(data, vars(args)), {"args": vars(args), "machine": machine(), "runs": data})


#: FATROP's return flags (fatrop/ip_algorithm/ip_algorithm.hpp, IpSolverReturnFlag)
FLAGS = ("Success", "MaxIterExceeded", "StopAtAcceptablePoint", "LocalInfeasibility", "LineSearchFailed",
         "ErrorInStepComputation", "Unknown")


def _outcome(r) -> str:
    if r.get("iter") is None:
        return r["status"]
    flag = r.get("fatrop", {}).get("return_flag")
    return FLAGS[int(flag)] if flag is not None and 0 <= int(flag) < len(FLAGS) else r["status"]


def _per_iteration(runs, iterations, seconds) -> float:
    """Milliseconds per iteration of ``seconds(fatrop_stats)`` over ``runs``."""
    return 1e3 * sum(seconds(r["fatrop"]) for r in runs) / iterations if iterations else float("nan")


def render(data, args, shown_machine=None) -> str:
    rows, summary = [], []
    for r in data:
        it = r["iter"]
        rel = (r["cost"] - r["ipopt_cost"]) / abs(r["ipopt_cost"]) if np.isfinite(r["cost"]) else float("nan")
        rows.append([r["boundary"], r["cost_form"], r["task"], r["start"], _outcome(r), it if it is not None else "-",
                     r["time"], (1e3 * r["time"] / it) if it else float("nan"), r["viol"], rel,
                     r["ipopt_status"], r["ipopt_iter"], 1e3 * r["ipopt_time"] / max(r["ipopt_iter"], 1)])
    groups = {}
    for r in data:
        groups.setdefault((r["boundary"], r["cost_form"], r["start"]), []).append(r)
    for (boundary, cost, start), rs in groups.items():
        ran = [r for r in rs if r.get("iter")]
        its = sum(r["iter"] for r in ran)
        step = _per_iteration(ran, its, lambda f: f.get("compute_sd_time", 0.0))
        fun = _per_iteration(ran, its, lambda f: sum(v for k, v in f.items() if k.startswith("eval_") and k.endswith("_time")))
        ip_it = sum(r["ipopt_iter"] for r in rs)
        summary.append([boundary, cost, start, f"{sum(_outcome(r) == 'Success' for r in rs)}/{len(rs)}",
                        sum(r["status"].startswith("hung") for r in rs), sum(r["status"].startswith("crashed") for r in rs),
                        1e3 * sum(r["time"] for r in ran) / its if its else float("nan"), step, fun,
                        f"{sum(r['ipopt_success'] for r in rs)}/{len(rs)}", ip_it / len(rs),
                        1e3 * sum(r["ipopt_time"] for r in rs) / max(ip_it, 1)])
    struct = next((r["structure"] for r in data if r.get("structure")), None)
    md = [f"# FATROP vs IPOPT on the handover NLP\n\nConfig {args['config'] or 'configs/default.toml'}; {args['n']} tasks "
          f"(seed {args['seed']}); one thread, CasADi's virtual machine for both; FATROP limited to {args['max_iter']} "
          f"iterations and {args['timeout']:.0f} s wall time per solve (in a child process; `hung`: killed at "
          f"{args['timeout'] + 60:.0f} s, its set-up included); {shown_machine or machine()}; CasADi "
          f"{__import__('casadi').__version__}. FATROP's outcome is its return flag. `rel dJ`: (FATROP's cost - "
          f"IPOPT's) / IPOPT's, the planner NLP's objective at FATROP's point; `viol`: its largest row or bound "
          f"violation. `cost` stagewise: the equivalent objective with every term inside one stage (the script's "
          f"docstring). IPOPT: the planner's cold solve of the same task (its iterations and time per iteration).\n",
          "## Summary\n",
          markdown_table(["boundary", "cost", "FATROP start", "FATROP success", "hung", "crashed", "FATROP ms/it",
                          "of which step (Riccati) ms/it", "of which functions ms/it", "IPOPT cold success",
                          "IPOPT mean it", "IPOPT ms/it"], summary),
          "\nFATROP ms/it over the solves that returned (none of a hung one's iterations are known).\n",
          "## Every solve\n",
          markdown_table(["boundary", "cost", "task", "FATROP start", "FATROP outcome", "FATROP it", "FATROP time [s]",
                          "FATROP ms/it", "viol", "rel dJ", "IPOPT status", "IPOPT it (cold)", "IPOPT ms/it"], rows)]
    if struct:
        md.append(f"\nStructure FATROP detected: nx {struct['nx']}, nu {struct['nu']}, ng {struct['ng']}.")
    return "\n".join(md)


if __name__ == "__main__":
    main()
