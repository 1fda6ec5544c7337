"""Every figure jaxho draws: a mission in 3-D, the benchmark's iterations and warm-start sources, the
training curves, an expert store's summary.

Figures are :class:`matplotlib.figure.Figure` objects, drawn without ``pyplot``: importing this
module never chooses or switches matplotlib's backend for the user's process, and nothing is left
open in a global figure registry. Each function returns its figure and saves it first when given a
``path`` (``Figure.savefig`` needs no backend).

A figure made without ``pyplot`` is not known to IPython's inline backend, which registers its PNG
formatter only once ``pyplot`` has been imported, so a notebook would show ``<Figure size ... with 2
Axes>`` in its place. So every figure here is an :class:`InlineFigure`, which renders itself as a PNG
(``_repr_png_``): the last expression of a notebook cell, ``IPython.display.display(fig)`` and any
IPython kernel show it as an image, whatever the backend.
"""

from __future__ import annotations

import inspect
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.patches
import numpy as np
from matplotlib.figure import Figure

from .states import COLUMNS

STYLES = {"cold": "-", "warm": "-", "prediction": "--"}


class InlineFigure(Figure):
    """A :class:`matplotlib.figure.Figure` that IPython displays as its PNG (see the module's docstring)."""

    def _repr_png_(self) -> bytes:
        buf = io.BytesIO()
        self.savefig(buf, format="png", bbox_inches="tight")
        return buf.getvalue()


def _finish(fig: Figure, path: str | Path | None, dpi: int) -> Figure:
    """Save ``fig`` to ``path`` (its folder made if missing), if given; the figure."""
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi)
    return fig


def plot_mission(solutions: Sequence | object, path: str | Path | None = None, labels: Sequence[str] | None = None,
                 title: str | None = None, height: float = 0.5, obstacles=None) -> Figure:
    """Draw one or more solutions of the same task in 3-D; returns the figure, saves it if ``path``.

    Each item needs ``x_uav (N+1, 12)``, ``x_ugv (N+1, 4)`` and ``handover_index``. ``obstacles``
    (``(m, 5)`` rows ``[x, y, radius, vx, vy]``; default the first solution's ``obstacles``): drawn as
    cylinders where they are at the first solution's handover time, beside a view from above that also
    shows each moving obstacle's path over the mission (a line from its start to its end, a circle at the handover).
    """
    sols = list(solutions) if isinstance(solutions, (list, tuple)) else [solutions]
    labels = list(labels) if labels else [getattr(s, "init_source", f"plan {i}") for i, s in enumerate(sols)]
    if obstacles is None:
        obstacles = getattr(sols[0], "obstacles", None)
    obstacles = None if obstacles is None or not len(obstacles) else np.asarray(obstacles, dtype=float).reshape(-1, 5)
    fig = InlineFigure(figsize=(13, 6) if obstacles is not None else (7, 6))
    ax = fig.add_subplot(1, 2 if obstacles is not None else 1, 1, projection="3d")
    colors = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]

    def positions(s):  # (N+1, 3) UAV and (N+1, 2) UGV positions
        return np.asarray(s.x_uav)[:, COLUMNS["uav"]["position"]], np.asarray(s.x_ugv)[:, COLUMNS["ugv"]["position"]]

    for i, (s, label) in enumerate(zip(sols, labels)):
        c = colors[i % len(colors)]
        ls = STYLES.get(label, "-")
        pa, pg = positions(s)
        ax.plot(pa[:, 0], pa[:, 1], pa[:, 2], ls, color=c, marker=".", ms=3, label=f"UAV ({label})")
        ax.plot(pg[:, 0], pg[:, 1], np.zeros(len(pg)), ls, color=c, alpha=0.6, lw=2, label=f"UGV ({label})")
        g = int(s.handover_index)
        ax.scatter([pa[g, 0]], [pa[g, 1]], [pa[g, 2]], color=c, marker="*", s=160, edgecolor="k",
                   label=f"handover k={g} ({label})")
        ax.plot([pg[g, 0]] * 2, [pg[g, 1]] * 2, [0, height], ":", color=c)
    pa, pg = positions(sols[0])
    ax.scatter(*pa[0], color="k", marker="o", label="UAV start")
    ax.scatter(*pa[-1], color="k", marker="X", label="UAV goal")
    ax.scatter(pg[0, 0], pg[0, 1], 0, color="gray", marker="o", label="UGV start")
    ax.scatter(pg[-1, 0], pg[-1, 1], 0, color="gray", marker="X", label="UGV goal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    if title:
        ax.set_title(title)
    ax.legend(fontsize=7, loc="upper left")
    if obstacles is not None:
        _obstacles(fig, ax, sols, labels, obstacles, positions, colors)
    fig.tight_layout()
    return _finish(fig, path, 120)


def _obstacles(fig: Figure, ax, sols, labels, obstacles: np.ndarray, positions, colors) -> None:
    """The obstacles of :func:`plot_mission`: cylinders at the handover time in the 3-D axes ``ax``, and a
    view from above with every plan, the obstacles at the handover and the moving ones' paths."""
    s0 = sols[0]
    dt = np.asarray(s0.dt, dtype=float)
    g = int(s0.handover_index)
    t_h, t_end = float(dt[:g].sum()), float(dt.sum())
    top = max(float(np.max(positions(s)[0][:, 2])) for s in sols) + 0.3
    theta = np.linspace(0, 2 * np.pi, 40)
    for x, y, r, vx, vy in obstacles:
        cx, cy = x + vx * t_h, y + vy * t_h
        zz, tt = np.meshgrid([0.0, top], theta)
        ax.plot_surface(cx + r * np.cos(tt), cy + r * np.sin(tt), zz, color="tab:red", alpha=0.25, linewidth=0)
    top_ax = fig.add_subplot(1, 2, 2)
    for i, (s, label) in enumerate(zip(sols, labels)):
        c = colors[i % len(colors)]
        ls = STYLES.get(label, "-")
        pa, pg = positions(s)
        top_ax.plot(pa[:, 0], pa[:, 1], ls, color=c, marker=".", ms=3, label=f"UAV ({label})")
        top_ax.plot(pg[:, 0], pg[:, 1], ls, color=c, alpha=0.6, lw=3, label=f"UGV ({label})")
        k = int(s.handover_index)
        top_ax.plot(pa[k, 0], pa[k, 1], "*", color=c, ms=14, mec="k")
    for j, (x, y, r, vx, vy) in enumerate(obstacles):
        moving = vx != 0 or vy != 0
        cx, cy = x + vx * t_h, y + vy * t_h
        top_ax.add_patch(matplotlib.patches.Circle((cx, cy), r, color="tab:red", alpha=0.35,
                                                   label="obstacle at the handover" if j == 0 else None))
        if moving:
            top_ax.plot([x, x + vx * t_end], [y, y + vy * t_end], "-", color="tab:red", lw=1, alpha=0.7)
            top_ax.annotate("", xy=(x + vx * t_end, y + vy * t_end), xytext=(x + vx * (0.9 * t_end), y + vy * (0.9 * t_end)),
                            arrowprops={"arrowstyle": "->", "color": "tab:red"})
            top_ax.add_patch(matplotlib.patches.Circle((x, y), r, fill=False, ls=":", color="tab:red"))
    pa, pg = positions(s0)
    top_ax.plot(*pa[0, :2], "ko")
    top_ax.plot(*pa[-1, :2], "kX")
    top_ax.plot(*pg[0], "o", color="gray")
    top_ax.plot(*pg[-1], "X", color="gray")
    top_ax.set_aspect("equal", adjustable="datalim")
    top_ax.set_xlabel("x [m]")
    top_ax.set_ylabel("y [m]")
    top_ax.set_title(f"from above: obstacles at the handover (t = {t_h:.2f} s); moving ones' paths to t = {t_end:.1f} s "
                     "(dotted: at t = 0)", fontsize=8)
    top_ax.legend(fontsize=7, loc="best")


def raincloud(res: dict[str, Any], path: str | Path | None = None) -> Figure:
    """Iterations cold vs warm of a :func:`~jaxho.benchmark.run_benchmark` result: violins, points,
    matched pairs joined, means with 95 % CIs (Fig. 3)."""
    from .benchmark import mean_ci

    cold, warm = res["cold"], res["warm"]
    fig = InlineFigure(figsize=(6, 5))
    ax = fig.subplots()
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
    return _finish(fig, path, 120)


def sources_figure(res: dict[str, Any], path: str | Path | None = None) -> Figure:
    """Warm-start sources of a :func:`~jaxho.benchmark.run_benchmark` result side by side: iterations per
    task (box plots) and speedup over cold."""
    labels = ["cold", *res["sources"]]
    its = [[r.iterations for r in res["variants"][k] if r.success] for k in labels]
    fig = InlineFigure(figsize=(12, 4.8))
    ax = fig.subplots(1, 2)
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
    return _finish(fig, path, 120)


def plot_history(history: dict[str, list[dict]], path: str | Path | None = None) -> Figure:
    """Training curves of every robot: losses, the validation position error (the export rule's
    number, where recorded), learning-rate scale and P_tf per epoch."""
    fig = InlineFigure(figsize=(14, 3.5))
    ax = fig.subplots(1, 3)
    for r, hist in history.items():
        ep = [h["epoch"] for h in hist]
        ax[0].semilogy(ep, [h["train"] for h in hist], label=f"train {r}")
        ax[0].semilogy(ep, [h["val"] for h in hist], "--", label=f"val {r} (autoregressive)")
        pos = [(h["epoch"], h["val_position_m"]) for h in hist if "val_position_m" in h]
        if pos:
            ax[1].plot(*zip(*pos), ".-", label=f"{r}")
        ax[2].semilogy(ep, [h["lr_scale"] for h in hist], label=f"lr scale {r}")
    hist = next(iter(history.values()))
    ax[2].plot([h["epoch"] for h in hist], [h["p_tf"] for h in hist], "k:", label="P_tf")
    ax[1].set_ylabel("median validation position RMSE [m]")
    for a in ax:
        a.set_xlabel("epoch")
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7)
    fig.tight_layout()
    return _finish(fig, path, 110)


def plot_store_summary(ds, path: str | Path | None = None) -> Figure:
    """An expert store's (a :func:`jaxho.data.load` dataset's) successful attempts: histograms of their
    IPOPT iterations and solve times, and how often each node ``k = 0 .. N-1`` is the handover index."""
    ok = ds.success.astype(bool)
    N = ds.config.nlp.horizon
    fig = InlineFigure(figsize=(12, 3.2))
    ax = fig.subplots(1, 3)
    ax[0].hist(ds.iterations[ok], bins=40)
    ax[0].set_xlabel("iterations")
    ax[1].hist(ds.solve_time[ok], bins=40)
    ax[1].set_xlabel("solve time [s]")
    ax[2].bar(np.arange(N), np.bincount(ds.handover_index[ok], minlength=N))
    ax[2].set_xlabel("handover index")
    fig.suptitle(f"{int(ok.sum())} successes of {len(ds)} attempts")
    fig.tight_layout()
    return _finish(fig, path, 110)


def plot_replans(res, path: str | Path | None = None, period: float | None = None) -> Figure:
    """A closed-loop flight (:func:`jaxho.closed_loop.simulate`) in two panels: from above, the paths flown
    and every plan made on the way (thin; the obstacles where they started and ended); and each replan's
    solve time by its start, with the cold solve on the same states where it was made and the replan period
    ``period`` (a horizontal line, if given)."""
    fig = InlineFigure(figsize=(12, 5))
    ax = fig.subplots(1, 2)
    for plan in res.plans:
        ax[0].plot(plan.x_uav[:, 0], plan.x_uav[:, 1], "-", color="tab:blue", lw=0.5, alpha=0.35)
        ax[0].plot(plan.x_ugv[:, 0], plan.x_ugv[:, 1], "-", color="tab:orange", lw=0.5, alpha=0.35)
    ax[0].plot(res.x_uav[:, 0], res.x_uav[:, 1], "-", color="tab:blue", lw=2, label="UAV flown")
    ax[0].plot(res.x_ugv[:, 0], res.x_ugv[:, 1], "-", color="tab:orange", lw=2, label="UGV flown")
    if np.isfinite(res.handover_time):
        k = int(np.searchsorted(res.t, res.handover_time))
        ax[0].plot(*res.x_uav[k, :2], "k*", ms=12, label=f"handover ({res.handover_error * 100:.0f} cm)")
    for j, r in enumerate(res.radii):
        for k, alpha in ((0, 0.15), (-1, 0.4)):
            ax[0].add_patch(matplotlib.patches.Circle(tuple(res.obstacles[k, j]), r, color="tab:red", alpha=alpha))
    ax[0].set_aspect("equal")
    ax[0].set_xlabel("x [m]")
    ax[0].set_ylabel("y [m]")
    ax[0].legend(fontsize=8)
    ax[0].set_title(f"{'success' if res.success else 'FAILED'}: goal error {res.goal_error * 100:.1f} cm, "
                    f"{len(res.plans)} plans")
    reps = res.replans[1:]
    t = np.array([r.t for r in reps])
    for source, color in (("shifted", "tab:green"), ("surrogate", "tab:purple"), ("cold", "tab:gray")):
        sel = [r.source == source for r in reps]
        if any(sel):
            ax[1].plot(t[sel], [r.solve_time for r, s in zip(reps, sel) if s], "o", color=color, label=f"warm: {source}")
    kept = [r.t for r in reps if r.source == "none"]
    if kept:
        ax[1].plot(kept, np.full(len(kept), 1e-3), "x", color="k", label="plan kept (nothing solved)")
    cold = [(r.t, r.cold_solve_time) for r in reps if np.isfinite(r.cold_solve_time)]
    if cold:
        ax[1].plot(*zip(*cold), "s", mfc="none", color="tab:red", label="cold on the same states")
    if period is not None:
        ax[1].axhline(period, color="k", ls=":", lw=1, label="replan period")
    if np.isfinite(res.handover_time):
        ax[1].axvline(res.handover_time, color="k", lw=0.5)
    ax[1].set_yscale("log")
    ax[1].set_xlabel("replan time [s]")
    ax[1].set_ylabel("solve time [s]")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    return _finish(fig, path, 120)


def plot_latency(res, path: str | Path | None = None) -> Figure:
    """A closed-loop flight's replans on a timeline (:func:`jaxho.closed_loop.simulate`, docs/formulation.md §10):
    one row per replan, a bar from its posing time as long as its solve took (coloured by the start that
    succeeded; red: a miss, grey: every start failed), a thin line to its deadline (posing time plus the
    latency), a dot where its plan took over, a cross where the deadline passed first, and a tick for a replan
    not made (the plan in force kept by rule). The handover time is a vertical line."""
    fig = InlineFigure(figsize=(10, 0.9 + 0.16 * max(len(res.replans), 8)))
    ax = fig.add_subplot()
    L = float(getattr(res, "latency", 0.0))
    colors = {"shifted": "tab:green", "surrogate": "tab:purple", "cold": "tab:gray"}
    seen = set()

    def once(label):
        if label in seen:
            return None
        seen.add(label)
        return label

    for i, r in enumerate(res.replans):
        if not r.attempts:  # kept by rule: nothing solved
            kept = ", ".join(sorted({p.status for p in res.replans if not p.attempts}))
            ax.plot([r.t], [i], "|", color="k", ms=6, label=once(f"plan kept ({kept})"))
            continue
        if r.missed:
            color, label = "tab:red", "missed the deadline"
        elif r.adopted_at is None:
            color, label = "0.6", "every start failed"
        else:
            color, label = colors.get(r.source, "tab:blue"), f"solved: {r.source}"
        ax.barh(i, r.solve_time, left=r.t, height=0.6, color=color, label=once(label))
        if i and L > 0:
            ax.plot([r.t, r.t + L], [i, i], "-", color="k", lw=0.6, label=once(f"latency {L:g} s (deadline)"))
        if r.adopted_at is not None:
            ax.plot([r.adopted_at], [i], "o", color="k", ms=3.5, label=once("adopted"))
        elif r.missed:
            ax.plot([r.t + L], [i], "x", color="tab:red", ms=6)
    if np.isfinite(res.handover_time):
        ax.axvline(res.handover_time, color="k", ls=":", lw=0.8, label="handover")
    ax.invert_yaxis()
    ax.set_xlabel("time [s] (bars: solve time from the posing time)")
    ax.set_ylabel("replan")
    solved = [r for r in res.replans[1:] if r.attempts]
    missed = sum(r.missed for r in solved)
    ax.set_title(f"latency {L:g} s ({getattr(res, 'clock', 'none')}): {len(solved)} replans solved, {missed} missed")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return _finish(fig, path, 120)


def animate_flight(res, path: str | Path, fps: int = 10, title: str | None = None) -> Path:
    """A GIF of a closed-loop flight (:func:`jaxho.closed_loop.simulate`) seen from above: both robots,
    the path flown so far, the plan in force at each frame (it changes at every replan), and the obstacles
    where they truly are. Written with matplotlib's Pillow writer (no pyplot)."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    t = np.asarray(res.t)
    frames = np.searchsorted(t, np.arange(t[0], t[-1], 1.0 / fps))
    starts = np.array([p.t0 for p in res.plans])
    fig = InlineFigure(figsize=(6, 6))
    ax = fig.add_subplot()
    pos = np.concatenate([res.x_uav[:, :2], res.x_ugv[:, :2]])
    lo, hi = pos.min(0) - 0.7, pos.max(0) + 0.7
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    uav_path, = ax.plot([], [], "-", color="tab:blue", lw=1, label="UAV flown")
    ugv_path, = ax.plot([], [], "-", color="tab:orange", lw=2, alpha=0.6, label="UGV flown")
    uav_plan, = ax.plot([], [], "--", color="tab:blue", lw=1, alpha=0.6, label="UAV plan")
    ugv_plan, = ax.plot([], [], "--", color="tab:orange", lw=1, alpha=0.6, label="UGV plan")
    uav_dot, = ax.plot([], [], "o", color="tab:blue")
    ugv_dot, = ax.plot([], [], "s", color="tab:orange")
    circles = [ax.add_patch(matplotlib.patches.Circle((0, 0), r, color="tab:red", alpha=0.35)) for r in res.radii]
    ax.plot(*res.x_uav[-1, :2], "kX", label="UAV end")
    label = ax.set_title("")
    ax.legend(fontsize=7, loc="upper left")

    def draw(i):
        k = frames[i]
        uav_path.set_data(res.x_uav[:k + 1, 0], res.x_uav[:k + 1, 1])
        ugv_path.set_data(res.x_ugv[:k + 1, 0], res.x_ugv[:k + 1, 1])
        plan = res.plans[max(0, int(np.searchsorted(starts, t[k], side="right")) - 1)]
        uav_plan.set_data(plan.x_uav[:, 0], plan.x_uav[:, 1])
        ugv_plan.set_data(plan.x_ugv[:, 0], plan.x_ugv[:, 1])
        uav_dot.set_data([res.x_uav[k, 0]], [res.x_uav[k, 1]])
        ugv_dot.set_data([res.x_ugv[k, 0]], [res.x_ugv[k, 1]])
        for c, centre in zip(circles, res.obstacles[k]):
            c.center = tuple(centre)
        label.set_text(f"{title + ': ' if title else ''}t = {t[k]:.1f} s" + _replan_at(res.replans, t[k]))
        return [uav_path, ugv_path, uav_plan, ugv_plan, uav_dot, ugv_dot, *circles, label]

    anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    anim.save(str(path), writer=PillowWriter(fps=fps))
    return Path(path)


def _replan_at(replans, t: float) -> str:
    """The animation's line on the replan in progress at ``t``: posed when, adopted when (or missed), its solve time."""
    posed = [r for r in replans[1:] if r.attempts and r.t <= t]
    if not posed:
        return ""
    r = posed[-1]
    then = "MISSED" if r.missed else (f"in at {r.adopted_at:.2f} s" if r.adopted_at is not None else "failed")
    return f"\nreplan posed {r.t:.2f} s, solved in {r.solve_time:.2f} s, {then}"
