"""FATROP (shipped with CasADi) on the handover NLP, against IPOPT: success and time per iteration.

    python benchmarks/fatrop.py [--n 5] [--seed 4242] [--timeout 30]

The same NLP (``nlp.boundary = "equalities"`` too, since FATROP's structure detection treats fixed
variables differently), FATROP's structure detection ``auto``, cold and warm from the IPOPT optimum.
Each FATROP solve runs in a child process with a wall-clock limit, because FATROP has been seen to
loop without end on this NLP (there is no wall-time option to stop it from inside).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

from _common import machine, markdown_table, single_thread, write

single_thread()

import numpy as np  # noqa: E402


def _fatrop_child(boundary, task, w0, lam, conn, max_iter):
    import casadi as ca

    import jaxho
    from jaxho.ocp import build_nlp, variable_bounds

    cfg = jaxho.load_config().replace(nlp={"boundary": boundary})
    nlp = build_nlp(cfg)
    eq = [bool(v) for v in np.asarray(nlp.lbg) == np.asarray(nlp.ubg)]
    opts = {"structure_detection": "auto", "equality": eq, "print_time": False, "error_on_fail": False,
            "fatrop.print_level": 0, "fatrop.max_iter": max_iter, "fatrop.tol": cfg.ipopt.tol}
    if lam is not None:
        opts.update({"fatrop.mu_init": 1e-5, "fatrop.bound_push": 1e-8, "fatrop.bound_frac": 1e-8})
    S = ca.nlpsol("f", "fatrop", nlp.problem(), opts)
    lbw, ubw = variable_bounds(task, cfg, nlp.layout)
    t0 = time.perf_counter()
    r = S(x0=w0, p=task, lbx=lbw, ubx=ubw, lbg=nlp.lbg, ubg=nlp.ubg)
    t = time.perf_counter() - t0
    st = S.stats()
    conn.send((str(st.get("return_status")), int(st.get("iter_count", 0) or 0), t, float(r["f"])))


def fatrop(boundary, task, w0, warm, timeout, max_iter):
    ctx = mp.get_context("spawn")
    a, b = ctx.Pipe()
    p = ctx.Process(target=_fatrop_child, args=(boundary, task, w0, warm, b, max_iter))
    p.start()
    p.join(timeout)
    if p.is_alive():
        p.kill()
        p.join()
        return ("hung (killed)", None, timeout, float("nan"))
    return a.recv() if a.poll() else (f"crashed (exit {p.exitcode})", None, float("nan"), float("nan"))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=5)
    ap.add_argument("--seed", type=int, default=4242)
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--max-iter", type=int, default=1000)
    args = ap.parse_args()
    import jaxho

    rows, data = [], []
    for boundary in ("bounds", "equalities"):
        cfg = jaxho.load_config().replace(nlp={"boundary": boundary})
        planner = jaxho.HandoverPlanner(cfg)
        for i, task in enumerate(jaxho.sample_tasks(args.n, args.seed, cfg)):
            c = planner.solve(task)
            for start, w0, warm in (("cold", planner.cold_start(task).w0, None), ("warm (IPOPT optimum)", c.w, True)):
                st, it, t, f = fatrop(boundary, task, w0, warm, args.timeout, args.max_iter)
                rec = {"boundary": boundary, "task": i, "start": start, "fatrop_status": st, "fatrop_iter": it,
                       "fatrop_time": t, "fatrop_cost": f, "ipopt_status": c.status, "ipopt_iter": c.iterations,
                       "ipopt_time": c.solve_time, "ipopt_cost": c.cost["total"]}
                data.append(rec)
                rows.append([boundary, i, start, st, it if it is not None else "-", t,
                             (1e3 * t / it) if it else float("nan"), c.iterations, 1e3 * c.solve_time / max(c.iterations, 1)])
                print(rows[-1], flush=True)
    md = [f"# FATROP vs IPOPT on the handover NLP\n\n{args.n} tasks (seed {args.seed}), one thread, FATROP limited to "
          f"{args.max_iter} iterations and {args.timeout:.0f} s wall time per solve (in a child process); {machine()}.\n",
          markdown_table(["boundary", "task", "FATROP start", "FATROP status", "FATROP iterations", "FATROP time [s]",
                          "FATROP ms/it", "IPOPT cold iterations", "IPOPT ms/it"], rows)]
    write("fatrop", "\n".join(md), {"args": vars(args), "runs": data})


if __name__ == "__main__":
    main()
