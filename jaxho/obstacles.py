"""Obstacles: vertical cylinders of unlimited height whose centres move at constant velocity (docs/formulation.md §2.1).

An obstacle is one row ``[x, y, radius, vx, vy]`` (m, m/s): at mission time ``t`` its centre is
``(x + vx t, y + vy t)``. A scene is a task and an ``(m, 5)`` array, ``0 <= m <= obstacles.max``.
Both robots keep their x-y centres at least ``radius + robot radius`` from every obstacle
(``obstacles.uav_radius``, ``ugv_radius``).

Between two nodes a robot moves up to a metre, so the NLP does not constrain the nodes alone. Each
step's position path, which the RK2 model makes the quadratic ``p(s) = p_k + s v_k + s^2 (p_k+1 - p_k -
dt v_k) / dt^2`` (exact for the UGV, whose acceleration is constant over a step), is sampled at the
nodes and at its half-time point ``p(dt/2) = (3 p_k + p_k+1) / 4 + dt v_k / 4``: ``2N`` segments. In
each obstacle's own (moving) frame a segment of relative length ``L`` whose two ends are at least
``sqrt(R^2 + L^2 / 4)`` from the centre stays at least ``R`` from it everywhere along its chord, so
both ends of every segment get the smooth row ``|q - c|^2 - R^2 - L^2 / 4 >= 0`` with
``R = radius + robot radius + obstacles.margin``. The margin covers what the chord leaves out: the
path's curvature within a half step and the RK2 model's own error against the continuous dynamics.
:func:`jaxho.feasibility.clearance` holds every plan to the continuous dynamics, densely.

These functions are ``jax.numpy``: the NLP gets them translated to CasADi (:mod:`jaxho.ocp`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .config import Config
from .errors import JaxhoError
from .states import COLUMNS
from .tasks import SLICES, as_numbers

Array = jax.Array
#: the columns of an obstacle row
FIELDS = ("x", "y", "radius", "vx", "vy")
WIDTH = len(FIELDS)
#: the robots, in the order their rows are stacked in the NLP
ROBOTS = ("uav", "ugv")


class ObstacleError(JaxhoError, ValueError):
    """Obstacles of the wrong shape, with non-finite entries, a radius <= 0, too many rows, or one that
    holds a robot's start (or, standing still, its goal)."""


def robot_radius(cfg: Config, robot: str) -> float:
    return cfg.obstacles.uav_radius if robot == "uav" else cfg.obstacles.ugv_radius


def validate_obstacles(obstacles, task: np.ndarray, cfg: Config) -> np.ndarray:
    """``obstacles`` as a float64 ``(m, 5)`` array, or :class:`ObstacleError` naming the row and field.

    A row is refused if it is not finite, its radius is not positive, or a robot's start lies inside it
    inflated by that robot's radius and ``obstacles.margin`` (at ``t = 0``; the NLP's rows would be
    violated there); a standing obstacle (``vx = vy = 0``) is also refused where it holds a robot's goal.
    A moving one may cross a goal: the robot then waits for it to pass.
    """
    arr = as_numbers(obstacles, "obstacles", ObstacleError)
    if arr.ndim == 1 and arr.size == WIDTH:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != WIDTH:
        raise ObstacleError(f"obstacles have shape (m, {WIDTH}) = rows {list(FIELDS)}, got {arr.shape}")
    m = cfg.obstacles.max
    if len(arr) > m:
        raise ObstacleError(f"{len(arr)} obstacle rows, more than obstacles.max = {m}")
    for i, row in enumerate(arr):
        for j, name in enumerate(FIELDS):
            if not np.isfinite(row[j]):
                raise ObstacleError(f"obstacles[{i}].{name} is {row[j]}: every entry must be finite")
        if row[2] <= 0:
            raise ObstacleError(f"obstacles[{i}].radius is {row[2]:g}: it must be > 0")
        for robot in ROBOTS:
            pos = COLUMNS[robot]["position"]
            R = row[2] + robot_radius(cfg, robot) + cfg.obstacles.margin  # the NLP's own rows hold at the start
            for where in ("start", "goal"):
                if where == "goal" and (row[3] != 0 or row[4] != 0):
                    continue
                p = task[SLICES[f"{robot}_{where}"]][pos][:2]
                d = float(np.hypot(*(p - row[:2])))
                if d < R:
                    raise ObstacleError(f"obstacles[{i}] (x, y, radius) holds the {robot.upper()}'s {where}: it is "
                                        f"{d:.3f} m from the centre, inside radius + {robot.upper()} radius + margin = {R:.3f} m")
    return arr


def push_out(p: np.ndarray, t: np.ndarray, obstacles: np.ndarray, inflation: float, factor: float = 1.2) -> np.ndarray:
    """A path's nodes moved out of the obstacles: each node ``p_k (N+1, 2)`` closer than ``factor`` x the
    inflated radius to an obstacle's centre at ``t_k`` is moved radially to that distance (sideways from
    the path where it is on the centre). The cold start of a scene: IPOPT started on a straight line
    through an obstacle often stops with a local infeasibility."""
    out = np.array(p, dtype=np.float64, copy=True)
    for x, y, r, vx, vy in obstacles:
        R = factor * (r + inflation)
        for k in range(1, len(out) - 1):  # start and goal are fixed
            c = np.array([x + vx * t[k], y + vy * t[k]])
            d = out[k] - c
            n = float(np.hypot(*d))
            if n < R:
                if n < 1e-9:
                    along = out[min(k + 1, len(out) - 1)] - out[k - 1]
                    d, n = np.array([-along[1], along[0]]), float(np.hypot(*along)) or 1.0
                out[k] = c + d / n * R
    return out


def goal_free_duration(T: float, goals: dict[str, np.ndarray], obstacles: np.ndarray, cfg: Config,
                       grid: float = 0.05, hold: float = 0.25) -> float:
    """A start's mission duration, ``T`` moved to where no obstacle holds a goal: a plan ends with each robot
    on its goal (``goals``: robot -> x-y), so none can end while an obstacle (inflated by the robot's radius
    and ``obstacles.margin``, as in the NLP) holds one, and IPOPT started so stops in a local infeasibility
    (scene 84 of seed 2028, whose goals are free only for a mission three times the usual length).

    ``T`` itself where both goals are clear then; else the shortest longer duration in ``[N dt_min, N dt_max]``
    (on a ``grid``) at least ``hold`` inside a free window (at its edge where the window is shorter), or, with
    none longer, the longest shorter one; ``T`` where none is free. Stretched rather than squeezed: from the
    squeezed start (2.9 s for 3.7 s) of scene 57 of seed 2028 IPOPT found a plan of 0.5 s and 0.02 s steps
    whose RK2 error (0.49 m) took it 1.2 cm into an obstacle (docs/formulation.md §2.1)."""
    obstacles = np.asarray(obstacles, dtype=np.float64).reshape(-1, 5)
    if not len(obstacles):
        return float(T)
    N, nlp = cfg.nlp.horizon, cfg.nlp
    t = np.arange(N * nlp.dt_min, N * nlp.dt_max + grid / 2, grid)

    def free(times):
        ok = np.ones(len(times), dtype=bool)
        for robot, p in goals.items():
            R = obstacles[:, 2] + robot_radius(cfg, robot) + cfg.obstacles.margin
            c = obstacles[None, :, :2] + times[:, None, None] * obstacles[None, :, 3:5]
            ok &= np.all(np.hypot(*(c - np.asarray(p)[:2]).transpose(2, 0, 1)) >= R, axis=1)
        return ok

    if free(np.array([T]))[0]:
        return float(T)
    ok = free(t)
    if not ok.any():
        return float(T)
    k = max(1, int(round(hold / grid)))
    inner = ok.copy()  # free with `hold` of free time on both sides (within the duration box)
    for s in range(1, k + 1):
        inner[s:] &= ok[:-s]
        inner[:-s] &= ok[s:]
    pick = inner if inner.any() else ok
    later = pick & (t > T)
    if later.any():  # stretched, not squeezed: the robots may wait, but not go faster than the start's pace
        return float(t[later][0])
    return float(t[pick][-1])


def centres(obstacles: Array, t: Array) -> Array:
    """``(m, 5), (...) -> (..., m, 2)``: the obstacles' centres at times ``t``."""
    t = jnp.asarray(t)[..., None, None]
    return obstacles[:, :2] + t * obstacles[:, 3:5]


def node_times(dt) -> np.ndarray:
    """``(N,) -> (N+1,)``: ``t_k = sum_{i<k} dt_i`` (numpy; the scene NLP has them as variables)."""
    return np.concatenate([[0.0], np.cumsum(np.asarray(dt, dtype=np.float64))])


def sample_points(p: Array, v: Array, t: Array, dt: Array) -> tuple[Array, Array]:
    """The RK2 path's samples: nodes and half-time points, ``(2N+1, 2)`` positions and ``(2N+1,)`` times.

    ``p (N+1, 2)`` and ``v (N+1, 2)`` are a robot's x-y positions and velocities, ``t (N+1,)`` the node
    times, ``dt (N,)`` the steps.
    """
    mid = 0.75 * p[:-1] + 0.25 * p[1:] + 0.25 * dt[:, None] * v[:-1]
    N = dt.shape[0]
    pts = jnp.concatenate([jnp.stack([p[:-1], mid], axis=1).reshape(2 * N, 2), p[-1:]])
    ts = jnp.concatenate([jnp.stack([t[:-1], t[:-1] + 0.5 * dt], axis=1).reshape(2 * N), t[-1:]])
    return pts, ts


def segment_rows(pts: Array, ts: Array, obstacles: Array, inflation: Array) -> Array:
    """``(m, 2, 2N)``: for each obstacle and each segment between consecutive samples, the rows
    ``|q - c|^2 - R^2 - L^2 / 4`` of its two ends (``>= 0`` keeps the chord clear), in the obstacle's
    frame; ``R = radius + inflation``."""
    q = pts[None] - centres(obstacles, ts).transpose(1, 0, 2)  # (m, S, 2): relative positions
    d2 = jnp.sum(q * q, axis=-1)  # (m, S)
    seg = q[:, 1:] - q[:, :-1]
    quarter = 0.25 * jnp.sum(seg * seg, axis=-1)  # (m, S-1)
    R2 = ((obstacles[:, 2] + inflation) ** 2)[:, None]
    return jnp.stack([d2[:, :-1] - R2 - quarter, d2[:, 1:] - R2 - quarter], axis=1)


def scene_rows(x_uav: Array, x_ugv: Array, t: Array, dt: Array, obstacles: Array, cfg: Config) -> Array:
    """Every obstacle row of the NLP, ``(2 robots, m, 2, 2N)`` flattened in that order (robot-major);
    ``t (N+1,)`` the node times."""
    out = []
    for robot, x in (("uav", x_uav), ("ugv", x_ugv)):
        pos, vel = COLUMNS[robot]["position"], COLUMNS[robot]["velocity"]
        pts, ts = sample_points(x[:, pos][:, :2], x[:, vel][:, :2], t, dt)
        out.append(segment_rows(pts, ts, obstacles, robot_radius(cfg, robot) + cfg.obstacles.margin))
    return jnp.stack(out).reshape(-1)
