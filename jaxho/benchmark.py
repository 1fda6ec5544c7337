"""The paper's Table 1: cold and warm-started planning side by side (docs/formulation.md §7).

Each task is solved cold and warm (surrogate prediction -> guess -> IPOPT, same options) in the same
process, one after the other, so both see the same machine state. The warm time includes inference
and guess construction.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .paths import out_directory
from .text import cell

PAPER = {  # Table 1 of the paper
    "cold": {"iter_mean": 230.01, "iter_min": 61, "iter_max": 1409, "cost_time": 279.94, "cost_kappa": 18.01,
             "cost_state": 283.05, "success_rate": 0.96, "time_mean": 4.3815},
    "warm": {"iter_mean": 146.33, "iter_min": 73, "iter_max": 855, "cost_time": 273.64, "cost_kappa": 19.22,
             "cost_state": 290.28, "success_rate": 1.0, "time_mean": 1.4436},
}


@dataclass
class Run:
    task_index: int
    success: bool
    status: str
    iterations: int
    solve_time: float
    init_time: float
    cost_time: float
    cost_kappa: float
    cost_state: float
    cost_total: float
    handover_index: int
    init_source: str
    max_violation: float = float("nan")  # worst RK2 defect, box violation or start/goal error of the solution
    # fidelity (docs/formulation.md §6), m: largest one-step position error per robot, open-loop end errors
    fidelity_uav: float = float("nan")
    fidelity_ugv: float = float("nan")
    open_loop_uav: float = float("nan")
    open_loop_ugv: float = float("nan")
    # m, position RMSE from the solver's start to the solution it reached (NaN for a failed solve or a cold fallback)
    start_uav: float = float("nan")
    start_ugv: float = float("nan")
    # a scene's: its obstacle count, and the plan's worst dense clearance of both robots (m; NaN unless solved)
    obstacles: int = 0
    clearance: float = float("nan")
    # the plan as the tracker flies it without disturbances (jaxho.closed_loop.flown), m: the UAV's distance from the
    # handover point at the plan's handover time and from its goal at the plan's end (NaN unless measured and solved)
    flown_handover: float = float("nan")
    flown_goal: float = float("nan")

    @property
    def total_time(self) -> float:
        return self.solve_time + self.init_time


def violation(sol, cfg) -> float:
    """The largest RK2 defect (with the solution's own inputs), box violation or start/goal error."""
    from .feasibility import check

    if not np.all(np.isfinite(sol.w)):
        return float("nan")
    r = check(sol.task[None], sol.x_uav[None], sol.x_ugv[None], sol.dt[None], sol.u_uav[None], sol.u_ugv[None], cfg=cfg)
    return float(r.worst[0])


def record(i, sol, failed: bool = False, cfg=None, flight: bool = False) -> Run:
    """Task ``i``'s solve ``sol`` as a :class:`Run`; ``failed`` marks a source that could not run (an oracle
    without an optimum); with ``cfg``, its worst :func:`violation` and its fidelity (``sol.fidelity``); with
    ``flight`` too, the plan as the tracker flies it (:func:`jaxho.closed_loop.flown`)."""
    if failed:
        run = Run(i, False, "no cold optimum", 0, sol.solve_time, 0.0, *([float("nan")] * 4), -1, "oracle")
        run.obstacles = len(sol.obstacles) if sol.obstacles is not None else 0
        return run
    run = Run(i, sol.success, sol.status, sol.iterations, sol.solve_time, sol.init_time, sol.cost["time"],
              sol.cost["kappa"], sol.cost["state"], sol.cost["total"], sol.handover_index, sol.init_source,
              violation(sol, cfg) if cfg is not None else float("nan"))
    start = sol.info.get("start_distance")
    if start and sol.success and "+cold" not in sol.init_source:
        run.start_uav, run.start_ugv = start["uav"], start["ugv"]
    if cfg is not None:
        f = sol.fidelity
        run.fidelity_uav, run.fidelity_ugv = f.max_step_uav, f.max_step_ugv
        run.open_loop_uav, run.open_loop_ugv = f.open_loop_uav, f.open_loop_ugv
    if flight and cfg is not None and sol.success:
        from .closed_loop import flown

        f = flown(sol, cfg)
        run.flown_handover, run.flown_goal = f["handover_error"], f["goal_error"]
    if sol.obstacles is not None:
        run.obstacles = len(sol.obstacles)
        if sol.success:
            run.clearance = sol.clearance.worst
    return run


def mean_ci(x, level: float = 0.95, n_boot: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """Mean and a bootstrap percentile confidence interval."""
    x = np.asarray(x, dtype=float)
    if len(x) == 0:
        return float("nan"), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    boots = rng.choice(x, size=(n_boot, len(x)), replace=True).mean(1)
    lo, hi = np.percentile(boots, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return float(x.mean()), float(lo), float(hi)


# ------------------------------------------------------------------ statistics (the benchmarks/ scripts use these too)

def ratio_of_means(a, b) -> float:
    """``mean(a) / mean(b)``: with cold and warm times (or iterations), the speedup of the mean."""
    return float(np.mean(a) / np.mean(b))


def median_of_ratios(a, b) -> float:
    """``median(a_i / b_i)`` over paired entries: the typical per-task speedup."""
    return float(np.median(np.asarray(a, dtype=float) / np.asarray(b, dtype=float)))


def relative_change(new, base) -> np.ndarray:
    """``(new - base) / base`` elementwise."""
    new, base = np.asarray(new, dtype=float), np.asarray(base, dtype=float)
    return (new - base) / base


def paired_difference(x, base) -> dict[str, float]:
    """The paired differences ``d = x - base`` (one entry per task): their mean with its standard error
    ``std(d, ddof=1) / sqrt(n)`` (NaN for one task), and how many tasks have ``d < 0`` and ``d > 0``."""
    d = np.asarray(x, dtype=float) - np.asarray(base, dtype=float)
    se = d.std(ddof=1) / np.sqrt(len(d)) if len(d) > 1 else float("nan")
    return {"mean": float(d.mean()), "se": float(se), "fewer": int(np.sum(d < 0)), "more": int(np.sum(d > 0))}


def both_solved(cold: list[Run], warm: list[Run]) -> list[int]:
    """The positions of the pairs ``(cold[i], warm[i])`` that both succeeded."""
    return [i for i in range(len(cold)) if cold[i].success and warm[i].success]


def median_cost_change(cold: list[Run], warm: list[Run]) -> float:
    """Median relative change of the total cost, warm vs cold, over the tasks both solved (NaN if none)."""
    both = both_solved(cold, warm)
    dc = relative_change([warm[i].cost_total for i in both], [cold[i].cost_total for i in both])
    return float(np.median(dc)) if len(dc) else float("nan")


def same_handover(cold: list[Run], warm: list[Run]) -> float:
    """Share of the tasks both solved whose cold and warm optima hand over at the same node (NaN if none)."""
    both = both_solved(cold, warm)
    return _mean([cold[i].handover_index == warm[i].handover_index for i in both])


def _mean(values) -> float:
    """The mean of ``values``; NaN (no data) for none, without numpy's warning of an empty mean."""
    return float(np.mean(values)) if len(values) else float("nan")


def summary(runs: list[Run]) -> dict[str, Any]:
    """One column of Table 1: iterations (of the solved runs) with their range and the mean's 95 % CI,
    mean costs of the solved runs, success rate, mean total time with its CI, worst violation, and the
    fidelity of the solved runs (median and max of the largest one-step error per robot, median open-loop
    end error; metres), and how many runs it is over (``runs``, ``solved``). NaN (or ``None``) where no run solved."""
    ok = [r for r in runs if r.success]
    it = np.array([r.iterations for r in ok], dtype=float)
    t = np.array([r.total_time for r in runs])
    return {
        "runs": len(runs), "solved": len(ok),
        "iter_mean": _mean(it), "iter_min": int(it.min()) if ok else None, "iter_max": int(it.max()) if ok else None,
        "iter_ci": mean_ci(it)[1:], "cost_time": _mean([r.cost_time for r in ok]),
        "cost_kappa": _mean([r.cost_kappa for r in ok]), "cost_state": _mean([r.cost_state for r in ok]),
        "success_rate": len(ok) / len(runs), "time_mean": _mean(t), "time_ci": mean_ci(t)[1:],
        "max_violation": float(max((r.max_violation for r in ok), default=float("nan"))),
        "clearance_min": float(min((r.clearance for r in ok), default=float("nan"))),
        **fidelity_summary(ok), **start_summary(ok),
    }


def start_summary(runs: list[Run]) -> dict[str, float]:
    """Median and p90 over ``runs`` of each robot's distance from the start to the optimum reached (m; NaN without any)."""
    out = {}
    for robot in ("uav", "ugv"):
        d = np.array([getattr(r, f"start_{robot}") for r in runs], dtype=float)
        d = d[np.isfinite(d)]
        out[f"start_{robot}_median"] = float(np.median(d)) if d.size else float("nan")
        out[f"start_{robot}_p90"] = float(np.percentile(d, 90)) if d.size else float("nan")
        out[f"start_{robot}_n"] = int(d.size)
    return out


def fidelity_summary(runs: list[Run]) -> dict[str, float]:
    """Median and max over ``runs`` of each robot's largest one-step position error, and the median
    open-loop end errors (m; NaN without runs or without recorded fidelity), over ``fidelity_{robot}_n`` runs."""
    out = {}
    for robot in ("uav", "ugv"):
        step = np.array([getattr(r, f"fidelity_{robot}") for r in runs], dtype=float)
        end = np.array([getattr(r, f"open_loop_{robot}") for r in runs], dtype=float)
        some = len(step) and not np.all(np.isnan(step))
        out[f"fidelity_{robot}_n"] = int(np.sum(~np.isnan(step)))
        out[f"fidelity_{robot}_median"] = float(np.nanmedian(step)) if some else float("nan")
        out[f"fidelity_{robot}_max"] = float(np.nanmax(step)) if some else float("nan")
        out[f"open_loop_{robot}_median"] = float(np.nanmedian(end)) if some else float("nan")
    for key in ("flown_handover", "flown_goal"):
        v = np.array([getattr(r, key) for r in runs], dtype=float)
        v = v[np.isfinite(v)]
        out[f"{key}_median"] = float(np.median(v)) if v.size else float("nan")
    return out


def sources(surrogate, nearest=None, oracle: bool = True) -> list[tuple[str, Any, str]]:
    """The warm-start sources a benchmark compares: ``(label, init, preset)``, ``init`` being an object
    for ``planner.solve(init=...)`` or ``"oracle"``/``"oracle+duals"`` (the task's cold solution);
    ``preset`` is ``"cold"`` (the cold options), ``"primal"`` (``warm.preset``) or ``"dual"``
    (``warm.dual_preset``). The first is the paper's comparison (Table 1)."""
    out = [(PAPER_ROW, surrogate, "cold"), (WARM_ROW, surrogate, "primal")]
    if nearest is not None:
        from .retrieval import WithMultipliers

        out += [("nearest", nearest.primal_only(), "primal"), ("nearest + duals", nearest, "dual"),
                ("lstm + nearest's duals", WithMultipliers(surrogate, nearest), "dual")]
    if oracle:  # the exact cold optimum: under the cold options it bounds what any primal guess gets there
        out += [("oracle, cold options (paper)", "oracle", "cold"), ("oracle", "oracle", "primal"),
                ("oracle + duals", "oracle+duals", "dual")]
    return out


def _oracle(init, cold):
    """A source's start for one task: ``init`` itself, or for ``"oracle"``/``"oracle+duals"`` the task's cold
    solution ``cold`` as a guess (``None`` where it failed: no oracle without a cold optimum)."""
    if not isinstance(init, str):
        return init
    return cold.as_guess(with_duals=init == "oracle+duals") if cold.success else None


class _Arm:
    """One formulation of a benchmark: its planner, its sources (:func:`sources`) and the runs so far."""

    def __init__(self, cfg, surrogate, nearest, oracle: bool, tasks: np.ndarray, flight: bool):
        from .planner import HandoverPlanner

        self.cfg, self.flight = cfg, flight
        self.planner = HandoverPlanner(cfg)
        self.srcs = sources(surrogate, nearest, oracle)
        self.presets = {"cold": "cold", "primal": cfg.warm.preset, "dual": cfg.warm.dual_preset}
        surrogate.predict(tasks[:1])  # compile inference once, outside the timings
        for _, init, _ in self.srcs:
            if not isinstance(init, str):
                self.planner.guess(tasks[0], init)
        self.variants: dict[str, list[Run]] = {"cold": [], **{label: [] for label, _, _ in self.srcs}}
        self.solutions: list = []

    def solve(self, i: int, task: np.ndarray):
        """Task ``i`` cold, then from every source; the cold solution and the first source's."""
        c = self.planner.solve(task)
        self.variants["cold"].append(record(i, c, cfg=self.cfg, flight=self.flight))
        first = None
        for label, init, which in self.srcs:
            init = _oracle(init, c)
            if init is None:  # no oracle without a cold optimum
                self.variants[label].append(record(i, c, failed=True))
                continue
            w = self.planner.solve(task, init=init, preset=self.presets[which])
            self.variants[label].append(record(i, w, cfg=self.cfg, flight=self.flight and label in (PAPER_ROW, WARM_ROW)))
            first = w if first is None else first
        self.solutions.append((c, first))
        return c, first

    def result(self, n: int, seed: int, tasks: np.ndarray) -> dict[str, Any]:
        variants = self.variants
        cold, warm = variants["cold"], variants[self.srcs[0][0]]
        return {"n": n, "seed": seed, "tasks": tasks, "cold": cold, "warm": warm, "solutions": self.solutions,
                "variants": variants, "presets": self.presets,
                "source_presets": {label: which for label, _, which in self.srcs}, "table": table(cold, warm),
                "sources": {label: table(cold, runs) for label, runs in variants.items() if label != "cold"}}


def run_benchmark(n: int, seed: int, surrogate, cfg=None, progress: bool = True, nearest=None,
                  oracle: bool = False, tasks=None, beside=None) -> dict[str, Any]:
    """Solve ``n`` tasks of stream ``seed`` (or the given ``tasks``) cold and from every warm-start
    source of :func:`sources`, interleaved task by task; returns runs and the tables.

    ``res["cold"]``/``res["warm"]`` are Table 1's columns (the surrogate with the cold options);
    ``res["variants"]`` maps every source's label to its runs. ``beside = (label, cfg, surrogate)``: another
    formulation measured on the same tasks, interleaved with this one task by task (its cold solve and its
    surrogate's two rows), in ``res["beside"] = (label, result)``; then every solved plan of the cold start and the
    surrogate is also flown by the tracker (:attr:`Run.flown_handover`, :attr:`Run.flown_goal`), outside the timings.
    """
    from .config import load_config
    from .tasks import sample_tasks

    cfg = cfg or load_config()
    tasks = sample_tasks(n, seed, cfg) if tasks is None else np.asarray(tasks)
    n = len(tasks)
    flight = beside is not None
    main = _Arm(cfg, surrogate, nearest, oracle, tasks, flight)
    other = None if beside is None else _Arm(beside[1], beside[2], None, False, tasks, flight)
    it = range(n)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"benchmark: cold and {len(main.srcs)} warm starts" + (f", {beside[0]} beside" if beside else ""),
                  unit="task")
    for i in it:
        c, _ = main.solve(i, tasks[i])
        if other is not None:
            other.solve(i, tasks[i])
        if progress:
            w = main.variants[main.srcs[0][0]][-1]
            it.set_postfix_str(f"cold {c.iterations} it {c.solve_time:.2f}s | warm {w.iterations} it {w.total_time:.2f}s")
    res = main.result(n, seed, tasks)
    if other is not None:
        res["beside"] = (beside[0], other.result(n, seed, tasks))
    return res


def table(cold: list[Run], warm: list[Run]) -> dict[str, Any]:
    """Table 1 of paired runs (``cold[i]``, ``warm[i]`` on task ``i``): each column's :func:`summary` and the
    comparisons (speedups of the total times, cost change, same handover, cold fallbacks, inference time)."""
    ct = np.array([r.total_time for r in cold])
    wt = np.array([r.total_time for r in warm])
    return {"cold": summary(cold), "warm": summary(warm), "speedup_ratio_of_means": ratio_of_means(ct, wt),
            "speedup_median_of_ratios": median_of_ratios(ct, wt),
            "median_cost_change": median_cost_change(cold, warm),
            "same_handover": same_handover(cold, warm),
            "fallbacks": int(sum("+cold" in r.init_source for r in warm)),
            "mean_init_time": float(np.mean([r.init_time for r in warm]))}


def markdown(res: dict[str, Any], machine: str = "") -> str:
    """Table 1 and its notes. A figure without data (no run of a column solved, one run for a CI) is a dash,
    never nan; the median of one task's ratio is not given (it is the ratio of means)."""
    T = res["table"]
    C, W, Pc, Pw = T["cold"], T["warm"], PAPER["cold"], PAPER["warm"]

    def f(v, d=2):
        return "-" if v is None else (cell(v, f".{d}f") if isinstance(v, float) else str(v))

    lines = ["# Table 1: planning with and without learning-based warm starts\n",
             f"{res['n']} tasks (seed {res['seed']}, disjoint from the training data), cold and warm interleaved "
             f"in one process, one thread, the same IPOPT options{'; ' + machine if machine else ''}.\n",
             "| metric | cold (jaxho) | warm (jaxho) | cold (paper) | warm (paper) |", "|---|---|---|---|---|"]
    for label, key, d in (("average iterations", "iter_mean", 2), ("minimum iterations", "iter_min", 0),
                          ("maximum iterations", "iter_max", 0), ("average time cost (sum w1 dt)", "cost_time", 2),
                          ("average kappa cost", "cost_kappa", 2), ("average state cost", "cost_state", 2)):
        lines.append(f"| {label} | {f(C[key], d)} | {f(W[key], d)} | {f(Pc[key], d)} | {f(Pw[key], d)} |")
    lines.append(f"| success rate | {100 * C['success_rate']:.1f} % | {100 * W['success_rate']:.1f} % | "
                 f"{100 * Pc['success_rate']:.1f} % | {100 * Pw['success_rate']:.1f} % |")
    lines.append(f"| average computation time [s] | {C['time_mean']:.4f} | {W['time_mean']:.4f} | "
                 f"{Pc['time_mean']:.4f} | {Pw['time_mean']:.4f} |")
    lines += ["", f"- speedup (ratio of mean times, warm including inference): **{T['speedup_ratio_of_means']:.2f}x** "
              f"(paper 3.04x)" + (f"; median of per-task ratios {T['speedup_median_of_ratios']:.2f}x" if res["n"] > 1 else ""),
              f"- 95 % CI of the mean iterations: cold {_ci(C, 'iter', 1)}, warm {_ci(W, 'iter', 1)}; of the mean time: "
              f"cold {_ci(C, 'time', 3, ' s')}, warm {_ci(W, 'time', 3, ' s')}",
              f"- median cost change warm vs cold: {_pct(T['median_cost_change'], '+.2f')}; same handover index on "
              f"{_pct(T['same_handover'], '.0f')} of the tasks; mean inference + guess time {1e3 * T['mean_init_time']:.1f} ms; "
              f"cold fallbacks {T['fallbacks']}",
              f"- worst RK2 defect, box violation or start/goal error of a solved run: cold {cell(C['max_violation'], '.1e')}, "
              f"warm {cell(W['max_violation'], '.1e')}",
              f"- fidelity (docs/formulation.md §6), largest one-step UAV position error against the continuous "
              f"dynamics, median / max: cold {_fid_pair(C, ' cm')}, warm {_fid_pair(W, ' cm')}; median open-loop end error "
              f"cold {_cm(C['open_loop_uav_median'], ' cm')}, warm {_cm(W['open_loop_uav_median'], ' cm')}"]
    if len(res.get("sources", {})) > 1:
        lines += ["", sources_markdown(res)]
    return "\n".join(lines)


#: the surrogate's two rows of :func:`sources`: the paper's options and the warm preset's
PAPER_ROW, WARM_ROW = "lstm, cold options (paper)", "lstm"


def headline_markdown(res: dict[str, Any], own: str, machine: str = "") -> str:
    """The README's Table 1: the paper's columns, this formulation's (``own``) and the one measured beside it
    (``res["beside"]``) on the same tasks, cold and warm, in iterations, time, success, speedup and the plans'
    faithfulness; and the speedup of this formulation's warm solve over the other's cold solve."""
    label, other = res["beside"]
    P = PAPER
    cols = [("paper: cold", P["cold"], None), ("paper: warm", P["warm"], None)]
    for name, r in ((own, res), (label, other)):
        cols += [(f"{name}: cold", r["table"]["cold"], None),
                 (f"{name}: warm, the paper's options", r["sources"][PAPER_ROW]["warm"], r["sources"][PAPER_ROW]),
                 (f"{name}: warm (`{r['presets']['primal']}`)", r["sources"][WARM_ROW]["warm"], r["sources"][WARM_ROW])]

    def cell(S, T, key):
        if key == "speedup":
            return "-" if T is None else f"**{T['speedup_ratio_of_means']:.2f}x**"
        if key == "cost":
            return "-" if T is None else f"{100 * T['median_cost_change']:+.2f} %"
        if key == "success_rate":
            return f"{100 * S[key]:.0f} %"
        v = S.get(key, float("nan"))
        if key in ("iter_mean", "time_mean"):
            return f"{v:.1f}" if key == "iter_mean" else f"{v:.3f}"
        return "-" if v != v else f"{100 * v:.1f}"

    rows = [("average iterations", "iter_mean"), ("average computation time [s]", "time_mean"),
            ("success rate", "success_rate"), ("speedup over its own cold solve (ratio of mean times)", "speedup"),
            ("median cost change against its own cold solve", "cost"),
            ("largest one-step UAV position error, median [cm]", "fidelity_uav_median"),
            ("inputs flown open loop: UAV end error, median [cm]", "open_loop_uav_median"),
            ("tracked flight: handover error, median [cm]", "flown_handover_median"),
            ("tracked flight: goal error, median [cm]", "flown_goal_median")]
    lines = [f"## Table 1 ({own} beside {label})\n",
             f"{res['n']} tasks (seed {res['seed']}, unseen in training), both formulations on the same tasks, every "
             "solve of a task one after the other in one process, one thread; warm times include inference and the "
             f"guess{'; ' + machine if machine else ''}. Faithfulness: against the continuous dynamics (RK4 of the plan's "
             "held inputs, docs/formulation.md §6) "
             "and as the tracker flies the plan without disturbances (jaxho.closed_loop.flown).\n",
             "| metric | " + " | ".join(c[0] for c in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for name, key in rows:
        lines.append(f"| {name} | " + " | ".join(cell(S, T, key) for _, S, T in cols) + " |")
    mine = np.array([r.total_time for r in res["variants"][WARM_ROW]])
    theirs = np.array([r.total_time for r in other["variants"]["cold"]])
    mine_cold = np.array([r.total_time for r in res["variants"]["cold"]])
    lines += ["", f"- **{own} warm (`{res['presets']['primal']}`) over {label} cold: {ratio_of_means(theirs, mine):.2f}x** "
              f"(ratio of mean times; median of per-task ratios {median_of_ratios(theirs, mine):.2f}x); {own} cold over "
              f"{label} cold: {ratio_of_means(theirs, mine_cold):.2f}x"]
    return "\n".join(lines)


def sources_markdown(res: dict[str, Any]) -> str:
    """Every warm-start source against cold on the same tasks."""
    pre = res.get("presets", {})
    lines = ["## Warm-start sources (issue 6)\n",
             f"IPOPT options: `cold` = the cold start's, primal guesses `{pre.get('primal')}`, guesses with "
             f"multipliers `{pre.get('dual')}` (configs/default.toml [warm.presets]). Times include inference and "
             "guess construction; a failed warm solve is retried cold (counted in its time).\n",
             "| start | options | success | cold fallbacks | mean iterations | mean time [s] | speedup (ratio of means) "
             "| median per-task speedup | median cost change | same handover | worst violation "
             "| UAV one-step error median / max [cm] | UAV open-loop end median [cm] "
             "| start to optimum, UAV median / p90 [m] | UGV median [m] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    C = res["table"]["cold"]
    lines.append(f"| cold | cold | {100 * C['success_rate']:.0f} % | - | {cell(C['iter_mean'], '.1f')} | {C['time_mean']:.3f} "
                 f"| 1.00x | 1.00x | - | - | {cell(C['max_violation'], '.1e')} | {_fid(C)} | {_start(C)} |")
    for label, T in res["sources"].items():
        W = T["warm"]
        which = res["source_presets"][label]
        lines.append(f"| {label} | {pre.get(which, which)} | {100 * W['success_rate']:.0f} % | {T['fallbacks']} | "
                     f"{cell(W['iter_mean'], '.1f')} | {W['time_mean']:.3f} | **{T['speedup_ratio_of_means']:.2f}x** | "
                     f"{T['speedup_median_of_ratios']:.2f}x | {_pct(T['median_cost_change'], '+.2f')} | "
                     f"{_pct(T['same_handover'], '.0f')} | {cell(W['max_violation'], '.1e')} | {_fid(W)} | {_start(W)} |")
    return "\n".join(lines)


# the tables' figures: "-" where there are no data (NaN), one run's value alone where a cell gives two statistics

def _cm(v: float, unit: str = "") -> str:
    return "-" if v != v else f"{100 * v:.1f}{unit}"


def _pct(v: float, spec: str) -> str:
    """A share or relative change ``v`` in per cent; ``-`` for NaN (no task to take it over)."""
    return "-" if v != v else f"{100 * v:{spec}} %"


def _ci(S: dict[str, Any], key: str, digits: int, unit: str = "") -> str:
    """A :func:`summary`'s 95 % CI of ``key`` (``iter``: over the solved runs, ``time``: over all) as ``[lo, hi]``;
    ``-`` over fewer than two runs (one run has no interval)."""
    n = S.get("solved" if key == "iter" else "runs", 2)
    lo, hi = S[f"{key}_ci"]
    return f"[{lo:.{digits}f}, {hi:.{digits}f}]{unit}" if n > 1 else "-"


def _pair(S: dict[str, Any], first: str, second: str, n: str, fmt) -> str:
    """Two statistics of a :func:`summary` as ``"first / second"`` (``fmt`` writes each); over one run that run's
    value alone, over none ``-``."""
    k = S.get(n, 2)
    v = S.get(first, float("nan"))
    if not k or v != v:
        return "-"
    return fmt(v) if k == 1 else f"{fmt(v)} / {fmt(S.get(second, float('nan')))}"


def _fid_pair(S: dict[str, Any], unit: str = "") -> str:
    """The largest one-step UAV error's median / max (cm), as :func:`_pair` writes them."""
    out = _pair(S, "fidelity_uav_median", "fidelity_uav_max", "fidelity_uav_n", _cm)
    return out if out == "-" else out + unit


def _fid(S: dict[str, Any]) -> str:
    """A :func:`summary`'s UAV fidelity as two table cells."""
    return f"{_fid_pair(S)} | {_cm(S.get('open_loop_uav_median', float('nan')))}"


def _start(S: dict[str, Any]) -> str:
    """A :func:`summary`'s start-to-optimum distances as two table cells."""
    def m(v):
        return "-" if v != v else f"{v:.3f}"

    return (f"{_pair(S, 'start_uav_median', 'start_uav_p90', 'start_uav_n', m)} | "
            f"{m(S.get('start_ugv_median', float('nan')))}")


def _data(res: dict[str, Any]) -> dict[str, Any]:
    data = {k: v for k, v in res.items() if k not in ("tasks", "cold", "warm", "solutions", "variants", "beside")}
    data["cold_runs"] = [asdict(r) for r in res["cold"]]
    data["warm_runs"] = [asdict(r) for r in res["warm"]]
    data["runs"] = {label: [asdict(r) for r in runs] for label, runs in res.get("variants", {}).items()}
    return data


def save(res: dict[str, Any], out_dir: str | Path, name: str = "table1", machine: str = "", own: str = "default") -> Path:
    """The Table as ``NAME.md`` and ``NAME.json``; with ``res["beside"]``, the side-by-side Table
    (:func:`headline_markdown`, ``own`` naming this formulation) first and the other formulation's sources after."""
    md = markdown(res, machine)
    data = _data(res)
    if res.get("beside"):
        label, other = res["beside"]
        md = (headline_markdown(res, own, machine) + "\n\n" + md + "\n\n" +
              sources_markdown(other).replace("## Warm-start sources (issue 6)", f"## {label}: its warm-start sources"))
        data["beside"] = {"label": label, **_data(other)}
    return _write(out_dir, name, md, data)


def _write(out_dir: str | Path, name: str, md: str, data: dict[str, Any]) -> Path:
    """A Table as ``out_dir/NAME.md`` and ``NAME.json`` (the folder made if missing; a file there is refused)."""
    out = Path(out_dir)
    out_directory(out, "directory for the tables")
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.md").write_text(md + "\n")
    (out / f"{name}.json").write_text(json.dumps(data, indent=1, default=float) + "\n")
    return out / f"{name}.md"


# ------------------------------------------------------------------ scenes (docs/formulation.md §2.1)

def scene_sources(scenes_model, free_model, nearest=None, oracle: bool = False) -> list[tuple[str, Any, str]]:
    """The warm starts of the scenes Table: ``(label, init, preset)`` as :func:`sources` gives them (no scenes
    model's rows without one, ``scenes_model = None``: a formulation that ships none); with ``oracle`` the
    scene's own cold optimum (primal only) under both options: the bound of a primal guess."""
    out = [("scenes model", scenes_model, "primal"), ("scenes model, cold options", scenes_model, "cold")] if scenes_model else []
    out.append(("obstacle-free model", free_model, "primal"))
    if nearest is not None:
        out.append(("nearest scene", nearest.primal_only(), "primal"))
    if oracle:
        out += [("oracle", "oracle", "primal"), ("oracle, cold options", "oracle", "cold")]
    return out


def run_scene_benchmark(indices, seed: int, scenes_model, free_model, cfg=None, nearest=None,
                        progress: bool = True, oracle: bool = False, scene_cfg=None) -> dict[str, Any]:
    """Scenes ``indices`` of stream ``seed`` (:func:`jaxho.sample_scene`, drawn before any timing) solved
    cold and from every source of :func:`scene_sources`, interleaved scene by scene in one process; the
    result has :func:`run_benchmark`'s keys and ``obstacles`` (one ``(m, 5)`` array per scene).

    ``scene_cfg``: the config whose planner draws the scenes (a scene's first obstacle is placed on that planner's
    obstacle-free plan), so that two formulations are measured on the same scenes; default ``cfg``."""
    from .config import load_config
    from .planner import HandoverPlanner
    from .scenes import sample_scene

    cfg = cfg or load_config()
    planner = HandoverPlanner(cfg)
    indices = list(indices)
    drawer = planner if scene_cfg is None else HandoverPlanner(scene_cfg)
    scenes = [sample_scene(seed, i, drawer.cfg, drawer) for i in indices]
    tasks = np.stack([t for t, _ in scenes])
    srcs = scene_sources(scenes_model, free_model, nearest, oracle)
    presets = {"cold": "cold", "primal": cfg.warm.preset, "dual": cfg.warm.dual_preset}
    for m in sorted({len(o) for _, o in scenes}):  # the scene NLPs and solvers used, built outside the timings
        for which in {"cold", *(w for _, _, w in srcs)}:
            planner.solver_for(presets[which], m)
    for _, init, _ in srcs:  # inference compiled outside the timings
        if not isinstance(init, str):
            planner.guess(tasks[0], init, scenes[0][1])
    variants: dict[str, list[Run]] = {"cold": [], **{label: [] for label, _, _ in srcs}}
    solutions = []
    it = zip(indices, scenes)
    if progress:
        from tqdm import tqdm

        it = tqdm(list(it), desc=f"scenes: cold and {len(srcs)} warm starts", unit="scene")
    for i, (task, obs) in it:
        c = planner.solve(task, obstacles=obs)
        variants["cold"].append(record(i, c, cfg=cfg))
        first = None
        for label, init, which in srcs:
            init = _oracle(init, c)
            if init is None:  # no oracle without a cold optimum
                variants[label].append(record(i, c, failed=True))
                continue
            w = planner.solve(task, init=init, preset=presets[which], obstacles=obs)
            variants[label].append(record(i, w, cfg=cfg))
            first = w if first is None else first
        solutions.append((c, first))
        if progress:
            w = variants[srcs[0][0]][-1]
            it.set_postfix_str(f"cold {c.iterations} it {c.solve_time:.2f}s | warm {w.iterations} it {w.total_time:.2f}s")
    cold, warm = variants["cold"], variants[srcs[0][0]]
    return {"n": len(indices), "seed": seed, "indices": indices, "tasks": tasks, "obstacles": [o for _, o in scenes],
            "cold": cold, "warm": warm, "solutions": solutions, "variants": variants, "presets": presets,
            "source_presets": {label: which for label, _, which in srcs}, "table": table(cold, warm),
            "sources": {label: table(cold, runs) for label, runs in variants.items() if label != "cold"}}


def merge_scene_results(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """One result of several :func:`run_scene_benchmark` runs over disjoint scenes (e.g. one per core)."""
    first = parts[0]
    variants = {label: [r for p in parts for r in p["variants"][label]] for label in first["variants"]}
    labels = [label for label in variants if label != "cold"]
    cold, warm = variants["cold"], variants[labels[0]]
    return {**first, "n": sum(p["n"] for p in parts), "indices": [i for p in parts for i in p["indices"]],
            "tasks": np.concatenate([p["tasks"] for p in parts]), "obstacles": [o for p in parts for o in p["obstacles"]],
            "cold": cold, "warm": warm, "solutions": [s for p in parts for s in p["solutions"]], "variants": variants,
            "table": table(cold, warm), "sources": {label: table(cold, variants[label]) for label in labels}}


def scene_markdown(res: dict[str, Any], machine: str = "") -> str:
    """The scenes Table: every start against cold on the same scenes, with the plans' dense clearance."""
    pre = res["presets"]
    lines = ["# Table 1 for scenes with obstacles\n",
             f"{res['n']} scenes of seed {res['seed']} (`jaxho.sample_scene`, 1 to 4 obstacles, some moving), unseen in "
             f"training; cold and every warm start interleaved scene by scene in one process per core, one thread each"
             f"{'; ' + machine if machine else ''}. Times include inference and guess construction; a failed warm "
             "solve is retried cold (counted in its time and iterations).\n",
             "| start | options | success | cold fallbacks | mean iterations | mean time [s] | speedup (ratio of means) "
             "| median per-task speedup | median cost change | worst dense clearance [m] | worst violation |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    C = res["table"]["cold"]
    lines.append(f"| cold | cold | {100 * C['success_rate']:.0f} % | - | {cell(C['iter_mean'], '.1f')} | {C['time_mean']:.3f} "
                 f"| 1.00x | 1.00x | - | {cell(C['clearance_min'], '+.3f')} | {cell(C['max_violation'], '.1e')} |")
    for label, T in res["sources"].items():
        W = T["warm"]
        which = res["source_presets"][label]
        lines.append(f"| {label} | {pre.get(which, which)} | {100 * W['success_rate']:.0f} % | {T['fallbacks']} | "
                     f"{cell(W['iter_mean'], '.1f')} | {W['time_mean']:.3f} | **{T['speedup_ratio_of_means']:.2f}x** | "
                     f"{T['speedup_median_of_ratios']:.2f}x | {_pct(T['median_cost_change'], '+.2f')} | "
                     f"{cell(W['clearance_min'], '+.3f')} | {cell(W['max_violation'], '.1e')} |")
    cold = res["variants"]["cold"]
    by_m = {}
    for r in cold:
        by_m.setdefault(r.obstacles, []).append(r)
    lines += ["", "| obstacles | scenes | cold success | cold mean iterations | "
              + " | ".join(f"{label} success" for label in res["sources"]) + " |",
              "|---" * (4 + len(res["sources"])) + "|"]
    for m in sorted(by_m):
        pos = [k for k, r in enumerate(cold) if r.obstacles == m]
        cells = [f"{100 * np.mean([res['variants'][label][k].success for k in pos]):.0f} %" for label in res["sources"]]
        lines.append(f"| {m} | {len(pos)} | {100 * np.mean([cold[k].success for k in pos]):.0f} % | "
                     f"{np.mean([cold[k].iterations for k in pos]):.1f} | " + " | ".join(cells) + " |")
    failed = [(res["indices"][k], r.status) for k, r in enumerate(cold) if not r.success]
    lines += ["", f"- cold failures (scene, status): {failed or 'none'}"]
    return "\n".join(lines)


def beside_markdown(res: dict[str, Any], other: dict[str, Any], names: tuple[str, str]) -> str:
    """Two formulations' scene Tables on the same scenes (``res`` and ``other``, named ``names``): each start's
    success, mean time and speedup against its own formulation's cold solve, and the other's full Table."""
    if [np.asarray(t).tolist() for t in res["tasks"]] != [np.asarray(t).tolist() for t in other["tasks"]]:
        raise ValueError("the two Tables were measured on different scenes")
    a, b = names
    lines = [f"## {a} and {b} side by side\n",
             f"The same {res['n']} scenes; each formulation's starts against its own cold solve.\n",
             f"| start | {a} success | {a} mean time [s] | {a} speedup | {b} success | {b} mean time [s] | {b} speedup |",
             "|---|---|---|---|---|---|---|"]
    for label in ["cold", *res["sources"], *(x for x in other["sources"] if x not in res["sources"])]:
        cells = []
        for r in (res, other):
            if label == "cold":
                C = r["table"]["cold"]
                cells.append(f"{100 * C['success_rate']:.0f} % | {C['time_mean']:.3f} | 1.00x")
            elif label in r["sources"]:
                T = r["sources"][label]
                cells.append(f"{100 * T['warm']['success_rate']:.0f} % | {T['warm']['time_mean']:.3f} | "
                             f"**{T['speedup_ratio_of_means']:.2f}x**")
            else:
                cells.append("- | - | -")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    body = scene_markdown(other).replace("# Table 1 for scenes with obstacles", f"## {b}: its Table")
    return "\n".join(lines) + "\n\n" + body


def _scene_data(res: dict[str, Any]) -> dict[str, Any]:
    data = {k: v for k, v in res.items() if k not in ("tasks", "cold", "warm", "solutions", "variants", "obstacles", "beside")}
    data["obstacles"] = [np.asarray(o).tolist() for o in res["obstacles"]]
    data["runs"] = {label: [asdict(r) for r in runs] for label, runs in res["variants"].items()}
    return data


def save_scenes(res: dict[str, Any], out_dir: str | Path, name: str = "table1_scenes", machine: str = "") -> Path:
    """The scenes Table as ``NAME.md`` and ``NAME.json``; with ``res["beside"] = (label, other, own label)`` the
    other formulation's Table on the same scenes beside it (:func:`beside_markdown`)."""
    md = scene_markdown(res, machine)
    data = _scene_data(res)
    if res.get("beside"):
        label, other, own = res["beside"]
        md += "\n\n" + beside_markdown(res, other, (own, label))
        data["beside"] = {"label": label, "own": own, **_scene_data(other)}
    return _write(out_dir, name, md, data)
