"""A safety filter under the tracker (docs/formulation.md §10.1): at every plant step the tracker's command is
changed as little as possible so that each robot keeps out of every known obstacle.

**The barrier.** Obstacles are vertical cylinders, so only the robots' horizontal position dynamics matter, a
double integrator ``p'' = a`` for each (the UGV's force over its mass; the UAV's thrust vector over its mass).
For a robot at ``p``, ``v`` and an obstacle at ``c`` moving at ``v_o`` (as observed at that step), with
``r = p - c``, ``d = |r|``, ``n = r / d`` and the closing speed ``s = -n . (v - v_o)``, the barrier is the distance
left once the robot has braked::

    h = d - rho - beta(s),   beta(s) = (tau + s+ / (2 b)) s+ + dv (tau + s+ / b),
    rho = radius + robot radius + safety.margin,  s+ = max(s, 0)

with ``b`` the braking acceleration the filter counts on (below what the robot has), ``tau`` its reaction time
(the UAV's attitude has to turn before its acceleration does) and ``dv`` (``safety.turn_speed``) the change of an
obstacle's velocity allowed for over the time the robot looks ahead, ``tau + s+ / b`` (reacting, then braking):
the margin grows with the look-ahead. ``h`` has relative degree one in ``a``: with the obstacle's velocity held,
``h' = -s + beta'(s) (|w_t|^2 / d + n . a)``, ``beta' = tau + (s+ + dv) / b``, ``w_t`` the relative velocity
across ``n``. The filter asks ``h' >= -gamma h`` of every obstacle within ``safety.range``, an affine row in ``a``;
for ``s <= 0``, where ``h' = -s >= 0`` needs no row, it keeps ``beta' = tau + dv / b`` (tighter than needed, never
looser), so no row ever loses ``a``.

**The QP** ``min |a - a_nom|^2`` over those rows and ``|a| <= a_max`` has two unknowns: it is solved exactly by
enumerating its active sets (the unconstrained point, the projections onto each row and onto the disc, the rows'
pairwise intersections and their crossings with the disc; :func:`least_change`). Where the rows cannot all hold
within ``a_max`` (an obstacle that turned inside the braking distance) the point of least worst violation is taken.
When the tracker's command already satisfies every row the filter returns it unchanged, bit for bit.

**What it guarantees.** For the double integrator with ``|a| <= a_max`` and ``b <= a_max``: if ``h >= 0`` at one
instant and every obstacle keeps its velocity, braking along ``n`` keeps ``h >= 0`` (``h' >= 0`` there), so the
rows are always feasible and ``{h >= 0}`` is forward invariant in continuous time: the robot stays ``rho`` from
every centre. What it does not cover, and what the margins are for: the plant steps at ``closed_loop.rate`` (the
command is held for a step), the UAV's acceleration follows its attitude with a lag (``uav_reaction``), the wind
and the UGV's noise force (``a_max - b`` of headroom), and the world's obstacles turn at random events: a turn can
raise ``s`` at once (by at most twice ``obstacles.speed_max``), and ``h`` drops by ``beta(s + ds) - beta(s)``;
``turn_speed`` covers a change of that size made within the look-ahead, ``margin`` what is left.

**Realising the command.** The UGV's force is ``m a`` (its heading and magnitude, exact). The UAV flies the
filtered horizontal acceleration by a cascade: the thrust direction that gives it (with the tracker's own vertical
acceleration, the yaw held) and the tracker's LQR attitude and rate gains towards that attitude.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import Config


@dataclass
class Intervention:
    """One step's filter record for one robot: ``active`` (rows the command had to meet with equality, or that the
    tracker's command broke), ``h`` (the smallest barrier value over the obstacles in range, m; inf: none in range)
    and ``change`` (|a - a_nom|, m/s^2; 0: the tracker's command untouched)."""

    active: int
    h: float
    change: float


NONE = Intervention(0, float("inf"), 0.0)


def barrier_rows(p, v, centres, velocities, rho, brake: float, reaction: float, gamma: float, turn_speed: float = 0.0):
    """For one robot at ``p (2,)``, ``v (2,)`` and obstacles ``centres (m, 2)``, ``velocities (m, 2)``, ``rho (m,)``:
    ``(h (m,), G (m, 2), g (m,))``: the barrier values and the rows ``G a >= g`` of ``h' >= -gamma h``."""
    r = np.asarray(p, dtype=np.float64)[None, :2] - centres
    d = np.maximum(np.hypot(r[:, 0], r[:, 1]), 1e-9)
    n = r / d[:, None]
    w = np.asarray(v, dtype=np.float64)[None, :2] - velocities
    s = -np.einsum("ij,ij->i", n, w)
    sp = np.maximum(s, 0.0)
    h = d - rho - (reaction + sp / (2.0 * brake)) * sp - turn_speed * (reaction + sp / brake)
    slope = reaction + (sp + turn_speed) / brake  # beta'(s), kept at its s = 0 value for s <= 0 (the module's docstring)
    wt2 = np.maximum(np.einsum("ij,ij->i", w, w) - s ** 2, 0.0)
    return h, slope[:, None] * n, -gamma * h + s - slope * wt2 / d


def least_change(a_nom, G, g, a_max: float, tol: float = 1e-9):
    """``argmin |a - a_nom|^2`` over ``G a >= g`` and ``|a| <= a_max`` in two dimensions, exactly (the optimum is one
    of the candidate points of its active set), as ``(a, feasible)``. Where no point holds every row within the disc,
    the point of the smallest worst violation (per unit of row norm) among the candidates and full braking along each
    row. ``a_nom`` itself is returned, untouched, when it meets every row (whatever its norm)."""
    a_nom = np.asarray(a_nom, dtype=np.float64)
    if not len(g) or np.all(G @ a_nom >= g - tol):
        return a_nom, True
    norms = np.maximum(np.linalg.norm(G, axis=1), 1e-12)
    cands = [a_nom * min(1.0, a_max / max(np.linalg.norm(a_nom), 1e-12))]
    for i in range(len(g)):
        cands.append(a_nom + (g[i] - G[i] @ a_nom) / norms[i] ** 2 * G[i])
        cands += _line_circle(G[i], g[i], a_max)
        for j in range(i + 1, len(g)):
            M = np.array([G[i], G[j]])
            if abs(np.linalg.det(M)) > 1e-12:
                cands.append(np.linalg.solve(M, np.array([g[i], g[j]])))
    C = np.array(cands)
    ok = np.all(C @ G.T >= g - tol, axis=1) & (np.linalg.norm(C, axis=1) <= a_max * (1 + 1e-9) + tol)
    if ok.any():
        cost = np.where(ok, np.sum((C - a_nom) ** 2, axis=1), np.inf)
        return C[int(np.argmin(cost))], True
    C = np.concatenate([C, a_max * G / norms[:, None]])
    C = C * np.minimum(1.0, a_max / np.maximum(np.linalg.norm(C, axis=1), 1e-12))[:, None]
    worst = np.max((g[None, :] - C @ G.T) / norms[None, :], axis=1)
    return C[int(np.argmin(worst + 1e-9 * np.sum((C - a_nom) ** 2, axis=1)))], False


def _line_circle(G, g: float, radius: float) -> list:
    """The points where the line ``G a = g`` crosses the circle ``|a| = radius`` (none, or two)."""
    nn = float(G @ G)
    if nn < 1e-24:
        return []
    foot = g / nn * G
    left = radius ** 2 - float(foot @ foot)
    if left < 0:
        return []
    t = np.array([-G[1], G[0]]) / np.sqrt(nn) * np.sqrt(left)
    return [foot + t, foot - t]


class SafetyFilter:
    """The filter of the module's docstring for one config (``[safety]``, the obstacles' and robots' radii), for
    both robots: :meth:`filter` takes the tracker's inputs, the states and the obstacles as observed, and returns
    the inputs to apply with each robot's :class:`Intervention`."""

    def __init__(self, cfg: Config, K=None):
        from .tracking import hover_lqr

        self.cfg, s = cfg, cfg.safety
        self.K_att = (hover_lqr(cfg) if K is None else np.asarray(K))[:, [3, 4, 5, 9, 10, 11]]
        self.radius = {"uav": cfg.obstacles.uav_radius, "ugv": cfg.obstacles.ugv_radius}
        self.brake = {"uav": s.uav_brake, "ugv": s.ugv_brake}
        self.reaction = {"uav": s.uav_reaction, "ugv": s.ugv_reaction}
        self.a_max = {"uav": s.uav_accel_max, "ugv": cfg.ugv.force_max / cfg.ugv.mass}
        if s.ugv_brake > self.a_max["ugv"]:
            from .errors import ConfigError

            raise ConfigError(f"config [safety]: ugv_brake = {s.ugv_brake} m/s^2 is more than the UGV has "
                              f"(ugv.force_max / ugv.mass = {self.a_max['ugv']:g})")

    def rows(self, robot: str, p, v, obstacles):
        """The barrier values and rows of ``robot`` at ``p``, ``v`` against the obstacle rows ``[x, y, radius, vx,
        vy]`` within ``safety.range`` of its surface (:func:`barrier_rows`)."""
        s = self.cfg.safety
        obstacles = np.asarray(obstacles, dtype=np.float64).reshape(-1, 5)
        rho = obstacles[:, 2] + self.radius[robot] + s.margin
        near = np.hypot(*(obstacles[:, :2] - np.asarray(p[:2])).T) - rho <= s.range
        o = obstacles[near]
        return barrier_rows(p, v, o[:, :2], o[:, 3:5], rho[near], self.brake[robot], self.reaction[robot], s.gamma,
                            s.turn_speed)

    def _one(self, robot: str, p, v, a_nom, obstacles):
        h, G, g = self.rows(robot, p, v, obstacles)
        if not len(h):
            return a_nom, NONE
        a, _ = least_change(a_nom, G, g, self.a_max[robot])
        if a is a_nom:
            return a_nom, Intervention(0, float(h.min()), 0.0)
        active = int(np.sum(np.abs(G @ a - g) <= 1e-6 * (1 + np.abs(g))) + np.sum(G @ a < g - 1e-9))
        return a, Intervention(max(active, 1), float(h.min()), float(np.linalg.norm(a - a_nom)))

    def filter(self, u_uav, u_ugv, x_uav, x_ugv, obstacles):
        """``(u_uav, u_ugv, (uav Intervention, ugv Intervention))``: the tracker's inputs, unchanged (the same
        arrays) where they keep every barrier row, else the least change of each robot's horizontal acceleration."""
        if obstacles is None or not len(obstacles):
            return u_uav, u_ugv, (NONE, NONE)
        pa, pg = self.cfg.uav, self.cfg.ugv
        # the UGV: its acceleration is its force over its mass, given as magnitude and heading
        a_g = u_ugv[0] * np.array([np.cos(u_ugv[1]), np.sin(u_ugv[1])]) / pg.mass
        a, rec_g = self._one("ugv", x_ugv[:2], x_ugv[2:4], a_g, obstacles)
        if a is not a_g:
            f = float(np.hypot(*a)) * pg.mass
            u_ugv = np.array([np.clip(f, pg.force_min, pg.force_max), np.arctan2(a[1], a[0]) if f > 0 else u_ugv[1]])
        # the UAV: the thrust vector's horizontal part, at the attitude it has now
        acc = _body_z(x_uav[3:6]) * float(np.sum(u_uav)) / pa.mass - np.array([0.0, 0.0, pa.g])
        a_h = acc[:2]
        a, rec_a = self._one("uav", x_uav[:2], x_uav[6:8], a_h, obstacles)
        if a is not a_h:
            u_uav = self._uav_inputs(np.array([a[0], a[1], acc[2]]), x_uav)
        return u_uav, u_ugv, (rec_a, rec_g)

    def _uav_inputs(self, acc, x):
        """Rotor forces that turn the UAV towards the thrust direction of ``acc`` (3,) (yaw held), with that thrust."""
        p, s = self.cfg.uav, self.cfg.safety
        A = acc + np.array([0.0, 0.0, p.g])
        A[2] = max(A[2], 0.1 * p.g)
        psi = float(x[5])
        phi, theta, thrust = thrust_attitude(A, psi, p.mass)
        phi, theta = float(np.clip(phi, -s.tilt_max, s.tilt_max)), float(np.clip(theta, -s.tilt_max, s.tilt_max))
        err = np.concatenate([np.asarray(x[3:6], dtype=np.float64) - np.array([phi, theta, psi]), np.asarray(x[9:12])])
        return np.clip(thrust / 4.0 - self.K_att @ err, p.thrust_min, p.thrust_max)


def thrust_attitude(A, psi: float, mass: float) -> tuple[float, float, float]:
    """The roll, pitch (ZYX, at yaw ``psi``) and total thrust (N) whose thrust vector over ``mass`` is ``A (3,)``, the
    specific force (acceleration plus gravity): the inverse of :func:`_body_z` times thrust."""
    A = np.asarray(A, dtype=np.float64)
    c, sn = np.cos(psi), np.sin(psi)
    b = np.array([c * A[0] + sn * A[1], -sn * A[0] + c * A[1], A[2]]) / np.linalg.norm(A)  # in the yaw frame
    return float(np.arcsin(np.clip(-b[1], -1.0, 1.0))), float(np.arctan2(b[0], b[2])), mass * float(np.linalg.norm(A))


def _body_z(xi) -> np.ndarray:
    """The third column of :func:`jaxho.dynamics.rotation` (the thrust's direction), in numpy for the plant's loop."""
    phi, theta, psi = (float(v) for v in xi)
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    return np.array([cp * st * cf + sp * sf, sp * st * cf - cp * sf, ct * cf])


__all__ = ["Intervention", "SafetyFilter", "barrier_rows", "least_change"]
