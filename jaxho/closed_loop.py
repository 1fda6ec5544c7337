"""Flying plans in the simulated world (docs/formulation.md §10): the plant of :mod:`jaxho.plant`
driven by the feedback of :mod:`jaxho.tracking`.

:func:`fly` follows one plan without replanning (the building block, and the check that the simulator
reproduces a plan); closed-loop replanning around moving obstacles is issue 18's next part.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import Config, load_config
from .plant import ObstacleWorld, Wind, plant_steps
from .tracking import Plan, Tracker


@dataclass
class Flight:
    """A simulated flight at the plant's rate: times ``t (K+1,)``, states ``x_uav (K+1, 12)``,
    ``x_ugv (K+1, 4)``, the inputs applied ``u_uav (K, 4)``, ``u_ugv (K, 2)`` and the wind ``(K, 3)``."""

    t: np.ndarray
    x_uav: np.ndarray
    x_ugv: np.ndarray
    u_uav: np.ndarray
    u_ugv: np.ndarray
    wind: np.ndarray

    def at(self, times) -> tuple[np.ndarray, np.ndarray]:
        """The states at the flight's samples nearest to ``times`` (a plan's node times are samples)."""
        i = np.clip(np.searchsorted(self.t, np.asarray(times) - 1e-9), 0, len(self.t) - 1)
        return self.x_uav[i], self.x_ugv[i]


def fly(plan, cfg: Config | None = None, seed: int = 0, duration: float | None = None, feedback: bool = True,
        disturbances: bool = True, x_uav0=None, x_ugv0=None) -> Flight:
    """Fly ``plan`` (a :class:`~jaxho.tracking.Plan` or a solution) from its start (or ``x_uav0``,
    ``x_ugv0``) for ``duration`` (default: to its end) at ``closed_loop.rate``: the plan's input of each
    step plus feedback (``feedback``), with the configured disturbances (``disturbances``: or none)."""
    cfg = cfg or load_config()
    plan = plan if isinstance(plan, Plan) else Plan.of(plan)
    c = cfg.closed_loop
    rng = np.random.default_rng(seed)
    T = plan.end - plan.t0 if duration is None else float(duration)
    ts = _grid(plan, T, c.rate)
    K = len(ts) - 1
    step_a, step_g = plant_steps(cfg)
    tracker = Tracker(cfg)
    wind = Wind(np.asarray(c.wind_std) * disturbances, c.wind_tau, rng)
    xa = np.array(plan.x_uav[0] if x_uav0 is None else x_uav0, dtype=np.float64)
    xg = np.array(plan.x_ugv[0] if x_ugv0 is None else x_ugv0, dtype=np.float64)
    XA, XG, UA, UG, W = [xa], [xg], [], [], []
    for k in range(K):
        h = ts[k + 1] - ts[k]
        ua, ug = tracker.control(plan, ts[k], xa, xg, feedback)
        force = wind.force.copy()
        noise = c.ugv_force_noise * disturbances * rng.standard_normal(2)  # a force added in the plant
        xa = np.asarray(step_a(xa, ua, force, h))
        xg = np.asarray(step_g(xg, ug, noise, h))
        wind.advance(h)
        XA.append(xa), XG.append(xg), UA.append(ua), UG.append(ug), W.append(force)
    return Flight(ts, np.array(XA), np.array(XG), np.array(UA), np.array(UG), np.array(W).reshape(-1, 3))


def _grid(plan: Plan, duration: float, rate: float) -> np.ndarray:
    """The plant's sample times over ``[t0, t0 + duration]``: steps of at most ``1 / rate``, with every
    node time of the plan a sample, so that a plan's input switches exactly at its nodes."""
    t0, t1 = plan.t0, plan.t0 + duration
    knots = np.unique(np.concatenate([[t0, t1], plan.times[(plan.times > t0) & (plan.times < t1)]]))
    out = [np.array([t0])]
    for a, b in zip(knots[:-1], knots[1:]):
        n = max(1, int(np.ceil((b - a) * rate - 1e-9)))
        out.append(a + (b - a) * np.arange(1, n + 1) / n)
    return np.concatenate(out)


__all__ = ["Flight", "ObstacleWorld", "fly"]
