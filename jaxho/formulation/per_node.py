"""The per-node mesh: a free step per node, the handover placed by a relaxed complementarity (docs/formulation.md §2.3).

Stage ``k < N``: ``[x_uav (12), x_ugv (4), kappa | u_uav (4), u_ugv (2), eps, nu, dt]``, the last node its
states alone (1057 variables); per stage the 17 gaps (UAV, UGV, progress ``kappa_k+1 = kappa_k - eps_k``),
then the complementarity ``0 <= eps_k (d_k - nu_k) <= delta_c`` (720 rows). The paper's formulation.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..guess import Guess, handover_at, push_clear
from ..handover import progress_gap
from ..layout import CONSTRAINTS_PER_STAGE, NU_UAV, NU_UGV, PER_NODE_FIELDS
from ..tasks import SLICES, validate_task
from .base import Formulation


class PerNode(Formulation):
    FIELDS = PER_NODE_FIELDS

    def stage_rows(self, layout, s, gap_uav, gap_ugv, F):
        N = self.N
        ka, eps, nu = s["kappa"], s["eps"], s["nu"]
        gap_kappa = progress_gap(ka[:N], ka[1:], eps).T
        comp = F["complementarity"].map(N)(s["x_uav"][:N, :].T, s["x_ugv"][:N, :].T, eps.T, nu.T)
        g_stage = ca.vertcat(gap_uav, gap_ugv, gap_kappa, comp)  # (18, N): column k = stage k's rows
        lbg, ubg = np.zeros((N, g_stage.size1())), np.zeros((N, g_stage.size1()))
        ubg[:, -1] = self.cfg.nlp.delta_c
        return ca.vec(g_stage), lbg.ravel(), ubg.ravel()

    def stage_row_names(self, k):
        from ..states import UAV_NAMES, UGV_NAMES

        return ([f"UAV gap ({n})" for n in UAV_NAMES] + [f"UGV gap ({n})" for n in UGV_NAMES]
                + ["progress kappa_k+1 = kappa_k - eps_k", "complementarity eps_k (d_k - nu_k) in [0, delta_c]"])

    def own_bounds(self, task, handed_over):
        """``kappa in [0, 1]`` with ``kappa_0 = 1`` (0 ``handed_over``: no handover is left, every ``eps`` is
        0 and each robot flies to its goal alone, in the same NLP) and ``kappa_N = 0``; ``eps in [0, 1]``,
        ``nu in [0, nu_max]``, ``dt in [dt_min, dt_max]``."""
        N, nlp = self.N, self.cfg.nlp
        lo = {"kappa": np.zeros(N + 1), "eps": np.zeros(N), "nu": np.zeros(N), "dt": np.full(N, nlp.dt_min)}
        hi = {"kappa": np.ones(N + 1), "eps": np.ones(N), "nu": np.full(N, nlp.nu_max), "dt": np.full(N, nlp.dt_max)}
        lo["kappa"][0] = hi["kappa"][0] = 0.0 if handed_over else 1.0
        lo["kappa"][N] = hi["kappa"][N] = 0.0
        return lo, hi

    def trajectories(self, w):
        L = self.layout()
        return L.unpack(np.asarray(w, dtype=np.float64).reshape(-1)[:L.n_w_base])

    def point(self, fields):
        return self.layout().pack(fields)

    def handed_over(self, guess):
        import dataclasses

        f = self.trajectories(guess.w0)
        f["kappa"], f["eps"], f["nu"] = np.zeros_like(f["kappa"]), np.zeros_like(f["eps"]), np.zeros_like(f["nu"])
        return dataclasses.replace(guess, w0=self.point(f))

    def handover(self, x_uav, x_ugv):
        """At the node where the UAV is closest to the point above the UGV (:func:`jaxho.guess.handover_at`)."""
        return handover_at(x_uav, x_ugv, self.cfg)

    def step_groups(self):
        """Every step its own length; the handover is placed by the complementarity, not a row on the states."""
        return tuple(range(1, self.N)), None

    def cold_start(self, task, obstacles=None):
        """docs/formulation.md §2.3's fixed baseline start (the paper's).

        States linearly interpolated from start to goal over ``k = 0..N``; rotors at hover thrust,
        ``f_ugv = zeta = 0``; ``dt_k = T0 / N`` with ``T0 = clip(max(|dp_uav|, |dp_ugv|) / v0,
        N dt_min, N dt_max)``; ``kappa_k = 1`` for ``k <= N/2`` and 0 after, ``eps_{N/2} = 1``, ``nu = 0``.
        With ``obstacles`` (a scene, §2.1), the nodes inside an obstacle at their time are moved out of it
        (:func:`jaxho.obstacles.push_out`).
        """
        cfg = self.cfg
        task = validate_task(task, cfg)
        N, nlp = self.N, cfg.nlp
        s = np.linspace(0.0, 1.0, N + 1)[:, None]
        a0, aN = task[SLICES["uav_start"]], task[SLICES["uav_goal"]]
        g0, gN = task[SLICES["ugv_start"]], task[SLICES["ugv_goal"]]
        dist = max(np.linalg.norm(aN[:3] - a0[:3]), np.linalg.norm(gN[:2] - g0[:2]))
        T0 = float(np.clip(dist / nlp.cold_speed, N * nlp.dt_min, N * nlp.dt_max))
        half = N // 2
        eps = np.zeros(N)
        eps[half] = 1.0
        fields = {
            "x_uav": a0 + s * (aN - a0),
            "x_ugv": g0 + s * (gN - g0),
            "kappa": (np.arange(N + 1) <= half).astype(float),
            "u_uav": np.full((N, NU_UAV), cfg.uav.hover_thrust),
            "u_ugv": np.zeros((N, NU_UGV)),
            "eps": eps,
            "nu": np.zeros(N),
            "dt": np.full(N, T0 / N),
        }
        push_clear(fields["x_uav"], fields["x_ugv"], fields["dt"], obstacles, cfg)
        return Guess(self.point(fields), source="cold")

    def shifted(self, sol, elapsed, task, obstacles=None, duals=False, new_handover=False):
        """The previous solution ``sol`` moved ``elapsed`` seconds on, node for node.

        With node ``j`` the last one passed (``t_j <= elapsed < t_j+1``, moved on while the step left is
        shorter than ``dt_min``), the new plan is the old one's nodes ``j..N`` with node 0 replaced by the
        measured states of ``task`` and its step shortened to ``t_j+1 - elapsed``, followed by ``j`` steps of
        ``dt_min`` at rest at the goal (hover thrust, no UGV force: exactly stationary under both models).
        Every node keeps its inputs, its handover variables and its step, so the start is the old optimum
        wherever the flight has not moved it. (Resampling the plan at fractional node indices, the first
        version, mixes the long and the ``dt_min`` steps of a plan and started replans ~3x further from their
        optimum: docs/formulation.md §10.) A plan whose handover node is passed without a handover detected
        gets its handover at the node from 2 on closest to it (node 1 is one RK2 step from the measured states,
        which cannot steer sideways); so does any plan with ``new_handover``. ``obstacles``: nodes inside one at
        their new times are moved out of it (:func:`jaxho.obstacles.push_out`). ``duals``: the multipliers moved
        the same way (the rows of obstacles only while no node is dropped)."""
        from ..obstacles import node_times

        cfg, N, dt_min = self.cfg, self.N, self.cfg.nlp.dt_min
        layout = self.layout()
        f = self.trajectories(sol.w)
        times = node_times(f["dt"])
        j = int(np.clip(np.searchsorted(times, elapsed, side="right") - 1, 0, N - 1))
        while j + 1 < N and times[j + 1] - elapsed < dt_min:
            j += 1
        rest = {"x_uav": f["x_uav"][-1], "x_ugv": f["x_ugv"][-1], "kappa": 0.0, "u_uav": cfg.uav.hover_thrust,
                "u_ugv": np.array([0.0, f["u_ugv"][-1, 1]]), "eps": 0.0, "nu": 0.0, "dt": dt_min}
        out = {k: np.concatenate([v[j:], np.broadcast_to(rest[k], (j,) + v.shape[1:])]) for k, v in f.items()}
        out["dt"][0] = max(times[j + 1] - elapsed, dt_min)
        out["x_uav"][0], out["x_ugv"][0] = task[SLICES["uav_start"]], task[SLICES["ugv_start"]]
        out["x_uav"][N], out["x_ugv"][N] = task[SLICES["uav_goal"]], task[SLICES["ugv_goal"]]
        if new_handover or int(np.argmax(f["eps"])) <= j:  # the plan's handover is behind it (or to be moved)
            out.update(handover_at(out["x_uav"], out["x_ugv"], cfg, first=2))
        push_clear(out["x_uav"], out["x_ugv"], out["dt"], obstacles, cfg)
        lam_x = lam_g = None
        if duals and np.all(np.isfinite(sol.lam_x)) and np.all(np.isfinite(sol.lam_g)):
            lx = layout.unpack(np.asarray(sol.lam_x)[:layout.n_w])
            lam_x = layout.pack({k: np.concatenate([v[j:], np.zeros((j,) + v.shape[1:])]) for k, v in lx.items()})
            g = np.asarray(sol.lam_g, dtype=np.float64)
            n = N * CONSTRAINTS_PER_STAGE
            stages = np.concatenate([g[:n].reshape(N, CONSTRAINTS_PER_STAGE)[j:], np.zeros((j, CONSTRAINTS_PER_STAGE))])
            lam_g = np.concatenate([stages.ravel(), g[n:] if j == 0 else np.zeros(g.size - n)])
        return Guess(self.point(out), source="shifted", lam_x0=lam_x, lam_g0=lam_g)
