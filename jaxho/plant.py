"""The simulated world a plan is flown in (docs/formulation.md §10): the robots' true dynamics, the
disturbances, and obstacles that do not move as predicted.

The plant integrates the same ODEs the planner's model is made of (:func:`jaxho.dynamics.uav_ode`,
:func:`~jaxho.dynamics.ugv_ode`) with classical RK4 at ``closed_loop.rate`` (>= 100 Hz), plus external
forces: a wind force on the UAV, an Ornstein-Uhlenbeck process per axis (stationary standard deviation
``wind_std``, correlation time ``wind_tau``, advanced exactly at each plant step), and a noise force on
the UGV, independent per step and axis (``ugv_force_noise``). The planner's RK2 steps of up to 0.5 s are
the model; this is the plant. Every level can be set to zero.

Obstacles move at constant velocity between the events of a Poisson process (rate
``obstacle_change_rate``) at which a moving obstacle turns by up to ``obstacle_turn_max`` and takes a
new speed up to ``obstacles.speed_max``; a standing one stays. The planner sees an obstacle's current
position and velocity only (:meth:`ObstacleWorld.observe`).

Everything random draws from ``numpy.random.default_rng`` seeded by the caller, so a flight is a
function of its seed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import numpy as np

from .config import Config
from .dynamics import uav_ode, ugv_ode

Array = jax.Array


def disturbed_odes(cfg: Config):
    """``(uav, ugv)``: the ODEs with an external force, ``f(x, u, force (3,) or (2,)) -> x_dot``."""
    pu, pg = cfg.uav, cfg.ugv

    def uav(x, u, force):
        return uav_ode(x, u, pu).at[6:9].add(force / pu.mass)

    def ugv(x, u, force):
        return ugv_ode(x, u, pg).at[2:4].add(force / pg.mass)

    return uav, ugv


def rk4_step(ode):
    """One classical RK4 step ``(x, u, force, h) -> x`` of an ODE with input and force held over the step."""

    def step(x, u, force, h):
        k1 = ode(x, u, force)
        k2 = ode(x + 0.5 * h * k1, u, force)
        k3 = ode(x + 0.5 * h * k2, u, force)
        k4 = ode(x + h * k3, u, force)
        return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    return step


def plant_steps(cfg: Config):
    """The plant's jitted steps ``(uav_step, ugv_step)``, each ``(x, u, force, h) -> x``."""
    uav, ugv = disturbed_odes(cfg)
    return jax.jit(rk4_step(uav)), jax.jit(rk4_step(ugv))


@dataclass
class Wind:
    """The wind force on the UAV (N): per axis an Ornstein-Uhlenbeck process ``dF = -F / tau dt + sigma
    sqrt(2 / tau) dW``, started from its stationary distribution and advanced exactly (AR(1) with
    ``a = exp(-h / tau)``, innovation ``sigma sqrt(1 - a^2)``)."""

    std: np.ndarray
    tau: float
    rng: np.random.Generator
    force: np.ndarray = field(init=False)

    def __post_init__(self):
        self.std = np.asarray(self.std, dtype=np.float64)
        self.force = self.std * self.rng.standard_normal(3)

    def advance(self, h: float) -> np.ndarray:
        a = np.exp(-h / self.tau)
        self.force = a * self.force + self.std * np.sqrt(1.0 - a * a) * self.rng.standard_normal(3)
        return self.force


class ObstacleWorld:
    """The obstacles' true motion: rows ``[x, y, radius, vx, vy]`` at ``t = 0``, then piecewise constant
    velocity (see the module's docstring). :meth:`observe` gives what the planner is told at time ``t``:
    every obstacle's current position and velocity, as rows of a scene that starts at ``t``."""

    def __init__(self, obstacles, cfg: Config, rng: np.random.Generator, horizon: float):
        self.rows = np.zeros((0, 5)) if obstacles is None else np.asarray(obstacles, dtype=np.float64).reshape(-1, 5)
        c = cfg.closed_loop
        speed_max = cfg.obstacles.speed_max
        # per obstacle: event times and the velocity from each event on (the first segment is the given one)
        self.segments: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        for x, y, _, vx, vy in self.rows:
            times, vels = [0.0], [np.array([vx, vy])]
            if (vx != 0 or vy != 0) and c.obstacle_change_rate > 0:
                t = rng.exponential(1.0 / c.obstacle_change_rate)
                while t < horizon:
                    v = vels[-1]
                    heading = np.arctan2(v[1], v[0]) + rng.uniform(-c.obstacle_turn_max, c.obstacle_turn_max)
                    speed = rng.uniform(0.1 * speed_max, speed_max)
                    times.append(t)
                    vels.append(speed * np.array([np.cos(heading), np.sin(heading)]))
                    t += rng.exponential(1.0 / c.obstacle_change_rate)
            starts = [np.array([x, y])]
            for i in range(1, len(times)):  # where each segment begins
                starts.append(starts[-1] + (times[i] - times[i - 1]) * vels[i - 1])
            self.segments.append((np.array(times), np.array(vels), np.array(starts)))

    def __len__(self) -> int:
        return len(self.rows)

    def state(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Centres ``(m, 2)`` and velocities ``(m, 2)`` at time ``t``."""
        c, v = np.zeros((len(self), 2)), np.zeros((len(self), 2))
        for j, (times, vels, starts) in enumerate(self.segments):
            i = int(np.searchsorted(times, t, side="right") - 1)
            c[j], v[j] = starts[i] + (t - times[i]) * vels[i], vels[i]
        return c, v

    def observe(self, t: float) -> np.ndarray:
        """The rows a planner starting at ``t`` gets: current centre, the radius, current velocity."""
        c, v = self.state(t)
        return np.concatenate([c, self.rows[:, 2:3], v], axis=1)

    def centres(self, ts: np.ndarray) -> np.ndarray:
        """Centres ``(len(ts), m, 2)`` at the times ``ts``."""
        return np.stack([self.state(float(t))[0] for t in np.asarray(ts)]) if len(self) else np.zeros((len(ts), 0, 2))
