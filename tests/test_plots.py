"""The figures: drawn without pyplot, so jaxho never switches the user's matplotlib backend."""

import os
import subprocess
import sys

DRAW_A_MISSION = """
import sys
from types import SimpleNamespace
import matplotlib
import matplotlib.figure
import jaxho
from jaxho.formulation import formulation

cfg = jaxho.load_config()
task = jaxho.sample_tasks(1, seed=0, cfg=cfg)[0]
w = formulation(cfg).trajectories(jaxho.cold_start(task, cfg).w0)
guess = SimpleNamespace(x_uav=w["x_uav"], x_ugv=w["x_ugv"], handover_index=int(w["eps"].argmax()))
fig = jaxho.plot_mission(guess, sys.argv[1], labels=["cold"], title="cold start")
assert matplotlib.get_backend() == "svg", matplotlib.get_backend()
assert "matplotlib.pyplot" not in sys.modules
assert isinstance(fig, matplotlib.figure.Figure)
"""


def test_drawing_keeps_the_users_backend(tmp_path):
    png = tmp_path / "figs" / "mission.png"
    env = {**os.environ, "MPLBACKEND": "svg"}
    run = subprocess.run([sys.executable, "-c", DRAW_A_MISSION, str(png)], env=env, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    assert png.is_file() and png.stat().st_size > 10_000


def test_every_figure_returns_its_figure_and_saves_it(tmp_path, cfg):
    from types import SimpleNamespace

    import numpy as np
    from matplotlib.figure import Figure

    from jaxho import benchmark as bm
    from jaxho import plots

    runs = [[bm.Run(i, True, "Solve_Succeeded", 40 + 9 * i - d, 1.0 + i, 0.1, 1.0, 2.0, 3.0, 6.0, 10, "lstm", 1e-9)
             for i in range(6)] for d in (0, 5)]
    res = {"cold": runs[0], "warm": runs[1], "n": 6, "seed": 0, "variants": {"cold": runs[0], "lstm": runs[1]},
           "table": bm.table(*runs)}
    res["sources"] = {"lstm": res["table"]}
    history = {r: [{"epoch": k, "train": 1 / k, "val": 2 / k, "val_position_m": 0.3 / k, "lr_scale": 1.0, "p_tf": 0.5}
                   for k in (1, 2, 3)] for r in ("uav", "ugv")}

    class Store(SimpleNamespace):
        def __len__(self):
            return len(self.success)

    store = Store(success=np.array([1, 1, 0, 1]), iterations=np.array([10, 20, 30, 40]),
                  solve_time=np.array([1.0, 2.0, 3.0, 4.0]), handover_index=np.array([3, 5, 5, 7]), config=cfg)
    for name, draw in (("rain", lambda p: plots.raincloud(res, p)), ("sources", lambda p: plots.sources_figure(res, p)),
                       ("history", lambda p: plots.plot_history(history, p)),
                       ("store", lambda p: plots.plot_store_summary(store, p))):
        assert isinstance(draw(None), Figure), name
        path = tmp_path / f"{name}.png"
        assert isinstance(draw(path), Figure) and path.stat().st_size > 10_000, name


def test_a_scene_figure_draws_every_obstacle_from_above_at_the_handover(tmp_path, cfg):
    from types import SimpleNamespace

    import matplotlib.patches
    import numpy as np

    import jaxho
    from jaxho.formulation import formulation

    task = jaxho.sample_tasks(1, seed=0, cfg=cfg)[0]
    w = formulation(cfg).trajectories(jaxho.cold_start(task, cfg).w0)
    obs = np.array([[1.0, 1.0, 0.3, 0.0, 0.0], [2.0, 0.0, 0.2, 0.1, 0.2]])
    plan = SimpleNamespace(x_uav=w["x_uav"], x_ugv=w["x_ugv"], dt=w["dt"], handover_index=10, obstacles=obs)
    fig = jaxho.plot_mission(plan, tmp_path / "scene.png", labels=["cold"])
    assert len(fig.axes) == 4 and (tmp_path / "scene.png").stat().st_size > 10_000  # the view from above is axes 1
    circles = [p for p in fig.axes[1].patches if isinstance(p, matplotlib.patches.Circle)]
    t_h = w["dt"][:10].sum()
    filled = sorted((c.center, c.radius) for c in circles if c.get_fill())
    expected = sorted(((o[0] + o[3] * t_h, o[1] + o[4] * t_h), o[2]) for o in obs)
    np.testing.assert_allclose([c for c, _ in filled], [c for c, _ in expected])
    assert len(circles) == 3  # and the moving one where it starts
    free = jaxho.plot_mission(SimpleNamespace(**{**vars(plan), "obstacles": None}))
    assert len(free.axes) == 4 and not free.axes[1].patches



def _three_plans(cfg):
    """A prediction (no iterations) and two solves of one task, the second handing over where the first does."""
    from types import SimpleNamespace

    import numpy as np

    import jaxho
    from jaxho.formulation import formulation

    task = jaxho.sample_tasks(1, seed=0, cfg=cfg)[0]
    w = formulation(cfg).trajectories(jaxho.cold_start(task, cfg).w0)
    dt = np.linspace(0.05, 0.11, cfg.nlp.horizon)  # steps that differ, so index and time differ
    shifted = w["x_uav"] + np.array([0.02, -0.01, 0.0] + [0.0] * 9)
    return [SimpleNamespace(x_uav=shifted, x_ugv=w["x_ugv"], dt=dt * 1.1, handover_index=12),
            SimpleNamespace(x_uav=w["x_uav"], x_ugv=w["x_ugv"], dt=dt, handover_index=20, iterations=36,
                            total_time=0.123, status="Solve_Succeeded"),
            SimpleNamespace(x_uav=w["x_uav"], x_ugv=w["x_ugv"], dt=dt, handover_index=20, iterations=224,
                            total_time=1.66, status="Solved_To_Acceptable_Level")]


def _handover_markers(ax):
    """The hollow markers in ``ax``: ``[(x, y, marker, size)]``."""
    return [(*ln.get_xydata()[0], ln.get_marker(), ln.get_markersize()) for ln in ax.lines
            if ln.get_linestyle() == "None" and str(ln.get_markerfacecolor()) == "none"]


def test_a_mission_figure_shows_every_plan_from_above_and_against_time_none_hidden(tmp_path, cfg):
    """plot_mission: a 3-D view, a view from above and two panels against time; every plan's handover marked in
    each (a marker of its own shape, each smaller than the one before, so two plans meeting at the same place both
    show); the legend says per plan its iterations, solve time, handover time and index, mission time; the
    prediction dashed; no legend over any panel."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    import jaxho

    plans = _three_plans(cfg)
    fig = jaxho.plot_mission(plans, tmp_path / "demo.png", labels=["prediction", "warm", "cold"], title="demo")
    assert (tmp_path / "demo.png").stat().st_size > 30_000
    assert [ax.name for ax in fig.axes] == ["3d", "rectilinear", "rectilinear", "rectilinear"]
    top, alt, dist = fig.axes[1:]
    found = _handover_markers(top)
    assert len(found) == len(plans)
    for p, (x, y, _, _) in zip(plans, found):
        np.testing.assert_allclose((x, y), p.x_uav[p.handover_index, :2])
    assert len({m for _, _, m, _ in found}) == len(plans)  # a shape each
    sizes = [s for _, _, _, s in found]
    assert all(a > b for a, b in zip(sizes, sizes[1:]))  # the later ones inside the earlier: none hidden
    times = [np.concatenate([[0.0], np.cumsum(p.dt)]) for p in plans]
    for ax, y_of in ((alt, lambda p: p.x_uav[:, 2]), (dist, None)):
        found = _handover_markers(ax)
        np.testing.assert_allclose([x for x, _, _, _ in found], [t[p.handover_index] for t, p in zip(times, plans)])
        if y_of is not None:
            np.testing.assert_allclose([y for _, y, _, _ in found], [y_of(p)[p.handover_index] for p in plans])
        ends = sorted(ln.get_xdata()[0] for ln in ax.lines if ln.get_marker() == "|")
        np.testing.assert_allclose(ends, sorted(t[-1] for t in times))  # each mission's end
    assert dist.get_xlabel() == "time [s]"
    assert [ln.get_linestyle() for ln in top.lines[:2]] == ["--", "--"]  # the prediction's UAV and UGV paths
    assert {ln.get_linestyle() for ln in top.lines[2:6]} == {"-"}
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    for p, text in zip(plans, texts):
        t = np.concatenate([[0.0], np.cumsum(p.dt)])
        assert f"handover t={t[p.handover_index]:.2f} s (k={p.handover_index})" in text, text
        assert f"mission {t[-1]:.2f} s" in text, text
    assert texts[0].startswith("prediction: handover") and " it" not in texts[0]
    assert texts[1].startswith("warm: 36 it, 0.12 s, handover") and "Solve_Succeeded" not in texts[1]
    assert texts[2].startswith("cold: 224 it, 1.66 s") and texts[2].endswith("Solved_To_Acceptable_Level")
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    r = canvas.get_renderer()
    for legend in fig.legends:
        box = legend.get_window_extent(r)
        assert box.x0 >= 0 and box.y0 >= 0 and box.x1 <= fig.bbox.x1 and box.y1 <= fig.bbox.y1
        assert not any(box.overlaps(ax.get_window_extent(r)) for ax in fig.axes[1:])
        assert not box.overlaps(fig.axes[0].get_tightbbox(r))


def test_a_mission_figure_without_every_plans_steps_is_drawn_against_the_node_index(cfg):
    from types import SimpleNamespace

    import numpy as np

    import jaxho

    p, q, _ = _three_plans(cfg)
    fig = jaxho.plot_mission([SimpleNamespace(x_uav=p.x_uav, x_ugv=p.x_ugv, handover_index=12), q])
    assert fig.axes[3].get_xlabel() == "node k"
    np.testing.assert_allclose([x for x, _, _, _ in _handover_markers(fig.axes[3])], [12, 20])
    assert [t.get_text() for t in fig.legends[0].get_texts()][0] == "plan 0: handover k=12"


SHOW_IN_IPYTHON = """
import sys
from types import SimpleNamespace
from IPython.core.interactiveshell import InteractiveShell
import jaxho

shell = InteractiveShell.instance()  # a plain IPython session: no inline backend, no pyplot
from jaxho.formulation import formulation

cfg = jaxho.load_config()
task = jaxho.sample_tasks(1, seed=0, cfg=cfg)[0]
w = formulation(cfg).trajectories(jaxho.cold_start(task, cfg).w0)
fig = jaxho.plot_mission(SimpleNamespace(x_uav=w["x_uav"], x_ugv=w["x_ugv"], handover_index=20), labels=["cold"])
data, _ = shell.display_formatter.format(fig)
assert "image/png" in data and data["image/png"][:4] == b"\\x89PNG", sorted(data)
assert "matplotlib.pyplot" not in sys.modules
"""


def test_a_figure_is_shown_as_an_image_by_ipython_without_pyplot():
    """IPython's inline formatter for figures exists only once pyplot is imported; jaxho's figures render themselves."""
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    run = subprocess.run([sys.executable, "-c", SHOW_IN_IPYTHON], env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]


def test_the_latency_timeline_draws_every_replan_where_and_as_it_happened(tmp_path):
    """plot_latency: a bar per solved replan from its posing time, its solve time long; a dot at each adoption, a red
    cross at a missed deadline (posing time plus the latency), a tick for a plan kept by rule."""
    import numpy as np
    from matplotlib.colors import to_rgba

    from jaxho.closed_loop import ClosedLoop, Replan
    from jaxho.plots import plot_latency

    reps = [Replan(0.0, "surrogate", 80, 0.44, "Solve_Succeeded", False, [("surrogate",)], adopted_at=0.0),
            Replan(0.0, "shifted", 21, 0.11, "Solve_Succeeded", False, [("shifted",)], adopted_at=0.2),
            Replan(0.2, "none", 90, 0.35, "missed", False, [("shifted",)], missed=True),
            Replan(0.4, "none", 0, 0.0, "committed", False, []),
            Replan(0.6, "cold", 40, 0.15, "Solve_Succeeded", True, [("shifted",), ("cold",)], adopted_at=0.8)]
    res = ClosedLoop(True, False, 0.1, 0.5, 0.01, np.inf, np.linspace(0, 1, 5), np.zeros((5, 12)), np.zeros((5, 4)),
                     reps, [], np.zeros((5, 0, 2)), np.zeros(0), 0.2, "measured")
    fig = plot_latency(res, tmp_path / "latency.png")
    assert (tmp_path / "latency.png").stat().st_size > 5_000
    ax = fig.axes[0]
    bars = sorted(ax.patches, key=lambda b: b.get_y())
    np.testing.assert_allclose([(b.get_x(), b.get_width()) for b in bars], [(0.0, 0.44), (0.0, 0.11), (0.2, 0.35), (0.6, 0.15)])
    assert bars[2].get_facecolor() == to_rgba("tab:red")  # the miss
    dots = {(float(x), float(y)) for ln in ax.lines if ln.get_marker() == "o" for x, y in ln.get_xydata()}
    assert dots == {(0.0, 0.0), (0.2, 1.0), (0.8, 4.0)}  # where each new plan took over
    crosses = [tuple(ln.get_xydata()[0]) for ln in ax.lines if ln.get_marker() == "x"]
    np.testing.assert_allclose(crosses, [(0.2 + 0.2, 2.0)])
    assert any(ln.get_marker() == "|" for ln in ax.lines)
    assert "1 missed" in ax.get_title()


def _sources_result():
    """A benchmark result with long source names and iterations over a span (30 to 700) where matplotlib's own log
    ticks labelled ``3×10^1``, ``4×10^1``, ... ran into each other."""
    from jaxho import benchmark as bm

    names = ["lstm", "surrogate+nearest multipliers (dual3)", "nearest mission (train store, k=1)",
             "oracle: the cold solution itself, cold options (paper)", "oracle + duals"]
    its = [30, 45, 60, 90, 140, 210, 330, 500, 700]

    def runs(j, source):
        return [bm.Run(i, True, "Solve_Succeeded", max(it - 3 * j, 1), 1.0 + i, 0.1, 1.0, 2.0, 3.0, 6.0, 10, source)
                for i, it in enumerate(its)]

    variants = {k: runs(j, k) for j, k in enumerate(["cold", *names])}
    table = bm.table(variants["cold"], variants["lstm"])
    sources = {k: {**bm.table(variants["cold"], variants[k]), "speedup_ratio_of_means": s}
               for k, s in zip(names, [2.67, 12.5, 1.97, 40.0, 15.13])}
    return {"cold": variants["cold"], "warm": variants["lstm"], "n": len(its), "seed": 0, "variants": variants,
            "table": table, "sources": sources}


def _drawn_texts(fig):
    """``fig`` drawn on an Agg canvas: its renderer, and every text it shows (tick labels, axis labels, titles, texts)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    texts = [*fig.texts] + [t for ax in fig.axes for t in (*_shown(ax.xaxis), *_shown(ax.yaxis), ax.xaxis.label,
                                                            ax.yaxis.label, ax.title, *ax.texts)]
    return canvas.get_renderer(), [t for t in texts if t.get_visible() and t.get_text().strip()]


def _shown(axis):
    """The tick labels ``axis`` draws: those with a text, at a tick inside its view (matplotlib keeps labels of the
    locator's ticks beyond the view, not drawn)."""
    lo, hi = sorted(axis.get_view_interval())
    at = 0 if axis.axis_name == "x" else 1
    return [t for t in axis.get_ticklabels(which="both") if t.get_visible() and t.get_text().strip()
            and lo - 1e-9 * abs(hi - lo) <= t.get_position()[at] <= hi + 1e-9 * abs(hi - lo)]


def _overlapping(axis, r):
    """The pairs of ``axis``'s shown tick labels whose rendered boxes overlap."""
    shown = _shown(axis)
    boxes = [t.get_window_extent(r) for t in shown]
    return [(shown[i].get_text(), shown[j].get_text()) for i in range(len(boxes)) for j in range(i + 1, len(boxes))
            if boxes[i].overlaps(boxes[j])]


def test_the_benchmark_figures_keep_every_label_apart_and_inside():
    """sources_figure with long source names: no two tick labels overlap (the sources' names on the left, the log
    axis's numbers), every bar's label lies inside its axes, and no text leaves the figure; raincloud likewise."""
    from jaxho import plots

    res = _sources_result()
    fig = plots.sources_figure(res)
    r, texts = _drawn_texts(fig)
    boxes, bars = fig.axes
    for axis in (boxes.yaxis, boxes.xaxis, bars.xaxis):
        assert not _overlapping(axis, r)
    assert [t.get_text().replace("\n", " ") for t in _shown(boxes.yaxis)] == ["cold", *res["sources"]]
    assert not _shown(bars.yaxis)  # the names once, on the left
    assert len(bars.texts) == len(res["sources"]) + 1
    inside = bars.get_window_extent(r)
    for t in bars.texts:
        box = t.get_window_extent(r)
        assert inside.x0 <= box.x0 and box.x1 <= inside.x1, t.get_text()
    for t in texts:
        box = t.get_window_extent(r)
        assert 0 <= box.x0 and box.x1 <= fig.bbox.x1 and 0 <= box.y0 and box.y1 <= fig.bbox.y1, t.get_text()

    fig = plots.raincloud(res)
    r, texts = _drawn_texts(fig)
    ax = fig.axes[0]
    assert not _overlapping(ax.yaxis, r) and not _overlapping(ax.xaxis, r)
    assert [t.get_text() for t in _shown(ax.yaxis)][:3] == ["50", "100", "200"]  # plain numbers
    for t in texts:
        box = t.get_window_extent(r)
        assert 0 <= box.x0 and box.x1 <= fig.bbox.x1 and 0 <= box.y0 and box.y1 <= fig.bbox.y1, t.get_text()
