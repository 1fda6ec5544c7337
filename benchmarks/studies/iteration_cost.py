"""Where one IPOPT iteration's time goes (issue 36): function evaluations, MUMPS factorisations and solves,
IPOPT itself; the virtual machine against compiled functions, and MUMPS's settings.

    python benchmarks/studies/iteration_cost.py [--n 20] [--seed 2026] [--config FILE] [--scenes M] [--scene-seed S]
                                        [--variants vm compiled ...] [--fresh-cache] [--name NAME]

Cold solves of ``--n`` tasks (``jaxho.sample_task(seed, i)``), or with ``--scenes M`` of the first ``--n``
scenes of ``jaxho.sample_scene(scene_seed, i)`` that have ``M`` obstacles (their scene NLP,
``planner.scene_nlp(M)``, no elastic retry). Each variant is a planner of its own (the public API:
``HandoverPlanner(cfg, ipopt=...)``; ``--config`` gives the NLP, e.g. another formulation) and solves
every task twice, interleaved task by task with the others: once with IPOPT writing every linear-algebra
step to a file (``file_print_level = 6``: how many factorisations each search direction took, inertia
corrections included, and how many solves), once with IPOPT's timing statistics
(``timing_statistics``), which give the breakdown:

* functions: CasADi's own count and CPU time of each of ``nlp_f``, ``nlp_g``, ``nlp_grad_f``,
  ``nlp_jac_g``, ``nlp_hess_l`` (and ``nlp_grad``, once after the solve);
* factorisations: IPOPT's time in the linear solver's ``MultiSolve`` less its back-solves (MUMPS's
  factorisations are not timed on their own; what is left is factorisation with the matrix's hand-over);
* solves: ``LinearSystemBackSolve``;
* IPOPT: ``OverallAlgorithm`` less the function evaluations and the linear solver;
* outside IPOPT: the solver call's CPU time less ``OverallAlgorithm`` (CasADi's set-up and copies).

Times are CPU time of this single-threaded process (user + system), so that other work on a shared
machine slows the wall clock more than them; the solver call's wall time is reported beside. The
headline variants ``vm`` and ``compiled`` are also timed with the statistics off (a third solve).
Every variant's iterations and optimum are compared with ``vm``'s, task by task. IPOPT's wall-clock limit
(``[ipopt] max_wall_time``) is lifted here, so that a busy machine cannot cut a solve short.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import sys
import sys as _sys
import tempfile
import time
from pathlib import Path
from pathlib import Path as _Path

_sys.path.insert(0, str(_Path(__file__).resolve().parents[1]))  # a study: benchmarks/_common.py is one folder up
from _common import machine, markdown_table, single_thread, write  # noqa: E402

single_thread()

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

#: name -> (compiled?, extra [codegen] values, extra IPOPT options). ``vm`` is today's planner (before issue 36).
VARIANTS: dict[str, tuple[bool, dict, dict]] = {
    "vm": (False, {}, {}),
    "compiled": (True, {}, {}),
    "compiled -O0": (True, {"flags": ["-O0", "-ffp-contract=off"]}, {}),
    "compiled -O2": (True, {"flags": ["-O2", "-ffp-contract=off"]}, {}),
    # MUMPS (ICNTL(7) ordering; default 7 = automatic choice)
    "AMD": (True, {}, {"mumps_pivot_order": 0}),
    "AMF": (True, {}, {"mumps_pivot_order": 2}),
    "SCOTCH": (True, {}, {"mumps_pivot_order": 3}),
    "PORD": (True, {}, {"mumps_pivot_order": 4}),
    "METIS": (True, {}, {"mumps_pivot_order": 5}),
    "QAMD": (True, {}, {"mumps_pivot_order": 6}),
    # MUMPS scaling (ICNTL(8); default 77 = automatic) and permuting (ICNTL(6); default 7 = automatic)
    "no scaling": (True, {}, {"mumps_scaling": 0}),
    "diagonal scaling": (True, {}, {"mumps_scaling": 1}),
    "iterative scaling": (True, {}, {"mumps_scaling": 7}),
    "no permuting": (True, {}, {"mumps_permuting_scaling": 0}),
    # MUMPS memory (ICNTL(14), percent over the estimate; default 1000) and pivot tolerance (CNTL(1); default 1e-6)
    "memory 5 %": (True, {}, {"mumps_mem_percent": 5}),
    "memory 100 %": (True, {}, {"mumps_mem_percent": 100}),
    "pivtol 1e-8": (True, {}, {"mumps_pivtol": 1e-8}),
    "pivtol 1e-4": (True, {}, {"mumps_pivtol": 1e-4}),
    # IPOPT's other linear solver in CasADi's wheel, and its inertia-free curvature test (fewer factorisations)
    "SPRAL": (True, {}, {"linear_solver": "spral", "spral_order": "metis", "spral_scaling": "none"}),
    "inertia-free": (True, {}, {"neg_curv_test_tol": 1e-8}),
    # IPOPT's inertia correction: the last iteration's Hessian perturbation tried first, decreased less (default
    # perturb_dec_fact 1/3), or a larger first one (default 1e-4): fewer refactorisations, other steps
    "perturbation kept": (True, {}, {"perturb_dec_fact": 0.9}),
    "perturbation 1e-2": (True, {}, {"first_hessian_perturbation": 1e-2}),
}
DEFAULT_VARIANTS = ["vm", "compiled", "compiled -O0", "compiled -O2", "AMD", "AMF", "PORD", "METIS", "QAMD",
                    "no scaling", "iterative scaling", "no permuting", "memory 5 %", "memory 100 %", "pivtol 1e-8"]
FUNCTIONS = ("nlp_f", "nlp_g", "nlp_grad_f", "nlp_jac_g", "nlp_hess_l")
#: IPOPT's wall-clock limit lifted: on a busy machine it would stop solves by the clock, not by the algorithm
UNLIMITED = {"max_wall_time": 1e20}
_TIMER = re.compile(r"^\s*([A-Za-z][\w ]*?)\.*:\s*([\d.]+)\s*\(sys:\s*([\d.]+)\s*wall:\s*([\d.]+)\)", re.M)


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


class Runner:
    """One variant: its planners (counting, timed, plain) and where their IPOPT output goes."""

    def __init__(self, name, cfg, logs: Path, headline: bool):
        import jaxho
        from jaxho import compiled

        on, codegen, ipopt = VARIANTS[name]
        cfg = cfg.replace(codegen={"enabled": on, **codegen})
        slug = re.sub(r"\W+", "_", name)
        self.name, self.compiled = name, on
        self.count_log, self.time_log = logs / f"{slug}.count.log", logs / f"{slug}.time.log"
        self.builds = []

        def planner(**extra):
            before = len(compiled.BUILDS)
            p = jaxho.HandoverPlanner(cfg, ipopt={**ipopt, **UNLIMITED, **extra})
            self._check(compiled.BUILDS[before:])
            return p

        self.counting = planner(output_file=str(self.count_log), file_print_level=6)
        self.timed = planner(timing_statistics="yes", print_timing_statistics="yes", output_file=str(self.time_log),
                             file_print_level=3)
        self.plain = planner() if headline else None
        self.build_time = self.plain.build_time if headline else self.counting.build_time

    def _check(self, new):
        """Note how the solvers were made (compiled, loaded or the virtual machine); refuse a compiled variant without them."""
        if self.compiled and any(b.action == "vm" for b in new):
            raise SystemExit(f"{self.name}: compiled functions are off here ({new[-1].reason}); unset JAXHO_CODEGEN=off "
                             "/ JAXHO_CACHE_DIR=off, or install a C compiler")
        self.builds += new

    def prepare(self, m):
        """Build the scene NLP of ``m`` obstacles and its solvers before any timing."""
        from jaxho import compiled

        for p in (self.counting, self.timed, self.plain):
            if p is not None and m:
                before = len(compiled.BUILDS)
                p.solver_for("cold", m)
                self._check(compiled.BUILDS[before:])

    def run(self, task, obs, what):
        planner = {"count": self.counting, "time": self.timed, "plain": self.plain}[what]
        log = self.count_log if what == "count" else self.time_log
        start = log.stat().st_size if log.exists() else 0
        c0, w0 = _cpu(), time.perf_counter()
        sol = planner.solve(task, obstacles=obs, elastic=False, fallback=False)
        cpu, wall = _cpu() - c0, time.perf_counter() - w0
        rec = {"status": sol.status, "success": sol.success, "iterations": sol.iterations, "objective": sol.cost["total"],
               "cpu": cpu, "wall": wall, "solve_wall": sol.solve_time}
        if what == "plain":
            return rec
        with open(log) as fh:
            fh.seek(start)
            text = fh.read()
        m = 0 if obs is None else len(obs)
        stats = planner.solver_for("cold", m).stats()
        if what == "count":
            rec["factorisations"] = sum(int(k) for k in re.findall(r"Number of trial factorizations performed: (\d+)", text))
            rec["solves"] = text.count("Factorization successful")
            rec["directions"] = len(re.findall(r"Number of trial factorizations performed", text))
            return rec
        timers = {k: (float(u) + float(s), float(w)) for k, u, s, w in _TIMER.findall(text)}
        need = ("OverallAlgorithm", "StdAugSystemSolverMultiSolve", "LinearSystemBackSolve", "Function Evaluations")
        missing = [k for k in need if k not in timers]
        if missing:
            raise SystemExit(f"{self.name}: IPOPT's timing statistics lack {missing} in {log}")
        fe = {f: stats.get(f"t_proc_{f}", 0.0) for f in (*FUNCTIONS, "nlp_grad")}
        calls = {f: stats.get(f"n_call_{f}", 0) for f in (*FUNCTIONS, "nlp_grad")}
        overall, functions = timers["OverallAlgorithm"][0], timers["Function Evaluations"][0]
        multisolve, backsolve = timers["StdAugSystemSolverMultiSolve"][0], timers["LinearSystemBackSolve"][0]
        rec.update(functions=fe, calls=calls, factorisation=multisolve - backsolve, backsolve=backsolve,
                   ipopt=overall - functions - multisolve, outside=cpu - overall, ipopt_functions=functions)
        return rec


def _shown(path: str) -> str:
    """A config's path relative to the repository where it lies in it."""
    from _common import ROOT

    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return path


def _tasks(args, cfg):
    import jaxho

    if not args.scenes:
        return [(jaxho.sample_task(args.seed, i, cfg), None, i) for i in range(args.n)]
    seed = cfg.benchmark.scene_seed if args.scene_seed is None else args.scene_seed
    out, i = [], 0
    while len(out) < args.n:
        task, obs = jaxho.sample_scene(seed, i, cfg)
        if len(obs) == args.scenes:
            out.append((task, obs, i))
        i += 1
        if i > 200 * args.n:
            raise SystemExit(f"fewer than {args.n} scenes with {args.scenes} obstacles in the first {i} of stream {seed}")
    return out


def _by_task(recs) -> dict:
    """CPU seconds per iteration of each task (its solves pooled)."""
    out = {}
    for r in recs:
        t, n = out.get(r["index"], (0.0, 0))
        out[r["index"]] = (t + r["cpu"], n + r["iterations"])
    return {i: t / max(n, 1) for i, (t, n) in out.items()}


def _per_it(recs, key):
    return 1e3 * sum(r[key] for r in recs) / max(sum(r["iterations"] for r in recs), 1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=None, help="task stream (default [benchmark] seed, 2026)")
    ap.add_argument("--config", default=None, help="a config file laid over configs/default.toml (the NLP to measure)")
    ap.add_argument("--scenes", type=int, default=0, help="M > 0: scenes with M obstacles in their scene NLP")
    ap.add_argument("--scene-seed", type=int, default=None, help="scene stream (default [benchmark] scene_seed)")
    ap.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS, choices=sorted(VARIANTS), metavar="NAME",
                    help="variants to measure, from " + str(sorted(VARIANTS)).replace("%", "%%") + " (vm always)")
    ap.add_argument("--reps", type=int, default=1, help="solves of each task with the statistics off (vm and compiled)")
    ap.add_argument("--fresh-cache", action="store_true", help="compile into a new cache (measures every compile)")
    ap.add_argument("--name", default=None, help="result file name (default iteration_cost[_scenesM])")
    ap.add_argument("--render", default=None, metavar="JSON", help="only write the tables of an earlier run's JSON again")
    args = ap.parse_args()
    if args.render:
        data = json.loads(Path(args.render).read_text())
        md, _ = render(data, data["records"])
        return write(Path(args.render).stem, md, data)
    import jaxho

    if args.fresh_cache:
        os.environ["JAXHO_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxho-cache-")
    cfg = jaxho.load_config(args.config)
    args.seed = cfg.benchmark.seed if args.seed is None else args.seed
    names = ["vm", *[v for v in args.variants if v != "vm"]]
    if "SPRAL" in names and os.environ.get("OMP_CANCELLATION", "").upper() != "TRUE":
        raise SystemExit("SPRAL needs OMP_CANCELLATION=TRUE (and OMP_PROC_BIND=TRUE) in the environment")
    logs = Path(tempfile.mkdtemp(prefix="iteration-cost-"))
    m = args.scenes
    runners = {}
    for name in names:
        t0 = time.perf_counter()
        runners[name] = Runner(name, cfg, logs, headline=args.reps > 0 and name in ("vm", "compiled"))
        runners[name].prepare(m)
        print(f"{name}: planners ready in {time.perf_counter() - t0:.1f} s "
              f"({', '.join(sorted({b.action for b in runners[name].builds}))})", file=sys.stderr, flush=True)
    items = _tasks(args, cfg)
    recs = {n: {"count": [], "time": [], "plain": []} for n in names}
    for j, (task, obs, index) in enumerate(items):
        order = names if j % 2 == 0 else names[::-1]  # alternate the order: drift spreads over all variants
        for what in ("count", "time", *["plain"] * args.reps):
            for name in order:
                if what == "plain" and runners[name].plain is None:
                    continue
                r = runners[name].run(task, obs, what)
                r["index"] = index
                recs[name][what].append(r)
        vm = recs["vm"]["time"][-1]
        print(f"task {j + 1}/{len(items)} (index {index}): vm {vm['iterations']} it, "
              + ", ".join(f"{n} {recs[n]['time'][-1]['iterations']}" for n in names[1:]), file=sys.stderr, flush=True)

    libs, seen = [], set()
    for name in names:  # every library once (a scene run has two: the obstacle-free NLP's and the scene NLP's)
        if not runners[name].compiled:
            continue
        for b in runners[name].builds:
            if b.path is None or b.path in seen:
                continue
            seen.add(b.path)
            meta = json.loads(b.path.with_suffix(".json").read_text())
            same = [x for r in runners.values() for x in r.builds if x.path == b.path]
            loads = [x.seconds for x in same if x.action == "loaded"]
            here = any(x.action == "compiled" for x in same)
            libs.append([" ".join(meta["flags"]), meta["compile_seconds"], meta.get("compile_cpu_seconds") or "-",
                         "this run" if here else meta["made"],
                         os.path.getsize(b.path) / 1e6, 1e3 * float(np.median(loads)) if loads else float("nan")])
    stream = cfg.benchmark.scene_seed if args.scene_seed is None else args.scene_seed
    nlp = runners["vm"].counting.scene_nlp(m).layout if m else runners["vm"].counting.layout
    info = {"args": vars(args), "names": names, "n": len(items), "scenes": m,
            "what": f"scenes with {m} obstacles (stream {stream})" if m else f"tasks (seed {args.seed})",
            "config": _shown(cfg.source), "nlp": [nlp.n_w, nlp.n_g], "machine": machine(), "casadi": ca.__version__,
            "libraries": libs, "build_time": {n: r.build_time for n, r in runners.items()}, "wall_limit_lifted": True}
    md, agree = render(info, recs)
    write(args.name or ("iteration_cost" + (f"_scenes{m}" if m else "")), md, {**info, "agreement": agree, "records": recs})


def render(info: dict, recs: dict) -> tuple[str, dict]:
    """The tables of one run (its JSON's ``info`` and ``records``) as markdown, and each variant's agreement with vm."""
    names, m, reps = info["names"], info["scenes"], info["args"].get("reps", 1)
    vm_t = recs["vm"]["time"]
    vm_cpu = _per_it(vm_t, "cpu")
    summary, breakdown, agree = [], [], {}
    for name in names:
        t, c = recs[name]["time"], recs[name]["count"]
        same = sum(a["iterations"] == b["iterations"] for a, b in zip(t, vm_t))
        dobj = max(abs(a["objective"] - b["objective"]) / max(abs(b["objective"]), 1e-12) for a, b in zip(t, vm_t))
        its = sum(r["iterations"] for r in t)
        fact = sum(r["factorisations"] for r in c) / max(sum(r["iterations"] for r in c), 1)
        solves = sum(r["solves"] for r in c) / max(sum(r["iterations"] for r in c), 1)
        per_fact = 1e3 * sum(r["factorisation"] for r in t) / max(sum(r["factorisations"] for r in c), 1)
        cpu = _per_it(t, "cpu")
        plain, paired = float("nan"), "-"
        if recs[name]["plain"]:
            plain = _per_it(recs[name]["plain"], "cpu")
            mine, theirs = _by_task(recs[name]["plain"]), _by_task(recs["vm"]["plain"])
            r = np.array([mine[i] / theirs[i] for i in mine])
            paired = f"{plain / _per_it(recs['vm']['plain'], 'cpu'):.3f} ({np.median(r):.3f} [{r.min():.3f}, {r.max():.3f}])"
        agree[name] = {"same_iterations": same, "max_rel_objective_change": dobj,
                       "count_pass_same_iterations": sum(a["iterations"] == b["iterations"] for a, b in zip(c, t))}
        summary.append([name, f"{same}/{len(t)}", f"{dobj:.1e}", sum(r["success"] for r in t), its / len(t), cpu,
                        _per_it(t, "solve_wall"), cpu / vm_cpu, plain, paired, fact, solves, per_fact])
        fe = {f: 1e3 * sum(r["functions"][f] for r in t) / its for f in FUNCTIONS}
        breakdown.append([name, *[fe[f] for f in FUNCTIONS], sum(fe.values()), _per_it(t, "factorisation"),
                          _per_it(t, "backsolve"), _per_it(t, "ipopt"), _per_it(t, "outside"), cpu])
    calls = {f: sum(r["calls"][f] for r in vm_t) / sum(r["iterations"] for r in vm_t) for f in FUNCTIONS}
    per_call = [[name, *[1e6 * sum(r["functions"][f] for r in recs[name]["time"])
                         / max(sum(r["calls"][f] for r in recs[name]["time"]), 1) for f in FUNCTIONS]]
                for name in names if name.startswith(("vm", "compiled"))]
    n_w, n_g = info["nlp"]
    md = [f"# The cost of one IPOPT iteration{f' (scene NLP, {m} obstacles)' if m else ''}\n",
          f"{info['n']} {info['what']}, cold, config {info['config']}; NLP of {n_w} variables and {n_g} constraints; "
          f"one thread; {info['machine']}; CasADi {info['casadi']}. Times are CPU milliseconds per iteration of the "
          "solve with IPOPT's timing statistics on (wall: the solver call's wall clock; plain: CPU with the statistics "
          f"off, {reps} solve(s) of each task; `plain x vm`: its ratio, and the median [min, max] of the tasks' own "
          "ratios). `same it`: tasks whose iterations equal the virtual machine's; `max rel dJ`: the largest relative change "
          "of the optimum's cost against it. Factorisations and solves per iteration are counted in a separate solve "
          "(IPOPT's detailed log). "
          + ("IPOPT's wall-clock limit is lifted.\n" if info.get("wall_limit_lifted") else
             "IPOPT's wall-clock limit was [ipopt] max_wall_time (no solve reached it).\n"),
          markdown_table(["variant", "same it", "max rel dJ", "success", "mean it", "ms/it", "wall ms/it", "x vm",
                          "plain ms/it", "plain x vm", "factorisations/it", "solves/it", "ms/factorisation"], summary),
          "\n## Where an iteration's time goes (CPU ms per iteration)\n",
          markdown_table(["variant", *[f.removeprefix("nlp_") for f in FUNCTIONS], "functions", "factorisations",
                          "solves", "IPOPT", "outside IPOPT", "total"], breakdown),
          "\nCalls per iteration (vm): " + ", ".join(f"{f.removeprefix('nlp_')} {v:.2f}" for f, v in calls.items()) + ".\n",
          "\n## One call of each function (CPU microseconds)\n",
          markdown_table(["variant", *[f.removeprefix("nlp_") for f in FUNCTIONS]], per_call)]
    if info["libraries"]:
        bt = info["build_time"]
        md += ["\n## Compiled libraries\n",
               markdown_table(["flags", "compile wall [s]", "compile CPU [s]", "compiled", "library [MB]", "load [ms]"],
                              [r if len(r) == 6 else [r[0], r[1], "-", *r[2:]] for r in info["libraries"]]),
               f"\nPlanner build time: virtual machine {bt['vm']:.2f} s, compiled (cached) {bt['compiled']:.2f} s."
               if "compiled" in bt else ""]
    return "\n".join(md), agree


if __name__ == "__main__":
    main()
