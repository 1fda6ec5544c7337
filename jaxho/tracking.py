"""Following a plan between replans (docs/formulation.md §10): the plan's input of the current step plus
feedback on the error to the plan's reference.

The reference at time ``t`` inside step ``k`` of a plan is the plan flown from its node ``k`` with its
input ``u_k`` held for ``t - t_k`` (classical RK4, ``closed_loop.reference_substeps``): the continuous
flight the RK2 step approximates, so with no disturbance and an exact start the feedback only corrects
the RK2 model's own one-step error (§6). After the plan's end the reference is its goal at rest.

- **UAV**: ``u = u_k - K (x - x_ref)``, clipped to the rotor limits, with ``K`` the continuous-time LQR
  gain of the hover linearisation (``closed_loop.uav_q``, ``uav_r``; the yaw error wrapped to ±π; the position and
  velocity errors shortened to at most ``uav_position_error_max`` and ``uav_velocity_error_max``, so that a robot far
  off its reference is pulled back at a pace the hover linearisation holds for).
  About hover, because a plan's attitudes stay within a few tenths of a radian of it.
- **UGV**: the force ``F = m (a_k + k_p (p_ref - p) + k_d (v_ref - v))`` with ``a_k`` the plan's
  acceleration, given to the plant as magnitude and heading, the magnitude clipped to its limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .config import Config
from .dynamics import rk4, uav_ode, ugv_ode


def hover_lqr(cfg: Config) -> np.ndarray:
    """The UAV's LQR gain ``K (4, 12)`` about hover at the origin (``Q = diag(uav_q)``, ``R = uav_r I``)."""
    from scipy.linalg import solve_continuous_are

    p, c = cfg.uav, cfg.closed_loop
    x0, u0 = jnp.zeros(12), jnp.full(4, p.mass * p.g / 4.0)
    A = np.asarray(jax.jacfwd(lambda x: uav_ode(x, u0, p))(x0))
    B = np.asarray(jax.jacfwd(lambda u: uav_ode(x0, u, p))(u0))
    Q, R = np.diag(c.uav_q), c.uav_r * np.eye(4)
    P = solve_continuous_are(A, B, Q, R)
    return np.linalg.solve(R, B.T @ P)


@dataclass
class Plan:
    """What a tracker follows: nodes ``x_uav (N+1, 12)``, ``x_ugv (N+1, 4)``, inputs ``u_uav (N, 4)``,
    ``u_ugv (N, 2)``, steps ``dt (N,)``, starting at time ``t0``."""

    t0: float
    x_uav: np.ndarray
    x_ugv: np.ndarray
    u_uav: np.ndarray
    u_ugv: np.ndarray
    dt: np.ndarray

    @classmethod
    def of(cls, sol, t0: float = 0.0) -> Plan:
        """A :class:`jaxho.Solution` (or anything with those arrays) as a plan starting at ``t0``."""
        return cls(float(t0), *(np.asarray(getattr(sol, k), dtype=np.float64) for k in ("x_uav", "x_ugv", "u_uav", "u_ugv", "dt")))

    @property
    def times(self) -> np.ndarray:
        return self.t0 + np.concatenate([[0.0], np.cumsum(self.dt)])

    @property
    def end(self) -> float:
        return float(self.times[-1])


class Tracker:
    """The feedback of the module's docstring, for one config; :meth:`control` for one plan and time."""

    def __init__(self, cfg: Config):
        self.cfg = cfg
        p, g, c = cfg.uav, cfg.ugv, cfg.closed_loop
        self.K = hover_lqr(cfg)
        self.hover = np.full(4, p.mass * p.g / 4.0)
        fly_a = rk4(lambda x, u: uav_ode(x, u, p), c.reference_substeps)
        fly_g = rk4(lambda x, u: ugv_ode(x, u, g), c.reference_substeps)
        self._fly = jax.jit(lambda xa, ua, xg, ug, tau: (fly_a(xa, ua, tau), fly_g(xg, ug, tau)))

    def reference(self, plan: Plan, t: float):
        """``(x_uav_ref, x_ugv_ref, u_uav_k, u_ugv_k)`` at time ``t`` (see the module's docstring)."""
        times = plan.times
        if t >= times[-1]:
            return plan.x_uav[-1] * _at_rest(12), plan.x_ugv[-1] * _at_rest(4), self.hover, np.zeros(2)
        k = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(plan.dt) - 1))
        tau = max(t - times[k], 0.0)
        xa, xg = self._fly(plan.x_uav[k], plan.u_uav[k], plan.x_ugv[k], plan.u_ugv[k], tau)
        return np.asarray(xa), np.asarray(xg), plan.u_uav[k], plan.u_ugv[k]

    def control(self, plan: Plan, t: float, x_uav, x_ugv, feedback: bool = True):
        """The inputs ``(u_uav (4,), u_ugv (2,))`` at time ``t`` from the measured states."""
        p, g, c = self.cfg.uav, self.cfg.ugv, self.cfg.closed_loop
        xa_ref, xg_ref, ua, ug = self.reference(plan, t)
        a_ff = ug[0] * np.array([np.cos(ug[1]), np.sin(ug[1])]) / g.mass
        if not feedback:
            return np.asarray(ua, dtype=np.float64), np.asarray(ug, dtype=np.float64)
        e = np.asarray(x_uav, dtype=np.float64) - xa_ref
        e[5] = (e[5] + np.pi) % (2 * np.pi) - np.pi
        for part, most in ((slice(0, 3), c.uav_position_error_max), (slice(6, 9), c.uav_velocity_error_max)):
            size = float(np.linalg.norm(e[part]))
            if size > most:  # far off its reference (a stale plan, the safety filter's detour): a bounded pull back
                e[part] *= most / size
        u_uav = np.clip(ua - self.K @ e, p.thrust_min, p.thrust_max)
        xg = np.asarray(x_ugv, dtype=np.float64)
        F = g.mass * (a_ff + c.ugv_kp * (xg_ref[:2] - xg[:2]) + c.ugv_kd * (xg_ref[2:] - xg[2:]))
        f = float(np.hypot(*F))
        u_ugv = np.array([np.clip(f, g.force_min, g.force_max), np.arctan2(F[1], F[0]) if f > 0 else ug[1]])
        return u_uav, u_ugv


def _at_rest(n: int) -> np.ndarray:
    """A mask keeping the positions (and, for the UAV, the yaw) of a state and zeroing the rest."""
    m = np.zeros(n)
    if n == 12:
        m[[0, 1, 2, 5]] = 1.0
    else:
        m[:2] = 1.0
    return m
