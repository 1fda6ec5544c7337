"""Scenes: a task and obstacles placed where they matter (docs/formulation.md §2.1).

Scene ``i`` of seed ``S`` is task ``i`` of stream ``S`` (:func:`jaxho.sample_task`) with 1 to
``obstacles.max`` obstacles drawn from their own stream ``(S, i, 1, 0)``, so it is deterministic like a
task. Where that task leaves no room for the first obstacle (its path is everywhere within reach of
its starts and goals), or its obstacles wall a start off, task ``i + a 10^6`` with the stream ``(S, i, 1, a)`` is
used, for the first ``a`` that has room.
The first obstacle crosses the obstacle-free optimum's path: it is on one robot's (chosen at random)
path at the time that robot passes a node drawn from the middle half of the mission; the others
stand or move anywhere around the mission. Each moves with probability ``obstacles.moving_fraction``,
at a speed up to ``obstacles.speed_max`` in a random heading. A drawn obstacle that holds a start (or,
standing, a goal) is drawn again (:func:`jaxho.obstacles.validate_obstacles`), and so is one that reaches
a start before ``obstacles.start_clear_time`` or holds a goal after ``goal_free_after``, and a scene whose
standing obstacles wall a start off (:func:`jaxho.corridor.enclosed`, a proof) is refused as the task is: a scene
no robot could fly is no test of the planner.
"""

from __future__ import annotations

import numpy as np

from .config import Config, load_config
from .corridor import enclosed
from .obstacles import ObstacleError, validate_obstacles
from .tasks import sample_task

#: draws of one obstacle before it is given up (it then is left out)
TRIES = 200
#: tasks tried per scene (see :func:`sample_scene`) and the index stride between them
TASK_TRIES, TASK_STRIDE = 10, 1_000_000
#: s: the time grid on which a sampled obstacle's sweep over starts and goals is checked
_GRID = 0.05


def _fair(row: np.ndarray, task: np.ndarray, cfg: Config) -> bool:
    """Whether an obstacle leaves the robots a chance: it reaches no start before
    ``obstacles.start_clear_time`` (they start at rest) and holds no goal after ``goal_free_after``,
    within the longest mission ``N dt_max`` (distances with the robot radius and the margin)."""
    from .obstacles import robot_radius
    from .tasks import SLICES

    o = cfg.obstacles
    t = np.arange(0.0, cfg.nlp.horizon * cfg.nlp.dt_max + _GRID, _GRID)
    c = row[:2] + t[:, None] * row[3:5]
    for robot in ("uav", "ugv"):
        R = row[2] + robot_radius(cfg, robot) + o.margin
        for where, window in (("start", t <= o.start_clear_time), ("goal", t >= o.goal_free_after)):
            p = task[SLICES[f"{robot}_{where}"]][:2]
            if np.any(np.hypot(*(c[window] - p).T) < R):
                return False
    return True


def sample_scene(seed: int, index: int, cfg: Config | None = None, planner=None) -> tuple[np.ndarray, np.ndarray]:
    """Scene ``index`` of stream ``seed``: ``(task (32,), obstacles (m, 5))``, ``1 <= m <= obstacles.max``.

    ``planner`` (a :class:`jaxho.HandoverPlanner` of ``cfg``, built if not given) solves the task without
    obstacles to place the first one on a robot's path; where that solve fails, the straight lines from
    start to goal stand in for the path.
    """
    cfg = cfg or load_config()
    if planner is None:
        from .planner import HandoverPlanner

        planner = HandoverPlanner(cfg)
    for a in range(TASK_TRIES):
        task = sample_task(seed, index + a * TASK_STRIDE, cfg)
        rows = _obstacles(task, np.random.default_rng([int(seed), int(index), 1, a]), cfg, planner)
        if len(rows) and enclosed(task, rows, cfg) is None:
            break
    return task, rows


def _obstacles(task: np.ndarray, rng: np.random.Generator, cfg: Config, planner) -> np.ndarray:
    """The obstacles of one scene's task (none if not even the first could be placed)."""
    o = cfg.obstacles
    m = int(rng.integers(1, o.max + 1))
    free = planner.solve(task)
    N = cfg.nlp.horizon
    if free.success:
        paths = {"uav": free.x_uav[:, :2], "ugv": free.x_ugv[:, :2]}
        times = np.concatenate([[0.0], np.cumsum(free.dt)])
    else:  # straight lines at the cold start's pace
        guess = planner.formulation.trajectories(planner.cold_start(task).w0)
        paths = {"uav": guess["x_uav"][:, :2], "ugv": guess["x_ugv"][:, :2]}
        times = np.concatenate([[0.0], np.cumsum(guess["dt"])])
    every = np.concatenate(list(paths.values()))
    lo, hi = every.min(0) - 1.0, every.max(0) + 1.0
    rows: list[np.ndarray] = []
    for j in range(m):
        for _ in range(TRIES):
            radius = rng.uniform(*o.radius)
            moving = rng.uniform() < o.moving_fraction
            v = (rng.uniform(0.1 * o.speed_max, o.speed_max) * np.array([np.cos(h := rng.uniform(0, 2 * np.pi)), np.sin(h)])
                 if moving else np.zeros(2))
            if j == 0:  # on a robot's path when it passes node k
                robot = ("uav", "ugv")[int(rng.integers(2))]
                k = int(rng.integers(N // 4, 3 * N // 4 + 1))
                centre = paths[robot][k] - v * times[k]
            else:
                centre = rng.uniform(lo, hi) - v * rng.uniform(0, times[-1])
            row = np.array([*centre, radius, *v])
            try:
                validate_obstacles(np.array(rows + [row]), task, cfg)
            except ObstacleError:
                continue
            if not _fair(row, task, cfg):
                continue
            rows.append(row)
            break
        if not rows:
            break  # the first obstacle found no place: the caller tries another task
    return np.array(rows).reshape(-1, 5)
