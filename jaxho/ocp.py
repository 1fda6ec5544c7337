"""The handover NLP (docs/formulation.md §2), built once as CasADi expressions of ``(w, p)``.

The dynamics, the handover coupling and the cost are the ``jax.numpy`` functions of
:mod:`jaxho.dynamics`, :mod:`jaxho.handover` and :mod:`jaxho.cost`, reaching CasADi through
:mod:`jaxho.casadi_bridge`: translated to SX by default (``backend="translate"``), or, for the
dynamics, as one :class:`~jaxho.casadi_bridge.JaxCallback` over all stages (``backend="callback"``,
an MX graph). The task ``p`` is the NLP parameter, so one built solver serves every task; its start
and goal states enter either as fixed bounds (``nlp.boundary = "bounds"``) or as equalities on ``p``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from . import cost, dynamics, handover
from . import obstacles as obstacle_rows
from .casadi_bridge import JaxCallback, to_casadi
from .config import Config
from .layout import NU_UAV, NU_UGV, NX_UAV, NX_UGV, Layout, symbolic
from .tasks import SLICES, TASK_DIM, validate_task

BACKENDS = ("translate", "callback")


@dataclass
class NLP:
    """The symbolic problem and its task-independent constraint bounds."""

    layout: Layout
    cfg: Config
    backend: str
    w: Any
    p: Any
    f: Any
    g: Any
    lbg: np.ndarray
    ubg: np.ndarray
    keep: list = field(default_factory=list)  # CasADi callbacks must outlive the graph

    def problem(self) -> dict[str, Any]:
        return {"x": self.w, "p": self.p, "f": self.f, "g": self.g}

    def functions(self) -> ca.Function:
        """``(w, p) -> (f, g)`` as one CasADi function, for evaluation and tests."""
        return ca.Function("nlp", [self.w, self.p], [self.f, self.g], ["w", "p"], ["f", "g"])


def stage_functions(cfg: Config) -> dict[str, ca.Function]:
    """The translated JAX pieces: the RK2 steps (``nlp.substeps`` sub-steps, :func:`jaxho.dynamics.discrete_steps`),
    complementarity and cost, as SX functions."""
    N, h = cfg.nlp.horizon, cfg.nlp.handover_height
    zx_uav, zx_ugv = np.zeros(NX_UAV), np.zeros(NX_UGV)
    uav, ugv = dynamics.discrete_steps(cfg)
    return {
        "uav_step": to_casadi(uav, [zx_uav, np.zeros(NU_UAV), 0.0], "uav_step", ["x", "u", "dt"], ["x_next"]),
        "ugv_step": to_casadi(ugv, [zx_ugv, np.zeros(NU_UGV), 0.0], "ugv_step", ["x", "u", "dt"], ["x_next"]),
        "complementarity": to_casadi(lambda xa, xg, e, n: handover.complementarity(xa, xg, e, n, h),
                                     [zx_uav, zx_ugv, 0.0, 0.0], "complementarity",
                                     ["x_uav", "x_ugv", "eps", "nu"], ["c"]),
        "cost": to_casadi(lambda xa, ka, dt: cost.cost_terms(xa, ka, dt, cfg.nlp),
                          [np.zeros((N + 1, NX_UAV)), np.zeros(N + 1), np.zeros(N)], "cost",
                          ["x_uav", "kappa", "dt"], ["terms"]),
    }


def _dynamics_callback(cfg: Config) -> JaxCallback:
    uav, ugv = dynamics.discrete_steps(cfg)

    def stage(xa, xg, ua, ug, dt):
        return uav(xa, ua, dt[0]), ugv(xg, ug, dt[0])

    return JaxCallback("dynamics_cb", stage, [NX_UAV, NX_UGV, NU_UAV, NU_UGV, 1], [NX_UAV, NX_UGV],
                       cfg.nlp.horizon)


def build_nlp(cfg: Config, backend: str = "translate", obstacles: int = 0) -> NLP:
    """Variables, constraints and cost of docs/formulation.md §2, in the layout of :mod:`jaxho.layout`.

    ``obstacles = m > 0`` builds the scene NLP of ``m`` obstacles (§2.1): ``p`` is the task followed by
    ``m`` rows ``[x, y, radius, vx, vy]``; the node times ``t_0..t_N`` join ``w`` (after the stages) with
    the rows ``t_k+1 - t_k - dt_k = 0``, and :func:`jaxho.obstacles.scene_rows` (``>= 0``) come last.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    N = cfg.nlp.horizon
    layout = Layout(N, equalities=cfg.nlp.boundary == "equalities", obstacles=obstacles,
                    elastic=bool(obstacles) and cfg.obstacles.slack_weight > 0)
    Sym = ca.SX if backend == "translate" else ca.MX
    w, p = Sym.sym("w", layout.n_w), Sym.sym("p", TASK_DIM + obstacle_rows.WIDTH * obstacles)
    F = stage_functions(cfg)
    keep: list = []

    xa, xg, ka = (symbolic(layout, w, n) for n in ("x_uav", "x_ugv", "kappa"))  # (N+1, n)
    ua, ug = symbolic(layout, w, "u_uav"), symbolic(layout, w, "u_ugv")  # (N, n)
    eps, nu, dt = (symbolic(layout, w, n) for n in ("eps", "nu", "dt"))  # (N, 1)

    # states at stage k as columns: (n, N)
    Xa, Xg, Ua, Ug, T = xa[:N, :].T, xg[:N, :].T, ua.T, ug.T, dt.T
    if backend == "translate":
        Xa_next = F["uav_step"].map(N)(Xa, Ua, T)
        Xg_next = F["ugv_step"].map(N)(Xg, Ug, T)
    else:
        cb = _dynamics_callback(cfg)
        keep.append(cb)
        Xa_next, Xg_next = cb(Xa, Xg, Ua, Ug, T)
    gap_uav = xa[1:, :].T - Xa_next
    gap_ugv = xg[1:, :].T - Xg_next
    gap_kappa = handover.progress_gap(ka[:N], ka[1:], eps).T
    comp = F["complementarity"].map(N)(Xa, Xg, eps.T, nu.T)
    g_stage = ca.vertcat(gap_uav, gap_ugv, gap_kappa, comp)  # (18, N): column k = stage k's rows
    g = ca.vec(g_stage)
    n_stage = g_stage.size1()
    lbg = np.zeros((N, n_stage))
    ubg = np.zeros((N, n_stage))
    ubg[:, -1] = cfg.nlp.delta_c
    lbg, ubg = lbg.ravel(), ubg.ravel()
    if layout.equalities:
        pairs = [(xg[0, :].T, "ugv_start"), (xa[0, :].T, "uav_start"), (xg[N, :].T, "ugv_goal"), (xa[N, :].T, "uav_goal")]
        g_bc = ca.vertcat(*[v - p[SLICES[name].start:SLICES[name].stop] for v, name in pairs])
        g = ca.vertcat(g, g_bc)
        lbg = np.concatenate([lbg, np.zeros(TASK_DIM)])
        ubg = np.concatenate([ubg, np.zeros(TASK_DIM)])
    if obstacles:  # node times as variables keep every obstacle row local (a sum of steps would couple them all)
        t = w[layout.time_index().tolist()]
        rows = to_casadi(lambda xa, xg, t, dt, ob: obstacle_rows.scene_rows(xa, xg, t, dt, ob, cfg),
                         [np.zeros((N + 1, NX_UAV)), np.zeros((N + 1, NX_UGV)), np.zeros(N + 1), np.zeros(N),
                          np.zeros((obstacles, obstacle_rows.WIDTH))],
                         "obstacle_rows", ["x_uav", "x_ugv", "t", "dt", "obstacles"], ["rows"])
        ob = ca.reshape(p[TASK_DIM:], obstacle_rows.WIDTH, obstacles).T  # row-major (m, 5) from the flat parameter
        r = rows(xa, xg, t, dt, ob)
        if layout.elastic:  # rows + slack >= 0, slack >= 0 and weighted in the cost: never locally infeasible
            slack = w[layout.slack_index().tolist()]
            r = r + slack
        g = ca.vertcat(g, t[1:] - t[:-1] - dt, r)
        lbg = np.concatenate([lbg, np.zeros(N + layout.n_obstacle_rows)])
        ubg = np.concatenate([ubg, np.zeros(N), np.full(layout.n_obstacle_rows, np.inf)])
    f = ca.sum1(F["cost"](xa, ka, dt))
    if layout.elastic:
        f = f + cfg.obstacles.slack_weight * ca.sum1(w[layout.slack_index().tolist()])
    assert g.size1() == layout.n_g, (g.size1(), layout.n_g)
    return NLP(layout, cfg, backend, w, p, f, g, lbg, ubg, keep)


def variable_bounds(task: np.ndarray, cfg: Config, layout: Layout, handed_over: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``lbw, ubw`` for a task: the boxes of docs/formulation.md §1, ``kappa_0 = 1``, ``kappa_N = 0`` and,
    with ``boundary = "bounds"``, the task's start and goal states as fixed variables. ``handed_over``:
    the parcel is already on the UAV (a replan after the handover, §10), so ``kappa_0 = 0``: no handover
    is left, every ``eps`` is 0 and each robot flies to its goal alone, in the same NLP."""
    task = validate_task(task, cfg)
    N, u, g, nlp = layout.N, cfg.uav, cfg.ugv, cfg.nlp
    lo: dict[str, np.ndarray] = {
        "x_uav": np.tile(u.state_min, (N + 1, 1)),
        "x_ugv": np.tile(g.state_min, (N + 1, 1)),
        "kappa": np.zeros(N + 1),
        "u_uav": np.full((N, NU_UAV), u.thrust_min),
        "u_ugv": np.tile([g.force_min, g.zeta_min], (N, 1)),
        "eps": np.zeros(N),
        "nu": np.zeros(N),
        "dt": np.full(N, nlp.dt_min),
    }
    hi: dict[str, np.ndarray] = {
        "x_uav": np.tile(u.state_max, (N + 1, 1)),
        "x_ugv": np.tile(g.state_max, (N + 1, 1)),
        "kappa": np.ones(N + 1),
        "u_uav": np.full((N, NU_UAV), u.thrust_max),
        "u_ugv": np.tile([g.force_max, g.zeta_max], (N, 1)),
        "eps": np.ones(N),
        "nu": np.full(N, nlp.nu_max),
        "dt": np.full(N, nlp.dt_max),
    }
    lo["kappa"][0] = hi["kappa"][0] = 0.0 if handed_over else 1.0
    lo["kappa"][N] = hi["kappa"][N] = 0.0
    if not layout.equalities:
        for arrs in (lo, hi):
            arrs["x_ugv"][0] = task[SLICES["ugv_start"]]
            arrs["x_uav"][0] = task[SLICES["uav_start"]]
            arrs["x_ugv"][N] = task[SLICES["ugv_goal"]]
            arrs["x_uav"][N] = task[SLICES["uav_goal"]]
    lbw, ubw = layout.pack(lo), layout.pack(hi)
    if layout.obstacles:  # a scene NLP's node times: t_0 = 0, then within the horizon's longest mission
        t_lo, t_hi = np.zeros(N + 1), np.full(N + 1, N * nlp.dt_max)
        t_hi[0] = 0.0
        lbw, ubw = np.concatenate([lbw, t_lo]), np.concatenate([ubw, t_hi])
        if layout.elastic:
            lbw = np.concatenate([lbw, np.zeros(layout.n_obstacle_rows)])
            ubw = np.concatenate([ubw, np.full(layout.n_obstacle_rows, np.inf)])
    return lbw, ubw
