"""Every figure jaxho draws: a mission's plans (in 3-D, from above and against time), the benchmark's
iterations and warm-start sources, the training curves, an expert store's summary.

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
from .tasks import SLICES

#: robot -> (start x-y, goal x-y) of a task
SLICES_XY = {r: tuple(slice(SLICES[f"{r}_{w}"].start, SLICES[f"{r}_{w}"].start + 2) for w in ("start", "goal"))
             for r in ("uav", "ugv")}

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


#: the handover marker of the first plan, the second, ...: hollow, each a new shape and smaller than the one before,
#: so that plans meeting at (nearly) the same place all stay visible, the first one outermost
HANDOVER_MARKERS = ("o", "s", "D", "^", "v", "p", "h", "<", ">")
HANDOVER_SIZE, HANDOVER_SHRINK, HANDOVER_SMALLEST = 17.0, 4.0, 5.0  # marker sizes in points


def _handover_marker(i: int) -> dict[str, Any]:
    """Plan ``i``'s handover marker as ``Axes.plot`` keywords (see :data:`HANDOVER_MARKERS`)."""
    return {"marker": HANDOVER_MARKERS[i % len(HANDOVER_MARKERS)], "mfc": "none", "mew": 2.0,
            "ms": max(HANDOVER_SIZE - HANDOVER_SHRINK * i, HANDOVER_SMALLEST)}


class _Plan:
    """One item of :func:`plot_mission` as the figure needs it: positions, its times (``None`` without ``dt``),
    its style and the line that says what it is (iterations and solve time, handover, mission time)."""

    def __init__(self, s, label: str, i: int, color):
        self.label, self.i, self.color = label, i, color
        self.uav = np.asarray(s.x_uav, dtype=float)[:, COLUMNS["uav"]["position"]]  # (N+1, 3)
        self.ugv = np.asarray(s.x_ugv, dtype=float)[:, COLUMNS["ugv"]["position"]]  # (N+1, 2)
        self.k = int(s.handover_index)
        dt = getattr(s, "dt", None)
        dt = None if dt is None else np.asarray(dt, dtype=float).reshape(-1)
        self.t = None if dt is None or len(dt) != len(self.uav) - 1 else np.concatenate([[0.0], np.cumsum(dt)])
        self.iterations = getattr(s, "iterations", None)
        # a prediction (or any guess) has no iterations: dashed, as is anything labelled a prediction
        self.ls = "--" if self.iterations is None else STYLES.get(label, "-")
        self.text = self._describe(s)

    def _describe(self, s) -> str:
        parts = []
        if self.iterations is not None:
            seconds = getattr(s, "total_time", getattr(s, "solve_time", None))
            parts.append(f"{int(self.iterations)} it" + ("" if seconds is None else f", {float(seconds):.2f} s"))
        if self.t is not None:
            parts += [f"handover t={self.t[self.k]:.2f} s (k={self.k})", f"mission {self.t[-1]:.2f} s"]
        else:
            parts.append(f"handover k={self.k}")
        status = getattr(s, "status", None)
        if status is not None and status != "Solve_Succeeded":
            parts.append(str(status))
        return f"{self.label}: " + ", ".join(parts)


def plot_mission(solutions: Sequence | object, path: str | Path | None = None, labels: Sequence[str] | None = None,
                 title: str | None = None, height: float = 0.5, obstacles=None) -> Figure:
    """Draw one or more plans of the same task so that what differs between them shows; returns the figure,
    saves it if ``path``.

    Each item needs ``x_uav (N+1, 12)``, ``x_ugv (N+1, 4)`` and ``handover_index``; it may have ``dt (N,)``,
    ``obstacles``, ``iterations``, ``total_time`` (or ``solve_time``) and ``status``. Four panels: the plans in
    3-D; seen from above (x-y); and against time, the UAV's altitude and its distance to the handover point
    (``height`` above the UGV), with each plan's handover and mission end marked (against the node index
    ``k`` unless every plan has its ``dt``). Each plan keeps one colour and one hollow handover marker (a new
    shape, smaller than the one before: :data:`HANDOVER_MARKERS`) in every panel, so no handover hides
    another; an item without ``iterations`` (a prediction) is drawn dashed. The legend below the panels
    says per plan its iterations and solve time, handover time and index and mission time.

    ``obstacles`` (``(m, 5)`` rows ``[x, y, radius, vx, vy]``; default the first plan's ``obstacles``): drawn
    where they are at the first plan's handover time, as cylinders in 3-D and discs from above, where each
    moving obstacle's path over the mission is drawn too (a line from its start to its end, dotted: where it
    starts).
    """
    sols = list(solutions) if isinstance(solutions, (list, tuple)) else [solutions]
    labels = list(labels) if labels else [getattr(s, "init_source", f"plan {i}") for i, s in enumerate(sols)]
    if obstacles is None:
        obstacles = getattr(sols[0], "obstacles", None)
    obstacles = None if obstacles is None or not len(obstacles) else np.asarray(obstacles, dtype=float).reshape(-1, 5)
    colors = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    plans = [_Plan(s, label, i, colors[i % len(colors)]) for i, (s, label) in enumerate(zip(sols, labels))]

    fig = InlineFigure(figsize=(17, 7.2), layout="constrained")
    fig.get_layout_engine().set(wspace=0.06)  # the layout leaves out the 3-D axes' z label: room for it
    grid = fig.add_gridspec(2, 3, width_ratios=(1.2, 1.0, 1.0))
    ax3 = fig.add_subplot(grid[:, 0], projection="3d")
    top = fig.add_subplot(grid[:, 1])
    alt = fig.add_subplot(grid[0, 2])
    dist = fig.add_subplot(grid[1, 2], sharex=alt)
    _mission_3d(ax3, plans, height)
    _mission_from_above(top, plans)
    _mission_in_time(alt, dist, plans, height)
    if obstacles is not None:
        _obstacles(ax3, top, plans, obstacles)
    if title:
        fig.suptitle(title)
    _mission_legends(fig, plans, obstacles is not None)
    return _finish(fig, path, 120)


def _mission_3d(ax, plans: list[_Plan], height: float) -> None:
    """The 3-D panel of :func:`plot_mission`: every plan, its handover marker at the UAV, a dotted line up to
    the handover point ``height`` above the UGV; the starts and goals of the first plan."""
    for p in plans:
        ax.plot(*p.uav.T, p.ls, color=p.color, marker=".", ms=3, lw=1.2)
        ax.plot(p.ugv[:, 0], p.ugv[:, 1], np.zeros(len(p.ugv)), p.ls, color=p.color, alpha=0.55, lw=2.5)
        ax.plot(*p.uav[p.k, :, None], ls="none", color=p.color, zorder=5 + p.i, **_handover_marker(p.i))
        ax.plot([p.ugv[p.k, 0]] * 2, [p.ugv[p.k, 1]] * 2, [0, height], ":", color=p.color)
    p = plans[0]
    ax.plot(*p.uav[0, :, None], "ko", ms=6)
    ax.plot(*p.uav[-1, :, None], "kX", ms=8)
    ax.plot([p.ugv[0, 0]], [p.ugv[0, 1]], [0], "o", color="gray", ms=6)
    ax.plot([p.ugv[-1, 0]], [p.ugv[-1, 1]], [0], "X", color="gray", ms=8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title("3-D")


def _mission_from_above(ax, plans: list[_Plan]) -> None:
    """The x-y panel of :func:`plot_mission`: every plan's paths and its handover marker (at the UAV's x-y)."""
    for p in plans:
        ax.plot(*p.uav[:, :2].T, p.ls, color=p.color, marker=".", ms=3, lw=1.2)
        ax.plot(*p.ugv.T, p.ls, color=p.color, alpha=0.55, lw=2.5)
    for p in plans:  # above every path, the first (largest) drawn first
        ax.plot([p.uav[p.k, 0]], [p.uav[p.k, 1]], ls="none", color=p.color, zorder=5 + p.i, gid=f"handover {p.i}",
                **_handover_marker(p.i))
    p = plans[0]
    ax.plot(*p.uav[0, :2], "ko", ms=6)
    ax.plot(*p.uav[-1, :2], "kX", ms=8)
    ax.plot(*p.ugv[0], "o", color="gray", ms=6)
    ax.plot(*p.ugv[-1], "X", color="gray", ms=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("from above")


def _mission_in_time(alt, dist, plans: list[_Plan], height: float) -> None:
    """The panels of :func:`plot_mission` against time (the node index ``k`` unless every plan has its
    times): the UAV's altitude and its distance to the handover point, each plan's handover marked (its
    marker, a dotted vertical line) and its mission end (a bar)."""
    timed = all(p.t is not None for p in plans)
    for p in plans:
        t = p.t if timed else np.arange(len(p.uav), dtype=float)
        gap = np.linalg.norm(p.uav - np.column_stack([p.ugv, np.full(len(p.ugv), height)]), axis=1)
        for ax, y in ((alt, p.uav[:, 2]), (dist, gap)):
            ax.plot(t, y, p.ls, color=p.color, lw=1.2)
            ax.axvline(t[p.k], color=p.color, ls=":", lw=1)
            ax.plot([t[p.k]], [y[p.k]], ls="none", color=p.color, zorder=5 + p.i, **_handover_marker(p.i))
            ax.plot([t[-1]], [y[-1]], "|", color=p.color, ms=14, mew=2)
    alt.set_ylabel("UAV altitude z [m]")
    alt.set_title("against time" if timed else "against the node index (not every plan has its times)")
    alt.tick_params(labelbottom=False)
    dist.set_ylabel(f"UAV to handover point [m]\n({height:g} m above the UGV)")
    dist.set_xlabel("time [s]" if timed else "node k")
    dist.set_ylim(bottom=0)


def _mission_legends(fig: Figure, plans: list[_Plan], obstacles: bool) -> None:
    """The legends of :func:`plot_mission`, below the panels (never over the data): one line per plan (its
    colour, style and handover marker; what it is), and a key to the symbols."""
    from matplotlib.lines import Line2D

    handles = [(Line2D([], [], ls=p.ls, color=p.color, lw=1.5), Line2D([], [], ls="none", color=p.color,
                                                                       **_handover_marker(p.i)))
               for p in plans]
    timed = any(p.iterations is not None for p in plans)
    fig.legend(handles, [p.text for p in plans], loc="outside lower left", fontsize=10, handlelength=3,
               title="plans (iterations, guess + solve time)" if timed else "plans", title_fontsize=9)
    gray = "0.35"
    key = [(Line2D([], [], color=gray, marker=".", ms=3, lw=1.2), "UAV"),
           (Line2D([], [], color=gray, alpha=0.55, lw=2.5), "UGV"),
           (Line2D([], [], ls="none", color=gray, marker="o", mfc="none", mew=2, ms=10), "handover (hollow)"),
           (Line2D([], [], ls="none", color=gray, marker="|", ms=12, mew=2), "mission end"),
           (Line2D([], [], ls="none", color="k", marker="o"), "UAV start"),
           (Line2D([], [], ls="none", color="k", marker="X"), "UAV goal"),
           (Line2D([], [], ls="none", color="gray", marker="o"), "UGV start"),
           (Line2D([], [], ls="none", color="gray", marker="X"), "UGV goal")]
    if obstacles:
        key.append((matplotlib.patches.Patch(color="tab:red", alpha=0.35), "obstacle at the handover"))
    fig.legend(*zip(*key), loc="outside lower right", fontsize=9, ncol=3)


def _obstacles(ax3, top, plans: list[_Plan], obstacles: np.ndarray) -> None:
    """The obstacles of :func:`plot_mission` where they are at the first plan's handover time (``t = 0``
    without its times): cylinders in the 3-D axes ``ax3``, discs in the view from above ``top`` with the
    moving ones' paths over the mission."""
    p0 = plans[0]
    t_h, t_end = (float(p0.t[p0.k]), float(p0.t[-1])) if p0.t is not None else (0.0, 0.0)
    tall = max(float(np.max(p.uav[:, 2])) for p in plans) + 0.3
    theta = np.linspace(0, 2 * np.pi, 40)
    for x, y, r, vx, vy in obstacles:
        cx, cy = x + vx * t_h, y + vy * t_h
        zz, tt = np.meshgrid([0.0, tall], theta)
        ax3.plot_surface(cx + r * np.cos(tt), cy + r * np.sin(tt), zz, color="tab:red", alpha=0.25, linewidth=0)
    for x, y, r, vx, vy in obstacles:
        top.add_patch(matplotlib.patches.Circle((x + vx * t_h, y + vy * t_h), r, color="tab:red", alpha=0.35, lw=0))
        if (vx != 0 or vy != 0) and t_end > 0:
            top.plot([x, x + vx * t_end], [y, y + vy * t_end], "-", color="tab:red", lw=1, alpha=0.7)
            top.annotate("", xy=(x + vx * t_end, y + vy * t_end), xytext=(x + vx * (0.9 * t_end), y + vy * (0.9 * t_end)),
                         arrowprops={"arrowstyle": "->", "color": "tab:red"})
            top.add_patch(matplotlib.patches.Circle((x, y), r, fill=False, ls=":", color="tab:red"))
    when = (f"at {p0.label}'s handover (t = {t_h:.2f} s); moving ones' paths to t = {t_end:.1f} s (dotted: at t = 0)"
            if p0.t is not None else "at t = 0 (the first plan has no times)")
    top.set_title(f"from above: obstacles {when}", fontsize=9)


#: a benchmark figure's tick label (a warm-start source's name) longer than this is wrapped onto more lines
TICK_WRAP = 24


def _log_ticks(axis, values) -> None:
    """Plain-number ticks (``20``, ``50``, ``100``) on the log-scaled ``axis`` of data ``values``, as many as fit:
    1-9 per decade over a short span, 1-2-5 up to two decades, the decades only beyond; minor ticks unlabelled.
    (matplotlib's own labels its minor ticks ``3×10^1``, which run into each other on a span of one or two decades.)"""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    v = np.asarray([x for x in values if x > 0], dtype=float)
    span = float(np.log10(v.max() / v.min())) if len(v) else 0.0
    subs = np.arange(1.0, 10.0) if span < 0.7 else (1.0, 2.0, 5.0) if span <= 2 else (1.0,)
    axis.set_major_locator(LogLocator(base=10, subs=subs))
    axis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
    axis.set_minor_formatter(NullFormatter())


def _room_for_bar_labels(fig: Figure, ax, texts) -> None:
    """Widen ``ax``'s x-limit until each of ``texts`` (each starting where its bar ends, left-aligned) ends inside
    the axes at the figure's present layout; the texts are clipped to the axes, so the layout never makes room
    for them outside it."""
    from matplotlib.backends.backend_agg import RendererAgg

    renderer = RendererAgg(fig.bbox.width, fig.bbox.height, fig.dpi)
    width = ax.get_window_extent(renderer).width
    x0, x1 = ax.get_xlim()
    need = x1
    for t in texts:
        w = min(t.get_window_extent(renderer).width * 1.04, 0.8 * width)  # a little air after the text
        need = max(need, x0 + (t.get_position()[0] - x0) * width / (width - w))
    ax.set_xlim(x0, need)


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
    _log_ticks(ax.yaxis, data[0] + data[1])
    ax.set_title("Iterations to convergence, matched runs joined")
    fig.tight_layout()
    return _finish(fig, path, 120)


def sources_figure(res: dict[str, Any], path: str | Path | None = None) -> Figure:
    """Warm-start sources of a :func:`~jaxho.benchmark.run_benchmark` result side by side, one row each: iterations
    per task (box plots) and speedup over cold (bars, each with its speedup and success rate). The rows are shared,
    so the sources' names (wrapped past :data:`TICK_WRAP` characters) are written once, on the left."""
    import textwrap

    labels = ["cold", *res["sources"]]
    names = [textwrap.fill(k, TICK_WRAP) for k in labels]
    lines = sum(n.count("\n") + 1 for n in names)
    its = [[r.iterations for r in res["variants"][k] if r.success] for k in labels]
    fig = InlineFigure(figsize=(12, max(4.8, 1.6 + 0.3 * lines + 0.25 * len(labels))))
    ax = fig.subplots(1, 2, sharey=True)
    horizontal = ({"orientation": "horizontal"} if "orientation" in inspect.signature(ax[0].boxplot).parameters
                  else {"vert": False})  # matplotlib >= 3.10 renamed the argument
    ax[0].boxplot(its, positions=range(len(labels)), showfliers=True, **horizontal)
    ax[0].set_yticks(range(len(labels)), names)
    ax[0].set_xscale("log")
    _log_ticks(ax[0].xaxis, [i for row in its for i in row])
    ax[0].set_xlabel("IPOPT iterations (solved runs)")
    ax[0].invert_yaxis()
    sp = [1.0] + [res["sources"][k]["speedup_ratio_of_means"] for k in labels[1:]]
    ok = [100 * res["table"]["cold"]["success_rate"]] + [100 * res["sources"][k]["warm"]["success_rate"] for k in labels[1:]]
    bars = ax[1].barh(range(len(labels)), sp, color=["gray"] + ["tab:orange"] * (len(labels) - 1))
    texts = [ax[1].text(b.get_width(), b.get_y() + b.get_height() / 2, f" {v:.2f}x ({o:.0f} % solved)", va="center",
                        clip_on=True) for b, v, o in zip(bars, sp, ok)]
    ax[1].tick_params(labelleft=False)
    ax[1].set_xlabel("speedup over cold\n(ratio of mean times, inference included)")
    ax[1].set_xlim(0, max(sp) * 1.05)
    kind = "out-of-distribution" if res.get("ood") else "in-distribution"
    fig.suptitle(f"Warm-start sources, {res['n']} {kind} tasks (seed {res['seed']})")
    fig.tight_layout()
    _room_for_bar_labels(fig, ax[1], texts)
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


def plot_safety(res, path: str | Path | None = None, cfg=None) -> Figure:
    """What the safety filter did in a closed-loop flight (:func:`jaxho.closed_loop.simulate`, docs/formulation.md
    §10.1): per robot, its distance to the nearest obstacle's surface as flown (robot radius included; below zero: a
    collision) and the filter's smallest barrier value ``h`` (the distance left after reacting and braking), with
    the steps where it changed the tracker's command shaded, the replans that missed their deadline (red ticks) and
    the fallbacks taken (black dashed lines)."""
    from .config import load_config
    from .obstacles import robot_radius

    cfg = cfg or load_config()  # the robots' radii
    fig = InlineFigure(figsize=(10, 5))
    axes = fig.subplots(2, 1, sharex=True)
    t = np.asarray(res.t)
    active = None if res.filter_active is None else np.asarray(res.filter_active) > 0
    for j, (ax, robot, x) in enumerate(zip(axes, ("uav", "ugv"), (res.x_uav, res.x_ugv))):
        if len(res.radii):
            d = np.hypot(*(x[:, None, :2] - res.obstacles).transpose(2, 0, 1)) - res.radii - robot_radius(cfg, robot)
            ax.plot(t, d.min(axis=1), color="tab:blue", lw=1.2, label="distance to the nearest surface, flown")
        if active is not None:
            h = np.asarray(res.filter_barrier)[:, j]
            ax.plot(t[:-1], np.where(np.isfinite(h), h, np.nan), color="tab:orange", lw=1,
                    label="the filter's barrier h (distance left after braking)")
            on = active[:, j]
            if on.any():
                ax.fill_between(t[:-1], 0, 1, where=on, color="tab:red", alpha=0.2, lw=0,
                                transform=ax.get_xaxis_transform(), label="filter changed the command")
        for r in res.replans:
            if r.missed:
                ax.axvline(r.t + res.latency, color="tab:red", lw=0.5, alpha=0.6, ymax=0.08)
            if r.fallback:
                ax.axvline(r.t + res.latency, color="k", ls="--", lw=0.9)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"{robot.upper()} [m]")
        ax.set_ylim(-0.2, 2.0)
    missed, falls = sum(r.missed for r in res.replans), len(res.fallbacks)
    axes[0].set_title(f"safety filter {'on' if active is not None else 'off'}: clearance {res.clearance:+.3f} m; "
                      f"{missed} replans missed (red ticks), {falls} fallback(s) (dashed)")
    axes[0].legend(fontsize=7, loc="upper right")
    axes[1].set_xlabel("time [s]")
    fig.tight_layout()
    return _finish(fig, path, 120)


def plot_corridor(task, obstacles, plans: Sequence | object = (), labels: Sequence[str] | None = None,
                  path: str | Path | None = None, cfg=None) -> Figure:
    """A scene from above with the cold start's corridors (:mod:`jaxho.corridor`, docs/formulation.md §2.1.1) and the
    sides they take: each robot's corridor path (dashed), ``plans`` (solutions or starts with ``x_uav``, ``x_ugv``,
    ``dt``; solid) and every obstacle drawn at the corridor's handover time with its path over the mission. Each
    obstacle is labelled with the side each robot passes it on: ``L`` (on the robot's left: it goes counter-clockwise
    about it), ``R``, or ``-`` where the path stays far from it (winding under 0.3; :func:`jaxho.corridor.windings`), first by
    the corridor, then by each plan."""
    from .config import load_config
    from .corridor import cold_corridor, winding
    from .formulation import formulation

    cfg = cfg or load_config()
    obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 5)
    plans = [plans] if hasattr(plans, "x_uav") else list(plans)
    labels = list(labels) if labels is not None else [getattr(p, "init_source", f"plan {j}") for j, p in enumerate(plans)]
    form = formulation(cfg)
    if form.legs is None:
        raise ValueError("corridors are made for the phases' two legs (nlp.mesh = \"phases\")")
    N1 = form.legs[0]
    way = cold_corridor(task, obstacles, cfg)
    fig = InlineFigure(figsize=(7.5, 6.5))
    ax = fig.subplots()
    colours = {"uav": "tab:blue", "ugv": "tab:green"}

    def side(w):
        return "-" if abs(w) < 0.3 else ("L" if w > 0 else "R")

    sides = [[] for _ in obstacles]
    tracks = []
    if way is not None:
        tracks.append(("corridor", {"uav": way.uav, "ugv": way.ugv}, way.times, "--"))
    for k, (plan, label) in enumerate(zip(plans, labels)):
        tracks.append((label, {"uav": np.asarray(plan.x_uav)[:, :2], "ugv": np.asarray(plan.x_ugv)[:, :2]},
                       np.r_[0.0, np.cumsum(plan.dt)], ("-", ":", "-.")[k % 3]))
    for label, xy, t, ls in tracks:
        for robot, p in xy.items():
            ax.plot(p[:, 0], p[:, 1], ls, color=colours[robot], lw=1.0 if ls == "--" else 1.5,
                    alpha=0.7 if ls == "--" else 1.0, label=f"{robot.upper()}, {label}")
            w = winding(p, t, obstacles)
            for j in range(len(obstacles)):
                sides[j].append(f"{robot.upper()} {side(w[j])}")
        ax.plot(*xy["uav"][N1], "o", mfc="none", color="k", ms=5 if ls == "--" else 8)
    t_h = way.durations[0] if way is not None else 0.0
    t_end = float(np.sum(way.durations)) if way is not None else 0.0
    for j, (x, y, r, vx, vy) in enumerate(obstacles):
        cx, cy = x + vx * t_h, y + vy * t_h
        ax.add_patch(matplotlib.patches.Circle((cx, cy), r, color="tab:red", alpha=0.35, lw=0))
        if vx or vy:
            ax.annotate("", xy=(x + vx * t_end, y + vy * t_end), xytext=(x, y),
                        arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 0.8})
        ax.annotate(str(j), (cx, cy), ha="center", va="center", fontsize=9, color="darkred")
    for robot, c in colours.items():
        ax.plot(*task[SLICES_XY[robot][0]], "^", color=c)
        ax.plot(*task[SLICES_XY[robot][1]], "*", color=c, ms=10)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"corridors and the sides they take; obstacles at the corridor's handover (t = {t_h:.2f} s), "
                 "arrows: their motion", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    names = [lab for lab, *_ in tracks]  # the sides, a line per obstacle (L: on the robot's left, R: right, -: far)
    lines = [f"obstacle {j}: " + "; ".join(f"{names[k]}: " + ", ".join(sides[j][2 * k:2 * k + 2])
                                            for k in range(len(names))) for j in range(len(obstacles))]
    fig.tight_layout(rect=(0.0, 0.03 * (len(lines) + 1), 1.0, 1.0))
    fig.text(0.02, 0.01, "\n".join(lines + ["sides: L on the robot's left, R on its right, - far from it"]),
             fontsize=7, va="bottom", family="monospace")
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
    uav_ring, = ax.plot([], [], "o", ms=14, mfc="none", mec="tab:red", mew=2, label="safety filter steering")
    ugv_ring, = ax.plot([], [], "o", ms=16, mfc="none", mec="tab:red", mew=2)
    active = (np.asarray(res.filter_active) > 0) if getattr(res, "filter_active", None) is not None else np.zeros((0, 2), bool)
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
        on = active[min(k, len(active) - 1)] if len(active) else (False, False)
        uav_ring.set_data(*([[res.x_uav[k, 0]], [res.x_uav[k, 1]]] if on[0] else [[], []]))
        ugv_ring.set_data(*([[res.x_ugv[k, 0]], [res.x_ugv[k, 1]]] if on[1] else [[], []]))
        label.set_text(f"{title + ': ' if title else ''}t = {t[k]:.1f} s" + _replan_at(res.replans, t[k], res.latency, res.clock))
        return [uav_path, ugv_path, uav_plan, ugv_plan, uav_dot, ugv_dot, uav_ring, ugv_ring, *circles, label]

    anim = FuncAnimation(fig, draw, frames=len(frames), blit=False)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    anim.save(str(path), writer=PillowWriter(fps=fps))
    return Path(path)


def _replan_at(replans, t: float, latency: float = 0.0, clock: str = "none") -> str:
    """The animation's line on the replan in progress at ``t``: posed when, adopted when (or missed: the deadline and
    why, :func:`jaxho.closed_loop.missed_why`), and a fallback taken at its adoption."""
    from .closed_loop import missed_why

    posed = [r for r in replans[1:] if r.attempts and r.t <= t]
    if not posed:
        return ""
    r = posed[-1]
    then = (f"MISSED the {missed_why(r, latency, clock)}" if r.missed else
            (f"in at {r.adopted_at:.2f} s" if r.adopted_at is not None else "failed"))
    return f"\nreplan posed {r.t:.2f} s: {then}" + (f"\nfallback: {r.fallback}" if r.fallback else "")
