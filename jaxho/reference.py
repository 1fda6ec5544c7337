"""An independent formulation of the same NLP, typed out directly in CasADi SX in a different style on purpose, for cross-checks.

docs/formulation.md §1 (the models) and §2 (the NLP: the default's uniform phases, the paper's per-node mesh) written
out by hand, stage by stage, without jaxho's JAX code or its index tables (the literals here are on purpose: a shared table would let one
mistake pass both). The tests check jaxho's dynamics, NLP (its equality-boundary, handed-over and scene
variants too: the obstacle rows of §2.1 are written out here apart from ``jaxho/obstacles.py``) and optima
against it, and ``benchmarks/studies/cold_start.py`` compares IPOPT's time per iteration on the translated NLP with this one.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


def _uav_rhs(x, u, P, lib):
    """The UAV ODE of docs/formulation.md §1; ``lib`` is ``numpy`` or ``casadi`` (elementwise sin/cos/tan)."""
    px, py, pz, phi, th, psi, vx, vy, vz, wx, wy, wz = [x[i] for i in range(12)]
    f1, f2, f3, f4 = [u[i] for i in range(4)]
    m, g, l, ct = P["mass"], P["g"], P["arm"], P["c_tau"]
    Jx, Jy, Jz = P["inertia"]
    F = f1 + f2 + f3 + f4
    s, c, t = lib.sin, lib.cos, lib.tan
    # R = Rz(psi) Ry(theta) Rx(phi), third column times F/m
    ax = (c(psi) * s(th) * c(phi) + s(psi) * s(phi)) * F / m
    ay = (s(psi) * s(th) * c(phi) - c(psi) * s(phi)) * F / m
    az = c(th) * c(phi) * F / m - g
    dphi = wx + s(phi) * t(th) * wy + c(phi) * t(th) * wz
    dth = c(phi) * wy - s(phi) * wz
    dpsi = s(phi) / c(th) * wy + c(phi) / c(th) * wz
    tx = l * (-f1 + f2 + f3 - f4)
    ty = l * (-f1 + f2 - f3 + f4)
    tz = ct * (f1 + f2 - f3 - f4)
    dwx = (tx - (wy * Jz * wz - wz * Jy * wy)) / Jx
    dwy = (ty - (wz * Jx * wx - wx * Jz * wz)) / Jy
    dwz = (tz - (wx * Jy * wy - wy * Jx * wx)) / Jz
    return [vx, vy, vz, dphi, dth, dpsi, ax, ay, az, dwx, dwy, dwz]


def _ugv_rhs(x, u, P, lib):
    return [x[2], x[3], u[0] * lib.cos(u[1]) / P["mass"], u[0] * lib.sin(u[1]) / P["mass"]]


def _rk2(rhs, x, u, dt, P, lib, cat, substeps=1):
    """``substeps`` midpoint steps of ``dt / substeps`` with ``u`` held (1: one step of ``dt``)."""
    h = dt / substeps if substeps > 1 else dt
    for _ in range(substeps):
        k1 = cat(rhs(x, u, P, lib))
        k2 = cat(rhs(x + h / 2 * k1, u, P, lib))
        x = x + h * k2
    return x


def params(cfg):
    u, g = cfg.uav, cfg.ugv
    return ({"mass": u.mass, "g": u.g, "arm": u.arm, "c_tau": u.c_tau, "inertia": tuple(u.inertia)},
            {"mass": g.mass})


def uav_rk2_np(x, u, dt, cfg, substeps=None):
    """One UAV step with ``substeps`` (default ``cfg.nlp.substeps``) RK2 sub-steps, numpy."""
    P = params(cfg)[0]
    s = cfg.nlp.substeps if substeps is None else substeps
    return _rk2(_uav_rhs, np.asarray(x, float), np.asarray(u, float), float(dt), P, np, np.array, s)


def ugv_rk2_np(x, u, dt, cfg, substeps=None):
    P = params(cfg)[1]
    s = cfg.nlp.substeps if substeps is None else substeps
    return _rk2(_ugv_rhs, np.asarray(x, float), np.asarray(u, float), float(dt), P, np, np.array, s)


def uav_ode_np(x, u, cfg):
    return np.array(_uav_rhs(np.asarray(x, float), np.asarray(u, float), params(cfg)[0], np))


def ugv_ode_np(x, u, cfg):
    return np.array(_ugv_rhs(np.asarray(x, float), np.asarray(u, float), params(cfg)[1], np))


def rk4_np(rhs, x, u, h, n=1):
    """``n`` classical RK4 steps of ``h / n`` of ``rhs(x, u)`` with ``u`` held, in plain numpy (apart from
    jaxho.dynamics and jaxho.plant): the independent integration the fidelity and closed-loop tests hold against."""
    h = h / n
    for _ in range(n):
        k1 = rhs(x, u)
        k2 = rhs(x + h / 2 * k1, u)
        k3 = rhs(x + h / 2 * k2, u)
        k4 = rhs(x + h * k3, u)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def cost_np(x_uav, kappa, dt, cfg):
    n = cfg.nlp
    Q = np.asarray(n.state_weight)
    if n.cost_weighting == "time":  # integrals over the mission: a node weighted by its time
        T = 0.0; before = 0.0; state = 0.0
        for k in range(len(dt)):
            T += dt[k]
            before += dt[k] * kappa[k + 1]
            state += dt[k] * 0.5 * (float(Q @ x_uav[k]**2) + float(Q @ x_uav[k + 1]**2))
        return {"time": n.w_time * T, "kappa": n.w_kappa * before, "state": n.w_state * state}
    return {"time": n.w_time * float(np.sum(dt)), "kappa": n.w_kappa * float(np.sum(kappa)),
            "state": n.w_state * float(np.sum(Q * x_uav**2))}


class HandwrittenNLP:
    """The per-node NLP (docs/formulation.md §2.3) typed out directly in CasADi SX, stage by stage, same variable order, with
    ``cfg.nlp.substeps`` midpoint sub-steps per interval.

    ``cfg.nlp.boundary = "equalities"``: the 32 rows ``x - p`` after the stages, start and goal left free
    in the bounds. ``obstacles = m > 0``: the scene NLP of §2.1 (``p`` = task and ``m`` rows ``[x, y, r, vx,
    vy]``): the node times after the stages, their ``N`` rows, then :func:`obstacle_rows` (with a slack each
    after the times, weighted in the cost, where ``cfg.obstacles.slack_weight > 0``). :meth:`bounds` with
    ``handed_over``: ``kappa_0 = 0`` (§10)."""

    def __init__(self, cfg, obstacles=0):
        self.cfg = cfg
        n, ua, ug = cfg.nlp, cfg.uav, cfg.ugv
        N = self.N = n.horizon
        m = self.m = obstacles
        eq = n.boundary == "equalities"
        elastic = m > 0 and cfg.obstacles.slack_weight > 0
        Pa, Pg = params(cfg)
        s = n.substeps
        n_rows = m * 2 * 2 * 2 * N
        w = ca.SX.sym("w", 26 * N + 17 + ((N + 1) + (n_rows if elastic else 0) if m else 0))
        p = ca.SX.sym("p", 32 + 5 * m)
        self.w, self.p = w, p
        pos = 0
        X, XG, KA, U, UG, EPS, NU, DT = [], [], [], [], [], [], [], []
        for k in range(N + 1):
            X.append(w[pos:pos + 12]); XG.append(w[pos + 12:pos + 16]); KA.append(w[pos + 16]); pos += 17
            if k < N:
                U.append(w[pos:pos + 4]); UG.append(w[pos + 4:pos + 6]); EPS.append(w[pos + 6])
                NU.append(w[pos + 7]); DT.append(w[pos + 8]); pos += 9
        g, lbg, ubg = [], [], []
        for k in range(N):
            g.append(X[k + 1] - _rk2(_uav_rhs, X[k], U[k], DT[k], Pa, ca, lambda v: ca.vertcat(*v), s))
            g.append(XG[k + 1] - _rk2(_ugv_rhs, XG[k], UG[k], DT[k], Pg, ca, lambda v: ca.vertcat(*v), s))
            g.append(KA[k + 1] - KA[k] + EPS[k])
            d = (X[k][0] - XG[k][0]) ** 2 + (X[k][1] - XG[k][1]) ** 2 + (X[k][2] - n.handover_height) ** 2
            g.append(EPS[k] * (d - NU[k]))
            lbg += [0.0] * 17 + [0.0]
            ubg += [0.0] * 17 + [n.delta_c]
        if eq:  # task order: x_ugv(0), x_uav(0), x_ugv(N), x_uav(N)
            g += [XG[0] - p[0:4], X[0] - p[4:16], XG[N] - p[16:20], X[N] - p[20:32]]
            lbg += [0.0] * 32; ubg += [0.0] * 32
        Q = ca.diag(ca.DM(n.state_weight))
        J = n.w_time * ca.sum1(ca.vertcat(*DT)) + n.w_kappa * ca.sum1(ca.vertcat(*KA))
        J += n.w_state * sum(ca.mtimes([X[k].T, Q, X[k]]) for k in range(N + 1))
        if m:
            T = [w[pos + k] for k in range(N + 1)]; pos += N + 1
            for k in range(N):
                g.append(T[k + 1] - T[k] - DT[k]); lbg.append(0.0); ubg.append(0.0)
            obs = [[p[32 + 5 * j + i] for i in range(5)] for j in range(m)]
            rows = obstacle_rows(X, XG, T, DT, obs, cfg)
            if elastic:
                S = [w[pos + i] for i in range(n_rows)]; pos += n_rows
                rows = [r + sl for r, sl in zip(rows, S)]
                J += cfg.obstacles.slack_weight * sum(S)
            g += rows; lbg += [0.0] * n_rows; ubg += [np.inf] * n_rows
        assert pos == w.numel()
        self.f, self.g = J, ca.vertcat(*g)
        self.lbg, self.ubg = np.array(lbg), np.array(ubg)
        self.function = ca.Function("ref", [w, p], [self.f, self.g])

        lo, hi = [], []
        for k in range(N + 1):
            lo += list(ua.state_min) + list(ug.state_min) + [0.0]
            hi += list(ua.state_max) + list(ug.state_max) + [1.0]
            if k < N:
                lo += [ua.thrust_min] * 4 + [ug.force_min, ug.zeta_min, 0.0, 0.0, n.dt_min]
                hi += [ua.thrust_max] * 4 + [ug.force_max, ug.zeta_max, 1.0, n.nu_max, n.dt_max]
        if m:  # t_0 = 0; every later node time within the longest mission, N dt_max
            lo += [0.0] * (N + 1); hi += [0.0] + [N * n.dt_max] * N
            if elastic:
                lo += [0.0] * n_rows; hi += [np.inf] * n_rows
        self.lbw0, self.ubw0 = np.array(lo), np.array(hi)
        self.eq = eq

    def fun(self, w, p=None):
        """``[f, g]`` at ``w`` (and the parameter ``p``: the task, then the obstacle rows; zeros if not given)."""
        return self.function(w, np.zeros(self.p.numel()) if p is None else p)

    def bounds(self, task, handed_over=False):
        lo, hi = self.lbw0.copy(), self.ubw0.copy()
        N = self.N
        last = 26 * N
        for arr in (lo, hi):
            if not self.eq:
                arr[0:12] = task[4:16]; arr[12:16] = task[0:4]
                arr[last:last + 12] = task[20:32]; arr[last + 12:last + 16] = task[16:20]
            arr[16] = 0.0 if handed_over else 1.0; arr[last + 16] = 0.0
        return lo, hi

    def solver(self, opts):
        return ca.nlpsol("ref", "ipopt", {"x": self.w, "p": self.p, "f": self.f, "g": self.g}, opts)


def obstacle_rows(X, XG, T, DT, obs, cfg):
    """docs/formulation.md §2.1's obstacle rows, sample by sample: ``X[k]``, ``XG[k]`` node states (numpy rows
    or SX vectors), ``T`` the node times, ``DT`` the steps, ``obs[j]`` = ``[x, y, r, vx, vy]``. Each step's path
    is the quadratic through ``p_k`` with velocity ``v_k`` that ends at ``p_k+1``, taken at ``0`` and ``dt / 2``;
    each segment ``a -> b`` between consecutive samples, in the obstacle's frame (``q = p - c(t)``), gives
    ``|q_a|^2 - R^2 - |q_b - q_a|^2 / 4`` and ``|q_b|^2 - R^2 - |q_b - q_a|^2 / 4`` with ``R = r + robot
    radius + margin``. A flat list in jaxho's order: robot (UAV, UGV), obstacle, the segments' first ends
    then their second ends, segment."""
    N, o = len(DT), cfg.obstacles
    out = []
    for x, ix, iv, rho in ((X, 0, 6, o.uav_radius), (XG, 0, 2, o.ugv_radius)):
        pts = []  # (x, y, t): node k, its half-time point, ..., node N
        for k in range(N):
            h = DT[k]
            for s in (0, 0.5):
                px = x[k][ix] + s * h * x[k][iv] + (s * h) ** 2 * (x[k + 1][ix] - x[k][ix] - h * x[k][iv]) / h ** 2
                py = x[k][ix + 1] + s * h * x[k][iv + 1] + (s * h) ** 2 * (x[k + 1][ix + 1] - x[k][ix + 1] - h * x[k][iv + 1]) / h ** 2
                pts.append((px, py, T[k] + s * h))
        pts.append((x[N][ix], x[N][ix + 1], T[N]))
        for ox, oy, r, vx, vy in obs:
            R2 = (r + rho + o.margin) ** 2
            q = [(px - (ox + t * vx), py - (oy + t * vy)) for px, py, t in pts]
            L2 = [(q[i + 1][0] - q[i][0]) ** 2 + (q[i + 1][1] - q[i][1]) ** 2 for i in range(2 * N)]
            out += [q[i][0] ** 2 + q[i][1] ** 2 - R2 - L2[i] / 4 for i in range(2 * N)]
            out += [q[i + 1][0] ** 2 + q[i + 1][1] ** 2 - R2 - L2[i] / 4 for i in range(2 * N)]
    return out


def hover_thrust(cfg):
    return cfg.uav.mass * cfg.uav.g / 4



class HandwrittenPhasesNLP:
    """The default NLP, uniform steps within phases (docs/formulation.md §2), typed out directly in CasADi SX: per stage
    ``[x (12), xg (4), h | u (4), ug (2)]``, the node ``N`` ``[x, xg, h]``; rows per stage: 12 + 4 gaps, ``h``
    carried on unless a phase starts at the next node, the meeting at node ``N1``; the cost by its weighting."""

    def __init__(self, cfg):
        self.cfg = cfg
        n, ua, ug = cfg.nlp, cfg.uav, cfg.ugv
        N = self.N = n.horizon
        N1 = n.handover_node
        starts = set([N1] + list(n.phase_breaks))
        Pa, Pg = params(cfg)
        s = n.substeps
        w = ca.SX.sym("w", 23 * N + 17)
        self.w = w
        X, XG, H, U, UG = [], [], [], [], []
        pos = 0
        for k in range(N + 1):
            X.append(w[pos:pos + 12]); XG.append(w[pos + 12:pos + 16]); H.append(w[pos + 16]); pos += 17
            if k < N:
                U.append(w[pos:pos + 4]); UG.append(w[pos + 4:pos + 6]); pos += 6
        g, lbg, ubg = [], [], []
        for k in range(N):
            g.append(X[k + 1] - _rk2(_uav_rhs, X[k], U[k], H[k], Pa, ca, lambda v: ca.vertcat(*v), s))
            g.append(XG[k + 1] - _rk2(_ugv_rhs, XG[k], UG[k], H[k], Pg, ca, lambda v: ca.vertcat(*v), s))
            lbg += [0.0] * 16; ubg += [0.0] * 16
            if (k + 1) not in starts:
                g.append(H[k + 1] - H[k]); lbg.append(0.0); ubg.append(0.0)
            if k == N1:
                d = (X[k][0] - XG[k][0]) ** 2 + (X[k][1] - XG[k][1]) ** 2 + (X[k][2] - n.handover_height) ** 2
                g.append(d); lbg.append(-np.inf); ubg.append(n.nu_max)
        Q = ca.diag(ca.DM(n.state_weight))
        q = [ca.mtimes([X[k].T, Q, X[k]]) for k in range(N + 1)]
        T = sum(H[k] for k in range(N))
        if n.cost_weighting == "time":
            J = n.w_time * T + n.w_kappa * sum(H[k] for k in range(N1))
            J += n.w_state * sum(H[k] * (q[k] + q[k + 1]) / 2 for k in range(N))
        else:
            J = n.w_time * T + n.w_kappa * (N1 + 1) + n.w_state * sum(q)
        self.f, self.g = J, ca.vertcat(*g)
        self.lbg, self.ubg = np.array(lbg), np.array(ubg)
        self.fun = ca.Function("ref_phases", [w], [self.f, self.g])
        lo, hi = [], []
        for k in range(N + 1):
            lo += list(ua.state_min) + list(ug.state_min) + [n.dt_min]
            hi += list(ua.state_max) + list(ug.state_max) + [n.dt_max]
            if k < N:
                lo += [ua.thrust_min] * 4 + [ug.force_min, ug.zeta_min]
                hi += [ua.thrust_max] * 4 + [ug.force_max, ug.zeta_max]
        self.lbw0, self.ubw0 = np.array(lo), np.array(hi)

    def solver(self, opts):
        """IPOPT on this NLP (the task enters through :meth:`bounds`)."""
        return ca.nlpsol("ref_phases", "ipopt", {"x": self.w, "f": self.f, "g": self.g}, opts)

    def bounds(self, task):
        lo, hi = self.lbw0.copy(), self.ubw0.copy()
        last = 23 * self.N
        for arr in (lo, hi):
            arr[0:12] = task[4:16]; arr[12:16] = task[0:4]
            arr[last:last + 12] = task[20:32]; arr[last + 12:last + 16] = task[16:20]
        return lo, hi
