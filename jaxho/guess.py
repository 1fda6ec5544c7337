"""Initial guesses: everything IPOPT starts from, as a full point of the NLP.

A :class:`Guess` is a flat primal start ``w0`` in the layout of :mod:`jaxho.layout`, optionally with
multipliers, and the time it took to make. The cold start of SPEC section 2 lives here; learned
and retrieved guesses build on the same type.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import Config
from .layout import NU_UGV, Layout
from .tasks import SLICES, validate_task


@dataclass(frozen=True)
class Guess:
    """A full NLP start. ``lam_x0``/``lam_g0`` are optional multiplier guesses."""

    w0: np.ndarray
    source: str = "custom"
    lam_x0: np.ndarray | None = None
    lam_g0: np.ndarray | None = None
    init_time: float = 0.0

    def check(self, layout: Layout) -> "Guess":
        w0 = np.asarray(self.w0, dtype=np.float64).reshape(-1)
        if w0.size != layout.n_w:
            raise ValueError(f"guess has {w0.size} entries, the NLP has {layout.n_w}")
        if not np.all(np.isfinite(w0)):
            bad = int(np.flatnonzero(~np.isfinite(w0))[0])
            raise ValueError(f"guess entry {bad} is not finite")
        for name, lam, n in (("lam_x0", self.lam_x0, layout.n_w), ("lam_g0", self.lam_g0, layout.n_g)):
            if lam is not None and np.asarray(lam).size != n:
                raise ValueError(f"{name} has {np.asarray(lam).size} entries, expected {n}")
        return self


def cold_start(task: np.ndarray, cfg: Config, layout: Layout) -> Guess:
    """SPEC section 2's fixed baseline start.

    States linearly interpolated from start to goal over ``k = 0..N``; rotors at hover thrust,
    ``f_ugv = zeta = 0``; ``dt_k = T0 / N`` with ``T0 = clip(max(|dp_uav|, |dp_ugv|) / v0,
    N dt_min, N dt_max)``; ``kappa_k = 1`` for ``k <= N/2`` and 0 after, ``eps_{N/2} = 1``, ``nu = 0``.
    """
    task = validate_task(task, cfg)
    N, nlp = layout.N, cfg.nlp
    s = np.linspace(0.0, 1.0, N + 1)[:, None]
    a0, aN = task[SLICES["uav_start"]], task[SLICES["uav_goal"]]
    g0, gN = task[SLICES["ugv_start"]], task[SLICES["ugv_goal"]]
    dist = max(np.linalg.norm(aN[:3] - a0[:3]), np.linalg.norm(gN[:2] - g0[:2]))
    T0 = float(np.clip(dist / nlp.cold_speed, N * nlp.dt_min, N * nlp.dt_max))
    half = N // 2
    kappa = (np.arange(N + 1) <= half).astype(float)
    eps = np.zeros(N)
    eps[half] = 1.0
    fields = {
        "x_uav": a0 + s * (aN - a0),
        "x_ugv": g0 + s * (gN - g0),
        "kappa": kappa,
        "u_uav": np.full((N, 4), cfg.uav.hover_thrust),
        "u_ugv": np.zeros((N, NU_UGV)),
        "eps": eps,
        "nu": np.zeros(N),
        "dt": np.full(N, T0 / N),
    }
    return Guess(layout.pack(fields), source="cold")
