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

cfg = jaxho.load_config()
task = jaxho.sample_tasks(1, seed=0, cfg=cfg)[0]
layout = jaxho.Layout(cfg.nlp.horizon)
w = layout.unpack(jaxho.cold_start(task, cfg, layout).w0)
guess = SimpleNamespace(x_uav=w["x_uav"], x_ugv=w["x_ugv"], handover_index=cfg.nlp.horizon // 2)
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

    task = jaxho.sample_tasks(1, seed=0, cfg=cfg)[0]
    layout = jaxho.Layout(cfg.nlp.horizon)
    w = layout.unpack(jaxho.cold_start(task, cfg, layout).w0)
    obs = np.array([[1.0, 1.0, 0.3, 0.0, 0.0], [2.0, 0.0, 0.2, 0.1, 0.2]])
    plan = SimpleNamespace(x_uav=w["x_uav"], x_ugv=w["x_ugv"], dt=w["dt"], handover_index=10, obstacles=obs)
    fig = jaxho.plot_mission(plan, tmp_path / "scene.png", labels=["cold"])
    assert len(fig.axes) == 2 and (tmp_path / "scene.png").stat().st_size > 10_000
    circles = [p for p in fig.axes[1].patches if isinstance(p, matplotlib.patches.Circle)]
    t_h = w["dt"][:10].sum()
    filled = sorted((c.center, c.radius) for c in circles if c.get_fill())
    expected = sorted(((o[0] + o[3] * t_h, o[1] + o[4] * t_h), o[2]) for o in obs)
    np.testing.assert_allclose([c for c, _ in filled], [c for c, _ in expected])
    assert len(circles) == 3  # and the moving one where it starts
    assert len(jaxho.plot_mission(SimpleNamespace(**{**vars(plan), "obstacles": None})).axes) == 1


SHOW_IN_IPYTHON = """
import sys
from types import SimpleNamespace
from IPython.core.interactiveshell import InteractiveShell
import jaxho

shell = InteractiveShell.instance()  # a plain IPython session: no inline backend, no pyplot
cfg = jaxho.load_config()
task = jaxho.sample_tasks(1, seed=0, cfg=cfg)[0]
layout = jaxho.Layout(cfg.nlp.horizon)
w = layout.unpack(jaxho.cold_start(task, cfg, layout).w0)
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
