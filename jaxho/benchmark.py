"""The paper's Table 1: cold and warm-started planning side by side (SPEC section 7).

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


def _run(i, sol, failed: bool = False, cfg=None) -> Run:
    """One solve's record; ``failed`` marks a source that could not run (an oracle without an optimum)."""
    if failed:
        return Run(i, False, "no cold optimum", 0, sol.solve_time, 0.0, *([float("nan")] * 4), -1, "oracle")
    return Run(i, sol.success, sol.status, sol.iterations, sol.solve_time, sol.init_time, sol.cost["time"],
               sol.cost["kappa"], sol.cost["state"], sol.cost["total"], sol.handover_index, sol.init_source,
               violation(sol, cfg) if cfg is not None else float("nan"))


def mean_ci(x, level: float = 0.95, n_boot: int = 2000, seed: int = 0) -> tuple[float, float, float]:
    """Mean and a bootstrap percentile confidence interval."""
    x = np.asarray(x, dtype=float)
    if len(x) == 0:
        return float("nan"), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    boots = rng.choice(x, size=(n_boot, len(x)), replace=True).mean(1)
    lo, hi = np.percentile(boots, [100 * (1 - level) / 2, 100 * (1 + level) / 2])
    return float(x.mean()), float(lo), float(hi)


def sources(surrogate, nearest=None, oracle: bool = True) -> list[tuple[str, Any, str]]:
    """The warm-start sources a benchmark compares: ``(label, init, preset)``, ``init`` being an object
    for ``planner.solve(init=...)`` or ``"oracle"``/``"oracle+duals"`` (the task's cold solution);
    ``preset`` is ``"cold"`` (the cold options), ``"primal"`` (``warm.preset``) or ``"dual"``
    (``warm.dual_preset``). The first is the paper's comparison (Table 1)."""
    out = [("lstm, cold options (paper)", surrogate, "cold"), ("lstm", surrogate, "primal")]
    if nearest is not None:
        out += [("nearest", nearest.primal_only(), "primal"), ("nearest + duals", nearest, "dual")]
    if oracle:  # the exact cold optimum: under the cold options it bounds what any primal guess gets there
        out += [("oracle, cold options (paper)", "oracle", "cold"), ("oracle", "oracle", "primal"),
                ("oracle + duals", "oracle+duals", "dual")]
    return out


def run_benchmark(n: int, seed: int, surrogate, cfg=None, progress: bool = True, nearest=None,
                  oracle: bool = False, tasks=None) -> dict[str, Any]:
    """Solve ``n`` tasks of stream ``seed`` (or the given ``tasks``) cold and from every warm-start
    source of :func:`sources`, interleaved task by task; returns runs and the tables.

    ``res["cold"]``/``res["warm"]`` are Table 1's columns (the surrogate with the cold options);
    ``res["variants"]`` maps every source's label to its runs.
    """
    from .config import load_config
    from .planner import HandoverPlanner
    from .tasks import sample_tasks

    cfg = cfg or load_config()
    planner = HandoverPlanner(cfg)
    tasks = sample_tasks(n, seed, cfg) if tasks is None else np.asarray(tasks)
    n = len(tasks)
    srcs = sources(surrogate, nearest, oracle)
    presets = {"cold": "cold", "primal": cfg.warm.preset, "dual": cfg.warm.dual_preset}
    surrogate.predict(tasks[:1])  # compile inference once, outside the timings
    for _, init, _ in srcs:
        if not isinstance(init, str):
            planner.guess(tasks[0], init)
    variants: dict[str, list[Run]] = {"cold": [], **{label: [] for label, _, _ in srcs}}
    solutions = []
    it = range(n)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"benchmark: cold and {len(srcs)} warm starts", unit="task")
    for i in it:
        c = planner.solve(tasks[i])
        variants["cold"].append(_run(i, c, cfg=cfg))
        first = None
        for label, init, which in srcs:
            if isinstance(init, str):
                init = c.as_guess(with_duals=init == "oracle+duals") if c.success else None
                if init is None:  # no oracle without a cold optimum
                    variants[label].append(_run(i, c, failed=True))
                    continue
            w = planner.solve(tasks[i], init=init, preset=presets[which])
            variants[label].append(_run(i, w, cfg=cfg))
            first = w if first is None else first
        solutions.append((c, first))
        if progress:
            w = variants[srcs[0][0]][-1]
            it.set_postfix_str(f"cold {c.iterations} it {c.solve_time:.2f}s | warm {w.iterations} it {w.total_time:.2f}s")
    cold, warm = variants["cold"], variants[srcs[0][0]]
    return {"n": n, "seed": seed, "tasks": tasks, "cold": cold, "warm": warm, "solutions": solutions,
            "variants": variants, "presets": presets, "source_presets": {label: which for label, _, which in srcs},
            "table": table(cold, warm),
            "sources": {label: table(cold, runs) for label, runs in variants.items() if label != "cold"}}


def table(cold: list[Run], warm: list[Run]) -> dict[str, Any]:
    def rows(runs):
        ok = [r for r in runs if r.success]
        it = np.array([r.iterations for r in ok]) if ok else np.array([np.nan])
        t = np.array([r.total_time for r in runs])
        return {
            "iter_mean": float(it.mean()), "iter_min": int(it.min()) if ok else None, "iter_max": int(it.max()) if ok else None,
            "iter_ci": mean_ci(it)[1:], "cost_time": float(np.mean([r.cost_time for r in ok])),
            "cost_kappa": float(np.mean([r.cost_kappa for r in ok])), "cost_state": float(np.mean([r.cost_state for r in ok])),
            "success_rate": len(ok) / len(runs), "time_mean": float(t.mean()), "time_ci": mean_ci(t)[1:],
            "max_violation": float(max((r.max_violation for r in ok), default=float("nan"))),
        }

    C, W = rows(cold), rows(warm)
    ct = np.array([r.total_time for r in cold])
    wt = np.array([r.total_time for r in warm])
    both = [i for i in range(len(cold)) if cold[i].success and warm[i].success]
    dc = np.array([(warm[i].cost_total - cold[i].cost_total) / cold[i].cost_total for i in both])
    return {"cold": C, "warm": W, "speedup_ratio_of_means": float(ct.mean() / wt.mean()),
            "speedup_median_of_ratios": float(np.median(ct / wt)),
            "median_cost_change": float(np.median(dc)) if len(dc) else float("nan"),
            "same_handover": float(np.mean([cold[i].handover_index == warm[i].handover_index for i in both])),
            "fallbacks": int(sum("+cold" in r.init_source for r in warm)),
            "mean_init_time": float(np.mean([r.init_time for r in warm]))}


def markdown(res: dict[str, Any], machine: str = "") -> str:
    T = res["table"]
    C, W, Pc, Pw = T["cold"], T["warm"], PAPER["cold"], PAPER["warm"]

    def f(v, d=2):
        return "-" if v is None else (f"{v:.{d}f}" if isinstance(v, float) else str(v))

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
              f"(paper 3.04x); median of per-task ratios {T['speedup_median_of_ratios']:.2f}x",
              f"- 95 % CI of the mean iterations: cold [{C['iter_ci'][0]:.1f}, {C['iter_ci'][1]:.1f}], "
              f"warm [{W['iter_ci'][0]:.1f}, {W['iter_ci'][1]:.1f}]; of the mean time: cold "
              f"[{C['time_ci'][0]:.3f}, {C['time_ci'][1]:.3f}] s, warm [{W['time_ci'][0]:.3f}, {W['time_ci'][1]:.3f}] s",
              f"- median cost change warm vs cold: {100 * T['median_cost_change']:+.2f} %; same handover index on "
              f"{100 * T['same_handover']:.0f} % of the tasks; mean inference + guess time {1e3 * T['mean_init_time']:.1f} ms; "
              f"cold fallbacks {T['fallbacks']}",
              f"- worst RK2 defect, box violation or start/goal error of a solved run: cold {C['max_violation']:.1e}, "
              f"warm {W['max_violation']:.1e}"]
    if len(res.get("sources", {})) > 1:
        lines += ["", sources_markdown(res)]
    return "\n".join(lines)


def sources_markdown(res: dict[str, Any]) -> str:
    """Every warm-start source against cold on the same tasks."""
    pre = res.get("presets", {})
    lines = ["## Warm-start sources (issue 6)\n",
             f"IPOPT options: `cold` = the cold start's, primal guesses `{pre.get('primal')}`, guesses with "
             f"multipliers `{pre.get('dual')}` (configs/default.toml [warm.presets]). Times include inference and "
             "guess construction; a failed warm solve is retried cold (counted in its time).\n",
             "| start | options | success | cold fallbacks | mean iterations | mean time [s] | speedup (ratio of means) "
             "| median per-task speedup | median cost change | same handover | worst violation |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    C = res["table"]["cold"]
    lines.append(f"| cold | cold | {100 * C['success_rate']:.0f} % | - | {C['iter_mean']:.1f} | {C['time_mean']:.3f} "
                 f"| 1.00x | 1.00x | - | - | {C['max_violation']:.1e} |")
    for label, T in res["sources"].items():
        W = T["warm"]
        which = res["source_presets"][label]
        lines.append(f"| {label} | {pre.get(which, which)} | {100 * W['success_rate']:.0f} % | {T['fallbacks']} | "
                     f"{W['iter_mean']:.1f} | {W['time_mean']:.3f} | **{T['speedup_ratio_of_means']:.2f}x** | "
                     f"{T['speedup_median_of_ratios']:.2f}x | {100 * T['median_cost_change']:+.2f} % | "
                     f"{100 * T['same_handover']:.0f} % | {W['max_violation']:.1e} |")
    return "\n".join(lines)


def save(res: dict[str, Any], out_dir: str | Path, name: str = "table1", machine: str = "") -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.md").write_text(markdown(res, machine) + "\n")
    data = {k: v for k, v in res.items() if k not in ("tasks", "cold", "warm", "solutions", "variants")}
    data["cold_runs"] = [asdict(r) for r in res["cold"]]
    data["warm_runs"] = [asdict(r) for r in res["warm"]]
    data["runs"] = {label: [asdict(r) for r in runs] for label, runs in res.get("variants", {}).items()}
    (out / f"{name}.json").write_text(json.dumps(data, indent=1, default=float) + "\n")
    return out / f"{name}.md"


def raincloud(res: dict[str, Any], path: str | Path) -> None:
    """Iterations cold vs warm: violins, points, matched pairs joined, means with 95 % CIs (Fig. 3)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cold, warm = res["cold"], res["warm"]
    fig, ax = plt.subplots(figsize=(6, 5))
    rng = np.random.default_rng(0)
    data = [[r.iterations for r in cold if r.success], [r.iterations for r in warm if r.success]]
    parts = ax.violinplot(data, positions=[0, 1], showextrema=False, widths=0.7)
    for body, c in zip(parts["bodies"], ("tab:blue", "tab:orange")):
        body.set_facecolor(c)
        body.set_alpha(0.3)
    jit = rng.uniform(-0.08, 0.08, size=(len(cold), 2))
    for i, (c, w) in enumerate(zip(cold, warm)):
        if c.success and w.success:
            ax.plot([0 + jit[i, 0], 1 + jit[i, 1]], [c.iterations, w.iterations], "--", color="gray", lw=0.5, alpha=0.5)
    for pos, runs, col in ((0, cold, "tab:blue"), (1, warm, "tab:orange")):
        xs = [pos + jit[i, pos] for i, r in enumerate(runs) if r.success]
        ax.scatter(xs, [r.iterations for r in runs if r.success], s=10, color=col, zorder=3)
        m, lo, hi = mean_ci([r.iterations for r in runs if r.success])
        ax.errorbar([pos], [m], yerr=[[m - lo], [hi - m]], color="red", capsize=6, lw=2, zorder=4)
        ax.scatter([pos], [m], s=60, color="white", edgecolor="k", zorder=5)
    ax.set_xticks([0, 1], [f"cold ({len(data[0])} solved)", f"warm ({len(data[1])} solved)"])
    ax.set_ylabel("IPOPT iterations")
    ax.set_yscale("log")
    ax.set_title("Iterations to convergence, matched runs joined")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def sources_figure(res: dict[str, Any], path: str | Path) -> None:
    """Warm-start sources side by side: iterations per task (box plots) and speedup over cold."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = ["cold", *res["sources"]]
    its = [[r.iterations for r in res["variants"][k] if r.success] for k in labels]
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.8))
    import inspect

    horizontal = ({"orientation": "horizontal"} if "orientation" in inspect.signature(ax[0].boxplot).parameters
                  else {"vert": False})  # matplotlib >= 3.10 renamed the argument
    ax[0].boxplot(its, positions=range(len(labels)), showfliers=True, **horizontal)
    ax[0].set_yticks(range(len(labels)), labels)
    ax[0].set_xscale("log")
    ax[0].set_xlabel("IPOPT iterations (solved runs)")
    ax[0].invert_yaxis()
    sp = [1.0] + [res["sources"][k]["speedup_ratio_of_means"] for k in labels[1:]]
    ok = [100 * res["table"]["cold"]["success_rate"]] + [100 * res["sources"][k]["warm"]["success_rate"] for k in labels[1:]]
    bars = ax[1].barh(range(len(labels)), sp, color=["gray"] + ["tab:orange"] * (len(labels) - 1))
    for b, v, o in zip(bars, sp, ok):
        ax[1].text(b.get_width(), b.get_y() + b.get_height() / 2, f" {v:.2f}x ({o:.0f} % solved)", va="center")
    ax[1].set_yticks(range(len(labels)), labels)
    ax[1].invert_yaxis()
    ax[1].set_xlabel("speedup over cold (ratio of mean times, inference included)")
    ax[1].set_xlim(0, max(sp) * 1.35)
    kind = "out-of-distribution" if res.get("ood") else "in-distribution"
    fig.suptitle(f"Warm-start sources, {res['n']} {kind} tasks (seed {res['seed']})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
