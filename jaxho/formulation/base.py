"""The part every formulation shares: the NLP's assembly, the boxes, starts from trajectories.

A formulation says what its stage holds (:meth:`Formulation.layout`), how its variables read as the
mission's trajectories (:meth:`Formulation.symbols` for the NLP, :meth:`Formulation.trajectories` for a
point), which rows a stage has beyond the dynamics (:meth:`Formulation.stage_rows`) and how a start is
timed and handed over; the assembly (dynamics gaps, start/goal, obstacles, cost) is the same for all.
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from ..config import Config
from ..cost import OBJECTIVE_KEYS
from ..guess import Guess, fit_inputs, push_clear
from ..layout import NU_UAV, NX_UAV, NX_UGV, Layout, symbolic
from ..tasks import SLICES, TASK_DIM, validate_task

#: the [nlp] keys that say what a point of the NLP means, beside the objective's: a model or a store made
#: under one is refused under another (:func:`mismatch`)
MESH_KEYS = ("mesh", "horizon", "handover_node", "phase_breaks")


def identity(cfg: Config) -> dict[str, Any]:
    """The [nlp] values that define the formulation and its objective (the keys a "phases" mesh ignores
    are left out of a per-node one's)."""
    keys = ("mesh", "horizon") if cfg.nlp.mesh == "per-node" else MESH_KEYS
    return {k: getattr(cfg.nlp, k) for k in (*keys, *OBJECTIVE_KEYS)}


def mismatch(mine: Config, theirs: Config, what: str = "model") -> str | None:
    """``None`` if a result made under ``theirs`` (a model, a store) serves ``mine``'s formulation; else one
    line naming every [nlp] value that differs, theirs first."""
    a, b = identity(mine), identity(theirs)
    keys = [k for k in a if k in b and a[k] != b[k]]  # a per-node mesh has no handover node to compare
    if not keys:
        return None
    return ", ".join(f"nlp.{k} {b[k]!r} ({what}) vs {a[k]!r} (planner)" for k in keys)


def differs_in_mesh(mine: Config, theirs: Config) -> bool:
    """Whether the two configs' formulations differ (not only their objectives)."""
    a, b = identity(mine), identity(theirs)
    return any(k in a and k in b and a[k] != b[k] for k in MESH_KEYS)


def worst_row(g: np.ndarray, lbg: np.ndarray, ubg: np.ndarray, names: list[str]) -> tuple[float, str]:
    """The largest violation of ``lbg <= g <= ubg`` and the name of its row (``(0.0, "")`` if none)."""
    g = np.asarray(g, dtype=np.float64).reshape(-1)
    viol = np.maximum(np.maximum(lbg - g, g - ubg), 0.0)
    viol[~np.isfinite(viol)] = np.inf  # a NaN row is the worst
    i = int(np.argmax(viol))
    return (float(viol[i]), names[i]) if viol[i] > 0 else (0.0, "")


class Formulation:
    """One transcription of the handover mission into an NLP (subclasses: the meshes)."""

    #: the stage's fields (:class:`jaxho.layout.Layout`)
    FIELDS: tuple[tuple[str, int, int], ...] = ()

    def __init__(self, cfg: Config):
        self.cfg = cfg
        self.N = cfg.nlp.horizon

    def __repr__(self) -> str:
        return f"{type(self).__name__}(mesh={self.cfg.nlp.mesh!r}, N={self.N})"

    # ------------------------------------------------------------------ variables and rows
    def stage_rows_count(self) -> tuple[int, ...] | None:
        """Rows per stage (``None``: the layout's default)."""
        return None

    def layout(self, obstacles: int = 0, elastic: bool = False) -> Layout:
        return Layout(self.N, equalities=self.cfg.nlp.boundary == "equalities", obstacles=obstacles,
                      elastic=elastic, fields=self.FIELDS, stage_rows=self.stage_rows_count())

    def symbols(self, layout: Layout, w) -> dict[str, Any]:
        """The NLP's trajectories as CasADi matrices of ``w``: ``x_uav (N+1, 12)``, ``x_ugv (N+1, 4)``,
        ``u_uav (N, 4)``, ``u_ugv (N, 2)``, ``dt (N, 1)``, ``kappa (N+1, 1)`` (a constant where it is no
        variable), and the formulation's own fields."""
        return {name: symbolic(layout, w, name) for name in layout.names}

    def stage_rows(self, layout: Layout, s: dict[str, Any], gap_uav, gap_ugv, F: dict) -> tuple[Any, np.ndarray, np.ndarray]:
        """The stages' rows, stage by stage, from the dynamics gaps ``gap_uav (12, N)``, ``gap_ugv (4, N)``:
        ``(g, lbg, ubg)``."""
        raise NotImplementedError

    def build_nlp(self, backend: str = "translate", obstacles: int = 0):
        """Variables, rows and cost, in this formulation's layout (:func:`jaxho.formulation.build_nlp` says what a
        scene NLP adds)."""
        from ..obstacles import WIDTH as OB_WIDTH
        from ..obstacles import scene_rows
        from ..ocp import BACKENDS, NLP, dynamics_gaps, stage_functions, to_casadi

        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        cfg, N = self.cfg, self.N
        layout = self.layout(obstacles, elastic=bool(obstacles) and cfg.obstacles.slack_weight > 0)
        Sym = ca.SX if backend == "translate" else ca.MX
        w, p = Sym.sym("w", layout.n_w), Sym.sym("p", TASK_DIM + OB_WIDTH * obstacles)
        F = stage_functions(cfg)
        s = self.symbols(layout, w)
        keep: list = []
        gap_uav, gap_ugv = dynamics_gaps(cfg, backend, s, F, keep)
        g, lbg, ubg = self.stage_rows(layout, s, gap_uav, gap_ugv, F)
        xa, xg, dt = s["x_uav"], s["x_ugv"], s["dt"]
        if layout.equalities:
            pairs = [(xg[0, :].T, "ugv_start"), (xa[0, :].T, "uav_start"), (xg[N, :].T, "ugv_goal"), (xa[N, :].T, "uav_goal")]
            g = ca.vertcat(g, *[v - p[SLICES[name].start:SLICES[name].stop] for v, name in pairs])
            lbg, ubg = np.concatenate([lbg, np.zeros(TASK_DIM)]), np.concatenate([ubg, np.zeros(TASK_DIM)])
        if obstacles:  # node times as variables keep every obstacle row local (a sum of steps would couple them all)
            t = w[layout.time_index().tolist()]
            rows = to_casadi(lambda xa, xg, t, dt, ob: scene_rows(xa, xg, t, dt, ob, cfg),
                             [np.zeros((N + 1, NX_UAV)), np.zeros((N + 1, NX_UGV)), np.zeros(N + 1), np.zeros(N),
                              np.zeros((obstacles, OB_WIDTH))],
                             "obstacle_rows", ["x_uav", "x_ugv", "t", "dt", "obstacles"], ["rows"])
            ob = ca.reshape(p[TASK_DIM:], OB_WIDTH, obstacles).T  # row-major (m, 5) from the flat parameter
            r = rows(xa, xg, t, dt, ob)
            if layout.elastic:  # rows + slack >= 0, slack >= 0 and weighted in the cost: never locally infeasible
                r = r + w[layout.slack_index().tolist()]
            g = ca.vertcat(g, t[1:] - t[:-1] - dt, r)
            lbg = np.concatenate([lbg, np.zeros(N + layout.n_obstacle_rows)])
            ubg = np.concatenate([ubg, np.zeros(N), np.full(layout.n_obstacle_rows, np.inf)])
        f = ca.sum1(F["cost"](xa, s["kappa"], dt))
        if layout.elastic:
            f = f + cfg.obstacles.slack_weight * ca.sum1(w[layout.slack_index().tolist()])
        assert g.size1() == layout.n_g, (g.size1(), layout.n_g)
        return NLP(layout, cfg, backend, w, p, f, g, lbg, ubg, keep)

    def own_bounds(self, task: np.ndarray, handed_over: bool) -> tuple[dict, dict]:
        """The bounds of the formulation's own fields (beyond states and inputs)."""
        raise NotImplementedError

    def bounds(self, task: np.ndarray, layout: Layout, handed_over: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``lbw, ubw`` for a task: the state and input boxes of docs/formulation.md §1 at every node and step,
        the formulation's own (:meth:`own_bounds`) and, with ``boundary = "bounds"``, the task's start and goal
        states as fixed variables; a scene NLP's node times and slacks after them."""
        task = validate_task(task, self.cfg)
        N, u, g = self.N, self.cfg.uav, self.cfg.ugv
        lo = {"x_uav": np.tile(u.state_min, (N + 1, 1)), "x_ugv": np.tile(g.state_min, (N + 1, 1)),
              "u_uav": np.full((N, NU_UAV), u.thrust_min), "u_ugv": np.tile([g.force_min, g.zeta_min], (N, 1))}
        hi = {"x_uav": np.tile(u.state_max, (N + 1, 1)), "x_ugv": np.tile(g.state_max, (N + 1, 1)),
              "u_uav": np.full((N, NU_UAV), u.thrust_max), "u_ugv": np.tile([g.force_max, g.zeta_max], (N, 1))}
        own_lo, own_hi = self.own_bounds(task, handed_over)
        lo.update(own_lo)
        hi.update(own_hi)
        if not layout.equalities:
            for arrs in (lo, hi):
                arrs["x_ugv"][0] = task[SLICES["ugv_start"]]
                arrs["x_uav"][0] = task[SLICES["uav_start"]]
                arrs["x_ugv"][N] = task[SLICES["ugv_goal"]]
                arrs["x_uav"][N] = task[SLICES["uav_goal"]]
        lbw, ubw = layout.pack(lo), layout.pack(hi)
        if layout.obstacles:  # a scene NLP's node times: t_0 = 0, then within the horizon's longest mission
            t_lo, t_hi = np.zeros(N + 1), np.full(N + 1, N * self.cfg.nlp.dt_max)
            t_hi[0] = 0.0
            lbw, ubw = np.concatenate([lbw, t_lo]), np.concatenate([ubw, t_hi])
            if layout.elastic:
                lbw = np.concatenate([lbw, np.zeros(layout.n_obstacle_rows)])
                ubw = np.concatenate([ubw, np.full(layout.n_obstacle_rows, np.inf)])
        return lbw, ubw

    def stage_row_names(self, k: int) -> list[str]:
        """What each of stage ``k``'s rows is, in order."""
        raise NotImplementedError

    def row_names(self, layout: Layout) -> list[str]:
        """A name for every row of the NLP of ``layout`` (what a failed solve's worst row was, :func:`worst_row`)."""
        from ..obstacles import ROBOTS
        from ..states import STATE_NAMES, TASK_PARTS

        N = self.N
        names = [f"stage {k}: {n}" for k in range(N) for n in self.stage_row_names(k)]
        if layout.equalities:
            names += [f"{part} = task ({e})" for part, robot in TASK_PARTS for e in STATE_NAMES[robot]]
        if layout.obstacles:
            names += [f"node time t_{k + 1} - t_{k} - dt_{k}" for k in range(N)]
            names += [f"obstacle {j} clear of the {robot.upper()} (segment {s // 2} of 2N, end {e})"
                      for robot in ROBOTS for j in range(layout.obstacles) for e in range(2) for s in range(2 * N)]
        assert len(names) == layout.n_g, (len(names), layout.n_g)
        return names

    def row_bounds(self, lbg: np.ndarray, ubg: np.ndarray, handed_over: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """The rows' bounds of one solve (the NLP's own, ``handed_over``: with no handover left)."""
        return lbg, ubg

    # ------------------------------------------------------------------ points <-> trajectories
    def trajectories(self, w: np.ndarray) -> dict[str, np.ndarray]:
        """A point ``w`` (of the obstacle-free NLP, or a scene NLP's: its node times and slacks are ignored)
        as the mission's trajectories: ``x_uav, x_ugv, kappa, u_uav, u_ugv, eps, nu, dt`` in the per-node
        shapes (:data:`jaxho.layout.FIELDS`)."""
        raise NotImplementedError

    def point(self, fields: dict[str, np.ndarray]) -> np.ndarray:
        """Trajectories (the keys of :meth:`trajectories`) as a point of this NLP; the inverse of
        :meth:`trajectories` on the points of this formulation."""
        raise NotImplementedError

    def handed_over(self, guess: Guess) -> Guess:
        """``guess`` as a start of a solve with no handover left (``planner.solve(..., handed_over=True)``)."""
        return guess

    # ------------------------------------------------------------------ starts
    def cold_start(self, task: np.ndarray, obstacles: np.ndarray | None = None) -> Guess:
        raise NotImplementedError

    def step_groups(self) -> tuple[tuple[int, ...], int | None]:
        """Which nodes begin a new step length (node ``k + 1`` listed: ``dt_k+1`` is free of ``dt_k``) and the node of a
        handover row on the states (``None``: none), as :mod:`jaxho.repair` projects a start onto the model."""
        raise NotImplementedError

    def project_steps(self, dt: np.ndarray) -> np.ndarray:
        """Steps ``(N,)`` (already in their box) moved onto this formulation's mesh."""
        return dt

    def handover(self, x_uav: np.ndarray, x_ugv: np.ndarray) -> dict[str, np.ndarray]:
        """A start's ``kappa, eps, nu`` for these states."""
        raise NotImplementedError

    #: ``(N1, N)`` where the mesh is two legs meeting at node ``N1`` (a scene's corridors, :mod:`jaxho.corridor`)
    legs: tuple[int, int] | None = None

    def start(self, task: np.ndarray, x_uav: np.ndarray, x_ugv: np.ndarray, dt: np.ndarray, source: str = "trajectory",
              init_time: float = 0.0, obstacles: np.ndarray | None = None, bend: bool = False) -> Guess:
        """A full start from trajectories (a prediction, a stored or retrieved mission; docs/formulation.md §5).

        The task's own start and goal states at ``k = 0`` and ``k = N``; states and ``dt`` clipped to their
        boxes and the steps moved onto the mesh (:meth:`project_steps`); with ``obstacles`` (a scene) timed to
        where no obstacle holds a goal and moved out of them (:func:`jaxho.guess.push_clear`); inputs by
        finite-difference inverse dynamics refined by Gauss-Newton on each RK2 step, clipped; the handover
        variables by :meth:`handover`. ``init_time`` is added to the time this takes. ``bend`` (a prediction in a
        scene, formulations with :attr:`legs`): a start that passes through an obstacle is first moved into the
        corridor nearest to it (:func:`jaxho.corridor.bend`)."""
        t0 = time.perf_counter()
        task = validate_task(task, self.cfg)
        N, u, g = self.N, self.cfg.uav, self.cfg.ugv
        xa = np.array(x_uav, dtype=np.float64, copy=True)
        xg = np.array(x_ugv, dtype=np.float64, copy=True)
        if xa.shape != (N + 1, NX_UAV) or xg.shape != (N + 1, NX_UGV) or np.shape(dt) != (N,):
            raise ValueError(f"trajectories need shapes ({N + 1}, {NX_UAV}), ({N + 1}, {NX_UGV}), ({N},); "
                             f"got {xa.shape}, {xg.shape}, {np.shape(dt)}")
        xa[0], xa[N] = task[SLICES["uav_start"]], task[SLICES["uav_goal"]]
        xg[0], xg[N] = task[SLICES["ugv_start"]], task[SLICES["ugv_goal"]]
        xa = np.clip(xa, u.state_min, u.state_max)
        xg = np.clip(xg, g.state_min, g.state_max)
        dt = self.project_steps(np.clip(np.asarray(dt, dtype=np.float64), self.cfg.nlp.dt_min, self.cfg.nlp.dt_max))
        if bend and obstacles is not None and len(obstacles) and self.legs is not None:
            from ..corridor import bend as into_corridor

            bent = into_corridor(task, obstacles, self.cfg, xa, xg, dt, *self.legs)
            if bent is not None:
                xa, xg, dt = bent
                xa = np.clip(xa, u.state_min, u.state_max)
                xg = np.clip(xg, g.state_min, g.state_max)
        push_clear(xa, xg, dt, obstacles, self.cfg)
        ua, ug = fit_inputs(xa, xg, dt, self.cfg)
        warm = self.cfg.warm
        if warm.repair and obstacles is None:  # onto the RK2 model (jaxho.repair); a scene's start keeps its push-out
            from ..repair import Structure, repair

            r = repair(task[None], xa[None], xg[None], dt[None], ua[None], ug[None], self.cfg, Structure(*self.step_groups()))
            xa, xg, ua, ug, dt = r.x_uav[0], r.x_ugv[0], r.u_uav[0], r.u_ugv[0], r.dt[0]
        fields = {"x_uav": xa, "x_ugv": xg, "u_uav": ua, "u_ugv": ug, "dt": dt, **self.handover(xa, xg)}
        w0 = self.point(fields)
        lam_x = lam_g = None
        if warm.duals == "least-squares" and obstacles is None:
            lam_x, lam_g = self.duals(task, w0)
        return Guess(w0, source=source, lam_x0=lam_x, lam_g0=lam_g, init_time=init_time + time.perf_counter() - t0)

    def duals(self, task: np.ndarray, w0: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Multipliers fitted to the point ``w0`` (``[warm] duals = "least-squares"``, :func:`jaxho.repair.least_squares_duals`);
        ``(None, None)`` where the formulation has no such fit."""
        return None, None

    def shifted(self, sol, elapsed: float, task: np.ndarray, obstacles=None, duals: bool = False,
                new_handover: bool = False) -> Guess:
        """A replan's start: the plan ``sol`` moved ``elapsed`` seconds on (docs/formulation.md §10)."""
        raise NotImplementedError
