"""Figures: a mission in 3-D (both robots' paths and the handover point)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

STYLES = {"cold": "-", "warm": "-", "prediction": "--"}


def plot_mission(solutions: Sequence | object, path: str | Path | None = None, labels: Sequence[str] | None = None,
                 title: str | None = None, height: float = 0.5):
    """Draw one or more solutions of the same task in 3-D; returns the figure, saves it if ``path``.

    Each item needs ``x_uav (N+1, 12)``, ``x_ugv (N+1, 4)`` and ``handover_index``.
    """
    sols = list(solutions) if isinstance(solutions, (list, tuple)) else [solutions]
    labels = list(labels) if labels else [getattr(s, "init_source", f"plan {i}") for i, s in enumerate(sols)]
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (s, label) in enumerate(zip(sols, labels)):
        c = colors[i % len(colors)]
        ls = STYLES.get(label, "-")
        xa, xg = np.asarray(s.x_uav), np.asarray(s.x_ugv)
        ax.plot(xa[:, 0], xa[:, 1], xa[:, 2], ls, color=c, marker=".", ms=3, label=f"UAV ({label})")
        ax.plot(xg[:, 0], xg[:, 1], np.zeros(len(xg)), ls, color=c, alpha=0.6, lw=2, label=f"UGV ({label})")
        g = int(s.handover_index)
        ax.scatter([xa[g, 0]], [xa[g, 1]], [xa[g, 2]], color=c, marker="*", s=160, edgecolor="k",
                   label=f"handover k={g} ({label})")
        ax.plot([xg[g, 0]] * 2, [xg[g, 1]] * 2, [0, height], ":", color=c)
    s0 = sols[0]
    xa, xg = np.asarray(s0.x_uav), np.asarray(s0.x_ugv)
    ax.scatter(*xa[0, :3], color="k", marker="o", label="UAV start")
    ax.scatter(*xa[-1, :3], color="k", marker="X", label="UAV goal")
    ax.scatter(xg[0, 0], xg[0, 1], 0, color="gray", marker="o", label="UGV start")
    ax.scatter(xg[-1, 0], xg[-1, 1], 0, color="gray", marker="X", label="UGV goal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    if title:
        ax.set_title(title)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return fig
