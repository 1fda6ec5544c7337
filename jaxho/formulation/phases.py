"""Uniform steps within phases, the robots meeting where the first phase ends (docs/formulation.md §2; why: §2.2). The default formulation.

The phases are the node ranges between ``0``, ``nlp.handover_node`` (``N1``), any ``nlp.phase_breaks`` and
``N``; within a phase every step has the same length. The step length is a state carried from node to
node, so the NLP keeps its stage structure (no variable couples every stage)::

    stage k < N: [x_uav (12), x_ugv (4), h_k | u_uav (4), u_ugv (2)]        node N: [x_uav, x_ugv, h_N]

``40 * 23 + 17 = 937`` variables. Stage ``k``'s rows: the 16 dynamics gaps with step ``h_k``; the step's
continuity ``h_k+1 - h_k = 0`` unless a phase begins at node ``k + 1``; and at stage ``N1`` the handover
``d(x_uav,N1, x_ugv,N1) <= nu_max`` (``d``: the squared distance to the point above the UGV,
:func:`jaxho.handover.distance_sq`). No ``kappa``, ``eps`` or ``nu``: the handover is at node ``N1``, so
``kappa`` is 1 up to it and 0 after (a constant of the cost) and the trajectories report ``eps_N1 = 1``.

Why: with a free step per node the optimiser carries a mission on a few steps of up to 0.5 s at which the
RK2 error does part of the work, and optima of nearly the same task lie far apart; uniform steps keep every
step short and the optimum a smooth function of the task (docs/studies.md, the well-posed formulation).
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ..guess import Guess, fit_inputs, push_clear
from ..handover import distance_sq
from ..layout import NX_UAV, NX_UGV, PHASES_FIELDS
from ..tasks import SLICES, validate_task
from .base import Formulation


def smoothstep(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Rest-to-rest progress ``s = 3 tau^2 - 2 tau^3`` and its rate ``ds/dtau`` at ``n + 1`` uniform ``tau in [0, 1]``."""
    tau = np.linspace(0.0, 1.0, n + 1)
    return 3 * tau ** 2 - 2 * tau ** 3, 6 * tau * (1 - tau)


class Phases(Formulation):
    FIELDS = PHASES_FIELDS

    def __init__(self, cfg):
        super().__init__(cfg)
        self.N1 = cfg.nlp.handover_node
        self.nodes = cfg.nlp.phase_nodes  # (0, ..., N)
        self.breaks = frozenset(self.nodes[1:-1])
        self.legs = (self.N1, self.N)

    # ------------------------------------------------------------------ variables and rows
    def stage_rows_count(self):
        return tuple(16 + (k + 1 not in self.breaks) + (k == self.N1) for k in range(self.N))

    @property
    def handover_row(self) -> int:
        """The index of the handover row in ``g`` (the last of stage ``N1``'s rows)."""
        return self.layout().stage_row_slice(self.N1).stop - 1

    def kappa(self) -> np.ndarray:
        """``(N+1,)``: 1 up to the handover node, 0 after."""
        return (np.arange(self.N + 1) <= self.N1).astype(float)

    def symbols(self, layout, w):
        s = super().symbols(layout, w)
        s["dt"] = s["h"][:self.N]
        s["kappa"] = ca.DM(self.kappa())
        return s

    def stage_rows(self, layout, s, gap_uav, gap_ugv, F):
        h, xa, xg = s["h"], s["x_uav"], s["x_ugv"]
        g, lbg, ubg = [], [], []
        for k in range(self.N):
            g += [gap_uav[:, k], gap_ugv[:, k]]
            lbg += [0.0] * 16
            ubg += [0.0] * 16
            if k + 1 not in self.breaks:  # the phase goes on: the same step
                g.append(h[k + 1] - h[k])
                lbg.append(0.0)
                ubg.append(0.0)
            if k == self.N1:  # the robots meet at node N1
                g.append(F["distance"](xa[k, :].T, xg[k, :].T))
                lbg.append(-np.inf)
                ubg.append(self.cfg.nlp.nu_max)
        return ca.vertcat(*g), np.array(lbg), np.array(ubg)

    def stage_row_names(self, k):
        from ..states import UAV_NAMES, UGV_NAMES

        return ([f"UAV gap ({n})" for n in UAV_NAMES] + [f"UGV gap ({n})" for n in UGV_NAMES]
                + (["the step carried on, h_k+1 = h_k"] if k + 1 not in self.breaks else [])
                + ([f"handover: the robots within sqrt(nu_max) at node {k}"] if k == self.N1 else []))

    def own_bounds(self, task, handed_over):
        nlp = self.cfg.nlp
        return {"h": np.full(self.N + 1, nlp.dt_min)}, {"h": np.full(self.N + 1, nlp.dt_max)}

    def row_bounds(self, lbg, ubg, handed_over=False):
        """``handed_over``: no handover row (its bound lifted; the two phases stay, each robot flies to its goal)."""
        if not handed_over:
            return lbg, ubg
        ubg = ubg.copy()
        ubg[self.handover_row] = np.inf
        return lbg, ubg

    # ------------------------------------------------------------------ points <-> trajectories
    def trajectories(self, w):
        L = self.layout()
        f = L.unpack(np.asarray(w, dtype=np.float64).reshape(-1)[:L.n_w_base])
        return {"x_uav": f["x_uav"], "x_ugv": f["x_ugv"], "u_uav": f["u_uav"], "u_ugv": f["u_ugv"],
                "dt": f["h"][:self.N], **self.handover(f["x_uav"], f["x_ugv"])}

    def point(self, fields):
        dt = np.asarray(fields["dt"], dtype=np.float64)
        return self.layout().pack({"x_uav": fields["x_uav"], "x_ugv": fields["x_ugv"], "h": np.append(dt, dt[-1]),
                                   "u_uav": fields["u_uav"], "u_ugv": fields["u_ugv"]})

    def duals(self, task, w0):
        """The rows' multipliers by least squares on the Lagrangian's stationarity at ``w0`` and the bounds' from what is
        left on the variables at a bound (:func:`jaxho.repair.least_squares_duals`), in this NLP's row order (a stage's
        16 gaps, its step's continuity, the handover at ``N1``) and variable order; the handover's kept >= 0 (its row is
        an upper bound)."""
        from ..repair import NX, Structure, least_squares_duals

        L = self.layout()
        f = L.unpack(np.asarray(w0, dtype=np.float64))
        lo, hi = (L.unpack(b) for b in self.bounds(task, L))

        def nodes(d):
            return np.concatenate([d["x_uav"], d["x_ugv"], d["h"][:, None]], axis=1)[None]

        def inputs(d):
            return np.concatenate([d["u_uav"], d["u_ugv"]], axis=1)[None]

        y, rz, ru = least_squares_duals(f["x_uav"][None], f["x_ugv"][None], f["h"][None, :self.N], f["u_uav"][None],
                                        f["u_ugv"][None], nodes(lo), nodes(hi), inputs(lo), inputs(hi), self.cfg,
                                        Structure(*self.step_groups()))
        y, rz, ru = y[0], rz[0], ru[0]
        lam_g = []
        for k in range(self.N):
            lam_g.append(y[k, :NX])
            if k + 1 not in self.breaks:
                lam_g.append(y[k, NX:NX + 1])
            if k == self.N1:
                lam_g.append(np.maximum(y[k, NX + 1:NX + 2], 0.0))
        lam_g = np.concatenate(lam_g)
        if L.equalities:
            lam_g = np.concatenate([lam_g, np.zeros(L.n_g - lam_g.size)])
        lam_x = L.pack({"x_uav": rz[:, :12], "x_ugv": rz[:, 12:NX], "h": rz[:, NX], "u_uav": ru[:, :4], "u_ugv": ru[:, 4:]})
        return lam_x, lam_g

    # ------------------------------------------------------------------ starts
    def step_groups(self):
        """The phases' breaks (a new uniform step begins there) and the meeting node ``N1``."""
        return tuple(self.nodes[1:-1]), self.N1

    def project_steps(self, dt):
        """Each phase's steps replaced by their mean (the phase's duration kept)."""
        out = np.array(dt, dtype=np.float64, copy=True)
        for a, b in zip(self.nodes[:-1], self.nodes[1:]):
            out[a:b] = out[a:b].mean()
        return out

    def handover(self, x_uav, x_ugv):
        """The per-node handover fields these states read as: ``kappa`` 1 up to ``N1``, ``eps`` one-hot at ``N1``,
        ``nu_N1`` the squared distance there clipped to ``[0, nu_max]``."""
        N, N1 = self.N, self.N1
        eps, nu = np.zeros(N), np.zeros(N)
        eps[N1] = 1.0
        d = float(distance_sq(x_uav[N1], x_ugv[N1], self.cfg.nlp.handover_height))
        nu[N1] = np.clip(d, 0.0, self.cfg.nlp.nu_max) if np.isfinite(d) else np.nan
        return {"kappa": self.kappa(), "eps": eps, "nu": nu}

    def meeting(self, task: np.ndarray) -> tuple[np.ndarray, float, float]:
        """The cold start's meeting point ``(x, y)`` and the two legs' durations ``(t1, t2)``.

        Each robot goes straight to the meeting point (the UAV to the handover height above it) and on to its
        goal at its nominal speed (``nlp.meet_speeds``), the legs lasting as long as the slower robot needs;
        of the points on a 33 x 33 grid over the box of the four x-y positions, the one of least estimated cost
        (``w1 T`` plus ``w2`` times the time to the handover where the cost weights time, ``cost_weighting = "time"``),
        each leg's duration within what its steps allow."""
        nlp = self.cfg.nlp
        a0, aN = task[SLICES["uav_start"]][:3], task[SLICES["uav_goal"]][:3]
        g0, gN = task[SLICES["ugv_start"]][:2], task[SLICES["ugv_goal"]][:2]
        xy = np.stack([a0[:2], aN[:2], g0, gN])
        lo, hi = xy.min(0), xy.max(0)
        X, Y = np.meshgrid(np.linspace(lo[0], hi[0], 33), np.linspace(lo[1], hi[1], 33))
        M = np.stack([X.ravel(), Y.ravel()], axis=1)
        vA, vG = nlp.meet_speeds

        def uav(p):
            return np.sqrt(np.sum((M - p[:2]) ** 2, axis=1) + (p[2] - nlp.handover_height) ** 2) / vA

        n1, n2 = self.N1, self.N - self.N1
        t1 = np.clip(np.maximum(uav(a0), np.linalg.norm(M - g0, axis=1) / vG), n1 * nlp.dt_min, n1 * nlp.dt_max)
        t2 = np.clip(np.maximum(uav(aN), np.linalg.norm(M - gN, axis=1) / vG), n2 * nlp.dt_min, n2 * nlp.dt_max)
        J = nlp.w_time * (t1 + t2) + (nlp.w_kappa * t1 if nlp.cost_weighting == "time" else 0.0)
        k = int(np.argmin(J))
        return M[k], float(t1[k]), float(t2[k])

    def cold_start(self, task, obstacles=None):
        """A start made for the phases: both robots meet at node ``N1``.

        The meeting point and the legs' durations from :meth:`meeting`; along each leg both robots move on the
        straight line at rest-to-rest pace (:func:`smoothstep`: at rest at the start, the meeting point and
        the goal), with the velocities that pace implies, the UAV level (angles interpolated, body rates 0);
        uniform steps per leg; inputs by the inverse dynamics of every start (:func:`jaxho.guess.fit_inputs`).
        With ``obstacles`` (a scene), timed and moved clear of them as every start (:func:`jaxho.guess.push_clear`).
        """
        cfg = self.cfg
        task = validate_task(task, cfg)
        N, N1, h = self.N, self.N1, cfg.nlp.handover_height
        a0, aN = task[SLICES["uav_start"]], task[SLICES["uav_goal"]]
        g0, gN = task[SLICES["ugv_start"]], task[SLICES["ugv_goal"]]
        if obstacles is not None and len(obstacles) and cfg.corridor.enabled:
            from ..corridor import cold_corridor

            way = cold_corridor(task, obstacles, cfg)
            if way is not None:
                return self._along(task, way, obstacles)
        m, t1, t2 = self.meeting(task)
        meet_a, meet_g = np.r_[m, h], m
        xa, xg = np.zeros((N + 1, NX_UAV)), np.zeros((N + 1, NX_UGV))
        for (a, b), (pa, qa), (pg, qg), T in (((0, N1), (a0[:3], meet_a), (g0[:2], meet_g), t1),
                                             ((N1, N), (meet_a, aN[:3]), (meet_g, gN[:2]), t2)):
            s, ds = smoothstep(b - a)
            xa[a:b + 1, 0:3] = pa + s[:, None] * (qa - pa)
            xa[a:b + 1, 6:9] = ds[:, None] * (qa - pa) / T
            xg[a:b + 1, 0:2] = pg + s[:, None] * (qg - pg)
            xg[a:b + 1, 2:4] = ds[:, None] * (qg - pg) / T
        xa[:, 3:6] = a0[3:6] + np.linspace(0.0, 1.0, N + 1)[:, None] * (aN[3:6] - a0[3:6])
        xa = np.clip(xa, cfg.uav.state_min, cfg.uav.state_max)
        xg = np.clip(xg, cfg.ugv.state_min, cfg.ugv.state_max)
        dt = np.r_[np.full(N1, t1 / N1), np.full(N - N1, t2 / (N - N1))]
        push_clear(xa, xg, dt, obstacles, cfg)
        ua, ug = fit_inputs(xa, xg, dt, cfg)
        fields = {"x_uav": xa, "x_ugv": xg, "u_uav": ua, "u_ugv": ug, "dt": dt}
        return Guess(self.point(fields), source="cold")

    def _along(self, task, way, obstacles) -> Guess:
        """The cold start along a scene's corridors (:func:`jaxho.corridor.corridor`): each robot's x-y node by node
        as found, the UAV's altitude at rest-to-rest pace along its path's length (to the handover height at node
        ``N1``, then to its goal's), velocities by central differences (at rest at the start and goal), level
        attitude and no body rates as the straight start; then moved out of the obstacles (:func:`push_clear`)."""
        cfg = self.cfg
        N, N1, h = self.N, self.N1, cfg.nlp.handover_height
        a0, aN = task[SLICES["uav_start"]], task[SLICES["uav_goal"]]
        dt, t = way.dt, way.times
        xa, xg = np.zeros((N + 1, NX_UAV)), np.zeros((N + 1, NX_UGV))
        xa[:, :2], xg[:, :2] = way.uav, way.ugv
        for (a, b), (za, zb) in (((0, N1), (a0[2], h)), ((N1, N), (h, aN[2]))):
            seg = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(way.uav[a:b + 1], axis=0), axis=1))]
            tau = seg / seg[-1] if seg[-1] > 1e-9 else np.linspace(0.0, 1.0, b - a + 1)
            xa[a:b + 1, 2] = za + (3 * tau ** 2 - 2 * tau ** 3) * (zb - za)
        for x, cols in ((xa, slice(6, 9)), (xg, slice(2, 4))):
            p = x[:, :3] if x is xa else x[:, :2]
            v = np.gradient(p, t, axis=0)
            v[0] = v[-1] = 0.0
            x[:, cols] = v
        xa[:, 3:6] = a0[3:6] + np.linspace(0.0, 1.0, N + 1)[:, None] * (aN[3:6] - a0[3:6])
        xa = np.clip(xa, cfg.uav.state_min, cfg.uav.state_max)
        xg = np.clip(xg, cfg.ugv.state_min, cfg.ugv.state_max)
        push_clear(xa, xg, dt, obstacles, cfg)
        ua, ug = fit_inputs(xa, xg, dt, cfg)
        fields = {"x_uav": xa, "x_ugv": xg, "u_uav": ua, "u_ugv": ug, "dt": dt}
        return Guess(self.point(fields), source="cold")

    def shifted(self, sol, elapsed, task, obstacles=None, duals=False, new_handover=False):
        """The plan ``sol`` moved ``elapsed`` seconds on and re-meshed onto the phases that remain.

        Before the handover, the first phase keeps its ``N1`` nodes over the time left to the planned
        handover (at least ``N1 dt_min``) and the later phases their own durations; after it (or with
        ``new_handover``) the time left is spread evenly over the whole horizon. The plan's states are
        sampled at the new node times (linearly between its nodes, the goal held after its end), node 0 is the
        measured state of ``task`` and node ``N`` the goal, and the inputs are fitted to the new steps
        (:func:`jaxho.guess.fit_inputs`). ``duals`` are not carried (the rows move with the mesh)."""
        from ..obstacles import node_times

        N, nlp = self.N, self.cfg.nlp
        f = self.trajectories(sol.w)
        t_old = node_times(f["dt"])
        T_left = max(t_old[-1] - elapsed, N * nlp.dt_min)
        if not new_handover and t_old[self.N1] > elapsed:  # the handover is ahead: each phase keeps what is left of it
            ends = np.maximum(t_old[list(self.nodes)] - elapsed, 0.0)
            durations = np.diff(ends)
        else:
            durations = np.diff(np.asarray(self.nodes, dtype=float)) / N * T_left
        counts = np.diff(self.nodes)
        dt = np.concatenate([np.full(n, np.clip(d / n, nlp.dt_min, nlp.dt_max)) for d, n in zip(durations, counts)])
        t_new = elapsed + node_times(dt)
        xa = np.stack([np.interp(t_new, t_old, f["x_uav"][:, i]) for i in range(NX_UAV)], axis=1)
        xg = np.stack([np.interp(t_new, t_old, f["x_ugv"][:, i]) for i in range(NX_UGV)], axis=1)
        guess = self.start(task, xa, xg, dt, source="shifted", obstacles=obstacles)
        return dataclasses.replace(guess, init_time=0.0)
